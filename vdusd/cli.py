"""The `vdusd` console script: a thin shell over the library.

Each sub-command lives in its own module in vdusd/commands/ and exposes
``register(subparsers) -> None``; the parser it adds sets ``func(args) -> int``. Every command
accepts ``--json`` (a machine-readable summary on stdout) and ``--quiet``. A VdError is printed
as one line on stderr and exits with status 2.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence

import vdusd
from vdusd import commands
from vdusd.errors import VdError


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every sub-command found in vdusd.commands."""
    parser = argparse.ArgumentParser(
        prog="vdusd", description="View-dependent character animation for USD pipelines.")
    parser.add_argument("--version", action="version", version=f"vdusd {vdusd.__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_") or info.name == "console":
            continue
        module = importlib.import_module(f"vdusd.commands.{info.name}")
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: parse `argv`, run the command, map VdError to exit status 2."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except VdError as exc:
        print(f"vdusd {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # e.g. `vdusd inspect shot.usda | head`
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    raise SystemExit(main())
