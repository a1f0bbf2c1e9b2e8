"""Sample any UsdGeomCamera (or a VdCameraPath) over time codes into camera states expressed in
a view space's frame.

At each time code the camera's world transform is expressed relative to the view space prim's
world transform at that time (``cam_world · inverse(frame_world)``, row vectors), giving the
camera centre C, its unit view direction v (the camera's −Z axis) and its focal length f; so a
character that moves with the camera keeps its pose. The sampling time of the path (book 2.4) is
the camera's ``vd:samplingTime`` attribute when it has one (custom, may be time-sampled), else
the time code itself.

Film backs. The blend keys focal lengths on the angle of view (``vdusd.eval.tuples``): a focal
length counts in units of its camera's horizontal aperture. The shot camera's aperture is
sampled with its focal length (``CameraSamples.apertures``, ``equivalent_focals``); a
VdCameraPath has no film back, so its ``vd:focalLength`` is on USD's default 20.955 mm one. A
pose sample's aperture (``pose_sample_apertures``) is that of its own ``vd:camera``, else of its
key view's ``vd:camera``, else the one on which its key view's ``vd:cameraMatrix`` (with
``vd:imageSize``) has the sample's focal length (A = f · W / f_x, so the key f / A is the
matrix's f_x / W), else USD's default. Orthographic and affine cameras have no angle of view
(the focal length does not change their picture): they count as the default film back.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from vdusd.camera.matrix import decompose
from vdusd.errors import VdError
from vdusd.eval.tuples import DEFAULT_HORIZONTAL_APERTURE, equivalent_focal_length
from vdusd.schema import KeyView, PoseSample

SAMPLING_TIME_ATTR = "vd:samplingTime"
MAX_FRAMES = 1_000_000
"""More frames than this in one bake is taken for a typo (e.g. --frames 1:1e12)."""


@dataclass(frozen=True)
class CameraSamples:
    """Camera states at F time codes, in the view space frame.

    times (F,), centers (F,3), directions (F,3) unit, focals (F,) in UsdGeomCamera.focalLength
    units, sampling_times (F,), apertures (F,) the horizontal aperture in the same units (USD's
    default 20.955 for a VdCameraPath and for orthographic cameras)."""

    camera: str
    times: np.ndarray
    centers: np.ndarray
    directions: np.ndarray
    focals: np.ndarray
    sampling_times: np.ndarray
    apertures: np.ndarray

    @property
    def equivalent_focals(self) -> np.ndarray:
        """(F,) the focal lengths the blend keys on: f · 20.955 / horizontal aperture (the focal
        length on USD's default film back with the same horizontal angle of view; see
        vdusd.eval.tuples.equivalent_focal_length). This is what Evaluator takes."""
        return equivalent_focal_length(self.focals, self.apertures)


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
    ancestors'), its focal length and horizontal aperture (or a VdCameraPath's attributes), its
    vd:samplingTime and the view space frame's transform, plus every whole frame between the
    first and the last of them (a camera keyed at frames 1 and 25 moves on every frame in
    between, and a bake of the keys alone would make USD interpolate points linearly between two
    poses), clipped to the stage's start/end when those are authored (and `clip`). Empty when
    nothing is animated."""
    times = xform_time_samples(camera) | xform_time_samples(frame_prim)
    if camera.IsA(UsdGeom.Camera):
        times.update(UsdGeom.Camera(camera).GetFocalLengthAttr().GetTimeSamples())
        times.update(UsdGeom.Camera(camera).GetHorizontalApertureAttr().GetTimeSamples())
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


def _real_file(layer: Sdf.Layer | None, stage: Usd.Stage) -> str:
    """The file of `layer` for a message: its real path, else the stage's root layer's."""
    for candidate in (layer, stage.GetRootLayer()):
        if candidate is not None and not candidate.anonymous:
            return candidate.realPath or candidate.identifier
    return stage.GetRootLayer().identifier


def sample_camera(camera: Usd.Prim, frame_prim: Usd.Prim, times: Iterable[float | Usd.TimeCode],
                  ) -> CameraSamples:
    """Camera states of `camera` (a UsdGeom.Camera or VdCameraPath) at `times`, relative to the
    frame of `frame_prim` (the view space prim)."""
    tcs = [t if isinstance(t, Usd.TimeCode) else Usd.TimeCode(float(t)) for t in times]
    n = len(tcs)
    centers = np.empty((n, 3))
    dirs = np.empty((n, 3))
    focals = np.empty(n)
    apertures = np.full(n, DEFAULT_HORIZONTAL_APERTURE)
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
            apertures[i] = _camera_aperture(cam, tc)
        stimes[i] = float(st_attr.Get(tc)) if has_st else (
            tc.GetValue() if not tc.IsDefault() else 0.0)
    bad = ~np.isfinite(centers).all(axis=1) | ~np.isfinite(dirs).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise VdError(f"camera transform is not finite at time {tcs[i].GetValue()}",
                      prim=str(camera.GetPath()))
    bad = ~(np.isfinite(focals) & (focals > 0))
    if bad.any():
        i = int(np.argmax(bad))
        attr = camera.GetAttribute("vd:focalLength" if is_path else "focalLength")
        layer = next((s.layer for s in attr.GetPropertyStack(tcs[i])), None)
        when = "the default time" if tcs[i].IsDefault() else f"time {tcs[i].GetValue():g}"
        raise VdError(f"{attr.GetName()} is {focals[i]!r} at {when}, expected a finite focal "
                      "length > 0", file=_real_file(layer, camera.GetStage()),
                      prim=str(camera.GetPath()))
    return CameraSamples(str(camera.GetPath()), np.asarray([t.GetValue() if not t.IsDefault()
                                                            else np.nan for t in tcs]),
                         centers, dirs, focals, stimes, apertures)


def _layer_of(prim: Usd.Prim, prop: str) -> str:
    """Identifier of the strongest layer with an opinion on `prim`'s property `prop` (else on
    the prim, else the stage's root layer): the file an error about that value names."""
    p = prim.GetProperty(prop)
    stack = p.GetPropertyStack(Usd.TimeCode.Default()) if p else []
    if not stack:
        stack = prim.GetPrimStack()
    return stack[0].layer.identifier if stack else prim.GetStage().GetRootLayer().identifier


def _camera_aperture(cam: UsdGeom.Camera, time: Usd.TimeCode) -> float:
    """Horizontal aperture of `cam` at `time` (UsdGeomCamera units); USD's default for an
    orthographic camera, whose picture no focal length changes. VdError (naming the layer, prim
    and value) unless finite and > 0."""
    if cam.GetProjectionAttr().Get(time) == UsdGeom.Tokens.orthographic:
        return DEFAULT_HORIZONTAL_APERTURE
    a = cam.GetHorizontalApertureAttr().Get(time)
    if a is None or not np.isfinite(a) or a <= 0:
        prim = cam.GetPrim()
        raise VdError(f"horizontalAperture {a!r} must be finite and > 0 (it sets the angle of "
                      "view the focal length is keyed on)",
                      file=_layer_of(prim, "horizontalAperture"), prim=str(prim.GetPath()))
    return float(a)


def _matrix_focal_ratio(kv: Usd.Prim) -> float | None:
    """f_x / W of the key view's vd:cameraMatrix on its vd:imageSize (focal length in units of
    the image width: a finite camera's f / horizontal aperture), None without a matrix or for a
    camera at infinity. VdError for a matrix that is not 12 finite numbers of a camera or an
    image size that is not positive."""
    mat, size = kv.GetAttribute("vd:cameraMatrix"), kv.GetAttribute("vd:imageSize")
    if not (mat and mat.HasAuthoredValue()):
        return None
    file = _layer_of(kv, "vd:cameraMatrix")
    values = np.asarray(mat.Get() or [], dtype=np.float64)
    wh = size.Get() if size and size.HasAuthoredValue() else None
    if values.shape != (12,) or not np.all(np.isfinite(values)):
        raise VdError(f"vd:cameraMatrix has {values.size} values, expected 12 finite numbers",
                      file=file, prim=str(kv.GetPath()))
    if wh is None or wh[0] <= 0 or wh[1] <= 0:
        raise VdError(f"vd:imageSize {None if wh is None else list(wh)} must be a positive "
                      "width and height (vd:cameraMatrix maps to its pixels)", file=file,
                      prim=str(kv.GetPath()))
    try:
        dec = decompose(values.reshape(3, 4))
    except ValueError as exc:
        raise VdError(f"vd:cameraMatrix is not a camera: {exc}", file=file,
                      prim=str(kv.GetPath())) from None
    return None if dec.focal_px is None else float(dec.focal_px[0]) / float(wh[0])


def _rel_camera(stage: Usd.Stage, owner: Usd.Prim, rel: Usd.Relationship | None
                ) -> UsdGeom.Camera | None:
    """The UsdGeom.Camera `rel` (a vd:camera) targets, None when it has no target; VdError when
    the target is no Camera."""
    targets = rel.GetForwardedTargets() if rel else []
    if not targets:
        return None
    prim = stage.GetPrimAtPath(targets[0])
    if not prim or not prim.IsA(UsdGeom.Camera):
        got = (prim.GetTypeName() or "an untyped prim") if prim else "no prim"
        raise VdError(f"vd:camera {targets[0]} must be a Camera, found {got} (its horizontal "
                      "aperture sets the angle of view of the sample's focal length)",
                      file=_layer_of(owner, "vd:camera"), prim=str(owner.GetPath()))
    return UsdGeom.Camera(prim)


def pose_sample_apertures(stage: Usd.Stage, samples: Iterable[str | Sdf.Path],
                          focals: Iterable[float]) -> np.ndarray:
    """(S,) horizontal aperture of each VdPoseSample's camera, in UsdGeomCamera units (the film
    back its vd:focalLength is on; the blend keys on focal / aperture).

    `samples` are the pose samples' paths and `focals` their vd:focalLength values. A sample's
    camera is its own vd:camera, else its key view's vd:camera (read at its earliest time: key
    cameras are not animated); without either, its key view's vd:cameraMatrix and vd:imageSize
    give A = focal · W / f_x; without those, USD's default 20.955. VdError when a vd:camera
    targets no Camera, an aperture is not finite and > 0, a matrix is malformed, or two samples
    of a key view whose only camera is its matrix differ in focal length (one matrix is one
    angle of view: give such samples their own vd:camera)."""
    out: list[float] = []
    at_matrix: dict[str, tuple[str, float]] = {}
    earliest = Usd.TimeCode.EarliestTime()
    for path, focal in zip(samples, focals, strict=True):
        sprim = stage.GetPrimAtPath(Sdf.Path(str(path)))
        cam = _rel_camera(stage, sprim, PoseSample(sprim).GetCameraRel())
        kv = sprim.GetParent()
        if cam is None:
            cam = _rel_camera(stage, kv, KeyView(kv).GetCameraRel())
        if cam is not None:
            out.append(_camera_aperture(cam, earliest))
            continue
        ratio = _matrix_focal_ratio(kv)
        if ratio is None:
            out.append(DEFAULT_HORIZONTAL_APERTURE)
            continue
        first = at_matrix.setdefault(str(kv.GetPath()), (sprim.GetName(), float(focal)))
        if first[1] != float(focal):
            raise VdError(f"samples {first[0]} and {sprim.GetName()} have vd:focalLength "
                          f"{first[1]:g} and {float(focal):g} but no vd:camera, and the key view's "
                          "only camera is its vd:cameraMatrix (one angle of view); give each "
                          "sample its own vd:camera", file=_layer_of(sprim, "vd:focalLength"),
                          prim=str(kv.GetPath()))
        out.append(float(focal) / ratio)
    return np.asarray(out, dtype=np.float64)
