"""`vdusd track-camera` (issue 14 part 1) against synthetic videos with known cameras.

The videos are rendered by vdusd.authoring.video.synthetic: textured planes and a box seen
through a known pinhole (f = 280 px on 320x240, principal point at the centre) along a known
path, a textured figure moving in front (masked by a keyed MASK.json), clean, JPEG-compressed
and motion-blurred. The written USD camera is reopened in a fresh stage and read back with
CameraMatrix.from_usd at every time code; errors are measured against the rendering cameras:

* rotation error: the angle of R_gt,i (R_est,i Aᵀ)ᵀ after the similarity alignment A (its
  rotation the chordal mean of R_gt,iᵀ R_est,i over the frames, its scale and translation the
  least-squares fit of the centres), and the gauge-free angle between R_i R_1ᵀ estimated and
  true;
* camera-centre error after the same alignment and after a centres-only (Umeyama)
  similarity, relative to the extent of the true path.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pxr import Usd, UsdGeom
from scipy.spatial.transform import Rotation

from vdusd.authoring.video.synthetic import make_video

W, H = 320, 240
FOCAL = 280.0
FRAMES = 24


# ------------------------------------------------------------------------------------------
# ground-truth measures (independent of the code under test)


def _rot_deg(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Angles (deg) of A_i B_iᵀ for stacks of rotations."""
    return np.degrees(Rotation.from_matrix(A @ np.swapaxes(B, 1, 2)).magnitude())


def pose_alignment(R_gt, C_gt, R_est, C_est):
    """Similarity (s, A, b) with X_gt ≈ s A X_est + b: A the chordal mean of R_gt,iᵀ R_est,i
    (R_est,i = R_gt,i A for a perfect reconstruction), s and b least squares on the centres."""
    M = np.einsum("nji,njk->ik", R_gt, R_est)
    U, _, Vt = np.linalg.svd(M)
    A = U @ np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    P = C_est @ A.T
    P0, G0 = P - P.mean(0), C_gt - C_gt.mean(0)
    s = float(np.sum(P0 * G0) / np.sum(P0 ** 2))
    return s, A, C_gt.mean(0) - s * P.mean(0)


def umeyama(src, dst):
    """Least-squares similarity dst ≈ s A src + b (Umeyama 1991)."""
    ms, md = src.mean(0), dst.mean(0)
    S0, D0 = src - ms, dst - md
    U, sv, Vt = np.linalg.svd(D0.T @ S0 / len(src))
    E = np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))])
    A = U @ E @ Vt
    s = float(np.trace(np.diag(sv) @ E) / np.mean(np.sum(S0 ** 2, axis=1)))
    return s, A, md - s * A @ ms


def errors(video, R_est, C_est) -> dict:
    """Rotation and centre errors of estimated world-to-camera rotations (rows: x right,
    y down, z forward) and centres against the video's rendering cameras."""
    ext = float(np.linalg.norm(video.centers.max(0) - video.centers.min(0)))
    s, A, b = pose_alignment(video.R, video.centers, R_est, C_est)
    c_err = np.linalg.norm(s * C_est @ A.T + b - video.centers, axis=1) / ext
    r_err = _rot_deg(video.R, R_est @ A.T)
    rel = _rot_deg(video.R @ video.R[0].T, R_est @ R_est[0].T)
    su, Au, bu = umeyama(C_est, video.centers)
    u_err = np.linalg.norm(su * C_est @ Au.T + bu - video.centers, axis=1) / ext
    return {"rot_med": float(np.median(r_err)), "rel_rot_med": float(np.median(rel)),
            "centre_max": float(c_err.max()), "centre_umeyama_max": float(u_err.max()),
            "scale": s}


def usd_cameras(path: Path, n: int):
    """(R (n,3,3), C (n,3), K (n,3,3)) read back from the written camera in a fresh stage."""
    from vdusd.camera import CameraMatrix

    stage = Usd.Stage.Open(str(path))
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/Track/Camera"))
    assert cam
    Rs, Cs, Ks = [], [], []
    for i in range(n):
        m = CameraMatrix.from_usd(cam, Usd.TimeCode(i + 1), image_size=(W, H))
        Rs.append(m.R)
        Cs.append(m.center)
        Ks.append(m.K)
    return np.stack(Rs), np.stack(Cs), np.stack(Ks), stage


# ------------------------------------------------------------------------------------------
# fixtures: rendered once per module


def write_sequence(frames, folder: Path) -> str:
    folder.mkdir(parents=True, exist_ok=True)
    for i, f in enumerate(frames):
        cv2.imwrite(str(folder / f"frame.{i + 1:04d}.png"), f)
    return str(folder / "frame.%04d.png")


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    video = make_video(FRAMES, (W, H), focal_px=FOCAL)
    root = tmp_path_factory.mktemp("track")
    pattern = write_sequence(video.frames, root / "clean")
    (root / "mask.json").write_text(json.dumps(video.mask_doc))
    return video, root, pattern


def run_cli(argv, capfd):
    from vdusd.cli import main

    status = main(argv)
    out, err = capfd.readouterr()
    return status, out, err


def snapshot(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): (hashlib.sha256(p.read_bytes()).hexdigest()
                                         if p.is_file() else "dir")
            for p in sorted(folder.rglob("*"))}


# ------------------------------------------------------------------------------------------
# the clean video through the CLI: USD content and accuracy


def test_clean_video_cli(clean, capfd, tmp_path):
    video, root, pattern = clean
    out = tmp_path / "camera.usda"
    status, stdout, err = run_cli(["track-camera", pattern, "--mask", str(root / "mask.json"),
                                   "--focal-px", str(FOCAL), "-o", str(out), "--json"], capfd)
    assert status == 0, err
    info = json.loads(stdout)
    assert info["frames"] == FRAMES and info["camera_prim"] == "/Track/Camera"
    assert len(info["rms_px"]) == FRAMES and info["focal_px"] == pytest.approx(FOCAL)
    R, C, K, stage = usd_cameras(out, FRAMES)
    # stage timing: one sample per frame at the video's rate (an image sequence: 24 fps)
    assert stage.GetTimeCodesPerSecond() == 24 and stage.GetFramesPerSecond() == 24
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1, FRAMES)
    cam = stage.GetPrimAtPath("/Track/Camera")
    xf = UsdGeom.Xformable(cam).GetOrderedXformOps()[0]
    assert xf.GetAttr().GetTimeSamples() == [float(i + 1) for i in range(FRAMES)]
    np.testing.assert_allclose(K[:, 0, 0], FOCAL, rtol=1e-5)
    np.testing.assert_allclose(K[:, :2, 2], np.tile([W / 2, H / 2], (FRAMES, 1)), atol=1e-3)
    # accuracy against the rendering cameras
    e = errors(video, R, C)
    assert e["rot_med"] <= 0.3 and e["rel_rot_med"] <= 0.3, e
    assert e["centre_max"] <= 0.01 and e["centre_umeyama_max"] <= 0.01, e
    # per-frame RMS: on the camera, one sample per frame, near the noise (8-bit rendering)
    rms = cam.GetAttribute("vdusd:reprojectionRmsPx")
    vals = np.array([rms.Get(float(i + 1)) for i in range(FRAMES)])
    np.testing.assert_allclose(vals, info["rms_px"], rtol=1e-6)
    assert np.all(vals < 0.5) and info["rms_all_px"] < 0.3
    # the background points: a guide, lying on the scene's planes after the alignment
    pts_prim = UsdGeom.Points(stage.GetPrimAtPath("/Track/BackgroundPoints"))
    assert UsdGeom.Imageable(pts_prim).GetPurposeAttr().Get() == UsdGeom.Tokens.guide
    X = np.array(pts_prim.GetPointsAttr().Get(), float)
    assert len(X) == info["points"] > 100
    s, A, b = pose_alignment(video.R, video.centers, R, C)
    Xg = s * X @ A.T + b
    d = np.min(np.stack([np.abs((Xg - r.origin) @ np.cross(r.u, r.v)
                                / np.linalg.norm(np.cross(r.u, r.v)))
                         for r in video.scene.rects]), axis=0)
    # depth precision at 4-7 units with a 1.8-unit baseline, f = 280 px and ~0.15 px noise is
    # about z^2 / (f b) * 0.15 = 0.005-0.015 units
    assert np.median(d) < 0.02 and np.quantile(d, 0.95) < 0.08, np.quantile(d, [0.5, 0.95])


@pytest.mark.parametrize("kind", ["jpeg", "blur"])
def test_degraded_videos(kind):
    """JPEG compression (quality 60) and motion blur (a half-frame shutter) through the
    library entry point."""
    from vdusd.authoring.video.track_camera import TrackOptions, track_camera
    from vdusd.authoring.video.video_io import mask_from_document

    kw = {"jpeg_quality": 60} if kind == "jpeg" else {"motion_blur": 5, "noise_sigma": 1.0}
    video = make_video(20, (W, H), focal_px=FOCAL, seed=3, **kw)
    mask = mask_from_document(video.mask_doc)
    track = track_camera(video.frames, 30.0, TrackOptions(focal_px=FOCAL, mask=mask))
    e = errors(video, track.R, track.centers)
    assert e["rot_med"] <= 0.3 and e["rel_rot_med"] <= 0.3, e
    assert e["centre_max"] <= 0.01, e
    assert track.rms_all_px < 0.6, track.rms_all_px


def test_long_video_path_keyframes_windows_and_resection(clean):
    """The long-video path on a short video (forced by the settings): the global adjustment
    of 8 of the 24 frames (keyframes and evenly spaced ones), the others resected, with more
    keyframes (1 % image motion, 90 % of the points) adjusted in windows of 2; the same
    accuracy targets and a per-frame RMS at the noise level on every frame."""
    from vdusd.authoring.video.reconstruction import ReconSettings
    from vdusd.authoring.video.track_camera import TrackOptions, track_camera
    from vdusd.authoring.video.video_io import mask_from_document

    video, _, _ = clean
    mask = mask_from_document(video.mask_doc)
    recon = ReconSettings(max_adjusted_frames=8, local_window=2, keyframe_motion=0.01,
                           keyframe_fraction=0.9)
    track = track_camera(video.frames, 24.0, TrackOptions(focal_px=FOCAL, mask=mask,
                                                          recon=recon))
    assert len(track.keyframes) >= 5  # more than the window: the windowed adjustment ran
    e = errors(video, track.R, track.centers)
    assert e["rot_med"] <= 0.3 and e["rel_rot_med"] <= 0.3, e
    assert e["centre_max"] <= 0.01, e
    assert track.rms_px.max() < 0.5 and track.rms_all_px < 0.3, track.rms_px


def test_adjusted_frames_and_point_refinement():
    """adjusted_frames keeps every keyframe, the ends, and spreads the rest; refine_points
    moves perturbed points back onto exact observations with the cameras fixed."""
    from vdusd.authoring.video.reconstruction import adjusted_frames, refine_points

    assert adjusted_frames(10, [0, 4], 12) == list(range(10))
    got = adjusted_frames(240, [0, 41, 161], 12)
    assert len(got) == 12 and {0, 41, 161, 239} <= set(got) and got == sorted(set(got))
    assert max(np.diff(got)) <= 240 // 8
    assert adjusted_frames(100, list(range(0, 100, 5)), 12) == list(range(0, 100, 5)) + [99]
    rng = np.random.default_rng(2)
    K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    R = Rotation.from_rotvec(np.c_[np.zeros(5), np.linspace(0, 0.2, 5), np.zeros(5)]
                             ).as_matrix()
    t = np.c_[np.linspace(0, -1, 5), np.zeros(5), np.zeros(5)]
    X = rng.uniform([-2, -1, 4], [2, 1, 7], (30, 3))
    cam, pt = (a.ravel() for a in np.meshgrid(np.arange(5), np.arange(30), indexing="ij"))
    xc = np.einsum("nij,nj->ni", R[cam], X[pt]) + t[cam]
    obs = xc[:, :2] / xc[:, 2:] * 300.0 + [160, 120]
    one = cam > 0  # the last point seen once only: it stays where it is
    keep = ~((pt == 29) & one)
    start = X + rng.normal(0, 0.05, X.shape)
    got = refine_points(start, R, t, K, cam[keep], pt[keep], obs[keep], iterations=8)
    np.testing.assert_allclose(got[:29], X[:29], atol=1e-8)
    np.testing.assert_array_equal(got[29], start[29])


def test_self_calibration_and_known_distance_on_a_movie(clean, capfd, tmp_path):
    """An MJPG movie (OpenCV writes and reads it): no intrinsics given, so the focal length
    is self-calibrated with its uncertainty; the known distance between two back-wall points
    3 m apart fixes the scale, so the path is metric."""
    video, root, _ = clean
    movie = tmp_path / "clip.avi"
    wr = cv2.VideoWriter(str(movie), cv2.VideoWriter_fourcc(*"MJPG"), 25, (W, H), False)
    assert wr.isOpened()
    for f in video.frames:
        wr.write(f)
    wr.release()
    Xa, Xb = video.scene.points[:2]
    xc = np.stack([Xa, Xb]) @ video.R[0].T + video.t[0]
    px = xc[:, :2] / xc[:, 2:] * FOCAL + [W / 2, H / 2]
    dist = float(np.linalg.norm(Xa - Xb))
    arg = f"{px[0, 0]},{px[0, 1]}:{px[1, 0]},{px[1, 1]}={dist}"
    out = tmp_path / "cam.usdc"
    status, stdout, err = run_cli(["track-camera", str(movie), "--mask",
                                   str(root / "mask.json"), "--known-distance", arg,
                                   "-o", str(out), "--json"], capfd)
    assert status == 0, err
    info = json.loads(stdout)
    assert info["fps"] == 25 and info["self_calibrated"] and info["scale_known"]
    assert abs(info["focal_px"] - FOCAL) <= 0.02 * FOCAL, info["focal_px"]
    assert 0 < info["focal_std_px"] < 0.05 * FOCAL
    R, C, _, stage = usd_cameras(out, FRAMES)
    assert stage.GetTimeCodesPerSecond() == 25
    e = errors(video, R, C)
    assert e["rot_med"] <= 0.3 and e["centre_max"] <= 0.01, e
    assert e["scale"] == pytest.approx(1.0, abs=0.02)  # metres: no scale left to fit
    # the layer passes the Omniverse asset validator (extents of the guide points included)
    import shutil
    import subprocess
    import sys

    exe = shutil.which("omni_asset_validate") or str(Path(sys.executable).parent /
                                                     "omni_asset_validate")
    proc = subprocess.run([exe, str(out)], capture_output=True, text=True, timeout=300,
                          check=False, env={"PATH": "/usr/bin:/bin"})
    log = proc.stdout + proc.stderr
    assert "No issues found" in log or ("Failures: 0" in log and "Errors: 0" in log), log[-2000:]


def test_rotation_only(tmp_path, capfd):
    """A panning camera: refused with the rotation-only solution offered; with
    --rotation-only every camera sits at the origin and the rotations are right."""
    video = make_video(12, (W, H), focal_px=FOCAL, kind="rotate", figure=False, seed=5)
    pattern = write_sequence(video.frames, tmp_path / "pan")
    before = snapshot(tmp_path)
    out = tmp_path / "pan.usda"
    status, _, err = run_cli(["track-camera", pattern, "--focal-px", str(FOCAL), "-o",
                              str(out)], capfd)
    lines = err.strip().splitlines()
    assert status == 2 and len(lines) == 1 and "--rotation-only" in lines[0], err
    assert "static camera" in lines[0] and snapshot(tmp_path) == before
    status, stdout, err = run_cli(["track-camera", pattern, "--focal-px", str(FOCAL),
                                   "--rotation-only", "-o", str(out), "--json"], capfd)
    assert status == 0, err
    assert json.loads(stdout)["rotation_only"]
    R, C, _, _ = usd_cameras(out, 12)
    np.testing.assert_allclose(C, 0.0, atol=1e-5)
    rel = _rot_deg(video.R @ video.R[0].T, R @ R[0].T)
    assert np.median(rel) <= 0.3 and rel.max() <= 0.6, rel
    # without intrinsics: the focal length from the rotation's homographies, with its std
    status, stdout, err = run_cli(["track-camera", pattern, "--rotation-only", "-o", str(out),
                                   "--json"], capfd)
    assert status == 0, err
    info = json.loads(stdout)
    assert info["self_calibrated"] and 0 < info["focal_std_px"] < 0.01 * FOCAL
    assert abs(info["focal_px"] - FOCAL) <= max(4 * info["focal_std_px"], 0.005 * FOCAL)
    R, _, K, _ = usd_cameras(out, 12)
    np.testing.assert_allclose(K[:, 0, 0], info["focal_px"], rtol=1e-5)
    assert np.median(_rot_deg(video.R @ video.R[0].T, R @ R[0].T)) <= 0.3


# ------------------------------------------------------------------------------------------
# bad input: exit 2, one line, inputs unchanged, no file left


def _garbage(ws: Path) -> list[str]:
    (ws / "bad.mp4").write_bytes(os.urandom(2000))
    return ["bad.mp4"]


def _empty(ws: Path) -> list[str]:
    (ws / "empty.mp4").write_bytes(b"")
    return ["empty.mp4"]


def _no_frames(ws: Path) -> list[str]:
    (ws / "seq").mkdir()
    return [str(Path("seq") / "frame.%04d.png")]


def _single(ws: Path) -> list[str]:
    (ws / "one").mkdir()
    cv2.imwrite(str(ws / "one" / "frame.0001.png"), make_video(1, (W, H)).frames[0])
    return [str(Path("one") / "frame.%04d.png")]


def _uniform(ws: Path) -> list[str]:
    (ws / "flat").mkdir()
    for i in range(5):
        cv2.imwrite(str(ws / "flat" / f"frame.{i + 1:04d}.png"), np.full((H, W), 128, np.uint8))
    return [str(Path("flat") / "frame.%04d.png"), "--focal-px", "280"]


def _full_mask(ws: Path) -> list[str]:
    (ws / "v").mkdir()
    for i, f in enumerate(make_video(4, (W, H), figure=False).frames):
        cv2.imwrite(str(ws / "v" / f"frame.{i + 1:04d}.png"), f)
    doc = {"image": {"width": W, "height": H},
           "keys": [{"frame": 1, "polygons": [[[-5, -5], [W + 5, -5], [W + 5, H + 5],
                                               [-5, H + 5]]]}]}
    (ws / "mask.json").write_text(json.dumps(doc))
    return [str(Path("v") / "frame.%04d.png"), "--mask", "mask.json"]


def _mask_mismatch(ws: Path) -> list[str]:
    args = _full_mask(ws)
    doc = {"image": {"width": W, "height": H},
           "keys": [{"frame": 1, "polygons": [[[0, 0], [10, 0], [10, 10]]]},
                    {"frame": 5, "polygons": [[[0, 0], [10, 0], [10, 10], [0, 10]]]}]}
    (ws / "mask.json").write_text(json.dumps(doc))
    return args


def _bad_distance(ws: Path) -> list[str]:
    return [*_single(ws)[:1], "--known-distance", "1,2:3=4"]


def _bad_prim(ws: Path) -> list[str]:
    return [*_single(ws)[:1], "--camera-prim", "Camera"]


def _bad_fov(ws: Path) -> list[str]:
    return [*_single(ws)[:1], "--fov", "180"]


CASES = {
    "unreadable video": (_garbage, "OpenCV cannot open"),  # in a fresh process: see below
    "empty video": (_empty, "empty"),
    "pattern without frames": (_no_frames, "no frame"),
    "single frame": (_single, "at least 2"),
    "too few features": (_uniform, "features"),
    "mask covering everything": (_full_mask, "mask covers"),
    "mask keys not interpolable": (_mask_mismatch, "vertex by vertex"),
    "bad known distance": (_bad_distance, "X1,Y1:X2,Y2=METERS"),
    "relative camera prim": (_bad_prim, "not an absolute prim path"),
    "angle of view out of range": (_bad_fov, "0 < fov < 180"),
}


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input(name, tmp_path, capfd, monkeypatch):
    setup, expected = CASES[name]
    ws = tmp_path / "ws"
    ws.mkdir()
    args = setup(ws)
    monkeypatch.chdir(ws)
    before = snapshot(ws)
    argv = ["track-camera", *args, "-o", "cam.usda"]
    if name == "unreadable video":
        # FFmpeg logs to file descriptor 2 from C; the console script captures that, which
        # only a real process shows
        import subprocess
        import sys

        from conftest import REPO

        env = {**os.environ, "PYTHONPATH": str(REPO)}
        proc = subprocess.run([sys.executable, "-m", "vdusd.cli", *argv], cwd=ws, env=env,
                              capture_output=True, text=True, timeout=120, check=False)
        status, stdout, err = proc.returncode, proc.stdout, proc.stderr
    else:
        status, stdout, err = run_cli(argv, capfd)
    lines = err.strip().splitlines()
    assert status == 2, (status, err)
    assert len(lines) == 1 and lines[0].startswith("vdusd track-camera: error:"), err
    assert expected in lines[0], lines[0]
    assert "Traceback" not in err and stdout == ""
    assert snapshot(ws) == before  # inputs byte-identical, no file left


# ------------------------------------------------------------------------------------------
# the pieces


def test_read_frames_exr_and_sequences(tmp_path):
    """EXR frames (linear float, OpenImageIO) come back as 8-bit sRGB; a gap in a sequence
    is refused."""
    import OpenImageIO as oiio  # noqa: N813

    from vdusd.authoring.video.video_io import read_frames
    from vdusd.errors import VdError

    rng = np.random.default_rng(0)
    lin = rng.random((3, 16, 24)).astype(np.float32)
    for i in range(3):
        spec = oiio.ImageSpec(24, 16, 1, oiio.FLOAT)
        out = oiio.ImageOutput.create(str(tmp_path / f"f.{i + 7}.exr"))
        out.open(str(tmp_path / f"f.{i + 7}.exr"), spec)
        out.write_image(lin[i][:, :, None])
        out.close()
    frames, fps = read_frames(tmp_path / "f.%d.exr", fps=12)
    srgb = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * lin ** (1 / 2.4) - 0.055)
    assert fps == 12 and frames.shape == (3, 16, 24) and frames.dtype == np.uint8
    assert np.abs(frames.astype(int) - np.round(srgb * 255)).max() <= 1
    (tmp_path / "f.8.exr").unlink()
    with pytest.raises(VdError, match=r"frame 8 .* is missing"):
        read_frames(tmp_path / "f.%d.exr")


def test_mask_interpolation(tmp_path):
    """Keys interpolated vertex by vertex, held outside the keyed range; the raster covers the
    polygon (pixels with the top-left pixel's centre at (0.5, 0.5))."""
    from vdusd.authoring.video.video_io import load_mask, mask_for_frame, mask_polygons

    a = [[10, 10], [50, 10], [50, 30], [10, 30]]
    b = [[110, 60], [150, 60], [150, 80], [110, 80]]
    doc = {"image": {"width": 200, "height": 100},
           "keys": [{"frame": 9, "polygons": [b]}, {"frame": 1, "polygons": [a]}]}
    (tmp_path / "m.json").write_text(json.dumps(doc))
    m = load_mask(tmp_path / "m.json")
    np.testing.assert_allclose(mask_polygons(m, 5)[0], (np.array(a) + np.array(b)) / 2)
    np.testing.assert_allclose(mask_polygons(m, 0)[0], a)
    np.testing.assert_allclose(mask_polygons(m, 20)[0], b)
    r = mask_for_frame(m, 5, (200, 100))
    # polygon [60, 100] x [35, 55]: pixel centres i + 0.5 inside
    expect = np.zeros((100, 200), bool)
    expect[35:55, 60:100] = True
    assert np.sum(r != expect) <= 2 * (40 + 20)  # boundary pixels only
    assert r[45, 80] and not r[45, 30] and not r[20, 80]


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 30), st.integers(31, 60), st.floats(0, 1))
def test_mask_vertices_move_on_segments(k0, k1, a):
    """Between two keys every vertex lies on the segment joining its two key positions, at
    the frame's fraction of the way."""
    from vdusd.authoring.video.video_io import MaskKeys, mask_polygons

    rng = np.random.default_rng(k0 * 100 + k1)
    p, q = rng.uniform(0, 300, (2, 7, 2))
    m = MaskKeys(np.array([k0, k1]), [[p], [q]], (320, 240))
    frame = k0 + a * (k1 - k0)
    got = mask_polygons(m, frame)[0]
    np.testing.assert_allclose(got, p + (frame - k0) / (k1 - k0) * (q - p), atol=1e-9)


def _ba_problem(rng, noise=0.3):
    n_cam, n_pts = 6, 80
    X = rng.uniform([-3, -2, 3], [3, 2, 7], (n_pts, 3))
    rv = np.c_[np.zeros(n_cam), np.linspace(0, 0.25, n_cam), np.zeros(n_cam)]
    tv = np.c_[np.linspace(0, -1.2, n_cam), np.zeros(n_cam), np.linspace(0, 0.3, n_cam)]
    Rm = Rotation.from_rotvec(rv).as_matrix()
    ci, pi = np.meshgrid(np.arange(n_cam), np.arange(n_pts), indexing="ij")
    ci, pi = ci.ravel(), pi.ravel()
    Xc = np.einsum("nij,nj->ni", Rm[ci], X[pi]) + tv[ci]
    keep = np.all(np.abs(Xc[:, :2] / Xc[:, 2:]) < 0.8, axis=1)
    ci, pi, Xc = ci[keep], pi[keep], Xc[keep]
    obs = 300.0 * Xc[:, :2] / Xc[:, 2:] + [160.0, 120.0] + rng.normal(0, noise, (len(ci), 2))
    moved = (np.arange(n_cam) > 0)[:, None]
    start = dict(rvecs=rv + rng.normal(0, 0.01, rv.shape) * moved,
                 tvecs=tv + rng.normal(0, 0.02, tv.shape) * moved,
                 points=X + rng.normal(0, 0.05, X.shape), focal_px=290.0,
                 pp=np.array([160.0, 120.0]), cam_idx=ci, pt_idx=pi, obs=obs)
    return start


def test_bundle_solvers_agree():
    """The Schur-complement Levenberg–Marquardt and scipy's least_squares (sparse analytic
    Jacobian) reach the same minimum from the same perturbed start, at the noise level."""
    from vdusd.authoring.video.bundle import bundle_adjust

    start = _ba_problem(np.random.default_rng(4))
    a = bundle_adjust(**start, free_focal=True, max_iterations=50)
    b = bundle_adjust(**start, free_focal=True, solver="scipy", max_iterations=200)
    ca, cb = np.sum(a.residuals ** 2), np.sum(b.residuals ** 2)
    assert abs(ca - cb) <= 1e-4 * cb, (ca, cb)
    assert a.focal_px == pytest.approx(b.focal_px, abs=0.05)
    n, m = a.residuals.size, 6 * 5 + 3 * 80 + 1
    rms = np.sqrt(np.sum(a.residuals ** 2) / (n - m))
    assert rms == pytest.approx(0.3, rel=0.1)  # the noise level per coordinate


def test_focal_uncertainty_matches_the_spread():
    """The reported focal standard deviation matches the spread of the focal lengths over
    independent noise draws (Monte Carlo, 16 draws: within a factor 1.7)."""
    from vdusd.authoring.video.bundle import bundle_adjust

    got, std = [], []
    for seed in range(16):
        r = bundle_adjust(**_ba_problem(np.random.default_rng(100 + seed)), free_focal=True)
        got.append(r.focal_px)
        std.append(r.focal_std_px)
    spread = float(np.std(got, ddof=1))
    assert 1 / 1.7 <= np.mean(std) / spread <= 1.7, (np.mean(std), spread)
    assert abs(np.mean(got) - 300.0) <= 3 * spread / 4 + 0.05


def test_klt_tracks_stay_off_the_mask(clean):
    """No observation of a background track falls inside the keyed mask of its frame, and
    the tracks of the static scene satisfy the rendering cameras' epipolar geometry."""
    from vdusd.authoring.video.klt import track_features
    from vdusd.authoring.video.video_io import load_mask, mask_for_frame

    video, root, _ = clean
    mask = load_mask(root / "mask.json")
    masks = np.stack([mask_for_frame(mask, i + 1, (W, H)) for i in range(FRAMES)])
    tr = track_features(video.frames, masks)
    f, t = np.nonzero(tr.visible)
    xy = tr.xy[f, t]
    inside = masks[f, np.clip(xy[:, 1].astype(int), 0, H - 1),
                   np.clip(xy[:, 0].astype(int), 0, W - 1)]
    assert not np.any(inside)
    # epipolar check against the true cameras between frames 1 and 8
    both = tr.visible[0] & tr.visible[7]
    Kinv = np.linalg.inv(video.K)
    Rr = video.R[7] @ video.R[0].T
    tt = video.t[7] - Rr @ video.t[0]
    tx = np.array([[0, -tt[2], tt[1]], [tt[2], 0, -tt[0]], [-tt[1], tt[0], 0]])
    F = Kinv.T @ tx @ Rr @ Kinv
    a = np.c_[tr.xy[0, both], np.ones(both.sum())]
    b = np.c_[tr.xy[7, both], np.ones(both.sum())]
    line = a @ F.T
    d = np.abs(np.sum(b * line, axis=1)) / np.linalg.norm(line[:, :2], axis=1)
    assert both.sum() > 100 and np.median(d) < 0.15 and np.quantile(d, 0.95) < 1.0, \
        np.quantile(d, [0.5, 0.95])


def test_reconstruction_reaches_the_noise_level():
    """Exact projections of random scene points along the synthetic path plus Gaussian noise
    of sigma = 0.25 px, tracks cut into runs as KLT's are: the reprojection RMS (length of
    the 2D error) is sigma * sqrt(2) within 10 %, and the poses are right."""
    from vdusd.authoring.video.reconstruction import reconstruct
    from vdusd.authoring.video.synthetic import camera_path, look_at_rt

    rng = np.random.default_rng(7)
    n, m, sigma = 16, 300, 0.25
    C, T = camera_path(n)
    Rs, ts = zip(*(look_at_rt(c, g) for c, g in zip(C, T, strict=True)), strict=True)
    R, t = np.stack(Rs), np.stack(ts)
    X = np.c_[rng.uniform(-3, 3, m), rng.uniform(0, 3, m), rng.uniform(-3, 0.5, m)]
    xc = np.einsum("nij,mj->nmi", R, X) + t[:, None]
    xy = xc[..., :2] / xc[..., 2:] * FOCAL + [W / 2, H / 2] + rng.normal(0, sigma, (n, m, 2))
    out = (xy[..., 0] < 0) | (xy[..., 0] > W) | (xy[..., 1] < 0) | (xy[..., 1] > H)
    start = rng.integers(-8, 8, m)   # runs: tracks start and end at random frames
    length = rng.integers(6, 20, m)
    f = np.arange(n)[:, None]
    out |= (f < start[None]) | (f >= (start + length)[None])
    xy[out] = np.nan
    rec = reconstruct(xy, FOCAL, np.array([W / 2, H / 2]))

    e = errors(SimpleNamespace(R=R, centers=C), rec.R, rec.centers)
    assert rec.rms_all_px == pytest.approx(sigma * np.sqrt(2), rel=0.1), rec.rms_all_px
    assert e["rot_med"] <= 0.05 and e["centre_max"] <= 0.005, e


def test_calibration_files_and_intrinsics(tmp_path):
    """K.json in both forms gives K; --fov gives f = W / 2 / tan(fov / 2); malformed files
    and two sources of intrinsics are refused with one line naming the file or options."""
    from vdusd.authoring.video.track_camera import TrackOptions, intrinsics, load_calibration
    from vdusd.errors import VdError

    (tmp_path / "k1.json").write_text(json.dumps({"K": [[300, 0, 150], [0, 300, 110],
                                                        [0, 0, 1]]}))
    (tmp_path / "k2.json").write_text(json.dumps({"focal_px": 250.5,
                                                  "principal_point": [161, 119]}))
    (tmp_path / "bad.json").write_text(json.dumps({"K": [[300, 0, 150], [0, 300, 110]]}))
    K1 = load_calibration(str(tmp_path / "k1.json"))
    np.testing.assert_array_equal(K1, [[300, 0, 150], [0, 300, 110], [0, 0, 1]])
    f, pp = intrinsics(TrackOptions(K=load_calibration(str(tmp_path / "k2.json"))), (W, H))
    assert f == 250.5 and list(pp) == [161, 119]
    f, pp = intrinsics(TrackOptions(fov_deg=60.0), (W, H))
    assert f == pytest.approx(W / 2 / np.tan(np.radians(30.0))) and list(pp) == [160, 120]
    assert intrinsics(TrackOptions(), (W, H))[0] is None  # self-calibration
    with pytest.raises(VdError, match=r"bad\.json.*\$\.K: expected 3 rows"):
        load_calibration(str(tmp_path / "bad.json"))
    with pytest.raises(VdError, match="at most one"):
        intrinsics(TrackOptions(focal_px=300.0, K=K1), (W, H))
