"""Tetrahedral control lattice of a character mesh: construction, embedding, skinning, USD I/O.

Book §3.3.1 and §3.5.1. The lattice encloses the mesh; every cell (a tetrahedron) is
associated with one skeleton bone; every mesh point is embedded in exactly one cell with
barycentric coordinates; a lattice vertex shared by cells of several bones carries a blend of
those bones' weights. When the skeleton moves, lattice vertices move by *bones blending*
(linear blend of the bones' skinning transforms) and mesh points follow through their
barycentric coordinates, which gives a deformation that is continuous across cell faces
(the barycentric interpolation is piecewise linear on a conforming tetrahedrisation).

Construction (:func:`build_lattice`): a voxelisation of the mesh, each occupied cube split into
six tetrahedra by the Kuhn (Freudenthal) subdivision along the cube's main diagonal.

* A cube is occupied when a mesh point or a sample of a mesh triangle falls in it; the interior
  of a closed mesh is filled (``scipy.ndimage.binary_fill_holes``) so the lattice is a solid
  and not a shell, and ``padding`` extra layers of cubes inflate it (an offset hull).
* Every cube uses the same diagonal direction, so neighbouring cubes' tetrahedra meet face to
  face (a conforming mesh): interpolation is continuous everywhere.
* Point location is exact and O(1) per point, fully vectorised: the cube is
  ``floor((p - origin) / h)``; inside it, the Kuhn tetrahedron is given by the order of the
  local coordinates ``u`` (``u_a >= u_b >= u_c`` selects the tetrahedron of the axis
  permutation (a, b, c)), and the barycentric coordinates are the differences of the sorted
  coordinates ``(1 - u_a, u_a - u_b, u_b - u_c, u_c)``. Ties (a point on a shared face) are
  broken by a stable sort, so every point lies in exactly one cell.
* Cells are associated with the bone nearest to their centroid (distance to the bone segment
  from a joint to each child joint; a leaf joint's bone extends half its parent bone past
  it). With skin weights given, cells holding mesh points take the bone with the largest
  summed skin weight of those points instead, which follows the mesh's own partition.
* A lattice vertex's weights are the fraction of its incident cells associated with each bone.

Why a voxel/Kuhn lattice rather than a Delaunay tetrahedrisation of an offset hull: it is
built in linear time without a surface offsetter, its resolution is one number (the cube size,
chosen from a target cell count), every tetrahedron is well shaped (no slivers, so DFFD's
barycentric matrix is well conditioned), and point location needs no search structure.

Frames and units: lattice vertices live in the mesh's bind space (the mesh's rest points,
multiplied by the UsdSkel geomBindTransform when there is one), in stage units. Barycentric
coordinates are affine invariant, so the same embedding also interpolates displacements in the
mesh's local frame.

USD layout (:func:`write_lattice` / :func:`read_lattice`; declared by the applied API schemas
VdLatticeAPI on the TetMesh and VdLatticeBindingAPI on the mesh, see plugInfo/schema.usda): a
``UsdGeom.TetMesh`` (purpose guide) with ``points``, ``tetVertexIndices``,
``surfaceFaceVertexIndices`` and

* ``primvars:vd:lattice:bone`` int[] (uniform, one per tetrahedron): index into
  ``vd:lattice:joints`` (``-1``: no bone);
* ``vd:lattice:joints`` token[]: UsdSkel joint paths that the bone indices refer to;
* ``primvars:vd:lattice:jointIndices`` int[] / ``primvars:vd:lattice:jointWeights`` float[]
  (vertex, elementSize k): the lattice vertices' bone weights;

and on the mesh: ``primvars:vd:lattice:cell`` int[] (vertex) and ``primvars:vd:lattice:bary``
float4[] (vertex), plus the relationship ``vd:lattice`` to the TetMesh.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.ndimage as ndi
import scipy.sparse as sp
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

from vdusd.errors import VdError
from vdusd.schema.classes import LatticeAPI, LatticeBindingAPI
from vdusd.schema.pose_variants import base_points, pose_variant_set

__all__ = [
    "Lattice",
    "bone_segments",
    "build_lattice",
    "embed_points",
    "lattice_for_mesh",
    "nearest_bone",
    "read_lattice",
    "skin_lattice_vertices",
    "write_lattice",
]

#: Attribute / primvar names used in USD.
REL_LATTICE = "vd:lattice"
PV_CELL = "vd:lattice:cell"
PV_BARY = "vd:lattice:bary"
PV_BONE = "vd:lattice:bone"
PV_JOINT_INDICES = "vd:lattice:jointIndices"
PV_JOINT_WEIGHTS = "vd:lattice:jointWeights"
ATTR_JOINTS = "vd:lattice:joints"

# Kuhn subdivision of the unit cube: tetrahedron t of permutation (a, b, c) has the corners
# 0, e_a, e_a + e_b, 1. Odd permutations have negative volume in that order, so their last two
# corners are swapped (and so are the barycentric coordinates) to make every tet positively
# oriented (what UsdGeomTetMesh calls rightHanded).
_PERMS = np.array([(0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)])
_PERM_ODD = np.array([False, True, True, False, False, True])
_PERM_LOOKUP = np.full(27, -1, dtype=np.int64)
_PERM_LOOKUP[_PERMS[:, 0] * 9 + _PERMS[:, 1] * 3 + _PERMS[:, 2]] = np.arange(6)


def _kuhn_corner_offsets() -> np.ndarray:
    """(6, 4, 3) int corner offsets of the six Kuhn tetrahedra, positively oriented."""
    eye = np.eye(3, dtype=np.int64)
    out = np.zeros((6, 4, 3), dtype=np.int64)
    for t, (a, b, _c) in enumerate(_PERMS):
        corners = [np.zeros(3, np.int64), eye[a], eye[a] + eye[b], np.ones(3, np.int64)]
        if _PERM_ODD[t]:
            corners[2], corners[3] = corners[3], corners[2]
        out[t] = corners
    return out


_KUHN = _kuhn_corner_offsets()


# ----------------------------------------------------------------------------------------------
# The lattice value type
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Lattice:
    """A tetrahedral control lattice and the embedding of one mesh in it.

    points: (V, 3) float64 lattice vertex rest positions (bind space, stage units; float32
        values, as UsdGeom stores points).
    tets: (C, 4) int64 vertex indices of each cell, positively oriented.
    cell_bone: (C,) int64 bone (joint index into `joints`) of each cell, -1 for none.
    joints: UsdSkel joint paths the bone indices refer to (empty without a skeleton).
    vertex_weights: (V, J) float64 bone weights of each lattice vertex (rows sum to 1 when
        J > 0; float32 values).
    cell: (N,) int64 cell of every mesh point.
    bary: (N, 4) float64 barycentric coordinates of every mesh point in its cell (float32
        values; they sum to 1 up to float32 rounding).
    """

    points: np.ndarray
    tets: np.ndarray
    cell_bone: np.ndarray
    joints: tuple[str, ...]
    vertex_weights: np.ndarray
    cell: np.ndarray
    bary: np.ndarray
    _bary: np.ndarray = field(init=False, repr=False)
    _weights: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=np.float32).astype(np.float64)
        tets = np.array(self.tets, dtype=np.int64)
        bone = np.array(self.cell_bone, dtype=np.int64).reshape(-1)
        joints = tuple(str(j) for j in self.joints)
        w = np.asarray(self.vertex_weights, dtype=np.float32).astype(np.float64)
        cell = np.array(self.cell, dtype=np.int64).reshape(-1)
        bary = np.asarray(self.bary, dtype=np.float32).astype(np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise VdError(f"lattice points have shape {pts.shape}, expected (V, 3)")
        if tets.ndim != 2 or tets.shape[1] != 4:
            raise VdError(f"lattice tets have shape {tets.shape}, expected (C, 4)")
        if tets.size and (tets.min() < 0 or tets.max() >= len(pts)):
            raise VdError(f"lattice tet vertex index out of range 0..{len(pts) - 1}")
        if bone.shape != (len(tets),):
            raise VdError(f"{bone.shape[0]} cell bones for {len(tets)} cells")
        if bone.size and (bone.min() < -1 or bone.max() >= len(joints)):
            raise VdError(f"cell bone index out of range -1..{len(joints) - 1}")
        if w.shape != (len(pts), len(joints)):
            raise VdError(f"vertex weights have shape {w.shape}, expected "
                          f"({len(pts)}, {len(joints)})")
        if bary.shape != (len(cell), 4):
            raise VdError(f"barycentric coordinates have shape {bary.shape}, expected "
                          f"({len(cell)}, 4)")
        if cell.size and (cell.min() < 0 or cell.max() >= len(tets)):
            raise VdError(f"mesh point cell index out of range 0..{len(tets) - 1}")
        for name, arr in (("points", pts), ("vertex_weights", w), ("bary", bary)):
            if not np.all(np.isfinite(arr)):
                raise VdError(f"lattice {name} contain NaN or infinite values")
            arr.setflags(write=False)
        for arr in (tets, bone, cell):
            arr.setflags(write=False)
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "tets", tets)
        object.__setattr__(self, "cell_bone", bone)
        object.__setattr__(self, "joints", joints)
        object.__setattr__(self, "vertex_weights", w)
        object.__setattr__(self, "cell", cell)
        object.__setattr__(self, "bary", bary)
        # float32-stored coordinates and weights renormalised in float64 for use, so that
        # affine maps (translations) are reproduced to float64 precision
        bsum = bary.sum(axis=1, keepdims=True)
        object.__setattr__(self, "_bary", bary / np.where(bsum != 0, bsum, 1.0))
        if w.shape[1]:
            wsum = w.sum(axis=1, keepdims=True)
            object.__setattr__(self, "_weights", w / np.where(wsum > 0, wsum, 1.0))
        else:
            object.__setattr__(self, "_weights", w)

    @property
    def num_vertices(self) -> int:
        """Number of lattice vertices V."""
        return int(self.points.shape[0])

    @property
    def num_cells(self) -> int:
        """Number of tetrahedral cells C."""
        return int(self.tets.shape[0])

    @property
    def num_points(self) -> int:
        """Number of embedded mesh points N."""
        return int(self.cell.shape[0])

    def barycentric_matrix(self, rows: np.ndarray | None = None) -> sp.csr_matrix:
        """The DFFD blending matrix B (eq. 3.9), sparse CSR (len(rows) × V): row i holds the
        four barycentric coordinates of mesh point ``rows[i]`` (all points when omitted),
        renormalised to sum to 1 in float64, in the columns of its cell's vertices, so that
        ``q = B @ S``."""
        idx = np.arange(self.num_points) if rows is None else np.asarray(rows, np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= self.num_points):
            raise VdError(f"mesh point index out of range 0..{self.num_points - 1}")
        cols = self.tets[self.cell[idx]]
        r = np.repeat(np.arange(idx.size), 4)
        mat = sp.csr_matrix((self._bary[idx].reshape(-1), (r, cols.reshape(-1))),
                            shape=(idx.size, self.num_vertices))
        mat.sum_duplicates()
        return mat

    def interpolate(self, lattice_points: np.ndarray, rows: np.ndarray | None = None
                    ) -> np.ndarray:
        """Mesh points (N, 3) (or the given `rows`) for lattice vertex positions (V, 3):
        ``sum_k bary_k * S[tet_k]``, float64, in the frame of `lattice_points`."""
        s = np.asarray(lattice_points, dtype=np.float64)
        if s.shape != (self.num_vertices, 3):
            raise VdError(f"lattice points have shape {s.shape}, expected "
                          f"({self.num_vertices}, 3)")
        idx = slice(None) if rows is None else np.asarray(rows, np.int64)
        corners = s[self.tets[self.cell[idx]]]  # (n, 4, 3)
        return np.einsum("nk,nkd->nd", self._bary[idx], corners)

    def skin(self, skin_transforms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lattice skinning (§3.5.1): (posed lattice vertices (V, 3), posed mesh points (N, 3))
        for UsdSkel skinning transforms (J, 4, 4) (``inverse(bind_world) @ world``, row-vector
        matrices) in the order of `joints`. Both float64, skeleton space. An approximation of
        the mesh's own LBS (a vertex blends its incident cells' bones, not the skin weights),
        and parts whose cells share vertices move each other; docs/deformation.md gives the
        measured error."""
        if not self.joints:
            raise VdError("lattice has no bones (it was built without a skeleton)")
        s = skin_lattice_vertices(self.points, self._weights, skin_transforms)
        return s, self.interpolate(s)

    def surface_faces(self) -> np.ndarray:
        """(F, 3) int64 boundary triangles of the lattice, wound so that their normals point
        out of the lattice (a face's vertices counter-clockwise seen from outside)."""
        return _surface_faces(self.tets)

    def bone_names(self) -> list[str]:
        """The joint name (last path component) of every cell's bone, '' for none."""
        names = [j.rsplit("/", 1)[-1] for j in self.joints]
        return [names[b] if b >= 0 else "" for b in self.cell_bone.tolist()]


def _surface_faces(tets: np.ndarray) -> np.ndarray:
    # Faces of a positively oriented tet (0,1,2,3) with outward normals (right-hand rule).
    local = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])
    faces = tets[:, local].reshape(-1, 3)
    key = np.sort(faces, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return faces[counts[inverse.reshape(-1)] == 1]


# ----------------------------------------------------------------------------------------------
# Bones
# ----------------------------------------------------------------------------------------------


def bone_segments(joint_positions: np.ndarray, parents: np.ndarray, leaf_extension: float = 0.5
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The bone segments of a skeleton: (a (S, 3), b (S, 3), joint (S,)).

    Joint j owns the segment from its position to each of its children's positions (that part
    of the body rotates with j's frame). A leaf joint owns the segment from its position
    continuing its parent bone's direction for `leaf_extension` times that bone's length (a
    lone root joint owns the point at its position). Positions in skeleton space."""
    pos = np.asarray(joint_positions, dtype=np.float64).reshape(-1, 3)
    par = np.asarray(parents, dtype=np.int64).reshape(-1)
    if par.shape[0] != pos.shape[0]:
        raise VdError(f"{par.shape[0]} parents for {pos.shape[0]} joints")
    children = np.flatnonzero(par >= 0)
    a = [pos[par[children]]]
    b = [pos[children]]
    owner = [par[children]]
    has_child = np.zeros(len(pos), dtype=bool)
    has_child[par[children]] = True
    leaves = np.flatnonzero(~has_child)
    lp = par[leaves]
    ext = np.where((lp >= 0)[:, None], pos[leaves] - pos[np.maximum(lp, 0)], 0.0)
    a.append(pos[leaves])
    b.append(pos[leaves] + leaf_extension * ext)
    owner.append(leaves)
    return np.concatenate(a), np.concatenate(b), np.concatenate(owner)


def nearest_bone(points: np.ndarray, joint_positions: np.ndarray, parents: np.ndarray,
                 *, chunk: int = 200_000) -> np.ndarray:
    """(n,) int64 joint index of the bone segment (see :func:`bone_segments`) nearest to each
    point (n, 3); ties go to the earlier segment. Euclidean distance in skeleton space."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    a, b, owner = bone_segments(joint_positions, parents)
    ab = b - a
    ll = np.einsum("sd,sd->s", ab, ab)
    out = np.empty(len(p), dtype=np.int64)
    step = max(1, chunk // max(1, len(a)))
    for start in range(0, len(p), step):
        q = p[start:start + step, None, :] - a[None]  # (m, S, 3)
        t = np.where(ll > 0, np.einsum("msd,sd->ms", q, ab) / np.where(ll > 0, ll, 1.0), 0.0)
        t = np.clip(t, 0.0, 1.0)
        d = q - t[..., None] * ab[None]
        out[start:start + step] = owner[np.argmin(np.einsum("msd,msd->ms", d, d), axis=1)]
    return out


def skin_lattice_vertices(points: np.ndarray, vertex_weights: np.ndarray,
                          skin_transforms: np.ndarray) -> np.ndarray:
    """Bones blending of lattice vertices: ``S'_v = sum_j w_vj * (S_v @ skin_j)`` (V, 3)
    float64, for rest positions (V, 3), weights (V, J) and row-vector skinning transforms
    (J, 4, 4) mapping bind-time skeleton space to posed skeleton space."""
    s = np.asarray(points, dtype=np.float64)
    w = np.asarray(vertex_weights, dtype=np.float64)
    m = np.asarray(skin_transforms, dtype=np.float64)
    if m.ndim != 3 or m.shape[1:] != (4, 4) or m.shape[0] != w.shape[1]:
        raise VdError(f"skinning transforms have shape {m.shape}, expected ({w.shape[1]}, 4, 4)")
    if not np.all(np.isfinite(m)):
        raise VdError("skinning transforms contain NaN or infinite values")
    blend = (w @ m[:, :, :3].reshape(m.shape[0], 12)).reshape(-1, 4, 3)  # (V, 4, 3)
    return np.einsum("vi,vid->vd", s, blend[:, :3]) + blend[:, 3]


# ----------------------------------------------------------------------------------------------
# Construction
# ----------------------------------------------------------------------------------------------


def _triangle_samples(points: np.ndarray, triangles: np.ndarray, h: float,
                      max_level: int = 12) -> np.ndarray:
    """Points on the triangles spaced at most about h/2 apart (barycentric grids whose
    level depends on each triangle's longest edge), for voxel occupancy."""
    if triangles.size == 0:
        return np.zeros((0, 3))
    tri = points[triangles]  # (F, 3, 3)
    edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    level = np.clip(np.ceil(edges / (0.5 * h)).astype(np.int64), 1, max_level)
    out = []
    for lv in np.unique(level):
        sel = tri[level == lv]
        i, j = np.meshgrid(np.arange(lv + 1), np.arange(lv + 1), indexing="ij")
        keep = (i + j) <= lv
        u = i[keep] / lv
        v = j[keep] / lv
        w = 1.0 - u - v
        bc = np.stack([w, u, v], axis=1)  # (s, 3)
        out.append(np.einsum("sk,fkd->fsd", bc, sel).reshape(-1, 3))
    return np.concatenate(out)


@dataclass(frozen=True)
class _Grid:
    origin: np.ndarray  # (3,)
    h: float
    dims: np.ndarray  # (3,) cubes per axis


def _occupancy(points: np.ndarray, triangles: np.ndarray | None, h: float, padding: int,
               fill: bool) -> tuple[_Grid, np.ndarray]:
    lo, hi = points.min(axis=0), points.max(axis=0)
    margin = (padding + 0.5) * h
    origin = lo - margin
    dims = np.ceil((hi + margin - origin) / h).astype(np.int64) + 1
    grid = _Grid(origin, float(h), dims)
    occ = np.zeros(tuple(dims), dtype=bool)
    samples = points if triangles is None or len(triangles) == 0 else np.concatenate(
        [points, _triangle_samples(points, triangles, h)])
    ijk = np.clip(np.floor((samples - origin) / h).astype(np.int64), 0, dims - 1)
    occ[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    if fill:
        occ = ndi.binary_fill_holes(occ)
    if padding > 0:
        occ = ndi.binary_dilation(occ, iterations=int(padding))
    return grid, occ


def _locate_kuhn(points: np.ndarray, grid: _Grid, cube_rank: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Cell index (n,) and barycentric coordinates (n, 4) of points in the Kuhn lattice."""
    g = (points - grid.origin) / grid.h
    ijk = np.clip(np.floor(g).astype(np.int64), 0, grid.dims - 1)
    u = np.clip(g - ijk, 0.0, 1.0)
    order = np.argsort(-u, axis=1, kind="stable")  # (n, 3): a, b, c with u_a >= u_b >= u_c
    perm = _PERM_LOOKUP[order[:, 0] * 9 + order[:, 1] * 3 + order[:, 2]]
    us = np.take_along_axis(u, order, axis=1)
    bary = np.stack([1.0 - us[:, 0], us[:, 0] - us[:, 1], us[:, 1] - us[:, 2], us[:, 2]],
                    axis=1)
    odd = _PERM_ODD[perm]
    bary[odd] = bary[odd][:, [0, 1, 3, 2]]
    lin = (ijk[:, 0] * grid.dims[1] + ijk[:, 1]) * grid.dims[2] + ijk[:, 2]
    rank = cube_rank[lin]
    if np.any(rank < 0):  # pragma: no cover - occupancy always covers the points
        raise VdError("internal error: a mesh point fell outside the lattice")
    return rank * 6 + perm, bary


def _build_kuhn(points: np.ndarray, triangles: np.ndarray | None, h: float, padding: int,
                fill: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(lattice vertices (V, 3), tets (C, 4), cell (N,), bary (N, 4)) for cube size h."""
    grid, occ = _occupancy(points, triangles, h, padding, fill)
    cubes = np.argwhere(occ)  # (K, 3), C-order = linear order
    dims = grid.dims
    cube_rank = np.full(int(np.prod(dims)), -1, dtype=np.int64)
    lin = (cubes[:, 0] * dims[1] + cubes[:, 1]) * dims[2] + cubes[:, 2]
    cube_rank[lin] = np.arange(len(cubes))
    corners = cubes[:, None, None, :] + _KUHN[None]  # (K, 6, 4, 3) grid vertex coords
    vd = dims + 1
    vlin = (corners[..., 0] * vd[1] + corners[..., 1]) * vd[2] + corners[..., 2]
    used, tets = np.unique(vlin.reshape(-1), return_inverse=True)
    tets = tets.reshape(-1, 4)
    vijk = np.stack([used // (vd[1] * vd[2]), (used // vd[2]) % vd[1], used % vd[2]], axis=1)
    verts = grid.origin + vijk * grid.h
    cell, bary = _locate_kuhn(points, grid, cube_rank)
    return verts, tets, cell, bary


def _cell_count(points: np.ndarray, triangles: np.ndarray | None, h: float, padding: int,
                fill: bool) -> int:
    return 6 * int(_occupancy(points, triangles, h, padding, fill)[1].sum())


def _choose_cube_size(points: np.ndarray, triangles: np.ndarray | None, target_cells: int,
                      padding: int, fill: bool) -> float:
    """A cube size whose lattice has about `target_cells` cells (a few secant steps)."""
    ext = np.ptp(points, axis=0)
    ext = np.where(ext > 0, ext, max(float(ext.max()), 1e-6) * 1e-3)
    h = float(np.cbrt(np.prod(ext) / max(target_cells / 6.0, 1.0)))
    best = (np.inf, h)
    for _ in range(6):
        n = _cell_count(points, triangles, h, padding, fill)
        err = abs(np.log(max(n, 1) / target_cells))
        if err < best[0]:
            best = (err, h)
        if err < 0.08:
            break
        h *= (max(n, 1) / target_cells) ** 0.4
    return best[1]


def build_lattice(
    points: np.ndarray,
    triangles: np.ndarray | None = None,
    *,
    joint_positions: np.ndarray | None = None,
    parents: np.ndarray | None = None,
    joints: Sequence[str] = (),
    skin_indices: np.ndarray | None = None,
    skin_weights: np.ndarray | None = None,
    target_cells: int = 3000,
    cell_size: float | None = None,
    padding: int = 0,
    fill: bool = True,
) -> Lattice:
    """Build the control lattice of a mesh automatically (see the module docstring).

    points: (N, 3) mesh rest points in bind (skeleton) space. triangles: (F, 3) point
    indices (improves occupancy of large faces; optional). joint_positions (J, 3) / parents
    (J,) / joints (J paths): the skeleton in the same space (bind pose); without them every
    cell gets bone -1. skin_indices / skin_weights (N, k): optional mesh skin influences; when
    given, a cell containing mesh points takes the bone with the largest summed weight of its
    points. cell_size: cube edge in stage units, else chosen so the lattice has about
    `target_cells` cells (6 per cube). padding: extra layers of cubes around the occupied
    ones. fill: fill the interior of closed meshes."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0 or not np.all(np.isfinite(p)):
        raise VdError(f"mesh points have shape {p.shape}, expected finite (N > 0, 3)")
    tri = None if triangles is None else np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    if tri is not None and tri.size and (tri.min() < 0 or tri.max() >= len(p)):
        raise VdError(f"triangle vertex index out of range 0..{len(p) - 1}")
    if padding < 0:
        raise VdError(f"lattice padding {padding} is negative, expected >= 0")
    if cell_size is None:
        if target_cells < 6:
            raise VdError(f"target cell count {target_cells} is too small, expected >= 6")
        h = _choose_cube_size(p, tri, int(target_cells), padding, fill)
    else:
        h = float(cell_size)
        if not np.isfinite(h) or h <= 0:
            raise VdError(f"lattice cell size {cell_size} is not positive")
    verts, tets, cell, bary = _build_kuhn(p, tri, h, padding, fill)

    joints = tuple(joints)
    if joint_positions is None or parents is None:
        if joints:
            raise VdError("joint names given without joint positions and parents")
        cell_bone = np.full(len(tets), -1, dtype=np.int64)
        weights = np.zeros((len(verts), 0))
    else:
        jp = np.asarray(joint_positions, dtype=np.float64).reshape(-1, 3)
        njoint = len(jp)
        if not joints:
            joints = tuple(f"joint{i}" for i in range(njoint))
        if len(joints) != njoint:
            raise VdError(f"{len(joints)} joint names for {njoint} joint positions")
        centroids = verts[tets].mean(axis=1)
        cell_bone = nearest_bone(centroids, jp, parents)
        if skin_indices is not None and skin_weights is not None:
            si = np.asarray(skin_indices, dtype=np.int64).reshape(len(p), -1)
            sw = np.asarray(skin_weights, dtype=np.float64).reshape(len(p), -1)
            if si.size and (si.min() < 0 or si.max() >= njoint):
                raise VdError(f"skin joint index out of range 0..{njoint - 1}")
            acc = sp.csr_matrix((sw.reshape(-1), (np.repeat(cell, si.shape[1]),
                                                  si.reshape(-1))),
                                shape=(len(tets), njoint)).toarray()
            has = acc.sum(axis=1) > 0
            cell_bone[has] = np.argmax(acc[has], axis=1)
        inc = sp.csr_matrix((np.ones(tets.size), (tets.reshape(-1), np.repeat(cell_bone, 4))),
                            shape=(len(verts), njoint)).toarray()
        weights = inc / inc.sum(axis=1, keepdims=True)
    return Lattice(verts, tets, cell_bone, joints, weights, cell, bary)


def lattice_for_mesh(points: np.ndarray, triangles: np.ndarray | None = None, skeleton=None,
                     binding=None, **kwargs) -> Lattice:
    """:func:`build_lattice` for a mesh and an optional
    :class:`vdusd.authoring.posing.skeleton.Skeleton`
    (bind pose joint positions) and :class:`~vdusd.authoring.posing.skeleton.SkinBinding` (its
    geomBindTransform is applied to the points; its influences pick the cells' bones)."""
    p = np.asarray(points, dtype=np.float64)
    si = sw = None
    if binding is not None:
        g = np.asarray(binding.geom_bind, dtype=np.float64)
        p = p @ g[:3, :3] + g[3, :3]
        si, sw = binding.expanded(len(p))
    if skeleton is None:
        return build_lattice(p, triangles, **kwargs)
    return build_lattice(p, triangles, joint_positions=skeleton.bind_world[:, 3, :3],
                         parents=skeleton.parents, joints=skeleton.joints,
                         skin_indices=si, skin_weights=sw, **kwargs)


# ----------------------------------------------------------------------------------------------
# Embedding in an arbitrary tetrahedral mesh
# ----------------------------------------------------------------------------------------------


def embed_points(vertices: np.ndarray, tets: np.ndarray, points: np.ndarray, *,
                 chunk: int = 2_000_000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Locate points (n, 3) in any tetrahedral mesh (vertices (V, 3), tets (C, 4)): returns
    (cell (n,), barycentric coordinates (n, 4), inside (n,) bool).

    Uniform-grid accelerated: every tet is registered in the grid cells its bounding box
    overlaps; a point is tested against the tets of its grid cell (vectorised barycentric
    test) and takes the one whose smallest coordinate is largest, so a point on a shared face
    gets exactly one cell. A point inside no tet (``inside`` False) gets the nearest tet in that
    sense among the tets of its grid cell and the 8 tets with the nearest centroids; its
    coordinates then extrapolate (one is negative)."""
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(tets, dtype=np.int64)
    q = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if t.ndim != 2 or t.shape[1] != 4 or len(t) == 0:
        raise VdError(f"tets have shape {t.shape}, expected (C > 0, 4)")
    corners = v[t]  # (C, 4, 3)
    T = np.swapaxes(corners[:, 1:] - corners[:, :1], 1, 2)  # columns v1-v0, v2-v0, v3-v0
    det = np.linalg.det(T)
    good = np.abs(det) > 1e-300
    Tinv = np.zeros_like(T)
    Tinv[good] = np.linalg.inv(T[good])
    lo, hi = corners.min(axis=1), corners.max(axis=1)
    g = float(np.median(np.max(hi - lo, axis=1)))
    g = g if g > 0 else 1.0
    origin = np.minimum(lo.min(axis=0), q.min(axis=0) if len(q) else lo.min(axis=0))
    dims = np.floor((np.maximum(hi.max(axis=0), q.max(axis=0) if len(q) else 0) - origin) / g
                    ).astype(np.int64) + 1
    glo = np.floor((lo - origin) / g).astype(np.int64)
    ghi = np.floor((hi - origin) / g).astype(np.int64)
    span = ghi - glo + 1
    per = np.prod(span, axis=1)
    tet_id = np.repeat(np.arange(len(t)), per)
    k = np.arange(per.sum()) - np.repeat(np.cumsum(per) - per, per)
    sy, sz = span[tet_id, 1], span[tet_id, 2]
    ci = glo[tet_id, 0] + k // (sy * sz)
    cj = glo[tet_id, 1] + (k // sz) % sy
    ck = glo[tet_id, 2] + k % sz
    key = (ci * dims[1] + cj) * dims[2] + ck
    order = np.argsort(key, kind="stable")
    key, tet_id = key[order], tet_id[order]

    def bary_of(pt_idx: np.ndarray, tet_idx: np.ndarray) -> np.ndarray:
        rel = q[pt_idx] - corners[tet_idx, 0]
        l123 = np.einsum("nij,nj->ni", Tinv[tet_idx], rel)
        return np.column_stack([1.0 - l123.sum(axis=1), l123])

    n = len(q)
    best_score = np.full(n, -np.inf)
    best_cell = np.zeros(n, dtype=np.int64)
    best_bary = np.zeros((n, 4))
    pg = np.floor((q - origin) / g).astype(np.int64)
    inside_grid = np.all((pg >= 0) & (pg < dims), axis=1)
    pkey = np.where(inside_grid, (pg[:, 0] * dims[1] + pg[:, 1]) * dims[2] + pg[:, 2], -1)
    start = np.searchsorted(key, pkey, side="left")
    stop = np.searchsorted(key, pkey, side="right")
    cnt = np.where(pkey >= 0, stop - start, 0)

    def consider(pt_idx: np.ndarray, tet_idx: np.ndarray) -> None:
        b = bary_of(pt_idx, tet_idx)
        score = np.where(good[tet_idx], b.min(axis=1), -np.inf)
        # per point, the candidate with the largest score (ties: the smallest tet index)
        o = np.lexsort((-tet_idx, score, pt_idx))
        pi = pt_idx[o]
        last = np.flatnonzero(np.r_[pi[1:] != pi[:-1], True])
        o, pi = o[last], pi[last]
        better = score[o] > best_score[pi]
        o, pi = o[better], pi[better]
        best_score[pi] = score[o]
        best_cell[pi] = tet_idx[o]
        best_bary[pi] = b[o]

    pts_all = np.arange(n)
    boundaries = np.cumsum(cnt)
    first = 0
    while first < n:
        # chunk of points whose candidate pairs fit in `chunk`
        base = boundaries[first - 1] if first else 0
        last = int(np.searchsorted(boundaries, base + chunk, side="right"))
        last = max(last, first + 1)
        sel = pts_all[first:last]
        c = cnt[sel]
        pi = np.repeat(sel, c)
        off = np.arange(c.sum()) - np.repeat(np.cumsum(c) - c, c)
        ti = tet_id[np.repeat(start[sel], c) + off]
        if pi.size:
            consider(pi, ti)
        first = last
    inside = best_score >= -1e-9
    if not np.all(inside):
        from scipy.spatial import cKDTree

        out_idx = np.flatnonzero(~inside)
        kk = min(8, len(t))
        _, nn = cKDTree(corners.mean(axis=1)).query(q[out_idx], k=kk)
        nn = np.asarray(nn).reshape(len(out_idx), kk)
        consider(np.repeat(out_idx, kk), nn.reshape(-1))
    return best_cell, best_bary, inside


# ----------------------------------------------------------------------------------------------
# USD I/O
# ----------------------------------------------------------------------------------------------


def _file(stage: Usd.Stage) -> str:
    layer = stage.GetRootLayer()
    return layer.realPath or layer.identifier


def default_lattice_path(mesh_path: str | Sdf.Path) -> Sdf.Path:
    """Where :func:`write_lattice` puts the TetMesh by default: a sibling of the mesh named
    ``<mesh name>Lattice``."""
    mp = Sdf.Path(str(mesh_path))
    return mp.GetParentPath().AppendChild(mp.name + "Lattice")


def write_lattice(stage: Usd.Stage, mesh_path: str | Sdf.Path, lattice: Lattice,
                  lattice_path: str | Sdf.Path | None = None) -> UsdGeom.TetMesh:
    """Author `lattice` in the stage's edit target: a UsdGeom.TetMesh (purpose guide) at
    `lattice_path` (default :func:`default_lattice_path`) with the mesh's local transform,
    its bone association and vertex weights, and on the Mesh the embedding primvars and the
    ``vd:lattice`` relationship (see the module docstring for names and types)."""
    mp = Sdf.Path(str(mesh_path))
    prim = stage.GetPrimAtPath(mp)
    if not prim or not prim.IsA(UsdGeom.PointBased):
        raise VdError("expected a Mesh to attach the lattice to", file=_file(stage), prim=str(mp))
    pts = UsdGeom.PointBased(prim).GetPointsAttr().Get()
    if pts is None or len(pts) != lattice.num_points:
        raise VdError(f"mesh has {0 if pts is None else len(pts)} points, the lattice embeds "
                      f"{lattice.num_points}", file=_file(stage), prim=str(mp))
    lp = default_lattice_path(mp) if lattice_path is None else Sdf.Path(str(lattice_path))
    tet = UsdGeom.TetMesh.Define(stage, lp)
    LatticeAPI.Apply(tet.GetPrim())  # declares the bones and weights below
    tet.CreatePurposeAttr(UsdGeom.Tokens.guide)
    tet.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    tet.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(lattice.points.astype(np.float32)))
    tet.CreateTetVertexIndicesAttr(Vt.Vec4iArray.FromNumpy(lattice.tets.astype(np.int32)))
    tet.CreateSurfaceFaceVertexIndicesAttr(
        Vt.Vec3iArray.FromNumpy(lattice.surface_faces().astype(np.int32)))
    lo, hi = lattice.points.min(axis=0), lattice.points.max(axis=0)
    tet.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([lo, hi]).astype(np.float32)))
    tet.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set(
        Vt.Vec3fArray([Gf.Vec3f(0.2, 0.6, 1.0)]))
    tet.CreateDisplayOpacityPrimvar(UsdGeom.Tokens.constant).Set(Vt.FloatArray([0.25]))
    local = UsdGeom.Xformable(prim).GetLocalTransformation()
    if local != Gf.Matrix4d(1.0):
        tet.ClearXformOpOrder()
        tet.AddTransformOp().Set(local)
    pv = UsdGeom.PrimvarsAPI(tet.GetPrim())
    pv.CreatePrimvar(PV_BONE, Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.uniform).Set(
        Vt.IntArray.FromNumpy(lattice.cell_bone.astype(np.int32)))
    tet.GetPrim().CreateAttribute(ATTR_JOINTS, Sdf.ValueTypeNames.TokenArray,
                                  custom=False, variability=Sdf.VariabilityUniform).Set(
        Vt.TokenArray(list(lattice.joints)))
    w = lattice.vertex_weights
    k = max(1, int((w > 0).sum(axis=1).max())) if w.shape[1] else 1
    if w.shape[1]:
        order = np.argsort(-w, axis=1, kind="stable")[:, :k]
        widx = order.astype(np.int32)
        wval = np.take_along_axis(w, order, axis=1).astype(np.float32)
        widx[wval == 0] = 0
    else:
        widx = np.zeros((len(w), 1), np.int32)
        wval = np.zeros((len(w), 1), np.float32)
    ji = pv.CreatePrimvar(PV_JOINT_INDICES, Sdf.ValueTypeNames.IntArray,
                          UsdGeom.Tokens.vertex, k)
    ji.Set(Vt.IntArray.FromNumpy(widx.reshape(-1)))
    jw = pv.CreatePrimvar(PV_JOINT_WEIGHTS, Sdf.ValueTypeNames.FloatArray,
                          UsdGeom.Tokens.vertex, k)
    jw.Set(Vt.FloatArray.FromNumpy(wval.reshape(-1)))
    LatticeBindingAPI.Apply(prim)  # declares the embedding primvars and vd:lattice
    mpv = UsdGeom.PrimvarsAPI(prim)
    mpv.CreatePrimvar(PV_CELL, Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.vertex).Set(
        Vt.IntArray.FromNumpy(lattice.cell.astype(np.int32)))
    mpv.CreatePrimvar(PV_BARY, Sdf.ValueTypeNames.Float4Array, UsdGeom.Tokens.vertex).Set(
        Vt.Vec4fArray.FromNumpy(lattice.bary.astype(np.float32)))
    prim.CreateRelationship(REL_LATTICE, custom=False).SetTargets([lp])
    return tet


def _bind_space_rest_points(prim: Usd.Prim, variant_set: str | None) -> np.ndarray:
    """(N, 3) float64: the mesh's base points (:func:`vdusd.schema.pose_variants.base_points`,
    independent of the selected pose variant) times its geomBindTransform when authored —
    the points a lattice built by :func:`lattice_for_mesh` embeds."""
    if variant_set is None:
        variant_set = pose_variant_set(prim)
    pts = base_points(prim, variant_set)
    gb_attr = UsdSkel.BindingAPI(prim).GetGeomBindTransformAttr()
    gb = gb_attr.Get() if gb_attr and gb_attr.HasAuthoredValue() else None
    if gb is not None:
        g = np.array(gb, dtype=np.float64).reshape(4, 4)
        pts = pts @ g[:3, :3] + g[3, :3]
    return pts


def read_lattice(stage: Usd.Stage, mesh_path: str | Sdf.Path, *,
                 variant_set: str | None = None) -> Lattice | None:
    """Read the lattice of the Mesh at `mesh_path` written by :func:`write_lattice`; None when
    the mesh has no ``vd:lattice`` relationship. A TetMesh without embedding primvars on the
    mesh is embedded with :func:`embed_points` on the mesh's base (rest) points — authored
    outside the pose variant set `variant_set` (default: the mesh's ``vd:poseVariantSet``,
    else ``vdPose``) or in its ``rest`` variant, whatever variant is selected — in bind space
    (times the UsdSkel geomBindTransform when one is authored), where the lattice lives.
    Raises VdError (file, prim, value) on inconsistent data."""
    file = _file(stage)
    mp = Sdf.Path(str(mesh_path))
    prim = stage.GetPrimAtPath(mp)
    if not prim or not prim.IsA(UsdGeom.PointBased):
        raise VdError("expected a Mesh", file=file, prim=str(mp))
    rel = prim.GetRelationship(REL_LATTICE)
    if not rel or not rel.GetTargets():
        return None
    lp = rel.GetTargets()[0]
    tprim = stage.GetPrimAtPath(lp)
    if not tprim or not tprim.IsA(UsdGeom.TetMesh):
        raise VdError(f"vd:lattice targets {lp}, which is not a TetMesh", file=file,
                      prim=str(mp))
    tet = UsdGeom.TetMesh(tprim)
    spts = tet.GetPointsAttr().Get()
    tidx = tet.GetTetVertexIndicesAttr().Get()
    if not spts or not tidx:
        raise VdError("lattice TetMesh has no points or tetVertexIndices", file=file,
                      prim=str(lp))
    points = np.array(spts, dtype=np.float64).reshape(-1, 3)
    tets = np.array(tidx, dtype=np.int64).reshape(-1, 4)
    pv = UsdGeom.PrimvarsAPI(tprim)
    bone_pv = pv.GetPrimvar(PV_BONE)
    bone = (np.array(bone_pv.Get(), dtype=np.int64) if bone_pv and bone_pv.HasAuthoredValue()
            else np.full(len(tets), -1, np.int64))
    jattr = tprim.GetAttribute(ATTR_JOINTS)
    joints = tuple(str(j) for j in (jattr.Get() or [])) if jattr else ()
    weights = np.zeros((len(points), len(joints)))
    ji, jw = pv.GetPrimvar(PV_JOINT_INDICES), pv.GetPrimvar(PV_JOINT_WEIGHTS)
    if joints and ji and jw and ji.HasAuthoredValue() and jw.HasAuthoredValue():
        k = ji.GetElementSize()
        idx = np.array(ji.Get(), dtype=np.int64)
        val = np.array(jw.Get(), dtype=np.float32)
        if idx.size != len(points) * k or val.size != idx.size:
            raise VdError(f"lattice joint weights hold {val.size} values, expected "
                          f"{len(points) * k}", file=file, prim=str(lp))
        if idx.size and (idx.min() < 0 or idx.max() >= len(joints)):
            raise VdError(f"lattice joint index {int(idx.max())} out of range "
                          f"0..{len(joints) - 1}", file=file, prim=str(lp))
        rows = np.repeat(np.arange(len(points)), k)
        np.add.at(weights, (rows, idx), val.astype(np.float64))
        weights = weights.astype(np.float32)
    if bone.shape[0] != len(tets):
        raise VdError(f"{PV_BONE} has {bone.shape[0]} values for {len(tets)} tets", file=file,
                      prim=str(lp))
    mpv = UsdGeom.PrimvarsAPI(prim)
    cpv, bpv = mpv.GetPrimvar(PV_CELL), mpv.GetPrimvar(PV_BARY)
    mesh_pts = UsdGeom.PointBased(prim).GetPointsAttr().Get()
    npts = 0 if mesh_pts is None else len(mesh_pts)
    if cpv and bpv and cpv.HasAuthoredValue() and bpv.HasAuthoredValue():
        cell = np.array(cpv.Get(), dtype=np.int64)
        bary = np.array(bpv.Get(), dtype=np.float32).reshape(-1, 4)
        if cell.shape[0] != npts or bary.shape[0] != npts:
            raise VdError(f"lattice embedding holds {cell.shape[0]} cells / {bary.shape[0]} "
                          f"barycentric coordinates for {npts} mesh points", file=file,
                          prim=str(mp))
        if cell.size and (cell.min() < 0 or cell.max() >= len(tets)):
            raise VdError(f"{PV_CELL} value out of range 0..{len(tets) - 1}", file=file,
                          prim=str(mp))
    else:
        cell, bary, _inside = embed_points(points, tets, _bind_space_rest_points(prim,
                                                                                 variant_set))
    try:
        return Lattice(points, tets, bone, joints, weights, cell, bary)
    except VdError as exc:
        raise VdError(str(exc), file=file, prim=str(lp)) from None
