"""Augmenting a view space (book §2.3, §3.6.2): a new pose sample (distance, focal length,
sampling time, pose variant) on a key view, written as a layer of its own to compose above the
view space layer — nothing else of the shot changes. What ``vdusd add-sample`` runs.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from vdusd.atomic import check_output_path, export_layer
from vdusd.authoring.viewspace import add_pose_sample
from vdusd.errors import VdError
from vdusd.eval.camera_sampling import resolve_camera, sample_camera
from vdusd.layer_metadata import copy_stage_metadata
from vdusd.schema import CameraPath, KeyView, ViewSpace
from vdusd.schema.query import resolve_targets

__all__ = ["AddedSample", "add_sample_layer"]


@dataclass(frozen=True)
class AddedSample:
    """The pose sample :func:`add_sample_layer` wrote.

    output: the layer file. sample: the VdPoseSample prim path. key_view: its VdKeyView.
    distance (scene units, camera centre to the key view's look-at), focal_length (mm),
    sampling_time and pose (the variant name) as written. camera: the camera the sample
    relates to, or None."""

    output: Path
    sample: str
    key_view: str
    distance: float
    focal_length: float
    sampling_time: float
    pose: str
    camera: str | None


def _as_prim(obj) -> Usd.Prim:
    return obj if isinstance(obj, Usd.Prim) else obj.GetPrim()


def add_sample_layer(
    key_view: KeyView | Usd.Prim,
    pose: str,
    out: str | os.PathLike[str],
    *,
    camera: Usd.Prim | UsdGeom.Camera | CameraPath | None = None,
    distance: float | None = None,
    focal_length: float | None = None,
    sampling_time: float = 0.0,
    time: Usd.TimeCode | float | None = None,
    comment: str = "",
) -> AddedSample:
    """Add a VdPoseSample of pose variant `pose` to `key_view` and write the new opinions (and
    only them) to the layer `out`, to put above the view space layer in the shot's subLayers.

    The distance and focal length are `distance` and `focal_length` when given; the missing
    ones are measured on `camera` at `time` (default time code when None) — a UsdGeomCamera or
    VdCameraPath, by default the key view's ``vd:camera`` — in the view space's frame: the
    distance from the camera centre to the key view's look-at, the focal length in mm. The
    sample relates to `camera` (or to the key view's camera it was measured on).

    VdError (nothing written) when `key_view` is not a VdKeyView under a VdViewSpace, the view
    space's vd:target is not a Mesh, `pose` is not a variant of the mesh's pose variant set,
    no camera is given or found while a value is missing, or the sample's tuple is taken."""
    out_path = check_output_path(out)
    kv_prim = _as_prim(key_view)
    kv = KeyView(kv_prim)
    if not kv:
        raise VdError("expected a VdKeyView",
                      prim=str(kv_prim.GetPath()) if kv_prim else None)
    stage = kv_prim.GetStage()
    check_output_path(out_path, stage=stage)  # never a layer the key view's stage uses
    file = stage.GetRootLayer().identifier
    kv_path = str(kv_prim.GetPath())
    vs = ViewSpace(kv_prim.GetParent())
    if not vs:
        raise VdError("the key view is not a child of a VdViewSpace", file=file, prim=kv_path)
    found = resolve_targets(vs)
    if found.problems or not found.targets:
        what = found.problems[0].message if found.problems else "vd:target names no Mesh"
        raise VdError(f"the view space's vd:target is not a Mesh ({what}); set it with "
                      "`vdusd recover-camera --target MESH` (or `vdusd init --target MESH`)",
                      file=file, prim=str(vs.GetPath()))
    for target in found.targets:
        names = target.variant_names
        if pose not in names:
            raise VdError(f"pose variant {pose!r} does not exist in {target.variant_set!r} "
                          f"(has: {', '.join(names) or 'none'})", file=file,
                          prim=str(target.path))
    cam_path = None
    if camera is not None:
        cam_prim = _as_prim(camera)
        if not cam_prim or cam_prim.GetStage() != stage:
            raise VdError("the camera is not a prim of the key view's stage", file=file,
                          prim=str(cam_prim.GetPath()) if cam_prim else None)
        cam_path = str(cam_prim.GetPath())
    if distance is None or focal_length is None:
        if cam_path is None:
            cams = kv.GetCameraRel().GetForwardedTargets()
            if not cams:
                raise VdError("no camera given and the key view has no vd:camera: give the "
                              "distance and the focal length", file=file, prim=kv_path)
            cam_path = str(cams[0])
        cam = resolve_camera(stage, cam_path)
        t = Usd.TimeCode.Default() if time is None else (
            time if isinstance(time, Usd.TimeCode) else Usd.TimeCode(time))
        s = sample_camera(cam, vs.GetPrim(), [t])
        look = np.asarray(kv.ComputeLookAt(), dtype=np.float64)
        if distance is None:
            distance = float(np.linalg.norm(look - s.centers[0]))
        if focal_length is None:
            focal_length = float(s.focals[0])
    layer = Sdf.Layer.CreateAnonymous(".usda")
    root = Sdf.Layer.CreateAnonymous(".usda")
    root.subLayerPaths = [layer.identifier, stage.GetRootLayer().identifier]
    composed = Usd.Stage.Open(root)
    with Usd.EditContext(composed, Usd.EditTarget(layer)):
        sp = add_pose_sample(composed, kv_path, distance=distance, focal_length=focal_length,
                             pose=pose, sampling_time=sampling_time, camera_path=cam_path)
    sample = str(sp.GetPath())
    copy_stage_metadata(stage, layer)  # the shot's upAxis, units, rates and range (item g)
    if stage.GetDefaultPrim():
        layer.defaultPrim = stage.GetDefaultPrim().GetName()
    written = export_layer(layer, out_path, comment=comment, stage=stage)
    return AddedSample(written, sample, kv_path, float(distance), float(focal_length),
                       float(sampling_time), pose, cam_path)
