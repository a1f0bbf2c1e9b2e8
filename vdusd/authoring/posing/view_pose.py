"""View-dependent posing (book §3.5.2, Algorithm 3.1): pose a skeleton so that, seen through a
camera P, its joints land on 2D targets — automatically, with interactive refinement.

Algorithm 3.1, made automatic (as §3.5.2 suggests):

1. *Chain selection, root-outwards.* Every targeted joint ``t`` gets as chain base the nearest
   targeted proper ancestor, or the root of its tree when none is targeted. Chains sharing a base
   form a *group* and are solved together (multi-end-effector IK); groups are solved in order of
   their base's depth (ties by joint order), so a chain is posed only after the joints above it.
   A chain never spans a branch: it is the path from its base down to its end-effector. A
   group's degrees of freedom are the union of its chains' joints (base included, end-effectors
   excluded). A group with fewer DOF than constraints (a knee hinge for the ankle) is merged
   into its parent group when that one has DOF to spare (:func:`plan_chains`).
2. *Back-projection.* Each end-effector's 2D target is back-projected to the point of its ray
   nearest the joint's current 3D position (eq. 3.8 in closed form,
   :func:`vdusd.camera.rays.nearest_point_on_ray`).
3. *IK* (:mod:`vdusd.authoring.posing.ik`) moves the group's chains toward those goals with the
   joint
   limits enforced.

Two ways to run steps 2–3 (``PosingSettings.mode``):

``"ray"`` (default)
    The back-projection is redone at *every* IK iteration: each effector's residual is the
    offset to the nearest point of its ray (:class:`vdusd.authoring.posing.ik.Goals` with lines).
    This is the limit of Algorithm 3.1's repeat loop and matters whenever the nearest ray point
    to the *starting* position is not reachable — always the case for one-bone chains, whose
    end can only move on a sphere: the effector then slides to where the ray meets its
    reachable set, with the least joint motion (damped least squares takes minimum-norm steps).
``"point"``
    The book's literal loop: back-project once, IK to that fixed point, and repeat from the new
    pose (up to ``rounds`` times, until the worst error of the group improves by less than
    ``px_tolerance``) — alternating projections between the ray and the reachable set, which
    converge slowly for short chains. Kept for comparison.

A single view leaves a front/back ambiguity: a ray meets the sphere a bone sweeps twice. When a
group stays more than ``flip_px`` off its targets, the bones next to it are tried at the other
intersection and the better pose is kept (``PosingSettings.flip``).

Joints with no target keep their local pose unless they lie inside a chain. Targets on a root
joint cannot be met by rotations (the base is fixed); they are reported but not solved for.

All positions are in the skeleton's space (UsdSkel "skeleton space"); ``P`` maps that space to
pixels (origin top-left, y down). Use
``vdusd.camera.matrix.camera_matrix_from_usd(camera, time, size,
frame_xform=<Skeleton local-to-world>)``
for a USD camera.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pxr import Sdf, Usd, UsdGeom, UsdSkel

from vdusd.authoring.posing.expmap import (
    expmap_to_matrix,
    from_swing_twist,
    matrix_to_expmap,
    quat_to_matrix,
)
from vdusd.authoring.posing.ik import (
    Goals,
    IKProblem,
    IKResult,
    IKSettings,
    chain_dofs,
    limits_by_index,
    local_from_params,
    params_from_local,
    solve_ik,
)
from vdusd.authoring.posing.reach_cone import JointLimit
from vdusd.authoring.posing.skeleton import (
    Skeleton,
    read_skeleton,
    skin_mesh,
    write_skel_animation,
)
from vdusd.camera import CameraMatrix
from vdusd.errors import VdError
from vdusd.eval.normals import follow_pose
from vdusd.schema.pose_variants import (
    DEFAULT_VARIANT_SET,
    REST_VARIANT,
    base_points,
    read_base_normals,
    write_pose_variant,
)

__all__ = [
    "ChainGroup",
    "PoseResult",
    "PosingSettings",
    "ViewDependentPoser",
    "WrittenPose",
    "bound_meshes",
    "plan_chains",
    "pose_from_targets",
    "write_pose",
]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ChainGroup:
    """Chains from one base solved together: ``base`` joint index, ``effectors`` (targeted
    joints whose chain starts at ``base``) and ``dofs`` (the union of their chains' joints)."""

    base: int
    effectors: tuple[int, ...]
    dofs: tuple[int, ...]


@dataclass(frozen=True)
class PosingSettings:
    """Settings of Algorithm 3.1. ``mode``: ``"ray"`` or ``"point"`` (module docstring);
    ``rounds``: back-projection/IK rounds per group; ``px_tolerance``: stop the rounds when every
    effector of the group is within this many pixels of its target, or the worst error improved
    by less than that in a round (``"point"`` mode only); ``flip``: when a group stays more than
    ``flip_px`` pixels off, retry with the bone of its parent group (if that is a one-bone
    chain) turned to the other point where its ray meets the bone's sphere — the front/back
    ambiguity of a single view — and keep the better of the two (each such trial gets at most
    ``flip_iterations`` IK iterations and no restarts); ``merge``: merge groups with
    fewer DOF than constraints into their parent group (:func:`plan_chains`); ``ik``: the IK
    solver's settings; ``solver``: replaces :func:`vdusd.authoring.posing.ik.solve_ik` (same
    signature)
    — the book's point that other IK variants plug in without changing the algorithm (used by
    benchmarks/posing.py to run scipy's least_squares on the same sub-problems)."""

    mode: str = "ray"
    rounds: int = 6
    px_tolerance: float = 1e-3
    flip: bool = True
    flip_px: float = 0.25
    flip_iterations: int = 30
    merge: bool = True
    ik: IKSettings = field(default_factory=IKSettings)
    solver: Callable[[IKProblem, Goals | Array, IKSettings], IKResult] | None = None


@dataclass
class PoseResult:
    """A solved pose: local transforms (J, 4, 4) (USD row-vector), exponential-map parameters
    (J, 3), per-target reprojection errors in pixels (joint path → px) and the projected
    pixels, the total number of IK iterations, and the chain groups solved in order."""

    local: Array
    params: Array
    errors_px: dict[str, float]
    projected_px: dict[str, tuple[float, float]]
    iterations: int
    groups: list[ChainGroup]
    statuses: list[str]

    @property
    def rms_px(self) -> float:
        """Root-mean-square reprojection error over the targets, pixels."""
        e = np.array(list(self.errors_px.values()))
        return float(np.sqrt(np.mean(e * e))) if e.size else 0.0

    @property
    def max_px(self) -> float:
        """Largest reprojection error over the targets, pixels."""
        return float(max(self.errors_px.values(), default=0.0))


def plan_chains(skeleton: Skeleton, targeted: Sequence[int],
                limits: Mapping[int, JointLimit] | None = None, *,
                merge: bool = True) -> list[ChainGroup]:
    """The automatic chain selection of §3.5.2 (module docstring): groups of chains from a base
    to the targeted joints whose nearest targeted ancestor (or root) it is, root-outwards.

    With ``merge``, a group with fewer degrees of freedom than constraints (2 per target; a
    joint has 3 DOF, 2 if limited as universal, 1 as hinge — ``limits`` by joint index) is
    merged into the group that poses its base when that group has DOF to spare (more than its
    own constraints), repeatedly: e.g. a knee hinge (1 DOF) cannot put
    the ankle on its ray alone, so the thigh (whose twist orients the knee's plane) and the knee
    are solved together for the knee and ankle targets — the "short chains up to 3 segments" of
    §3.5.2."""
    tset = {int(t) for t in targeted}
    parents = skeleton.parents
    depth = skeleton.depths()
    limits = limits or {}
    by_base: dict[int, list[int]] = {}
    for t in sorted(tset):
        if parents[t] < 0:
            continue  # a root: nothing above it to rotate
        j = int(parents[t])
        while j not in tset and parents[j] >= 0:
            j = int(parents[j])
        by_base.setdefault(j, []).append(t)
    groups: dict[int, tuple[set[int], set[int]]] = {}
    for base, effs in by_base.items():
        dofs: set[int] = set()
        for e in effs:
            dofs.update(chain_dofs(skeleton, base, e))
        groups[base] = (set(effs), dofs)

    def ndof(dofs: set[int]) -> int:
        return sum(limits[k].dof_basis.shape[1] if k in limits else 3 for k in dofs)

    changed = merge
    while changed:
        changed = False
        for base in sorted(groups, key=lambda b: (-int(depth[b]), b)):  # deepest first
            effs, dofs = groups[base]
            if ndof(dofs) >= 2 * len(effs):
                continue
            owner = next((b for b, (e, _) in groups.items() if base in e), None)
            if owner is None:
                continue
            oe, od = groups[owner]
            if ndof(od) <= 2 * len(oe):
                continue  # the parent group has no spare DOF to lend
            groups[owner] = (oe | effs, od | dofs)
            del groups[base]
            changed = True
            break
    return [ChainGroup(b, tuple(sorted(groups[b][0])), tuple(sorted(groups[b][1])))
            for b in sorted(groups, key=lambda b: (int(depth[b]), b))]


class ViewDependentPoser:
    """Algorithm 3.1 with interactive refinement.

    ``skeleton`` and camera ``P`` (3×4, skeleton space → pixels); ``limits`` (joint → JointLimit,
    see :mod:`vdusd.authoring.posing.reach_cone`; ``use_limits=False`` ignores them); ``pose`` the
    starting local transforms (J, 4, 4) (default: the rest pose). Set targets with
    :meth:`set_targets`, run :meth:`solve`; then :meth:`move_target` re-solves only what a moved
    target affects, starting from the current pose, and :meth:`pose_chain` drags any chain to a
    3D goal (for parts the sketch does not show)."""

    def __init__(self, skeleton: Skeleton, P: ArrayLike, *,
                 limits: Mapping[str | int, JointLimit] | None = None, use_limits: bool = True,
                 pose: ArrayLike | None = None, settings: PosingSettings | None = None) -> None:
        self.skeleton = skeleton
        P = np.asarray(P, dtype=np.float64)
        if P.shape != (3, 4) or not np.all(np.isfinite(P)):
            raise VdError(f"camera matrix has shape {P.shape}, expected a finite 3x4 matrix")
        self.P = P
        self.camera = CameraMatrix.from_matrix(P)
        self.limits = limits_by_index(skeleton, limits) if use_limits else {}
        self.settings = settings or PosingSettings()
        if self.settings.mode not in ("ray", "point"):
            raise VdError(f"posing mode {self.settings.mode!r}, expected 'ray' or 'point'")
        if pose is None:
            self.params = np.zeros((skeleton.num_joints, 3))
            self.translations = skeleton.rest_local[:, 3, :3].copy()
        else:
            self.params, self.translations = params_from_local(skeleton, pose)
        self.targets: dict[int, Array] = {}
        self.iterations = 0
        self.statuses: list[str] = []
        self._groups: list[ChainGroup] = []

    # -- targets ---------------------------------------------------------------------------
    def set_targets(self, targets: Mapping[str | int, ArrayLike], *, replace: bool = True) -> None:
        """Set 2D targets (joint path, unique name or index → pixel (u, v))."""
        new: dict[int, Array] = {} if replace else dict(self.targets)
        for joint, px in targets.items():
            j = self.skeleton.index(joint)
            p = np.asarray(px, dtype=np.float64).reshape(-1)
            if p.shape != (2,) or not np.all(np.isfinite(p)):
                raise VdError(f"target of joint {self.skeleton.joints[j]!r} is {px!r}, expected "
                              "a finite pixel [u, v]")
            new[j] = p
        self.targets = new
        self._groups = plan_chains(self.skeleton, sorted(self.targets), self.limits,
                                   merge=self.settings.merge)

    @property
    def groups(self) -> list[ChainGroup]:
        """The chain groups of the current targets, in solving order."""
        return list(self._groups)

    # -- state -----------------------------------------------------------------------------
    @property
    def local(self) -> Array:
        """Current local transforms (J, 4, 4), USD row-vector."""
        return local_from_params(self.skeleton, self.params, self.translations)

    def joint_positions(self) -> Array:
        """Current skeleton-space joint positions (J, 3)."""
        return self.skeleton.joint_positions(self.local)

    def result(self) -> PoseResult:
        """The current pose and its reprojection errors at the targets."""
        pos = self.joint_positions()
        idx = sorted(self.targets)
        errors: dict[str, float] = {}
        proj: dict[str, tuple[float, float]] = {}
        if idx:
            px = self.camera.project(pos[idx])
            for j, p in zip(idx, px, strict=True):
                name = self.skeleton.joints[j]
                errors[name] = float(np.linalg.norm(p - self.targets[j]))
                proj[name] = (float(p[0]), float(p[1]))
        return PoseResult(self.local, self.params.copy(), errors, proj, self.iterations,
                          self.groups, list(self.statuses))

    # -- solving ---------------------------------------------------------------------------
    def _group_error(self, groups: Sequence[ChainGroup]) -> float:
        """Sum of squared reprojection errors (px²) of the groups' effectors."""
        effs = sorted({e for g in groups for e in g.effectors})
        if not effs:
            return 0.0
        pos = self.joint_positions()[effs]
        pix = np.array([self.targets[e] for e in effs])
        return float(np.sum((self.camera.project(pos) - pix) ** 2))

    def _solve_group(self, group: ChainGroup, ik_settings: IKSettings | None = None) -> float:
        """Steps 2–3 of Algorithm 3.1 for one group; returns its worst error in pixels."""
        s = self.settings
        iks = ik_settings or s.ik
        effs = list(group.effectors)
        pix = np.array([self.targets[e] for e in effs])
        prev_worst = np.inf
        status = "converged"
        worst = np.inf
        for _ in range(max(1, s.rounds)):
            prob = IKProblem(self.skeleton, self.params, group.dofs, effs,
                             translations=self.translations, limits=self.limits,
                             use_limits=bool(self.limits))
            current = prob.positions(prob.u0)
            goals: Goals | Array = self.camera.nearest_on_rays(pix, current)
            if s.mode == "ray":
                _, directions = self.camera.rays(pix)
                goals = Goals(goals, directions)
            res: IKResult = (s.solver or solve_ik)(prob, goals, iks)
            self.iterations += res.iterations
            status = res.status
            self.params = res.params
            after = prob.positions(prob.u_from_params(res.params))
            worst = float(np.max(np.linalg.norm(self.camera.project(after) - pix, axis=1)))
            if s.mode == "ray" or worst <= s.px_tolerance or prev_worst - worst < s.px_tolerance:
                break
            prev_worst = worst
        self.statuses.append(status)
        return worst

    def _parent_group(self, group: ChainGroup, groups: Sequence[ChainGroup]
                      ) -> ChainGroup | None:
        return next((g for g in groups if group.base in g.effectors), None)

    def _flip_start(self, group: ChainGroup, effector: int) -> Array | None:
        """Parameters with the group's base joint turned so that ``effector`` (a child of the
        base) moves to the *other* point where its ray meets the sphere its bone sweeps about
        the base — the front/back ambiguity of one view. None when not applicable."""
        a, b = group.base, effector
        if a not in group.dofs or int(self.skeleton.parents[b]) != a:
            return None
        world = self.skeleton.world_transforms(self.local)
        oa, xb = world[a, 3, :3], world[b, 3, :3]
        origin, d = self.camera.rays(self.targets[b][None])
        o, d = origin[0], d[0]
        r = float(np.linalg.norm(xb - oa))
        w = o - oa
        half_b = float(d @ w)
        disc = half_b * half_b - (float(w @ w) - r * r)
        if disc <= 0.0 or r <= 0.0:
            return None
        pts = [o + t * d for t in (-half_b - np.sqrt(disc), -half_b + np.sqrt(disc))]
        other = max(pts, key=lambda x: float(np.linalg.norm(x - xb)))
        if np.linalg.norm(other - xb) < 1e-6 * r:
            return None
        # world rotation turning the bone onto `other`, moved into joint a's exp map
        u1, u2 = (xb - oa) / r, (other - oa) / np.linalg.norm(other - oa)
        Rw = quat_to_matrix(from_swing_twist(u2, 0.0, u1))  # column form, world
        parent = int(self.skeleton.parents[a])
        pw = world[parent, :3, :3] if parent >= 0 else np.eye(3)
        pre_col = (self.skeleton.rest_local[a, :3, :3] @ pw).T
        M = np.linalg.solve(pre_col, Rw @ pre_col @ expmap_to_matrix(self.params[a]))
        out = self.params.copy()
        out[a] = matrix_to_expmap(M)
        return out

    def _solve_groups(self, groups: Sequence[ChainGroup]) -> None:
        """Solve groups in order. When one stays off by more than ``flip_px``, retry from the
        front/back flips of the bones next to it — each effector of the group hanging directly
        from its base, then each of the parent group's (re-solving the parent group too) — and
        keep whichever pose reprojects best over the groups involved."""
        s = self.settings
        trial_ik = replace(s.ik, max_iterations=min(s.ik.max_iterations, s.flip_iterations),
                           escapes=0)
        done: list[ChainGroup] = []
        for g in groups:
            worst = self._solve_group(g)
            done.append(g)
            if not s.flip or worst <= s.flip_px:
                continue
            parent = self._parent_group(g, done)
            scope = [g] if parent is None else [parent, g]
            trials: list[tuple[list[ChainGroup], Array | None]] = [
                ([g], self._flip_start(g, e)) for e in g.effectors]
            if parent is not None:
                trials += [([parent, g], self._flip_start(parent, e)) for e in parent.effectors]
            best_err = self._group_error(scope)
            base_statuses = list(self.statuses)
            best = (self.params.copy(), base_statuses)
            for redo, start in trials:
                if start is None:
                    continue
                self.params, self.statuses = start, []
                for h in redo:  # a trial: a good start converges fast, a bad one is cut short
                    self._solve_group(h, trial_ik)
                err = self._group_error(scope)
                if err < best_err:
                    best_err = err
                    best = (self.params.copy(),
                            [*base_statuses[:-1], "flipped:" + self.statuses[-1]])
                if best_err <= (s.flip_px ** 2):
                    break
            self.params, self.statuses = best[0].copy(), list(best[1])

    def solve(self) -> PoseResult:
        """Run Algorithm 3.1 over every chain group, root-outwards, from the current pose."""
        self.statuses = []
        self._solve_groups(self._groups)
        return self.result()

    def move_target(self, joint: str | int, pixel: ArrayLike) -> PoseResult:
        """Interactive refinement: set (or add) one joint's target and re-solve, from the
        current pose, the group that joint ends and every group below it; the rest of the
        skeleton keeps its pose."""
        j = self.skeleton.index(joint)
        self.set_targets({j: pixel}, replace=False)
        self.statuses = []
        group = next((g for g in self._groups if j in g.effectors), None)
        if group is None:  # a root target: nothing to solve
            return self.result()
        start = self._groups.index(group)
        below = set(self._subtree(group.base))
        self._solve_groups([g for g in self._groups[start:] if g is group or g.base in below])
        return self.result()

    def remove_target(self, joint: str | int) -> None:
        """Drop one joint's target (the pose is kept; call :meth:`solve` to re-pose)."""
        j = self.skeleton.index(joint)
        self.targets.pop(j, None)
        self._groups = plan_chains(self.skeleton, sorted(self.targets), self.limits,
                                   merge=self.settings.merge)

    def pose_chain(self, base: str | int, end: str | int, goal: ArrayLike) -> IKResult:
        """Interactive IK (§3.5.1): move chain ``base`` → ``end`` so that ``end`` reaches the
        skeleton-space point ``goal`` (3,), limits enforced; updates the current pose."""
        b, e = self.skeleton.index(base), self.skeleton.index(end)
        prob = IKProblem(self.skeleton, self.params, chain_dofs(self.skeleton, b, e), [e],
                         translations=self.translations, limits=self.limits,
                         use_limits=bool(self.limits))
        res = solve_ik(prob, np.asarray(goal, dtype=np.float64).reshape(1, 3), self.settings.ik)
        self.params = res.params
        self.iterations += res.iterations
        return res

    def _subtree(self, root: int) -> list[int]:
        parents = self.skeleton.parents
        inside = np.zeros(self.skeleton.num_joints, dtype=bool)
        inside[root] = True
        for j in range(root + 1, self.skeleton.num_joints):
            if parents[j] >= 0 and inside[parents[j]]:
                inside[j] = True
        return [int(j) for j in np.flatnonzero(inside)]


def pose_from_targets(skeleton: Skeleton, P: ArrayLike, targets: Mapping[str | int, ArrayLike],
                      *, limits: Mapping[str | int, JointLimit] | None = None,
                      use_limits: bool = True, pose: ArrayLike | None = None,
                      settings: PosingSettings | None = None) -> PoseResult:
    """One-call Algorithm 3.1: pose ``skeleton`` from ``pose`` (default rest) so that camera
    ``P`` sees the targeted joints at their pixels (see :class:`ViewDependentPoser`)."""
    poser = ViewDependentPoser(skeleton, P, limits=limits, use_limits=use_limits, pose=pose,
                               settings=settings)
    poser.set_targets(targets)
    return poser.solve()


# --------------------------------------------------------------------------------------------
# Writing the key pose
# --------------------------------------------------------------------------------------------

def bound_meshes(stage: Usd.Stage, skeleton_path: str | Sdf.Path) -> list[str]:
    """Paths of the Mesh prims whose (inherited) ``skel:skeleton`` is ``skeleton_path`` and that
    carry skin primvars."""
    target = Sdf.Path(str(skeleton_path))
    out = []
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh):
            continue
        api = UsdSkel.BindingAPI(prim)
        skel = api.GetInheritedSkeleton()
        if skel and skel.GetPath() == target and api.GetJointIndicesPrimvar().HasAuthoredValue():
            out.append(str(prim.GetPath()))
    return out


@dataclass(frozen=True)
class WrittenPose:
    """Where :func:`write_pose` wrote a key pose: the SkelAnimation prim path and the paths of
    the meshes given the pose variant."""

    animation: str
    meshes: list[str]


def write_pose(stage: Usd.Stage, skeleton_path: str | Sdf.Path, variant: str, local: ArrayLike,
               *, mesh_paths: Sequence[str] | None = None, anim_path: str | Sdf.Path | None = None,
               variant_set: str = DEFAULT_VARIANT_SET) -> WrittenPose:
    """Write a key pose into the stage's current edit target:

    * a UsdSkel SkelAnimation at ``anim_path`` (default ``<Skeleton's parent>/VdPoses/<variant>``,
      under a Scope) holding the local transforms (J, 4, 4) — not bound, so the meshes are not
      skinned twice; bind it (``skel:animationSource``) to see the pose through UsdSkel;
    * on every mesh bound to the skeleton (or ``mesh_paths``): pose variant ``variant`` with the
      points skinned by UsdSkel (:func:`vdusd.authoring.posing.skeleton.skin_mesh`) and the
      mesh's authored normals (``normals`` or ``primvars:normals``, any interpolation, indices
      kept; :func:`vdusd.eval.normals.follow_pose`: skinned by UsdSkel where it can, rotated by
      the local deformation otherwise; unmoved points keep theirs), in the mesh's local space — what
      UsdSkel shows for that animation. The points skinned are the mesh's base points
      (authored outside the pose variant set, or in its ``rest`` variant), whatever variant is
      selected.

    Returns a :class:`WrittenPose`. Raises VdError on bad names or bindings."""
    file = stage.GetRootLayer().identifier
    spath = Sdf.Path(str(skeleton_path))
    if not Sdf.Path.IsValidIdentifier(variant):
        raise VdError(f"pose variant name {variant!r} is not a valid identifier", file=file,
                      prim=str(spath))
    if variant == REST_VARIANT:
        raise VdError(f"pose variant name {variant!r} is reserved for the base pose", file=file,
                      prim=str(spath))
    skeleton = read_skeleton(stage, spath)
    L = np.asarray(local, dtype=np.float64)
    if L.shape != (skeleton.num_joints, 4, 4):
        raise VdError(f"pose has shape {L.shape}, expected ({skeleton.num_joints}, 4, 4)",
                      file=file, prim=str(spath))
    meshes = list(mesh_paths) if mesh_paths is not None else bound_meshes(stage, spath)
    if not meshes:
        raise VdError("no mesh is bound to this skeleton (expected skel:skeleton and skin "
                      "primvars on a Mesh)", file=file, prim=str(spath))
    computed = []
    for mp in meshes:
        prim = stage.GetPrimAtPath(Sdf.Path(mp))
        rest = base_points(prim, variant_set)
        base_n = read_base_normals(prim, variant_set)
        posed = skin_mesh(stage, mp, L, points=rest, skeleton_path=spath,
                          normals=None if base_n is None else base_n.flat(),
                          normals_interpolation=None if base_n is None else base_n.interpolation)
        nrm = None if base_n is None else follow_pose(prim, base_n, rest, posed.points,
                                                      posed.normals)
        computed.append((mp, posed.points, nrm))
    if anim_path is None:
        scope = spath.GetParentPath().AppendChild("VdPoses")
        UsdGeom.Scope.Define(stage, scope)
        anim_path = scope.AppendChild(variant)
    write_skel_animation(stage, anim_path, skeleton, L)
    anim = stage.GetPrimAtPath(Sdf.Path(str(anim_path)))
    anim.SetCustomDataByKey("vd:poseVariant", variant)
    anim.SetCustomDataByKey("vd:skeleton", str(spath))
    for mp, pts, nrm in computed:
        write_pose_variant(stage, mp, variant, pts.astype(np.float32), normals=nrm,
                           variant_set=variant_set)
    return WrittenPose(str(anim_path), list(meshes))
