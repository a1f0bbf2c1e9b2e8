"""The one video reader of the video commands (vdusd.authoring.video.video_io) and the pixel
convention both trackers share: the top-left pixel's centre at (0.5, 0.5), pixel (i, j)
covering [i, i + 1] x [j, j + 1].

Ground truth is built here: frames written with OpenCV / OpenImageIO from known arrays, and a
rectangle whose per-pixel coverage is computed analytically (overlap lengths).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from vdusd.authoring.video.video_io import (
    cv_pixels,
    open_video,
    read_frames,
    sequence_files,
    vd_pixels,
)
from vdusd.errors import VdError

W, H = 64, 48


def _write_exr(path, pixels: np.ndarray) -> None:
    import OpenImageIO as oiio  # noqa: N813

    a = np.ascontiguousarray(pixels, np.float32)
    a = a[:, :, None] if a.ndim == 2 else a
    spec = oiio.ImageSpec(a.shape[1], a.shape[0], a.shape[2], oiio.FLOAT)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec)
    out.write_image(a)
    out.close()


def test_sequences_in_8_bit_16_bit_and_exr(tmp_path):
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (3, H, W, 3), dtype=np.uint8)
    for i, f in enumerate(rgb):
        cv2.imwrite(str(tmp_path / f"c.{i + 3:04d}.png"), f[:, :, ::-1])  # BGR on disk
    video = open_video(tmp_path / "c.%04d.png")
    assert (video.width, video.height, video.count, video.fps) == (W, H, 3, None)
    assert video.files == [str(tmp_path / f"c.{i:04d}.png") for i in (3, 4, 5)]
    assert video.rate() == 24.0 and video.rate(12.5) == 12.5
    frames, fps = read_frames(tmp_path / "c.%04d.png")
    luma = rgb.astype(float) @ [0.299, 0.587, 0.114]
    assert frames.dtype == np.uint8 and frames.shape == (3, H, W) and fps == 24.0
    assert np.abs(frames - luma).max() <= 1.0
    colour = video.read_all(gray=False)
    np.testing.assert_array_equal(colour, rgb)
    streamed = list(video.iter_frames(dtype=np.float32))
    assert streamed[0].dtype == np.float32
    assert np.abs(np.stack(streamed) - luma).max() <= 0.01

    # 16 bits: the float frames keep the precision the 8-bit ones round away
    deep = rng.integers(0, 65536, (2, H, W), dtype=np.uint16)
    for i, f in enumerate(deep):
        cv2.imwrite(str(tmp_path / f"d.{i}.png"), f)
    got, _ = read_frames(tmp_path / "d.%d.png", dtype=np.float32)
    np.testing.assert_allclose(got, deep / 257.0, atol=1e-3)
    got8, _ = read_frames(tmp_path / "d.%d.png")
    assert np.abs(got8 - deep / 257.0).max() <= 0.5 + 1e-6

    # EXR holds linear light: the linear light of 8-bit sRGB values reads back as them
    v = rgb[:, :, :, 1] / 255.0
    for i, f in enumerate(v):
        _write_exr(tmp_path / f"e_{i + 1:02d}.exr",
                   np.where(f <= 0.04045, f / 12.92, ((f + 0.055) / 1.055) ** 2.4))
    lin, _ = read_frames(tmp_path / "e_%02d.exr", dtype=np.float32)
    np.testing.assert_allclose(lin, rgb[:, :, :, 1], atol=2e-3)
    lin8, _ = read_frames(tmp_path / "e_%02d.exr")
    np.testing.assert_array_equal(lin8, rgb[:, :, :, 1])


def test_movie_count_fps_and_files(tmp_path):
    movie = tmp_path / "take.avi"
    writer = cv2.VideoWriter(str(movie), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (W, H))
    ramp = np.tile(np.linspace(20, 230, W, dtype=np.float64), (H, 1))
    for k in range(5):
        writer.write(cv2.cvtColor(np.roll(ramp, 3 * k, axis=1).astype(np.uint8),
                                  cv2.COLOR_GRAY2BGR))
    writer.release()
    video = open_video(movie)
    assert (video.width, video.height, video.count, video.fps) == (W, H, 5, 30.0)
    assert video.files == [str(movie)]
    frames, fps = read_frames(movie, fps=10)
    assert fps == 10 and frames.shape == (5, H, W)
    assert np.abs(frames[2].astype(float) - np.roll(ramp, 6, axis=1)).mean() < 3.0


def test_sequence_patterns(tmp_path):
    img = np.zeros((4, 4), np.uint8)
    for n in (9, 10, 11, 12345):
        cv2.imwrite(str(tmp_path / f"f{n:04d}.png"), img)
    cv2.imwrite(str(tmp_path / "f123.png"), img)  # 3 digits: not a %04d frame
    with pytest.raises(VdError, match=r"frame 12 of the image sequence 9..12345 is missing"):
        sequence_files(tmp_path / "f%04d.png")
    (tmp_path / "f12345.png").unlink()
    assert [p.name for p in sequence_files(tmp_path / "f%04d.png")] == \
        ["f0009.png", "f0010.png", "f0011.png"]
    with pytest.raises(VdError, match=r"9..123 is missing"):  # %d: any digits, f123 too
        sequence_files(tmp_path / "f%d.png")
    with pytest.raises(VdError, match="one %d or %0Nd field"):
        sequence_files(tmp_path / "f%02d_%04d.png")
    with pytest.raises(VdError, match="no frame matches"):
        sequence_files(tmp_path / "g.%04d.png")
    with pytest.raises(VdError, match="no such folder"):
        open_video(tmp_path / "nowhere" / "f.%04d.png")
    with pytest.raises(VdError, match="no such file"):
        open_video(tmp_path / "missing.mp4")


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 9990), st.integers(1, 6), st.integers(0, 5), st.booleans())
def test_sequence_files_finds_exactly_the_run(start, count, pad, decoy):
    """Any consecutive run of frame numbers, written with printf's %0Nd, is found in order;
    files of another name or with fewer digits than the field asks are not frames."""
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        names = [f"shot_{n:0{pad}d}.tif" if pad else f"shot_{n}.tif"
                 for n in range(start, start + count)]
        for name in names:
            (folder / name).write_bytes(b"x")
        (folder / f"shot_{start + count + 5}.tiff").write_bytes(b"x")  # another extension
        if decoy and pad > 1:  # fewer digits than %0Nd asks: not a frame of the pattern
            (folder / f"shot_{'7' * (pad - 1)}.tif").write_bytes(b"x")
        field = f"%0{pad}d" if pad else "%d"
        got = sequence_files(folder / f"shot_{field}.tif")
        assert [p.name for p in got] == names


# ------------------------------------------------------------------------------------------
# the pixel convention, checked on both halves


RECT = (20.3, 14.2, 47.7, 35.6)  # x0, y0, x1, y1 in vdusd pixels


def rect_coverage(x0: float, y0: float, x1: float, y1: float, w: int, h: int) -> np.ndarray:
    """(h, w): the exact area of pixel (i, j) = [i, i + 1] x [j, j + 1] inside the box."""
    cx = np.clip(np.minimum(np.arange(w) + 1, x1) - np.maximum(np.arange(w), x0), 0, 1)
    cy = np.clip(np.minimum(np.arange(h) + 1, y1) - np.maximum(np.arange(h), y0), 0, 1)
    return np.outer(cy, cx)


def test_conversions_are_a_half_pixel():
    xy = np.array([[0.5, 0.5], [3.25, 7.0]])
    np.testing.assert_allclose(cv_pixels(xy), [[0, 0], [2.75, 6.5]])
    np.testing.assert_allclose(vd_pixels(cv_pixels(xy)), xy)


def test_synthetic_ground_truth_and_masks_use_vdusd_pixels(tmp_path):
    """The synthetic renderers' coverage and the camera tracker's mask raster put the box where
    the analytic coverage of vdusd pixels does."""
    import json

    from vdusd.authoring.video.synthetic import polygon_coverage
    from vdusd.authoring.video.video_io import load_mask, mask_for_frame

    x0, y0, x1, y1 = RECT
    box = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    truth = rect_coverage(*RECT, W, H)
    assert np.abs(polygon_coverage(box, (W, H), 8) - truth).max() <= 1 / 8 + 1e-6
    (tmp_path / "m.json").write_text(json.dumps(
        {"image": {"width": W, "height": H}, "keys": [{"frame": 1, "polygons": [box.tolist()]}]}))
    inside = mask_for_frame(load_mask(tmp_path / "m.json"), 1, (W, H))
    i, j = np.arange(W) + 0.5, np.arange(H) + 0.5  # pixel centres
    expect = ((j[:, None] > y0) & (j[:, None] < y1)) & ((i[None, :] > x0) & (i[None, :] < x1))
    np.testing.assert_array_equal(inside, expect)


def test_contour_edges_are_found_in_vdusd_pixels():
    """The contour tracker's edge search finds the box's four edges at their vdusd coordinates:
    over ten sub-pixel phases of the box the mean error is ~0 (a half-pixel convention error
    would make it 0.5); each phase is off by less than 0.25 px (the sub-pixel estimator's
    periodic bias, from the gradient of linearly interpolated samples)."""
    from vdusd.authoring.video.kalman_contour import Measurement, search_edges
    from vdusd.authoring.video.track_contours import prepare

    meas = Measurement()
    errs = []
    for phase in np.linspace(0.0, 0.9, 10):
        x0, y0, x1, y1 = np.array(RECT) + phase
        img = prepare((50.0 + 150.0 * rect_coverage(x0, y0, x1, y1, W, H)).astype(np.float32),
                      1.0)
        ys = np.linspace(y0 + 5, y1 - 5, 5)
        xs = np.linspace(x0 + 5, x1 - 5, 5)
        for start in (-1.3, 0.8):
            cases = [(np.c_[np.full(5, x0 + start), ys], [1.0, 0.0], x0, 0),
                     (np.c_[np.full(5, x1 + start), ys], [-1.0, 0.0], x1, 0),
                     (np.c_[xs, np.full(5, y0 + start)], [0.0, 1.0], y0, 1),
                     (np.c_[xs, np.full(5, y1 + start)], [0.0, -1.0], y1, 1)]
            for pts, normal, edge, axis in cases:
                nrm = np.tile(normal, (5, 1))
                found = search_edges(img, pts, nrm, np.full(5, 4.0), meas)
                assert found.found.all()
                errs.append(pts[:, axis] + found.offset * nrm[:, axis] - edge)
    errs = np.concatenate(errs)
    assert abs(errs.mean()) <= 0.05, errs.mean()
    assert np.abs(errs).max() <= 0.25, np.abs(errs).max()


def test_camera_resection_in_vdusd_pixels():
    """Exact projections x = K (R X + t) with K's principal point at (W/2, H/2) in vdusd pixels
    give back the pose exactly: the geometry passes vdusd pixels and K to OpenCV unshifted."""
    from vdusd.authoring.video.reconstruction import ReconSettings, resect

    rng = np.random.default_rng(5)
    K = np.array([[280.0, 0, 160.0], [0, 280.0, 120.0], [0, 0, 1]])
    X = rng.uniform([-2, -1.5, 4], [2, 1.5, 8], (60, 3))
    R = Rotation.from_rotvec([0.05, -0.2, 0.03]).as_matrix()
    t = np.array([0.3, -0.1, 0.5])
    xc = X @ R.T + t
    x = xc[:, :2] / xc[:, 2:] * 280.0 + [160.0, 120.0]
    guess = (Rotation.from_rotvec([0.06, -0.21, 0.02]).as_matrix(), t + 0.05)
    got = resect(X, x, K, guess, ReconSettings())
    assert got is not None
    R2, t2, inliers, rms = got
    assert inliers.all() and rms < 1e-4  # a half-pixel shift of the points: ~0.5 px
    assert np.degrees(Rotation.from_matrix(R2 @ R.T).magnitude()) < 1e-5
    np.testing.assert_allclose(t2, t, atol=1e-6)


def test_an_input_frame_is_never_overwritten(tmp_path, capsys):
    """Every frame of the sequence is an input of the run: track-contours refuses -o naming
    one (exit 2, one line), and the frame is byte-identical afterwards."""
    import json

    from vdusd.cli import main as cli_main

    rng = np.random.default_rng(1)
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"f.{i + 1:04d}.png"),
                    rng.integers(0, 256, (H, W), dtype=np.uint8))
    before = (tmp_path / "f.0002.png").read_bytes()
    (tmp_path / "c.json").write_text(json.dumps({
        "image": {"width": W, "height": H},
        "contours": [{"name": "box", "control_points": [[20, 14], [47, 14], [47, 35],
                                                        [20, 35]]}]}))
    rc = cli_main(["track-contours", str(tmp_path / "f.%04d.png"), "--init",
                   str(tmp_path / "c.json"), "-o", str(tmp_path / "f.0002.png")])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert rc == 2 and len(err) == 1 and "f.0002.png" in err[0] and "input" in err[0], err
    assert (tmp_path / "f.0002.png").read_bytes() == before
