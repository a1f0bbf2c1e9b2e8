"""Inverse kinematics: analytic Jacobian, convergence, singular and out-of-reach goals, limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from vdusd.authoring.posing import ik
from vdusd.authoring.posing.reach_cone import JointLimit, ReachCone, humanoid_limits
from vdusd.authoring.posing.skeleton import Skeleton, pose_from_rotations
from vdusd.demo.figure import figure_skeleton
from vdusd.errors import VdError

SK = figure_skeleton()
J = SK.num_joints
LIMITS = humanoid_limits(SK.parents, SK.rest_local, SK.joints)
LIM_IDX = ik.limits_by_index(SK, LIMITS)
ARM = ("LeftUpperArm", "LeftHand")


def test_local_from_params_matches_skeleton_rotation_rule():
    rng = np.random.default_rng(0)
    V = rng.normal(size=(J, 3))
    rots = {j: Rotation.from_rotvec(V[j]) for j in range(J)}
    assert np.allclose(ik.local_from_params(SK, V), pose_from_rotations(SK, rots), atol=1e-12)
    back, trans = ik.params_from_local(SK, ik.local_from_params(SK, V))
    assert np.allclose(Rotation.from_rotvec(back).as_matrix(),
                       Rotation.from_rotvec(V).as_matrix(), atol=1e-12)
    assert np.allclose(trans, SK.rest_local[:, 3, :3])


def test_params_from_local_rejects_scaled_joints():
    local = SK.rest_local.copy()
    local[3, :3, :3] *= 2.0
    with pytest.raises(VdError, match="not a rotation"):
        ik.params_from_local(SK, local)


@pytest.mark.parametrize("use_limits", [False, True])
def test_jacobian_matches_finite_differences(use_limits):
    rng = np.random.default_rng(1)
    effs = [SK.index(n) for n in ("LeftHand", "RightHand", "Head", "LeftLowerArm")]
    dofs = sorted({k for e in effs for k in ik.chain_dofs(SK, "Spine", e)})
    prob = ik.IKProblem(SK, rng.normal(scale=0.4, size=(J, 3)), dofs, effs,
                        limits=LIM_IDX if use_limits else None)
    for _ in range(5):
        u = prob.enforce(rng.normal(scale=0.5, size=prob.n))
        _, Jac = prob.positions_and_jacobian(u)
        fd = np.empty_like(Jac)
        for c in range(prob.n):
            du = np.zeros(prob.n)
            du[c] = 1e-6
            fd[:, c] = (prob.positions(u + du) - prob.positions(u - du)).ravel() / 2e-6
        assert np.allclose(Jac, fd, atol=1e-8)
    if use_limits:  # hinge elbow: 1 column, universal wrist: 2, ball: 3
        assert prob.n < 3 * len(dofs)


def test_problem_positions_equal_full_forward_kinematics():
    rng = np.random.default_rng(2)
    V = rng.normal(scale=0.5, size=(J, 3))
    effs = [SK.index("LeftToe"), SK.index("RightHand")]
    prob = ik.IKProblem(SK, V, [0, 13, 14, 2, 9, 10], effs)
    u = rng.normal(size=prob.n)
    full = SK.joint_positions(ik.local_from_params(SK, prob.params_from_u(u)))
    assert np.allclose(prob.positions(u), full[effs], atol=1e-12)


def _arm_problem(limits=None, params=None):
    return ik.IKProblem(SK, np.zeros((J, 3)) if params is None else params,
                        ik.chain_dofs(SK, *ARM), [SK.index(ARM[1])], limits=limits)


def test_reachable_goals_converge():
    rng = np.random.default_rng(3)
    prob = _arm_problem()
    for _ in range(30):
        goal = prob.positions(rng.normal(scale=0.8, size=prob.n))
        res = ik.solve_ik(prob, goal)
        assert res.status == "converged"
        assert res.distances[0] <= 1e-7 * prob.reach
        assert res.iterations <= 40


def test_straight_arm_singular_goal_along_the_arm():
    """The rest arm is straight; a goal on its line at 60% of its length has Jᵀe = 0 at the
    start (a singular, stationary configuration): the solver must bend the elbow."""
    prob = _arm_problem()
    pos = SK.joint_positions()
    s, h = pos[SK.index(ARM[0])], pos[SK.index(ARM[1])]
    for frac in (0.6, 0.95, 0.2):
        res = ik.solve_ik(prob, s + frac * (h - s))
        assert np.all(np.isfinite(res.params))
        assert res.status == "converged", frac
        assert res.distances[0] < 1e-6


def test_straight_arm_singular_with_hinge_limits():
    prob = _arm_problem(limits=LIM_IDX)
    pos = SK.joint_positions()
    s, h = pos[SK.index(ARM[0])], pos[SK.index(ARM[1])]
    res = ik.solve_ik(prob, s + 0.7 * (h - s))
    assert res.status == "converged" and res.distances[0] < 1e-6
    for k in prob.dof:
        assert LIM_IDX[k].violation(res.params[k]) is None


@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (0.3, 0.4, -0.2), (-0.5, 0.1, 0.6)])
def test_out_of_reach_goal_ends_at_closest_reachable_pose(offset):
    prob = _arm_problem()
    pos = SK.joint_positions()
    s, h = pos[SK.index(ARM[0])], pos[SK.index(ARM[1])]
    arm = np.linalg.norm(h - s)
    goal = s + 1.6 * (h - s) + np.asarray(offset)
    res = ik.solve_ik(prob, goal)
    assert np.all(np.isfinite(res.params))
    assert res.status == "stationary"
    # closest reachable point: the straight arm pointing at the goal
    expected = np.linalg.norm(goal - s) - arm
    assert abs(res.distances[0] - expected) < 1e-6 * arm
    tip = SK.joint_positions(ik.local_from_params(SK, res.params))[SK.index(ARM[1])]
    assert np.allclose((tip - s) / arm, (goal - s) / np.linalg.norm(goal - s), atol=1e-5)


def test_goal_at_the_base_is_handled_without_nan():
    prob = _arm_problem()
    s = SK.joint_positions()[SK.index(ARM[0])]
    res = ik.solve_ik(prob, s)
    assert np.all(np.isfinite(res.params))
    # the forearm folds back onto the upper arm as far as it can: |0.29 - 0.26|
    assert abs(res.distances[0] - 0.03) < 1e-3


def test_several_end_effectors_together():
    rng = np.random.default_rng(4)
    effs = [SK.index("LeftHand"), SK.index("RightHand"), SK.index("Head")]
    dofs = sorted({k for e in effs for k in ik.chain_dofs(SK, "Spine", e)})
    prob = ik.IKProblem(SK, np.zeros((J, 3)), dofs, effs)
    for _ in range(10):
        goals = prob.positions(rng.normal(scale=0.5, size=prob.n))
        res = ik.solve_ik(prob, goals)
        assert res.status == "converged"
        assert np.all(res.distances < 1e-6)


def test_line_goals_reach_their_lines():
    rng = np.random.default_rng(5)
    effs = [SK.index("LeftHand"), SK.index("LeftLowerArm")]
    prob = ik.IKProblem(SK, np.zeros((J, 3)), ik.chain_dofs(SK, "LeftUpperArm", "LeftHand"),
                        effs)
    for _ in range(10):
        pts = prob.positions(rng.normal(scale=0.6, size=prob.n))
        dirs = rng.normal(size=(2, 3))
        goals = ik.Goals(pts + 0.3 * dirs * rng.normal(size=(2, 1)), dirs)
        res = ik.solve_ik(prob, goals)
        assert res.status == "converged"
        p = prob.positions(prob.u_from_params(res.params))
        d = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
        off = p - pts
        perp = off - np.einsum("ij,ij->i", off, d)[:, None] * d
        assert np.all(np.linalg.norm(perp, axis=1) < 1e-6)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_limits_are_never_violated_by_a_solve(seed):
    rng = np.random.default_rng(seed)
    effs = [SK.index("LeftHand"), SK.index("LeftFoot")]
    dofs = sorted(set(ik.chain_dofs(SK, "LeftClavicle", "LeftHand"))
                  | set(ik.chain_dofs(SK, "LeftUpperLeg", "LeftFoot")))
    prob = ik.IKProblem(SK, np.zeros((J, 3)), dofs, effs, limits=LIM_IDX)
    goals = SK.joint_positions()[effs] + rng.normal(scale=0.4, size=(2, 3))
    res = ik.solve_ik(prob, goals, ik.IKSettings(max_iterations=40))
    assert np.all(np.isfinite(res.params))
    for k in dofs:
        assert LIM_IDX[k].violation(res.params[k]) is None


def test_reachable_goals_inside_cones_converge_with_limits():
    rng = np.random.default_rng(6)
    prob = _arm_problem(limits=LIM_IDX)
    ok = 0
    for _ in range(20):
        u = prob.enforce(rng.normal(scale=0.7, size=prob.n))
        goal = prob.positions(u)
        res = ik.solve_ik(prob, goal)
        ok += res.distances[0] < 1e-6
        for k in prob.dof:
            assert LIM_IDX[k].violation(res.params[k]) is None
    assert ok >= 19


def test_dls_step_is_bounded_at_a_singularity():
    Jm = np.array([[1.0, 0.0], [0.0, 1e-12], [0.0, 0.0]])
    e = np.array([0.0, 1.0, 0.0])
    du = ik._dls_step(Jm, e, 0.0, 1e-2, 5e-2)
    assert np.all(np.isfinite(du)) and np.linalg.norm(du) < 1e-6
    # far from singular the step is the exact least-squares one
    Jw = np.array([[2.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    assert np.allclose(ik._dls_step(Jw, e, 0.0, 1e-2, 5e-2), [0.0, 1.0])


def test_hinge_chain_on_a_custom_skeleton():
    """A planar 2-link arm with a hinge elbow: the analytic two-link IK solution is reached."""
    joints = ["Root", "Root/Shoulder", "Root/Shoulder/Elbow", "Root/Shoulder/Elbow/Tip"]
    rest = np.tile(np.eye(4), (4, 1, 1))
    rest[1, 3, :3] = [0, 0, 0]
    rest[2, 3, :3] = [1.0, 0, 0]
    rest[3, 3, :3] = [0.8, 0, 0]
    sk = Skeleton.from_joints(joints, rest)
    lim = {2: JointLimit.hinge([0, 0, 1], 0.0, math.radians(170)),
           1: JointLimit.universal([1, 0, 0], ReachCone.circular([1, 0, 0], 1.5, 16,
                                                                 twist=(0.0, 0.0)))}
    prob = ik.IKProblem(sk, np.zeros((4, 3)), [1, 2], [3], limits=lim)
    goal = np.array([0.9, 0.9, 0.0])
    res = ik.solve_ik(prob, goal)
    assert res.status == "converged"
    d = np.linalg.norm(goal)
    elbow = math.pi - math.acos((1 + 0.64 - d * d) / (2 * 0.8))  # law of cosines
    assert np.isclose(res.params[2] @ [0, 0, 1], elbow, atol=1e-6)
