"""Focal length keyed on the angle of view: a camera with twice the focal length and twice the
aperture blends exactly as the original; twice the focal length on the same aperture does not.

The view spaces are written as real USD files, baked to files, and the bakes reopened from disk;
expected weights and points are computed here from eq. 3.14 and the focal rule of
docs/blending.md, never taken from the code under test."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import box_mesh
from hypothesis import given, settings
from hypothesis import strategies as st
from pxr import Gf, Sdf, Usd, UsdGeom

from vdusd.authoring.camera_path import camera_path_from_camera
from vdusd.authoring.layers import KeySample, write_view_space
from vdusd.authoring.viewspace import look_at_matrix
from vdusd.errors import VdError
from vdusd.eval.bake import bake
from vdusd.eval.blend import Evaluator
from vdusd.eval.camera_sampling import sample_camera
from vdusd.eval.data import BlendSettings, ViewSpaceData
from vdusd.eval.query import ViewSpaceQuery
from vdusd.eval.tuples import DEFAULT_HORIZONTAL_APERTURE, equivalent_focal_length

VS = "/Character/ViewSpace"
MESH = "/Character/Body"
FRONT = np.array([0.0, 0.0, -1.0])
LEFT = np.array([1.0, 0.0, 0.0])
KEY_APERTURE = 36.0  # the key cameras layers.write_view_space authors
PHI = np.radians(30.0)  # the shot camera: 30 degrees from Front toward Left
SHOT_DIR = np.cos(PHI) * FRONT + np.sin(PHI) * LEFT


def _poses() -> dict[str, np.ndarray]:
    pts = box_mesh(2).points.astype(np.float64)
    return {"wide": pts * [1.3, 1.0, 1.0], "tele": pts * [1.0, 1.6, 1.0],
            "side": pts * [1.0, 1.0, 1.9] + [0.0, 0.1, 0.0]}


def _write(folder: Path, key_scale: float = 1.0) -> Path:
    """Key view Front with 'wide' (35 mm) and 'tele' (70 mm), Left with 'side' (50 mm), all at
    distance 4; the key cameras' focal lengths and apertures are both scaled by key_scale."""
    folder.mkdir()
    poses = _poses()
    samples = [KeySample("wide", poses["wide"].astype(np.float32), FRONT, 4.0,
                         focal_length=35.0 * key_scale, key_view="Front"),
               KeySample("tele", poses["tele"].astype(np.float32), FRONT, 4.0,
                         focal_length=70.0 * key_scale, key_view="Front"),
               KeySample("side", poses["side"].astype(np.float32), LEFT, 4.0,
                         focal_length=50.0 * key_scale, key_view="Left")]
    files = write_view_space(folder, samples, mesh=box_mesh(2))
    if key_scale != 1.0:
        layer = Sdf.Layer.FindOrOpen(str(files.viewspace))
        stage = Usd.Stage.Open(layer)
        for prim in stage.TraverseAll():
            if prim.IsA(UsdGeom.Camera):
                UsdGeom.Camera(prim).GetHorizontalApertureAttr().Set(KEY_APERTURE * key_scale)
        layer.Save()
    return files.shot


def _query(shot: Path) -> ViewSpaceQuery:
    """The view space of the shot, read from disk in a fresh stage."""
    stage = Usd.Stage.Open(str(shot))
    return ViewSpaceQuery(stage.GetPrimAtPath(VS))


def _shot_camera(stage: Usd.Stage, path: str, focal: float, aperture: float) -> None:
    cam = UsdGeom.Camera.Define(stage, path)
    cam.MakeMatrixXform().Set(look_at_matrix(-4.0 * SHOT_DIR, SHOT_DIR), Usd.TimeCode(1.0))
    cam.CreateFocalLengthAttr(float(focal))
    cam.CreateHorizontalApertureAttr(float(aperture))


def _bake(shot: Path, out: Path, focal: float, aperture: float
          ) -> tuple[np.ndarray, dict[str, float], dict[str, float]]:
    """Bake one frame through a camera (focal, aperture) at SHOT_DIR; reread the bake from disk:
    (points, pose weights by name, key view weights by name)."""
    stage = Usd.Stage.Open(str(shot))
    _shot_camera(stage, "/Shot", focal, aperture)
    bake(stage, VS, "/Shot", out, frames=[1.0], weights=True)
    return _read_bake(out)


def _read_bake(out: Path) -> tuple[np.ndarray, dict[str, float], dict[str, float]]:
    layer = Sdf.Layer.OpenAsAnonymous(str(out))  # from disk, not the registry's copy
    mesh = layer.GetPrimAtPath(MESH)
    pts = np.asarray(layer.QueryTimeSample(Sdf.Path(f"{MESH}.points"), 1.0), dtype=np.float64)

    def named(names: str, weights: str) -> dict[str, float]:
        n = list(mesh.attributes[names].default)
        w = np.asarray(layer.QueryTimeSample(Sdf.Path(f"{MESH}.{weights}"), 1.0))
        return dict(zip(n, w.tolist(), strict=True))

    return pts, named("vd:poseNames", "vd:poseWeights"), named("vd:keyViewNames", "vd:keyWeights")


def _truth(ratio: float, levels: tuple[float, float] = (35.0 / KEY_APERTURE, 70.0 / KEY_APERTURE)
           ) -> tuple[np.ndarray, dict[str, float], dict[str, float]]:
    """Eq. 3.14 with the radial cut-off at the threshold (pi/2, geodesic, alpha 2, both key views
    selected) and the focal rule on f / A: gamma between the levels f/A of 'wide' and 'tele'
    (35/36 and 70/36 on the key cameras), clamped."""
    theta = {"Front": PHI, "Left": np.pi / 2 - PHI}
    raw = {k: (1 / t) ** 2 - (1 / (np.pi / 2)) ** 2 for k, t in theta.items()}
    key = {k: r / sum(raw.values()) for k, r in raw.items()}
    lo, hi = levels
    gamma = min(max((ratio - lo) / (hi - lo), 0.0), 1.0)
    pose = {"wide": key["Front"] * (1 - gamma), "tele": key["Front"] * gamma,
            "side": key["Left"]}
    poses = _poses()
    return sum(w * poses[n] for n, w in pose.items()), pose, key


def _assert_matches(got: tuple, want: tuple) -> None:
    pts, pose_w, key_w = got
    w_pts, w_pose, w_key = want
    np.testing.assert_allclose(pts, w_pts, atol=2e-6)
    assert pose_w.keys() >= w_pose.keys()
    for name, w in w_pose.items():
        assert pose_w[name] == pytest.approx(w, abs=1e-6), name
    assert sum(pose_w.values()) == pytest.approx(1.0, abs=1e-6)
    for name, w in w_key.items():
        assert key_w[name] == pytest.approx(w, abs=1e-6), name


def test_twice_the_focal_length_and_twice_the_aperture_give_the_same_blend(tmp_path: Path
                                                                          ) -> None:
    shot = _write(tmp_path / "shot")
    base = _bake(shot, tmp_path / "base.usdc", 45.0, 36.0)
    twice_both = _bake(shot, tmp_path / "twice_both.usdc", 90.0, 72.0)
    twice_focal = _bake(shot, tmp_path / "twice_focal.usdc", 90.0, 36.0)

    _assert_matches(base, _truth(45.0 / 36.0))  # gamma = 2/7 between wide and tele
    # Same angle of view: the same weights and points, bit for bit.
    np.testing.assert_array_equal(twice_both[0], base[0])
    assert twice_both[1] == base[1] and twice_both[2] == base[2]
    # Twice the focal length on the same back is a narrower view: tele alone on Front.
    _assert_matches(twice_focal, _truth(90.0 / 36.0))
    assert twice_focal[1]["wide"] == 0.0 and base[1]["wide"] > 0.1
    assert np.abs(twice_focal[0] - base[0]).max() > 0.05


def test_key_cameras_with_twice_the_focal_length_and_aperture_blend_the_same(tmp_path: Path
                                                                            ) -> None:
    """The key views' film backs come from their key cameras: doubling both on every key camera
    (vd:focalLength and the camera's focalLength and horizontalAperture) changes nothing."""
    scaled = _write(tmp_path / "scaled", key_scale=2.0)
    q = _query(scaled)
    np.testing.assert_array_equal(q.data.sample_aperture, 2.0 * KEY_APERTURE)
    _assert_matches(_bake(scaled, tmp_path / "a.usdc", 45.0, 36.0), _truth(45.0 / 36.0))
    _assert_matches(_bake(scaled, tmp_path / "b.usdc", 90.0, 36.0), _truth(90.0 / 36.0))


def test_camera_path_keeps_the_angle_of_view(tmp_path: Path) -> None:
    """A VdCameraPath has no film back: its focal length is the camera's on USD's default one,
    and baking through the path equals baking through the camera."""
    shot = _write(tmp_path / "shot")
    stage = Usd.Stage.Open(str(shot))
    _shot_camera(stage, "/Shot", 90.0, 72.0)
    cp = camera_path_from_camera(stage, "/Shot", VS, "/ShotPath", [1.0])
    f_path = cp.GetFocalLengthAttr().Get(1.0)
    assert f_path == pytest.approx(90.0 * DEFAULT_HORIZONTAL_APERTURE / 72.0, rel=1e-12)
    bake(stage, VS, "/ShotPath", tmp_path / "path.usdc", frames=[1.0], weights=True)
    _assert_matches(_read_bake(tmp_path / "path.usdc"), _truth(90.0 / 72.0))


def test_default_aperture_is_usds_fallback_and_cameraless_samples_use_it(tmp_path: Path
                                                                        ) -> None:
    fallback = Usd.SchemaRegistry().FindConcretePrimDefinition("Camera") \
        .GetAttributeFallbackValue("horizontalAperture")
    assert fallback == DEFAULT_HORIZONTAL_APERTURE
    shot = _write(tmp_path / "shot")
    layer = Sdf.Layer.FindOrOpen(str(shot.parent / "viewspace.usda"))
    stage = Usd.Stage.Open(layer)
    for kv in ("Front", "Left"):
        p = stage.GetPrimAtPath(f"{VS}/{kv}")
        p.GetRelationship("vd:camera").ClearTargets(True)
        for s in p.GetAllChildren():
            s.GetRelationship("vd:camera").ClearTargets(True)
    layer.Save()
    q = _query(shot)
    np.testing.assert_array_equal(q.data.sample_aperture, DEFAULT_HORIZONTAL_APERTURE)
    # A shot camera authoring no aperture is on the same back: 45 mm is gamma = 10/35 again.
    stage = Usd.Stage.Open(str(shot))
    cam = UsdGeom.Camera.Define(stage, "/Shot")
    cam.MakeMatrixXform().Set(look_at_matrix(-4.0 * SHOT_DIR, SHOT_DIR), Usd.TimeCode(1.0))
    cam.CreateFocalLengthAttr(45.0)
    assert sample_camera(cam.GetPrim(), stage.GetPrimAtPath(VS), [1.0]).apertures[0] == fallback
    bake(stage, VS, "/Shot", tmp_path / "b.usdc", frames=[1.0], weights=True)
    _assert_matches(_read_bake(tmp_path / "b.usdc"), _truth(45.0 / 36.0))


def _matrix(fx: float, size: tuple[int, int]) -> np.ndarray:
    """A finite camera at (0, 0, 4) looking down -Z with fx = fy, principal point centred."""
    K = np.array([[fx, 0.0, size[0] / 2], [0.0, fx, size[1] / 2], [0.0, 0.0, 1.0]])
    R = np.diag([1.0, -1.0, -1.0])  # camera x right, y down, z forward (-Z of the frame)
    return K @ np.hstack([R, -R @ np.array([[0.0], [0.0], [4.0]])])


def test_key_view_with_only_a_camera_matrix_keys_on_fx_over_width(tmp_path: Path) -> None:
    """Without a vd:camera, the matrix's f_x / W is the key of the key view's camera: the
    camera-less sample's aperture is focal * W / f_x; a sample with its own camera keeps its
    camera's back."""
    shot = _write(tmp_path / "shot")
    layer = Sdf.Layer.FindOrOpen(str(shot.parent / "viewspace.usda"))
    stage = Usd.Stage.Open(layer)
    front = stage.GetPrimAtPath(f"{VS}/Front")
    front.GetRelationship("vd:camera").ClearTargets(True)
    wide = stage.GetPrimAtPath(f"{VS}/Front/S0")
    assert wide.GetAttribute("vd:pose").Get() == "wide"
    wide.GetRelationship("vd:camera").ClearTargets(True)
    size = (1000, 600)
    front.CreateAttribute("vd:cameraMatrix", Sdf.ValueTypeNames.DoubleArray).Set(
        _matrix(1.25 * size[0], size).reshape(-1).tolist())
    front.CreateAttribute("vd:imageSize", Sdf.ValueTypeNames.Int2).Set(Gf.Vec2i(*size))
    layer.Save()
    q = _query(shot)
    i_wide = [s.pose for s in q.samples].index("wide")
    i_tele = [s.pose for s in q.samples].index("tele")
    assert q.data.sample_aperture[i_wide] == pytest.approx(35.0 / 1.25, rel=1e-12)
    assert q.data.sample_aperture[i_tele] == KEY_APERTURE
    # wide is now at f/A = 1.25, tele at 70/36: a shot at the midpoint gets gamma = 1/2.
    mid = 0.5 * (1.25 + 70.0 / 36.0)
    got = _bake(shot, tmp_path / "m.usdc", mid * 40.0, 40.0)
    _assert_matches(got, _truth(mid, levels=(1.25, 70.0 / 36.0)))
    assert got[1]["wide"] == pytest.approx(got[1]["tele"], abs=1e-6)

    # Two camera-less samples at different focal lengths cannot share one matrix.
    stage = Usd.Stage.Open(layer)
    stage.GetPrimAtPath(f"{VS}/Front/S1").GetRelationship("vd:camera").ClearTargets(True)
    layer.Save()
    with pytest.raises(VdError, match=r"vd:cameraMatrix .*own vd:camera") as err:
        _query(shot)
    assert f"{VS}/Front" in str(err.value) and "viewspace.usda" in str(err.value)


def test_bad_key_camera_is_refused_naming_it(tmp_path: Path) -> None:
    shot = _write(tmp_path / "shot")
    layer = Sdf.Layer.FindOrOpen(str(shot.parent / "viewspace.usda"))
    stage = Usd.Stage.Open(layer)
    cam = stage.GetPrimAtPath(f"{VS}/KeyCameras/Left")
    UsdGeom.Camera(cam).GetHorizontalApertureAttr().Set(0.0)
    layer.Save()
    with pytest.raises(VdError, match=r"horizontalAperture 0\.0 must be finite and > 0") as err:
        _query(shot)
    assert f"{VS}/KeyCameras/Left" in str(err.value)
    stage = Usd.Stage.Open(layer)
    stage.GetPrimAtPath(f"{VS}/Left").GetRelationship("vd:camera").SetTargets([MESH])
    stage.GetPrimAtPath(f"{VS}/Left/S0").GetRelationship("vd:camera").ClearTargets(True)
    layer.Save()
    with pytest.raises(VdError, match=f"vd:camera {MESH} must be a Camera"):
        _query(shot)


def test_orthographic_key_camera_counts_as_the_default_back(tmp_path: Path) -> None:
    shot = _write(tmp_path / "shot")
    layer = Sdf.Layer.FindOrOpen(str(shot.parent / "viewspace.usda"))
    stage = Usd.Stage.Open(layer)
    UsdGeom.Camera(stage.GetPrimAtPath(f"{VS}/KeyCameras/Left")).GetProjectionAttr().Set(
        UsdGeom.Tokens.orthographic)
    layer.Save()
    q = _query(shot)
    i = [s.pose for s in q.samples].index("side")
    assert q.data.sample_aperture[i] == DEFAULT_HORIZONTAL_APERTURE


def test_animated_aperture_is_sampled_and_adds_frames(tmp_path: Path) -> None:
    shot = _write(tmp_path / "shot")
    stage = Usd.Stage.Open(str(shot))
    _shot_camera(stage, "/Shot", 45.0, 36.0)
    attr = UsdGeom.Camera(stage.GetPrimAtPath("/Shot")).GetHorizontalApertureAttr()
    attr.Set(36.0, 1.0)
    attr.Set(18.0, 3.0)  # zooms in by narrowing the back: f/A from 1.25 to 2.5
    s = sample_camera(stage.GetPrimAtPath("/Shot"), stage.GetPrimAtPath(VS), [1.0, 2.0, 3.0])
    np.testing.assert_allclose(s.apertures, [36.0, 27.0, 18.0])
    np.testing.assert_allclose(s.equivalent_focals, 45.0 * DEFAULT_HORIZONTAL_APERTURE
                               / np.array([36.0, 27.0, 18.0]), rtol=1e-12)
    res = bake(stage, VS, "/Shot", tmp_path / "z.usdc", weights=True)
    assert list(res.frames) == [1.0, 2.0, 3.0]  # the aperture's samples are the camera's frames
    names = ViewSpaceQuery(stage.GetPrimAtPath(VS)).data.pose_names
    want = [_truth(45.0 / a)[1] for a in (36.0, 27.0, 18.0)]
    for row, w in zip(res.pose_weights, want, strict=True):
        for name, value in w.items():
            assert row[names.index(name)] == pytest.approx(value, abs=1e-9)


# ---------------------------------------------------------------------------------- kernels


def _data(focals: list[float], aperture: float | None) -> ViewSpaceData:
    n = len(focals)
    poses = np.stack([np.full((4, 3), float(i + 1)) for i in range(n)]).astype(np.float32)
    return ViewSpaceData(
        directions=FRONT[None, :], look_ats=np.zeros((1, 3)),
        sample_key=np.zeros(n, dtype=np.int64), sample_distance=np.full(n, 4.0),
        sample_focal=np.asarray(focals, dtype=np.float64), sample_time=np.zeros(n),
        sample_pose=np.arange(n), poses=poses, settings=BlendSettings(),
        sample_aperture=None if aperture is None else np.full(n, aperture))


@settings(max_examples=60, deadline=None)
@given(levels=st.lists(st.floats(10.0, 200.0), min_size=2, max_size=4, unique=True),
       focal=st.floats(5.0, 300.0), aperture=st.floats(4.0, 80.0), k=st.floats(0.1, 10.0))
def test_a_common_aperture_blends_as_plain_focal_lengths(levels: list[float], focal: float,
                                                         aperture: float, k: float) -> None:
    """When every camera has the same aperture the blend is the focal-length blend of before
    (gamma linear in f), and scaling focal length and aperture together changes nothing."""
    levels = sorted(levels)
    if min(np.diff(levels)) < 1e-3 * levels[-1]:
        return
    c = -4.0 * FRONT
    plain = Evaluator(_data(levels, None)).weights_only(c, FRONT, focal).pose_weights
    on_back = Evaluator(_data(levels, aperture)).weights_only(
        c, FRONT, float(equivalent_focal_length(focal, aperture))).pose_weights
    np.testing.assert_allclose(on_back, plain, atol=1e-9)
    # ground truth: the two levels bracketing f, gamma = (f - f_a) / (f_b - f_a), clamped
    want = np.zeros(len(levels))
    if focal <= levels[0]:
        want[0] = 1.0
    elif focal >= levels[-1]:
        want[-1] = 1.0
    else:
        b = int(np.searchsorted(levels, focal, side="right"))
        g = (focal - levels[b - 1]) / (levels[b] - levels[b - 1])
        want[b - 1], want[b] = 1.0 - g, g
    np.testing.assert_allclose(plain, want, atol=1e-9)
    np.testing.assert_allclose(equivalent_focal_length(k * focal, k * aperture),
                               equivalent_focal_length(focal, aperture), rtol=1e-14)


def test_equivalent_focal_length_is_exact_on_the_default_back() -> None:
    f = np.array([12.5, 35.0, 50.0, 300.0])
    np.testing.assert_array_equal(equivalent_focal_length(f, DEFAULT_HORIZONTAL_APERTURE), f)
    np.testing.assert_array_equal(equivalent_focal_length(f), f)
    # f / A = 1 / (2 tan(theta / 2)): a 36 mm back at 18 mm sees 90 degrees horizontally
    theta = 2 * np.arctan(36.0 / (2 * 18.0))
    assert theta == pytest.approx(np.pi / 2)
    assert float(equivalent_focal_length(18.0, 36.0)) == pytest.approx(
        DEFAULT_HORIZONTAL_APERTURE / (2 * np.tan(theta / 2)))
    with pytest.raises(VdError, match=r"horizontal aperture 0\.0 must be finite and > 0"):
        equivalent_focal_length(f, np.array([20.0, 0.0, 1.0, 1.0]))
