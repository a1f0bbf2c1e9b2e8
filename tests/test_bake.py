"""Bake: USD cameras -> time-sampled points layers, checked against constructed ground truth."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import AXES, REPO, axis_samples, box_mesh, run_fresh
from hypothesis import given, settings
from hypothesis import strategies as st
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from vdusd.authoring.layers import KeySample, ShotFiles, write_shot_layer, write_view_space
from vdusd.authoring.viewspace import look_at_matrix
from vdusd.errors import VdError
from vdusd.eval.bake import bake
from vdusd.eval.data import BlendSettings

VS = "/Character/ViewSpace"
MESH = "/Character/Body"


def _camera(stage: Usd.Stage, path: str, centers: np.ndarray, targets: np.ndarray,
            frames: list[float], focal: float | list[float] = 50.0) -> UsdGeom.Camera:
    cam = UsdGeom.Camera.Define(stage, path)
    op = cam.MakeMatrixXform()
    focals = np.broadcast_to(np.asarray(focal, dtype=float), (len(frames),))
    for c, t, f, fl in zip(centers, targets, frames, focals, strict=True):
        d = (t - c) / np.linalg.norm(t - c)
        op.Set(look_at_matrix(c, d), Usd.TimeCode(f))
        cam.GetFocalLengthAttr().Set(float(fl), Usd.TimeCode(f))
    return cam


def _baked_points(path: Path, frame: float) -> np.ndarray:
    layer = Sdf.Layer.FindOrOpen(str(path))
    return np.asarray(layer.QueryTimeSample(Sdf.Path(f"{MESH}.points"), frame))


def test_key_view_cameras_reproduce_key_poses_exactly(shot_dir: Path, tmp_path: Path) -> None:
    stage = Usd.Stage.Open(str(shot_dir / "shot.usda"))
    dirs = np.array(list(AXES.values()), dtype=float)
    centers = -4.0 * dirs
    _camera(stage, "/KeyTour", centers, np.zeros_like(centers), list(range(1, 7)))
    out = tmp_path / "bake.usdc"
    res = bake(stage, VS, "/KeyTour", out, weights=True)
    np.testing.assert_allclose(res.pose_weights.sum(axis=1), 1.0, atol=1e-12)
    truth = axis_samples(box_mesh())
    for frame, s in zip(range(1, 7), truth, strict=True):
        np.testing.assert_allclose(_baked_points(out, frame), s.points, atol=1e-6)
    # the per-frame weights are on the mesh for a TD to read, and sum to one
    layer = Sdf.Layer.FindOrOpen(str(out))
    kw = np.asarray(layer.QueryTimeSample(Sdf.Path(f"{MESH}.vd:keyWeights"), 3.0))
    assert kw.shape == (6,) and np.isclose(kw.sum(), 1.0) and kw[2] == pytest.approx(1.0)


def test_bake_layer_composes_and_changes_nothing_else(shot_dir: Path, tmp_path: Path) -> None:
    stage = Usd.Stage.Open(str(shot_dir / "shot.usda"))
    out = shot_dir / "bake.usdc"
    res = bake(stage, VS, "/ShotCamera", out)
    assert list(res.frames) == [float(f) for f in range(1, 25)]
    layer = Sdf.Layer.FindOrOpen(str(out))
    assert layer.timeCodesPerSecond == 24 and layer.framesPerSecond == 24
    assert (layer.startTimeCode, layer.endTimeCode) == (1.0, 24.0)
    prov = layer.customLayerData["vdusd"]
    assert prov["viewSpace"] == VS and prov["camera"] == "/ShotCamera"
    assert prov["settings"]["selection"] == "radial"
    assert any(p.endswith("viewspace.usda") for p in prov["sourceLayers"])
    # only an over of the mesh (and its ancestors), holding points and extent
    specs = []
    layer.Traverse(Sdf.Path.absoluteRootPath, lambda p: specs.append(p))
    prims = [p for p in specs if p.IsPrimPath()]
    assert {str(p) for p in prims} == {"/Character", MESH}
    assert all(layer.GetPrimAtPath(p).specifier == Sdf.SpecifierOver for p in prims)
    props = {p.name for p in specs if p.IsPropertyPath()}
    assert props == {"points", "extent", "normals"}
    # as the strongest sublayer it drives the mesh; without it the rest pose shows
    write_shot_layer(ShotFiles.in_folder(shot_dir), ["./bake.usdc"])
    code = f"""
import numpy as np
from pxr import Usd, UsdGeom
s = Usd.Stage.Open({str(shot_dir / 'shot.usda')!r})
m = UsdGeom.Mesh(s.GetPrimAtPath({MESH!r}))
a = np.asarray(m.GetPointsAttr().Get(5))
b = np.asarray(m.GetPointsAttr().Get(20))
print(float(np.abs(a - b).max()), s.GetPrimAtPath({VS!r}).IsA("VdViewSpace"))
"""
    proc = run_fresh(code, env_extra={"PXR_PLUGINPATH_NAME": str(REPO / "plugInfo")},
                     with_repo=False)
    diff, typed = proc.stdout.split()
    assert float(diff) > 1e-3 and typed == "True", proc.stderr


def test_continuity_along_a_smooth_path(shot_dir: Path, tmp_path: Path) -> None:
    stage = Usd.Stage.Open(str(shot_dir / "shot.usda"))
    n = 200
    t = np.linspace(0, 2 * np.pi, n)
    centers = np.stack([4 * np.sin(t), 1.5 * np.sin(2 * t), 4 * np.cos(t)], axis=1)
    _camera(stage, "/Smooth", centers, np.zeros_like(centers), list(range(n)))
    out = tmp_path / "smooth.usdc"
    bake(stage, VS, "/Smooth", out, frames=[float(f) for f in range(n)])
    pts = np.stack([_baked_points(out, f) for f in range(n)])
    step = np.abs(np.diff(pts, axis=0)).max(axis=(1, 2))
    cam_step = np.linalg.norm(np.diff(centers, axis=0), axis=1)
    # poses differ by at most ~0.9 units; the pose change per frame is bounded by a constant
    # times the camera's angular step (Lipschitz), never a jump
    ang = cam_step / 4.0
    assert np.all(step <= 6.0 * ang + 1e-6), float((step / ang).max())


def test_distance_samples_reproduced_and_linear_between(tmp_path: Path) -> None:
    mesh = box_mesh(2)
    near, far = mesh.points * 0.5, mesh.points * 2.0
    samples = [KeySample("near", near, (0, 0, -1), 2.0, key_view="Front"),
               KeySample("far", far, (0, 0, -1), 6.0),
               KeySample("side", mesh.points, (1, 0, 0), 4.0, key_view="Side")]
    (tmp_path / "s").mkdir()
    files = write_view_space(tmp_path / "s", samples, mesh=mesh)
    stage = Usd.Stage.Open(str(files.shot))
    dists = [1.0, 2.0, 3.0, 4.0, 6.0, 8.0]
    centers = np.array([[0, 0, d] for d in dists], dtype=float)
    _camera(stage, "/Dolly", centers, np.zeros_like(centers), list(range(len(dists))))
    out = tmp_path / "dolly.usda"
    bake(stage, VS, "/Dolly", out, frames=[float(f) for f in range(len(dists))])
    for f, d in enumerate(dists):
        beta = np.clip((d - 2.0) / 4.0, 0, 1)
        np.testing.assert_allclose(_baked_points(out, f), (1 - beta) * near + beta * far,
                                   atol=1e-6)


def test_character_moving_with_camera_keeps_its_pose(shot_dir: Path, tmp_path: Path) -> None:
    stage = Usd.Stage.Open(str(shot_dir / "shot.usda"))
    frames = list(range(1, 11))
    offsets = np.array([[0.7 * f, 0.1 * f, -0.3 * f] for f in frames])
    ch_layer = Sdf.Layer.FindOrOpen(str(shot_dir / "character.usdc"))
    with Usd.EditContext(stage, Usd.EditTarget(stage.GetSessionLayer())):
        op = UsdGeom.Xformable(stage.GetPrimAtPath("/Character")).AddTranslateOp()
        for f, o in zip(frames, offsets, strict=True):
            op.Set(Gf.Vec3d(*o), Usd.TimeCode(f))
        c0 = np.array([2.0, 1.0, 3.0])
        _camera(stage, "/Follow", c0 + offsets, offsets, frames)
    del ch_layer
    out = tmp_path / "follow.usdc"
    bake(stage, VS, "/Follow", out, frames=[float(f) for f in frames])
    pts = np.stack([_baked_points(out, f) for f in frames])
    assert np.abs(pts - pts[0]).max() < 1e-5
    # and the pose is not the rest pose: it is a blend of key poses
    assert np.abs(pts[0] - box_mesh().points).max() > 1e-3


def test_single_key_view_and_default_time(tmp_path: Path) -> None:
    mesh = box_mesh(2)
    files = write_view_space(tmp_path, [KeySample("only", mesh.points * 3, (0, 0, -1), 4.0)],
                             mesh=mesh)
    stage = Usd.Stage.Open(str(files.shot))
    cam = UsdGeom.Camera.Define(stage, "/Still")
    cam.MakeMatrixXform().Set(look_at_matrix(np.array([3.0, 1.0, 1.0]),
                                             -np.array([3.0, 1.0, 1.0]) / np.sqrt(11)))
    out = tmp_path / "still.usda"
    res = bake(stage, VS, "/Still", out)
    assert any("no time samples" in w for w in res.warnings)
    layer = Sdf.Layer.FindOrOpen(str(out))
    np.testing.assert_allclose(np.asarray(layer.GetAttributeAtPath(f"{MESH}.points").default),
                               mesh.points * 3, atol=1e-6)


def test_frames_outside_stage_range_warn(shot_dir: Path, tmp_path: Path) -> None:
    stage = Usd.Stage.Open(str(shot_dir / "shot.usda"))
    res = bake(stage, VS, "/ShotCamera", tmp_path / "x.usdc", frames=[0.0, 12.0, 30.0])
    assert any("outside the stage's range" in w for w in res.warnings)
    assert list(res.frames) == [0.0, 12.0, 30.0]


def test_camera_at_look_at_point_is_an_error(shot_dir: Path, tmp_path: Path) -> None:
    stage = Usd.Stage.Open(str(shot_dir / "shot.usda"))
    cam = UsdGeom.Camera.Define(stage, "/AtCentre")
    cam.MakeMatrixXform().Set(Gf.Matrix4d(1.0), Usd.TimeCode(1))
    out = tmp_path / "never.usdc"
    with pytest.raises(VdError, match="look-at point"):
        bake(stage, VS, "/AtCentre", out)
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == ["shot"]


def _cli(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    return subprocess.run([sys.executable, "-m", "vdusd.cli", *args], capture_output=True,
                          text=True, env=env, cwd=REPO, check=False, timeout=120)


def test_cli_bake_and_inspect(shot_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "cli.usdc"
    proc = _cli("bake", str(shot_dir / "shot.usda"), "--camera", "/ShotCamera", "-o", str(out),
                "--frames", "1:24:2", "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["frames"] == 12 and Path(summary["output"]) == out
    proc = _cli("inspect", str(shot_dir / "shot.usda"), "--json")
    info = json.loads(proc.stdout)
    (vs,) = info["viewSpaces"]
    assert [k["name"] for k in vs["keyViews"]] == list(AXES)
    assert vs["keyViews"][0]["samples"][0] == {"distance": 4.0, "focalLength": 50.0,
                                               "samplingTime": 0.0, "pose": "poseFront"}
    human = _cli("inspect", str(shot_dir / "shot.usda")).stdout
    assert "Front: v = (+0.000, +0.000, -1.000)" in human


@pytest.mark.parametrize("case", ["not_camera", "missing_dir", "readonly_dir", "bad_frames",
                                  "no_stage"])
def test_cli_bad_input_exit_2_and_no_output(shot_dir: Path, tmp_path: Path, case: str) -> None:
    shot = str(shot_dir / "shot.usda")
    out = tmp_path / "out.usdc"
    args = ["bake", shot, "--camera", "/ShotCamera", "-o", str(out)]
    if case == "not_camera":
        args[3] = "/Character/Body"
    elif case == "missing_dir":
        out = tmp_path / "nowhere" / "out.usdc"
        args[-1] = str(out)
    elif case == "readonly_dir":
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        out = ro / "out.usdc"
        args[-1] = str(out)
        if os.geteuid() == 0:
            pytest.skip("root ignores directory permissions")
    elif case == "bad_frames":
        args += ["--frames", "9:1"]
    elif case == "no_stage":
        args[1] = str(tmp_path / "nope.usda")
    proc = _cli(*args)
    assert proc.returncode == 2, proc.stderr
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and "error" in err[0], proc.stderr
    assert not out.exists()
    leftovers = [p for p in out.parent.glob(".out*")] if out.parent.exists() else []
    assert leftovers == []


def test_sampling_order_follows_the_camera_path_time(tmp_path: Path) -> None:
    """Book 2.4: a camera moving forward then back along one direction. With sampling order the
    camera's vd:samplingTime picks the forward or the backward poses; without it the distance
    alone decides and the two movements interleave."""
    mesh = box_mesh(2)
    pts = mesh.points
    fwd = [KeySample(f"out{i}", pts * (1 + i), (0, 0, -1), 2.0 + i, sampling_time=float(i),
                     key_view="Front" if i == 0 else None) for i in range(3)]
    back = [KeySample(f"in{i}", pts * (10 + i), (0, 0, -1), 4.0 - i, sampling_time=3.0 + i)
            for i in range(1, 3)]
    side = [KeySample("side", pts, (1, 0, 0), 3.0, sampling_time=0.0, key_view="Side")]
    for order in (True, False):
        folder = tmp_path / f"order{order}"
        folder.mkdir()
        files = write_view_space(folder, fwd + back + side, mesh=mesh,
                                 settings=BlendSettings(use_sampling_order=order))
        stage = Usd.Stage.Open(str(files.shot))
        cam = _camera(stage, "/Cam", np.array([[0, 0, 3.0], [0, 0, 3.0]]), np.zeros((2, 3)),
                      [1.0, 2.0])
        st = cam.GetPrim().CreateAttribute("vd:samplingTime", Sdf.ValueTypeNames.Double)
        st.Set(1.0, Usd.TimeCode(1))  # on the way out, at d = 3: pose out1
        st.Set(4.0, Usd.TimeCode(2))  # on the way back, at d = 3: pose in1
        out = folder / "bake.usda"
        bake(stage, VS, "/Cam", out)
        a, b = _baked_points(out, 1.0), _baked_points(out, 2.0)
        if order:
            np.testing.assert_allclose(a, fwd[1].points, atol=1e-6)
            np.testing.assert_allclose(b, back[0].points, atol=1e-6)
        else:  # both frames are the same distance-only blend
            np.testing.assert_allclose(a, b, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 3000), seed=st.integers(0, 2**31 - 1))
def test_fast_extents_equal_numpy(n: int, seed: int) -> None:
    from vdusd.eval.extent import chunk_bounds, points_bounds

    p = np.random.default_rng(seed).normal(size=(2, n, 3)).astype(np.float32) * 10
    expected = np.stack([np.stack([f.min(axis=0), f.max(axis=0)]) for f in p])
    assert np.array_equal(points_bounds(p[0]), expected[0])
    assert np.array_equal(chunk_bounds(p), expected)


def test_outputs_get_normal_permissions(shot_dir: Path, tmp_path: Path) -> None:
    """Atomic outputs are not left 0600 by the temporary file: umask applies to new files and an
    existing file keeps its mode."""
    stage = Usd.Stage.Open(str(shot_dir / "shot.usda"))
    old = os.umask(0o022)
    try:
        out = tmp_path / "perm.usdc"
        bake(stage, VS, "/ShotCamera", out, frames=[1.0])
        assert out.stat().st_mode & 0o777 == 0o644
        out.chmod(0o640)
        bake(stage, VS, "/ShotCamera", out, frames=[2.0])
        assert out.stat().st_mode & 0o777 == 0o640
    finally:
        os.umask(old)


def test_bake_keeps_indexed_primvars_normals(tmp_path: Path) -> None:
    """DCC exporters write primvars:normals (often indexed); the bake keeps the primvar indexed
    with the same indices and writes one value per index. The key poses scale the box along an
    axis, which turns no face, so the authored normal is the ground truth at every frame."""
    mesh = box_mesh(2)
    mesh.write_normals = False
    files = write_view_space(tmp_path, axis_samples(mesh), mesh=mesh)
    stage = Usd.Stage.Open(str(files.shot))
    prim = stage.GetPrimAtPath(MESH)
    pv = UsdGeom.PrimvarsAPI(prim).CreatePrimvar("normals", Sdf.ValueTypeNames.Normal3fArray,
                                                 UsdGeom.Tokens.vertex)
    pv.Set([(0, 1, 0)])
    pv.SetIndices(Vt.IntArray([0] * len(mesh.points)))
    _camera(stage, "/Cam", np.array([[3.0, 1.0, 2.0], [-2.0, 2.0, 3.0]]), np.zeros((2, 3)),
            [1.0, 2.0])
    out = tmp_path / "n.usdc"
    bake(stage, VS, "/Cam", out)
    root = Sdf.Layer.CreateAnonymous(".usda")
    root.subLayerPaths = [str(out), str(files.shot)]
    composed = Usd.Stage.Open(root)
    m = UsdGeom.Mesh(composed.GetPrimAtPath(MESH))
    got_pv = UsdGeom.PrimvarsAPI(m).GetPrimvar("normals")
    assert got_pv.GetInterpolation() == UsdGeom.Tokens.vertex
    assert Sdf.Layer.FindOrOpen(str(out)).GetNumTimeSamplesForPath(
        f"{MESH}.primvars:normals") == 2
    for t in (1.0, 2.0):
        assert got_pv.IsIndexed()
        assert list(got_pv.GetIndices(t)) == [0] * len(mesh.points)
        got = np.asarray(got_pv.Get(t), dtype=np.float64)
        np.testing.assert_allclose(got, [[0.0, 1.0, 0.0]], atol=1e-6)


def test_cli_refuses_to_overwrite_an_input_layer(shot_dir: Path) -> None:
    before = (shot_dir / "camera.usdc").read_bytes()
    proc = _cli("bake", str(shot_dir / "shot.usda"), "--camera", "/ShotCamera", "-o",
                str(shot_dir / "camera.usdc"))
    assert proc.returncode == 2 and "layer of the input stage" in proc.stderr
    assert (shot_dir / "camera.usdc").read_bytes() == before


def test_sparse_keys_bake_every_frame_between(shot_dir: Path, tmp_path: Path) -> None:
    """A camera keyed at frames 1 and 13 moves on every frame between: all 13 are baked, and at
    frame 7 (rotated 90 degrees, on the Right key view) the pose is that key pose exactly."""
    stage = Usd.Stage.Open(str(shot_dir / "shot.usda"))
    xf = UsdGeom.Xform.Define(stage, "/Rig")
    rot = xf.AddRotateYOp()
    rot.Set(0.0, Usd.TimeCode(1))
    rot.Set(180.0, Usd.TimeCode(13))
    cam = UsdGeom.Camera.Define(stage, "/Rig/Cam")
    cam.MakeMatrixXform().Set(look_at_matrix(np.array([0.0, 0.0, 4.0]), np.array([0, 0, -1.0])))
    res = bake(stage, VS, "/Rig/Cam", tmp_path / "sparse.usdc")
    assert list(res.frames) == [float(f) for f in range(1, 14)]
    np.testing.assert_allclose(_baked_points(tmp_path / "sparse.usdc", 7.0),
                               axis_samples(box_mesh())[3].points, atol=1e-5)


def test_cli_bake_into_shot_and_json_default_time(shot_dir: Path, tmp_path: Path) -> None:
    stage = Usd.Stage.Open(str(shot_dir / "shot.usda"))
    still = UsdGeom.Camera.Define(stage, "/Still")
    still.MakeMatrixXform().Set(look_at_matrix(np.array([0.0, 0.0, 4.0]),
                                               np.array([0, 0, -1.0])))
    stage.GetRootLayer().Export(str(shot_dir / "still.usda"))
    proc = _cli("bake", str(shot_dir / "still.usda"), "--camera", "/Still", "-o",
                str(shot_dir / "bake.usdc"), "--into", str(shot_dir / "still.usda"), "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)  # strict JSON: no NaN for the default time
    assert summary["first"] is None and summary["frames"] == 1
    layer = Sdf.Layer.FindOrOpen(str(shot_dir / "still.usda"))
    layer.Reload()
    assert layer.subLayerPaths[0] == "./bake.usdc"
    composed = Usd.Stage.Open(str(shot_dir / "still.usda"))
    pts = np.asarray(UsdGeom.Mesh(composed.GetPrimAtPath(MESH)).GetPointsAttr().Get())
    np.testing.assert_allclose(pts, axis_samples(box_mesh())[0].points, atol=1e-6)


def test_nan_pose_variant_is_rejected(shot_dir: Path, tmp_path: Path) -> None:
    from vdusd.schema.pose_variants import write_variant_spec

    ch = Sdf.Layer.FindOrOpen(str(shot_dir / "character.usdc"))
    bad = box_mesh().points.copy()
    bad[3] = np.nan
    write_variant_spec(ch, Sdf.Path(MESH), "vdPose", "poseTop", bad)
    stage = Usd.Stage.Open(str(shot_dir / "shot.usda"))
    with pytest.raises(VdError, match=r"'poseTop' point 3 is \[nan, nan, nan\]"):
        bake(stage, VS, "/ShotCamera", tmp_path / "x.usdc")
    assert not (tmp_path / "x.usdc").exists()


def test_bake_takes_prims_and_schema_objects(shot_dir: Path, tmp_path: Path) -> None:
    """bake(view_space, camera, out) with a ViewSpace schema object / prim and a camera prim,
    like UsdSkel.BakeSkinning(root, interval): the key-view tour gives every key pose exactly,
    and the same points as the (stage, path, path) form."""
    from vdusd.schema import ViewSpace

    stage = Usd.Stage.Open(str(shot_dir / "shot.usda"))
    dirs = np.array(list(AXES.values()), dtype=float)
    cam = _camera(stage, "/KeyTour", -4.0 * dirs, np.zeros_like(dirs), list(range(1, 7)))
    res = bake(ViewSpace.Get(stage, VS), cam.GetPrim(), tmp_path / "prims.usdc")
    assert res.path == tmp_path / "prims.usdc"
    truth = axis_samples(box_mesh())
    for frame, s in zip(range(1, 7), truth, strict=True):
        np.testing.assert_allclose(_baked_points(res.path, frame), s.points, atol=1e-6)
    legacy = bake(stage, VS, "/KeyTour", tmp_path / "paths.usdc")
    for frame in range(1, 7):
        np.testing.assert_array_equal(_baked_points(res.path, frame),
                                      _baked_points(legacy.path, frame))
    np.testing.assert_array_equal(res.pose_weights, legacy.pose_weights)
    # a camera prim of another stage, an invalid prim and a non-camera are refused
    other = Usd.Stage.CreateInMemory()
    UsdGeom.Camera.Define(other, "/KeyTour")
    with pytest.raises(VdError, match="another stage"):
        bake(stage.GetPrimAtPath(VS), other.GetPrimAtPath("/KeyTour"), tmp_path / "x.usdc")
    with pytest.raises(VdError, match="not valid"):
        bake(stage.GetPrimAtPath("/Nope"), cam, tmp_path / "x.usdc")
    with pytest.raises(VdError, match="expected a Camera or VdCameraPath"):
        bake(stage.GetPrimAtPath(VS), stage.GetPrimAtPath(MESH), tmp_path / "x.usdc")
    assert not (tmp_path / "x.usdc").exists()
