"""VdCameraPath ↔ UsdGeomCamera: a path P(v, d, t) on a view space, from or to any camera.

A VdCameraPath stores, per time code and in the view space frame, the unit view direction v, the
look-at point l, the distance d (the camera centre is l − d·v), the focal length and the sampling
time. Read from a camera, d is the distance from the camera centre to the view space's reference
look-at point and l = C + d·v (see vdusd.eval.blend), and the focal length is the camera's
equivalent focal length on USD's default 20.955 mm film back (a path has no film back of its
own; vdusd.eval.tuples), so the path blends as the camera does. Converted back to a camera, the
focal length goes onto the new camera's aperture with the same angle of view, and the camera is
placed at l − d·v looking along v with +Y as up: a path carries no roll, so a rolled camera comes
back unrolled (its centre, direction and focal length are reproduced); the path's sampling time
goes to the camera's ``vd:samplingTime`` (VdSamplingTimeAPI), which the evaluator reads.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom

from vdusd.authoring.viewspace import look_at_matrix
from vdusd.errors import VdError
from vdusd.eval.camera_sampling import resolve_camera, sample_camera
from vdusd.eval.query import ViewSpaceQuery
from vdusd.eval.tuples import DEFAULT_HORIZONTAL_APERTURE
from vdusd.schema import CameraPath, SamplingTimeAPI


def camera_path_from_camera(stage: Usd.Stage, camera: str | Sdf.Path,
                            view_space: str | Sdf.Path, path: str | Sdf.Path,
                            times: Iterable[float]) -> CameraPath:
    """Define a VdCameraPath at `path` sampling `camera` at `times` relative to `view_space`."""
    cam_prim = resolve_camera(stage, camera)
    q = ViewSpaceQuery(stage.GetPrimAtPath(Sdf.Path(str(view_space))), mesh_descendants=True)
    tlist = [float(t) for t in times]
    s = sample_camera(cam_prim, q.prim, tlist)
    d = np.linalg.norm(q.data.reference_look_at - s.centers, axis=1)
    if np.any(d <= 0):
        raise VdError(f"camera at the look-at point at time {tlist[int(np.argmin(d))]:g}",
                      prim=str(camera))
    look = s.centers + d[:, None] * s.directions
    cp = CameraPath.Define(stage, path)
    cp.CreateViewSpaceRel().SetTargets([q.prim.GetPath()])
    attrs = (cp.CreateDirectionAttr(), cp.CreateLookAtAttr(), cp.CreateDistanceAttr(),
             cp.CreateFocalLengthAttr(), cp.CreateSamplingTimeAttr())
    for i, t in enumerate(tlist):
        tc = Usd.TimeCode(t)
        attrs[0].Set(Gf.Vec3d(*s.directions[i].tolist()), tc)
        attrs[1].Set(Gf.Vec3d(*look[i].tolist()), tc)
        attrs[2].Set(float(d[i]), tc)
        attrs[3].Set(float(s.equivalent_focals[i]), tc)  # a path's film back is USD's default
        attrs[4].Set(float(s.sampling_times[i]), tc)
    return cp


def camera_from_camera_path(stage: Usd.Stage, path: str | Sdf.Path, camera: str | Sdf.Path,
                            times: Iterable[float] | None = None,
                            horizontal_aperture: float = 36.0,
                            vertical_aperture: float = 24.0) -> UsdGeom.Camera:
    """Define an animated UsdGeom.Camera at `camera` following the VdCameraPath at `path` (at
    its own time samples unless `times` is given), in world space: at each time the view space
    frame's world transform and the camera's parent transform are accounted for."""
    cp = CameraPath.Get(stage, path)
    if not cp:
        raise VdError("expected a VdCameraPath", file=stage.GetRootLayer().identifier,
                      prim=str(path))
    targets = cp.GetViewSpaceRel().GetForwardedTargets()
    if not targets or not stage.GetPrimAtPath(targets[0]):
        raise VdError("vd:viewSpace must target a VdViewSpace", prim=str(path))
    frame_prim = stage.GetPrimAtPath(targets[0])
    if times is None:
        found: set[float] = set()
        for a in (cp.GetDirectionAttr(), cp.GetLookAtAttr(), cp.GetDistanceAttr(),
                  cp.GetFocalLengthAttr()):
            found.update(a.GetTimeSamples())
        times = sorted(found)
    tlist = [float(t) for t in times]
    s = sample_camera(cp.GetPrim(), frame_prim, tlist or [Usd.TimeCode.Default()])
    cam = UsdGeom.Camera.Define(stage, Sdf.Path(str(camera)))
    cam.CreateHorizontalApertureAttr(float(horizontal_aperture))
    cam.CreateVerticalApertureAttr(float(vertical_aperture))
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.01, 1000.0))
    op = cam.MakeMatrixXform()
    st_attr = SamplingTimeAPI.Apply(cam.GetPrim()).CreateSamplingTimeAttr()
    parent = cam.GetPrim().GetParent()
    cache = UsdGeom.XformCache()
    for i, t in enumerate(tlist or [None]):
        tc = Usd.TimeCode(t) if t is not None else Usd.TimeCode.Default()
        cache.SetTime(tc)
        frame = np.asarray(cache.GetLocalToWorldTransform(frame_prim))
        par = np.asarray(cache.GetLocalToWorldTransform(parent)) if parent and \
            not parent.IsPseudoRoot() else np.eye(4)
        local_in_frame = np.asarray(look_at_matrix(s.centers[i], s.directions[i]))
        m = local_in_frame @ frame @ np.linalg.inv(par)
        op.Set(Gf.Matrix4d(m.tolist()), tc)
        cam.GetFocalLengthAttr().Set(float(s.equivalent_focals[i] * horizontal_aperture
                                           / DEFAULT_HORIZONTAL_APERTURE), tc)
        st_attr.Set(float(s.sampling_times[i]), tc)
    return cam
