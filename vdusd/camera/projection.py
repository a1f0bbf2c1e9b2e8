"""Image formation through a 3×4 camera matrix P: projection, depth, the one normal form of P,
composition from intrinsics and pose, and the one look-at rule (book appendix A).

Conventions (shared by all of vdusd; see also :mod:`vdusd.camera.matrix`):

* ``P`` maps homogeneous points of a *frame* (the view space frame, by default the world) to
  pixels, ``x ~ P @ [X, 1]``; pixels are continuous with the origin at the top-left corner, x
  right, y down; the image spans [0, W] × [0, H] and the top-left pixel's centre is (0.5, 0.5).
* Camera axes in the computer-vision convention: x right, y down, z forward (the view
  direction). A rotation ``R`` has these axes, in the frame, as its rows.
* A *finite* camera has a centre C in the frame (det M ≠ 0, M = P[:, :3]); an *affine* camera
  (the affine family of eq. A.8: affine, weak-perspective, scaled-orthographic, orthographic)
  has its centre at infinity, i.e. a last row (0, 0, 0, p34).

Normal form
-----------
P and λP (λ ≠ 0) are the same camera. :func:`normalize_matrix` picks one representative:

* finite: det M > 0 and ‖m³‖ = 1 (m³ = P[2, :3]). Then the third homogeneous coordinate
  w = m³·X + p34 of a point is its depth along the principal axis in frame units, positive in
  front of the camera (Hartley & Zisserman §6.2.3), and the principal axis is +m³;
* affine: P[2, 3] = 1 and P[2, :3] = 0 exactly, so w = 1 and the first two rows are in pixels
  per frame unit.

Every consumer (recovery, rasteriser, silhouettes, posing) uses this one form.

Point arrays are "stacks": any shape (..., 3); a single point (3,) is treated as one row (1, 3)
by the functions here (so ``project(P, X)`` of a (3,) point is (1, 2));
:class:`vdusd.camera.CameraMatrix` methods keep the stack shape instead.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "affine_direction",
    "as_points",
    "compose",
    "compose_affine",
    "depths",
    "is_affine",
    "look_at_matrix",
    "look_at_rotation",
    "look_at_transform",
    "normalize_matrix",
    "project",
    "project_with_depth",
    "relative_difference",
]

Array = NDArray[np.float64]

#: Camera axes, computer vision (x right, y down, z forward) -> USD (x right, y up, -z forward).
CV_TO_USD = np.diag([1.0, -1.0, -1.0])


def as_points(X: ArrayLike, dim: int = 3, what: str = "points") -> Array:
    """``X`` as a float64 array of shape (..., dim) with at least 2 dimensions ((dim,) becomes
    (1, dim)); ValueError for any other shape."""
    X = np.asarray(X, dtype=np.float64)
    if X.ndim == 1:
        X = X[None, :]
    if X.ndim < 2 or X.shape[-1] != dim:
        raise ValueError(f"{what} must have shape (n, {dim}), got {X.shape}")
    return X


def is_affine(P: ArrayLike, tol: float = 1e-12) -> bool:
    """True when P is a camera at infinity: its last row is (0, 0, 0, p34), p34 ≠ 0, up to
    ``tol`` relative to the size of the first two rows' 3×3 part."""
    P = np.asarray(P, dtype=np.float64)
    scale = np.linalg.norm(P[:2, :3])
    return bool(np.linalg.norm(P[2, :3]) <= tol * scale and abs(P[2, 3]) > 0)


def affine_direction(P: ArrayLike) -> Array:
    """Unit direction of projection of an affine camera, oriented into the scene: m1 × m2 of
    P / p34, normalised (so that K has a positive diagonal and R = (r1, r2, r1 × r2) is a
    rotation)."""
    P = np.asarray(P, dtype=np.float64) / P[2, 3]
    d = np.cross(P[0, :3], P[1, :3])
    return d / np.linalg.norm(d)


def normalize_matrix(P: ArrayLike) -> Array:
    """The normal form of P (module docstring): affine cameras get P[2, 3] = 1 and a last row
    of exactly (0, 0, 0, 1); finite cameras get det(M) > 0 and ‖m³‖ = 1."""
    P = np.asarray(P, dtype=np.float64)
    if is_affine(P):
        out = P / P[2, 3]
        out[2, :3] = 0.0
        return out
    M = P[:, :3]
    s = np.sign(np.linalg.det(M)) / np.linalg.norm(M[2])
    return P * s


def relative_difference(P: ArrayLike, Q: ArrayLike) -> float:
    """‖P̂ − Q̂‖ / ‖P̂‖ of the normal forms (see :func:`normalize_matrix`), each scaled to unit
    Frobenius norm: a scale-free distance between two camera matrices."""
    a = normalize_matrix(P)
    b = normalize_matrix(Q)
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    return float(np.linalg.norm(a - b))


def project_with_depth(P: ArrayLike, X: ArrayLike) -> tuple[Array, Array]:
    """(pixels (..., 2), depths (...,)) of frame points X (..., 3) through P.

    Pixels are ``P [X, 1]`` dehomogenised; a point on the principal plane (w = 0) gives inf or
    nan without a warning. Depths are as in :func:`depths`."""
    P = np.asarray(P, dtype=np.float64)
    X = as_points(X)
    h = X @ P[:, :3].T + P[:, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = h[..., :2] / h[..., 2:3]
    if is_affine(P):
        return xy, X @ affine_direction(P)
    M = P[:, :3]
    return xy, np.sign(np.linalg.det(M)) * h[..., 2] / np.linalg.norm(M[2])


def project(P: ArrayLike, X: ArrayLike) -> Array:
    """Pixels (..., 2) of the frame points X (..., 3) through the 3×4 camera matrix P
    (origin top-left, y down); inf/nan without a warning for points on the principal plane."""
    P = np.asarray(P, dtype=np.float64)
    X = as_points(X)
    h = X @ P[:, :3].T + P[:, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        return h[..., :2] / h[..., 2:3]


def depths(P: ArrayLike, X: ArrayLike) -> Array:
    """Signed depth (...,) of each frame point X (..., 3) in front of camera P (H&Z eq. 6.15).

    For a finite camera it is the distance along the principal axis in frame units (> 0 in
    front of the camera), independent of the scale and sign of P; for an affine camera (centre
    at infinity) every point is in front and the value is the coordinate along the direction
    of projection relative to the frame origin."""
    P = np.asarray(P, dtype=np.float64)
    X = as_points(X)
    if is_affine(P):
        return X @ affine_direction(P)
    M = P[:, :3]
    w = X @ M[2] + P[2, 3]
    return np.sign(np.linalg.det(M)) * w / np.linalg.norm(M[2])


def compose(K: ArrayLike, R: ArrayLike, t: ArrayLike) -> Array:
    """The finite camera P = K [R | t] (3×4); the centre is C = −Rᵀ t."""
    return np.asarray(K, float) @ np.hstack([np.asarray(R, float), np.reshape(t, (3, 1))])


def compose_affine(ax: float, ay: float, skew: float, R: ArrayLike, t2: ArrayLike) -> Array:
    """The affine camera of eq. A.8: [[ax, s, 0], [0, ay, 0], [0, 0, 1]] [r1 t1; r2 t2; 0 1],
    where r1, r2 are the first two rows of R and t2 = (t1, t2) are in frame units."""
    R = np.asarray(R, float)
    K2 = np.array([[ax, skew], [0.0, ay]])
    top = K2 @ np.hstack([R[:2], np.reshape(t2, (2, 1))])
    return np.vstack([top, [0.0, 0.0, 0.0, 1.0]])


# --------------------------------------------------------------------------------------------
# The look-at rule (one convention for the whole package)
# --------------------------------------------------------------------------------------------

#: Above this |cos| between the view direction and ``up``, ``up`` is replaced (see
#: :func:`look_at_rotation`).
_PARALLEL_COS = 0.999


def look_at_rotation(direction: ArrayLike, up: Sequence[float] | ArrayLike | None = None
                     ) -> Array:
    """Rotation R (3×3) of a camera looking along ``direction`` (any length > 0): its rows are
    the camera's x (right), y (down) and z (forward = the unit direction) axes in the frame,
    with the image's up (−y) as close to ``up`` as possible.

    ``up`` defaults to +Y. When the direction is within about 2.6° of ``up`` (|cos| > 0.999),
    ``up`` is replaced by (0, 0, −1) if the direction points down (direction_y < 0), else by
    (0, 0, 1); should that be parallel too (looking along ±Z with ``up`` = ±Z), by +Y. The USD
    camera of the same pose has the axes x, −y, −z
    (:func:`look_at_transform`)."""
    z = np.asarray(direction, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(z))
    if not np.isfinite(n) or n == 0.0:
        raise ValueError(f"look-at direction {z.tolist()} must be finite and non-zero")
    z = z / n
    upv = np.asarray(up if up is not None else (0.0, 1.0, 0.0), dtype=np.float64).reshape(3)
    un = float(np.linalg.norm(upv))
    if un == 0.0 or abs(float(upv @ z)) / un > _PARALLEL_COS:
        upv = np.array([0.0, 0.0, -1.0 if z[1] < 0 else 1.0])
        if abs(float(upv @ z)) > _PARALLEL_COS:
            upv = np.array([0.0, 1.0, 0.0])
    x = np.cross(z, upv)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.vstack([x, y, z])


def look_at_matrix(center: ArrayLike, target: ArrayLike,
                   up: Sequence[float] | ArrayLike | None = (0.0, 1.0, 0.0)) -> Array:
    """Rotation R (rows = camera x right, y down, z forward in the frame) of a camera at
    ``center`` looking at ``target``: :func:`look_at_rotation` of ``target − center``."""
    return look_at_rotation(np.asarray(target, float) - np.asarray(center, float), up)


def look_at_transform(center: ArrayLike, direction: ArrayLike,
                      up: Sequence[float] | ArrayLike | None = None) -> Array:
    """4×4 row-vector camera-to-frame transform of a USD camera (−Z forward, +Y up) at
    ``center`` looking along ``direction``, by the rule of :func:`look_at_rotation`: rows 0-2
    are the USD camera's x, y, z axes in the frame (x, −y, −z of R), row 3 is the centre;
    ``p_frame = p_cam @ M[:3, :3] + M[3, :3]``."""
    M = np.eye(4)
    M[:3, :3] = CV_TO_USD @ look_at_rotation(direction, up)
    M[3, :3] = np.asarray(center, dtype=np.float64).reshape(3)
    return M
