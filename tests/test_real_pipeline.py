"""The whole CLI pipeline on real third-party characters, as a TD runs it (issue 11, "Tested on
real assets"): init -> recover-camera --into -> pose --into -> add-sample --into -> bake --into
-> render (preview and --key-views) -> validate, on the Blender exports of BCN Epileptic (54
joints, three skinned meshes, all targeted) and the Minetest character (6 coplanar joints, one
mesh), checked against ground truth built here with usd-core only:

- the clicks are the skeleton's rest joints (or, where they are coplanar, mesh vertices)
  projected through a known pinhole camera; the recovered view direction is compared with it;
- the pose targets are those pixels with one hand moved; the pose's SkelAnimation, posed by
  UsdSkel itself (SkeletonQuery.ComputeJointWorldTransforms), reprojects onto them;
- UsdSkel.BakeSkinning of the composed shot (on an anonymous layer over it) shows the points
  usd-core composes, and at the key camera's frame those are the key pose of every mesh, which
  is the rest mesh skinned by UsdSkel with the pose's animation;
- the key-view image shows every mesh, not the torso alone; the character file is unchanged.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import look_at_pinhole
from PIL import Image
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel

from vdusd.cli import main

REAL = Path(__file__).parent / "fixtures" / "real"
W, H, F = 1280, 960, 1500.0
RENDER = (320, 240)
BCN_MESHES = ["/root/_dummy_root/Legs/Legs", "/root/_dummy_root/Torso/Torso",
              "/root/_dummy_root/Head/Head"]


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _look_camera(centre: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """3x4 pinhole P (pixels, y down, W x H, f = F px, principal point at the centre) at
    `centre` looking at `target` with world `up`."""
    return look_at_pinhole(centre, target, up, F, W, H)


def _project(P: np.ndarray, X: np.ndarray) -> np.ndarray:
    h = np.c_[X, np.ones(len(X))] @ P.T
    return h[:, :2] / h[:, 2:]


def _world_points(stage: Usd.Stage, path: str, t=Usd.TimeCode.Default()) -> np.ndarray:
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(path))
    pts = np.asarray(mesh.GetPointsAttr().Get(t), dtype=np.float64)
    xf = np.asarray(mesh.ComputeLocalToWorldTransform(t), dtype=np.float64)
    return (np.c_[pts, np.ones(len(pts))] @ xf)[:, :3]


def _local_points(stage: Usd.Stage, path: str, t=Usd.TimeCode.Default()) -> np.ndarray:
    return np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath(path)).GetPointsAttr().Get(t),
                      dtype=np.float64)


def _skeleton(stage: Usd.Stage) -> UsdSkel.Skeleton:
    return next(UsdSkel.Skeleton(p) for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))


def _joint_world(stage: Usd.Stage, skel: UsdSkel.Skeleton, *, rest: bool) -> np.ndarray:
    q = UsdSkel.Cache().GetSkelQuery(skel)
    return np.asarray(q.ComputeJointWorldTransforms(UsdGeom.XformCache(), rest))[:, 3, :3]


def _truth(char: Path, folder: Path, *, vertices: str | None, hand: str):
    """Write clicks.json and targets.json in `folder`: the rest joints (or 40 vertices of mesh
    `vertices`) projected through a camera 30 degrees off the character's front and 20 above it
    at 2.2 x its height. The targets are every joint's pixel with the joint named `hand` moved
    8 px up and 4 px left and the joints under it (fingers) not marked; or, `hand` None, where
    each joint would be with the skeleton turned 12 degrees about its root joint (a pose the
    root joint reaches exactly). Returns (P, true view direction, joint names, target pixels,
    marked joint indices)."""
    stage = Usd.Stage.Open(str(char))
    z_up = UsdGeom.GetStageUpAxis(stage) == "Z"
    up = np.array([0, 0, 1.0]) if z_up else np.array([0, 1.0, 0])
    front = np.array([0, -1.0, 0]) if z_up else np.array([0, 0, 1.0])
    skel = _skeleton(stage)
    joints = [str(j) for j in skel.GetJointsAttr().Get()]
    X = _joint_world(stage, skel, rest=True)
    meshes = [str(p.GetPath()) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    allp = np.concatenate([X, *(_world_points(stage, m) for m in meshes)])
    lo, hi = allp.min(0), allp.max(0)
    look = (lo + hi) / 2
    height = float(np.dot(hi - lo, up))
    side = np.cross(up, front)
    a, e = np.radians(30), np.radians(20)
    d = np.cos(e) * (np.cos(a) * front + np.sin(a) * side) + np.sin(e) * up
    centre = look + 2.2 * height * d
    P = _look_camera(centre, look, up)
    image = {"width": W, "height": H}
    if vertices is None:
        points = [{"joint": j, "pixel": q.tolist()} for j, q in zip(joints, _project(P, X),
                                                                   strict=True)]
        corr = {"image": image, "points": points}
    else:
        wpts = _world_points(stage, vertices)
        pick = np.linspace(0, len(wpts) - 1, 40).astype(int)
        corr = {"image": image, "mesh": vertices, "points": [
            {"vertex": int(v), "pixel": q.tolist()}
            for v, q in zip(pick, _project(P, wpts[pick]), strict=True)]}
    (folder / "clicks.json").write_text(json.dumps(corr))
    if hand is not None:
        moved = _project(P, X)
        root = next(j for j in joints if j.rsplit("/", 1)[-1].lower() == hand)
        moved[joints.index(root)] += np.array([-4.0, -8.0])
        # the joints under the hand (fingers) are left free, as a sketch marks a hand
        marked = [i for i, j in enumerate(joints) if not j.startswith(root + "/")]
    else:  # the whole skeleton turned 12 degrees about the up axis through its root joint
        c, s_ = np.cos(np.radians(12)), np.sin(np.radians(12))
        k = up
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        R = np.eye(3) + s_ * K + (1 - c) * K @ K
        moved = _project(P, (X - X[0]) @ R.T + X[0])
        marked = list(range(len(joints)))
    (folder / "targets.json").write_text(json.dumps({"image": image, "targets": {
        joints[i]: moved[i].tolist() for i in marked}}))
    return P, -d, joints, moved, marked


def _run(capsys, *argv: str) -> dict:
    code = main([*argv, "--json"])
    out = capsys.readouterr()
    assert code == 0, (argv[0], out.err)
    try:
        return json.loads(out.out)
    except json.JSONDecodeError:
        raise AssertionError((argv, out.out[:300], out.err[-300:])) from None


def _angle_deg(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    c = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def _covered(png: Path) -> np.ndarray:
    """Pixels whose colour differs from the image's corner (the background)."""
    img = np.asarray(Image.open(png).convert("RGB"), dtype=np.int16)
    return np.abs(img - img[0, 0]).sum(axis=2) > 12


CASES = {
    "bcn": dict(fixture="bcn_epileptic.usdc", vertices=None, hand="b_hand_left",
                limits=["--limits", "humanoid"], meshes=BCN_MESHES),
    "minetest": dict(fixture="minetest_character.usdc", vertices="first", hand=None,
                     limits=["--no-limits"], meshes=None),
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("model", ["pinhole", "projective"])
def test_real_character_cli_pipeline(tmp_path, capsys, case, model):
    spec = CASES[case]
    (tmp_path / "asset").mkdir()
    char = tmp_path / "asset" / spec["fixture"]
    shutil.copy(REAL / spec["fixture"], char)
    before = _sha(char)
    original = Usd.Stage.Open(str(char))
    all_meshes = [str(p.GetPath()) for p in original.Traverse() if p.IsA(UsdGeom.Mesh)]
    click_mesh = all_meshes[0] if spec["vertices"] == "first" else None
    P, true_dir, joints, marks, marked = _truth(char, tmp_path, vertices=click_mesh,
                                                hand=spec["hand"])
    folder = tmp_path / "shot"
    shot = str(folder / "shot.usda")

    init = _run(capsys, "init", str(char), "-o", str(folder))
    assert sorted(init["targets"]) == sorted(all_meshes)  # every mesh, none named
    if spec["meshes"]:
        assert sorted(all_meshes) == sorted(spec["meshes"])
    model_args = ["--model", model] if model != "projective" else []  # projective: default
    rec = _run(capsys, "recover-camera", str(tmp_path / "clicks.json"), *model_args,
               "--into", shot, "--name", "Diag", "-o", str(folder / "diag_view.usda"))
    err_deg = _angle_deg(rec["view_direction"], true_dir)
    assert err_deg < 1e-2, err_deg  # exact clicks: the direction is the camera's
    cam, kv = rec["camera_prim"], rec["key_view_prim"]
    assert kv.startswith(init["viewspace"] + "/")

    posed = _run(capsys, "pose", "--into", shot, "--camera", cam, "--targets",
                 str(tmp_path / "targets.json"), "--variant", "diag", *spec["limits"])
    assert sorted(posed["meshes"]) == sorted(all_meshes)
    assert posed["pose_switch"] == [init["poseSwitch"]] == ["/root"]
    _run(capsys, "add-sample", shot, "--key-view", kv, "--pose", "diag", "--into", shot,
         "-o", str(folder / "diag_sample.usda"))
    _run(capsys, "bake", shot, "--camera", cam, "--frames", "1:2", "--into", shot,
         "-o", str(folder / "bake.usdc"))
    size = f"{RENDER[0]}x{RENDER[1]}"
    preview = _run(capsys, "render", shot, "--camera", cam, "--frames", "1:2", "--size", size,
                   "-o", str(tmp_path / "preview"))
    assert len(preview["files"]) == 2
    keys = _run(capsys, "render", shot, "--key-views", "--size", size,
                "-o", str(tmp_path / "keys"))
    report = _run(capsys, "validate", shot)
    assert report["errors"] == 0, report["findings"]
    shot_files = {p.name: _sha(p) for p in folder.iterdir() if p.is_file()}

    # -- the pose: the SkelAnimation posed by UsdSkel reprojects onto the marks
    pose_layer = Sdf.Layer.FindOrOpen(posed["output"])
    consumer_root = Sdf.Layer.CreateAnonymous(".usda")
    consumer_root.subLayerPaths = [shot]
    posed_stage = Usd.Stage.Open(consumer_root)
    posed_stage.MuteLayer(str(folder / "bake.usdc"))
    skel = _skeleton(posed_stage)
    with Usd.EditContext(posed_stage, posed_stage.GetSessionLayer()):
        UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets(
            [Sdf.Path(posed["animation"])])
    assert pose_layer.GetPrimAtPath(posed["animation"]) is not None
    world = _joint_world(posed_stage, skel, rest=False)
    reproj = np.linalg.norm(_project(P, world)[marked] - marks[marked], axis=1)
    assert reproj.max() < 0.5, (joints[marked[int(reproj.argmax())]], reproj.max())
    assert posed["max_px"] == pytest.approx(reproj.max(), abs=0.05)  # UsdSkel agrees

    # -- the key pose: each mesh's variant points are the rest mesh skinned by UsdSkel with the
    #    pose's animation (the rest variant selected, so the asset's binding is live)
    for m in all_meshes:
        vs = posed_stage.GetPrimAtPath(m).GetVariantSet("vdPose")
        with Usd.EditContext(posed_stage, posed_stage.GetSessionLayer()):
            vs.SetVariantSelection("rest")
    assert UsdSkel.BakeSkinning(posed_stage.Traverse(), Gf.Interval(1, 1))
    key_stage = Usd.Stage.Open(shot)
    key_stage.MuteLayer(str(folder / "bake.usdc"))
    everything = np.concatenate([_world_points(key_stage, m) for m in all_meshes])
    char_size = float(np.linalg.norm(everything.max(0) - everything.min(0)))
    tol = 1e-5 * char_size
    key_pose = {}
    for m in all_meshes:
        with Usd.EditContext(key_stage, key_stage.GetSessionLayer()):
            key_stage.GetPrimAtPath(m).GetVariantSet("vdPose").SetVariantSelection("diag")
        key_pose[m] = _local_points(key_stage, m)
        skinned = _local_points(posed_stage, m, 1.0)
        assert np.abs(key_pose[m] - skinned).max() <= tol, (m, np.abs(key_pose[m] - skinned).max())
    moved = max(np.abs(key_pose[m] - _local_points(original, m)).max() for m in all_meshes)
    assert moved > 1e-4 * char_size  # the pose did move the character

    # -- the bake: what usd-core composes == what UsdSkel.BakeSkinning of the composed shot
    #    shows (no double skinning), and at the key camera's frame (1) the key pose
    composed = Usd.Stage.Open(shot)
    wrapper = Sdf.Layer.CreateAnonymous(".usda")
    wrapper.subLayerPaths = [shot]
    viewer = Usd.Stage.Open(wrapper)
    assert UsdSkel.BakeSkinning(viewer.Traverse(), Gf.Interval(1, 2))
    for m in all_meshes:
        for t in (1.0, 2.0):
            a, b = _local_points(composed, m, t), _local_points(viewer, m, t)
            assert np.abs(a - b).max() <= tol, (m, t, np.abs(a - b).max())
        np.testing.assert_allclose(_local_points(composed, m, 1.0), key_pose[m], atol=tol)
    assert {p.name: _sha(p) for p in folder.iterdir() if p.is_file()} == shot_files

    # -- one click: the pose switch on the root selects the key pose on every mesh (the bake
    #    muted), and its rest variant, selected by init, the rest pose
    switch = Usd.Stage.Open(shot)
    switch.MuteLayer(str(folder / "bake.usdc"))
    vset = switch.GetPrimAtPath("/root").GetVariantSet("vdPose")
    assert vset.GetVariantSelection() == "rest"
    assert sorted(vset.GetVariantNames()) == ["diag", "rest"]
    for m in all_meshes:
        np.testing.assert_array_equal(_local_points(switch, m), _local_points(original, m))
    with Usd.EditContext(switch, switch.GetSessionLayer()):
        vset.SetVariantSelection("diag")
    for m in all_meshes:
        assert switch.GetPrimAtPath(m).GetVariantSet("vdPose").GetVariantSelection() == "diag"
        np.testing.assert_array_equal(_local_points(switch, m), key_pose[m])

    # -- the key-view image shows every mesh: more covered pixels than the torso alone, and
    #    pixels covered inside every mesh's projected box
    pngs = [Path(k["file"]) for k in keys["keyViews"]["keyViews"]]
    assert len(pngs) == 1 and pngs[0].is_file(), keys
    covered = _covered(pngs[0])
    assert covered.shape == (H, W)  # the key view's vd:imageSize (the clicks') wins over --size
    scale = 1.0
    counts = {}
    for m in all_meshes:
        px = _project(P, _world_points(composed, m, 1.0)) * scale
        x0, y0 = np.floor(px.min(0)).astype(int).clip(0)
        x1, y1 = np.ceil(px.max(0)).astype(int) + 1
        counts[m] = int(covered[y0:y1, x0:x1].sum())
        assert counts[m] > 0, (m, counts)
    if len(all_meshes) > 1:
        torso = _render_one(capsys, shot, cam, BCN_MESHES[1], tmp_path / "torso", f"{W}x{H}")
        assert covered.sum() > 1.2 * torso.sum(), (covered.sum(), torso.sum())
    assert _sha(char) == before  # the character file is never rewritten


def _render_one(capsys, shot: str, cam: str, mesh: str, out: Path, size: str) -> np.ndarray:
    """Covered pixels of frame 1 through `cam` with only `mesh` drawn."""
    res = _run(capsys, "render", shot, "--camera", cam, "--frames", "1", "--size", size,
               "--mesh", mesh, "-o", str(out))
    return _covered(Path(res["files"][0]))


def test_init_rest_switch_on_the_root_and_its_fallback(tmp_path):
    """init selects ``rest`` through the pose switch on the root, none on the meshes (a local
    selection there would beat the switch); a character whose root prim is itself the mesh has
    no prim above it to switch, so the mesh keeps its own selection."""
    from pxr import Vt

    from vdusd.authoring.shot_init import init_shot

    char = tmp_path / "asset" / "bcn_epileptic.usdc"
    char.parent.mkdir()
    shutil.copy(REAL / "bcn_epileptic.usdc", char)
    res = init_shot(char, tmp_path / "shot")
    assert res.pose_switch == "/root"
    rest = Sdf.Layer.FindOrOpen(str(res.rest))
    assert dict(rest.GetPrimAtPath("/root").variantSelections) == {"vdPose": "rest"}
    for m in BCN_MESHES:
        assert "vdPose" not in rest.GetPrimAtPath(m).variantSelections
    stage = Usd.Stage.Open(str(res.shot))
    for m in BCN_MESHES:
        assert stage.GetPrimAtPath(m).GetVariantSet("vdPose").GetVariantSelection() == "rest"

    lone = tmp_path / "box.usda"
    s = Usd.Stage.CreateNew(str(lone))
    mesh = UsdGeom.Mesh.Define(s, "/Box")
    s.SetDefaultPrim(mesh.GetPrim())
    mesh.CreatePointsAttr(Vt.Vec3fArray([(0, 0, 0), (1, 0, 0), (1, 1, 0)]))
    mesh.CreateFaceVertexCountsAttr([3])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2])
    s.Save()
    res = init_shot(lone, tmp_path / "lone")
    assert res.pose_switch is None
    stage = Usd.Stage.Open(str(res.shot))
    assert stage.GetPrimAtPath("/Box").GetVariantSet("vdPose").GetVariantSelection() == "rest"
    np.testing.assert_array_equal(
        np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath("/Box")).GetPointsAttr().Get()),
        [[0, 0, 0], [1, 0, 0], [1, 1, 0]])


@pytest.mark.parametrize("case", sorted(CASES))
def test_pinhole_direction_with_realistic_clicks(tmp_path, capsys, case):
    """Clicks good to a pixel (sigma = 1 px, seeded): the pinhole model's recovered view
    direction stays within 1.5 degrees of the camera they were projected through."""
    spec = CASES[case]
    char = tmp_path / spec["fixture"]
    shutil.copy(REAL / spec["fixture"], char)
    stage = Usd.Stage.Open(str(char))
    first = next(str(p.GetPath()) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))
    _, true_dir, *_ = _truth(char, tmp_path, vertices=first if spec["vertices"] else None,
                             hand=spec["hand"])
    clicks = json.loads((tmp_path / "clicks.json").read_text())
    rng = np.random.default_rng(11)
    for p in clicks["points"]:
        p["pixel"] = (np.asarray(p["pixel"]) + rng.normal(0.0, 1.0, 2)).tolist()
    (tmp_path / "noisy.json").write_text(json.dumps(clicks))
    rec = _run(capsys, "recover-camera", str(tmp_path / "noisy.json"), "--model", "pinhole",
               "--stage", str(char), "--name", "Noisy", "-o", str(tmp_path / "noisy.usda"))
    assert _angle_deg(rec["view_direction"], true_dir) < 1.5
