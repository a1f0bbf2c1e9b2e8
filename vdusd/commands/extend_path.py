"""`vdusd extend-path`: append a new segment to a camera path, C1 (or C2) at the join (book
4.6.3), and write the extended Camera and its VdCameraPath as a layer."""

from __future__ import annotations

import argparse

from vdusd.commands.console import add_path_outputs, check_outputs, emit, warn_all
from vdusd.errors import VdError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "extend-path", help="append a segment to a camera path, continuous at the join",
        description="Keep PRIM's path and append a new segment after its last time code: "
        "another camera's animation (--with, shifted to start --gap frames after the end) or "
        "camera keys (--keys KEYS.json). The join is C1 in position, orientation and focal "
        "length (--continuity 2: C2). Writes the extended Camera and its VdCameraPath to OUT.")
    p.add_argument("stage", metavar="SHOT.usda")
    p.add_argument("--camera", required=True, metavar="PRIM", help="the path's Camera")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--with", dest="with_camera", metavar="OTHER_CAMERA_PRIM",
                     help="append this camera's animation")
    src.add_argument("--keys", metavar="KEYS.json",
                     help='camera keys: {"keys": [{"time", "position", "lookAt" or "direction", '
                     '"focalLength"}]} in the shot\'s world coordinates and units, times after the '
                     'path\'s end')
    p.add_argument("--continuity", type=int, default=1, choices=(1, 2),
                   help="1: C1 join (default), 2: C2")
    p.add_argument("--gap", type=float, metavar="FRAMES",
                   help="frames between the path's end and --with's first sample (default 12)")
    p.add_argument("--viewspace", metavar="PRIM", help="VdViewSpace (default: the only one)")
    add_path_outputs(p, name_default=None,
                     name_help="the new camera's prim path (default PRIM_extended; its "
                     "VdCameraPath gets NAME_path)",
                     into_help="add OUT to this shot's subLayers (below any bake; rewritten "
                     "atomically)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from vdusd.authoring.layers import add_to_shot
    from vdusd.authoring.paths.extend import extend_path, keys_to_frame, parse_keys
    from vdusd.authoring.paths.track import stage_up
    from vdusd.eval.query import resolve_view_space
    from vdusd.json_input import load_json
    from vdusd.stage_io import open_stage

    check_outputs(args)
    if args.gap is not None and args.keys is not None:
        raise VdError("--gap goes with --with (keys carry their own time codes)")
    doc = load_json(args.keys, what="a JSON file of camera keys") if args.keys else None
    stage = open_stage(args.stage)
    keys = None
    if doc is not None:  # the keys are in the shot's world: carried into the view space frame
        vs = resolve_view_space(stage, args.viewspace)
        keys = keys_to_frame(parse_keys(doc, args.keys, stage_up(stage)), vs)
    result = extend_path(stage, args.camera, args.output, with_camera=args.with_camera,
                         keys=keys, continuity=args.continuity, gap=args.gap,
                         view_space=args.viewspace, name=args.name, keys_file=args.keys or "")
    if args.into:
        add_to_shot(args.into, result.path,
                    time_range=(float(result.track.times[0]), float(result.end)))
    warn_all(result.warnings)
    summary = {"output": str(result.path), "camera": result.camera,
               "cameraPath": result.camera_path, "join": result.join, "end": result.end,
               "continuity": result.continuity, "frames": len(result.track),
               "warnings": result.warnings, "into": args.into}
    emit(args, summary, [f"wrote {result.path}: {result.camera} and {result.camera_path}, "
                         f"C{result.continuity} join at {result.join:g}, new segment to "
                         f"{result.end:g}"])
    return 0
