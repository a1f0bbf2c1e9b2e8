"""Normals of polygon meshes, vectorised: smooth vertex normals (:class:`VertexNormals`, for
meshes the project authors), and the mesh's own authored normals following a deformation
(:class:`NormalsMap`, :class:`BakeNormals`): pose variants and bakes keep the authored
attribute (``normals`` or ``primvars:normals``), interpolation and indices, hard edges stay
hard, and unmoved points keep their authored normals bit for bit."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pxr import Sdf, Usd, UsdGeom, Vt
from scipy import sparse

from vdusd.errors import VdError
from vdusd.mesh_topology import fan_triangulate
from vdusd.schema.pose_variants import (
    BaseNormals,
    base_points,
    read_base_normals,
    read_variant_values,
)
from vdusd.schema.query import TargetQuery


def fan_triangles(face_vertex_counts: np.ndarray, face_vertex_indices: np.ndarray,
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Fan-triangulate polygons: returns (T,3) point indices and the (T,) face index of each
    (:func:`vdusd.mesh_topology.fan_triangulate`)."""
    return fan_triangulate(face_vertex_counts, face_vertex_indices)


class VertexNormals:
    """Area-weighted smooth normals for a fixed topology; ``compute(points)`` per frame.

    `interpolation` 'vertex' or 'varying' gives (N,3); 'faceVarying' gives one normal per
    face-vertex (the vertex normal of its point); 'uniform' one per face (the area-weighted
    normal of the polygon) — matching the layout of the mesh's authored normals."""

    def __init__(self, face_vertex_counts: np.ndarray, face_vertex_indices: np.ndarray,
                 num_points: int, interpolation: str = "vertex") -> None:
        if interpolation not in ("vertex", "varying", "faceVarying", "uniform"):
            raise ValueError(f"normals interpolation {interpolation!r} is not supported")
        self.tris, tri_face = fan_triangles(face_vertex_counts, face_vertex_indices)
        self.num_faces = len(np.asarray(face_vertex_counts))
        self._tri_face = tri_face
        self.n = int(num_points)
        self.interpolation = interpolation
        self.fvi = np.asarray(face_vertex_indices, dtype=np.int64)
        t = len(self.tris)
        # (N, T) incidence: vertex normal = sum of its triangles' area-weighted normals
        self._incidence = sparse.csr_matrix(
            (np.ones(3 * t, dtype=np.float32), (self.tris.reshape(-1), np.repeat(np.arange(t), 3))),
            shape=(self.n, t))

    def compute(self, points: np.ndarray) -> np.ndarray:
        """Unit normals (float32) for `points` (N,3); zero-area neighbourhoods give +Y."""
        p = np.asarray(points, dtype=np.float32)
        a = p[self.tris[:, 0]]
        e1 = p[self.tris[:, 1]] - a
        e2 = p[self.tris[:, 2]] - a
        fn = np.empty_like(e1)  # cross product, written out: np.cross is slow on (T, 3)
        fn[:, 0] = e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1]
        fn[:, 1] = e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2]
        fn[:, 2] = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        if self.interpolation == "uniform":
            out = np.empty((self.num_faces, 3), dtype=np.float32)
            for axis in range(3):
                out[:, axis] = np.bincount(self._tri_face, weights=fn[:, axis],
                                           minlength=self.num_faces)
        else:
            out = np.asarray(self._incidence @ fn, dtype=np.float32)
        norm = np.sqrt(np.einsum("ij,ij->i", out, out))
        ok = norm > 1e-30
        out[ok] /= norm[ok, None]
        out[~ok] = (0.0, 1.0, 0.0)
        return out[self.fvi] if self.interpolation == "faceVarying" else out


# ----------------------------------------------------------------------------------------------
# authored normals that follow a deformation (pose variants and bakes)


class CornerFrames:
    """Per face corner of a fixed topology: its point, the next and previous point of its face
    (cyclic), and its face — for the local frame each corner spans with its two face edges."""

    def __init__(self, face_vertex_counts: np.ndarray, face_vertex_indices: np.ndarray) -> None:
        counts = np.asarray(face_vertex_counts, dtype=np.int64).reshape(-1)
        fvi = np.asarray(face_vertex_indices, dtype=np.int64).reshape(-1)
        if (counts.size and counts.min() < 1) or int(counts.sum()) != fvi.size:
            raise ValueError(f"faceVertexCounts (sum {int(counts.sum())}) do not match "
                             f"{fvi.size} faceVertexIndices")
        starts = np.cumsum(counts) - counts
        self.face = np.repeat(np.arange(counts.size, dtype=np.int64), counts)
        n = counts[self.face]
        local = np.arange(fvi.size, dtype=np.int64) - starts[self.face]
        first = starts[self.face]
        self.point = fvi
        self.next_point = fvi[first + (local + 1) % n]
        self.prev_point = fvi[first + (local - 1) % n]
        self.num_faces = int(counts.size)

    def frames(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(C, 3, 3) float64 orthonormal frames, columns (u, v, w): u along the edge to the next
        point, w the corner's normal (u × edge to the previous point), v = w × u; and (C,) bool
        where the corner is not degenerate (edges of non-zero length, not collinear)."""
        p = np.asarray(points, dtype=np.float64)
        o = p[self.point]
        e1 = p[self.next_point] - o
        e2 = p[self.prev_point] - o
        w = np.cross(e1, e2)
        l1 = np.sqrt(np.einsum("ij,ij->i", e1, e1))
        l2 = np.sqrt(np.einsum("ij,ij->i", e2, e2))
        lw = np.sqrt(np.einsum("ij,ij->i", w, w))
        ok = (l1 > 0) & (lw > 1e-12 * l1 * l2)
        safe1 = np.where(ok, l1, 1.0)[:, None]
        safew = np.where(ok, lw, 1.0)[:, None]
        u = e1 / safe1
        w = w / safew
        v = np.cross(w, u)
        return np.stack([u, v, w], axis=-1), ok


class NormalsMap:
    """How a mesh's authored normals (:class:`vdusd.schema.pose_variants.BaseNormals`) sit on
    its topology: which value each face corner reads (``corner_value``) and which points each
    value belongs to, so that they can follow a deformation and unmoved points keep theirs."""

    def __init__(self, base: BaseNormals, face_vertex_counts: np.ndarray,
                 face_vertex_indices: np.ndarray, num_points: int) -> None:
        self.base = base
        self.corners = CornerFrames(face_vertex_counts, face_vertex_indices)
        self.num_points = int(num_points)
        c = self.corners
        interp = base.interpolation
        if interp in ("vertex", "varying"):
            elem_of_corner, elem_of_point = c.point, np.arange(self.num_points)
        elif interp == "faceVarying":
            elem_of_corner = np.arange(c.point.size, dtype=np.int64)
            elem_of_point = None
        elif interp == "uniform":
            elem_of_corner, elem_of_point = c.face, None
        elif interp == "constant":
            elem_of_corner = np.zeros(c.point.size, dtype=np.int64)
            elem_of_point = np.zeros(self.num_points, dtype=np.int64)
        else:
            raise ValueError(f"normals interpolation {interp!r} is not supported")
        idx = base.indices
        flat_count = {"faceVarying": c.point.size, "uniform": c.num_faces, "constant": 1}.get(
            interp, self.num_points)
        expect = len(idx) if idx is not None else len(base.values)
        if expect != flat_count:
            raise ValueError(f"{base.name} has {expect} {interp} elements, the topology "
                             f"asks for {flat_count}")
        self._flat_corner = elem_of_corner
        self._flat_point = None if elem_of_point is None else np.asarray(elem_of_point,
                                                                         dtype=np.int64)
        if idx is not None:
            idx = np.asarray(idx, dtype=np.int64)
            if idx.size and (idx.min() < 0 or idx.max() >= len(base.values)):
                raise ValueError(f"{base.name}:indices reach outside its {len(base.values)} "
                                 "values")
            elem_of_corner = idx[elem_of_corner]
            elem_of_point = None if elem_of_point is None else idx[elem_of_point]
        self._corner_element = np.ascontiguousarray(self._flat_corner, dtype=np.int64)
        self._point_element = self._flat_point
        self.corner_value = np.ascontiguousarray(elem_of_corner, dtype=np.int64)
        # (value, point) pairs: a value is unmoved when all of its points are
        pv = [self.corner_value]
        pp = [c.point]
        if elem_of_point is not None:
            pv.append(np.asarray(elem_of_point, dtype=np.int64))
            pp.append(np.arange(self.num_points, dtype=np.int64))
        self._pair_value = np.concatenate(pv)
        self._pair_point = np.concatenate(pp)
        self.num_values = len(base.values)

    def flattened(self) -> NormalsMap:
        """The map of the same normals written flat (one value per element, no indices)."""
        if self.base.indices is None:
            return self
        b = self.base
        flat = BaseNormals(b.name, b.interpolation, b.flat(), None, b.layer)
        out = object.__new__(NormalsMap)
        out.base, out.corners, out.num_points = flat, self.corners, self.num_points
        idx = np.asarray(b.indices, dtype=np.int64)
        # element of each corner / point: invert the indexing (elements are what indices index)
        out.corner_value = self._corner_element
        out._corner_element = self._corner_element
        out._pair_value = np.concatenate([self._corner_element] + (
            [self._point_element] if self._point_element is not None else []))
        out._point_element = self._point_element
        out._pair_point = self._pair_point
        out.num_values = len(idx)
        return out

    def moved_values(self, moved_points: np.ndarray) -> np.ndarray:
        """(M,) bool: the values one of whose points is in `moved_points` ((N,) bool)."""
        hits = np.bincount(self._pair_value, weights=moved_points[self._pair_point],
                           minlength=self.num_values)
        return hits > 0

    def deformed(self, rest: np.ndarray, posed: np.ndarray) -> np.ndarray:
        """(M, 3) float32 unit normals of the pose `posed` (N, 3), in the authored layout: each
        corner's authored normal rotated by the rotation that takes the corner's rest frame
        (its two face edges, :meth:`CornerFrames.frames`) to its posed frame — exact for any
        rigid motion of a face, so hard edges stay hard — averaged over the corners that share
        a value (a vertex normal over its point's corners, an indexed value over the corners
        that reference it) and renormalised. Values none of whose points moved
        (:func:`moved_points`), and values all of whose corners are degenerate, keep their
        authored value bit for bit."""
        rest = np.asarray(rest, dtype=np.float64)
        posed = np.asarray(posed, dtype=np.float64)
        qr, ok_r = self.corners.frames(rest)
        qp, ok_p = self.corners.frames(posed)
        ok = ok_r & ok_p
        n = self.base.values.astype(np.float64)[self.corner_value]
        local = np.einsum("cji,cj->ci", qr, n)  # Qr^T n
        rotated = np.einsum("cij,cj->ci", qp, local)
        acc = np.empty((self.num_values, 3))
        weight = ok.astype(np.float64)
        for axis in range(3):
            acc[:, axis] = np.bincount(self.corner_value, weights=rotated[:, axis] * weight,
                                       minlength=self.num_values)
        norm = np.sqrt(np.einsum("ij,ij->i", acc, acc))
        out = self.base.values.copy()
        good = norm > 1e-12
        out[good] = (acc[good] / norm[good, None]).astype(np.float32)
        return self.keep_unmoved(out, rest, posed)

    def keep_unmoved(self, values: np.ndarray, rest: np.ndarray, posed: np.ndarray
                     ) -> np.ndarray:
        """`values` (M, 3) with every value none of whose points move between `rest` and
        `posed` (:func:`moved_points`) set to the authored value bit for bit."""
        moved = moved_points(rest, np.asarray(posed)[None])
        out = np.array(values, dtype=np.float32)
        still = ~self.moved_values(moved)
        out[still] = self.base.values[still]
        return out


UNMOVED_ULPS = 8
"""A point "does not move" when no coordinate of any pose differs from its base value by more
than this many float32 ulps of the mesh's largest base coordinate (the round-off of skinning a
point by identity transforms, e.g. UsdSkel at the bind pose: about 1 ulp)."""


def moved_points(rest: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """(N,) bool: the points of `rest` (N, 3) that some pose of `poses` (P, N, 3) moves by more
    than float32 round-off (:data:`UNMOVED_ULPS` ulps of the largest base coordinate)."""
    r = np.asarray(rest, dtype=np.float32)
    p = np.asarray(poses, dtype=np.float32).reshape(-1, *r.shape)
    if r.size == 0 or p.shape[0] == 0:
        return np.zeros(len(r), dtype=bool)
    scale = float(np.abs(r).max())
    tol = np.float32(UNMOVED_ULPS * np.finfo(np.float32).eps * scale)
    moved = np.zeros(len(r), dtype=bool)
    diff = np.empty_like(r)
    for pose in p:  # one pose at a time: (N, 3) temporaries that stay in cache
        np.subtract(pose, r, out=diff)
        np.abs(diff, out=diff)
        moved |= (diff > tol).any(axis=1)
    return moved


def fold_to_values(nmap: NormalsMap, flat: np.ndarray) -> np.ndarray:
    """Per-element normals `flat` (E, 3) of an indexed primvar back to one per value: the
    renormalised mean of the elements that reference each value (exact when they agree, as
    under a rigid motion). Values no element references keep their authored value."""
    idx = np.asarray(nmap.base.indices, dtype=np.int64)
    f = np.asarray(flat, dtype=np.float64)
    acc = np.empty((nmap.num_values, 3))
    for axis in range(3):
        acc[:, axis] = np.bincount(idx, weights=f[:, axis], minlength=nmap.num_values)
    norm = np.sqrt(np.einsum("ij,ij->i", acc, acc))
    out = nmap.base.values.copy()
    good = norm > 1e-12
    out[good] = (acc[good] / norm[good, None]).astype(np.float32)
    return out


def normals_map(prim: Usd.Prim, base: BaseNormals, num_points: int) -> NormalsMap:
    """The :class:`NormalsMap` of Mesh `prim`'s `base` normals; VdError (naming the layer and
    prim) when they do not fit the mesh's topology."""
    mesh = UsdGeom.Mesh(prim)
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get() or [], dtype=np.int64)
    fvi = np.asarray(mesh.GetFaceVertexIndicesAttr().Get() or [], dtype=np.int64)
    try:
        return NormalsMap(base, counts, fvi, num_points)
    except ValueError as exc:
        raise VdError(str(exc), file=base.layer, prim=str(prim.GetPath())) from None



SHARED_TOLERANCE = 1e-5
"""Largest difference (unit vectors) between the posed normals of corners that share one
value of an indexed primvar for the value to stay shared: beyond it the pose cannot be written
per index and its normals are written flat, with the indices blocked."""


def _per_value(nmap: NormalsMap, flat: np.ndarray) -> np.ndarray | None:
    """`flat` (E, 3) folded to one normal per value of the indexed `nmap`
    (:func:`fold_to_values`) when every element agrees with its value to
    :data:`SHARED_TOLERANCE`, else None."""
    values = fold_to_values(nmap, flat)
    idx = np.asarray(nmap.base.indices, dtype=np.int64)
    diff = np.abs(values[idx].astype(np.float64) - np.asarray(flat, np.float64))
    return values if (diff.size == 0 or float(diff.max()) <= SHARED_TOLERANCE) else None


def follow_pose(prim: Usd.Prim, base: BaseNormals, rest: np.ndarray, posed: np.ndarray,
                skinned: np.ndarray | None = None) -> np.ndarray:
    """A pose variant's normals for Mesh `prim` in its authored layout: `skinned` — the flat
    normals (one per element: ``base.flat()`` skinned, e.g. by ``UsdSkel.SkinNormals``) — or,
    when None, the authored normals rotated by the deformation from `rest` to `posed`
    (:meth:`NormalsMap.deformed`). An indexed primvar gets one normal per value (the same
    indices stay valid) when the corners sharing each value agree (:func:`_per_value`), else
    one per element (written with the indices blocked; :func:`write_pose_variant` tells the
    two apart by their count). Values none of whose points move keep the authored value bit
    for bit. (M, 3) or (E, 3) float32."""
    nmap = normals_map(prim, base, len(rest))
    flat_map = nmap.flattened()
    if skinned is None or np.asarray(skinned).shape != (flat_map.num_values, 3):
        if base.indices is None:
            return nmap.deformed(rest, posed)
        flat = flat_map.deformed(rest, posed)
    else:
        flat = flat_map.keep_unmoved(np.asarray(skinned, dtype=np.float32), rest, posed)
    if base.indices is None:
        return flat
    values = _per_value(nmap, flat)
    return flat if values is None else nmap.keep_unmoved(values, rest, posed)


NORMALS_BLOCK = 1024
"""Values a :class:`BakeNormals` blends per step: a block's (frames, 3, values) float32 scratch
(384 KB at 32 frames) stays in a core's L2 cache, so the blend, the squared norms and the
renormalisation each read it from cache, and the frame's normals are written once."""


class BakeNormals:
    """The per-frame normals of one driven mesh in a bake: the key poses' normals blended with
    the points' pose weights and renormalised, in the mesh's authored attribute, interpolation
    and indices (flat values with the indices blocked when some pose cannot be written per
    index, `block_indices`). A frame whose weights are one-hot gets that pose's normals bit for
    bit; values none of whose points move in any pose (:func:`moved_points`) keep the authored
    value bit for bit. Nothing is recomputed per frame: per block of :data:`NORMALS_BLOCK`
    values, one (F, P') @ (P', 3B) product over the P' poses the frames use (the poses held
    component by component, x, y and z each contiguous), the squared norms and the
    renormalisation in cache, then one interleaved write of the block's normals."""

    def __init__(self, nmap: NormalsMap, pose_normals: np.ndarray, moved: np.ndarray,
                 chunk: int, *, block_indices: bool = False) -> None:
        self._setup(nmap.base, nmap.num_values, pose_normals, moved, chunk, block_indices)

    @classmethod
    def of_values(cls, base: BaseNormals, pose_normals: np.ndarray, moved: np.ndarray,
                  chunk: int) -> BakeNormals:
        """The BakeNormals of unindexed normals `base` with one value per element (no
        :class:`NormalsMap` needed): `pose_normals` (P, M, 3), `moved` (M,) bool the values
        some pose moves."""
        out = object.__new__(cls)
        out._setup(base, len(base.values), pose_normals, moved, chunk, False)
        return out

    def _setup(self, base: BaseNormals, num_values: int, pose_normals: np.ndarray,
               moved: np.ndarray, chunk: int, block_indices: bool) -> None:
        self.name = base.name
        self.interpolation = base.interpolation
        self.indices = base.indices
        self.block_indices = block_indices
        self.num_values = int(num_values)
        self._moved = np.flatnonzero(moved)
        self._all_moved = self._moved.size == self.num_values
        pn = np.ascontiguousarray(pose_normals, dtype=np.float32)
        self._poses = pn if self._all_moved else np.ascontiguousarray(pn[:, self._moved])
        poses, k = self._poses, self._moved.size
        b = max(1, min(NORMALS_BLOCK, k))
        nb = -(-k // b) if k else 0
        # (blocks, P, 3 * B): block j holds values j*B.. as x, y, z rows (zero padded)
        padded = np.zeros((len(pn), nb * b, 3), dtype=np.float32)
        padded[:, :k] = poses
        self._blocks = np.ascontiguousarray(
            padded.reshape(len(pn), nb, b, 3).transpose(1, 0, 3, 2)).reshape(nb, len(pn), 3 * b)
        self._block = b
        rows = max(1, chunk)
        self._buffer = np.empty((rows, self.num_values, 3), dtype=np.float32)
        if not self._all_moved:
            self._buffer[:] = base.values  # unmoved values never change
        self._scratch = self._buffer if self._all_moved else np.empty(
            (rows, k, 3), dtype=np.float32)
        self._soa = np.empty((rows, 3, b), dtype=np.float32)
        self._norm = np.empty((rows, b), dtype=np.float32)
        self._square = np.empty((rows, b), dtype=np.float32)

    def blend_many(self, pose_weights: np.ndarray) -> np.ndarray:
        """(F, M, 3) float32 unit normals for (F, P) pose weights (F <= the chunk size); a view
        of a reused buffer, valid until the next call."""
        w = np.ascontiguousarray(pose_weights, dtype=np.float32)
        f = w.shape[0]
        out = self._buffer[:f]
        if not self._moved.size:
            return out
        blended = self._scratch[:f]
        hot = np.flatnonzero((w == 1).sum(axis=1) == 1)
        used = np.flatnonzero(w.any(axis=0))  # poses some frame of the chunk uses
        wu = np.ascontiguousarray(w[:, used]) if used.size < w.shape[1] else None
        for j in range(0 if hot.size == f else len(self._blocks)):
            block = self._blocks[j]
            self._blend_block(w if wu is None else wu, block if wu is None else block[used],
                              blended, j)
        for i in hot:  # a key pose's own normals, bit for bit
            blended[i] = self._poses[int(np.flatnonzero(w[i] == 1)[0])]
        if not self._all_moved:
            out[:, self._moved] = blended
        return out

    def _blend_block(self, w: np.ndarray, block: np.ndarray, blended: np.ndarray, j: int
                     ) -> None:
        """Values of block `j` into `blended` (F, K, 3): (F, P') weights `w` times the block's
        (P', 3B) x/y/z rows of those poses, renormalised."""
        f = w.shape[0]
        b, k = self._block, self._moved.size
        soa, norm, square = self._soa[:f], self._norm[:f], self._square[:f]
        x, y, z = soa[:, 0], soa[:, 1], soa[:, 2]
        np.matmul(w, block, out=soa.reshape(f, -1))
        np.multiply(x, x, out=norm)
        np.multiply(y, y, out=square)
        norm += square
        np.multiply(z, z, out=square)
        norm += square
        np.sqrt(norm, out=norm)
        np.maximum(norm, np.float32(1e-30), out=norm)
        lo, hi = j * b, min(k, (j + 1) * b)
        n, dst = norm[:, :hi - lo], blended[:, lo:hi]
        np.divide(x[:, :hi - lo], n, out=dst[..., 0])
        np.divide(y[:, :hi - lo], n, out=dst[..., 1])
        np.divide(z[:, :hi - lo], n, out=dst[..., 2])

    def author_spec(self, prim_spec: Sdf.PrimSpec) -> Sdf.AttributeSpec:
        """Declare the normals attribute on the bake's over `prim_spec` (its interpolation, and
        for an indexed primvar ``:indices``: the authored indices, so the baked values per index
        read right whatever variant is selected, or a block for flat values); returns the spec
        to write the per-frame values into."""
        spec = Sdf.AttributeSpec(prim_spec, self.name, Sdf.ValueTypeNames.Normal3fArray)
        spec.SetInfo("interpolation", self.interpolation)
        if self.indices is not None or self.block_indices:
            idx = Sdf.AttributeSpec(prim_spec, f"{self.name}:indices", Sdf.ValueTypeNames.IntArray)
            idx.default = Sdf.ValueBlock() if self.block_indices else Vt.IntArray.FromNumpy(
                np.ascontiguousarray(self.indices, np.int32))
        return spec


def bake_normals(target: TargetQuery, pose_names: Sequence[str], pose_points: np.ndarray,
                 chunk: int) -> BakeNormals | None:
    """The :class:`BakeNormals` of driven mesh `target` for poses `pose_names` with points
    `pose_points` (P, N, 3); None when the mesh authors no normals. Each pose's normals are the
    ones its variant authors in the mesh's attribute (one per value, or for an indexed primvar
    one per element); a variant without them gets the authored normals rotated by its
    deformation (:func:`follow_pose`), computed once here. An indexed primvar stays indexed
    unless some pose holds (or needs) one normal per element: then every pose is expanded
    through the indices and the bake writes flat values with the indices blocked."""
    prim = target.prim
    base = read_base_normals(prim, target.variant_set)
    if base is None:
        return None
    rest = base_points(prim, target.variant_set).astype(np.float32)
    poses = np.asarray(pose_points, dtype=np.float32)
    authored = read_variant_values(prim, target.variant_set, list(pose_names), base.name,
                                   holder=target.variant_holder)
    values = [None if (vv := authored.get(name)) is None or vv.value is None
              else np.asarray(vv.value, np.float32) for name in pose_names]
    if (base.indices is None and base.interpolation in ("vertex", "varying")
            and len(base.values) == len(rest)
            and all(v is not None and v.shape == (len(rest), 3) for v in values)):
        # one value per point and every pose authors its own: value i moves with point i,
        # no topology needed
        out = np.stack(values) if values else np.empty((0, len(rest), 3), np.float32)
        return BakeNormals.of_values(base, out, moved_points(rest, poses), chunk)
    nmap = normals_map(prim, base, len(rest))
    flat_map = nmap.flattened()
    per_pose: list[np.ndarray] = []
    for i, value in enumerate(values):
        if value is not None and value.shape in ((nmap.num_values, 3),
                                                 (flat_map.num_values, 3)):
            per_pose.append(value)
        else:
            per_pose.append(follow_pose(prim, base, rest, poses[i]))
    moved = moved_points(rest, poses)
    flat = base.indices is not None and any(len(v) != nmap.num_values for v in per_pose)
    if flat:
        idx = np.asarray(base.indices, dtype=np.int64)
        per_pose = [v if len(v) == flat_map.num_values else v[idx] for v in per_pose]
        nmap = flat_map
    out = np.stack(per_pose) if per_pose else np.empty((0, nmap.num_values, 3), np.float32)
    return BakeNormals(nmap, out, nmap.moved_values(moved), chunk, block_indices=flat)
