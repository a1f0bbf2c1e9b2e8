"""KLT feature tracks on the static background of a video (book §4.3.1).

:func:`track_features` detects Shi–Tomasi corners (``cv2.goodFeaturesToTrack``) outside the
mask, follows them frame to frame with pyramidal Lucas–Kanade (``cv2.calcOpticalFlowPyrLK``),
keeps a track only while the forward–backward check holds (tracking the new position back to
the previous frame lands within ``fb_max_px`` of where it started), while it stays outside
the mask and inside the image, and while it agrees with the epipolar geometry of the frame
pair (a RANSAC fundamental matrix, which drops points on anything else that moves), and
re-detects corners where the tracks have thinned out.

The result is a dense observation table: ``Tracks.xy`` (N_frames, N_tracks, 2) in vdusd
pixels (origin at the top-left corner of the image, the top-left pixel's centre at
(0.5, 0.5), y down), NaN where a track is not observed. A track is one contiguous run of
frames.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from vdusd.authoring.video.video_io import vd_pixels

Array = np.ndarray


@dataclass(frozen=True)
class KltSettings:
    """Tracker settings (pixels of the video's frames)."""

    max_corners: int = 400
    quality: float = 0.005
    min_distance_px: float = 8.0
    block_size: int = 7
    window_px: int = 11
    pyramid_levels: int = 3
    fb_max_px: float = 0.5
    epipolar_px: float = 1.5
    redetect_fraction: float = 0.8
    mask_margin_px: int = 4


@dataclass
class Tracks:
    """Observations ``xy`` (N_frames, N_tracks, 2) in vdusd pixels, NaN where unobserved;
    ``detected`` (N_frames,) new tracks started on each frame; ``kept_fb`` / ``dropped_fb``
    counts of the forward–backward check over the video."""

    xy: Array
    detected: Array
    dropped_fb: int
    dropped_epipolar: int

    @property
    def visible(self) -> Array:
        """Boolean (N_frames, N_tracks): the track is observed on the frame."""
        return ~np.isnan(self.xy[..., 0])


def _detect(gray: Array, forbid: Array, s: KltSettings, n: int) -> Array:
    """Up to `n` corners (m, 2) in OpenCV pixels where `forbid` is False."""
    import cv2

    if n <= 0:
        return np.zeros((0, 2), np.float32)
    allowed = (~forbid).astype(np.uint8) * 255
    pts = cv2.goodFeaturesToTrack(gray, maxCorners=int(n), qualityLevel=s.quality,
                                  minDistance=s.min_distance_px, mask=allowed,
                                  blockSize=s.block_size)
    if pts is None:
        return np.zeros((0, 2), np.float32)
    pts = pts.reshape(-1, 2)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 20, 0.01)
    return cv2.cornerSubPix(gray, pts.astype(np.float32), (4, 4), (-1, -1), crit)


def _forbidden(mask: Array | None, shape: tuple[int, int], pts: Array, s: KltSettings) -> Array:
    """Where no new corner may start: the mask and discs around the live tracks (OpenCV
    pixels), so re-detection fills the gaps."""
    import cv2

    forbid = np.zeros(shape, np.uint8)
    if mask is not None:
        forbid[mask] = 1
    r = round(s.min_distance_px)
    for x, y in np.round(pts).astype(int):
        cv2.circle(forbid, (int(x), int(y)), r, 1, -1)
    return forbid.astype(bool)


def track_features(frames: Array, masks: Array | None = None,
                   settings: KltSettings | None = None,
                   progress: Callable[[int], None] | None = None) -> Tracks:
    """KLT tracks of the uint8 grey `frames` (N, H, W) outside `masks` (bool (N, H, W), True =
    masked out: the moving character), see the module docstring. `progress(i)` is called
    after frame i (0-based)."""
    import cv2

    s = settings or KltSettings()
    n_frames, h, w = frames.shape
    lk = {"winSize": (s.window_px, s.window_px), "maxLevel": s.pyramid_levels,
          "criteria": (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.01)}
    margin = np.ones((3, 3), np.uint8)

    def grown(i: int) -> Array | None:
        if masks is None:
            return None
        m = masks[i].astype(np.uint8)
        if s.mask_margin_px > 0:
            m = cv2.dilate(m, margin, iterations=int(s.mask_margin_px))
        return m.astype(bool)

    columns: list[Array] = []  # per track: (N_frames, 2) in OpenCV pixels
    detected = np.zeros(n_frames, np.int64)
    m0 = grown(0)
    pts = _detect(frames[0], _forbidden(m0, (h, w), np.zeros((0, 2)), s), s, s.max_corners)
    ids = list(range(len(pts)))
    for _ in ids:
        columns.append(np.full((n_frames, 2), np.nan))
    for k, p in zip(ids, pts, strict=True):
        columns[k][0] = p
    detected[0] = len(pts)
    target = len(pts)
    dropped_fb = dropped_ep = 0
    if progress:
        progress(0)
    for i in range(1, n_frames):
        prev, cur = frames[i - 1], frames[i]
        mi = grown(i)
        if len(pts):
            p0 = pts.reshape(-1, 1, 2).astype(np.float32)
            p1, st1, _ = cv2.calcOpticalFlowPyrLK(prev, cur, p0, None, **lk)
            pb, st2, _ = cv2.calcOpticalFlowPyrLK(cur, prev, p1, None, **lk)
            p1, pb = p1.reshape(-1, 2), pb.reshape(-1, 2)
            fb = np.linalg.norm(pb - pts, axis=1)
            ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb <= s.fb_max_px)
            dropped_fb += int(np.sum((st1.ravel() == 1) & ~ok))
            inside = (p1[:, 0] >= 0) & (p1[:, 1] >= 0) & (p1[:, 0] <= w - 1) & \
                (p1[:, 1] <= h - 1)
            ok &= inside
            if mi is not None and np.any(ok):
                xi = np.clip(np.round(p1[:, 0]).astype(int), 0, w - 1)
                yi = np.clip(np.round(p1[:, 1]).astype(int), 0, h - 1)
                ok &= ~mi[yi, xi]
            if np.sum(ok) >= 8:
                F, inl = cv2.findFundamentalMat(pts[ok], p1[ok], cv2.FM_RANSAC,
                                                s.epipolar_px, 0.999)
                if F is not None and inl is not None:
                    good = inl.ravel().astype(bool)
                    dropped_ep += int(np.sum(~good))
                    idx = np.nonzero(ok)[0]
                    ok[idx[~good]] = False
            keep = np.nonzero(ok)[0]
            ids = [ids[k] for k in keep]
            pts = p1[keep]
            for k, p in zip(ids, pts, strict=True):
                columns[k][i] = p
        if len(pts) < s.redetect_fraction * max(target, 1):
            new = _detect(cur, _forbidden(mi, (h, w), pts, s), s, s.max_corners - len(pts))
            start = len(columns)
            for j, p in enumerate(new):
                col = np.full((n_frames, 2), np.nan)
                col[i] = p
                columns.append(col)
                ids.append(start + j)
            pts = np.concatenate([pts.reshape(-1, 2), new.reshape(-1, 2)]).astype(np.float32)
            detected[i] = len(new)
            target = max(target, len(pts))
        if progress:
            progress(i)
    xy = vd_pixels(np.stack(columns, axis=1)) if columns else np.zeros((n_frames, 0, 2))
    return Tracks(xy, detected, dropped_fb, dropped_ep)


__all__ = ["KltSettings", "Tracks", "track_features"]
