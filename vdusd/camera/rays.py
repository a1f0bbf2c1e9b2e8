"""Back-projection of sketch pixels to 3D goals (book §3.5.2, eq. 3.7–3.8).

A pixel ``e = (x, y)`` (origin top-left, y down) and a 3×4 camera ``P`` define the set of frame
points that project to ``e``: the back-projected ray ``R_e = C + λ P⁺ ê`` of eq. 3.7 (through the
camera centre C of a finite camera; along the direction of projection of an affine one). Its
points satisfy the two linear constraints of eq. 3.8,

    (p₁ − x p₃)·[X, 1] = 0,   (p₂ − y p₃)·[X, 1] = 0        (pᵢ the rows of P),

i.e. ``A X = b`` with ``A = [[p₁₁ − x p₃₁, p₁₂ − x p₃₂, p₁₃ − x p₃₃], [p₂₁ − y p₃₁, …]]`` and
``b = [x p₃₄ − p₁₄, y p₃₄ − p₂₄]``.

Closed form with Lagrange multipliers
-------------------------------------
The goal is the point of the ray nearest the joint's current position ``E``:

    min_X ‖X − E‖²   subject to   A X = b.

With the Lagrangian ``ℒ = ‖X − E‖² − 2 μᵀ (A X − b)`` (μ ∈ ℝ², the factor 2 for neatness),
``∂ℒ/∂X = 0`` gives ``X = E + Aᵀ μ``; substituting in the constraint,
``A E + A Aᵀ μ = b``, so ``μ = (A Aᵀ)⁻¹ (b − A E)`` and

    X* = E + Aᵀ (A Aᵀ)⁻¹ (b − A E),

the orthogonal projection of E onto the line (the objective is strictly convex and the
constraints linear, so this stationary point is the unique minimum). ``A Aᵀ`` is a 2×2 matrix,
inverted in closed form; it is invertible for every pixel because ``A``'s rows are independent
combinations of the rows of the camera's 3×3 part (finite camera) or are its first two rows
(affine camera, whose last row is (0, 0, 0, p₃₄)). For an affine camera the line's direction is
the null direction of ``A``, ``p₁ × p₂`` — the same formula covers it with no special case. Each
constraint row is scaled to unit length first (the solution is unchanged) for conditioning.

The constraint describes the whole line; the nearest point may in principle lie behind a
finite camera if E does, which never happens for a character in front of its key camera.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vdusd.errors import VdError

__all__ = ["nearest_point_on_ray", "pixel_rays"]


def _check(P: ArrayLike, pixels: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    P = np.asarray(P, dtype=np.float64)
    e = np.asarray(pixels, dtype=np.float64)
    if P.shape != (3, 4) or not np.all(np.isfinite(P)):
        raise VdError(f"camera matrix has shape {P.shape}, expected a finite 3x4 matrix")
    if e.ndim != 2 or e.shape[1] != 2 or not np.all(np.isfinite(e)):
        raise VdError(f"pixels have shape {e.shape}, expected finite (n, 2)")
    return P, e


def _constraints(P: NDArray[np.float64], e: NDArray[np.float64]
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Eq. 3.8 as ``A X = b``: A (n, 2, 3), b (n, 2), each row scaled to a unit normal."""
    rows = P[None, :2, :] - e[:, :, None] * P[None, 2:3, :]  # (n, 2, 4): p_i - x_i p_3
    norm = np.linalg.norm(rows[..., :3], axis=-1, keepdims=True)
    if np.any(norm < 1e-300):
        raise VdError("camera matrix is degenerate: a back-projection constraint vanishes")
    rows = rows / norm
    return rows[..., :3], -rows[..., 3]


def nearest_point_on_ray(P: ArrayLike, pixels: ArrayLike, points: ArrayLike
                         ) -> NDArray[np.float64]:
    """For each pixel (n, 2) (origin top-left, y down) and 3D point (n, 3) in P's frame, the
    point (n, 3) of the pixel's back-projected ray nearest the given point: eq. 3.8 solved in
    closed form, ``X = E + Aᵀ (A Aᵀ)⁻¹ (b − A E)`` (module docstring). Works for finite and
    affine 3×4 cameras P; units are P's frame units."""
    P, e = _check(P, pixels)
    E = np.asarray(points, dtype=np.float64)
    if E.shape != (e.shape[0], 3) or not np.all(np.isfinite(E)):
        raise VdError(f"points have shape {E.shape}, expected finite ({e.shape[0]}, 3)")
    A, b = _constraints(P, e)
    r = b - np.einsum("nij,nj->ni", A, E)  # (n, 2)
    g00 = np.einsum("nj,nj->n", A[:, 0], A[:, 0])
    g01 = np.einsum("nj,nj->n", A[:, 0], A[:, 1])
    g11 = np.einsum("nj,nj->n", A[:, 1], A[:, 1])
    det = g00 * g11 - g01 * g01
    if np.any(det <= 1e-24):
        raise VdError("camera matrix is degenerate: a pixel's constraints are parallel")
    mu0 = (g11 * r[:, 0] - g01 * r[:, 1]) / det
    mu1 = (g00 * r[:, 1] - g01 * r[:, 0]) / det
    return E + A[:, 0] * mu0[:, None] + A[:, 1] * mu1[:, None]


def pixel_rays(P: ArrayLike, pixels: ArrayLike
               ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Back-projected rays of eq. 3.7: (origins (n, 3), unit directions (n, 3)) in P's frame.

    For a finite camera the origin is the centre C (null vector of P) and the direction
    ``M⁻¹ ê`` (oriented toward the points in front of the camera); for an affine camera the
    origin is the point of the line nearest the frame origin and the direction the null
    direction ``p₁ × p₂`` of the constraints."""
    P, e = _check(P, pixels)
    A, _ = _constraints(P, e)
    d = np.cross(A[:, 0], A[:, 1])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    M = P[:, :3]
    affine = np.linalg.norm(M[2]) <= 1e-12 * np.linalg.norm(M[:2])
    if affine:
        origin = nearest_point_on_ray(P, e, np.zeros((e.shape[0], 3)))
        sign = np.sign(np.linalg.det(np.vstack([M[:2], np.cross(M[0], M[1])])))
        return origin, d * (sign if sign != 0 else 1.0)
    C = -np.linalg.solve(M, P[:, 3])
    # orient toward positive depth: w = m3·X + p34 grows along d when sign(det M) m3·d > 0
    s = np.sign(np.linalg.det(M)) * (d @ M[2])
    d = d * np.where(s < 0, -1.0, 1.0)[:, None]
    return np.broadcast_to(C, d.shape).copy(), d
