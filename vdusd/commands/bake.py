"""`vdusd bake`: evaluate a view space along a camera and write the bake layer."""

from __future__ import annotations

import argparse
import math

from vdusd.commands.console import add_common, emit, warn_all
from vdusd.eval.camera_sampling import parse_frames, resolve_camera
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
    p.add_argument("--as", dest="mode", choices=("points", "blendshapes"), default="points",
                   help="points: every frame's points (default); blendshapes: a UsdSkel "
                   "blend-shape rig (one BlendShape per used pose) and per-frame weights")
    p.add_argument("-o", "--output", required=True, help="OUT.usdc or OUT.usda")
    p.add_argument("--chunk", type=int, metavar="N",
                   help="write value clips of N frames each: OUT (clip metadata), "
                   "OUT.topology.usda, OUT.manifest.usda and OUT.clips/ (docs/farm.md); a "
                   "bake over the memory budget is chunked by itself")
    dask = p.add_mutually_exclusive_group()
    dask.add_argument("--workers", type=int, metavar="N",
                      help="run the chunks on a local Dask cluster of N worker processes "
                      '(pip install "vdusd[dask]"; docs/dask.md)')
    dask.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                      help="run the chunks on the running Dask scheduler at this address")
    p.add_argument("--connect-timeout", type=float, default=10.0, metavar="S",
                   help="seconds to reach --scheduler and its first worker (default 10)")
    p.add_argument("--into", metavar="SHOT.usda",
                   help="also add OUT as the strongest sublayer of this layer (rewritten "
                   "atomically; nothing else in it changes but its time range, set to the "
                   "baked frames when it has none)")
    add_common(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # the library is imported here, not at the top: building the parser imports every command
    from vdusd.authoring.layers import add_to_shot
    from vdusd.eval.clips import bake_chunked

    if args.into is not None:
        open_layer_for_update(args.into, output=args.output)  # checked and locked first
    stage = open_stage(args.stage)
    view_space = resolve_view_space(stage, args.viewspace)
    vs = str(view_space.GetPath())
    frames = parse_frames(args.frames) if args.frames is not None else None
    camera = resolve_camera(stage, args.camera)
    if args.workers is not None or args.scheduler is not None:
        from vdusd.eval.distributed import bake_distributed  # imports Dask (an extra)

        result = bake_distributed(args.stage, vs, str(camera.GetPath()), args.output,
                                  workers=args.workers, scheduler=args.scheduler,
                                  chunk=args.chunk, frames=frames, weights=args.weights,
                                  mode=args.mode, timeout=args.connect_timeout,
                                  quiet=args.quiet or args.json)
    else:
        result = bake_chunked(view_space, camera, args.output, args.chunk, frames=frames,
                              weights=args.weights, quiet=args.quiet or args.json,
                              mode=args.mode)
    warn_all(result.warnings)
    n = len(result.frames)
    first, last = (float(result.frames[0]), float(result.frames[-1]))
    if args.into:
        rng = (first, last) if math.isfinite(first) and math.isfinite(last) else None
        add_to_shot(args.into, result.path, strongest=True, time_range=rng)
    summary = {"output": str(result.path), "viewspace": vs, "camera": args.camera,
               "mode": args.mode, "frames": n, "first": first if math.isfinite(first) else None,
               "last": last if math.isfinite(last) else None, "into": args.into,
               "seconds": round(result.seconds, 4), "warnings": result.warnings}
    lines = [f"wrote {result.path}: {n} frame(s) in {result.seconds:.2f} s "
             f"(evaluation {result.eval_seconds * 1e3:.1f} ms)"]
    clips = getattr(result, "clips", None)
    if clips:
        summary.update(chunk=result.chunk, clips=[str(c) for c in clips],
                       files=[str(f) for f in result.files])
        lines.append(f"  value clips: {len(clips)} of {result.chunk} frame(s) in "
                     f"{clips[0].parent}")
    emit(args, summary, lines)
    return 0
