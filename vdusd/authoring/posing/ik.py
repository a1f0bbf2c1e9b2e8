"""Inverse kinematics on UsdSkel skeletons with exponential maps and damped least squares
(book §3.5.1, appendix B).

Pose parameterisation
---------------------
Every joint j has an exponential map ``v_j`` (radians) relative to its rest transform: in USD
row-vector form its local transform is ``diag(E(v_j)ᵀ, 1) · rest_local[j]`` with its local
translation replaced by ``translations[j]`` (default: the rest translation). In words: the joint
turns about its own origin, in its own rest frame (the same rule as
:func:`vdusd.authoring.posing.skeleton.pose_from_rotations`). ``v = 0`` is the rest pose; the reach
cones of :mod:`vdusd.authoring.posing.reach_cone` live in that rest frame.

Kinematic chains
----------------
A chain runs from a *base* joint down to an *end-effector* (a descendant; it never spans a
branch). Its degrees of freedom are the exponential maps of the base and every joint below it
on the path, excluding the end-effector (whose own rotation does not move it). A joint limited as
``universal`` contributes 2 parameters (``v ⟂ axis``), a ``hinge`` 1 (``v = θ h``), any other
joint 3. Several chains (end-effectors with 3D goals) can be solved together: their parameters
are the union, their residuals stacked.

Solver
------
Damped least squares through the SVD ``J = U Σ Vᵀ``: ``Δu = V diag(σ/(σ² + λ²)) Uᵀ e``, with

* ``λ² = max(μ², λ_s²)``: ``μ`` is adapted Levenberg–Marquardt style (÷3 after a step that
  lowers the error, ×4 after one that does not, which is then rejected) and ``λ_s`` regularises
  near singularities (Maciejewski's numerical filtering): ``λ_s² = λ_max² (1 − (σ_min/ε)²)``
  when the smallest singular value ``σ_min < ε``, else 0 — so far from singularities the step is
  the undamped Gauss–Newton step and near them its norm stays bounded. ``λ_max`` is scaled by
  ``min(1, ‖e‖/ε)`` (error-scaled damping, after Sugihara), so a goal whose solution is itself
  singular (a nearly straight arm) is still reached quickly;
* each effector's error vector clamped to ``clamp`` × reach (Buss & Kim's error clamping) and
  each joint's rotation change to ``max_step`` radians;
* limits: when the free step would break a limit constraint that is (nearly) active — hinge
  bound, reach cone edge, twist bound, linearised by :meth:`JointLimit.constraints` as
  ``C Δu ≤ gap`` — the damped least squares problem is re-solved under those inequalities
  exactly (least distance programming: QR + NNLS); after every step the limits are enforced
  (reach cone projection C.3, twist clamping C.4, hinge clamping) and exponential maps with
  |v| > π reparameterised.

Stopping (``IKSettings``; lengths relative to the chain's reach, the largest distance from a
chain joint to an effector it moves): converged when every effector is within ``tolerance``
of its goal; stationary when the gradient ``‖Jᵀ e‖ ≤ gtol · ‖J‖ ‖e‖`` (with limits active: the
part of it not balanced by the active constraint normals with nonnegative multipliers, a
KKT test), or ``μ`` exceeds
``max_damping``, or a step lowers the squared error by less than ``ftol`` relative. A stationary
point that is not a solution (e.g. a straight arm whose goal lies along it, where ``Jᵀ e = 0``)
is retried from up to ``escapes`` deterministic perturbations of growing size and the best pose
kept; an out-of-reach goal thus ends at the closest reachable pose (the arm straight toward
it).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import nnls

from vdusd.authoring.posing import expmap
from vdusd.authoring.posing.reach_cone import JointLimit
from vdusd.authoring.posing.skeleton import Skeleton
from vdusd.errors import VdError

__all__ = [
    "Goals",
    "IKProblem",
    "IKResult",
    "IKSettings",
    "chain_dofs",
    "limits_by_index",
    "local_from_params",
    "params_from_local",
    "solve_chain",
    "solve_ik",
]

Array = NDArray[np.float64]


# --------------------------------------------------------------------------------------------
# Parameterisation
# --------------------------------------------------------------------------------------------

def local_from_params(skeleton: Skeleton, params: ArrayLike,
                      translations: ArrayLike | None = None) -> Array:
    """Local transforms (J, 4, 4), USD row-vector, of exponential maps ``params`` (J, 3)
    relative to the rest pose: ``diag(E(v)ᵀ, 1) · rest_local`` with translations (J, 3)
    (default: the rest translations). Vectorised over joints."""
    V = np.asarray(params, dtype=np.float64)
    rest = skeleton.rest_local
    if V.shape != (skeleton.num_joints, 3):
        raise VdError(f"joint parameters have shape {V.shape}, expected "
                      f"({skeleton.num_joints}, 3)")
    out = rest.copy()
    E = expmap.expmap_to_matrix(V)
    out[:, :3, :3] = np.swapaxes(E, -1, -2) @ rest[:, :3, :3]
    if translations is not None:
        out[:, 3, :3] = np.asarray(translations, dtype=np.float64)
    return out


def params_from_local(skeleton: Skeleton, local: ArrayLike) -> tuple[Array, Array]:
    """Inverse of :func:`local_from_params`: (params (J, 3), translations (J, 3)) of local
    transforms (J, 4, 4) whose 3×3 parts are a rotation of the rest ones. Raises VdError when a
    joint's 3×3 part is not (rotation · rest), e.g. a changed scale."""
    M = np.asarray(local, dtype=np.float64)
    J = skeleton.num_joints
    if M.shape != (J, 4, 4) or not np.all(np.isfinite(M)):
        raise VdError(f"local transforms have shape {M.shape}, expected finite ({J}, 4, 4)")
    Et = M[:, :3, :3] @ np.linalg.inv(skeleton.rest_local[:, :3, :3])
    E = np.swapaxes(Et, -1, -2)
    err = np.abs(E @ Et - np.eye(3)).max(axis=(1, 2))
    if np.any(err > 1e-5) or np.any(np.linalg.det(E) < 0):
        bad = int(np.argmax(err))
        raise VdError(f"joint {skeleton.joints[bad]!r}: local transform is not a rotation of its "
                      "rest transform (IK keeps rest scales)")
    return expmap.matrix_to_expmap(E), M[:, 3, :3].copy()


def limits_by_index(skeleton: Skeleton, limits: Mapping[str | int, JointLimit] | None
                    ) -> dict[int, JointLimit]:
    """Joint limits keyed by joint index (keys may be paths, unique names or indices)."""
    if not limits:
        return {}
    return {skeleton.index(k): v for k, v in limits.items()}


def chain_dofs(skeleton: Skeleton, base: str | int, end: str | int) -> list[int]:
    """The joints whose rotations move ``end`` in the chain from ``base``: ``base`` and every
    joint on the path below it, excluding ``end`` (base first). Raises VdError when ``base`` is
    not a proper ancestor of ``end``."""
    path = [int(j) for j in skeleton.chain(base, end)]
    if len(path) < 2:
        raise VdError("a chain needs a base above its end-effector, got "
                      f"{skeleton.joints[path[0]]!r} for both")
    return path[:-1]


# --------------------------------------------------------------------------------------------
# Problem
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class IKSettings:
    """Solver settings; lengths are relative to the chain's reach (see the module docstring)."""

    tolerance: float = 1e-7      #: converged when every effector is this close (× reach)
    max_iterations: int = 100    #: damped least squares iterations per solve (escapes included)
    max_step: float = 0.5        #: largest rotation change of one joint in one step, radians
    clamp: float = 0.5           #: largest error vector used per effector per step (× reach)
    initial_damping: float = 1e-3  #: μ at the start (× reach)
    max_damping: float = 1e3     #: stationary when μ exceeds this (× reach)
    singular_epsilon: float = 1e-2  #: ε of the singularity damping (× reach)
    singular_damping: float = 5e-2  #: λ_max of the singularity damping (× reach)
    gtol: float = 1e-9           #: stationary when ‖Jᵀe‖ ≤ gtol ‖J‖ ‖e‖
    ftol: float = 1e-10          #: stationary when a step lowers ‖e‖² by less than this, relative
    escapes: int = 3             #: perturbed restarts from a stationary non-solution
    escape_size: float = 0.2     #: size of the k-th perturbation: k × this, radians per parameter
    escape_trial: int = 15       #: iterations a restart gets to beat the stationary pose
    use_limits: bool = True      #: enforce the joint limits (read by the problem builders)


@dataclass
class IKResult:
    """Outcome of a solve: parameters (J, 3) for every joint (non-chain joints unchanged),
    distances (m,) of the effectors from their goals in skeleton units, iterations used, and
    ``status``: ``converged`` (within tolerance), ``stationary`` (closest reachable: the error
    cannot be lowered further) or ``max_iterations``."""

    params: Array
    distances: Array
    iterations: int
    status: str

    @property
    def converged(self) -> bool:
        return self.status == "converged"


class IKProblem:
    """Effector positions as a function of the chain parameters ``u`` (concatenated per-joint
    coordinates in each joint's DOF basis), with analytic Jacobian (eq. B.6–B.8) and limits.

    ``params``/``translations`` give the current pose of every joint; only the joints in
    ``dof_joints`` move. Forward kinematics is evaluated only over the joints between the
    chains' bases and the effectors; everything above is fixed for the problem's lifetime."""

    def __init__(self, skeleton: Skeleton, params: ArrayLike, dof_joints: Sequence[int],
                 effectors: Sequence[int], *, translations: ArrayLike | None = None,
                 limits: Mapping[int, JointLimit] | None = None, use_limits: bool = True) -> None:
        self.skeleton = skeleton
        J = skeleton.num_joints
        self.params = np.array(params, dtype=np.float64).reshape(J, 3)
        self.translations = (skeleton.rest_local[:, 3, :3].copy() if translations is None
                             else np.array(translations, dtype=np.float64).reshape(J, 3))
        self.dof = [int(k) for k in dof_joints]
        self.effectors = [int(e) for e in effectors]
        if not self.dof:
            raise VdError("an IK problem needs at least one chain joint")
        if len(set(self.dof)) != len(self.dof):
            raise VdError("chain joints repeat")
        parents = skeleton.parents
        limits = limits or {}
        self.limits = {k: lim for k, lim in limits.items() if k in self.dof and lim.enabled
                       and use_limits}
        # DOF bases and slices into u
        bases, slices, start = [], [], 0
        for k in self.dof:
            lim = self.limits.get(k)
            B = lim.dof_basis if lim is not None else np.eye(3)
            bases.append(B)
            slices.append(slice(start, start + B.shape[1]))
            start += B.shape[1]
        self.bases = bases
        self.slices = slices
        self.n = start
        self.block = np.zeros((3 * len(self.dof), self.n))
        for i, (B, sl) in enumerate(zip(bases, slices, strict=True)):
            self.block[3 * i:3 * i + 3, sl] = B
        # ancestry: which dof joints move which effector
        anc = np.zeros((len(self.effectors), len(self.dof)), dtype=bool)
        dofset = {k: i for i, k in enumerate(self.dof)}
        moving: set[int] = set()
        for m, e in enumerate(self.effectors):
            j = int(parents[e])
            path = [e]
            while j >= 0:
                if j in dofset:
                    anc[m, dofset[j]] = True
                path.append(j)
                j = int(parents[j])
            # joints on the root path below the topmost dof ancestor are "dynamic"
            top = max((i for i, p in enumerate(path) if p in dofset), default=-1)
            if top >= 0:
                moving.update(path[:top + 1])
        self.ancestor = anc
        # dynamic joints in topological order (parents before children: index order)
        dyn = sorted(moving | set(self.dof))
        slot = {j: i for i, j in enumerate(dyn)}
        self.dyn = dyn
        self.dyn_parent = [slot.get(int(parents[j]), -1) for j in dyn]
        # fixed world transforms of the static joints (full FK once, current pose)
        local = local_from_params(skeleton, self.params, self.translations)
        world = skeleton.world_transforms(local)
        self._static_world = world
        self.parent_fixed_lin = np.array([world[parents[j]][:3, :3] if parents[j] >= 0
                                          and self.dyn_parent[i] < 0 else np.eye(3)
                                          for i, j in enumerate(dyn)])
        self.parent_fixed_org = np.array([world[parents[j]][3, :3] if parents[j] >= 0
                                          and self.dyn_parent[i] < 0 else np.zeros(3)
                                          for i, j in enumerate(dyn)])
        self.local_lin = local[dyn][:, :3, :3].copy()   # row-vector 3×3 of the dynamic joints
        self.local_t = local[dyn][:, 3, :3].copy()
        self.rest_lin = skeleton.rest_local[self.dof][:, :3, :3].copy()
        self.dof_slot = np.array([slot[k] for k in self.dof])
        self.eff_slot = [slot.get(e, -1) for e in self.effectors]
        self.eff_static = np.array([world[e][3, :3] for e in self.effectors])
        self.u0 = self.u_from_params(self.params)
        # characteristic length: the largest distance from a chain joint to an effector it moves
        pos = world[:, 3, :3]
        d = [np.linalg.norm(pos[e] - pos[k]) for m, e in enumerate(self.effectors)
             for i, k in enumerate(self.dof) if anc[m, i]]
        self.reach = float(max(d, default=0.0)) or 1.0
        # per effector: topmost moving joint's (fixed) position and the path length below it
        self.anchor = np.zeros((len(self.effectors), 3))
        self.max_reach = np.zeros(len(self.effectors))
        for m, e in enumerate(self.effectors):
            path = [e]
            while parents[path[-1]] >= 0:
                path.append(int(parents[path[-1]]))
            top = max((i for i, j in enumerate(path) if j in dofset), default=-1)
            if top >= 0:
                seg = np.linalg.norm(np.diff(pos[path[:top + 1]], axis=0), axis=1)
                self.anchor[m] = pos[path[top]]
                self.max_reach[m] = float(seg.sum())
            else:
                self.anchor[m] = pos[e]

    # -- parameters ------------------------------------------------------------------------
    def u_from_params(self, params: ArrayLike) -> Array:
        """Chain coordinates u (n,) of full joint parameters (J, 3) (projected on each basis)."""
        V = np.asarray(params, dtype=np.float64)
        return np.concatenate([B.T @ V[k] for k, B in zip(self.dof, self.bases, strict=True)])

    def dof_params(self, u: ArrayLike) -> Array:
        """Exponential maps (k, 3) of the chain joints for chain coordinates u (n,)."""
        u = np.asarray(u, dtype=np.float64)
        return (self.block @ u).reshape(len(self.dof), 3)

    def params_from_u(self, u: ArrayLike) -> Array:
        """Full joint parameters (J, 3): the problem's pose with the chain joints from u."""
        out = self.params.copy()
        out[self.dof] = self.dof_params(u)
        return out

    def enforce(self, u: ArrayLike, u_prev: ArrayLike | None = None) -> Array:
        """Chain coordinates with every limited joint moved into its limit (starting from
        ``u_prev``'s direction for the reach cone projection) and free joints reparameterised
        to |v| ≤ π."""
        V = self.dof_params(u)
        Vp = None if u_prev is None else self.dof_params(u_prev)
        V = expmap.reparameterize(V)
        for i, k in enumerate(self.dof):
            lim = self.limits.get(k)
            if lim is not None:
                V[i] = lim.enforce(V[i], None if Vp is None else Vp[i])
        return np.concatenate([B.T @ V[i] for i, B in enumerate(self.bases)])

    def linear_constraints(self, u: ArrayLike, tol: float = 1e-3) -> tuple[Array, Array]:
        """The joint-limit constraints near activity at ``u``, linearised in chain coordinates:
        rows C (r, n) and gaps (r,) with ``C Δu ≤ gaps`` keeping the limits to first order
        (see :meth:`JointLimit.constraints`); (0, n) and (0,) when none."""
        V = self.dof_params(u)
        rows, gaps = [], []
        for i, k in enumerate(self.dof):
            lim = self.limits.get(k)
            if lim is None:
                continue
            for nrm, gap in lim.constraints(V[i], tol):
                row = np.zeros(self.n)
                row[self.slices[i]] = nrm @ self.bases[i]
                if np.linalg.norm(row) > 1e-12:
                    rows.append(row)
                    gaps.append(gap)
        if not rows:
            return np.zeros((0, self.n)), np.zeros(0)
        return np.array(rows), np.array(gaps)

    # -- kinematics ------------------------------------------------------------------------
    def _forward(self, u: Array) -> tuple[Array, Array, Array, Array]:
        V = self.dof_params(u)
        E = expmap.expmap_to_matrix(V)  # column form
        lin = self.local_lin.copy()
        lin[self.dof_slot] = np.swapaxes(E, -1, -2) @ self.rest_lin
        n = len(self.dyn)
        wl = np.empty((n, 3, 3))
        wo = np.empty((n, 3))
        plin = np.empty((n, 3, 3))
        for i in range(n):
            p = self.dyn_parent[i]
            if p < 0:
                PL, PO = self.parent_fixed_lin[i], self.parent_fixed_org[i]
            else:
                PL, PO = wl[p], wo[p]
            plin[i] = PL
            wl[i] = lin[i] @ PL
            wo[i] = self.local_t[i] @ PL + PO
        return V, wl, wo, plin

    def _effector_positions(self, wo: Array) -> Array:
        out = self.eff_static.copy()
        for m, s in enumerate(self.eff_slot):
            if s >= 0:
                out[m] = wo[s]
        return out

    def positions(self, u: ArrayLike) -> Array:
        """Effector positions (m, 3), skeleton space, for chain coordinates u."""
        _, _, wo, _ = self._forward(np.asarray(u, dtype=np.float64))
        return self._effector_positions(wo)

    def positions_and_jacobian(self, u: ArrayLike) -> tuple[Array, Array]:
        """Effector positions (m, 3) and the Jacobian ∂p/∂u (3m, n), analytic:
        ``∂p_e/∂v_{k,n} = d_{k,e} (∂E_k/∂v_n)ᵀ Pre_k`` (row vectors), where ``Pre_k`` is joint
        k's rest 3×3 times its parent's world 3×3, ``∂E/∂v`` eq. B.6–B.8, and ``d_{k,e}`` the
        effector's position in joint k's posed frame."""
        u = np.asarray(u, dtype=np.float64)
        V, wl, wo, plin = self._forward(u)
        p = self._effector_positions(wo)
        ds = self.dof_slot
        pre = self.rest_lin @ plin[ds]                      # (k, 3, 3) row form
        inv_w = np.linalg.inv(wl[ds])                       # (k, 3, 3)
        diff = p[:, None, :] - wo[ds][None, :, :]           # (m, k, 3)
        d = np.einsum("mkj,kjl->mkl", diff, inv_w)          # effector in joint frames
        dE = expmap.dmatrix_dexpmap(V)                      # (k, 3, 3, 3): [i, j, n]
        T = np.einsum("kil,kijn->kljn", pre, dE)            # (k, 3, 3, 3)
        d *= self.ancestor[:, :, None]
        cols = np.einsum("kljn,mkj->mlkn", T, d)            # (m, 3, k, 3)
        m = len(self.effectors)
        Jfull = cols.reshape(3 * m, 3 * len(self.dof))
        return p, Jfull @ self.block

    def jacobian(self, u: ArrayLike) -> Array:
        """∂p/∂u (3m, n), see :meth:`positions_and_jacobian`."""
        return self.positions_and_jacobian(u)[1]


# --------------------------------------------------------------------------------------------
# Solver
# --------------------------------------------------------------------------------------------

def _dls_step(J: Array, e: Array, lam2_mu: float, eps: float, lam_max: float) -> Array:
    """Damped least squares through the SVD: Δu = V diag(σ/(σ² + λ²)) Uᵀ e with
    λ² = max(μ², λ_s²) (module docstring)."""
    U, S, Vt = np.linalg.svd(J, full_matrices=False)
    smin = S[-1] if S.size else 0.0
    lam2_s = lam_max ** 2 * (1.0 - (smin / eps) ** 2) if smin < eps else 0.0
    lam2 = max(lam2_mu, lam2_s)
    return Vt.T @ ((S / (S * S + lam2)) * (U.T @ e))


class Goals:
    """Effector goals: points (m, 3), or lines through those points along unit ``directions``
    (m, 3) (rows of NaN, or ``None`` for all, mean "point"). The residual of a point goal is
    ``g − p`` (3 rows); of a line goal, ``g − p`` projected on two orthonormal vectors ⟂ the
    line (2 rows) — the offset from ``p`` to its nearest point on the line, i.e. the
    back-projection of eq. 3.8 redone at every iteration."""

    def __init__(self, points: ArrayLike, directions: ArrayLike | None = None) -> None:
        g = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if not np.all(np.isfinite(g)):
            raise VdError("IK goals must be finite")
        m = g.shape[0]
        d = (np.full((m, 3), np.nan) if directions is None
             else np.asarray(directions, dtype=np.float64).reshape(m, 3))
        rows, sizes = [], []
        self.line = np.zeros(m, dtype=bool)
        for k in range(m):
            if np.all(np.isfinite(d[k])) and np.linalg.norm(d[k]) > 0:
                a = d[k] / np.linalg.norm(d[k])
                e1 = expmap.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
                e1 /= np.linalg.norm(e1)
                e2 = expmap.cross(a, e1)
                blk = np.zeros((2, 3 * m))
                blk[0, 3 * k:3 * k + 3] = e1
                blk[1, 3 * k:3 * k + 3] = e2
                self.line[k] = True
                d[k] = a
            else:
                blk = np.zeros((3, 3 * m))
                blk[:, 3 * k:3 * k + 3] = np.eye(3)
            rows.append(blk)
            sizes.append(blk.shape[0])
        self.points = g
        self.directions = d
        self.select = np.vstack(rows) if rows else np.zeros((0, 3 * m))
        self.starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        self.owner = np.repeat(np.arange(m), sizes)

    def residual(self, p: Array) -> Array:
        """Stacked residual (R,) for effector positions p (m, 3)."""
        return self.select @ (self.points - p).reshape(-1)

    def distances(self, p: Array) -> Array:
        """Distance (m,) of each effector from its goal point or line."""
        r = self.residual(p)
        return np.sqrt(np.add.reduceat(r * r, self.starts)) if r.size else np.zeros(0)

    def clamped(self, r: Array, clamp_len: float) -> Array:
        """The residual with each effector's part clamped to length ``clamp_len``."""
        n = np.sqrt(np.add.reduceat(r * r, self.starts))
        scale = np.where(n > clamp_len, clamp_len / np.where(n > 0, n, 1.0), 1.0)
        return r * scale[self.owner]

    def hopeless(self, problem: IKProblem) -> bool:
        """True when some goal is out of every pose's reach (see IKProblem.out_of_reach)."""
        off = problem.anchor - self.points
        dist = np.linalg.norm(off, axis=1)
        along = np.einsum("ij,ij->i", off, np.nan_to_num(self.directions))
        perp = np.sqrt(np.maximum(dist * dist - along * along, 0.0))
        dist = np.where(self.line, perp, dist)
        return bool(np.any(dist > problem.max_reach * (1 + 1e-9)))


def _ldp(G: Array, h: Array) -> Array | None:
    """Least distance programming (Lawson & Hanson ch. 23): the z of least norm with
    ``G z ≥ h``, through NNLS; None when infeasible."""
    n = G.shape[1]
    E = np.vstack([G.T, h[None, :]])
    f = np.zeros(n + 1)
    f[n] = 1.0
    lam, _ = nnls(E, f)
    r = E @ lam - f
    if abs(r[n]) < 1e-12:
        return None
    return -r[:n] / r[n]


def _constrained_step(J: Array, e: Array, C: Array | None, gaps: Array | None,
                      lam2: float, eps: float, lam_max: float, floor: float) -> Array:
    """The damped least squares step, subject to the linearised limits ``C Δu ≤ gaps`` when
    the free step breaks one: then ``min ‖J Δu − e‖² + λ² ‖Δu‖²`` under those inequalities is
    solved exactly as a least distance problem (QR + NNLS), with the damping the free step
    used (at least ``floor``)."""
    U, S, Vt = np.linalg.svd(J, full_matrices=False)
    smin = S[-1] if S.size else 0.0
    lam2_s = lam_max ** 2 * (1.0 - (smin / eps) ** 2) if smin < eps else 0.0
    lam2 = max(lam2, lam2_s)
    du = Vt.T @ ((S / (S * S + lam2)) * (U.T @ e))
    if C is None or C.shape[0] == 0 or np.all(C @ du <= gaps + 1e-14):
        return du
    n = J.shape[1]
    lam = math.sqrt(max(lam2, floor * floor))
    A = np.vstack([J, lam * np.eye(n)])
    b = np.concatenate([e, np.zeros(n)])
    Q, R = np.linalg.qr(A)
    c0 = Q.T @ b
    Rinv = np.linalg.inv(R)
    G = -C @ Rinv
    h = -gaps + C @ (Rinv @ c0)
    z = _ldp(G, h)
    if z is None:
        return np.zeros(n)
    return Rinv @ (z + c0)


@dataclass
class _Run:
    u: Array
    f: float
    it: int
    status: str


def _lm(problem: IKProblem, goals: Goals, u: Array, s: IKSettings, budget: int) -> _Run:
    R = problem.reach
    tol = s.tolerance * R
    clamp_len = s.clamp * R
    mu = s.initial_damping * R
    p, J = problem.positions_and_jacobian(u)
    S = goals.select
    r = goals.residual(p)
    Jr = S @ J
    f = float(r @ r)
    it = 0
    while True:
        if np.max(goals.distances(p), initial=0.0) <= tol:
            return _Run(u, f, it, "converged")
        if it >= budget:
            return _Run(u, f, it, "max_iterations")
        g = Jr.T @ r  # steepest descent direction of ‖r‖² (up to a factor 2)
        C, gaps = problem.linear_constraints(u) if problem.limits else (None, None)
        act = None if C is None else C[gaps <= 1e-7]
        if act is not None and act.shape[0]:
            # KKT: the part of g not explained by the active normals (λ ≥ 0) is what is left
            _, g_norm = nnls(act.T, g)
        else:
            g_norm = float(np.linalg.norm(g))
        if g_norm <= s.gtol * max(np.linalg.norm(Jr), 1e-300) * math.sqrt(f):
            return _Run(u, f, it, "stationary")
        e = goals.clamped(r, clamp_len)
        accepted = False
        while not accepted:
            it += 1
            # the singularity damping fades as the error vanishes (Sugihara's error-scaled
            # damping), so a solution at a singular pose is still reached quadratically
            lam_s = s.singular_damping * R * min(1.0, math.sqrt(f) / (s.singular_epsilon * R))
            du = _constrained_step(Jr, e, C, gaps, mu * mu, s.singular_epsilon * R, lam_s,
                                   1e-6 * R)
            # per-joint trust region on the rotation change
            dv = (problem.block @ du).reshape(-1, 3)
            big = float(np.max(np.linalg.norm(dv, axis=1))) if dv.size else 0.0
            if big > s.max_step:
                du = du * (s.max_step / big)
            un = problem.enforce(u + du, u)
            rn = goals.residual(problem.positions(un))
            fn = float(rn @ rn)
            if np.isfinite(fn) and fn < f:
                accepted = True
                mu = max(mu / 3.0, 1e-12 * R)
                rel = (f - fn) / max(f, 1e-300)
                u = un
                p, J = problem.positions_and_jacobian(u)
                r = goals.residual(p)
                Jr = S @ J
                f = float(r @ r)
                if rel < s.ftol:
                    return _Run(u, f, it, "stationary")
            else:
                mu *= 4.0
                if mu > s.max_damping * R:
                    return _Run(u, f, it, "stationary")
                if it >= budget:
                    return _Run(u, f, it, "max_iterations")


def _perturbation(problem: IKProblem, k: int, size: float) -> Array:
    """Deterministic pseudo-random perturbation of the chain coordinates (k-th restart)."""
    rng = np.random.default_rng(7919 + 104729 * k)
    return rng.uniform(-size, size, problem.n)


def solve_ik(problem: IKProblem, goals: ArrayLike | Goals, settings: IKSettings | None = None,
             u0: ArrayLike | None = None) -> IKResult:
    """Solve ``problem`` for effector ``goals`` — points (m, 3) in skeleton space, or a
    :class:`Goals` with lines — by damped least squares from ``u0`` (default: the problem's
    current pose), with the stopping rules and restarts of the module docstring. Never returns
    NaN: a step whose pose is not finite is rejected."""
    s = settings or IKSettings()
    G = goals if isinstance(goals, Goals) else Goals(goals)
    if G.points.shape[0] != len(problem.effectors):
        raise VdError(f"{G.points.shape[0]} goals for {len(problem.effectors)} effectors")
    u = problem.u0.copy() if u0 is None else np.asarray(u0, dtype=np.float64).copy()
    u = problem.enforce(u)
    best = _lm(problem, G, u, s, s.max_iterations)
    used = best.it
    tries = 0
    hopeless = G.hopeless(problem)
    while (best.status == "stationary" and not hopeless and tries < s.escapes
           and used < s.max_iterations):
        tries += 1
        start = problem.enforce(best.u + _perturbation(problem, tries, tries * s.escape_size))
        trial = _lm(problem, G, start, s, min(s.escape_trial, s.max_iterations - used))
        used += trial.it
        if trial.f < best.f * (1.0 - 1e-9):
            run = trial
            if trial.status == "max_iterations" and used < s.max_iterations:
                run = _lm(problem, G, trial.u, s, s.max_iterations - used)
                used += run.it
            if run.f < best.f:
                best = run
    params = problem.params_from_u(best.u)
    dist = G.distances(problem.positions(best.u))
    return IKResult(params, dist, used, best.status)


def solve_chain(skeleton: Skeleton, params: ArrayLike, base: str | int, end: str | int,
                goal: ArrayLike, *, translations: ArrayLike | None = None,
                limits: Mapping[str | int, JointLimit] | None = None,
                settings: IKSettings | None = None) -> IKResult:
    """Pose one kinematic chain ``base`` → ``end`` so that ``end`` reaches ``goal`` (3,)
    (skeleton space) from the pose ``params`` (J, 3); the interactive IK of §3.5.1."""
    s = settings or IKSettings()
    prob = IKProblem(skeleton, params, chain_dofs(skeleton, base, end), [skeleton.index(end)],
                     translations=translations, limits=limits_by_index(skeleton, limits),
                     use_limits=s.use_limits)
    return solve_ik(prob, np.asarray(goal, dtype=np.float64).reshape(1, 3), s)
