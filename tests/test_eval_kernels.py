"""Evaluator kernels (vdusd.eval: selection, weights, tuples, blend) against ground truth built
here: key poses placed at known cameras, hand-computed metrics, weights and blends."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from vdusd.errors import VdError
from vdusd.eval.blend import Evaluator
from vdusd.eval.data import BlendSettings, ViewSpaceData
from vdusd.eval.selection import (
    KeySelector,
    SphericalTriangulation,
    chordal_distance,
    envelope_distance,
    geodesic_distance,
)
from vdusd.eval.weights import inverse_distance_weights

SETTINGS = settings(
    max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
N_POINTS = 16


def unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def make_data(
    directions,
    samples,
    *,
    look_ats=None,
    reference=None,
    poses=None,
    rng=None,
    **blend,
) -> ViewSpaceData:
    """A ViewSpaceData with one pose per sample. samples: (key, distance, focal, time)."""
    dirs = unit(np.asarray(directions, dtype=np.float64).reshape(-1, 3))
    k = dirs.shape[0]
    look = np.zeros((k, 3)) if look_ats is None else np.asarray(look_ats, dtype=np.float64)
    ref = look.mean(axis=0) if reference is None else np.asarray(reference, dtype=np.float64)
    s = np.asarray(samples, dtype=np.float64).reshape(-1, 4)
    if poses is None:
        rng = rng or np.random.default_rng(0)
        poses = rng.normal(size=(s.shape[0], N_POINTS, 3)).astype(np.float32)
    return ViewSpaceData(
        directions=dirs,
        look_ats=look,
        sample_key=s[:, 0].astype(np.int64),
        sample_distance=s[:, 1],
        sample_focal=s[:, 2],
        sample_time=s[:, 3],
        sample_pose=np.arange(s.shape[0], dtype=np.int64),
        poses=np.asarray(poses, dtype=np.float32),
        key_names=tuple(f"key{i}" for i in range(k)),
        reference_look_at=ref,
        settings=BlendSettings(**blend),
    )


def separated_directions(rng: np.random.Generator, k: int, min_angle: float = 0.15):
    """k random unit directions at least min_angle apart."""
    out: list[np.ndarray] = []
    while len(out) < k:
        d = unit(rng.normal(size=3))
        if all(math.acos(np.clip(d @ o, -1, 1)) > min_angle for o in out):
            out.append(d)
    return np.array(out)


def random_view_space(
    rng: np.random.Generator,
    k: int,
    *,
    shared: bool,
    order: bool,
    selection: str,
    metric: str,
    alpha: float,
    r: int,
    threshold: float,
) -> ViewSpaceData:
    """Random key directions, look-ats (shared or not), 1-3 samples per key view with distinct
    distances, focal lengths from {35, 50, 85}, sampling times from {0..3}."""
    dirs = separated_directions(rng, k)
    look = np.zeros((k, 3)) if shared else rng.normal(scale=0.3, size=(k, 3))
    samples = []
    for key in range(k):
        n = int(rng.integers(1, 4))
        dist = 1.0 + np.cumsum(rng.uniform(0.3, 1.5, size=n))
        for d in dist:
            samples.append((key, d, rng.choice([35.0, 50.0, 85.0]), float(rng.integers(0, 4))))
    return make_data(
        dirs, samples, look_ats=look, rng=rng, selection=selection, metric=metric,
        alpha=alpha, max_key_views=r, threshold=threshold, use_sampling_order=order,
    )


view_space_params = st.fixed_dictionaries({
    "k": st.integers(1, 8),
    "shared": st.booleans(),
    "order": st.booleans(),
    "selection": st.sampled_from(["radial", "kNearest", "barycentric"]),
    "metric": st.sampled_from(["geodesic", "chordal", "envelope"]),
    "alpha": st.sampled_from([1.0, 2.0, 3.0, 4.0]),
    "r": st.integers(1, 5),
    "threshold": st.sampled_from([0.0, 0.2, 0.8, 1.6, 3.2, 1e9]),
})


def reference_blend(data: ViewSpaceData, pose_weights: np.ndarray) -> np.ndarray:
    """Σ_p w_p poses[p] in float64 (ground truth for the float32 blend)."""
    return np.tensordot(pose_weights, data.poses.astype(np.float64), 1)


# ------------------------------------------------------------------ invariants


@SETTINGS
@given(params=view_space_params, seed=st.integers(0, 2**32 - 1), aimed=st.booleans())
def test_weights_are_a_partition_of_unity(params, seed, aimed):
    rng = np.random.default_rng(seed)
    data = random_view_space(rng, **params)
    ev = Evaluator(data)
    for _ in range(5):
        c = data.reference_look_at + unit(rng.normal(size=3)) * rng.uniform(0.3, 6.0)
        v = unit(data.reference_look_at - c) if aimed else unit(rng.normal(size=3))
        f = rng.uniform(10.0, 150.0)
        t = rng.uniform(-1.0, 5.0)
        e = ev.evaluate(c, v, f, t)
        assert np.all(np.isfinite(e.pose_weights)) and np.all(e.pose_weights >= 0.0)
        assert e.pose_weights.sum() == pytest.approx(1.0, abs=1e-12)
        assert np.all(e.key_weights >= 0.0)
        assert e.key_weights.sum() == pytest.approx(1.0, abs=1e-12)
        for kb in e.key_blends:
            assert kb.pose_weights.sum() == pytest.approx(1.0, abs=1e-12)
            assert np.all((kb.beta >= 0.0) & (kb.beta <= 1.0))
            assert np.all((kb.gamma >= 0.0) & (kb.gamma <= 1.0))
            assert 0.0 <= kb.tau <= 1.0
        assert e.points is not None and e.points.dtype == np.float32
        np.testing.assert_allclose(e.points, reference_blend(data, e.pose_weights), atol=2e-5)
        assert e.distance == pytest.approx(np.linalg.norm(data.reference_look_at - c))
        np.testing.assert_allclose(e.look_at, c + e.distance * v, atol=1e-12)
        w_many = ev.evaluate_many(c[None], v[None], [f], [t])
        np.testing.assert_allclose(w_many[0], e.pose_weights, atol=1e-12)


@SETTINGS
@given(params=view_space_params, seed=st.integers(0, 2**32 - 1))
def test_key_cameras_reproduce_their_pose(params, seed):
    """At a sample's own camera C = l_k − d_s v_k (its focal length and sampling time) the
    blended points are that sample's pose."""
    rng = np.random.default_rng(seed)
    data = random_view_space(rng, **params)
    ev = Evaluator(data)
    for s in range(len(data.sample_key)):
        k = int(data.sample_key[s])
        vk = data.directions[k]
        c = data.look_ats[k] - data.sample_distance[s] * vk
        if np.linalg.norm(c - data.reference_look_at) < 1e-6:
            continue
        e = ev.evaluate(c, vk, data.sample_focal[s], data.sample_time[s])
        np.testing.assert_allclose(e.points, data.poses[data.sample_pose[s]], atol=1e-6)
        assert e.pose_weights[data.sample_pose[s]] == pytest.approx(1.0, abs=1e-9)


continuity_params = st.fixed_dictionaries({
    "k": st.integers(2, 8),
    "shared": st.booleans(),
    "order": st.booleans(),
    "selection": st.sampled_from(["radial", "kNearest", "barycentric"]),
    "metric": st.sampled_from(["geodesic", "chordal", "envelope"]),
    "alpha": st.sampled_from([1.0, 2.0, 4.0]),
    "r": st.integers(2, 5),  # r = 1 is "the nearest key view", piecewise constant by design
    "threshold": st.just(1e9),
})


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(params=continuity_params, seed=st.integers(0, 2**32 - 1))
def test_points_change_continuously_along_a_camera_path(params, seed):
    """Along a smooth path (direction, distance, focal length, sampling time) the per-frame
    change of the points shrinks with the step: refining the step 10× divides the largest
    per-frame change by about 10; a jump anywhere would keep it at the jump's size."""
    rng = np.random.default_rng(seed)
    if params["selection"] == "barycentric":  # surrounding directions: no fallback region
        params = {**params, "k": max(params["k"], 6)}
    data = random_view_space(rng, **params)
    ev = Evaluator(data)
    if params["selection"] == "barycentric":
        assume(ev.selector.triangulation.surrounds_origin)
    a, b = unit(rng.normal(size=3)), rng.normal(size=3) * 2.0
    d0, d1 = rng.uniform(1.0, 3.0), rng.uniform(-0.8, 3.0)
    f0, f1 = rng.uniform(30.0, 60.0), rng.uniform(-10.0, 40.0)

    def path(n):
        u = np.linspace(0.0, 1.0, n)[:, None]
        v = unit(a + u * b)
        c = data.reference_look_at - (d0 + d1 * u) * v
        return c, v, (f0 + f1 * u[:, 0]), 4.0 * u[:, 0] - 0.5

    flat = data.poses.reshape(data.poses.shape[0], -1).astype(np.float64)

    def largest_step(n):
        w = ev.evaluate_many(*path(n))
        pts = w @ flat
        return np.abs(np.diff(pts, axis=0)).max()

    coarse, fine = largest_step(801), largest_step(8001)
    assert fine <= 0.3 * coarse + 1e-9, (coarse, fine)


# ------------------------------------------------------------------ distance tuples


def _line_space(distances, **blend):
    """One key view along -z (camera on +z looking down -z), samples at `distances`."""
    samples = [(0, d, 50.0, 0.0) for d in distances]
    return make_data([[0, 0, -1]], samples, selection="kNearest", max_key_views=1, **blend)


def _cam(d, direction=(0.0, 0.0, -1.0)):
    v = unit(direction)
    return -d * v, v


def test_distance_samples_exact_and_linear_between():
    data = _line_space([1.0, 2.0, 4.0])
    ev = Evaluator(data)
    m = data.poses.astype(np.float64)
    for i, d in enumerate([1.0, 2.0, 4.0]):
        np.testing.assert_allclose(ev.evaluate(*_cam(d), 50.0).points, m[i], atol=1e-6)
    cases = [(1.5, 0, 1, 0.5), (1.25, 0, 1, 0.25), (3.0, 1, 2, 0.5), (3.5, 1, 2, 0.75)]
    for d, i, j, beta in cases:
        e = ev.evaluate(*_cam(d), 50.0)
        np.testing.assert_allclose(e.points, (1 - beta) * m[i] + beta * m[j], atol=1e-5)
        kb = e.key_blends[0]
        assert kb.projected_distance == pytest.approx(d)
        assert kb.beta[0, 0] == pytest.approx(beta)
        assert tuple(kb.distances[0, 0]) == (float([1, 2, 4][i]), float([1, 2, 4][j]))
    # clamped beyond either end
    np.testing.assert_allclose(ev.evaluate(*_cam(0.2), 50.0).points, m[0], atol=1e-6)
    np.testing.assert_allclose(ev.evaluate(*_cam(25.0), 50.0).points, m[2], atol=1e-6)


def test_projected_distance_is_d_times_cosine():
    """A camera at distance d whose direction is θ off the key direction uses d cos θ
    (Algorithm 4.1 line 6)."""
    data = _line_space([1.0, 2.0, 4.0])
    ev = Evaluator(data)
    m = data.poses.astype(np.float64)
    theta = 0.4
    v = np.array([math.sin(theta), 0.0, -math.cos(theta)])
    d = 3.0 / math.cos(theta)  # projected: 3.0 -> halfway between samples 2 and 4
    e = ev.evaluate(-d * v, v, 50.0)
    assert e.key_blends[0].projected_distance == pytest.approx(3.0)
    np.testing.assert_allclose(e.points, 0.5 * m[1] + 0.5 * m[2], atol=1e-5)


def test_singleton_tuple_list_gives_its_pose_everywhere():
    data = _line_space([2.0])
    ev = Evaluator(data)
    for d in (0.1, 2.0, 7.0):
        np.testing.assert_allclose(ev.evaluate(*_cam(d), 50.0).points, data.poses[0], atol=0)


def test_focal_length_levels_blend_bilinearly():
    # level 35: distances 2 and 4; level 85: distance 3 only
    samples = [(0, 2.0, 35.0, 0.0), (0, 4.0, 35.0, 0.0), (0, 3.0, 85.0, 0.0)]
    data = make_data([[0, 0, -1]], samples, selection="kNearest", max_key_views=1)
    ev = Evaluator(data)
    m = data.poses.astype(np.float64)
    # f = 60: gamma = (60 - 35) / 50 = 0.5; at d = 2.5: level 35 -> beta 0.25, level 85 -> m2
    e = ev.evaluate(*_cam(2.5), 60.0)
    want = 0.5 * (0.75 * m[0] + 0.25 * m[1]) + 0.5 * m[2]
    np.testing.assert_allclose(e.points, want, atol=1e-5)
    assert e.key_blends[0].gamma[0] == pytest.approx(0.5)
    # exactly at a level: that level only
    np.testing.assert_allclose(ev.evaluate(*_cam(3.0), 35.0).points, 0.5 * m[0] + 0.5 * m[1],
                               atol=1e-5)
    np.testing.assert_allclose(ev.evaluate(*_cam(2.0), 85.0).points, m[2], atol=1e-6)
    # clamped outside the focal range
    np.testing.assert_allclose(ev.evaluate(*_cam(4.0), 10.0).points, m[1], atol=1e-6)
    np.testing.assert_allclose(ev.evaluate(*_cam(4.0), 300.0).points, m[2], atol=1e-6)
    # zoom at a fixed position: linear in focal length
    for f, g in ((45.0, 0.2), (75.0, 0.8)):
        want = (1 - g) * m[1] + g * m[2]
        np.testing.assert_allclose(ev.evaluate(*_cam(4.0), f).points, want, atol=1e-5)


def test_samples_differing_only_in_time_are_averaged_without_order():
    samples = [(0, 2.0, 50.0, 0.0), (0, 2.0, 50.0, 3.0), (0, 4.0, 50.0, 1.0)]
    data = make_data([[0, 0, -1]], samples, selection="kNearest", max_key_views=1)
    m = data.poses.astype(np.float64)
    e = Evaluator(data).evaluate(*_cam(2.0), 50.0, sampling_time=3.0)
    np.testing.assert_allclose(e.points, 0.5 * m[0] + 0.5 * m[1], atol=1e-6)


# back-and-forth along one direction: forward at times 0,1,2 (distances 1,2,3), backward at
# times 3,4,5 (distances 2.5,1.5,0.5): sorted by distance the two movements interleave.
_FORWARD = [(0, 1.0, 50.0, 0.0), (0, 2.0, 50.0, 1.0), (0, 3.0, 50.0, 2.0)]
_BACKWARD = [(0, 2.5, 50.0, 3.0), (0, 1.5, 50.0, 4.0), (0, 0.5, 50.0, 5.0)]


@SETTINGS
@given(s=st.floats(0.0, 2.0), d=st.floats(0.2, 4.0))
def test_sampling_order_keeps_forward_and_backward_apart(s, d):
    data = make_data([[0, 0, -1]], _FORWARD + _BACKWARD, selection="kNearest",
                     max_key_views=1, use_sampling_order=True)
    e = Evaluator(data).evaluate(*_cam(d), 50.0, sampling_time=s)
    assert np.all(e.pose_weights[3:] == 0.0)  # no backward pose between the forward samples
    # linear in sampling time between the two bracketing samples
    m = data.poses.astype(np.float64)
    i = min(math.floor(s), 1)
    tau = s - i
    np.testing.assert_allclose(e.points, (1 - tau) * m[i] + tau * m[i + 1], atol=1e-5)
    e_back = Evaluator(data).evaluate(*_cam(d), 50.0, sampling_time=s + 3.0)
    assert np.all(e_back.pose_weights[:3] == 0.0)


def test_without_sampling_order_the_movements_interleave():
    """The problem §2.4 describes, shown with order off: at d = 1.25 the pose mixes a forward
    (d = 1) and a backward (d = 1.5) sample."""
    data = make_data([[0, 0, -1]], _FORWARD + _BACKWARD, selection="kNearest", max_key_views=1)
    e = Evaluator(data).evaluate(*_cam(1.25), 50.0)
    np.testing.assert_allclose(e.pose_weights[[0, 4]], [0.5, 0.5], atol=1e-12)


def test_sampling_order_blends_distance_within_a_time_level():
    samples = [(0, 1.0, 50.0, 0.0), (0, 3.0, 50.0, 0.0), (0, 2.0, 50.0, 1.0)]
    data = make_data([[0, 0, -1]], samples, selection="kNearest", max_key_views=1,
                     use_sampling_order=True)
    m = data.poses.astype(np.float64)
    ev = Evaluator(data)
    e = ev.evaluate(*_cam(2.0), 50.0, sampling_time=0.5)
    np.testing.assert_allclose(e.points, 0.5 * (0.5 * m[0] + 0.5 * m[1]) + 0.5 * m[2],
                               atol=1e-5)
    # clamped in time
    np.testing.assert_allclose(ev.evaluate(*_cam(1.0), 50.0, sampling_time=-4.0).points, m[0],
                               atol=1e-6)
    np.testing.assert_allclose(ev.evaluate(*_cam(1.0), 50.0, sampling_time=9.0).points, m[2],
                               atol=1e-6)


# ------------------------------------------------------------------ selection


def test_metrics_against_hand_computation():
    x, y = np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]])
    assert geodesic_distance(x, y)[0, 0] == pytest.approx(math.pi / 2)
    assert chordal_distance(x, y)[0, 0] == pytest.approx(math.sqrt(2))
    opposite = geodesic_distance(x, -x)[0, 0]
    assert opposite == pytest.approx(math.pi)
    tiny = 1e-9  # arccos(cos(1e-9)) would give 0 here
    z = np.array([[math.cos(tiny), math.sin(tiny), 0.0]])
    assert geodesic_distance(x, z)[0, 0] == pytest.approx(tiny, rel=1e-9)
    a = 0.7
    w = np.array([[math.cos(a), 0.0, math.sin(a)]])
    assert geodesic_distance(x, w)[0, 0] == pytest.approx(a)
    assert chordal_distance(x, w)[0, 0] == pytest.approx(2 * math.sin(a / 2))
    # envelope, shared look-at, camera aimed at it: the chordal distance
    v = unit([0.3, -0.2, -1.0])
    vk = unit([[0.0, 0.0, -1.0], [1.0, 0.5, 0.2]])
    c = -4.0 * v
    env = envelope_distance(c[None], v[None], vk, np.zeros((2, 3)))
    np.testing.assert_allclose(env[0], np.linalg.norm(v - vk, axis=1), atol=1e-12)
    # envelope, same direction, camera ray 1 unit to the side of the key look-at: distance 1
    env = envelope_distance([[0.0, 0.0, 5.0]], [[0.0, 0.0, -1.0]], [[0.0, 0.0, -1.0]],
                            [[1.0, 0.0, 0.0]])
    assert env[0, 0] == pytest.approx(1.0)
    # envelope, key look-at (1,0,0) seen along -x, camera on the z axis looking down -z:
    # current look-at = nearest ray point to (1,0,0) = (0,0,0); viewpoints (0,0,1) vs (2,0,0)
    env = envelope_distance([[0.0, 0.0, 5.0]], [[0.0, 0.0, -1.0]], [[-1.0, 0.0, 0.0]],
                            [[1.0, 0.0, 0.0]])
    assert env[0, 0] == pytest.approx(math.sqrt(5.0))


def test_plain_equation_3_14_when_nothing_is_cut_off():
    angles = np.array([0.1, 0.3, 0.6])
    dirs = np.stack([np.cos(angles), np.sin(angles), np.zeros(3)], axis=1)
    sel = KeySelector(dirs, np.zeros((3, 3)), BlendSettings(selection="kNearest",
                                                              max_key_views=5, alpha=2.0))
    s = sel.select([[-3.0, 0, 0]], [[1.0, 0, 0]])
    raw = (1 / angles) ** 2
    np.testing.assert_allclose(s.weights[0], raw / raw.sum(), atol=1e-12)
    np.testing.assert_array_equal(s.keys[0], [0, 1, 2])


def test_radial_threshold_cap_and_cutoff():
    angles = np.array([0.5, 0.1, 1.0, 0.3, 0.2])  # key view i is angles[i] from +x
    dirs = np.stack([np.cos(angles), np.sin(angles), np.zeros(5)], axis=1)
    c, v = [[-3.0, 0, 0]], [[1.0, 0, 0]]

    def pick(**kw):
        return KeySelector(dirs, np.zeros((5, 3)), BlendSettings(selection="radial", **kw))

    # cap r = 2 inside threshold 0.35: the two nearest (0.1, 0.2); cut-off at the third (0.3)
    s = pick(threshold=0.35, max_key_views=2, alpha=2.0).select(c, v)
    np.testing.assert_array_equal(s.keys[0], [1, 4])
    raw = np.array([0.1, 0.2]) ** -2 - 0.3**-2
    np.testing.assert_allclose(s.weights[0], raw / raw.sum(), atol=1e-12)
    assert not s.fallback[0]
    # r = 5, threshold 0.35: three within, cut-off at the threshold
    s = pick(threshold=0.35, max_key_views=5, alpha=1.0).select(c, v)
    np.testing.assert_array_equal(s.keys[0], [1, 4, 3, -1, -1])
    raw = np.array([0.1, 0.2, 0.3]) ** -1 - 0.35**-1
    np.testing.assert_allclose(s.weights[0, :3], raw / raw.sum(), atol=1e-12)
    assert np.all(s.weights[0, 3:] == 0.0)
    # nothing within the threshold: the nearest alone, weight 1, no NaN
    for thr in (0.05, 0.0):
        s = pick(threshold=thr, max_key_views=3).select(c, v)
        assert s.fallback[0]
        np.testing.assert_array_equal(s.keys[0], [1, -1, -1])
        np.testing.assert_array_equal(s.weights[0], [1.0, 0.0, 0.0])
    # within epsilon of a key view: weight 1 exactly
    s = pick(threshold=2.0, max_key_views=5, epsilon=1e-6).select(
        c, [[math.cos(0.3 + 4e-7), math.sin(0.3 + 4e-7), 0.0]]
    )
    assert s.keys[0, 0] == 3 and s.weights[0, 0] == 1.0 and s.weights[0, 1:].sum() == 0.0


def test_weights_never_nan():
    d = np.array([[0.0, 0.0, 1.0], [0.5, 0.5, 0.5], [np.inf, 2.0, 3.0], [1.0, 1.0, 1.0]])
    cut = np.array([np.inf, 0.5, 3.0, 1.0])
    w = inverse_distance_weights(d, 2.0, 0.0, cut)
    assert np.all(np.isfinite(w))
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    np.testing.assert_array_equal(w[0], [1.0, 0.0, 0.0])  # exact hit (d = 0, epsilon 0)
    np.testing.assert_array_equal(w[1], [1.0, 0.0, 0.0])  # all at the cut-off: nearest alone
    assert w[2, 0] == 0.0 and w[2, 2] == 0.0 and w[2, 1] == 1.0  # 3.0 is at the cut-off


def test_barycentric_picks_the_octant_triangle():
    axes = np.array([[1, 0, 0], [0, -1, 0], [0, 0, 1], [-1, 0, 0], [0, 1, 0], [0, 0, -1.0]])
    ev_sel = KeySelector(axes, np.zeros((6, 3)), BlendSettings(selection="barycentric"))
    assert ev_sel.triangulation.surrounds_origin
    rng = np.random.default_rng(7)
    for _ in range(50):
        comp = rng.uniform(0.05, 1.0, size=3)
        signs = rng.choice([-1.0, 1.0], size=3)
        v = unit(comp * signs)
        s = ev_sel.select([-3 * v], [v])
        want_keys = {int(np.argmax(axes @ (signs[i] * np.eye(3)[i]))) for i in range(3)}
        assert set(s.keys[0].tolist()) == want_keys
        # the ray meets the face x/sx + y/sy + z/sz = 1 at v / sum|v|: coords |v_i| / sum|v|
        for slot, key in enumerate(s.keys[0]):
            axis = int(np.argmax(np.abs(axes[key])))
            assert s.weights[0, slot] == pytest.approx(abs(v[axis]) / np.abs(v).sum())
        assert not s.fallback[0]


def test_barycentric_degenerate_cases_fall_back_to_nearest():
    # fewer than 4 key views
    dirs3 = unit([[1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    assert not SphericalTriangulation(dirs3).valid
    # coplanar: four directions on a great circle
    ring = unit([[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0.0]])
    assert not SphericalTriangulation(ring).valid
    s = KeySelector(ring, np.zeros((4, 3)), BlendSettings(selection="barycentric")).select(
        [[-3.0, -1.0, 0]], [unit([3.0, 1.0, 0.0])]
    )
    assert s.fallback[0]
    np.testing.assert_array_equal(s.keys[0][:2], [0, 1])
    assert np.all(np.isfinite(s.weights)) and s.weights.sum() == pytest.approx(1.0)
    # not surrounding the origin: five directions in the upper hemisphere
    cap = unit([[0, 0, 1], [1, 0, 0.5], [0, 1, 0.5], [-1, 0, 0.5], [0, -1, 0.5]])
    tri = SphericalTriangulation(cap)
    assert tri.valid and not tri.surrounds_origin
    sel = KeySelector(cap, np.zeros((5, 3)), BlendSettings(selection="barycentric"))
    inside = unit([0.2, 0.1, 1.0])
    s = sel.select([-2 * inside], [inside])
    assert not s.fallback[0] and set(s.keys[0].tolist()) <= {0, 1, 2}
    assert s.weights.sum() == pytest.approx(1.0)
    below = unit([0.3, 0.1, -1.0])
    s = sel.select([-2 * below], [below])
    assert s.fallback[0] and np.all(np.isfinite(s.weights))
    assert s.weights.sum() == pytest.approx(1.0)


def test_barycentric_blend_on_the_octahedron():
    axes = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [-1, 0, 0], [0, -1, 0], [0, 0, -1.0]])
    samples = [(k, 3.0, 50.0, 0.0) for k in range(6)]
    data = make_data(axes, samples, selection="barycentric")
    m = data.poses.astype(np.float64)
    v = unit([1.0, 2.0, 3.0])
    e = Evaluator(data).evaluate(-3.0 * v, v, 50.0)
    want = (1 * m[0] + 2 * m[1] + 3 * m[2]) / 6.0
    np.testing.assert_allclose(e.points, want, atol=1e-5)


# ------------------------------------------------------------------ envelope view spaces


def test_envelope_view_space_reproduces_key_poses_with_distance_samples():
    """Key views with different look-at points (book §2.2 case 2): each distance sample is
    reproduced exactly at its own camera, and blended linearly along its own axis."""
    look = np.array([[0.5, 0.0, 0.0], [-0.4, 0.3, 0.1]])
    dirs = unit([[0.0, 0.0, -1.0], [1.0, 0.0, -0.2]])
    samples = [(0, 2.0, 50.0, 0.0), (0, 4.0, 50.0, 0.0), (1, 3.0, 50.0, 0.0)]
    data = make_data(dirs, samples, look_ats=look, selection="radial", metric="envelope",
                     threshold=0.5, max_key_views=2)
    ev = Evaluator(data)
    m = data.poses.astype(np.float64)
    for s, (k, d, _, _) in enumerate(samples):
        e = ev.evaluate(look[k] - d * dirs[k], dirs[k], 50.0)
        np.testing.assert_allclose(e.points, m[s], atol=1e-6)
    # along key 0's own axis at distance 3: halfway between its samples; key 1 far away
    e = ev.evaluate(look[0] - 3.0 * dirs[0], dirs[0], 50.0)
    np.testing.assert_allclose(e.points, 0.5 * m[0] + 0.5 * m[1], atol=1e-5)


# ------------------------------------------------------------------ errors, blend


def test_camera_at_the_look_at_point_raises():
    data = _line_space([1.0, 2.0])
    ev = Evaluator(data)
    with pytest.raises(VdError, match="camera at the look-at point"):
        ev.evaluate([0.0, 0.0, 0.0], [0.0, 0.0, -1.0], 50.0)
    with pytest.raises(VdError, match="frame 1: camera at the look-at point"):
        ev.evaluate_many([[0, 0, 2.0], [0, 0, 0.0]], [[0, 0, -1.0]] * 2, [50.0, 50.0])
    with pytest.raises(VdError, match="view direction"):
        ev.evaluate([0.0, 0.0, 2.0], [0.0, 0.0, 0.0], 50.0)
    with pytest.raises(VdError, match="focal length"):
        ev.evaluate([0.0, 0.0, 2.0], [0.0, 0.0, -1.0], 0.0)


def test_bad_view_space_data_raises():
    good = _line_space([1.0, 2.0])
    with pytest.raises(VdError, match=r"key1.*no pose samples"):
        Evaluator(make_data([[0, 0, -1], [1, 0, 0]], [(0, 1.0, 50.0, 0.0)]))
    with pytest.raises(VdError, match="vd:distance"):
        Evaluator(dataclasses.replace(good, sample_distance=np.array([1.0, -2.0])))
    with pytest.raises(VdError, match="vd:maxKeyViews"):
        Evaluator(dataclasses.replace(good, settings=BlendSettings(max_key_views=0)))
    with pytest.raises(VdError, match="vd:selection"):
        Evaluator(dataclasses.replace(good, settings=BlendSettings(selection="nearest")))


def test_blend_matches_float64_reference_and_weights_only_skips_it():
    rng = np.random.default_rng(3)
    dirs = separated_directions(rng, 5)
    samples = [(k, d, 50.0, 0.0) for k in range(5) for d in (2.0, 5.0)]
    data = make_data(dirs, samples, rng=rng, selection="kNearest", max_key_views=4)
    ev = Evaluator(data)
    v = unit(dirs[0] + 0.4 * dirs[1] + 0.2 * dirs[2])
    e = ev.evaluate(-3.3 * v, v, 50.0)
    assert np.count_nonzero(e.pose_weights) >= 4
    np.testing.assert_allclose(e.points, reference_blend(data, e.pose_weights), atol=1e-5)
    out = np.zeros((N_POINTS, 3), dtype=np.float32)
    assert ev.blend(e.pose_weights, out=out) is out
    np.testing.assert_array_equal(out, e.points)
    w = ev.weights_only(-3.3 * v, v, 50.0)
    assert w.points is None
    np.testing.assert_array_equal(w.pose_weights, e.pose_weights)
    np.testing.assert_array_equal(w.keys, e.keys)


def test_weights_many_reports_key_view_weights_per_frame():
    axes = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [-1, 0, 0], [0, -1, 0], [0, 0, -1.0]])
    samples = [(k, 3.0, 50.0, 0.0) for k in range(6)]
    ev = Evaluator(make_data(axes, samples, selection="barycentric"))
    v = unit([[1.0, 2.0, 3.0], [-1.0, 0.0, 0.0]])
    mw = ev.weights_many(-3.0 * v, v, 50.0)
    np.testing.assert_allclose(mw.key_weights[0], [1 / 6, 2 / 6, 3 / 6, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(mw.key_weights[1], [0, 0, 0, 1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(mw.pose_weights, mw.key_weights, atol=1e-12)  # 1 pose per key
    assert not mw.fallback.any()
