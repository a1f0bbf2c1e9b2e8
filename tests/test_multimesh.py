"""A view space drives a whole character (issue 11 b, e): every targeted mesh is baked, a bake
at each key camera reproduces every mesh's key pose exactly, and skinned meshes look the same
in usd-core's composed points and in UsdSkel.BakeSkinning of the composed shot (no double
skinning: the bake and the pose variants make the mesh's skinning inert). Tested on the real
BCN fixture (three skinned meshes, rest != bind, an 80-frame animation) and on the demo with a
second mesh. Ground truth (the key poses) is constructed here; every check reopens the files."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

import vdusd  # noqa: F401  (registers the schema)
from vdusd.authoring.viewspace import add_pose_sample, define_key_view, define_view_space
from vdusd.eval.bake import bake
from vdusd.eval.query import ViewSpaceQuery, find_view_spaces
from vdusd.schema.pose_variants import write_pose_variant
from vdusd.schema.skinning import bound_skeleton
from vdusd.schema.validators import validate_stage

REAL = Path(__file__).parent / "fixtures" / "real"
BCN_MESHES = ("/root/_dummy_root/Legs/Legs", "/root/_dummy_root/Torso/Torso",
              "/root/_dummy_root/Head/Head")
BCN_VS = "/root/ViewSpace"
KEYS = (("Front", (0.0, 1.0, 0.0), "lean"), ("Side", (-1.0, 0.0, 0.0), "stretch"))


def _key_pose(base: np.ndarray, name: str, centre: np.ndarray) -> np.ndarray:
    """Ground-truth key pose `name` of a mesh: "lean" shears every point along x by 0.2 of its
    height above the centre; "stretch" scales it about the centre by 1.1 (float32)."""
    p = base.astype(np.float64)
    if name == "lean":
        p[:, 0] += 0.2 * (p[:, 2] - centre[2])
    else:
        p = centre + 1.1 * (p - centre)
    return p.astype(np.float32)


def _look_at_xform(eye: np.ndarray, centre: np.ndarray, up: np.ndarray) -> Gf.Matrix4d:
    """The camera-to-world transform of a camera at `eye` looking at `centre`."""
    view = Gf.Matrix4d().SetLookAt(Gf.Vec3d(*eye), Gf.Vec3d(*centre), Gf.Vec3d(*up))
    return view.GetInverse()


def _bcn_shot(folder: Path, fixture: str = "bcn_epileptic_anim.usdc") -> tuple[Path, dict]:
    """shot.usda over a copy of the BCN fixture, referenced at /root (its binding then comes
    through a reference, as `vdusd init` makes it): poses.usda (pose variants lean/stretch on
    the three meshes), viewspace.usda (a view space targeting /root/_dummy_root, two key views
    with key cameras) and camera.usda (/BakeCam at the key cameras at frames 1 and 2, between
    them at 3). Returns (shot path, {mesh path: {pose: points}})."""
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(REAL / fixture, folder / "character.usdc")
    char = Usd.Stage.Open(str(folder / "character.usdc"))
    shot = Sdf.Layer.CreateNew(str(folder / "shot.usda"))
    shot.subLayerPaths = ["./camera.usda", "./viewspace.usda", "./poses.usda"]
    for key in ("upAxis", "metersPerUnit"):
        shot.pseudoRoot.SetInfo(key, char.GetRootLayer().pseudoRoot.GetInfo(key))
    shot.startTimeCode, shot.endTimeCode = 1, 3
    root = Sdf.CreatePrimInLayer(shot, "/root")
    root.specifier = Sdf.SpecifierDef
    root.typeName = "Xform"
    root.referenceList.prependedItems.append(Sdf.Reference("./character.usdc", "/root"))
    shot.defaultPrim = "root"
    for name in ("camera.usda", "viewspace.usda", "poses.usda"):
        Sdf.Layer.CreateNew(str(folder / name)).Save()
    shot.Save()
    stage = Usd.Stage.Open(str(folder / "shot.usda"))
    pts_all = np.concatenate([np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath(m)).GetPointsAttr()
                                         .Get(), dtype=np.float64) for m in BCN_MESHES])
    centre = 0.5 * (pts_all.min(0) + pts_all.max(0))
    poses: dict[str, dict[str, np.ndarray]] = {}
    stage.SetEditTarget(Usd.EditTarget(Sdf.Layer.Find(str(folder / "poses.usda"))))
    for m in BCN_MESHES:
        base = np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath(m)).GetPointsAttr().Get())
        poses[m] = {name: _key_pose(base, name, centre) for _, _, name in KEYS}
        for name, pts in poses[m].items():
            write_pose_variant(stage, m, name, pts)
    vs_layer = Sdf.Layer.Find(str(folder / "viewspace.usda"))
    stage.SetEditTarget(Usd.EditTarget(vs_layer))
    define_view_space(stage, BCN_VS, BCN_MESHES[0])
    stage.GetPrimAtPath(BCN_VS).GetRelationship("vd:target").SetTargets(
        [Sdf.Path("/root/_dummy_root")])  # a group: every posable Mesh under it
    dist, focal = 4.0, 50.0
    cam_layer = Sdf.Layer.Find(str(folder / "camera.usda"))
    eyes = []
    for kname, d, pose in KEYS:
        define_key_view(stage, BCN_VS, kname, direction=d, look_at=tuple(centre))
        eye = centre - dist * np.asarray(d)
        eyes.append(eye)
        kc = UsdGeom.Camera.Define(stage, f"{BCN_VS}/KeyCameras/{kname}")
        kc.AddTransformOp().Set(_look_at_xform(eye, centre, np.array([0.0, 0, 1])))
        kc.CreateFocalLengthAttr(focal)
        stage.GetPrimAtPath(f"{BCN_VS}/{kname}").GetRelationship("vd:camera").SetTargets(
            [kc.GetPath()])
        add_pose_sample(stage, f"{BCN_VS}/{kname}", distance=dist, focal_length=focal, pose=pose)
    stage.SetEditTarget(Usd.EditTarget(cam_layer))
    cam = UsdGeom.Camera.Define(stage, "/BakeCam")
    cam.CreateFocalLengthAttr(focal)
    op = cam.AddTransformOp()
    mid = centre - dist * np.array([-1.0, 1.0, 0.0]) / np.sqrt(2.0)
    for t, eye in ((1, eyes[0]), (2, eyes[1]), (3, mid)):
        op.Set(_look_at_xform(eye, centre, np.array([0.0, 0, 1])), t)
    for layer in (vs_layer, cam_layer, Sdf.Layer.Find(str(folder / "poses.usda"))):
        layer.Save()
    return folder / "shot.usda", poses


def _add_bake(shot: Path, bake_file: str) -> None:
    layer = Sdf.Layer.FindOrOpen(str(shot))
    layer.subLayerPaths.insert(0, f"./{bake_file}")
    layer.Save()


def _points(stage: Usd.Stage, path: str, t: float) -> np.ndarray:
    return np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath(path)).GetPointsAttr().Get(t),
                      dtype=np.float64)


def _skinned_copy(shot: Path, frames: list[float]) -> Usd.Stage:
    """UsdSkel.BakeSkinning of the composed shot (what a UsdSkel-aware viewer shows), on a stage
    whose root is an anonymous layer over the shot, so no file is edited."""
    wrapper = Sdf.Layer.CreateAnonymous(".usda")
    wrapper.subLayerPaths = [str(shot)]
    stage = Usd.Stage.Open(wrapper)
    assert UsdSkel.BakeSkinning(stage.Traverse(), Gf.Interval(min(frames), max(frames)))
    return stage


def _size(stage: Usd.Stage, meshes, t: float) -> float:
    pts = np.concatenate([_points(stage, m, t) for m in meshes])
    return float(np.linalg.norm(pts.max(0) - pts.min(0)))


def test_bcn_bake_drives_all_three_meshes_and_matches_bakeskinning(tmp_path):
    shot, poses = _bcn_shot(tmp_path / "bcn")
    stage = Usd.Stage.Open(str(shot))
    char = Usd.Stage.Open(str(tmp_path / "bcn" / "character.usdc"))
    assert all(bound_skeleton(char.GetPrimAtPath(m)) for m in BCN_MESHES)
    # the key-poses layer: pose variants carry the inert skinning, the base stays skinned
    assert [str(t.path) for t in ViewSpaceQuery(stage.GetPrimAtPath(BCN_VS),
                                                mesh_descendants=True).targets] == \
        sorted(BCN_MESHES, key=list(BCN_MESHES).index)
    result = bake(stage.GetPrimAtPath(BCN_VS), stage.GetPrimAtPath("/BakeCam"),
                  tmp_path / "bcn" / "bake.usdc")
    assert result.meshes == list(BCN_MESHES) and result.inert_skinning == list(BCN_MESHES)
    assert sum("skinning inert" in w for w in result.warnings) == 3
    _add_bake(shot, "bake.usdc")
    fresh = Usd.Stage.Open(str(shot))
    # at each key camera the bake reproduces each mesh's key pose exactly
    for t, (_, _, pose) in zip((1, 2), KEYS, strict=True):
        for m in BCN_MESHES:
            np.testing.assert_array_equal(_points(fresh, m, t), poses[m][pose])
    # composed points == UsdSkel.BakeSkinning of the composed shot, at several frames
    frames = [1.0, 2.0, 3.0]
    skinned = _skinned_copy(shot, frames)
    size = _size(fresh, BCN_MESHES, 1.0)
    for m in BCN_MESHES:
        assert bound_skeleton(fresh.GetPrimAtPath(m)) is None
        for t in frames:
            err = np.abs(_points(skinned, m, t) - _points(fresh, m, t)).max()
            assert err <= 1e-5 * size, (m, t, err)
    # posing from the baked shot sees the asset's binding again, for the block only
    from vdusd.schema.skinning import authored_skeleton, bindings_restored

    skin = Sdf.Path("/root/_dummy_root/skin")
    assert all(authored_skeleton(fresh.GetPrimAtPath(m)) == skin for m in BCN_MESHES)
    with bindings_restored(fresh) as rebound:
        assert [str(p) for p in rebound] == list(BCN_MESHES)
        assert all(bound_skeleton(fresh.GetPrimAtPath(m)).GetPath() == skin
                   for m in BCN_MESHES)
    assert all(bound_skeleton(fresh.GetPrimAtPath(m)) is None for m in BCN_MESHES)
    assert not fresh.GetSessionLayer().GetPrimAtPath(BCN_MESHES[0])
    # a re-bake over a stage whose older bake already blocks the binding still blocks it
    again = bake(fresh.GetPrimAtPath(BCN_VS), fresh.GetPrimAtPath("/BakeCam"),
                 tmp_path / "bcn" / "bake2.usdc")
    assert again.inert_skinning == list(BCN_MESHES)
    second = Sdf.Layer.FindOrOpen(str(tmp_path / "bcn" / "bake2.usdc"))
    for m in BCN_MESHES:
        rel = second.GetRelationshipAtPath(f"{m}.skel:skeleton")
        assert rel is not None and rel.targetPathList.isExplicit
        assert list(rel.targetPathList.explicitItems) == []
    # control: without the bake layer's block the animation skins the baked points again
    layer = Sdf.Layer.FindOrOpen(str(tmp_path / "bcn" / "bake.usdc"))
    layer.GetPrimAtPath(BCN_MESHES[1]).RemoveProperty(
        layer.GetPrimAtPath(BCN_MESHES[1]).relationships["skel:skeleton"])
    layer.Save()
    again = _skinned_copy(shot, frames)
    plain = Usd.Stage.Open(str(shot))
    assert np.abs(_points(again, BCN_MESHES[1], 2.0)
                  - _points(plain, BCN_MESHES[1], 2.0)).max() > 1e-3 * size


@pytest.mark.parametrize("fixture", ["bcn_epileptic.usdc", "bcn_epileptic_anim.usdc"])
def test_pose_variant_is_not_skinned_again(tmp_path, fixture):
    """usdview with a pose variant selected shows the variant's points (rest != bind by 6 mm,
    and under an animation); with no selection the asset is skinned as before."""
    shot, poses = _bcn_shot(tmp_path / "v", fixture)
    wrapper = Sdf.Layer.CreateAnonymous(".usda")
    wrapper.subLayerPaths = [str(shot)]
    stage = Usd.Stage.Open(wrapper)
    t = 10.0 if "anim" in fixture else Usd.TimeCode.Default()
    before = {m: np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath(m)).GetPointsAttr().Get(t))
              for m in BCN_MESHES}
    for m in BCN_MESHES:
        stage.GetPrimAtPath(m).GetVariantSet("vdPose").SetVariantSelection("lean")
    stage.GetPrimAtPath(BCN_MESHES[0]).GetVariantSet("vdPose").ClearVariantSelection()
    interval = Gf.Interval(10, 10) if "anim" in fixture else Gf.Interval()
    assert UsdSkel.BakeSkinning(stage.Traverse(), interval)
    for m in BCN_MESHES[1:]:
        got = np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath(m)).GetPointsAttr().Get(t))
        np.testing.assert_allclose(got, poses[m]["lean"], atol=1e-6)
    # the unselected mesh is still skinned: BakeSkinning moved its points (rest != bind)
    got = np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath(BCN_MESHES[0])).GetPointsAttr().Get(t))
    assert np.abs(got - before[BCN_MESHES[0]]).max() > 1e-3


def test_validate_and_inspect_see_every_mesh(tmp_path):
    from vdusd.commands.inspect import describe

    shot, _ = _bcn_shot(tmp_path / "bcn", "bcn_epileptic.usdc")
    stage = Usd.Stage.Open(str(shot))
    info = json.loads(json.dumps(describe(ViewSpaceQuery(stage.GetPrimAtPath(BCN_VS),
                                                         mesh_descendants=True))))
    assert [t["mesh"] for t in info["targets"]] == list(BCN_MESHES)
    assert all(t["skinning"] == "skinned by /root/_dummy_root/skin" for t in info["targets"])
    assert [f for f in validate_stage(stage, stock=False) if f.validator.startswith("vdusd:")
            and f.severity == "error"] == []
    # the view space drives the Torso only: the Legs and Head have pose variants, undriven
    session = stage.GetSessionLayer()
    stage.SetEditTarget(Usd.EditTarget(session))
    stage.GetPrimAtPath(BCN_VS).GetRelationship("vd:target").SetTargets(
        [Sdf.Path(BCN_MESHES[1])])
    found = [f for f in validate_stage(stage, stock=False)
             if f.validator == "vdusd:UndrivenPoseMesh"]
    assert sorted(f.path for f in found) == sorted([BCN_MESHES[0], BCN_MESHES[2]])
    assert all(f.severity == "warning" and "no view space drives it" in f.message
               for f in found)


def test_demo_with_a_second_mesh_bakes_both_at_every_key_camera(tmp_path):
    from vdusd.demo.shot import build_demo

    demo = build_demo(tmp_path / "demo", resolution="small", frames=(1, 12))
    folder = demo.files.folder
    stage = Usd.Stage.Open(str(demo.files.shot))
    vs = find_view_spaces(stage)[0]
    q = ViewSpaceQuery(vs)
    # hat.usda: a second mesh with one ground-truth variant per demo pose, added to vd:target
    hat_layer = Sdf.Layer.CreateNew(str(folder / "hat.usda"))
    shot2 = Sdf.Layer.CreateNew(str(folder / "shot2.usda"))
    shot2.subLayerPaths = ["./bakecam.usda", "./hat.usda", "./camera.usdc", "./viewspace.usda",
                           "./character.usdc"]
    src = Sdf.Layer.FindOrOpen(str(demo.files.shot))
    for key in ("upAxis", "metersPerUnit", "startTimeCode", "endTimeCode"):
        if src.pseudoRoot.HasInfo(key):
            shot2.pseudoRoot.SetInfo(key, src.pseudoRoot.GetInfo(key))
    Sdf.Layer.CreateNew(str(folder / "bakecam.usda")).Save()
    shot2.Save()
    s2 = Usd.Stage.Open(str(folder / "shot2.usda"))
    s2.SetEditTarget(Usd.EditTarget(hat_layer))
    hat = UsdGeom.Mesh.Define(s2, "/Character/Hat")
    quad = np.array([[0, 2, 0], [0.3, 2, 0], [0.3, 2, 0.3], [0, 2, 0.3]], dtype=np.float32)
    hat.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(quad))
    hat.CreateFaceVertexCountsAttr([4])
    hat.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    hat_poses = {n: quad + np.float32(0.05 * (i + 1)) for i, n in enumerate(q.data.pose_names)}
    for n, pts in hat_poses.items():
        write_pose_variant(s2, "/Character/Hat", n, pts)
    rel = s2.GetPrimAtPath(vs.GetPath()).GetRelationship("vd:target")
    rel.SetTargets([Sdf.Path("/Character/Body"), Sdf.Path("/Character/Hat")])
    hat_layer.Save()
    # /BakeCam passes through every pose sample's key camera, frame i+1 at sample i
    s2.SetEditTarget(Usd.EditTarget(Sdf.Layer.Find(str(folder / "bakecam.usda"))))
    cam = UsdGeom.Camera.Define(s2, "/BakeCam")
    op = cam.AddTransformOp()
    for i, info in enumerate(q.samples):
        kc = UsdGeom.Camera(s2.GetPrimAtPath(info.camera))
        op.Set(kc.ComputeLocalToWorldTransform(Usd.TimeCode.Default()), i + 1)
        for a in ("focalLength", "horizontalAperture", "verticalAperture"):
            cam.GetPrim().GetAttribute(a).Set(kc.GetPrim().GetAttribute(a).Get(), i + 1)
    Sdf.Layer.Find(str(folder / "bakecam.usda")).Save()
    frames = [float(i + 1) for i in range(len(q.samples))]
    result = bake(s2.GetPrimAtPath(vs.GetPath()), s2.GetPrimAtPath("/BakeCam"),
                  folder / "bake2.usdc", frames=frames)
    assert result.meshes == ["/Character/Body", "/Character/Hat"]
    assert result.inert_skinning == ["/Character/Body"]
    _add_bake(folder / "shot2.usda", "bake2.usdc")
    fresh = Usd.Stage.Open(str(folder / "shot2.usda"))
    q2 = ViewSpaceQuery(fresh.GetPrimAtPath(vs.GetPath()))
    body = {n: q2.targets[0].pose_points([n])[0] for n in q.data.pose_names}
    for i, info in enumerate(q.samples):
        np.testing.assert_array_equal(_points(fresh, "/Character/Body", i + 1), body[info.pose])
        np.testing.assert_array_equal(_points(fresh, "/Character/Hat", i + 1),
                                      hat_poses[info.pose])
    # and the demo's own bake (Body skinned, bind == rest) equals UsdSkel.BakeSkinning
    for shot_file, meshes in ((folder / "shot2.usda", ("/Character/Body", "/Character/Hat")),
                              (demo.files.shot, ("/Character/Body",))):
        comp = Usd.Stage.Open(str(shot_file))
        skinned = _skinned_copy(Path(shot_file), [1.0, 4.0])
        size = _size(comp, meshes, 1.0)
        for m in meshes:
            for t in (1.0, 2.5, 4.0):
                err = np.abs(_points(skinned, m, t) - _points(comp, m, t)).max()
                assert err <= 1e-5 * size, (shot_file, m, t, err)


def test_pose_switch_on_the_root_poses_every_mesh_in_one_click(tmp_path):
    from vdusd.authoring.pose_switch import author_pose_switch

    shot, poses = _bcn_shot(tmp_path / "s")
    stage = Usd.Stage.Open(str(shot))
    layer = Sdf.Layer.FindOrOpen(str(tmp_path / "s" / "poses.usda"))
    root, names = author_pose_switch(stage.GetPrimAtPath(BCN_VS), layer)
    assert str(root) == "/root" and names == ["lean", "stretch"]
    layer.Save()
    wrapper = Sdf.Layer.CreateAnonymous(".usda")
    wrapper.subLayerPaths = [str(shot)]
    fresh = Usd.Stage.Open(wrapper)
    # the per-mesh variants still read as before, with no selection anywhere
    q = ViewSpaceQuery(fresh.GetPrimAtPath(BCN_VS), mesh_descendants=True)
    for t, r in zip(q.targets, q.point_ranges, strict=True):
        for i, name in enumerate(q.data.pose_names):
            np.testing.assert_array_equal(q.data.poses[i, r], poses[str(t.path)][name])
    # one selection on the root poses every mesh, and UsdSkel does not skin it again
    fresh.GetPrimAtPath("/root").GetVariantSet("vdPose").SetVariantSelection("stretch")
    for m in BCN_MESHES:
        np.testing.assert_array_equal(_points(fresh, m, 10.0), poses[m]["stretch"])
    assert UsdSkel.BakeSkinning(fresh.Traverse(), Gf.Interval(10, 10))
    for m in BCN_MESHES:
        np.testing.assert_allclose(_points(fresh, m, 10.0), poses[m]["stretch"], atol=1e-6)
    # a mesh's own selection is stronger than the switch
    fresh.GetPrimAtPath(BCN_MESHES[2]).GetVariantSet("vdPose").SetVariantSelection("lean")
    np.testing.assert_array_equal(_points(fresh, BCN_MESHES[2], 10.0), poses[BCN_MESHES[2]]["lean"])
