"""The view space queries (vdusd.schema.query, vdusd.eval.query): several driven meshes, pose
variants read as USD composes them (fast path = composed path), sketches resolved relative to
the layer that authors them, the key camera precedence of vd:cameraMatrix over vd:camera, and a
view space written to files and reopened in a fresh stage. Ground truth is built here."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

import vdusd  # noqa: F401  (registers the schema)
from vdusd.authoring.viewspace import add_pose_sample, define_key_view, define_view_space
from vdusd.errors import VdError
from vdusd.eval.query import (
    KeyViewQuery,
    ViewSpaceQuery,
    key_camera_matrix,
    resolve_sketch,
    resolve_targets,
)
from vdusd.schema.pose_variants import (
    DEFAULT_VARIANT_SET,
    make_rest_variant,
    read_pose_variants,
    read_variant_values,
    write_pose_variant,
)

VS = "/Character/ViewSpace"
TRI = (np.array([3, 3]), np.array([0, 1, 2, 0, 2, 3]))


def _mesh(stage: Usd.Stage, path: str, points: np.ndarray) -> UsdGeom.Mesh:
    m = UsdGeom.Mesh.Define(stage, path)
    m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
    m.CreateFaceVertexCountsAttr(Vt.IntArray(TRI[0].tolist()))
    m.CreateFaceVertexIndicesAttr(Vt.IntArray(TRI[1].tolist()))
    return m


def _quad(offset: float, scale: float = 1.0) -> np.ndarray:
    return (np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float32) * scale
            + np.float32(offset))


POSES = ("front", "side")


def _pose(base: np.ndarray, name: str) -> np.ndarray:
    """Ground-truth key pose `name` of a mesh: front lifts every point by 0.5 in y, side moves
    it by 0.25 in x."""
    p = base.copy()
    p[:, 1 if name == "front" else 0] += 0.5 if name == "front" else 0.25
    return p


def _two_mesh_shot(folder: Path) -> tuple[Path, dict[str, np.ndarray]]:
    """character.usda (Body and Head, each with pose variants front/side and a selected rest
    variant; an Eyes mesh without any) and viewspace.usda (a view space targeting Body and Head,
    two key views) composed by shot.usda. Returns (shot path, base points by mesh path)."""
    folder.mkdir(parents=True, exist_ok=True)
    bases = {"/Character/Body": _quad(0.0), "/Character/Head": _quad(2.0, 0.5)}
    char = Sdf.Layer.CreateNew(str(folder / "character.usda"))
    st_ = Usd.Stage.Open(char)
    UsdGeom.Xform.Define(st_, "/Character")
    st_.SetDefaultPrim(st_.GetPrimAtPath("/Character"))
    for path, base in bases.items():
        _mesh(st_, path, base)
    _mesh(st_, "/Character/Eyes", _quad(5.0, 0.1))
    for path, base in bases.items():
        for name in POSES:
            write_pose_variant(st_, path, name, _pose(base, name))
        make_rest_variant(char, path)
    char.Save()
    vsl = Sdf.Layer.CreateNew(str(folder / "viewspace.usda"))
    vsl.subLayerPaths = ["./character.usda"]
    st_ = Usd.Stage.Open(vsl)
    define_view_space(st_, VS, "/Character/Body")
    st_.GetPrimAtPath(VS).GetRelationship("vd:target").SetTargets(
        [Sdf.Path("/Character/Body"), Sdf.Path("/Character/Head")])
    for kname, d, pose in (("Front", (0, 0, -1), "front"), ("Side", (1, 0, 0), "side")):
        define_key_view(st_, VS, kname, direction=d, look_at=(0.5, 0.5, 0.0))
        add_pose_sample(st_, f"{VS}/{kname}", distance=4.0, focal_length=50.0, pose=pose)
    vsl.Save()
    shot = Sdf.Layer.CreateNew(str(folder / "shot.usda"))
    shot.subLayerPaths = ["./viewspace.usda"]
    shot.Save()
    return folder / "shot.usda", bases


def test_default_variant_set_is_the_schema_fallback():
    d = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition("VdViewDependentAPI")
    assert d.GetAttributeFallbackValue("vd:poseVariantSet") == DEFAULT_VARIANT_SET == "vdPose"


def test_several_targets_read_side_by_side_in_a_fresh_stage(tmp_path):
    shot, bases = _two_mesh_shot(tmp_path / "shot")
    fresh = Usd.Stage.Open(str(shot))
    q = ViewSpaceQuery(fresh.GetPrimAtPath(VS))
    assert [str(t.path) for t in q.targets] == list(bases)
    assert q.data.pose_names == POSES
    assert q.data.num_points == 8
    for t, r in zip(q.targets, q.point_ranges, strict=True):
        assert t.variant_set == "vdPose" and set(t.variant_names) == {"front", "side", "rest"}
        for i, name in enumerate(POSES):
            np.testing.assert_array_equal(q.data.poses[i, r], _pose(bases[str(t.path)], name))
    split = q.target_points(q.data.poses)
    np.testing.assert_array_equal(split[1][0], _pose(bases["/Character/Head"], "front"))
    # the single-mesh accessors name the view space and its meshes
    with pytest.raises(VdError, match=r"drives 2 \(/Character/Body, /Character/Head\)"):
        q.mesh  # noqa: B018
    # bake drives the whole character: one over per mesh, each its slice of one blend
    from vdusd.eval.bake import bake

    stage = Usd.Stage.Open(str(shot))
    with Usd.EditContext(stage, stage.GetSessionLayer()):
        UsdGeom.Camera.Define(stage, "/ShotCamera").AddTranslateOp().Set(Gf.Vec3d(0, 0, 5))
    result = bake(stage, VS, "/ShotCamera", tmp_path / "b.usdc")
    assert result.meshes == list(bases) and result.inert_skinning == []
    baked = Sdf.Layer.FindOrOpen(str(tmp_path / "b.usdc"))
    for path, base in bases.items():
        pts = np.asarray(baked.GetAttributeAtPath(f"{path}.points").default)
        front, side = _pose(base, "front"), _pose(base, "side")
        w = result.pose_weights[0]  # one frame, poses front, side
        np.testing.assert_allclose(pts, w[0] * front + w[1] * side, atol=1e-6)


def test_several_targets_through_inspect_render_and_validate(tmp_path):
    from vdusd.commands.inspect import describe
    from vdusd.preview.render_stage import plan_key_views
    from vdusd.schema.validators import validate_stage

    shot, bases = _two_mesh_shot(tmp_path / "shot")
    stage = Usd.Stage.Open(str(shot))
    info = json.loads(json.dumps(describe(ViewSpaceQuery(stage.GetPrimAtPath(VS)))))
    assert [t["mesh"] for t in info["targets"]] == list(bases)
    assert [t["points"] for t in info["targets"]] == [4, 4] and info["points"] == 8
    # a key camera for Front: the key-view render shows both meshes, in world space
    cam = UsdGeom.Camera.Define(stage, f"{VS}/KeyCameras/Front")
    cam.AddTranslateOp().Set(Gf.Vec3d(0.5, 0.5, 4.0))
    stage.GetPrimAtPath(f"{VS}/Front").GetRelationship("vd:camera").SetTargets([cam.GetPath()])
    plan = plan_key_views(stage, size=(64, 48))
    (job,) = plan.jobs
    want = np.vstack([_pose(bases[p], "front") for p in bases])
    np.testing.assert_allclose(job.points, want)
    assert job.triangles.shape == (4, 3) and job.triangles[2:].min() == 4
    assert plan.skipped == [f"{VS}/Side/S0"]
    # every driven mesh is validated: a pose only the Body has is reported for the Head, and
    # a Head variant without points for the Head only
    session = stage.GetSessionLayer()
    stage.SetEditTarget(Usd.EditTarget(session))
    new = {}
    for path in bases:
        spec = Sdf.CreatePrimInLayer(session, path)
        spec.variantSetNameList.prependedItems.append("vdPose")
        new[path] = Sdf.VariantSetSpec(spec, "vdPose")
    bvar = Sdf.VariantSpec(new["/Character/Body"], "extraOnBody")
    a = Sdf.AttributeSpec(bvar.primSpec, "points", Sdf.ValueTypeNames.Point3fArray)
    a.default = Vt.Vec3fArray.FromNumpy(bases["/Character/Body"])
    Sdf.VariantSpec(new["/Character/Head"], "extra")
    stage.GetPrimAtPath(f"{VS}/Side/S0").GetAttribute("vd:pose").Set("extraOnBody")
    found = [f for f in validate_stage(stage, stock=False)
             if f.validator == "vdusd:PoseSampleVariant"]
    assert len(found) == 1 and "/Character/Head's variant set" in found[0].message
    # the Head's new 'extra' variant has no points: reported for the Head, not the Body
    counts = [f for f in validate_stage(stage, stock=False)
              if f.validator == "vdusd:PoseVariantPointCount"]
    assert [f.path for f in counts] == ["/Character/Head.points"]
    assert "vdPose=extra authors no points" in counts[0].message


def test_targets_may_name_a_group_of_meshes(tmp_path):
    shot, bases = _two_mesh_shot(tmp_path / "shot")
    stage = Usd.Stage.Open(str(shot))
    stage.SetEditTarget(Usd.EditTarget(stage.GetSessionLayer()))
    stage.GetPrimAtPath(VS).GetRelationship("vd:target").SetTargets([Sdf.Path("/Character")])
    # by default a target must be a Mesh (what bake, render and validate accept today)
    res = resolve_targets(stage.GetPrimAtPath(VS))
    assert res.targets == () and res.problems[0].message == (
        "vd:target /Character is a Xform, expected a Mesh")
    with pytest.raises(VdError, match="vd:target /Character must be a Mesh, found Xform"):
        ViewSpaceQuery(stage.GetPrimAtPath(VS))
    # with mesh_descendants every Mesh with pose variants under it is driven (not the Eyes)
    q = ViewSpaceQuery(stage.GetPrimAtPath(VS), mesh_descendants=True)
    assert [str(t.path) for t in q.targets] == list(bases)
    # a Mesh named directly and again through its group is driven once
    stage.GetPrimAtPath(VS).GetRelationship("vd:target").SetTargets(
        [Sdf.Path("/Character/Head"), Sdf.Path("/Character")])
    res = resolve_targets(stage.GetPrimAtPath(VS), mesh_descendants=True)
    assert [str(t.path) for t in res.targets] == ["/Character/Head", "/Character/Body"]
    stage.GetPrimAtPath(VS).GetRelationship("vd:target").SetTargets([Sdf.Path("/Nowhere")])
    assert resolve_targets(stage.GetPrimAtPath(VS)).problems[0].message == (
        "vd:target /Nowhere does not exist, expected a Mesh")


def test_one_target_keeps_the_single_mesh_accessors(tmp_path):
    from vdusd.authoring.deform.view_deform import find_mesh

    shot, bases = _two_mesh_shot(tmp_path / "shot")
    stage = Usd.Stage.Open(str(shot))
    with pytest.raises(VdError, match="drives 2 meshes"):
        find_mesh(stage, camera_path=f"{VS}/Front")
    stage.SetEditTarget(Usd.EditTarget(stage.GetSessionLayer()))
    stage.GetPrimAtPath(VS).GetRelationship("vd:target").SetTargets(
        [Sdf.Path("/Character/Head")])
    q = ViewSpaceQuery(stage.GetPrimAtPath(VS))
    assert q.mesh.GetPath() == "/Character/Head" and q.variant_set == "vdPose"
    np.testing.assert_array_equal(q.base_points, bases["/Character/Head"])
    np.testing.assert_array_equal(q.data.poses[0], _pose(bases["/Character/Head"], "front"))
    assert q.point_ranges == (slice(0, 4),)
    assert find_mesh(stage, camera_path=f"{VS}/Front").GetPath() == "/Character/Head"


# ----------------------------------------------------------------------------------------------
# pose variants as USD composes them


def _selected_points(prim: Usd.Prim, vset: str, name: str) -> np.ndarray:
    """Ground truth through USD itself: switch the selection on a session layer of a fresh
    stage over the same layers and read the composed points at the earliest time."""
    stage = Usd.Stage.Open(prim.GetStage().GetRootLayer())
    with Usd.EditContext(stage, stage.GetSessionLayer()):
        stage.GetPrimAtPath(prim.GetPath()).GetVariantSets().GetVariantSet(vset) \
            .SetVariantSelection(name)
    pts = UsdGeom.Mesh(stage.GetPrimAtPath(prim.GetPath())).GetPointsAttr().Get(
        Usd.TimeCode.EarliestTime())
    return np.asarray(pts, dtype=np.float32)


def _count_compositions(monkeypatch) -> list:
    """Record every private stage the composed path opens."""
    import vdusd.schema.pose_variants as pv

    opened = []
    real = pv._work_stage

    def spy(prim):
        opened.append(prim.GetPath())
        return real(prim)

    monkeypatch.setattr(pv, "_work_stage", spy)
    return opened


def test_fast_path_equals_composition_for_plain_local_variants(tmp_path, monkeypatch):
    shot, bases = _two_mesh_shot(tmp_path / "shot")
    stage = Usd.Stage.Open(str(shot))
    body = stage.GetPrimAtPath("/Character/Body")
    opened = _count_compositions(monkeypatch)
    names, fast = read_pose_variants(body, ["front", "side", "rest"])
    assert opened == []  # plain local variant specs: read straight from the specs
    _, composed = read_pose_variants(body, names, composed=True)
    assert opened == [body.GetPath()]
    np.testing.assert_array_equal(fast, composed)
    for i, n in enumerate(names):
        np.testing.assert_array_equal(fast[i], _selected_points(body, "vdPose", n))
    np.testing.assert_array_equal(fast[2], bases["/Character/Body"])
    # nothing of the caller's stage changed: no session opinion, the rest selection stays
    assert not stage.GetSessionLayer().GetPrimAtPath("/Character/Body")
    assert body.GetVariantSets().GetVariantSelection("vdPose") == "rest"


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n_variants=st.integers(1, 4), n_points=st.integers(1, 5),
       in_sublayer=st.lists(st.booleans(), min_size=4, max_size=4),
       overridden=st.lists(st.booleans(), min_size=4, max_size=4),
       seed=st.integers(0, 2**31 - 1))
def test_fast_path_equals_composition_hypothesis(n_variants, n_points, in_sublayer, overridden,
                                                 seed):
    """Variants spread over a root layer and its sublayer, some authored in both (the stronger
    layer's opinion wins): the fast path, the composed path and USD's own selection agree."""
    rng = np.random.default_rng(seed)
    weak = Sdf.Layer.CreateAnonymous("weak.usda")
    root = Sdf.Layer.CreateAnonymous("root.usda")
    root.subLayerPaths = [weak.identifier]
    truth = {}
    for i in range(n_variants):
        name = f"v{i}"
        layers = [weak if in_sublayer[i] else root]
        if overridden[i]:
            layers = [weak, root]
        for layer in layers:  # the last written (root when both) is the stronger opinion
            pts = rng.normal(size=(n_points, 3)).astype(np.float32)
            spec = layer.GetPrimAtPath("/M") or Sdf.CreatePrimInLayer(layer, "/M")
            spec.specifier = Sdf.SpecifierDef
            spec.typeName = "Mesh"
            vset = spec.variantSets.get("vdPose") or Sdf.VariantSetSpec(spec, "vdPose")
            if "vdPose" not in spec.variantSetNameList.prependedItems:
                spec.variantSetNameList.prependedItems.append("vdPose")
            var = Sdf.VariantSpec(vset, name)
            a = Sdf.AttributeSpec(var.primSpec, "points", Sdf.ValueTypeNames.Point3fArray)
            a.default = Vt.Vec3fArray.FromNumpy(pts)
            if layer is root or not overridden[i]:
                truth[name] = pts
    stage = Usd.Stage.Open(root)
    prim = stage.GetPrimAtPath("/M")
    names = sorted(truth)
    _, fast = read_pose_variants(prim, names)
    _, composed = read_pose_variants(prim, names, composed=True)
    np.testing.assert_array_equal(fast, composed)
    for i, n in enumerate(names):
        np.testing.assert_array_equal(fast[i], truth[n])
        np.testing.assert_array_equal(fast[i], _selected_points(prim, "vdPose", n))


def _asset_with_variants(path: Path, poses: dict[str, np.ndarray], base: np.ndarray,
                         *, time_sampled: bool = False) -> None:
    layer = Sdf.Layer.CreateNew(str(path))
    stage = Usd.Stage.Open(layer)
    m = _mesh(stage, "/Asset/Body", base)
    vs = m.GetPrim().GetVariantSets().AddVariantSet("vdPose")
    for name, pts in poses.items():
        vs.AddVariant(name)
        vs.SetVariantSelection(name)
        with vs.GetVariantEditContext():
            value = Vt.Vec3fArray.FromNumpy(pts)
            if time_sampled:
                m.GetPointsAttr().Set(value, 10.0)
                m.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(pts + 1), 20.0)
            else:
                m.GetPointsAttr().Set(value)
    vs.ClearVariantSelection()
    stage.SetDefaultPrim(stage.GetPrimAtPath("/Asset"))
    layer.Save()


def test_variants_on_a_referenced_asset_and_time_sampled(tmp_path, monkeypatch):
    base = _quad(0.0)
    poses = {"front": _pose(base, "front"), "side": _pose(base, "side")}
    for sampled in (False, True):
        asset = tmp_path / f"asset_{sampled}.usda"
        _asset_with_variants(asset, poses, base, time_sampled=sampled)
        root = Sdf.Layer.CreateNew(str(tmp_path / f"shot_{sampled}.usda"))
        stage = Usd.Stage.Open(root)
        stage.DefinePrim("/Character").GetReferences().AddReference(f"./{asset.name}")
        root.Save()
        fresh = Usd.Stage.Open(str(tmp_path / f"shot_{sampled}.usda"))
        body = fresh.GetPrimAtPath("/Character/Body")
        opened = _count_compositions(monkeypatch)
        names, pts = read_pose_variants(body, ["front", "side"])
        assert opened == [body.GetPath()]  # a referenced variant set: composed
        for i, n in enumerate(names):
            # the variant's own points (its earliest sample when time-sampled) ...
            np.testing.assert_array_equal(pts[i], poses[n])
        vv = read_variant_values(body, "vdPose", ["front"])["front"]
        assert vv.layer.endswith(asset.name)
        # ... although the asset's base points, a stronger local opinion of the asset, hide
        # them in the composed mesh when the variant is selected
        np.testing.assert_array_equal(_selected_points(body, "vdPose", "front"), base)


def test_variants_holding_a_reference_or_a_sublayer_and_an_ancestral_variant_set(tmp_path):
    base = _quad(0.0)
    want = _pose(base, "front")
    # a pose file: the points live in another layer, referenced from inside the variant
    pose_layer = Sdf.Layer.CreateNew(str(tmp_path / "front_pose.usda"))
    spec = Sdf.CreatePrimInLayer(pose_layer, "/Pose")
    spec.specifier = Sdf.SpecifierDef
    a = Sdf.AttributeSpec(spec, "points", Sdf.ValueTypeNames.Point3fArray)
    a.default = Vt.Vec3fArray.FromNumpy(want)
    pose_layer.Save()
    root = Sdf.Layer.CreateNew(str(tmp_path / "char.usda"))
    stage = Usd.Stage.Open(root)
    m = _mesh(stage, "/Character/Body", base)
    vs = m.GetPrim().GetVariantSets().AddVariantSet("vdPose")
    vs.AddVariant("front")
    vs.SetVariantSelection("front")
    with vs.GetVariantEditContext():
        m.GetPrim().GetReferences().AddReference("./front_pose.usda", "/Pose")
    vs.ClearVariantSelection()
    # one variant set on the character root whose variant holds the Body's points
    cvs = stage.GetPrimAtPath("/Character").GetVariantSets().AddVariantSet("vdPose")
    cvs.AddVariant("side")
    cvs.SetVariantSelection("side")
    with cvs.GetVariantEditContext():
        m.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(_pose(base, "side")))
    cvs.ClearVariantSelection()
    root.Save()
    fresh = Usd.Stage.Open(str(tmp_path / "char.usda"))
    body = fresh.GetPrimAtPath("/Character/Body")
    _, pts = read_pose_variants(body, ["front"])
    np.testing.assert_array_equal(pts[0], want)
    for composed in (False, True):
        vv = read_variant_values(body, "vdPose", ["side"], holder=body.GetParent(),
                                 composed=composed)["side"]
        np.testing.assert_array_equal(np.asarray(vv.value), _pose(base, "side"))
    from vdusd.eval.query import TargetQuery

    held = TargetQuery(body, variant_holder=body.GetParent())
    np.testing.assert_array_equal(held.pose_points(["side"])[0], _pose(base, "side"))
    with pytest.raises(VdError, match="'front' of /Character holds no points"):
        held.pose_points(["front"])


# ----------------------------------------------------------------------------------------------
# sketches and key cameras


def test_sketch_resolved_relative_to_the_layer_that_authors_it(tmp_path):
    shot, _ = _two_mesh_shot(tmp_path / "shot")
    # a stronger layer in another folder authors the sketches, relative to itself
    other = tmp_path / "art" / "layers"
    other.mkdir(parents=True)
    (other / "sk").mkdir()
    from vdusd.preview.images import write_image

    write_image(other / "sk" / "front.png", np.full((6, 8, 3), 200, dtype=np.uint8))
    art = Sdf.Layer.CreateNew(str(other / "art.usda"))
    art.subLayerPaths = [os.path.relpath(shot, other)]
    st_ = Usd.Stage.Open(art)
    st_.GetPrimAtPath(f"{VS}/Front").CreateAttribute(
        "vd:sketch", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath("./sk/front.png"))
    st_.GetPrimAtPath(f"{VS}/Side").CreateAttribute(
        "vd:sketch", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath("../missing/side.png"))
    art.Save()
    top = tmp_path / "top.usda"  # opened from a third folder
    layer = Sdf.Layer.CreateNew(str(top))
    layer.subLayerPaths = ["./art/layers/art.usda"]
    layer.Save()
    stage = Usd.Stage.Open(str(top))
    front = stage.GetPrimAtPath(f"{VS}/Front")
    assert resolve_sketch(front) == str(other / "sk" / "front.png")
    assert KeyViewQuery(stage.GetPrimAtPath(f"{VS}/Side")).sketch == str(
        tmp_path / "art" / "missing" / "side.png")  # missing: anchored all the same
    q = ViewSpaceQuery(stage.GetPrimAtPath(VS))
    assert [kv.sketch for kv in q.key_views] == [str(other / "sk" / "front.png"),
                                                 str(tmp_path / "art" / "missing" / "side.png")]
    assert resolve_sketch(stage.GetPrimAtPath(f"{VS}/KeyCameras")) is None


def _camera_ground_truth(C: np.ndarray, focal: float, h_ap: float, v_ap: float,
                         size: tuple[int, int]) -> np.ndarray:
    """P of an unrotated pinhole camera at C looking down -Z (y up; pixels y down), built
    from the definitions: fx = focal / h_ap * W, principal point at the image centre."""
    W, H = size
    fx, fy = focal / h_ap * W, focal / v_ap * H
    M = np.array([[fx, 0.0, -W / 2], [0.0, -fy, -H / 2], [0.0, 0.0, -1.0]])
    return M @ np.hstack([np.eye(3), -C[:, None]])


def _project(P: np.ndarray, X: np.ndarray) -> np.ndarray:
    h = np.hstack([X, np.ones((len(X), 1))]) @ P.T
    return h[:, :2] / h[:, 2:]


def test_key_camera_matrix_precedence_over_the_camera(tmp_path):
    """vd:cameraMatrix with vd:imageSize is the key camera when authored; else vd:camera."""
    path = tmp_path / "vs.usda"
    layer = Sdf.Layer.CreateNew(str(path))
    stage = Usd.Stage.Open(layer)
    vs = UsdGeom.Xform.Define(stage, "/VS")  # a view space frame moved in the world
    vs.AddTranslateOp().Set(Gf.Vec3d(0.0, 1.0, 0.0))
    C = np.array([0.0, 1.0, 5.0])
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.AddTranslateOp().Set(Gf.Vec3d(*C))
    cam.CreateFocalLengthAttr(50.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(24.0)
    size = (360, 240)
    P_cam_world = _camera_ground_truth(C, 50.0, 36.0, 24.0, size)
    # a different recovered P, in the view space frame: the same camera 1 unit further back
    P_rec_world = _camera_ground_truth(C + [0, 0, 1.0], 50.0, 36.0, 24.0, size)
    T = np.eye(4)
    T[3, :3] = [0.0, 1.0, 0.0]  # view space frame -> world (row vectors)
    P_rec_vs = P_rec_world @ T.T
    kv = stage.DefinePrim("/VS/Front", "VdKeyView")
    kv.CreateRelationship("vd:camera").SetTargets([Sdf.Path("/Cam")])
    kv.CreateAttribute("vd:cameraMatrix", Sdf.ValueTypeNames.DoubleArray).Set(
        P_rec_vs.reshape(-1).tolist())
    kv.CreateAttribute("vd:imageSize", Sdf.ValueTypeNames.Int2).Set(Gf.Vec2i(*size))
    layer.Save()
    X = np.random.default_rng(3).normal(size=(20, 3)) + [0.0, 1.0, 0.0]

    fresh = Usd.Stage.Open(str(path))
    q = KeyViewQuery(fresh.GetPrimAtPath("/VS/Front"))
    assert q.camera == "/Cam" and q.image_size == size
    P, got = key_camera_matrix(q)  # world frame
    assert got == size
    np.testing.assert_allclose(_project(P, X), _project(P_rec_world, X), atol=1e-9)
    with pytest.raises(VdError, match="differs from the key view's vd:imageSize 360x240"):
        key_camera_matrix(q, image_size=(100, 100))
    # without the matrix the camera is the key camera, at the key view's image size
    fresh.GetPrimAtPath("/VS/Front").GetAttribute("vd:cameraMatrix").Clear()
    P, _ = key_camera_matrix(KeyViewQuery(fresh.GetPrimAtPath("/VS/Front")))
    np.testing.assert_allclose(_project(P, X), _project(P_cam_world, X), atol=1e-6)
    # into a mesh's frame: world points of the frame's local points
    F = np.eye(4)
    F[3, :3] = [0.5, 0.0, -0.25]
    P_f, _ = key_camera_matrix(KeyViewQuery(fresh.GetPrimAtPath("/VS/Front")), F)
    np.testing.assert_allclose(_project(P_f, X), _project(P_cam_world, X + F[3, :3]),
                               atol=1e-6)
    # neither: a one-line error naming the key view
    fresh.GetPrimAtPath("/VS/Front").GetRelationship("vd:camera").ClearTargets(True)
    with pytest.raises(VdError, match="/VS/Front: key view has neither vd:cameraMatrix"):
        key_camera_matrix(KeyViewQuery(fresh.GetPrimAtPath("/VS/Front")))
    bad = fresh.GetPrimAtPath("/VS/Front")
    bad.GetAttribute("vd:cameraMatrix").Set([1.0, 2.0, 3.0])
    with pytest.raises(VdError, match="vd:cameraMatrix has 3 values, expected 12"):
        key_camera_matrix(KeyViewQuery(bad))


def test_view_space_reopened_in_a_fresh_stage(tmp_path):
    """Written with the authoring API, read in a fresh stage: every value as constructed."""
    from vdusd.authoring.layers import KeySample, MeshData, write_view_space

    base = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 1]], dtype=np.float32)
    mesh = MeshData(base, np.array([3, 3]), np.array([0, 1, 2, 0, 2, 3]), write_normals=False)
    dirs = {"Front": (0.0, 0.0, -1.0), "Left": (0.6, 0.0, -0.8)}
    look = (0.5, 0.5, 0.0)
    samples = [KeySample(f"pose{k}", base + np.float32(0.1 * (i + 1)), d, 3.0 + i,
                         focal_length=35.0 + i, look_at=look, key_view=k,
                         sketch=f"./sketch_{k}.png")
               for i, (k, d) in enumerate(dirs.items())]
    samples.append(KeySample("poseFar", base * np.float32(2), dirs["Front"], 6.0,
                             look_at=look, key_view="Front"))
    files = write_view_space(tmp_path, samples, mesh=mesh, look_at=look)
    fresh = Usd.Stage.Open(str(files.shot))
    q = ViewSpaceQuery(fresh.GetPrimAtPath(VS))
    d = q.data
    assert d.key_names == ("Front", "Left")
    np.testing.assert_allclose(d.directions, [dirs["Front"], dirs["Left"]], atol=1e-12)
    np.testing.assert_allclose(d.look_ats, [look, look])
    np.testing.assert_allclose(d.reference_look_at, look)
    rows = sorted(zip(d.sample_key.tolist(), d.sample_distance.tolist(),
                      d.sample_focal.tolist(), [d.pose_names[p] for p in d.sample_pose],
                      strict=True))
    assert rows == [(0, 3.0, 35.0, "poseFront"), (0, 6.0, 50.0, "poseFar"),
                    (1, 4.0, 36.0, "poseLeft")]
    truth = {"poseFront": base + np.float32(0.1), "poseLeft": base + np.float32(0.2),
             "poseFar": base * np.float32(2)}
    for i, n in enumerate(d.pose_names):
        np.testing.assert_array_equal(d.poses[i], truth[n])
    assert [kv.sketch for kv in q.key_views] == [str(tmp_path / "sketch_Front.png"),
                                                 str(tmp_path / "sketch_Left.png")]
    assert q.mesh.GetPath() == "/Character/Body"
    np.testing.assert_array_equal(q.base_points, base)


def test_local_time_sampled_variant_is_composed_at_its_earliest_sample(monkeypatch):
    root = Sdf.Layer.CreateAnonymous("root.usda")
    stage = Usd.Stage.Open(root)
    m = _mesh(stage, "/M", _quad(0.0))
    make_rest_variant(root, "/M")
    vs = m.GetPrim().GetVariantSets().GetVariantSet("vdPose")
    vs.AddVariant("walk")
    vs.SetVariantSelection("walk")
    with vs.GetVariantEditContext():
        m.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(_quad(3.0)), 5.0)
        m.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(_quad(4.0)), 1.0)
    vs.SetVariantSelection("rest")
    opened = _count_compositions(monkeypatch)
    _, pts = read_pose_variants(m.GetPrim(), ["rest", "walk"])
    assert opened == [Sdf.Path("/M")]  # the rest variant fast, the time-sampled one composed
    np.testing.assert_array_equal(pts[0], _quad(0.0))
    np.testing.assert_array_equal(pts[1], _quad(4.0))  # the sample at time 1
    np.testing.assert_array_equal(pts[1], _selected_points(m.GetPrim(), "vdPose", "walk"))
    assert vs.GetVariantSelection() == "rest"


def test_pose_variant_held_in_a_payload_reads_as_composed(tmp_path) -> None:
    """A pose variant whose points come through a payload authored inside the variant reads as
    USD composes it (issue 11 c), reopened in a fresh stage."""
    from vdusd.schema.pose_variants import read_pose_variants

    pay = Usd.Stage.CreateNew(str(tmp_path / "pose.usda"))
    UsdGeom.Mesh.Define(pay, "/P").CreatePointsAttr([(1, 2, 3), (4, 5, 6), (7, 8, 9)])
    pay.SetDefaultPrim(pay.GetPrimAtPath("/P"))
    pay.Save()
    st = Usd.Stage.CreateNew(str(tmp_path / "char.usda"))
    mesh = UsdGeom.Mesh.Define(st, "/C/Body")
    mesh.CreateFaceVertexCountsAttr([3])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2])
    vset = mesh.GetPrim().GetVariantSets().AddVariantSet("vdPose")
    for name in ("rest", "kick"):
        vset.AddVariant(name)
        vset.SetVariantSelection(name)
        with vset.GetVariantEditContext():
            if name == "rest":
                mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
            else:
                mesh.GetPrim().GetPayloads().AddPayload("./pose.usda")
    vset.SetVariantSelection("rest")
    st.Save()
    fresh = Usd.Stage.Open(str(tmp_path / "char.usda"))
    names, pts = read_pose_variants(fresh.GetPrimAtPath("/C/Body"), ["kick", "rest"])
    assert names == ["kick", "rest"]
    np.testing.assert_array_equal(pts[0], [[1, 2, 3], [4, 5, 6], [7, 8, 9]])
    np.testing.assert_array_equal(pts[1], [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    # the caller's selection is untouched
    assert fresh.GetPrimAtPath("/C/Body").GetVariantSet("vdPose").GetVariantSelection() == "rest"
