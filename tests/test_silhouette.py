"""Tests of vdusd.authoring.deform.silhouette: sketch outline, mesh silhouette, proposed pairs, and
`vdusd deform --auto-silhouette`. Sketches are drawn in the tests and written with OpenImageIO."""

from __future__ import annotations

import json

import numpy as np
import OpenImageIO as oiio  # noqa: N813
import pytest
import trimesh
from pxr import Gf, Usd, UsdGeom

import vdusd  # noqa: F401  (registers the plugin before any USD work)
from vdusd.authoring.deform import silhouette as sil
from vdusd.authoring.deform.lattice import build_lattice
from vdusd.authoring.deform.view_deform import read_points_file, view_dependent_deform
from vdusd.camera.matrix import camera_matrix_from_usd, compose, look_at_matrix, project
from vdusd.cli import main
from vdusd.errors import VdError
from vdusd.schema.pose_variants import make_rest_variant

W, H = 400, 300
F = 500.0
CENTER = np.array([0.0, 0.0, 5.0])


def _camera() -> np.ndarray:
    K = np.array([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1.0]])
    R = look_at_matrix(CENTER, np.zeros(3))
    return compose(K, R, -R @ CENTER)


def _write_png(path, pixels: np.ndarray) -> None:
    """Write uint8 (H, W) or (H, W, C) pixels with OpenImageIO."""
    a = pixels if pixels.ndim == 3 else pixels[:, :, None]
    out = oiio.ImageOutput.create(str(path))
    assert out is not None
    assert out.open(str(path), oiio.ImageSpec(a.shape[1], a.shape[0], a.shape[2], oiio.UINT8))
    assert out.write_image(np.ascontiguousarray(a))
    out.close()


def _disc_image(cx: float, cy: float, r: float, *, dark_on_light: bool = True) -> np.ndarray:
    """A filled disc: the pixels whose centre (i + 0.5, j + 0.5) is within r of (cx, cy)."""
    yy, xx = np.mgrid[0:H, 0:W]
    inside = np.hypot(xx + 0.5 - cx, yy + 0.5 - cy) <= r
    fg, bg = (0, 255) if dark_on_light else (255, 0)
    return np.where(inside, fg, bg).astype(np.uint8)


def _sphere(radius: float = 1.0, subdiv: int = 5):
    m = trimesh.creation.icosphere(subdivisions=subdiv, radius=radius)
    return np.asarray(m.vertices), np.asarray(m.faces)


def _projected_sphere_radius(radius: float) -> float:
    d = np.linalg.norm(CENTER)
    return F * radius / np.sqrt(d * d - radius * radius)


# ----------------------------------------------------------------------------------------------


def _ball_stage(tmp_path):
    """A sphere mesh /Ball seen by /Cam from 5 units along +Z, in tmp_path/ball.usda (unsaved)."""
    pts, faces = _sphere(subdiv=4)
    path = tmp_path / "ball.usda"
    stage = Usd.Stage.CreateNew(str(path))
    mesh = UsdGeom.Mesh.Define(stage, "/Ball")
    mesh.CreatePointsAttr(pts.astype(np.float32))
    mesh.CreateFaceVertexCountsAttr(np.full(len(faces), 3, np.int32))
    mesh.CreateFaceVertexIndicesAttr(faces.reshape(-1).astype(np.int32))
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.CreateFocalLengthAttr(50.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(27.0)
    cam.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, 5.0))
    return pts, faces, path, stage


@pytest.mark.parametrize("mode", ["dark", "light", "alpha"])
def test_sketch_outline_of_a_drawn_disc(tmp_path, mode) -> None:
    cx, cy, r = 210.3, 140.7, 80.0
    if mode == "alpha":
        disc = _disc_image(cx, cy, r, dark_on_light=False)
        img = np.dstack([np.full((H, W, 3), 128, np.uint8), disc])
    else:
        img = _disc_image(cx, cy, r, dark_on_light=(mode == "dark"))
    path = tmp_path / f"sketch_{mode}.png"
    _write_png(path, img)
    outline, size = sil.sketch_outline(path)
    assert size == (W, H)
    rad = np.linalg.norm(outline.points - [cx, cy], axis=1)
    assert np.abs(rad - r).max() < 1.0
    assert abs(rad.mean() - r) < 0.3
    radial = (outline.points - [cx, cy]) / rad[:, None]
    assert np.einsum("nd,nd->n", outline.normals, radial).min() > 0.9  # outward normals
    assert len(outline) > 2 * np.pi * r / np.sqrt(2)  # one point per boundary pixel


def test_sketch_without_figure_is_an_error(tmp_path) -> None:
    path = tmp_path / "blank.png"
    _write_png(path, np.full((H, W), 255, np.uint8))
    with pytest.raises(VdError, match="no figure"):
        sil.sketch_outline(path)
    with pytest.raises(VdError, match="does not exist"):
        sil.sketch_outline(tmp_path / "missing.png")


def test_mesh_silhouette_of_a_sphere() -> None:
    pts, faces = _sphere()
    P = _camera()
    ms = sil.mesh_silhouette(pts, faces, P, (W, H))
    rho = _projected_sphere_radius(1.0)
    rad = np.linalg.norm(ms.outline.points - [W / 2, H / 2], axis=1)
    assert np.abs(rad - rho).max() < 1.0
    # snapped vertices are on the contour generator: their normal is perpendicular to the ray
    v = ms.vertices()
    assert len(v) > 100
    to_cam = CENTER - pts[v]
    cosang = np.einsum("nd,nd->n", pts[v], to_cam) / np.linalg.norm(to_cam, axis=1)
    assert np.abs(cosang).max() < 0.06
    assert np.abs(np.linalg.norm(project(P, pts[v]) - [W / 2, H / 2], axis=1) - rho).max() < 1.5


def test_proposed_pairs_lie_on_the_sketch_outline(tmp_path) -> None:
    pts, faces = _sphere()
    P = _camera()
    rho = _projected_sphere_radius(1.0)
    big = rho + 6.0
    path = tmp_path / "bigger.png"
    _write_png(path, _disc_image(W / 2, H / 2, big))
    outline, _ = sil.sketch_outline(path)
    ms = sil.mesh_silhouette(pts, faces, P, (W, H))
    pairs = sil.propose_pairs(ms, outline, max_pairs=80, image_size=(W, H))
    assert 60 <= len(pairs) <= 80
    assert set(pairs.source) == {"silhouette"}
    r = np.linalg.norm(pairs.pixels - [W / 2, H / 2], axis=1)
    assert np.abs(r - big).max() < 1.0
    # each pixel is along the silhouette normal of its vertex (here: radially outward)
    proj = project(P, pts[pairs.indices])
    step = pairs.pixels - proj
    radial = (proj - [W / 2, H / 2]) / np.linalg.norm(proj - [W / 2, H / 2], axis=1)[:, None]
    cross = np.abs(step[:, 0] * radial[:, 1] - step[:, 1] * radial[:, 0])
    assert cross.max() < 0.3 * np.linalg.norm(step, axis=1).max()
    assert np.all(np.einsum("nd,nd->n", step, radial) > 0)


def test_auto_silhouette_deformation_matches_a_known_bulge(tmp_path) -> None:
    pts, faces = _sphere(subdiv=4)
    P = _camera()
    L = build_lattice(pts, faces, target_cells=1500)
    S = L.points
    dS = np.zeros_like(S)
    dS[:, 0] = 0.15 * np.exp(-((S[:, 1] - 0.3) / 0.4) ** 2) * np.sign(S[:, 0])
    target = L.interpolate(S + dS)
    # the sketch: the deformed sphere's silhouette, filled and written as an image
    mask = sil.mesh_silhouette(target, faces, P, (W, H)).mask
    path = tmp_path / "bulge.png"
    _write_png(path, np.where(mask, 0, 255).astype(np.uint8))
    outline, _ = sil.sketch_outline(path)
    q = pts.copy()
    before = sil.outline_distance(sil.mesh_silhouette(q, faces, P, (W, H)).outline, outline)
    for _ in range(3):
        ms = sil.mesh_silhouette(q, faces, P, (W, H))
        pairs = sil.propose_pairs(ms, outline, max_pairs=150)
        q = view_dependent_deform(q, L, P, pairs, damping=0.05).points
    after = sil.outline_distance(sil.mesh_silhouette(q, faces, P, (W, H)).outline, outline)
    assert before > 3.0
    assert after < 0.6


def test_auto_silhouette_rounds_keep_the_radial_decay_at_the_original_points(
        tmp_path, monkeypatch) -> None:
    # every round re-proposes pairs and deforms again; points farther than r_max from all
    # input points of all rounds (at their positions before the first round) must not move
    from vdusd.authoring.deform import view_deform as md

    pts, faces, path, stage = _ball_stage(tmp_path)
    make_rest_variant(stage.GetRootLayer(), "/Ball")
    stage.GetRootLayer().Save()
    P = camera_matrix_from_usd(stage.GetPrimAtPath("/Cam"), image_size=(W, H))
    # a narrower ball: the moved points (and, measured at moved positions, the decay's
    # centres) come closer to the points just beyond r_max
    mask = sil.mesh_silhouette(pts * np.array([0.85, 1.0, 1.0]), faces, P, (W, H)).mask
    sketch = tmp_path / "narrow.png"
    _write_png(sketch, np.where(mask, 0, 255).astype(np.uint8))
    seen: list[np.ndarray] = []
    real = md.view_dependent_deform

    def spy(points, lattice, P_, pairs, **kw):
        seen.append(pairs.indices.copy())
        return real(points, lattice, P_, pairs, **kw)

    monkeypatch.setattr(md, "view_dependent_deform", spy)
    r = 0.25
    d = md.deform_key_pose(Usd.Stage.Open(str(path)), "/Cam", "narrow", sketch=sketch,
                           radius=r, iterations=4, damping=0.05, target_cells=1500)
    assert len(seen) == 4
    centres = pts[np.unique(np.concatenate(seen))]
    dist = np.linalg.norm(pts[:, None] - centres[None], axis=2).min(axis=1)
    moved = np.linalg.norm(d.points_after - d.points_before, axis=1)
    beyond = dist >= r
    assert beyond.sum() > 0.2 * len(pts) and moved.max() > 0.05
    assert np.all(moved[beyond] == 0.0), moved[beyond].max()
    assert d.silhouette_px[1] < d.silhouette_px[0]


def test_cli_auto_silhouette_writes_editable_points(tmp_path, capsys) -> None:
    pts, faces, path, stage = _ball_stage(tmp_path)
    raw = tmp_path / "raw.usda"
    stage.GetRootLayer().Export(str(raw))  # base points on the mesh itself
    make_rest_variant(stage.GetRootLayer(), "/Ball")  # pose variants can show
    stage.GetRootLayer().Save()
    P = camera_matrix_from_usd(stage.GetPrimAtPath("/Cam"), image_size=(W, H))
    target = pts * np.array([1.12, 1.0, 1.0])  # the sketch: a wider ball
    mask = sil.mesh_silhouette(target, faces, P, (W, H)).mask
    sketch = tmp_path / "wide.png"
    _write_png(sketch, np.where(mask, 0, 255).astype(np.uint8))
    points = tmp_path / "proposed.json"
    # propose only: the points file is written, no USD
    assert main(["deform", "--stage", str(path), "--camera", "/Cam", "--variant", "wide",
                 "--points", str(points), "--auto-silhouette", str(sketch), "--propose-only",
                 "-o", str(tmp_path / "never.usda"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["output"] is None and not (tmp_path / "never.usda").exists()
    proposed = read_points_file(points)
    assert len(proposed) > 50 and proposed.image_size == (W, H)
    # edit the file: drop the proposals on the right half, clamp a point there; replay it
    data = json.loads(points.read_text())
    data["pairs"] = [p for p in data["pairs"] if p["pixel"][0] < W / 2]
    right = int(np.argmax(pts[:, 0]))
    data["clamp"] = [right]
    points.write_text(json.dumps(data))
    out = tmp_path / "wide.usda"
    assert main(["deform", "--stage", str(path), "--camera", "/Cam", "--variant", "wide",
                 "--points", str(points), "--damping", "0.05", "-o", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["rms_px"]["after"] < 0.5 < summary["rms_px"]["before"]
    fresh = Usd.Stage.Open(str(out))
    body = fresh.GetPrimAtPath("/Ball")
    body.GetVariantSets().GetVariantSet("vdPose").SetVariantSelection("wide")
    got = np.array(UsdGeom.Mesh(body).GetPointsAttr().Get(), dtype=np.float64)
    np.testing.assert_allclose(got[right], pts[right], atol=1e-6)
    assert got[:, 0].min() < pts[:, 0].min() - 0.05  # the left side widened
    # the whole loop with the sketch: silhouette distance drops
    out2 = tmp_path / "auto.usda"
    assert main(["deform", "--stage", str(path), "--camera", "/Cam", "--variant", "wide",
                 "--points", str(tmp_path / "auto.json"), "--auto-silhouette", str(sketch),
                 "--damping", "0.05", "-o", str(out2), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["silhouette_px"]["before"] > 5.0
    assert summary["silhouette_px"]["after"] < 1.0
    assert (tmp_path / "auto.json").exists() and out2.exists()
    assert summary["warnings"] == []
    # a mesh whose own points hide its variants: the command warns
    assert main(["deform", "--stage", str(raw), "--camera", "/Cam", "--variant", "wide",
                 "--points", str(tmp_path / "raw.json"), "--auto-silhouette", str(sketch),
                 "--propose-only", "--json"]) == 0
    captured = capsys.readouterr()
    assert any("hides the pose variants" in w for w in json.loads(captured.out)["warnings"])
    assert "warning" in captured.err


def test_cli_sketch_size_mismatch_is_an_error(tmp_path, capsys) -> None:
    pts, faces = _sphere(subdiv=2)
    path = tmp_path / "ball.usda"
    stage = Usd.Stage.CreateNew(str(path))
    mesh = UsdGeom.Mesh.Define(stage, "/Ball")
    mesh.CreatePointsAttr(pts.astype(np.float32))
    mesh.CreateFaceVertexCountsAttr(np.full(len(faces), 3, np.int32))
    mesh.CreateFaceVertexIndicesAttr(faces.reshape(-1).astype(np.int32))
    UsdGeom.Camera.Define(stage, "/Cam").AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, 5.0))
    stage.GetRootLayer().Save()
    sketch = tmp_path / "s.png"
    _write_png(sketch, _disc_image(W / 2, H / 2, 50))
    out = tmp_path / "o.usda"
    assert main(["deform", "--stage", str(path), "--camera", "/Cam", "--variant", "v",
                 "--points", str(tmp_path / "p.json"), "--auto-silhouette", str(sketch),
                 "--image-size", "640x480", "-o", str(out)]) == 2
    assert "640x480" in capsys.readouterr().err
    assert not out.exists() and not (tmp_path / "p.json").exists()
