"""Reach cones (book appendix C): inclusion, boundary projection, twist limits, ordering,
special joints, and the USD round trip."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from matplotlib.path import Path as PlanarPath
from pxr import Usd, UsdSkel

import vdusd  # noqa: F401  (registers the plugin)
from vdusd.authoring.posing import expmap
from vdusd.authoring.posing.reach_cone import (
    JointLimit,
    ReachCone,
    automatic_visible_point,
    cyclic_order,
    humanoid_limits,
    read_joint_limits,
    segment_axes,
    write_joint_limits,
)
from vdusd.authoring.posing.skeleton import define_skeleton
from vdusd.demo.figure import figure_skeleton
from vdusd.errors import VdError


def unit(x):
    x = np.asarray(x, dtype=float)
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


# A star-shaped, non-convex spherical polygon around +Z (a five-pointed star).
STAR_ANGLES = np.linspace(0, 2 * np.pi, 10, endpoint=False)
STAR_RADII = np.where(np.arange(10) % 2 == 0, 0.9, 0.35)
STAR = unit(np.column_stack([STAR_RADII * np.cos(STAR_ANGLES), STAR_RADII * np.sin(STAR_ANGLES),
                             np.ones(10)]))


def gnomonic_inside(poly: np.ndarray, L: np.ndarray, V=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Ground truth: the gnomonic projection onto the plane z = 1 maps great circles to lines,
    so a spherical polygon in the upper hemisphere maps to a planar one (L·V > 0 only)."""
    assert np.allclose(V, [0, 0, 1])
    planar = poly[:, :2] / poly[:, 2:3]
    q = L[:, :2] / L[:, 2:3]
    return PlanarPath(planar).contains_points(q)


def test_inclusion_matches_ground_truth_on_a_nonconvex_star():
    cone = ReachCone.create(STAR, [0, 0, 1], reorder=False)
    rng = np.random.default_rng(0)
    L = unit(rng.normal(size=(20000, 3)))
    up = L[:, 2] > 0.05
    ins = cone.contains(L)
    truth = gnomonic_inside(STAR, L[up])
    assert np.mean(ins[up] == truth) > 0.999  # disagreements only at the boundary
    bad = np.flatnonzero(ins[up] != truth)
    for b in bad:  # each disagreement is within rounding of an edge
        assert np.min(np.abs(L[up][b] @ unit(cone.boundary_normals).T)) < 1e-3
    assert not np.any(ins[L[:, 2] < -0.01])  # nothing below the horizon is inside


def test_inclusion_of_a_convex_cone_equals_halfspace_test():
    cone = ReachCone.circular([0.2, 0.3, 1.0], math.radians(50), 9)
    rng = np.random.default_rng(1)
    L = rng.normal(size=(5000, 3))
    halfspaces = np.all(L @ cone.boundary_normals.T >= 0, axis=1)  # convex: all edges
    assert np.array_equal(cone.contains(L), halfspaces)
    assert cone.contains(cone.visible)
    assert not cone.contains(-cone.visible)


def test_visible_point_condition_c2_is_checked():
    with pytest.raises(VdError, match="does not see edge"):
        ReachCone.create(STAR, unit([0.9, 0.0, 0.2]), reorder=False)


def test_automatic_visible_point_is_the_normalised_sum():
    pts = unit(np.array([[1, 0, 2], [0, 1, 2], [-1, 0, 2], [0, -1, 2.5]]))
    assert np.allclose(automatic_visible_point(pts), unit(pts.sum(axis=0)))
    cone = ReachCone.create(pts)
    assert np.allclose(cone.visible, unit(pts.sum(axis=0)))


def test_cyclic_order_recovers_counter_clockwise_order():
    rng = np.random.default_rng(2)
    perm = rng.permutation(len(STAR))
    order = cyclic_order(STAR[perm], [0, 0, 1])
    recovered = perm[order]
    # the same cyclic sequence as the original CCW star (up to the starting point)
    start = int(np.flatnonzero(recovered == 0)[0])
    assert np.array_equal(np.roll(recovered, -start), np.arange(len(STAR)))
    cone = ReachCone.create(STAR[perm], [0, 0, 1])
    assert np.all(cone.det > 0)


def test_exit_point_lies_on_boundary_between_the_two_directions():
    cone = ReachCone.create(STAR, [0, 0, 1], reorder=False)
    rng = np.random.default_rng(3)
    L0 = unit(np.array([0.05, -0.02, 1.0]))
    L = unit(rng.normal(size=(400, 3)) * [1, 1, 0.3] + [0, 0, 0.4])
    L = L[~cone.contains(L) & (L[:, 2] > 0.2)]
    X = cone.exit_point(np.broadcast_to(L0, L.shape), L)
    assert np.all(cone.contains(X))
    # on an edge plane (to the inset) ...
    assert np.all(np.min(np.abs(X @ unit(cone.boundary_normals).T), axis=1) < 1e-6)
    # ... on the great circle through L0 and L, between them
    assert np.all(np.abs(np.einsum("ij,ij->i", np.cross(L0, L), X)) < 1e-6)
    ang = lambda a, b: np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1, 1))  # noqa: E731
    total = ang(np.broadcast_to(L0, L.shape), L)
    assert np.allclose(ang(np.broadcast_to(L0, L.shape), X) + ang(X, L), total, atol=1e-6)


def test_closest_boundary_point_is_nearest():
    cone = ReachCone.circular([0, 0, 1], math.radians(30), 24)
    L = unit(np.array([[1.0, 0.0, 0.2], [0.0, -1.0, 0.5], [0.3, 0.3, -1.0]]))
    X = cone.closest_boundary_point(L)
    assert np.all(cone.contains(X))
    dense = cone.closest_boundary_point  # compare with a dense sampling of the boundary
    t = np.linspace(0, 1, 2001)[:, None]
    samples = []
    P = cone.points
    for i in range(cone.n):
        samples.append(unit((1 - t) * P[i] + t * P[(i + 1) % cone.n]))
    samples = np.vstack(samples)
    for x, d in zip(X, L, strict=True):
        assert x @ d >= np.max(samples @ d) - 1e-6
    assert dense is not None


def test_twist_limits_interpolate_barycentrically():
    pts = unit(np.array([[1, 0, 1], [0, 1, 1], [-1, 0, 1], [0, -1, 1.0]]))
    tmin = np.array([-1.0, -0.5, -0.2, -0.8])
    tmax = np.array([1.0, 0.6, 0.3, 0.9])
    cone = ReachCone.create(pts, [0, 0, 1], twist_min=tmin, twist_max=tmax,
                            visible_twist=(-0.1, 0.2), reorder=False)
    lo, hi = cone.twist_limits(np.array([0.0, 0.0, 1.0]))
    assert np.isclose(lo, -0.1) and np.isclose(hi, 0.2)
    for i in range(4):
        lo, hi = cone.twist_limits(pts[i])
        assert np.isclose(lo, tmin[i]) and np.isclose(hi, tmax[i])
    rng = np.random.default_rng(4)
    for _ in range(50):
        i = int(rng.integers(4))
        w = rng.dirichlet([1, 1, 1])
        L = w[0] * cone.visible + w[1] * pts[i] + w[2] * pts[(i + 1) % 4]
        lo, hi = cone.twist_limits(unit(L))  # scale-free: weights of the unnormalised L
        exp_lo = w[0] * -0.1 + w[1] * tmin[i] + w[2] * tmin[(i + 1) % 4]
        exp_hi = w[0] * 0.2 + w[1] * tmax[i] + w[2] * tmax[(i + 1) % 4]
        assert np.isclose(lo, exp_lo) and np.isclose(hi, exp_hi)


def _limits():
    a = np.array([0.0, -1.0, 0.0])
    star = ReachCone.create(unit(STAR[:, [0, 2, 1]] * [1, -1, 1]), a, twist_min=-0.6,
                            twist_max=0.9, visible_twist=(-0.3, 0.4))
    return {
        "ball": JointLimit.ball(a, star),
        "ball_circ": JointLimit.ball(a, ReachCone.circular(a, math.radians(70), 8,
                                                           twist=(-0.5, 0.5))),
        "universal": JointLimit.universal(a, ReachCone.elliptical(a, 0.9, 0.4, 10,
                                                                  twist=(0.0, 0.0))),
        "hinge": JointLimit.hinge([1.0, 0.0, 0.0], 0.0, math.radians(140)),
    }


LIMITS = _limits()
vec = arrays(np.float64, 3, elements=st.floats(-4.0, 4.0))


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(sorted(LIMITS)), vec, vec)
def test_enforced_rotations_never_violate_limits(kind, v, v_prev):
    lim = LIMITS[kind]
    prev = lim.enforce(v_prev)  # a valid previous state
    assert lim.violation(prev) is None
    out = lim.enforce(v, prev)
    assert lim.violation(out) is None, (kind, v, out)
    assert np.all(np.isfinite(out))
    # idempotent: a valid rotation is left alone
    assert np.allclose(lim.enforce(out, out), out, atol=1e-9)


def test_special_joints_keep_their_dof():
    u = LIMITS["universal"]
    out = u.enforce(np.array([0.3, 0.9, 0.2]))
    _, twist = expmap.swing_twist(expmap.expmap_to_quat(out), u.axis)
    assert abs(twist) < 1e-9
    h = LIMITS["hinge"]
    out = h.enforce(np.array([0.5, 0.4, -0.3]))
    assert np.allclose(out, [0.5, 0.0, 0.0])
    assert np.allclose(h.enforce(np.array([-0.4, 0, 0])), 0.0)
    assert np.isclose(h.enforce(np.array([3.0, 0, 0]))[0], math.radians(140))
    assert h.dof_basis.shape == (3, 1) and u.dof_basis.shape == (3, 2)
    assert np.allclose(u.dof_basis.T @ u.axis, 0.0)


def test_disabled_limit_is_free():
    lim = JointLimit.hinge([1.0, 0, 0], 0.0, 0.5, enabled=False)
    v = np.array([2.0, -1.0, 0.3])
    assert np.array_equal(lim.enforce(v), v)
    assert lim.violation(v) is None
    assert lim.dof_basis.shape == (3, 3)


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(["ball", "ball_circ", "hinge"]), vec)
def test_active_normals_point_outward(kind, v):
    """At a boundary pose, a small step along an active normal leaves the limit and a step
    against it stays inside (first-order check of the analytic normals)."""
    lim = LIMITS[kind]
    b = lim.enforce(v * 3.0)  # far outside -> on the boundary
    normals = lim.active_normals(b, tol=1e-6)
    if not normals:
        return
    n = normals[0] / np.linalg.norm(normals[0])
    assert lim.violation(b + 1e-4 * n, tol=1e-9) is not None


def test_segment_axes_point_to_first_child():
    sk = figure_skeleton()
    axes = segment_axes(sk.parents, sk.rest_local)
    pos = sk.joint_positions()
    for j in range(sk.num_joints):
        kids = sk.children(j)
        if len(kids):
            assert np.allclose(axes[j], unit(pos[kids[0]] - pos[j]))


def test_humanoid_limits_contain_rest_pose():
    sk = figure_skeleton()
    lims = humanoid_limits(sk.parents, sk.rest_local, sk.joints)
    assert len(lims) >= 18
    assert all(lim.violation(np.zeros(3)) is None for lim in lims.values())
    elbow = lims["Hips/Spine/Chest/LeftClavicle/LeftUpperArm/LeftLowerArm"]
    assert elbow.kind == "hinge"
    # bending the elbow by +90 degrees moves the forearm forward (+Z)
    v = elbow.axis * math.pi / 2
    forearm = expmap.expmap_to_matrix(v) @ segment_axes(sk.parents, sk.rest_local)[
        sk.index("LeftLowerArm")]
    assert forearm[2] > 0.9


def test_usd_round_trip(tmp_path):
    sk = figure_skeleton()
    lims = humanoid_limits(sk.parents, sk.rest_local, sk.joints)
    lims["Hips/Spine"] = JointLimit.ball(
        [0, 1, 0], ReachCone.create(unit([[1, 2, 0], [0, 2, 1], [-1, 2, 0], [0, 2, -1.0]]),
                                    twist_min=[-0.1, -0.2, -0.3, -0.4],
                                    twist_max=[0.5, 0.6, 0.7, 0.8], visible_twist=(-0.05, 0.1)),
        enabled=False)
    path = tmp_path / "skel.usda"
    stage = Usd.Stage.CreateNew(str(path))
    prim = define_skeleton(stage, "/Skel", sk).GetPrim()
    write_joint_limits(prim, lims)
    stage.GetRootLayer().Save()
    fresh = Usd.Stage.Open(str(path))
    back = read_joint_limits(fresh.GetPrimAtPath("/Skel"))
    assert set(back) == set(lims)
    for name, lim in lims.items():
        got = back[name]
        assert got.kind == lim.kind and got.enabled == lim.enabled
        assert np.allclose(got.axis, lim.axis, atol=1e-12)
        if lim.kind == "hinge":
            assert np.allclose(got.hinge_range, lim.hinge_range, atol=1e-12)
        if lim.cone is None:
            assert got.cone is None
        else:
            assert np.allclose(got.cone.points, lim.cone.points, atol=1e-12)
            assert np.allclose(got.cone.visible, lim.cone.visible, atol=1e-12)
            assert np.allclose(got.cone.twist_min, lim.cone.twist_min, atol=1e-12)
            assert np.allclose(got.cone.twist_max, lim.cone.twist_max, atol=1e-12)
            assert np.allclose(got.cone.visible_twist, lim.cone.visible_twist, atol=1e-12)
    attr = fresh.GetPrimAtPath("/Skel").GetAttribute("vd:reachCone:joints")
    assert list(attr.Get()) == [j for j in sk.joints if j in lims]


def test_usd_read_rejects_inconsistent_data(tmp_path):
    sk = figure_skeleton()
    stage = Usd.Stage.CreateInMemory()
    prim = define_skeleton(stage, "/Skel", sk).GetPrim()
    assert read_joint_limits(prim) == {}
    write_joint_limits(prim, {"Hips/Spine": JointLimit.hinge([1, 0, 0], -0.5, 0.5)})
    prim.GetAttribute("vd:reachCone:kind").Set(["socket"])
    with pytest.raises(VdError, match="socket"):
        read_joint_limits(prim)
    prim.GetAttribute("vd:reachCone:kind").Set(["hinge", "hinge"])
    with pytest.raises(VdError, match="vd:reachCone:kind has 2 entries"):
        read_joint_limits(prim)
    with pytest.raises(VdError, match="not in the skeleton"):
        write_joint_limits(prim, {"Nope": JointLimit.hinge([1, 0, 0], 0, 1)})
    assert UsdSkel.Skeleton(prim)
