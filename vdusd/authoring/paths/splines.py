"""Hermite joins between camera states: position, orientation and focal length (book 4.6.3).

A :class:`Node` is a camera state with its time derivatives at one time code: centre p with
velocity v and acceleration a (frame units per frame, per frame²), rotation R (column-vector
camera-to-frame) with spatial angular velocity ω and its derivative α (radians per frame,
``Ṙ Rᵀ = [ω]×``), focal length f with f′ and f″. A :class:`Piece` joins two nodes over
[t0, t1]:

* position and focal length: the cubic Hermite polynomial matching value and first derivative
  at both ends (continuity 1), or the quintic matching the second derivative too (continuity 2);
* orientation: R(t) = exp([φ(t)]×) R0 with φ a polynomial of the same degree in the rotation
  vector about the piece's first orientation (the exponential map at R0). φ(t0) = 0 and
  φ′(t0) = ω0, φ″(t0) = α0 (at φ = 0 the exponential map's left Jacobian is the identity and
  its derivative term vanishes); φ(t1) = log(R1 R0ᵀ), φ′(t1) = J⁻¹ ω1 and
  φ″(t1) = J⁻¹ (α1 − J̇ φ′(t1)) with J the left Jacobian at φ(t1). So the orientation is C1
  (C2) at both ends, like a squad or cumulative Bézier quaternion curve would be, and exactly
  polynomial in the exponential map at its start, which makes the continuity measurable.

End derivatives of a sampled path (:func:`end_node`) are those of the least-squares cubic
through its last (or first) few samples: exact for a path that is cubic over them, and a
smoothing of a tracked path's jitter otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vdusd.authoring.posing.expmap import expmap_to_matrix, matrix_to_expmap
from vdusd.errors import VdError

FIT_SAMPLES = 8
"""Samples of a path's end the end derivatives are fitted to."""
FIT_DEGREE = 3


@dataclass(frozen=True)
class Node:
    """A camera state and its time derivatives at time code `t` (units in the module doc)."""

    t: float
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    R: np.ndarray
    w: np.ndarray
    alpha: np.ndarray
    f: float
    df: float = 0.0
    ddf: float = 0.0


def skew(x: np.ndarray) -> np.ndarray:
    """[x]×, the cross-product matrix of the 3-vector x."""
    return np.array([[0.0, -x[2], x[1]], [x[2], 0.0, -x[0]], [-x[1], x[0], 0.0]])


def left_jacobian(phi: np.ndarray) -> np.ndarray:
    """The left Jacobian J(φ) of SO(3)'s exponential map: d/dt exp([φ]×) = [J(φ) φ̇]× exp."""
    th = float(np.linalg.norm(phi))
    K = skew(phi)
    if th < 1e-5:
        return np.eye(3) + 0.5 * K + K @ K / 6.0
    return (np.eye(3) + (1.0 - np.cos(th)) / th**2 * K
            + (th - np.sin(th)) / th**3 * K @ K)


def rotation_log(R: np.ndarray) -> np.ndarray:
    """The rotation vector (|φ| ≤ π) of the column-vector rotation matrices (..., 3, 3)."""
    return matrix_to_expmap(R)


def rotation_exp(phi: np.ndarray) -> np.ndarray:
    """The rotation matrices (..., 3, 3) of rotation vectors (..., 3)."""
    return expmap_to_matrix(phi)


def _fit(u: np.ndarray, y: np.ndarray, degree: int) -> np.ndarray:
    """Coefficients (degree+1, k) of the least-squares polynomial in u through y (n, k),
    lowest power first."""
    V = np.vander(u, degree + 1, increasing=True)
    coef, *_ = np.linalg.lstsq(V, y, rcond=None)
    return coef


def end_node(times: np.ndarray, centers: np.ndarray, rotations: np.ndarray,
             focals: np.ndarray, *, at: str = "end", index: int | None = None,
             samples: int = FIT_SAMPLES, degree: int = FIT_DEGREE) -> Node:
    """The state and derivatives of a sampled path at its last sample (`at` "end": fitted to
    the samples up to it) or its first (`at` "start": fitted to the samples from it), or at
    sample `index` fitted to the samples on the `at` side of it.

    Position, focal length and the rotation vectors log(R_i R_endᵀ) are fitted by least
    squares with polynomials of `degree` (capped at the number of samples − 1) over `samples`
    samples; the node's derivatives are the polynomials' at the end."""
    n = len(times)
    k = (n - 1 if at == "end" else 0) if index is None else int(index)
    sel = np.arange(max(0, k - samples + 1), k + 1) if at == "end" \
        else np.arange(k, min(n, k + samples))
    if len(sel) < 2:
        raise VdError(f"a path needs at least 2 samples on the {at} side of time "
                      f"{float(times[k]):g} to give its derivatives there")
    deg = min(degree, len(sel) - 1)
    u = np.asarray(times[sel], dtype=np.float64) - float(times[k])
    R0 = rotations[k]
    phi = rotation_log(rotations[sel] @ R0.T)
    cp = _fit(u, centers[sel], deg)
    cr = _fit(u, phi, deg)
    cf = _fit(u, np.asarray(focals[sel], dtype=np.float64)[:, None], deg)

    def d2(c: np.ndarray) -> np.ndarray:
        return 2.0 * c[2] if len(c) > 2 else np.zeros(c.shape[1])

    return Node(float(times[k]), np.asarray(centers[k], dtype=np.float64), cp[1], d2(cp),
                np.asarray(R0, dtype=np.float64), cr[1], d2(cr), float(focals[k]),
                float(cf[1, 0]), float(d2(cf)[0]))


def _hermite(h: float, y0, d0, dd0, y1, d1, dd1, continuity: int) -> np.ndarray:
    """Coefficients (in u = t − t0, lowest power first) of the polynomial matching value and
    derivative (and second derivative for `continuity` 2) at u = 0 and u = h; shape
    (4 or 6, k)."""
    y0, d0, y1, d1 = (np.atleast_1d(np.asarray(x, dtype=np.float64)) for x in (y0, d0, y1, d1))
    if continuity >= 2:
        dd0, dd1 = (np.atleast_1d(np.asarray(x, dtype=np.float64)) for x in (dd0, dd1))
        A = np.array([[1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0], [0, 0, 2, 0, 0, 0],
                      [1, h, h**2, h**3, h**4, h**5],
                      [0, 1, 2 * h, 3 * h**2, 4 * h**3, 5 * h**4],
                      [0, 0, 2, 6 * h, 12 * h**2, 20 * h**3]], dtype=np.float64)
        b = np.stack([y0, d0, dd0, y1, d1, dd1])
    else:
        A = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [1, h, h**2, h**3],
                      [0, 1, 2 * h, 3 * h**2]], dtype=np.float64)
        b = np.stack([y0, d0, y1, d1])
    return np.linalg.solve(A, b)


def _poly(coef: np.ndarray, u: np.ndarray, deriv: int = 0) -> np.ndarray:
    """Values (len(u), k) of the polynomial (or its `deriv`-th derivative) at u."""
    c = coef
    for _ in range(deriv):
        c = c[1:] * np.arange(1, len(c))[:, None]
    V = np.vander(u, len(c), increasing=True) if len(c) else np.zeros((len(u), 0))
    return V @ c


class Piece:
    """The Hermite join from node `n0` to node `n1` (module doc), C`continuity` at both ends."""

    def __init__(self, n0: Node, n1: Node, continuity: int = 1) -> None:
        if continuity not in (1, 2):
            raise VdError(f"continuity {continuity} is not 1 or 2")
        h = n1.t - n0.t
        if not h > 0:
            raise VdError(f"a path segment must go forward in time ({n0.t:g} -> {n1.t:g})")
        self.n0, self.n1, self.continuity, self.h = n0, n1, continuity, h
        self.pos = _hermite(h, n0.p, n0.v, n0.a, n1.p, n1.v, n1.a, continuity)
        self.foc = _hermite(h, n0.f, n0.df, n0.ddf, n1.f, n1.df, n1.ddf, continuity)
        Phi = rotation_log(n1.R @ n0.R.T)
        J = left_jacobian(Phi)
        d1 = np.linalg.solve(J, n1.w)
        eps = 1e-6
        Jdot = (left_jacobian(Phi + eps * d1) - left_jacobian(Phi - eps * d1)) / (2 * eps)
        dd1 = np.linalg.solve(J, n1.alpha - Jdot @ d1)
        self.rot = _hermite(h, np.zeros(3), n0.w, n0.alpha, Phi, d1, dd1, continuity)

    def positions(self, t: np.ndarray, deriv: int = 0) -> np.ndarray:
        """(len(t), 3) centres (or their `deriv`-th time derivative) at time codes `t`."""
        return _poly(self.pos, np.asarray(t, dtype=np.float64) - self.n0.t, deriv)

    def focals(self, t: np.ndarray, deriv: int = 0) -> np.ndarray:
        """(len(t),) focal lengths (or a derivative) at time codes `t`."""
        return _poly(self.foc, np.asarray(t, dtype=np.float64) - self.n0.t, deriv)[:, 0]

    def rotation_vectors(self, t: np.ndarray, deriv: int = 0) -> np.ndarray:
        """(len(t), 3) φ(t) (or a derivative): R(t) = exp([φ(t)]×) R0."""
        return _poly(self.rot, np.asarray(t, dtype=np.float64) - self.n0.t, deriv)

    def rotations(self, t: np.ndarray) -> np.ndarray:
        """(len(t), 3, 3) camera rotations at time codes `t`."""
        return rotation_exp(self.rotation_vectors(t)) @ self.n0.R


def smoothstep(s: np.ndarray, continuity: int = 1) -> np.ndarray:
    """A weight rising from 0 at s <= 0 to 1 at s >= 1 with zero first (and, for `continuity`
    2, second) derivatives at both ends: 3s² − 2s³, or 6s⁵ − 15s⁴ + 10s³."""
    s = np.clip(np.asarray(s, dtype=np.float64), 0.0, 1.0)
    if continuity >= 2:
        return s**3 * (s * (6.0 * s - 15.0) + 10.0)
    return s * s * (3.0 - 2.0 * s)
