"""vdusd.mesh_topology: the one fan triangulation shared by normals, rasteriser and deformation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pxr import Usd, UsdGeom

import vdusd
from vdusd.eval.normals import fan_triangles
from vdusd.mesh_topology import fan_triangulate
from vdusd.preview.raster import triangulate


def test_fans_written_out_by_hand():
    counts = [3, 4, 2, 5]  # a triangle, a quad, a degenerate 2-gon, a pentagon
    idx = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13]
    tris, face = fan_triangulate(counts, idx)
    assert tris.tolist() == [[0, 1, 2], [3, 4, 5], [3, 5, 6],
                             [9, 10, 11], [9, 11, 12], [9, 12, 13]]
    assert face.tolist() == [0, 1, 1, 3, 3, 3]
    assert tris.dtype == np.int64 and face.dtype == np.int64
    empty, none = fan_triangulate([2, 1], [0, 1, 2])
    assert empty.shape == (0, 3) and none.shape == (0,)


@settings(max_examples=40, deadline=None)
@given(counts=st.lists(st.integers(0, 9), min_size=0, max_size=30))
def test_every_copy_agrees(counts):
    idx = np.random.default_rng(len(counts)).permutation(max(sum(counts), 1))[:sum(counts)]
    tris, face = fan_triangulate(counts, idx)
    assert len(tris) == sum(max(c - 2, 0) for c in counts)
    np.testing.assert_array_equal(triangulate(counts, idx), tris)
    t2, f2 = fan_triangles(np.asarray(counts, dtype=np.int64), idx)
    np.testing.assert_array_equal(t2.reshape(-1, 3), tris)
    np.testing.assert_array_equal(f2, face)
    # each triangle's vertices belong to its own face
    starts = np.cumsum(counts) - np.asarray(counts, dtype=np.int64)
    for t, f in zip(tris, face, strict=True):
        own = set(idx[starts[f]:starts[f] + counts[f]].tolist())
        assert set(t.tolist()) <= own


def test_triangle_areas_of_a_mesh_file_equal_its_polygon_areas(tmp_path):
    """Convex planar polygons of a real Mesh, reopened from disk: the fan's triangles cover
    each polygon exactly (areas by the shoelace formula, computed here)."""
    path = tmp_path / "mesh.usda"
    stage = Usd.Stage.CreateNew(str(path))
    mesh = UsdGeom.Mesh.Define(stage, "/M")
    ang = np.linspace(0, 2 * np.pi, 7, endpoint=False)
    hexagon = np.column_stack([np.cos(ang), np.sin(ang), np.zeros(7)])[:6]
    square = np.array([[2, 0, 0], [3, 0, 0], [3, 1, 0], [2, 1, 0]], float)
    tri = np.array([[0, 2, 0], [1, 2, 0], [0, 3, 0]], float)
    pts = np.vstack([hexagon, square, tri])
    mesh.CreatePointsAttr(pts.tolist())
    mesh.CreateFaceVertexCountsAttr([6, 4, 3])
    mesh.CreateFaceVertexIndicesAttr(list(range(13)))
    stage.GetRootLayer().Save()
    fresh = Usd.Stage.Open(str(path))
    m = UsdGeom.Mesh(fresh.GetPrimAtPath("/M"))
    P = np.array(m.GetPointsAttr().Get(), dtype=float)
    tris, face = fan_triangulate(m.GetFaceVertexCountsAttr().Get(),
                                 m.GetFaceVertexIndicesAttr().Get())
    a, b, c = P[tris[:, 0]], P[tris[:, 1]], P[tris[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    per_face = np.bincount(face, weights=area, minlength=3)

    def shoelace(poly):
        x, y = poly[:, 0], poly[:, 1]
        return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))

    np.testing.assert_allclose(per_face, [shoelace(hexagon), 1.0, 0.5], rtol=1e-6)


def test_bad_counts_are_vderrors():
    with pytest.raises(vdusd.VdError, match="add up to 6 but there are 3"):
        fan_triangulate([3, 3], [0, 1, 2])
    with pytest.raises(vdusd.VdError, match="negative"):
        fan_triangulate([-1, 4], [0, 1, 2])
