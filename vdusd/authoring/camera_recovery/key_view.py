"""Write a recovered sketch camera as a key view (book §3.4): a UsdGeomCamera a TD can look
through and a VdKeyView, in a layer of their own.

:func:`write_key_view` authors ``<view space>/KeyCameras/<name>`` (a UsdGeomCamera under a
Scope, :func:`vdusd.camera.matrix.define_usd_camera_from_matrix`) and the VdKeyView
``<view space>/<name>`` (direction, look-at, P, image size, projection token, sketch) on any
stage. :func:`write_key_view_layer` writes them into a new layer file that composes over the
character: the view space's ancestors are typeless ``def``s, so the character's prims keep
their types (a SkelRoot stays a SkelRoot) and transforms, and the key camera's frame is the
view space prim's world transform there; the layer's upAxis and metersPerUnit are the
character's. :func:`recover_key_view` recovers the camera from correspondences
(:func:`vdusd.authoring.camera_recovery.estimate.recover_camera`) and writes that layer — what
``vdusd recover-camera`` runs. See docs/camera-recovery.md.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from vdusd.atomic import check_output_path, export_layer
from vdusd.authoring.camera_recovery.correspondences import Correspondences
from vdusd.authoring.camera_recovery.estimate import CameraEstimate, CameraModel, get_model
from vdusd.authoring.camera_recovery.estimate import recover_camera as estimate_camera
from vdusd.authoring.viewspace import KEY_CAMERAS, define_key_view
from vdusd.camera.matrix import define_usd_camera_from_matrix
from vdusd.errors import VdError
from vdusd.layer_metadata import TIME_RANGE, copy_stage_metadata
from vdusd.layer_metadata import layer_stack_metadata as stack_metadata
from vdusd.schema import ViewSpace
from vdusd.schema.provenance import record_provenance

__all__ = [
    "DEFAULT_VIEW_SPACE",
    "KeyViewLayer",
    "character_frame",
    "layer_stack_metadata",
    "recover_key_view",
    "write_key_view",
    "write_key_view_layer",
]

DEFAULT_VIEW_SPACE = "/Character/ViewSpace"


def write_key_view(
    stage: Usd.Stage,
    view_space_path: str | Sdf.Path,
    name: str,
    estimate: CameraEstimate,
    image_size: tuple[int, int],
    *,
    points3d: np.ndarray | None = None,
    sketch: str | None = None,
    target: str | Sdf.Path | Sequence[str | Sdf.Path] | None = None,
    names: Sequence[str] | None = None,
    frame_xform: np.ndarray | None = None,
    clip_points: np.ndarray | None = None,
) -> tuple[Usd.Prim, UsdGeom.Camera]:
    """Write the recovered camera as ``<view space>/KeyCameras/<name>`` (a UsdGeomCamera under a
    UsdGeom.Scope; see vdusd.camera.matrix.define_usd_camera_from_matrix, `points3d` the frame
    points its clipping range and skew error are measured on) and a VdKeyView
    ``<view space>/<name>`` (direction, look-at, P, image size, projection token, `sketch`
    asset path) in the stage's edit target. Defines the VdViewSpace prim (with vd:target when
    `target` is given) if it does not exist. Provenance (model, RMS, distance, focal length,
    rejected points by their `names`) goes into the key view's customData
    ``vdusd:cameraRecovery``. Returns (key view prim, camera).

    The key camera is rigid and unscaled in the world: `frame_xform` is the view space frame's
    4×4 row-vector world transform (default: the view space prim's in `stage`; pass the
    character's when `stage` holds only this layer), which the camera's local transform
    compensates (a centimetre asset's scale 100 on its root does not reach the camera), and its
    clippingRange is in world units, from half the nearest to twice the farthest depth of
    `points3d` and `clip_points` (frame units, e.g. the corners of the character's bounding
    box). vd:cameraMatrix stays P in the view space frame."""
    vs_path = Sdf.Path(str(view_space_path))
    if not Sdf.Path.IsValidIdentifier(name):
        raise VdError(f"key view name {name!r} is not a valid prim name",
                      prim=str(vs_path))
    vs = stage.GetPrimAtPath(vs_path)
    if not vs:
        schema = ViewSpace.Define(stage, vs_path)
        if target:
            many = [target] if isinstance(target, (str, Sdf.Path)) else list(target)
            schema.CreateTargetRel().SetTargets([Sdf.Path(str(t)) for t in many])
    elif vs.GetTypeName() != "VdViewSpace":
        raise VdError(f"prim is a {vs.GetTypeName() or 'typeless prim'}, expected a VdViewSpace",
                      prim=str(vs_path))
    scope_path = vs_path.AppendChild(KEY_CAMERAS)
    if not stage.GetPrimAtPath(scope_path):
        UsdGeom.Scope.Define(stage, scope_path)
    cam_path = scope_path.AppendChild(name)
    if frame_xform is None:
        frame_xform = np.asarray(UsdGeom.XformCache().GetLocalToWorldTransform(
            stage.GetPrimAtPath(vs_path)), dtype=np.float64)
    cam = define_usd_camera_from_matrix(stage, str(cam_path), estimate.P, image_size,
                                        estimate.model.token, points=points3d,
                                        clip_points=clip_points, frame_xform=frame_xform)
    kv = define_key_view(stage, vs_path, name, direction=estimate.view_direction,
                         look_at=estimate.look_at, camera_path=cam_path,
                         camera_matrix=estimate.P, image_size=image_size,
                         projection=estimate.model.token, sketch=sketch)
    d = estimate.decomposition
    info = {"model": estimate.model.name, "rmsPx": estimate.rms_px,
            "flipped": estimate.flipped}
    if estimate.rms_px_11dof is not None:
        info["rmsPx11Dof"] = float(estimate.rms_px_11dof)
    if estimate.distance is not None:
        info["distance"] = float(estimate.distance)
    if d.focal_px is not None:
        info["focalPx"] = [float(f) for f in d.focal_px]
    if d.pixels_per_unit is not None:
        info["pixelsPerUnit"] = [float(f) for f in d.pixels_per_unit]
    if estimate.rejected:
        info["rejected"] = [str(names[i]) if names is not None else str(i)
                            for i in estimate.rejected]
    kv.SetCustomDataByKey("vdusd:cameraRecovery", info)
    return kv, cam


def layer_stack_metadata(stage: Usd.Stage, key: str):
    """The value of layer metadata `key` (upAxis, metersPerUnit) from the strongest layer of
    `stage`'s layer stack (session layer excluded) that authors it, else None. Stage metadata
    is only read from the root layer, so a root layer that sublayers the character would
    otherwise report USD's fallback rather than the character's value."""
    return stack_metadata(stage).get(key)


def character_frame(character: Usd.Stage, view_space_path: str | Sdf.Path
                    ) -> tuple[np.ndarray, np.ndarray | None]:
    """(F, corners): the world transform (4×4, row vectors) the view space at
    `view_space_path` has over `character` — that of its deepest prim existing there (the
    view space itself, else its nearest ancestor; identity at the root) — and the 8 corners,
    in that frame, of the world bounding box of that ancestor's subtree (the whole stage when
    none exists; default and render purposes, default time), or None when it is empty."""
    path = Sdf.Path(str(view_space_path))
    prim = None
    for p in [path, *reversed(path.GetParentPath().GetPrefixes())]:
        prim = character.GetPrimAtPath(p)
        if prim:
            break
    if not prim:
        prim = character.GetPseudoRoot()
    F = np.asarray(UsdGeom.XformCache().GetLocalToWorldTransform(prim), dtype=np.float64)
    root = prim if prim.GetPath() != path else (prim.GetParent() or prim)
    cache = UsdGeom.BBoxCache(Usd.TimeCode.Default(),
                              [UsdGeom.Tokens.default_, UsdGeom.Tokens.render],
                              useExtentsHint=True)
    box = cache.ComputeWorldBound(root).ComputeAlignedRange()
    if box.IsEmpty():
        return F, None
    lo, hi = np.array(box.GetMin()), np.array(box.GetMax())
    corners = np.array([[(hi if i & b else lo)[b.bit_length() - 1] for b in (1, 2, 4)]
                        for i in range(8)], dtype=np.float64)
    if not np.all(np.isfinite(corners)):
        return F, None
    inv = np.linalg.inv(F)
    return F, corners @ inv[:3, :3] + inv[3, :3]


@dataclass
class KeyViewLayer:
    """A key view written to a layer of its own, and what it holds.

    estimate: the recovered camera (P, RMS, decomposition, rejected points, ...).
    correspondences: the points it was recovered from. output: the layer file written.
    view_space / key_view / camera: prim paths of the VdViewSpace, the VdKeyView and the key
    UsdGeomCamera. image_size: (W, H) pixels. focal_length_mm / horizontal_aperture_mm: the
    written camera's focalLength and horizontalAperture (tenths of a scene unit, "mm"; None
    for the affine family, whose centre is at infinity). skew_error_px: largest pixel
    displacement caused by dropping P's skew in the USD camera (over the inlier points).
    target: the Mesh the view space targets, when known. warnings: the estimate's."""

    estimate: CameraEstimate
    correspondences: Correspondences
    output: Path
    view_space: str
    key_view: str
    camera: str
    image_size: tuple[int, int]
    focal_length_mm: float | None
    horizontal_aperture_mm: float
    skew_error_px: float
    target: str | None = None
    warnings: list[str] = field(default_factory=list)

    @property
    def rejected(self) -> list[tuple[int, str, float]]:
        """(index, name, reprojection error in pixels) of every point RANSAC rejected."""
        est, names = self.estimate, self.correspondences.names
        return [(i, names[i], float(est.residuals_px[i])) for i in est.rejected]


def write_key_view_layer(
    estimate: CameraEstimate,
    correspondences: Correspondences,
    out: str | os.PathLike[str],
    *,
    name: str,
    view_space_path: str | Sdf.Path = DEFAULT_VIEW_SPACE,
    character: Usd.Stage | None = None,
    provenance: Mapping[str, object] | None = None,
    comment: str = "",
    targets: Sequence[str] | None = None,
) -> KeyViewLayer:
    """Write `estimate` as key view `name` of the view space at `view_space_path` into a new
    layer file `out` (.usda/.usdc/.usd, atomically): no sublayers and no ``over``s; the view
    space's ancestors are typeless ``def``s; its vd:target is the correspondences' mesh, else
    the `character` stage's only Mesh; upAxis and metersPerUnit are the strongest ones the
    `character`'s layer stack authors, else Y and 1.0 (meters, the vdusd convention); the
    sketch is referenced relative to `out`. customLayerData ``vdusd`` holds the
    correspondence file's name, the model, the RMS and `provenance`."""
    out_path = check_output_path(out)
    if out_path.suffix not in (".usda", ".usdc", ".usd"):
        raise VdError("output must end in .usda, .usdc or .usd", file=str(out_path))
    vs_path = Sdf.Path(str(view_space_path))
    corr = correspondences
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    target = list(targets) if targets else corr.mesh_path
    meters = UsdGeom.LinearUnits.meters  # the vdusd convention when nothing says otherwise
    if character is not None:
        if target is None:
            meshes = [p for p in Usd.PrimRange(character.GetPseudoRoot()) if p.IsA(UsdGeom.Mesh)]
            target = str(meshes[0].GetPath()) if len(meshes) == 1 else None
        up = layer_stack_metadata(character, UsdGeom.Tokens.upAxis)
        if up in (UsdGeom.Tokens.y, UsdGeom.Tokens.z):
            UsdGeom.SetStageUpAxis(stage, up)
        mpu = layer_stack_metadata(character, UsdGeom.Tokens.metersPerUnit)
        if isinstance(mpu, (int, float)) and math.isfinite(mpu) and mpu > 0:
            meters = float(mpu)
    UsdGeom.SetStageMetersPerUnit(stage, meters)
    if character is not None:  # rates and time range too (item g), never USD's fallbacks
        copy_stage_metadata(character, stage.GetRootLayer(),
                            fields=("timeCodesPerSecond", "framesPerSecond", *TIME_RANGE),
                            fallbacks=False)
    for anc in reversed(vs_path.GetParentPath().GetPrefixes()):
        # typeless def, with or without a character: the layer always composes over a
        # character, whose layer gives the type (an Xform here would hide a SkelRoot)
        stage.DefinePrim(anc)
    sketch = None
    if corr.image_file is not None:
        sketch = Path(os.path.relpath(corr.image_file, out_path.parent)).as_posix()
    inliers = corr.points3d[estimate.inliers]
    frame, corners = (character_frame(character, vs_path) if character is not None
                      else (np.eye(4), None))
    kv, cam = write_key_view(stage, vs_path, name, estimate, corr.image_size,
                             points3d=inliers, sketch=sketch, target=target, names=corr.names,
                             frame_xform=frame, clip_points=corners)
    source = sketch or Path(os.path.relpath(corr.file, out_path.parent)).as_posix()
    record_provenance(kv, "sketch", source, detail=f"recover-camera, {estimate.model.name} "
                      f"model, RMS {estimate.rms_px:.3g} px")
    stage.SetDefaultPrim(stage.GetPrimAtPath(vs_path.GetPrefixes()[0]))
    stage.GetRootLayer().customLayerData = {
        "vdusd": {"correspondences": str(Path(corr.file).name), "model": estimate.model.name,
                  "rmsPx": estimate.rms_px, **dict(provenance or {})}}
    written = export_layer(stage.GetRootLayer(), out_path, comment=comment)
    focal = (float(cam.GetFocalLengthAttr().Get())
             if estimate.decomposition.focal_px is not None else None)
    made = cam.GetPrim().GetCustomDataByKey("vdusd:cameraFromMatrix")  # its parameters
    return KeyViewLayer(
        estimate=estimate, correspondences=corr, output=written, view_space=str(vs_path),
        key_view=str(kv.GetPath()), camera=str(cam.GetPath()), image_size=corr.image_size,
        focal_length_mm=focal, horizontal_aperture_mm=float(cam.GetHorizontalApertureAttr().Get()),
        skew_error_px=float(made["skewErrorPx"]),
        target=target if target is None or isinstance(target, str) else ",".join(target),
        warnings=list(estimate.warnings))


def recover_key_view(
    correspondences: Correspondences,
    out: str | os.PathLike[str],
    *,
    name: str,
    model: str | CameraModel = "projective",
    view_space_path: str | Sdf.Path = DEFAULT_VIEW_SPACE,
    character: Usd.Stage | None = None,
    pixels_per_unit: float | None = None,
    ransac: bool = False,
    ransac_threshold_px: float | None = None,
    principal_point: Sequence[float] | None = None,
    focal_px: float | None = None,
    provenance: Mapping[str, object] | None = None,
    comment: str = "",
    targets: Sequence[str] | None = None,
) -> KeyViewLayer:
    """Recover the camera of `correspondences` with `model` (orthographic scale:
    `pixels_per_unit`, else the file's ``image.pixels_per_unit``; pinhole / calibrated:
    `principal_point` (default the image centre) and calibrated's `focal_px`; optional RANSAC
    with `ransac_threshold_px`) and write it as key view `name` into the new layer `out` (see
    :func:`write_key_view_layer`). Nothing is written when the recovery fails (VdError)."""
    m = get_model(model) if isinstance(model, str) else model
    corr = correspondences
    scale = pixels_per_unit if pixels_per_unit is not None else corr.pixels_per_unit
    est = estimate_camera(corr.points3d, corr.pixels, m, image_size=corr.image_size,
                          scale=scale, ransac=ransac, ransac_threshold_px=ransac_threshold_px,
                          source=corr.file, names=corr.names, principal_point=principal_point,
                          focal_px=focal_px)
    return write_key_view_layer(est, corr, out, name=name, view_space_path=view_space_path,
                                character=character, provenance=provenance, comment=comment,
                                targets=targets)
