"""`vdusd transplant` (book Algorithm 4.2): a known path in a Z-up centimetre shot, carried into
a foreign frame (Y up, metres, turned about the up axis, scaled, translated, under an animated
parent) and transplanted back; A', B' and the scale checked against the construction."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import REPO
from hypothesis import given, settings
from hypothesis import strategies as st
from paths_helpers import assert_bad_input, rotation, world_matrices, write_camera
from pxr import Sdf, Usd, UsdGeom

from vdusd.authoring.paths.track import CameraTrack
from vdusd.authoring.paths.transplant import apply_registration, register, transplant
from vdusd.schema.provenance import read_provenance

TIMES = np.arange(1.0, 11.0)
THETA = np.deg2rad(37.0)  # the foreign frame's turn about its up axis
S_F = 0.0131  # source units per character unit (not the metersPerUnit ratio)
A_SRC = np.array([2.0, 0.0, -1.5])
Z_TO_Y = rotation([1, 0, 0], -np.pi / 2)  # a Z-up vector into Y-up axes


@pytest.fixture(scope="module")
def shot(tmp_path_factory):
    from vdusd.demo.shot import build_demo

    root = tmp_path_factory.mktemp("transplant")
    build_demo(root / "z", resolution="small", frames=(1, 4), preview=False, up_axis="Z",
               meters_per_unit=0.01)
    return root / "z" / "keyposes.usda"


def ground_truth_a_prime(shot_file) -> np.ndarray:
    """A' from first principles: every Mesh under /Character in world (the view space frame is
    the identity in the demo), centroid moved down Z to the lowest point."""
    stage = Usd.Stage.Open(str(shot_file))
    vs = UsdGeom.Xformable(stage.GetPrimAtPath("/Character/ViewSpace"))
    assert np.allclose(np.asarray(vs.ComputeLocalToWorldTransform(Usd.TimeCode.Default())),
                       np.eye(4))
    pts = []
    for p in stage.Traverse():
        if p.IsA(UsdGeom.Mesh):
            M = np.asarray(UsdGeom.Xformable(p).ComputeLocalToWorldTransform(
                Usd.TimeCode.Default()))
            P = np.asarray(UsdGeom.Mesh(p).GetPointsAttr().Get(), dtype=np.float64)
            pts.append(P @ M[:3, :3] + M[3, :3])
    P = np.concatenate(pts)
    c = P.mean(axis=0)
    c[2] = P[:, 2].min()
    return c


def known_path(a_prime, above: bool = False):
    """Centres, rotations (with roll) and focal lengths of a known path around the character
    (cm, Z up); `above`: a ring directly over the character, looking straight down."""
    t = TIMES
    if above:
        ang = 2 * np.pi * (t - 1) / len(t)
        C = a_prime + np.stack([40 * np.cos(ang), 40 * np.sin(ang) - 40 * np.sin(ang).mean(),
                                np.full_like(t, 500.0)], axis=1)
        C[:, 0] -= (40 * np.cos(ang)).mean()
        R = np.stack([rotation([0, 0, 1], a) for a in ang])  # camera -z is world -z: down
    else:
        C = a_prime + np.stack([300 * np.cos(0.2 * t), 300 * np.sin(0.2 * t), 150 + 3 * t],
                               axis=1)
        R = np.stack([rotation([0.3, 1.0, 0.2], 0.1 * ti) @ rotation([1, 0, 0], 1.2)
                      for ti in t])
    return C, R, 30.0 + 2.0 * t


def foreign(C, R, a_prime):
    """The path in the source frame: X_src = A_src + S_F · Q (X − A'), Q = R_y(θ) · (Z->Y)."""
    Q = rotation([0, 1, 0], THETA) @ Z_TO_Y
    return A_SRC + S_F * (C - a_prime) @ Q.T, Q @ R


def write_source(path, C, R, f):
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Y")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    offsets = np.stack([0.1 * TIMES, np.zeros_like(TIMES), -0.05 * TIMES], axis=1)
    write_camera(stage, "/Rig/Tracked", TIMES, C, R, f, parent_offsets=offsets)
    stage.GetRootLayer().Save()
    return stage


def read_out(out, name="/TransplantedCamera"):
    stage = Usd.Stage.Open(str(out))  # a fresh stage on the written layer alone
    M = world_matrices(stage, name, TIMES)
    focal = np.array([UsdGeom.Camera(stage.GetPrimAtPath(name)).GetFocalLengthAttr().Get(t)
                      for t in TIMES])
    return stage, M[:, 3, :3], np.transpose(M[:, :3, :3], (0, 2, 1)), focal


def test_transplant_recovers_the_construction(shot, tmp_path):
    a_true = ground_truth_a_prime(shot)
    C, R, f = known_path(a_true)
    Cs, Rs = foreign(C, R, a_true)
    src_file = tmp_path / "tracked.usda"
    src = write_source(src_file, Cs, Rs, f)
    L = 180.0
    res = transplant(src, "/Rig/Tracked", Usd.Stage.Open(str(shot)), tmp_path / "tp.usda",
                     ground_point=A_SRC, known_dimension=(S_F * L, L),
                     rotate_about_up=-np.rad2deg(THETA))
    reg = res.registration
    scale = 1.0 / S_F
    assert abs(reg.scale - scale) <= 1e-9 * scale
    assert np.allclose(reg.A, A_SRC, rtol=0, atol=1e-12)
    assert np.linalg.norm(reg.B - Cs.mean(axis=0)) <= 1e-9 * np.linalg.norm(Cs.mean(axis=0))
    assert np.linalg.norm(reg.A_prime - a_true) <= 1e-9 * np.linalg.norm(a_true) + 1e-9
    assert np.linalg.norm(reg.B_prime - C.mean(axis=0)) <= 1e-9 * np.linalg.norm(C.mean(axis=0))
    stage, Co, Ro, fo = read_out(tmp_path / "tp.usda")
    size = np.ptp(C, axis=0).max()
    assert np.abs(Co - C).max() <= 1e-9 * size
    assert np.abs(Ro - R).max() <= 1e-9  # roll kept
    assert np.allclose(fo, f, rtol=1e-6)  # focal-length animation kept (float attribute)
    assert UsdGeom.GetStageUpAxis(stage) == "Z"
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(0.01)
    cp = stage.GetPrimAtPath("/TransplantedCamera_path")
    assert cp.IsA("VdCameraPath")
    for t in (1.0, 6.0):
        d = np.asarray(cp.GetAttribute("vd:direction").Get(t))
        assert np.allclose(d, -R[int(t) - 1][:, 2], atol=1e-6)
    for prim in (cp, stage.GetPrimAtPath("/TransplantedCamera")):
        prov = read_provenance(prim)
        assert prov.method == "transplant" and prov.frame_range == (1.0, 10.0)
        assert (tmp_path / prov.source).resolve() == src_file.resolve()
        assert json.loads(prov.detail)["camera"] == "/Rig/Tracked"


def test_cli_json_reports_the_registration(shot, tmp_path):
    """The console script without the animator's turn: B' = A' + s·Rz(θ)(B̄ − A') by
    construction, an offset moves it; --json reports A, B, A', B', scale and the transform."""
    a_true = ground_truth_a_prime(shot)
    C, R, f = known_path(a_true)
    Cs, Rs = foreign(C, R, a_true)
    write_source(tmp_path / "tracked.usda", Cs, Rs, f)
    offset = np.array([10.0, -20.0, 5.0])
    proc = subprocess.run(
        [sys.executable, "-m", "vdusd.cli", "transplant", str(tmp_path / "tracked.usda"),
         "--camera", "/Rig/Tracked", "--onto", str(shot), "--ground-point",
         ",".join(map(str, A_SRC)), "--known-dimension", f"{S_F * 100}=100", "--offset",
         ",".join(map(str, offset)), "-o", str(tmp_path / "tp.usda"), "--json"],
        capture_output=True, text=True, env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin"},
        check=False)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    Rz = rotation([0, 0, 1], THETA)
    b_expect = a_true + Rz @ (C.mean(axis=0) - a_true) + offset
    assert np.allclose(doc["A"], A_SRC) and np.allclose(doc["B"], Cs.mean(axis=0), rtol=1e-12)
    assert np.linalg.norm(np.subtract(doc["A'"], a_true)) <= 1e-9 * np.linalg.norm(a_true)
    assert np.linalg.norm(np.subtract(doc["B'"], b_expect)) <= 1e-9 * np.linalg.norm(b_expect)
    assert doc["scale"] == pytest.approx(1 / S_F, rel=1e-9)
    M = np.asarray(doc["transform"])
    assert np.allclose(np.append(Cs[3], 1.0) @ M,
                       np.append(a_true + Rz @ (C[3] - a_true) + offset, 1.0), atol=1e-7)
    _, Co, _, _ = read_out(tmp_path / "tp.usda")
    assert np.abs(Co - (a_true + (C - a_true) @ Rz.T + offset)).max() <= 1e-9 * 600


def test_camera_directly_above_the_character(shot, tmp_path):
    """Degenerate for a registration built on the horizontal part of AB: here it just works,
    B' lands straight above A' and the cameras look straight down."""
    a_true = ground_truth_a_prime(shot)
    C, R, f = known_path(a_true, above=True)
    Cs, Rs = foreign(C, R, a_true)
    src = write_source(tmp_path / "above.usda", Cs, Rs, f)
    res = transplant(src, "/Rig/Tracked", Usd.Stage.Open(str(shot)), tmp_path / "tp.usda",
                     ground_point=A_SRC, known_dimension=(S_F, 1.0))
    reg = res.registration
    assert np.linalg.norm((reg.B_prime - reg.A_prime)[:2]) <= 1e-9 * 500
    assert (reg.B_prime - reg.A_prime)[2] == pytest.approx(500.0, rel=1e-9)
    stage, _, Ro, _ = read_out(tmp_path / "tp.usda")
    assert np.allclose(-Ro[:, :, 2], [0, 0, -1], atol=1e-9)
    d = stage.GetPrimAtPath("/TransplantedCamera_path").GetAttribute("vd:direction").Get(3)
    assert np.allclose(d, (0, 0, -1), atol=1e-6)


@settings(max_examples=25, deadline=None)
@given(theta=st.floats(-3.1, 3.1), s=st.floats(0.01, 100.0),
       a=st.tuples(*[st.floats(-50, 50)] * 3), ap=st.tuples(*[st.floats(-50, 50)] * 3))
def test_register_inverts_any_similarity_about_up(theta, s, a, ap):
    """Invariant: a path carried by any scale, turn about up and translation is put back by the
    registration with the inverse turn (positions exactly, rotations exactly)."""
    a, ap = np.asarray(a), np.asarray(ap)
    up = np.array([0.0, 1.0, 0.0])
    t = np.arange(5.0)
    C = ap + np.stack([3 * np.cos(t), 0.5 + t, 3 * np.sin(t)], axis=1)
    R = np.stack([rotation([0.2, 1, 0.4], 0.3 * x) for x in t])
    Q = rotation(up, theta)
    track = CameraTrack("/c", t, Q @ R, a + s * (C - ap) @ Q.T, np.full(5, 35.0),
                        np.full(5, 36.0), np.full(5, 24.0))
    reg = register(track, A=a, scale=1 / s, A_prime=ap, base_rotation=np.eye(3), up=up,
                   rotate_about_up=-np.rad2deg(theta))
    back = apply_registration(track, reg)
    assert np.abs(back.centers - C).max() <= 1e-9 * max(1.0, np.abs(C).max())
    assert np.abs(back.rotations - R).max() <= 1e-9


def test_bad_input(shot, tmp_path, capsys):
    ws = tmp_path
    stage = Usd.Stage.CreateNew(str(ws / "still.usda"))
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.AddTranslateOp().Set((0.0, 1.0, 5.0), 1.0)  # a single time sample
    stage.GetRootLayer().Save()
    a_true = ground_truth_a_prime(shot)
    C, R, f = known_path(a_true)
    write_source(ws / "tracked.usda", *foreign(C, R, a_true), f)
    plain = Usd.Stage.CreateNew(str(ws / "noviewspace.usda"))
    UsdGeom.Xform.Define(plain, "/World")
    plain.GetRootLayer().Save()
    base = ["transplant", str(ws / "tracked.usda"), "--camera", "/Rig/Tracked", "--onto",
            str(shot), "--ground-point", "0,0,0", "-o", str(ws / "out.usda")]
    assert_bad_input(["transplant", str(ws / "still.usda"), "--camera", "/Cam", "--onto",
                      str(shot), "--ground-point", "0,0,0", "-o", str(ws / "out.usda")],
                     ws, capsys, r"still\.usda.*/Cam.*1 time sample.*at least 2")
    assert_bad_input([*base, "--known-dimension", "0=180"], ws, capsys, r"0=180.*> 0")
    assert_bad_input([*base, "--known-dimension", "1.8=-180"], ws, capsys, r"-180.*> 0")
    assert_bad_input([*base, "--known-points", "0,0,0", "0,1,0", "--known-length", "0"], ws,
                     capsys, r"--known-length 0 must be > 0")
    bad = [*base[:4], "--onto", str(ws / "noviewspace.usda"), *base[6:]]
    assert_bad_input(bad, ws, capsys, r"noviewspace\.usda.*no VdViewSpace")
    assert not Sdf.Layer.Find(str(ws / "out.usda"))


def test_inspect_and_guides_show_the_transplant(shot, tmp_path, capsys):
    """inspect lists the transplanted camera and path with their source and frames; the guides
    draw the transplanted path and the source path as Algorithm 4.2 alone places it (here the
    construction without its turn), with A'."""
    from vdusd.cli import main
    from vdusd.preview.guides import write_guides

    a_true = ground_truth_a_prime(shot)
    C, R, f = known_path(a_true)
    write_source(tmp_path / "tracked.usda", *foreign(C, R, a_true), f)
    offset = np.array([0.0, 30.0, 0.0])
    transplant(Usd.Stage.Open(str(tmp_path / "tracked.usda")), "/Rig/Tracked",
               Usd.Stage.Open(str(shot)), tmp_path / "tp.usda", ground_point=A_SRC,
               known_dimension=(S_F, 1.0), rotate_about_up=15.0, offset=offset)
    composed = tmp_path / "composed.usda"
    composed.write_text(f"#usda 1.0\n(\n    subLayers = [@./tp.usda@, @{shot}@]\n)\n")
    capsys.readouterr()
    assert main(["inspect", str(composed), "--json"]) == 0
    paths = {p["prim"]: p for p in json.loads(capsys.readouterr().out)["cameraPaths"]}
    assert set(paths) == {"/TransplantedCamera", "/TransplantedCamera_path"}
    for p in paths.values():
        assert p["method"] == "transplant" and p["source"] == "./tracked.usda"
        assert p["frameRange"] == [1.0, 10.0] and p["frames"] == [1.0, 10.0]
        assert p["detail"]["camera"] == "/Rig/Tracked"
    out, _ = write_guides(Usd.Stage.Open(str(composed)), tmp_path / "guides.usda")
    g = Usd.Stage.Open(str(out))
    root = "/Character/ViewSpace/vdGuides/ProvenancePaths/TransplantedCamera_path"
    src = np.asarray(UsdGeom.BasisCurves(g.GetPrimAtPath(root + "/SourcePath"))
                     .GetPointsAttr().Get(), dtype=np.float64)
    auto = a_true + (C - a_true) @ rotation([0, 0, 1], THETA).T
    assert np.abs(src - auto).max() <= 1e-4 * 600  # float32 points
    new = np.asarray(UsdGeom.BasisCurves(g.GetPrimAtPath(root + "/Path")).GetPointsAttr().Get())
    turned = a_true + (C - a_true) @ rotation([0, 0, 1], THETA + np.deg2rad(15)).T + offset
    assert np.abs(new - turned).max() <= 1e-4 * 600
    a_sphere = UsdGeom.Xformable(g.GetPrimAtPath(root + "/A_prime"))
    assert np.allclose(a_sphere.GetOrderedXformOps()[0].Get(), a_true, atol=1e-6)


def test_ground_points_file_and_known_points(shot, tmp_path, capsys):
    """A from the mean of tracked ground points (a JSON file, as a camera track's background
    points); the scale from two points and their true distance."""
    from vdusd.cli import main

    a_true = ground_truth_a_prime(shot)
    C, R, f = known_path(a_true)
    write_source(tmp_path / "tracked.usda", *foreign(C, R, a_true), f)
    rng = np.random.default_rng(5)
    offsets = rng.normal(size=(12, 3)) * [1.0, 0.0, 1.0]
    pts = A_SRC + offsets - offsets.mean(axis=0)  # mean exactly A_SRC
    (tmp_path / "ground.json").write_text(json.dumps(
        {"points": [{"world": p.tolist()} for p in pts]}))
    p1, p2 = np.array([0.0, 0.0, 0.0]), np.array([0.3, 0.4, 0.0])  # 0.5 source units apart
    capsys.readouterr()
    assert main(["transplant", str(tmp_path / "tracked.usda"), "--camera", "/Rig/Tracked",
                 "--onto", str(shot), "--ground-points", str(tmp_path / "ground.json"),
                 "--known-points", ",".join(map(str, p1)), ",".join(map(str, p2)),
                 "--known-length", str(0.5 / S_F), "--rotate-about-up",
                 str(-np.rad2deg(THETA)), "-o", str(tmp_path / "tp.usda"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert np.allclose(doc["A"], A_SRC, atol=1e-12)
    assert doc["scale"] == pytest.approx(1 / S_F, rel=1e-9)
    assert doc["scaleFrom"] == "known points"
    _, Co, _, _ = read_out(tmp_path / "tp.usda")
    assert np.abs(Co - C).max() <= 1e-9 * 600


def test_bake_along_the_transplanted_camera_and_its_path(shot, tmp_path):
    """The animation follows the transplanted path: baking along the Camera and along its
    VdCameraPath gives the same blend weights at every frame."""
    from vdusd.eval.bake import bake

    a_true = ground_truth_a_prime(shot)
    C, R, f = known_path(a_true)
    src = write_source(tmp_path / "tracked.usda", *foreign(C, R, a_true), f)
    transplant(src, "/Rig/Tracked", Usd.Stage.Open(str(shot)), tmp_path / "tp.usda",
               ground_point=A_SRC, known_dimension=(S_F, 1.0))
    root = Sdf.Layer.CreateAnonymous("composed.usda")
    root.subLayerPaths = [str(tmp_path / "tp.usda"), str(shot)]
    stage = Usd.Stage.Open(root)
    vs = stage.GetPrimAtPath("/Character/ViewSpace")
    a = bake(vs, stage.GetPrimAtPath("/TransplantedCamera"), tmp_path / "a.usdc")
    b = bake(vs, stage.GetPrimAtPath("/TransplantedCamera_path"), tmp_path / "b.usdc")
    assert list(a.frames) == list(TIMES) == list(b.frames)
    assert np.abs(a.pose_weights - b.pose_weights).max() <= 1e-6
    assert np.ptp(a.pose_weights, axis=0).max() > 0.1  # the path moves through the view space


def test_into_adds_the_transplant_to_the_shot(shot, tmp_path, capsys):
    """--into SHOT.usda: the layer goes into the shot's subLayers (strongest here, the demo's
    keyposes.usda has no bake) and the shot gets the path's time range when it has none."""
    import shutil

    from vdusd.cli import main

    folder = tmp_path / "z"
    shutil.copytree(shot.parent, folder)
    target = folder / "keyposes.usda"
    a_true = ground_truth_a_prime(target)
    C, R, f = known_path(a_true)
    write_source(tmp_path / "tracked.usda", *foreign(C, R, a_true), f)
    held = Sdf.Layer.FindOrOpen(str(target))
    before = list(held.subLayerPaths)
    del held
    capsys.readouterr()
    assert main(["transplant", str(tmp_path / "tracked.usda"), "--camera", "/Rig/Tracked",
                 "--onto", str(target), "--ground-point", ",".join(map(str, A_SRC)),
                 "--known-dimension", f"{S_F}=1", "--into", str(target),
                 "-o", str(folder / "tp.usda"), "--quiet"]) == 0
    layer = Sdf.Layer.FindOrOpen(str(target))
    assert list(layer.subLayerPaths) == ["./tp.usda", *before]
    fresh = Usd.Stage.Open(str(target))
    M = world_matrices(fresh, "/TransplantedCamera", TIMES)
    assert np.abs(M[:, 3, :3] - (a_true + (C - a_true) @ rotation([0, 0, 1], THETA).T)).max() \
        <= 1e-9 * 600
