"""The view space picture (matplotlib): geometry helpers, the selection it shows, the PNG."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom

import vdusd  # noqa: F401
from vdusd.errors import VdError
from vdusd.preview.images import read_image
from vdusd.preview.viewspace_plot import _circle_on_sphere, az_el, frame_index, plot_view_space


@pytest.fixture(scope="module")
def shot_with_test_camera(tmp_path_factory):
    """The small shot plus /TestCam: frame 1 at the Front key camera, 2 half way to Left,
    3 at Left's key camera."""
    from see_shots import DIRECTIONS, LOOK_AT, make_shot

    folder = tmp_path_factory.mktemp("pshot")
    shot = make_shot(folder, frames=(1, 4))
    la = np.asarray(LOOK_AT)

    def centre(name):
        d = np.asarray(DIRECTIONS[name], float)
        return la - 4.0 * d / np.linalg.norm(d)

    mid = la + 4.0 * ((centre("Front") - la) + (centre("Left") - la)) / np.sqrt(2) / 4.0
    path = folder / "cams.usda"
    layer = Sdf.Layer.CreateNew(str(path))
    layer.subLayerPaths = [str(shot)]
    stage = Usd.Stage.Open(layer)
    cam = UsdGeom.Camera.Define(stage, "/TestCam")
    op = cam.MakeMatrixXform()
    for f, c in ((1, centre("Front")), (2, mid), (3, centre("Left"))):
        m = Gf.Matrix4d().SetLookAt(Gf.Vec3d(*c), Gf.Vec3d(*la), Gf.Vec3d(0, 1, 0))
        op.Set(m.GetInverse(), Usd.TimeCode(f))
    layer.Save()
    return path


def test_az_el_of_known_directions():
    az, el = az_el(np.array([[0, 0, -1], [1, 0, 0], [-1, 0, 0], [0, -1, 0], [0, 0, 1]], float))
    wrapped = (az[[0, 1, 2, 4]] - [0, -90, 90, 180] + 180.0) % 360.0 - 180.0  # ±180 alike
    assert np.allclose(wrapped, 0)
    assert np.allclose(el, [0, 0, 0, 90, 0])


def test_az_el_z_up_is_the_y_up_map_rotated():
    """A Z-up scene (the Y-up one rotated by x -> x, y -> z, z -> -y) has the same map: front
    (-Y) is azimuth 0, +Z is the pole, the left (+X) is still azimuth 90."""
    from vdusd.demo.figure import Y_TO_Z
    from vdusd.preview.viewspace_plot import _plot_xyz

    rng = np.random.default_rng(3)
    d = rng.normal(size=(50, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    az_y, el_y = az_el(d)
    az_z, el_z = az_el(d @ Y_TO_Z, "Z")
    assert np.allclose(az_y, az_z) and np.allclose(el_y, el_z)
    az, el = az_el(np.array([[0, 1, 0], [0, 0, -1], [-1, 0, 0.0]]), "Z")  # toward -Y, down, -X
    assert np.allclose(az, [0, 0, 90]) and np.allclose(el, [0, 90, 0])
    # the 3-D panel draws the up axis up, with the same picture for both frames
    p = rng.normal(size=(20, 3))
    assert np.allclose(np.stack(_plot_xyz(p)), np.stack(_plot_xyz(p @ Y_TO_Z, "Z")))
    assert np.allclose(np.stack(_plot_xyz(np.array([[0, 0, 2.0]]), "Z"))[:, 0], [0, 0, 2])
    with pytest.raises(VdError, match="up axis 'X'"):
        az_el(d, "X")


def test_threshold_circle_is_at_the_angle():
    u = np.array([0.3, 0.5, -0.8])
    u /= np.linalg.norm(u)
    ring = _circle_on_sphere(u, 0.7)
    assert np.allclose(np.linalg.norm(ring, axis=1), 1)
    assert np.allclose(np.arccos(np.clip(ring @ u, -1, 1)), 0.7)


def test_frame_index():
    t = np.array([1.0, 2.0, 3.0, 4.0])
    assert frame_index(t, 2.2) == 1 and frame_index(t, None) == 2
    assert frame_index(np.zeros(0), 3) is None


def test_plot_shows_selection_at_frame(shot_with_test_camera, tmp_path):
    from vdusd.preview.guides import build_scene

    stage = Usd.Stage.Open(str(shot_with_test_camera))
    scene = build_scene(stage, "/Character/ViewSpace", camera="/TestCam")
    out = tmp_path / "vs.png"
    summary = plot_view_space(scene, out, frame=2, size=(10, 5), dpi=80)
    assert summary.frame == 2.0 and summary.camera == "/TestCam"
    assert summary.path == out.absolute() and summary.view_space == "/Character/ViewSpace"
    sel = dict(summary.selected)
    assert sel.keys() == {"Front", "Left"}
    assert np.allclose(list(sel.values()), [0.5, 0.5])
    img = read_image(out)
    assert img.shape == (400, 800, 4) or img.shape == (400, 800, 3)
    rgb = img[:, :, :3].astype(int)

    def count(hexcol):
        c = np.array([int(hexcol[i:i + 2], 16) for i in (1, 3, 5)])
        return int((np.abs(rgb - c).sum(axis=2) < 30).sum())

    assert count("#14b314") > 50   # current viewpoint, path
    assert count("#1f5bd6") > 50   # selected key views
    assert count("#d62728") > 20   # unselected key views
    one = plot_view_space(scene, tmp_path / "f1.png", frame=1)
    assert [name for name, _ in one.selected] == ["Front"]
    assert one.as_dict()["selected"] == [{"keyView": "Front", "weight": one.selected[0][1]}]


def test_plot_without_camera_and_cli(shot_with_test_camera, tmp_path):
    from vdusd.cli import main
    from vdusd.errors import VdError
    from vdusd.preview.guides import build_scene

    stage = Usd.Stage.Open(str(shot_with_test_camera))
    scene = build_scene(stage, "/Character/ViewSpace", auto_camera=False)
    summary = plot_view_space(scene, tmp_path / "static.png")
    assert summary.camera is None and summary.selected == [] and summary.frame is None
    assert read_image(tmp_path / "static.png").shape[:2] == (600, 1300)
    with pytest.raises(VdError):
        plot_view_space(scene, tmp_path / "x.jpg")
    out = tmp_path / "cli.png"
    assert main(["plot", str(shot_with_test_camera), "--camera", "/TestCam", "--frame", "3",
                 "-o", str(out), "--quiet"]) == 0
    assert out.is_file()
    assert main(["plot", str(shot_with_test_camera), "-o", str(tmp_path / "y.png"),
                 "--viewspace", "/Nowhere"]) == 2
    assert main(["plot", str(shot_with_test_camera), "-o", str(tmp_path / "y.png"),
                 "--size", "huge"]) == 2


@pytest.mark.parametrize("frame, expect", [
    ("999", "--frame 999 is outside the frames 1..3 of camera /TestCam"),
    ("-5", "--frame -5 is outside the frames 1..3"),
    ("nan", "--frame nan is not a finite frame number"),
])
def test_plot_frame_outside_the_camera_frames_exits_2(shot_with_test_camera, tmp_path, capsys,
                                                      frame, expect):
    from vdusd.cli import main

    out = tmp_path / "vs.png"
    rc = main(["plot", str(shot_with_test_camera), "--camera", "/TestCam", "--frame", frame,
               "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and expect in err, err
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_plot_frame_between_samples_and_without_camera(shot_with_test_camera, tmp_path):
    from vdusd.errors import VdError
    from vdusd.preview.guides import build_scene

    stage = Usd.Stage.Open(str(shot_with_test_camera))
    scene = build_scene(stage, "/Character/ViewSpace", camera="/TestCam")
    # inside the range, between samples: the nearest sample is shown (documented)
    assert plot_view_space(scene, tmp_path / "a.png", frame=2.4, size=(4, 3)).frame == 2.0
    assert plot_view_space(scene, tmp_path / "b.png", frame=3.0, size=(4, 3)).frame == 3.0
    with pytest.raises(VdError, match=r"outside the frames 1\.\.3"):
        plot_view_space(scene, tmp_path / "c.png", frame=3.5)
    static = build_scene(stage, "/Character/ViewSpace", auto_camera=False)
    with pytest.raises(VdError, match="no shot camera"):
        plot_view_space(static, tmp_path / "d.png", frame=2.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "b.png"]
