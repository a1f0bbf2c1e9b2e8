"""Sample any UsdGeomCamera (or a VdCameraPath) over time codes into camera states expressed in
a view space's frame.

At each time code the camera's world transform is expressed relative to the view space prim's
world transform at that time (``cam_world · inverse(frame_world)``, row vectors), giving the
camera centre C, its unit view direction v (the camera's −Z axis) and its focal length f; so a
character that moves with the camera keeps its pose. The sampling time of the path (book 2.4) is
the camera's ``vd:samplingTime`` attribute when it has one (custom, may be time-sampled), else
the time code itself.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from vdusd.errors import VdError

SAMPLING_TIME_ATTR = "vd:samplingTime"
MAX_FRAMES = 1_000_000
"""More frames than this in one bake is taken for a typo (e.g. --frames 1:1e12)."""


@dataclass(frozen=True)
class CameraSamples:
    """Camera states at F time codes, in the view space frame.

    times (F,), centers (F,3), directions (F,3) unit, focals (F,) in UsdGeomCamera.focalLength
    units, sampling_times (F,)."""

    camera: str
    times: np.ndarray
    centers: np.ndarray
    directions: np.ndarray
    focals: np.ndarray
    sampling_times: np.ndarray


def parse_frames(text: str) -> list[float]:
    """Frames (time codes) from ``A:B[:STEP]`` (A, A + STEP, ... up to B inclusive when it falls
    on a step; STEP defaults to 1) or a single ``A``. VdError, before any work, for anything
    else: an empty text, parts that are not numbers, NaN or infinite values (a NaN time-sample
    key crashes USD's writer), B < A, STEP <= 0, more than MAX_FRAMES frames, or a STEP below
    the floating-point resolution at A..B (frames that would repeat)."""
    shown = repr(text) if len(str(text)) <= 80 else repr(str(text)[:80]) + "..."
    if text is None or not str(text).strip():
        raise VdError("--frames is empty (expected A, A:B or A:B:STEP, e.g. 1:120)")
    parts_text = str(text).split(":")
    if len(parts_text) > 3:
        raise VdError(f"--frames {shown} is not A:B[:STEP]")
    try:
        parts = [float(p) for p in parts_text]
    except ValueError:
        raise VdError(f"--frames {shown} is not A:B[:STEP] with numbers") from None
    if not all(np.isfinite(parts)):
        raise VdError(f"--frames {shown}: frames must be finite numbers (no nan or inf)")
    if len(parts) == 1:
        return parts
    a, b = parts[0], parts[1]
    step = parts[2] if len(parts) == 3 else 1.0
    if step <= 0 or b < a:
        raise VdError(f"--frames {shown}: expected A <= B and STEP > 0")
    with np.errstate(over="ignore"):
        count = np.floor(np.float64(b - a) / np.float64(step) + 1e-9) + 1.0
    if not np.isfinite(count) or count > MAX_FRAMES:
        raise VdError(f"--frames {shown} gives "
                      f"{'too many' if not np.isfinite(count) else int(count)} frames (more "
                      f"than {MAX_FRAMES})")
    n = int(count)
    if n > 1 and step <= math.ulp(max(abs(a), abs(b))):
        raise VdError(f"--frames {shown}: STEP {step:g} is below the floating-point resolution "
                      f"at {max(abs(a), abs(b)):g} (the frames would repeat)")
    return [a + i * step for i in range(n)]


def resolve_camera(stage: Usd.Stage, path: str | Sdf.Path) -> Usd.Prim:
    """The Camera or VdCameraPath prim at `path`; VdError naming what was found otherwise."""
    prim = stage.GetPrimAtPath(Sdf.Path(str(path))) if Sdf.Path.IsValidPathString(str(path)) \
        else None
    file = stage.GetRootLayer().identifier
    if not prim:
        raise VdError("no prim at the camera path (expected a Camera)", file=file, prim=str(path))
    if not (prim.IsA(UsdGeom.Camera) or prim.IsA("VdCameraPath")):
        raise VdError(f"expected a Camera or VdCameraPath, found "
                      f"{prim.GetTypeName() or 'an untyped prim'}", file=file, prim=str(path))
    return prim


def xform_time_samples(prim: Usd.Prim) -> set[float]:
    """Time samples of the xform ops of `prim` and of every ancestor (what moves it)."""
    out: set[float] = set()
    p = prim
    while p and not p.IsPseudoRoot():
        x = UsdGeom.Xformable(p)
        if x:
            out.update(x.GetTimeSamples())
        p = p.GetParent()
    return out


def default_frames(stage: Usd.Stage, camera: Usd.Prim, frame_prim: Usd.Prim, *,
                   clip: bool = True) -> list[float]:
    """The union of the time samples of the camera's transform (its own xform ops and its
    ancestors'), its focal length (or a VdCameraPath's attributes), its vd:samplingTime and the
    view space frame's transform, plus every whole frame between the first and the last of them
    (a camera keyed at frames 1 and 25 moves on every frame in between, and a bake of the keys
    alone would make USD interpolate points linearly between two poses), clipped to the stage's
    start/end when those are authored (and `clip`). Empty when nothing is animated."""
    times = xform_time_samples(camera) | xform_time_samples(frame_prim)
    if camera.IsA(UsdGeom.Camera):
        times.update(UsdGeom.Camera(camera).GetFocalLengthAttr().GetTimeSamples())
    else:
        for name in ("vd:direction", "vd:lookAt", "vd:distance", "vd:focalLength"):
            a = camera.GetAttribute(name)
            if a:
                times.update(a.GetTimeSamples())
    st = camera.GetAttribute(SAMPLING_TIME_ATTR)
    if st:
        times.update(st.GetTimeSamples())
    out = sorted(times)
    if len(out) > 1:
        whole = np.arange(np.ceil(out[0]), np.floor(out[-1]) + 1.0)
        if len(whole) > MAX_FRAMES:
            raise VdError(f"the camera's samples span {len(whole)} frames (more than "
                          f"{MAX_FRAMES}); give --frames", prim=str(camera.GetPath()))
        out = sorted(set(out) | {float(f) for f in whole})
    if clip and stage.HasAuthoredTimeCodeRange():
        lo, hi = stage.GetStartTimeCode(), stage.GetEndTimeCode()
        out = [t for t in out if lo - 1e-9 <= t <= hi + 1e-9]
    return out


def sample_camera(camera: Usd.Prim, frame_prim: Usd.Prim, times: Iterable[float | Usd.TimeCode],
                  ) -> CameraSamples:
    """Camera states of `camera` (a UsdGeom.Camera or VdCameraPath) at `times`, relative to the
    frame of `frame_prim` (the view space prim)."""
    tcs = [t if isinstance(t, Usd.TimeCode) else Usd.TimeCode(float(t)) for t in times]
    n = len(tcs)
    centers = np.empty((n, 3))
    dirs = np.empty((n, 3))
    focals = np.empty(n)
    stimes = np.empty(n)
    st_attr = camera.GetAttribute(SAMPLING_TIME_ATTR)
    has_st = bool(st_attr) and st_attr.HasAuthoredValue()
    is_path = camera.IsA("VdCameraPath")
    cam = UsdGeom.Camera(camera) if not is_path else None
    cache = UsdGeom.XformCache()
    for i, tc in enumerate(tcs):
        cache.SetTime(tc)
        frame = np.asarray(cache.GetLocalToWorldTransform(frame_prim), dtype=np.float64)
        if is_path:
            v = np.asarray(camera.GetAttribute("vd:direction").Get(tc), dtype=np.float64)
            la = np.asarray(camera.GetAttribute("vd:lookAt").Get(tc), dtype=np.float64)
            d = float(camera.GetAttribute("vd:distance").Get(tc))
            if not np.isfinite(d) or d <= 0:
                raise VdError(f"vd:distance {d!r} at time {tc.GetValue()} must be finite and > 0",
                              prim=str(camera.GetPath()))
            nv = np.linalg.norm(v)
            if not np.isfinite(nv) or nv < 1e-12:
                raise VdError(f"vd:direction {v.tolist()} at time {tc.GetValue()} is not a "
                              "non-zero vector", prim=str(camera.GetPath()))
            v = v / nv
            centers[i] = la - d * v
            dirs[i] = v
            focals[i] = float(camera.GetAttribute("vd:focalLength").Get(tc))
        else:
            world = np.asarray(cache.GetLocalToWorldTransform(camera), dtype=np.float64)
            if abs(np.linalg.det(frame[:3, :3])) < 1e-12:
                raise VdError(f"the view space's world transform is singular at time "
                              f"{tc.GetValue():g} (a zero scale?)", prim=str(frame_prim.GetPath()))
            rel = world @ np.linalg.inv(frame)
            centers[i] = rel[3, :3]
            fwd = -rel[2, :3]
            dirs[i] = fwd / np.linalg.norm(fwd)
            focals[i] = float(cam.GetFocalLengthAttr().Get(tc))
        stimes[i] = float(st_attr.Get(tc)) if has_st else (
            tc.GetValue() if not tc.IsDefault() else 0.0)
    bad = ~np.isfinite(centers).all(axis=1) | ~np.isfinite(dirs).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise VdError(f"camera transform is not finite at time {tcs[i].GetValue()}",
                      prim=str(camera.GetPath()))
    return CameraSamples(str(camera.GetPath()), np.asarray([t.GetValue() if not t.IsDefault()
                                                            else np.nan for t in tcs]),
                         centers, dirs, focals, stimes)
