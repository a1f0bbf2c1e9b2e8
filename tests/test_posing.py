"""View-dependent posing (Algorithm 3.1): back-projection, posing known poses seen through known
cameras, interactive refinement, writing the key pose (checked against UsdSkel) and the CLI."""

from __future__ import annotations

import hashlib
import json
import math

import numpy as np
import pytest
from conftest import look_at_usd_camera
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

import vdusd  # noqa: F401  (registers the plugin)
from vdusd.authoring.posing import ik
from vdusd.authoring.posing.reach_cone import humanoid_limits, write_joint_limits
from vdusd.authoring.posing.skeleton import read_skel_animation
from vdusd.authoring.posing.view_pose import (
    PosingSettings,
    ViewDependentPoser,
    plan_chains,
    pose_from_targets,
    write_pose,
)
from vdusd.camera import matrix as cameras
from vdusd.camera.rays import nearest_point_on_ray, pixel_rays
from vdusd.cli import main
from vdusd.demo.figure import build_figure, figure_skeleton, write_figure
from vdusd.errors import VdError
from vdusd.schema.pose_variants import make_rest_variant, read_pose_variants

SK = figure_skeleton()
J = SK.num_joints
LIMITS = humanoid_limits(SK.parents, SK.rest_local, SK.joints)
LIM_IDX = ik.limits_by_index(SK, LIMITS)
K = np.array([[1400.0, 0.0, 960.0], [0.0, 1400.0, 540.0], [0.0, 0.0, 1.0]])
SIZE = (1920, 1080)


def camera(center, target=(0.0, 1.0, 0.0)) -> np.ndarray:
    C = np.asarray(center, dtype=float)
    R = cameras.look_at_matrix(C, np.asarray(target, float))
    return cameras.compose(K, R, -R @ C)


def random_valid_pose(rng: np.random.Generator, scale: float) -> np.ndarray:
    """Exponential maps (J, 3) strictly inside the humanoid limits (rejection sampling)."""
    V = np.zeros((J, 3))
    V[0] = rng.normal(scale=0.3, size=3)
    for j, lim in LIM_IDX.items():
        for _ in range(200):
            v = lim.dof_basis @ rng.normal(scale=scale, size=lim.dof_basis.shape[1])
            if lim.violation(v) is None and np.allclose(lim.enforce(v), v):
                V[j] = v
                break
    return V


def project(P, X):
    return cameras.project(P, X)


# ------------------------------------------------------------------------ back-projection

def _line_foot(P, pixel, E):
    """Ground truth: foot of the perpendicular from E on the pixel's ray, from the camera
    centre (null vector of P) and the direction M⁻¹ [u, v, 1]."""
    M = P[:, :3]
    C = -np.linalg.solve(M, P[:, 3])
    d = np.linalg.solve(M, [pixel[0], pixel[1], 1.0])
    return C + ((E - C) @ d) / (d @ d) * d


def test_nearest_point_on_ray_finite_camera():
    rng = np.random.default_rng(0)
    P = camera([1.5, 1.2, 3.0]) * 3.7  # scale is irrelevant
    pix = rng.uniform([0, 0], SIZE, size=(200, 2))
    E = rng.normal(scale=0.8, size=(200, 3)) + [0, 1, 0]
    X = nearest_point_on_ray(P, pix, E)
    assert np.allclose(project(P, X), pix, atol=1e-8)
    truth = np.array([_line_foot(P, p, e) for p, e in zip(pix, E, strict=True)])
    assert np.allclose(X, truth, atol=1e-10)
    # moving the result along the ray only increases the distance to E
    o, d = pixel_rays(P, pix)
    for t in (-1e-3, 1e-3):
        assert np.all(np.linalg.norm(X + t * d - E, axis=1) > np.linalg.norm(X - E, axis=1))
    assert np.allclose(o, o[0]) and np.allclose(P @ np.append(o[0], 1.0), 0.0, atol=1e-9)
    # rays point toward the points in front of the camera
    assert np.all(cameras.depths(P, o + d) > 0)


def test_nearest_point_on_ray_affine_camera():
    R = cameras.look_at_matrix(np.array([0.0, 1.0, 5.0]), np.array([0.0, 1.0, 0.0]))
    P = cameras.compose_affine(300.0, 310.0, 2.0, R, np.array([960.0 / 300, 540.0 / 310]))
    assert cameras.is_affine(P)
    rng = np.random.default_rng(1)
    pix = rng.uniform([0, 0], SIZE, size=(50, 2))
    E = rng.normal(size=(50, 3))
    X = nearest_point_on_ray(P, pix, E)
    assert np.allclose(project(P, X), pix, atol=1e-8)
    d = np.cross(P[0, :3], P[1, :3])
    d /= np.linalg.norm(d)  # direction of projection
    assert np.allclose((X - E) @ d, 0.0, atol=1e-10)
    _, dirs = pixel_rays(P, pix)
    assert np.allclose(np.abs(dirs @ d), 1.0)


def test_nearest_point_on_ray_rejects_bad_input():
    with pytest.raises(VdError):
        nearest_point_on_ray(np.zeros((3, 3)), np.zeros((1, 2)), np.zeros((1, 3)))
    with pytest.raises(VdError):
        nearest_point_on_ray(camera([0, 1, 3]), np.zeros((2, 2)), np.zeros((3, 3)))


# ------------------------------------------------------------------------ posing

def test_short_chains_reach_their_targets_within_half_a_pixel():
    """A known left-arm pose seen through a known camera; the targets are the projections of
    the clavicle-to-hand joints: short chains, reprojection error <= 0.5 px."""
    rng = np.random.default_rng(2)
    P = camera([1.8, 1.4, 3.2])
    arm = [SK.index(n) for n in ("LeftClavicle", "LeftUpperArm", "LeftLowerArm", "LeftHand")]
    for _ in range(5):
        V = np.zeros((J, 3))
        full = random_valid_pose(rng, 0.6)
        V[arm] = full[arm]
        gt = SK.joint_positions(ik.local_from_params(SK, V))
        targets = {j: project(P, gt[j][None])[0] for j in arm}
        res = pose_from_targets(SK, P, targets, limits=LIMITS)
        assert res.max_px <= 0.5, res.errors_px
        for j in arm:
            assert LIM_IDX[j].violation(res.params[j]) is None


def test_whole_figure_from_all_joint_projections():
    rng = np.random.default_rng(3)
    errors, violations = [], 0
    for k in range(6):
        P = camera([3.0 * math.cos(k), 1.0 + 0.3 * k, 3.0 * math.sin(k) + 0.5])
        V = random_valid_pose(rng, 0.35)
        gt = SK.joint_positions(ik.local_from_params(SK, V))
        px = project(P, gt)
        res = pose_from_targets(SK, P, {j: px[j] for j in range(J)}, limits=LIMITS)
        errors += list(res.errors_px.values())
        violations += sum(LIM_IDX[j].violation(res.params[j]) is not None for j in LIM_IDX)
        assert np.all(np.isfinite(res.local))
    errors = np.array(errors)
    assert violations == 0
    assert np.median(errors) <= 0.01
    assert np.mean(errors <= 0.5) >= 0.95


def test_joints_without_targets_keep_their_pose():
    rng = np.random.default_rng(4)
    P = camera([2.0, 1.5, 3.0])
    start = random_valid_pose(rng, 0.3)
    start_local = ik.local_from_params(SK, start)
    goal = start.copy()
    leg = [SK.index(n) for n in ("LeftUpperLeg", "LeftLowerLeg", "LeftFoot")]
    goal[leg] = random_valid_pose(rng, 0.5)[leg]
    gt = SK.joint_positions(ik.local_from_params(SK, goal))
    targets = {SK.index("LeftLowerLeg"): project(P, gt[[SK.index("LeftLowerLeg")]])[0],
               SK.index("LeftToe"): project(P, gt[[SK.index("LeftToe")]])[0]}
    res = pose_from_targets(SK, P, targets, limits=LIMITS, pose=start_local)
    assert res.max_px <= 0.5
    moved = {SK.index(n) for n in ("Hips", "LeftUpperLeg", "LeftLowerLeg", "LeftFoot")}
    for j in range(J):
        if j not in moved:  # untouched joints: the same local transform, bit for bit
            assert np.allclose(res.local[j], start_local[j], atol=1e-12), SK.joints[j]


def test_interactive_refinement_resolves_only_what_moved():
    rng = np.random.default_rng(5)
    P = camera([-2.0, 1.3, 3.5])
    V = random_valid_pose(rng, 0.3)
    gt = SK.joint_positions(ik.local_from_params(SK, V))
    px = project(P, gt)
    poser = ViewDependentPoser(SK, P, limits=LIMITS)
    poser.set_targets({j: px[j] for j in range(J)})
    first = poser.solve()
    before = poser.params.copy()
    hand = SK.index("RightHand")
    new_px = px[hand] + [25.0, -18.0]
    res = poser.move_target("RightHand", new_px)
    assert res.errors_px[SK.joints[hand]] <= 0.5
    right_arm = {SK.index(n) for n in ("RightClavicle", "RightUpperArm", "RightLowerArm")}
    for j in range(J):
        if j not in right_arm:
            assert np.array_equal(poser.params[j], before[j]), SK.joints[j]
    # the targets above the moved one are still met
    for name in ("Hips/Spine", "Hips/Spine/Chest/RightClavicle"):
        assert res.errors_px[name] <= max(0.5, first.errors_px[name] + 1e-6)


def test_pose_chain_drags_a_part_the_sketch_does_not_show():
    poser = ViewDependentPoser(SK, camera([2.0, 1.0, 3.0]), limits=LIMITS)
    toe = SK.index("LeftToe")
    goal = SK.joint_positions()[toe] + [0.0, 0.25, 0.1]
    res = poser.pose_chain("LeftUpperLeg", "LeftToe", goal)
    assert res.distances[0] < 1e-6
    assert np.allclose(poser.joint_positions()[toe], goal, atol=1e-6)


def test_book_literal_point_mode_converges_on_long_chains():
    rng = np.random.default_rng(6)
    P = camera([2.5, 1.5, 2.5])
    V = np.zeros((J, 3))
    arm = [SK.index(n) for n in ("LeftClavicle", "LeftUpperArm", "LeftLowerArm")]
    V[arm] = random_valid_pose(rng, 0.4)[arm]
    gt = SK.joint_positions(ik.local_from_params(SK, V))
    hand = SK.index("LeftHand")
    res = pose_from_targets(SK, P, {hand: project(P, gt[[hand]])[0]},
                            settings=PosingSettings(mode="point", rounds=20))
    assert res.max_px <= 0.5


def test_chain_planning_is_root_outwards_and_merges_underactuated_groups():
    groups = plan_chains(SK, list(range(J)), LIM_IDX)
    depth = SK.depths()
    assert [depth[g.base] for g in groups] == sorted(depth[g.base] for g in groups)
    knee_group = next(g for g in groups if SK.index("LeftFoot") in g.effectors)
    # the knee hinge (1 DOF) cannot place the ankle alone: solved with the thigh
    assert knee_group.base == SK.index("LeftUpperLeg")
    assert set(knee_group.dofs) == {SK.index("LeftUpperLeg"), SK.index("LeftLowerLeg")}
    for g in groups:  # chains never span branches: every dof is an ancestor of an effector
        for k in g.dofs:
            assert any(k in SK.chain(g.base, e) for e in g.effectors)


def test_affine_camera_posing():
    rng = np.random.default_rng(9)
    R = cameras.look_at_matrix(np.array([3.0, 1.5, 2.0]), np.array([0.0, 1.0, 0.0]))
    P = cameras.compose_affine(500.0, 500.0, 0.0, R, np.array([1.9, 1.1]))
    V = random_valid_pose(rng, 0.35)
    px = project(P, SK.joint_positions(ik.local_from_params(SK, V)))
    res = pose_from_targets(SK, P, {j: px[j] for j in range(J)}, limits=LIMITS)
    errors = np.array(list(res.errors_px.values()))
    assert np.median(errors) <= 0.01 and np.mean(errors <= 0.5) >= 0.9


def test_out_of_reach_target_ends_finite_and_within_limits():
    P = camera([0.0, 1.3, 3.5])
    hand = SK.index("LeftHand")
    targets = {hand: [1900.0, 20.0]}  # far beyond the arm's reach on the image
    res = pose_from_targets(SK, P, targets, limits=LIMITS)
    assert np.all(np.isfinite(res.local))
    for j, lim in LIM_IDX.items():
        assert lim.violation(res.params[j]) is None
    rest_err = np.linalg.norm(project(P, SK.joint_positions()[[hand]])[0] - targets[hand])
    assert res.errors_px[SK.joints[hand]] < rest_err  # got as close as it could


def test_bad_targets_are_rejected():
    poser = ViewDependentPoser(SK, camera([2, 1, 3]))
    with pytest.raises(VdError, match="finite pixel"):
        poser.set_targets({"LeftHand": [np.nan, 3.0]})
    with pytest.raises(VdError, match="no joint"):
        poser.set_targets({"Tail": [1.0, 2.0]})
    with pytest.raises(VdError, match="3x4"):
        ViewDependentPoser(SK, np.eye(3))


# ------------------------------------------------------------------------ USD

def usd_camera(stage, path, center, target=(0.0, 1.0, 0.0)):
    """A UsdGeomCamera at `center` looking at `target` (independent of vdusd.camera.matrix)."""
    return look_at_usd_camera(stage, path, center, target, size=SIZE)


def gf_matrix(path, camera_path="/Cam") -> np.ndarray:
    """World → clip matrix of a USD camera straight from Gf.Frustum (view · projection)."""
    stage = Usd.Stage.Open(str(path))
    fr = UsdGeom.Camera(stage.GetPrimAtPath(camera_path)).GetCamera(
        Usd.TimeCode.Default()).frustum
    return np.array(fr.ComputeViewMatrix()) @ np.array(fr.ComputeProjectionMatrix())


def gf_pixels(m: np.ndarray, world: np.ndarray) -> np.ndarray:
    """Ground-truth pixels of world points through a Gf world → clip matrix (NDC → pixels)."""
    h = np.hstack([world, np.ones((len(world), 1))]) @ m
    ndc = h[:, :2] / h[:, 3:4]
    return np.column_stack([(ndc[:, 0] + 1) * 0.5 * SIZE[0], (1 - ndc[:, 1]) * 0.5 * SIZE[1]])


@pytest.fixture(scope="module")
def figure():
    return build_figure("small")


def make_character(path, figure, *, offset=(0.4, 0.0, -0.6), limits=True):
    """Write the figure (SkelRoot moved by `offset`), a camera /Cam and the humanoid limits to
    `path`; nothing stays open, so later opens read the file from disk."""
    stage = Usd.Stage.CreateNew(str(path))
    mesh_path, skel_path = write_figure(stage, figure)
    root = UsdGeom.Xformable(stage.GetPrimAtPath("/Character"))
    root.AddTranslateOp().Set(Gf.Vec3d(*offset))
    usd_camera(stage, "/Cam", np.array([2.2, 1.6, 3.0]) + offset,
               np.array([0.0, 1.0, 0.0]) + offset)
    if limits:
        write_joint_limits(stage.GetPrimAtPath(skel_path), LIMITS)
    stage.GetRootLayer().Save()
    del stage
    return str(mesh_path), str(skel_path)


def open_fresh(path) -> Usd.Stage:
    """Open `path` from disk (reloading a layer that is still in the registry)."""
    layer = Sdf.Layer.Find(str(path))
    if layer is not None:
        layer.Reload(force=True)
    return Usd.Stage.Open(str(path))


def usdskel_points(stage, skel_path, mesh_path, anim_path, select=None):
    """UsdSkel's own skinning of the mesh's composed points (with pose variant `select`
    selected, when given) with `anim_path` bound — both set in the session layer."""
    with Usd.EditContext(stage, stage.GetSessionLayer()):
        UsdSkel.BindingAPI.Apply(stage.GetPrimAtPath(skel_path)).CreateAnimationSourceRel() \
            .SetTargets([Sdf.Path(anim_path)])
        if select is not None:
            stage.GetPrimAtPath(mesh_path).GetVariantSets().GetVariantSet("vdPose") \
                .SetVariantSelection(select)
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(stage.GetPrimAtPath("/Character")), Usd.PrimDefaultPredicate)
    skel_q = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath(skel_path)))
    skin_q = cache.GetSkinningQuery(stage.GetPrimAtPath(mesh_path))
    xf = skel_q.ComputeSkinningTransforms(Usd.TimeCode.Default())
    base = Vt.Vec3fArray(UsdGeom.Mesh(stage.GetPrimAtPath(mesh_path)).GetPointsAttr().Get())
    assert skin_q.ComputeSkinnedPoints(xf, base, Usd.TimeCode.Default())
    return np.array(base)


def test_written_pose_equals_usdskel_skinning(tmp_path, figure):
    path = tmp_path / "character.usda"
    mesh_path, skel_path = make_character(path, figure)
    stage = Usd.Stage.Open(str(path))
    rng = np.random.default_rng(7)
    V = random_valid_pose(rng, 0.4)
    local = ik.local_from_params(SK, V)
    info = write_pose(stage, skel_path, "keyA", local)
    stage.GetRootLayer().Save()
    del stage
    fresh = open_fresh(path)
    _, pts = read_pose_variants(fresh.GetPrimAtPath(mesh_path), ["keyA"])
    ref = usdskel_points(fresh, skel_path, mesh_path, info.animation)
    assert np.abs(pts[0] - ref).max() < 1e-5
    # the animation holds the pose
    anim = UsdSkel.Animation(fresh.GetPrimAtPath(info.animation))
    assert list(anim.GetJointsAttr().Get()) == list(SK.joints)
    assert info.meshes == [mesh_path]


def test_write_pose_skins_the_base_pose_whatever_is_selected(tmp_path, figure):
    """With the base pose moved into the `rest` variant and another key pose selected, a new
    key pose is still skinned from the base points (checked against UsdSkel with `rest`)."""
    path = tmp_path / "character.usda"
    mesh_path, skel_path = make_character(path, figure)
    layer = Sdf.Layer.FindOrOpen(str(path))
    make_rest_variant(layer, mesh_path)
    layer.Save()
    stage = Usd.Stage.Open(str(path))
    rng = np.random.default_rng(10)
    write_pose(stage, skel_path, "keyA", ik.local_from_params(SK, random_valid_pose(rng, 0.4)))
    stage.GetPrimAtPath(mesh_path).GetVariantSets().GetVariantSet("vdPose") \
        .SetVariantSelection("keyA")
    info = write_pose(stage, skel_path, "keyB",
                      ik.local_from_params(SK, random_valid_pose(rng, 0.4)))
    with pytest.raises(VdError, match="reserved"):
        write_pose(stage, skel_path, "rest", SK.rest_local)
    stage.GetRootLayer().Save()
    del stage, layer
    fresh = open_fresh(path)
    _, pts = read_pose_variants(fresh.GetPrimAtPath(mesh_path), ["keyB"])
    ref = usdskel_points(fresh, skel_path, mesh_path, info.animation, select="rest")
    assert np.abs(pts[0] - ref).max() < 1e-5


def test_cli_end_to_end(tmp_path, figure, capsys):
    path = tmp_path / "character.usda"
    mesh_path, skel_path = make_character(path, figure)
    cam = gf_matrix(path)
    offset = np.array([0.4, 0.0, -0.6])
    rng = np.random.default_rng(8)
    V = random_valid_pose(rng, 0.3)
    gt_world = SK.joint_positions(ik.local_from_params(SK, V)) + offset
    px = gf_pixels(cam, gt_world)
    names = ["Hips/Spine", "Chest", "Neck", "Head", "LeftUpperArm", "LeftLowerArm", "LeftHand",
             "RightUpperArm", "RightLowerArm", "RightHand", "LeftLowerLeg", "LeftFoot",
             "RightLowerLeg", "RightFoot"]
    targets = {n: px[SK.index(n.rsplit("/", 1)[-1])].tolist() for n in names}
    tfile = tmp_path / "targets.json"
    tfile.write_text(json.dumps({"image": {"width": SIZE[0], "height": SIZE[1]},
                                 "targets": targets}))
    code = main(["pose", "--stage", str(path), "--camera", "/Cam", "--targets", str(tfile),
                 "--variant", "sketch1", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    assert out["variant"] == "sketch1" and out["iterations"] > 0
    assert out["max_px"] <= 0.5 and out["rms_px"] <= out["max_px"]
    assert len(out["errors_px"]) == len(names) and out["limits"] == len(LIMITS)
    fresh = open_fresh(path)
    _, pts = read_pose_variants(fresh.GetPrimAtPath(mesh_path), ["sketch1"])
    ref = usdskel_points(fresh, skel_path, mesh_path, out["animation"])
    assert np.abs(pts[0] - ref).max() < 1e-5
    # the written animation's joints, seen through the USD camera (Gf), land on the targets
    anim_local = read_skel_animation(fresh, out["animation"], SK)
    seen = gf_pixels(cam, SK.joint_positions(anim_local) + offset)
    for n in names:
        assert np.linalg.norm(seen[SK.index(n.rsplit("/", 1)[-1])] - targets[n]) <= 0.5

    # human-readable output, and -o writes a separate layer that sublayers the stage
    layer_out = tmp_path / "pose_layer.usda"
    code = main(["pose", "--stage", str(path), "--camera", "/Cam", "--targets", str(tfile),
                 "--variant", "sketch2", "-o", str(layer_out)])
    text = capsys.readouterr().out
    assert code == 0 and "Hips/Spine/Chest/Neck/Head:" in text and " px" in text
    layer = Sdf.Layer.FindOrOpen(str(layer_out))
    assert list(layer.subLayerPaths) == ["character.usda"]
    over = open_fresh(layer_out)
    _, pts2 = read_pose_variants(over.GetPrimAtPath(mesh_path), ["sketch2"])
    assert np.allclose(pts2[0], pts[0], atol=1e-6)
    assert "sketch2" not in open_fresh(path).GetPrimAtPath(mesh_path) \
        .GetVariantSets().GetVariantSet("vdPose").GetVariantNames()


def _digest(p):
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.mark.parametrize("case", ["joint", "json", "camera", "size", "variant", "pixel",
                                  "stage"])
def test_cli_bad_input_exits_2_and_writes_nothing(tmp_path, figure, capsys, case):
    path = tmp_path / "character.usda"
    make_character(path, figure, limits=False)
    good = {"image": {"width": SIZE[0], "height": SIZE[1]},
            "targets": {"LeftHand": [1000.0, 500.0]}}
    args = {"camera": "/Cam", "variant": "k", "stage": str(path)}
    data = good
    if case == "joint":
        data = {**good, "targets": {"Tail": [1.0, 2.0]}}
    elif case == "size":
        data = {"targets": good["targets"]}
    elif case == "pixel":
        data = {**good, "targets": {"LeftHand": [1.0, "x"]}}
    elif case == "camera":
        args["camera"] = "/Character/Body"
    elif case == "variant":
        args["variant"] = "not a name"
    elif case == "stage":
        args["stage"] = str(tmp_path / "missing.usda")
    tfile = tmp_path / "t.json"
    tfile.write_text("{not json" if case == "json" else json.dumps(data))
    before = _digest(path)
    out = tmp_path / "out.usda"
    code = main(["pose", "--stage", args["stage"], "--camera", args["camera"], "--targets",
                 str(tfile), "--variant", args["variant"], "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "error:" in err
    assert _digest(path) == before
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


# ------------------------------------------------------------------------ Python API on prims

def _cli_targets(tmp_path, path, rng_seed=11):
    """Targets file of a random valid pose's joint projections through /Cam (ground truth from
    Gf), keyed by unique joint names; returns (file, {name: pixel}, names)."""
    cam = gf_matrix(path)
    offset = np.array([0.4, 0.0, -0.6])
    V = random_valid_pose(np.random.default_rng(rng_seed), 0.3)
    px = gf_pixels(cam, SK.joint_positions(ik.local_from_params(SK, V)) + offset)
    names = ["Chest", "Head", "LeftLowerArm", "LeftHand", "RightHand", "LeftFoot", "RightFoot"]
    targets = {n: px[SK.index(n)].tolist() for n in names}
    tfile = tmp_path / "targets.json"
    tfile.write_text(json.dumps({"image": {"width": SIZE[0], "height": SIZE[1]},
                                 "targets": targets}))
    return tfile, targets, cam, offset


def test_author_key_pose_on_prims_equals_the_cli_pose(tmp_path, figure, capsys):
    """The library entry point, given the Skeleton and Camera prims, writes the same
    SkelAnimation as `vdusd pose` (both reopened in fresh stages), and its joints land on the
    targets seen through the USD camera (Gf ground truth)."""
    from vdusd.authoring.posing.key_pose import KeyPoseResult, author_key_pose
    from vdusd.authoring.posing.targets import read_targets_file

    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    cli_path, lib_path = tmp_path / "a" / "character.usda", tmp_path / "b" / "character.usda"
    mesh_path, skel_path = make_character(cli_path, figure)
    make_character(lib_path, figure)
    tfile, targets, cam, offset = _cli_targets(tmp_path, cli_path)
    assert main(["pose", "--stage", str(cli_path), "--camera", "/Cam", "--targets", str(tfile),
                 "--variant", "k", "-o", str(tmp_path / "a" / "pose.usda"), "--json"]) == 0
    cli = json.loads(capsys.readouterr().out)

    stage = Usd.Stage.Open(str(lib_path))
    result = author_key_pose(UsdSkel.Skeleton(stage.GetPrimAtPath(skel_path)),
                             stage.GetPrimAtPath("/Cam"), read_targets_file(tfile), "k",
                             output=tmp_path / "b" / "pose.usda")
    assert isinstance(result, KeyPoseResult)
    assert capsys.readouterr() == ("", "")  # library code never prints
    assert result.output == tmp_path / "b" / "pose.usda"
    assert (result.skeleton, result.meshes) == (skel_path, [mesh_path])
    assert result.animation == cli["animation"] == "/Character/VdPoses/k"
    assert len(result.solution.limits) == len(LIMITS) == cli["limits"]
    assert result.warnings == result.solution.warnings
    assert set(result.solution.pose.errors_px) == {
        next(j for j in SK.joints if j.endswith("/" + n) or j == n) for n in targets}

    fresh_cli, fresh_lib = (open_fresh(tmp_path / d / "pose.usda") for d in ("a", "b"))
    anim_cli = read_skel_animation(fresh_cli, cli["animation"], SK)
    anim_lib = read_skel_animation(fresh_lib, result.animation, SK)
    np.testing.assert_allclose(anim_lib, anim_cli, atol=1e-12)
    seen = gf_pixels(cam, SK.joint_positions(anim_lib) + offset)
    for n, px in targets.items():
        assert np.linalg.norm(seen[SK.index(n)] - px) <= 0.5
    # the pose variant equals UsdSkel's skinning by the written animation
    _, pts = read_pose_variants(fresh_lib.GetPrimAtPath(mesh_path), ["k"])
    ref = usdskel_points(fresh_lib, skel_path, mesh_path, result.animation)
    assert np.abs(pts[0] - ref).max() < 1e-5
    assert list(Sdf.Layer.FindOrOpen(str(result.output)).subLayerPaths) == ["character.usda"]


def test_solve_key_pose_writes_nothing_and_returns_its_warnings(tmp_path, figure):
    """solve_key_pose with a targets mapping (joint suffixes and an index) authors nothing; its
    warnings name what hides the pose variant (the figure's points are authored on the mesh)."""
    from vdusd.authoring.posing.key_pose import solve_key_pose, write_key_pose

    path = tmp_path / "character.usda"
    mesh_path, skel_path = make_character(path, figure)
    _, targets, _, _ = _cli_targets(tmp_path, path)
    mapping = {"Neck/Head": targets["Head"], SK.index("LeftHand"): targets["LeftHand"]}
    stage = Usd.Stage.Open(str(path))
    before = stage.GetRootLayer().ExportToString()
    sol = solve_key_pose(stage.GetPrimAtPath(skel_path), stage.GetPrimAtPath("/Cam"), mapping,
                         image_size=SIZE, use_limits=False)
    assert stage.GetRootLayer().ExportToString() == before
    assert sol.limits == {} and sol.meshes == [mesh_path]
    assert sorted(sol.targets) == sorted([SK.index("Head"), SK.index("LeftHand")])
    expected = cameras.camera_matrix_from_usd(
        stage.GetPrimAtPath("/Cam"), image_size=SIZE,
        frame_xform=np.array(UsdGeom.XformCache().GetLocalToWorldTransform(
            stage.GetPrimAtPath(skel_path))))
    np.testing.assert_allclose(sol.camera_matrix, expected)
    hidden = [w for w in sol.warnings if "authored outside the 'vdPose' variant set" in w]
    assert len(hidden) == 1 and hidden[0].startswith(f"{mesh_path}.points")
    # written into the stage's own file when no output is given
    res = write_key_pose(sol, "solo")
    assert res.output == path
    fresh = open_fresh(path)
    assert "solo" in fresh.GetPrimAtPath(mesh_path).GetVariantSets().GetVariantSet(
        "vdPose").GetVariantNames()
    np.testing.assert_allclose(read_skel_animation(fresh, res.animation, SK), sol.pose.local,
                               atol=1e-6)


def test_targets_file_and_joint_lookup(tmp_path):
    from vdusd.authoring.posing.targets import read_targets_file, resolve_joint, resolve_targets

    joints = list(SK.joints)
    head = next(j for j in joints if j.endswith("/Head"))
    assert resolve_joint(joints, head) == joints.index(head)
    assert resolve_joint(joints, "Neck/Head") == joints.index(head)
    with pytest.raises(VdError, match="no joint 'Tail'"):
        resolve_joint(joints, "Tail")
    with pytest.raises(VdError, match="ambiguous"):
        resolve_joint(["A/Hand", "B/Hand"], "Hand")
    f = tmp_path / "t.json"
    f.write_text(json.dumps({"image": {"width": 640, "height": 480}, "skeleton": "/S",
                             "points": [{"joint": "Head", "pixel": [1, 2]},
                                        {"world": [0, 0, 0], "pixel": [3, 4]}]}))
    t = read_targets_file(f)
    assert (t.targets, t.image_size, t.skeleton, t.file) == (
        {"Head": [1.0, 2.0]}, (640, 480), "/S", str(f))
    got = resolve_targets(joints, t.targets, file=str(f))
    assert list(got) == [joints.index(head)] and got[joints.index(head)].tolist() == [1.0, 2.0]
    with pytest.raises(VdError, match="finite pixel") as exc:
        resolve_targets(joints, {"Head": [1.0, "x"]}, file="t.json")
    assert "t.json" in str(exc.value)
