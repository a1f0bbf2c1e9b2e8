"""Tests of Algorithm 3.2 (vdusd.authoring.deform.view_deform) and of `vdusd deform`.

Ground truth: a mesh deformed by a known smooth displacement (through its lattice, or directly
in space) and projected through a known camera; those projections are the sketch points."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom

import vdusd  # noqa: F401  (registers the plugin before any USD work)
from vdusd.authoring.deform import view_deform as md
from vdusd.authoring.deform.lattice import lattice_for_mesh, read_lattice
from vdusd.camera.matrix import camera_matrix_from_usd, compose, look_at_matrix, project
from vdusd.camera.rays import pixel_rays
from vdusd.cli import main
from vdusd.demo.figure import build_figure, write_figure
from vdusd.errors import VdError
from vdusd.schema.pose_variants import make_rest_variant, write_pose_variant

IMAGE = (640, 480)


@pytest.fixture(scope="module")
def figure():
    return build_figure("small")


@pytest.fixture(scope="module")
def lattice(figure):
    return lattice_for_mesh(figure.points, figure.triangles, figure.skeleton,
                            target_cells=1500)


def _camera(center=(0.6, 1.2, 3.5), target=(0.0, 0.95, 0.0), f=700.0):
    K = np.array([[f, 0.0, IMAGE[0] / 2], [0.0, f, IMAGE[1] / 2], [0.0, 0.0, 1.0]])
    C = np.asarray(center, float)
    R = look_at_matrix(C, np.asarray(target, float))
    return compose(K, R, -R @ C)


def _bump(S: np.ndarray) -> np.ndarray:
    """A smooth displacement field: the head swells forward and sideways, the belly bulges."""
    head = np.exp(-((S[:, 1] - 1.6) / 0.2) ** 2)
    belly = np.exp(-((S[:, 1] - 1.0) / 0.15) ** 2 - (S[:, 0] / 0.3) ** 2)
    return np.column_stack([0.04 * head * np.sign(S[:, 0]), 0.01 * head, 0.06 * belly])


def _spread(L, rng, count, exclude=()):
    """`count` random mesh points in distinct cells."""
    order = rng.permutation(L.num_points)
    order = order[~np.isin(order, exclude)]
    _, first = np.unique(L.cell[order], return_index=True)
    return order[rng.choice(first, size=count, replace=False)]


# ----------------------------------------------------------------------------------------------
# the algorithm
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("damping", [0.0, 0.02])
def test_input_points_project_onto_the_sketch(figure, lattice, damping) -> None:
    q = figure.points.astype(np.float64)
    P = _camera()
    q_true = lattice.interpolate(lattice.points + _bump(lattice.points))
    rng = np.random.default_rng(5)
    idx = _spread(lattice, rng, 40)
    sketch = project(P, q_true[idx])
    pairs = md.PointPairs(idx, sketch)
    res = md.view_dependent_deform(q, lattice, P, pairs, damping=damping)
    err = np.linalg.norm(project(P, res.points[idx]) - sketch, axis=1)
    assert err.max() < 0.5
    assert res.rms_before_px > 2.0
    assert res.rms_after_px == pytest.approx(np.sqrt(np.mean(err ** 2)))
    # the targets are on the sketch points' rays, at the points nearest the input points
    np.testing.assert_allclose(project(P, res.targets), sketch, atol=1e-6)
    _, d = pixel_rays(P, sketch)
    np.testing.assert_allclose(np.einsum("nd,nd->n", res.targets - q[idx], d), 0.0, atol=1e-9)


def test_clamped_points_do_not_move(figure, lattice) -> None:
    q = figure.points.astype(np.float64)
    P = _camera()
    q_true = q + _bump(q)
    rng = np.random.default_rng(6)
    idx = _spread(lattice, rng, 30)
    # clamps: points near the moved ones (sharing their cells) and far away ones
    near = np.array([i for i in np.flatnonzero(np.isin(lattice.cell, lattice.cell[idx]))
                     if i not in idx][:10])
    far = _spread(lattice, rng, 20, exclude=np.concatenate([idx, near]))
    clamp = np.unique(np.concatenate([near, far]))
    pairs = md.PointPairs(idx, project(P, q_true[idx]), clamp=clamp)
    res = md.view_dependent_deform(q, lattice, P, pairs)
    # several clamps share cells with moved points: not every move can be met, clamps win
    np.testing.assert_allclose(res.points[clamp], q[clamp], atol=1e-7)
    assert np.linalg.norm(res.points - q, axis=1).max() > 0.01
    # the far clamps alone are compatible with the moves: all input points reach the sketch
    pairs = md.PointPairs(idx, project(P, q_true[idx]), clamp=far)
    res = md.view_dependent_deform(q, lattice, P, pairs)
    np.testing.assert_allclose(res.points[far], q[far], atol=1e-9)
    assert np.linalg.norm(project(P, res.points[idx]) - pairs.pixels, axis=1).max() < 0.5


def test_radial_decay_localises_the_deformation(figure, lattice) -> None:
    q = figure.points.astype(np.float64)
    P = _camera()
    q_true = q + _bump(q)
    head = np.flatnonzero(q[:, 1] > 1.55)
    rng = np.random.default_rng(7)
    idx = rng.choice(head, size=8, replace=False)
    pairs = md.PointPairs(idx, project(P, q_true[idx]))
    r = 0.06
    res = md.view_dependent_deform(q, lattice, P, pairs, radius=r)
    d = np.linalg.norm(q[:, None] - q[idx][None], axis=2).min(axis=1)
    moved = np.linalg.norm(res.points - q, axis=1)
    assert np.all(moved[d >= r] == 0.0)
    assert np.all(res.weights[d >= r] == 0.0)
    np.testing.assert_allclose(res.weights[idx], 1.0)
    assert np.linalg.norm(project(P, res.points[idx]) - pairs.pixels, axis=1).max() < 0.5
    # without the decay, the same input points move points beyond r_max too
    free = md.view_dependent_deform(q, lattice, P, pairs)
    assert np.linalg.norm(free.points - q, axis=1)[d >= r].max() > 1e-4


@pytest.mark.parametrize("radius", [0.05, 0.08])
def test_radial_decay_over_several_rounds_never_moves_points_beyond_r_max(
        figure, lattice, radius) -> None:
    # damped solves fall short of their targets, so every one of the rounds moves the mesh;
    # the decay must stay anchored at the input points' original positions all the while
    q = figure.points.astype(np.float64)
    P = _camera()
    q_true = q + _bump(q)
    head = np.flatnonzero(q[:, 1] > 1.5)
    idx = np.random.default_rng(12).choice(head, size=12, replace=False)
    pairs = md.PointPairs(idx, project(P, q_true[idx]))
    res = md.view_dependent_deform(q, lattice, P, pairs, radius=radius, damping=0.05,
                                   iterations=5, tolerance_px=0.0)
    assert res.iterations == 5
    d = np.linalg.norm(q[:, None] - q[idx][None], axis=2).min(axis=1)
    beyond = d >= radius
    moved = np.linalg.norm(res.points - q, axis=1)
    assert beyond.sum() > 0.5 * len(q) and moved[~beyond].max() > 1e-3
    assert np.all(moved[beyond] == 0.0), moved[beyond].max()
    # the weights of eq. 3.11 at the original positions
    expected = np.zeros(len(q))
    inside = d < radius
    expected[inside] = (1.0 - (d[inside] / radius) ** 2) ** 2
    np.testing.assert_allclose(res.weights, expected, atol=1e-12)
    assert res.rms_after_px < 0.5 < res.rms_before_px
    # an outer loop of single rounds anchored at the same origin behaves the same
    p = q.copy()
    for _ in range(5):
        p = md.view_dependent_deform(p, lattice, P, pairs, radius=radius, damping=0.05,
                                     decay_origin=q).points
    assert np.all(p[beyond] == q[beyond])
    with pytest.raises(VdError, match="decay origin"):
        md.view_dependent_deform(q, lattice, P, pairs, radius=radius, decay_origin=q[:5])


def test_bad_pairs_raise(figure, lattice) -> None:
    q = figure.points.astype(np.float64)
    P = _camera()
    with pytest.raises(VdError, match="not a mesh point"):
        md.view_dependent_deform(q, lattice, P, md.PointPairs([len(q)], [[1.0, 2.0]]))
    with pytest.raises(VdError, match="both paired and clamped"):
        md.view_dependent_deform(q, lattice, P, md.PointPairs([3], [[1.0, 2.0]], clamp=[3]))
    with pytest.raises(VdError, match="more than once"):
        md.view_dependent_deform(q, lattice, P, md.PointPairs([3, 3], [[1, 2], [3, 4]]))


# ----------------------------------------------------------------------------------------------
# points file
# ----------------------------------------------------------------------------------------------


# ----------------------------------------------------------------------------------------------
# USD: key camera, key pose variant
# ----------------------------------------------------------------------------------------------


def _character(tmp_path: Path, figure, *, posed: bool = True) -> tuple[Path, np.ndarray]:
    """character.usda: the skinned figure, a key camera, a view space with a key view holding
    the camera's matrix, and (optionally) a pose variant 'key' shifted by a known offset."""
    path = tmp_path / "character.usda"
    stage = Usd.Stage.CreateNew(str(path))
    mesh_path, _ = write_figure(stage, figure)
    UsdGeom.Xformable(stage.GetPrimAtPath("/Character")).AddTranslateOp().Set(
        Gf.Vec3d(0.5, 0.0, -0.25))
    cam = UsdGeom.Camera.Define(stage, "/KeyCam")
    cam.CreateFocalLengthAttr(35.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(27.0)
    cam.AddTranslateOp().Set(Gf.Vec3d(0.5, 1.0, 3.5))
    posed_pts = figure.points.astype(np.float64) + np.array([0.0, 0.02, 0.0])
    # base points in a selected 'rest' variant, so that pose variants are not hidden by them
    make_rest_variant(stage.GetRootLayer(), mesh_path)
    if posed:
        write_pose_variant(stage, mesh_path, "key", posed_pts)
    stage.GetRootLayer().Save()
    return path, posed_pts


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_key_camera_matrix_of_a_key_view_and_a_camera(tmp_path) -> None:
    stage = Usd.Stage.CreateInMemory()
    vs = UsdGeom.Xform.Define(stage, "/VS")
    vs.AddTranslateOp().Set(Gf.Vec3d(1.0, 2.0, 3.0))
    vs.AddRotateYOp().Set(30.0)
    kv = stage.DefinePrim("/VS/Front", "VdKeyView")
    P_world = _camera(center=(1.0, 2.0, 8.0), target=(1.0, 2.0, 3.0))
    W_vs = np.array(vs.ComputeLocalToWorldTransform(0), float).reshape(4, 4)
    P_vs = P_world @ W_vs.T
    kv.CreateAttribute("vd:cameraMatrix", Sdf.ValueTypeNames.DoubleArray).Set(
        P_vs.reshape(-1).tolist())
    kv.CreateAttribute("vd:imageSize", Sdf.ValueTypeNames.Int2).Set(Gf.Vec2i(*IMAGE))
    W_mesh = np.eye(4)
    W_mesh[3, :3] = [0.2, -0.1, 0.3]
    P, size = md.key_camera_matrix(stage, "/VS/Front", W_mesh)
    assert size == IMAGE
    X = np.random.default_rng(0).normal(size=(10, 3))
    np.testing.assert_allclose(project(P, X), project(P_world, X @ W_mesh[:3, :3]
                                                      + W_mesh[3, :3]), atol=1e-9)
    with pytest.raises(VdError, match="differs"):
        md.key_camera_matrix(stage, "/VS/Front", W_mesh, (100, 100))
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    with pytest.raises(VdError, match="image size"):
        md.key_camera_matrix(stage, "/Cam")
    P2, _ = md.key_camera_matrix(stage, "/Cam", None, IMAGE)
    np.testing.assert_allclose(P2, camera_matrix_from_usd(cam.GetPrim(), image_size=IMAGE))
    with pytest.raises(VdError, match="expected a Camera"):
        md.key_camera_matrix(stage, "/VS")


def test_deform_key_pose_writes_an_over_of_the_variant(tmp_path, figure) -> None:
    path, posed = _character(tmp_path, figure)
    before = _sha(path)
    stage = Usd.Stage.Open(str(path))
    mesh = stage.GetPrimAtPath("/Character/Body")
    frame = np.array(UsdGeom.Xformable(mesh).ComputeLocalToWorldTransform(0)).reshape(4, 4)
    P = camera_matrix_from_usd(stage.GetPrimAtPath("/KeyCam"), image_size=IMAGE,
                               frame_xform=frame)
    q_true = posed + _bump(posed)
    rng = np.random.default_rng(8)
    idx = rng.choice(np.flatnonzero(posed[:, 1] > 0.8), 30, replace=False)
    pairs = md.PointPairs(idx, project(P, q_true[idx]), image_size=IMAGE)
    d = md.deform_key_pose(stage, "/KeyCam", "key", pairs=pairs)
    assert not d.created_variant and d.lattice_built
    np.testing.assert_allclose(d.points_before, posed, atol=1e-6)
    assert d.rms_after_px < 0.5 < d.rms_before_px
    out = tmp_path / "out.usda"
    md.write_key_pose_deformation(d, path, out)
    assert _sha(path) == before  # the input is never modified

    fresh = Usd.Stage.Open(str(out))
    body = fresh.GetPrimAtPath("/Character/Body")
    body.GetVariantSets().GetVariantSet("vdPose").SetVariantSelection("key")
    pts = np.array(UsdGeom.Mesh(body).GetPointsAttr().Get(), dtype=np.float64)
    np.testing.assert_allclose(pts, d.points_after, atol=1e-6)
    err = np.linalg.norm(project(P, pts[idx]) - pairs.pixels, axis=1)
    assert err.max() < 0.5
    nrm = np.array(UsdGeom.Mesh(body).GetNormalsAttr().Get())
    assert nrm.shape == pts.shape  # the mesh's authored (vertex) normals, turned with the pose
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-5)
    lat = read_lattice(fresh, "/Character/Body")
    assert lat is not None and np.array_equal(lat.tets, d.lattice.tets)
    assert Path(fresh.GetRootLayer().subLayerPaths[0]).name == "character.usda"
    # a second run on the output reads the stored lattice
    d2 = md.deform_key_pose(fresh, "/KeyCam", "key", pairs=pairs)
    assert not d2.lattice_built and d2.rms_before_px < 0.5


def test_deform_key_pose_on_prims_equals_the_path_form_and_the_cli(tmp_path, figure,
                                                                    capsys) -> None:
    """The documented form takes the key camera (and mesh) as prims or schema objects; it gives
    the path form's result, writes the CLI's points, and its points meet the sketch."""
    path, posed = _character(tmp_path, figure)
    stage = Usd.Stage.Open(str(path))
    body = stage.GetPrimAtPath("/Character/Body")
    frame = np.array(UsdGeom.Xformable(body).ComputeLocalToWorldTransform(0)).reshape(4, 4)
    P = camera_matrix_from_usd(stage.GetPrimAtPath("/KeyCam"), image_size=IMAGE,
                               frame_xform=frame)
    q_true = posed + _bump(posed)
    idx = np.random.default_rng(9).choice(np.flatnonzero(posed[:, 1] > 0.8), 25, replace=False)
    pairs = md.PointPairs(idx, project(P, q_true[idx]), image_size=IMAGE)
    d = md.deform_key_pose(UsdGeom.Camera(stage.GetPrimAtPath("/KeyCam")), "key", pairs=pairs,
                           mesh=UsdGeom.Mesh(body), iterations=3)
    assert capsys.readouterr() == ("", "")  # library code never prints
    legacy = md.deform_key_pose(stage, "/KeyCam", "key", pairs=pairs, iterations=3)
    np.testing.assert_array_equal(d.points_after, legacy.points_after)
    assert d.mesh_path == "/Character/Body" and d.warnings == [] and d.rounds == 3
    np.testing.assert_allclose(d.P, P)
    assert np.linalg.norm(project(P, d.points_after[idx]) - pairs.pixels, axis=1).max() < 0.5
    with pytest.raises(VdError, match="not valid"):
        md.deform_key_pose(stage.GetPrimAtPath("/Nope"), "key", pairs=pairs)
    out = md.write_key_pose_deformation(d, stage, tmp_path / "api.usda")  # the stage object
    assert out == tmp_path / "api.usda"
    pts_file = _points_json(tmp_path, idx, pairs.pixels, image_size=list(IMAGE))
    assert main(["deform", "--stage", str(path), "--camera", "/KeyCam", "--variant", "key",
                 "--points", str(pts_file), "--iterations", "3", "-o",
                 str(tmp_path / "cli.usda"), "-q"]) == 0
    got = []
    for name in ("api.usda", "cli.usda"):
        fresh = Usd.Stage.Open(str(tmp_path / name))
        prim = fresh.GetPrimAtPath("/Character/Body")
        prim.GetVariantSets().GetVariantSet("vdPose").SetVariantSelection("key")
        got.append(np.array(UsdGeom.Mesh(prim).GetPointsAttr().Get(), dtype=np.float64))
    np.testing.assert_allclose(got[0], got[1], atol=1e-6)
    np.testing.assert_allclose(got[0], d.points_after, atol=1e-6)


# ----------------------------------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------------------------------


def _points_json(tmp_path: Path, idx, pixels, **extra) -> Path:
    p = tmp_path / "points.json"
    p.write_text(json.dumps({"pairs": [{"point": int(i), "pixel": [float(x), float(y)]}
                                       for i, (x, y) in zip(idx, pixels, strict=True)],
                             **extra}))
    return p


def test_cli_end_to_end(tmp_path, figure, capsys) -> None:
    path, posed = _character(tmp_path, figure)
    stage = Usd.Stage.Open(str(path))
    frame = np.array(UsdGeom.Xformable(stage.GetPrimAtPath("/Character/Body"))
                     .ComputeLocalToWorldTransform(0)).reshape(4, 4)
    P = camera_matrix_from_usd(stage.GetPrimAtPath("/KeyCam"), image_size=IMAGE,
                               frame_xform=frame)
    q_true = posed + _bump(posed)
    idx = np.random.default_rng(9).choice(np.flatnonzero(posed[:, 1] > 0.9), 25, replace=False)
    far = np.flatnonzero(posed[:, 1] < 0.3)[:15]
    pts = _points_json(tmp_path, idx, project(P, q_true[idx]), clamp=far.tolist(),
                       image_size=list(IMAGE))
    out = tmp_path / "deformed.usda"
    code = main(["deform", "--stage", str(path), "--camera", "/KeyCam", "--variant", "key",
                 "--points", str(pts), "--radius", "0.3", "-o", str(out), "--json"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["variant"] == "key"
    assert summary["rms_px"]["after"] < 0.5 < summary["rms_px"]["before"]
    assert summary["moved_points"] > 25
    assert summary["input_points"] == 25 and summary["clamped_points"] == 15
    fresh = Usd.Stage.Open(str(out))
    body = fresh.GetPrimAtPath("/Character/Body")
    body.GetVariantSets().GetVariantSet("vdPose").SetVariantSelection("key")
    got = np.array(UsdGeom.Mesh(body).GetPointsAttr().Get(), dtype=np.float64)
    assert np.linalg.norm(project(P, got[idx]) - project(P, q_true[idx]), axis=1).max() < 0.5
    np.testing.assert_allclose(got[far], posed[far], atol=1e-6)
    # a variant that does not exist yet is created from the rest pose
    out2 = tmp_path / "new.usda"
    assert main(["deform", "--stage", str(path), "--camera", "/KeyCam", "--variant", "fresh",
                 "--points", str(pts), "--image-size", "640x480", "-o", str(out2), "-q"]) == 0
    assert capsys.readouterr().out == ""
    st2 = Usd.Stage.Open(str(out2))
    assert "fresh" in st2.GetPrimAtPath("/Character/Body").GetVariantSets().GetVariantSet(
        "vdPose").GetVariantNames()


@pytest.mark.parametrize("change, message", [
    ({"camera": "/Nope"}, "no camera prim"),
    ({"points_content": '{"image_size": [640, 480], "pairs": [{"point": 999999, '
                        '"pixel": [1, 2]}]}'}, "not a mesh point"),
    ({"points_content": "{oops"}, "not valid JSON"),
    ({"extra": ["--radius", "-1"]}, "radius"),
    ({"extra": ["--image-size", "640by480"]}, "image-size"),
    ({"variant": "bad name"}, "not a valid identifier"),
    ({"variant": "rest"}, "'rest' (the base pose)"),
    # the points file says 640x480: a different --image-size must not silently win
    ({"extra": ["--image-size", "320x240"]}, "differs from the points file's image_size"),
    ({"extra": ["--image-size", "640x481"]}, "640x480"),
    ({"out_is_input": True}, "overwrite the input"),
])
def test_cli_bad_input_exits_2_and_writes_nothing(tmp_path, figure, capsys, change,
                                                  message) -> None:
    path, _ = _character(tmp_path, figure)
    before = _sha(path)
    pts = tmp_path / "points.json"
    pts.write_text(change.get("points_content",
                              '{"image_size": [640, 480], "pairs": [{"point": 1, '
                              '"pixel": [300, 200]}]}'))
    out = path if change.get("out_is_input") else tmp_path / "out.usda"
    argv = ["deform", "--stage", str(path), "--camera", change.get("camera", "/KeyCam"),
            "--variant", change.get("variant", "key"), "--points", str(pts), "-o", str(out),
            *change.get("extra", [])]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    if not change.get("out_is_input"):
        assert not out.exists()
    assert _sha(path) == before
    leftovers = [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]
    assert leftovers == []


def test_deform_key_pose_refuses_rest_and_a_conflicting_image_size(tmp_path, figure) -> None:
    path, _ = _character(tmp_path, figure)
    stage = Usd.Stage.Open(str(path))
    pairs = md.PointPairs([1], [[300.0, 200.0]], image_size=IMAGE)
    with pytest.raises(VdError, match="reserved for the base pose"):
        md.deform_key_pose(stage, "/KeyCam", "rest", pairs=pairs)
    with pytest.raises(VdError, match="differs from the points file") as exc:
        md.deform_key_pose(stage, "/KeyCam", "key", pairs=pairs, image_size=(1280, 720),
                           pairs_file="pts.json")
    assert "pts.json" in str(exc.value) and "1280x720" in str(exc.value)
    # agreeing sizes are fine
    d = md.deform_key_pose(stage, "/KeyCam", "key", pairs=pairs, image_size=IMAGE)
    assert d.image_size == IMAGE


def test_stored_lattice_is_re_embedded_at_the_rest_pose(tmp_path, figure) -> None:
    # a lattice stored without its embedding primvars, a far-off pose variant selected: the
    # re-embedding must use the rest points (the pose's points lie largely outside the lattice)
    path, _ = _character(tmp_path, figure)
    stage = Usd.Stage.Open(str(path))
    rest = figure.points.astype(np.float64)
    top = rest + np.array([0.0, 0.9, 0.0])
    write_pose_variant(stage, "/Character/Body", "top", top)
    L = lattice_for_mesh(rest, figure.triangles, figure.skeleton, target_cells=1500)
    from vdusd.authoring.deform.lattice import PV_BARY, PV_CELL, write_lattice

    write_lattice(stage, "/Character/Body", L)
    body = stage.GetPrimAtPath("/Character/Body")
    for name in (PV_CELL, PV_BARY):
        UsdGeom.PrimvarsAPI(body).GetPrimvar(name).GetAttr().Block()
    body.GetVariantSets().GetVariantSet("vdPose").SetVariantSelection("top")
    assert np.allclose(UsdGeom.Mesh(body).GetPointsAttr().Get(), top, atol=1e-5)
    lat, built = md.mesh_lattice(body, md.rest_points(body, "vdPose"), figure.triangles)
    assert not built
    assert lat.bary.min() > -1e-6  # every rest point inside its cell
    np.testing.assert_allclose(lat.interpolate(lat.points), rest, atol=1e-5)
    # and the deformation of the selected pose works with it
    P = camera_matrix_from_usd(stage.GetPrimAtPath("/KeyCam"), image_size=IMAGE,
                               frame_xform=np.array(UsdGeom.Xformable(body)
                                                    .ComputeLocalToWorldTransform(0))
                               .reshape(4, 4))
    idx = np.random.default_rng(13).choice(np.flatnonzero(top[:, 1] > 2.0), 15, replace=False)
    sketch = project(P, top[idx] + _bump(top[idx] - [0.0, 0.9, 0.0]))
    d = md.deform_key_pose(stage, "/KeyCam", "top", pairs=md.PointPairs(idx, sketch),
                           image_size=IMAGE)
    assert not d.lattice_built and d.rms_after_px < 0.5 < d.rms_before_px


def test_cli_with_a_key_view_finds_mesh_and_camera(tmp_path, figure, capsys) -> None:
    path, posed = _character(tmp_path, figure)
    stage = Usd.Stage.Open(str(path))
    mesh = stage.GetPrimAtPath("/Character/Body")
    frame = np.array(UsdGeom.Xformable(mesh).ComputeLocalToWorldTransform(0)).reshape(4, 4)
    P_world = _camera(center=(2.5, 1.4, 2.5), target=(0.5, 0.95, -0.25))
    vs = stage.DefinePrim("/Character/ViewSpace", "VdViewSpace")
    vs.CreateRelationship("vd:target").SetTargets([mesh.GetPath()])
    kv = stage.DefinePrim("/Character/ViewSpace/Side", "VdKeyView")
    W_vs = np.array(UsdGeom.Xformable(stage.GetPrimAtPath("/Character"))
                    .ComputeLocalToWorldTransform(0)).reshape(4, 4)
    kv.CreateAttribute("vd:cameraMatrix", Sdf.ValueTypeNames.DoubleArray).Set(
        (P_world @ W_vs.T).reshape(-1).tolist())
    kv.CreateAttribute("vd:imageSize", Sdf.ValueTypeNames.Int2).Set(Gf.Vec2i(*IMAGE))
    # a second mesh: the target relationship, not "the only mesh", must pick the body
    UsdGeom.Mesh.Define(stage, "/Prop")
    stage.GetRootLayer().Save()
    P = P_world @ frame.T  # mesh local -> pixels
    q_true = posed + _bump(posed)
    idx = np.random.default_rng(11).choice(np.flatnonzero(posed[:, 1] > 0.9), 20,
                                           replace=False)
    pts = _points_json(tmp_path, idx, project(P, q_true[idx]))
    out = tmp_path / "side.usda"
    assert main(["deform", "--stage", str(path), "--camera", "/Character/ViewSpace/Side",
                 "--variant", "key", "--points", str(pts), "-o", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["mesh"] == "/Character/Body" and summary["image_size"] == list(IMAGE)
    assert summary["rms_px"]["after"] < 0.5 < summary["rms_px"]["before"]
