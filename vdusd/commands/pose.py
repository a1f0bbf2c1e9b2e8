"""`vdusd pose`: pose a character's skeleton so that a camera sees its joints at 2D targets
(book §3.5.2, Algorithm 3.1), and write the key pose as a pose variant.

TARGETS.json (pixels: origin top-left, x right, y down — the convention of the correspondence
file of ``vdusd recover-camera``)::

    {"image": {"width": 1920, "height": 1080},
     "targets": {"Hips/Spine/Chest/Neck/Head": [955.0, 210.5],
                 "LeftHand": [1210.0, 640.0]}}

A key is a joint path of the Skeleton, or a unique suffix of one (``"Neck/Head"``,
``"LeftHand"``). The correspondence-file shape is accepted too: ``"points": [{"joint": ...,
"pixel": [x, y]}, ...]`` (entries without ``joint`` are ignored). Optional top-level
``"skeleton"``: the Skeleton prim path when the stage has several. ``--image-size`` overrides
``image``.
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdSkel

from vdusd.atomic import check_output_path, export_layer
from vdusd.commands.console import add_common, emit, warn
from vdusd.errors import VdError
from vdusd.json_input import load_json
from vdusd.stage_io import open_stage


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "pose", help="pose a skeleton from 2D joint targets seen through a camera",
        description="Back-project 2D joint targets through a USD camera and solve inverse "
        "kinematics root-outwards (book Algorithm 3.1); write the key pose as a pose variant "
        "(skinned points) and a SkelAnimation.")
    p.add_argument("--stage", required=True, help="the character stage (UsdSkel Skeleton + "
                   "bound Mesh)")
    p.add_argument("--camera", required=True, help="UsdGeomCamera prim path in the stage")
    p.add_argument("--targets", required=True, help="TARGETS.json (joint -> pixel)")
    p.add_argument("--variant", required=True, help="pose variant name to write")
    p.add_argument("--image-size", metavar="WxH", help="image size in pixels (default: the "
                   "targets file's image width/height)")
    p.add_argument("--skeleton", help="Skeleton prim path (default: the only one)")
    p.add_argument("--mesh", action="append", help="Mesh prim path to write the variant on "
                   "(repeatable; default: every mesh bound to the skeleton)")
    p.add_argument("--time", type=float, help="time code of the camera (default: default time)")
    p.add_argument("--variant-set", default="vdPose", help="variant set (default vdPose)")
    p.add_argument("--no-limits", action="store_true", help="ignore the skeleton's "
                   "vd:reachCone joint limits")
    p.add_argument("-o", "--output", help="write the variant to this new layer (which "
                   "sublayers the stage) instead of into the stage file")
    add_common(p)
    p.set_defaults(func=run)


def parse_image_size(text: str) -> tuple[int, int]:
    """'1920x1080' -> (1920, 1080); VdError otherwise."""
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise VdError(f"--image-size {text!r} is not WxH (e.g. 1920x1080)") from None
    if w <= 0 or h <= 0:
        raise VdError(f"--image-size {text!r} must be positive")
    return w, h


def load_targets(path: str) -> tuple[dict[str, list[float]], tuple[int, int] | None, str | None]:
    """Read TARGETS.json: ({joint key: [x, y]}, (width, height) or None, skeleton or None)."""
    data = load_json(path, what="a targets JSON file")
    if not isinstance(data, dict):
        raise VdError("expected a JSON object with 'targets' (or 'points')", file=path)
    raw: dict[str, object] = {}
    if "targets" in data:
        if not isinstance(data["targets"], dict):
            raise VdError("'targets' must map joint paths to [x, y] pixels", file=path)
        raw.update(data["targets"])
    if "points" in data:
        if not isinstance(data["points"], list):
            raise VdError("'points' must be a list", file=path)
        for i, pt in enumerate(data["points"]):
            if isinstance(pt, dict) and "joint" in pt:
                if "pixel" not in pt:
                    raise VdError(f"points[{i}] has a joint but no pixel", file=path)
                raw[str(pt["joint"])] = pt["pixel"]
    if not raw:
        raise VdError("no joint targets (expected 'targets': {joint: [x, y]})", file=path)
    targets: dict[str, list[float]] = {}
    for key, px in raw.items():
        ok = (isinstance(px, list | tuple) and len(px) == 2
              and all(isinstance(c, int | float) and not isinstance(c, bool) for c in px)
              and all(math.isfinite(float(c)) for c in px))
        if not ok:
            raise VdError(f"target of {key!r} is {px!r}, expected a finite pixel [x, y]",
                          file=path)
        targets[str(key)] = [float(px[0]), float(px[1])]
    size = None
    image = data.get("image")
    if image is not None:
        if not isinstance(image, dict):
            raise VdError("'image' must be an object with width and height", file=path)
        if "width" in image or "height" in image:
            w, h = image.get("width"), image.get("height")
            if not (isinstance(w, int) and isinstance(h, int) and w > 0 and h > 0):
                raise VdError(f"image width/height {w!r}x{h!r} must be positive integers",
                              file=path)
            size = (w, h)
    skel = data.get("skeleton")
    if skel is not None and not isinstance(skel, str):
        raise VdError(f"'skeleton' must be a prim path, got {skel!r}", file=path)
    return targets, size, skel


def resolve_joint(joints: list[str], key: str) -> int:
    """Index of the joint named by a full path or a unique path suffix; VdError otherwise."""
    if key in joints:
        return joints.index(key)
    hits = [i for i, j in enumerate(joints) if j.endswith("/" + key)]
    if len(hits) == 1:
        return hits[0]
    if hits:
        raise VdError(f"joint {key!r} is ambiguous: {', '.join(joints[i] for i in hits)}")
    raise VdError(f"no joint {key!r} in the skeleton (expected a joint path or a unique "
                  "suffix of one)")


def _find_skeleton(stage: Usd.Stage, wanted: str | None, file: str) -> Usd.Prim:
    if wanted:
        prim = stage.GetPrimAtPath(Sdf.Path(wanted)) if Sdf.Path.IsValidPathString(wanted) \
            else None
        if not prim or not prim.IsA(UsdSkel.Skeleton):
            raise VdError("no UsdSkel Skeleton here", file=file, prim=wanted)
        return prim
    found = [p for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton)]
    if len(found) != 1:
        raise VdError(f"found {len(found)} Skeleton prims; name one with --skeleton", file=file)
    return found[0]


def _copy_stage_metadata(stage: Usd.Stage, layer: Sdf.Layer) -> None:
    """Give a new pose layer the input stage's upAxis, metersPerUnit, defaultPrim, time range
    and rates, so it opens (and validates) like the stage it sublayers."""
    root = stage.GetRootLayer()
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.upAxis, UsdGeom.GetStageUpAxis(stage))
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.metersPerUnit, UsdGeom.GetStageMetersPerUnit(stage))
    if stage.GetDefaultPrim():
        layer.defaultPrim = stage.GetDefaultPrim().GetName()
    if stage.HasAuthoredTimeCodeRange():
        layer.startTimeCode, layer.endTimeCode = stage.GetStartTimeCode(), stage.GetEndTimeCode()
    if root.HasTimeCodesPerSecond():
        layer.timeCodesPerSecond = root.timeCodesPerSecond
    if root.HasFramesPerSecond():
        layer.framesPerSecond = root.framesPerSecond


def _pose_warnings(stage: Usd.Stage, skeleton, skel_prim: Usd.Prim, meshes: list[str],
                   P: np.ndarray, local: np.ndarray, targets: dict[int, list[float]],
                   variant_set: str) -> list[str]:
    """What would make the written pose look wrong or be hidden in a DCC."""
    out = []
    pos = skeleton.joint_positions(local)
    behind = [skeleton.joints[j] for j in targets
              if float(P[2] @ np.append(pos[j], 1.0)) <= 0 and abs(P[2, :3]).sum() > 0]
    if behind:
        out.append(f"joint(s) {', '.join(behind)} ended behind the camera: their pixel errors "
                   "do not mean they line up")
    rest, bind = skeleton.rest_world(), skeleton.bind_world
    anim = UsdSkel.BindingAPI(skel_prim).GetAnimationSourceRel().GetForwardedTargets() \
        if skel_prim.HasAPI(UsdSkel.BindingAPI) else []
    if not anim and not np.allclose(rest, bind, atol=1e-6):
        out.append("the skeleton's rest pose differs from its bind pose and no animation is "
                   "bound: UsdSkel skins the mesh with the rest pose, so the pose variant's "
                   "points are deformed again where they are displayed")
    for mp in meshes:
        attr = stage.GetPrimAtPath(mp).GetAttribute("points")
        if attr.GetNumTimeSamples():
            out.append(f"{mp}.points has time samples (a bake?) in the composed stage: they "
                       "hide every pose variant while that layer is composed")
        for spec in attr.GetPropertyStack(Usd.TimeCode.Default()):
            if "{" not in str(spec.path) and spec.HasDefaultValue():
                out.append(f"{mp}.points is authored outside the {variant_set!r} variant set "
                           f"in {spec.layer.identifier}: a local opinion hides every pose "
                           "variant (put the base pose in a 'rest' variant)")
                break
    return out


def run(args: argparse.Namespace) -> int:
    from vdusd.authoring.posing.reach_cone import read_joint_limits
    from vdusd.authoring.posing.skeleton import read_skeleton
    from vdusd.authoring.posing.view_pose import bound_meshes, pose_from_targets, write_pose
    from vdusd.camera.matrix import camera_matrix_from_usd

    stage_file = str(Path(args.stage).absolute())
    stage = open_stage(stage_file, for_update=args.output is None)  # locked: read-modify-write
    if not Sdf.Path.IsValidIdentifier(args.variant) or args.variant == "rest":
        raise VdError(f"--variant {args.variant!r} must be a valid identifier other than "
                      "'rest' (the base pose)", file=stage_file)
    if not Sdf.Path.IsValidIdentifier(args.variant_set):
        raise VdError(f"--variant-set {args.variant_set!r} is not a valid identifier",
                      file=stage_file)
    out_path = check_output_path(args.output) if args.output else None
    if out_path is not None and out_path.suffix not in (".usd", ".usda", ".usdc"):
        raise VdError("-o must end in .usd, .usda or .usdc", file=str(out_path))
    if out_path is not None and out_path == Path(stage_file):
        raise VdError("-o names the input stage; omit -o to write into it", file=str(out_path))
    targets, size, skel_hint = load_targets(args.targets)
    if args.image_size:
        size = parse_image_size(args.image_size)
    if size is None:
        raise VdError("image size unknown: give --image-size WxH or image.width/height",
                      file=args.targets)
    skel_prim = _find_skeleton(stage, args.skeleton or skel_hint, stage_file)
    skel_path = str(skel_prim.GetPath())
    skeleton = read_skeleton(stage, skel_path)
    cam_ok = Sdf.Path.IsValidPathString(args.camera)
    cam_prim = stage.GetPrimAtPath(Sdf.Path(args.camera)) if cam_ok else None
    if not cam_prim or not cam_prim.IsA(UsdGeom.Camera):
        raise VdError("no UsdGeom Camera here", file=stage_file, prim=args.camera)
    joints = list(skeleton.joints)
    try:
        resolved = {resolve_joint(joints, k): v for k, v in targets.items()}
    except VdError as exc:
        raise VdError(str(exc), file=args.targets) from None
    time = Usd.TimeCode.Default() if args.time is None else Usd.TimeCode(args.time)
    frame = np.array(UsdGeom.XformCache(time).GetLocalToWorldTransform(skel_prim),
                     dtype=np.float64).reshape(4, 4)
    P = camera_matrix_from_usd(cam_prim, time, size, frame_xform=frame)
    limits = {} if args.no_limits else read_joint_limits(skel_prim)
    meshes = args.mesh if args.mesh else bound_meshes(stage, skel_path)
    if not meshes:
        raise VdError("no mesh is bound to the skeleton", file=stage_file, prim=skel_path)
    root_only = all(skeleton.parents[j] < 0 for j in resolved)
    if root_only:
        raise VdError("every target is on the root joint, which IK does not move (it has no "
                      "translation); give targets on other joints", file=args.targets)
    result = pose_from_targets(skeleton, P, resolved, limits=limits)
    for warning in _pose_warnings(stage, skeleton, skel_prim, meshes, P, result.local,
                                  resolved, args.variant_set):
        warn(warning)

    if out_path is None:
        info = write_pose(stage, skel_path, args.variant, result.local, mesh_paths=meshes,
                          variant_set=args.variant_set)
        written = export_layer(stage.GetRootLayer(), stage_file)
    else:
        layer = Sdf.Layer.CreateAnonymous(".usda")
        layer.subLayerPaths.append(stage_file)
        out_stage = Usd.Stage.Open(layer)
        info = write_pose(out_stage, skel_path, args.variant, result.local, mesh_paths=meshes,
                          variant_set=args.variant_set)
        final = Sdf.Layer.CreateAnonymous(".usda")
        final.TransferContent(layer)
        rel = os.path.relpath(stage_file, out_path.parent)
        final.subLayerPaths.clear()
        final.subLayerPaths.append(Path(rel).as_posix())
        _copy_stage_metadata(stage, final)
        written = export_layer(final, out_path, comment="vdusd pose")
    anim = str(info["animation"])
    summary = {
        "rms_px": result.rms_px, "max_px": result.max_px, "iterations": result.iterations,
        "variant": args.variant, "variant_set": args.variant_set, "output": str(written),
        "skeleton": skel_path, "animation": anim, "meshes": meshes,
        "targets": len(result.errors_px), "errors_px": result.errors_px,
        "limits": len(limits),
    }
    lines = [f"{name}: {err:.3f} px" for name, err in result.errors_px.items()]
    lines.append(f"posed {len(result.errors_px)} joint target(s): rms {result.rms_px:.3f} px, "
                 f"max {result.max_px:.3f} px, {result.iterations} IK iterations")
    lines.append(f"wrote variant {args.variant!r} ({args.variant_set}) on "
                 f"{', '.join(meshes)} and {anim} to {written}")
    emit(args, summary, lines)
    return 0
