"""Skeletons for posing, on top of UsdSkel.

What UsdSkel computes is computed by UsdSkel here:

* topology (parents, order) by ``UsdSkel.Topology``;
* skeleton-space transforms of a pose by ``UsdSkel.ConcatJointTransforms``, rest transforms
  derived from a bind pose by ``UsdSkel.ComputeJointLocalTransforms``;
* animation values by ``UsdSkel.DecomposeTransforms`` (writing) and ``UsdSkel.AnimQuery`` +
  ``UsdSkel.AnimMapper`` (reading);
* bindings by ``UsdSkel.BindingAPI`` and ``UsdSkel.SkinningQuery`` (joint influences, the
  ``skel:joints`` order mapping, geomBindTransform, skinning method);
* skinned points by ``UsdSkel.SkinningQuery.ComputeSkinnedPoints`` on a stage
  (:func:`skin_mesh`, what pose variants hold; :class:`PointSkinner` / :func:`pose_points`
  for arrays, through a private in-memory stage); skinned normals by ``UsdSkel.SkinNormals``.

The one numpy kinematics kept is :meth:`Skeleton.world_transforms` (vectorised over batches
and depth levels), which the IK (:mod:`vdusd.authoring.posing.ik`) and Algorithm 3.1
(:mod:`vdusd.authoring.posing.view_pose`) evaluate many times per solve; it is tested equal to
``UsdSkel.ConcatJointTransforms``.

Conventions (UsdSkel's):

* Joints are named by UsdSkel paths ("Hips/Spine/Chest"); a joint's parent is the joint whose
  path is its parent path, or none (-1, a root). Parents always come before their children.
* Matrices are USD row-vector matrices, numpy shape (4, 4): ``p_parent = p_local @ M[:3, :3] +
  M[3, :3]``. A joint's *local* transform maps its frame to its parent's; its *world* transform
  (UsdSkel's skeleton-space transform) maps its frame to the Skeleton prim's frame:
  ``world[j] = local[j] @ world[parent[j]]``.
* ``bind_world`` holds UsdSkel's ``bindTransforms``; the skinning transform of a joint is
  ``inverse(bind_world[j]) @ world[j]``.
* Rotations are scipy ``Rotation`` objects, or quaternions in scipy's scalar-last order
  ``(x, y, z, w)`` (also the memory order of ``Vt.QuatfArray``), or 3×3 rotation matrices in
  scipy's *column-vector* convention (``Rotation.as_matrix()``); the row-vector 3×3 block of a
  USD matrix is the transpose of the latter.

Float32 round-off (``AFFINE_TOLERANCE``): a joint transform must be affine, last column
(0, 0, 0, 1). DCCs that compute in float32 (Blender) write ``restTransforms`` whose m[3][3] is
1 ± 1.2e-7. UsdSkel never reads that column: ``UsdSkelDecomposeTransform`` factors only the
upper 3×3 and the translation row (``GfMatrix4d::Factor``), and skinning applies joint
transforms with ``TransformAffine``. vdusd accepts a last column within ``AFFINE_TOLERANCE`` =
1e-5 of (0, 0, 0, 1) — about 80 float32 ulps at 1, far above round-off and far below any
intended projective term — and sets it to exactly (0, 0, 0, 1), which is the transform UsdSkel
applies. A larger deviation is refused (UsdSkel would silently drop it), naming the layer that
authors the attribute, the attribute, the joint and the value. A bind transform is refused as
not invertible when ``|det(A)| <= SINGULAR_TOLERANCE · ‖a0‖ ‖a1‖ ‖a2‖`` for its 3×3 part A with
rows a_i (``GfMatrix4d::Factor``'s 1e-10 singularity threshold, made scale-free so centimetre
and metre rigs are judged alike).

Units are the stage's (the demo figure uses metres-ish units, about 1.8 tall, Y up).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt
from scipy.spatial.transform import Rotation

from vdusd.errors import VdError

__all__ = [
    "AFFINE_TOLERANCE",
    "SINGULAR_TOLERANCE",
    "PointSkinner",
    "Skeleton",
    "SkinBinding",
    "SkinnedMesh",
    "compose_transforms",
    "define_skeleton",
    "define_skinned_mesh",
    "parents_from_joint_paths",
    "pose_from_rotations",
    "pose_points",
    "read_skel_animation",
    "read_skeleton",
    "read_skin_binding",
    "skin_mesh",
    "skinning_transforms",
    "world_transforms",
    "write_skel_animation",
]

AFFINE_TOLERANCE = 1e-5
SINGULAR_TOLERANCE = 1e-10
_AFFINE_COLUMN = np.array([0.0, 0.0, 0.0, 1.0])


# ----------------------------------------------------------------------------------------------
# Naming files in errors
# ----------------------------------------------------------------------------------------------


def _layer_file(layer: Sdf.Layer) -> str:
    """A layer as an error names it: its file, or for an in-memory layer its display name."""
    if layer.anonymous:
        name = layer.GetDisplayName()
        return f"in-memory layer {name!r}" if name else "an in-memory layer"
    return layer.realPath or layer.identifier


def _stage_file(stage: Usd.Stage) -> str:
    return _layer_file(stage.GetRootLayer())


def _authoring_file(attr: Usd.Attribute, time: Usd.TimeCode) -> str:
    """The file of the strongest layer that authors a value of `attr` (the stage's root layer
    when none does)."""
    if attr:
        for spec in attr.GetPropertyStack(time):
            if spec.HasDefaultValue() or spec.layer.GetNumTimeSamplesForPath(spec.path):
                return _layer_file(spec.layer)
    return _stage_file(attr.GetStage()) if attr else "?"


def _fmt_matrix(m: np.ndarray) -> str:
    rows = ", ".join("(" + ", ".join(f"{v:.9g}" for v in row) + ")" for row in np.asarray(m))
    return f"({rows})"


def _as_time(time: Usd.TimeCode | float | None) -> Usd.TimeCode:
    return Usd.TimeCode.Default() if time is None else Usd.TimeCode(time)


# ----------------------------------------------------------------------------------------------
# Topology
# ----------------------------------------------------------------------------------------------


def _valid_joint_path(path: str) -> bool:
    if not path or path.startswith("/"):
        return False
    if not Sdf.Path.IsValidPathString(path):  # a result object, falsy when ill-formed
        return False
    p = Sdf.Path(path)
    return p.IsPrimPath() and not p.ContainsPrimVariantSelection()


def parents_from_joint_paths(joints: Sequence[str]) -> np.ndarray:
    """Parent index of every joint path, from ``UsdSkel.Topology`` (the joint whose path is the
    parent path, -1 when there is none). Returns int64 (J,). Raises VdError for empty, absolute
    or ill-formed paths, duplicates, or a parent listed after its child (UsdSkel requires
    parents first: ``UsdSkel.Topology.Validate``)."""
    seen: set[str] = set()
    paths = [str(j) for j in joints]
    for i, path in enumerate(paths):
        if not _valid_joint_path(path):
            raise VdError(f"joint {i} has an invalid joint path {path!r} (expected 'A/B/C')")
        if path in seen:
            raise VdError(f"joint path {path!r} appears twice (joints must be unique)")
        seen.add(path)
    topo = UsdSkel.Topology(Vt.TokenArray(paths))
    parents = np.array(topo.GetParentIndices(), dtype=np.int64)
    ok, reason = topo.Validate()
    if not ok:
        bad = int(np.flatnonzero(parents >= np.arange(len(paths)))[0])
        raise VdError(f"joint {paths[bad]!r} is listed before its parent (expected parents "
                      f"before children; UsdSkel: {reason})")
    return parents


def _levels(parents: np.ndarray) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """Joints grouped by depth (depth >= 1): ((indices, parent indices), ...) from shallow to
    deep, so FK can process one whole depth level per matmul."""
    depth = np.zeros(len(parents), dtype=np.int64)
    for i, p in enumerate(parents):
        if p >= 0:
            depth[i] = depth[p] + 1
    out = []
    for d in range(1, int(depth.max(initial=0)) + 1):
        idx = np.flatnonzero(depth == d)
        out.append((idx, parents[idx]))
    return tuple(out)


def world_transforms(
    local: np.ndarray,
    parents: np.ndarray,
    levels: tuple[tuple[np.ndarray, np.ndarray], ...] | None = None,
) -> np.ndarray:
    """Forward kinematics in numpy, for the IK: joint local transforms (..., J, 4, 4) →
    skeleton-space transforms (..., J, 4, 4), ``world[j] = local[j] @ world[parent[j]]`` (row
    vectors), as ``UsdSkel.ConcatJointTransforms`` computes them. Vectorised over leading batch
    axes and over all joints of one depth level."""
    local = np.asarray(local, dtype=np.float64)
    if local.shape[-3:] != (len(parents), 4, 4):
        raise VdError(
            f"local transforms have shape {local.shape}, expected (..., {len(parents)}, 4, 4)"
        )
    if levels is None:
        levels = _levels(np.asarray(parents))
    world = local.copy()
    for idx, par in levels:
        world[..., idx, :, :] = local[..., idx, :, :] @ world[..., par, :, :]
    return world


# ----------------------------------------------------------------------------------------------
# Transforms
# ----------------------------------------------------------------------------------------------


def _rotation_rows(rotations: Rotation | np.ndarray, count_shape: tuple[int, ...]) -> np.ndarray:
    """Row-vector 3×3 blocks (..., 3, 3) for rotations given as Rotation, xyzw quaternions
    (..., 4) or column-convention matrices (..., 3, 3)."""
    if isinstance(rotations, Rotation):
        cols = rotations.as_matrix()
    else:
        r = np.asarray(rotations, dtype=np.float64)
        if r.shape[-1:] == (4,):
            norm = np.linalg.norm(r, axis=-1)
            if not np.all(np.isfinite(r)) or np.any(norm < 1e-12):
                raise VdError("rotation quaternions must be finite and non-zero")
            cols = Rotation.from_quat(r.reshape(-1, 4)).as_matrix().reshape((*r.shape[:-1], 3, 3))
        elif r.shape[-2:] == (3, 3):
            cols = r
        else:
            raise VdError(
                f"rotations have shape {r.shape}, expected (..., 4) xyzw quaternions or "
                "(..., 3, 3) matrices"
            )
    cols = np.asarray(cols, dtype=np.float64).reshape((*count_shape, 3, 3))
    return np.swapaxes(cols, -1, -2)


def compose_transforms(
    translations: np.ndarray,
    rotations: Rotation | np.ndarray,
    scales: np.ndarray | None = None,
) -> np.ndarray:
    """Local transforms (..., 4, 4) (row-vector, float64) from translations (..., 3), rotations
    (see the module doc) and optional per-axis scales (..., 3): scale first, then rotate, then
    translate (``UsdSkel.MakeTransforms``' order ``M = S * R * T``, without its float/half
    quantisation)."""
    t = np.asarray(translations, dtype=np.float64)
    if t.shape[-1:] != (3,):
        raise VdError(f"translations have shape {t.shape}, expected (..., 3)")
    shape = t.shape[:-1]
    rows = _rotation_rows(rotations, shape)
    out = np.zeros((*shape, 4, 4))
    if scales is not None:
        s = np.broadcast_to(np.asarray(scales, dtype=np.float64), (*shape, 3))
        rows = rows * s[..., :, None]
    out[..., :3, :3] = rows
    out[..., 3, :3] = t
    out[..., 3, 3] = 1.0
    return out


def _affine_deviation(m: np.ndarray) -> np.ndarray:
    """max |last column − (0, 0, 0, 1)| of each matrix (..., 4, 4) → (...)."""
    return np.abs(m[..., :, 3] - _AFFINE_COLUMN).max(axis=-1)


def _snap_affine(m: np.ndarray) -> tuple[np.ndarray, int | None]:
    """(copy of `m` (N, 4, 4) with its last column set to (0, 0, 0, 1), index of the first
    matrix beyond ``AFFINE_TOLERANCE`` or None)."""
    dev = _affine_deviation(m)
    bad = np.flatnonzero(dev > AFFINE_TOLERANCE)
    out = np.array(m, dtype=np.float64)
    out[..., :, 3] = _AFFINE_COLUMN
    return out, (int(bad[0]) if bad.size else None)


def _singular(m: np.ndarray) -> np.ndarray:
    """Which 3×3 parts of (..., 4, 4) are not invertible (module doc: SINGULAR_TOLERANCE)."""
    a = m[..., :3, :3]
    scale = np.prod(np.linalg.norm(a, axis=-1), axis=-1)
    return ~(np.abs(np.linalg.det(a)) > SINGULAR_TOLERANCE * scale)


def _not_affine_message(what: str, joints: Sequence[str], i: int, m: np.ndarray) -> str:
    col = tuple(float(v) for v in m[:, 3])
    dev = float(_affine_deviation(m))
    return (f"{what}[{i}] (joint {joints[i]!r}) = {_fmt_matrix(m)} is not affine: its last "
            f"column {col} is {dev:.3g} off (0, 0, 0, 1) (tolerance {AFFINE_TOLERANCE:g}; "
            "float32 round-off is about 1e-7)")


def skinning_transforms(bind_world: np.ndarray, world: np.ndarray) -> np.ndarray:
    """UsdSkel skinning transforms ``inverse(bind_world[j]) @ world[j]`` (..., J, 4, 4): map a
    point bound in skeleton space at bind time to its posed skeleton-space position."""
    return np.linalg.inv(np.asarray(bind_world, dtype=np.float64)) @ np.asarray(world, np.float64)


def _vt_matrices(m: np.ndarray) -> Vt.Matrix4dArray:
    return Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(m, dtype=np.float64))


# ----------------------------------------------------------------------------------------------
# Skeleton
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint hierarchy with a rest pose and a bind pose (UsdSkel.Skeleton's data).

    joints: UsdSkel joint paths, parents before children. parents: int64 (J,), -1 for roots.
    rest_local: (J, 4, 4) float64 local rest transforms (``restTransforms``).
    bind_world: (J, 4, 4) float64 skeleton-space bind transforms (``bindTransforms``).
    Build one with :meth:`from_joints` or :func:`read_skeleton`; arrays are read-only. Last
    columns within ``AFFINE_TOLERANCE`` of (0, 0, 0, 1) are set to it exactly (module doc)."""

    joints: tuple[str, ...]
    parents: np.ndarray
    rest_local: np.ndarray
    bind_world: np.ndarray
    _levels: tuple = field(init=False, repr=False)
    _index: dict = field(init=False, repr=False)
    _topology: UsdSkel.Topology = field(init=False, repr=False)

    def __post_init__(self) -> None:
        joints = tuple(str(j) for j in self.joints)
        j = len(joints)
        if j == 0:
            raise VdError("skeleton has no joints (expected at least one)")
        parents = parents_from_joint_paths(joints)
        given = np.asarray(self.parents, dtype=np.int64).reshape(-1)
        if given.shape != parents.shape or np.any(given != parents):
            raise VdError("skeleton parents do not match the joint paths")
        rest = np.array(self.rest_local, dtype=np.float64)
        bind = np.array(self.bind_world, dtype=np.float64)
        for name, arr in (("restTransforms", rest), ("bindTransforms", bind)):
            if arr.shape != (j, 4, 4):
                raise VdError(f"{name} have shape {arr.shape}, expected ({j}, 4, 4)")
            if not np.all(np.isfinite(arr)):
                bad = int(np.flatnonzero(~np.isfinite(arr).all(axis=(1, 2)))[0])
                raise VdError(f"{name}[{bad}] (joint {joints[bad]!r}) contains NaN or "
                              "infinite values")
        rest, bad = _snap_affine(rest)
        if bad is not None:
            raise VdError(_not_affine_message("restTransforms", joints, bad, self.rest_local[bad]))
        bind, bad = _snap_affine(bind)
        if bad is not None:
            raise VdError(_not_affine_message("bindTransforms", joints, bad, self.bind_world[bad]))
        singular = np.flatnonzero(_singular(bind))
        if singular.size:
            b = int(singular[0])
            raise VdError(f"bindTransforms[{b}] (joint {joints[b]!r}) = {_fmt_matrix(bind[b])} "
                          "is not invertible (expected an invertible bind transform)")
        for arr in (parents, rest, bind):
            arr.setflags(write=False)
        object.__setattr__(self, "joints", joints)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "rest_local", rest)
        object.__setattr__(self, "bind_world", bind)
        object.__setattr__(self, "_levels", _levels(parents))
        object.__setattr__(self, "_topology", UsdSkel.Topology(Vt.TokenArray(list(joints))))
        index: dict[str, int] = {}
        names = [p.rsplit("/", 1)[-1] for p in joints]
        for i, (p, n) in enumerate(zip(joints, names, strict=True)):
            index[p] = i
            if names.count(n) == 1:
                index.setdefault(n, i)
        object.__setattr__(self, "_index", index)

    @classmethod
    def from_joints(
        cls,
        joints: Sequence[str],
        rest_local: np.ndarray,
        bind_world: np.ndarray | None = None,
    ) -> Skeleton:
        """Skeleton from joint paths and rest local transforms; the bind pose defaults to the
        rest pose's skeleton-space transforms (of the rest pose made exactly affine)."""
        parents = parents_from_joint_paths(joints)
        rest = np.asarray(rest_local, dtype=np.float64)
        if bind_world is None and rest.shape == (len(parents), 4, 4):
            snapped, bad = _snap_affine(rest)
            if bad is None:
                rest = snapped
        if bind_world is None:
            bind_world = world_transforms(rest, parents)
        return cls(tuple(joints), parents, rest, np.asarray(bind_world, dtype=np.float64))

    # -- topology -------------------------------------------------------------------------------
    @property
    def num_joints(self) -> int:
        """Number of joints J."""
        return len(self.joints)

    @property
    def names(self) -> tuple[str, ...]:
        """Joint names (last path component)."""
        return tuple(p.rsplit("/", 1)[-1] for p in self.joints)

    @property
    def topology(self) -> UsdSkel.Topology:
        """The joints' ``UsdSkel.Topology``."""
        return self._topology

    def index(self, joint: str | int) -> int:
        """Index of a joint given by full path, by unique name, or by index."""
        if isinstance(joint, int | np.integer):
            if not 0 <= int(joint) < self.num_joints:
                raise VdError(f"joint index {joint} out of range 0..{self.num_joints - 1}")
            return int(joint)
        try:
            return self._index[str(joint)]
        except KeyError:
            raise VdError(
                f"no joint {joint!r} in skeleton (expected a path or unique name of "
                f"{', '.join(self.names)})"
            ) from None

    def children(self, joint: str | int) -> np.ndarray:
        """Indices of the direct children of a joint."""
        return np.flatnonzero(self.parents == self.index(joint))

    def chain(self, base: str | int, end: str | int) -> np.ndarray:
        """Joint indices from `base` down to the end-effector `end` inclusive (base first).
        Raises VdError when `base` is not `end` or one of its ancestors."""
        b, e = self.index(base), self.index(end)
        out = [e]
        while out[-1] != b:
            p = int(self.parents[out[-1]])
            if p < 0:
                raise VdError(
                    f"joint {self.joints[b]!r} is not an ancestor of {self.joints[e]!r}"
                )
            out.append(p)
        return np.array(out[::-1], dtype=np.int64)

    def depths(self) -> np.ndarray:
        """Depth of every joint (0 for roots)."""
        d = np.zeros(self.num_joints, dtype=np.int64)
        for idx, par in self._levels:
            d[idx] = d[par] + 1
        return d

    # -- kinematics -----------------------------------------------------------------------------
    def _check_local(self, local: np.ndarray) -> np.ndarray:
        local = np.asarray(local, dtype=np.float64)
        if local.shape[-3:] != (self.num_joints, 4, 4):
            raise VdError(f"local transforms have shape {local.shape}, "
                          f"expected (..., {self.num_joints}, 4, 4)")
        return local

    def world_transforms(self, local: np.ndarray | None = None) -> np.ndarray:
        """Skeleton-space transforms (..., J, 4, 4) for local transforms (..., J, 4, 4) (the rest
        pose when omitted), in numpy (the IK's forward kinematics; equal to
        :meth:`skel_transforms`)."""
        return world_transforms(self.rest_local if local is None else local, self.parents,
                                self._levels)

    def skel_transforms(self, local: np.ndarray | None = None) -> np.ndarray:
        """Skeleton-space transforms (..., J, 4, 4) for local transforms (..., J, 4, 4) (the rest
        pose when omitted), computed by ``UsdSkel.ConcatJointTransforms``."""
        local = self._check_local(self.rest_local if local is None else local)
        flat = local.reshape(-1, self.num_joints, 4, 4)
        out = np.empty_like(flat)
        for i, pose in enumerate(flat):
            out[i] = np.asarray(UsdSkel.ConcatJointTransforms(self._topology,
                                                              _vt_matrices(pose)))
        return out.reshape(local.shape)

    def local_transforms(self, world: np.ndarray) -> np.ndarray:
        """Inverse FK: local transforms (..., J, 4, 4) from skeleton-space transforms,
        ``local[j] = world[j] @ inverse(world[parent[j]])`` (roots: local = world)."""
        world = np.asarray(world, dtype=np.float64)
        if world.shape[-3:] != (self.num_joints, 4, 4):
            raise VdError(f"world transforms have shape {world.shape}, "
                          f"expected (..., {self.num_joints}, 4, 4)")
        local = world.copy()
        has = self.parents >= 0
        local[..., has, :, :] = world[..., has, :, :] @ np.linalg.inv(
            world[..., self.parents[has], :, :])
        return local

    def rest_world(self) -> np.ndarray:
        """Skeleton-space transforms of the rest pose (J, 4, 4)."""
        return self.world_transforms(self.rest_local)

    def joint_positions(self, local: np.ndarray | None = None) -> np.ndarray:
        """Skeleton-space joint origins (..., J, 3) for local transforms (default: rest)."""
        return self.world_transforms(local)[..., 3, :3]

    def bone_lengths(self, local: np.ndarray | None = None) -> np.ndarray:
        """Distance of every joint from its parent (J,), 0 for roots, in skeleton-space units
        for the given local transforms (default: rest pose)."""
        pos = self.joint_positions(local)
        par = np.where(self.parents >= 0, self.parents, np.arange(self.num_joints))
        return np.linalg.norm(pos - pos[..., par, :], axis=-1)

    def skinning_transforms(self, local: np.ndarray) -> np.ndarray:
        """UsdSkel skinning transforms ``inverse(bind) @ world`` (..., J, 4, 4) for local
        transforms (..., J, 4, 4), the skeleton-space transforms from
        ``UsdSkel.ConcatJointTransforms``."""
        return skinning_transforms(self.bind_world, self.skel_transforms(local))


def pose_from_rotations(
    skeleton: Skeleton,
    rotations: Mapping[str | int, Rotation | np.ndarray],
    *,
    root_translation: np.ndarray | None = None,
    base: np.ndarray | None = None,
) -> np.ndarray:
    """Local transforms (J, 4, 4): the `base` pose (default: rest) with each named joint's
    rotation pre-multiplied by the given rotation, i.e. the joint turns about its own origin
    in its own (base-pose) frame; `root_translation` (3,) replaces the translation of every
    root joint when given (in the parent / skeleton frame)."""
    out = np.array(skeleton.rest_local if base is None else base, dtype=np.float64)
    if out.shape != (skeleton.num_joints, 4, 4):
        raise VdError(f"base pose has shape {out.shape}, expected ({skeleton.num_joints}, 4, 4)")
    for joint, rot in rotations.items():
        i = skeleton.index(joint)
        r = np.eye(4)
        r[:3, :3] = _rotation_rows(rot, ())
        out[i] = r @ out[i]
    if root_translation is not None:
        out[skeleton.parents < 0, 3, :3] = np.asarray(root_translation, dtype=np.float64)
    return out


# ----------------------------------------------------------------------------------------------
# Skinning arrays: UsdSkel.SkinningQuery on a private stage
# ----------------------------------------------------------------------------------------------


def _check_influences(
    joint_indices: np.ndarray, joint_weights: np.ndarray, num_points: int, num_joints: int
) -> tuple[np.ndarray, np.ndarray]:
    idx = np.asarray(joint_indices)
    w = np.asarray(joint_weights)
    if idx.ndim == 1:
        idx = idx[None, :]
    if w.ndim == 1:
        w = w[None, :]
    if idx.ndim != 2 or idx.shape != w.shape:
        raise VdError(
            f"joint indices {idx.shape} and weights {w.shape} must both be (N, k) or (k,)"
        )
    if idx.shape[0] not in (1, num_points):
        raise VdError(
            f"influences are given for {idx.shape[0]} points, expected 1 (constant) or {num_points}"
        )
    if not np.issubdtype(idx.dtype, np.integer):
        raise VdError(f"joint indices have dtype {idx.dtype}, expected integers")
    if idx.size and (idx.min() < 0 or idx.max() >= num_joints):
        raise VdError(
            f"joint index {int(idx.min()) if idx.min() < 0 else int(idx.max())} out of range "
            f"0..{num_joints - 1}"
        )
    if not np.all(np.isfinite(w)):
        raise VdError("joint weights contain NaN or infinite values")
    return idx, w


class PointSkinner:
    """UsdSkel's skinning of fixed points and influences into many poses, prepared once.

    The skeleton (joints, rest and bind transforms), the points (N, 3) in the mesh's bind space,
    the influences (N, k) or constant (k,) (weights used as given) and the geomBindTransform are
    written once into a private in-memory stage (a SkelRoot with the Skeleton and a bound
    UsdGeom.Points); :meth:`skin` then runs its ``UsdSkel.SkinningQuery.ComputeSkinnedPoints``
    per pose — the influences never cross back into Python. ``skinning_method`` is UsdSkel's
    ``skel:skinningMethod`` ("classicLinear" or "dualQuaternion")."""

    def __init__(
        self,
        skeleton: Skeleton,
        points: np.ndarray,
        joint_indices: np.ndarray,
        joint_weights: np.ndarray,
        geom_bind: np.ndarray | None = None,
        skinning_method: str = "classicLinear",
    ) -> None:
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
            raise VdError(f"points have shape {pts.shape}, expected finite (N, 3)")
        n = len(pts)
        idx, w = _check_influences(joint_indices, joint_weights, n, skeleton.num_joints)
        g = np.eye(4) if geom_bind is None else np.asarray(geom_bind, dtype=np.float64)
        if g.shape != (4, 4):
            raise VdError(f"geomBindTransform has shape {g.shape}, expected (4, 4)")
        self.skeleton = skeleton
        self.num_points = n
        stage = Usd.Stage.CreateInMemory("vdusd-skinning.usda")
        UsdSkel.Root.Define(stage, "/R")
        skel = define_skeleton(stage, "/R/Skel", skeleton)
        geom = UsdGeom.Points.Define(stage, "/R/P")
        self._points_attr = geom.CreatePointsAttr()
        self._points_attr.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(pts, np.float32)))
        api = UsdSkel.BindingAPI.Apply(geom.GetPrim())
        api.CreateSkeletonRel().SetTargets([skel.GetPath()])
        constant = idx.shape[0] == 1 and n != 1
        api.CreateJointIndicesPrimvar(constant, idx.shape[1]).Set(
            Vt.IntArray.FromNumpy(np.ascontiguousarray(idx.reshape(-1), dtype=np.int32)))
        api.CreateJointWeightsPrimvar(constant, idx.shape[1]).Set(
            Vt.FloatArray.FromNumpy(np.ascontiguousarray(w.reshape(-1), dtype=np.float32)))
        api.CreateGeomBindTransformAttr().Set(Gf.Matrix4d(g.tolist()))
        api.CreateSkinningMethodAttr().Set(skinning_method)
        self._cache = UsdSkel.Cache()
        self._cache.Populate(UsdSkel.Root(stage.GetPrimAtPath("/R")), Usd.PrimDefaultPredicate)
        self._query = self._cache.GetSkinningQuery(geom.GetPrim())
        if not self._query or not self._query.HasJointInfluences():
            raise VdError("UsdSkel does not accept these joint influences")
        self._stage = stage

    def skin(self, local_transforms: np.ndarray) -> np.ndarray:
        """Skinned points, float32, in skeleton space, for one pose (J, 4, 4) → (N, 3) or a
        stack (..., J, 4, 4) → (..., N, 3); skinning transforms from
        :meth:`Skeleton.skinning_transforms`."""
        skin = self.skeleton.skinning_transforms(local_transforms)
        flat = skin.reshape(-1, self.skeleton.num_joints, 4, 4)
        out = np.empty((len(flat), self.num_points, 3), dtype=np.float32)
        t = Usd.TimeCode.Default()
        for i, xf in enumerate(flat):
            vt_pts = self._points_attr.Get(t)  # shares the stored array until written
            if not self._query.ComputeSkinnedPoints(_vt_matrices(xf), vt_pts, t):
                raise VdError(f"UsdSkel cannot skin {self.num_points} points with these "
                              "influences")
            out[i] = np.asarray(vt_pts)
        return out.reshape((*skin.shape[:-3], self.num_points, 3))


def pose_points(
    skeleton: Skeleton,
    points: np.ndarray,
    joint_indices: np.ndarray,
    joint_weights: np.ndarray,
    local_transforms: np.ndarray,
    geom_bind: np.ndarray | None = None,
) -> np.ndarray:
    """UsdSkel's linear blend skinning ("classicLinear", :class:`PointSkinner`) of points
    (N, 3) in the mesh's bind space with influences (N, k) or constant (k,) (weights used as
    given) into one pose (J, 4, 4) → (N, 3), or a stack of poses (P, J, 4, 4) → (P, N, 3):
    ``sum_k w_k * (p @ geomBind) @ skin[idx_k]``, float32, skeleton space (equal to the mesh's
    space when mesh and Skeleton prim share a frame, as :func:`define_skinned_mesh` writes
    them)."""
    return PointSkinner(skeleton, points, joint_indices, joint_weights,
                        geom_bind).skin(local_transforms)


# ----------------------------------------------------------------------------------------------
# USD I/O: skeleton
# ----------------------------------------------------------------------------------------------


def define_skeleton(stage: Usd.Stage, path: str | Sdf.Path, skeleton: Skeleton) -> UsdSkel.Skeleton:
    """Define (or overwrite the values of) a UsdSkel.Skeleton prim at `path` with the skeleton's
    joints, jointNames, restTransforms and bindTransforms."""
    skel = UsdSkel.Skeleton.Define(stage, Sdf.Path(str(path)))
    if not skel:
        raise VdError("cannot define a Skeleton here", file=_stage_file(stage), prim=str(path))
    skel.CreateJointsAttr().Set(Vt.TokenArray(list(skeleton.joints)))
    skel.CreateJointNamesAttr().Set(Vt.TokenArray(list(skeleton.names)))
    skel.CreateRestTransformsAttr().Set(_vt_matrices(skeleton.rest_local))
    skel.CreateBindTransformsAttr().Set(_vt_matrices(skeleton.bind_world))
    return skel


def _read_transforms(attr: Usd.Attribute, t: Usd.TimeCode, joints: Sequence[str],
                     prim: str) -> np.ndarray | None:
    """An authored matrix4d[] joint attribute as (J, 4, 4) float64, affine (module doc), or
    None when it holds no value. VdError (authoring layer, prim, attribute, joint, value) for a
    wrong count, NaN or a non-affine matrix."""
    name = attr.GetName()
    value = attr.Get(t) if attr else None
    if value is None or len(value) == 0:
        return None
    n = len(joints)
    file = _authoring_file(attr, t)
    if len(value) != n:
        raise VdError(f"{name} has {len(value)} entries, expected {n} (one per joint of "
                      "'joints')", file=file, prim=prim)
    raw = np.array(value, dtype=np.float64).reshape(n, 4, 4)
    finite = np.isfinite(raw).all(axis=(1, 2))
    if not finite.all():
        bad = int(np.flatnonzero(~finite)[0])
        raise VdError(f"{name}[{bad}] (joint {joints[bad]!r}) = {_fmt_matrix(raw[bad])} "
                      "contains NaN or infinite values", file=file, prim=prim)
    out, bad = _snap_affine(raw)
    if bad is not None:
        raise VdError(_not_affine_message(name, joints, bad, raw[bad]), file=file, prim=prim)
    return out


def read_skeleton(
    stage: Usd.Stage, skel_path: str | Sdf.Path, time: Usd.TimeCode | float | None = None
) -> Skeleton:
    """Read a UsdSkel.Skeleton prim into a :class:`Skeleton`. bindTransforms are required;
    missing restTransforms are derived from the bind pose (``UsdSkel.ComputeJointLocalTransforms``).
    Float32 round-off in the transforms' last column is tolerated (module doc). Raises VdError
    naming the layer that authors the attribute, the prim, the attribute, the joint and the
    value for a missing/wrong-type prim, invalid joint topology, wrong array sizes, NaNs,
    non-affine transforms or a non-invertible bind transform."""
    sp = str(skel_path)
    prim = stage.GetPrimAtPath(Sdf.Path(sp))
    if not prim or not prim.IsValid():
        raise VdError("no prim here (expected a UsdSkel Skeleton)", file=_stage_file(stage),
                      prim=sp)
    if not prim.IsA(UsdSkel.Skeleton):
        raise VdError(f"prim is a {prim.GetTypeName() or 'typeless prim'}, expected Skeleton",
                      file=_stage_file(stage), prim=sp)
    t = _as_time(time)
    skel = UsdSkel.Skeleton(prim)
    joints_attr = skel.GetJointsAttr()
    joints = [str(j) for j in (joints_attr.Get(t) or [])]
    if not joints:
        raise VdError("skeleton has no joints (expected a non-empty 'joints' token array)",
                      file=_authoring_file(joints_attr, t), prim=sp)
    try:
        parents = parents_from_joint_paths(joints)
    except VdError as exc:
        raise VdError(f"joints: {exc}", file=_authoring_file(joints_attr, t), prim=sp) from None
    bind_attr = skel.GetBindTransformsAttr()
    bind = _read_transforms(bind_attr, t, joints, sp)
    if bind is None:
        raise VdError(f"bindTransforms has no entries, expected {len(joints)} (one per joint)",
                      file=_authoring_file(bind_attr, t), prim=sp)
    singular = np.flatnonzero(_singular(bind))
    if singular.size:
        b = int(singular[0])
        raw = np.array(bind_attr.Get(t)[b], dtype=np.float64)
        raise VdError(f"bindTransforms[{b}] (joint {joints[b]!r}) = {_fmt_matrix(raw)} is not "
                      "invertible (expected an invertible bind transform: UsdSkel skins with "
                      "its inverse)", file=_authoring_file(bind_attr, t), prim=sp)
    rest = _read_transforms(skel.GetRestTransformsAttr(), t, joints, sp)
    if rest is None:
        topo = UsdSkel.Topology(Vt.TokenArray(joints))
        rest = np.array(UsdSkel.ComputeJointLocalTransforms(
            topo, _vt_matrices(bind), _vt_matrices(np.linalg.inv(bind))), dtype=np.float64)
        rest[:, :, 3] = _AFFINE_COLUMN
    try:
        return Skeleton(tuple(joints), parents, rest, bind)
    except VdError as exc:
        raise VdError(str(exc), file=_stage_file(stage), prim=sp) from None


# ----------------------------------------------------------------------------------------------
# USD I/O: bindings and skinning through UsdSkel.SkinningQuery
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SkinBinding:
    """Skin influences of a bound mesh, in the bound Skeleton's joint order.

    joint_indices/joint_weights: (N, k) for "vertex" interpolation, (1, k) for "constant";
    geom_bind: (4, 4) geomBindTransform (identity when not authored)."""

    mesh_path: str
    skeleton_path: str
    joint_indices: np.ndarray
    joint_weights: np.ndarray
    interpolation: str
    element_size: int
    geom_bind: np.ndarray
    skinning_method: str = "classicLinear"

    def expanded(self, num_points: int) -> tuple[np.ndarray, np.ndarray]:
        """(N, k) indices and weights, constant influences repeated for every point."""
        if self.joint_indices.shape[0] == num_points:
            return self.joint_indices, self.joint_weights
        return (np.repeat(self.joint_indices, num_points, axis=0),
                np.repeat(self.joint_weights, num_points, axis=0))


def _bound_prim(stage: Usd.Stage, mesh_path: str) -> tuple[Usd.Prim, UsdSkel.Skeleton,
                                                           UsdSkel.Root]:
    """The point-based prim at `mesh_path`, its bound Skeleton and its SkelRoot, or VdError."""
    file = _stage_file(stage)
    prim = stage.GetPrimAtPath(Sdf.Path(mesh_path))
    if not prim or not prim.IsValid():
        raise VdError("no prim here (expected a skinned mesh)", file=file, prim=mesh_path)
    if not prim.IsA(UsdGeom.PointBased):
        raise VdError(f"prim is a {prim.GetTypeName() or 'typeless prim'}, expected a mesh",
                      file=file, prim=mesh_path)
    skel = UsdSkel.BindingAPI(prim).GetInheritedSkeleton()
    if not skel:
        raise VdError("mesh is not bound to a skeleton (expected skel:skeleton on it or an "
                      "ancestor)", file=file, prim=mesh_path)
    root = UsdSkel.Root.Find(prim)
    if not root:
        raise VdError(f"mesh is bound to {skel.GetPath()} but is not under a SkelRoot, so "
                      "UsdSkel does not skin it (expected a SkelRoot ancestor)", file=file,
                      prim=mesh_path)
    return prim, skel, root


def _skinning_query(root: UsdSkel.Root, prim: Usd.Prim, cache: UsdSkel.Cache | None
                    ) -> tuple[UsdSkel.Cache, UsdSkel.SkinningQuery]:
    cache = cache or UsdSkel.Cache()
    cache.Populate(root, Usd.PrimDefaultPredicate)
    return cache, cache.GetSkinningQuery(prim)


def read_skin_binding(
    stage: Usd.Stage, mesh_path: str | Sdf.Path, time: Usd.TimeCode | float | None = None,
    *, cache: UsdSkel.Cache | None = None,
) -> SkinBinding:
    """The UsdSkel binding of a point-based prim under a SkelRoot, resolved by
    ``UsdSkel.BindingAPI`` (inherited ``skel:skeleton``) and ``UsdSkel.SkinningQuery``
    (``primvars:skel:jointIndices``/``jointWeights``, constant or vertex with elementSize k, the
    ``skel:joints`` order mapped to the Skeleton's by the query's ``AnimMapper``,
    geomBindTransform, skinningMethod); indices are returned in the Skeleton's joint order.
    Raises VdError naming the authoring layer, the mesh, the attribute and the value on
    missing or inconsistent data: sizes, interpolation, joint indices outside ``skel:joints``
    or the Skeleton's joints, ``skel:joints`` entries the Skeleton lacks, negative weights."""
    mp = str(mesh_path)
    prim, skel, root = _bound_prim(stage, mp)
    t = _as_time(time)
    skeleton = read_skeleton(stage, skel.GetPath(), time)
    api = UsdSkel.BindingAPI(prim)
    ipv = api.GetJointIndicesPrimvar()
    wpv = api.GetJointWeightsPrimvar()
    if not ipv or not ipv.HasAuthoredValue() or not wpv or not wpv.HasAuthoredValue():
        raise VdError("mesh has no primvars:skel:jointIndices / jointWeights",
                      file=_stage_file(stage), prim=mp)
    ifile = _authoring_file(ipv.GetAttr(), t)
    k = ipv.GetElementSize()
    if wpv.GetElementSize() != k or k < 1:
        raise VdError(f"primvars:skel:jointIndices elementSize {k} != jointWeights elementSize "
                      f"{wpv.GetElementSize()}", file=ifile, prim=mp)
    interp = ipv.GetInterpolation()
    if wpv.GetInterpolation() != interp or interp not in ("constant", "vertex"):
        raise VdError(f"skin primvar interpolation {interp!r}/{wpv.GetInterpolation()!r}, "
                      "expected both 'constant' or both 'vertex'", file=ifile, prim=mp)
    n_idx, n_w = len(ipv.Get(t) or []), len(wpv.Get(t) or [])
    if n_idx != n_w or n_idx % k:
        raise VdError(f"primvars:skel:jointIndices has {n_idx} and jointWeights {n_w} values, "
                      f"expected equal multiples of elementSize {k}", file=ifile, prim=mp)
    points = UsdGeom.PointBased(prim).GetPointsAttr().Get(t)
    npts = 0 if points is None else len(points)
    if interp == "constant" and n_idx != k:
        raise VdError(f"constant skin primvars hold {n_idx // k} elements, expected 1",
                      file=ifile, prim=mp)
    if interp == "vertex" and n_idx != npts * k:
        raise VdError(f"skin primvars hold {n_idx // k} elements for {npts} points",
                      file=ifile, prim=mp)
    joints_attr = api.GetJointsAttr()
    local_joints = joints_attr.Get(t) if joints_attr and joints_attr.HasAuthoredValue() else None
    if local_joints is not None:
        lookup = set(skeleton.joints)
        missing = [str(j) for j in local_joints if str(j) not in lookup]
        if missing:
            raise VdError(f"skel:joints names {missing[0]!r}, not a joint of {skel.GetPath()} "
                          f"({skeleton.num_joints} joints)",
                          file=_authoring_file(joints_attr, t), prim=mp)
    n_local = skeleton.num_joints if local_joints is None else len(local_joints)
    cache, query = _skinning_query(root, prim, cache)
    if not query or not query.HasJointInfluences():
        raise VdError("UsdSkel finds no joint influences on this mesh", file=ifile, prim=mp)
    vt_idx, vt_w = query.ComputeJointInfluences(t)
    ok, reason = UsdSkel.BindingAPI.ValidateJointIndices(vt_idx, n_local)
    if not ok:
        idx_np = np.asarray(vt_idx)
        against = (f"skel:joints ({n_local} entries)" if local_joints is not None
                   else f"the {n_local} joints of {skel.GetPath()}")
        raise VdError(f"primvars:skel:jointIndices holds {int(idx_np.max())} / "
                      f"{int(idx_np.min())}: out of range 0..{n_local - 1} of {against} "
                      f"(UsdSkel: {reason})", file=ifile, prim=mp)
    idx_np = np.array(vt_idx, dtype=np.int64).reshape(-1, k)
    w_np = np.array(vt_w, dtype=np.float64).reshape(-1, k)
    mapper = query.GetJointMapper()
    if mapper is not None and not mapper.IsIdentity():
        # the query maps skeleton order -> binding order; invert it for the indices
        to_skel = np.array(mapper.Remap(Vt.IntArray(list(range(skeleton.num_joints))),
                                        Vt.IntArray([-1] * n_local)), dtype=np.int64)
        idx_np = to_skel[idx_np]
    if not np.all(np.isfinite(w_np)) or np.any(w_np < 0):
        bad = float(w_np[~(np.isfinite(w_np) & (w_np >= 0))][0])
        raise VdError(f"primvars:skel:jointWeights holds {bad}, expected finite non-negative "
                      "weights", file=_authoring_file(wpv.GetAttr(), t), prim=mp)
    geom_bind = np.array(query.GetGeomBindTransform(t), dtype=np.float64)
    return SkinBinding(mp, str(skel.GetPath()), idx_np.astype(np.int32),
                       w_np.astype(np.float32), interp, int(k), geom_bind,
                       str(query.GetSkinningMethod()))


@dataclass(frozen=True)
class SkinnedMesh:
    """A mesh skinned into a pose by UsdSkel (:func:`skin_mesh`), in the mesh's local space.

    points: (N, 3) float32. normals: unit normals, (N, 3) for vertex/varying or (F, 3) for
    faceVarying normals (one per face corner), float32; None when none were given or their
    interpolation cannot follow the skin (constant, uniform)."""

    mesh_path: str
    skeleton_path: str
    points: np.ndarray
    normals: np.ndarray | None
    normals_interpolation: str | None


def skin_mesh(
    stage: Usd.Stage,
    mesh_path: str | Sdf.Path,
    local: np.ndarray,
    *,
    points: np.ndarray | None = None,
    normals: np.ndarray | None = None,
    skeleton_path: str | Sdf.Path | None = None,
    time: Usd.TimeCode | float | None = None,
    cache: UsdSkel.Cache | None = None,
    normals_interpolation: str | None = None,
) -> SkinnedMesh:
    """What UsdSkel shows for a bound mesh when its Skeleton takes the pose `local` (J, 4, 4)
    (local joint transforms in the Skeleton's joint order).

    Skeleton-space transforms by ``UsdSkel.ConcatJointTransforms`` of the Skeleton's topology,
    skinning transforms ``inverse(bind) · world`` with the query's bind transforms, points
    skinned by ``UsdSkel.SkinningQuery.ComputeSkinnedPoints`` (the mesh's influences,
    ``skel:joints`` mapping, geomBindTransform and skinningMethod) and moved from skeleton space
    into the mesh's local space (Skeleton local-to-world · inverse mesh local-to-world, as
    ``UsdSkel.BakeSkinning`` writes them). `points` default to the mesh's composed points at
    `time`. `normals` (the mesh's, with its authored interpolation: vertex/varying per point,
    faceVarying per face corner) are skinned by ``UsdSkel.SkinNormals`` with the inverse
    transpose of the skinning transforms, as ``UsdSkel.BakeSkinning`` does
    (`normals_interpolation` overrides the mesh's ``normals`` interpolation, e.g. for
    ``primvars:normals``). `skeleton_path`,
    when given, must be the Skeleton the mesh is bound to. Raises VdError on a bad binding
    (:func:`read_skin_binding`) or a pose of the wrong shape."""
    mp = str(mesh_path)
    t = _as_time(time)
    binding = read_skin_binding(stage, mp, time, cache=cache)
    file = _stage_file(stage)
    if skeleton_path is not None and binding.skeleton_path != str(skeleton_path):
        raise VdError(f"mesh is bound to {binding.skeleton_path}, not {skeleton_path}",
                      file=file, prim=mp)
    prim, skel, root = _bound_prim(stage, mp)
    cache, skin_q = _skinning_query(root, prim, cache)
    skel_q = cache.GetSkelQuery(skel)
    n_joints = len(skel_q.GetJointOrder())
    L = np.asarray(local, dtype=np.float64)
    if L.shape != (n_joints, 4, 4) or not np.all(np.isfinite(L)):
        raise VdError(f"pose has shape {L.shape}, expected finite ({n_joints}, 4, 4) for the "
                      f"joints of {skel.GetPath()}", file=file, prim=mp)
    world = np.asarray(UsdSkel.ConcatJointTransforms(skel_q.GetTopology(), _vt_matrices(L)))
    bind = np.asarray(skel_q.GetJointWorldBindTransforms(), dtype=np.float64)
    skin = skinning_transforms(bind, world)
    if points is None:
        points = UsdGeom.PointBased(prim).GetPointsAttr().Get(t)
        if points is None:
            raise VdError("mesh has no points", file=file, prim=mp)
    pts = np.ascontiguousarray(np.asarray(points, dtype=np.float64), dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise VdError(f"points have shape {pts.shape}, expected (N, 3)", file=file, prim=mp)
    vt_pts = Vt.Vec3fArray.FromNumpy(pts)
    if not skin_q.ComputeSkinnedPoints(_vt_matrices(skin), vt_pts, t):
        raise VdError(f"UsdSkel cannot skin {len(pts)} points with this binding", file=file,
                      prim=mp)
    xf_cache = UsdGeom.XformCache(t)
    skel_world = np.array(xf_cache.GetLocalToWorldTransform(skel.GetPrim()), dtype=np.float64)
    mesh_world = np.array(xf_cache.GetLocalToWorldTransform(prim), dtype=np.float64)
    to_mesh = skel_world @ np.linalg.inv(mesh_world)
    posed = np.asarray(vt_pts, dtype=np.float64) @ to_mesh[:3, :3] + to_mesh[3, :3]
    out_n, interp = None, None
    if normals is not None:
        out_n, interp = _skin_normals(prim, binding, skin, np.asarray(normals, np.float64),
                                      len(pts), t, normals_interpolation)
        if out_n is not None:
            out_n = out_n @ np.linalg.inv(to_mesh[:3, :3]).T
            out_n = (out_n / np.maximum(np.linalg.norm(out_n, axis=1, keepdims=True), 1e-30)
                     ).astype(np.float32)
    return SkinnedMesh(mp, binding.skeleton_path, posed.astype(np.float32), out_n, interp)


def _skin_normals(prim: Usd.Prim, binding: SkinBinding, skin: np.ndarray, normals: np.ndarray,
                  num_points: int, t: Usd.TimeCode, interpolation: str | None = None,
                  ) -> tuple[np.ndarray | None, str | None]:
    """Skeleton-space skinned normals by ``UsdSkel.SkinNormals`` (per point, or per face
    corner with the corner's point influences), and their interpolation; (None, None) when
    the normals' interpolation or count does not allow it."""
    mesh = UsdGeom.Mesh(prim)
    interp = interpolation or (str(mesh.GetNormalsInterpolation()) if mesh else "vertex")
    idx, w = binding.expanded(num_points)
    if normals.ndim != 2 or normals.shape[1] != 3:
        return None, None
    if interp in ("vertex", "varying") and len(normals) == num_points:
        pass
    elif interp == "faceVarying" and mesh:
        fvi = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(t) or [], dtype=np.int64)
        if len(fvi) != len(normals) or (fvi.size and fvi.max() >= num_points):
            return None, None
        idx, w = idx[fvi], w[fvi]
    else:
        return None, None
    inv_t = np.swapaxes(np.linalg.inv(skin[:, :3, :3]), -1, -2)
    g_inv_t = np.linalg.inv(binding.geom_bind[:3, :3]).T
    vt_n = Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(normals, dtype=np.float32))
    ok = UsdSkel.SkinNormals(
        binding.skinning_method, Gf.Matrix3d(g_inv_t.tolist()),
        Vt.Matrix3dArray.FromNumpy(np.ascontiguousarray(inv_t)),
        Vt.IntArray.FromNumpy(np.ascontiguousarray(idx.reshape(-1), dtype=np.int32)),
        Vt.FloatArray.FromNumpy(np.ascontiguousarray(w.reshape(-1), dtype=np.float32)),
        int(idx.shape[1]), vt_n, False)
    if not ok:
        return None, None
    return np.asarray(vt_n, dtype=np.float64), interp


def _validate_mesh_arrays(
    points: np.ndarray, counts: np.ndarray, indices: np.ndarray, file: str, prim: str
) -> None:
    if points.ndim != 2 or points.shape[1] != 3 or not np.all(np.isfinite(points)):
        raise VdError(f"points have shape {points.shape}, expected finite (N, 3)",
                      file=file, prim=prim)
    if counts.ndim != 1 or np.any(counts < 3):
        raise VdError("faceVertexCounts must be a 1-D array of values >= 3", file=file, prim=prim)
    if counts.sum() != indices.size:
        raise VdError(f"faceVertexCounts sum to {int(counts.sum())} but faceVertexIndices has "
                      f"{indices.size} entries", file=file, prim=prim)
    if indices.size and (indices.min() < 0 or indices.max() >= len(points)):
        raise VdError(f"faceVertexIndices reference point {int(indices.max())}, expected "
                      f"0..{len(points) - 1}", file=file, prim=prim)


def define_skinned_mesh(
    stage: Usd.Stage,
    skel_root_path: str | Sdf.Path,
    mesh_name: str,
    points: np.ndarray,
    face_vertex_counts: np.ndarray,
    face_vertex_indices: np.ndarray,
    skeleton: Skeleton,
    joint_indices: np.ndarray,
    joint_weights: np.ndarray,
    normals: np.ndarray | None = None,
    *,
    skel_name: str = "Skel",
    geom_bind: np.ndarray | None = None,
) -> tuple[Sdf.Path, Sdf.Path]:
    """Write a skinned character: a SkelRoot at `skel_root_path`, its Skeleton child
    `skel_name` and a Mesh child `mesh_name` (identity transforms, so mesh space = skeleton
    space) with UsdSkel.BindingAPI: `skel:skeleton`, vertex (or constant, for (k,) inputs)
    `primvars:skel:jointIndices`/`jointWeights` with elementSize k, geomBindTransform (identity
    by default), `extent`, and vertex `normals` when given. Returns (mesh path, skeleton path)."""
    file = _stage_file(stage)
    root = Sdf.Path(str(skel_root_path))
    mesh_path = root.AppendChild(mesh_name)
    pts = np.asarray(points, dtype=np.float32)
    counts = np.asarray(face_vertex_counts, dtype=np.int64).reshape(-1)
    fvi = np.asarray(face_vertex_indices, dtype=np.int64).reshape(-1)
    _validate_mesh_arrays(pts, counts, fvi, file, str(mesh_path))
    try:
        idx, w = _check_influences(joint_indices, joint_weights, len(pts), skeleton.num_joints)
    except VdError as exc:
        raise VdError(str(exc), file=file, prim=str(mesh_path)) from None
    skel_root = UsdSkel.Root.Define(stage, root)
    if not skel_root:
        raise VdError("cannot define a SkelRoot here", file=file, prim=str(root))
    skel = define_skeleton(stage, root.AppendChild(skel_name), skeleton)
    mesh = UsdGeom.Mesh.Define(stage, mesh_path)
    mesh.CreatePointsAttr().Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(pts)))
    mesh.CreateFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(counts.astype(np.int32)))
    mesh.CreateFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(fvi.astype(np.int32)))
    mesh.CreateSubdivisionSchemeAttr().Set(UsdGeom.Tokens.none)
    mesh.CreateExtentAttr().Set(Vt.Vec3fArray.FromNumpy(
        np.stack([pts.min(axis=0), pts.max(axis=0)]).astype(np.float32)))
    if normals is not None:
        nrm = np.asarray(normals, dtype=np.float32)
        if nrm.shape != pts.shape:
            raise VdError(f"normals have shape {nrm.shape}, expected {pts.shape}",
                          file=file, prim=str(mesh_path))
        mesh.CreateNormalsAttr().Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(nrm)))
        mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    constant = np.asarray(joint_indices).ndim == 1
    k = idx.shape[1]
    binding.CreateJointIndicesPrimvar(constant, k).Set(
        Vt.IntArray.FromNumpy(np.ascontiguousarray(idx.reshape(-1), dtype=np.int32)))
    binding.CreateJointWeightsPrimvar(constant, k).Set(
        Vt.FloatArray.FromNumpy(np.ascontiguousarray(w.reshape(-1), dtype=np.float32)))
    gb = np.eye(4) if geom_bind is None else np.asarray(geom_bind, dtype=np.float64)
    binding.CreateGeomBindTransformAttr().Set(Gf.Matrix4d(gb.tolist()))
    return mesh_path, skel.GetPath()


# ----------------------------------------------------------------------------------------------
# USD I/O: animations
# ----------------------------------------------------------------------------------------------


def write_skel_animation(
    stage: Usd.Stage,
    anim_path: str | Sdf.Path,
    skeleton: Skeleton,
    local_transforms: np.ndarray,
    time: float | Sequence[float] | None = None,
    *,
    bind_to: str | Sdf.Path | None = None,
) -> UsdSkel.Animation:
    """Define a UsdSkel.Animation at `anim_path` with all of the skeleton's joints and write
    translations (float3), rotations (quatf) and scales (half3) decomposed from local transforms
    by ``UsdSkel.DecomposeTransforms``: one pose (J, 4, 4) as default values (`time` None) or at
    one time code, or a stack (T, J, 4, 4) at T time codes. `bind_to` (a Skeleton or SkelRoot
    prim path) gets `skel:animationSource` pointing at the animation. Scales are stored as half
    floats, so keep them at 1 (or powers of two) when UsdSkel must reproduce the pose exactly.
    Last columns within ``AFFINE_TOLERANCE`` of (0, 0, 0, 1) are taken as affine; VdError names
    the joint and value of a non-affine or singular transform (nothing is written then)."""
    file = _layer_file(stage.GetEditTarget().GetLayer())
    ap = str(anim_path)
    local = np.asarray(local_transforms, dtype=np.float64)
    j = skeleton.num_joints
    if local.shape == (j, 4, 4):
        poses = local[None]
        if time is not None and np.ndim(time) != 0:
            raise VdError("one pose needs one time code (or None for default values)",
                          file=file, prim=ap)
        times = [Usd.TimeCode.Default() if time is None else Usd.TimeCode(float(np.asarray(time)))]
    else:
        seq = None if time is None or np.ndim(time) != 1 else np.asarray(time, float).tolist()
        if local.ndim != 4 or local.shape[1:] != (j, 4, 4):
            raise VdError(f"local transforms have shape {local.shape}, expected ({j}, 4, 4) or "
                          f"(T, {j}, 4, 4)", file=file, prim=ap)
        if seq is None or len(seq) != local.shape[0]:
            raise VdError(f"{local.shape[0]} poses need a sequence of {local.shape[0]} times",
                          file=file, prim=ap)
        poses = local
        times = [Usd.TimeCode(x) for x in seq]
    decomposed = []
    for p, pose in enumerate(poses):
        at = "" if times[p].IsDefault() else f" at time {times[p].GetValue():g}"
        finite = np.isfinite(pose).all(axis=(1, 2))
        if not finite.all():
            b = int(np.flatnonzero(~finite)[0])
            raise VdError(f"pose{at}: joint {skeleton.joints[b]!r} has a non-finite transform "
                          f"{_fmt_matrix(pose[b])}", file=file, prim=ap)
        snapped, bad = _snap_affine(pose)
        if bad is not None:
            raise VdError(f"pose{at}: " + _not_affine_message("local transform", skeleton.joints,
                                                              bad, pose[bad]), file=file, prim=ap)
        flat = np.abs(np.linalg.det(snapped[:, :3, :3])) < SINGULAR_TOLERANCE
        if flat.any():
            b = int(np.flatnonzero(flat)[0])
            raise VdError(f"pose{at}: joint {skeleton.joints[b]!r} has a zero scale "
                          f"{_fmt_matrix(pose[b])} (UsdSkel cannot decompose it)", file=file,
                          prim=ap)
        decomposed.append(UsdSkel.DecomposeTransforms(_vt_matrices(snapped)))
    anim = UsdSkel.Animation.Define(stage, Sdf.Path(ap))
    if not anim:
        raise VdError("cannot define a SkelAnimation here", file=file, prim=ap)
    anim.CreateJointsAttr().Set(Vt.TokenArray(list(skeleton.joints)))
    t_attr = anim.CreateTranslationsAttr()
    r_attr = anim.CreateRotationsAttr()
    s_attr = anim.CreateScalesAttr()
    for tc, (trans, quats, scales) in zip(times, decomposed, strict=True):
        t_attr.Set(trans, tc)
        r_attr.Set(quats, tc)
        s_attr.Set(scales, tc)
    if bind_to is not None:
        target = stage.GetPrimAtPath(Sdf.Path(str(bind_to)))
        if not target:
            raise VdError("no prim to bind the animation to", file=file, prim=str(bind_to))
        UsdSkel.BindingAPI.Apply(target).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    return anim


def read_skel_animation(
    stage: Usd.Stage,
    anim_path: str | Sdf.Path,
    skeleton: Skeleton,
    time: Usd.TimeCode | float | None = None,
) -> np.ndarray:
    """Local transforms (J, 4, 4) of a UsdSkel.Animation at `time`, in the skeleton's joint
    order: ``UsdSkel.AnimQuery.ComputeJointLocalTransforms`` remapped by a
    ``UsdSkel.AnimMapper``; joints the animation does not cover keep their rest transforms.
    Raises VdError (authoring layer, prim, attribute, count) on a missing prim, on
    translations/rotations/scales whose counts differ from the animation's joints, or on
    animation joints the skeleton lacks."""
    ap = str(anim_path)
    prim = stage.GetPrimAtPath(Sdf.Path(ap))
    if not prim or not prim.IsA(UsdSkel.Animation):
        raise VdError("no SkelAnimation prim here", file=_stage_file(stage), prim=ap)
    t = _as_time(time)
    anim = UsdSkel.Animation(prim)
    joints_attr = anim.GetJointsAttr()
    joints = [str(j) for j in (joints_attr.Get(t) or [])]
    n = len(joints)
    for attr in (anim.GetTranslationsAttr(), anim.GetRotationsAttr(), anim.GetScalesAttr()):
        arr = attr.Get(t)
        if arr is None or len(arr) != n:
            raise VdError(f"{attr.GetName()} has {0 if arr is None else len(arr)} entries, "
                          f"expected {n} (one per entry of 'joints')",
                          file=_authoring_file(attr, t), prim=ap)
    lookup = set(skeleton.joints)
    unknown = [j for j in joints if j not in lookup]
    if unknown:
        raise VdError(f"animation joint {unknown[0]!r} is not one of the skeleton's "
                      f"{skeleton.num_joints} joints", file=_authoring_file(joints_attr, t),
                      prim=ap)
    out = np.array(skeleton.rest_local)
    if not n:
        return out
    query = UsdSkel.Cache().GetAnimQuery(anim)
    values = query.ComputeJointLocalTransforms(t)
    mapper = UsdSkel.AnimMapper(Vt.TokenArray(joints), Vt.TokenArray(list(skeleton.joints)))
    mapped = mapper.RemapTransforms(values, _vt_matrices(out))
    return np.array(mapped, dtype=np.float64)
