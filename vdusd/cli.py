"""The `vdusd` console script: a thin shell over the library.

Each sub-command lives in its own module in vdusd/commands/ and exposes
``register(subparsers) -> None``; the parser it adds sets ``func(args) -> int``. Every command
accepts ``--json`` (a machine-readable summary on stdout) and ``--quiet``. A VdError is printed
as one line on stderr and exits with status 2.
"""

from __future__ import annotations

import argparse
import importlib
import json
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
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"vdusd.commands.{info.name}")
        module.register(sub)
    return parser


def add_common(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the options every command takes: --json and --quiet."""
    parser.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    parser.add_argument("--quiet", "-q", action="store_true", help="no progress or chatter")
    return parser


def emit(args: argparse.Namespace, summary: dict, lines: Sequence[str]) -> None:
    """Print `summary` as JSON with --json, else the human-readable `lines` (unless --quiet)."""
    if getattr(args, "json", False):
        print(json.dumps(summary, indent=2, default=_json_default))
    elif not getattr(args, "quiet", False):
        for line in lines:
            print(line)


def _json_default(obj):
    try:
        import numpy as np

        if isinstance(obj, np.ndarray):
            return obj.tolist()
        if isinstance(obj, np.generic):
            return obj.item()
    except ImportError:  # pragma: no cover
        pass
    return str(obj)


def warn(message: str) -> None:
    """Print a one-line warning on stderr."""
    print(f"vdusd: warning: {message}", file=sys.stderr)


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
