"""Preview rendering: triangulation, the z-buffered rasteriser, images, contact sheets, and
`vdusd render` on a baked shot."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pxr import Gf, Sdf, Usd, UsdGeom

import vdusd  # noqa: F401
from vdusd.errors import VdError
from vdusd.preview.contact_sheet import contact_sheet, paired_sheet
from vdusd.preview.images import read_image, write_image
from vdusd.preview.raster import camera_centre, rasterize, triangulate

# --------------------------------------------------------------------------------------------
# ground-truth helpers (independent of the code under test)


def rot_look(direction, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """Computer-vision rotation (rows: camera x right, y down, z forward) looking along
    `direction`."""
    z = np.asarray(direction, float)
    z = z / np.linalg.norm(z)
    x = np.cross(z, -np.asarray(up, float))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])


def camera_P(centre, direction, f=500.0, size=(320, 240)) -> np.ndarray:
    K = np.array([[f, 0, size[0] / 2], [0, f, size[1] / 2], [0, 0, 1.0]])
    R = rot_look(direction)
    t = -R @ np.asarray(centre, float)
    return K @ np.hstack([R, t[:, None]])


def proj(P, X) -> np.ndarray:
    h = np.hstack([X, np.ones((len(X), 1))]) @ P.T
    return h[:, :2] / h[:, 2:]


def expected_pixel_bbox(xy: np.ndarray) -> tuple[int, int, int, int]:
    """Pixels whose centres (i + 0.5, j + 0.5) lie inside the projected bounding box."""
    return (math.ceil(xy[:, 0].min() - 0.5), math.ceil(xy[:, 1].min() - 0.5),
            math.floor(xy[:, 0].max() - 0.5), math.floor(xy[:, 1].max() - 0.5))


def box_mesh(lo, hi):
    """Axis-aligned box as 6 quads (faceVertexCounts/Indices) and its 8 corners."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    c = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    pts = lo + c * (hi - lo)
    quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    return pts, [4] * 6, np.asarray(quads).reshape(-1)


# --------------------------------------------------------------------------------------------
# triangulation


def test_triangulate_fans_polygons():
    counts = [4, 3, 5, 2]
    idx = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13]
    tris = triangulate(counts, idx)
    expected = [[0, 1, 2], [0, 2, 3], [4, 5, 6], [7, 8, 9], [7, 9, 10], [7, 10, 11]]
    assert tris.tolist() == expected


@given(st.lists(st.integers(min_value=0, max_value=9), min_size=0, max_size=30))
@settings(max_examples=60, deadline=None)
def test_triangulate_counts_and_vertices(counts):
    idx = np.arange(sum(counts))
    tris = triangulate(counts, idx)
    assert len(tris) == sum(max(c - 2, 0) for c in counts)
    # every triangle's vertices belong to one face, the face's first vertex is a corner
    starts = np.cumsum(counts) - np.asarray(counts, int) if counts else np.zeros(0)
    face_of = np.repeat(np.arange(len(counts)), counts)
    for t in tris:
        f = face_of[t]
        assert f[0] == f[1] == f[2]
        assert t[0] == starts[f[0]]


def test_triangulate_rejects_bad_counts():
    with pytest.raises(VdError):
        triangulate([3, 3], [0, 1, 2])


# --------------------------------------------------------------------------------------------
# rasteriser


def test_box_lands_where_P_says():
    pts, counts, idx = box_mesh((-0.5, -0.4, -0.3), (0.6, 0.5, 0.4))
    P = camera_P((1.5, 1.2, 4.0), -np.array([1.5, 1.2, 4.0]))
    res = rasterize(pts, triangulate(counts, idx), P, 320, 240)
    assert res.mask.sum() > 500  # not blank
    assert not np.allclose(res.rgb[res.mask], res.rgb[~res.mask][0])  # shaded, not background
    got = res.bbox()
    want = expected_pixel_bbox(proj(P, pts))
    assert np.all(np.abs(np.subtract(got, want)) <= 2), (got, want)


@given(st.floats(-np.pi, np.pi), st.floats(-1.2, 1.2), st.floats(3.0, 8.0))
@settings(max_examples=25, deadline=None)
def test_bbox_matches_projection_from_any_direction(azimuth, elevation, dist):
    """A convex mesh's silhouette bbox is the bbox of its projected vertices."""
    pts, counts, idx = box_mesh((-0.5, -0.8, -0.3), (0.5, 0.9, 0.3))
    c = dist * np.array([np.cos(elevation) * np.sin(azimuth), np.sin(elevation),
                         np.cos(elevation) * np.cos(azimuth)])
    P = camera_P(c, -c, f=200.0)
    res = rasterize(pts, triangulate(counts, idx), P, 320, 240)
    want = expected_pixel_bbox(proj(P, pts))
    assert np.all(np.abs(np.subtract(res.bbox(), want)) <= 2)


def test_nearer_surface_wins_in_any_order():
    # two squares facing the camera at z = 2 (red) and z = 3 (green), overlapping
    near = np.array([[-1, -1, 2], [0.5, -1, 2], [0.5, 0.5, 2], [-1, 0.5, 2]], float)
    far = np.array([[-0.5, -0.5, 3], [1, -0.5, 3], [1, 1, 3], [-0.5, 1, 3]], float)
    K = np.array([[100, 0, 100], [0, 100, 100], [0, 0, 1.0]])
    P = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    quads = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    red, green = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)
    for order in ([near, far], [far, near]):
        pts = np.vstack(order)
        colors = np.array([red, red, green, green] if order[0] is near else
                          [green, green, red, red])
        res = rasterize(pts, quads, P, 200, 200, face_colors=colors, background=(0, 0, 1))
        # overlap region: x, y in [-0.5, 0.5] at z=2 -> pixels 75..125; at z=3 -> 83..117
        assert np.allclose(res.rgb[100, 100], red)
        # only the far square: world (0.8, 0.8, 3) -> pixel (126.7, 126.7)
        assert np.allclose(res.rgb[126, 126], green)
        # only the near square: world (-0.9, -0.9, 2) -> pixel 55
        assert np.allclose(res.rgb[55, 55], red)
        assert abs(res.depth[100, 100] - 2.0) < 1e-5
        assert abs(res.depth[126, 126] - 3.0) < 1e-5
        assert np.allclose(res.rgb[5, 5], (0, 0, 1))


def test_interpenetrating_triangles_resolved_per_pixel():
    """Triangle A tilts from z=2 (left) to z=4 (right), B from z=4 to z=2: painter's order
    cannot draw this right, a z-buffer must swap the winner at the image centre."""
    A = np.array([[-1, -1, 2], [1, -1, 4], [1, 1, 4], [-1, 1, 2]], float)
    B = np.array([[-1, -1, 4], [1, -1, 2], [1, 1, 2], [-1, 1, 4]], float)
    pts = np.vstack([A, B])
    tris = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    K = np.array([[60, 0, 100], [0, 60, 100], [0, 0, 1.0]])
    P = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    colors = np.array([[1, 0, 0], [1, 0, 0], [0, 1, 0], [0, 1, 0]], float)
    res = rasterize(pts, tris, P, 200, 200, face_colors=colors)
    assert np.allclose(res.rgb[100, 80], (1, 0, 0))  # left: A is nearer
    assert np.allclose(res.rgb[100, 120], (0, 1, 0))  # right: B is nearer


def test_affine_camera_and_behind_camera():
    pts, counts, idx = box_mesh((-0.5, -0.5, -0.5), (0.5, 0.5, 0.5))
    # orthographic: 100 px per unit, looking down -Z (cv axes: x right, y down, z = -Z world)
    R = np.diag([1.0, -1.0, -1.0])
    P = np.zeros((3, 4))
    P[:2, :3] = 100 * R[:2]
    P[:2, 3] = (160, 120)
    P[2, 3] = 1.0
    res = rasterize(pts, triangulate(counts, idx), P, 320, 240)
    want = expected_pixel_bbox(proj(P, pts))
    assert np.all(np.abs(np.subtract(res.bbox(), want)) <= 2)
    centre, finite = camera_centre(P)
    assert not finite and np.allclose(centre, (0, 0, -1))
    # a camera looking away sees nothing
    P2 = camera_P((0, 0, 5), (0, 0, 1))
    assert rasterize(pts, triangulate(counts, idx), P2, 64, 48).bbox() is None


def test_render_through_usd_camera_matches_gf_projection():
    from vdusd.camera.matrix import camera_matrix_from_usd, project_with_usd_camera

    stage = Usd.Stage.CreateInMemory()
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.CreateFocalLengthAttr(35.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(24.0)
    m = Gf.Matrix4d().SetLookAt(Gf.Vec3d(2, 1.5, 5), Gf.Vec3d(0, 0.3, 0), Gf.Vec3d(0, 1, 0))
    cam.MakeMatrixXform().Set(m.GetInverse())
    pts, counts, idx = box_mesh((-0.6, -0.2, -0.4), (0.4, 0.9, 0.5))
    P = camera_matrix_from_usd(cam, Usd.TimeCode.Default(), (480, 320))
    res = rasterize(pts, triangulate(counts, idx), P, 480, 320)
    xy = project_with_usd_camera(cam, pts, (480, 320))
    assert np.all(np.abs(np.subtract(res.bbox(), expected_pixel_bbox(xy))) <= 2)


# --------------------------------------------------------------------------------------------
# images and contact sheets


def test_png_and_exr_roundtrip(tmp_path):
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, size=(17, 23, 3), dtype=np.uint8)
    write_image(tmp_path / "a.png", img)
    assert np.array_equal(read_image(tmp_path / "a.png"), img)
    f = rng.random((9, 11, 3)).astype(np.float32)
    write_image(tmp_path / "a.exr", f)
    back = read_image(tmp_path / "a.exr", dtype="float")
    assert np.allclose(back, f, atol=1e-3)  # half float
    with pytest.raises(VdError):
        write_image(tmp_path / "a.bmpx", img)
    with pytest.raises(VdError):
        read_image(tmp_path / "missing.png")


def test_contact_sheet_grid():
    n, w, h = 7, 40, 30
    imgs = [np.full((h, w, 3), 20 * i + 60, dtype=np.uint8) for i in range(n)]
    sheet = contact_sheet(imgs, [str(i + 1) for i in range(n)], columns=3, label_height=16,
                          margin=4, background=(0, 0, 0))
    assert (sheet.rows, sheet.columns) == (3, 3)
    height, width = sheet.image.shape[:2]
    assert width == 4 + 3 * (w + 4)
    assert height == 4 + 3 * (h + 16 + 4)
    for i in range(n):
        r, c = divmod(i, 3)
        x = 4 + c * (w + 4)
        y = 4 + r * (h + 16 + 4) + 16
        cell = sheet.image[y:y + h, x:x + w]
        assert np.all(cell == 20 * i + 60)
        label = sheet.image[y - 16:y, x:x + w]
        assert label.max() > 100  # the frame number was drawn
    # cells 7 and 8 are empty
    x = 4 + 1 * (w + 4)
    y = 4 + 2 * (h + 16 + 4) + 16
    assert sheet.image[y:y + h, x:x + w].max() == 0


def test_contact_sheet_default_columns_and_fit():
    imgs = [np.zeros((10, 20, 3), np.uint8), np.full((40, 20), 255, np.uint8),
            np.zeros((5, 5, 4), np.float32)]
    sheet = contact_sheet(imgs)
    assert (sheet.rows, sheet.columns) == (2, 2)
    assert (sheet.cell_w, sheet.cell_h) == (20, 40)
    x, y = sheet.cell_origin(1)
    assert sheet.image[y:y + 40, x:x + 20].min() == 255
    with pytest.raises(VdError):
        contact_sheet([])


def test_paired_sheet_layout():
    renders = [np.full((20, 30, 3), 200, np.uint8) for _ in range(3)]
    sketches = [np.full((20, 30, 3), 90, np.uint8), None, np.full((40, 60, 3), 90, np.uint8)]
    sheet = paired_sheet(sketches, renders, ["A", "B", "C"], background=(0, 0, 0))
    assert (sheet.rows, sheet.columns) == (2, 3)
    for i in range(3):
        x, y = sheet.cell_origin(3 + i)
        assert np.all(sheet.image[y:y + 20, x:x + 30] == 200)
    x, y = sheet.cell_origin(2)
    assert np.all(sheet.image[y:y + 20, x:x + 30] == 90)  # 60x40 scaled into 30x20


# --------------------------------------------------------------------------------------------
# stage renders


@pytest.fixture(scope="module")
def baked_shot(tmp_path_factory):
    from see_shots import bake_shot, make_shot

    folder = tmp_path_factory.mktemp("shot")
    return bake_shot(make_shot(folder, frames=(1, 6), sketches=True))


def test_render_frames_follow_the_bake(baked_shot, tmp_path):
    from vdusd.camera.matrix import project_with_usd_camera
    from vdusd.preview.render_stage import render_frames

    stage = Usd.Stage.Open(str(baked_shot))
    out = tmp_path / "frames"
    summary = render_frames(stage, "/ShotCamera", out, size=(320, 240))
    assert summary.frames == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    assert (out / "contact_sheet.png").is_file()
    sheet = read_image(out / "contact_sheet.png")
    assert sheet.shape[1] > 3 * 320 and sheet.shape[0] > 2 * 240  # 3 x 2 grid
    # the bake layer alone gives the expected points (ground truth: read the layer with Sdf)
    from pxr import Sdf

    bake = Sdf.Layer.FindOrOpen(str(baked_shot.parent / "bake.usda"))
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/ShotCamera"))
    boxes = []
    for f in range(1, 7):
        pts = np.asarray(bake.QueryTimeSample("/Character/Body.points", float(f)))
        xy = project_with_usd_camera(cam, pts, (320, 240), Usd.TimeCode(f))
        img = read_image(out / f"frame.{f:04d}.png")
        mask = np.any(img != img[0, 0], axis=2)
        ys, xs = np.nonzero(mask)
        got = (xs.min(), ys.min(), xs.max(), ys.max())
        assert np.all(np.abs(np.subtract(got, expected_pixel_bbox(xy))) <= 2), (f, got)
        boxes.append(got)
    assert len(set(boxes)) > 1  # the animation moves


def test_render_key_views_beside_sketches(baked_shot, tmp_path):
    from vdusd.camera.matrix import project_with_usd_camera
    from vdusd.preview.render_stage import render_key_views
    from vdusd.schema.pose_variants import read_pose_variants

    stage = Usd.Stage.Open(str(baked_shot))
    result = render_key_views(stage, tmp_path / "keys", size=(240, 160))
    assert len(result["keyViews"]) == 5
    assert (tmp_path / "keys" / "key_views.png").is_file()
    mesh = stage.GetPrimAtPath("/Character/Body")
    for e in result["keyViews"]:
        assert e["sketch"] and e["sketch"].endswith(".png")
        _, arr = read_pose_variants(mesh, [e["pose"]])
        cam = UsdGeom.Camera(stage.GetPrimAtPath(e["camera"]))
        xy = project_with_usd_camera(cam, arr[0], tuple(e["size"]))
        img = read_image(e["file"])
        ys, xs = np.nonzero(np.any(img != img[0, 0], axis=2))
        got = (xs.min(), ys.min(), xs.max(), ys.max())
        assert np.all(np.abs(np.subtract(got, expected_pixel_bbox(xy))) <= 2)
    sheet = read_image(tmp_path / "keys" / "key_views.png")
    assert sheet.shape[1] > 5 * 240


def test_render_cli(baked_shot, tmp_path, capsys):
    from vdusd.cli import main

    out = tmp_path / "cli"
    rc = main(["render", str(baked_shot), "--camera", "/ShotCamera", "--frames", "2:4",
               "-o", str(out), "--size", "160x120", "--quiet"])
    assert rc == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "contact_sheet.png", "frame.0002.png", "frame.0003.png", "frame.0004.png"]
    assert read_image(out / "frame.0003.png").shape == (120, 160, 3)
    assert main(["render", str(baked_shot), "--camera", "/Character/Body", "-o",
                 str(tmp_path / "x")]) == 2
    assert main(["render", str(baked_shot), "--camera", "/ShotCamera", "--size", "big",
                 "-o", str(tmp_path / "y")]) == 2
    assert main(["render", str(tmp_path / "nope.usda"), "--camera", "/C", "-o",
                 str(tmp_path / "z")]) == 2
    err = capsys.readouterr().err
    assert "expected a Camera" in err


def test_key_views_without_sketches_in_a_grid(tmp_path):
    from see_shots import make_shot

    from vdusd.preview.render_stage import render_key_views

    shot = make_shot(tmp_path / "s", frames=(1, 2), sketches=False)
    result = render_key_views(Usd.Stage.Open(str(shot)), tmp_path / "k", size=(100, 80))
    assert all(e["sketch"] is None for e in result["keyViews"])
    sheet = read_image(tmp_path / "k" / "key_views.png")
    # 5 renders of 100x80 in a 3 x 2 grid (margin 6, label band 22)
    assert sheet.shape[:2] == (6 + 2 * (80 + 22 + 6), 6 + 3 * (100 + 6))


# --------------------------------------------------------------------------------------------
# failures leave nothing behind (review of issue 6)


def _box_stage(path, bad: str | None = None):
    """/World/Box (6 quads) animated over frames 1..4 and /Cam looking at it. `bad`: "short"
    (frame 4 has 5 points for indices up to 7), "nan" (a NaN point at frame 4), "camera" (a NaN
    camera transform at frame 3), "nomesh" (no mesh at all)."""
    stage = Usd.Stage.CreateNew(str(path))
    pts, counts, idx = box_mesh((-0.5, -0.5, -0.5), (0.5, 0.5, 0.5))
    if bad != "nomesh":
        mesh = UsdGeom.Mesh.Define(stage, "/World/Box")
        mesh.CreateFaceVertexCountsAttr(counts)
        mesh.CreateFaceVertexIndicesAttr(idx.tolist())
        for f in (1, 2, 3, 4):
            p = pts + [0.1 * f, 0.0, 0.0]
            if f == 4 and bad == "short":
                p = p[:5]
            if f == 4 and bad == "nan":
                p[2, 1] = np.nan
            mesh.GetPointsAttr().Set([Gf.Vec3f(*map(float, q)) for q in p], f)
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.CreateFocalLengthAttr(35.0)
    op = cam.MakeMatrixXform()
    look = Gf.Matrix4d().SetLookAt(Gf.Vec3d(2, 1.5, 5), Gf.Vec3d(0, 0, 0), Gf.Vec3d(0, 1, 0))
    for f in (1, 2, 3, 4):
        m = look.GetInverse()
        if bad == "camera" and f == 3:
            m = Gf.Matrix4d(*([float("nan")] * 16))
        op.Set(m, f)
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(4)
    stage.GetRootLayer().Save()
    return path


def _tree(folder):
    """{relative path: bytes} of every file under `folder` (hidden ones included)."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


def _render_fails(capfd, args, expect):
    from vdusd.cli import main

    rc = main(["render", *args, "--quiet"])
    err = capfd.readouterr().err
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err  # no USD warning, no traceback
    assert expect in lines[0], err
    assert "np.float64" not in err
    return lines[0]


@pytest.mark.parametrize("bad, expect", [
    ("short", "short.usda: /World/Box: faceVertexIndices reach 7 but points has 5 entries at "
              "time 4"),
    ("nan", "nan.usda: /World/Box: points at time 4 are not finite (1 of 8; point 2 is "
            "[-0.1, nan, -0.5])"),
    ("camera", "camera.usda: /Cam: the camera's world transform at time 3 is not finite"),
])
@pytest.mark.parametrize("existing", [False, True])
def test_render_bad_frame_leaves_no_file(tmp_path, capfd, bad, expect, existing):
    stage = _box_stage(tmp_path / f"{bad}.usda", bad)
    out = tmp_path / "out"
    if existing:  # a previous render's files stay exactly as they were
        out.mkdir()
        (out / "frame.0001.png").write_bytes(b"old frame")
        (out / "notes.txt").write_text("keep me")
    before = _tree(tmp_path)
    _render_fails(capfd, [str(stage), "--camera", "/Cam", "-o", str(out), "--size", "64x48"],
                  expect)
    assert _tree(tmp_path) == before
    assert out.exists() == existing


def test_render_refusals_create_no_folder(baked_shot, tmp_path, capfd):
    nomesh = _box_stage(tmp_path / "nomesh.usda", "nomesh")
    out = tmp_path / "out"
    _render_fails(capfd, [str(nomesh), "--camera", "/Cam", "-o", str(out)],
                  "nomesh.usda: stage has no visible Mesh to render")
    assert not out.exists()
    _render_fails(capfd, [str(baked_shot), "--camera", "/ShotCamera", "--mesh", "/Nope", "-o",
                          str(out)], "shot.usda: /Nope: expected a Mesh to render")
    assert not out.exists()
    # a view space whose vd:target is not a Mesh (in a stronger layer over the shot)
    layer = Sdf.Layer.CreateNew(str(tmp_path / "badtarget.usda"))
    layer.subLayerPaths = [str(baked_shot)]
    st = Usd.Stage.Open(layer)
    st.GetPrimAtPath("/Character/ViewSpace").GetRelationship("vd:target").SetTargets(
        [Sdf.Path("/ShotCamera")])
    layer.Save()
    _render_fails(capfd, [layer.realPath, "--key-views", "--camera", "/ShotCamera", "-o",
                          str(out)], "vd:target is not a Mesh (vd:target /ShotCamera is Camera)")
    assert not out.exists()


def test_render_key_views_with_a_bad_pose_writes_nothing(baked_shot, tmp_path, capfd):
    layer = Sdf.Layer.CreateNew(str(tmp_path / "badpose.usda"))
    layer.subLayerPaths = [str(baked_shot)]
    st = Usd.Stage.Open(layer)
    st.GetPrimAtPath("/Character/ViewSpace/Top/S0").GetAttribute("vd:pose").Set("poseNowhere")
    layer.Save()
    out = tmp_path / "keys"
    for extra in ([], ["--camera", "/ShotCamera"]):  # frames are not written either
        before = _tree(tmp_path)
        _render_fails(capfd, [layer.realPath, "--key-views", *extra, "-o", str(out),
                              "--size", "80x60"], "pose variant 'poseNowhere' not found")
        assert _tree(tmp_path) == before and not out.exists()


@pytest.mark.parametrize("existing", [False, True])
def test_render_failure_while_drawing_removes_what_it_wrote(tmp_path, monkeypatch, existing):
    """A failure no check can foresee (here the rasteriser raising on the third frame): the
    frames already written are removed, a folder this run made is removed, older files stay."""
    import vdusd.preview.render_stage as rs

    stage_path = _box_stage(tmp_path / "box.usda")
    out = tmp_path / "out"
    if existing:
        out.mkdir()
        (out / "frame.0001.png").write_bytes(b"old frame")
    before = _tree(tmp_path)
    calls = {"n": 0}
    real = rs.rasterize

    def flaky(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise VdError("disk on fire")
        return real(*args, **kwargs)

    monkeypatch.setattr(rs, "rasterize", flaky)
    with pytest.raises(VdError, match="disk on fire"):
        rs.render_frames(Usd.Stage.Open(str(stage_path)), "/Cam", out, size=(64, 48))
    assert calls["n"] == 3
    assert _tree(tmp_path) == before
    assert out.exists() == existing
    # and a successful run puts every file in place, replacing the old frame
    monkeypatch.setattr(rs, "rasterize", real)
    summary = rs.render_frames(Usd.Stage.Open(str(stage_path)), "/Cam", out, size=(64, 48))
    names = sorted(p.name for p in out.iterdir())
    assert names == ["contact_sheet.png", "frame.0001.png", "frame.0002.png", "frame.0003.png",
                     "frame.0004.png"]
    assert summary.files == [str(out / f"frame.{f:04d}.png") for f in (1, 2, 3, 4)]
    assert read_image(out / "frame.0001.png").shape == (48, 64, 3)
