"""The 2D stick skeleton tied to the contours (book §4.3.2).

On the first frame each joint is written as an affine combination of its contour's control
points, ``j = Σ_k w_k X_k`` with ``Σ_k w_k = 1``: these coordinates relative to the control
points are fixed, so the joint is tracked with the contour. Any affine map of the control
points (the similarity and affine shape spaces) moves the joint by the same map exactly.

The weights are the smallest in a locality-weighted norm, ``min Σ_k (1 + (d_k / d̄)²) w_k²``
under the two constraints, with d_k the distance from the joint to control point k: nearby
control points carry the joint, so a free-form deformation far from it barely moves it.
"""

from __future__ import annotations

import numpy as np

from vdusd.errors import VdError


def tie_joint(control_points: np.ndarray, pixel: np.ndarray, *, name: str = "joint",
              contour: str = "contour", file: str | None = None) -> np.ndarray:
    """Weights (N,) of the joint at `pixel` (2,) relative to `control_points` (N, 2), both in
    image pixels (see the module docstring). VdError when the control points are collinear and
    the joint is off their line (no affine combination reaches it)."""
    X = np.asarray(control_points, dtype=np.float64)
    j = np.asarray(pixel, dtype=np.float64)
    d = np.linalg.norm(X - j, axis=1)
    scale = max(float(d.mean()), 1e-9)
    inv_pen = 1.0 / (1.0 + (d / scale) ** 2)  # D^-1
    C = np.vstack([X.T, np.ones(len(X))])  # (3, N)
    rhs = np.array([j[0], j[1], 1.0])
    G = (C * inv_pen) @ C.T
    lam = np.linalg.lstsq(G, rhs, rcond=1e-10)[0]
    w = inv_pen * (C.T @ lam)
    err = float(np.linalg.norm(C @ w - rhs))
    if err > 1e-6 * max(1.0, scale):
        raise VdError(f"joint {name!r}: the control points of contour {contour!r} are collinear "
                      f"and the joint at ({j[0]:g}, {j[1]:g}) is off their line, so it cannot "
                      "be tied to them (add a control point off the line)", file=file)
    return w


def joint_positions(weights: np.ndarray, control_points: np.ndarray) -> np.ndarray:
    """The joint (2,) px of `weights` (N,) at the current `control_points` (N, 2)."""
    return np.asarray(weights) @ np.asarray(control_points, dtype=np.float64)
