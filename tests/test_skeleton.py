"""Tests of vdusd.authoring.posing.skeleton: FK, transforms, LBS against UsdSkel, round trips."""

from __future__ import annotations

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
    with pytest.raises(VdError, match="invalid joint path"):
        sk.parents_from_joint_paths(["A", "/A/B"])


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
    for b in range(2):
        ref = UsdSkel.ConcatJointTransforms(topo, Vt.Matrix4dArray.FromNumpy(batch[b]))
        np.testing.assert_allclose(ours[b], np.array(ref), atol=1e-10)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_inverse_fk_round_trip(seed: int) -> None:
    rng = np.random.default_rng(seed)
    s = _random_skeleton(rng, with_scale=True)
    local = np.stack([_random_pose(rng, s), s.rest_local])
    np.testing.assert_allclose(s.local_transforms(s.world_transforms(local)), local, atol=1e-9)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_compose_decompose_match_usdskel(seed: int) -> None:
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
    t2, q2, s2 = sk.decompose_transforms(m)
    np.testing.assert_allclose(t2, t, atol=1e-12)
    np.testing.assert_allclose(s2, s, atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(q2 * q, axis=1)), 1.0, atol=1e-12)  # q ~ -q
    np.testing.assert_allclose(sk.compose_transforms(t2, q2, s2), m, atol=1e-12)
    # matrices and Rotation objects give the same transform as quaternions
    r = Rotation.from_quat(q)
    np.testing.assert_allclose(sk.compose_transforms(t, r.as_matrix(), s), m, atol=1e-12)
    np.testing.assert_allclose(sk.compose_transforms(t, r, s), m, atol=1e-12)


def test_rotation_row_convention() -> None:
    """compose_transforms puts R^T in the row-vector block: p @ M rotates like R @ p."""
    r = Rotation.from_euler("z", 90, degrees=True)
    m = sk.compose_transforms(np.zeros(3), r)
    np.testing.assert_allclose(np.array([1.0, 0, 0]) @ m[:3, :3], [0, 1, 0], atol=1e-12)
    gf = Gf.Matrix4d().SetRotate(Gf.Rotation(Gf.Vec3d(0, 0, 1), 90))
    np.testing.assert_allclose(m, np.array(gf), atol=1e-12)


def test_decompose_mirror_and_errors() -> None:
    m = np.diag([-1.0, 2.0, 3.0, 1.0])
    t, q, s = sk.decompose_transforms(m)
    np.testing.assert_allclose(sk.compose_transforms(t, q, s), m, atol=1e-12)
    bad = np.eye(4)
    bad[0, 3] = 1
    with pytest.raises(VdError, match="not affine"):
        sk.decompose_transforms(bad)
    with pytest.raises(VdError, match="zero scale"):
        sk.decompose_transforms(np.diag([0.0, 1, 1, 1]))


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
# skinning
# ---------------------------------------------------------------------------------------------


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
        skin = np.linalg.inv(s.bind_world) @ s.world_transforms(poses[p])
        ph = np.c_[pts, np.ones(n)] @ gb
        ref = np.zeros((n, 4))
        for k in range(4):  # explicit sum over influences
            ref += w[:, k, None] * np.einsum("ni,nij->nj", ph, skin[idx[:, k]])
        np.testing.assert_allclose(out[p], ref[:, :3], atol=1e-5)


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
    np.testing.assert_array_equal(binding.joint_indices, np.atleast_2d(d["idx"]))
    np.testing.assert_allclose(binding.geom_bind, d["gb"])

    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(stage.GetPrimAtPath("/World/Char")), Usd.PrimDefaultPredicate)
    skel_query = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath(d["skel_path"])))
    skin_query = cache.GetSkinningQuery(stage.GetPrimAtPath(d["mesh"]))
    for i, time in enumerate([1.0, 2.0, 3.0]):
        local = sk.read_skel_animation(stage, "/World/Char/Anim", skel, time)
        np.testing.assert_allclose(local, d["poses"][i], atol=1e-6)
        ours = sk.pose_points(skel, d["pts"], binding.joint_indices, binding.joint_weights,
                              local, geom_bind=binding.geom_bind)
        xf = skel_query.ComputeSkinningTransforms(time)
        np.testing.assert_allclose(np.array(xf), skel.skinning_transforms(local), atol=2e-6)
        ref = Vt.Vec3fArray.FromNumpy(d["pts"])
        assert skin_query.ComputeSkinnedPoints(xf, ref, time)
        np.testing.assert_allclose(ours, np.array(ref), atol=1e-5)


def test_lbs_matches_bake_skinning_and_normals(tmp_path) -> None:
    rng = np.random.default_rng(6)
    s = _random_skeleton(rng)
    # a closed box so normals make sense
    pts = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float32)
    quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    nrm = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    idx, w = _influences(rng, 8, s.num_joints, 2)
    path = str(tmp_path / "box.usda")
    stage = Usd.Stage.CreateNew(path)
    mesh_path, skel_path = sk.define_skinned_mesh(stage, "/Box", "Mesh", pts, np.full(6, 4),
                                                  np.ravel(quads), s, idx, w, normals=nrm)
    pose = _random_pose(rng, s)
    sk.write_skel_animation(stage, "/Box/Anim", s, pose, 1.0, bind_to=skel_path)
    stage.GetRootLayer().Save()
    stage = Usd.Stage.Open(path)
    assert UsdSkel.BakeSkinning(UsdSkel.Root(stage.GetPrimAtPath("/Box")),
                                Gf.Interval(1.0, 1.0))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(mesh_path))
    baked = np.array(mesh.GetPointsAttr().Get(1.0))
    np.testing.assert_allclose(sk.pose_points(s, pts, idx, w, pose), baked, atol=1e-5)
    baked_n = np.array(mesh.GetNormalsAttr().Get(1.0))
    ours_n = sk.skin_normals_lbs(nrm, idx, w, s.skinning_transforms(pose))
    np.testing.assert_allclose(ours_n, baked_n / np.linalg.norm(baked_n, axis=1, keepdims=True),
                               atol=1e-5)


# ---------------------------------------------------------------------------------------------
# USD reading errors
# ---------------------------------------------------------------------------------------------


def test_read_skeleton_errors_and_rest_fallback(tmp_path) -> None:
    stage = Usd.Stage.CreateInMemory()
    with pytest.raises(VdError, match="no prim"):
        sk.read_skeleton(stage, "/Missing")
    UsdGeom.Xform.Define(stage, "/X")
    with pytest.raises(VdError, match="expected Skeleton"):
        sk.read_skeleton(stage, "/X")
    skel = UsdSkel.Skeleton.Define(stage, "/S")
    with pytest.raises(VdError, match="no joints"):
        sk.read_skeleton(stage, "/S")
    skel.CreateJointsAttr().Set(["A/B", "A"])
    with pytest.raises(VdError, match=r"/S.*before its parent"):
        sk.read_skeleton(stage, "/S")
    skel.GetJointsAttr().Set(["A", "A/B"])
    with pytest.raises(VdError, match="bindTransforms has none entries, expected 2"):
        sk.read_skeleton(stage, "/S")
    m = [Gf.Matrix4d(1), Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(0, 2, 0))]
    skel.CreateBindTransformsAttr().Set(m)
    s = sk.read_skeleton(stage, "/S")  # restTransforms derived from the bind pose
    np.testing.assert_allclose(s.rest_local[1, 3, :3], [0, 2, 0])
    skel.CreateRestTransformsAttr().Set([Gf.Matrix4d(1)])
    with pytest.raises(VdError, match="restTransforms has 1 entries, expected 2"):
        sk.read_skeleton(stage, "/S")


def test_read_skin_binding_errors() -> None:
    stage = Usd.Stage.CreateInMemory()
    s = sk.Skeleton.from_joints(["A", "A/B"], np.tile(np.eye(4), (2, 1, 1)))
    pts = np.zeros((3, 3))
    with pytest.raises(VdError, match="out of range"):
        sk.define_skinned_mesh(stage, "/R", "M", pts, [3], [0, 1, 2], s, [[0], [1], [2]],
                               [[1.0], [1.0], [1.0]])
    with pytest.raises(VdError, match="faceVertexIndices reference point 3"):
        sk.define_skinned_mesh(stage, "/R", "M", pts, [3], [0, 1, 3], s, [[0]] * 3, [[1.0]] * 3)
    mesh_path, _ = sk.define_skinned_mesh(stage, "/R", "M", pts, [3], [0, 1, 2], s,
                                          [[0], [1], [1]], [[1.0], [1.0], [1.0]])
    b = sk.read_skin_binding(stage, mesh_path)
    assert b.joint_indices.tolist() == [[0], [1], [1]]
    api = UsdSkel.BindingAPI(stage.GetPrimAtPath(mesh_path))
    api.GetJointIndicesPrimvar().Set(Vt.IntArray([0, 1, 5]))
    with pytest.raises(VdError, match="out of range"):
        sk.read_skin_binding(stage, mesh_path)
    api.GetJointIndicesPrimvar().Set(Vt.IntArray([0, 1]))
    with pytest.raises(VdError, match="jointIndices has 2 and jointWeights 3"):
        sk.read_skin_binding(stage, mesh_path)
    UsdGeom.Mesh.Define(stage, "/Lone")
    with pytest.raises(VdError, match="not bound"):
        sk.read_skin_binding(stage, "/Lone")
    with pytest.raises(VdError, match="no prim"):
        sk.read_skin_binding(stage, Sdf.Path("/Nope"))


def test_animation_default_time_and_shape_errors() -> None:
    stage = Usd.Stage.CreateInMemory()
    s = sk.Skeleton.from_joints(["A", "A/B"], np.tile(np.eye(4), (2, 1, 1)))
    pose = sk.compose_transforms(np.array([[0, 0, 0], [0, 1, 0]]),
                                 Rotation.from_euler("x", [[0], [30]], degrees=True))
    sk.write_skel_animation(stage, "/Anim", s, pose)
    np.testing.assert_allclose(sk.read_skel_animation(stage, "/Anim", s), pose, atol=1e-6)
    with pytest.raises(VdError, match="need a sequence of 2 times"):
        sk.write_skel_animation(stage, "/Anim2", s, np.stack([pose, pose]), 1.0)
    with pytest.raises(VdError, match="expected"):
        sk.write_skel_animation(stage, "/Anim3", s, np.eye(4))


def test_lbs_many_joints_sparse_path() -> None:
    """More than 128 joints uses the sparse weight matrix; same result as the formula."""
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
    skin = s.skinning_transforms(pose)
    ref = np.zeros((n, 4))
    ph = np.c_[pts, np.ones(n)]
    for k in range(4):
        ref += w[:, k, None] * np.einsum("ni,nij->nj", ph, skin[idx[:, k]])
    np.testing.assert_allclose(sk.pose_points(s, pts, idx, w, pose), ref[:, :3], atol=2e-5)
    # and the dense path agrees on a subset of 100 joints' worth of influences
    dense = sk.LbsDeformer(pts, idx % 100, w, 100)
    sparse = sk.LbsDeformer(pts, idx % 100, w, 150)
    np.testing.assert_allclose(dense.deform(skin[:100]), sparse.deform(skin), atol=1e-5)
