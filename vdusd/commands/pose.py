"""`vdusd pose`: pose a character's skeleton so that a camera sees its joints at 2D targets
(book §3.5.2, Algorithm 3.1), and write the key pose as a pose variant.

TARGETS.json maps joint paths (or unique suffixes of them) to pixels, origin top-left, y down;
its format is in :mod:`vdusd.authoring.posing.targets`. ``--image-size`` overrides its
``image``, ``--skeleton`` its ``skeleton``. The work is done by
:func:`vdusd.authoring.posing.key_pose.author_key_pose`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pxr import Sdf, Usd, UsdGeom

from vdusd.atomic import check_output_path
from vdusd.commands.console import add_common, emit, parse_image_size, prim_at, warn_all
from vdusd.errors import VdError
from vdusd.schema.pose_variants import DEFAULT_VARIANT_SET
from vdusd.stage_io import open_stage


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "pose", help="pose a skeleton from 2D joint targets seen through a camera",
        description="Back-project 2D joint targets through a USD camera and solve inverse "
        "kinematics root-outwards (book Algorithm 3.1); write the key pose as a pose variant "
        "(skinned points) and a SkelAnimation.")
    p.add_argument("--stage", help="the character stage (UsdSkel Skeleton + bound Mesh; "
                   "default: the --into shot)")
    p.add_argument("--camera", required=True, help="UsdGeomCamera prim path in the stage")
    p.add_argument("--targets", required=True, help="TARGETS.json (joint -> pixel)")
    p.add_argument("--variant", required=True, help="pose variant name to write")
    p.add_argument("--image-size", metavar="WxH", help="image size in pixels (default: the "
                   "targets file's image width/height)")
    p.add_argument("--skeleton", help="Skeleton prim path (default: the only one)")
    p.add_argument("--mesh", action="append", help="Mesh prim path to write the variant on "
                   "(repeatable; default: every mesh bound to the skeleton)")
    p.add_argument("--time", type=float, help="time code of the camera (default: default time)")
    p.add_argument("--variant-set", default=DEFAULT_VARIANT_SET,
                   help=f"variant set (default {DEFAULT_VARIANT_SET})")
    p.add_argument("--no-limits", action="store_true", help="ignore the skeleton's "
                   "vd:reachCone joint limits")
    p.add_argument("--limits", metavar="LIMITS.json|humanoid", help="joint limits (reach "
                   "cones, twist, hinges; format in docs/posing.md) or the built-in humanoid "
                   "preset: used by the IK instead of the skeleton's, and written on the "
                   "Skeleton (VdReachConeAPI) with the pose")
    p.add_argument("-o", "--output", help="write the variant to this new layer (which "
                   "sublayers the stage) instead of into the stage file")
    p.add_argument("--into", metavar="SHOT.usda",
                   help="write the pose layer (-o, default SHOT's folder/pose_VARIANT.usda) "
                   "and add it to this shot's subLayers (below any bake; rewritten "
                   "atomically); --stage defaults to SHOT")
    add_common(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # the library is imported here, not at the top: building the parser imports every command
    from vdusd.authoring.layers import add_to_shot, check_into
    from vdusd.authoring.posing.key_pose import author_key_pose, find_skeleton
    from vdusd.authoring.posing.targets import read_targets_file

    into = check_into(args.into, output=args.output)
    if args.stage is None and into is None:
        raise VdError("give --stage CHARACTER.usda (or --into SHOT.usda)")
    if into is not None and args.output is None:
        args.output = str(into.parent / f"pose_{args.variant}.usda")
    stage_file = str(Path(args.stage or into).absolute())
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
    targets = read_targets_file(args.targets)
    size = parse_image_size(args.image_size) if args.image_size else targets.image_size
    if size is None:
        raise VdError("image size unknown: give --image-size WxH or image.width/height",
                      file=args.targets)
    skeleton = find_skeleton(stage, args.skeleton or targets.skeleton)
    camera = prim_at(stage, args.camera)
    if not camera or not camera.IsA(UsdGeom.Camera):
        raise VdError("no UsdGeom Camera here", file=stage_file, prim=args.camera)
    meshes = [prim_at(stage, m) for m in args.mesh] if args.mesh else None
    for m, prim in zip(args.mesh or [], meshes or [], strict=True):
        if not prim or not prim.IsA(UsdGeom.Mesh):
            raise VdError("no Mesh here (expected a mesh bound to the skeleton)",
                          file=stage_file, prim=m)
    if args.limits and args.no_limits:
        raise VdError("--limits and --no-limits exclude each other")
    given = _cli_limits(args.limits, stage, skeleton) if args.limits else None
    result = author_key_pose(skeleton, camera, targets, args.variant, image_size=size,
                             time=args.time, meshes=meshes, use_limits=not args.no_limits,
                             variant_set=args.variant_set, output=out_path,
                             limits=given.limits if given else None)
    if into is not None:
        add_to_shot(into, result.output)
    warn_all(result.warnings)
    pose = result.solution.pose
    summary = {
        "rms_px": pose.rms_px, "max_px": pose.max_px, "iterations": pose.iterations,
        "variant": result.variant, "variant_set": result.variant_set,
        "output": str(result.output), "skeleton": result.skeleton,
        "animation": result.animation, "meshes": result.meshes,
        "targets": len(pose.errors_px), "errors_px": pose.errors_px,
        "limits": len(result.solution.limits), "into": args.into,
        "pose_switch": result.pose_switch,
    }
    lines = [f"{name}: {err:.3f} px" for name, err in pose.errors_px.items()]
    if given is not None:
        summary["limits_preset"] = given.preset
        summary["limits_from_file"] = given.from_file
        if given.preset:
            lines.append(f"humanoid preset mapped {len(given.preset)} joint(s): " + ", ".join(
                f"{name.rsplit('/', 1)[-1]} ({part})" for name, part in given.preset.items()))
        lines.append(f"{len(given.limits)} joint limit(s) used and written on {result.skeleton}")
    lines.append(f"posed {len(pose.errors_px)} joint target(s): rms {pose.rms_px:.3f} px, "
                 f"max {pose.max_px:.3f} px, {pose.iterations} IK iterations")
    lines.append(f"wrote variant {result.variant!r} ({result.variant_set}) on "
                 f"{', '.join(result.meshes)} and {result.animation} to {result.output}")
    if result.pose_switch:
        lines.append(f"pose switch: select {args.variant_set} = {result.variant!r} on "
                     f"{', '.join(result.pose_switch)} to pose every mesh")
    emit(args, summary, lines)
    return 0


def _cli_limits(value: str, stage, skeleton):
    """The ResolvedLimits of ``--limits`` (a LIMITS.json or ``humanoid``) for `skeleton`, the
    preset told the stage's up axis in skeleton space."""
    import numpy as np

    from vdusd.authoring.posing.reach_cone import (
        HUMANOID_PRESET,
        read_limits_file,
        resolve_limits,
    )
    from vdusd.authoring.posing.skeleton import read_skeleton
    from vdusd.layer_metadata import stage_up_axis, up_vector

    spec = HUMANOID_PRESET if value == HUMANOID_PRESET else read_limits_file(value)
    skel = read_skeleton(stage, str(skeleton.GetPath()))
    to_world = np.array(UsdGeom.Xformable(skeleton).ComputeLocalToWorldTransform(
        Usd.TimeCode.Default()), dtype=np.float64)[:3, :3]
    up = np.asarray(up_vector(stage_up_axis(stage))) @ np.linalg.inv(to_world)
    return resolve_limits(spec, skel.parents, skel.rest_local, skel.joints, up=up)
