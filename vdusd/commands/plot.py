"""`vdusd plot`: a PNG picture of a view space (key viewpoints, envelope, camera path, the
r-closest selection at a frame)."""

from __future__ import annotations

import argparse

from vdusd.commands.console import add_common, emit
from vdusd.errors import VdError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plot", help="draw a view space and a camera path on it as PNG",
        description="Draw the view space (key viewpoints, view directions, envelope), the shot "
        "camera's path on it and the key views selected at one frame (book Fig. 2.9, 3.13).")
    p.add_argument("stage", help="the shot stage")
    p.add_argument("--viewspace", help="VdViewSpace prim path (default: the only one)")
    p.add_argument("--camera", help="shot Camera or VdCameraPath (default: found on the stage)")
    p.add_argument("--frames", help="A:B[:STEP] to sample the camera at (default: its samples)")
    p.add_argument("--frame", type=float, help="frame whose selection is shown (default: middle)")
    p.add_argument("--size", default="13x6", help="figure size in inches WxH (default 13x6)")
    p.add_argument("--dpi", type=int, default=100)
    p.add_argument("-o", "--output", required=True, help="OUT.png")
    add_common(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # the library is imported here, not at the top: building the parser imports every command
    from vdusd.budget import check_figure
    from vdusd.eval.camera_sampling import parse_frames
    from vdusd.eval.query import resolve_view_space
    from vdusd.preview.guides import build_scene
    from vdusd.preview.viewspace_plot import plot_view_space
    from vdusd.stage_io import open_stage

    try:
        w, h = (float(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise VdError(f"--size {args.size!r} is not WxH inches (for example 13x6)") from None
    if not (0 < w <= 100 and 0 < h <= 100) or not (10 <= args.dpi <= 1000):
        raise VdError("--size must be 0..100 inches each way and --dpi 10..1000")
    check_figure(w, h, args.dpi)  # the memory budget
    stage = open_stage(args.stage)
    vs = str(resolve_view_space(stage, args.viewspace).GetPath())
    frames = parse_frames(args.frames) if args.frames is not None else None
    scene = build_scene(stage, vs, camera=args.camera, frames=frames)
    from vdusd.layer_metadata import stage_up_axis

    plot = plot_view_space(scene, args.output, frame=args.frame, size=(w, h), dpi=args.dpi,
                           up_axis=stage_up_axis(stage))
    sel = ", ".join(f"{name} {weight:.2f}" for name, weight in plot.selected)
    lines = [f"wrote {plot.path}"]
    if plot.camera:
        lines.append(f"frame {plot.frame}: selected {sel or 'none'}")
    emit(args, plot.as_dict(), lines)
    return 0
