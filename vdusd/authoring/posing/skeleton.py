"""Skeletons, forward kinematics and linear blend skinning, matching UsdSkel.

Conventions (the same as UsdSkel's):

* Joints are named by UsdSkel paths ("Hips/Spine/Chest"); a joint's parent is the joint whose
  path is its parent path, or none (-1, a root). Parents always come before their children.
* Matrices are USD row-vector matrices, numpy shape (4, 4): ``p_parent = p_local @ M[:3, :3] +
  M[3, :3]``. A joint's *local* transform maps its frame to its parent's; its *world* transform
  (UsdSkel calls it the skeleton-space transform) maps its frame to the Skeleton prim's frame:
  ``world[j] = local[j] @ world[parent[j]]``.
* ``bind_world`` holds UsdSkel's ``bindTransforms`` (skeleton-space transforms of the joints when
  the mesh was bound); the skinning transform of a joint is ``inverse(bind_world[j]) @ world[j]``
  and a skinned point is ``sum_k w_k * (p @ geomBind) @ skin[idx_k]`` (linear blend skinning, the
  "classicLinear" skinning method).
* Rotations are scipy ``Rotation`` objects, or quaternions in scipy's scalar-last order
  ``(x, y, z, w)`` (also the memory order of ``Vt.QuatfArray``), or 3×3 rotation matrices in
  scipy's *column-vector* convention (``Rotation.as_matrix()``); the row-vector 3×3 block of a
  USD matrix is the transpose of the latter.

Units are the stage's (the demo figure uses metres-ish units, about 1.8 tall, Y up).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt
from scipy.spatial.transform import Rotation

from vdusd.errors import VdError

__all__ = [
    "LbsDeformer",
    "Skeleton",
    "SkinBinding",
    "compose_transforms",
    "decompose_transforms",
    "define_skeleton",
    "define_skinned_mesh",
    "parents_from_joint_paths",
    "pose_from_rotations",
    "pose_points",
    "read_skel_animation",
    "read_skeleton",
    "read_skin_binding",
    "skin_normals_lbs",
    "skin_points_lbs",
    "skinning_transforms",
    "world_transforms",
    "write_skel_animation",
]

_EYE4 = np.eye(4)


def _stage_file(stage: Usd.Stage) -> str:
    layer = stage.GetRootLayer()
    return layer.realPath or layer.identifier


# ----------------------------------------------------------------------------------------------
# Topology
# ----------------------------------------------------------------------------------------------


def parents_from_joint_paths(joints: Sequence[str]) -> np.ndarray:
    """Parent index of every joint path (UsdSkel's rule: the joint whose path is the parent path,
    -1 when there is none). Returns int64 (J,). Raises VdError for empty or duplicate paths or a
    parent listed after its child (UsdSkel requires parents first)."""
    index: dict[str, int] = {}
    for i, j in enumerate(joints):
        path = str(j)
        if not path or path.startswith("/") or path.endswith("/") or "//" in path:
            raise VdError(f"joint {i} has an invalid joint path {path!r} (expected 'A/B/C')")
        if path in index:
            raise VdError(f"joint path {path!r} appears twice (joints must be unique)")
        index[path] = i
    parents = np.full(len(joints), -1, dtype=np.int64)
    for i, j in enumerate(joints):
        path = str(j)
        if "/" in path:
            p = index.get(path.rsplit("/", 1)[0], -1)
            if p >= i:
                raise VdError(
                    f"joint {path!r} is listed before its parent (expected parents before children)"
                )
            parents[i] = p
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
    """Forward kinematics: joint local transforms (..., J, 4, 4) → skeleton-space ("world")
    transforms (..., J, 4, 4), ``world[j] = local[j] @ world[parent[j]]`` (row vectors).
    Vectorised over leading batch axes and over all joints of one depth level."""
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
    """Local transforms (..., 4, 4) (row-vector) from translations (..., 3), rotations (see the
    module doc) and optional per-axis scales (..., 3): scale first, then rotate, then translate
    (UsdSkel.MakeTransform's order: ``M = S * R * T``)."""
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


def decompose_transforms(m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split row-vector transforms (..., 4, 4) into translations (..., 3), xyzw quaternions
    (..., 4) and per-axis scales (..., 3) such that ``compose_transforms`` gives them back
    (exactly for scale-rotate-translate matrices; shear is dropped, mirror goes into a negative
    x scale). Raises VdError on a non-affine or degenerate matrix."""
    m = np.asarray(m, dtype=np.float64)
    if m.shape[-2:] != (4, 4):
        raise VdError(f"transforms have shape {m.shape}, expected (..., 4, 4)")
    if not np.all(np.isfinite(m)):
        raise VdError("transforms contain NaN or infinite values")
    if np.any(np.abs(m[..., :3, 3]) > 1e-9) or np.any(np.abs(m[..., 3, 3] - 1.0) > 1e-9):
        raise VdError("transform is not affine (expected last column (0, 0, 0, 1))")
    a = m[..., :3, :3]
    s = np.linalg.norm(a, axis=-1)
    if np.any(s < 1e-12):
        raise VdError("transform has a zero scale")
    rows = a / s[..., :, None]
    neg = np.linalg.det(rows) < 0
    if np.any(neg):
        s = s.copy()
        rows = rows.copy()
        s[neg, 0] *= -1.0
        rows[neg, 0, :] *= -1.0
    flat = rows.reshape(-1, 3, 3)
    q = Rotation.from_matrix(np.swapaxes(flat, -1, -2)).as_quat().reshape((*m.shape[:-2], 4))
    return m[..., 3, :3].copy(), q, s


def skinning_transforms(bind_world: np.ndarray, world: np.ndarray) -> np.ndarray:
    """UsdSkel skinning transforms ``inverse(bind_world[j]) @ world[j]`` (..., J, 4, 4): map a
    point bound in skeleton space at bind time to its posed skeleton-space position."""
    return np.linalg.inv(np.asarray(bind_world, dtype=np.float64)) @ np.asarray(world, np.float64)


# ----------------------------------------------------------------------------------------------
# Skeleton
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint hierarchy with a rest pose and a bind pose (UsdSkel.Skeleton's data).

    joints: UsdSkel joint paths, parents before children. parents: int64 (J,), -1 for roots.
    rest_local: (J, 4, 4) float64 local rest transforms (``restTransforms``).
    bind_world: (J, 4, 4) float64 skeleton-space bind transforms (``bindTransforms``).
    Build one with :meth:`from_joints`; arrays are read-only."""

    joints: tuple[str, ...]
    parents: np.ndarray
    rest_local: np.ndarray
    bind_world: np.ndarray
    _levels: tuple = field(init=False, repr=False)
    _index: dict = field(init=False, repr=False)

    def __post_init__(self) -> None:
        joints = tuple(str(j) for j in self.joints)
        parents = parents_from_joint_paths(joints)
        given = np.asarray(self.parents, dtype=np.int64).reshape(-1)
        if given.shape != parents.shape or np.any(given != parents):
            raise VdError("skeleton parents do not match the joint paths")
        j = len(joints)
        if j == 0:
            raise VdError("skeleton has no joints (expected at least one)")
        rest = np.array(self.rest_local, dtype=np.float64)
        bind = np.array(self.bind_world, dtype=np.float64)
        for name, arr in (("rest transforms", rest), ("bind transforms", bind)):
            if arr.shape != (j, 4, 4):
                raise VdError(f"{name} have shape {arr.shape}, expected ({j}, 4, 4)")
            if not np.all(np.isfinite(arr)):
                raise VdError(f"{name} contain NaN or infinite values")
        if np.any(np.abs(np.linalg.det(bind[:, :3, :3])) < 1e-12):
            raise VdError("a bind transform is singular (expected invertible matrices)")
        for arr in (parents, rest, bind):
            arr.setflags(write=False)
        object.__setattr__(self, "joints", joints)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "rest_local", rest)
        object.__setattr__(self, "bind_world", bind)
        object.__setattr__(self, "_levels", _levels(parents))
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
        rest pose's skeleton-space transforms."""
        parents = parents_from_joint_paths(joints)
        rest = np.asarray(rest_local, dtype=np.float64)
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
    def world_transforms(self, local: np.ndarray | None = None) -> np.ndarray:
        """Skeleton-space transforms (..., J, 4, 4) for local transforms (..., J, 4, 4) (the rest
        pose when omitted)."""
        return world_transforms(self.rest_local if local is None else local, self.parents,
                                self._levels)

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
        """UsdSkel skinning transforms ``inverse(bind) @ world`` for local transforms."""
        return skinning_transforms(self.bind_world, self.world_transforms(local))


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
# Linear blend skinning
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


class LbsDeformer:
    """Linear blend skinning for one binding, prepared once and applied to many poses.

    The bind-space points ``p @ geomBind`` and the per-point joint weights (a dense (J, N)
    matrix for up to 128 joints, else a sparse (N, J) one) are precomputed; :meth:`deform`
    blends the 4×3 affine part of the J skinning matrices per point with one matrix product and
    applies them component-wise, all vectorised (float32 by default)."""

    def __init__(
        self,
        points: np.ndarray,
        joint_indices: np.ndarray,
        joint_weights: np.ndarray,
        num_joints: int,
        geom_bind: np.ndarray | None = None,
        dtype: type = np.float32,
    ) -> None:
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise VdError(f"points have shape {p.shape}, expected (N, 3)")
        n = p.shape[0]
        idx, w = _check_influences(joint_indices, joint_weights, n, num_joints)
        if geom_bind is not None:
            g = np.asarray(geom_bind, dtype=np.float64)
            if g.shape != (4, 4):
                raise VdError(f"geomBindTransform has shape {g.shape}, expected (4, 4)")
            p = p @ g[:3, :3] + g[3, :3]
        self.num_points = n
        self.num_joints = int(num_joints)
        self.dtype = np.dtype(dtype)
        self.bind_points = p.astype(self.dtype)
        self._points_t = np.ascontiguousarray(self.bind_points.T)
        if idx.shape[0] == 1:
            idx = np.broadcast_to(idx, (n, idx.shape[1]))
            w = np.broadcast_to(w, (n, w.shape[1]))
        flat_j = idx.reshape(-1).astype(np.int64)
        flat_w = w.reshape(-1).astype(np.float64)
        rows = np.repeat(np.arange(n, dtype=np.int64), idx.shape[1])
        self._dense_t: np.ndarray | None = None
        self._sparse: sp.csr_matrix | None = None
        if self.num_joints <= 128:
            # (J, N) weight matrix, duplicates summed: weight of joint j on point i at [j, i]
            self._dense_t = np.bincount(flat_j * n + rows, weights=flat_w,
                                        minlength=self.num_joints * n
                                        ).astype(self.dtype).reshape(self.num_joints, n)
        else:
            mat = sp.csr_matrix((flat_w.astype(self.dtype), (rows, flat_j)),
                                shape=(n, self.num_joints))
            mat.sum_duplicates()
            self._sparse = mat

    def _blend(self, a: np.ndarray) -> np.ndarray:
        """Per-point weighted sums of per-joint rows: (J, C) → (C, N)."""
        a = np.asarray(a, dtype=self.dtype)
        if self._dense_t is not None:
            return np.ascontiguousarray(a.T) @ self._dense_t
        return (self._sparse @ a).T

    def deform(self, skin_xforms: np.ndarray) -> np.ndarray:
        """Skinned points (N, 3) for skinning transforms (J, 4, 4) (see
        :func:`skinning_transforms`), in the skeleton's space."""
        m = np.asarray(skin_xforms)
        if m.shape != (self.num_joints, 4, 4):
            raise VdError(f"skinning transforms have shape {m.shape}, "
                          f"expected ({self.num_joints}, 4, 4)")
        b = self._blend(m[:, :, :3].reshape(self.num_joints, 12))  # rows r*3+c of the 4x3
        p = self._points_t
        out = np.empty((self.num_points, 3), dtype=self.dtype)
        for c in range(3):
            out[:, c] = p[0] * b[c] + p[1] * b[3 + c] + p[2] * b[6 + c] + b[9 + c]
        return out

    def deform_normals(self, skin_xforms: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """Skinned unit normals (N, 3): the weighted blend of each joint's inverse-transpose
        3×3 applied to the normals, normalised (as UsdSkel.SkinNormalsLBS)."""
        m = np.asarray(skin_xforms, dtype=np.float64)
        nrm = np.asarray(normals, dtype=self.dtype)
        if nrm.shape != (self.num_points, 3):
            raise VdError(f"normals have shape {nrm.shape}, expected ({self.num_points}, 3)")
        inv_t = np.swapaxes(np.linalg.inv(m[:, :3, :3]), -1, -2)
        b = self._blend(inv_t.reshape(self.num_joints, 9))
        nt = nrm.T
        out = np.empty((self.num_points, 3), dtype=self.dtype)
        for c in range(3):
            out[:, c] = nt[0] * b[c] + nt[1] * b[3 + c] + nt[2] * b[6 + c]
        length = np.linalg.norm(out, axis=1, keepdims=True)
        return out / np.maximum(length, np.finfo(self.dtype).tiny)


def skin_points_lbs(
    points: np.ndarray,
    joint_indices: np.ndarray,
    joint_weights: np.ndarray,
    skin_xforms: np.ndarray,
    geom_bind: np.ndarray | None = None,
) -> np.ndarray:
    """Linear blend skinning (UsdSkel "classicLinear"): points (N, 3) in the mesh's bind space,
    influences (N, k) or constant (k,), skinning transforms (J, 4, 4) → skinned points (N, 3)
    float32 in skeleton space: ``sum_k w_k * (p @ geomBind) @ skin[idx_k]``. Weights are used
    as given (normalise them first if needed)."""
    m = np.asarray(skin_xforms)
    dfm = LbsDeformer(points, joint_indices, joint_weights, m.shape[0], geom_bind)
    return dfm.deform(m)


def skin_normals_lbs(
    normals: np.ndarray,
    joint_indices: np.ndarray,
    joint_weights: np.ndarray,
    skin_xforms: np.ndarray,
    geom_bind: np.ndarray | None = None,
) -> np.ndarray:
    """Skinned unit normals (N, 3) float32 for normals in the mesh's bind space (rotated by the
    inverse-transpose of geomBind first when given)."""
    n = np.asarray(normals, dtype=np.float64)
    if geom_bind is not None:
        g = np.linalg.inv(np.asarray(geom_bind, dtype=np.float64)[:3, :3]).T
        n = n @ g
    m = np.asarray(skin_xforms)
    dfm = LbsDeformer(np.zeros_like(n), joint_indices, joint_weights, m.shape[0])
    return dfm.deform_normals(m, n)


def pose_points(
    skeleton: Skeleton,
    points: np.ndarray,
    joint_indices: np.ndarray,
    joint_weights: np.ndarray,
    local_transforms: np.ndarray,
    geom_bind: np.ndarray | None = None,
) -> np.ndarray:
    """Skinned points for one pose (J, 4, 4) → (N, 3), or for a stack of poses (P, J, 4, 4) →
    (P, N, 3); float32, skeleton space (equal to the mesh's space when mesh and Skeleton prim
    share a frame, as :func:`define_skinned_mesh` writes them)."""
    local = np.asarray(local_transforms, dtype=np.float64)
    dfm = LbsDeformer(points, joint_indices, joint_weights, skeleton.num_joints, geom_bind)
    skin = skeleton.skinning_transforms(local)
    if skin.ndim == 3:
        return dfm.deform(skin)
    return np.stack([dfm.deform(s) for s in skin.reshape(-1, *skin.shape[-3:])]).reshape(
        (*skin.shape[:-3], dfm.num_points, 3)
    )


# ----------------------------------------------------------------------------------------------
# USD I/O
# ----------------------------------------------------------------------------------------------


def _matrices_to_vt(m: np.ndarray) -> Vt.Matrix4dArray:
    return Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(m, dtype=np.float64))


def define_skeleton(stage: Usd.Stage, path: str | Sdf.Path, skeleton: Skeleton) -> UsdSkel.Skeleton:
    """Define (or overwrite the values of) a UsdSkel.Skeleton prim at `path` with the skeleton's
    joints, jointNames, restTransforms and bindTransforms."""
    skel = UsdSkel.Skeleton.Define(stage, Sdf.Path(str(path)))
    if not skel:
        raise VdError("cannot define a Skeleton here", file=_stage_file(stage), prim=str(path))
    skel.CreateJointsAttr().Set(Vt.TokenArray(list(skeleton.joints)))
    skel.CreateJointNamesAttr().Set(Vt.TokenArray(list(skeleton.names)))
    skel.CreateRestTransformsAttr().Set(_matrices_to_vt(skeleton.rest_local))
    skel.CreateBindTransformsAttr().Set(_matrices_to_vt(skeleton.bind_world))
    return skel


def read_skeleton(
    stage: Usd.Stage, skel_path: str | Sdf.Path, time: Usd.TimeCode | float | None = None
) -> Skeleton:
    """Read a UsdSkel.Skeleton prim into a :class:`Skeleton`. bindTransforms are required;
    missing restTransforms are derived from the bind pose. Raises VdError (file, prim, value)
    for a missing/wrong-type prim, invalid joint topology, wrong array sizes or NaNs."""
    file = _stage_file(stage)
    prim = stage.GetPrimAtPath(Sdf.Path(str(skel_path)))
    if not prim or not prim.IsValid():
        raise VdError("no prim here (expected a UsdSkel Skeleton)", file=file, prim=str(skel_path))
    if not prim.IsA(UsdSkel.Skeleton):
        raise VdError(f"prim is a {prim.GetTypeName() or 'typeless prim'}, expected Skeleton",
                      file=file, prim=str(skel_path))
    t = Usd.TimeCode.Default() if time is None else Usd.TimeCode(time)
    skel = UsdSkel.Skeleton(prim)
    joints = [str(j) for j in (skel.GetJointsAttr().Get(t) or [])]
    if not joints:
        raise VdError("skeleton has no joints (expected a non-empty 'joints' token array)",
                      file=file, prim=str(skel_path))
    try:
        parents = parents_from_joint_paths(joints)
    except VdError as exc:
        raise VdError(str(exc), file=file, prim=str(skel_path)) from None
    n = len(joints)
    bind = skel.GetBindTransformsAttr().Get(t)
    if bind is None or len(bind) != n:
        got = "none" if bind is None else str(len(bind))
        raise VdError(f"bindTransforms has {got} entries, expected {n} (one per joint)",
                      file=file, prim=str(skel_path))
    bind_np = np.array(bind, dtype=np.float64).reshape(n, 4, 4)
    rest = skel.GetRestTransformsAttr().Get(t)
    if rest is None or len(rest) == 0:
        inv_parent = np.linalg.inv(np.where(parents[:, None, None] >= 0,
                                            bind_np[np.maximum(parents, 0)], _EYE4))
        rest_np = bind_np @ inv_parent
    elif len(rest) != n:
        raise VdError(f"restTransforms has {len(rest)} entries, expected {n} (one per joint)",
                      file=file, prim=str(skel_path))
    else:
        rest_np = np.array(rest, dtype=np.float64).reshape(n, 4, 4)
    try:
        return Skeleton(tuple(joints), parents, rest_np, bind_np)
    except VdError as exc:
        raise VdError(str(exc), file=file, prim=str(skel_path)) from None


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


def read_skin_binding(
    stage: Usd.Stage, mesh_path: str | Sdf.Path, time: Usd.TimeCode | float | None = None
) -> SkinBinding:
    """Read the UsdSkel binding of a point-based prim: bound skeleton (inherited `skel:skeleton`),
    `primvars:skel:jointIndices`/`jointWeights` (constant or vertex, elementSize k), the optional
    `skel:joints` remapping (indices are returned in the Skeleton's order), geomBindTransform.
    Raises VdError on missing or inconsistent data."""
    file = _stage_file(stage)
    mp = str(mesh_path)
    prim = stage.GetPrimAtPath(Sdf.Path(mp))
    if not prim or not prim.IsValid():
        raise VdError("no prim here (expected a skinned mesh)", file=file, prim=mp)
    if not prim.IsA(UsdGeom.PointBased):
        raise VdError(f"prim is a {prim.GetTypeName() or 'typeless prim'}, expected a mesh",
                      file=file, prim=mp)
    t = Usd.TimeCode.Default() if time is None else Usd.TimeCode(time)
    api = UsdSkel.BindingAPI(prim)
    skel = api.GetInheritedSkeleton()
    if not skel:
        raise VdError("mesh is not bound to a skeleton (expected skel:skeleton on it or an "
                      "ancestor)", file=file, prim=mp)
    skeleton = read_skeleton(stage, skel.GetPath(), time)
    ipv = api.GetJointIndicesPrimvar()
    wpv = api.GetJointWeightsPrimvar()
    if not ipv or not ipv.HasAuthoredValue() or not wpv or not wpv.HasAuthoredValue():
        raise VdError("mesh has no primvars:skel:jointIndices / jointWeights",
                      file=file, prim=mp)
    idx = ipv.Get(t)
    w = wpv.Get(t)
    k = ipv.GetElementSize()
    if wpv.GetElementSize() != k or k < 1:
        raise VdError(f"jointIndices elementSize {k} != jointWeights elementSize "
                      f"{wpv.GetElementSize()}", file=file, prim=mp)
    interp = ipv.GetInterpolation()
    if wpv.GetInterpolation() != interp or interp not in ("constant", "vertex", "varying"):
        raise VdError(f"skin primvar interpolation {interp!r}/{wpv.GetInterpolation()!r}, "
                      "expected both 'constant' or both 'vertex'", file=file, prim=mp)
    idx_np = np.array(idx, dtype=np.int64)
    w_np = np.array(w, dtype=np.float64)
    if idx_np.size != w_np.size or idx_np.size % k:
        raise VdError(f"jointIndices has {idx_np.size} and jointWeights {w_np.size} values, "
                      f"expected equal multiples of elementSize {k}", file=file, prim=mp)
    idx_np = idx_np.reshape(-1, k)
    w_np = w_np.reshape(-1, k)
    points = UsdGeom.PointBased(prim).GetPointsAttr().Get(t)
    npts = 0 if points is None else len(points)
    if interp == "constant":
        if idx_np.shape[0] != 1:
            raise VdError(f"constant skin primvars hold {idx_np.shape[0]} elements, expected 1",
                          file=file, prim=mp)
    elif idx_np.shape[0] != npts:
        raise VdError(f"skin primvars hold {idx_np.shape[0]} elements for {npts} points",
                      file=file, prim=mp)
    joints_attr = api.GetJointsAttr()
    local_joints = joints_attr.Get(t) if joints_attr and joints_attr.HasAuthoredValue() else None
    n_local = skeleton.num_joints if local_joints is None else len(local_joints)
    if idx_np.size and (idx_np.min() < 0 or idx_np.max() >= n_local):
        raise VdError(f"joint index {int(idx_np.max())} out of range 0..{n_local - 1}",
                      file=file, prim=mp)
    if local_joints is not None:
        lookup = {j: i for i, j in enumerate(skeleton.joints)}
        missing = [str(j) for j in local_joints if str(j) not in lookup]
        if missing:
            raise VdError(f"skel:joints names {missing[0]!r}, not a joint of {skel.GetPath()}",
                          file=file, prim=mp)
        remap = np.array([lookup[str(j)] for j in local_joints], dtype=np.int64)
        idx_np = remap[idx_np]
    if not np.all(np.isfinite(w_np)) or np.any(w_np < 0):
        raise VdError("jointWeights must be finite and non-negative", file=file, prim=mp)
    gb_attr = api.GetGeomBindTransformAttr()
    gb = gb_attr.Get(t) if gb_attr and gb_attr.HasAuthoredValue() else None
    geom_bind = np.eye(4) if gb is None else np.array(gb, dtype=np.float64)
    method_attr = api.GetSkinningMethodAttr()
    method = str(method_attr.Get(t)) if method_attr and method_attr.HasAuthoredValue() \
        else "classicLinear"
    return SkinBinding(mp, str(skel.GetPath()), idx_np.astype(np.int32), w_np.astype(np.float32),
                       "constant" if interp == "constant" else "vertex", int(k), geom_bind,
                       method)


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
    translations (float3), rotations (quatf) and scales (half3) decomposed from local transforms:
    one pose (J, 4, 4) as default values (`time` None) or at one time code, or a stack
    (T, J, 4, 4) at T time codes. `bind_to` (a Skeleton or SkelRoot prim path) gets
    `skel:animationSource` pointing at the animation. Scales are stored as half floats, so keep
    them at 1 (or powers of two) when UsdSkel must reproduce the pose exactly."""
    file = _stage_file(stage)
    local = np.asarray(local_transforms, dtype=np.float64)
    j = skeleton.num_joints
    if local.shape == (j, 4, 4):
        poses = local[None]
        if time is not None and np.ndim(time) != 0:
            raise VdError("one pose needs one time code (or None for default values)",
                          file=file, prim=str(anim_path))
        times = [Usd.TimeCode.Default() if time is None else Usd.TimeCode(float(np.asarray(time)))]
    else:
        seq = None if time is None or np.ndim(time) != 1 else np.asarray(time, float).tolist()
        if local.ndim != 4 or local.shape[1:] != (j, 4, 4):
            raise VdError(f"local transforms have shape {local.shape}, expected ({j}, 4, 4) or "
                          f"(T, {j}, 4, 4)", file=file, prim=str(anim_path))
        if seq is None or len(seq) != local.shape[0]:
            raise VdError(f"{local.shape[0]} poses need a sequence of {local.shape[0]} times",
                          file=file, prim=str(anim_path))
        poses = local
        times = [Usd.TimeCode(x) for x in seq]
    try:
        trans, quats, scales = decompose_transforms(poses)
    except VdError as exc:
        raise VdError(str(exc), file=file, prim=str(anim_path)) from None
    anim = UsdSkel.Animation.Define(stage, Sdf.Path(str(anim_path)))
    if not anim:
        raise VdError("cannot define a SkelAnimation here", file=file, prim=str(anim_path))
    anim.CreateJointsAttr().Set(Vt.TokenArray(list(skeleton.joints)))
    t_attr = anim.CreateTranslationsAttr()
    r_attr = anim.CreateRotationsAttr()
    s_attr = anim.CreateScalesAttr()
    for i, tc in enumerate(times):
        t_attr.Set(Vt.Vec3fArray.FromNumpy(trans[i].astype(np.float32)), tc)
        r_attr.Set(Vt.QuatfArray.FromNumpy(quats[i].astype(np.float32)), tc)
        s_attr.Set(Vt.Vec3hArray.FromNumpy(scales[i].astype(np.float16)), tc)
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
    order; joints the animation does not cover keep their rest transforms. Raises VdError on a
    missing prim or inconsistent array sizes."""
    file = _stage_file(stage)
    prim = stage.GetPrimAtPath(Sdf.Path(str(anim_path)))
    if not prim or not prim.IsA(UsdSkel.Animation):
        raise VdError("no SkelAnimation prim here", file=file, prim=str(anim_path))
    t = Usd.TimeCode.Default() if time is None else Usd.TimeCode(time)
    anim = UsdSkel.Animation(prim)
    joints = [str(j) for j in (anim.GetJointsAttr().Get(t) or [])]
    n = len(joints)
    tr, ro, sc = (anim.GetTranslationsAttr().Get(t), anim.GetRotationsAttr().Get(t),
                  anim.GetScalesAttr().Get(t))
    for name, arr in (("translations", tr), ("rotations", ro), ("scales", sc)):
        if arr is None or len(arr) != n:
            raise VdError(f"{name} has {0 if arr is None else len(arr)} entries, expected {n}",
                          file=file, prim=str(anim_path))
    lookup = {j: i for i, j in enumerate(skeleton.joints)}
    unknown = [j for j in joints if j not in lookup]
    if unknown:
        raise VdError(f"animation joint {unknown[0]!r} is not in the skeleton",
                      file=file, prim=str(anim_path))
    out = np.array(skeleton.rest_local)
    if n:
        dst = np.array([lookup[j] for j in joints])
        out[dst] = compose_transforms(np.array(tr, np.float64), np.array(ro, np.float64),
                                      np.array(sc, np.float64))
    return out
