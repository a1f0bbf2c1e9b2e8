"""Benchmark: view-dependent posing (issue 4, item 7) against scipy.optimize.least_squares.

The demo humanoid (21 joints, vdusd.demo.figure) with the default humanoid joint limits
(reach cones, twist limits, hinge knees/elbows, universal wrists/ankles). Each trial draws a
random pose strictly inside the limits (rejection sampling; root turned too) and a random
perspective camera (direction anywhere above −20° elevation, 2.5–5 units away, focal
1000–2000 px, 1920×1080); the targets are the projections of all 21 joints. Every method starts
from the rest pose and uses the same parameters (each joint's exponential map in its DOF basis:
3 for ball joints, 2 universal, 1 hinge) and the same limits (reach cone projection C.3, twist
and hinge clamping — inside scipy's residual, since least_squares only takes box bounds):

* ours:              Algorithm 3.1 (vdusd.authoring.posing.pose_from_targets): chains picked
                     root-outwards, back-projection (eq. 3.8) + damped least squares IK;
* scipy per chain:   the same Algorithm 3.1 with each chain group's IK solved by
                     least_squares(method="trf") on the same residuals and analytic Jacobian;
* scipy whole body:  one least_squares over every chain joint at once, residuals = the 2D
                     reprojection errors of all targets (analytic Jacobian through P).

Printed per method: median and 95th-percentile 2D reprojection error (px) over all targets,
median and 95th-percentile 3D joint error relative to the joint's bone length, share of targets
within 0.5 px, median and mean time per pose; then the time ratios. Targets of the issue:
median reprojection <= 0.5 px, and time per pose <= half of scipy's at equal accuracy: PASS
when our mean time is at most half a variant's; FAIL when it is not and that variant is about as
accurate (share of targets within 0.5 px at most 2 points below ours); otherwise (a variant that
is both faster than twice ours and clearly less accurate) "not judged". scipy gets the same
iteration budget per chain group (max_nfev = max_iterations + 1).

    python benchmarks/posing.py [--poses 60] [--seed 11]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from scipy.optimize import least_squares

import vdusd  # noqa: F401  (registers the schema before any USD work)
from vdusd.authoring.posing import ik
from vdusd.authoring.posing.ik import Goals, IKProblem, IKResult, IKSettings
from vdusd.authoring.posing.reach_cone import humanoid_limits
from vdusd.authoring.posing.view_pose import PosingSettings, plan_chains, pose_from_targets
from vdusd.camera import matrix as cameras
from vdusd.demo.figure import figure_skeleton

SIZE = (1920, 1080)


def random_pose(sk, lim_idx, rng) -> np.ndarray:
    """Exponential maps (J, 3) strictly inside every limit (rejection sampling)."""
    V = np.zeros((sk.num_joints, 3))
    V[0] = rng.normal(scale=0.3, size=3)
    for j in range(1, sk.num_joints):
        lim = lim_idx.get(j)
        for _ in range(500):
            if lim is None:
                v = rng.normal(scale=0.5, size=3)
                break
            v = lim.dof_basis @ rng.normal(scale=0.6, size=lim.dof_basis.shape[1])
            if lim.kind == "hinge":
                v = lim.axis * rng.uniform(*lim.hinge_range)
            if lim.violation(v) is None and np.allclose(lim.enforce(v), v):
                break
        V[j] = v
    return V


def random_camera(rng, points) -> np.ndarray | None:
    """A perspective P seeing every point inside the image, or None."""
    for _ in range(100):
        az = rng.uniform(0, 2 * math.pi)
        el = rng.uniform(math.radians(-20), math.radians(50))
        dist = rng.uniform(2.5, 5.0)
        look = np.array([0.0, 1.0, 0.0]) + rng.normal(scale=0.1, size=3)
        C = look + dist * np.array([math.cos(el) * math.sin(az), math.sin(el),
                                    math.cos(el) * math.cos(az)])
        f = rng.uniform(1000, 2000)
        K = np.array([[f, 0, SIZE[0] / 2], [0, f, SIZE[1] / 2], [0, 0, 1.0]])
        R = cameras.look_at_matrix(C, look)
        P = cameras.compose(K, R, -R @ C)
        px = cameras.project(P, points)
        inside = np.all((px > 20) & (px < np.array(SIZE) - 20))
        if inside and np.all(cameras.depths(P, points) > 0.3):
            return P
    return None


def scipy_ik(problem: IKProblem, goals, settings: IKSettings) -> IKResult:
    """least_squares on one chain group: the same parameters u, residuals, analytic Jacobian
    and limits (enforced inside the residual) as vdusd.authoring.posing.ik.solve_ik."""
    G = goals if isinstance(goals, Goals) else Goals(goals)

    def fun(u):
        return G.residual(problem.positions(problem.enforce(u)))

    def jac(u):
        _, Jp = problem.positions_and_jacobian(problem.enforce(u))
        return -(G.select @ Jp)

    res = least_squares(fun, problem.enforce(problem.u0), jac=jac, method="trf",
                        xtol=1e-10, ftol=1e-10, gtol=1e-10,
                        max_nfev=settings.max_iterations + 1)  # the same budget as ours
    u = problem.enforce(res.x)
    dist = G.distances(problem.positions(u))
    status = "converged" if np.all(dist <= settings.tolerance * problem.reach) else "stationary"
    return IKResult(problem.params_from_u(u), dist, int(res.nfev), status)


def scipy_whole_body(sk, lim_idx, P, targets: dict[int, np.ndarray]) -> np.ndarray:
    """One least_squares over every chain joint: 2D reprojection residuals of all targets."""
    groups = plan_chains(sk, sorted(targets), lim_idx)
    dofs = sorted({k for g in groups for k in g.dofs})
    effs = [j for j in sorted(targets) if sk.parents[j] >= 0]
    prob = IKProblem(sk, np.zeros((sk.num_joints, 3)), dofs, effs, limits=lim_idx)
    tp = np.array([targets[j] for j in effs])

    def fun(u):
        return (cameras.project(P, prob.positions(prob.enforce(u))) - tp).ravel()

    def jac(u):
        p, Jp = prob.positions_and_jacobian(prob.enforce(u))
        h = p @ P[:, :3].T + P[:, 3]
        w = h[:, 2]
        uv = h[:, :2] / w[:, None]
        D = (P[None, :2, :3] - uv[:, :, None] * P[None, 2:3, :3]) / w[:, None, None]
        return np.einsum("mij,mjn->min", D, Jp.reshape(len(effs), 3, -1)).reshape(
            2 * len(effs), -1)

    res = least_squares(fun, prob.enforce(prob.u0), jac=jac, method="trf", xtol=1e-10,
                        ftol=1e-10, gtol=1e-10, max_nfev=400)
    return prob.params_from_u(prob.enforce(res.x))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=60)
    ap.add_argument("--seed", type=int, default=11)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    sk = figure_skeleton()
    J = sk.num_joints
    limits = humanoid_limits(sk.parents, sk.rest_local, sk.joints)
    lim_idx = ik.limits_by_index(sk, limits)
    bones = sk.bone_lengths()
    methods = ["ours", "scipy per chain", "scipy whole body"]
    px_err = {m: [] for m in methods}
    rel3d = {m: [] for m in methods}
    times = {m: [] for m in methods}
    violations = dict.fromkeys(methods, 0)
    scipy_settings = PosingSettings(solver=scipy_ik)
    done = 0
    while done < args.poses:
        V = random_pose(sk, lim_idx, rng)
        gt = sk.joint_positions(ik.local_from_params(sk, V))
        P = random_camera(rng, gt)
        if P is None:
            continue
        px = cameras.project(P, gt)
        targets = {j: px[j] for j in range(J)}
        for m in methods:
            t = time.perf_counter()
            if m == "ours":
                params = pose_from_targets(sk, P, targets, limits=limits).params
            elif m == "scipy per chain":
                params = pose_from_targets(sk, P, targets, limits=limits,
                                           settings=scipy_settings).params
            else:
                params = scipy_whole_body(sk, lim_idx, P, targets)
            times[m].append(time.perf_counter() - t)
            pos = sk.joint_positions(ik.local_from_params(sk, params))
            px_err[m].extend(np.linalg.norm(cameras.project(P, pos) - px, axis=1)[1:])
            rel3d[m].extend((np.linalg.norm(pos - gt, axis=1) / np.maximum(bones, 1e-9))[1:])
            violations[m] += sum(lim.violation(params[j]) is not None
                                 for j, lim in lim_idx.items())
        done += 1

    print(f"view-dependent posing: {args.poses} random poses inside the joint limits, "
          f"{J}-joint humanoid, random perspective cameras {SIZE[0]}x{SIZE[1]}, "
          f"{J} joint targets each (root fixed)")
    head = (f"{'method':18s} {'median px':>10s} {'p95 px':>9s} {'<=0.5px':>8s} "
            f"{'3D med':>7s} {'3D p95':>7s} {'ms/pose med':>12s} {'mean':>7s} {'viol':>5s}")
    print(head)
    print("-" * len(head))
    summary = {}
    for m in methods:
        e = np.array(px_err[m])
        r = np.array(rel3d[m])
        t = np.array(times[m]) * 1e3
        summary[m] = (float(np.median(e)), float(np.median(t)), float(np.mean(t)))
        print(f"{m:18s} {np.median(e):10.2e} {np.percentile(e, 95):9.2e} "
              f"{np.mean(e <= 0.5):8.1%} {np.median(r):7.3f} {np.percentile(r, 95):7.3f} "
              f"{np.median(t):12.1f} {np.mean(t):7.1f} {violations[m]:5d}")
    print("(3D: joint position error / that joint's bone length; viol: limit violations)")
    ours_med, ours_t, ours_mean = summary["ours"]
    share = {m: float(np.mean(np.array(px_err[m]) <= 0.5)) for m in methods}
    for m in methods[1:]:
        print(f"time ratio ours / {m}: median {ours_t / summary[m][1]:.3f}, "
              f"mean {ours_mean / summary[m][2]:.3f}  (within 0.5 px: ours {share['ours']:.1%},"
              f" {m} {share[m]:.1%})")
    print(f"target median reprojection <= 0.5 px: {'PASS' if ours_med <= 0.5 else 'FAIL'} "
          f"({ours_med:.2e} px)")
    # "at equal accuracy": a scipy variant about as accurate as ours (share within 0.5 px no
    # more than 2 points lower) must take at least twice our time; a less accurate one that is
    # also faster than twice ours cannot be judged (it did not reach our accuracy)
    for m in methods[1:]:
        ratio = ours_mean / summary[m][2]
        if ratio <= 0.5:
            verdict = "PASS"
        elif share[m] >= share["ours"] - 0.02:
            verdict = "FAIL"
        else:
            verdict = (f"not at equal accuracy ({share[m]:.1%} vs {share['ours']:.1%} within "
                       "0.5 px): not judged")
        print(f"target time <= half of scipy's, vs {m}: {verdict} (mean ratio {ratio:.3f})")


if __name__ == "__main__":
    main()
