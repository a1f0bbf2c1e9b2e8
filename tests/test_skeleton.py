"""Tests of vdusd.authoring.posing.skeleton: topology, FK, transforms and skinning against UsdSkel
and hand-computed references, float32 round-off and hostile skeleton / binding / animation files."""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt
from scipy.spatial.transform import Rotation

import vdusd  # noqa: F401  (registers the plugin before any USD work)
from vdusd.authoring.posing import skeleton as sk
from vdusd.errors import VdError

# A small branching skeleton: root, a 3-joint chain and a side branch.
JOINTS = ["Root", "Root/A", "Root/A/B", "Root/A/B/C", "Root/D", "Root/D/E"]


def _random_skeleton(rng: np.random.Generator, with_scale: bool = False) -> sk.Skeleton:
    j = len(JOINTS)
    rot = Rotation.from_rotvec(rng.normal(scale=0.5, size=(j, 3)))
    scales = rng.uniform(0.5, 2.0, size=(j, 3)) if with_scale else None
    rest = sk.compose_transforms(rng.normal(size=(j, 3)), rot, scales)
    bind = None
    if rng.random() < 0.5:
        # bind pose different from rest: the mesh was bound in another pose
        bind = sk.world_transforms(
            sk.compose_transforms(rng.normal(size=(j, 3)), Rotation.random(j, rng)),
            sk.parents_from_joint_paths(JOINTS),
        )
    return sk.Skeleton.from_joints(JOINTS, rest, bind)


def _random_pose(rng: np.random.Generator, skel: sk.Skeleton) -> np.ndarray:
    return sk.compose_transforms(
        rng.normal(size=(skel.num_joints, 3)), Rotation.random(skel.num_joints, rng)
    )


def _influences(rng: np.random.Generator, n: int, j: int, k: int) -> tuple[np.ndarray, ...]:
    idx = rng.integers(0, j, size=(n, k)).astype(np.int32)
    w = rng.random((n, k))
    w /= w.sum(axis=1, keepdims=True)
    return idx, w.astype(np.float32)


# ---------------------------------------------------------------------------------------------
# topology and FK
# ---------------------------------------------------------------------------------------------


def test_parents_and_helpers() -> None:
    rest = np.tile(np.eye(4), (len(JOINTS), 1, 1))
    rest[:, 3, :3] = [[0, 0, 0], [0, 1, 0], [0, 2, 0], [0, 0, 3], [4, 0, 0], [0, 0, 5]]
    s = sk.Skeleton.from_joints(JOINTS, rest)
    assert s.parents.tolist() == [-1, 0, 1, 2, 0, 4]
    assert s.names == ("Root", "A", "B", "C", "D", "E")
    assert s.index("B") == 2 and s.index("Root/D/E") == 5 and s.index(3) == 3
    assert s.children("Root").tolist() == [1, 4]
    assert s.chain("A", "C").tolist() == [1, 2, 3]
    assert s.chain("Root", "E").tolist() == [0, 4, 5]
    assert s.depths().tolist() == [0, 1, 2, 3, 1, 2]
    np.testing.assert_allclose(s.bone_lengths(), [0, 1, 2, 3, 4, 5])
    with pytest.raises(VdError, match="not an ancestor"):
        s.chain("D", "C")
    with pytest.raises(VdError, match="no joint"):
        s.index("Nope")
    # the bind pose defaults to the rest pose
    np.testing.assert_allclose(s.bind_world[3, 3, :3], [0, 3, 3])


def test_parents_validation() -> None:
    assert sk.parents_from_joint_paths(["A", "A/B", "C/D"]).tolist() == [-1, 0, -1]
    with pytest.raises(VdError, match="before its parent"):
        sk.parents_from_joint_paths(["A/B", "A"])
    with pytest.raises(VdError, match="twice"):
        sk.parents_from_joint_paths(["A", "A"])
    for bad in ("/A/B", "A//B", "A.b", "", "A{v=x}B"):
        with pytest.raises(VdError, match="invalid joint path"):
            sk.parents_from_joint_paths(["A", bad])
    # the topology is UsdSkel's
    joints = ["R", "R/A", "R/A/B", "S", "R/C"]
    assert sk.parents_from_joint_paths(joints).tolist() == list(
        UsdSkel.Topology(joints).GetParentIndices())


def test_fk_hand_computed_chain() -> None:
    """Three joints, each turning 90° about +Z, bones of length 1 along +X."""
    rz = Rotation.from_euler("z", 90, degrees=True)
    local = sk.compose_transforms(
        np.array([[0.0, 0, 0], [1, 0, 0], [1, 0, 0]]), Rotation.concatenate([rz, rz, rz])
    )
    s = sk.Skeleton.from_joints(["A", "A/B", "A/B/C"], local)
    pos = s.joint_positions()
    # A at the origin; A's 90° turns B's offset (1,0,0) into +Y; A·B turn 180° → C = B + (-1,0,0)
    np.testing.assert_allclose(pos, [[0, 0, 0], [0, 1, 0], [-1, 1, 0]], atol=1e-12)
    world = s.rest_world()
    # C's frame turned 270°: its local +X axis points along -Y
    np.testing.assert_allclose(np.array([1.0, 0, 0]) @ world[2, :3, :3], [0, -1, 0], atol=1e-12)
    # a point (0.5, 0, 0) in C's frame
    np.testing.assert_allclose(np.array([0.5, 0, 0]) @ world[2, :3, :3] + world[2, 3, :3],
                               [-1, 0.5, 0], atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1), st.booleans())
def test_fk_matches_usdskel_concat(seed: int, with_scale: bool) -> None:
    rng = np.random.default_rng(seed)
    s = _random_skeleton(rng, with_scale)
    batch = np.stack([s.rest_local, _random_pose(rng, s)])
    ours = s.world_transforms(batch)
    topo = UsdSkel.Topology(list(s.joints))
    via_usd = s.skel_transforms(batch)
    for b in range(2):
        ref = UsdSkel.ConcatJointTransforms(topo, Vt.Matrix4dArray.FromNumpy(batch[b]))
        np.testing.assert_allclose(ours[b], np.array(ref), atol=1e-10)
        np.testing.assert_array_equal(via_usd[b], np.array(ref))
    # skinning transforms: inverse bind (of the bindTransforms) times UsdSkel's world
    np.testing.assert_allclose(s.skinning_transforms(batch[1]),
                               np.linalg.inv(s.bind_world) @ via_usd[1], atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_inverse_fk_round_trip(seed: int) -> None:
    rng = np.random.default_rng(seed)
    s = _random_skeleton(rng, with_scale=True)
    local = np.stack([_random_pose(rng, s), s.rest_local])
    np.testing.assert_allclose(s.local_transforms(s.world_transforms(local)), local, atol=1e-9)



@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_compose_matches_usdskel_make_transforms(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 5
    t = rng.normal(size=(n, 3))
    q = Rotation.random(n, rng).as_quat()
    s = rng.uniform(0.2, 3.0, size=(n, 3))
    m = sk.compose_transforms(t, q, s)
    ref = UsdSkel.MakeTransforms(
        Vt.Vec3fArray.FromNumpy(t.astype(np.float32)),
        Vt.QuatfArray.FromNumpy(q.astype(np.float32)),
        Vt.Vec3hArray.FromNumpy(s.astype(np.float16)),
    )
    # USD stores float/half inputs: compare with the quantised values
    m_q = sk.compose_transforms(t.astype(np.float32), q.astype(np.float32),
                                s.astype(np.float16).astype(np.float64))
    np.testing.assert_allclose(m_q, np.array(ref), atol=1e-5)
    # matrices and Rotation objects give the same transform as quaternions
    r = Rotation.from_quat(q)
    np.testing.assert_allclose(sk.compose_transforms(t, r.as_matrix(), s), m, atol=1e-12)
    np.testing.assert_allclose(sk.compose_transforms(t, r, s), m, atol=1e-12)
    # hand-built S * R * T
    for i in range(n):
        ref_i = np.eye(4)
        ref_i[:3, :3] = np.diag(s[i]) @ r[i].as_matrix().T
        ref_i[3, :3] = t[i]
        np.testing.assert_allclose(m[i], ref_i, atol=1e-12)


def test_rotation_row_convention() -> None:
    """compose_transforms puts R^T in the row-vector block: p @ M rotates like R @ p."""
    r = Rotation.from_euler("z", 90, degrees=True)
    m = sk.compose_transforms(np.zeros(3), r)
    np.testing.assert_allclose(np.array([1.0, 0, 0]) @ m[:3, :3], [0, 1, 0], atol=1e-12)
    gf = Gf.Matrix4d().SetRotate(Gf.Rotation(Gf.Vec3d(0, 0, 1), 90))
    np.testing.assert_allclose(m, np.array(gf), atol=1e-12)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_animation_round_trip_through_usdskel(tmp_path_factory, seed: int) -> None:
    """write_skel_animation (UsdSkel.DecomposeTransforms) and read_skel_animation (AnimQuery)
    give the pose back, scales included (powers of two survive half floats), in a fresh stage
    opened from disk."""
    rng = np.random.default_rng(seed)
    s = _random_skeleton(rng)
    j = s.num_joints
    scales = 2.0 ** rng.integers(-1, 2, size=(j, 3))
    poses = np.stack([sk.compose_transforms(rng.normal(size=(j, 3)), Rotation.random(j, rng),
                                            scales) for _ in range(2)])
    path = str(tmp_path_factory.mktemp("anim") / "anim.usda")
    stage = Usd.Stage.CreateNew(path)
    sk.write_skel_animation(stage, "/Anim", s, poses, [1.0, 4.0])
    stage.GetRootLayer().Save()
    del stage
    assert Sdf.Layer.Find(path) is None  # released: the next open reads the file
    fresh = Usd.Stage.Open(path)
    for i, t in enumerate((1.0, 4.0)):
        np.testing.assert_allclose(sk.read_skel_animation(fresh, "/Anim", s, t), poses[i],
                                   atol=2e-6)


def test_animation_mirror_sparse_and_errors() -> None:
    stage = Usd.Stage.CreateInMemory()
    s = sk.Skeleton.from_joints(["A", "A/B", "A/B/C"], np.tile(np.eye(4), (3, 1, 1)))
    mirror = np.tile(np.eye(4), (3, 1, 1))
    mirror[1] = np.diag([-1.0, 2.0, 1.0, 1.0])
    mirror[1, 3, :3] = [0, 1, 0]
    sk.write_skel_animation(stage, "/M", s, mirror)
    np.testing.assert_allclose(sk.read_skel_animation(stage, "/M", s), mirror, atol=1e-6)
    # an animation of a subset of joints, in another order: the rest keep their rest pose
    anim = UsdSkel.Animation.Define(stage, "/Sparse")
    anim.CreateJointsAttr().Set(["A/B/C", "A"])
    anim.CreateTranslationsAttr().Set(Vt.Vec3fArray([(0, 0, 3), (1, 0, 0)]))
    anim.CreateRotationsAttr().Set(Vt.QuatfArray([Gf.Quatf(1), Gf.Quatf(1)]))
    anim.CreateScalesAttr().Set(Vt.Vec3hArray([Gf.Vec3h(1), Gf.Vec3h(1)]))
    got = sk.read_skel_animation(stage, "/Sparse", s)
    np.testing.assert_allclose(got[[0, 2], 3, :3], [[1, 0, 0], [0, 0, 3]])
    np.testing.assert_array_equal(got[1], np.eye(4))
    bad = np.tile(np.eye(4), (3, 1, 1))
    bad[2, 0, 3] = 0.5
    with pytest.raises(VdError, match=r"joint 'A/B/C'.*not affine"):
        sk.write_skel_animation(stage, "/Bad", s, bad)
    bad = np.tile(np.eye(4), (3, 1, 1))
    bad[1] = np.diag([0.0, 1, 1, 1])
    with pytest.raises(VdError, match=r"joint 'A/B' has a zero scale"):
        sk.write_skel_animation(stage, "/Bad", s, bad)
    assert not stage.GetPrimAtPath("/Bad")
    # float32 round-off in a pose is accepted
    nearly = np.tile(np.eye(4), (3, 1, 1))
    nearly[:, 3, 3] = np.float32(1 + 1.2e-7)
    sk.write_skel_animation(stage, "/Nearly", s, nearly)
    np.testing.assert_allclose(sk.read_skel_animation(stage, "/Nearly", s), np.eye(4)[None]
                               .repeat(3, 0), atol=1e-7)


def test_pose_from_rotations() -> None:
    rest = np.tile(np.eye(4), (3, 1, 1))
    rest[1, 3, :3] = [1, 0, 0]
    rest[2, 3, :3] = [1, 0, 0]
    s = sk.Skeleton.from_joints(["A", "A/B", "A/B/C"], rest)
    pose = sk.pose_from_rotations(
        s, {"B": Rotation.from_euler("z", 90, degrees=True)}, root_translation=[0, 0, 5]
    )
    # B turns about its own origin: C goes from (2,0,0) to (1,1,0), everything lifted by 5 in z
    np.testing.assert_allclose(s.joint_positions(pose), [[0, 0, 5], [1, 0, 5], [1, 1, 5]],
                               atol=1e-12)
    np.testing.assert_allclose(s.rest_local, rest)  # input untouched


# ---------------------------------------------------------------------------------------------
# skinning arrays (UsdSkel.SkinPointsLBS) against hand-computed references
# ---------------------------------------------------------------------------------------------


def _reference_lbs(s: sk.Skeleton, pts, idx, w, pose, gb=None) -> np.ndarray:
    """sum_k w_k * (p @ geomBind) @ (inv(bind) @ world)[idx_k], numpy FK, explicit loop."""
    skin = np.linalg.inv(s.bind_world) @ s.world_transforms(pose)
    ph = np.c_[pts, np.ones(len(pts))] @ (np.eye(4) if gb is None else gb)
    ref = np.zeros((len(pts), 4))
    for k in range(idx.shape[1]):
        ref += w[:, k, None] * np.einsum("ni,nij->nj", ph, skin[idx[:, k]])
    return ref[:, :3]


def test_lbs_rest_pose_is_identity_and_rigid_case() -> None:
    rng = np.random.default_rng(1)
    s = _random_skeleton(rng)
    pts = rng.normal(size=(200, 3))
    idx, w = _influences(rng, 200, s.num_joints, 3)
    # world == bind → skinning transforms are identities → points unchanged
    bind_local = s.bind_world @ np.linalg.inv(
        np.where(s.parents[:, None, None] >= 0, s.bind_world[np.maximum(s.parents, 0)], np.eye(4))
    )
    np.testing.assert_allclose(sk.pose_points(s, pts, idx, w, bind_local), pts, atol=1e-5)
    # constant single influence on joint 3: the rigid transform inv(bind3) @ world3
    pose = _random_pose(rng, s)
    out = sk.pose_points(s, pts, np.array([3]), np.array([1.0]), pose)
    m = np.linalg.inv(s.bind_world[3]) @ s.world_transforms(pose)[3]
    np.testing.assert_allclose(out, pts @ m[:3, :3] + m[3, :3], atol=1e-5)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_lbs_equivariant_under_root_motion(seed: int) -> None:
    """Moving every root by a rigid transform G moves every skinned point by G."""
    rng = np.random.default_rng(seed)
    s = _random_skeleton(rng)
    pts = rng.normal(size=(50, 3))
    idx, w = _influences(rng, 50, s.num_joints, 4)
    pose = _random_pose(rng, s)
    g = sk.compose_transforms(rng.normal(size=3), Rotation.random(random_state=rng))
    moved = pose.copy()
    moved[s.parents < 0] = moved[s.parents < 0] @ g
    a = sk.pose_points(s, pts, idx, w, pose).astype(np.float64)
    b = sk.pose_points(s, pts, idx, w, moved)
    np.testing.assert_allclose(b, a @ g[:3, :3] + g[3, :3], atol=2e-5)


def test_lbs_reference_formula_and_batch() -> None:
    rng = np.random.default_rng(2)
    s = _random_skeleton(rng)
    n = 300
    pts = rng.normal(size=(n, 3))
    idx, w = _influences(rng, n, s.num_joints, 4)
    poses = np.stack([_random_pose(rng, s) for _ in range(3)])
    gb = sk.compose_transforms(rng.normal(size=3), Rotation.random(random_state=rng), [1, 2, 1])
    out = sk.pose_points(s, pts, idx, w, poses, geom_bind=gb)
    assert out.shape == (3, n, 3) and out.dtype == np.float32
    for p in range(3):
        np.testing.assert_allclose(out[p], _reference_lbs(s, pts, idx, w, poses[p], gb),
                                   atol=2e-5)
    with pytest.raises(VdError, match="out of range"):
        sk.pose_points(s, pts, idx + s.num_joints, w, poses[0])


def test_lbs_many_joints() -> None:
    """150 joints, duplicate influences summed: the same result as the formula."""
    rng = np.random.default_rng(7)
    j = 150
    joints = ["J0"]
    for i in range(1, j):
        joints.append(f"{joints[-1]}/J{i}" if i % 2 else f"J0/J{i}")
    rest = sk.compose_transforms(rng.normal(scale=0.1, size=(j, 3)), Rotation.identity(j))
    s = sk.Skeleton.from_joints(joints, rest)
    n = 500
    pts = rng.normal(size=(n, 3))
    idx, w = _influences(rng, n, j, 4)
    idx[:, 1] = idx[:, 0]  # duplicate influences are summed
    pose = sk.compose_transforms(rng.normal(size=(j, 3)), Rotation.random(j, rng))
    np.testing.assert_allclose(sk.pose_points(s, pts, idx, w, pose),
                               _reference_lbs(s, pts, idx, w, pose), atol=5e-5)


# ---------------------------------------------------------------------------------------------
# skinning on a stage: read_skin_binding / skin_mesh against UsdSkel's own queries and bake
# ---------------------------------------------------------------------------------------------


def _write_skinned_stage(path: str, rng: np.random.Generator, constant: bool,
                         remap: bool) -> dict:
    s = _random_skeleton(rng)
    n = 400
    pts = rng.normal(size=(n, 3)).astype(np.float32)
    idx, w = _influences(rng, n, s.num_joints, 4)
    if constant:
        idx, w = idx[0], w[0]
    tri = rng.integers(0, n, size=(100, 3))
    gb = sk.compose_transforms(rng.normal(size=3), Rotation.random(random_state=rng))
    stage = Usd.Stage.CreateNew(path)
    mesh_path, skel_path = sk.define_skinned_mesh(
        stage, "/World/Char", "Body", pts, np.full(100, 3), tri, s, idx, w, geom_bind=gb
    )
    if remap:
        # author skel:joints with the skeleton's joints reversed: indices refer to that order
        order = list(reversed(s.joints))
        api = UsdSkel.BindingAPI(stage.GetPrimAtPath(mesh_path))
        api.CreateJointsAttr().Set(Vt.TokenArray(order))
        lookup = {j: i for i, j in enumerate(order)}
        local_idx = np.array([lookup[s.joints[i]] for i in np.ravel(idx)], dtype=np.int32)
        api.GetJointIndicesPrimvar().Set(Vt.IntArray.FromNumpy(local_idx))
    poses = np.stack([_random_pose(rng, s) for _ in range(3)])
    sk.write_skel_animation(stage, "/World/Char/Anim", s, poses, [1.0, 2.0, 3.0],
                            bind_to=skel_path)
    stage.GetRootLayer().Save()
    return {"skel": s, "pts": pts, "idx": idx, "w": w, "gb": gb, "poses": poses,
            "mesh": mesh_path, "skel_path": skel_path}


@pytest.mark.parametrize(("seed", "constant", "remap"),
                         [(3, False, False), (4, True, False), (5, False, True)])
def test_lbs_matches_usdskel(tmp_path, seed: int, constant: bool, remap: bool) -> None:
    rng = np.random.default_rng(seed)
    path = str(tmp_path / "skinned.usda")
    d = _write_skinned_stage(path, rng, constant, remap)
    stage = Usd.Stage.Open(path)  # fresh stage from disk
    skel = sk.read_skeleton(stage, d["skel_path"])
    np.testing.assert_allclose(skel.bind_world, d["skel"].bind_world)
    binding = sk.read_skin_binding(stage, d["mesh"])
    assert binding.interpolation == ("constant" if constant else "vertex")
    assert binding.element_size == 4
    # indices come back in the Skeleton's order, whatever skel:joints says
    np.testing.assert_array_equal(binding.joint_indices, np.atleast_2d(d["idx"]))
    np.testing.assert_allclose(binding.geom_bind, d["gb"])

    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(stage.GetPrimAtPath("/World/Char")), Usd.PrimDefaultPredicate)
    skel_query = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath(d["skel_path"])))
    skin_query = cache.GetSkinningQuery(stage.GetPrimAtPath(d["mesh"]))
    for i, time in enumerate([1.0, 2.0, 3.0]):
        local = sk.read_skel_animation(stage, "/World/Char/Anim", skel, time)
        np.testing.assert_allclose(local, d["poses"][i], atol=1e-6)
        xf = skel_query.ComputeSkinningTransforms(time)
        np.testing.assert_allclose(np.array(xf), skel.skinning_transforms(local), atol=2e-6)
        ref = Vt.Vec3fArray.FromNumpy(d["pts"])
        assert skin_query.ComputeSkinnedPoints(xf, ref, time)
        ours = sk.pose_points(skel, d["pts"], binding.joint_indices, binding.joint_weights,
                              local, geom_bind=binding.geom_bind)
        np.testing.assert_allclose(ours, np.array(ref), atol=1e-5)
        on_stage = sk.skin_mesh(stage, d["mesh"], local)
        np.testing.assert_allclose(on_stage.points, np.array(ref), atol=1e-5)
        # and both equal the hand-computed blend
        idx_e, w_e = binding.expanded(len(d["pts"]))
        np.testing.assert_allclose(on_stage.points,
                                   _reference_lbs(skel, d["pts"], idx_e, w_e, local, d["gb"]),
                                   atol=2e-5)


def _box_stage(path: str, rng: np.random.Generator, normals: str) -> dict:
    """A skinned box under a moved SkelRoot with a moved mesh, `normals` 'vertex' or
    'faceVarying' (hard edges: one normal per face corner)."""
    s = _random_skeleton(rng)
    pts = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float32)
    quads = np.array([[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4],
                      [1, 5, 7, 3]])
    idx, w = _influences(rng, 8, s.num_joints, 2)
    stage = Usd.Stage.CreateNew(path)
    mesh_path, skel_path = sk.define_skinned_mesh(stage, "/Box", "Mesh", pts, np.full(6, 4),
                                                  quads.ravel(), s, idx, w)
    UsdGeom.Xformable(stage.GetPrimAtPath("/Box")).AddTranslateOp().Set(Gf.Vec3d(1, 2, 3))
    UsdGeom.Xformable(stage.GetPrimAtPath(mesh_path)).AddRotateXYZOp().Set(Gf.Vec3f(10, 20, 30))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(mesh_path))
    if normals == "vertex":
        nrm = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    else:
        corners = pts[quads]  # (6, 4, 3): the face normal at every corner
        face_n = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        nrm = np.repeat(face_n / np.linalg.norm(face_n, axis=1, keepdims=True), 4, axis=0)
    mesh.CreateNormalsAttr().Set(Vt.Vec3fArray.FromNumpy(nrm.astype(np.float32)))
    mesh.SetNormalsInterpolation(normals)
    pose = _random_pose(rng, s)
    sk.write_skel_animation(stage, "/Box/Anim", s, pose, 1.0, bind_to=skel_path)
    stage.GetRootLayer().Save()
    return {"skel": s, "pts": pts, "nrm": nrm, "pose": pose, "mesh": str(mesh_path)}


@pytest.mark.parametrize("normals", ["vertex", "faceVarying"])
def test_skin_mesh_matches_bake_skinning(tmp_path, normals: str) -> None:
    """skin_mesh gives what UsdSkel.BakeSkinning writes: points and normals in the mesh's
    local space (SkelRoot and mesh both transformed), vertex or faceVarying normals."""
    rng = np.random.default_rng(6)
    path = str(tmp_path / "box.usda")
    d = _box_stage(path, rng, normals)
    stage = Usd.Stage.Open(path)
    ours = sk.skin_mesh(stage, d["mesh"], d["pose"], normals=d["nrm"])
    assert ours.normals_interpolation == normals
    assert UsdSkel.BakeSkinning(UsdSkel.Root(stage.GetPrimAtPath("/Box")),
                                Gf.Interval(1.0, 1.0))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(d["mesh"]))
    np.testing.assert_allclose(ours.points, np.array(mesh.GetPointsAttr().Get(1.0)), atol=1e-5)
    baked_n = np.array(mesh.GetNormalsAttr().Get(1.0))
    assert baked_n.shape == ours.normals.shape == d["nrm"].shape
    np.testing.assert_allclose(ours.normals,
                               baked_n / np.linalg.norm(baked_n, axis=1, keepdims=True),
                               atol=1e-5)


def test_skin_mesh_honours_dual_quaternion_skinning(tmp_path) -> None:
    """skinningMethod is UsdSkel's business: dual-quaternion points equal UsdSkel's bake."""
    rng = np.random.default_rng(16)
    path = str(tmp_path / "box.usda")
    d = _box_stage(path, rng, "vertex")
    stage = Usd.Stage.Open(path)
    UsdSkel.BindingAPI(stage.GetPrimAtPath(d["mesh"])).CreateSkinningMethodAttr().Set(
        UsdSkel.Tokens.dualQuaternion)
    ours = sk.skin_mesh(stage, d["mesh"], d["pose"])
    lbs = sk.pose_points(d["skel"], d["pts"], *sk.read_skin_binding(stage, d["mesh"]).expanded(
        8), d["pose"])
    assert UsdSkel.BakeSkinning(UsdSkel.Root(stage.GetPrimAtPath("/Box")),
                                Gf.Interval(1.0, 1.0))
    baked = np.array(UsdGeom.Mesh(stage.GetPrimAtPath(d["mesh"])).GetPointsAttr().Get(1.0))
    np.testing.assert_allclose(ours.points, baked, atol=1e-5)
    assert np.abs(ours.points - lbs).max() > 1e-3  # not silently linear


# ---------------------------------------------------------------------------------------------
# Float32 round-off (Blender's restTransforms) and hostile skeletons
# ---------------------------------------------------------------------------------------------

F32_ABOVE = float(np.nextafter(np.float32(1), np.float32(2)))  # 1 + 1.19e-7
F32_BELOW = float(np.nextafter(np.float32(1), np.float32(0)))  # 1 - 5.96e-8


def _float32_matrices(m: np.ndarray, rng: np.random.Generator) -> list[Gf.Matrix4d]:
    """Each matrix through a GfMatrix4f round trip, with its m[3][3] at 1 ± 1 float32 ulp and
    tiny float32 noise in the rest of its last column — what a float32 DCC writes."""
    out = []
    for a in m:
        g = Gf.Matrix4d(Gf.Matrix4f(Gf.Matrix4d(a.tolist())))
        g[3, 3] = F32_ABOVE if rng.random() < 0.5 else F32_BELOW
        for r in range(3):
            g[r, 3] = float(np.float32(rng.normal(scale=3e-8)))
        out.append(g)
    return out


def _float32_character(folder, rng: np.random.Generator) -> dict:
    """The demo figure in character.usda with float32-perturbed rest and bind transforms,
    authored in a sublayer rig.usda under a root layer that has none."""
    from vdusd.demo.figure import build_figure, write_figure

    fig = build_figure("small")
    char = str(folder / "character.usda")
    stage = Usd.Stage.CreateNew(char)
    mesh_path, skel_path = write_figure(stage, fig)
    stage.GetRootLayer().Save()
    del stage
    rig = Sdf.Layer.CreateNew(str(folder / "rig.usda"))
    skel_spec = Sdf.CreatePrimInLayer(rig, skel_path)
    skel_spec.specifier = Sdf.SpecifierOver
    rest = _float32_matrices(fig.skeleton.rest_local, rng)
    bind = _float32_matrices(fig.skeleton.bind_world, rng)
    for name, value in (("restTransforms", rest), ("bindTransforms", bind)):
        a = Sdf.AttributeSpec(skel_spec, name, Sdf.ValueTypeNames.Matrix4dArray,
                              Sdf.VariabilityUniform)
        a.default = Vt.Matrix4dArray(value)
    rig.Save()
    shot = Sdf.Layer.CreateNew(str(folder / "shot.usda"))
    shot.subLayerPaths = ["./rig.usda", "./character.usda"]
    shot.Save()
    return {"fig": fig, "shot": str(folder / "shot.usda"), "rig": str(folder / "rig.usda"),
            "mesh": str(mesh_path), "skel": str(skel_path), "rest": rest, "bind": bind}


def test_float32_transforms_are_tolerated_like_usdskel(tmp_path) -> None:
    """Blender-style float32 transforms read, pose and skin; the pose variant equals UsdSkel's
    skinning of the written animation."""
    from vdusd.authoring.posing.view_pose import write_pose
    from vdusd.schema.pose_variants import read_pose_variants

    rng = np.random.default_rng(21)
    d = _float32_character(tmp_path, rng)
    stage = Usd.Stage.Open(d["shot"])
    skel = sk.read_skeleton(stage, d["skel"])
    rest = np.array(d["rest"])
    np.testing.assert_array_equal(skel.rest_local[:, :, :3], rest[:, :, :3])
    np.testing.assert_array_equal(skel.rest_local[:, :, 3], np.tile([0, 0, 0, 1.0], (len(rest),
                                                                                     1)))
    np.testing.assert_array_equal(skel.bind_world[:, :, :3], np.array(d["bind"])[:, :, :3])
    # a pose on top of the float32 rest pose is written and is what UsdSkel shows
    pose = sk.pose_from_rotations(skel, {"LeftUpperArm": Rotation.from_euler("x", 40, True),
                                         "RightLowerLeg": Rotation.from_euler("x", -30, True)})
    pose[:, 3, 3] = F32_ABOVE  # as if the IK had carried the rest's round-off along
    with Usd.EditContext(stage, stage.GetRootLayer()):
        info = write_pose(stage, d["skel"], "kick", pose)
    stage.GetRootLayer().Save()
    del stage
    for p in (d["shot"], d["rig"]):
        layer = Sdf.Layer.Find(p)
        if layer is not None:
            layer.Reload(force=True)
    fresh = Usd.Stage.Open(d["shot"])
    _, pts = read_pose_variants(fresh.GetPrimAtPath(d["mesh"]), ["kick"])
    with Usd.EditContext(fresh, fresh.GetSessionLayer()):
        UsdSkel.BindingAPI.Apply(fresh.GetPrimAtPath(d["skel"])).CreateAnimationSourceRel() \
            .SetTargets([Sdf.Path(info.animation)])
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(fresh.GetPrimAtPath("/Character")), Usd.PrimDefaultPredicate)
    xf = cache.GetSkelQuery(UsdSkel.Skeleton(fresh.GetPrimAtPath(d["skel"]))) \
        .ComputeSkinningTransforms(Usd.TimeCode.Default())
    ref = Vt.Vec3fArray.FromNumpy(d["fig"].points)
    assert cache.GetSkinningQuery(fresh.GetPrimAtPath(d["mesh"])).ComputeSkinnedPoints(
        xf, ref, Usd.TimeCode.Default())
    assert np.abs(pts[0] - np.array(ref)).max() < 1e-5
    assert np.abs(pts[0] - d["fig"].points).max() > 0.05  # the kick moved something


@settings(max_examples=30, deadline=None)
@given(st.integers(-16, 16), st.integers(-16, 16), st.integers(0, 5))
def test_last_column_within_float32_ulps_is_accepted(k33: int, k03: int, joint: int) -> None:
    rest = np.tile(np.eye(4), (len(JOINTS), 1, 1))
    rest[:, 3, :3] = np.arange(len(JOINTS) * 3).reshape(-1, 3)
    m = rest.copy()
    m[joint, 3, 3] = 1.0 + k33 * 2.0**-23
    m[joint, 0, 3] = k03 * 2.0**-24
    s = sk.Skeleton.from_joints(JOINTS, m)
    np.testing.assert_array_equal(s.rest_local, rest)  # set to exactly affine


def _hostile_skeleton_file(tmp_path, edit) -> tuple[str, str]:
    """shot.usda sublayering rig.usda (the Skeleton's transforms, edited by `edit`) and
    nothing else: errors must name rig.usda."""
    rig_path = str(tmp_path / "rig.usda")
    stage = Usd.Stage.CreateNew(rig_path)
    rest = np.tile(np.eye(4), (3, 1, 1))
    rest[1:, 3, :3] = [0, 1, 0]
    s = sk.Skeleton.from_joints(["Hips", "Hips/Spine", "Hips/Spine/Chest"], rest)
    sk.define_skeleton(stage, "/Rig/Skel", s)
    edit(UsdSkel.Skeleton(stage.GetPrimAtPath("/Rig/Skel")))
    stage.GetRootLayer().Save()
    shot = Sdf.Layer.CreateNew(str(tmp_path / "shot.usda"))
    shot.subLayerPaths = ["./rig.usda"]
    shot.Save()
    return str(tmp_path / "shot.usda"), os.path.realpath(rig_path)


def _set_entry(attr_name: str, joint: int, row: int, col: int, value: float):
    def edit(skel: UsdSkel.Skeleton) -> None:
        attr = skel.GetPrim().GetAttribute(attr_name)
        m = list(attr.Get())
        g = Gf.Matrix4d(m[joint])
        g[row, col] = value
        m[joint] = g
        attr.Set(Vt.Matrix4dArray(m))
    return edit


@pytest.mark.parametrize(("edit", "expect"), [
    (_set_entry("restTransforms", 2, 3, 3, 1.001),
     r"restTransforms\[2\] \(joint 'Hips/Spine/Chest'\) = .*1\.001.* is not affine"),
    (_set_entry("bindTransforms", 1, 0, 3, 0.25),
     r"bindTransforms\[1\] \(joint 'Hips/Spine'\) = .*0\.25.* is not affine"),
    (_set_entry("restTransforms", 0, 1, 1, float("nan")),
     r"restTransforms\[0\] \(joint 'Hips'\) = .*nan.* NaN"),
    (_set_entry("bindTransforms", 1, 1, 1, 0.0),
     r"bindTransforms\[1\] \(joint 'Hips/Spine'\) = .* is not invertible"),
    (lambda skel: skel.GetRestTransformsAttr().Set(Vt.Matrix4dArray([Gf.Matrix4d(1)] * 2)),
     r"restTransforms has 2 entries, expected 3"),
    (lambda skel: skel.GetBindTransformsAttr().Set(Vt.Matrix4dArray([Gf.Matrix4d(1)] * 4)),
     r"bindTransforms has 4 entries, expected 3"),
    (lambda skel: skel.GetJointsAttr().Set(["Hips", "Hips/Spine/Chest", "Hips/Spine"]),
     r"joints: joint 'Hips/Spine/Chest' is listed before its parent"),
])
def test_hostile_skeleton_errors_name_the_authoring_layer(tmp_path, edit, expect) -> None:
    shot, rig = _hostile_skeleton_file(tmp_path, edit)
    stage = Usd.Stage.Open(shot)
    with pytest.raises(VdError, match=expect) as info:
        sk.read_skeleton(stage, "/Rig/Skel")
    msg = str(info.value)
    assert msg.startswith(f"{rig}: /Rig/Skel: ")
    assert "anon:" not in msg and "shot.usda" not in msg and "\n" not in msg


def test_scale_free_singularity_test() -> None:
    """A millimetre-scaled bind transform is invertible; a rank-deficient one is not."""
    joints = ["A", "A/B"]
    rest = np.tile(np.eye(4), (2, 1, 1))
    tiny = np.tile(np.diag([1e-4, 1e-4, 1e-4, 1.0]), (2, 1, 1))  # det 1e-12 absolute
    sk.Skeleton.from_joints(joints, rest, tiny)
    flat = tiny.copy()
    flat[1, 2, :3] = flat[1, 1, :3] * 3  # two parallel rows
    with pytest.raises(VdError, match=r"bindTransforms\[1\] \(joint 'A/B'\).*not invertible"):
        sk.Skeleton.from_joints(joints, rest, flat)


def test_read_skeleton_errors_and_rest_fallback() -> None:
    stage = Usd.Stage.CreateInMemory("mem.usda")
    with pytest.raises(VdError, match="no prim"):
        sk.read_skeleton(stage, "/Missing")
    UsdGeom.Xform.Define(stage, "/X")
    with pytest.raises(VdError, match="expected Skeleton"):
        sk.read_skeleton(stage, "/X")
    skel = UsdSkel.Skeleton.Define(stage, "/S")
    with pytest.raises(VdError, match="no joints") as info:
        sk.read_skeleton(stage, "/S")
    assert str(info.value).startswith("in-memory layer 'mem.usda': /S: ")  # never anon:
    skel.CreateJointsAttr().Set(["A/B", "A"])
    with pytest.raises(VdError, match=r"/S.*before its parent"):
        sk.read_skeleton(stage, "/S")
    skel.GetJointsAttr().Set(["A", "A/B"])
    with pytest.raises(VdError, match="bindTransforms has no entries, expected 2"):
        sk.read_skeleton(stage, "/S")
    m = [Gf.Matrix4d(1).SetRotate(Gf.Rotation(Gf.Vec3d(0, 0, 1), 90)),
         Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(0, 2, 0))]
    skel.CreateBindTransformsAttr().Set(m)
    s = sk.read_skeleton(stage, "/S")  # restTransforms derived from the bind pose
    # B's bind (0, 2, 0) seen from A's frame turned 90° about z: (2, 0, 0), turned back -90°
    np.testing.assert_allclose(s.rest_local[1, 3, :3], [2, 0, 0], atol=1e-12)
    np.testing.assert_allclose(s.rest_world(), np.array(m), atol=1e-12)
    skel.CreateRestTransformsAttr().Set([Gf.Matrix4d(1)])
    with pytest.raises(VdError, match="restTransforms has 1 entries, expected 2"):
        sk.read_skeleton(stage, "/S")


def _bound_pair(tmp_path) -> tuple[Usd.Stage, str, str]:
    path = str(tmp_path / "bound.usda")
    stage = Usd.Stage.CreateNew(path)
    s = sk.Skeleton.from_joints(["A", "A/B", "A/B/C"], np.tile(np.eye(4), (3, 1, 1)))
    mesh_path, _ = sk.define_skinned_mesh(stage, "/R", "M", np.zeros((3, 3)), [3], [0, 1, 2],
                                          s, [[0], [1], [2]], [[1.0], [1.0], [1.0]])
    stage.GetRootLayer().Save()
    return stage, str(mesh_path), os.path.realpath(path)


def test_read_skin_binding_errors(tmp_path) -> None:
    stage = Usd.Stage.CreateInMemory()
    s = sk.Skeleton.from_joints(["A", "A/B"], np.tile(np.eye(4), (2, 1, 1)))
    pts = np.zeros((3, 3))
    with pytest.raises(VdError, match="out of range"):
        sk.define_skinned_mesh(stage, "/R", "M", pts, [3], [0, 1, 2], s, [[0], [1], [2]],
                               [[1.0], [1.0], [1.0]])
    with pytest.raises(VdError, match="faceVertexIndices reference point 3"):
        sk.define_skinned_mesh(stage, "/R", "M", pts, [3], [0, 1, 3], s, [[0]] * 3, [[1.0]] * 3)
    UsdGeom.Mesh.Define(stage, "/Lone")
    with pytest.raises(VdError, match="not bound"):
        sk.read_skin_binding(stage, "/Lone")
    with pytest.raises(VdError, match="no prim"):
        sk.read_skin_binding(stage, Sdf.Path("/Nope"))

    stage, mesh_path, file = _bound_pair(tmp_path)
    b = sk.read_skin_binding(stage, mesh_path)
    assert b.joint_indices.tolist() == [[0], [1], [2]]
    api = UsdSkel.BindingAPI(stage.GetPrimAtPath(mesh_path))
    api.GetJointIndicesPrimvar().Set(Vt.IntArray([0, 1, 5]))
    with pytest.raises(VdError, match=r"jointIndices holds 5 .* out of range 0\.\.2 of the 3 "
                                      r"joints of /R/Skel") as info:
        sk.read_skin_binding(stage, mesh_path)
    assert str(info.value).startswith(f"{file}: {mesh_path}: ")
    api.GetJointIndicesPrimvar().Set(Vt.IntArray([0, 1]))
    with pytest.raises(VdError, match="jointIndices has 2 and jointWeights 3"):
        sk.read_skin_binding(stage, mesh_path)
    # skel:joints shorter than the skeleton: indices count against it, not the skeleton
    api.GetJointIndicesPrimvar().Set(Vt.IntArray([0, 1, 2]))
    api.CreateJointsAttr().Set(["A/B/C", "A"])
    with pytest.raises(VdError, match=r"out of range 0\.\.1 of skel:joints \(2 entries\)"):
        sk.read_skin_binding(stage, mesh_path)
    api.GetJointIndicesPrimvar().Set(Vt.IntArray([0, 1, 1]))
    assert sk.read_skin_binding(stage, mesh_path).joint_indices.ravel().tolist() == [2, 0, 0]
    api.GetJointsAttr().Set(["A/B/C", "Tail"])
    with pytest.raises(VdError, match=r"skel:joints names 'Tail', not a joint of /R/Skel"):
        sk.read_skin_binding(stage, mesh_path)
    api.GetJointsAttr().Clear()
    api.GetJointWeightsPrimvar().Set(Vt.FloatArray([1.0, -0.5, 1.0]))
    with pytest.raises(VdError, match=r"jointWeights holds -0\.5"):
        sk.read_skin_binding(stage, mesh_path)
    # a binding outside any SkelRoot is one UsdSkel does not skin
    free = UsdGeom.Mesh.Define(stage, "/Free")
    free.CreatePointsAttr([(0, 0, 0)])
    UsdSkel.BindingAPI.Apply(free.GetPrim()).CreateSkeletonRel().SetTargets(["/R/Skel"])
    with pytest.raises(VdError, match="not under a SkelRoot"):
        sk.read_skin_binding(stage, "/Free")


def test_animation_joint_count_errors(tmp_path) -> None:
    path = str(tmp_path / "anim.usda")
    stage = Usd.Stage.CreateNew(path)
    s = sk.Skeleton.from_joints(["A", "A/B"], np.tile(np.eye(4), (2, 1, 1)))
    pose = sk.compose_transforms(np.array([[0, 0, 0], [0, 1, 0]]),
                                 Rotation.from_euler("x", [[0], [30]], degrees=True))
    sk.write_skel_animation(stage, "/Anim", s, pose)
    np.testing.assert_allclose(sk.read_skel_animation(stage, "/Anim", s), pose, atol=1e-6)
    with pytest.raises(VdError, match="need a sequence of 2 times"):
        sk.write_skel_animation(stage, "/Anim2", s, np.stack([pose, pose]), 1.0)
    with pytest.raises(VdError, match="expected"):
        sk.write_skel_animation(stage, "/Anim3", s, np.eye(4))
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/Anim"))
    anim.GetTranslationsAttr().Set(Vt.Vec3fArray([(0, 0, 0)]))
    with pytest.raises(VdError, match=r"translations has 1 entries, expected 2") as info:
        sk.read_skel_animation(stage, "/Anim", s)
    assert str(info.value).startswith(os.path.realpath(path))
    anim.GetTranslationsAttr().Set(Vt.Vec3fArray([(0, 0, 0)] * 2))
    anim.GetJointsAttr().Set(["A", "A/C"])
    with pytest.raises(VdError, match=r"animation joint 'A/C' is not one of the skeleton's 2"):
        sk.read_skel_animation(stage, "/Anim", s)
