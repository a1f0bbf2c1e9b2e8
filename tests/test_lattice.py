"""Tests of vdusd.authoring.deform.lattice: construction, embedding, skinning, USD round trip."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from pxr import Gf, Usd, UsdGeom
from scipy.spatial import Delaunay
from scipy.spatial.transform import Rotation

import vdusd  # noqa: F401  (registers the plugin before any USD work)
from vdusd.authoring.deform import lattice as lat
from vdusd.demo.figure import build_figure
from vdusd.errors import VdError


def _ellipsoid(subdiv: int = 3, radii=(0.3, 0.9, 0.25)) -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.creation.icosphere(subdivisions=subdiv)
    return np.asarray(m.vertices) * np.asarray(radii), np.asarray(m.faces)


def _row_matrix(rot: Rotation, t) -> np.ndarray:
    """USD row-vector 4x4 for p' = R p + t."""
    m = np.eye(4)
    m[:3, :3] = rot.as_matrix().T
    m[3, :3] = t
    return m


def _tet_barycentric(corners: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Barycentric coordinates of points p (n,3) in tets corners (n,4,3), by a 4x4 solve."""
    A = np.concatenate([np.swapaxes(corners, 1, 2), np.ones((len(p), 1, 4))], axis=1)
    rhs = np.concatenate([p, np.ones((len(p), 1))], axis=1)
    return np.linalg.solve(A, rhs[..., None])[..., 0]


# ----------------------------------------------------------------------------------------------
# construction and embedding
# ----------------------------------------------------------------------------------------------


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), cells=st.integers(60, 1500),
       padding=st.integers(0, 1))
def test_every_point_embedded_in_exactly_one_cell(seed: int, cells: int, padding: int) -> None:
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(400, 3)) * rng.uniform(0.1, 2.0, size=3) + rng.normal(size=3)
    # include points exactly on cube faces/edges of a regular grid (ties)
    pts[:20] = np.round(pts[:20], 1)
    L = lat.build_lattice(pts, target_cells=cells, padding=padding)
    assert L.cell.shape == (len(pts),)
    # the assigned cell really contains the point (coordinates from an independent 4x4 solve)
    corners = L.points[L.tets[L.cell]]
    b = _tet_barycentric(corners, pts)
    assert b.min() > -1e-6
    np.testing.assert_allclose(b, L.bary, atol=2e-6)
    np.testing.assert_allclose(np.einsum("nk,nkd->nd", L.bary, corners), pts, atol=2e-6)
    # brute force: how many cells contain each point strictly (no tie) -> exactly one
    allb = _tet_barycentric(np.repeat(L.points[L.tets][None], 50, 0).reshape(-1, 4, 3),
                            np.repeat(pts[-50:], L.num_cells, axis=0))
    inside = (allb.reshape(50, L.num_cells, 4).min(axis=2) > 1e-9).sum(axis=1)
    generic = np.asarray(L.bary[-50:].min(axis=1) > 1e-6)
    assert np.all(inside[generic] == 1)
    assert np.all(inside <= 1)


def test_lattice_is_conforming_and_positively_oriented() -> None:
    pts, faces = _ellipsoid()
    L = lat.build_lattice(pts, faces, target_cells=2000)
    corners = L.points[L.tets]
    vol = np.linalg.det(np.swapaxes(corners[:, 1:] - corners[:, :1], 1, 2)) / 6.0
    assert vol.min() > 0
    # Kuhn tets of equal cubes all have volume h^3 / 6 and fill the cubes without overlap
    h = np.cbrt(6 * vol.max())
    np.testing.assert_allclose(vol, h ** 3 / 6, rtol=1e-4)
    # conforming: each triangle is a face of one (boundary) or two (interior) cells
    local = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])
    key = np.sort(L.tets[:, local].reshape(-1, 3), axis=1)
    _, counts = np.unique(key, axis=0, return_counts=True)
    assert set(np.unique(counts)) <= {1, 2}
    # the boundary is a closed surface: every boundary edge is shared by two boundary faces
    sf = L.surface_faces()
    edges = np.sort(np.concatenate([sf[:, [0, 1]], sf[:, [1, 2]], sf[:, [2, 0]]]), axis=1)
    _, ecounts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(ecounts % 2 == 0)
    # outward winding: the surface encloses positive volume (divergence theorem)
    a, b, c = (L.points[sf[:, i]] for i in range(3))
    enclosed = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0
    np.testing.assert_allclose(enclosed, vol.sum(), rtol=1e-6)


def test_lattice_encloses_solid_mesh_and_matches_target_size() -> None:
    pts, faces = _ellipsoid(4)
    L = lat.build_lattice(pts, faces, target_cells=3000)
    assert 0.6 * 3000 < L.num_cells < 1.6 * 3000
    # the centre of the ellipsoid (no mesh point near it) is inside the lattice: it is solid
    _c, b, inside = lat.embed_points(L.points, L.tets, np.zeros((1, 3)))
    assert inside[0] and b.min() >= -1e-12
    # every mesh point inside its cell
    assert L.bary.min() >= -1e-7


def test_nearest_bone_of_a_straight_chain() -> None:
    joints = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 2.0, 0.0]])
    parents = np.array([-1, 0, 1])
    y = np.array([-0.3, 0.2, 0.8, 1.2, 1.9, 2.2, 2.4, 3.5])
    probes = np.column_stack([np.full_like(y, 0.1), y, np.zeros_like(y)])
    # joint 0 owns [0,1], joint 1 owns [1,2], leaf joint 2 owns [2, 2.5]
    expected = [0, 0, 0, 1, 1, 2, 2, 2]
    assert lat.nearest_bone(probes, joints, parents).tolist() == expected


def test_cells_get_their_bone_and_vertices_blend_incident_cells() -> None:
    pts, faces = _ellipsoid(3, radii=(0.2, 1.0, 0.2))
    joints = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    L = lat.build_lattice(pts, faces, joint_positions=joints, parents=np.array([-1, 0, 1]),
                          joints=("A", "A/B", "A/B/C"), target_cells=1500)
    centroid_y = L.points[L.tets].mean(axis=1)[:, 1]
    assert np.all(L.cell_bone[centroid_y < -0.05] == 0)
    assert np.all(L.cell_bone[(centroid_y > 0.05) & (centroid_y < 0.95)] == 1)
    # vertex weights = fraction of incident cells of each bone
    inc = np.zeros((L.num_vertices, 3))
    for k in range(4):
        np.add.at(inc, (L.tets[:, k], L.cell_bone), 1.0)
    np.testing.assert_allclose(L.vertex_weights, inc / inc.sum(axis=1, keepdims=True),
                               atol=1e-7)
    assert np.any((L.vertex_weights > 0.1).sum(axis=1) == 2)  # shared vertices blend


def test_skin_weights_choose_the_cell_bone() -> None:
    pts, faces = _ellipsoid(3, radii=(0.2, 1.0, 0.2))
    joints = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 0.0]])
    # skin weights say: everything belongs to joint 1, whatever the distances
    idx = np.ones((len(pts), 1), np.int64)
    w = np.ones((len(pts), 1))
    L = lat.build_lattice(pts, faces, joint_positions=joints, parents=np.array([-1, 0]),
                          joints=("A", "A/B"), skin_indices=idx, skin_weights=w,
                          target_cells=800)
    has_points = np.isin(np.arange(L.num_cells), L.cell)
    assert np.all(L.cell_bone[has_points] == 1)


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_embed_points_agrees_with_scipy_delaunay(seed: int) -> None:
    rng = np.random.default_rng(seed)
    verts = rng.uniform(-1, 1, size=(60, 3))
    tri = Delaunay(verts)
    tets = tri.simplices.copy()
    q = rng.uniform(-1.2, 1.2, size=(300, 3))
    cell, bary, inside = lat.embed_points(verts, tets, q)
    expected = tri.find_simplex(q)
    assert np.array_equal(inside, expected >= 0)
    np.testing.assert_allclose(np.einsum("nk,nkd->nd", bary, verts[tets[cell]]), q,
                               atol=1e-9)
    ok = inside
    b_ref = _tet_barycentric(verts[tets[expected[ok]]], q[ok])
    # same cell as scipy up to ties on shared faces (then both contain the point)
    same = cell[ok] == expected[ok]
    assert np.all(same | (b_ref.min(axis=1) < 1e-9))


def test_bad_inputs_raise() -> None:
    with pytest.raises(VdError):
        lat.build_lattice(np.zeros((0, 3)))
    with pytest.raises(VdError):
        lat.build_lattice(np.array([[0, 0, 0], [1, 1, np.nan]]))
    with pytest.raises(VdError):
        lat.build_lattice(np.random.default_rng(0).normal(size=(10, 3)), cell_size=-1.0)


# ----------------------------------------------------------------------------------------------
# lattice skinning
# ----------------------------------------------------------------------------------------------


def _arm() -> tuple[np.ndarray, np.ndarray, lat.Lattice]:
    """A capsule along +x from 0 to 2 with a two-bone chain (shoulder at 0, elbow at 1)."""
    m = trimesh.creation.capsule(height=2.0, radius=0.2, count=[24, 24])
    pts = np.asarray(m.vertices)[:, [2, 1, 0]] + [1.0, 0.0, 0.0]  # axis z -> x
    joints = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    L = lat.build_lattice(pts, np.asarray(m.faces), joint_positions=joints,
                          parents=np.array([-1, 0]), joints=("Shoulder", "Shoulder/Elbow"),
                          target_cells=1500)
    return pts, np.asarray(m.faces), L


@settings(max_examples=20, deadline=None)
@given(rotvec=st.lists(st.floats(-3, 3), min_size=3, max_size=3),
       t=st.lists(st.floats(-5, 5), min_size=3, max_size=3))
def test_rigid_motion_of_all_bones_moves_mesh_rigidly(rotvec, t) -> None:
    pts, _, L = _arm()
    M = _row_matrix(Rotation.from_rotvec(rotvec), t)
    _, q = L.skin(np.stack([M, M]))
    expected = L.interpolate(L.points) @ M[:3, :3] + M[3, :3]
    np.testing.assert_allclose(q, expected, atol=1e-9)
    np.testing.assert_allclose(q, pts @ M[:3, :3] + M[3, :3], atol=2e-6)


def test_bending_the_elbow_moves_the_forearm_with_the_bone() -> None:
    pts, _, L = _arm()
    bend = Rotation.from_euler("z", 60, degrees=True)
    elbow = np.array([1.0, 0.0, 0.0])
    # skinning transform of the elbow: rotate about the elbow joint
    M_elbow = _row_matrix(bend, elbow - bend.apply(elbow))
    _, q = L.skin(np.stack([np.eye(4), M_elbow]))
    # points whose cell's vertices are all fully weighted to one bone move rigidly with it
    w_cell = L.vertex_weights[L.tets[L.cell]]  # (N, 4, 2)
    only_elbow = np.all(w_cell[:, :, 1] == 1.0, axis=1)
    only_shoulder = np.all(w_cell[:, :, 0] == 1.0, axis=1)
    assert only_elbow.sum() > 50 and only_shoulder.sum() > 50
    np.testing.assert_allclose(q[only_elbow], bend.apply(pts[only_elbow] - elbow) + elbow,
                               atol=2e-6)
    np.testing.assert_allclose(q[only_shoulder], pts[only_shoulder], atol=2e-6)
    # the tip of the forearm turned by 60 degrees about the elbow
    tip = np.argmax(pts[:, 0])
    np.testing.assert_allclose(q[tip], bend.apply(pts[tip] - elbow) + elbow, atol=2e-6)


def test_skinning_is_continuous_across_cell_faces() -> None:
    _, _, L = _arm()
    rng = np.random.default_rng(3)
    local = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])
    faces = L.tets[:, local].reshape(-1, 3)
    key = np.sort(faces, axis=1)
    order = np.lexsort(key.T[::-1])
    k = key[order]
    dup = np.flatnonzero(np.all(k[1:] == k[:-1], axis=1))[:40]
    cells_a, cells_b = order[dup] // 4, order[dup + 1] // 4
    # a random point on each shared face, expressed in both cells
    tri = k[dup]
    fw = rng.dirichlet(np.ones(3), size=len(dup))
    p = np.einsum("nk,nkd->nd", fw, L.points[tri])
    ba = _tet_barycentric(L.points[L.tets[cells_a]], p)
    bb = _tet_barycentric(L.points[L.tets[cells_b]], p)
    two = lat.Lattice(L.points, L.tets, L.cell_bone, L.joints, L.vertex_weights,
                      np.concatenate([cells_a, cells_b]), np.concatenate([ba, bb]))
    M = _row_matrix(Rotation.from_euler("z", 45, degrees=True), [0.5, 0.0, 0.0])
    _S, q = two.skin(np.stack([np.eye(4), M]))
    n = len(dup)
    np.testing.assert_allclose(q[:n], q[n:], atol=1e-6)


def test_figure_lattice_embeds_every_point() -> None:
    fig = build_figure("small")
    L = lat.lattice_for_mesh(fig.points, fig.triangles, fig.skeleton, target_cells=2000)
    assert L.num_points == len(fig.points)
    assert L.joints == fig.skeleton.joints
    assert L.bary.min() >= -1e-7
    np.testing.assert_allclose(L.interpolate(L.points), fig.points, atol=1e-5)
    # identity pose: skinned lattice reproduces the rest mesh
    skin = fig.skeleton.skinning_transforms(fig.skeleton.rest_local)
    _, q = L.skin(skin)
    np.testing.assert_allclose(q, fig.points, atol=1e-5)


# ----------------------------------------------------------------------------------------------
# USD
# ----------------------------------------------------------------------------------------------


def test_lattice_round_trips_through_usd(tmp_path) -> None:
    pts, faces, L = _arm()
    path = tmp_path / "arm.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.Xform.Define(stage, "/Char")
    mesh = UsdGeom.Mesh.Define(stage, "/Char/Arm")
    mesh.CreatePointsAttr(pts.astype(np.float32))
    mesh.CreateFaceVertexCountsAttr(np.full(len(faces), 3, np.int32))
    mesh.CreateFaceVertexIndicesAttr(faces.reshape(-1).astype(np.int32))
    mesh.AddTranslateOp().Set(Gf.Vec3d(0.0, 1.5, 0.0))
    tet = lat.write_lattice(stage, "/Char/Arm", L)
    stage.GetRootLayer().Save()
    del stage

    fresh = Usd.Stage.Open(str(path))
    back = lat.read_lattice(fresh, "/Char/Arm")
    assert back is not None
    for name in ("points", "tets", "cell_bone", "vertex_weights", "cell", "bary"):
        assert np.array_equal(getattr(back, name), getattr(L, name)), name
    assert back.joints == L.joints
    tprim = fresh.GetPrimAtPath(tet.GetPath())
    tm = UsdGeom.TetMesh(tprim)
    assert UsdGeom.Imageable(tprim).ComputePurpose() == UsdGeom.Tokens.guide
    assert len(UsdGeom.TetMesh.FindInvertedElements(tm, Usd.TimeCode.Default())) == 0
    usd_faces = np.array(UsdGeom.TetMesh.ComputeSurfaceFaces(tm, Usd.TimeCode.Default()))
    ours = np.array(tm.GetSurfaceFaceVertexIndicesAttr().Get())

    def canon(f):  # rotate each triangle so its smallest index comes first (keeps winding)
        f = np.asarray(f).reshape(-1, 3)
        r = np.argmin(f, axis=1)
        f = np.stack([np.roll(row, -k) for row, k in zip(f, r, strict=True)])
        return f[np.lexsort(f.T[::-1])]

    assert np.array_equal(canon(usd_faces), canon(ours))
    # the guide sits where the mesh is
    w_mesh = UsdGeom.Xformable(fresh.GetPrimAtPath("/Char/Arm")).ComputeLocalToWorldTransform(0)
    w_tet = UsdGeom.Xformable(tprim).ComputeLocalToWorldTransform(0)
    assert w_mesh == w_tet


def test_read_lattice_without_lattice_and_with_bad_embedding(tmp_path) -> None:
    pts, _faces, L = _arm()
    stage = Usd.Stage.CreateInMemory()
    mesh = UsdGeom.Mesh.Define(stage, "/Arm")
    mesh.CreatePointsAttr(pts.astype(np.float32))
    assert lat.read_lattice(stage, "/Arm") is None
    lat.write_lattice(stage, "/Arm", L)
    cell = UsdGeom.PrimvarsAPI(mesh.GetPrim()).GetPrimvar(lat.PV_CELL)
    bad = np.array(cell.Get())
    bad[0] = L.num_cells + 5
    cell.Set(bad)
    with pytest.raises(VdError, match="out of range"):
        lat.read_lattice(stage, "/Arm")
    # without embedding primvars the mesh is embedded from its points
    UsdGeom.PrimvarsAPI(mesh.GetPrim()).RemovePrimvar(lat.PV_CELL)
    back = lat.read_lattice(stage, "/Arm")
    np.testing.assert_allclose(back.interpolate(back.points), pts, atol=1e-5)


@pytest.mark.parametrize("base", ["rest_variant", "outside_variants"])
def test_read_lattice_re_embeds_the_base_points_whatever_variant_is_selected(base) -> None:
    from vdusd.schema.pose_variants import make_rest_variant, write_pose_variant

    pts, _faces, L = _arm()
    stage = Usd.Stage.CreateInMemory()
    mesh = UsdGeom.Mesh.Define(stage, "/Arm")
    mesh.CreatePointsAttr(pts.astype(np.float32))
    if base == "rest_variant":
        make_rest_variant(stage.GetRootLayer(), "/Arm")
    # the pose lifts the arm by more than its thickness: most posed points are outside L
    top = pts + np.array([0.0, 0.3, 0.0])
    write_pose_variant(stage, "/Arm", "top", top)
    lat.write_lattice(stage, "/Arm", L)
    prim = mesh.GetPrim()
    for name in (lat.PV_CELL, lat.PV_BARY):
        UsdGeom.PrimvarsAPI(prim).GetPrimvar(name).GetAttr().Block()
    prim.GetVariantSets().GetVariantSet("vdPose").SetVariantSelection("top")
    if base == "rest_variant":  # the selected variant is what the mesh shows
        np.testing.assert_allclose(mesh.GetPointsAttr().Get(), top, atol=1e-6)
        _, _, inside = lat.embed_points(L.points, L.tets, top)
        assert inside.mean() < 0.6
    back = lat.read_lattice(stage, "/Arm")
    assert back is not None
    assert back.bary.min() > -1e-6  # every base point is inside its cell
    np.testing.assert_allclose(back.interpolate(back.points), pts, atol=1e-5)
    # the same embedding with any selection
    prim.GetVariantSets().GetVariantSet("vdPose").ClearVariantSelection()
    again = lat.read_lattice(stage, "/Arm")
    np.testing.assert_allclose(again.interpolate(again.points), pts, atol=1e-5)


def test_read_lattice_re_embeds_in_bind_space() -> None:
    # a lattice built by lattice_for_mesh lives in bind space (points times geomBindTransform)
    from pxr import UsdSkel

    from vdusd.authoring.posing.skeleton import SkinBinding

    pts, faces, _ = _arm()
    G = np.eye(4)
    G[:3, :3] = Rotation.from_euler("z", 30, degrees=True).as_matrix().T
    G[3, :3] = [0.4, -0.2, 0.1]
    binding = SkinBinding("/Arm", "/Skel", np.zeros((len(pts), 1), np.int32),
                          np.ones((len(pts), 1), np.float32), "vertex", 1, G, "classicLinear")
    L = lat.lattice_for_mesh(pts, faces, None, binding, target_cells=800)
    bind_pts = pts @ G[:3, :3] + G[3, :3]
    np.testing.assert_allclose(L.interpolate(L.points), bind_pts, atol=1e-5)
    stage = Usd.Stage.CreateInMemory()
    mesh = UsdGeom.Mesh.Define(stage, "/Arm")
    mesh.CreatePointsAttr(pts.astype(np.float32))
    UsdSkel.BindingAPI.Apply(mesh.GetPrim()).CreateGeomBindTransformAttr(Gf.Matrix4d(G))
    lat.write_lattice(stage, "/Arm", L)
    UsdGeom.PrimvarsAPI(mesh.GetPrim()).RemovePrimvar(lat.PV_CELL)
    back = lat.read_lattice(stage, "/Arm")
    # the bind-space points, each inside its cell (a point on a shared face may pick the
    # other cell than the Kuhn location did)
    assert back.bary.min() > -1e-6
    np.testing.assert_allclose(back.interpolate(back.points), bind_pts, atol=1e-5)
    assert np.mean(back.cell == L.cell) > 0.9
