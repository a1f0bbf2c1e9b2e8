"""`vdusd render`: preview frames of the composed (baked) animation and a contact sheet."""

from __future__ import annotations

import argparse

from vdusd.commands.console import add_common, emit
from vdusd.errors import VdError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "render", help="preview-render the composed animation through a camera",
        description="Rasterise every visible Mesh of the composed stage (a bake layer's "
        "time-sampled points included) through a USD camera, one image per frame, and write "
        "contact_sheet.png. With --key-views, also render each key pose through its key camera "
        "beside its sketch (key_views.png). Everything is checked before anything is written, "
        "and on failure no new file or folder is left behind.")
    p.add_argument("stage", help="the shot stage")
    p.add_argument("--camera", help="Camera prim path (required unless only --key-views)")
    p.add_argument("--frames", help="A:B[:STEP] (default: the stage's start..end, else the "
                   "camera's time samples)")
    p.add_argument("-o", "--output", required=True, help="output folder (created if missing)")
    p.add_argument("--size", help="WxH in pixels (default 640 wide at the camera's aspect)")
    p.add_argument("--format", choices=("png", "exr"), default="png", help="frame file format")
    p.add_argument("--mesh", action="append", help="render only this Mesh (repeatable)")
    p.add_argument("--columns", type=int, help="contact sheet columns (default ~sqrt(frames))")
    p.add_argument("--key-views", action="store_true",
                   help="render every key pose through its key camera beside its sketch")
    add_common(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # the library is imported here, not at the top: building the parser imports every command
    from vdusd.budget import check_image
    from vdusd.eval.camera_sampling import parse_frames
    from vdusd.preview.render_stage import (
        StagedOutputs,
        draw_frames,
        draw_key_views,
        parse_size,
        plan_frames,
        plan_key_views,
        staged_outputs,
    )
    from vdusd.stage_io import open_stage

    if not args.camera and not args.key_views:
        raise VdError("give --camera (and/or --key-views)")
    size = parse_size(args.size) if args.size else None
    check_image(*(size or (1, 1)))  # the memory budget, before anything is drawn
    frames = parse_frames(args.frames) if args.frames is not None else None
    if args.columns is not None and args.columns <= 0:
        raise VdError(f"--columns {args.columns} must be positive")
    StagedOutputs(args.output)  # check the output folder before reading the stage
    stage = open_stage(args.stage)
    quiet = args.quiet or args.json
    # check everything that can be checked before anything is written ...
    frame_plan = (plan_frames(stage, args.camera, frames=frames, size=size, meshes=args.mesh)
                  if args.camera else None)
    key_plan = plan_key_views(stage, size=size) if args.key_views else None
    summary: dict = {}
    lines: list[str] = []
    # ... and write all files or none (no new file or folder is left behind on failure)
    with staged_outputs(args.output) as outputs:
        if frame_plan is not None:
            r = draw_frames(stage, frame_plan, outputs, ext=f".{args.format}",
                            columns=args.columns, quiet=quiet)
            summary.update(r.as_dict())
            lines.append(f"rendered {len(r.files)} frame(s) of {r.camera} at "
                         f"{r.size[0]}x{r.size[1]} into {r.folder} "
                         f"({r.per_frame_seconds * 1e3:.0f} ms/frame raster)")
            lines.append(f"contact sheet: {r.contact_sheet}")
        if key_plan is not None:
            k = draw_key_views(key_plan, outputs, ext=f".{args.format}", quiet=quiet)
            summary["keyViews"] = k
            lines.append(f"rendered {len(k['keyViews'])} key pose(s) through their key "
                         f"cameras: {k['sheet']}")
            if k["skipped"]:
                lines.append(f"skipped (no key camera): {', '.join(k['skipped'])}")
    emit(args, summary, lines)
    return 0
