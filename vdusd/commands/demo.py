"""`vdusd demo`: build the demo shot from nothing, bake it and say how to look at it."""

from __future__ import annotations

import argparse

import vdusd
from vdusd.commands.console import add_common, emit, warn_all
from vdusd.errors import VdError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="build, bake and write the demo shot from embedded data")
    p.add_argument("--out", default="vdusd-demo", help="output folder (default: vdusd-demo)")
    p.add_argument("--points", default="default",
                   help="figure resolution: default (~25k points), small (~2k) or a count")
    p.add_argument("--frames", type=int, default=120, help="shot length in frames")
    p.add_argument("--up-axis", default="Y", type=str.upper, choices=("Y", "Z"),
                   help="build the figure, cameras and view space Y up (default) or Z up")
    p.add_argument("--meters-per-unit", type=float, default=1.0,
                   help="scene unit in metres (default 1; 0.01 builds in centimetres)")
    p.add_argument("--force", action="store_true", help="write into --out even when it holds "
                   "files the demo does not write (those it writes are replaced)")
    add_common(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # the library is imported here, not at the top: building the parser imports every command
    from vdusd.demo.shot import build_demo

    res = int(args.points) if str(args.points).isdigit() else args.points
    if args.frames < 2:
        raise VdError(f"--frames {args.frames} must be at least 2")
    mpu = float(args.meters_per_unit)
    if not (mpu > 0 and mpu < float("inf")):
        raise VdError(f"--meters-per-unit {args.meters_per_unit} must be finite and > 0")
    demo = build_demo(args.out, resolution=res, frames=(1, int(args.frames)),
                      quiet=args.quiet or args.json, up_axis=args.up_axis,
                      meters_per_unit=mpu, force=args.force)
    warn_all(demo.warnings)
    f, b = demo.files, demo.bake
    written = {"shot": f.shot, "character": f.character, "viewspace": f.viewspace,
               "camera": f.camera, "bake": b.path, **demo.extras}
    summary = {"out": str(f.folder), "points": demo.points, "frames": len(b.frames),
               "up_axis": args.up_axis, "meters_per_unit": mpu,
               "seconds": round(b.seconds, 3),
               "written": {k: str(v) for k, v in written.items()}}
    lines = [f"vdusd demo: {demo.points} points, {len(b.frames)} frames baked in "
             f"{b.seconds:.2f} s"]
    lines += [f"  {k:10s} {v}" for k, v in written.items()]
    lines += ["Look at it:",
              f"  PXR_PLUGINPATH_NAME={vdusd.plugin_path()} usdview {f.shot}",
              f"  ... usdview {f.folder / 'guides.usdc'}   (Display > Purposes > Guide)",
              f"  vdusd inspect {f.shot}",
              f"  ... usdview {f.folder / 'keyposes.usda'}   (no bake: switch /Character/Body's "
              "vdPose variant to see each key pose)"]
    emit(args, summary, lines)
    return 0
