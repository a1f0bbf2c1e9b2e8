"""Tests of the procedural demo figure (vdusd.demo.figure)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from pxr import Gf, Usd, UsdGeom, UsdSkel, UsdValidation, Vt

import vdusd  # noqa: F401
from vdusd.authoring.posing import skeleton as sk
from vdusd.demo import figure as fg
from vdusd.errors import VdError

SIX = ("front", "back", "left", "right", "top", "bottom")


@pytest.fixture(scope="module")
def big() -> fg.Figure:
    return fg.build_figure()


@pytest.fixture(scope="module")
def small() -> fg.Figure:
    return fg.build_figure("small")


@pytest.fixture(scope="module")
def poses(small: fg.Figure) -> dict[str, np.ndarray]:
    return fg.demo_key_poses(small.skeleton)


def test_default_size_and_skeleton(big: fg.Figure) -> None:
    assert len(big.points) >= 20_000
    assert big.points.dtype == np.float32 and big.points.shape[1] == 3
    s = big.skeleton
    assert s.num_joints >= 20
    for name in ("Hips", "Spine", "Chest", "Neck", "Head"):
        assert name in s.names
    for side in ("Left", "Right"):
        for part in ("Clavicle", "UpperArm", "LowerArm", "Hand", "UpperLeg", "LowerLeg",
                     "Foot", "Toe"):
            assert side + part in s.names
    assert s.chain("Hips", "LeftHand").tolist() == [
        s.index(n) for n in ("Hips", "Spine", "Chest", "LeftClavicle", "LeftUpperArm",
                             "LeftLowerArm", "LeftHand")]
    # left/right mirror symmetry of the joints (x → -x)
    pos = s.joint_positions()
    for j, name in enumerate(s.names):
        if name.startswith("Left"):
            k = s.index(name.replace("Left", "Right"))
            np.testing.assert_allclose(pos[k], pos[j] * [-1, 1, 1], atol=1e-12)
    np.testing.assert_allclose(s.bind_world, s.rest_world(), atol=1e-12)


def test_standing_on_ground_facing_z(big: fg.Figure) -> None:
    p = big.points
    assert -1e-6 <= p[:, 1].min() < 3e-3  # on the floor, never below it
    assert 1.7 <= big.height <= 1.9
    assert abs(p[:, 0].mean()) < 1e-3  # centred on the origin in x
    assert abs(np.median(p[:, 2])) < 0.05
    names = list(big.part_names)
    nose = p[big.parts == names.index("Nose")].mean(axis=0)
    head = p[big.parts == names.index("Head")].mean(axis=0)
    assert nose[2] > head[2] + 0.05  # the face looks along +Z
    lhand = p[big.parts == names.index("LeftHand")].mean(axis=0)
    assert lhand[0] > 0.3  # character's left is +X
    # head on top, feet at the bottom
    assert head[1] > 1.55
    assert p[big.parts == names.index("LeftFoot"), 1].max() < 0.15


def test_mesh_closed_and_consistent(big: fg.Figure) -> None:
    tri = big.triangles
    assert np.all(big.face_vertex_counts == 3)
    assert tri.min() >= 0 and tri.max() < len(big.points)
    assert len(np.unique(tri)) == len(big.points)  # no unused points
    mesh = trimesh.Trimesh(big.points.astype(np.float64), tri, process=False)
    assert mesh.is_watertight
    assert mesh.is_winding_consistent
    assert np.all(mesh.area_faces > 1e-10)  # no degenerate triangles
    # every part is a closed surface wound outward: positive volume
    for i, name in enumerate(big.part_names):
        faces = tri[big.parts[tri[:, 0]] == i]
        assert np.all(big.parts[faces] == i)
        part = trimesh.Trimesh(big.points.astype(np.float64), faces, process=False)
        assert part.is_watertight, name
        assert part.volume > 0, name
    # a human-like volume (m³) — about 60..90 kg of water
    assert 0.05 < mesh.volume < 0.1
    # vertex normals are unit and agree with the face normals around them
    n = big.normals
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    assert np.all(np.einsum("fc,fc->f", mesh.face_normals, n[tri[:, 0]]) > 0.0)


def test_skin_weights(big: fg.Figure) -> None:
    idx, w = big.joint_indices, big.joint_weights
    assert idx.shape == (len(big.points), 4) and w.shape == idx.shape
    assert idx.min() >= 0 and idx.max() < big.skeleton.num_joints
    assert np.all(w >= 0)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-5)
    assert np.all(w.max(axis=1) > 0.25)  # every point has a joint
    s = big.skeleton
    names = list(big.part_names)
    dominant = idx[np.arange(len(idx)), w.argmax(axis=1)]
    # rigid parts and the middle of limbs follow the right bone
    head = big.parts == names.index("Head")
    assert np.all(dominant[head] == s.index("Head"))
    hand = big.parts == names.index("RightHand")
    assert np.isin(dominant[hand], [s.index("RightHand"), s.index("RightLowerArm")]).all()
    assert np.mean(dominant[hand] == s.index("RightHand")) > 0.7
    # thigh points half-way between hip and knee: UpperLeg dominates
    pos = s.joint_positions()
    leg = big.parts == names.index("LeftLeg")
    mid_y = 0.5 * (pos[s.index("LeftUpperLeg"), 1] + pos[s.index("LeftLowerLeg"), 1])
    thigh = leg & (np.abs(big.points[:, 1] - mid_y) < 0.03)
    assert thigh.sum() > 20
    assert np.all(dominant[thigh] == s.index("LeftUpperLeg"))
    # weights vary smoothly across the knee: both bones share the points at knee height
    knee = leg & (np.abs(big.points[:, 1] - pos[s.index("LeftLowerLeg"), 1]) < 0.01)
    share = np.where(idx[knee] == s.index("LeftUpperLeg"), w[knee], 0).sum(axis=1)
    assert 0.2 < share.mean() < 0.8


def test_resolution(small: fg.Figure, big: fg.Figure) -> None:
    assert 1800 <= len(small.points) <= 2200
    assert -1e-6 <= small.points[:, 1].min() < 0.01
    # one skeleton for every resolution
    for f in (small, big):
        np.testing.assert_array_equal(f.skeleton.rest_local, fg.figure_skeleton().rest_local)
        assert f.part_names == big.part_names
    f = fg.build_figure(8000)
    assert abs(len(f.points) - 8000) < 400
    assert f.skeleton.num_joints == small.skeleton.num_joints
    mesh = trimesh.Trimesh(f.points.astype(np.float64), f.triangles, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    for bad in ("huge", 10, 3.5, True):
        with pytest.raises(VdError, match="resolution"):
            fg.build_figure(bad)  # type: ignore[arg-type]


def test_key_poses_differ_and_read(small: fg.Figure, poses: dict[str, np.ndarray]) -> None:
    s = small.skeleton
    assert set(poses) == {*SIX, "front_near", "front_far"}
    assert set(poses) == set(fg.KEY_POSE_DESCRIPTIONS) == set(fg.KEY_VIEW_DIRECTIONS)
    dirs = np.array([fg.KEY_VIEW_DIRECTIONS[k] for k in SIX])
    np.testing.assert_allclose(dirs @ dirs.T, [[1, -1, 0, 0, 0, 0], [-1, 1, 0, 0, 0, 0],
                                               [0, 0, 1, -1, 0, 0], [0, 0, -1, 1, 0, 0],
                                               [0, 0, 0, 0, 1, -1], [0, 0, 0, 0, -1, 1]])
    for pose in poses.values():
        assert pose.shape == (s.num_joints, 4, 4)
        rot = pose[:, :3, :3]
        np.testing.assert_allclose(rot @ np.swapaxes(rot, 1, 2), np.tile(np.eye(3), (21, 1, 1)),
                                   atol=1e-9)
        np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-9)
        # only the root moves: bone lengths are the rest lengths
        np.testing.assert_allclose(pose[1:, 3, :3], s.rest_local[1:, 3, :3], atol=1e-12)
    pts = {k: sk.pose_points(s, small.points, small.joint_indices, small.joint_weights, v)
           for k, v in poses.items()}
    for a, b in itertools.combinations(SIX, 2):
        disp = np.linalg.norm(pts[a] - pts[b], axis=1).mean()
        assert disp > 0.05 * small.height, (a, b, disp)
    for k in (*SIX, "front_near"):
        assert abs(pts[k][:, 1].min()) < 0.03, k  # feet stay on the floor
    assert pts["front_far"][:, 1].min() > 0.2  # the leap is airborne
    # posed() skins the points and recomputes outward unit normals
    p2, n2 = small.posed(poses["left"])
    np.testing.assert_array_equal(p2, pts["left"])
    np.testing.assert_allclose(np.linalg.norm(n2, axis=1), 1.0, atol=1e-5)
    mesh = trimesh.Trimesh(p2.astype(np.float64), small.triangles, process=False)
    assert np.mean(np.einsum("fc,fc->f", mesh.face_normals, n2[small.triangles[:, 0]]) > 0) > 0.99
    pos = {k: s.joint_positions(v) for k, v in poses.items()}
    rest = s.joint_positions()
    j = s.index
    assert pos["front"][j("RightHand"), 1] > rest[j("Head"), 1]  # waving hand up high
    assert pos["front"][j("LeftHand"), 1] < rest[j("Hips"), 1]  # the other arm down
    assert min(pos["back"][j("LeftHand"), 1], pos["back"][j("RightHand"), 1]) > 1.8
    assert pos["left"][j("LeftToe"), 2] > 0.6  # kick forward
    assert pos["right"][j("Head"), 2] > 0.3 and pos["right"][j("Head"), 1] < 1.45  # bow
    span = pos["top"][j("LeftHand"), 0] - pos["top"][j("RightHand"), 0]
    assert span > 1.3  # arms out
    assert pos["bottom"][j("Hips"), 1] < 0.55  # crouch
    assert rest[j("Hips"), 1] > pos["front_near"][j("Hips"), 1] > pos["bottom"][j("Hips"), 1]
    assert pos["front_far"][j("Hips"), 1] > rest[j("Hips"), 1] + 0.1


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.0, 1.0))
def test_random_pose(seed: int, scale: float) -> None:
    s = fg.figure_skeleton()
    a = fg.random_pose(s, np.random.default_rng(seed), scale)
    b = fg.random_pose(s, np.random.default_rng(seed), scale)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(a[:, 3, :3], s.rest_local[:, 3, :3])
    np.testing.assert_allclose(np.linalg.det(a[:, :3, :3]), 1.0, atol=1e-9)
    if scale == 0.0:
        np.testing.assert_allclose(a, s.rest_local)


def test_random_pose_angle_scale() -> None:
    s = fg.figure_skeleton()
    rng = np.random.default_rng(0)
    poses = np.stack([fg.random_pose(s, rng, 0.2) for _ in range(200)])
    cos = (np.trace(poses[..., :3, :3], axis1=-2, axis2=-1) - 1) / 2
    angles = np.arccos(np.clip(cos, -1, 1))
    # rotation vector with N(0, 0.2²/3) per axis: RMS angle 0.2 rad
    assert np.sqrt(np.mean(angles**2)) == pytest.approx(0.2, rel=0.1)


def test_write_figure_and_usdskel_lbs(tmp_path, big: fg.Figure) -> None:
    """Write the figure and the eight key poses to a .usda, reopen it in a fresh stage, and
    compare our LBS with UsdSkel's (SkinningQuery and BakeSkinning) to 1e-5."""
    path = str(tmp_path / "character.usda")
    stage = Usd.Stage.CreateNew(path)
    mesh_path, skel_path = fg.write_figure(stage, big)
    assert str(mesh_path) == "/Character/Body" and str(skel_path) == "/Character/Skel"
    poses = fg.demo_key_poses(big.skeleton)
    names = list(poses)
    times = [float(i + 1) for i in range(len(names))]
    sk.write_skel_animation(stage, "/Character/Anim", big.skeleton,
                            np.stack([poses[n] for n in names]), times, bind_to=skel_path)
    stage.GetRootLayer().Save()

    stage = Usd.Stage.Open(path)
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetDefaultPrim().GetPath() == "/Character"
    assert stage.GetPrimAtPath("/Character").IsA(UsdSkel.Root)
    assert stage.GetPrimAtPath(skel_path).IsA(UsdSkel.Skeleton)
    mesh_prim = stage.GetPrimAtPath(mesh_path)
    assert mesh_prim.HasAPI(UsdSkel.BindingAPI)
    mesh = UsdGeom.Mesh(mesh_prim)
    rest_pts = np.array(mesh.GetPointsAttr().Get(), dtype=np.float32)
    np.testing.assert_array_equal(rest_pts, big.points)
    extent = np.array(mesh.GetExtentAttr().Get())
    np.testing.assert_allclose(extent, [big.points.min(0), big.points.max(0)], atol=1e-6)
    assert len(mesh.GetNormalsAttr().Get()) == len(big.points)
    skel = sk.read_skeleton(stage, skel_path)
    assert skel.joints == big.skeleton.joints
    binding = sk.read_skin_binding(stage, mesh_path)
    assert binding.skeleton_path == str(skel_path) and binding.element_size == 4
    np.testing.assert_array_equal(binding.joint_indices, big.joint_indices)
    np.testing.assert_array_equal(binding.joint_weights, big.joint_weights)

    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetPrimAtPath("/Character"))
    cache.Populate(root, Usd.PrimDefaultPredicate)
    skel_query = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath(skel_path)))
    skin_query = cache.GetSkinningQuery(mesh_prim)
    ours = {}
    for name, t in zip(names, times, strict=True):
        ours[name] = sk.pose_points(skel, rest_pts, binding.joint_indices,
                                    binding.joint_weights, poses[name])
        xf = skel_query.ComputeSkinningTransforms(t)
        ref = Vt.Vec3fArray.FromNumpy(rest_pts)
        assert skin_query.ComputeSkinnedPoints(xf, ref, t)
        np.testing.assert_allclose(ours[name], np.array(ref), atol=1e-5, err_msg=name)

    # the stock USD validators (UsdSkel binding rules, geometry, metadata) report nothing
    registry = UsdValidation.ValidationRegistry()
    errors = UsdValidation.ValidationContext(registry.GetOrLoadAllValidators()).Validate(stage)
    assert [e.GetMessage() for e in errors] == []

    assert UsdSkel.BakeSkinning(root, Gf.Interval(times[0], times[-1]))
    for name, t in zip(names, times, strict=True):
        baked = np.array(mesh.GetPointsAttr().Get(t))
        np.testing.assert_allclose(ours[name], baked, atol=1e-5, err_msg=name)
