"""Camera tracking of a video into an animated UsdGeomCamera (book §4.3.1–4.3.2).

:func:`track_camera` runs the pipeline on frames already read
(:func:`vdusd.authoring.video.video_io.read_frames`): KLT tracks on the background outside
the mask (:mod:`~vdusd.authoring.video.klt`), the keyframe-based incremental reconstruction
and bundle adjustment (:mod:`~vdusd.authoring.video.reconstruction`,
:mod:`~vdusd.authoring.video.bundle`), the focal length given or self-calibrated, and the
scale fixed by a known distance. :func:`write_camera_track` writes the result.

**Frames.** Frame numbers count from 1 (the video's first frame is frame 1, time code 1).

**World.** The output world is the first frame's camera turned to USD's convention: the
first camera sits at the origin looking down −Z with +Y up (image up), +X right. Its unit is
the metre when a known distance is given (``metersPerUnit`` 1, the isotropic scale of
§4.3.2); otherwise the scale is arbitrary and set so that the median depth of the
background points seen on frame 1 is 1 unit (``vdusd:track`` customData ``scaleKnown``
false).

**Rotation only.** A camera that does not translate gives no baseline to triangulate from;
:func:`track_camera` then raises a VdError saying so, and ``rotation_only=True`` gives the
rotation-only solution instead (every camera at the origin, no points).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from vdusd.authoring.video.klt import KltSettings, track_features
from vdusd.authoring.video.reconstruction import (
    ReconSettings,
    ReconstructionError,
    StaticCameraError,
    reconstruct,
    rotation_only,
)
from vdusd.authoring.video.video_io import MaskKeys, cv_pixels, mask_for_frame, vd_pixels
from vdusd.errors import VdError

Array = np.ndarray
_FLIP = np.diag([1.0, -1.0, -1.0])  # camera-0 frame (y down, z forward) -> USD (Y up, -Z fwd)
TRACK_KEY = "vdusd:track"
RMS_ATTR = "vdusd:reprojectionRmsPx"
MIN_FEATURES = 20
MAX_MASKED_FRACTION = 0.98


@dataclass(frozen=True)
class KnownDistance:
    """Two pixels (vdusd pixels) on `frame` (counted from 1) whose scene points are
    `meters` apart."""

    p1: tuple[float, float]
    p2: tuple[float, float]
    meters: float
    frame: int = 1


def parse_known_distance(text: str) -> KnownDistance:
    """``X1,Y1:X2,Y2=METERS[@FRAME]`` -> KnownDistance; VdError otherwise."""
    import math
    import re

    num = r"\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*"
    m = re.fullmatch(f"{num},{num}:{num},{num}={num}(?:@\\s*(\\d+)\\s*)?", text)
    if m is None:
        raise VdError(f"--known-distance {text!r} is not X1,Y1:X2,Y2=METERS[@FRAME] (pixels "
                      "on frame 1 or FRAME, e.g. 40,200:280,210=2.5)")
    x1, y1, x2, y2, d = (float(m.group(i)) for i in range(1, 6))
    if not all(math.isfinite(v) for v in (x1, y1, x2, y2, d)) or d <= 0:
        raise VdError(f"--known-distance {text!r}: the distance must be a finite number of "
                      "meters > 0 and the pixels finite")
    if (x1, y1) == (x2, y2):
        raise VdError(f"--known-distance {text!r}: the two pixels are the same point")
    frame = int(m.group(6)) if m.group(6) else 1
    if frame < 1:
        raise VdError(f"--known-distance {text!r}: frames count from 1")
    return KnownDistance((x1, y1), (x2, y2), d, frame)


@dataclass
class TrackOptions:
    """Intrinsics (at most one of focal_px, fov_deg (horizontal angle of view, degrees), K
    (3×3 pixels)), the mask, the known distance, rotation_only, and tracker settings."""

    focal_px: float | None = None
    fov_deg: float | None = None
    K: Array | None = None
    mask: MaskKeys | None = None
    known_distance: KnownDistance | None = None
    rotation_only: bool = False
    klt: KltSettings = field(default_factory=KltSettings)
    recon: ReconSettings = field(default_factory=ReconSettings)
    focal_candidates: tuple[float, ...] = (0.6, 0.9, 1.3, 1.9)
    """Self-calibration: start focal lengths as multiples of max(W, H)."""


@dataclass
class CameraTrack:
    """A tracked camera in the output world (module docstring).

    R (N, 3, 3), t (N, 3): world-to-camera poses (rows of R: camera x right, y down, z
    forward); K (3, 3) pixels; image_size (W, H); fps; points (M, 3) background points in the
    world; rms_px (N,) per-frame reprojection RMS (pixels) over the frame's inlier
    observations, observations (N,) their counts; focal_std_px (NaN unless
    self-calibrated); scale_known; rotation_only; keyframes (frame numbers from 1);
    tracks (features tracked); warnings."""

    R: Array
    t: Array
    K: Array
    image_size: tuple[int, int]
    fps: float
    points: Array
    rms_px: Array
    observations: Array
    focal_std_px: float
    self_calibrated: bool
    scale_known: bool
    rotation_only: bool
    keyframes: list[int]
    tracks: int
    warnings: list[str] = field(default_factory=list)

    @property
    def frames(self) -> int:
        return len(self.R)

    @property
    def focal_px(self) -> float:
        return float(self.K[0, 0])

    @property
    def centers(self) -> Array:
        """Camera centres (N, 3) in the world."""
        return -np.einsum("nji,nj->ni", self.R, self.t)

    @property
    def rms_all_px(self) -> float:
        n = self.observations
        if np.sum(n) == 0:
            return float(np.sqrt(np.mean(self.rms_px ** 2)))
        return float(np.sqrt(np.sum(self.rms_px ** 2 * n) / np.sum(n)))

    def matrices(self) -> Array:
        """P = K [R | t] of every frame (N, 3, 4)."""
        return self.K @ np.concatenate([self.R, self.t[:, :, None]], axis=2)


def intrinsics(options: TrackOptions, size: tuple[int, int]) -> tuple[float | None, Array]:
    """(focal length in pixels, or None to self-calibrate; principal point (2,) pixels) of
    `options` for a W×H video. VdError for more than one source of intrinsics or a focal
    length / angle of view out of range."""
    import math

    w, h = size
    given = [v is not None for v in (options.focal_px, options.fov_deg, options.K)]
    if sum(given) > 1:
        raise VdError("give at most one of --focal-px, --fov and --calibration")
    pp = np.array([w / 2.0, h / 2.0])
    if options.focal_px is not None:
        if not (math.isfinite(options.focal_px) and options.focal_px > 0):
            raise VdError(f"--focal-px {options.focal_px} must be a focal length in pixels > 0")
        return float(options.focal_px), pp
    if options.fov_deg is not None:
        if not (math.isfinite(options.fov_deg) and 0 < options.fov_deg < 180):
            raise VdError(f"--fov {options.fov_deg} must be a horizontal angle of view in "
                          "degrees, 0 < fov < 180")
        return w / 2.0 / math.tan(math.radians(options.fov_deg) / 2.0), pp
    if options.K is not None:
        K = np.asarray(options.K, float)
        return float(0.5 * (K[0, 0] + K[1, 1])), K[:2, 2].copy()
    return None, pp


def _masks(options: TrackOptions, n: int, size: tuple[int, int]) -> Array | None:
    if options.mask is None:
        return None
    masks = np.stack([mask_for_frame(options.mask, i + 1, size) for i in range(n)])
    frac = masks.reshape(n, -1).mean(axis=1)
    worst = int(np.argmax(frac))
    if frac[worst] > MAX_MASKED_FRACTION:
        raise VdError(f"the mask covers {100 * frac[worst]:.1f}% of frame {worst + 1}, leaving "
                      "no background to track (expected it to cover the moving character "
                      "only)", file=options.mask.file)
    return masks


def _known_scale(frames: Array, kd: KnownDistance, R: Array, t: Array, K: Array,
                 klt: KltSettings, source: str) -> float:
    """Distance in reconstruction units between the scene points of the two known pixels:
    each pixel tracked by KLT from its frame both ways, triangulated from every frame it
    is tracked on (linear, all views)."""
    import cv2

    n = len(frames)
    if kd.frame > n:
        raise VdError(f"--known-distance names frame {kd.frame}; the video has {n} frames",
                      file=source)
    lk = {"winSize": (klt.window_px, klt.window_px), "maxLevel": klt.pyramid_levels,
          "criteria": (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.01)}
    k0 = kd.frame - 1
    start = cv_pixels(np.array([kd.p1, kd.p2], np.float32))  # OpenCV pixels, for KLT
    h, w = frames.shape[1:3]
    if np.any(start < 0) or np.any(start[:, 0] > w - 1) or np.any(start[:, 1] > h - 1):
        raise VdError(f"--known-distance pixels {kd.p1} {kd.p2} are not inside the "
                      f"{w}x{h} frame", file=source)
    track = np.full((n, 2, 2), np.nan)
    track[k0] = start
    for step in (1, -1):
        pts, alive = start.copy(), np.ones(2, bool)
        i = k0
        while 0 <= i + step < n and np.any(alive):
            j = i + step
            p1, st, _ = cv2.calcOpticalFlowPyrLK(frames[i], frames[j], pts.reshape(-1, 1, 2),
                                                 None, **lk)
            pb, st2, _ = cv2.calcOpticalFlowPyrLK(frames[j], frames[i], p1, None, **lk)
            p1, pb = p1.reshape(-1, 2), pb.reshape(-1, 2)
            alive &= (st.ravel() == 1) & (st2.ravel() == 1) & \
                (np.linalg.norm(pb - pts, axis=1) <= klt.fb_max_px * 2)
            track[j, alive] = p1[alive]
            pts, i = p1, j
    track = vd_pixels(track)
    P = K @ np.concatenate([R, t[:, :, None]], axis=2)
    X = []
    for k in range(2):
        seen = ~np.isnan(track[:, k, 0])
        if seen.sum() < 2:
            raise VdError(f"--known-distance pixel {(kd.p1, kd.p2)[k]} could not be tracked "
                          f"beyond frame {kd.frame} (pick a textured background point)",
                          file=source)
        x = track[seen, k]
        Ps = P[seen]
        A = np.concatenate([x[:, 0, None] * Ps[:, 2] - Ps[:, 0],
                            x[:, 1, None] * Ps[:, 2] - Ps[:, 1]])
        A /= np.linalg.norm(A, axis=1, keepdims=True)
        v = np.linalg.svd(A)[2][-1]
        X.append(v[:3] / v[3])
    d = float(np.linalg.norm(X[0] - X[1]))
    if not np.isfinite(d) or d <= 0:
        raise VdError("--known-distance points could not be triangulated", file=source)
    return d


def track_camera(frames: Array, fps: float, options: TrackOptions | None = None, *,
                 source: str = "<video>",
                 progress: Callable[[str, int, int], None] | None = None) -> CameraTrack:
    """Track the camera of grey uint8 `frames` (N, H, W) at `fps` frames per second (see the
    module docstring). `source` names the video in messages; `progress(stage, done,
    total)` reports "tracking" and "solving". VdError (one line naming `source`) for fewer
    than 2 frames, a mask covering a whole frame, too few features, a static camera (pure
    rotation; the message offers the rotation-only solution) or cameras the tracks do not
    determine."""
    opts = options or TrackOptions()
    frames = np.asarray(frames)
    if frames.ndim != 3 or frames.dtype != np.uint8:
        raise VdError(f"frames have shape {frames.shape} and type {frames.dtype}, expected "
                      "grey uint8 (N, H, W)", file=source)
    n, h, w = frames.shape
    if n < 2:
        raise VdError(f"the video has {n} frame{'s' if n != 1 else ''}; camera tracking needs "
                      "at least 2 (a moving camera over several frames)", file=source)
    size = (w, h)
    focal, pp = intrinsics(opts, size)
    masks = _masks(opts, n, size)
    tr = track_features(frames, masks, opts.klt,
                        progress=(lambda i: progress("tracking", i + 1, n)) if progress
                        else None)
    warnings: list[str] = []
    first = int(tr.visible[0].sum())
    if first < MIN_FEATURES:
        where = " outside the mask" if masks is not None else ""
        raise VdError(f"only {first} trackable features{where} on frame 1 (expected at least "
                      f"{MIN_FEATURES}: the picture is too uniform, dark or blurred to track)",
                      file=source)

    def solve_progress(i: int) -> None:
        if progress:
            progress("solving", i, n)

    if opts.rotation_only:
        try:
            Rs, rms, f, fstd = rotation_only(tr.xy, focal, pp)
        except ReconstructionError as exc:
            raise VdError(str(exc), file=source) from None
        K = np.array([[f, 0, pp[0]], [0, f, pp[1]], [0, 0, 1.0]])
        R = Rs @ _FLIP
        return CameraTrack(R, np.zeros((n, 3)), K, size, float(fps), np.zeros((0, 3)), rms,
                           tr.visible.sum(axis=1), fstd, focal is None, False, True, [1],
                           tr.xy.shape[1], warnings)
    try:
        if focal is not None:
            rec = reconstruct(tr.xy, focal, pp, settings=opts.recon, progress=solve_progress)
        else:
            rec = _self_calibrate(tr.xy, size, pp, opts, solve_progress)
    except StaticCameraError as exc:
        raise VdError(f"static camera: {exc} (pure rotation, no baseline to triangulate); "
                      "rerun with --rotation-only for the rotation-only solution (the camera "
                      "pans about a fixed centre)", file=source) from None
    except ReconstructionError as exc:
        raise VdError(str(exc), file=source) from None
    warnings += rec.warnings
    # world: camera-0 frame flipped to Y up / -Z forward, then scaled
    if opts.known_distance is not None:
        d = _known_scale(frames, opts.known_distance, rec.R, rec.t,
                         np.array([[rec.focal_px, 0, pp[0]], [0, rec.focal_px, pp[1]],
                                   [0, 0, 1.0]]), opts.klt, source)
        scale = opts.known_distance.meters / d
    else:
        seen = ~np.isnan(tr.xy[0, rec.point_track, 0])
        depth = (rec.points[seen] @ rec.R[0].T + rec.t[0])[:, 2] if np.any(seen) else \
            np.linalg.norm(rec.points, axis=1)
        scale = 1.0 / float(np.median(depth))
    R = rec.R @ _FLIP
    t = rec.t * scale
    points = (rec.points @ _FLIP) * scale
    K = np.array([[rec.focal_px, 0, pp[0]], [0, rec.focal_px, pp[1]], [0, 0, 1.0]])
    return CameraTrack(R, t, K, size, float(fps), points, rec.rms_px, rec.observations,
                       rec.focal_std_px, focal is None, opts.known_distance is not None,
                       False, [k + 1 for k in rec.keyframes], tr.xy.shape[1], warnings)


def _self_calibrate(xy: Array, size: tuple[int, int], pp: Array, opts: TrackOptions,
                    progress: Callable[[int], None]):
    """Self-calibration: a quick reconstruction with each start focal length (multiples of
    max(W, H)), keep the one with the lowest reprojection RMS, then the full reconstruction
    from it with the focal length refined by the bundle adjustment (its standard deviation
    from the normal equations)."""
    best = None
    errors: list[ReconstructionError] = []
    for m in opts.focal_candidates:
        f0 = m * max(size)
        try:
            rec = reconstruct(xy, f0, pp, settings=opts.recon, free_focal=False, refine=False)
        except StaticCameraError:
            raise
        except ReconstructionError as exc:
            errors.append(exc)
            continue
        if best is None or rec.rms_all_px < best[1].rms_all_px:
            best = (f0, rec)
    if best is None:
        raise errors[0]
    return reconstruct(xy, best[0], pp, settings=opts.recon, free_focal=True,
                       progress=progress)


# ------------------------------------------------------------------------------------------
# USD


def write_camera_track(track: CameraTrack, out: str | os.PathLike[str], *,
                       camera_prim: str = "/Track/Camera", source: str = "",
                       start_frame: int = 1) -> str:
    """Write `track` to the new layer `out` (through the output guard, atomically): an
    animated UsdGeomCamera at `camera_prim` (one ``xformOp:transform`` and clippingRange
    sample per frame at time codes start_frame, start_frame + 1, ...; the intrinsics from
    :meth:`vdusd.camera.CameraMatrix.to_usd` on the video's W×H pixel grid), its per-frame
    reprojection RMS as the float attribute ``vdusd:reprojectionRmsPx`` (pixels, one sample
    per frame), the background points as a guide UsdGeomPoints (purpose guide) beside it,
    ``BackgroundPoints`` under the camera's parent (an untransformed Xform, the stage's
    default prim), or ``<camera_prim>_Points`` for a camera at the root, and customData
    ``vdusd:track`` on the camera (source, focal, focal std when self-calibrated, fps, scale
    known, rotation only, keyframes). Stage metadata: timeCodesPerSecond =
    framesPerSecond = the video's fps, start/end time codes, upAxis Y, metersPerUnit 1.
    Returns the camera prim path."""
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    from vdusd.atomic import check_output_path, export_layer
    from vdusd.camera import CameraMatrix
    from vdusd.camera.matrix import usd_camera_params

    out_path = check_output_path(out)
    if out_path.suffix not in (".usda", ".usdc", ".usd"):
        raise VdError("output must end in .usda, .usdc or .usd", file=str(out_path))
    check_camera_prim(camera_prim)
    stage = Usd.Stage.CreateInMemory()
    n = track.frames
    fps = float(track.fps)
    stage.SetTimeCodesPerSecond(fps)
    stage.SetFramesPerSecond(fps)
    stage.SetStartTimeCode(float(start_frame))
    stage.SetEndTimeCode(float(start_frame + n - 1))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    Ps = track.matrices()
    pts = track.points if len(track.points) else None
    cams = [CameraMatrix.from_matrix(P, track.image_size) for P in Ps]
    cam_path = Sdf.Path(camera_prim)
    parent = cam_path.GetParentPath()
    if parent != Sdf.Path.absoluteRootPath:
        for prefix in parent.GetPrefixes():
            UsdGeom.Xform.Define(stage, prefix)
        points_path = parent.AppendChild("BackgroundPoints")
    else:
        points_path = Sdf.Path(f"{camera_prim}_Points")
    cam = cams[0].to_usd(stage, camera_prim, points=pts)
    stage.SetDefaultPrim(stage.GetPrimAtPath(cam_path.GetPrefixes()[0]))
    xf = UsdGeom.Xformable(cam).GetOrderedXformOps()[0]
    clip = cam.GetClippingRangeAttr()
    rms_attr = cam.GetPrim().CreateAttribute(RMS_ATTR, Sdf.ValueTypeNames.Float, custom=True)
    rms_attr.SetDocumentation("per-frame reprojection RMS of the tracked background points "
                              "(pixels of the video frame)")
    for i, P in enumerate(cams):
        tc = Usd.TimeCode(float(start_frame + i))
        prm = usd_camera_params(np.asarray(P), track.image_size, points=pts)
        xf.Set(Gf.Matrix4d(prm.camera_to_frame.tolist()), tc)
        clip.Set(Gf.Vec2f(*prm.clipping_range), tc)
        rms_attr.Set(float(track.rms_px[i]), tc)
    info = {
        "source": source,
        "frames": n,
        "fps": fps,
        "startFrame": int(start_frame),
        "focalPx": float(track.focal_px),
        "selfCalibrated": bool(track.self_calibrated),
        "scaleKnown": bool(track.scale_known),
        "rotationOnly": bool(track.rotation_only),
        "keyframes": Vt.IntArray([int(k) for k in track.keyframes]),
        "rmsPx": float(track.rms_all_px),
    }
    if np.isfinite(track.focal_std_px):
        info["focalStdPx"] = float(track.focal_std_px)
    cam.GetPrim().SetCustomDataByKey(TRACK_KEY, info)
    if pts is not None:
        gp = UsdGeom.Points.Define(stage, points_path)
        P32 = Vt.Vec3fArray.FromNumpy(np.asarray(pts, np.float32))
        diag = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
        # one width per point (USD's extent computation of Points needs vertex widths)
        widths = Vt.FloatArray.FromNumpy(np.full(len(pts), max(diag * 0.004, 1e-6),
                                                 np.float32))
        gp.CreatePointsAttr(P32)
        gp.CreateWidthsAttr(widths)
        gp.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
        gp.CreateExtentAttr(UsdGeom.Points.ComputeExtent(P32, widths))
        UsdGeom.Imageable(gp).CreatePurposeAttr(UsdGeom.Tokens.guide)
    export_layer(stage.GetRootLayer(), out_path,
                 comment=f"vdusd track-camera {os.path.basename(source)}".strip())
    return camera_prim


def check_camera_prim(camera_prim: str) -> None:
    """VdError unless `camera_prim` is an absolute prim path other than the root, without
    variant selections (e.g. /Track/Camera)."""
    from pxr import Sdf

    ok = Sdf.Path.IsValidPathString(camera_prim)
    path = Sdf.Path(camera_prim) if ok else Sdf.Path()
    if not ok or not path.IsAbsolutePath() or not path.IsPrimPath() \
            or path.ContainsPrimVariantSelection():
        raise VdError(f"--camera-prim {camera_prim!r} is not an absolute prim path (expected "
                      "e.g. /Track/Camera)")


def summary(track: CameraTrack, camera_prim: str, out: str) -> dict:
    """The --json summary of a tracked camera."""
    return {"output": str(out), "camera_prim": camera_prim, "frames": track.frames,
            "fps": track.fps, "image_size": list(track.image_size),
            "rms_px": [float(v) for v in track.rms_px], "rms_all_px": track.rms_all_px,
            "focal_px": track.focal_px,
            "focal_std_px": None if np.isnan(track.focal_std_px) else track.focal_std_px,
            "self_calibrated": track.self_calibrated, "scale_known": track.scale_known,
            "rotation_only": track.rotation_only, "points": len(track.points),
            "tracks": track.tracks, "keyframes": track.keyframes,
            "warnings": list(track.warnings)}


def load_calibration(path: str) -> Array:
    """K (3×3, pixels) from K.json: ``{"K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]}`` or
    ``{"focal_px": F, "principal_point": [cx, cy]}`` (optional ``image`` for checks).
    VdError naming the JSON path otherwise."""
    from vdusd import json_input as ji

    doc = ji.load_json(path, what="a calibration K.json")
    if not isinstance(doc, dict):
        raise ji.fail(path, (), "expected an object with K or focal_px")
    if "K" in doc:
        rows = ji.at(doc, ("K",), path, list, expected="a 3x3 matrix")
        if len(rows) != 3:
            raise ji.fail(path, ("K",), "expected 3 rows")
        K = np.array([ji.vector(r, 3, path, ("K", i)) for i, r in enumerate(rows)])
        if not (K[0, 0] > 0 and K[1, 1] > 0) or np.any(K[2] != [0, 0, 1]) or K[1, 0] != 0:
            raise ji.fail(path, ("K",), "expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]] "
                          "with fx, fy > 0")
        return K
    f = ji.number(ji.at(doc, ("focal_px",), path, (int, float),
                        expected="the focal length in pixels"), path, ("focal_px",),
                  low=1e-9, what="a focal length in pixels > 0")
    c = ji.vector(ji.at(doc, ("principal_point",), path, list,
                        expected="the principal point [cx, cy] in pixels"), 2, path,
                  ("principal_point",))
    return np.array([[f, 0, c[0]], [0, f, c[1]], [0, 0, 1.0]])


def check_size(K: Array | None, mask: MaskKeys | None, size: Sequence[int], source: str
               ) -> None:
    """VdError when the mask was drawn on another image size than the video's (its pixels
    are rescaled only when the aspect ratios agree)."""
    if mask is None:
        return
    mw, mh = mask.image_size
    w, h = size
    if abs(mw / mh - w / h) > 1e-3 * (w / h):
        raise VdError(f"the mask is for a {mw}x{mh} image; the video {source} is {w}x{h} "
                      "(another aspect ratio)", file=mask.file)


__all__ = ["CameraTrack", "KnownDistance", "TrackOptions", "check_camera_prim", "check_size",
           "intrinsics", "load_calibration", "parse_known_distance", "summary", "track_camera",
           "write_camera_track"]
