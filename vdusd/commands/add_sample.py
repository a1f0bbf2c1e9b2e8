"""`vdusd add-sample`: add a pose sample (distance, focal length, sampling time, pose variant) to
a key view — the book's augmentation (§2.3, §3.6.2) — as a new layer to compose over the shot."""

from __future__ import annotations

import argparse

from vdusd.commands.console import add_common, emit, prim_at
from vdusd.errors import VdError
from vdusd.stage_io import open_stage


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "add-sample", help="add a pose sample to a key view (augment a view space)",
        description="Add a VdPoseSample to a VdKeyView: its distance and focal length come from "
        "--camera (default: the key view's camera) unless given. The new opinions go to OUT, a "
        "layer to put above the view space layer in the shot's subLayers; nothing else changes.")
    p.add_argument("stage", help="the shot (or any stage composing the view space and mesh)")
    p.add_argument("--key-view", required=True, metavar="PRIM", help="VdKeyView prim path")
    p.add_argument("--pose", required=True, metavar="VARIANT", help="pose variant name")
    p.add_argument("--camera", metavar="PRIM", help="camera whose distance/focal to use")
    p.add_argument("--distance", type=float, help="distance from the look-at point")
    p.add_argument("--focal-length", type=float, help="focal length (mm)")
    p.add_argument("--sampling-time", type=float, default=0.0)
    p.add_argument("--time", type=float, help="time code to read the camera at")
    p.add_argument("-o", "--output", required=True, metavar="OUT.usda")
    p.add_argument("--into", metavar="SHOT.usda",
                   help="also add OUT to this shot's subLayers (below any bake, above the "
                   "rest; rewritten atomically), so the next command sees it")
    add_common(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # the library is imported here, not at the top: building the parser imports every command
    from vdusd.atomic import check_output_path
    from vdusd.authoring.augment import add_sample_layer
    from vdusd.authoring.layers import add_to_shot, check_into
    from vdusd.eval.camera_sampling import resolve_camera
    from vdusd.schema import KeyView

    check_output_path(args.output)
    check_into(args.into, output=args.output)
    stage = open_stage(args.stage)
    file = stage.GetRootLayer().identifier
    kv = KeyView(prim_at(stage, args.key_view))
    if not kv:
        raise VdError("expected a VdKeyView", file=file, prim=args.key_view)
    camera = resolve_camera(stage, args.camera) if args.camera is not None else None
    added = add_sample_layer(
        kv, args.pose, args.output, camera=camera, distance=args.distance,
        focal_length=args.focal_length, sampling_time=args.sampling_time, time=args.time,
        comment="vdusd add-sample: compose above the view space layer")
    if args.into:
        add_to_shot(args.into, added.output)
    summary = {"output": str(added.output), "sample": added.sample, "distance": added.distance,
               "focalLength": added.focal_length, "samplingTime": added.sampling_time,
               "pose": added.pose, "into": args.into}
    emit(args, summary, [f"wrote {added.output}: {added.sample} (d = {added.distance:.4g}, "
                         f"f = {added.focal_length:.4g}, t = {added.sampling_time:g}, "
                         f"pose {added.pose})"])
    return 0
