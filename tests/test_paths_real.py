"""Issue 15's camera-path operations on real characters as DCCs export them (Blender 5 exports of
BCN Epileptic, tests/fixtures/real/SOURCES.md): Z up, a centimetre variant whose root scales by
100 (so the view space under it has metre-sized frame units), rest != bind, three skinned
meshes, and an 80-frame SkelAnimation (the jump) as the keyframed run-up of a seam.

Ground truth is built here with usd-core only: the character's rest points read from the
fixture itself (A'), a known path in the shot's world (centimetres) carried into a foreign
frame (Y up, metres, turned, scaled, moved) and back; UsdSkel's own skinning of the
SkelAnimation; the view-dependent bake along the view-dependent camera alone."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from paths_helpers import rotation, world_matrices, write_camera
from pxr import Sdf, Usd, UsdGeom, UsdSkel, Vt
from test_multimesh import BCN_MESHES, BCN_VS, _bcn_shot

from vdusd.authoring.paths.seam import seam
from vdusd.authoring.paths.transplant import transplant
from vdusd.schema.provenance import read_provenance

REAL = Path(__file__).parent / "fixtures" / "real"
TIMES = np.arange(1.0, 9.0)  # the tracked path: 8 frames
S_F = 0.0123  # source units (metres of the foreign scene) per shot unit (cm)
THETA = np.deg2rad(-28.0)  # the foreign frame's turn about its up axis
A_SRC = np.array([1.5, 0.0, -2.0])
Z_TO_Y = rotation([1, 0, 0], -np.pi / 2)  # a Z-up vector into Y-up axes
HEIGHT_CM = 181.0  # BCN: feet at z -1.02 m, head top at 0.79 m (SOURCES.md)


def rest_world_points(fixture: Path) -> np.ndarray:
    """Every Mesh's authored (rest) points of the fixture in world coordinates (usd-core)."""
    stage = Usd.Stage.Open(str(fixture))
    out = []
    for p in stage.Traverse():
        if p.IsA(UsdGeom.Mesh):
            M = np.asarray(UsdGeom.Xformable(p).ComputeLocalToWorldTransform(
                Usd.TimeCode.Default()))
            P = np.asarray(UsdGeom.Mesh(p).GetPointsAttr().Get(), dtype=np.float64)
            out.append(P @ M[:3, :3] + M[3, :3])
    return np.concatenate(out)


def ground_truth_a_prime(fixture: Path) -> np.ndarray:
    """A' in world: the centroid of the rest points moved down Z to the lowest point."""
    P = rest_world_points(fixture)
    c = P.mean(axis=0)
    c[2] = P[:, 2].min()
    return c


def look_rotation(eye: np.ndarray, target: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """Column-vector camera-to-world rotation of a camera at `eye` looking at `target`, Z up,
    turned by `roll` radians about its view axis."""
    back = (eye - target) / np.linalg.norm(eye - target)
    x = np.cross([0.0, 0.0, 1.0], back)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(back, x), back], axis=1)
    return R @ rotation([0, 0, 1], roll)


def arc(centre, radius, height, a0, a1, n, roll=0.0):
    """Centres and rotations of `n` cameras on a horizontal arc about `centre` from angle `a0`
    to `a1` (radians about Z, 0 = +X), `height` above it, looking at it."""
    ang = np.linspace(a0, a1, n)
    C = centre + np.stack([radius * np.cos(ang), radius * np.sin(ang),
                           np.full(n, height)], axis=1)
    return C, np.stack([look_rotation(c, centre, roll) for c in C])


@pytest.fixture(scope="module")
def cm_shot(tmp_path_factory):
    """The BCN centimetre export as a view-dependent shot (key views Front and Side with the
    lean and stretch poses on all three meshes, view space /root/ViewSpace under the root's
    scale of 100)."""
    folder = tmp_path_factory.mktemp("real_cm") / "shot"
    shot, _ = _bcn_shot(folder, "bcn_epileptic_cm.usdc")
    return shot


def known_cm_path(a_true):
    """A known path in the cm shot: an arc 400 cm from the character's centre, from the front
    (-Y) a third of the way to the side (+X), 60 cm above its middle, rolled 3 degrees,
    zooming from 40 to 54 mm."""
    centre = a_true + [0.0, 0.0, 90.0]
    C, R = arc(centre, 400.0, 60.0, -np.pi / 2, -np.pi / 3, len(TIMES), roll=np.deg2rad(3))
    return C, R, 40.0 + 2.0 * (TIMES - 1)


def foreign(C, R, a_true):
    """The path in the source frame: X_src = A_src + S_F · Q (X − A'), Q = R_y(θ) · (Z->Y)."""
    Q = rotation([0, 1, 0], THETA) @ Z_TO_Y
    return A_SRC + S_F * (C - a_true) @ Q.T, Q @ R


def write_source(path: Path, C, R, f, sampling=None) -> Usd.Stage:
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Y")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    cam = write_camera(stage, "/Tracked", TIMES, C, R, f)
    if sampling is not None:
        from vdusd.schema import SamplingTimeAPI

        attr = SamplingTimeAPI.Apply(cam.GetPrim()).CreateSamplingTimeAttr()
        for t, s in zip(TIMES, sampling, strict=True):
            attr.Set(float(s), float(t))
    stage.GetRootLayer().Save()
    return stage


def composed(*layers) -> Usd.Stage:
    root = Sdf.Layer.CreateAnonymous("composed.usda")
    root.subLayerPaths = [str(p) for p in layers]
    return Usd.Stage.Open(root)


def test_transplant_onto_the_cm_export(cm_shot, tmp_path, capsys):
    """A', B' and the scale against the construction, 1e-9 relative, in the shot's Z-up
    centimetres (the view space frame is metres: the root's scale of 100); the known dimension
    is given in the shot's units, as a TD measures the character; the source's
    vd:samplingTime rides along."""
    from vdusd.cli import main

    char = cm_shot.parent / "character.usdc"
    a_true = ground_truth_a_prime(char)
    assert a_true[2] == pytest.approx(-102.0, abs=1.0)  # feet at z = -1.02 m, in cm
    C, R, f = known_cm_path(a_true)
    Cs, Rs = foreign(C, R, a_true)
    sampling = 0.5 * (TIMES - 1) ** 1.5  # a sampling order that is not the time code
    write_source(tmp_path / "tracked.usda", Cs, Rs, f, sampling)
    capsys.readouterr()
    assert main(["transplant", str(tmp_path / "tracked.usda"), "--camera", "/Tracked",
                 "--onto", str(cm_shot), "--ground-point",
                 ",".join(repr(float(x)) for x in A_SRC),
                 "--known-dimension", f"{S_F * HEIGHT_CM!r}={HEIGHT_CM!r}",
                 "--rotate-about-up", repr(float(-np.rad2deg(THETA))),
                 "-o", str(tmp_path / "tp.usda"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    argv = ["transplant", str(tmp_path / "tracked.usda"), "--camera", "/Tracked", "--onto",
            str(cm_shot), "--ground-point", ",".join(repr(float(x)) for x in A_SRC),
            "--known-dimension", f"{S_F * HEIGHT_CM!r}={HEIGHT_CM!r}"]
    assert main([*argv, "-o", str(tmp_path / "tp_text.usda")]) == 0
    text = capsys.readouterr().out  # the printout is in the shot's units too
    assert f"scale {1.0 / S_F:.6g} shot units per source unit (known dimension)" in text, text
    assert f"A' ({a_true[0]:.4g}, {a_true[1]:.4g}, {a_true[2]:.4g})" in text, text
    assert main([*argv, "--offset", "0,0,50", "--json", "-o", str(tmp_path / "tp_off.usda")]) \
        == 0  # the offset in the shot's cm, carried into the view space frame's metres
    off = json.loads(capsys.readouterr().out)
    assert np.allclose(off["offsetWorld"], [0, 0, 50], atol=1e-12)
    assert np.allclose(off["offset"], [0, 0, 0.5], atol=1e-12)
    moved = [world_matrices(composed(tmp_path / f, cm_shot), "/TransplantedCamera", TIMES)
             for f in ("tp_text.usda", "tp_off.usda")]
    assert np.abs(moved[1][:, 3, :3] - moved[0][:, 3, :3] - [0, 0, 50]).max() <= 1e-9 * 400
    rel = lambda a, b: np.linalg.norm(np.subtract(a, b)) / np.linalg.norm(b)  # noqa: E731
    assert doc["stageScale"] == pytest.approx(1.0 / S_F, rel=1e-9)
    assert doc["scale"] == pytest.approx(1.0 / S_F / 100.0, rel=1e-9)  # per frame unit (m)
    assert rel(doc["A'World"], a_true) <= 1e-9
    assert rel(doc["A'"], a_true / 100.0) <= 1e-9
    assert rel(doc["B'World"], C.mean(axis=0)) <= 1e-9
    assert rel(doc["B"], Cs.mean(axis=0)) <= 1e-12 and np.allclose(doc["A"], A_SRC)
    stage = Usd.Stage.Open(str(tmp_path / "tp.usda"))
    assert UsdGeom.GetStageUpAxis(stage) == "Z"
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(0.01)
    M = world_matrices(composed(tmp_path / "tp.usda", cm_shot), "/TransplantedCamera", TIMES)
    assert np.abs(M[:, 3, :3] - C).max() <= 1e-9 * 400
    assert np.abs(np.transpose(M[:, :3, :3], (0, 2, 1)) - R).max() <= 1e-9  # roll kept
    cam = stage.GetPrimAtPath("/TransplantedCamera")
    assert cam.HasAPI("VdSamplingTimeAPI")
    st = cam.GetAttribute("vd:samplingTime")
    assert [st.Get(float(t)) for t in TIMES] == pytest.approx(sampling, abs=1e-12)
    cp = stage.GetPrimAtPath("/TransplantedCamera_path")
    assert [cp.GetAttribute("vd:samplingTime").Get(float(t)) for t in TIMES] == \
        pytest.approx(sampling, abs=1e-12)
    assert read_provenance(cam).method == "transplant"
    # the guides' printout names the provenance path they drew
    shot_and_tp = tmp_path / "with_tp.usda"
    shot_and_tp.write_text(f"#usda 1.0\n(\n    subLayers = [@./tp.usda@, @{cm_shot}@]\n)\n")
    assert main(["guides", str(shot_and_tp), "--camera", "/TransplantedCamera", "-o",
                 str(tmp_path / "g.usda")]) == 0
    out = capsys.readouterr().out
    assert "1 provenance path(s) drawn: /TransplantedCamera_path" in out, out


def test_extend_on_the_cm_export_bakes_without_a_jump(cm_shot, tmp_path, capsys):
    """The transplanted path extended by keys continuing the arc, written in the shot's
    centimetres (KEYS.json, the console script; the view space frame is metres); the keys land
    there on an unscaled camera; the bake of all three meshes along it steps no more than 3x
    its median across the join; the sampling time continues at its last rate."""
    from vdusd.cli import main

    char = cm_shot.parent / "character.usdc"
    a_true = ground_truth_a_prime(char)
    C, R, f = known_cm_path(a_true)
    Cs, Rs = foreign(C, R, a_true)
    write_source(tmp_path / "tracked.usda", Cs, Rs, f, TIMES * 2.0)
    transplant(Usd.Stage.Open(str(tmp_path / "tracked.usda")), "/Tracked",
               Usd.Stage.Open(str(cm_shot)), tmp_path / "tp.usda", ground_point=A_SRC,
               known_dimension=(S_F * HEIGHT_CM, HEIGHT_CM), rotate_about_up=-np.rad2deg(THETA))
    with_tp = tmp_path / "with_tp.usda"
    with_tp.write_text(f"#usda 1.0\n(\n    subLayers = [@./tp.usda@, @{cm_shot}@]\n)\n")
    centre = a_true + [0.0, 0.0, 90.0]  # the shot's world: centimetres
    step = (np.pi / 6) / (len(TIMES) - 1)
    keys = []
    for k, dt in enumerate((4.0, 8.0)):
        a = -np.pi / 3 + step * dt
        pos = centre + [400.0 * np.cos(a), 400.0 * np.sin(a), 60.0 + 2.0 * k]
        keys.append({"time": TIMES[-1] + dt, "position": pos.tolist(),
                     "lookAt": centre.tolist(), "focalLength": 54.0 + 2.0 * dt})
    (tmp_path / "keys.json").write_text(json.dumps({"keys": keys}))
    capsys.readouterr()
    assert main(["extend-path", str(with_tp), "--camera", "/TransplantedCamera", "--keys",
                 str(tmp_path / "keys.json"), "-o", str(tmp_path / "ext.usda"), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["join"] == TIMES[-1] and res["end"] == TIMES[-1] + 8.0
    stage = composed(tmp_path / "ext.usda", tmp_path / "tp.usda", cm_shot)
    ext = stage.GetPrimAtPath("/TransplantedCamera_extended")
    st = ext.GetAttribute("vd:samplingTime")
    times = np.arange(1.0, res["end"] + 1.0)
    assert [st.Get(float(t)) for t in times] == pytest.approx(2.0 * times, abs=1e-9)
    assert ext.HasAPI("VdSamplingTimeAPI")
    # the keys land where they were put, in cm, on an unscaled camera looking at the centre
    M = world_matrices(stage, "/TransplantedCamera_extended", [k["time"] for k in keys])
    P = np.array([k["position"] for k in keys])
    assert np.abs(M[:, 3, :3] - P).max() <= 1e-9 * 400
    assert np.allclose(np.linalg.det(M[:, :3, :3]), 1.0, atol=1e-9)
    look = (centre - P) / np.linalg.norm(centre - P, axis=1, keepdims=True)
    assert np.allclose(-M[:, 2, :3], look, atol=1e-9)
    focal = UsdGeom.Camera(ext).GetFocalLengthAttr()
    assert [focal.Get(k["time"]) for k in keys] == pytest.approx([62.0, 70.0], rel=1e-6)
    from vdusd.eval.bake import bake

    bake(stage.GetPrimAtPath(BCN_VS), ext, tmp_path / "bake.usdc")
    baked = Usd.Stage.Open(str(tmp_path / "bake.usdc"))
    steps = []
    for m in BCN_MESHES:
        attr = baked.GetPrimAtPath(m).GetAttribute("points")
        assert list(attr.GetTimeSamples()) == list(times)
        P = np.stack([np.asarray(attr.Get(float(t)), dtype=np.float64) for t in times])
        steps.append(np.linalg.norm(np.diff(P, axis=0), axis=2).max(axis=1))
    steps = np.max(steps, axis=0)  # step i: frame i+1 -> i+2, the largest over all meshes
    join = int(TIMES[-1]) - 1
    across = steps[join - 1:join + 2]  # 7->8, 8->9, 9->10
    assert steps.max() > 0  # the path moves through the view space
    assert across.max() <= 3.0 * np.median(steps), (across, np.median(steps))


# ------------------------------------------------------------------------------------------
# the seam: BCN's SkelAnimation (its jump) keyframed, handing over to the view-dependent part

KF_TIMES = np.arange(1.0, 17.0)  # the keyframed camera: frames 1..16
VD_TIMES = np.arange(1.0, 25.0)  # the view-dependent camera: frames 1..24
AT, LENGTH = 3.0, 10.0


@pytest.fixture(scope="module")
def anim_shot(tmp_path_factory):
    """The BCN export with its 80-frame SkelAnimation as a view-dependent shot, plus a layer
    with the view-dependent camera (an arc from the Front key view toward the Side one) and
    the keyframed run-up camera (near it, its own path)."""
    folder = tmp_path_factory.mktemp("real_anim") / "shot"
    _bcn_shot(folder, "bcn_epileptic_anim.usdc")
    stage = Usd.Stage.CreateNew(str(folder / "hugo.usda"))
    stage.GetRootLayer().subLayerPaths.append("./shot.usda")
    centre = np.array([0.0, 0.1, -0.1])
    C, R = arc(centre, 4.0, 0.3, -np.pi / 2, 0.0, len(VD_TIMES))
    vd = write_camera(stage, "/VdCam", VD_TIMES, C, R)
    from vdusd.schema import SamplingTimeAPI

    st = SamplingTimeAPI.Apply(vd.GetPrim()).CreateSamplingTimeAttr()
    for t in VD_TIMES:
        st.Set(2.0 * float(t) + 5.0, float(t))  # the jump's own sampling order
    Ck, Rk = arc(centre, 4.4, 0.5, -np.pi / 2 - 0.15, -np.pi / 2 + 0.15, len(KF_TIMES))
    write_camera(stage, "/RunUpCam", KF_TIMES, Ck, Rk)
    stage.GetRootLayer().Save()
    return folder / "hugo.usda"


def usdskel_points(shot: Path, mesh: str, times) -> np.ndarray:
    """UsdSkel's own skinning of the SkelAnimation (not vdusd's code), mesh space."""
    stage = Usd.Stage.Open(str(shot))
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(stage.GetPrimAtPath("/root/_dummy_root")),
                   Usd.PrimDefaultPredicate)
    prim = stage.GetPrimAtPath(mesh)
    skin = cache.GetSkinningQuery(prim)
    skel = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath("/root/_dummy_root/skin")))
    rest = UsdGeom.Mesh(prim).GetPointsAttr().Get()
    out = []
    for t in times:
        pts = Vt.Vec3fArray(rest)
        assert skin.ComputeSkinnedPoints(skel.ComputeSkinningTransforms(float(t)), pts, float(t))
        out.append(np.asarray(pts, dtype=np.float64))
    return np.stack(out)


def check_steps(values, times, lo, hi, rms: bool):
    """Per-frame steps inside the seam within 3x those just outside it and 3x the shot's
    median step (the issue's bounds)."""
    d = np.diff(values, axis=0)
    step = np.sqrt((d**2).sum(axis=-1).mean(axis=-1)) if rms else np.linalg.norm(d, axis=-1)
    t = np.asarray(times[:-1])
    inside = step[(t >= lo) & (t < hi)]
    near = step[((t >= lo - 3) & (t < lo)) | ((t >= hi) & (t < hi + 3))]
    assert inside.max() <= 3.0 * near.max(), (inside, near)
    assert inside.max() <= 3.0 * np.median(step), (inside, np.median(step))


def test_seam_from_the_skel_animation_into_the_bake(anim_shot, tmp_path):
    from vdusd.eval.bake import bake

    res = seam(Usd.Stage.Open(str(anim_shot)), "/VdCam", "/RunUpCam", AT, LENGTH,
               tmp_path / "seam.usda")
    assert res.first == "keyframed" and res.keyframed_range == (1.0, 16.0)
    assert res.bake_range == (AT, 24.0) and res.warnings == []
    assert sorted(a.mesh for a in res.animations) == sorted(BCN_MESHES)
    assert {(a.kind, a.source) for a in res.animations} == \
        {("skel", "/root/_dummy_root/skin/Epileptisch")}
    stage = composed(tmp_path / "seam.usda", anim_shot)
    times = np.arange(1.0, 25.0)
    kf_frames = np.arange(1.0, AT + 1)
    vd_frames = np.arange(AT + LENGTH, 25.0)
    ref_stage = Usd.Stage.Open(str(anim_shot))
    bake(ref_stage.GetPrimAtPath(BCN_VS), ref_stage.GetPrimAtPath("/VdCam"),
         tmp_path / "ref.usdc", frames=[float(f) for f in vd_frames])
    ref = Usd.Stage.Open(str(tmp_path / "ref.usdc"))
    allP = []
    for m in BCN_MESHES:
        attr = stage.GetPrimAtPath(m).GetAttribute("points")
        P = np.stack([np.asarray(attr.Get(float(t)), dtype=np.float64) for t in times])
        allP.append(P)
        # the keyframed part, its seam end included: UsdSkel's skinning of the SkelAnimation
        kf = usdskel_points(anim_shot, m, kf_frames)
        assert np.abs(P[:len(kf_frames)] - kf).max() <= 1e-5, m
        # the view-dependent part, its seam end included: the bake along /VdCam alone
        vd = np.stack([np.asarray(ref.GetPrimAtPath(m).GetAttribute("points").Get(float(t)))
                       for t in vd_frames])
        assert np.array_equal(P[int(AT + LENGTH) - 1:], vd), m
        # the seam layer is not skinned again by UsdSkel
        assert not UsdSkel.BindingAPI(stage.GetPrimAtPath(m)).GetSkeletonRel() \
            .GetForwardedTargets()
    # the seam really blends two different poses (the jump has moved the body by frame 10)
    kf_end = usdskel_points(anim_shot, BCN_MESHES[0], [AT + LENGTH])[0]
    assert np.abs(allP[0][int(AT + LENGTH) - 1] - kf_end).max() > 0.05
    P = np.concatenate(allP, axis=1)
    check_steps(P, times, AT, AT + LENGTH, rms=True)
    Cm = world_matrices(stage, "/SeamCamera", times)[:, 3, :3]
    check_steps(Cm[:, None, :], times, AT, AT + LENGTH, rms=False)
    assert np.abs(world_matrices(stage, "/SeamCamera", kf_frames)
                  - world_matrices(stage, "/RunUpCam", kf_frames)).max() <= 1e-9
    assert np.abs(world_matrices(stage, "/SeamCamera", vd_frames)
                  - world_matrices(stage, "/VdCam", vd_frames)).max() <= 1e-9
    # the sampling time: the run-up's time codes, then /VdCam's own, C1 across the seam
    st = stage.GetPrimAtPath("/SeamCamera").GetAttribute("vd:samplingTime")
    got = np.array([st.Get(float(t)) for t in times])
    assert np.array_equal(got[:len(kf_frames)], kf_frames)
    assert np.array_equal(got[int(AT + LENGTH) - 1:], 2.0 * vd_frames + 5.0)
    assert np.all(np.diff(got) > 0)  # the blend of the two continuations keeps the order


def test_minetest_transplant_metres_per_unit(tmp_path):
    """The Minetest player (one mesh, 17 units tall in a metre stage): a transplant without a
    known dimension falls back to metersPerUnit (a warning) and still puts A' at the feet."""
    folder = tmp_path / "mt"
    folder.mkdir()
    shutil.copy(REAL / "minetest_character.usdc", folder / "character.usdc")
    from vdusd.authoring.shot_init import init_shot

    res = init_shot(folder / "character.usdc", folder / "shot")
    from vdusd.authoring.viewspace import add_pose_sample, define_key_view

    vs_layer = Usd.Stage.Open(str(res.shot))
    vs_layer.SetEditTarget(Usd.EditTarget(Sdf.Layer.FindOrOpen(str(res.viewspace))))
    define_key_view(vs_layer, res.view_space, "Front", direction=(0.0, -1.0, 0.0),
                    look_at=(0.0, 0.0, 8.5))
    add_pose_sample(vs_layer, f"{res.view_space}/Front", distance=40.0, focal_length=35.0,
                    pose="rest")
    Sdf.Layer.FindOrOpen(str(res.viewspace)).Save()
    shot = Usd.Stage.Open(str(res.shot))
    a_true = ground_truth_a_prime(folder / "character.usdc")
    C, R = arc(a_true + [0, 0, 8.5], 40.0, 5.0, 0.3, 1.2, len(TIMES))
    src = Usd.Stage.CreateNew(str(tmp_path / "src.usda"))
    UsdGeom.SetStageUpAxis(src, "Z")
    UsdGeom.SetStageMetersPerUnit(src, 0.01)  # a centimetre track
    write_camera(src, "/Cam", TIMES, (C - a_true) * 100.0, R)
    src.GetRootLayer().Save()
    out = transplant(src, "/Cam", shot, tmp_path / "tp.usda", ground_point=(0.0, 0.0, 0.0))
    assert any("metersPerUnit" in w for w in out.warnings)
    assert out.registration.stage_scale == pytest.approx(0.01, rel=1e-12)
    assert np.linalg.norm(out.registration.A_prime - a_true) <= 1e-9 * np.linalg.norm(a_true)
    M = world_matrices(composed(tmp_path / "tp.usda", res.shot), "/TransplantedCamera", TIMES)
    assert np.abs(M[:, 3, :3] - C).max() <= 1e-9 * 40
