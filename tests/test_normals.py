"""Authored normals in pose variants and bakes (issue 11 f): the mesh's attribute, interpolation
and indices are kept, unmoved points keep their normals bit for bit, key cameras give the key
pose's normals, hard edges stay hard and normals stay unit length. Every case is written to
files, baked and reopened in a fresh stage; ground truth is built here (rotations of known
face normals, UsdSkel's own skinning), never read back from the code under test."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pxr import Sdf, Usd, UsdGeom, Vt

import vdusd  # noqa: F401  (registers the schema)
from vdusd.authoring.layers import KeySample, write_view_space
from vdusd.authoring.posing.skeleton import read_skeleton, skin_mesh
from vdusd.authoring.posing.view_pose import write_pose
from vdusd.authoring.viewspace import look_at_matrix
from vdusd.eval.bake import bake
from vdusd.eval.normals import NormalsMap
from vdusd.eval.query import ViewSpaceQuery
from vdusd.schema.pose_variants import BaseNormals, read_variant_values

REAL = Path(__file__).resolve().parent / "fixtures" / "real"
MESH = "/Character/Body"
VS = "/Character/ViewSpace"

CORNERS = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float) - 0.5
QUADS = np.array([[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4],
                  [1, 5, 7, 3]])
B_OFFSET = np.array([3.0, 0.0, 0.0])
ANGLE = np.radians(40.0)
ROT_Z = np.array([[np.cos(ANGLE), -np.sin(ANGLE), 0.0], [np.sin(ANGLE), np.cos(ANGLE), 0.0],
                  [0.0, 0.0, 1.0]])
KEY_DIRS = {"Turn": (0.0, 0.0, -1.0), "Shift": (1.0, 0.0, 0.0), "Still": (0.0, -1.0, 0.0)}


def two_cubes() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Cube A (points 0-7, centre 0) and cube B (points 8-15, centre B_OFFSET), 6 quads each.
    Returns points (16, 3) float32, counts, indices and the (12, 3) outward face normals (face
    centroid minus cube centre: exactly an axis)."""
    pts = np.concatenate([CORNERS, CORNERS + B_OFFSET]).astype(np.float32)
    quads = np.concatenate([QUADS, QUADS + 8])
    centres = np.array([[0.0, 0, 0]] * 6 + [B_OFFSET.tolist()] * 6)
    face_n = pts[quads].mean(axis=1) - centres
    face_n /= np.linalg.norm(face_n, axis=1, keepdims=True)
    return pts, np.full(12, 4), quads.reshape(-1), face_n.astype(np.float32)


def _layout(kind: str) -> dict:
    """The authored normals of the two cubes in layout `kind`: attribute name, interpolation,
    values, indices."""
    pts, _counts, _fvi, face_n = two_cubes()
    face_of_corner = np.repeat(np.arange(12), 4)
    if kind == "normals-vertex":
        centre = np.where(np.arange(16)[:, None] < 8, 0.0, B_OFFSET)
        v = pts - centre
        return dict(name="normals", interp="vertex",
                    values=(v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32),
                    indices=None)
    if kind == "normals-faceVarying":
        return dict(name="normals", interp="faceVarying", values=face_n[face_of_corner],
                    indices=None)
    if kind == "primvar-faceVarying-indexed":
        return dict(name="primvars:normals", interp="faceVarying", values=face_n,
                    indices=face_of_corner.astype(np.int32))
    if kind == "primvar-faceVarying":
        return dict(name="primvars:normals", interp="faceVarying", values=face_n[face_of_corner],
                    indices=None)
    raise AssertionError(kind)


def _moved_values(kind: str, lay: dict) -> np.ndarray:
    """Which authored values belong to cube A (the cube that moves)."""
    n = len(lay["values"])
    if lay["interp"] == "vertex":
        return np.arange(n) < 8
    if lay["indices"] is not None:
        return np.arange(n) < 6
    return np.arange(n) < 24  # face varying: the first 24 corners are cube A's


def _author_normals(prim: Usd.Prim, lay: dict) -> None:
    if lay["name"] == "normals":
        m = UsdGeom.Mesh(prim)
        m.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(lay["values"]))
        m.SetNormalsInterpolation(lay["interp"])
        return
    pv = UsdGeom.PrimvarsAPI(prim).CreatePrimvar("normals", Sdf.ValueTypeNames.Normal3fArray,
                                                 lay["interp"])
    pv.Set(Vt.Vec3fArray.FromNumpy(lay["values"]))
    if lay["indices"] is not None:
        pv.SetIndices(Vt.IntArray.FromNumpy(lay["indices"]))


def _pose_points() -> dict[str, np.ndarray]:
    pts, *_ = two_cubes()
    turn, shift = pts.copy(), pts.copy()
    turn[:8] = (pts[:8].astype(np.float64) @ ROT_Z.T).astype(np.float32)
    shift[:8] = pts[:8] + np.float32([0.0, 0.3, 0.0])
    return {"Turn": turn, "Shift": shift, "Still": pts.copy()}


def _truth(kind: str, lay: dict, pose: str) -> np.ndarray:
    """Ground-truth normals of `pose`: cube A's rotated by ROT_Z in Turn, all others authored."""
    vals = lay["values"].astype(np.float64)
    if pose == "Turn":
        a = _moved_values(kind, lay)
        vals = vals.copy()
        vals[a] = vals[a] @ ROT_Z.T
    return vals


def _look_at(stage: Usd.Stage, path: str, centers: np.ndarray, frames: list[float]) -> None:
    cam = UsdGeom.Camera.Define(stage, path)
    op = cam.MakeMatrixXform()
    for c, f in zip(centers, frames, strict=True):
        d = -c / np.linalg.norm(c)
        op.Set(look_at_matrix(c, d), Usd.TimeCode(f))
        cam.GetFocalLengthAttr().Set(50.0, Usd.TimeCode(f))


def _shot(tmp_path: Path, kind: str, *, variant_normals: bool):
    """A shot over the two cubes with normals in layout `kind`, three key views (Turn, Shift,
    Still; distance 4, focal 50) and a camera that visits each key camera (frames 1-3) and two
    views between them (frames 4-5). With `variant_normals` each variant carries the
    ground-truth normals; otherwise none (the bake derives them)."""
    lay = _layout(kind)
    pts, counts, fvi, _ = two_cubes()

    def character(stage: Usd.Stage) -> str:
        m = UsdGeom.Mesh.Define(stage, MESH)
        m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
        m.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(counts.astype(np.int32)))
        m.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(fvi.astype(np.int32)))
        m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        _author_normals(m.GetPrim(), lay)
        return MESH

    poses = _pose_points()
    samples = [KeySample(name, poses[name], d, 4.0, 50.0, key_view=name,
                         normals=_truth(kind, lay, name).astype(np.float32)
                         if variant_normals else None)
               for name, d in KEY_DIRS.items()]
    (tmp_path / kind).mkdir()
    files = write_view_space(tmp_path / kind, samples, write_character=character,
                             look_at=(0.0, 0.0, 0.0))
    stage = Usd.Stage.Open(str(files.shot))
    dirs = np.array(list(KEY_DIRS.values()))
    mids = np.array([dirs[0] + dirs[1], dirs[0] + dirs[1] + 0.7 * dirs[2]])
    mids /= np.linalg.norm(mids, axis=1, keepdims=True)
    _look_at(stage, "/Cam", -4.0 * np.concatenate([dirs, mids]), [1.0, 2.0, 3.0, 4.0, 5.0])
    return files, stage, lay


def _composed(out: Path, shot: Path) -> Usd.Stage:
    root = Sdf.Layer.CreateAnonymous(".usda")
    root.subLayerPaths = [str(out), str(shot)]
    return Usd.Stage.Open(root)


def _baked(stage: Usd.Stage, lay: dict, t: float) -> tuple[np.ndarray, np.ndarray | None, str]:
    prim = stage.GetPrimAtPath(MESH)
    if lay["name"] == "normals":
        m = UsdGeom.Mesh(prim)
        return np.asarray(m.GetNormalsAttr().Get(t)), None, str(m.GetNormalsInterpolation())
    pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar("normals")
    idx = np.asarray(pv.GetIndices(t)) if pv.IsIndexed() else None
    return np.asarray(pv.Get(t)), idx, str(pv.GetInterpolation())


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    cos = np.einsum("ij,ij->i", a, b) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


KINDS = ["normals-vertex", "normals-faceVarying", "primvar-faceVarying-indexed",
         "primvar-faceVarying"]


# variants with the ground-truth normals in every layout; variants without normals (the bake
# rotates the authored ones) where the authoring layer writes none (it computes its own smooth
# normals for a mesh with a `normals` attribute)
CASES = [(k, True) for k in KINDS] + [(k, False) for k in KINDS if k.startswith("primvar")]


@pytest.mark.parametrize(("kind", "variant_normals"), CASES)
def test_bake_keeps_authored_normals(tmp_path: Path, kind: str, variant_normals: bool) -> None:
    """Two cubes, cube A turned 40 degrees about z (Turn) or shifted (Shift), cube B still;
    baked at the three key cameras and two views between them."""
    files, stage, lay = _shot(tmp_path, kind, variant_normals=variant_normals)
    out = tmp_path / f"{kind}.usdc"
    result = bake(stage.GetPrimAtPath(VS), stage.GetPrimAtPath("/Cam"), out)
    names = ViewSpaceQuery(stage.GetPrimAtPath(VS)).data.pose_names
    one_hot = (result.pose_weights[:3] == 1.0).sum(axis=1)
    assert one_hot.tolist() == [1, 1, 1]  # frames 1-3 are key cameras
    composed = _composed(out, files.shot)
    moved = _moved_values(kind, lay)
    fv = lay["interp"] == "faceVarying"
    for i, t in enumerate([1.0, 2.0, 3.0, 4.0, 5.0]):
        got, idx, interp = _baked(composed, lay, t)
        assert interp == lay["interp"]
        assert got.shape == lay["values"].shape
        if lay["indices"] is None:
            assert idx is None
        else:
            np.testing.assert_array_equal(idx, lay["indices"])
        # cube B never moves: bit for bit the authored normals
        np.testing.assert_array_equal(got[~moved], lay["values"][~moved])
        np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-6)
        if i < 3:
            pose = names[int(np.flatnonzero(result.pose_weights[i] == 1.0)[0])]
            want = _truth(kind, lay, pose)
            if variant_normals:  # the key pose's normals exactly
                np.testing.assert_array_equal(got, want.astype(np.float32))
            else:
                np.testing.assert_allclose(got, want, atol=2e-6)
        if fv:  # hard edges: the 3 corners at each cube-A point stay 90 degrees apart
            flat = got[idx] if idx is not None else got
            fvi = two_cubes()[2]
            for p in range(8):
                c = np.flatnonzero(fvi == p)
                assert len(c) == 3
                ang = _angle_deg(flat[c[[0, 0, 1]]], flat[c[[1, 2, 2]]])
                np.testing.assert_allclose(ang, 90.0, atol=1e-3)
    # the frames between key views really blend
    assert (result.pose_weights[3:].max(axis=1) < 1.0).all()


def test_variant_keeps_indices_and_interpolation(tmp_path: Path) -> None:
    """A pose variant carrying one normal per index keeps the primvar indexed with the mesh's
    indices and interpolation, as composed in a fresh stage with that variant selected."""
    files, _stage, lay = _shot(tmp_path, "primvar-faceVarying-indexed", variant_normals=True)
    stage = Usd.Stage.Open(str(files.shot))
    prim = stage.GetPrimAtPath(MESH)
    prim.GetVariantSets().GetVariantSet("vdPose").SetVariantSelection("Turn")
    pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar("normals")
    assert pv.GetInterpolation() == "faceVarying" and pv.IsIndexed()
    np.testing.assert_array_equal(np.asarray(pv.GetIndices()), lay["indices"])
    np.testing.assert_allclose(np.asarray(pv.Get()), _truth("x", lay, "Turn"), atol=1e-6)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
       st.floats(0.05, 3.0), st.sampled_from(KINDS))
def test_rigid_motion_rotates_every_layout(axis, angle, kind) -> None:
    """Any rigid motion of the whole mesh turns every authored normal by its rotation, in every
    layout (NormalsMap.deformed, the bake's fallback for variants without normals)."""
    a = np.asarray(axis, float)
    if np.linalg.norm(a) < 1e-3:
        a = np.array([0.0, 0.0, 1.0])
    a /= np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    r = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
    pts, counts, fvi, _ = two_cubes()
    lay = _layout(kind)
    base = BaseNormals(lay["name"], lay["interp"], lay["values"], lay["indices"], "test")
    posed = (pts.astype(np.float64) @ r.T + [0.5, -1.0, 2.0]).astype(np.float32)
    got = NormalsMap(base, counts, fvi, len(pts)).deformed(pts, posed)
    np.testing.assert_allclose(got, lay["values"].astype(np.float64) @ r.T, atol=2e-6)


# ----------------------------------------------------------------------------------------------
# real assets


def _fresh(name: str) -> Usd.Stage:
    return Usd.Stage.Open(Sdf.Layer.OpenAsAnonymous(str(REAL / name)))


def _rotated_pose(stage: Usd.Stage, skel_path: str, joint_suffix: str, deg: float) -> np.ndarray:
    skel = read_skeleton(stage, skel_path)
    local = np.array(skel.rest_local, dtype=np.float64)
    j = next(i for i, name in enumerate(skel.joints) if name.endswith(joint_suffix))
    t = np.radians(deg)
    rot = np.eye(4)
    rot[:3, :3] = [[1, 0, 0], [0, np.cos(t), np.sin(t)], [0, -np.sin(t), np.cos(t)]]
    local[j] = rot @ local[j]  # row vectors: rotate in the joint's own frame
    return local


def test_minetest_pose_variant_keeps_hard_edges() -> None:
    """write_pose on the real minetest character (faceVarying `normals`, one rigid joint per
    point, hard-edged boxes): the variant keeps the interpolation, corners of unmoved points
    keep their normals bit for bit, and the angle between the split normals at every hard edge
    of the rotated arm is unchanged."""
    stage = _fresh("minetest_character.usdc")
    mesh_path, skel_path = "/root/Armature/Player/Cube", "/root/Armature/Armature"
    prim = stage.GetPrimAtPath(mesh_path)
    m = UsdGeom.Mesh(prim)
    rest = np.asarray(m.GetPointsAttr().Get(), dtype=np.float32)
    authored = np.asarray(m.GetNormalsAttr().Get(), dtype=np.float32)
    fvi = np.asarray(m.GetFaceVertexIndicesAttr().Get())
    assert m.GetNormalsInterpolation() == "faceVarying"
    write_pose(stage, skel_path, "armUp", _rotated_pose(stage, skel_path, "Arm_Left", 50.0),
               mesh_paths=[mesh_path])
    layer = Sdf.Layer.CreateAnonymous(".usdc")
    layer.TransferContent(stage.GetRootLayer())
    fresh = Usd.Stage.Open(layer)
    fprim = fresh.GetPrimAtPath(mesh_path)
    vv = read_variant_values(fprim, "vdPose", ["armUp"], "normals")["armUp"]
    got = np.asarray(vv.value, dtype=np.float32)
    posed = np.asarray(read_variant_values(fprim, "vdPose", ["armUp"])["armUp"].value)
    assert got.shape == authored.shape
    spec = fresh.GetRootLayer().GetAttributeAtPath(
        Sdf.Path(mesh_path).AppendVariantSelection("vdPose", "armUp").AppendProperty("normals"))
    assert spec.GetInfo("interpolation") == "faceVarying"
    # UsdSkel skins the points the arm does not move to within 1 ulp (4.8e-7) of their rest
    # position: they count as unmoved (vdusd.eval.normals.UNMOVED_ULPS)
    tol = 8 * np.finfo(np.float32).eps * np.abs(rest).max()
    moved_pt = np.any(np.abs(posed - rest) > tol, axis=1)
    assert np.abs(posed - rest)[~moved_pt].max() > 0  # round-off really is there
    moved = moved_pt[fvi]
    assert 0 < moved.sum() < len(fvi)
    np.testing.assert_array_equal(got[~moved], authored[~moved])
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-6)
    # hard edges of the moved part: corners at one position with distinct normals
    pos = rest[fvi].astype(np.float64)
    c1, c2 = np.nonzero(np.triu(np.linalg.norm(pos[:, None] - pos[None], axis=2) < 1e-6, 1))
    before = _angle_deg(authored[c1], authored[c2])
    hard = moved[c1] & moved[c2] & (before > 30.0)
    assert hard.sum() >= 8
    after = _angle_deg(got[c1[hard]], got[c2[hard]])
    np.testing.assert_allclose(after, before[hard], atol=1e-3)


def test_bcn_bake_keeps_faceVarying_normals(tmp_path: Path) -> None:
    """The real BCN torso (faceVarying `normals`, 3 influences): a key pose skinned by UsdSkel
    with the left forearm turned, its normals skinned by UsdSkel; baked with the rest pose as a
    second key view. Corners of points the forearm does not move keep their authored normals
    bit for bit at every frame (they moved by a median 4.8 degrees with recomputed normals),
    key cameras give each key pose's normals exactly, and every normal is unit length."""
    src = _fresh("bcn_epileptic.usdc")
    mesh_path, skel_path = "/root/_dummy_root/Torso/Torso", "/root/_dummy_root/skin"
    sm = UsdGeom.Mesh(src.GetPrimAtPath(mesh_path))
    rest = np.asarray(sm.GetPointsAttr().Get(), dtype=np.float32)
    authored = np.asarray(sm.GetNormalsAttr().Get(), dtype=np.float32)
    counts = np.asarray(sm.GetFaceVertexCountsAttr().Get())
    fvi = np.asarray(sm.GetFaceVertexIndicesAttr().Get())
    skel = read_skeleton(src, skel_path)
    at_rest = skin_mesh(src, mesh_path, np.array(skel.rest_local), normals=authored)
    bent = skin_mesh(src, mesh_path, _rotated_pose(src, skel_path, "B_UpperArm_Left", 60.0),
                     normals=authored)
    moved_pt = np.any(bent.points != at_rest.points, axis=1)
    bend_pts = np.where(moved_pt[:, None], rest + (bent.points - at_rest.points), rest)
    moved = moved_pt[fvi]
    assert 0 < moved.sum() < 0.8 * len(fvi)
    bend_n = np.where(moved[:, None], bent.normals, authored).astype(np.float32)

    def character(stage: Usd.Stage) -> str:
        m = UsdGeom.Mesh.Define(stage, MESH)
        m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(rest))
        m.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(counts.astype(np.int32)))
        m.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(fvi.astype(np.int32)))
        m.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(authored))
        m.SetNormalsInterpolation("faceVarying")
        return MESH

    centre = tuple(float(x) for x in rest.mean(axis=0))
    samples = [KeySample("bend", bend_pts, (0.0, 1.0, 0.0), 4.0, 50.0, look_at=centre,
                         key_view="Front", normals=bend_n),
               KeySample("still", rest.copy(), (-1.0, 0.0, 0.0), 4.0, 50.0, look_at=centre,
                         key_view="Side", normals=authored)]
    (tmp_path / "bcn").mkdir()
    files = write_view_space(tmp_path / "bcn", samples, write_character=character,
                             look_at=centre)
    stage = Usd.Stage.Open(str(files.shot))
    dirs = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [-0.6, 0.8, 0.0], [-0.8, 0.6, 0.0]])
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    op = cam.MakeMatrixXform()
    for f, d in enumerate(dirs, start=1):
        op.Set(look_at_matrix(np.asarray(centre) - 4.0 * d, d), Usd.TimeCode(f))
        cam.GetFocalLengthAttr().Set(50.0, Usd.TimeCode(f))
    out = tmp_path / "bcn.usdc"
    result = bake(stage.GetPrimAtPath(VS), stage.GetPrimAtPath("/Cam"), out)
    assert (result.pose_weights[:2].max(axis=1) == 1.0).all()
    assert (result.pose_weights[2:].max(axis=1) < 1.0).all()
    composed = _composed(out, files.shot)
    m = UsdGeom.Mesh(composed.GetPrimAtPath(MESH))
    assert m.GetNormalsInterpolation() == "faceVarying"
    for f in range(1, 5):
        got = np.asarray(m.GetNormalsAttr().Get(float(f)), dtype=np.float32)
        assert got.shape == authored.shape
        np.testing.assert_array_equal(got[~moved], authored[~moved])
        np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-6)
        if f == 1:
            np.testing.assert_array_equal(got, bend_n)
        if f == 2:
            np.testing.assert_array_equal(got, authored)


def _as_indexed_primvar(stage: Usd.Stage, mesh_path: str, *, per_joint: bool
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Replace the mesh's faceVarying `normals` by an indexed faceVarying primvars:normals, as
    DCC exporters write it: one value per distinct normal (`per_joint`: per distinct normal
    and skinning joint of the corner's point, so no value is shared across body parts) and one
    index per corner."""
    prim = stage.GetPrimAtPath(mesh_path)
    m = UsdGeom.Mesh(prim)
    flat = np.asarray(m.GetNormalsAttr().Get(), dtype=np.float32)
    fvi = np.asarray(m.GetFaceVertexIndicesAttr().Get())
    joint = np.asarray(prim.GetAttribute("primvars:skel:jointIndices").Get())[fvi]
    keys = np.concatenate([flat, joint[:, None].astype(np.float32) * per_joint], axis=1)
    _, first, indices = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    values = flat[first]
    assert len(values) < len(flat)
    m.GetNormalsAttr().Clear()
    pv = UsdGeom.PrimvarsAPI(prim).CreatePrimvar("normals", Sdf.ValueTypeNames.Normal3fArray,
                                                 UsdGeom.Tokens.faceVarying)
    pv.Set(Vt.Vec3fArray.FromNumpy(values))
    pv.SetIndices(Vt.IntArray.FromNumpy(indices.reshape(-1).astype(np.int32)))
    return values, indices.reshape(-1).astype(np.int32)


@pytest.mark.parametrize("rest_variant", [False, True], ids=["on-prim", "rest-variant"])
@pytest.mark.parametrize("per_joint", [True, False], ids=["per-part", "shared"])
def test_write_pose_keeps_indexed_primvar_normals(rest_variant: bool, per_joint: bool) -> None:
    """write_pose on the minetest character with its normals as an indexed faceVarying
    primvars:normals (authored on the prim, or moved into the `rest` variant by
    make_rest_variant), the left arm turned 50 degrees. Values not shared across parts: the
    variant holds one value per index under the same indices and interpolation. Values shared
    by the arm and the body (one +x normal for both): no value per index can be right, so the
    variant holds one normal per corner and blocks the indices. Either way corners of points
    that stay put keep their authored normals bit for bit, and the hard edges of the turned
    arm keep their angles."""
    from vdusd.schema.pose_variants import make_rest_variant

    stage = _fresh("minetest_character.usdc")
    mesh_path, skel_path = "/root/Armature/Player/Cube", "/root/Armature/Armature"
    values, indices = _as_indexed_primvar(stage, mesh_path, per_joint=per_joint)
    prim = stage.GetPrimAtPath(mesh_path)
    m = UsdGeom.Mesh(prim)
    rest = np.asarray(m.GetPointsAttr().Get(), dtype=np.float32)
    fvi = np.asarray(m.GetFaceVertexIndicesAttr().Get())
    if rest_variant:
        moved_attrs = make_rest_variant(stage.GetRootLayer(), mesh_path)
        assert "primvars:normals:indices" in moved_attrs
    write_pose(stage, skel_path, "armUp", _rotated_pose(stage, skel_path, "Arm_Left", 50.0),
               mesh_paths=[mesh_path])
    layer = Sdf.Layer.CreateAnonymous(".usdc")
    layer.TransferContent(stage.GetRootLayer())
    fresh = Usd.Stage.Open(layer)
    fprim = fresh.GetPrimAtPath(mesh_path)
    read = read_variant_values(fprim, "vdPose", ["armUp"], "primvars:normals")["armUp"]
    got = np.asarray(read.value, dtype=np.float32)
    posed = np.asarray(read_variant_values(fprim, "vdPose", ["armUp"])["armUp"].value,
                       dtype=np.float32)
    idx_read = read_variant_values(fprim, "vdPose", ["armUp"],
                                   "primvars:normals:indices")["armUp"]
    tol = 8 * np.finfo(np.float32).eps * np.abs(rest).max()
    moved_corner = np.any(np.abs(posed - rest) > tol, axis=1)[fvi]
    assert 0 < moved_corner.sum() < len(fvi)
    if per_joint:
        assert got.shape == values.shape
        np.testing.assert_array_equal(np.asarray(idx_read.value), indices)
        flat_got = got[indices]
    else:
        assert got.shape == (len(fvi), 3)
        assert idx_read is not None and idx_read.value is None  # blocked in the variant
        flat_got = got
    flat_authored = values[indices]
    np.testing.assert_array_equal(flat_got[~moved_corner], flat_authored[~moved_corner])
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-6)
    if rest_variant:  # what usdview shows with the pose selected
        fprim.GetVariantSets().GetVariantSet("vdPose").SetVariantSelection("armUp")
        pv = UsdGeom.PrimvarsAPI(fprim).GetPrimvar("normals")
        assert pv.GetInterpolation() == "faceVarying"
        assert pv.IsIndexed() == per_joint
        np.testing.assert_array_equal(np.asarray(pv.ComputeFlattened()), flat_got)
        assert not UsdGeom.Mesh(fprim).GetNormalsAttr().HasAuthoredValue()
    # the turned arm is rigid: its corners turn by one rotation, so angles between them hold
    arm = np.flatnonzero(moved_corner)
    i1, i2 = np.triu_indices(len(arm), 1)
    before = _angle_deg(flat_authored[arm[i1]], flat_authored[arm[i2]])
    after = _angle_deg(flat_got[arm[i1]], flat_got[arm[i2]])
    assert ((before > 80.0) & (before < 100.0)).sum() >= 8
    np.testing.assert_allclose(after, before, atol=1e-3)


def test_bake_writes_shared_indexed_values_flat(tmp_path: Path) -> None:
    """Indexed faceVarying primvars:normals whose 6 values are shared by both cubes (one +x
    normal for A and B): when cube A turns, no value per index can hold both cubes, so the
    bake writes one normal per corner and blocks the indices; cube B's corners stay bit for bit
    the authored normal, cube A's are turned by the pose's rotation."""
    pts, counts, fvi, face_n = two_cubes()
    values = face_n[:6]
    indices = np.tile(np.arange(6).repeat(4), 2).astype(np.int32)
    np.testing.assert_array_equal(values[indices], face_n[np.repeat(np.arange(12), 4)])

    def character(stage: Usd.Stage) -> str:
        m = UsdGeom.Mesh.Define(stage, MESH)
        m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
        m.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(counts.astype(np.int32)))
        m.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(fvi.astype(np.int32)))
        _author_normals(m.GetPrim(), dict(name="primvars:normals", interp="faceVarying",
                                          values=values, indices=indices))
        return MESH

    poses = _pose_points()
    samples = [KeySample(n, poses[n], d, 4.0, 50.0, key_view=n) for n, d in KEY_DIRS.items()]
    (tmp_path / "shared").mkdir()
    files = write_view_space(tmp_path / "shared", samples, write_character=character,
                             look_at=(0.0, 0.0, 0.0))
    stage = Usd.Stage.Open(str(files.shot))
    dirs = np.array(list(KEY_DIRS.values()))
    mid = (dirs[0] + dirs[1]) / np.linalg.norm(dirs[0] + dirs[1])
    _look_at(stage, "/Cam", -4.0 * np.concatenate([dirs, mid[None]]), [1.0, 2.0, 3.0, 4.0])
    out = tmp_path / "shared.usdc"
    result = bake(stage.GetPrimAtPath(VS), stage.GetPrimAtPath("/Cam"), out)
    names = ViewSpaceQuery(stage.GetPrimAtPath(VS)).data.pose_names
    composed = _composed(out, files.shot)
    pv = UsdGeom.PrimvarsAPI(composed.GetPrimAtPath(MESH)).GetPrimvar("normals")
    authored_flat = values[indices]
    for i, t in enumerate([1.0, 2.0, 3.0, 4.0]):
        assert not pv.IsIndexed() and pv.GetInterpolation() == "faceVarying"
        got = np.asarray(pv.Get(t))
        assert got.shape == (48, 3)
        np.testing.assert_array_equal(got[24:], authored_flat[24:])
        np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-6)
        if i < 3:
            pose = names[int(np.argmax(result.pose_weights[i]))]
            assert result.pose_weights[i].max() == 1.0
            want = authored_flat[:24].astype(np.float64)
            if pose == "Turn":
                want = want @ ROT_Z.T
            np.testing.assert_allclose(got[:24], want, atol=2e-6)
