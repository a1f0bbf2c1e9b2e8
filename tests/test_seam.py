"""`vdusd seam` (book 3.6.3): a keyframed run-up (time-sampled points, or a SkelAnimation)
handing over to the view-dependent orbit of the demo; the seam's steps, its exact ends and the
untouched parts checked on the composed shot against the parts' own values."""

from __future__ import annotations

import json

import numpy as np
import pytest
from paths_helpers import assert_bad_input, rotation, world_matrices, write_camera
from pxr import Sdf, Usd, UsdGeom, UsdSkel, Vt

from vdusd.authoring.paths.seam import seam
from vdusd.schema.provenance import read_provenance

RUN_UP = np.arange(1.0, 31.0)  # the keyframed part: frames 1..30; the orbit: 1..48
AT, LENGTH = 20.0, 8.0


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    from vdusd.demo.shot import build_demo

    root = tmp_path_factory.mktemp("seam")
    build_demo(root / "d", resolution="small", frames=(1, 48), preview=False)
    return root / "d"


def run_up_camera(stage):
    """Hugo's run-up camera: near the orbit, offset, its own path."""
    M = world_matrices(stage, "/ShotCamera", RUN_UP)
    write_camera(stage, "/RunUpCamera", RUN_UP, M[:, 3, :3] + [0.3, 0.2, 0.0],
                 np.transpose(M[:, :3, :3], (0, 2, 1)))


@pytest.fixture(scope="module")
def points_shot(demo):
    """keyposes.usda + the run-up: camera and time-sampled points (a bob of the whole body)."""
    stage = Usd.Stage.CreateNew(str(demo / "hugo_points.usda"))
    stage.GetRootLayer().subLayerPaths.append("./keyposes.usda")
    run_up_camera(stage)
    body = UsdGeom.Mesh(stage.GetPrimAtPath("/Character/Body"))
    rest = np.asarray(body.GetPointsAttr().Get())
    for t in RUN_UP:
        body.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(
            (rest + [0.0, 0.15 * np.sin(t / 3), 0.05 * np.cos(t / 2)]).astype(np.float32)), t)
    stage.GetRootLayer().Save()
    return demo / "hugo_points.usda"


@pytest.fixture(scope="module")
def skel_shot(demo):
    """keyposes.usda + the run-up: camera and a SkelAnimation swinging both legs and arms."""
    from vdusd.authoring.posing.skeleton import read_skeleton, write_skel_animation

    stage = Usd.Stage.CreateNew(str(demo / "hugo_skel.usda"))
    stage.GetRootLayer().subLayerPaths.append("./keyposes.usda")
    run_up_camera(stage)
    sk = read_skeleton(stage, "/Character/Skel")
    local = np.repeat(np.asarray(sk.rest_local)[None], len(RUN_UP), axis=0)
    for name, sign in (("LeftUpperLeg", 1), ("RightUpperLeg", -1), ("LeftUpperArm", -1),
                       ("RightUpperArm", 1)):
        j = next(k for k, n in enumerate(sk.joints) if n.endswith(name))
        for i, t in enumerate(RUN_UP):
            Rr = np.eye(4)
            Rr[:3, :3] = rotation([1, 0, 0], sign * 0.6 * np.sin(t / 2.5)).T
            local[i, j] = Rr @ local[i, j]
    write_skel_animation(stage, "/Character/RunUp", sk, local, list(RUN_UP),
                         bind_to="/Character/Skel")
    stage.GetRootLayer().Save()
    return demo / "hugo_skel.usda"


def composed(seam_file, shot_file):
    root = Sdf.Layer.CreateAnonymous("composed.usda")
    root.subLayerPaths = [str(seam_file), str(shot_file)]
    return Usd.Stage.Open(root), root


def points_at(stage, times):
    attr = stage.GetPrimAtPath("/Character/Body").GetAttribute("points")
    return np.stack([np.asarray(attr.Get(float(t)), dtype=np.float64) for t in times])


def normals_at(stage, times):
    attr = stage.GetPrimAtPath("/Character/Body").GetAttribute("normals")
    return np.stack([np.asarray(attr.Get(float(t)), dtype=np.float64) for t in times])


def reference_vd(demo, tmp_path, frames, normals: bool = False):
    """The view-dependent bake along the orbit camera alone (the part's own values)."""
    from vdusd.eval.bake import bake

    shot = Usd.Stage.Open(str(demo / "keyposes.usda"))
    bake(shot.GetPrimAtPath("/Character/ViewSpace"), shot.GetPrimAtPath("/ShotCamera"),
         tmp_path / "ref.usdc", frames=[float(f) for f in frames])
    ref = Usd.Stage.Open(str(tmp_path / "ref.usdc"))
    return (points_at(ref, frames), normals_at(ref, frames)) if normals else \
        points_at(ref, frames)


def reference_skinned(shot_file, times):
    """UsdSkel's own skinning of the run-up (not vdusd's code)."""
    stage = Usd.Stage.Open(str(shot_file))
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(stage.GetPrimAtPath("/Character")), Usd.PrimDefaultPredicate)
    body = stage.GetPrimAtPath("/Character/Body")
    skin = cache.GetSkinningQuery(body)
    skel = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath("/Character/Skel")))
    rest = UsdGeom.Mesh(body).GetPointsAttr().Get()
    out = []
    for t in times:
        pts = Vt.Vec3fArray(rest)
        assert skin.ComputeSkinnedPoints(skel.ComputeSkinningTransforms(float(t)), pts,
                                         float(t))
        out.append(np.asarray(pts, dtype=np.float64))
    return np.stack(out)


def check_steps(values, times, lo, hi, rms: bool):
    """Per-frame steps inside the seam within 3x those just outside it and 3x the shot's
    median step."""
    d = np.diff(values, axis=0)
    step = np.sqrt((d**2).sum(axis=-1).mean(axis=-1)) if rms else np.linalg.norm(d, axis=-1)
    t = np.asarray(times[:-1])  # step k goes from times[k] to times[k + 1]
    inside = step[(t >= lo) & (t < hi)]
    near = step[((t >= lo - 3) & (t < lo)) | ((t >= hi) & (t < hi + 3))]
    assert inside.max() <= 3.0 * near.max(), (inside, near)
    assert inside.max() <= 3.0 * np.median(step), (inside, np.median(step))


@pytest.mark.parametrize("kind", ["points", "skel"])
def test_seam_hands_over(demo, points_shot, skel_shot, tmp_path, kind):
    shot_file = points_shot if kind == "points" else skel_shot
    res = seam(Usd.Stage.Open(str(shot_file)), "/ShotCamera", "/RunUpCamera", AT, LENGTH,
               tmp_path / "seam.usda")
    assert res.first == "keyframed" and res.keyframed_range == (1.0, 30.0)
    assert res.bake_range == (AT, 48.0)  # the bake covers its own part only
    stage, _root = composed(tmp_path / "seam.usda", shot_file)
    times = np.arange(1.0, 49.0)
    P = points_at(stage, times)
    kf_frames = np.arange(1.0, AT + 1)
    vd_frames = np.arange(AT + LENGTH, 49.0)
    # keyframed part untouched (its seam end included)
    kf = points_at(Usd.Stage.Open(str(shot_file)), kf_frames) if kind == "points" \
        else reference_skinned(shot_file, kf_frames)
    tol = 0.0 if kind == "points" else 1e-5
    assert np.abs(P[:len(kf_frames)] - kf).max() <= tol
    # view-dependent part untouched: the orbit's own bake (its seam end included)
    vd, vd_n = reference_vd(demo, tmp_path, vd_frames, normals=True)
    assert np.abs(P[int(AT + LENGTH) - 1:] - vd).max() <= 1e-6
    # normals: the keyframed animation's (UsdSkel-skinned for the SkelAnimation), the bake's,
    # unit length across the seam
    N = normals_at(stage, times)
    assert np.abs(N[int(AT + LENGTH) - 1:] - vd_n).max() <= 1e-6
    if kind == "points":
        assert np.array_equal(N[:len(kf_frames)],
                              normals_at(Usd.Stage.Open(str(shot_file)), kf_frames))
    assert np.allclose(np.linalg.norm(N, axis=2), 1.0, atol=1e-5)
    assert stage.GetPrimAtPath("/Character/Body").GetAttribute("normals").GetNumTimeSamples() \
        == 48
    # the seam: steps of the points (RMS) and of the camera stay in line
    check_steps(P, times, AT, AT + LENGTH, rms=True)
    C = world_matrices(stage, "/SeamCamera", times)[:, 3, :3]
    check_steps(C[:, None, :], times, AT, AT + LENGTH, rms=False)
    # the camera: the run-up's before the seam, the orbit's after it
    run_up = world_matrices(stage, "/RunUpCamera", kf_frames)
    orbit = world_matrices(stage, "/ShotCamera", vd_frames)
    assert np.abs(world_matrices(stage, "/SeamCamera", kf_frames) - run_up).max() <= 1e-9
    assert np.abs(world_matrices(stage, "/SeamCamera", vd_frames) - orbit).max() <= 1e-9
    # C1 at both ends: one-sided velocities of the written camera meet (per-frame samples:
    # the gap shrinks with the step; here against the speed)
    speed = np.median(np.linalg.norm(np.diff(C, axis=0), axis=1))
    for k in (int(AT) - 1, int(AT + LENGTH) - 1):
        left, right = C[k] - C[k - 1], C[k + 1] - C[k]
        assert np.linalg.norm(right - left) <= 0.2 * speed
    for prim in ("/SeamCamera", "/SeamCamera_path"):
        prov = read_provenance(stage.GetPrimAtPath(prim))
        assert prov.method == "seam" and prov.frame_range == (AT, AT + LENGTH)
        assert json.loads(prov.detail)["animations"][0]["kind"] == kind
    if kind == "skel":  # the seam layer's points are not skinned again
        body = stage.GetPrimAtPath("/Character/Body")
        assert not UsdSkel.BindingAPI(body).GetSkeletonRel().GetForwardedTargets()


def test_view_dependent_first(demo, points_shot, tmp_path):
    """The reverse: the view-dependent part first, handing over to the keyframed one."""
    res = seam(Usd.Stage.Open(str(points_shot)), "/ShotCamera", "/RunUpCamera", 10.0, 6.0,
               tmp_path / "rev.usda", first="vd")
    assert res.first == "vd" and res.bake_range == (1.0, 16.0)
    stage, _root = composed(tmp_path / "rev.usda", points_shot)
    P = points_at(stage, np.arange(1.0, 31.0))
    assert np.abs(P[:10] - reference_vd(demo, tmp_path, np.arange(1.0, 11.0))).max() <= 1e-6
    kf = points_at(Usd.Stage.Open(str(points_shot)), np.arange(16.0, 31.0))
    assert np.array_equal(P[15:], kf)


def test_bad_input(demo, points_shot, skel_shot, tmp_path, capsys):
    ws = demo
    out = str(tmp_path / "out.usda")
    base = ["seam", str(points_shot), "--vd-camera", "/ShotCamera", "--keyframed-camera",
            "/RunUpCamera"]
    assert_bad_input([*base, "--at", "40", "--length", "4", "-o", out], ws, capsys,
                     r"seam 40\.\.44 is outside the keyframed part's frame range 1\.\.30")
    assert_bad_input([*base, "--at", "1", "--length", "35", "-o", out], ws, capsys,
                     r"longer than the keyframed part")
    assert_bad_input([*base, "--at", "-5", "--length", "3", "-o", out], ws, capsys,
                     r"outside the keyframed part")
    bad = ws / "bad_points.usda"
    bad.write_text('#usda 1.0\n(\n    subLayers = [@./hugo_points.usda@]\n)\n'
                   'over "Character" {\n over "Body" {\n  point3f[] points.timeSamples = '
                   '{ 3: [(0, 0, 0), (1, 1, 1)] }\n }\n}\n')
    assert_bad_input(["seam", str(bad), *base[2:], "--at", "20", "--length", "4", "-o", out],
                     ws, capsys, r"bad_points\.usda.*/Character/Body.*2 points, expected \d+")
    bad_skel = ws / "bad_skel.usda"
    bad_skel.write_text('#usda 1.0\n(\n    subLayers = [@./hugo_skel.usda@]\n)\n'
                        'over "Character" {\n over "RunUp" {\n  uniform token[] joints = '
                        '["Hips", "Tail"]\n  quatf[] rotations = [(1, 0, 0, 0), (1, 0, 0, 0)]\n'
                        '  float3[] translations = [(0, 0, 0), (0, 0, 0)]\n  half3[] scales = '
                        '[(1, 1, 1), (1, 1, 1)]\n }\n}\n')
    assert_bad_input(["seam", str(bad_skel), *base[2:], "--at", "20", "--length", "4", "-o",
                      out], ws, capsys, r"RunUp.*entries|joint 'Tail' is not one of")
    baked = ws / "hugo_baked.usda"  # the run-up camera over the shot that holds the demo bake
    with_bake = Usd.Stage.CreateNew(str(baked))
    with_bake.GetRootLayer().subLayerPaths.append("./shot.usda")
    run_up_camera(with_bake)
    with_bake.GetRootLayer().Save()
    assert_bad_input(["seam", str(baked), *base[2:], "--at", "20", "--length", "4", "-o", out],
                     ws, capsys, r"/Character/Body.*bake layer .*bake\.usdc.*without a bake")
    assert not (tmp_path / "out.usda").exists()


def test_cli_and_inspect(demo, points_shot, tmp_path, capsys):
    from vdusd.cli import main

    assert main(["seam", str(points_shot), "--vd-camera", "/ShotCamera", "--keyframed-camera",
                 "/RunUpCamera", "--at", "12", "--length", "6", "-o", str(tmp_path / "s.usda"),
                 "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["seam"] == [12.0, 18.0] and doc["bake"] == [12.0, 48.0]
    assert doc["animations"] == [{"mesh": "/Character/Body", "kind": "points",
                                  "source": "/Character/Body"}]
    composed = tmp_path / "composed.usda"
    composed.write_text(f"#usda 1.0\n(\n    subLayers = [@./s.usda@, @{points_shot}@]\n)\n")
    assert main(["inspect", str(composed)]) == 0
    text = capsys.readouterr().out
    assert ("camera path /SeamCamera_path (VdCameraPath): seam from " in text
            and "hugo_points.usda keyframed /RunUpCamera -> view-dependent /ShotCamera, seam "
            "12..18, frames 1..48" in text), text


def test_into_and_a_second_seam_refused(demo, points_shot, tmp_path, capsys):
    """--into adds the seam layer as the shot's strongest sublayer (it holds the points, as a
    bake); a shot whose own layer authors the keyframed points is refused (no sublayer could
    override them); a second seam on the shot is refused: its points are a seam's, not a
    keyframed animation."""
    import shutil

    from vdusd.cli import main

    folder = tmp_path / "d"
    shutil.copytree(demo, folder)
    args = ["--vd-camera", "/ShotCamera", "--keyframed-camera", "/RunUpCamera", "--at", "12",
            "--length", "6"]
    inner = folder / "hugo_points.usda"  # the run-up's points in its own root layer
    assert_bad_input(["seam", str(inner), *args, "--into", str(inner), "-o",
                      str(folder / "s.usda")], folder, capsys,
                     r"hugo_points\.usda: /Character/Body: points is authored in the --into "
                     r"layer itself")
    shot = folder / "hugo.usda"
    shot.write_text("#usda 1.0\n(\n    subLayers = [@./hugo_points.usda@]\n)\n")
    capsys.readouterr()
    assert main(["seam", str(shot), *args, "--into", str(shot), "-o", str(folder / "s.usda"),
                 "--quiet"]) == 0
    assert list(Sdf.Layer.FindOrOpen(str(shot)).subLayerPaths) == ["./s.usda",
                                                                   "./hugo_points.usda"]
    fresh = Usd.Stage.Open(str(shot))
    vd_frames = np.arange(18.0, 49.0)  # the view-dependent part's own bake, untouched
    assert np.abs(points_at(fresh, vd_frames) - reference_vd(demo, tmp_path, vd_frames)).max() \
        <= 1e-6
    assert_bad_input(["seam", str(shot), *args, "--into", str(shot), "-o",
                      str(folder / "s2.usda")], folder, capsys,
                     r"/Character/Body.*seam layer .*s\.usda.*without that seam")
