"""The guides layer: composes over the shot, every guide prim has purpose guide, and the guide
geometry is where the view space and the shot camera say."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade

import vdusd  # noqa: F401
from vdusd.errors import VdError
from vdusd.preview.guides import write_guides

VS = "/Character/ViewSpace"
G = f"{VS}/vdGuides"


@pytest.fixture(scope="module")
def shot(tmp_path_factory):
    from see_shots import bake_shot, make_shot

    folder = tmp_path_factory.mktemp("gshot")
    return bake_shot(make_shot(folder, frames=(1, 6), sketches=True))


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def key_centre(name):
    from see_shots import DIRECTIONS, LOOK_AT

    return np.asarray(LOOK_AT) - 4.0 * unit(DIRECTIONS[name])


def camera_layer(folder, shot, samples):
    """A root layer sublayering the shot, with /TestCam at the given (frame, centre) samples,
    each looking at the look-at point."""
    from see_shots import LOOK_AT

    path = folder / "cams.usda"
    layer = Sdf.Layer.CreateNew(str(path))
    layer.subLayerPaths = [str(shot)]
    layer.defaultPrim = "Character"
    stage = Usd.Stage.Open(layer)
    cam = UsdGeom.Camera.Define(stage, "/TestCam")
    cam.CreateFocalLengthAttr(35.0)
    op = cam.MakeMatrixXform()
    for f, c in samples:
        m = Gf.Matrix4d().SetLookAt(Gf.Vec3d(*map(float, c)), Gf.Vec3d(*LOOK_AT),
                                    Gf.Vec3d(0, 1, 0))
        op.Set(m.GetInverse(), Usd.TimeCode(f))
    layer.Save()
    return path


def guide_prims(stage):
    root = stage.GetPrimAtPath(G)
    assert root
    return [p for p in Usd.PrimRange(root)]


def test_guides_compose_over_the_shot_with_purpose_guide(shot, tmp_path):
    out, summaries = write_guides(Usd.Stage.Open(str(shot)), tmp_path / "guides.usda")
    assert summaries[0]["camera"] == "/ShotCamera" and summaries[0]["frames"] == 6
    stage = Usd.Stage.Open(str(out))  # sublayers the shot: shows shot + guides
    assert stage.GetPrimAtPath("/Character/Body").IsA(UsdGeom.Mesh)
    assert len(UsdGeom.Mesh(stage.GetPrimAtPath("/Character/Body")).GetPointsAttr()
               .GetTimeSamples()) == 6  # the bake still composes
    prims = guide_prims(stage)
    imageable = [p for p in prims if p.IsA(UsdGeom.Imageable)]
    assert len(imageable) > 15
    for p in imageable:
        assert UsdGeom.Imageable(p).ComputePurpose() == UsdGeom.Tokens.guide, p.GetPath()
        assert UsdGeom.Imageable(p).GetPurposeAttr().Get() == UsdGeom.Tokens.guide, p.GetPath()
    # nothing outside vdGuides was authored by the guides layer
    layer = Sdf.Layer.FindOrOpen(str(out))
    defs = []
    layer.Traverse("/", lambda path: defs.append(path) if path.IsPrimPath() and
                   layer.GetPrimAtPath(path).specifier == Sdf.SpecifierDef else None)
    assert defs and all(p.HasPrefix(G) for p in defs)
    # and the composed result passes the vdusd and stock validators (shader types included)
    from vdusd.schema.validators import validate_stage

    assert validate_stage(stage) == []


def test_guides_only_layer_composes_as_a_sublayer(shot, tmp_path):
    out, _ = write_guides(Usd.Stage.Open(str(shot)), tmp_path / "g.usda", sublayer_stage=False)
    assert Sdf.Layer.FindOrOpen(str(out)).subLayerPaths == []
    root = Sdf.Layer.CreateAnonymous(".usda")
    root.subLayerPaths = [str(out), str(shot)]
    stage = Usd.Stage.Open(root)
    assert stage.GetPrimAtPath(VS).IsA("VdViewSpace")
    for p in guide_prims(stage):
        if p.IsA(UsdGeom.Imageable):
            assert UsdGeom.Imageable(p).ComputePurpose() == UsdGeom.Tokens.guide
    # render purpose traversal (what a final render sees) holds no guide prim
    render = [p for p in stage.Traverse() if p.IsA(UsdGeom.Gprim) and
              UsdGeom.Imageable(p).ComputePurpose() in ("default", "render")]
    assert [str(p.GetPath()) for p in render] == ["/Character/Body"]


def test_key_viewpoints_directions_envelope(shot, tmp_path):
    from see_shots import DIRECTIONS, LOOK_AT

    out, _ = write_guides(Usd.Stage.Open(str(shot)), tmp_path / "g.usda")
    stage = Usd.Stage.Open(str(out))
    colors = set()
    for name in DIRECTIONS:
        sph = UsdGeom.Sphere(stage.GetPrimAtPath(f"{G}/KeyViewpoints/{name}_S0"))
        assert sph
        m = np.asarray(UsdGeom.XformCache().GetLocalToWorldTransform(sph.GetPrim()))
        assert np.allclose(m[3, :3], key_centre(name), atol=1e-6)
        colors.add(tuple(np.round(sph.GetDisplayColorAttr().Get()[0], 4)))
    assert len(colors) == len(DIRECTIONS)  # one colour per key view
    curves = UsdGeom.BasisCurves(stage.GetPrimAtPath(f"{G}/ViewDirections"))
    pts = np.asarray(curves.GetPointsAttr().Get()).reshape(-1, 2, 3)
    assert list(curves.GetCurveVertexCountsAttr().Get()) == [2] * len(DIRECTIONS)
    for seg in pts:  # each from a key camera centre to the look-at point
        assert np.allclose(seg[1], LOOK_AT, atol=1e-6)
        assert any(np.allclose(seg[0], key_centre(n), atol=1e-5) for n in DIRECTIONS)
    env = UsdGeom.Sphere(stage.GetPrimAtPath(f"{G}/Envelope/Sphere_0"))
    assert abs(env.GetRadiusAttr().Get() - 4.0) < 1e-9
    assert 0 < env.GetDisplayOpacityAttr().Get()[0] < 0.5
    c = UsdGeom.XformCache().GetLocalToWorldTransform(env.GetPrim()).ExtractTranslation()
    assert np.allclose(c, LOOK_AT)
    assert not stage.GetPrimAtPath(f"{G}/Envelope/Sphere_1")


def test_camera_path_trail_and_envelope_projection(shot, tmp_path):
    from see_shots import LOOK_AT

    stage_in = Usd.Stage.Open(str(shot))
    out, _ = write_guides(stage_in, tmp_path / "g.usda")
    stage = Usd.Stage.Open(str(out))
    trail = np.asarray(UsdGeom.BasisCurves(stage.GetPrimAtPath(f"{G}/CameraPath/Trail"))
                       .GetPointsAttr().Get())
    env = np.asarray(UsdGeom.BasisCurves(stage.GetPrimAtPath(f"{G}/CameraPath/OnEnvelope"))
                     .GetPointsAttr().Get())
    cam = stage_in.GetPrimAtPath("/ShotCamera")
    for i, f in enumerate(range(1, 7)):
        m = np.asarray(UsdGeom.XformCache(Usd.TimeCode(f)).GetLocalToWorldTransform(cam))
        centre, fwd = m[3, :3], unit(-m[2, :3])
        assert np.allclose(trail[i], centre, atol=1e-5)
        assert np.allclose(env[i], np.asarray(LOOK_AT) - 4.0 * fwd, atol=1e-5)
        cur = stage.GetPrimAtPath(f"{G}/CameraPath/Current")
        got = UsdGeom.XformCache(Usd.TimeCode(f)).GetLocalToWorldTransform(cur)
        assert np.allclose(got.ExtractTranslation(), centre, atol=1e-5)


def test_selected_key_views_per_frame(shot, tmp_path):
    """Frame 1 at the Front key camera, frame 3 at Left's: that key view alone (eq. 3.14's
    epsilon rule); frame 2 half way: Front and Left by symmetry 0.5 each, the rest (beyond the
    90° threshold) unselected and grey."""
    front, left = key_centre("Front"), key_centre("Left")
    from see_shots import LOOK_AT

    la = np.asarray(LOOK_AT)
    mid = la + 4.0 * unit((front - la) + (left - la))
    path = camera_layer(tmp_path, shot, [(1, front), (2, mid), (3, left)])
    out, summaries = write_guides(Usd.Stage.Open(str(path)), tmp_path / "g.usda",
                                  camera="/TestCam")
    assert summaries[0]["frames"] == 3
    stage = Usd.Stage.Open(str(out))
    expected = {1: {"Front": 1.0}, 2: {"Front": 0.5, "Left": 0.5}, 3: {"Left": 1.0}}
    for name in ("Front", "Back", "Left", "Right", "Top"):
        sph = UsdGeom.Sphere(stage.GetPrimAtPath(f"{G}/KeyViewpoints/{name}_S0"))
        w = UsdGeom.PrimvarsAPI(sph).GetPrimvar("vd:weight")
        base = np.asarray(sph.GetDisplayColorAttr().Get()[0])
        for f, want in expected.items():
            assert abs(w.Get(f) - want.get(name, 0.0)) < 1e-6, (name, f)
            col = np.asarray(sph.GetDisplayColorAttr().Get(f)[0])
            if name in want:
                assert np.allclose(col, base, atol=1e-6)
            else:
                assert np.allclose(col, (0.35, 0.35, 0.38), atol=1e-6)


def test_sketch_cards_fill_the_key_camera_frustum(shot, tmp_path):
    from vdusd.camera.matrix import project_with_usd_camera
    from vdusd.schema.pose_variants import read_pose_variants

    out, summaries = write_guides(Usd.Stage.Open(str(shot)), tmp_path / "g.usda")
    assert summaries[0]["sketchCards"] == 5
    stage = Usd.Stage.Open(str(out))
    cache = UsdGeom.XformCache()
    for name in ("Front", "Top"):
        card = UsdGeom.Mesh(stage.GetPrimAtPath(f"{G}/Sketches/{name}/Card"))
        m = np.asarray(cache.GetLocalToWorldTransform(card.GetPrim()))
        pts = np.asarray(card.GetPointsAttr().Get(), float) @ m[:3, :3] + m[3, :3]
        cam = UsdGeom.Camera(stage.GetPrimAtPath(f"{VS}/KeyCameras/{name}"))
        xy = project_with_usd_camera(cam, pts, (360, 240))
        assert np.allclose(xy, [(0, 240), (360, 240), (360, 0), (0, 0)], atol=1e-3)
        # in front of the posed mesh
        cw = np.asarray(cache.GetLocalToWorldTransform(cam.GetPrim()))
        fwd = unit(-cw[2, :3])
        _, pose = read_pose_variants(stage.GetPrimAtPath("/Character/Body"), [f"pose{name}"])
        assert np.all((pts - cw[3, :3]) @ fwd < ((pose[0] - cw[3, :3]) @ fwd).min())
        # textured with the sketch through UsdPreviewSurface + UsdUVTexture
        mat, _ = UsdShade.MaterialBindingAPI(card.GetPrim()).ComputeBoundMaterial()
        assert mat
        surf = mat.ComputeSurfaceSource()[0]
        assert surf.GetIdAttr().Get() == "UsdPreviewSurface"
        src = surf.GetInput("diffuseColor").GetConnectedSources()[0][0].source
        tex = UsdShade.Shader(src.GetPrim())
        assert tex.GetIdAttr().Get() == "UsdUVTexture"
        asset = tex.GetInput("file").Get()
        assert asset.resolvedPath and asset.resolvedPath.endswith(f"sketch_{name}.png")
        st = UsdGeom.PrimvarsAPI(card).GetPrimvar("st").Get()
        assert [tuple(v) for v in st] == [(0, 0), (1, 0), (1, 1), (0, 1)]


def test_guides_cli_and_errors(shot, tmp_path):
    from vdusd.cli import main

    out = tmp_path / "cli.usda"
    assert main(["guides", str(shot), "-o", str(out), "--quiet"]) == 0
    assert Usd.Stage.Open(str(out)).GetPrimAtPath(G)
    assert main(["guides", str(shot), "-o", str(shot)]) == 2  # would overwrite the input
    assert main(["guides", str(shot), "-o", str(tmp_path / "nodir" / "g.usda")]) == 2
    assert main(["guides", str(shot), "--camera", "/Nowhere", "-o", str(out)]) == 2
    empty = Usd.Stage.CreateInMemory()
    with pytest.raises(VdError):
        write_guides(empty, tmp_path / "none.usda")
    assert not (tmp_path / "none.usda").exists()


def test_missing_sketch_texture_warns_naming_the_key_view(tmp_path, capsys):
    from see_shots import make_shot

    from vdusd.cli import main

    shot = make_shot(tmp_path / "s", frames=(1, 3), sketches=True)
    missing = tmp_path / "s" / "sketch_Top.png"
    missing.unlink()
    # the library returns the warning in its result and prints nothing
    out, summaries = write_guides(Usd.Stage.Open(str(shot)), tmp_path / "g.usda")
    assert capsys.readouterr().err == ""  # the library returns its warnings, never prints
    (warning,) = summaries[0]["warnings"]
    assert warning.startswith("key view /Character/ViewSpace/Top: sketch texture")
    assert str(missing) in warning and "does not exist" in warning
    assert summaries[0]["sketchCards"] == 5  # the card is still written
    assert Usd.Stage.Open(str(out)).GetPrimAtPath(f"{G}/Sketches/Top/Card")
    # through the CLI: that warning as one line on stderr, exit status 0
    assert main(["guides", str(shot), "-o", str(tmp_path / "cli.usda"), "--quiet"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"vdusd: warning: {warning}"]
    # a caller can collect the warnings instead
    got = []
    write_guides(Usd.Stage.Open(str(shot)), tmp_path / "g2.usda", warn=got.append)
    assert len(got) == 1 and capsys.readouterr().err == ""
    # no warning when every sketch exists
    write_guides(Usd.Stage.Open(str(make_shot(tmp_path / "ok", frames=(1, 3), sketches=True))),
                 tmp_path / "g3.usda")
    assert capsys.readouterr().err == ""
