"""Cameras as tracks of camera states in one frame, read from and written to USD.

A :class:`CameraTrack` holds, per time code, a camera's rotation (a column-vector matrix whose
columns are the USD camera's x, y and z axes; the camera looks along −z), its centre, focal
length, film back and clipping range, all in one frame: a view space's frame (the prim's world
transform at each time, as the bake samples cameras) or world coordinates (the pseudo-root).
Reading keeps a camera's roll and every animated ancestor; writing authors one
``xformOp:transform`` per time code that reproduces the track through the new camera's parent
and the frame's own animation.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom

from vdusd.camera.projection import look_at_transform
from vdusd.errors import VdError
from vdusd.eval.camera_sampling import SAMPLING_TIME_ATTR, sample_camera, xform_time_samples
from vdusd.eval.tuples import DEFAULT_HORIZONTAL_APERTURE

UP_VECTORS = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


@dataclass(frozen=True)
class CameraTrack:
    """Camera states at F time codes in one frame.

    times (F,) time codes; rotations (F, 3, 3) column-vector camera-to-frame rotations;
    centers (F, 3) in frame units; focals (F,) in UsdGeomCamera focalLength units on the
    horizontal apertures (F,) (vertical apertures (F,)); clipping (near, far) in frame units."""

    camera: str
    times: np.ndarray
    rotations: np.ndarray
    centers: np.ndarray
    focals: np.ndarray
    h_apertures: np.ndarray
    v_apertures: np.ndarray
    clipping: tuple[float, float] = (0.01, 1000.0)

    def __len__(self) -> int:
        return len(self.times)

    @property
    def directions(self) -> np.ndarray:
        """(F, 3) unit view directions (the cameras' −z axes)."""
        return -self.rotations[:, :, 2]

    def slice(self, keep: np.ndarray | slice) -> CameraTrack:
        """The track at the selected time codes."""
        return replace(self, times=self.times[keep], rotations=self.rotations[keep],
                       centers=self.centers[keep], focals=self.focals[keep],
                       h_apertures=self.h_apertures[keep], v_apertures=self.v_apertures[keep])

    @staticmethod
    def concatenate(parts: list[CameraTrack]) -> CameraTrack:
        """One track of `parts` in order (their time codes must increase)."""
        first = parts[0]
        return replace(first, times=np.concatenate([p.times for p in parts]),
                       rotations=np.concatenate([p.rotations for p in parts]),
                       centers=np.concatenate([p.centers for p in parts]),
                       focals=np.concatenate([p.focals for p in parts]),
                       h_apertures=np.concatenate([p.h_apertures for p in parts]),
                       v_apertures=np.concatenate([p.v_apertures for p in parts]))


def stage_up(stage: Usd.Stage) -> np.ndarray:
    """The unit up vector of `stage` in world coordinates: the up axis of its layer stack
    (vdusd.layer_metadata.stage_up_axis: the first opinion in the root layer stack, so a shot
    layer that only sublayers a Z-up character is Z up), else UsdGeom.GetStageUpAxis."""
    from vdusd.layer_metadata import stage_up_axis

    return np.asarray(UP_VECTORS[stage_up_axis(stage)], dtype=np.float64)


def frame_up(stage: Usd.Stage, frame_prim: Usd.Prim, time: float | None = None) -> np.ndarray:
    """The stage's up vector expressed in the frame of `frame_prim` (its world transform at
    `time`, default time when None), unit length."""
    up = stage_up(stage)
    if frame_prim.IsPseudoRoot():
        return up
    tc = Usd.TimeCode(time) if time is not None else Usd.TimeCode.Default()
    F = np.asarray(UsdGeom.XformCache(tc).GetLocalToWorldTransform(frame_prim), dtype=np.float64)
    local = np.linalg.solve(F[:3, :3].T, up)  # row vectors: d_world = d_local @ F[:3, :3]
    return local / np.linalg.norm(local)


def _world(cache: UsdGeom.XformCache, prim: Usd.Prim) -> np.ndarray:
    if not prim or prim.IsPseudoRoot():
        return np.eye(4)
    return np.asarray(cache.GetLocalToWorldTransform(prim), dtype=np.float64)


def orthonormal(M: np.ndarray) -> np.ndarray:
    """The nearest rotation matrices to (..., 3, 3) `M` (polar decomposition by SVD): a camera
    transform scaled by an ancestor keeps its orientation."""
    U, _, Vt = np.linalg.svd(M)
    R = U @ Vt
    det = np.linalg.det(R)
    if np.any(det < 0):
        U = U.copy()
        U[det < 0, :, -1] *= -1
        R = U @ Vt
    return R


def camera_time_samples(camera: Usd.Prim) -> list[float]:
    """The time codes at which `camera` (a Camera or VdCameraPath) is keyed: its and its
    ancestors' xform ops, its focal length and apertures (a path's attributes)."""
    times = xform_time_samples(camera)
    if camera.IsA(UsdGeom.Camera):
        cam = UsdGeom.Camera(camera)
        for a in (cam.GetFocalLengthAttr(), cam.GetHorizontalApertureAttr()):
            times.update(a.GetTimeSamples())
    else:
        for name in ("vd:direction", "vd:lookAt", "vd:distance", "vd:focalLength"):
            a = camera.GetAttribute(name)
            if a:
                times.update(a.GetTimeSamples())
    return sorted(times)


def require_animated(camera: Usd.Prim, file: str, role: str = "camera") -> list[float]:
    """The camera's time samples; VdError naming the file and prim when it has fewer than 2
    (a path needs at least two states)."""
    times = camera_time_samples(camera)
    if len(times) < 2:
        raise VdError(f"the {role} has {len(times)} time sample(s), expected at least 2 (an "
                      "animated camera: its transform, an animated ancestor or its focal length "
                      "keyed at two or more time codes)", file=file, prim=str(camera.GetPath()))
    return times


def read_track(camera: Usd.Prim, frame_prim: Usd.Prim, times: list[float]) -> CameraTrack:
    """The states of `camera` (UsdGeom.Camera or VdCameraPath) at `times` in the frame of
    `frame_prim` (a view space prim, or the pseudo-root for world coordinates).

    A Camera's world transform (ancestors included) is taken relative to the frame's world
    transform at each time, its rotation made orthonormal (an ancestor's scale is dropped) and
    its roll kept; a VdCameraPath has no roll: its cameras get the stage's up as their +y."""
    t = np.asarray([float(x) for x in times], dtype=np.float64)
    n = len(t)
    path = str(camera.GetPath())
    if camera.IsA("VdCameraPath"):
        s = sample_camera(camera, frame_prim, list(t))
        up = frame_up(camera.GetStage(), frame_prim)
        rots = np.stack([look_at_transform(s.centers[i], s.directions[i], up)[:3, :3].T
                         for i in range(n)])
        return CameraTrack(path, t, rots, s.centers.copy(), s.equivalent_focals.copy(),
                           np.full(n, DEFAULT_HORIZONTAL_APERTURE),
                           np.full(n, DEFAULT_HORIZONTAL_APERTURE * 24.0 / 36.0))
    cam = UsdGeom.Camera(camera)
    cache = UsdGeom.XformCache()
    rots = np.empty((n, 3, 3))
    centers = np.empty((n, 3))
    focals, hap, vap = np.empty(n), np.empty(n), np.empty(n)
    for i, ti in enumerate(t):
        tc = Usd.TimeCode(ti)
        cache.SetTime(tc)
        frame = _world(cache, frame_prim)
        if abs(np.linalg.det(frame[:3, :3])) < 1e-12:
            raise VdError(f"the frame's world transform is singular at time {ti:g}",
                          prim=str(frame_prim.GetPath()))
        rel = _world(cache, camera) @ np.linalg.inv(frame)
        rots[i] = rel[:3, :3].T
        centers[i] = rel[3, :3]
        focals[i] = float(cam.GetFocalLengthAttr().Get(tc))
        hap[i] = float(cam.GetHorizontalApertureAttr().Get(tc))
        vap[i] = float(cam.GetVerticalApertureAttr().Get(tc))
    if not (np.isfinite(rots).all() and np.isfinite(centers).all()):
        raise VdError("camera transform is not finite", prim=path)
    if np.any(np.abs(np.linalg.det(rots)) < 1e-12):
        raise VdError("camera transform is singular (a zero scale?)", prim=path)
    bad = ~(np.isfinite(focals) & (focals > 0) & np.isfinite(hap) & (hap > 0))
    if bad.any():
        i = int(np.argmax(bad))
        raise VdError(f"focalLength {focals[i]!r} / horizontalAperture {hap[i]!r} at time "
                      f"{t[i]:g}, expected finite values > 0", prim=path)
    near, far = cam.GetClippingRangeAttr().Get(Usd.TimeCode(t[0])) or (0.01, 1000.0)
    return CameraTrack(path, t, orthonormal(rots), centers, focals, hap, vap,
                       (float(near), float(far)))


def read_sampling_times(camera: Usd.Prim, times) -> np.ndarray | None:
    """(F,) the camera's ``vd:samplingTime`` (VdSamplingTimeAPI on a Camera, the attribute of a
    VdCameraPath) at `times`, None when it is not authored (the time code is then the sampling
    time, book 2.4). VdError naming the prim when a value is not finite."""
    attr = camera.GetAttribute(SAMPLING_TIME_ATTR)
    if not attr or not attr.HasAuthoredValue():
        return None
    out = np.array([attr.Get(Usd.TimeCode(float(t))) for t in times], dtype=np.float64)
    if not np.isfinite(out).all():
        i = int(np.argmin(np.isfinite(out)))
        raise VdError(f"vd:samplingTime {out[i]!r} at time {float(times[i]):g} is not finite",
                      prim=str(camera.GetPath()))
    return out


def write_track(stage: Usd.Stage, path: str | Sdf.Path, track: CameraTrack,
                frame_prim: Usd.Prim, *, sampling_times: np.ndarray | None = None
                ) -> UsdGeom.Camera:
    """Define an animated UsdGeom.Camera at `path` (in the stage's edit target) that shows
    `track`, whose states are in the frame of `frame_prim`: one ``xformOp:transform`` sample per
    time code (the frame's and the new camera's parent's world transforms at that time
    accounted for; the camera's world rotation without the frame's scale, so a view space
    under a scaled root gives an unscaled camera whose clipping range is in world units), focal
    length and apertures time-sampled where they change, the track's clipping range;
    `sampling_times` (F,) go to ``vd:samplingTime`` (VdSamplingTimeAPI) when given."""
    cam = UsdGeom.Camera.Define(stage, Sdf.Path(str(path)))
    op = cam.MakeMatrixXform()
    parent = cam.GetPrim().GetParent()
    cache = UsdGeom.XformCache()
    focal = cam.CreateFocalLengthAttr()
    hap, vap = cam.CreateHorizontalApertureAttr(), cam.CreateVerticalApertureAttr()
    animated = [np.ptp(v) > 0 for v in (track.focals, track.h_apertures, track.v_apertures)]
    for attr, values, moves in zip((focal, hap, vap), (track.focals, track.h_apertures,
                                                        track.v_apertures), animated, strict=True):
        if not moves:
            attr.Set(float(values[0]))
    cam.CreateClippingRangeAttr(Gf.Vec2f(*track.clipping))
    st_attr = None
    if sampling_times is not None:
        from vdusd.schema import SamplingTimeAPI

        st_attr = SamplingTimeAPI.Apply(cam.GetPrim()).CreateSamplingTimeAttr()
    for i, t in enumerate(track.times):
        tc = Usd.TimeCode(float(t))
        cache.SetTime(tc)
        M = np.eye(4)
        M[:3, :3] = track.rotations[i].T
        M[3, :3] = track.centers[i]
        m = M @ _world(cache, frame_prim)
        m[:3, :3] = orthonormal(m[:3, :3])  # a scaled frame (a cm root) scales no camera
        m = m @ np.linalg.inv(_world(cache, parent))
        op.Set(Gf.Matrix4d(m.tolist()), tc)
        for attr, values, moves in zip((focal, hap, vap), (track.focals, track.h_apertures,
                                                            track.v_apertures), animated,
                                       strict=True):
            if moves:
                attr.Set(float(values[i]), tc)
        if st_attr is not None:
            st_attr.Set(float(sampling_times[i]), tc)
    return cam


def editing_stage(shot: Usd.Stage) -> tuple[Usd.Stage, Sdf.Layer]:
    """A stage composing a new in-memory layer over `shot`'s root layer, edit target on the new
    layer (what a path command writes; the shot's own layers are never edited)."""
    layer = Sdf.Layer.CreateAnonymous("vdusd_paths.usda")
    root = Sdf.Layer.CreateAnonymous("vdusd_compose.usda")
    root.subLayerPaths.append(layer.identifier)
    root.subLayerPaths.append(shot.GetRootLayer().identifier)
    work = Usd.Stage.Open(root, Usd.Stage.LoadAll)
    work.SetEditTarget(Usd.EditTarget(layer))
    return work, layer


def finish_layer(layer: Sdf.Layer, shot: Usd.Stage, times: np.ndarray, doc: str) -> None:
    """Give the written layer the shot's upAxis, metersPerUnit and time rates, the time range of
    `times` and the documentation string `doc`."""
    from vdusd.layer_metadata import copy_stage_metadata

    copy_stage_metadata(shot, layer, fields=("upAxis", "metersPerUnit", "timeCodesPerSecond",
                                             "framesPerSecond"))
    if len(times):
        layer.startTimeCode, layer.endTimeCode = float(np.min(times)), float(np.max(times))
    layer.documentation = doc
