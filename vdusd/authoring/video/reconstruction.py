"""Keyframe-based incremental reconstruction of a tracked camera (book §4.3.1).

Input: KLT tracks (:class:`vdusd.authoring.video.klt.Tracks`, vdusd pixels) and intrinsics K
(pixels; square pixels, principal point fixed). Steps:

1. **Initial pair.** Frame 1 and the first later frame whose essential matrix (RANSAC,
   ``cv2.findEssentialMat`` / ``cv2.recoverPose``) gives a median triangulation angle of at
   least ``init_angle_deg``; the points seen by both are triangulated. When no frame gets a
   measurable baseline (median angle below ``static_angle_deg`` everywhere) the camera only
   rotates: :class:`StaticCameraError` (the rotation-only solution is
   :func:`rotation_only`).
2. **Incremental registration.** Every other frame is placed by PnP with RANSAC on the
   triangulated tracks it sees (``cv2.solvePnPRansac``, refined by ``cv2.solvePnPRefineLM``
   on the inliers). A frame becomes a *keyframe* when the triangulated points it sees drop
   below ``keyframe_fraction`` of the last keyframe's, or its median image motion since the
   last keyframe exceeds ``keyframe_motion`` of the image diagonal; at a keyframe the tracks
   not yet triangulated are triangulated between their first registered observation and the
   keyframe (angle ≥ ``min_angle_deg``, in front of both cameras, reprojection ≤
   ``max_error_px``) and the keyframes are bundle-adjusted: the last ``local_window`` of them,
   with the two before them held fixed (a windowed adjustment, its cost bounded).
3. **Global bundle adjustment** of every frame and point over all observations
   (:mod:`vdusd.authoring.video.bundle`), then observations farther than ``max_error_px``
   (or four robust standard deviations) are dropped and the adjustment repeated. A video of
   more than ``max_adjusted_frames`` frames adjusts only its keyframes and evenly spaced
   frames up to that count (the dense camera × point block of the adjustment grows with the
   frames); every other frame is then **resected** on the adjusted points (:func:`resect`:
   the registration pose refined by Levenberg–Marquardt over its inliers), the points are
   re-triangulated from the inlier observations of all frames with the cameras fixed
   (:func:`refine_points`) and every frame is resected once more.

All pixels are vdusd's (top-left pixel centre at (0.5, 0.5)) and K is in the same pixels;
OpenCV's geometry functions get them unshifted (only image sampling needs OpenCV's pixels).

Poses are world to camera (x_c = R X + t; camera x right, y down, z forward); the world is
the first frame's camera frame and its scale is arbitrary (the initial pair's baseline is 1).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from vdusd.authoring.video.bundle import bundle_adjust

Array = np.ndarray


class ReconstructionError(ValueError):
    """The tracks do not determine the cameras (message says why and on which frame)."""


class StaticCameraError(ReconstructionError):
    """No baseline: the camera only rotates (or stands still) over the video."""


@dataclass(frozen=True)
class ReconSettings:
    """Settings of :func:`reconstruct` (angles in degrees, errors in pixels)."""

    init_angle_deg: float = 3.0
    static_angle_deg: float = 0.5
    min_angle_deg: float = 1.5
    ransac_px: float = 1.0
    max_error_px: float = 2.5
    min_points: int = 20
    keyframe_fraction: float = 0.7
    keyframe_motion: float = 0.08
    loss_scale_px: float = 1.0
    local_window: int = 10
    """Each new keyframe bundle-adjusts the last `local_window` keyframes with the two
    keyframes before them held fixed (all keyframes, the first fixed, while there are at most
    local_window + 2): a windowed adjustment whose cost does not grow with the video."""
    max_adjusted_frames: int = 48
    """The global bundle adjustment adjusts every frame of a video of up to this many frames.
    A longer video adjusts its keyframes and evenly spaced frames up to this count (all the
    keyframes if there are more) and resects the other frames on the adjusted points (PnP and
    a per-frame refinement); the points are then re-triangulated from every frame and all
    frames resected once more (:func:`adjusted_frames`, :func:`resect`, :func:`refine_points`).
    """


@dataclass
class Reconstruction:
    """The reconstructed cameras and points.

    R (N, 3, 3), t (N, 3): world-to-camera poses of every frame; focal_px, pp (2,): the
    intrinsics; focal_std_px: standard deviation of a self-calibrated focal length (NaN when
    it was given); points (M, 3) in the world; point_track (M,): the track index of each
    point; rms_px (N,): each frame's reprojection RMS over its inlier observations;
    observations (N,): their counts; keyframes: frame indices (0-based); warnings."""

    R: Array
    t: Array
    focal_px: float
    pp: Array
    points: Array
    point_track: Array
    rms_px: Array
    observations: Array
    keyframes: list[int]
    focal_std_px: float = float("nan")
    warnings: list[str] = field(default_factory=list)

    @property
    def centers(self) -> Array:
        """Camera centres (N, 3) in the world: C = −Rᵀ t."""
        return -np.einsum("nji,nj->ni", self.R, self.t)

    @property
    def rms_all_px(self) -> float:
        """Reprojection RMS over every inlier observation (pixels)."""
        n = np.maximum(self.observations, 0)
        return float(np.sqrt(np.sum(self.rms_px ** 2 * n) / max(np.sum(n), 1)))


def _K(f: float, pp: Array) -> Array:
    return np.array([[f, 0, pp[0]], [0, f, pp[1]], [0, 0, 1.0]])


def _pix(xy: Array) -> Array:
    """Pixels for OpenCV's geometry functions (essential matrix, homography, PnP): vdusd
    pixels as they are, float64. These functions only need the points and K in the same
    pixel coordinates, and K is in vdusd's (principal point (W/2, H/2) for a centred one), so
    no pixel-centre shift is applied (that is for sampling images: video_io.cv_pixels)."""
    return np.ascontiguousarray(xy, dtype=np.float64)


def triangulate(P1: Array, P2: Array, x1: Array, x2: Array) -> Array:
    """Linear (DLT) triangulation of pixel pairs x1, x2 (n, 2) seen by 3×4 cameras P1, P2:
    points (n, 3); vectorised over the points."""
    A = np.stack([x1[:, 0, None] * P1[2] - P1[0], x1[:, 1, None] * P1[2] - P1[1],
                  x2[:, 0, None] * P2[2] - P2[0], x2[:, 1, None] * P2[2] - P2[1]], axis=1)
    A /= np.linalg.norm(A, axis=2, keepdims=True)
    _, _, vt = np.linalg.svd(A)
    X = vt[:, -1]
    with np.errstate(divide="ignore", invalid="ignore"):
        return X[:, :3] / X[:, 3:4]


def _reproject(K: Array, R: Array, t: Array, X: Array) -> tuple[Array, Array]:
    Xc = X @ R.T + t
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = Xc[:, :2] / Xc[:, 2:3] * K[0, 0] + K[:2, 2]
    return xy, Xc[:, 2]


def _angles_deg(C1: Array, C2: Array | np.ndarray, X: Array) -> Array:
    a = X - C1
    b = X - C2
    cos = np.sum(a * b, axis=-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _center(R: Array, t: Array) -> Array:
    return -R.T @ t


def _two_view(x0: Array, x1: Array, K: Array, s: ReconSettings
              ) -> tuple[Array, Array, Array, float] | None:
    """(R, t, inlier mask, median triangulation angle) of the pair, or None."""
    import cv2

    if len(x0) < max(s.min_points, 8):
        return None
    E, inl = cv2.findEssentialMat(_pix(x0), _pix(x1), K, cv2.RANSAC, 0.999, s.ransac_px)
    if E is None or E.shape != (3, 3):
        return None
    _, R, t, inl2 = cv2.recoverPose(E, _pix(x0), _pix(x1), K, mask=inl.copy())
    ok = inl2.ravel() > 0
    if np.sum(ok) < s.min_points:
        return None
    t = t.ravel()
    X = triangulate(K @ np.c_[np.eye(3), np.zeros(3)], K @ np.c_[R, t], x0[ok], x1[ok])
    ang = _angles_deg(np.zeros(3), _center(R, t), X)
    return R, t, ok, float(np.nanmedian(ang))


def _rotation_pairs(xy: Array) -> list[tuple[Array, Array]]:
    """Per frame i ≥ 1: the pixels (a, b) of the tracks shared with frame i − 1 that are
    inliers of a RANSAC homography (2 px) between the two frames."""
    import cv2

    pairs = []
    for i in range(1, xy.shape[0]):
        common = ~np.isnan(xy[i - 1, :, 0]) & ~np.isnan(xy[i, :, 0])
        a, b = xy[i - 1, common], xy[i, common]
        if len(a) < 4:
            raise ReconstructionError(f"frame {i + 1}: {len(a)} features tracked from the "
                                      "previous frame, too few for a rotation")
        _, inl = cv2.findHomography(_pix(a), _pix(b), cv2.RANSAC, 2.0)
        ok = inl.ravel() > 0 if inl is not None else np.ones(len(a), bool)
        pairs.append((a[ok], b[ok]))
    return pairs


def _chain_rotations(pairs: list[tuple[Array, Array]], focal_px: float, pp: Array
                     ) -> tuple[Array, Array, Array]:
    """(rotations (N, 3, 3), per-frame RMS (N,), squared errors per pair) of the pairs'
    rotations chained frame to frame (Kabsch on unit rays) for one focal length."""
    Kinv = np.linalg.inv(_K(focal_px, pp))
    n = len(pairs) + 1
    Rs = np.zeros((n, 3, 3))
    Rs[0] = np.eye(3)
    rms = np.zeros(n)
    sse = np.zeros(n)
    for i, (a, b) in enumerate(pairs, start=1):
        ra = np.c_[a, np.ones(len(a))] @ Kinv.T
        rb = np.c_[b, np.ones(len(b))] @ Kinv.T
        ra /= np.linalg.norm(ra, axis=1, keepdims=True)
        rb /= np.linalg.norm(rb, axis=1, keepdims=True)
        Rr = Rotation.align_vectors(rb, ra)[0].as_matrix()
        Rs[i] = Rr @ Rs[i - 1]
        proj = ra @ Rr.T
        e2 = np.sum((proj[:, :2] / proj[:, 2:3] * focal_px + pp - b) ** 2, axis=1)
        sse[i] = float(np.sum(e2))
        rms[i] = float(np.sqrt(np.mean(e2)))
    rms[0] = rms[1] if n > 1 else 0.0
    return Rs, rms, sse


def rotation_only(xy: Array, focal_px: float | None, pp: Array
                  ) -> tuple[Array, Array, float, float]:
    """The rotation-only solution of a camera that does not translate: (rotations (N, 3, 3)
    relative to the first frame (camera axes), each frame's RMS (pixels) of the tracks of the
    previous frame mapped through its rotation, the focal length, its standard deviation).

    The rotations are chained frame to frame from the rotation that best maps the tracks'
    unit rays (Kabsch, on the inliers of a RANSAC homography). Without `focal_px` the focal
    length is the one that minimises the summed squared mapping errors (a bounded scalar
    search over 0.3–3 × max(W, H), W×H taken as twice the principal point), and its
    standard deviation comes from the curvature of that sum (σ² = 2 s² / SSE''(f), s² the
    residual variance); with `focal_px` the deviation is NaN."""
    from scipy.optimize import minimize_scalar

    pairs = _rotation_pairs(xy)
    std = float("nan")
    if focal_px is None:
        m = 2.0 * float(max(pp))

        def cost(logf: float) -> float:
            return float(np.sum(_chain_rotations(pairs, float(np.exp(logf)), pp)[2]))

        res = minimize_scalar(cost, bounds=(np.log(0.3 * m), np.log(3.0 * m)),
                              method="bounded", options={"xatol": 1e-5})
        focal_px = float(np.exp(res.x))
        h = 1e-3 * focal_px
        sse = [float(np.sum(_chain_rotations(pairs, focal_px + d, pp)[2]))
               for d in (-h, 0.0, h)]
        curv = (sse[0] - 2 * sse[1] + sse[2]) / h ** 2
        nres = 2 * sum(len(a) for a, _ in pairs)
        s2 = sse[1] / max(nres - 3 * len(pairs) - 1, 1)
        if curv > 0:
            std = float(np.sqrt(2.0 * s2 / curv))
    Rs, rms, _ = _chain_rotations(pairs, float(focal_px), pp)
    return Rs, rms, float(focal_px), std


def _pnp(X: Array, x: Array, K: Array, guess: tuple[Array, Array] | None, s: ReconSettings
         ) -> tuple[Array, Array, Array] | None:
    """(R, t, inlier mask) of a frame from 3D-2D matches, or None."""
    import cv2

    if len(X) < 6:
        return None
    kw = {}
    if guess is not None:
        kw = {"rvec": cv2.Rodrigues(guess[0])[0].copy(), "tvec": guess[1].reshape(3, 1).copy(),
              "useExtrinsicGuess": True}
    ok, rvec, tvec, inl = cv2.solvePnPRansac(X, _pix(x), K, None,
                                             reprojectionError=2.0 * s.ransac_px,
                                             iterationsCount=200, confidence=0.999,
                                             flags=cv2.SOLVEPNP_ITERATIVE, **kw)
    if not ok or inl is None or len(inl) < 6:
        return None
    idx = inl.ravel()
    rvec, tvec = cv2.solvePnPRefineLM(X[idx], _pix(x[idx]), K, None, rvec, tvec)
    mask = np.zeros(len(X), bool)
    mask[idx] = True
    return cv2.Rodrigues(rvec)[0], tvec.ravel(), mask


def _observations(xy: Array, frames: list[int], tracks: Array) -> tuple[Array, Array, Array]:
    """(camera index into `frames`, point index into `tracks`, pixels) of every observation
    of the tracks on the frames."""
    sub = xy[np.asarray(frames)][:, tracks]
    vis = ~np.isnan(sub[..., 0])
    ci, pi = np.nonzero(vis)
    return ci, pi, sub[ci, pi]


def _adjust(xy: Array, frames: list[int], R: Array, t: Array, X: dict[int, Array], f: float,
            pp: Array, s: ReconSettings, *, free_focal: bool = False, fixed_first: bool = True,
            max_iterations: int = 20, min_views: int = 0, n_fixed: int | None = None):
    """Bundle-adjust the poses of `frames` and the points X (track -> point) over the
    observations on those frames (the points seen on at least `min_views` of them), the
    first `n_fixed` frames held (default: the first one with `fixed_first`); updates R, t, X
    in place; the result and its inputs."""
    tracks = np.array(sorted(X), dtype=np.int64)
    if min_views > 0:
        seen = np.sum(~np.isnan(xy[np.asarray(frames)][:, tracks, 0]), axis=0)
        tracks = tracks[seen >= min_views]
    ci, pi, obs = _observations(xy, frames, tracks)
    rv = Rotation.from_matrix(R[frames]).as_rotvec()
    res = bundle_adjust(rv, t[frames], np.stack([X[k] for k in tracks]), f, pp, ci, pi, obs,
                        fixed=tuple(range(n_fixed)) if n_fixed is not None else
                        ((0,) if fixed_first else ()), free_focal=free_focal,
                        loss_scale_px=s.loss_scale_px, max_iterations=max_iterations)
    R[frames] = Rotation.from_rotvec(res.rvecs).as_matrix()
    t[frames] = res.tvecs
    for k, p in zip(tracks, res.points, strict=True):
        X[int(k)] = p

    return res, tracks, ci, pi


def adjusted_frames(n: int, keyframes: list[int], cap: int) -> list[int]:
    """The frames (0-based, ascending) the global adjustment of an n-frame video adjusts: all
    of them when n <= `cap`, else the keyframes, the first and last frame and evenly spaced
    frames between them up to `cap` frames in all."""
    if n <= cap:
        return list(range(n))
    chosen = {0, n - 1, *keyframes}
    extra = cap - len(chosen)
    if extra > 0:
        chosen.update(int(k) for k in np.linspace(0, n - 1, extra + 2)[1:-1].round())
    return sorted(chosen)


def resect(X: Array, x: Array, K: Array, guess: tuple[Array, Array] | None,
           s: ReconSettings, *, iterations: int = 3
           ) -> tuple[Array, Array, Array, float] | None:
    """The pose of one frame from its 3D-2D matches: points X (M, 3) in the world, pixels x
    (M, 2) (vdusd pixels, K in the same), starting from `guess` (R, t) (PnP with RANSAC when
    None), refined by Levenberg–Marquardt on the reprojection error (cv2.solvePnPRefineLM)
    over the inliers: the matches in front of the camera within max(max_error_px, 4 robust σ),
    re-chosen after each refinement. Returns (R, t, inlier mask (M,), inlier RMS px) or None
    when fewer than 6 matches agree."""
    import cv2

    X = np.ascontiguousarray(X, dtype=np.float64)
    x = _pix(x)
    if len(X) < 6:
        return None
    if guess is None:
        res = _pnp(X, x, K, None, s)
        if res is None:
            return None
        guess = (res[0], res[1])
    rvec = cv2.Rodrigues(np.asarray(guess[0], np.float64))[0]
    tvec = np.asarray(guess[1], np.float64).reshape(3, 1).copy()
    px, z = _reproject(K, guess[0], np.asarray(guess[1], float), X)
    err = np.linalg.norm(px - x, axis=1)
    keep = (z > 0) & (err <= 4.0 * s.max_error_px)
    if keep.sum() < 6:
        keep = z > 0
    for _ in range(max(1, iterations)):
        if keep.sum() < 6:
            return None
        rvec, tvec = cv2.solvePnPRefineLM(X[keep], x[keep], K, None, rvec, tvec)
        Rm = cv2.Rodrigues(rvec)[0]
        px, z = _reproject(K, Rm, tvec.ravel(), X)
        err = np.linalg.norm(px - x, axis=1)
        sigma = 1.4826 * float(np.median(err[keep])) / 1.1774
        new = (z > 0) & (err <= max(s.max_error_px, 4.0 * sigma))
        if np.array_equal(new, keep):
            break
        keep = new
    if keep.sum() < 6:
        return None
    return (cv2.Rodrigues(rvec)[0], tvec.ravel().copy(), keep,
            float(np.sqrt(np.mean(err[keep] ** 2))))


def refine_points(X: Array, R: Array, t: Array, K: Array, cam: Array, pt: Array, obs: Array,
                  *, loss_scale_px: float = 1.0, iterations: int = 4) -> Array:
    """The points X (M, 3) re-triangulated from their observations ``obs[k]`` (vdusd pixels)
    in cameras ``cam[k]`` (world to camera R (N, 3, 3), t (N, 3), intrinsics K) with the
    cameras fixed: Gauss–Newton on each point's Huber-weighted (scale `loss_scale_px`)
    reprojection error, all points at once (3×3 systems). Points seen fewer than twice, or
    whose system is singular (no baseline), keep their position."""
    X = np.array(X, dtype=np.float64)
    m = len(X)
    f = np.array([K[0, 0], K[1, 1]])
    pp = K[:2, 2]
    count = np.bincount(pt, minlength=m)
    movable = count >= 2
    for _ in range(iterations):
        Rc = R[cam]
        Xc = np.einsum("nij,nj->ni", Rc, X[pt]) + t[cam]
        z = Xc[:, 2]
        u, v = Xc[:, 0] / z, Xc[:, 1] / z
        r = np.c_[u, v] * f + pp - obs
        e = np.linalg.norm(r, axis=1)
        w = np.where(e <= loss_scale_px, 1.0, loss_scale_px / np.maximum(e, 1e-12))
        w = np.where(z > 0, w, 0.0)
        Jc = np.zeros((len(cam), 2, 3))
        Jc[:, 0, 0] = f[0] / z
        Jc[:, 0, 2] = -f[0] * u / z
        Jc[:, 1, 1] = f[1] / z
        Jc[:, 1, 2] = -f[1] * v / z
        J = Jc @ Rc
        A = np.zeros((m, 3, 3))
        b = np.zeros((m, 3))
        np.add.at(A, pt, w[:, None, None] * np.einsum("nki,nkj->nij", J, J))
        np.add.at(b, pt, w[:, None] * np.einsum("nki,nk->ni", J, r))
        ok = movable & (np.linalg.matrix_rank(A, tol=1e-9 * np.maximum(
            np.trace(A, axis1=1, axis2=2), 1e-300)) == 3)
        if not ok.any():
            break
        dX = np.zeros_like(X)
        dX[ok] = -np.linalg.solve(A[ok], b[ok][:, :, None])[:, :, 0]
        X += dX
        if np.abs(dX).max() <= 1e-10 * (np.abs(X).max() + 1e-12):
            break
    return X


def _resect_and_retriangulate(xy: Array, adjusted: list[int], R: Array, t: Array,
                              X: dict[int, Array], K: Array, s: ReconSettings) -> Array:
    """The frames outside `adjusted` resected on the adjusted points, then the points
    re-triangulated from the inlier observations of every frame and every frame but the
    first resected again; R, t, X updated in place. Returns the observation table with the
    outliers blanked (NaN)."""
    n = xy.shape[0]
    xy = xy.copy()
    tracks = np.array(sorted(X), dtype=np.int64)
    skip = set(adjusted)
    for rnd in range(2):
        P = np.stack([X[int(k)] for k in tracks])
        for i in range(1 if rnd else 0, n):
            if rnd == 0 and i in skip:
                continue
            seen = ~np.isnan(xy[i, tracks, 0])
            got = resect(P[seen], xy[i, tracks[seen]], K, (R[i], t[i]), s)
            if got is None:
                raise ReconstructionError(f"frame {i + 1}: fewer than 6 reconstructed "
                                          "features agree on a camera (too few features)")
            R[i], t[i] = got[0], got[1]
            bad = tracks[seen][~got[2]]
            xy[i, bad] = np.nan
        if rnd == 0:
            sub = xy[:, tracks]
            ci, pi = np.nonzero(~np.isnan(sub[..., 0]))
            P = refine_points(P, R, t, K, ci, pi, sub[ci, pi], loss_scale_px=s.loss_scale_px)
            for k, p in zip(tracks, P, strict=True):
                X[int(k)] = p
    return xy


def reconstruct(xy: Array, focal_px: float, pp: Array, *, settings: ReconSettings | None = None,
                free_focal: bool = False,
                progress: Callable[[int], None] | None = None,
                refine: bool = True) -> Reconstruction:
    """Cameras and points from tracks `xy` (N, T, 2; vdusd pixels, NaN = unobserved), see the
    module docstring. `focal_px` is the focal length (the start value with `free_focal`);
    `pp` the principal point (pixels). ReconstructionError / StaticCameraError when the
    tracks do not determine the cameras. `progress(i)` after each registered frame.
    ``refine=False`` stops after one global adjustment of at most 8 iterations, without the
    outlier pass (a quick score, e.g. for a focal length candidate).

    BLAS runs single-threaded here (threadpoolctl): the dense systems are small (6 unknowns
    per frame), and on a busy machine BLAS threads waiting for each other cost ten times
    the work."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _reconstruct(xy, focal_px, pp, settings, free_focal, progress, refine)


def _reconstruct(xy: Array, focal_px: float, pp: Array, settings: ReconSettings | None,
                 free_focal: bool, progress: Callable[[int], None] | None,
                 refine: bool = True) -> Reconstruction:
    s = settings or ReconSettings()
    n = xy.shape[0]
    pp = np.asarray(pp, float)
    f = float(focal_px)
    K = _K(f, pp)
    vis = ~np.isnan(xy[..., 0])
    warnings: list[str] = []

    _check_rotation_only(xy, vis, K, s)
    # 1. initial pair
    best = None
    angles = []
    for k in range(1, n):
        common = vis[0] & vis[k]
        if common.sum() < s.min_points:
            break
        tv = _two_view(xy[0, common], xy[k, common], K, s)
        if tv is None:
            continue
        angles.append(tv[3])
        if best is None or tv[3] > best[1][3]:
            best = (k, tv, common)
        if tv[3] >= s.init_angle_deg:
            best = (k, tv, common)
            break
    if best is None:
        raise ReconstructionError(f"frame 1 shares fewer than {s.min_points} tracked "
                                  "features with any later frame (too few features to "
                                  "initialise the reconstruction)")
    if best[1][3] < s.static_angle_deg:
        raise StaticCameraError(f"no baseline: the largest median triangulation angle from "
                                f"frame 1 is {best[1][3]:.2f} deg (expected at least "
                                f"{s.static_angle_deg:g}); the camera only rotates")
    k0, (R1, t1, inl, ang), common = best
    if ang < s.init_angle_deg:
        warnings.append(f"small initial baseline: median triangulation angle {ang:.2f} deg "
                        f"between frames 1 and {k0 + 1}")
    R = np.tile(np.eye(3), (n, 1, 1))
    t = np.zeros((n, 3))
    R[k0], t[k0] = R1, t1 / np.linalg.norm(t1)
    done = np.zeros(n, bool)
    done[[0, k0]] = True
    X: dict[int, Array] = {}
    first = np.nonzero(common)[0][inl]
    _triangulate_new(xy, first, 0, k0, R, t, K, X, s)
    if len(X) < s.min_points:
        raise ReconstructionError(f"only {len(X)} points triangulated from frames 1 and "
                                  f"{k0 + 1} (too few features)")
    keyframes = [0, k0]
    _adjust(xy, keyframes, R, t, X, f, pp, s)
    if progress:
        progress(2)

    # 2. incremental registration
    order = [*range(1, k0), *range(k0 + 1, n)]
    last_key = k0
    registered = 2
    for i in order:
        tracks = np.array([k for k in X if vis[i, k]], dtype=np.int64)
        guess_from = i - 1 if done[i - 1] else last_key
        res = None
        if len(tracks) >= 6:
            Xs = np.stack([X[int(k)] for k in tracks])
            res = _pnp(Xs, xy[i, tracks], K, (R[guess_from], t[guess_from]), s)
        if res is None or res[2].sum() < max(6, s.min_points // 2):
            got = 0 if res is None else int(res[2].sum())
            raise ReconstructionError(f"frame {i + 1}: {got} of {len(tracks)} reconstructed "
                                      "features agree on a camera (too few features; is the "
                                      "moving character masked?)")
        R[i], t[i] = res[0], res[1]
        done[i] = True
        registered += 1
        if i > k0:
            seen_key = sum(1 for k in X if vis[last_key, k])
            moved = _median_motion(xy, last_key, i)
            diag = float(np.hypot(*(2 * pp)))
            if len(tracks) < s.keyframe_fraction * seen_key or moved > s.keyframe_motion * diag:
                cand = np.nonzero(vis[i])[0]
                cand = np.array([k for k in cand if int(k) not in X], dtype=np.int64)
                _triangulate_pending(xy, cand, i, done, R, t, K, X, s)
                keyframes.append(i)
                keys = sorted(keyframes)
                if len(keys) > s.local_window + 2:
                    _adjust(xy, keys[-(s.local_window + 2):], R, t, X, f, pp, s,
                            max_iterations=10, min_views=2, n_fixed=2)
                else:
                    _adjust(xy, keys, R, t, X, f, pp, s, max_iterations=10)
                last_key = i
        if progress:
            progress(registered)

    # 3. global bundle adjustment with outlier rejection (of every frame, or for a long
    # video of the keyframes and evenly spaced frames: the others are resected after)
    frames = adjusted_frames(n, keyframes, s.max_adjusted_frames)
    views = 2 if len(frames) < n else 0
    for _ in range(2 if refine else 0):
        res, tracks, ci, pi = _adjust(xy, frames, R, t, X, f, pp, s, free_focal=free_focal,
                                      max_iterations=30, min_views=views)
        f = res.focal_px
        err = np.linalg.norm(res.residuals, axis=1)
        sigma = 1.4826 * float(np.median(err)) / 1.1774  # |r| of 2D Gaussian: median 1.18 s
        bad = err > max(s.max_error_px, 4.0 * sigma)
        if not np.any(bad):
            break
        # drop the bad observations by blanking them in a copy of the table
        xy = xy.copy()
        xy[np.asarray(frames)[ci[bad]], tracks[pi[bad]]] = np.nan
        counts = np.sum(~np.isnan(xy[:, tracks, 0]), axis=0)
        for k in tracks[counts < 2]:
            del X[int(k)]
    res, tracks, ci, pi = _adjust(xy, frames, R, t, X, f, pp, s, free_focal=free_focal,
                                  max_iterations=20 if refine else 8, min_views=views)
    f = res.focal_px
    fstd = res.focal_std_px
    if len(frames) < n:
        xy = _resect_and_retriangulate(xy, frames, R, t, X, _K(f, pp), s)
        tracks = np.array(sorted(X), dtype=np.int64)
        sub = xy[:, tracks]
        ci, pi = np.nonzero(~np.isnan(sub[..., 0]))
        P = np.stack([X[int(k)] for k in tracks])
        Xc = np.einsum("nij,nj->ni", R[ci], P[pi]) + t[ci]
        px = Xc[:, :2] / Xc[:, 2:3] * f + pp
        e2 = np.sum((px - sub[ci, pi]) ** 2, axis=1)
    else:
        e2 = np.sum(res.residuals ** 2, axis=1)
    nobs = np.bincount(ci, minlength=n)
    rms = np.sqrt(np.bincount(ci, weights=e2, minlength=n) / np.maximum(nobs, 1))
    pts = np.stack([X[int(k)] for k in tracks])
    return Reconstruction(R, t, f, pp, pts, tracks, rms, nobs, sorted(keyframes), fstd,
                          warnings)


def _check_rotation_only(xy: Array, vis: Array, K: Array, s: ReconSettings) -> None:
    """StaticCameraError when frame 1 and the farthest frame sharing enough tracks with it
    are related by the homography of a pure rotation: at least 90% of the shared tracks
    within 2·ransac_px of it, and K⁻¹ H K a scaled rotation (singular values within 2%)."""
    import cv2

    counts = np.sum(vis[0][None, :] & vis, axis=1)
    ok = np.nonzero(counts >= max(s.min_points, 8))[0]
    ok = ok[ok > 0]
    if len(ok) == 0:
        return
    k = int(ok[-1])
    common = vis[0] & vis[k]
    a, b = _pix(xy[0, common]), _pix(xy[k, common])
    Hm, _ = cv2.findHomography(a, b, cv2.RANSAC, s.ransac_px)
    if Hm is None:
        return
    pa = np.c_[a, np.ones(len(a))] @ Hm.T
    err = np.linalg.norm(pa[:, :2] / pa[:, 2:3] - b, axis=1)
    if np.mean(err <= 2 * s.ransac_px) < 0.9:
        return
    sv = np.linalg.svd(np.linalg.inv(K) @ Hm @ K, compute_uv=False)
    if sv[0] / sv[2] <= 1.02:
        raise StaticCameraError(f"frames 1 and {k + 1} are related by a rotation about the "
                                f"camera centre ({100 * np.mean(err <= 2 * s.ransac_px):.0f}% "
                                "of the shared features within "
                                f"{2 * s.ransac_px:g} px of its homography)")


def _median_motion(xy: Array, a: int, b: int) -> float:
    common = ~np.isnan(xy[a, :, 0]) & ~np.isnan(xy[b, :, 0])
    if not np.any(common):
        return float("inf")
    return float(np.median(np.linalg.norm(xy[b, common] - xy[a, common], axis=1)))


def _accept(X: Array, K: Array, views: list[tuple[Array, Array, Array]], s: ReconSettings,
            min_angle: float) -> Array:
    """Mask of triangulated points in front of every view (R, t, pixels), reprojecting within
    max_error_px, with a triangulation angle of at least `min_angle` between the first two."""
    ok = np.all(np.isfinite(X), axis=1)
    for R, t, x in views:
        px, z = _reproject(K, R, t, X)
        ok &= (z > 0) & (np.linalg.norm(px - x, axis=1) <= s.max_error_px)
    (Ra, ta, _), (Rb, tb, _) = views[0], views[1]
    ok &= _angles_deg(_center(Ra, ta), _center(Rb, tb), X) >= min_angle
    return ok


def _triangulate_new(xy: Array, tracks: Array, a: int, b: int, R: Array, t: Array, K: Array,
                     X: dict[int, Array], s: ReconSettings) -> None:
    """Triangulate `tracks` between frames a and b into X (the accepted ones)."""
    if len(tracks) == 0:
        return
    Pa, Pb = K @ np.c_[R[a], t[a]], K @ np.c_[R[b], t[b]]
    xa, xb = xy[a, tracks], xy[b, tracks]
    P = triangulate(Pa, Pb, xa, xb)
    ok = _accept(P, K, [(R[a], t[a], xa), (R[b], t[b], xb)], s, s.min_angle_deg)
    for k, p in zip(tracks[ok], P[ok], strict=True):
        X[int(k)] = p


def _triangulate_pending(xy: Array, tracks: Array, i: int, done: Array, R: Array, t: Array,
                         K: Array, X: dict[int, Array], s: ReconSettings) -> None:
    """Triangulate each of `tracks` between its first registered observation and frame i."""
    if len(tracks) == 0:
        return
    vis = ~np.isnan(xy[:, tracks, 0]) & done[:, None]
    vis[i] = False
    has = vis.any(axis=0)
    first = np.argmax(vis, axis=0)
    for a in np.unique(first[has]):
        sel = tracks[has & (first == a)]
        _triangulate_new(xy, sel, int(a), i, R, t, K, X, s)


__all__ = ["ReconSettings", "Reconstruction", "ReconstructionError", "StaticCameraError",
           "adjusted_frames", "reconstruct", "refine_points", "resect", "rotation_only",
           "triangulate"]
