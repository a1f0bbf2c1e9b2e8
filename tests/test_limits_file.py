"""Joint limits from the CLI: the humanoid preset's joint-name mapping, LIMITS.json (strict
reader, USD round trip through `vdusd pose --limits`) and the IK respecting the limits."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import REPO, look_at_usd_camera
from pxr import Gf, Sdf, Usd, UsdGeom

import vdusd  # noqa: F401  (registers the plugin)
from vdusd.authoring.posing import expmap, ik
from vdusd.authoring.posing.reach_cone import (
    humanoid_forward,
    humanoid_part,
    read_joint_limits,
    read_limits_file,
    resolve_limits,
)
from vdusd.authoring.posing.skeleton import read_skel_animation, read_skeleton
from vdusd.cli import main
from vdusd.demo.figure import build_figure, figure_skeleton, write_figure
from vdusd.errors import VdError

SK = figure_skeleton()
SIZE = (1280, 720)
BCN = REPO / "tests" / "fixtures" / "real" / "bcn_epileptic.usdc"

# what the preset must map on the demo's names: leaf -> part (written out by hand)
DEMO_PARTS = {
    "Spine": "spine", "Chest": "spine", "Neck": "neck", "Head": "head",
    "LeftClavicle": "clavicle L", "LeftUpperArm": "upper_arm L", "LeftLowerArm": "lower_arm L",
    "LeftHand": "hand L", "RightClavicle": "clavicle R", "RightUpperArm": "upper_arm R",
    "RightLowerArm": "lower_arm R", "RightHand": "hand R", "LeftUpperLeg": "upper_leg L",
    "LeftLowerLeg": "lower_leg L", "LeftFoot": "foot L", "LeftToe": "toe L",
    "RightUpperLeg": "upper_leg R", "RightLowerLeg": "lower_leg R", "RightFoot": "foot R",
    "RightToe": "toe R",
}
MIXAMO = {"Hips": "Hips", "Spine": "Spine", "Chest": "Spine2", "Neck": "Neck", "Head": "Head",
          "Clavicle": "Shoulder", "UpperArm": "Arm", "LowerArm": "ForeArm", "Hand": "Hand",
          "UpperLeg": "UpLeg", "LowerLeg": "Leg", "Foot": "Foot", "Toe": "ToeBase"}
RIGIFY = {"Hips": "root", "Spine": "spine_001", "Chest": "spine_003", "Neck": "neck",
          "Head": "head", "Clavicle": "shoulder", "UpperArm": "upper_arm", "LowerArm": "forearm",
          "Hand": "hand", "UpperLeg": "thigh", "LowerLeg": "shin", "Foot": "foot", "Toe": "toe"}


def renamed(style: str) -> list[str]:
    """The demo skeleton's joint paths renamed to Mixamo (as USD exporters write it,
    ``mixamorig_LeftArm``) or rigify (``DEF_upper_arm_L``) conventions."""
    def leaf(name: str) -> str:
        side = "Left" if name.startswith("Left") else "Right" if name.startswith("Right") else ""
        base = name[len(side):]
        if style == "mixamo":
            return f"mixamorig_{side}{MIXAMO[base]}"
        s = {"Left": "_L", "Right": "_R", "": ""}[side]
        return f"DEF_{RIGIFY[base]}{s}" if base != "Hips" else "root"
    return ["/".join(leaf(c) for c in j.split("/")) for j in SK.joints]


def test_part_names_by_convention():
    cases = {"mixamorig:LeftArm": ("upper_arm", "L"), "mixamorig:RightForeArm": ("lower_arm", "R"),
             "mixamorig:LeftShoulder": ("clavicle", "L"), "mixamorig:LeftLeg": ("lower_leg", "L"),
             "mixamorig:Spine1": ("spine", None), "upper_arm.L": ("upper_arm", "L"),
             "DEF-forearm.R": ("lower_arm", "R"), "thigh.L": ("upper_leg", "L"),
             "spine.003": ("spine", None), "B_Hip_Left": ("upper_leg", "L"),
             "B_Knee_Right": ("lower_leg", "R"), "B_Spine3": ("spine", None),
             "Bip01 L Thigh": ("upper_leg", "L"), "toe.R": ("toe", "R")}
    for name, want in cases.items():
        assert humanoid_part(name) == want, name
    for name in ("mixamorig:LeftHandIndex1", "B_Finger1_Left", "B_Root_Pelvis_L", "Hips",
                 "mixamorig:Hips", "B_Eye_Left", "LeftSpine", "Hand", "B_LowerPelvis"):
        assert humanoid_part(name) is None, name


def test_preset_maps_the_demo_joints():
    got = resolve_limits("humanoid", SK.parents, SK.rest_local, SK.joints)
    assert {k.rsplit("/", 1)[-1]: v for k, v in got.preset.items()} == DEMO_PARTS
    assert list(got.limits) == [j for j in SK.joints if j in got.limits]  # joint order
    assert all(lim.violation(np.zeros(3)) is None for lim in got.limits.values())
    assert np.allclose(humanoid_forward(SK.parents, SK.rest_local, SK.joints), [0, 0, 1])


@pytest.mark.parametrize("style", ["mixamo", "rigify"])
def test_preset_maps_mixamo_and_rigify_names(style):
    names = renamed(style)
    got = resolve_limits("humanoid", SK.parents, SK.rest_local, names)
    demo = resolve_limits("humanoid", SK.parents, SK.rest_local, SK.joints)
    want = {names[SK.joints.index(j)]: part for j, part in demo.preset.items()}
    assert got.preset == want
    # same geometry, same parts: the same limits
    for j, lim in demo.limits.items():
        other = got.limits[names[SK.joints.index(j)]]
        assert other.kind == lim.kind and np.allclose(other.axis, lim.axis)
        assert np.allclose(other.hinge_range, lim.hinge_range)


def test_preset_maps_the_bcn_fixture():
    stage = Usd.Stage.Open(str(BCN))
    assert UsdGeom.GetStageUpAxis(stage) == "Z"
    skel = read_skeleton(stage, "/root/_dummy_root/skin")
    got = resolve_limits("humanoid", skel.parents, skel.rest_local, skel.joints, up=(0, 0, 1))
    leaves = {k.rsplit("/", 1)[-1]: v for k, v in got.preset.items()}
    want = {"B_Spine1": "spine", "B_Spine2": "spine", "B_Spine3": "spine", "B_Spine4": "spine",
            "B_Neck": "neck"}
    for side, s in (("Left", "L"), ("Right", "R")):
        want.update({f"B_Hip_{side}": f"upper_leg {s}", f"B_Knee_{side}": f"lower_leg {s}",
                     f"B_Ankle_{side}": f"foot {s}", f"B_Toe_{side}": f"toe {s}",
                     f"B_Clavicle_{side}": f"clavicle {s}",
                     f"B_UpperArm_{side}": f"upper_arm {s}",
                     f"B_ForeArm_{side}": f"lower_arm {s}", f"B_Hand_{side}": f"hand {s}"})
    assert leaves == want
    # the character faces -Y (Blender's front), and its rest pose is inside every limit
    fwd = humanoid_forward(skel.parents, skel.rest_local, skel.joints, (0, 0, 1))
    assert fwd @ np.array([0.0, -1.0, 0.0]) > 0.99
    assert all(lim.violation(np.zeros(3)) is None for lim in got.limits.values())
    # the knee bends the shin backward (+Y): rotate by +90 deg about the hinge axis
    rest_world = skel.world_transforms(skel.rest_local)
    knee = skel.joints.index(next(j for j in skel.joints if j.endswith("B_Knee_Left")))
    lim = got.limits[skel.joints[knee]]
    ankle = next(c for c in range(len(skel.joints)) if skel.parents[c] == knee)
    shin_local = skel.rest_local[ankle][3, :3]
    bent = shin_local @ expmap.expmap_to_matrix(lim.axis * math.pi / 2).T
    world_bent = bent @ rest_world[knee][:3, :3]
    world_rest = shin_local @ rest_world[knee][:3, :3]
    assert world_rest[2] < 0  # the shin hangs down
    assert world_bent[1] > 0.9 * np.linalg.norm(world_bent)  # and swings backward


# ------------------------------------------------------------------------ LIMITS.json

def write_json(path, data) -> str:
    path.write_text(json.dumps(data) if not isinstance(data, str) else data)
    return str(path)


@pytest.mark.parametrize("text, where", [
    ({"joints": {"NoSuchJoint": {"kind": "ball"}}}, 'joints["NoSuchJoint"]: no joint'),
    ({"joints": {"LeftUpperArm": {"cone": {"half_angle_deg": 200}}}},
     'joints["LeftUpperArm"].cone.half_angle_deg: 200 is outside (0, 180)'),
    ('{"joints": {"LeftUpperArm": {"cone": {"half_angle_deg": NaN}}}}',
     "half_angle_deg: NaN"),
    ({"joints": {"LeftUpperArm": {"cone": {"half_angle_deg": 40}, "twist_deg": [30, -30]}}},
     'joints["LeftUpperArm"].twist_deg: min 30 is greater than max -30'),
    ({"joints": {"LeftLowerArm": {"kind": "hinge", "axis": [1, 0, 0],
                                  "range_deg": [0, 270]}}},
     'joints["LeftLowerArm"].range_deg[1]: 270 is outside [-180, 180]'),
    ({"joints": {"LeftLowerArm": {"kind": "hinge", "range_deg": [0, 90]}}},
     "a hinge needs 'axis'"),
    ({"joints": {"LeftHand": {"kind": "knee"}}}, 'joints["LeftHand"].kind: "knee" is not one'),
    ({"joints": {"LeftHand": {"axis": [0, 0, 0]}}}, 'joints["LeftHand"].axis: the zero vector'),
    ({"joints": {"LeftHand": {"cone": {"half_angle_deg": 30}, "twist": [1, 2]}}},
     "unknown key 'twist'"),
    ({"joints": {"Left": {"kind": "ball"}}}, "no joint 'Left'"),
    ({"joints": {"Hips/Spine": {"cone": {"boundary": [[1, 0, 0], [0, 1, 0], [-1, 0, 0]],
                                         "visible": [0, -1, 0]}}}}, "antipodal"),
    ({"preset": "robot"}, "preset: \"robot\" is not a known preset"),
])
def test_bad_limits_files_are_one_line_errors(tmp_path, text, where):
    path = write_json(tmp_path / "limits.json", text)
    with pytest.raises(VdError) as err:
        resolve_limits(read_limits_file(path), SK.parents, SK.rest_local, SK.joints)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(path) and where in msg, msg


def test_nan_given_as_a_python_float_names_the_path(tmp_path):
    from vdusd.authoring.posing.reach_cone import parse_limits
    with pytest.raises(VdError, match=r'x.json: joints\["LeftHand"\].axis\[1\]: expected a '
                                      r"finite number, got nan"):
        parse_limits({"joints": {"LeftHand": {"axis": [0, math.nan, 1]}}}, "x.json")


def camera(stage, path, center, target):
    """A UsdGeomCamera at `center` looking at `target` (built from first principles)."""
    look_at_usd_camera(stage, path, center, target, size=SIZE)


def pixels(path, world):
    """Pixels of world points through the USD camera /Cam (Gf's frustum)."""
    stage = Usd.Stage.Open(str(path))
    fr = UsdGeom.Camera(stage.GetPrimAtPath("/Cam")).GetCamera(Usd.TimeCode.Default()).frustum
    m = np.array(fr.ComputeViewMatrix()) @ np.array(fr.ComputeProjectionMatrix())
    h = np.hstack([world, np.ones((len(world), 1))]) @ m
    ndc = h[:, :2] / h[:, 3:4]
    return np.column_stack([(ndc[:, 0] + 1) * 0.5 * SIZE[0], (1 - ndc[:, 1]) * 0.5 * SIZE[1]])


def test_cli_limits_round_trip_and_ik_respects_them(tmp_path, capsys):
    path = tmp_path / "character.usda"
    stage = Usd.Stage.CreateNew(str(path))
    _, skel_path = write_figure(stage, build_figure("small"))
    camera(stage, "/Cam", [0.3, 1.2, 4.0], [0.0, 1.0, 0.0])
    stage.GetRootLayer().Save()
    del stage
    # targets of a pose with the left elbow bent 140 degrees forward and the arm raised high
    ua, la = SK.index("LeftUpperArm"), SK.index("LeftLowerArm")
    V = np.zeros((SK.num_joints, 3))
    V[la] = [math.radians(-140), 0.0, 0.0]
    V[ua] = [0.0, 0.0, math.radians(70)]
    local = ik.local_from_params(SK, V)
    world = SK.joint_positions(local)
    hand = SK.index("LeftHand")
    px = pixels(path, world)
    names = {"LeftLowerArm": la, "LeftHand": hand, "RightHand": SK.index("RightHand"),
             "Head": SK.index("Head")}
    tfile = write_json(tmp_path / "targets.json", {
        "image": {"width": SIZE[0], "height": SIZE[1]},
        "targets": {n: px[j].tolist() for n, j in names.items()}})
    # the file's own limits: the elbow may bend only 0..60 degrees, about the demo's axis
    demo = resolve_limits("humanoid", SK.parents, SK.rest_local, SK.joints)
    elbow_axis = demo.limits[SK.joints[la]].axis
    lfile = write_json(tmp_path / "limits.json", {"preset": "humanoid", "joints": {
        "LeftLowerArm": {"kind": "hinge", "axis": elbow_axis.tolist(), "range_deg": [0, 60]},
        "LeftUpperArm": {"cone": {"half_angle_deg": 50}, "twist_deg": [-20, 20]},
        "RightToe": None}})
    out_layer = tmp_path / "pose.usda"
    code = main(["pose", "--stage", str(path), "--camera", "/Cam", "--targets", tfile,
                 "--variant", "k1", "--limits", lfile, "-o", str(out_layer), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    assert out["limits"] == len(DEMO_PARTS) - 1
    assert sorted(out["limits_from_file"]) == sorted(
        SK.joints[SK.index(n)] for n in ("LeftLowerArm", "LeftUpperArm", "RightToe"))
    assert len(out["limits_preset"]) == len(DEMO_PARTS)
    # round trip: the pose layer (reopened) holds the limits on the Skeleton
    fresh = Usd.Stage.Open(str(out_layer))
    back = read_joint_limits(fresh.GetPrimAtPath(skel_path))
    assert SK.joints[SK.index("RightToe")] not in back and len(back) == len(DEMO_PARTS) - 1
    hinge = back[SK.joints[la]]
    assert hinge.kind == "hinge" and np.allclose(hinge.axis, elbow_axis, atol=1e-12)
    assert np.allclose(hinge.hinge_range, (0.0, math.radians(60)), atol=1e-12)
    shoulder = back[SK.joints[ua]]
    seg = SK.rest_local[la][3, :3] / np.linalg.norm(SK.rest_local[la][3, :3])
    assert shoulder.kind == "ball" and np.allclose(shoulder.axis, seg, atol=1e-12)
    angles = np.degrees(np.arccos(np.clip(shoulder.cone.points @ seg, -1, 1)))
    assert np.allclose(angles, 50.0, atol=1e-9)
    assert np.allclose(shoulder.cone.twist_min, math.radians(-20))
    assert np.allclose(shoulder.cone.twist_max, math.radians(20))
    # the stage itself is not changed
    base = Usd.Stage.Open(str(path))
    assert read_joint_limits(base.GetPrimAtPath(skel_path)) == {}
    # the solved pose (read back from the written animation) is inside the limits: the elbow
    # bends at most 60 degrees although the targets ask for 140
    anim_local = read_skel_animation(fresh, out["animation"], SK)
    pos = SK.joint_positions(anim_local)
    bend = np.degrees(np.arccos(np.clip(
        (pos[la] - pos[ua]) @ (pos[hand] - pos[la])
        / np.linalg.norm(pos[la] - pos[ua]) / np.linalg.norm(pos[hand] - pos[la]), -1, 1)))
    assert bend <= 60.0 + 1e-3 and bend > 30.0
    # and the upper arm stays within 50 degrees of its rest direction, in its parent's frame
    rest_pos = SK.joint_positions()
    clav = SK.parents[ua]
    w_rest, w_pose = SK.world_transforms(SK.rest_local), SK.world_transforms(anim_local)
    d0 = (rest_pos[la] - rest_pos[ua]) @ np.linalg.inv(w_rest[clav][:3, :3])
    d1 = (pos[la] - pos[ua]) @ np.linalg.inv(w_pose[clav][:3, :3])
    swing = np.degrees(np.arccos(d0 @ d1 / np.linalg.norm(d0) / np.linalg.norm(d1)))
    assert swing <= 50.0 + 1e-3


def test_cli_bad_limits_file_exits_2(tmp_path, capsys):
    path = tmp_path / "character.usda"
    stage = Usd.Stage.CreateNew(str(path))
    write_figure(stage, build_figure("small"))
    camera(stage, "/Cam", [0.3, 1.2, 4.0], [0.0, 1.0, 0.0])
    stage.GetRootLayer().Save()
    del stage
    tfile = write_json(tmp_path / "targets.json", {"image": {"width": 64, "height": 64},
                                                   "targets": {"LeftHand": [10, 10]}})
    lfile = write_json(tmp_path / "limits.json", {"joints": {"Nope": {"kind": "ball"}}})
    code = main(["pose", "--stage", str(path), "--camera", "/Cam", "--targets", tfile,
                 "--variant", "k1", "--limits", lfile])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert lfile in err and 'joints["Nope"]' in err


def test_cli_limits_on_the_real_bcn_character(tmp_path, capsys):
    """`vdusd pose --limits` on the Blender-exported, Z-up BCN character: the preset (told the
    stage's up axis) maps its B_* joints, a LIMITS.json entry narrows the left knee, and the
    solved pose read back from the written SkelAnimation keeps the knee within it."""
    layer = Sdf.Layer.CreateNew(str(tmp_path / "shot.usda"))
    layer.subLayerPaths.append(str(BCN))
    layer.pseudoRoot.SetInfo("upAxis", "Z")
    layer.pseudoRoot.SetInfo("metersPerUnit", 1.0)
    stage = Usd.Stage.Open(layer)
    skel_path = "/root/_dummy_root/skin"
    sk = read_skeleton(stage, skel_path)
    centre_of = sk.joint_positions().mean(axis=0)
    c = centre_of + np.array([0.8, -3.0, 0.3])
    fwd = (centre_of - c) / np.linalg.norm(centre_of - c)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3], m[3, :3] = right, np.cross(right, fwd), -fwd, c
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.AddTransformOp().Set(Gf.Matrix4d(m.tolist()))
    cam.CreateFocalLengthAttr(30.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(36.0 * SIZE[1] / SIZE[0])
    layer.Save()
    skel_xf = np.array(UsdGeom.Xformable(stage.GetPrimAtPath(skel_path))
                       .ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
    del stage

    def idx(leaf: str) -> int:
        return next(i for i, j in enumerate(sk.joints) if j.endswith(leaf))

    # the sketch: the left knee bent 70 degrees, the right elbow 80, about the preset's axes
    preset = resolve_limits("humanoid", sk.parents, sk.rest_local, sk.joints, up=(0, 0, 1))
    knee, elbow = idx("B_Knee_Left"), idx("B_ForeArm_Right")
    V = np.zeros((len(sk.joints), 3))
    V[knee] = preset.limits[sk.joints[knee]].axis * math.radians(70)
    V[elbow] = preset.limits[sk.joints[elbow]].axis * math.radians(80)
    posed = sk.joint_positions(ik.local_from_params(sk, V))
    world = np.hstack([posed, np.ones((len(posed), 1))]) @ skel_xf
    px = pixels(tmp_path / "shot.usda", world[:, :3])
    leaves = ["B_Knee_Left", "B_Ankle_Left", "B_Toe_Left", "B_ForeArm_Right", "B_Hand_Right",
              "B_Neck", "B_Ankle_Right", "B_Hand_Left"]
    tfile = write_json(tmp_path / "targets.json", {
        "image": {"width": SIZE[0], "height": SIZE[1]},
        "targets": {n: px[idx(n)].tolist() for n in leaves}})
    # with the preset alone the sketch is reachable
    code = main(["pose", "--stage", str(tmp_path / "shot.usda"), "--camera", "/Cam",
                 "--targets", tfile, "--variant", "kick", "--limits", "humanoid",
                 "-o", str(tmp_path / "pose.usdc"), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["rms_px"] < 0.5
    assert len(out["limits_preset"]) == out["limits"] == 21
    pose_stage = Usd.Stage.Open(str(tmp_path / "pose.usdc"))
    back = read_joint_limits(pose_stage.GetPrimAtPath(skel_path))
    assert set(back) == set(preset.limits)
    # a LIMITS.json narrowing the knee to 0..40 degrees wins over the sketch
    lfile = write_json(tmp_path / "limits.json", {"preset": "humanoid", "joints": {
        "B_Knee_Left": {"kind": "hinge", "axis": preset.limits[sk.joints[knee]].axis.tolist(),
                        "range_deg": [0, 40]}}})
    code = main(["pose", "--stage", str(tmp_path / "shot.usda"), "--camera", "/Cam",
                 "--targets", tfile, "--variant", "kick40", "--limits", lfile,
                 "-o", str(tmp_path / "pose40.usdc"), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["limits_from_file"] == [sk.joints[knee]]
    fresh = Usd.Stage.Open(str(tmp_path / "pose40.usdc"))
    local = read_skel_animation(fresh, out["animation"], sk)
    w_rest, w_pose = sk.world_transforms(sk.rest_local), sk.world_transforms(local)
    ankle = idx("B_Ankle_Left")
    hip = sk.parents[knee]

    def shin(w):  # the shin's direction in the thigh's frame
        return (w[ankle][3, :3] - w[knee][3, :3]) @ np.linalg.inv(w[hip][:3, :3])

    a, b = shin(w_rest), shin(w_pose)
    bend = math.degrees(math.acos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))
    assert 30.0 < bend <= 40.0 + 1e-3
