"""Smooth vertex normals of polygon meshes, vectorised (for baking meshes with authored normals)."""

from __future__ import annotations

import numpy as np
from scipy import sparse

from vdusd.mesh_topology import fan_triangulate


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
