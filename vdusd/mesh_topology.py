"""Polygon-mesh topology shared by every layer (evaluation, authoring, preview).

One module at the bottom of the package (it imports nothing of vdusd but the error type) so
that the normals of :mod:`vdusd.eval.normals`, the rasteriser of :mod:`vdusd.preview.raster`
and the deformation code triangulate a UsdGeomMesh the same way.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vdusd.errors import VdError

__all__ = ["fan_triangulate"]


def fan_triangulate(face_vertex_counts: ArrayLike, face_vertex_indices: ArrayLike
                    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Fan triangulation of polygon faces (UsdGeomMesh ``faceVertexCounts`` /
    ``faceVertexIndices``), vectorised.

    A face with n vertices (v0, v1, ..., v{n-1}) becomes the n - 2 triangles (v0, vk, vk+1),
    k = 1 .. n-2, in order; faces with fewer than 3 vertices give none. Returns
    ``(triangles, face)``: (T, 3) int64 point indices and (T,) int64 index of the face each
    triangle comes from. Raises VdError for a negative count or when the counts do not add up
    to the number of indices."""
    counts = np.asarray(face_vertex_counts, dtype=np.int64).reshape(-1)
    indices = np.asarray(face_vertex_indices, dtype=np.int64).reshape(-1)
    if counts.size and counts.min() < 0:
        raise VdError("faceVertexCounts has a negative count")
    if int(counts.sum()) != indices.size:
        raise VdError(f"faceVertexCounts add up to {int(counts.sum())} but there are "
                      f"{indices.size} faceVertexIndices")
    ntri = np.maximum(counts - 2, 0)
    total = int(ntri.sum())
    if total == 0:
        return np.zeros((0, 3), dtype=np.int64), np.zeros(0, dtype=np.int64)
    starts = np.cumsum(counts) - counts
    face = np.repeat(np.arange(counts.size, dtype=np.int64), ntri)
    k = np.arange(total, dtype=np.int64) - np.repeat(np.cumsum(ntri) - ntri, ntri)  # 0 .. n-3
    base = starts[face]
    tris = np.stack([indices[base], indices[base + k + 1], indices[base + k + 2]], axis=1)
    return tris, face
