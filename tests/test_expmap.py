"""Exponential map (book appendix B): against scipy's Rotation and finite differences."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from vdusd.authoring.posing import expmap as em

finite = st.floats(-9.0, 9.0, allow_nan=False, allow_infinity=False)
vec3 = arrays(np.float64, 3, elements=finite)


def same_quat(a: np.ndarray, b: np.ndarray) -> float:
    """Distance between quaternions as rotations (q and -q are equal)."""
    return float(min(np.abs(a - b).max(), np.abs(a + b).max()))


@settings(max_examples=200, deadline=None)
@given(vec3)
def test_quat_and_matrix_match_scipy(v):
    ref = Rotation.from_rotvec(v)
    assert same_quat(em.expmap_to_quat(v), ref.as_quat()) < 1e-12
    assert np.allclose(em.expmap_to_matrix(v), ref.as_matrix(), atol=1e-12)


def test_vectorised_over_stacks():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(4, 5, 3))
    q = em.expmap_to_quat(v)
    R = em.expmap_to_matrix(v)
    assert q.shape == (4, 5, 4) and R.shape == (4, 5, 3, 3)
    ref = Rotation.from_rotvec(v.reshape(-1, 3)).as_matrix().reshape(4, 5, 3, 3)
    assert np.allclose(R, ref, atol=1e-12)
    assert em.dmatrix_dexpmap(v).shape == (4, 5, 3, 3, 3)


def test_half_sinc_taylor_branch_is_exact():
    # sin(θ/2)/θ = 0.5 sinc(θ / 2π) with numpy's normalised sinc
    theta = np.concatenate([[0.0], np.geomspace(1e-12, 1.0, 200),
                            em.SMALL_ANGLE * np.array([0.5, 0.999, 1.0, 1.001, 2.0])])
    ref = 0.5 * np.sinc(theta / (2 * np.pi))
    assert np.allclose(em.half_sinc(theta), ref, rtol=2e-16 * 8, atol=0)
    assert em.half_sinc(0.0) == 0.5


def test_tiny_and_zero_vectors():
    assert np.array_equal(em.expmap_to_quat(np.zeros(3)), [0.0, 0.0, 0.0, 1.0])
    v = np.array([1e-9, -2e-9, 3e-10])
    assert same_quat(em.expmap_to_quat(v), Rotation.from_rotvec(v).as_quat()) < 1e-18
    assert np.allclose(em.quat_to_expmap(em.expmap_to_quat(v)), v, rtol=1e-12, atol=1e-24)


@settings(max_examples=150, deadline=None)
@given(arrays(np.float64, 3, elements=st.floats(-3.0, 3.0)))
def test_log_inverts_exp_below_pi(v):
    if np.linalg.norm(v) >= np.pi - 1e-6:
        v = v * (np.pi - 1e-3) / np.linalg.norm(v)
    assert np.allclose(em.quat_to_expmap(em.expmap_to_quat(v)), v, atol=1e-10)
    assert np.allclose(em.matrix_to_expmap(Rotation.from_rotvec(v).as_matrix()), v, atol=1e-9)


@settings(max_examples=150, deadline=None)
@given(vec3)
def test_matrix_to_quat_matches_scipy(v):
    R = Rotation.from_rotvec(v).as_matrix()
    assert same_quat(em.matrix_to_quat(R), Rotation.from_matrix(R).as_quat()) < 1e-12


def _fd(fun, v, h):
    cols = []
    for n in range(3):
        dv = np.zeros(3)
        dv[n] = h
        cols.append((fun(v + dv) - fun(v - dv)) / (2 * h))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("scale", [1e-9, 1e-6, 1e-4, 1e-3, 1e-2, 0.5, 2.0, 3.1, 5.0])
def test_dquat_dexpmap_matches_finite_differences(scale):
    rng = np.random.default_rng(int(scale * 1e9) % 2**31)
    for _ in range(20):
        v = rng.normal(size=3)
        v *= scale / np.linalg.norm(v)
        h = 1e-6 if scale > 1e-3 else 1e-8
        fd = _fd(em.expmap_to_quat, v, h)
        assert np.allclose(em.dquat_dexpmap(v), fd, atol=1e-8)


@pytest.mark.parametrize("scale", [0.0, 1e-7, 1e-4, 1e-3, 0.3, 2.0, 3.14, 4.0])
def test_dmatrix_dexpmap_matches_finite_differences(scale):
    rng = np.random.default_rng(7)
    for _ in range(20):
        v = rng.normal(size=3)
        v *= scale / np.linalg.norm(v)
        fd = _fd(em.expmap_to_matrix, v, 1e-6)
        assert np.allclose(em.dmatrix_dexpmap(v), fd, atol=1e-8)


def test_taylor_derivative_is_continuous_at_switch():
    a = np.array([0.3, -0.4, 0.5])
    a /= np.linalg.norm(a)
    below = em.dquat_dexpmap(a * (1e-3 - 1e-12))
    above = em.dquat_dexpmap(a * (1e-3 + 1e-12))
    assert np.abs(below - above).max() < 1e-12


def test_book_b8_off_diagonal_needs_no_tsinc():
    """The l != n case of eq. B.8 printed with a TSinc term would be off by ~1/2: the
    implemented (corrected) form is the one finite differences confirm."""
    v = np.array([1e-5, 2e-5, -1e-5])
    d = em.dquat_dexpmap(v)
    assert abs(d[0, 1]) < 1e-9  # ≈ v_l v_n c(θ), tiny; the printed form would give ≈ 0.5


@settings(max_examples=150, deadline=None)
@given(arrays(np.float64, 3, elements=st.floats(-20.0, 20.0)))
def test_reparameterize_keeps_rotation_and_bounds_angle(v):
    w = em.reparameterize(v)
    assert np.linalg.norm(w) <= np.pi + 1e-9 or np.linalg.norm(v) > 3 * np.pi
    assert np.allclose(Rotation.from_rotvec(w).as_matrix(), Rotation.from_rotvec(v).as_matrix(),
                       atol=1e-9)
    if np.linalg.norm(v) <= np.pi:
        assert np.array_equal(w, v)


def test_reparameterize_formula():
    v = np.array([0.0, 0.0, 1.5 * np.pi])
    assert np.allclose(em.reparameterize(v), (1 - 2 * np.pi / np.linalg.norm(v)) * v)
    assert np.allclose(em.reparameterize(v), [0.0, 0.0, -0.5 * np.pi])


@settings(max_examples=100, deadline=None)
@given(vec3, vec3)
def test_quaternion_algebra_matches_scipy(a, b):
    qa, qb = em.expmap_to_quat(a), em.expmap_to_quat(b)
    ref = (Rotation.from_rotvec(a) * Rotation.from_rotvec(b)).as_quat()
    assert same_quat(em.quat_multiply(qa, qb), ref) < 1e-12
    p = np.array([0.3, -1.2, 2.0])
    assert np.allclose(em.quat_rotate(qa, p), Rotation.from_rotvec(a).apply(p), atol=1e-12)


def test_slerp_matches_scipy():
    from scipy.spatial.transform import Slerp

    rng = np.random.default_rng(3)
    r = Rotation.from_rotvec(rng.normal(size=(2, 3)))
    t = np.linspace(0, 1, 7)
    ref = Slerp([0, 1], r)(t).as_quat()
    q = em.quat_slerp(r[0].as_quat(), r[1].as_quat(), t)
    for a, b in zip(q, ref, strict=True):
        assert same_quat(a, b) < 1e-10


@settings(max_examples=150, deadline=None)
@given(vec3, arrays(np.float64, 3, elements=st.floats(-1, 1)))
def test_swing_twist_round_trip(v, axis):
    if np.linalg.norm(axis) < 1e-3:
        axis = np.array([0.0, 1.0, 0.0])
    axis = axis / np.linalg.norm(axis)
    q = em.expmap_to_quat(v)
    swing, twist = em.swing_twist(q, axis)
    # the swing has no component about the axis; the twist angle is in (-pi, pi]
    assert abs(float(swing[:3] @ axis)) < 1e-9
    assert -np.pi - 1e-12 <= twist <= np.pi + 1e-12
    direction = em.quat_rotate(q, axis)
    if abs(float(direction @ axis) + 1.0) > 1e-6:  # away from the half-turn swing
        q2 = em.from_swing_twist(direction, twist, axis)
        assert same_quat(q2, q) < 1e-8
