"""A key pose from a sketch's joint targets, on a USD character (book §3.5.2, Algorithm 3.1).

The Python entry points behind ``vdusd pose``, shaped like UsdSkel's utilities: they take the
Skeleton and the camera as prims (or schema objects), not paths.

* :func:`solve_key_pose` — read the Skeleton, its reach-cone joint limits and the camera at a
  time code; back-project the targets and solve the IK root-outwards
  (:func:`vdusd.authoring.posing.view_pose.pose_from_targets`). Nothing is written; the result
  carries the warnings about what would make the pose look wrong or be hidden in a DCC.
* :func:`write_key_pose` — write the solved pose as pose variant ``variant`` (skinned points on
  every bound mesh) and a SkelAnimation (:func:`vdusd.authoring.posing.view_pose.write_pose`),
  either into the stage's root layer (saved to its file) or into a new layer that sublayers
  the stage.
* :func:`author_key_pose` — both.

Positions are in the skeleton's space (UsdSkel "skeleton space"); the camera matrix ``P`` maps
that space to pixels (origin top-left, y down) of a W×H image.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike
from pxr import Sdf, Usd, UsdGeom, UsdSkel

from vdusd.atomic import check_output_path, export_layer
from vdusd.authoring.pose_switch import author_pose_switch
from vdusd.authoring.posing.reach_cone import (
    JointLimit,
    read_joint_limits,
    write_joint_limits,
)
from vdusd.authoring.posing.skeleton import Skeleton, read_skeleton
from vdusd.authoring.posing.targets import JointTargets, resolve_targets
from vdusd.authoring.posing.view_pose import (
    PoseResult,
    PosingSettings,
    bound_meshes,
    pose_from_targets,
    write_pose,
)
from vdusd.camera.matrix import camera_matrix_from_usd
from vdusd.errors import VdError
from vdusd.layer_metadata import copy_stage_metadata
from vdusd.schema.pose_variants import DEFAULT_VARIANT_SET
from vdusd.schema.query import resolve_targets as schema_targets
from vdusd.schema.skinning import bindings_restored

__all__ = [
    "KeyPoseResult",
    "KeyPoseSolution",
    "author_key_pose",
    "find_skeleton",
    "solve_key_pose",
    "write_key_pose",
]


def _stage_file(stage: Usd.Stage) -> str:
    layer = stage.GetRootLayer()
    return layer.realPath or layer.identifier


def _as_prim(obj) -> Usd.Prim:
    """The Usd.Prim of a prim or of a schema object (UsdSkel.Skeleton, UsdGeom.Camera, ...)."""
    return obj if isinstance(obj, Usd.Prim) else obj.GetPrim()


def find_skeleton(stage: Usd.Stage, path: str | Sdf.Path | None = None) -> Usd.Prim:
    """The UsdSkel Skeleton prim at `path`, or the stage's only Skeleton when `path` is None;
    VdError naming the stage otherwise (no Skeleton there, none or several in the stage)."""
    file = _stage_file(stage)
    if path:
        text = str(path)
        prim = stage.GetPrimAtPath(Sdf.Path(text)) if Sdf.Path.IsValidPathString(text) \
            else None
        if not prim or not prim.IsA(UsdSkel.Skeleton):
            raise VdError("no UsdSkel Skeleton here", file=file, prim=text)
        return prim
    found = [p for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton)]
    if len(found) != 1:
        raise VdError(f"found {len(found)} Skeleton prims; name one with --skeleton", file=file)
    return found[0]


@dataclass
class KeyPoseSolution:
    """A key pose solved for a Skeleton seen through a camera (nothing written yet).

    skeleton_prim: the UsdSkel Skeleton prim. skeleton: its joints, rest and bind pose.
    meshes: paths of the meshes the pose variant goes to. camera_matrix: P (3×4), skeleton
    space → pixels. targets: joint index → target pixel (2,). limits: the joint limits used
    (joint path → JointLimit; empty when ignored or none are authored). pose: the solved pose
    (local transforms, per-target pixel errors, IK iterations). variant_set: the pose variant
    set. warnings: one line each about what would make the written pose look wrong or be
    hidden where it is displayed. write_limits: the limits were given by the caller (not read
    from the Skeleton), so :func:`write_key_pose` stores them on the Skeleton too."""

    skeleton_prim: Usd.Prim
    skeleton: Skeleton
    meshes: list[str]
    camera_matrix: np.ndarray
    targets: dict[int, np.ndarray]
    limits: dict[str, JointLimit]
    pose: PoseResult
    variant_set: str = DEFAULT_VARIANT_SET
    warnings: list[str] = field(default_factory=list)
    write_limits: bool = False


@dataclass
class KeyPoseResult:
    """What :func:`write_key_pose` wrote.

    solution: the solved pose (pixel errors in ``solution.pose``). variant / variant_set: the
    pose variant written. skeleton: the Skeleton prim path. animation: the SkelAnimation prim
    path holding the pose. meshes: the mesh prim paths given the variant. output: the file
    written (the stage's root layer file, or the new layer). warnings: the solution's, and
    why no pose switch was written. pose_switch: the prims whose pose switch
    (:mod:`vdusd.authoring.pose_switch`) got the variant in the same layer."""

    solution: KeyPoseSolution
    variant: str
    variant_set: str
    skeleton: str
    animation: str
    meshes: list[str]
    output: Path
    warnings: list[str] = field(default_factory=list)
    pose_switch: list[str] = field(default_factory=list)


def _add_to_pose_switch(stage: Usd.Stage, layer: Sdf.Layer, variant: str,
                        meshes: Sequence[str]) -> tuple[list[str], list[str]]:
    """Author `variant` into the pose switch of every view space in `stage` that drives one of
    `meshes`, in `layer` (which `stage` composes, holding the new variant), when every mesh the
    view space drives has that variant. Returns (switch prim paths, warnings)."""
    posed = {Sdf.Path(m) for m in meshes}
    roots: list[str] = []
    warnings: list[str] = []
    for prim in stage.Traverse():
        if prim.GetTypeName() != "VdViewSpace":
            continue
        driven = {t.path for t in schema_targets(prim, mesh_descendants=True).targets}
        if not driven & posed:
            continue
        try:
            root, _ = author_pose_switch(prim, layer, only=[variant])
        except VdError as exc:
            warnings.append(f"no pose switch for {prim.GetPath()}: {exc}")
            continue
        roots.append(str(root))
    return roots, warnings


def _pose_warnings(stage: Usd.Stage, skeleton: Skeleton, skel_prim: Usd.Prim,
                   meshes: list[str], P: np.ndarray, local: np.ndarray,
                   targets: Mapping[int, object], variant_set: str) -> list[str]:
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
        for spec in attr.GetPropertyStack(Usd.TimeCode.Default()):  # strongest first
            if "{" in str(spec.path):
                break  # a variant opinion is stronger (e.g. a referenced character)
            if spec.HasDefaultValue():
                out.append(f"{mp}.points is authored outside the {variant_set!r} variant set "
                           f"in {spec.layer.identifier}: a local opinion hides every pose "
                           "variant (put the base pose in a 'rest' variant)")
                break
    return out


def solve_key_pose(
    skeleton: UsdSkel.Skeleton | Usd.Prim,
    camera: UsdGeom.Camera | Usd.Prim,
    targets: JointTargets | Mapping[str | int, ArrayLike],
    *,
    image_size: tuple[int, int] | None = None,
    time: Usd.TimeCode | float | None = None,
    meshes: Sequence[Usd.Prim | UsdGeom.Mesh] | None = None,
    use_limits: bool = True,
    variant_set: str = DEFAULT_VARIANT_SET,
    settings: PosingSettings | None = None,
    limits: Mapping[str, JointLimit] | None = None,
) -> KeyPoseSolution:
    """Pose `skeleton` so that `camera` (at `time`, default the default time code) sees its
    joints at `targets` — a :class:`~vdusd.authoring.posing.targets.JointTargets` or a mapping
    of joint path, unique path suffix or index → pixel [x, y] — on a W×H `image_size` (default:
    the targets file's). The Skeleton's ``vd:reachCone`` limits are enforced unless
    `use_limits` is false; `limits` (joint path → JointLimit, e.g. from
    :func:`vdusd.authoring.posing.reach_cone.resolve_limits`) replaces them, and is then
    written on the Skeleton with the pose. `meshes`: the meshes the pose is for (default:
    every mesh bound to the skeleton). Nothing is written; see :func:`write_key_pose`.

    Raises VdError (naming the stage or the targets file) when the image size is unknown, a
    prim is not a Skeleton/Camera/Mesh, a target names no joint or no mesh is bound."""
    skel_prim = _as_prim(skeleton)
    if not skel_prim or not skel_prim.IsA(UsdSkel.Skeleton):
        raise VdError("expected a UsdSkel Skeleton prim",
                      prim=str(skel_prim.GetPath()) if skel_prim else None)
    stage = skel_prim.GetStage()
    file = _stage_file(stage)
    skel_path = str(skel_prim.GetPath())
    tfile = targets.file if isinstance(targets, JointTargets) else None
    if isinstance(targets, JointTargets):
        size = image_size or targets.image_size
        raw = targets.targets
    else:
        size, raw = image_size, targets
    if size is None:
        raise VdError("image size unknown: pass image_size (W, H) or give image.width/height "
                      "in the targets file", file=tfile)
    skel = read_skeleton(stage, skel_path)
    cam_prim = _as_prim(camera)
    if not cam_prim or not cam_prim.IsA(UsdGeom.Camera):
        raise VdError("no UsdGeom Camera here", file=file,
                      prim=str(cam_prim.GetPath()) if cam_prim else None)
    resolved = resolve_targets(skel.joints, raw, file=tfile)
    tc = Usd.TimeCode.Default() if time is None else (
        time if isinstance(time, Usd.TimeCode) else Usd.TimeCode(time))
    frame = np.array(UsdGeom.XformCache(tc).GetLocalToWorldTransform(skel_prim),
                     dtype=np.float64).reshape(4, 4)
    P = camera_matrix_from_usd(cam_prim, tc, size, frame_xform=frame)
    given = limits is not None and use_limits
    if limits is not None:
        unknown = [k for k in limits if k not in skel.joints]
        if unknown:
            raise VdError(f"joint limit for {unknown[0]!r}, which is not in the skeleton's "
                          "joints", file=file, prim=skel_path)
        limits = dict(limits) if use_limits else {}
    else:
        limits = read_joint_limits(skel_prim) if use_limits else {}
    if meshes is None:
        mesh_paths = bound_meshes(stage, skel_path)
    else:
        mesh_paths = []
        for m in meshes:
            mp = _as_prim(m)
            if not mp or not mp.IsA(UsdGeom.Mesh):
                raise VdError("expected a Mesh to write the pose variant on", file=file,
                              prim=str(mp.GetPath()) if mp else None)
            mesh_paths.append(str(mp.GetPath()))
    if not mesh_paths:
        raise VdError("no mesh is bound to the skeleton", file=file, prim=skel_path)
    if all(skel.parents[j] < 0 for j in resolved):
        raise VdError("every target is on the root joint, which IK does not move (it has no "
                      "translation); give targets on other joints", file=tfile)
    pose = pose_from_targets(skel, P, resolved, limits=limits, settings=settings)
    warnings = _pose_warnings(stage, skel, skel_prim, mesh_paths, P, pose.local, resolved,
                              variant_set)
    return KeyPoseSolution(skel_prim, skel, mesh_paths, P, resolved, limits, pose, variant_set,
                           warnings, write_limits=given)


def _copy_stage_metadata(stage: Usd.Stage, layer: Sdf.Layer) -> None:
    """Give a new pose layer the input stage's upAxis, metersPerUnit, defaultPrim, time range
    and rates, so it opens (and validates) like the stage it sublayers."""
    copy_stage_metadata(stage, layer)
    if stage.GetDefaultPrim():
        layer.defaultPrim = stage.GetDefaultPrim().GetName()


def write_key_pose(solution: KeyPoseSolution, variant: str, *,
                   output: str | os.PathLike[str] | None = None) -> KeyPoseResult:
    """Write `solution` as pose variant `variant` of its variant set on its meshes and as a
    SkelAnimation (see :func:`vdusd.authoring.posing.view_pose.write_pose`), with the joint
    limits the caller gave (``solution.write_limits``) as VdReachConeAPI on the Skeleton in the
    same layer (replacing the Skeleton's earlier limits where that layer is stronger).

    output None: into the stage's root layer, saved (atomically) to its file. Otherwise a new
    layer `output` (.usd/.usda/.usdc, not the stage's file) that sublayers the stage's root
    layer file by a relative path and carries its upAxis, metersPerUnit, defaultPrim, time
    range and rates; the stage is not changed. Raises VdError on a bad variant name, output
    path or a stage with no file."""
    stage = solution.skeleton_prim.GetStage()
    root = stage.GetRootLayer()
    skel_path = str(solution.skeleton_prim.GetPath())
    if root.anonymous or not root.realPath:
        raise VdError("the stage has no file to write the pose into or to sublayer (expected a "
                      "stage opened from disk)", file=root.identifier)
    stage_file = root.realPath
    if output is None:
        with Usd.EditContext(stage, root):
            info = write_pose(stage, skel_path, variant, solution.pose.local,
                              mesh_paths=solution.meshes, variant_set=solution.variant_set)
            if solution.write_limits:
                write_joint_limits(stage.GetPrimAtPath(skel_path), solution.limits)
        switch, notes = _add_to_pose_switch(stage, root, variant, list(info.meshes))
        written = export_layer(root, stage_file)
    else:
        out_path = check_output_path(output, stage=stage)
        if out_path.suffix not in (".usd", ".usda", ".usdc"):
            raise VdError("the pose layer must end in .usd, .usda or .usdc", file=str(out_path))
        if out_path == Path(stage_file).absolute():
            raise VdError("the pose layer would overwrite the stage it sublayers (write into "
                          "the stage with no output instead)", file=str(out_path))
        layer = Sdf.Layer.CreateAnonymous(".usda")
        layer.subLayerPaths.append(stage_file)
        if stage.GetDefaultPrim():  # the pose switch goes on the defaultPrim, as init's
            layer.defaultPrim = stage.GetDefaultPrim().GetName()
        out_stage = Usd.Stage.Open(layer)
        with bindings_restored(out_stage):
            info = write_pose(out_stage, skel_path, variant, solution.pose.local,
                              mesh_paths=solution.meshes, variant_set=solution.variant_set)
            if solution.write_limits:
                write_joint_limits(out_stage.GetPrimAtPath(skel_path), solution.limits)
        switch, notes = _add_to_pose_switch(out_stage, layer, variant, list(info.meshes))
        del out_stage  # no recomposition while the sublayer path becomes relative
        final = Sdf.Layer.CreateAnonymous(".usda")
        final.TransferContent(layer)
        rel = os.path.relpath(stage_file, out_path.parent)
        final.subLayerPaths.clear()
        final.subLayerPaths.append(Path(rel).as_posix())
        _copy_stage_metadata(stage, final)
        written = export_layer(final, out_path, comment="vdusd pose", stage=stage)
    return KeyPoseResult(solution, variant, solution.variant_set, skel_path, info.animation,
                         list(info.meshes), written, [*solution.warnings, *notes], switch)


def author_key_pose(
    skeleton: UsdSkel.Skeleton | Usd.Prim,
    camera: UsdGeom.Camera | Usd.Prim,
    targets: JointTargets | Mapping[str | int, ArrayLike],
    variant: str,
    *,
    image_size: tuple[int, int] | None = None,
    time: Usd.TimeCode | float | None = None,
    meshes: Sequence[Usd.Prim | UsdGeom.Mesh] | None = None,
    use_limits: bool = True,
    variant_set: str = DEFAULT_VARIANT_SET,
    output: str | os.PathLike[str] | None = None,
    settings: PosingSettings | None = None,
    limits: Mapping[str, JointLimit] | None = None,
) -> KeyPoseResult:
    """:func:`solve_key_pose` then :func:`write_key_pose`: pose `skeleton` so that `camera`
    sees its joints at `targets`, and write the pose as variant `variant` (into the stage's
    file, or into the new layer `output`). What ``vdusd pose`` runs."""
    prim = skeleton if isinstance(skeleton, Usd.Prim) else skeleton.GetPrim()
    # a bake (or a selected pose variant) in the shot blocks skel:skeleton: pose the asset's
    # binding (vdusd.schema.skinning.bindings_restored)
    with bindings_restored(prim.GetStage()) if prim else nullcontext():
        solution = solve_key_pose(skeleton, camera, targets, image_size=image_size, time=time,
                                  meshes=meshes, use_limits=use_limits,
                                  variant_set=variant_set, settings=settings, limits=limits)
        return write_key_pose(solution, variant, output=output)
