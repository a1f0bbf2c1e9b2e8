"""The real-asset fixtures (tests/fixtures/real/, see SOURCES.md there) are what SOURCES.md says.

These are facts of the files as Blender 5's USD exporter wrote them, checked with usd-core alone
in fresh stages; nothing here runs vdusd. Skinning is checked against a numpy linear blend
skinning written here from the UsdSkel definitions (joint world = local * parent world, row
vectors; skinned = sum_k w_k * p * geomBind * inv(bind_k) * world_k), and UsdSkel.BakeSkinning
runs on an in-memory copy so the committed files are never touched.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel

REAL = Path(__file__).resolve().parent / "fixtures" / "real"
MAX_BYTES = 2 * 1024 * 1024


@dataclass(frozen=True)
class MeshFacts:
    """One skinned mesh: prim path, point and face counts, influences per point."""

    path: str
    points: int
    faces: int
    influences: int


@dataclass(frozen=True)
class AssetFacts:
    """What SOURCES.md states about one fixture file."""

    file: str
    up_axis: str
    meters_per_unit: float
    skeleton: str
    joints: int
    some_joints: tuple[str, ...]
    meshes: tuple[MeshFacts, ...]
    rest_vs_bind_m: tuple[float, float]  # bounds on max |rest FK - bind| joint translation
    rest_m33_off: int  # how many restTransforms have m[3][3] != 1 (float32 round-off)
    root_scale: float  # uniform xformOp:scale on /root (1 when none is authored)
    split_points: bool  # every point in one face only (hard edges), else smooth corner normals
    double_sided: bool
    animation: str | None = None
    anim_samples: int = 0
    time_range: tuple[float, float] | None = None


_BCN = "/root/_dummy_root"
_BCN_MESHES = (MeshFacts(f"{_BCN}/Torso/Torso", 1170, 1966, 3),
               MeshFacts(f"{_BCN}/Head/Head", 1196, 2036, 3),
               MeshFacts(f"{_BCN}/Legs/Legs", 648, 1124, 3))
_BCN_JOINTS = ("B_Root_Pelvis_L", "B_Root_Pelvis_L/B_LowerPelvis/B_Hip_Left")

FACTS = (
    AssetFacts("bcn_epileptic.usdc", "Z", 1.0, f"{_BCN}/skin", 54, _BCN_JOINTS, _BCN_MESHES,
               (0.0060, 0.0067), 29, 1.0, False, False),
    AssetFacts("bcn_epileptic_cm.usdc", "Z", 0.01, f"{_BCN}/skin", 54, _BCN_JOINTS, _BCN_MESHES,
               (0.0060, 0.0067), 29, 100.0, False, False),
    AssetFacts("bcn_epileptic_anim.usdc", "Z", 1.0, f"{_BCN}/skin", 54, _BCN_JOINTS,
               _BCN_MESHES, (0.0060, 0.0067), 29, 1.0, False, False,
               animation=f"{_BCN}/skin/Epileptisch", anim_samples=80, time_range=(1.0, 250.0)),
    AssetFacts("minetest_character.usdc", "Z", 1.0, "/root/Armature/Armature", 6,
               ("Body", "Body/Head", "Body/Arm_Left", "Body/Leg_Right"),
               (MeshFacts("/root/Armature/Player/Cube", 168, 42, 1),), (0.0, 1e-6), 0, 1.0,
               True, True),
)
IDS = [f.file for f in FACTS]


def _fresh(name: str) -> Usd.Stage:
    """A stage over an anonymous in-memory copy of the fixture (never the registry's layer)."""
    return Usd.Stage.Open(Sdf.Layer.OpenAsAnonymous(str(REAL / name)))


def _world_from_local(local: np.ndarray, joints: list[str]) -> np.ndarray:
    """Joint world (skeleton-space) matrices from local ones, parents found by path prefix."""
    index = {j: i for i, j in enumerate(joints)}
    world = np.empty_like(local)
    for i, j in enumerate(joints):
        parent = j.rpartition("/")[0]
        world[i] = local[i] if not parent else local[i] @ world[index[parent]]
    return world


def _lbs(points: np.ndarray, idx: np.ndarray, w: np.ndarray, geom_bind: np.ndarray,
         bind: np.ndarray, world: np.ndarray) -> np.ndarray:
    """Linear blend skinning of (n, 3) points, row-vector USD matrices, n x k influences."""
    ph = np.c_[points, np.ones(len(points))] @ geom_bind
    skin = np.linalg.inv(bind) @ world                    # (joints, 4, 4)
    moved = np.einsum("ni,nkij->nkj", ph, skin[idx])      # (n, k, 4)
    return np.einsum("nk,nkj->nj", w, moved)[:, :3]


def _local_from_anim(anim: UsdSkel.Animation, t: float) -> np.ndarray:
    """Joint local matrices (row vectors) from a SkelAnimation's T, R (quaternion), S at t."""
    tr = np.array(anim.GetTranslationsAttr().Get(t), dtype=float)
    quats = anim.GetRotationsAttr().Get(t)
    sc = anim.GetScalesAttr().Get(t)
    sc = np.ones_like(tr) if sc is None else np.array(sc, dtype=float)
    out = np.zeros((len(tr), 4, 4))
    for i, q in enumerate(quats):
        w, (x, y, z) = q.GetReal(), q.GetImaginary()
        # column-vector rotation of the unit quaternion, transposed for USD's row vectors
        r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        out[i, :3, :3] = np.diag(sc[i]) @ r.T
        out[i, 3, :3] = tr[i]
        out[i, 3, 3] = 1.0
    return out


@pytest.mark.parametrize("facts", FACTS, ids=IDS)
def test_stage_metadata_and_size(facts: AssetFacts) -> None:
    path = REAL / facts.file
    assert path.stat().st_size <= MAX_BYTES
    stage = _fresh(facts.file)
    assert UsdGeom.GetStageUpAxis(stage) == facts.up_axis
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(facts.meters_per_unit)
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/root")
    if facts.time_range is None:
        assert not stage.HasAuthoredTimeCodeRange()
    else:
        assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == facts.time_range
    root = UsdGeom.Xformable(stage.GetPrimAtPath("/root"))
    m = np.array(root.ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
    np.testing.assert_allclose(m, np.diag([facts.root_scale] * 3 + [1.0]), atol=1e-9)


@pytest.mark.parametrize("facts", FACTS, ids=IDS)
def test_skeleton_and_meshes(facts: AssetFacts) -> None:
    stage = _fresh(facts.file)
    skels = [p for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton)]
    assert [str(p.GetPath()) for p in skels] == [facts.skeleton]
    skel = UsdSkel.Skeleton(skels[0])
    joints = [str(j) for j in skel.GetJointsAttr().Get()]
    assert len(joints) == facts.joints and set(facts.some_joints) <= set(joints)
    assert skels[0].GetParent().IsA(UsdSkel.Root)
    meshes = sorted(str(p.GetPath()) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))
    assert meshes == sorted(m.path for m in facts.meshes)
    for mf in facts.meshes:
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath(mf.path))
        counts = np.array(mesh.GetFaceVertexCountsAttr().Get())
        assert len(mesh.GetPointsAttr().Get()) == mf.points and len(counts) == mf.faces
        # normals: faceVarying, one per face corner, unit length
        assert mesh.GetNormalsInterpolation() == UsdGeom.Tokens.faceVarying
        normals = np.array(mesh.GetNormalsAttr().Get())
        assert len(normals) == counts.sum()
        np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-5)
        corners = np.array(mesh.GetFaceVertexIndicesAttr().Get())
        uses = np.bincount(corners, minlength=mf.points)
        if facts.split_points:
            assert (uses == 1).all()
        else:  # smooth: all corners of a point carry the same normal
            first = np.zeros((mf.points, 3))
            first[corners[::-1]] = normals[::-1]
            assert (uses > 1).any()
            np.testing.assert_allclose(normals, first[corners], atol=1e-6)
        assert mesh.GetDoubleSidedAttr().Get() == facts.double_sided
        assert not UsdGeom.Subset.GetAllGeomSubsets(mesh)
        st = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
        assert st and st.GetInterpolation() == UsdGeom.Tokens.faceVarying
        # skinned: bound to the skeleton, k influences per point, weights summing to 1
        binding = UsdSkel.BindingAPI(mesh.GetPrim())
        assert binding.GetSkeletonRel().GetTargets() == [Sdf.Path(facts.skeleton)]
        ji, jw = binding.GetJointIndicesPrimvar(), binding.GetJointWeightsPrimvar()
        assert ji.GetElementSize() == jw.GetElementSize() == mf.influences
        w = np.array(jw.Get()).reshape(mf.points, mf.influences)
        np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-6)
        assert int((w > 0).sum(axis=1).max()) == mf.influences
        assert np.array(ji.Get()).min() >= 0 and np.array(ji.Get()).max() < len(joints)
    # UsdSkel itself finds every mesh as a skinning target of that skeleton
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(skels[0].GetParent())
    cache.Populate(root, Usd.PrimDefaultPredicate)
    bindings = cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate)
    assert len(bindings) == 1
    targets = sorted(str(q.GetPrim().GetPath()) for q in bindings[0].GetSkinningTargets())
    assert targets == sorted(m.path for m in facts.meshes)
    anim = cache.GetSkelQuery(skel).GetAnimQuery()
    if facts.animation is None:
        assert not anim
    else:
        assert str(anim.GetPrim().GetPath()) == facts.animation
        sa = UsdSkel.Animation(anim.GetPrim())
        assert len(sa.GetRotationsAttr().GetTimeSamples()) == facts.anim_samples


@pytest.mark.parametrize("facts", FACTS, ids=IDS)
def test_rest_versus_bind(facts: AssetFacts) -> None:
    stage = _fresh(facts.file)
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath(facts.skeleton))
    joints = [str(j) for j in skel.GetJointsAttr().Get()]
    rest = np.array(skel.GetRestTransformsAttr().Get())
    bind = np.array(skel.GetBindTransformsAttr().Get())
    assert skel.GetRestTransformsAttr().GetTypeName() == Sdf.ValueTypeNames.Matrix4dArray
    off = np.abs(rest[:, 3, 3] - 1.0)
    # float32 round-off: one ulp (2**-23) at most, never more
    assert int((off > 0).sum()) == facts.rest_m33_off and off.max() <= 2.0**-23
    np.testing.assert_array_equal(rest[:, :3, 3], 0.0)
    gap = np.linalg.norm(_world_from_local(rest, joints)[:, 3, :3] - bind[:, 3, :3], axis=1)
    lo, hi = facts.rest_vs_bind_m
    assert lo <= gap.max() <= hi


@pytest.mark.parametrize("facts", FACTS, ids=IDS)
def test_bake_skinning_matches_numpy_lbs(facts: AssetFacts) -> None:
    """BakeSkinning runs and gives finite points equal to LBS of the rest pose (or the animation
    at a few frames); for BCN the rest pose moves the authored bind-pose points by millimetres."""
    authored = _fresh(facts.file)
    skel = UsdSkel.Skeleton(authored.GetPrimAtPath(facts.skeleton))
    joints = [str(j) for j in skel.GetJointsAttr().Get()]
    rest = np.array(skel.GetRestTransformsAttr().Get())
    bind = np.array(skel.GetBindTransformsAttr().Get())
    baked = _fresh(facts.file)
    assert UsdSkel.BakeSkinning(baked.Traverse())
    frames: list[float | None] = [None]
    anim = None
    if facts.animation:
        anim = UsdSkel.Animation(authored.GetPrimAtPath(facts.animation))
        assert [str(j) for j in anim.GetJointsAttr().Get()] == joints
        frames = [1.0, 40.0, 80.0]
    for mf in facts.meshes:
        mesh = UsdGeom.Mesh(authored.GetPrimAtPath(mf.path))
        pts = np.array(mesh.GetPointsAttr().Get(), dtype=float)
        binding = UsdSkel.BindingAPI(mesh.GetPrim())
        idx = np.array(binding.GetJointIndicesPrimvar().Get()).reshape(mf.points, -1)
        w = np.array(binding.GetJointWeightsPrimvar().Get(), dtype=float).reshape(mf.points, -1)
        gbt = np.array(binding.GetGeomBindTransformAttr().Get() or Gf.Matrix4d(1))
        out = UsdGeom.Mesh(baked.GetPrimAtPath(mf.path)).GetPointsAttr()
        for t in frames:
            local = rest if anim is None else _local_from_anim(anim, t)
            want = _lbs(pts, idx, w, gbt, bind, _world_from_local(local, joints))
            got = np.array(out.Get(Usd.TimeCode.Default() if t is None else t), dtype=float)
            assert got.shape == pts.shape and np.isfinite(got).all()
            np.testing.assert_allclose(got, want, atol=2e-6)
        if anim is None:
            moved = np.linalg.norm(want - pts, axis=1).max()
            if facts.rest_vs_bind_m[0] > 0:
                assert 1e-3 < moved < 1e-2   # rest != bind: a UsdSkel viewer moves the points
            else:
                assert moved < 1e-5


def test_centimetre_variant_is_the_metre_one_scaled() -> None:
    """Same local points; world positions 100 x the metre file's, in a 0.01 m/unit stage."""
    m, cm = _fresh("bcn_epileptic.usdc"), _fresh("bcn_epileptic_cm.usdc")
    for mf in FACTS[0].meshes:
        a = np.array(UsdGeom.Mesh(m.GetPrimAtPath(mf.path)).GetPointsAttr().Get())
        b = np.array(UsdGeom.Mesh(cm.GetPrimAtPath(mf.path)).GetPointsAttr().Get())
        np.testing.assert_array_equal(a, b)
        xf = np.array(UsdGeom.Xformable(cm.GetPrimAtPath(mf.path))
                      .ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
        np.testing.assert_allclose(np.c_[a, np.ones(len(a))] @ xf, np.c_[100 * a, np.ones(len(a))],
                                   rtol=1e-6, atol=1e-6)
