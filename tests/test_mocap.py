"""A view space from motion capture (issue 14 part 4): retargeted bone directions equal the
capture's (the capture's FK written independently in test_bvh), capture cameras become key
views whose cameras see the capture as the rig did, and a bake along the key cameras brings
each key pose back. Bad joint maps, frames and rigs give one-line errors with exit status 2."""

from __future__ import annotations

import hashlib
import itertools
import json
import os
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel
from test_bvh import reference_fk

from vdusd.authoring.mocap.bvh import parse_bvh
from vdusd.authoring.mocap.capture import capture_from_bvh
from vdusd.authoring.mocap.retarget import retarget
from vdusd.authoring.posing.skeleton import read_skeleton
from vdusd.cli import main
from vdusd.demo.figure import figure_skeleton
from vdusd.schema.provenance import read_provenance

FIXTURE = REPO / "tests/fixtures/mocap/cmu_01_04_trim.bvh"
CMU_UNIT = "0.056444"
VS = "/Character/ViewSpace"
Y_TO_Z = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # +90 degrees about X: Y up -> Z up


def _run(capsys, *argv: str) -> dict:
    status = main([*argv, "--json"])
    out = capsys.readouterr()
    assert status == 0, out.err
    return json.loads(out.out)


@pytest.fixture(scope="module")
def shot(tmp_path_factory) -> Path:
    from vdusd.demo.shot import build_demo

    folder = tmp_path_factory.mktemp("mocap") / "shot"
    build_demo(folder, resolution="small", frames=(1, 4), preview=False)
    return folder


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (radians) between vectors, stable near 0."""
    a, b = _unit(a), _unit(b)
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1))


# -- retargeting ground truth ------------------------------------------------------------------

_MIXAMO = {"Hips": "Hips", "Spine": "Spine", "Chest": "Spine2", "Neck": "Neck", "Head": "Head",
           "Clavicle": "Shoulder", "UpperArm": "Arm", "LowerArm": "ForeArm", "Hand": "Hand",
           "UpperLeg": "UpLeg", "LowerLeg": "Leg", "Foot": "Foot", "Toe": "ToeBase"}


def _mixamo(name: str) -> str:
    for side in ("Left", "Right"):
        if name.startswith(side):
            return "mixamorig:" + side + _MIXAMO[name[len(side):]]
    return "mixamorig:" + _MIXAMO[name]


def _demo_shaped_bvh(rng: np.random.Generator, frames: int, up: str) -> tuple[str, dict]:
    """The demo figure's skeleton ×100 (centimetres) with Mixamo names, an extra unmapped
    'mixamorig:Spine1' halfway between Spine and Spine2 (with its own rotations), every joint
    its own rotation order, random poses; Z up when `up` is Z. Returns the text and
    demo joint name -> BVH joint name."""
    sk = figure_skeleton()
    R = Y_TO_Z if up == "Z" else np.eye(3)
    names = [j.rsplit("/", 1)[-1] for j in sk.joints]
    offsets = {n: 100.0 * (sk.rest_local[i, 3, :3] @ R.T) for i, n in enumerate(names)}
    kids = {n: [names[c] for c in np.flatnonzero(sk.parents == i)] for i, n in enumerate(names)}
    orders = list(itertools.permutations("XYZ"))
    lines, count = ["HIERARCHY"], [0]

    def emit(name: str, depth: int, offset: np.ndarray, bvh_name: str, children) -> None:
        pad = "\t" * depth
        order = orders[rng.integers(len(orders))]
        ch = [f"{a}rotation" for a in order]
        if depth == 0:
            ch = ["Xposition", "Yposition", "Zposition"] + ch
        count[0] += len(ch)
        lines.extend([f"{pad}{'ROOT' if depth == 0 else 'JOINT'} {bvh_name}", f"{pad}{{",
                      f"{pad}\tOFFSET {' '.join(repr(float(x)) for x in offset)}",
                      f"{pad}\tCHANNELS {len(ch)} {' '.join(ch)}"])
        for c in children:
            c(depth + 1)
        if not children:
            lines.extend([f"{pad}\tEnd Site", f"{pad}\t{{", f"{pad}\t\tOFFSET 0 5 0", f"{pad}\t}}"])
        lines.append(f"{pad}}}")

    def node(name: str):
        kids_of = [node(c) for c in kids[name]]
        if name == "Chest":  # Spine -> Spine1 (extra) -> Spine2 (= Chest)
            half = offsets["Chest"] / 2
            inner = lambda d: emit("Chest", d, half, _mixamo("Chest"), kids_of)  # noqa: E731
            return lambda d: emit("Spine1", d, half, "mixamorig:Spine1", [inner])
        return lambda d: emit(name, d, offsets[name], _mixamo(name), kids_of)

    node("Hips")(0)
    vals = rng.uniform(-50, 50, (frames, count[0]))
    vals[:, :3] = rng.uniform(-40, 40, (frames, 3)) + 100.0 * (sk.rest_world()[0, 3, :3] @ R.T)
    lines += ["MOTION", f"Frames: {frames}", "Frame Time: 0.04"]
    lines += [" ".join(repr(float(v)) for v in row) for row in vals]
    return "\n".join(lines) + "\n", {n: _mixamo(n) for n in names}


@pytest.mark.parametrize("up", ["Y", "Z"])
def test_retarget_keeps_every_bone_direction_same_shape(up: str) -> None:
    text, names = _demo_shaped_bvh(np.random.default_rng(11), 4, up)
    cap = capture_from_bvh(parse_bvh(text), meters_per_unit=0.01, up_axis=up)
    sk = figure_skeleton()
    res = retarget(cap, [1, 2, 3, 4], sk, target_up="Y")
    assert res.joint_map.origin == "scheme:demo/mixamo" and len(res.joint_map.pairs) == 21
    assert res.scale == pytest.approx(0.01)
    fk_names, ref = reference_fk(text)
    src = ref[..., :3, 3]
    A = Y_TO_Z.T if up == "Z" else np.eye(3)  # capture frame -> the character's (Y up)
    pos = sk.joint_positions(res.local)
    leaf = [j.rsplit("/", 1)[-1] for j in sk.joints]
    checked = 0
    for c, parent in enumerate(sk.parents):
        if parent < 0:
            continue
        want = src[:, fk_names.index(names[leaf[c]])] - src[:, fk_names.index(names[leaf[parent]])]
        got = pos[:, c] - pos[:, parent]
        assert np.all(_angle(got, want @ A.T) < 1e-9), (leaf[parent], leaf[c])
        checked += 1
    assert checked == 20
    # bone lengths stay the character's; the hips follow the capture's root, scaled
    np.testing.assert_allclose(sk.bone_lengths(res.local), np.broadcast_to(sk.bone_lengths(),
                               (4, 21)), atol=1e-12)
    np.testing.assert_allclose(pos[:, 0], 0.01 * src[:, 0] @ A.T, atol=1e-12)


def test_retarget_cmu_capture_onto_the_demo_figure() -> None:
    text = FIXTURE.read_text()
    cap = capture_from_bvh(parse_bvh(text), meters_per_unit=float(CMU_UNIT))
    sk = figure_skeleton()
    frames = [2, 12, 23]
    res = retarget(cap, frames, sk)
    assert res.joint_map.origin == "scheme:demo/cmu"
    fk_names, ref = reference_fk(text)
    src = ref[np.array(frames) - 1][..., :3, 3]
    pos = sk.joint_positions(res.local)
    leaf = [j.rsplit("/", 1)[-1] for j in sk.joints]
    # the bones whose capture bone is their joint's only one of non-zero length (CMU's
    # shoulders and hip joints sit at zero offset from their parents)
    pairs = [("Spine", "Chest", "Spine", "Spine1"), ("Chest", "Neck", "Spine1", "Neck1"),
             ("Neck", "Head", "Neck1", "Head")]
    for side in ("Left", "Right"):
        pairs += [(f"{side}Clavicle", f"{side}UpperArm", f"{side}Shoulder", f"{side}Arm"),
                  (f"{side}UpperArm", f"{side}LowerArm", f"{side}Arm", f"{side}ForeArm"),
                  (f"{side}LowerArm", f"{side}Hand", f"{side}ForeArm", f"{side}Hand"),
                  (f"{side}UpperLeg", f"{side}LowerLeg", f"{side}UpLeg", f"{side}Leg"),
                  (f"{side}LowerLeg", f"{side}Foot", f"{side}Leg", f"{side}Foot"),
                  (f"{side}Foot", f"{side}Toe", f"{side}Foot", f"{side}ToeBase")]
    for tp, tc, sp, sc in pairs:
        got = pos[:, leaf.index(tc)] - pos[:, leaf.index(tp)]
        want = src[:, fk_names.index(sc)] - src[:, fk_names.index(sp)]
        assert np.all(_angle(got, want) < 1e-9), (tp, tc)
    assert len(pairs) == 15


# -- from-mocap: key views, provenance, bake ------------------------------------------------


def _skin_centroid(stage: Usd.Stage, mesh: str, joint: str) -> np.ndarray:
    """The weighted centroid of the mesh points `joint` influences (rest = bind here), read
    through UsdSkel's SkinningQuery."""
    prim = stage.GetPrimAtPath(mesh)
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root.Find(prim), Usd.PrimDefaultPredicate)
    query = cache.GetSkinningQuery(prim)
    idx, w = (np.asarray(a) for a in query.ComputeJointInfluences())
    k = query.GetNumInfluencesPerComponent()
    order = [str(j) for j in (query.GetJointOrder() or
                              UsdSkel.BindingAPI(prim).GetInheritedSkeleton()
                              .GetJointsAttr().Get())]
    pts = np.asarray(prim.GetAttribute("points").Get(), dtype=np.float64)
    weight = np.where(idx.reshape(-1, k) == order.index(joint), w.reshape(-1, k), 0).sum(1)
    return (weight[:, None] * pts).sum(0) / weight.sum()


def _pose_points(shot_file: Path, variant: str) -> np.ndarray:
    stage = Usd.Stage.Open(str(shot_file))
    body = stage.GetPrimAtPath("/Character/Body")
    with Usd.EditContext(stage, stage.GetSessionLayer()):
        body.GetVariantSets().GetVariantSet("vdPose").SetVariantSelection(variant)
    return np.asarray(body.GetAttribute("points").Get(), dtype=np.float64)


def _baked(path: Path, t: float) -> np.ndarray:
    layer = Sdf.Layer.FindOrOpen(str(path))
    return np.asarray(layer.QueryTimeSample(Sdf.Path("/Character/Body.points"), t),
                      dtype=np.float64)


def test_ring_of_synchronised_cameras_bakes_back_the_key_pose(shot: Path, tmp_path: Path,
                                                               capsys) -> None:
    out = tmp_path / "mocap"
    res = _run(capsys, "from-mocap", str(FIXTURE), "--units", CMU_UNIT, "--stage",
               str(shot / "shot.usda"), "--ring", "3", "--height", "1.5", "--distance", "3.2",
               "--ring-start", "20", "--key-frames", "10", "-o", str(out))
    kvs = res["key_views"]
    assert [k["key_view"] for k in kvs] == [f"{VS}/Mocap_Ring{i}" for i in (1, 2, 3)]
    assert main(["validate", str(out / "shot.usda")]) == 0, capsys.readouterr()
    capsys.readouterr()
    assert {k["variant"] for k in kvs} == {"mocap_f0010"}  # three views of one pose
    stage = Usd.Stage.Open(str(out / "shot.usda"))
    # the key pose: the retargeted capture frame 10, written as a SkelAnimation
    skel = read_skeleton(stage, res["skeleton"])
    anim = stage.GetPrimAtPath(str(Sdf.Path(res["skeleton"]).GetParentPath()
                                   .AppendPath(Sdf.Path("VdPoses/mocap_f0010"))))
    local = np.array(UsdSkel.Cache().GetAnimQuery(UsdSkel.Animation(anim))
                     .ComputeJointLocalTransforms(Usd.TimeCode.Default()), dtype=np.float64)
    pos = skel.joint_positions(local)
    fk_names, ref = reference_fk(FIXTURE.read_text())
    src = ref[9, :, :3, 3]
    leaf = [j.rsplit("/", 1)[-1] for j in skel.joints]
    for tp, tc, sp, sc in [("LeftUpperArm", "LeftLowerArm", "LeftArm", "LeftForeArm"),
                           ("RightLowerLeg", "RightFoot", "RightLeg", "RightFoot")]:
        got = pos[leaf.index(tc)] - pos[leaf.index(tp)]
        want = src[fk_names.index(sc)] - src[fk_names.index(sp)]
        assert _angle(got, want) < 1e-6  # float32 SkelAnimation values
    # the hand, a leaf of the character: the centroid of the skin it moves turns with the
    # capture's hand (toward the mean of the capture hand's descendants)
    world = skel.world_transforms(local)
    hand = leaf.index("LeftHand")
    c_rest = _skin_centroid(stage, "/Character/Body", skel.joints[hand])
    c_pose = np.append(c_rest, 1.0) @ np.linalg.inv(skel.rest_world()[hand]) @ world[hand]
    desc = [i for i, n in enumerate(fk_names) if n in ("LeftFingerBase", "LeftHandIndex1",
                                                        "LeftHandIndex1_end", "LThumb",
                                                        "LThumb_end")]
    want = src[desc].mean(0) - src[fk_names.index("LeftHand")]
    assert _angle(c_pose[:3] - pos[hand], want) < 1e-5
    hips = pos[leaf.index("Hips")]  # float32 in the SkelAnimation: compare to 1e-6
    for k in kvs:
        prim = stage.GetPrimAtPath(k["key_view"])
        prov = read_provenance(prim)
        assert prov.method == "mocap" and prov.frame_range == (10.0, 10.0)
        assert (out / prov.source).resolve() == FIXTURE.resolve()
        cam = UsdGeom.Camera(stage.GetPrimAtPath(k["camera"]))
        centre = np.asarray(cam.ComputeLocalToWorldTransform(0))[3, :3]
        assert centre[1] == pytest.approx(1.5, abs=1e-9)
        assert np.hypot(*(centre - hips)[[0, 2]]) == pytest.approx(3.2, abs=1e-6)
        np.testing.assert_allclose(k["direction"], _unit(hips - centre), atol=1e-6)
    bake = tmp_path / "bake.usdc"
    _run(capsys, "bake", str(out / "shot.usda"), "--camera", "/MocapCamera", "--frames", "1:3",
         "-o", str(bake))
    expected = _pose_points(out / "shot.usda", "mocap_f0010")
    for t in (1.0, 2.0, 3.0):
        np.testing.assert_allclose(_baked(bake, t), expected, atol=1e-6)


def test_rig_cameras_at_two_frames_from_a_usd_capture(shot: Path, tmp_path: Path,
                                                       capsys) -> None:
    cap_usd = tmp_path / "capture.usda"
    _run(capsys, "import-bvh", str(FIXTURE), "--units", CMU_UNIT, "-o", str(cap_usd))
    # a calibrated rig in the capture's frame and unit (CMU units, Y up): one camera by R, t
    # (OpenCV convention), one by centre and look-at
    C1 = np.array([60.0, 25.0, 75.0])
    target = np.array([12.7, 15.0, 16.0])
    z = _unit(target - C1)
    x = _unit(np.cross(z, [0.0, -1.0, 0.0]))
    R1 = np.stack([x, np.cross(z, x), z])
    K = np.array([[1500.0, 0, 960], [0, 1500.0, 540], [0, 0, 1]])
    rig = {"cameras": [
        {"name": "north", "frame": 5, "image": {"width": 1920, "height": 1080},
         "K": K.tolist(), "R": R1.tolist(), "t": (-R1 @ C1).tolist()},
        {"name": "west", "frame": 15, "image": {"width": 1280, "height": 720},
         "focal_px": 1100.0, "center": [-50.0, 20.0, 10.0], "look_at": target.tolist()}]}
    (tmp_path / "rig.json").write_text(json.dumps(rig))
    out = tmp_path / "mocap"
    res = _run(capsys, "from-mocap", str(cap_usd), "--stage", str(shot / "shot.usda"),
               "--cameras", str(tmp_path / "rig.json"), "-o", str(out))
    kvs = res["key_views"]
    assert [(k["capture_camera"], k["frame"], k["variant"]) for k in kvs] == [
        ("north", 5, "mocap_f0005"), ("west", 15, "mocap_f0015")]
    k = res["scale"]
    # ground truth: the capture's head at each key frame, through the rig's own camera,
    # lands on the same pixel through the key view's camera matrix (the character frame is
    # the capture's scaled by k; both Y up)
    fk_names, ref = reference_fk(FIXTURE.read_text())
    stage = Usd.Stage.Open(str(out / "shot.usda"))
    P_rig = [K @ np.c_[R1, -R1 @ C1], None]
    for i, kv in enumerate(kvs):
        X = ref[kv["frame"] - 1, fk_names.index("Head"), :3, 3]
        P_key = np.asarray(stage.GetPrimAtPath(kv["key_view"]).GetAttribute(
            "vd:cameraMatrix").Get(), dtype=np.float64).reshape(3, 4)
        if P_rig[i] is not None:
            x_rig = P_rig[i] @ np.append(X, 1.0)
            x_key = P_key @ np.append(k * X, 1.0)
            np.testing.assert_allclose(x_key[:2] / x_key[2], x_rig[:2] / x_rig[2], atol=1e-6)
        # the key view looks along the rig camera's optical axis
        C = np.array(rig["cameras"][i].get("center", C1.tolist()))
        axis = R1[2] if i == 0 else _unit(target - C)
        np.testing.assert_allclose(kv["direction"], axis, atol=1e-9)
        assert read_provenance(stage.GetPrimAtPath(kv["key_view"])).frame_range == \
            (float(kv["frame"]),) * 2
    bake = tmp_path / "bake.usdc"
    _run(capsys, "bake", str(out / "shot.usda"), "--camera", "/MocapCamera", "--frames", "1:2",
         "-o", str(bake))
    for t, variant in ((1.0, "mocap_f0005"), (2.0, "mocap_f0015")):
        np.testing.assert_allclose(_baked(bake, t), _pose_points(out / "shot.usda", variant),
                                   atol=1e-6)
    assert not np.allclose(_pose_points(out / "shot.usda", "mocap_f0005"),
                           _pose_points(out / "shot.usda", "mocap_f0015"))


# -- bad input: one line, exit 2, inputs byte-identical, nothing left -----------------------


def _tree(folder: Path) -> dict[str, str]:
    out = {}
    for dirpath, dirnames, filenames in os.walk(folder):
        for name in dirnames + filenames:
            p = Path(dirpath, name)
            out[str(p.relative_to(folder))] = "dir" if p.is_dir() else \
                hashlib.sha256(p.read_bytes()).hexdigest()
    return out


@pytest.mark.parametrize("case, extra, pattern", [
    ("map-character", {"joints": {"LeftWing": "LeftArm"}},
     r"map.json: joint map names character joint 'LeftWing', which is not a joint"),
    ("map-capture", {"joints": {"LeftUpperArm": "LeftTentacle"}},
     r"map.json: joint map names capture joint 'LeftTentacle'"),
    ("frame", ["--key-frames", "99"], r"key frame 99 is outside the capture's frames 1..23"),
    ("ring", ["--ring", "2"], r"--ring N needs --height H and --distance D"),
    ("rig", {"cameras": [{"image": {"width": 10, "height": 10}, "focal_px": 5,
                          "R": [[1, 0, 0], [0, 1, 0], [0, 0, 2]], "t": [0, 0, 0]}]},
     r"rig.json: cameras\[0\]: R is not a rotation matrix"),
    ("folder", ["--ring", "2", "--height", "1", "--distance", "3"],
     r"out: the output folder exists and is not empty"),
])
def test_bad_mocap_input_one_line_exit_2(shot: Path, tmp_path: Path, capsys, case, extra,
                                         pattern) -> None:
    import re
    import shutil

    ws = tmp_path / "ws"
    shutil.copytree(shot, ws / "shot")
    shutil.copy(FIXTURE, ws / "cap.bvh")
    argv = ["from-mocap", str(ws / "cap.bvh"), "--units", CMU_UNIT, "--stage",
            str(ws / "shot/shot.usda"), "-o", str(ws / "out")]
    if case.startswith("map"):
        (ws / "map.json").write_text(json.dumps(extra))
        argv += ["--map", str(ws / "map.json"), "--ring", "2", "--height", "1", "--distance",
                 "3"]
    elif case == "rig":
        (ws / "rig.json").write_text(json.dumps(extra))
        argv += ["--cameras", str(ws / "rig.json")]
    elif case == "frame":
        argv += ["--ring", "2", "--height", "1", "--distance", "3", *extra]
    else:
        argv += extra
    if case == "folder":
        (ws / "out").mkdir()
        (ws / "out/notes.txt").write_text("mine")
    before = _tree(ws)
    status = main(argv)
    err = capsys.readouterr().err
    assert status == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("vdusd from-mocap: "), err
    assert re.search(pattern, lines[0]), lines[0]
    assert _tree(ws) == before  # inputs unchanged, no output folder or file left


def test_real_character_z_up_with_a_joint_map(tmp_path: Path, capsys) -> None:
    """The Minetest character of tests/fixtures/real (Z up, six joints, legs as leaf joints at
    the hips): `init`, then from-mocap with a joint map; the CMU capture (Y up) stands up along
    Z and the bake at each key camera gives back the key pose."""
    _run(capsys, "init", str(REPO / "tests/fixtures/real/minetest_character.usdc"), "-o",
         str(tmp_path / "shot"))
    (tmp_path / "map.json").write_text(json.dumps({"joints": {
        "Body": "Hips", "Head": "Head", "Arm_Left": "LeftArm", "Arm_Right": "RightArm",
        "Leg_Left": "LeftUpLeg", "Leg_Right": "RightUpLeg"}}))
    res = _run(capsys, "from-mocap", str(FIXTURE), "--units", CMU_UNIT, "--stage",
               str(tmp_path / "shot/shot.usda"), "--map", str(tmp_path / "map.json"),
               "--ring", "2", "--height", "8", "--distance", "30", "--key-frames", "6,18",
               "-o", str(tmp_path / "mocap"))
    assert res["joint_map"].endswith("map.json") and res["mapped_joints"] == 6
    stage = Usd.Stage.Open(str(tmp_path / "mocap/shot.usda"))
    assert UsdGeom.GetStageUpAxis(stage) == "Z"
    skel = read_skeleton(stage, res["skeleton"])
    mesh_path = str(next(p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)).GetPath())
    fk_names, ref = reference_fk(FIXTURE.read_text())
    arm_chain = ("LeftForeArm", "LeftHand", "LeftFingerBase", "LeftHandIndex1",
                 "LeftHandIndex1_end", "LThumb", "LThumb_end")
    for k in res["key_views"]:
        anim = stage.GetPrimAtPath(str(Sdf.Path(res["skeleton"]).GetParentPath()
                                       .AppendPath(Sdf.Path(f"VdPoses/{k['variant']}"))))
        local = np.array(UsdSkel.Cache().GetAnimQuery(UsdSkel.Animation(anim))
                         .ComputeJointLocalTransforms(Usd.TimeCode.Default()))
        pos = skel.joint_positions(local)
        body, head = pos[0], pos[1]
        assert _angle(head - body, np.array([0.0, 0.0, 1.0])) < np.radians(30)  # upright
        # the arm is a leaf joint: its skin's centroid hangs as the capture's arm does
        arm = list(skel.joints).index("Body/Arm_Left")
        c_rest = _skin_centroid(stage, mesh_path, skel.joints[arm])
        c_pose = np.append(c_rest, 1.0) @ np.linalg.inv(skel.rest_world()[arm]) \
            @ skel.world_transforms(local)[arm]
        src = ref[k["frame"] - 1, :, :3, 3] @ Y_TO_Z.T  # the capture, Z up
        below = [i for i, n in enumerate(fk_names) if n in arm_chain]
        want = src[below].mean(0) - src[fk_names.index("LeftArm")]
        assert _angle(c_pose[:3] - pos[arm], want) < 1e-5
        assert read_provenance(stage.GetPrimAtPath(k["key_view"])).method == "mocap"
    bake = tmp_path / "bake.usdc"
    _run(capsys, "bake", str(tmp_path / "mocap/shot.usda"), "--camera", "/MocapCamera",
         "--frames", "1:2", "-o", str(bake))
    mesh = next(p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))
    layer = Sdf.Layer.FindOrOpen(str(bake))
    for t, k in ((1.0, res["key_views"][0]), (2.0, res["key_views"][1])):
        with Usd.EditContext(stage, stage.GetSessionLayer()):
            mesh.GetVariantSets().GetVariantSet("vdPose").SetVariantSelection(k["variant"])
        want = np.asarray(mesh.GetAttribute("points").Get(), dtype=np.float64)
        got = np.asarray(layer.QueryTimeSample(mesh.GetPath().AppendProperty("points"), t))
        np.testing.assert_allclose(got, want, atol=1e-5)


def test_usd_capture_under_a_rotated_scaled_armature(tmp_path: Path, capsys) -> None:
    """A TD's mocap in USD: the capture's Skeleton under an Xform that turns its Y-up
    centimetres into a Z-up metre stage (as exporters write an armature). Retargeted from its
    world, the poses are those of the BVH itself."""
    from vdusd.authoring.mocap.capture import read_capture

    _run(capsys, "import-bvh", str(FIXTURE), "--units", "cm", "-o", str(tmp_path / "c.usda"))
    stage = Usd.Stage.CreateNew(str(tmp_path / "rig.usda"))
    UsdGeom.SetStageUpAxis(stage, "Z")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    rig = UsdGeom.Xform.Define(stage, "/Rig")
    M = np.eye(4)
    M[:3, :3] = 0.01 * Y_TO_Z.T  # row-vector: p_world = p @ M
    rig.MakeMatrixXform().Set(Gf.Matrix4d(M.tolist()))
    stage.DefinePrim("/Rig/Capture").GetReferences().AddReference("./c.usda")
    stage.GetRootLayer().Save()
    cap = read_capture(tmp_path / "rig.usda")
    assert cap.up_axis == "Z" and cap.to_world is not None
    direct = capture_from_bvh(parse_bvh(FIXTURE.read_text()), meters_per_unit=0.01)
    sk = figure_skeleton()
    a = retarget(cap, [4, 17], sk, target_up="Y")
    b = retarget(direct, [4, 17], sk, target_up="Y")
    np.testing.assert_allclose(sk.joint_positions(a.local), sk.joint_positions(b.local),
                               atol=1e-6)
    assert a.scale == pytest.approx(b.scale * 100.0, rel=1e-6)
