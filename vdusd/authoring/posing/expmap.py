"""Exponential-map rotations (book appendix B; Grassia 1998), vectorised over stacks.

A rotation is a 3-vector ``v``: its direction is the axis, its length the angle in radians
(right-handed). Quaternions are ``[x, y, z, w]`` (scalar last, as scipy and the book write
them). Rotation matrices are *column-vector* matrices ``R`` (``p' = R @ p``), the same as
``scipy.spatial.transform.Rotation.as_matrix``; a USD row-vector matrix holds ``R.T`` in its
upper-left 3×3 block (``p' = p @ R.T``).

Every function takes arrays of shape ``(..., 3)`` / ``(..., 4)`` / ``(..., 3, 3)`` and maps over
the leading axes.

Two slips in the book are corrected here (both are checked against finite differences and
scipy in tests/test_expmap.py):

* eq. B.4/B.5: ``sin(θ/2)/θ = 1/2 − θ²/48 + θ⁴/3840 − …`` (the book prints ``+ θ²/48``; its own
  ``TSinc`` in B.8 has the right sign);
* eq. B.8, the ``l ≠ n`` case has no ``TSinc`` term: ``∂q_l/∂v_n = v_l v_n c(θ)`` with
  ``c(θ) = (cos(θ/2)/2 − sin(θ/2)/θ)/θ² = −1/24 + θ²/960 − …`` (eq. B.7 has it right).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "SMALL_ANGLE",
    "cross",
    "dmatrix_dexpmap",
    "dmatrix_dquat",
    "dquat_dexpmap",
    "expmap_to_matrix",
    "expmap_to_quat",
    "from_swing_twist",
    "half_sinc",
    "matrix_to_expmap",
    "matrix_to_quat",
    "quat_conjugate",
    "quat_multiply",
    "quat_rotate",
    "quat_slerp",
    "quat_to_expmap",
    "quat_to_matrix",
    "reparameterize",
    "swing_twist",
    "twist_angle",
]

#: Below this angle (the fourth root of machine epsilon, eq. B.5) sin(θ/2)/θ uses its Taylor form.
SMALL_ANGLE: float = float(np.finfo(np.float64).eps ** 0.25)
#: Below this angle the derivative coefficient c(θ) of eq. B.7/B.8 uses its Taylor form; the
#: closed form loses about eps/θ² of relative precision, the three-term series about θ⁶/10⁶.
_SMALL_DERIV = 1e-3

Array = NDArray[np.float64]


def _f64(x: ArrayLike) -> Array:
    return np.asarray(x, dtype=np.float64)


def cross(a: ArrayLike, b: ArrayLike) -> Array:
    """Cross product over the last axis (broadcasting), without np.cross's axis shuffling
    (several times faster on small stacks)."""
    a, b = _f64(a), _f64(b)
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def half_sinc(theta: ArrayLike) -> Array:
    """``sin(θ/2)/θ`` for angles θ ≥ 0 (radians), with the Taylor form ``1/2 − θ²/48`` below
    :data:`SMALL_ANGLE` (eq. B.3–B.5), so it is exact and smooth at θ = 0."""
    t = _f64(theta)
    small = t <= SMALL_ANGLE
    safe = np.where(small, 1.0, t)
    return np.where(small, 0.5 - t * t / 48.0, np.sin(0.5 * safe) / safe)


def _deriv_coeff(theta: Array) -> Array:
    """``c(θ) = (1/θ) d/dθ [sin(θ/2)/θ] = (cos(θ/2)/2 − sin(θ/2)/θ)/θ²`` (Taylor near 0)."""
    small = theta < _SMALL_DERIV
    t = np.where(small, 1.0, theta)
    exact = (0.5 * np.cos(0.5 * t) - np.sin(0.5 * t) / t) / (t * t)
    t2 = theta * theta
    series = -1.0 / 24.0 + t2 / 960.0 - t2 * t2 / 107520.0
    return np.where(small, series, exact)


def expmap_to_quat(v: ArrayLike) -> Array:
    """Unit quaternion ``[x, y, z, w]`` of the rotation ``v`` (radians): eq. B.2,
    ``q = [sin(θ/2)/θ · v, cos(θ/2)]`` with θ = |v| (B.5 near zero)."""
    v = _f64(v)
    theta = np.sqrt(np.einsum("...i,...i->...", v, v))
    s = half_sinc(theta)
    return np.concatenate([v * s[..., None], np.cos(0.5 * theta)[..., None]], axis=-1)


def quat_to_expmap(q: ArrayLike) -> Array:
    """Log map: the exponential map ``v`` (|v| ≤ π) of the unit quaternion ``q = [x, y, z, w]``.

    ``q`` and ``−q`` give the same ``v``; the input need not be exactly normalised."""
    q = _f64(q)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    q = np.where(q[..., 3:4] < 0.0, -q, q)
    xyz = q[..., :3]
    s = np.linalg.norm(xyz, axis=-1)  # sin(θ/2)
    w = q[..., 3]
    theta = 2.0 * np.arctan2(s, w)
    small = s < SMALL_ANGLE
    # θ / sin(θ/2); its series near 0 (w ≈ 1) is 2 (1 + s²/6 + …) / w-free to this order.
    ratio = np.where(small, 2.0 + s * s / 3.0, theta / np.where(small, 1.0, s))
    return xyz * ratio[..., None]


def quat_to_matrix(q: ArrayLike) -> Array:
    """Column-vector rotation matrix ``R`` (…, 3, 3) of the unit quaternion ``q = [x, y, z, w]``."""
    q = _f64(q)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    out = np.stack([1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
                    2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
                    2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)], axis=-1)
    return out.reshape((*q.shape[:-1], 3, 3))


def expmap_to_matrix(v: ArrayLike) -> Array:
    """Column-vector rotation matrix (…, 3, 3) of the exponential map ``v`` (radians)."""
    return quat_to_matrix(expmap_to_quat(v))


def matrix_to_quat(R: ArrayLike) -> Array:
    """Unit quaternion ``[x, y, z, w]`` (w ≥ 0) of a column-vector rotation matrix (…, 3, 3),
    by Shepperd's method (the largest of w², x², y², z² picks the stable formula)."""
    R = _f64(R)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    cand = np.stack([
        np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                  R[..., 1, 0] - R[..., 0, 1], 1 + tr], axis=-1),
        np.stack([1 + m00 - m11 - m22, R[..., 0, 1] + R[..., 1, 0],
                  R[..., 0, 2] + R[..., 2, 0], R[..., 2, 1] - R[..., 1, 2]], axis=-1),
        np.stack([R[..., 0, 1] + R[..., 1, 0], 1 - m00 + m11 - m22,
                  R[..., 1, 2] + R[..., 2, 1], R[..., 0, 2] - R[..., 2, 0]], axis=-1),
        np.stack([R[..., 0, 2] + R[..., 2, 0], R[..., 1, 2] + R[..., 2, 1],
                  1 - m00 - m11 + m22, R[..., 1, 0] - R[..., 0, 1]], axis=-1),
    ], axis=-2)  # (..., 4 candidates, 4)
    pick = np.argmax(np.stack([tr, m00, m11, m22], axis=-1), axis=-1)
    q = np.take_along_axis(cand, pick[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:4] < 0.0, -q, q)


def matrix_to_expmap(R: ArrayLike) -> Array:
    """Exponential map (|v| ≤ π) of a column-vector rotation matrix (…, 3, 3)."""
    return quat_to_expmap(matrix_to_quat(R))


def dquat_dexpmap(v: ArrayLike) -> Array:
    """Jacobian ``∂q/∂v`` (…, 4, 3) of :func:`expmap_to_quat`: row l is a quaternion
    component (x, y, z, w), column n a component of ``v`` (eq. B.7; B.8 near θ = 0).

    ``∂q_w/∂v_n = −½ v_n sin(θ/2)/θ`` and ``∂q_l/∂v_n = δ_ln sin(θ/2)/θ + v_l v_n c(θ)``."""
    v = _f64(v)
    theta = np.linalg.norm(v, axis=-1)
    s = half_sinc(theta)
    c = _deriv_coeff(theta)
    out = np.empty((*v.shape[:-1], 4, 3))
    out[..., :3, :] = v[..., :, None] * v[..., None, :] * c[..., None, None]
    out[..., :3, :] += np.eye(3) * s[..., None, None]
    out[..., 3, :] = -0.5 * v * s[..., None]
    return out


def _dmatrix_dquat_formula(q: Array) -> Array:
    x, y, z, w = (q[..., i] for i in range(4))
    zero = np.zeros_like(x)
    d = np.empty((*q.shape[:-1], 3, 3, 4))
    # rows of R, each entry's gradient w.r.t. (x, y, z, w)
    d[..., 0, 0, :] = np.stack([zero, -4 * y, -4 * z, zero], -1)
    d[..., 0, 1, :] = np.stack([2 * y, 2 * x, -2 * w, -2 * z], -1)
    d[..., 0, 2, :] = np.stack([2 * z, 2 * w, 2 * x, 2 * y], -1)
    d[..., 1, 0, :] = np.stack([2 * y, 2 * x, 2 * w, 2 * z], -1)
    d[..., 1, 1, :] = np.stack([-4 * x, zero, -4 * z, zero], -1)
    d[..., 1, 2, :] = np.stack([-2 * w, 2 * z, 2 * y, -2 * x], -1)
    d[..., 2, 0, :] = np.stack([2 * z, -2 * w, 2 * x, -2 * y], -1)
    d[..., 2, 1, :] = np.stack([2 * w, 2 * z, 2 * y, 2 * x], -1)
    d[..., 2, 2, :] = np.stack([-4 * x, -4 * y, zero, zero], -1)
    return d


#: ∂R/∂q is linear in q: ∂R_ij/∂q_c = Σ_d _DRDQ[i, j, c, d] q_d.
_DRDQ = np.moveaxis(_dmatrix_dquat_formula(np.eye(4)), 0, -1)


def dmatrix_dquat(q: ArrayLike) -> Array:
    """``∂R/∂q`` (…, 3, 3, 4) of :func:`quat_to_matrix` (the unit-quaternion formula,
    differentiated without renormalisation, as eq. B.6 uses it)."""
    return np.einsum("ijcd,...d->...ijc", _DRDQ, _f64(q))


def dmatrix_dexpmap(v: ArrayLike) -> Array:
    """``∂R/∂v`` (…, 3, 3, 3), last axis the component of ``v``: eq. B.6,
    ``∂R/∂v = ∂R/∂q · ∂q/∂v``."""
    v = _f64(v)
    q = expmap_to_quat(v)
    return np.einsum("...ijk,...kn->...ijn", dmatrix_dquat(q), dquat_dexpmap(v))


def reparameterize(v: ArrayLike, threshold: float = np.pi) -> Array:
    """Keep exponential maps away from the singular shell |v| = 2π (appendix B.3, Grassia §4):
    every ``v`` with |v| > ``threshold`` is replaced by ``(1 − 2π/|v|) v``, the same rotation
    with angle 2π − |v| about the opposite axis direction (so |v| ≤ π afterwards)."""
    v = _f64(v)
    theta = np.linalg.norm(v, axis=-1, keepdims=True)
    far = theta > threshold
    scale = np.where(far, 1.0 - 2.0 * np.pi / np.where(far, theta, 1.0), 1.0)
    return v * scale


def quat_multiply(a: ArrayLike, b: ArrayLike) -> Array:
    """Hamilton product ``a b`` of quaternions ``[x, y, z, w]`` (the rotation b, then a)."""
    a, b = _f64(a), _f64(b)
    av, aw = a[..., :3], a[..., 3:]
    bv, bw = b[..., :3], b[..., 3:]
    vec = aw * bv + bw * av + cross(av, bv)
    w = aw * bw - np.sum(av * bv, axis=-1, keepdims=True)
    return np.concatenate([vec, w], axis=-1)


def quat_conjugate(q: ArrayLike) -> Array:
    """Conjugate (the inverse, for unit quaternions) of ``[x, y, z, w]``."""
    q = _f64(q)
    return np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def quat_rotate(q: ArrayLike, p: ArrayLike) -> Array:
    """Rotate vectors ``p`` (…, 3) by unit quaternions ``q`` (…, 4): ``q p q*``."""
    q, p = _f64(q), _f64(p)
    u, w = q[..., :3], q[..., 3:]
    t = 2.0 * cross(u, p)
    return p + w * t + cross(u, t)


def quat_slerp(a: ArrayLike, b: ArrayLike, t: ArrayLike) -> Array:
    """Spherical linear interpolation from unit quaternion ``a`` (t = 0) to ``b`` (t = 1) along
    the shorter arc."""
    a, b = _f64(a), _f64(b)
    t = _f64(t)[..., None]
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0, -b, b)
    dot = np.abs(dot)
    omega = np.arccos(np.clip(dot, -1.0, 1.0))
    so = np.sin(omega)
    near = so < 1e-9
    safe = np.where(near, 1.0, so)
    wa = np.where(near, 1.0 - t, np.sin((1.0 - t) * omega) / safe)
    wb = np.where(near, t, np.sin(t * omega) / safe)
    out = wa * a + wb * b
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def swing_twist(q: ArrayLike, axis: ArrayLike) -> tuple[Array, Array]:
    """Split unit quaternions ``q = swing · twist`` about unit ``axis`` (…, 3).

    ``twist`` is a rotation about ``axis`` (returned as its signed angle in (−π, π], radians,
    right-handed about ``axis``); ``swing`` (…, 4) is the rotation about an axis ⟂ ``axis`` that
    takes ``axis`` to ``R(q) axis``. When the swing is a half turn the twist is undefined and
    returned as 0."""
    q = _f64(q)
    a = np.broadcast_to(_f64(axis), q[..., :3].shape)
    q = np.where(q[..., 3:4] < 0.0, -q, q)
    proj = np.sum(q[..., :3] * a, axis=-1)
    w = q[..., 3]
    degenerate = np.hypot(proj, w) < 1e-12
    twist = np.where(degenerate, 0.0, 2.0 * np.arctan2(proj, np.where(degenerate, 1.0, w)))
    twist = np.where(twist > np.pi, twist - 2 * np.pi, twist)
    tq = np.concatenate([a * np.sin(0.5 * twist)[..., None], np.cos(0.5 * twist)[..., None]], -1)
    swing = quat_multiply(q, quat_conjugate(tq))
    return swing, twist


def twist_angle(q: ArrayLike, axis: ArrayLike) -> Array:
    """The twist angle of :func:`swing_twist` alone (radians, in (−π, π]; 0 for a half-turn
    swing), without forming the swing quaternion."""
    q = _f64(q)
    a = _f64(axis)
    sign = np.where(q[..., 3] < 0.0, -1.0, 1.0)
    proj = sign * np.sum(q[..., :3] * a, axis=-1)
    w = sign * q[..., 3]
    degenerate = np.hypot(proj, w) < 1e-12
    tw = np.where(degenerate, 0.0, 2.0 * np.arctan2(proj, np.where(degenerate, 1.0, w)))
    return np.where(tw > np.pi, tw - 2 * np.pi, tw)


def from_swing_twist(direction: ArrayLike, twist: ArrayLike, axis: ArrayLike) -> Array:
    """Unit quaternion ``swing(axis → direction) · twist(axis, angle)``: the rotation that first
    twists by ``twist`` radians about unit ``axis`` and then turns ``axis`` onto the unit vector
    ``direction`` along the shortest arc. Inverse of :func:`swing_twist` (for |twist| ≤ π)."""
    d = _f64(direction)
    a = np.broadcast_to(_f64(axis), d.shape)
    tw = _f64(twist)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    axd = cross(a, d)
    dot = np.sum(a * d, axis=-1)
    # shortest-arc quaternion [a×d, 1 + a·d] normalised; at d = −a pick any axis ⟂ a
    w = 1.0 + dot
    opposite = w < 1e-12
    perp = cross(a, np.where(np.abs(a[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]))
    perp = perp / np.linalg.norm(perp, axis=-1, keepdims=True)
    sq = np.where(opposite[..., None], np.concatenate([perp, np.zeros_like(w)[..., None]], -1),
                  np.concatenate([axd, w[..., None]], -1))
    sq = sq / np.linalg.norm(sq, axis=-1, keepdims=True)
    tq = np.concatenate([a * np.sin(0.5 * tw)[..., None], np.cos(0.5 * tw)[..., None]], -1)
    return quat_multiply(sq, tq)
