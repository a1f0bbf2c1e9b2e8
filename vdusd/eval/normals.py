"""Smooth vertex normals of polygon meshes, vectorised (for baking meshes with authored normals)."""

from __future__ import annotations

import numpy as np


def fan_triangles(face_vertex_counts: np.ndarray, face_vertex_indices: np.ndarray,
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Fan-triangulate polygons: returns (T,3) point indices and the (T,) face index of each."""
    counts = np.asarray(face_vertex_counts, dtype=np.int64)
    idx = np.asarray(face_vertex_indices, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    ntri = np.maximum(counts - 2, 0)
    face = np.repeat(np.arange(len(counts)), ntri)
    k = np.arange(ntri.sum()) - np.repeat(np.cumsum(ntri) - ntri, ntri)
    base = starts[face]
    tris = np.stack([idx[base], idx[base + k + 1], idx[base + k + 2]], axis=1)
    return tris, face


class VertexNormals:
    """Area-weighted smooth normals for a fixed topology; ``compute(points)`` per frame.

    `interpolation` 'vertex' gives (N,3); 'faceVarying' gives one normal per face-vertex (the
    vertex normal of its point), matching the mesh's authored normals layout."""

    def __init__(self, face_vertex_counts: np.ndarray, face_vertex_indices: np.ndarray,
                 num_points: int, interpolation: str = "vertex") -> None:
        self.tris, _ = fan_triangles(face_vertex_counts, face_vertex_indices)
        self.n = int(num_points)
        self.interpolation = interpolation
        self.fvi = np.asarray(face_vertex_indices, dtype=np.int64)
        self._flat = self.tris.reshape(-1)

    def compute(self, points: np.ndarray) -> np.ndarray:
        """Unit normals (float32) for `points` (N,3); zero-area neighbourhoods give +Y."""
        p = np.asarray(points, dtype=np.float32)
        a, b, c = p[self.tris[:, 0]], p[self.tris[:, 1]], p[self.tris[:, 2]]
        fn = np.cross(b - a, c - a)
        rep = np.repeat(fn, 3, axis=0)
        out = np.empty((self.n, 3), dtype=np.float64)
        for axis in range(3):
            out[:, axis] = np.bincount(self._flat, weights=rep[:, axis], minlength=self.n)
        norm = np.linalg.norm(out, axis=1, keepdims=True)
        ok = norm[:, 0] > 1e-20
        out[ok] /= norm[ok]
        out[~ok] = (0.0, 1.0, 0.0)
        out = out.astype(np.float32)
        return out[self.fvi] if self.interpolation == "faceVarying" else out
