"""`vdusd add-sample`: add a pose sample (distance, focal length, sampling time, pose variant) to
a key view — the book's augmentation (§2.3, §3.6.2) — as a new layer to compose over the shot."""

from __future__ import annotations

import argparse

import numpy as np
from pxr import Sdf, Usd

from vdusd.atomic import check_output_path, export_layer
from vdusd.authoring.viewspace import add_pose_sample
from vdusd.commands.console import add_common, emit
from vdusd.errors import VdError
from vdusd.eval.camera_sampling import resolve_camera, sample_camera
from vdusd.eval.query import KeyViewQuery, resolve_targets, shared_look_at
from vdusd.schema import KeyView, ViewSpace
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
    add_common(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    out = check_output_path(args.output)
    stage = open_stage(args.stage)
    file = stage.GetRootLayer().identifier
    kv = KeyView.Get(stage, args.key_view) if Sdf.Path.IsValidPathString(args.key_view) \
        else KeyView()
    if not kv:
        raise VdError("expected a VdKeyView", file=file, prim=args.key_view)
    vs = ViewSpace(kv.GetPrim().GetParent())
    if not vs:
        raise VdError("the key view is not a child of a VdViewSpace", file=file,
                      prim=args.key_view)
    found = resolve_targets(vs)
    if found.problems or not found.targets:
        what = found.problems[0].message if found.problems else "vd:target names no Mesh"
        raise VdError(f"the view space's vd:target is not a Mesh ({what})", file=file,
                      prim=str(vs.GetPath()))
    for target in found.targets:
        names = target.variant_names
        if args.pose not in names:
            raise VdError(f"pose variant {args.pose!r} does not exist in "
                          f"{target.variant_set!r} (has: {', '.join(names) or 'none'})",
                          file=file, prim=str(target.path))
    key_view = KeyViewQuery(kv.GetPrim(), shared_look_at=shared_look_at(vs))
    distance, focal, cam_path = args.distance, args.focal_length, args.camera
    if distance is None or focal is None:
        if cam_path is None:
            if key_view.camera is None:
                raise VdError("no --camera and the key view has no vd:camera: give --distance "
                              "and --focal-length", file=file, prim=args.key_view)
            cam_path = str(key_view.camera)
        cam = resolve_camera(stage, cam_path)
        t = Usd.TimeCode(args.time) if args.time is not None else Usd.TimeCode.Default()
        s = sample_camera(cam, vs.GetPrim(), [t])
        look = key_view.look_at
        if look is None:
            raise VdError("the key view has no vd:lookAt (nor its view space): give --distance",
                          file=file, prim=args.key_view)
        if distance is None:
            distance = float(np.linalg.norm(look - s.centers[0]))
        if focal is None:
            focal = float(s.focals[0])
    layer = Sdf.Layer.CreateAnonymous(".usda")
    root = Sdf.Layer.CreateAnonymous(".usda")
    root.subLayerPaths = [layer.identifier, stage.GetRootLayer().identifier]
    composed = Usd.Stage.Open(root)
    with Usd.EditContext(composed, Usd.EditTarget(layer)):
        sp = add_pose_sample(composed, args.key_view, distance=distance, focal_length=focal,
                             pose=args.pose, sampling_time=args.sampling_time,
                             camera_path=cam_path)
    export_layer(layer, out, comment="vdusd add-sample: compose above the view space layer")
    summary = {"output": str(out), "sample": str(sp.GetPath()), "distance": distance,
               "focalLength": focal, "samplingTime": args.sampling_time, "pose": args.pose}
    emit(args, summary, [f"wrote {out}: {sp.GetPath()} (d = {distance:.4g}, f = {focal:.4g}, "
                         f"t = {args.sampling_time:g}, pose {args.pose})"])
    return 0
