"""`vdusd validate`: run the vdusd validators and UsdValidation's stock validators on a stage."""

from __future__ import annotations

import argparse

from pxr import UsdValidation

from vdusd.commands.console import add_common, emit
from vdusd.errors import VdError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "validate", help="check a stage with the vdusd and stock UsdValidation validators",
        description="Run the vdusd validators (registered with UsdValidation) and the stock "
        "UsdValidation validators; print one line per finding (severity, prim path, what is "
        "wrong, validator). Exit status 1 when there are errors, 2 when the stage cannot be "
        "read.")
    p.add_argument("stage", nargs="?", help="the stage to check (not needed with --list)")
    p.add_argument("--no-stock", action="store_true", help="run only the vdusd validators")
    p.add_argument("--only", action="append", metavar="NAME",
                   help="run only this validator (repeatable, e.g. vdusd:ViewDirection)")
    p.add_argument("--skip", action="append", default=[], metavar="NAME",
                   help="leave this validator out (repeatable)")
    p.add_argument("--list", action="store_true", help="list the validators and exit")
    p.add_argument("--strict", action="store_true", help="warnings also make the exit status 1")
    add_common(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # the library is imported here, not at the top: building the parser imports every command
    from vdusd.schema.validators import (
        check_validator_names,
        register_validators,
        stock_validators,
        validate_stage,
    )
    from vdusd.stage_io import open_stage

    check_validator_names(args.only or [], "--only")
    check_validator_names(args.skip, "--skip")
    if args.list:
        reg = UsdValidation.ValidationRegistry()
        names = register_validators()
        rows = [{"name": n, "doc": reg.GetValidatorMetadata(n).doc, "vdusd": True}
                for n in names]
        rows += [{"name": v.GetMetadata().name, "doc": v.GetMetadata().doc, "vdusd": False}
                 for v in stock_validators()]
        emit(args, {"validators": rows}, [f"{r['name']}: {r['doc']}" for r in rows])
        return 0
    if not args.stage:
        raise VdError("give the STAGE to validate (or --list to list the validators)")
    stage = open_stage(args.stage, strict=False)  # composition errors are findings here
    findings = validate_stage(stage, stock=not args.no_stock, only=args.only, skip=args.skip)
    errors = sum(f.severity == "error" for f in findings)
    warnings = sum(f.severity == "warning" for f in findings)
    lines = [f.line() for f in findings]
    lines.append(f"{args.stage}: {errors} error(s), {warnings} warning(s)")
    emit(args, {"stage": args.stage, "errors": errors, "warnings": warnings,
                "findings": [f.as_dict() for f in findings]}, lines)
    return 1 if errors or (args.strict and warnings) else 0
