"""`vdusd bake`: evaluate a view space along a camera and write the bake layer."""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from vdusd.atomic import export_layer
from vdusd.commands.console import add_common, emit, warn
from vdusd.errors import VdError
from vdusd.eval.camera_sampling import parse_frames
from vdusd.eval.query import resolve_view_space
from vdusd.stage_io import open_layer_for_update, open_stage


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bake", help="bake a view-dependent animation along a camera",
                       description="Evaluate the view space for every frame of the camera and "
                       "write a layer with time-sampled points/extent (normals when authored).")
    p.add_argument("stage", help="the shot stage (composes character, view space and camera)")
    p.add_argument("--viewspace", help="VdViewSpace prim path (default: the only one)")
    p.add_argument("--camera", required=True, help="Camera (or VdCameraPath) prim path")
    p.add_argument("--frames", help="A:B[:STEP] (default: the camera's time samples)")
    p.add_argument("--weights", action="store_true",
                   help="also write per-frame key view and pose weights as custom attributes")
    p.add_argument("-o", "--output", required=True, help="OUT.usdc or OUT.usda")
    p.add_argument("--into", metavar="SHOT.usda",
                   help="also add OUT as the strongest sublayer of this layer (rewritten "
                   "atomically; nothing else in it changes)")
    add_common(p)
    p.set_defaults(func=run)


def add_sublayer(into: str, layer_path: Path) -> None:
    """Make `layer_path` the strongest sublayer of the layer file `into` (by a path relative to
    it; an existing entry for the same file is moved to the front), rewriting it atomically."""
    from pxr import Sdf

    target = Path(into).absolute()
    layer = Sdf.Layer.FindOrOpen(str(target)) if target.is_file() else None
    if layer is None:
        raise VdError("--into must name an existing USD layer file", file=str(target))
    rel = Path(os.path.relpath(layer_path, target.parent)).as_posix()
    rel = rel if rel.startswith(".") else f"./{rel}"
    paths = [p for p in layer.subLayerPaths
             if Path(target.parent, p).resolve() != Path(layer_path).resolve()]
    copy = Sdf.Layer.CreateAnonymous(target.suffix)
    copy.TransferContent(layer)
    copy.subLayerPaths = [rel, *paths]
    export_layer(copy, target, comment="")


def run(args: argparse.Namespace) -> int:
    from vdusd.eval.bake import bake

    if args.into is not None:
        open_layer_for_update(args.into, output=args.output)  # checked and locked first
    stage = open_stage(args.stage)
    vs = str(resolve_view_space(stage, args.viewspace).GetPath())
    frames = parse_frames(args.frames) if args.frames is not None else None
    result = bake(stage, vs, args.camera, args.output, frames=frames, weights=args.weights,
                  quiet=args.quiet or args.json)
    for w in result.warnings:
        warn(w)
    if args.into:
        add_sublayer(args.into, result.path)
    n = len(result.frames)
    first, last = (float(result.frames[0]), float(result.frames[-1]))
    summary = {"output": str(result.path), "viewspace": vs, "camera": args.camera,
               "frames": n, "first": first if math.isfinite(first) else None,
               "last": last if math.isfinite(last) else None, "into": args.into,
               "seconds": round(result.seconds, 4), "warnings": result.warnings}
    emit(args, summary, [f"wrote {result.path}: {n} frame(s) in {result.seconds:.2f} s "
                         f"(evaluation {result.eval_seconds * 1e3:.1f} ms)"])
    return 0
