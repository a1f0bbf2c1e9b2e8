"""`vdusd extend-path` (book 4.6.3): the join measured on the written file against a path built
from cubics (exact end derivatives known), C1 and C2; the bake along an extended demo path has
no jump at the join."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from paths_helpers import assert_bad_input, rotation, world_matrices, write_camera
from pxr import Sdf, Usd, UsdGeom

from vdusd.authoring.paths.extend import CameraKey, extend_path
from vdusd.authoring.paths.splines import rotation_log
from vdusd.schema.provenance import read_provenance

T_PATH = np.arange(1.0, 17.0)  # the path: frames 1..16
AXIS = np.array([0.2, 1.0, -0.3]) / np.linalg.norm([0.2, 1.0, -0.3])
BASE = rotation([1, 0, 0], -0.2)


def cubic(t, c):
    """Value, first and second derivative of sum c_k t^k (c (4, k))."""
    t = np.asarray(t, float)[..., None]
    c = np.asarray(c, float)
    return (c[0] + c[1] * t + c[2] * t**2 + c[3] * t**3,
            c[1] + 2 * c[2] * t + 3 * c[3] * t**2, 2 * c[2] + 6 * c[3] * t)


POS = [[0.0, 1.5, 6.0], [0.3, 0.01, -0.2], [-0.01, 0.002, 0.004], [2e-4, -1e-4, 1e-4]]
ANG = [[0.0], [0.04], [0.002], [-1e-4]]
FOC = [[35.0], [0.2], [0.01], [-4e-4]]
OTHER_POS = [[6.0, 2.0, 2.0], [-0.1, 0.02, 0.25], [0.003, 0.0, -0.002], [1e-4, 0.0, 0.0]]


def states(t, pos=POS):
    p, v, a = cubic(t, pos)
    th, w, al = cubic(t, ANG)
    f, df, ddf = cubic(t, FOC)
    R = np.stack([rotation(AXIS, x) @ BASE for x in th[:, 0]])
    return p, v, a, R, w * AXIS, al * AXIS, f[:, 0], df[:, 0], ddf[:, 0]


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    from vdusd.demo.shot import build_demo

    root = tmp_path_factory.mktemp("extend")
    build_demo(root / "d", resolution="small", frames=(1, 48), preview=False)
    return root / "d"


@pytest.fixture(scope="module")
def cubic_shot(demo):
    """keyposes.usda plus a layer with /Cubic (frames 1..16) and /Other (frames 1..10)."""
    path = demo / "cubic.usda"
    stage = Usd.Stage.CreateNew(str(path))
    stage.GetRootLayer().subLayerPaths.append("./keyposes.usda")
    p, _, _, R, _, _, f, _, _ = states(T_PATH)
    write_camera(stage, "/Cubic", T_PATH, p, R, f)
    t_o = np.arange(1.0, 11.0)
    po, _, _, Ro, _, _, fo, _, _ = states(t_o, OTHER_POS)
    write_camera(stage, "/Other", t_o, po, Ro, fo)
    stage.GetRootLayer().Save()
    return path


def measured(stage, name, times, degree):
    """Right-hand derivatives at times[0] from the written samples: exact polynomial fits of the
    centres, the rotation vectors about the first rotation and the focal lengths."""
    M = world_matrices(stage, name, times)
    C, R = M[:, 3, :3], np.transpose(M[:, :3, :3], (0, 2, 1))
    cam = UsdGeom.Camera(stage.GetPrimAtPath(name))
    f = np.array([cam.GetFocalLengthAttr().Get(float(t)) for t in times], dtype=np.float64)
    u = times - times[0]
    phi = rotation_log(R @ R[0].T)

    def d(y):
        c = np.polynomial.polynomial.polyfit(u, y, degree)
        return c[1], 2 * c[2]

    return C[0], d(C), d(phi), d(f), f[0]


@pytest.mark.parametrize("continuity", [1, 2])
def test_join_is_continuous(cubic_shot, tmp_path, continuity):
    T = 16.0
    keys = [CameraKey(T + 10, np.array([3.0, 1.8, 4.0]), np.array([-0.6, -0.1, -0.8]), 40.0),
            CameraKey(T + 18, np.array([4.5, 1.6, 0.5]), np.array([-1.0, -0.05, 0.1]), 38.0)]
    keys = [CameraKey(k.time, k.position, k.direction / np.linalg.norm(k.direction), k.focal)
            for k in keys]
    res = extend_path(Usd.Stage.Open(str(cubic_shot)), "/Cubic", tmp_path / "ext.usda",
                      keys=keys, continuity=continuity)
    assert res.join == T and res.end == T + 18
    out = Usd.Stage.Open(str(tmp_path / "ext.usda"))
    name = "/Cubic_extended"
    times = np.asarray(UsdGeom.Xformable(out.GetPrimAtPath(name)).GetTimeSamples())
    assert np.array_equal(times, np.arange(1.0, T + 19))  # time codes continue frame by frame
    # the path itself is untouched
    p, v, a, _, w, al, f, df, ddf = states(T_PATH)
    M = world_matrices(out, name, T_PATH)
    assert np.abs(M[:, 3, :3] - p).max() <= 1e-12 * 10
    # the join, measured on the file (a Hermite piece is polynomial: exact fits)
    deg = 3 if continuity == 1 else 5
    c0, (vr, ar), (wr, alr), (dfr, ddfr), f0 = measured(out, name, np.arange(T, T + 11), deg)
    scale = np.ptp(np.concatenate([p, [k.position for k in keys]]), axis=0).max()
    assert np.linalg.norm(c0 - p[-1]) <= 1e-6 * scale
    assert np.linalg.norm(vr - v[-1]) <= 1e-6 * scale
    assert np.linalg.norm(wr - w[-1]) <= 1e-6
    assert abs(dfr - df[-1]) <= 1e-6 * f[-1] and abs(f0 - f[-1]) <= 1e-5
    if continuity == 2:
        assert np.linalg.norm(ar - a[-1]) <= 1e-6 * scale
        assert np.linalg.norm(alr - al[-1]) <= 1e-6
        assert abs(ddfr - ddf[-1]) <= 1e-6 * f[-1]
    else:  # C1 only: the acceleration is free to jump (it does here)
        assert np.linalg.norm(ar - a[-1]) > 1e-4 * scale
    prov = read_provenance(out.GetPrimAtPath(name + "_path"))
    assert prov.method == "extend" and prov.frame_range == (T, T + 18)
    assert json.loads(prov.detail)["continuity"] == continuity


def test_with_camera_joins_at_both_ends(cubic_shot, tmp_path):
    """--with: the other camera's samples follow after a 9-frame C2 join, its own derivatives
    (cubic by construction) met at the far end."""
    res = extend_path(Usd.Stage.Open(str(cubic_shot)), "/Cubic", tmp_path / "w.usda",
                      with_camera="/Other", gap=9.0, continuity=2)
    out = Usd.Stage.Open(str(tmp_path / "w.usda"))
    name = "/Cubic_extended"
    assert res.end == 16 + 9 + 9
    t_o = np.arange(1.0, 11.0)
    po, vo, ao, _, wo, *_ = states(t_o, OTHER_POS)
    M = world_matrices(out, name, t_o + 24.0)  # its samples, shifted to start at 16 + 9
    assert np.abs(M[:, 3, :3] - po).max() <= 1e-12 * 10
    # far end of the join, from the left: fit the join's samples backwards from frame 25
    back = np.arange(25.0, 15.0, -1.0)
    c0, (vr, ar), (wr, _), _, _ = measured(out, name, back, 5)
    assert np.linalg.norm(c0 - po[0]) <= 1e-9
    assert np.linalg.norm(vr - vo[0]) <= 1e-6 * 10
    assert np.linalg.norm(ar - ao[0]) <= 1e-6 * 10
    assert np.linalg.norm(wr - wo[0]) <= 1e-6


def test_bake_shows_no_jump_at_the_join(demo, tmp_path):
    from vdusd.eval.bake import bake

    shot = Usd.Stage.Open(str(demo / "keyposes.usda"))
    look = np.array([0.0, 0.95, 0.0])
    M = world_matrices(shot, "/ShotCamera", [47.0, 48.0])
    c1, c2 = M[0, 3, :3] - look, M[1, 3, :3] - look
    rate = np.arctan2(c1[2], c1[0]) - np.arctan2(c2[2], c2[0])  # radians per frame about -y
    keys = []
    for k, dt in enumerate((12.0, 24.0)):
        Rk = rotation([0, 1, 0], rate * dt)
        pos = look + Rk @ c2 * (1.0 + 0.1 * k)
        keys.append(CameraKey(48.0 + dt, pos, (look - pos) / np.linalg.norm(look - pos), 35.0))

    def steps_across(keys, name):
        extend_path(shot, "/ShotCamera", tmp_path / f"{name}.usda", keys=keys)
        root = Sdf.Layer.CreateAnonymous("composed.usda")
        root.subLayerPaths = [str(tmp_path / f"{name}.usda"), str(demo / "keyposes.usda")]
        stage = Usd.Stage.Open(root)
        bake(stage.GetPrimAtPath("/Character/ViewSpace"),
             stage.GetPrimAtPath("/ShotCamera_extended"), tmp_path / f"{name}_bake.usdc")
        baked = Usd.Stage.Open(str(tmp_path / f"{name}_bake.usdc"))
        attr = baked.GetPrimAtPath("/Character/Body").GetAttribute("points")
        times = attr.GetTimeSamples()
        assert times[0] == 1.0 and times[-1] == keys[-1].time
        P = np.stack([np.asarray(attr.Get(t)) for t in times])
        steps = np.linalg.norm(np.diff(P, axis=0), axis=2).max(axis=1)  # i: frame i+1 -> i+2
        join = times.index(48.0)
        return steps[join - 1:join + 2], np.median(steps)  # 47->48, 48->49, 49->50

    across, median = steps_across(keys, "smooth")
    assert across.max() <= 3.0 * median, (across, median)
    # the same measure sees a path that jumps: a key one frame after the end, behind the figure
    behind = look - 1.2 * c2 * np.array([1.0, -1.0, 1.0])
    jump = [CameraKey(49.0, behind, (look - behind) / np.linalg.norm(look - behind), 35.0),
            CameraKey(60.0, behind * 1.1, (look - behind) / np.linalg.norm(look - behind), 35.0)]
    across_jump, median_jump = steps_across(jump, "jump")
    assert across_jump.max() > 3.0 * median_jump, (across_jump, median_jump)


def test_bad_input(cubic_shot, tmp_path, capsys):
    ws = cubic_shot.parent
    still = ws / "still.usda"
    stage = Usd.Stage.CreateNew(str(still))
    stage.GetRootLayer().subLayerPaths.append("./cubic.usda")
    UsdGeom.Camera.Define(stage, "/Still").AddTranslateOp().Set((0.0, 1.0, 5.0), 3.0)
    stage.GetRootLayer().Save()
    (ws / "early.json").write_text(json.dumps(
        {"keys": [{"time": 10, "position": [0, 1, 5], "lookAt": [0, 1, 0]}]}))
    out = str(tmp_path / "out.usda")
    assert_bad_input(["extend-path", str(still), "--camera", "/Still", "--keys",
                      str(ws / "early.json"), "-o", out], ws, capsys,
                     r"still\.usda.*/Still.*1 time sample.*at least 2")
    assert_bad_input(["extend-path", str(still), "--camera", "/Cubic", "--with", "/Still",
                      "-o", out], ws, capsys, r"/Still.*--with camera has 1 time sample")
    assert_bad_input(["extend-path", str(cubic_shot), "--camera", "/Cubic", "--keys",
                      str(ws / "early.json"), "-o", out], ws, capsys,
                     r"early\.json.*keys\[0\]\.time 10 must be after the path end 16")
    assert not (tmp_path / "out.usda").exists()


def test_inspect_and_guides_show_the_extension(cubic_shot, tmp_path, capsys):
    from vdusd.cli import main
    from vdusd.preview.guides import write_guides

    assert main(["extend-path", str(cubic_shot), "--camera", "/Cubic", "--with", "/Other",
                 "--gap", "6", "-o", str(tmp_path / "ext.usda"), "--quiet"]) == 0
    composed = tmp_path / "composed.usda"
    composed.write_text(f"#usda 1.0\n(\n    subLayers = [@./ext.usda@, @{cubic_shot}@]\n)\n")
    capsys.readouterr()
    assert main(["inspect", str(composed), "--json"]) == 0
    paths = {p["prim"]: p for p in json.loads(capsys.readouterr().out)["cameraPaths"]}
    p = paths["/Cubic_extended_path"]
    assert p["method"] == "extend" and p["frameRange"] == [16.0, 31.0]
    assert p["frames"] == [1.0, 31.0] and p["detail"]["with"] == "/Other"
    assert (tmp_path / p["source"]).resolve() == cubic_shot.resolve()
    out, _ = write_guides(Usd.Stage.Open(str(composed)), tmp_path / "guides.usda")
    gs = Usd.Stage.Open(str(out))
    seg = gs.GetPrimAtPath(
        "/Character/ViewSpace/vdGuides/ProvenancePaths/Cubic_extended_path/NewSegment")
    assert len(UsdGeom.BasisCurves(seg).GetPointsAttr().Get()) == 16  # frames 16..31


def _omega(piece, t, h=1e-5):
    """Spatial angular velocity of the piece's rotation at t, ω = vee(Ṙ Rᵀ), by central
    differences of the rotation matrices themselves."""
    Rm, R0, Rp = piece.rotations(np.array([t - h, t, t + h]))
    W = (Rp - Rm) / (2 * h) @ R0.T
    return np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]]) / 2


@settings(max_examples=30, deadline=None)
@given(data=st.data(), continuity=st.sampled_from([1, 2]))
def test_piece_meets_both_nodes(data, continuity):
    """Invariant: a join reproduces both nodes' position, velocity, rotation and angular
    velocity (and accelerations for C2), whatever the turn between them (below pi)."""
    from vdusd.authoring.paths.splines import Node, Piece

    vec = st.lists(st.floats(-1, 1), min_size=3, max_size=3).map(np.asarray)
    axis = data.draw(vec)
    if np.linalg.norm(axis) < 1e-3:
        axis = np.array([0.0, 1.0, 0.0])
    angle = data.draw(st.floats(0.0, 2.5))
    R0 = rotation(data.draw(vec) + [0, 0, 1e-3], 0.7)
    R1 = rotation(axis, angle) @ R0
    h = data.draw(st.floats(4.0, 20.0))
    n0 = Node(0.0, data.draw(vec), data.draw(vec), data.draw(vec) * 0.1, R0,
              data.draw(vec) * 0.1, data.draw(vec) * 0.01, 35.0, 0.5, 0.01)
    n1 = Node(h, data.draw(vec) * 5, data.draw(vec), data.draw(vec) * 0.1, R1,
              data.draw(vec) * 0.1, data.draw(vec) * 0.01, 50.0, -0.3, 0.02)
    piece = Piece(n0, n1, continuity)
    for n in (n0, n1):
        t = np.array([n.t])
        assert np.abs(piece.positions(t)[0] - n.p).max() <= 1e-9
        assert np.abs(piece.positions(t, 1)[0] - n.v).max() <= 1e-9
        assert np.abs(piece.rotations(t)[0] - n.R).max() <= 1e-9
        assert np.abs(_omega(piece, n.t) - n.w).max() <= 1e-6
        assert abs(piece.focals(t, 1)[0] - n.df) <= 1e-9
        if continuity == 2:
            assert np.abs(piece.positions(t, 2)[0] - n.a).max() <= 1e-9
            e = 1e-3
            alpha = (_omega(piece, n.t + e) - _omega(piece, n.t - e)) / (2 * e)
            assert np.abs(alpha - n.alpha).max() <= 1e-4


def test_into_and_sampling_time_with_another_camera(cubic_shot, tmp_path, capsys):
    """--into adds the extension to a shot's subLayers; the path's vd:samplingTime (here 3·t)
    continues at its last rate over the join, and the appended camera's own sampling times
    (t²/4) keep their course from there."""
    from vdusd.cli import main
    from vdusd.schema import SamplingTimeAPI

    shot = tmp_path / "shot.usda"
    stage = Usd.Stage.CreateNew(str(shot))
    stage.GetRootLayer().subLayerPaths.append(str(cubic_shot))
    t_o = np.arange(1.0, 11.0)
    for name, times, st_of in (("/Cubic", T_PATH, lambda t: 3.0 * t),
                               ("/Other", t_o, lambda t: t * t / 4.0)):
        attr = SamplingTimeAPI.Apply(stage.OverridePrim(name)).CreateSamplingTimeAttr()
        for t in times:
            attr.Set(float(st_of(t)), float(t))
    stage.GetRootLayer().Save()
    capsys.readouterr()
    assert main(["extend-path", str(shot), "--camera", "/Cubic", "--with", "/Other", "--gap",
                 "6", "--into", str(shot), "-o", str(tmp_path / "ext.usda"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["into"] == str(shot)
    assert Sdf.Layer.FindOrOpen(str(shot)).subLayerPaths[0] == "./ext.usda"
    fresh = Usd.Stage.Open(str(shot))
    cam = fresh.GetPrimAtPath("/Cubic_extended")
    assert cam.HasAPI("VdSamplingTimeAPI")
    st_attr = cam.GetAttribute("vd:samplingTime")
    times = np.arange(1.0, 32.0)  # the path 1..16, the join 16..22, /Other shifted to 22..31
    got = np.array([st_attr.Get(float(t)) for t in times])
    want = np.concatenate([3.0 * T_PATH, 48.0 + 3.0 * np.arange(1.0, 6.0),
                           48.0 + 3.0 * 6.0 + (t_o * t_o - 1.0) / 4.0])
    assert np.abs(got - want).max() <= 1e-9, (got, want)
