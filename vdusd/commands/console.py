"""Console helpers shared by every sub-command: common options, printing results and warnings.

Only the command modules print; library code returns its warnings in its result objects.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterable, Sequence

import numpy as np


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
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return str(obj)


def warn(message: str) -> None:
    """Print a one-line warning on stderr."""
    print(f"vdusd: warning: {message}", file=sys.stderr)


def warn_all(messages: Iterable[str]) -> None:
    """Print each of a result's warnings as one line on stderr."""
    for message in messages:
        warn(message)
