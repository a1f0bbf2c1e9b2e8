"""Author view spaces in a stage's current edit target: VdViewSpace, VdKeyView, VdPoseSample and
the key cameras a TD can look through.

Layout under a view space at ``/Character/ViewSpace`` (any path works)::

    /Character/ViewSpace               VdViewSpace (vd:target -> the Mesh)
    /Character/ViewSpace/Front         VdKeyView   (vd:camera -> KeyCameras/Front)
    /Character/ViewSpace/Front/S0      VdPoseSample (distance, focal, time, pose), sorted
    /Character/ViewSpace/KeyCameras    Scope
    /Character/ViewSpace/KeyCameras/Front     Camera of the key view's first sample
    /Character/ViewSpace/KeyCameras/Front_S1  Camera of another sample of that key view

Every function validates all of its input before it writes anything.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom

from vdusd.camera.projection import look_at_transform
from vdusd.errors import VdError
from vdusd.eval.data import BlendSettings
from vdusd.schema import (
    PROJECTIONS,
    KeyView,
    PoseSample,
    ViewDependentAPI,
    ViewSpace,
)
from vdusd.schema.pose_variants import DEFAULT_VARIANT_SET
from vdusd.schema.rules import check_blend_settings

KEY_CAMERAS = "KeyCameras"
DIRECTION_TOLERANCE_DEG = 0.5
"""Two samples whose directions differ by less than this angle (and whose look-at points differ by
less than 1e-6 of the view space's units) share one VdKeyView."""


def _where(stage: Usd.Stage) -> str:
    return stage.GetEditTarget().GetLayer().identifier


def unit_direction(direction: Sequence[float], *, file: str, prim: str) -> np.ndarray:
    """`direction` as a unit float64 3-vector; VdError when zero-length or not finite."""
    v = np.asarray(direction, dtype=np.float64).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise VdError(f"view direction {np.asarray(direction, dtype=float).tolist()} is not a "
                      "finite 3-vector",
                      file=file, prim=prim)
    n = float(np.linalg.norm(v))
    if n < 1e-12:
        raise VdError(f"view direction {v.tolist()} has zero length, expected a unit vector",
                      file=file, prim=prim)
    return v / n


def positive(value: float, what: str, *, file: str, prim: str) -> float:
    """`value` as a float; VdError unless finite and > 0."""
    x = float(value)
    if not np.isfinite(x) or x <= 0.0:
        raise VdError(f"{what} {value!r} must be finite and > 0", file=file, prim=prim)
    return x


def finite_point(p: Sequence[float], what: str, *, file: str, prim: str) -> np.ndarray:
    a = np.asarray(p, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise VdError(f"{what} {np.asarray(p).tolist()} is not a finite 3-vector",
                      file=file, prim=prim)
    return a


def look_at_matrix(center: np.ndarray, direction: np.ndarray,
                   up: Sequence[float] | None = None) -> Gf.Matrix4d:
    """Row-vector camera-to-frame transform of a camera at `center` looking along unit
    `direction` (its −Z axis), +Y as close to `up` (default +Y, or ±Z when looking along Y):
    :func:`vdusd.camera.projection.look_at_transform` (the package's one look-at rule) as a
    Gf.Matrix4d."""
    return Gf.Matrix4d(look_at_transform(center, direction, up).tolist())


def define_look_at_camera(stage: Usd.Stage, path: str | Sdf.Path, *, center: Sequence[float],
                          direction: Sequence[float], focal_length: float,
                          horizontal_aperture: float = 36.0, vertical_aperture: float = 24.0,
                          up: Sequence[float] | None = None,
                          clipping: tuple[float, float] | None = None) -> UsdGeom.Camera:
    """Define a perspective UsdGeom.Camera at `center` looking along `direction` (frame of the
    parent prim), with `focal_length` and apertures in UsdGeomCamera units (mm)."""
    cam = UsdGeom.Camera.Define(stage, Sdf.Path(str(path)))
    c = np.asarray(center, dtype=np.float64)
    xf = cam.MakeMatrixXform()
    xf.Set(look_at_matrix(c, np.asarray(direction, dtype=np.float64), up))
    cam.CreateFocalLengthAttr(float(focal_length))
    cam.CreateHorizontalApertureAttr(float(horizontal_aperture))
    cam.CreateVerticalApertureAttr(float(vertical_aperture))
    cam.CreateProjectionAttr(UsdGeom.Tokens.perspective)
    dist = float(np.linalg.norm(c)) or 1.0
    near, far = clipping if clipping else (max(dist * 1e-3, 1e-3), dist * 100.0)
    cam.CreateClippingRangeAttr(Gf.Vec2f(near, far))
    return cam


def define_view_space(stage: Usd.Stage, path: str | Sdf.Path, target: str | Sdf.Path, *,
                      settings: BlendSettings | None = None,
                      look_at: Sequence[float] | None = None,
                      variant_set: str = DEFAULT_VARIANT_SET) -> ViewSpace:
    """Define a VdViewSpace at `path` driving the Mesh at `target` (its vd:target), author its
    blending settings (VdError, nothing written, when they break vdusd.schema.rules) and apply
    VdViewDependentAPI to the mesh (naming `variant_set`)."""
    s = settings or BlendSettings()
    file, prim = _where(stage), str(path)
    mesh = stage.GetPrimAtPath(Sdf.Path(str(target)))
    if not mesh or not mesh.IsA(UsdGeom.Mesh):
        got = (mesh.GetTypeName() or "an untyped prim") if mesh else "no prim"
        raise VdError(f"vd:target {target} must be a Mesh, found {got}", file=file, prim=prim)
    check_blend_settings(s, file=file, prim=prim)  # the one rule set (vdusd.schema.rules)
    la = finite_point(look_at, "look-at point", file=file, prim=prim) if look_at is not None \
        else None

    vs = ViewSpace.Define(stage, path)
    vs.CreateTargetRel().SetTargets([Sdf.Path(str(target))])
    vs.CreateSelectionAttr(s.selection)
    vs.CreateMetricAttr(s.metric)
    vs.CreateThresholdAttr(float(s.threshold))
    vs.CreateMaxKeyViewsAttr(int(s.max_key_views))
    vs.CreateAlphaAttr(float(s.alpha))
    vs.CreateEpsilonAttr(float(s.epsilon))
    vs.CreateUseSamplingOrderAttr(bool(s.use_sampling_order))
    if la is not None:
        vs.CreateLookAtAttr(Gf.Vec3d(*la.tolist()))
    UsdGeom.Scope.Define(stage, vs.GetPath().AppendChild(KEY_CAMERAS))
    api = ViewDependentAPI.Apply(mesh)  # the mesh names no view space: vd:target points to it
    api.CreatePoseVariantSetAttr(variant_set)
    return vs


def define_key_view(stage: Usd.Stage, view_space_path: str | Sdf.Path, name: str, *,
                    direction: Sequence[float], look_at: Sequence[float],
                    camera_path: str | Sdf.Path | None = None,
                    camera_matrix: np.ndarray | None = None,
                    image_size: tuple[int, int] | None = None,
                    projection: str = "perspective",
                    sketch: str | None = None) -> Usd.Prim:
    """Define VdKeyView `name` under the view space: unit `direction` (normalised here; VdError
    when zero or not finite), `look_at`, optional key camera relationship, 3x4 pixel camera
    matrix with its image size, projection model token and sketch asset path."""
    file = _where(stage)
    path = Sdf.Path(str(view_space_path)).AppendChild(name)
    prim_s = str(path)
    if not Sdf.Path.IsValidIdentifier(name):
        raise VdError(f"key view name {name!r} is not a valid prim name", file=file, prim=prim_s)
    v = unit_direction(direction, file=file, prim=prim_s)
    la = finite_point(look_at, "look-at point", file=file, prim=prim_s)
    if projection not in PROJECTIONS:
        raise VdError(f"projection {projection!r} is not one of {PROJECTIONS}", file=file,
                      prim=prim_s)
    P = None
    if camera_matrix is not None:
        P = np.asarray(camera_matrix, dtype=np.float64).reshape(-1)
        if P.shape != (12,) or not np.all(np.isfinite(P)):
            raise VdError("camera matrix must be 12 finite numbers (3x4, row by row)",
                          file=file, prim=prim_s)
        if image_size is None:
            raise VdError("a camera matrix needs its image size (width, height) in pixels",
                          file=file, prim=prim_s)
    if image_size is not None:
        w, h = (int(x) for x in image_size)
        if w <= 0 or h <= 0:
            raise VdError(f"image size {image_size!r} must be positive", file=file, prim=prim_s)
    kv = KeyView.Define(stage, path)
    kv.CreateDirectionAttr(Gf.Vec3d(*v.tolist()))
    kv.CreateLookAtAttr(Gf.Vec3d(*la.tolist()))
    kv.CreateProjectionAttr(projection)
    if camera_path is not None:
        kv.CreateCameraRel().SetTargets([Sdf.Path(str(camera_path))])
    if P is not None:
        kv.CreateCameraMatrixAttr(P.tolist())
    if image_size is not None:
        kv.CreateImageSizeAttr(Gf.Vec2i(int(image_size[0]), int(image_size[1])))
    if sketch is not None:
        kv.CreateSketchAttr(Sdf.AssetPath(str(sketch)))
    return kv.GetPrim()


def _sample_tuple(s: PoseSample) -> tuple[float, float, float]:
    return (float(s.GetDistanceAttr().Get()), float(s.GetFocalLengthAttr().Get()),
            float(s.GetSamplingTimeAttr().Get()))


def add_pose_sample(stage: Usd.Stage, key_view_path: str | Sdf.Path, *, distance: float,
                    focal_length: float, pose: str, sampling_time: float = 0.0,
                    camera_path: str | Sdf.Path | None = None,
                    name: str | None = None) -> Usd.Prim:
    """Add a VdPoseSample (distance, focal length, sampling time, pose variant name) to the key
    view, keeping its samples ordered by (distance, focal length, sampling time).

    VdError (nothing written) when distance/focal are not finite and > 0, the sampling time is not
    finite, or a sample with the same (distance, focal length, sampling time) exists."""
    file = _where(stage)
    kv = KeyView.Get(stage, key_view_path)
    kvs = str(key_view_path)
    if not kv:
        raise VdError("no VdKeyView here to add a pose sample to", file=file, prim=kvs)
    d = positive(distance, "distance", file=file, prim=kvs)
    f = positive(focal_length, "focal length", file=file, prim=kvs)
    t = float(sampling_time)
    if not np.isfinite(t):
        raise VdError(f"sampling time {sampling_time!r} is not finite", file=file, prim=kvs)
    if not pose or not Sdf.Path.IsValidIdentifier(pose):
        raise VdError(f"pose variant name {pose!r} is not a valid identifier", file=file, prim=kvs)
    existing = kv.GetPoseSamples()
    for s in existing:
        if np.allclose(_sample_tuple(s), (d, f, t), rtol=0, atol=1e-9):
            raise VdError(f"a sample with distance {d}, focal length {f} and sampling time {t} "
                          f"already exists ({s.GetPath().name}); expected unique tuples",
                          file=file, prim=kvs)
    taken = {s.GetPath().name for s in existing}
    if name is None:
        i = len(existing)
        while f"S{i}" in taken:
            i += 1
        name = f"S{i}"
    elif name in taken or not Sdf.Path.IsValidIdentifier(name):
        raise VdError(f"sample name {name!r} is taken or invalid", file=file, prim=kvs)
    sp = PoseSample.Define(stage, kv.GetPath().AppendChild(name))
    sp.CreateDistanceAttr(d)
    sp.CreateFocalLengthAttr(f)
    sp.CreateSamplingTimeAttr(t)
    sp.CreatePoseAttr(pose)
    if camera_path is not None:
        sp.CreateCameraRel().SetTargets([Sdf.Path(str(camera_path))])
    ordered = sorted(kv.GetPoseSamples(), key=_sample_tuple)
    order = [s.GetPath().name for s in ordered]
    if order != [s.GetPath().name for s in kv.GetPoseSamples()]:
        kv.GetPrim().SetChildrenReorder(order)
    return sp.GetPrim()


def find_key_view(stage: Usd.Stage, view_space_path: str | Sdf.Path, direction: np.ndarray,
                  look_at: np.ndarray, tolerance_deg: float = DIRECTION_TOLERANCE_DEG,
                  ) -> KeyView | None:
    """The key view of the view space whose direction is within `tolerance_deg` of `direction`
    and whose look-at point equals `look_at` (to 1e-6), else None."""
    vs = ViewSpace.Get(stage, view_space_path)
    cos_tol = np.cos(np.radians(tolerance_deg))
    best, best_cos = None, cos_tol
    for kv in vs.GetKeyViews() if vs else []:
        dv = np.asarray(kv.GetDirectionAttr().Get(), dtype=np.float64)
        la = kv.ComputeLookAt()  # unset: the view space's
        c = float(np.dot(dv / np.linalg.norm(dv), direction))
        if c >= best_cos and np.allclose(np.asarray(la), look_at, atol=1e-6):
            best, best_cos = kv, c
    return best
