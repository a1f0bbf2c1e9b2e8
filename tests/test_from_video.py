"""`vdusd from-video` on ground truth built here (book §4.3–4.5, issue 14 part 3).

A known figure takes three known key poses in turn while a known camera moves along a path; the
joints' pixels through that camera are the "tracked" 2D skeleton (TRACK.json) and the camera,
written in its own units (half the shot's), is the "tracked" camera. from-video must give key
views whose cameras are the true ones, poses whose joints are the true joints, and a shot whose
bake along the tracked camera shows each key pose exactly at its own frame (§4.5)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, look_at_pinhole
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel

from vdusd.authoring.posing.skeleton import pose_points
from vdusd.authoring.shot_init import init_shot
from vdusd.camera import CameraMatrix
from vdusd.demo.figure import build_figure, demo_key_poses, write_figure
from vdusd.schema.provenance import read_provenance

W, H = 640, 480
FOCAL_MM, APERTURE_MM = 30.0, 36.0
F_PX = FOCAL_MM / APERTURE_MM * W
S = 2.0  # shot units per camera unit
FRAMES = range(1, 10)
POSE_OF = {f: ("front", "left", "right")[(f - 1) // 3] for f in FRAMES}
KEYS = (2, 5, 8)


def _cli(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, "-m", "vdusd.cli", *args], capture_output=True,
                          text=True, cwd=REPO, env=dict(os.environ), timeout=600, check=False)
    if check:
        assert proc.returncode == 0, (args[0], proc.stderr)
    return proc


def _path(f: int) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth camera centre and target (shot units) at frame f: an arc of 80 degrees
    around the figure at 4 units, rising, with a look-at point that drifts (a general view
    space, §4.3.3)."""
    a = np.radians(10.0 * (f - 1))
    centre = np.array([4.0 * np.sin(a), 1.2 + 0.05 * f, 4.0 * np.cos(a)])
    target = np.array([0.02 * f, 0.95, -0.01 * f])
    return centre, target


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("video")
    fig = build_figure("small")
    sk = fig.skeleton
    char = Usd.Stage.CreateNew(str(tmp / "character.usda"))
    write_figure(char, fig)  # no joint limits: the demo's key poses are not IK-limited
    char.Save()
    init_shot(tmp / "character.usda", tmp / "shot")
    poses = demo_key_poses(sk)
    # posing moves no root (Algorithm 3.1 rotates joints): the "right" pose with its root at rest
    poses["right"] = poses["right"].copy()
    poses["right"][0] = sk.rest_local[0]
    # the tracked camera, in camera units (shot / S), one time sample per frame
    cam_stage = Usd.Stage.CreateNew(str(tmp / "camera.usda"))
    UsdGeom.SetStageMetersPerUnit(cam_stage, 1.0)
    cam = UsdGeom.Camera.Define(cam_stage, "/Track/Cam")
    op = cam.AddTransformOp()
    cam.CreateFocalLengthAttr(FOCAL_MM)
    cam.CreateHorizontalApertureAttr(APERTURE_MM)
    cam.CreateVerticalApertureAttr(APERTURE_MM * H / W)
    truth, frames = {}, []
    leaf = {j.split("/")[-1]: j for j in sk.joints}
    for f in FRAMES:
        centre, target = _path(f)
        c, t = centre / S, target / S
        fwd = (t - c) / np.linalg.norm(t - c)
        right = np.cross(fwd, [0.0, 1.0, 0.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, fwd)
        m = np.eye(4)
        m[0, :3], m[1, :3], m[2, :3], m[3, :3] = right, up, -fwd, c
        op.Set(Gf.Matrix4d(m.tolist()), f)
        P = look_at_pinhole(centre, target, [0.0, 1.0, 0.0], F_PX, W, H)
        joints = sk.joint_positions(poses[POSE_OF[f]])
        h = np.c_[joints, np.ones(len(joints))] @ P.T
        px = h[:, :2] / h[:, 2:]
        truth[f] = (P, joints)
        frames.append({"frame": f, "contours": {}, "residual_px": {},
                       "joints": {name: px[sk.joints.index(j)].tolist()
                                  for name, j in leaf.items()} | {"Prop": [1.0, 2.0]}})
    cam_stage.Save()
    (tmp / "track.json").write_text(json.dumps({"image": {"width": W, "height": H},
                                                "frames": frames}))
    (tmp / "map.json").write_text(json.dumps({"map": {n: j for n, j in leaf.items()}}))
    out = tmp / "video"
    proc = _cli("from-video", "--stage", str(tmp / "shot" / "shot.usda"), "--camera",
                str(tmp / "camera.usda"), "--track", str(tmp / "track.json"), "--key-frames",
                ",".join(map(str, KEYS)), "--map", str(tmp / "map.json"), "--scale", str(S),
                "-o", str(out), "--json")
    summary = json.loads(proc.stdout)
    return {"tmp": tmp, "out": out, "fig": fig, "truth": truth, "poses": poses,
            "summary": summary}


def test_key_views_are_the_tracked_cameras(world) -> None:
    summary, truth = world["summary"], world["truth"]
    assert [k["frame"] for k in summary["key_frames"]] == list(KEYS)
    assert summary["scale"] == pytest.approx(S)
    stage = Usd.Stage.Open(str(world["out"] / "shot.usda"))
    look_ats = []
    for k in summary["key_frames"]:
        P_true, _ = truth[k["frame"]]
        kv = stage.GetPrimAtPath(k["key_view"])
        assert kv.GetTypeName() == "VdKeyView"
        P = np.array(kv.GetAttribute("vd:cameraMatrix").Get(), dtype=np.float64).reshape(3, 4)
        assert CameraMatrix(P).relative_difference(P_true) < 1e-6
        # the key camera (a UsdGeomCamera) shows the same picture
        Pc = CameraMatrix.from_usd(stage.GetPrimAtPath(k["camera"]), image_size=(W, H))
        assert Pc.relative_difference(P_true) < 1e-5
        # eq. 3.12-3.13: unit direction towards the look-at, which lies on the principal ray
        centre, _ = _path(k["frame"])
        v = np.array(kv.GetAttribute("vd:direction").Get(), dtype=np.float64)
        la = np.array(kv.GetAttribute("vd:lookAt").Get(), dtype=np.float64)
        np.testing.assert_allclose(v, (la - centre) / np.linalg.norm(la - centre), atol=1e-5)
        assert k["distance"] == pytest.approx(np.linalg.norm(la - centre), rel=1e-5)
        look_ats.append(la)
        prov = read_provenance(kv)
        assert prov.method == "video" and prov.frame_range == (k["frame"], k["frame"])
        assert prov.source.endswith("camera.usda")
        sample = read_provenance(stage.GetPrimAtPath(k["sample"]))
        assert sample.method == "video" and sample.source.endswith("track.json")
    # a general view space: every key view has a look-at point of its own
    assert min(np.linalg.norm(look_ats[i] - look_ats[j]) for i in range(3)
               for j in range(i)) > 1e-3


def test_poses_match_the_ground_truth_joints(world) -> None:
    stage = Usd.Stage.Open(str(world["out"] / "shot.usda"))
    sk = world["fig"].skeleton
    for k in world["summary"]["key_frames"]:
        assert k["targets"] == len(sk.joints) and k["rms_px"] < 1.0
        anim = UsdSkel.Animation(stage.GetPrimAtPath(f"/Character/VdPoses/{k['variant']}"))
        query = UsdSkel.Cache().GetAnimQuery(anim)
        local = np.array([np.array(m) for m in query.ComputeJointLocalTransforms(
            Usd.TimeCode.Default())])
        order = [str(j) for j in anim.GetJointsAttr().Get()]
        world_m = {}
        for j in sk.joints:  # parents come first in the joint order
            m = local[order.index(j)]
            parent = j.rsplit("/", 1)[0] if "/" in j else None
            world_m[j] = m if parent is None else m @ world_m[parent]
        got = np.array([world_m[j][3, :3] for j in sk.joints])
        _, joints = world["truth"][k["frame"]]
        err = np.linalg.norm(got - joints, axis=1)
        height = world["fig"].height
        # every joint lies on the true camera ray through its true position ...
        centre, _ = _path(k["frame"])
        rays = (joints - centre) / np.linalg.norm(joints - centre, axis=1)[:, None]
        off_ray = np.linalg.norm(np.cross(got - centre, rays), axis=1)
        assert off_ray.max() < 2e-3 * height, (k["frame"], off_ray.max())
        # ... and is the true joint or, where one view cannot tell, the other point of that
        # ray at the bone's length from its (recovered) parent: the depth flip of single-view
        # posing (Algorithm 3.1 poses from one camera)
        lengths = sk.bone_lengths()
        flips = 0
        for j, name in enumerate(sk.joints):
            p = sk.parents[j]
            if p < 0 or err[j] < 1e-3 * height:
                continue
            # points centre + t·ray at distance L from got[p]: t² − 2t(ray·q) + |q|² − L² = 0
            q = got[p] - centre
            b = rays[j] @ q
            disc = b * b - (q @ q - lengths[j] ** 2)
            assert disc > -1e-9, name
            cands = [centre + (b + sg * np.sqrt(max(disc, 0.0))) * rays[j] for sg in (1, -1)]
            assert min(np.linalg.norm(got[j] - c) for c in cands) < 2e-3 * height, name
            flips += 1
        assert np.median(err) < 1e-4 * height, (k["frame"], np.median(err))
        assert flips < len(sk.joints) // 2, (k["frame"], flips)


def test_bake_along_the_tracked_camera_reproduces_each_key_pose(world) -> None:
    out = world["out"]
    summary = world["summary"]
    bake = out / "bake.usdc"
    _cli("bake", str(out / "shot.usda"), "--camera", summary["camera_prim"], "--frames",
         "1:9", "-o", str(bake), "--quiet")
    layer = Sdf.Layer.FindOrOpen(str(bake))
    stage = Usd.Stage.Open(str(out / "shot.usda"))
    body = stage.GetPrimAtPath("/Character/Body")
    vset = body.GetVariantSets().GetVariantSet("vdPose")
    fig = world["fig"]
    for k in summary["key_frames"]:
        baked = np.asarray(layer.QueryTimeSample(Sdf.Path("/Character/Body.points"),
                                                 float(k["frame"])))
        with Usd.EditContext(stage, stage.GetSessionLayer()):
            vset.SetVariantSelection(k["variant"])
        posed = np.asarray(body.GetAttribute("points").Get(Usd.TimeCode.Default()))
        np.testing.assert_allclose(baked, posed, atol=1e-5)
        # the key pose is a pose of its own (not the rest pose)
        rest = pose_points(fig.skeleton, fig.points, fig.joint_indices, fig.joint_weights,
                           fig.skeleton.rest_local[None])[0]
        assert np.abs(posed - rest).max() > 0.05 * fig.height
    # between key frames the bake blends: frame 3 is not frame 2's pose
    b2 = np.asarray(layer.QueryTimeSample(Sdf.Path("/Character/Body.points"), 2.0))
    b3 = np.asarray(layer.QueryTimeSample(Sdf.Path("/Character/Body.points"), 3.0))
    assert np.abs(b3 - b2).max() > 1e-4


def test_auto_key_frames_follow_pose_changes(world) -> None:
    tmp = world["tmp"]
    out = tmp / "auto"
    proc = _cli("from-video", "--stage", str(tmp / "shot" / "shot.usda"), "--camera",
                str(tmp / "camera.usda"), "--track", str(tmp / "track.json"),
                "--auto-key-frames", "3", "--map", str(tmp / "map.json"),
                "--known-distance", f"1:9={np.linalg.norm(_path(9)[0] - _path(1)[0])}",
                "-o", str(out), "--json")
    summary = json.loads(proc.stdout)
    assert summary["proposed"] and summary["scale"] == pytest.approx(S, rel=1e-6)
    frames = [k["frame"] for k in summary["key_frames"]]
    # one key frame in each stretch of constant pose
    assert sorted({POSE_OF[f] for f in frames}) == ["front", "left", "right"], frames


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


@pytest.mark.parametrize("case, extra, expect", [
    ("key-frame-outside", ["--key-frames", "2,40"], r"key frame 40 is not in the track"),
    ("unknown-joint", ["--key-frames", "2", "--map", "{tmp}/badmap.json"],
     r"badmap\.json.*map\.Tail: no joint 'Tail'"),
    ("malformed-track", ["--key-frames", "2", "--track", "{tmp}/badtrack.json"],
     r"badtrack\.json.*frames\[0\]\.joints\.Head"),
    ("not-json", ["--key-frames", "2", "--track", "{tmp}/notjson.json"], r"notjson\.json"),
    ("scale-zero", ["--key-frames", "2", "--scale", "0"], r"--scale"),
])
def test_bad_input(world, case, extra, expect) -> None:
    tmp = world["tmp"]
    (tmp / "badmap.json").write_text(json.dumps({"map": {"Head": "Head", "Tail": "Tail"}}))
    (tmp / "badtrack.json").write_text(json.dumps(
        {"image": {"width": W, "height": H},
         "frames": [{"frame": 1, "joints": {"Head": [1.0, "x"]}}]}))
    (tmp / "notjson.json").write_text("{\"image\": ")
    out = tmp / f"bad-{case}"
    args = ["from-video", "--stage", str(tmp / "shot" / "shot.usda"), "--camera",
            str(tmp / "camera.usda"), "--track", str(tmp / "track.json"), "-o", str(out)]
    extra = [e.format(tmp=tmp) for e in extra]
    if "--track" in extra:
        i = args.index("--track")
        del args[i:i + 2]
    if "--map" not in extra:
        args += ["--map", str(tmp / "map.json")]
    before = _snapshot(tmp)
    proc = _cli(*args, *extra, check=False)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert re.search(expect, lines[0]), lines[0]
    assert _snapshot(tmp) == before  # inputs byte-identical, nothing new written
    assert not out.exists()
