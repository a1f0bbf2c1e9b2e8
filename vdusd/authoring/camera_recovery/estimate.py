"""Recover the camera of a sketch from 2D↔3D point correspondences (book §3.4, appendix A).

Estimators (all followed by a nonlinear refinement of the reprojection error, Levenberg–
Marquardt on the normal equations with an analytic Jacobian (:func:`refine`), starting from the
linear solution):

=====================  ====  =====  ==================================================
model                  DOF   min n  linear solution
=====================  ====  =====  ==================================================
projective             11    6      normalised DLT (Algorithm A.1)
affine                 8     4      Gold Standard affine camera (Algorithm A.2)
weak-perspective       7     4      Gold Standard, rows made orthogonal (eq. A.7)
scaled-orthographic    6     3      Gold Standard, rows orthogonal with equal norms
                                    (eq. A.6); 3 points / coplanar: closed form
orthographic           5     3      as scaled-orthographic with the known scale
                                    (pixels per frame unit, eq. A.5 in pixels)
pinhole                7     6      DLT decomposition projected onto the model (f =
                                    sqrt(fx·fy), principal point fixed), and SQPnP
                                    (cv2.solvePnP) for that and generic focal lengths
calibrated             6     4      SQPnP and iterative PnP (cv2.solvePnP), K known
=====================  ====  =====  ==================================================

``pinhole`` is the perspective camera a sketch's clicks can support: zero skew, square pixels
and the principal point fixed (at the image centre, or given); only the rotation, the centre and
one focal length in pixels are estimated. ``calibrated`` knows the focal length as well (a PnP).
Both are refined in their own parameterisation, a rotation vector (about the start's rotation),
the camera centre C and, for pinhole, f, so P = K(f, principal point) R [I | −C] always satisfies
the constraints; every start is refined and the camera of least reprojection error with every
point in front is kept.

The refinement keeps every model's constraints exact by its parameterisation: the projective
camera as K (fx, fy, skew, cx, cy), rotation vector and translation; the affine camera as its
8 free entries; weak-perspective, scaled-orthographic and orthographic cameras as axis scales
(two, one, none), a rotation vector and the two pixel offsets.

A UsdGeomCamera cannot hold skew, so for the projective model the 11-DOF refinement is followed
by a second one of a zero-skew (10-DOF: fx, fy, cx, cy, rotation, translation) camera started
from it; that camera is the estimate's ``P`` (what is written as the key camera and its
vd:cameraMatrix, so the two agree), the 11-DOF camera is kept as ``P_11dof`` with its RMS
``rms_px_11dof``.

Robustness (§3.4): nearly coplanar 3D points produce a warning (the solution is then unique
only up to a flip about the plane) and both flips are refined, the better kept; a projective
camera that ends up with points behind it is replaced by its reflection through the points'
plane and refined again (if no camera in front fits, VdError); too few points raise a VdError
naming the minimum; optional RANSAC rejects mis-clicked points and reports them.

All 3D points are in the view space frame (frame units); pixels have their origin at the
top-left corner, y down (see vdusd.camera.matrix).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.linalg.lapack import dposv as _dposv
from scipy.spatial.transform import Rotation

from vdusd.camera import CameraMatrix
from vdusd.camera import matrix as cameras
from vdusd.errors import VdError


@dataclass(frozen=True)
class CameraModel:
    """A camera model: CLI name, vd:projection token, degrees of freedom, minimum points."""

    name: str
    token: str
    dof: int
    min_points: int


MODELS: dict[str, CameraModel] = {
    m.name: m for m in (
        CameraModel("projective", "perspective", 11, 6),
        CameraModel("affine", "affine", 8, 4),
        CameraModel("weak-perspective", "weakPerspective", 7, 4),
        CameraModel("scaled-orthographic", "scaledOrthographic", 6, 3),
        CameraModel("orthographic", "orthographic", 5, 3),
        CameraModel("pinhole", "perspective", 7, 6),
        CameraModel("calibrated", "perspective", 6, 4),
    )
}
_ALIASES = {"perspective": "projective", "weakPerspective": "weak-perspective",
            "scaledOrthographic": "scaled-orthographic"}

#: Thickness ratio σ3/σ1 of the centred 3D points below which they count as nearly coplanar.
COPLANAR_WARNING_RATIO = 0.05
#: Below this σ3/σ1 the points are coplanar: projective and affine cameras are undetermined.
COPLANAR_ERROR_RATIO = 1e-7
#: A refined reprojection RMS above this fraction of the image diagonal gives a warning naming
#: the worst points (a mis-click: rerun with RANSAC). 0.5 % is 11 px on a 1920×1080 sketch.
RMS_WARNING_FRACTION = 0.005
#: So does a single point whose reprojection error exceeds this fraction of the diagonal
#: (2 %, 44 px on 1920×1080): one mis-click among many points raises the RMS only a little.
POINT_WARNING_FRACTION = 0.02
#: The zero-skew perspective camera written for the projective model (10 DOF); used by
#: ``refine`` only, not a CLI model.
ZERO_SKEW_PROJECTIVE = CameraModel("projective-zero-skew", "perspective", 10, 6)


#: Models whose principal point (and, for calibrated, focal length) is fixed: see Intrinsics.
FIXED_INTRINSICS_MODELS = ("pinhole", "calibrated")
#: Generic focal lengths (× the image diagonal) the pinhole model also starts SQPnP from.
PINHOLE_FOCAL_GUESSES = (0.5, 1.0, 2.0)


@dataclass(frozen=True)
class Intrinsics:
    """The fixed intrinsics of the pinhole and calibrated models, in pixels (origin top-left,
    y down): the principal point (cx, cy) and, for calibrated, the focal length f (square
    pixels, zero skew)."""

    principal_point: tuple[float, float]
    focal_px: float | None = None
    image_size: tuple[float, float] | None = None

    def K(self, f: float | None = None) -> np.ndarray:
        """3×3 K = [[f, 0, cx], [0, f, cy], [0, 0, 1]] with f (default focal_px)."""
        f = self.focal_px if f is None else f
        cx, cy = self.principal_point
        return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])


def _is_finite_model(model: CameraModel) -> bool:
    """The model's camera has a finite centre (points must lie in front of it)."""
    return model.token == "perspective"


def get_model(name: str) -> CameraModel:
    """The CameraModel of a name (CLI spelling or vd:projection token); VdError if unknown."""
    key = _ALIASES.get(name, name)
    if key not in MODELS:
        raise VdError(f"unknown camera model {name!r}; expected one of {', '.join(MODELS)}")
    return MODELS[key]


class DegenerateError(ValueError):
    """The correspondences do not determine a camera of the model (e.g. coplanar points for the
    DLT); raised by the linear estimators."""


# --------------------------------------------------------------------------------------------
# Normalisation (Algorithms A.1 / A.2, steps 2-3)
# --------------------------------------------------------------------------------------------

def normalizing_similarity(points: np.ndarray) -> np.ndarray:
    """Similarity (d+1)×(d+1) moving the centroid of ``points`` (n, d) to the origin and
    scaling their mean distance from it to sqrt(d)."""
    points = np.asarray(points, dtype=np.float64)
    d = points.shape[1]
    c = points.mean(axis=0)
    mean_dist = float(np.mean(np.linalg.norm(points - c, axis=1)))
    if mean_dist <= 0:
        raise DegenerateError("all points coincide")
    s = math.sqrt(d) / mean_dist
    T = np.eye(d + 1)
    T[:d, :d] *= s
    T[:d, d] = -s * c
    return T


def _apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    d = points.shape[1]
    return points @ T[:d, :d].T + T[:d, d]


# --------------------------------------------------------------------------------------------
# Linear estimators
# --------------------------------------------------------------------------------------------

#: Above this many points the DLT's null vector comes from the Gram matrix AᵀA (see dlt).
DLT_GRAM_POINTS = 4096


def dlt(X: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Normalised DLT (Algorithm A.1): the 3×4 P minimising the algebraic error ‖Ap‖, ‖p‖ = 1,
    in normalised coordinates, for n ≥ 6 frame points X (n, 3) and pixels x (n, 2).

    Raises DegenerateError when the solution is not unique (coplanar or too few points)."""
    X = np.asarray(X, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    n = len(X)
    if n < 6:
        raise DegenerateError(f"the DLT needs at least 6 points, got {n}")
    S = normalizing_similarity(X)
    T = normalizing_similarity(x)
    Xh = np.hstack([_apply(S, X), np.ones((n, 1))])
    xn = _apply(T, x)
    A = np.zeros((2 * n, 12))
    A[0::2, 4:8] = -Xh
    A[0::2, 8:12] = xn[:, 1:2] * Xh
    A[1::2, 0:4] = Xh
    A[1::2, 8:12] = -xn[:, 0:1] * Xh
    if n > DLT_GRAM_POINTS:
        # the 12×12 Gram matrix AᵀA: its eigenvectors are A's right singular vectors (accurate
        # to ~eps·(σ₁/σ₁₁)² on normalised coordinates; the refinement polishes the rest), in
        # O(n) time and no (2n, 12) U
        ev, vecs = np.linalg.eigh(A.T @ A)
        order = np.argsort(ev)[::-1]
        sv = np.sqrt(np.maximum(ev[order], 0.0))
        vt = vecs[:, order].T
    else:
        _, sv, vt = np.linalg.svd(A, full_matrices=False)  # economy: A is (2n, 12)
    if n > 6 and sv[-2] <= 1e-9 * sv[0]:
        raise DegenerateError("the DLT solution is not unique (coplanar or collinear points)")
    P = np.linalg.inv(T) @ vt[-1].reshape(3, 4) @ S
    return cameras.normalize_matrix(P) if not cameras.is_affine(P) else P


def gold_standard_affine(X: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Gold Standard affine camera (Algorithm A.2): the 3×4 P_A with last row (0, 0, 0, 1)
    minimising the geometric (pixel) error, for n ≥ 4 non-coplanar points.

    Raises DegenerateError for coplanar points (P_A is then not unique)."""
    X = np.asarray(X, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    n = len(X)
    if n < 4:
        raise DegenerateError(f"the affine camera needs at least 4 points, got {n}")
    S = normalizing_similarity(X)
    T = normalizing_similarity(x)
    A = np.hstack([_apply(S, X), np.ones((n, 1))])
    sv = np.linalg.svd(A, compute_uv=False)
    if sv[-1] <= 1e-9 * sv[0]:
        raise DegenerateError("the affine camera is not unique (coplanar points)")
    p8, *_ = np.linalg.lstsq(A, _apply(T, x), rcond=None)  # (4, 2): both rows at once
    Pn = np.vstack([p8.T, [0.0, 0.0, 0.0, 1.0]])
    P = np.linalg.inv(T) @ Pn @ S
    P[2] = (0.0, 0.0, 0.0, 1.0)
    return P


def _polar_rows(M2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest 2×3 matrix with orthonormal rows to M2 (polar factor) and M2's singular values."""
    U, s, Vt = np.linalg.svd(M2, full_matrices=False)
    return U @ Vt, s


def _constrained_from_M2(M2: np.ndarray, t: np.ndarray, model: CameraModel,
                         scale: float | None) -> np.ndarray:
    """Affine-family camera of ``model`` nearest (linear, closed form) to the affine 2×3 block
    M2, with pixel offset t (2,)."""
    if model.name == "affine":
        return np.vstack([np.hstack([M2, t[:, None]]), [0.0, 0.0, 0.0, 1.0]])
    if model.name == "weak-perspective":
        norms = np.linalg.norm(M2, axis=1)
        R2, _ = _polar_rows(M2 / norms[:, None])
        k = np.einsum("ij,ij->i", M2, R2)
    else:
        R2, s = _polar_rows(M2)
        k = np.full(2, float(s.mean()) if scale is None else float(scale))
    return np.vstack([np.hstack([k[:, None] * R2, t[:, None]]), [0.0, 0.0, 0.0, 1.0]])


def _plane_frame(X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centroid, singular values and right singular vectors (rows) of the centred points."""
    c = X.mean(axis=0)
    _, s, vt = np.linalg.svd(X - c, full_matrices=False)
    if len(s) < 3:
        s = np.concatenate([s, np.zeros(3 - len(s))])
        vt = np.vstack([vt, np.cross(vt[0], vt[1])]) if len(vt) == 2 else vt
    return c, s, vt


def _three_point_scaled_orthographic(X: np.ndarray, x: np.ndarray) -> list[np.ndarray]:
    """Both scaled-orthographic cameras (a Necker pair) fitting the best plane of X: the
    in-plane affine map is fitted by least squares and the out-of-plane components of the two
    rows solved in closed form for orthogonal rows of equal norm (Huttenlocher & Ullman)."""
    c, _, vt = _plane_frame(X)
    e = vt[:2]  # in-plane basis (2, 3)
    nrm = np.cross(vt[0], vt[1])
    Q = (X - c) @ e.T
    xc = x.mean(axis=0)
    A, *_ = np.linalg.lstsq(Q, x - xc, rcond=None)  # (2, 2): x - xc = Q @ A
    M0 = A.T @ e  # (2, 3), rows in the plane
    a11, a22, c12 = M0[0] @ M0[0], M0[1] @ M0[1], M0[0] @ M0[1]
    z = np.sqrt(complex(a22 - a11, -2.0 * c12))
    out = []
    for sign in (1.0, -1.0):
        alpha = sign * np.array([z.real, z.imag])
        M2 = M0 + alpha[:, None] * nrm[None, :]
        t = xc - M2 @ c
        out.append(np.vstack([np.hstack([M2, t[:, None]]), [0.0, 0.0, 0.0, 1.0]]))
    return out


def reflection_through_plane(X: np.ndarray) -> np.ndarray:
    """4×4 (column-vector) reflection of space through the least-squares plane of X (n, 3)."""
    c, _, vt = _plane_frame(np.asarray(X, dtype=np.float64))
    nrm = vt[2]
    S = np.eye(4)
    S[:3, :3] -= 2.0 * np.outer(nrm, nrm)
    S[:3, 3] = 2.0 * (c @ nrm) * nrm
    return S


def perspective_from_affine(X: np.ndarray, x: np.ndarray, distance_factor: float = 10.0
                            ) -> np.ndarray:
    """A finite camera that nearly reproduces the scaled-orthographic fit of (X, x): same
    rotation, zero skew, principal point at the image of the centroid, centre at
    ``distance_factor`` × the points' radius before their centroid and focal length = scale ×
    distance. Every point is in front of it; a start for the projective refinement when the
    DLT's solutions have points behind the camera."""
    m = MODELS["scaled-orthographic"]
    cands = linear_candidates(X, x, m)
    A = min(cands, key=lambda c: rms_px(reprojection_residuals(c, X, x)))
    d = cameras.decompose(A)
    k = float(np.mean(d.pixels_per_unit))
    c = X.mean(axis=0)
    radius = float(np.max(np.linalg.norm(X - c, axis=1)))
    D = distance_factor * max(radius, 1e-9)
    center = c - D * d.view_direction
    pp = cameras.project(A, c[None])[0]
    K = np.array([[k * D, 0.0, pp[0]], [0.0, k * D, pp[1]], [0.0, 0.0, 1.0]])
    return cameras.compose(K, d.R, -d.R @ center)


def solve_pnp(X: np.ndarray, x: np.ndarray, K: np.ndarray) -> list[np.ndarray]:
    """Cameras K [R | t] placing frame points X (n, 3) on pixels x (n, 2) for a known K:
    cv2.solvePnP with SOLVEPNP_SQPNP (globally optimal for n ≥ 3) and, for n ≥ 6 (4 when
    coplanar), SOLVEPNP_ITERATIVE (its own DLT/homography start, then Levenberg–Marquardt).
    Either may be missing when OpenCV rejects the configuration; both unrefined here."""
    X = np.ascontiguousarray(X, dtype=np.float64).reshape(-1, 1, 3)
    x = np.ascontiguousarray(x, dtype=np.float64).reshape(-1, 1, 2)
    out = []
    for flag in (cv2.SOLVEPNP_SQPNP, cv2.SOLVEPNP_ITERATIVE):
        try:
            ok, rvec, tvec = cv2.solvePnP(X, x, K, None, flags=flag)
        except cv2.error:
            continue
        if not ok or not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
            continue
        R, _ = cv2.Rodrigues(rvec)
        out.append(cameras.compose(K, R, tvec.ravel()))
    return out


def _to_fixed_k(P: np.ndarray, intrinsics: Intrinsics, f: float | None = None) -> np.ndarray:
    """The camera K(f, principal point) R [I | −C] with P's rotation R and centre C (its
    focal length f defaults to sqrt(fx·fy) of P's K, or the calibrated model's)."""
    d = cameras.decompose(P)
    if f is None:
        f = (intrinsics.focal_px if intrinsics.focal_px is not None
             else float(np.sqrt(abs(d.K[0, 0] * d.K[1, 1]))))
    return cameras.compose(intrinsics.K(f), d.R, -d.R @ d.center)


def _fixed_intrinsics_candidates(X: np.ndarray, x: np.ndarray, model: CameraModel,
                                 intrinsics: Intrinsics, planar: bool) -> list[np.ndarray]:
    """Starts of the pinhole / calibrated refinement: for calibrated, PnP with the known K;
    for pinhole, the DLT's rotation and centre with f = sqrt(fx·fy) (and the flip through the
    points' plane when nearly coplanar), then PnP for the DLT's focal lengths and
    PINHOLE_FOCAL_GUESSES × the image diagonal (the only starts when the DLT is degenerate)."""
    if model.name == "calibrated":
        return solve_pnp(X, x, intrinsics.K())
    cands: list[np.ndarray] = []
    focals: list[float] = []
    if len(X) >= 6:
        try:
            P = dlt(X, x)
            dlts = [P, cameras.normalize_matrix(P @ reflection_through_plane(X))] if planar \
                else [P]
            for Q in dlts:
                K = cameras.decompose(Q).K
                f = float(np.sqrt(abs(K[0, 0] * K[1, 1])))
                if np.isfinite(f) and f > 0:
                    cands.append(_to_fixed_k(Q, intrinsics, f))
                    focals.append(f)
        except (DegenerateError, ValueError, np.linalg.LinAlgError):
            pass
    if intrinsics.image_size is not None:
        diag = float(np.hypot(*intrinsics.image_size))
    else:
        spread = float(np.linalg.norm(x - x.mean(axis=0), axis=1).max())
        diag = 4.0 * max(spread, 1.0)
    for f in [*focals[:1], *(g * diag for g in PINHOLE_FOCAL_GUESSES)]:
        cands.extend(solve_pnp(X, x, intrinsics.K(f)))
    return cands


def linear_candidates(X: np.ndarray, x: np.ndarray, model: CameraModel,
                      scale: float | None = None, *, planar: bool | None = None,
                      intrinsics: Intrinsics | None = None) -> list[np.ndarray]:
    """Linear camera estimates of ``model`` (one, or the two flips for nearly coplanar points;
    for pinhole and calibrated the several starts of _fixed_intrinsics_candidates).

    ``scale`` is the orthographic model's fixed pixels per frame unit, ``intrinsics`` the
    pinhole / calibrated model's fixed principal point and focal length. Raises
    DegenerateError when the points cannot determine the model."""
    X = np.asarray(X, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    _, sv, _ = _plane_frame(X)
    if sv[1] <= 1e-9 * sv[0]:
        raise DegenerateError("the 3D points are collinear")
    ratio = sv[2] / sv[0]
    if planar is None:
        planar = ratio < COPLANAR_WARNING_RATIO
    if model.name in FIXED_INTRINSICS_MODELS:
        if intrinsics is None:
            raise ValueError(f"the {model.name} model needs its fixed intrinsics")
        cands = _fixed_intrinsics_candidates(X, x, model, intrinsics, planar)
        if not cands:
            raise DegenerateError("no PnP solution")
        return cands
    if model.name == "projective":
        P = dlt(X, x)
        if planar:
            return [P, cameras.normalize_matrix(P @ reflection_through_plane(X))]
        return [P]
    if model.name == "affine":
        P = gold_standard_affine(X, x)
        if planar:
            return [P, P @ reflection_through_plane(X)]
        return [P]
    cands: list[np.ndarray] = []
    if len(X) >= 4 and ratio > COPLANAR_ERROR_RATIO:
        A = gold_standard_affine(X, x)
        P = _constrained_from_M2(A[:2, :3], A[:2, 3], model, scale)
        cands.append(P)
        if planar:
            cands.append(P @ reflection_through_plane(X))
    if not cands or planar:
        for P in _three_point_scaled_orthographic(X, x):
            cands.append(_constrained_from_M2(P[:2, :3], P[:2, 3], model, scale))
    return cands


# --------------------------------------------------------------------------------------------
# Nonlinear refinement
# --------------------------------------------------------------------------------------------

def _rotation_from(M2: np.ndarray) -> np.ndarray:
    R2, _ = _polar_rows(M2)
    return np.vstack([R2, np.cross(R2[0], R2[1])])


def _rotations(w: np.ndarray, R0: np.ndarray) -> np.ndarray:
    """Rotation matrices exp([w]×) R0 for a stack of rotation vectors w (m, 3) -> (m, 3, 3)."""
    return Rotation.from_rotvec(w).as_matrix() @ R0


def _pack(P: np.ndarray, model: CameraModel, scale: float | None,
          intrinsics: Intrinsics | None = None) -> tuple[np.ndarray, object]:
    """Parameter vector of P for ``model`` and a vectorised builder params (m, p) -> P
    (m, 3, 4) whose output satisfies the model's constraints exactly."""
    if model.name in FIXED_INTRINSICS_MODELS:
        if intrinsics is None:
            raise ValueError(f"the {model.name} model needs its fixed intrinsics")
        d = cameras.decompose(P)
        R0, C0 = d.R, d.center
        cx, cy = (float(v) for v in intrinsics.principal_point)
        calibrated = model.name == "calibrated"
        f_fixed = float(intrinsics.focal_px) if calibrated else None
        f0 = float(np.sqrt(abs(d.K[0, 0] * d.K[1, 1])))
        theta = np.array([0.0, 0.0, 0.0, *C0] if calibrated else [f0, 0.0, 0.0, 0.0, *C0])

        def build_fixed(th):
            m = len(th)
            f = np.full(m, f_fixed) if calibrated else th[:, 0]
            w, c = (th[:, 0:3], th[:, 3:6]) if calibrated else (th[:, 1:4], th[:, 4:7])
            R = _rotations(w, R0)
            Km = np.zeros((m, 3, 3))
            Km[:, 0, 0] = Km[:, 1, 1] = f
            Km[:, 0, 2], Km[:, 1, 2], Km[:, 2, 2] = cx, cy, 1.0
            Rt = np.concatenate([R, -np.einsum("mij,mj->mi", R, c)[:, :, None]], axis=2)
            return Km @ Rt
        return theta, build_fixed
    if model.name == ZERO_SKEW_PROJECTIVE.name:
        d = cameras.decompose(P)
        R0 = d.R
        K = d.K
        theta = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], 0, 0, 0, *d.t])

        def build_zero_skew(th):
            m = len(th)
            Km = np.zeros((m, 3, 3))
            Km[:, 0, 0], Km[:, 1, 1] = th[:, 0], th[:, 1]
            Km[:, 0, 2], Km[:, 1, 2], Km[:, 2, 2] = th[:, 2], th[:, 3], 1.0
            Rt = np.concatenate([_rotations(th[:, 4:7], R0), th[:, 7:10, None]], axis=2)
            return Km @ Rt
        return theta, build_zero_skew
    if model.name == "projective":
        d = cameras.decompose(P)
        R0 = d.R
        K = d.K
        theta = np.array([K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2], 0, 0, 0, *d.t])

        def build(th):
            m = len(th)
            Km = np.zeros((m, 3, 3))
            Km[:, 0, 0], Km[:, 1, 1], Km[:, 0, 1] = th[:, 0], th[:, 1], th[:, 2]
            Km[:, 0, 2], Km[:, 1, 2], Km[:, 2, 2] = th[:, 3], th[:, 4], 1.0
            Rt = np.concatenate([_rotations(th[:, 5:8], R0), th[:, 8:11, None]], axis=2)
            return Km @ Rt
        return theta, build
    A = P / P[2, 3]
    if model.name == "affine":
        def build(th):
            out = np.zeros((len(th), 3, 4))
            out[:, :2] = th.reshape(-1, 2, 4)
            out[:, 2, 3] = 1.0
            return out
        return A[:2].reshape(-1).copy(), build
    R0 = _rotation_from(A[:2, :3])
    k = np.einsum("ij,ij->i", A[:2, :3], R0[:2])
    t = A[:2, 3]

    def assemble(kx, ky, w, tx, ty):
        R = _rotations(w, R0)
        out = np.zeros((len(w), 3, 4))
        out[:, 0, :3] = kx[:, None] * R[:, 0]
        out[:, 1, :3] = ky[:, None] * R[:, 1]
        out[:, 0, 3], out[:, 1, 3], out[:, 2, 3] = tx, ty, 1.0
        return out

    if model.name == "weak-perspective":
        return (np.array([k[0], k[1], 0, 0, 0, t[0], t[1]]),
                lambda th: assemble(th[:, 0], th[:, 1], th[:, 2:5], th[:, 5], th[:, 6]))
    if model.name == "scaled-orthographic":
        return (np.array([k.mean(), 0, 0, 0, t[0], t[1]]),
                lambda th: assemble(th[:, 0], th[:, 0], th[:, 1:4], th[:, 4], th[:, 5]))
    s = float(scale)

    def build_ortho(th):
        full = np.full(len(th), s)
        return assemble(full, full, th[:, 0:3], th[:, 3], th[:, 4])
    return np.array([0, 0, 0, t[0], t[1]], dtype=float), build_ortho


def reprojection_residuals(P: np.ndarray, X: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Per-point reprojection error in pixels, (n,)."""
    return np.linalg.norm(cameras.project(P, X) - x, axis=1)


def rms_px(residuals: np.ndarray) -> float:
    """RMS of the x and y residuals, sqrt(Σ|r_i|² / 2n), from per-point errors |r_i| (px)."""
    r = np.asarray(residuals, dtype=np.float64)
    return float(np.sqrt(np.sum(r ** 2) / (2 * len(r)))) if len(r) else 0.0


def refine(P0: np.ndarray, X: np.ndarray, x: np.ndarray, model: CameraModel | str,
           scale: float | None = None, *, max_nfev: int | None = None,
           intrinsics: Intrinsics | None = None, damping: float | None = None) -> np.ndarray:
    """The camera of ``model`` minimising the sum of squared pixel reprojection errors, started
    from P0 (which must already satisfy the model's constraints, up to the projection onto
    them done here: pinhole and calibrated keep P0's rotation and centre, and take their
    principal point, and calibrated its focal length, from ``intrinsics``).

    Levenberg–Marquardt on the p×p normal equations with an analytic Jacobian (_lm_core):
    closed form in camera coordinates for the perspective models (_refine_perspective), dr/dP
    in closed form times the point-free dP/dθ of the model's builder for the affine family
    (_refine_builder). Memory is O(n·p), time O(n·p²) per iteration. With more than
    REFINE_SUBSAMPLE points the refinement first converges on an evenly spaced subsample of
    that many points and then continues on all points from there (a few Gauss–Newton steps):
    the result is still the minimum over all points. ``max_nfev`` bounds the residual
    evaluations of each stage (default: the subsample's to convergence, REFINE_FULL_STEPS on all
    points). ``damping``: the initial Levenberg–Marquardt damping relative to diag JᵀJ
    (default _LM_LAMBDA0; ~0 from a start known to lie near the minimum, where Gauss–Newton
    converges quadratically). Returns P0's model camera itself when no step improves on it."""
    model = get_model(model) if isinstance(model, str) else model
    X = np.asarray(X, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    P0 = np.asarray(P0, dtype=np.float64)
    if model.name in _PERSPECTIVE_KINDS:
        def run(P, Xs, xs, budget=max_nfev, lam=None):
            return _refine_perspective(P, Xs, xs, model, intrinsics, budget, lam)
    else:
        def run(P, Xs, xs, budget=max_nfev, lam=None):
            return _refine_builder(P, Xs, xs, model, scale, budget, lam)
    if len(X) <= REFINE_SUBSAMPLE:
        return run(P0, X, x, lam=damping)
    idx = np.linspace(0, len(X) - 1, REFINE_SUBSAMPLE).round().astype(np.intp)
    P_sub = run(P0, X[idx], x[idx], lam=damping)
    # from the subsample's minimum (within ~σ/√REFINE_SUBSAMPLE of the full one) Gauss–Newton
    # converges quadratically: a few steps on all points reach the full minimum
    P = run(P_sub, X, x, REFINE_FULL_STEPS if max_nfev is None else max_nfev, 1e-9)
    with np.errstate(all="ignore"):
        worse = (float(np.sum((cameras.project(P, X) - x) ** 2))
                 > (1.0 + 1e-9) * float(np.sum((cameras.project(P0, X) - x) ** 2)))
    return run(P0, X, x) if worse else P  # the subsample led away: refine from P0 on all


#: Above this many points, refine converges on a subsample of this size first, then takes at
#: most REFINE_FULL_STEPS evaluations (Gauss–Newton steps) on all points.
REFINE_SUBSAMPLE = 2048
REFINE_FULL_STEPS = 3
#: Relative step of the central differences of the (point-free) camera builder dP/dθ.
_FD_STEP = float(np.finfo(float).eps ** (1.0 / 3.0))
#: Convergence tolerances of _lm_core (MINPACK's ftol, xtol, gtol meanings).
_LM_FTOL = 1e-12
_LM_XTOL = 1e-12
_LM_GTOL = 1e-12
#: Stagnation: stop when _LM_STALL_STEPS accepted steps together reduce the cost by at most
#: this fraction (a flat valley of an ill-determined camera, e.g. 6 points for 11 DOF, where
#: the cost converges linearly; far below the cost's statistical resolution, ~1/(2n − p)).
_LM_STALL = 1e-6
_LM_STALL_STEPS = 10
#: Default evaluation budget per parameter (+1). A well-determined camera converges in ~10;
#: the budget ends the runaway of an ill-determined one (a focal length drifting to 0 with 6
#: points for 11 DOF) whose cost still falls by ~1e-6 per step.
_LM_MAX_NFEV_PER_PARAM = 30
#: Initial damping of _lm_core (relative to diag JᵀJ) and the least factor it shrinks by.
_LM_LAMBDA0 = 1e-3
_LM_SHRINK = 0.1


def _refine_builder(P0: np.ndarray, X: np.ndarray, x: np.ndarray, model: CameraModel,
                    scale: float | None, max_nfev: int | None, lam0: float | None = None
                    ) -> np.ndarray:
    """refine() for the affine family, in _pack's parameterisation θ (P = build(θ)).

    The Jacobian is dr/dP in closed form (r = (h₀/h₂, h₁/h₂) − x with h = P X) times dP/dθ,
    which involves no point and is taken by central differences of the builder (exact for
    the linear entries, relative error ~1e-11 for the rotation)."""
    theta0, build_many = _pack(P0, model, scale)
    p = len(theta0)
    idx = np.arange(p)
    Xh = np.hstack([X, np.ones((len(X), 1))])

    def evaluate(th: np.ndarray):
        h = Xh @ build_many(th[None])[0].T
        w = h[:, 2]
        if not np.all(w != 0.0):
            return None
        r = np.concatenate([h[:, 0] / w - x[:, 0], h[:, 1] / w - x[:, 1]])
        cost = float(r @ r)
        return (cost, r, h) if math.isfinite(cost) else None

    def jacobian(th: np.ndarray, ev):
        h = ev[2]
        step = _FD_STEP * np.maximum(1.0, np.abs(th))
        pert = np.repeat(th[None], 2 * p, axis=0)
        pert[idx, idx] += step
        pert[p + idx, idx] -= step
        Ps = build_many(pert)
        D = ((Ps[:p] - Ps[p:]) / (2.0 * step[:, None, None])).transpose(1, 2, 0)  # (3, 4, p)
        w = h[:, 2]
        a = Xh / w[:, None]
        d2 = a @ D[2]
        return np.vstack([a @ D[0] - (h[:, 0] / w)[:, None] * d2,
                          a @ D[1] - (h[:, 1] / w)[:, None] * d2]).T

    ev = evaluate(theta0)
    if ev is None:
        return build_many(theta0[None])[0]
    theta = _lm_core(theta0, ev, evaluate, jacobian, lambda th, dl: th + dl, lambda th: th, p,
                     max_nfev, lam0)
    return build_many(theta[None])[0]


def _rodrigues(w: np.ndarray) -> np.ndarray:
    """Rotation matrix exp([w]×) of one rotation vector w (3,) (radians), Rodrigues' formula
    written out in scalars (this is called once per refinement step)."""
    w0, w1, w2 = w.tolist()
    a = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    if a < 1e-12:
        return np.array([1.0, -w2, w1, w2, 1.0, -w0, -w1, w0, 1.0]).reshape(3, 3)
    k0, k1, k2 = w0 / a, w1 / a, w2 / a
    s, c = math.sin(a), 1.0 - math.cos(a)
    return np.array([1.0 - c * (k1 * k1 + k2 * k2), -s * k2 + c * k0 * k1, s * k1 + c * k0 * k2,
                     s * k2 + c * k0 * k1, 1.0 - c * (k0 * k0 + k2 * k2), -s * k0 + c * k1 * k2,
                     -s * k1 + c * k0 * k2, s * k0 + c * k1 * k2, 1.0 - c * (k0 * k0 + k1 * k1)]
                    ).reshape(3, 3)


#: Perspective parameterisations refined by _refine_perspective: the K entries refined (in
#: order), and whether the translation is the camera centre C (P = K R [I | −C]) or t.
_PERSPECTIVE_KINDS = {
    "projective": (("fx", "fy", "s", "cx", "cy"), False),
    ZERO_SKEW_PROJECTIVE.name: (("fx", "fy", "cx", "cy"), False),
    "pinhole": (("f",), True),
    "calibrated": ((), True),
}


def _refine_perspective(P0: np.ndarray, X: np.ndarray, x: np.ndarray, model: CameraModel,
                        intrinsics: Intrinsics | None, max_nfev: int | None,
                        lam0: float | None = None) -> np.ndarray:
    """refine() for the perspective models (projective, its zero-skew form, pinhole,
    calibrated): Levenberg–Marquardt (_lm_core) on _perspective_problem."""
    prob = _perspective_problem(P0, X, x, model, intrinsics)
    ev = prob.evaluate(prob.state)
    if ev is None:
        return P0
    return prob.matrix(_lm_core(prob.state, ev, prob.evaluate, prob.jacobian, prob.step,
                                prob.vector, prob.p, max_nfev, lam0))


@dataclass
class _Problem:
    """A least-squares camera problem for _lm_core: the start state and its callables, the
    parameter count p and ``matrix(state)`` -> the 3×4 camera."""

    state: object
    evaluate: object
    jacobian: object
    step: object
    vector: object
    p: int
    matrix: object


@dataclass
class _KRt:
    """K (K₃₃ = 1), rotation R, translation t and centre C of a finite camera P ∝ K [R | t]."""

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    center: np.ndarray


def _finite_krt(P: np.ndarray) -> _KRt:
    """The K, R, t, C of vdusd.camera.matrix.decompose for a finite camera P, by a 3×3 RQ
    decomposition written out (Gram–Schmidt on the rows of M = P[:, :3] from the last, done
    twice for orthogonality to rounding): K upper triangular with positive diagonal, det R =
    +1. This is called once per refinement; decompose is used (and raises its ValueError)
    for anything that is not a well-conditioned finite camera."""
    M = P[:, :3]
    det = float(np.linalg.det(M)) if np.all(np.isfinite(P)) else 0.0
    nM = float(np.sqrt(np.sum(M * M)))
    if not (abs(det) > 1e-10 * nM ** 3):
        d = cameras.decompose(P)
        return _KRt(d.K, d.R, d.t, d.center)
    sgn = 1.0 if det > 0 else -1.0
    m1, m2, m3 = sgn * M[0], sgn * M[1], sgn * M[2]
    k33 = math.sqrt(float(m3 @ m3))
    r3 = m3 / k33
    k23 = float(m2 @ r3)
    v = m2 - k23 * r3
    c = float(v @ r3)
    v = v - c * r3
    k23 += c
    k22 = math.sqrt(float(v @ v))
    r2 = v / k22
    k13, k12 = float(m1 @ r3), float(m1 @ r2)
    v = m1 - k13 * r3 - k12 * r2
    c3, c2 = float(v @ r3), float(v @ r2)
    v = v - c3 * r3 - c2 * r2
    k13 += c3
    k12 += c2
    k11 = math.sqrt(float(v @ v))
    r1 = v / k11
    Kr = np.array([[k11, k12, k13], [0.0, k22, k23], [0.0, 0.0, k33]])
    R = np.vstack([r1, r2, r3])
    t = np.linalg.solve(Kr, sgn * P[:, 3])
    return _KRt(Kr / k33, R, t, -R.T @ t)


def _perspective_problem(P0: np.ndarray, X: np.ndarray, x: np.ndarray, model: CameraModel,
                         intrinsics: Intrinsics | None) -> _Problem:
    """The reprojection problem of a perspective model started from P0, with the closed-form
    Jacobian.

    The camera is P = K R [I | −C] (pinhole, calibrated: C the centre, K from ``intrinsics``
    and f) or K [R | t] (projective). Each step updates the free K entries and t (or C)
    additively and the rotation on the manifold, R ← exp([δω]×) R, so that at δω = 0
    dXc/dδω = −[Y]× with Xc the camera coordinates and Y = Xc (centre form) or Xc − t, and
    d(u, v)/dXc follows from u = fx·a/c + s·b/c + cx, v = fy·b/c + cy, Xc = (a, b, c). The
    minimum is that of _pack's parameterisation (same model, same constraints)."""
    names, centred = _PERSPECTIVE_KINDS[model.name]
    d = _finite_krt(P0)
    R = d.R.copy()
    K = d.K
    if model.name in FIXED_INTRINSICS_MODELS:
        if intrinsics is None:
            raise ValueError(f"the {model.name} model needs its fixed intrinsics")
        cx, cy = (float(v) for v in intrinsics.principal_point)
        f = (float(intrinsics.focal_px) if model.name == "calibrated"
             else float(np.sqrt(abs(K[0, 0] * K[1, 1]))))
        k0 = [f] if names else []
        base = [f, f, 0.0, cx, cy]
        trans = d.center.copy()
    else:
        base = [float(K[0, 0]), float(K[1, 1]), float(K[0, 1]) if "s" in names else 0.0,
                float(K[0, 2]), float(K[1, 2])]
        k0 = [base[_K_INDEX[nm]] for nm in names]
        trans = d.t.copy()
    slots = [] if centred else [(_K_INDEX[nm], i) for i, nm in enumerate(names)]
    nk = len(names)
    p = nk + 6
    n = len(X)
    xu, xv = x[:, 0], x[:, 1]

    def intr(kk: np.ndarray) -> tuple[float, ...]:
        vals = list(base)
        if centred:
            if nk:
                vals[0] = vals[1] = float(kk[0])
        else:
            for j, i in slots:
                vals[j] = float(kk[i])
        return tuple(vals)

    JT0 = np.zeros((p, 2 * n))  # the template of Jᵀ: the rows of cx and cy are constant
    for j, i in slots:
        if j == 3:
            JT0[i, :n] = 1.0
        elif j == 4:
            JT0[i, n:] = 1.0

    def evaluate(st):
        _, Rm, tr, (fx, fy, s, cx, cy) = st
        Xc = (X - tr) @ Rm.T if centred else X @ Rm.T + tr
        c = Xc[:, 2]
        if not float(np.abs(c).min()) > 1e-150:  # a point in the camera's focal plane, or NaN
            return None
        inv = 1.0 / c
        xn = Xc[:, 0] * inv
        yn = Xc[:, 1] * inv
        r = np.concatenate([fx * xn + s * yn + cx - xu, fy * yn + cy - xv])
        cost = float(r @ r)
        if not math.isfinite(cost):
            return None
        return cost, r, Xc, inv, xn, yn

    def jacobian(st, ev):
        _, Rm, tr, (fx, fy, s, _, _) = st
        _, _, Xc, inv, xn, yn = ev
        JT = JT0.copy()  # Jᵀ: each parameter's row contiguous, the constant rows filled in
        Ju, Jv = JT[:, :n], JT[:, n:]
        if centred:
            if nk:
                Ju[0], Jv[0] = xn, yn
        else:
            for j, i in slots:
                if j == 0:
                    Ju[i] = xn
                elif j == 1:
                    Jv[i] = yn
                elif j == 2:
                    Ju[i] = yn
        # d(u, v)/dXc: du = (fx, s, -(fx·xn + s·yn)) / c, dv = (0, fy, -fy·yn) / c
        du0, du1, du2 = fx * inv, s * inv, -(fx * xn + s * yn) * inv
        dv1, dv2 = fy * inv, -fy * yn * inv
        if centred:
            Y0, Y1, Y2 = Xc[:, 0], Xc[:, 1], Xc[:, 2]
        else:
            Y0, Y1, Y2 = Xc[:, 0] - tr[0], Xc[:, 1] - tr[1], Xc[:, 2] - tr[2]
        # rotation: d·(−[Y]×) = Y × d
        Ju[nk] = Y1 * du2 - Y2 * du1
        Ju[nk + 1] = Y2 * du0 - Y0 * du2
        Ju[nk + 2] = Y0 * du1 - Y1 * du0
        Jv[nk] = Y1 * dv2 - Y2 * dv1
        Jv[nk + 1] = -Y0 * dv2
        Jv[nk + 2] = Y0 * dv1
        if centred:  # dXc/dC = −R: d·(−R)
            for j in range(3):
                Ju[nk + 3 + j] = -(du0 * Rm[0, j] + du1 * Rm[1, j] + du2 * Rm[2, j])
                Jv[nk + 3 + j] = -(dv1 * Rm[1, j] + dv2 * Rm[2, j])
        else:  # dXc/dt = I
            Ju[nk + 3], Ju[nk + 4], Ju[nk + 5] = du0, du1, du2
            Jv[nk + 4], Jv[nk + 5] = dv1, dv2
        return JT

    def step(st, delta):
        kk, Rm, tr, _ = st
        kk = kk + delta[:nk]
        return (kk, _rodrigues(delta[nk:nk + 3]) @ Rm, tr + delta[nk + 3:], intr(kk))

    zeros3 = np.zeros(3)

    def vector(st):
        kk, _, tr, _ = st
        return np.concatenate([kk, zeros3, tr])

    def matrix(st) -> np.ndarray:
        _, Rm, tr, (fx, fy, s, cx, cy) = st
        Kf = np.array([[fx, s, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        return Kf @ np.hstack([Rm, (-Rm @ tr if centred else tr)[:, None]])

    kk0 = np.array(k0, dtype=np.float64)
    return _Problem((kk0, R, trans, intr(kk0)), evaluate, jacobian, step, vector, p, matrix)


def _skew_free_start(P: np.ndarray, X: np.ndarray, x: np.ndarray) -> np.ndarray | None:
    """A zero-skew camera near the zero-skew minimum, from the refined 11-DOF camera P: the
    step δ minimising the Gauss–Newton model ½δᵀ(JᵀJ)δ + (Jᵀr)ᵀδ of the reprojection cost at P
    subject to skew + δ_s = 0 (a Lagrange multiplier: δ = −H⁻¹(g + μ e_s)), applied on the
    manifold. Zeroing the skew alone moves the camera off the valley of good fits; this start
    lies in it, so the 10-DOF refinement needs a few steps. None when the system is singular."""
    prob = _perspective_problem(P, X, x, MODELS["projective"], None)
    ev = prob.evaluate(prob.state)
    if ev is None:
        return None
    JT = prob.jacobian(prob.state, ev)
    H = JT @ JT.T
    g = JT @ ev[1]
    i_s = _K_INDEX["s"]
    skew = float(prob.state[0][i_s])
    try:
        Hi_g = np.linalg.solve(H, g)
        Hi_e = np.linalg.solve(H, np.eye(len(g))[i_s])
    except np.linalg.LinAlgError:
        return None
    # constraint: skew + δ_s = 0 with δ = −Hi_g − μ Hi_e
    mu = (skew - Hi_g[i_s]) / Hi_e[i_s]
    delta = -Hi_g - mu * Hi_e
    if not np.all(np.isfinite(delta)):
        return None
    Q = prob.matrix(prob.step(prob.state, delta))
    return Q


#: Index of each K entry in (fx, fy, s, cx, cy).
_K_INDEX = {"fx": 0, "fy": 1, "s": 2, "cx": 3, "cy": 4}


def _lm_core(state, ev, evaluate, jacobian, step, vector, p: int, max_nfev: int | None,
             lam0: float | None = None):
    """Levenberg–Marquardt with Marquardt's scaling and Nielsen's damping update on an
    abstract state: ``evaluate(state)`` -> None (not finite) or (cost, r, ...) with r the
    residual vector (pixels) and cost = r·r; ``jacobian(state, ev)`` -> (∂r/∂δ)ᵀ (p, len r);
    ``step(state, δ)`` the state moved by δ (p,); ``vector(state)`` its parameters for the
    relative step test. Each iteration solves (JᵀJ + λ·diag JᵀJ) δ = −Jᵀr; only improving
    steps are taken. Stops on MINPACK's tests (relative cost reduction ≤ _LM_FTOL, scaled
    step ≤ _LM_XTOL × scaled parameters, max cosine between r and a column of J ≤ _LM_GTOL)
    or after ``max_nfev`` (default _LM_MAX_NFEV_PER_PARAM·(p + 1)) evaluations; returns the
    last state. ``lam0``: the initial damping (default _LM_LAMBDA0; ~0 from a start known to be
    near the minimum, where Gauss–Newton converges quadratically)."""
    max_nfev = _LM_MAX_NFEV_PER_PARAM * (p + 1) if max_nfev is None else int(max_nfev)
    cost = ev[0]
    nfev = 1
    lam, nu = (_LM_LAMBDA0 if lam0 is None else float(lam0)), 2.0
    history = [cost]
    isfinite, sqrt = math.isfinite, math.sqrt
    dot = np.dot
    while nfev < max_nfev and cost > 0.0:
        JT = jacobian(state, ev)
        A = dot(JT, JT.T)
        g = dot(JT, ev[1])
        dA = A.diagonal().copy()  # ≥ 0: the diagonal of a Gram matrix
        dmax = float(dA.max())  # not finite when any entry is not
        if not (isfinite(dmax) and isfinite(float(g.sum()))) or dmax <= 0.0:
            break
        col = np.sqrt(dA)
        if float(dA.min()) > 0.0:
            gmax = float(np.abs(g / col).max())
        else:
            nz = col > 0
            gmax = float(np.max(np.abs(g[nz]) / col[nz]))
        if gmax <= _LM_GTOL * sqrt(cost):
            break
        dA = np.maximum(dA, 1e-12 * dmax)
        neg_g = -g
        xnorm = None
        improved = False
        while nfev < max_nfev and lam < 1e16:
            M = A.copy()
            M.ravel()[::p + 1] += lam * dA  # the diagonal, in place
            _, delta, info = _dposv(M, neg_g)  # Cholesky solve of the SPD damped system
            if info != 0 or not isfinite(float(delta.sum())):
                lam, nu = lam * nu, 2.0 * nu
                continue
            trial = step(state, delta)
            ev_new = evaluate(trial)
            nfev += 1
            predicted = -float(2.0 * dot(g, delta) + dot(delta, dot(A, delta)))
            if ev_new is not None and ev_new[0] < cost and predicted > 0.0:
                cost_new = ev_new[0]
                rho = (cost - cost_new) / predicted
                reduction = (cost - cost_new) / cost
                if xnorm is None:
                    cv = col * vector(state)
                    xnorm = sqrt(float(dot(cv, cv)))
                cd = col * delta
                small = sqrt(float(dot(cd, cd))) <= _LM_XTOL * xnorm
                state, ev, cost = trial, ev_new, cost_new
                lam *= max(_LM_SHRINK, 1.0 - (2.0 * rho - 1.0) ** 3)  # Nielsen, bounded
                nu = 2.0
                improved = True
                history.append(cost)
                stalled = (len(history) > _LM_STALL_STEPS and history[-1 - _LM_STALL_STEPS] - cost
                           <= _LM_STALL * cost)
                if reduction <= _LM_FTOL or small or stalled:
                    return state
                break
            lam, nu = lam * nu, 2.0 * nu
        if not improved:
            break
    return state


# --------------------------------------------------------------------------------------------
# The estimator
# --------------------------------------------------------------------------------------------

@dataclass
class CameraEstimate:
    """A recovered camera and what it says (frame units, pixels).

    model:          the CameraModel used.
    P:              3×4 camera matrix after refinement (canonical scale, see
                    vdusd.camera.matrix.normalize_matrix); for the projective model the zero-skew
                    (10-DOF) camera refined from the 11-DOF one, which a UsdGeomCamera
                    reproduces exactly (what is written).
    P_linear:       the linear estimate refinement started from.
    residuals_px:   per-point reprojection error (n,) of every input point, through P.
    inliers:        boolean mask (n,) of the points used (all unless RANSAC rejected some).
    rms_px:         root mean square of the x and y pixel residuals of P over the inliers,
                    sqrt(Σ|r_i|² / 2n) (Hartley & Zisserman's convention, the one the ML floor
                    σ·sqrt(1 − k/2n) refers to; the RMS of the 2D distances is √2 larger).
    P_11dof:        projective model only: the full 11-DOF (skewed) refined camera, else None.
    rms_px_11dof:   its RMS over the inliers (≤ rms_px), else None.
    decomposition:  vdusd.camera.matrix.CameraDecomposition of P.
    view_direction: unit v (eq. 3.12), camera centre -> look-at.
    center:         finite camera centre or None (affine family, centre at infinity).
    look_at:        eq. 3.13 by the rule of vdusd.camera.matrix.look_at_point.
    distance:       |C - look_at|, None at infinity.
    flipped:        the camera is the reflection of the linear solution through the points'
                    plane (§3.4 fix of a camera behind the points, or the better Necker flip).
    rejected:       indices of the points RANSAC rejected.
    warnings:       one-line warnings (coplanarity, flips).
    """

    model: CameraModel
    P: np.ndarray
    P_linear: np.ndarray
    residuals_px: np.ndarray
    inliers: np.ndarray
    rms_px: float
    decomposition: cameras.CameraDecomposition
    view_direction: np.ndarray
    center: np.ndarray | None
    look_at: np.ndarray
    distance: float | None
    flipped: bool = False
    rejected: list[int] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    P_11dof: np.ndarray | None = None
    rms_px_11dof: float | None = None


def _fit(X: np.ndarray, x: np.ndarray, model: CameraModel, scale: float | None,
         warnings: list[str], where: str, intrinsics: Intrinsics | None = None
         ) -> tuple[np.ndarray, np.ndarray, bool]:
    """Linear candidates -> refined cameras -> the best valid one (P, P_linear, flipped)."""
    _, sv, _ = _plane_frame(X)
    ratio = sv[2] / sv[0]
    if sv[1] <= 1e-9 * sv[0]:
        raise VdError(f"the {len(X)} 3D points are collinear: no camera is determined; "
                      "expected points spread over the character", file=where)
    planar = ratio < COPLANAR_WARNING_RATIO
    if ratio <= COPLANAR_ERROR_RATIO and model.name in ("projective", "affine"):
        raise VdError(f"the 3D points are coplanar (thickness ratio {ratio:.2g}): "
                      f"{_article(model.name)} {model.name} camera is not determined; add points "
                      "off the plane or use "
                      "--model scaled-orthographic", file=where)
    if planar:
        warnings.append(f"the 3D points are nearly coplanar (thickness ratio {ratio:.3f} < "
                        f"{COPLANAR_WARNING_RATIO}): the camera is unique only up to a flip "
                        "about their plane; add points off the plane to be sure")
    try:
        cands = linear_candidates(X, x, model, scale, planar=planar, intrinsics=intrinsics)
    except DegenerateError as exc:
        raise VdError(f"{exc}: the {model.name} camera is not determined", file=where) from None
    flips = [False] + [True] * (len(cands) - 1)
    if model.name in FIXED_INTRINSICS_MODELS:
        flips = [False] * len(cands)  # several starts, not flips of one solution
    if model.name == "projective":
        P0 = cands[0]
        if np.any(cameras.depths(P0, X) <= 0) and len(cands) == 1:
            cands.append(cameras.normalize_matrix(P0 @ reflection_through_plane(X)))
            flips.append(True)
    results = []
    # the DLT of a well-determined projective camera lies near the minimum: (nearly) undamped
    # steps converge there quadratically
    damping = (_GN_START_DAMPING if model.name == "projective"
               and 2 * len(X) - model.dof >= _GN_START_MIN_REDUNDANCY else None)
    for P_lin, flip in zip(cands, flips, strict=True):
        try:
            P = refine(P_lin, X, x, model, scale, intrinsics=intrinsics, damping=damping)
        except (ValueError, np.linalg.LinAlgError):
            continue
        if not np.all(np.isfinite(P)):
            continue
        front = not _is_finite_model(model) or bool(np.all(cameras.depths(P, X) > 0))
        rms = rms_px(reprojection_residuals(P, X, x))
        results.append((not front, rms, flip, P, P_lin))
    if not results:
        raise VdError(f"no {model.name} camera could be fitted to the points", file=where)
    results.sort(key=lambda r: (r[0], r[1]))
    if results[0][0] and _is_finite_model(model):
        # Every refined DLT-based camera has points behind it: start once more from a distant
        # perspective camera built on the scaled-orthographic fit, which has all points in
        # front, and keep it if its refinement stays in front.
        try:
            P_lin = perspective_from_affine(X, x)
            if model.name in FIXED_INTRINSICS_MODELS:
                P_lin = _to_fixed_k(P_lin, intrinsics)
            P = refine(P_lin, X, x, model, scale, intrinsics=intrinsics)
            if np.all(np.isfinite(P)) and np.all(cameras.depths(P, X) > 0):
                results.insert(0, (False, rms_px(reprojection_residuals(P, X, x)), False, P,
                                   P_lin))
        except (ValueError, np.linalg.LinAlgError, DegenerateError):
            pass
    behind, rms, flip, P, P_lin = results[0]
    if behind:
        raise VdError(f"every {model.name} camera fitting the points has some of them behind "
                      f"it (best RMS {rms:.3g} px): check the correspondences or add points off "
                      "the plane of the others", file=where)
    if model.name == "projective" and flip and not planar:
        warnings.append("the linear camera was behind the points; its reflection through their "
                        "plane was used (book 3.4)")
    return P, P_lin, flip


#: _zero_skew refines its constrained Gauss–Newton start with this initial damping when the
#: 11-DOF fit has at least this many residuals more than parameters.
_GN_START_DAMPING = 1e-6
_GN_START_MIN_REDUNDANCY = 8


def _article(word: str) -> str:
    """'an' before a vowel, else 'a'."""
    return "an" if word[:1].lower() in "aeiou" else "a"


def _zero_skew(P: np.ndarray, X: np.ndarray, x: np.ndarray,
               image_size: tuple[float, float] | None = None) -> np.ndarray:
    """The zero-skew perspective camera minimising the reprojection error of (X, x), refined
    (10 DOF) from several starts derived from finite camera P — the constrained Gauss–Newton
    step of _skew_free_start; its K with the skew set to zero; with square pixels; and, when
    the image size is known, with the principal point at
    the image centre — keeping the refined camera of least reprojection error with every point
    in front. With few, noisy points the 11-DOF fit can carry a large skew, from which a single
    start may converge to a poor minimum."""
    d = _finite_krt(P)
    K0 = d.K.copy()
    K0[0, 1] = 0.0
    K1 = K0.copy()
    K1[0, 0] = K1[1, 1] = np.sqrt(abs(K0[0, 0] * K0[1, 1]))
    starts = [K0, K1]
    if image_size is not None:
        K2 = K1.copy()
        K2[0, 2], K2[1, 2] = image_size[0] / 2.0, image_size[1] / 2.0
        starts.append(K2)
    starts = [cameras.compose(K, d.R, d.t) for K in starts]
    try:
        first = _skew_free_start(P, X, x)
    except (ValueError, np.linalg.LinAlgError):
        first = None
    if first is not None and np.all(np.isfinite(first)):
        starts.insert(0, first)
    with np.errstate(all="ignore"):
        fit_err = float(np.sum((cameras.project(P, X) - x) ** 2))  # the 11-DOF fit's error
    # Within 5 % of the skewed fit's error, or within its statistical resolution: zero skew is
    # one constraint, which adds a χ²₁-distributed σ² to the error (σ² estimated as fit_err /
    # (2n − 11)); a start ending within 4σ² of fit_err leaves the others nothing to gain that
    # the noise could tell apart (P(χ²₁ > 4) < 5 %).
    dof = 2 * len(X) - 11
    resolution = max(1.05 * fit_err, fit_err + 4.0 * fit_err / dof if dof >= 8 else 0.0) + 1e-12
    best, best_err = None, np.inf
    for start in starts:
        if best is not None and best_err <= resolution:
            break  # as good as the skewed fit: the other starts cannot do much better
        try:
            # the constrained Gauss–Newton start of a well-determined camera lies near the
            # minimum: (nearly) undamped steps converge there quadratically
            near = start is first and dof >= _GN_START_MIN_REDUNDANCY
            Q = refine(start, X, x, ZERO_SKEW_PROJECTIVE,
                       damping=_GN_START_DAMPING if near else None)
        except (ValueError, np.linalg.LinAlgError):
            Q = start
        if not np.all(np.isfinite(Q)) or not np.all(cameras.depths(Q, X) > 0):
            Q = start
        with np.errstate(all="ignore"):
            err = float(np.sum((cameras.project(Q, X) - x) ** 2))
        if np.isfinite(err) and err < best_err:
            best, best_err = Q, err
    return cameras.normalize_matrix(best if best is not None else
                                    cameras.compose(K0, d.R, d.t))


def _ransac(X: np.ndarray, x: np.ndarray, model: CameraModel, scale: float | None,
            threshold: float, rng: np.random.Generator, max_iterations: int = 2000,
            confidence: float = 0.999, intrinsics: Intrinsics | None = None) -> np.ndarray:
    """MSAC over minimal samples; returns the inlier mask of the best hypothesis."""
    n = len(X)
    s = model.min_points
    best_mask = None
    best_score = np.inf
    needed = max_iterations
    it = 0
    thr2 = threshold ** 2
    while it < min(needed, max_iterations):
        it += 1
        idx = rng.choice(n, s, replace=False)
        try:
            cands = linear_candidates(X[idx], x[idx], model, scale, intrinsics=intrinsics)
        except (DegenerateError, np.linalg.LinAlgError, ValueError):
            continue
        for P in cands:
            if not np.all(np.isfinite(P)):
                continue
            with np.errstate(all="ignore"):
                r2 = np.sum((cameras.project(P, X) - x) ** 2, axis=1)
            r2 = np.where(np.isfinite(r2), r2, np.inf)
            if _is_finite_model(model):
                r2 = np.where(cameras.depths(P, X) > 0, r2, np.inf)
            score = float(np.sum(np.minimum(r2, thr2)))
            if score < best_score:
                best_score = score
                best_mask = r2 < thr2
                w = best_mask.mean()
                if w >= 1.0:
                    needed = 0
                elif w > 0:
                    needed = math.ceil(math.log(1 - confidence) / math.log(1 - w ** s))
    if best_mask is None:
        best_mask = np.ones(n, dtype=bool)
    return best_mask


def recover_camera(
    points3d: np.ndarray,
    pixels: np.ndarray,
    model: str | CameraModel = "projective",
    *,
    image_size: tuple[int, int] | None = None,
    scale: float | None = None,
    ransac: bool = False,
    ransac_threshold_px: float | None = None,
    seed: int = 0,
    source: str | None = None,
    names: Sequence[str] | None = None,
    principal_point: Sequence[float] | None = None,
    focal_px: float | None = None,
) -> CameraEstimate:
    """Recover a camera of ``model`` from frame points (n, 3) and their pixels (n, 2).

    image_size:           (W, H); used for the look-at rule of the affine family and the
                          default RANSAC threshold.
    scale:                pixels per frame unit, required by the orthographic model.
    ransac:               reject mis-clicked points by RANSAC (MSAC on minimal samples),
                          threshold ``ransac_threshold_px`` (default 1% of the image diagonal,
                          or 10 px without image size; must be finite and > 0), then refit
                          on the inliers.
    source:               file name for error messages.
    names:                point names for warnings (default "point <i>").
    principal_point:      (cx, cy) pixels of the pinhole and calibrated models (default the
                          image centre; inside the image).
    focal_px:             the calibrated model's focal length in pixels (required, > 0).

    The projective model's P is the zero-skew camera refined from the 11-DOF one (see
    CameraEstimate). When the image size is known and the refined RMS exceeds
    RMS_WARNING_FRACTION of the image diagonal, a warning names the worst points.
    Raises VdError for too few points (naming the minimum), collinear or (for projective and
    affine) coplanar points, a missing orthographic scale, a bad RANSAC threshold, or no
    camera in front."""
    m = get_model(model) if isinstance(model, str) else model
    intrinsics = fixed_intrinsics(m, image_size, principal_point, focal_px, source)
    X = np.asarray(points3d, dtype=np.float64)
    x = np.asarray(pixels, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 3 or x.shape != (len(X), 2):
        raise VdError(f"expected n 3D points and n pixels, got shapes {X.shape} and {x.shape}",
                      file=source)
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(x))):
        raise VdError("points and pixels must be finite numbers", file=source)
    n = len(X)
    if n < m.min_points:
        raise VdError(f"the {m.name} camera needs at least {m.min_points} points, got {n}",
                      file=source)
    if m.name == "orthographic" and (scale is None or not np.isfinite(scale) or scale <= 0):
        raise VdError(f"the orthographic camera needs its scale (pixels per unit > 0), got "
                      f"{scale!r}; set image.pixels_per_unit or use scaled-orthographic",
                      file=source)
    if ransac_threshold_px is not None and not (
            isinstance(ransac_threshold_px, (int, float, np.floating, np.integer))
            and math.isfinite(float(ransac_threshold_px)) and float(ransac_threshold_px) > 0):
        raise VdError(f"the RANSAC threshold {ransac_threshold_px!r} px must be a finite number "
                      "> 0", file=source)
    warnings: list[str] = []
    inliers = np.ones(n, dtype=bool)
    if ransac:
        if n < m.min_points + 2:
            raise VdError(f"RANSAC with the {m.name} camera needs at least {m.min_points + 2} "
                          f"points to reject any, got {n}", file=source)
        if ransac_threshold_px is None:
            ransac_threshold_px = (0.01 * float(np.hypot(*image_size)) if image_size is not None
                                   else 10.0)
        rng = np.random.default_rng(seed)
        inliers = _ransac(X, x, m, scale, float(ransac_threshold_px), rng,
                          intrinsics=intrinsics)
        if inliers.sum() < m.min_points:
            raise VdError(f"RANSAC kept only {int(inliers.sum())} points within "
                          f"{ransac_threshold_px:g} px; the {m.name} camera needs "
                          f"{m.min_points}", file=source)
        for _ in range(3):  # refit on inliers, re-classify with the refined camera
            P, P_lin, flipped = _fit(X[inliers], x[inliers], m, scale, [], source,
                                     intrinsics)
            new = reprojection_residuals(P, X, x) < ransac_threshold_px
            if new.sum() < m.min_points or np.array_equal(new, inliers):
                break
            inliers = new
    P, P_lin, flipped = _fit(X[inliers], x[inliers], m, scale, warnings, source, intrinsics)
    P = cameras.normalize_matrix(P)
    P11 = rms11 = None
    if m.name == "projective":
        P11 = P
        rms11 = rms_px(reprojection_residuals(P11, X[inliers], x[inliers]))
        P = _zero_skew(P11, X[inliers], x[inliers], image_size)
    res = reprojection_residuals(P, X, x)
    rms = rms_px(res[inliers])
    if image_size is not None:
        diag = float(np.hypot(*image_size))
        if rms > RMS_WARNING_FRACTION * diag or \
                float(res[inliers].max()) > POINT_WARNING_FRACTION * diag:
            warnings.append(_rms_warning(rms, diag, res, inliers, names, ransac))
    camera = CameraMatrix.from_matrix(P, image_size)
    dec = camera.decompose()
    look, dist = camera.look_at_point(X[inliers])
    return CameraEstimate(
        model=m, P=P, P_linear=P_lin, residuals_px=res, inliers=inliers, rms_px=rms,
        decomposition=dec, view_direction=dec.view_direction, center=dec.center,
        look_at=look, distance=dist, flipped=flipped,
        rejected=[int(i) for i in np.flatnonzero(~inliers)], warnings=warnings,
        P_11dof=P11, rms_px_11dof=rms11)


def fixed_intrinsics(model: CameraModel, image_size: Sequence[float] | None,
                     principal_point: Sequence[float] | None, focal_px: float | None,
                     source: str | None = None) -> Intrinsics | None:
    """The fixed Intrinsics of the pinhole / calibrated model (principal point default: the
    image centre), None for the other models; VdError (one line) for a principal point or
    focal length given to a model that does not fix it, a calibrated model without a focal
    length, a focal length that is not a finite number > 0, or a principal point that is not
    finite or lies outside the W×H image."""
    if model.name not in FIXED_INTRINSICS_MODELS:
        if principal_point is not None:
            raise VdError(f"a principal point is fixed only by --model pinhole or calibrated, "
                          f"not {model.name}", file=source)
        if focal_px is not None:
            raise VdError(f"--focal-px {focal_px!r} needs --model calibrated (the {model.name} "
                          "model estimates its focal length)", file=source)
        return None
    if model.name == "calibrated":
        if focal_px is None:
            raise VdError("the calibrated camera needs its focal length in pixels (--focal-px F)",
                          file=source)
        if not (isinstance(focal_px, (int, float, np.integer, np.floating))
                and math.isfinite(float(focal_px)) and float(focal_px) > 0):
            raise VdError(f"--focal-px {focal_px!r} must be a finite number of pixels > 0",
                          file=source)
    elif focal_px is not None:
        raise VdError(f"--focal-px {focal_px!r} needs --model calibrated (the pinhole model "
                      "estimates its focal length)", file=source)
    size = None if image_size is None else (float(image_size[0]), float(image_size[1]))
    if principal_point is None:
        if size is None:
            raise VdError(f"the {model.name} camera needs the image size or a principal point",
                          file=source)
        pp = (size[0] / 2.0, size[1] / 2.0)
    else:
        try:
            pp = tuple(float(v) for v in principal_point)
        except (TypeError, ValueError):
            pp = ()
        if len(pp) != 2 or not all(math.isfinite(v) for v in pp):
            raise VdError(f"--principal-point {principal_point!r} must be two finite pixel "
                          "coordinates X Y", file=source)
        if size is not None and not (0.0 <= pp[0] <= size[0] and 0.0 <= pp[1] <= size[1]):
            raise VdError(f"--principal-point ({pp[0]:g}, {pp[1]:g}) lies outside the "
                          f"{size[0]:g}x{size[1]:g} image; expected 0 <= X <= W, 0 <= Y <= H",
                          file=source)
    return Intrinsics(principal_point=pp,
                      focal_px=None if focal_px is None else float(focal_px), image_size=size)


def _rms_warning(rms: float, diag: float, res: np.ndarray, inliers: np.ndarray,
                 names: Sequence[str] | None, ransac: bool, worst: int = 3) -> str:
    """One line: the fit is too poor for a sketch (RMS or one point above the documented
    fractions of the image diagonal `diag`); the `worst` points with their errors."""
    idx = np.flatnonzero(inliers)
    idx = idx[np.argsort(-res[idx], kind="stable")][:worst]
    pts = ", ".join(f"{int(i)} ({names[i] if names is not None else f'point {int(i)}'}) "
                    f"{float(res[i]):.1f} px" for i in idx)
    advice = ("check these correspondences (or lower --ransac-threshold)" if ransac
              else "a mis-clicked point? rerun with --ransac to reject it")
    return (f"poor fit: reprojection RMS {rms:.3g} px (warning above "
            f"{100 * RMS_WARNING_FRACTION:g}% of the image diagonal, "
            f"{RMS_WARNING_FRACTION * diag:.3g} px, or one point above "
            f"{100 * POINT_WARNING_FRACTION:g}%, {POINT_WARNING_FRACTION * diag:.3g} px); "
            f"worst points: {pts}; {advice}")


def ml_floor(sigma: float, model: CameraModel | str, n: int) -> float:
    """Expected RMS reprojection error of the maximum-likelihood estimate under isotropic
    Gaussian pixel noise σ: σ·sqrt(1 − k/(2n)), k the model's degrees of freedom (11 for
    "projective", the 11-DOF camera; pass ZERO_SKEW_PROJECTIVE for the written 10-DOF one)."""
    m = get_model(model) if isinstance(model, str) else model
    return float(sigma * math.sqrt(max(0.0, 1.0 - m.dof / (2.0 * n))))
