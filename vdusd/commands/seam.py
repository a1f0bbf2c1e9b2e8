"""`vdusd seam`: hand over between the keyframed and the view-dependent part of a shot (book
3.6.3): a camera spline C1 at both ends and a pose cross-fade over the seam's frames, written
as a layer to compose over the shot."""

from __future__ import annotations

import argparse

from vdusd.commands.console import add_path_outputs, check_outputs, emit, warn_all


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "seam", help="seam a keyframed part of a shot into a view-dependent part",
        description="From frame --at to --at + --length the camera moves along a spline C1 at "
        "both ends from the keyframed camera to the view-dependent one (or the reverse), and "
        "the character's pose cross-fades between its keyframed animation (time-sampled points "
        "or a SkelAnimation on the shot) and the view-dependent bake. Outside the seam each "
        "part is untouched. Writes OUT, a layer to compose over the shot.")
    p.add_argument("stage", metavar="SHOT.usda",
                   help="the shot: character with its keyframed animation, view space, both "
                   "cameras (no bake layer)")
    p.add_argument("--vd-camera", required=True, metavar="PRIM",
                   help="the camera of the view-dependent part")
    p.add_argument("--keyframed-camera", required=True, metavar="PRIM",
                   help="the camera of the keyframed part")
    p.add_argument("--at", required=True, type=float, metavar="FRAME", help="first seam frame")
    p.add_argument("--length", required=True, type=float, metavar="N",
                   help="the seam runs from FRAME to FRAME + N")
    p.add_argument("--first", choices=("keyframed", "vd"),
                   help="which part plays first (default: the one that starts earlier)")
    p.add_argument("--viewspace", metavar="PRIM", help="VdViewSpace (default: the only one)")
    add_path_outputs(p, name_default="/SeamCamera",
                     name_help="the shot camera written (its VdCameraPath gets NAME_path)",
                     into_help="add OUT to this shot's subLayers (the strongest entry, as a "
                     "bake: it holds the points; rewritten atomically)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from vdusd.authoring.layers import add_to_shot
    from vdusd.authoring.paths.seam import seam
    from vdusd.stage_io import open_stage

    check_outputs(args)
    stage = open_stage(args.stage)
    result = seam(stage, args.vd_camera, args.keyframed_camera, args.at, args.length,
                  args.output, first=args.first, view_space=args.viewspace, name=args.name,
                  into=args.into)
    if args.into:
        add_to_shot(args.into, result.path, strongest=True,
                    time_range=(float(result.frames[0]), float(result.frames[-1])))
    warn_all(result.warnings)
    summary = {"output": str(result.path), "camera": result.camera,
               "cameraPath": result.camera_path, "seam": [result.start, result.end],
               "first": result.first, "keyframed": list(result.keyframed_range),
               "viewDependent": list(result.vd_range), "bake": list(result.bake_range),
               "animations": [{"mesh": a.mesh, "kind": a.kind, "source": a.source}
                              for a in result.animations],
               "warnings": result.warnings, "into": args.into}
    emit(args, summary, [
        f"wrote {result.path}: {result.camera}, seam {result.start:g}..{result.end:g} "
        f"({result.first} part first), view-dependent bake {result.bake_range[0]:g}.."
        f"{result.bake_range[1]:g}"])
    return 0
