"""Console helpers shared by every sub-command: common options, printing results and warnings.

Only the command modules print; library code returns its warnings in its result objects.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Iterable, Sequence

import numpy as np
from pxr import Sdf, Usd

from vdusd.errors import VdError


def add_common(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the options every command takes: --json and --quiet."""
    parser.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    parser.add_argument("--quiet", "-q", action="store_true", help="no progress or chatter")
    return parser


def add_path_outputs(parser: argparse.ArgumentParser, *, name_default: str | None,
                     name_help: str, into_help: str) -> argparse.ArgumentParser:
    """Add the options of the commands that write a camera and its VdCameraPath (transplant,
    extend-path, seam): --name, --into, -o/--output, and the common ones."""
    parser.add_argument("--name", default=name_default, metavar="PRIM", help=name_help)
    parser.add_argument("--into", metavar="SHOT.usda", help=into_help)
    parser.add_argument("-o", "--output", required=True, metavar="OUT.usda")
    return add_common(parser)


def check_outputs(args: argparse.Namespace) -> None:
    """Check ``-o`` and ``--into`` before any work (the output guard, and --into against the
    command's own output)."""
    from vdusd.atomic import check_output_path
    from vdusd.authoring.layers import check_into

    check_output_path(args.output)
    check_into(args.into, output=args.output)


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


def parse_image_size(text: str, option: str = "--image-size") -> tuple[int, int]:
    """``'1280x720'`` -> (1280, 720): an image size W×H in pixels, both positive integers;
    VdError naming `option` otherwise."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m or int(m.group(1)) <= 0 or int(m.group(2)) <= 0:
        raise VdError(f"{option} {text!r} is not WxH with positive integers (e.g. 1280x720)")
    return int(m.group(1)), int(m.group(2))


def stage_file(stage: Usd.Stage) -> str:
    """The file of `stage`'s root layer (its identifier when it has none), for error messages."""
    layer = stage.GetRootLayer()
    return layer.realPath or layer.identifier


def prim_at(stage: Usd.Stage, path: str) -> Usd.Prim:
    """The prim at the path string `path` of a command's argument; an invalid Usd.Prim when
    there is none or `path` is not a prim path."""
    if not Sdf.Path.IsValidPathString(path) or not Sdf.Path(path).IsAbsoluteRootOrPrimPath():
        return Usd.Prim()
    return stage.GetPrimAtPath(Sdf.Path(path))
