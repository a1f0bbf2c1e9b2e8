"""`vdusd init`: a shot folder over a character file as a DCC wrote it (issue 11 a)."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import look_at_pinhole
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

from vdusd.authoring.shot_init import init_shot
from vdusd.cli import main
from vdusd.errors import VdError

REAL = Path(__file__).parent / "fixtures" / "real"
BCN_MESHES = ["/root/_dummy_root/Legs/Legs", "/root/_dummy_root/Torso/Torso",
              "/root/_dummy_root/Head/Head"]


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _copy(name: str, tmp_path: Path) -> Path:
    dst = tmp_path / "asset" / name
    dst.parent.mkdir()
    shutil.copy(REAL / name, dst)
    return dst


@pytest.mark.parametrize("name, mpu", [("bcn_epileptic.usdc", 1.0),
                                       ("bcn_epileptic_cm.usdc", 0.01)])
def test_init_bcn_fresh_stage(tmp_path, name, mpu):
    char = _copy(name, tmp_path)
    before = _sha(char)
    res = init_shot(char, tmp_path / "shot")
    assert _sha(char) == before  # never rewritten
    original = Usd.Stage.Open(str(char))
    stage = Usd.Stage.Open(str(tmp_path / "shot" / "shot.usda"))
    # the shot's own metadata is the character's
    assert UsdGeom.GetStageUpAxis(stage) == "Z"
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(mpu)
    assert stage.GetTimeCodesPerSecond() == original.GetTimeCodesPerSecond()
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/root")
    vs = stage.GetPrimAtPath("/root/ViewSpace")
    assert vs.GetTypeName() == "VdViewSpace"
    assert sorted(map(str, vs.GetRelationship("vd:target").GetTargets())) == sorted(BCN_MESHES)
    assert stage.GetPrimAtPath("/root/_dummy_root").IsA(UsdSkel.Root)  # not retyped
    for path in BCN_MESHES:
        prim = stage.GetPrimAtPath(path)
        assert prim.HasAPI("VdViewDependentAPI")
        vset = prim.GetVariantSets().GetVariantSet("vdPose")
        assert vset.GetVariantSelection() == "rest"
        mesh, ref = UsdGeom.Mesh(prim), UsdGeom.Mesh(original.GetPrimAtPath(path))
        times = ref.GetPointsAttr().GetTimeSamples() or [Usd.TimeCode.Default()]
        for t in times:
            np.testing.assert_array_equal(np.array(mesh.GetPointsAttr().Get(t)),
                                          np.array(ref.GetPointsAttr().Get(t)))
        assert mesh.GetNormalsInterpolation() == "faceVarying"
        np.testing.assert_array_equal(np.array(mesh.GetNormalsAttr().Get()),
                                      np.array(ref.GetNormalsAttr().Get()))
        # the rest values live in the variant of the shot's rest layer, not on the prim
        rest = Sdf.Layer.FindOrOpen(str(res.rest))
        assert rest.GetPropertyAtPath(f"{path}{{vdPose=rest}}.points") is not None
        assert not rest.GetAttributeAtPath(f"{path}.points").HasDefaultValue()
    # skinning still resolves through the reference (UsdSkel sees the same binding)
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/root/_dummy_root/skin"))
    assert len(skel.GetJointsAttr().Get()) == 54
    # skeleton space: the cm fixture scales /root, not the skeleton, so the same 6 mm
    assert res.skeletons[0].rest_vs_bind == pytest.approx(0.00634, rel=0.05)
    assert sorted(m.path for m in res.meshes if m.skinned) == sorted(BCN_MESHES)


def test_pose_variant_in_the_shot_beats_the_characters_points(tmp_path):
    """The reason for referencing: a variant authored in the shot's layer stack shows, although
    the DCC authored points directly on the mesh."""
    char = _copy("minetest_character.usdc", tmp_path)
    res = init_shot(char, tmp_path / "shot")
    mesh_path = res.targets[0]
    pose = Sdf.Layer.CreateNew(str(tmp_path / "shot" / "pose.usda"))
    spec = Sdf.CreatePrimInLayer(pose, mesh_path)
    original = Usd.Stage.Open(str(char))
    ref = np.array(UsdGeom.Mesh(original.GetPrimAtPath(mesh_path)).GetPointsAttr().Get())
    moved = ref + np.float32(0.25)
    vs = Sdf.VariantSetSpec(spec, "vdPose")
    v = Sdf.VariantSpec(vs, "up")
    a = Sdf.AttributeSpec(v.primSpec, "points", Sdf.ValueTypeNames.Point3fArray)
    a.default = Vt.Vec3fArray.FromNumpy(moved.astype(np.float32))
    spec.variantSetNameList.Prepend("vdPose")
    pose.Save()
    shot = Sdf.Layer.FindOrOpen(str(res.shot))
    shot.subLayerPaths.insert(0, "./pose.usda")
    stage = Usd.Stage.Open(shot)
    prim = stage.GetPrimAtPath(mesh_path)
    vset = prim.GetVariantSets().GetVariantSet("vdPose")
    assert sorted(vset.GetVariantNames()) == ["rest", "up"]
    vset.SetVariantSelection("up")
    np.testing.assert_allclose(np.array(UsdGeom.Mesh(prim).GetPointsAttr().Get()), moved)
    vset.SetVariantSelection("rest")
    np.testing.assert_array_equal(np.array(UsdGeom.Mesh(prim).GetPointsAttr().Get()), ref)


def _synthetic(path: Path, *, instanceable: bool = False, mesh: bool = True) -> None:
    """A character with an unskinned, time-sampled mesh, indexed faceVarying primvars:normals
    and two GeomSubsets, Y up, centimetres, 30 fps, frames 5-9."""
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Y")
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    stage.SetTimeCodesPerSecond(30)
    stage.SetFramesPerSecond(30)
    stage.SetStartTimeCode(5)
    stage.SetEndTimeCode(9)
    root = UsdGeom.Xform.Define(stage, "/Hero")
    stage.SetDefaultPrim(root.GetPrim())
    if mesh:
        UsdGeom.Xform.Define(stage, "/Hero/Geo")
        m = UsdGeom.Mesh.Define(stage, "/Hero/Geo/Box")
        pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1]],
                       dtype=np.float32)
        for t in (5, 7, 9):
            m.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(pts * (1 + 0.1 * t)), t)
        m.CreateFaceVertexCountsAttr([4, 4])
        m.CreateFaceVertexIndicesAttr([0, 1, 2, 3, 0, 1, 5, 4])
        pv = UsdGeom.PrimvarsAPI(m).CreatePrimvar("normals", Sdf.ValueTypeNames.Normal3fArray,
                                                  UsdGeom.Tokens.faceVarying)
        pv.Set([Gf.Vec3f(0, 0, -1), Gf.Vec3f(0, -1, 0)])
        pv.SetIndices(Vt.IntArray([0, 0, 0, 0, 1, 1, 1, 1]))
        for name, faces in (("front", [0]), ("bottom", [1])):
            UsdGeom.Subset.CreateGeomSubset(m, name, "face", Vt.IntArray(faces),
                                            "materialBind", "partition")
        if instanceable:  # an instance needs an arc: reference a prototype prim
            proto = stage.DefinePrim("/Hero/Proto", "Xform")
            proto.GetReferences().AddInternalReference("/Hero/Geo")
            proto.SetInstanceable(True)
    stage.Save()


def test_init_synthetic_time_samples_indexed_normals_subsets(tmp_path):
    char = tmp_path / "hero.usda"
    _synthetic(char)
    before = _sha(char)
    res = init_shot(char, tmp_path / "shot")
    assert _sha(char) == before
    assert any("not bound to a skeleton" in w for w in res.warnings)
    assert any("no Skeleton" in w for w in res.warnings)
    assert res.meshes[0].time_sampled and not res.meshes[0].skinned
    stage = Usd.Stage.Open(str(res.shot))
    orig = Usd.Stage.Open(str(char))
    assert UsdGeom.GetStageUpAxis(stage) == "Y"
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(0.01)
    assert stage.GetTimeCodesPerSecond() == 30 and stage.GetFramesPerSecond() == 30
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (5, 9)
    assert res.view_space == "/Hero/ViewSpace"
    m, o = (UsdGeom.Mesh(s.GetPrimAtPath("/Hero/Geo/Box")) for s in (stage, orig))
    assert m.GetPointsAttr().GetTimeSamples() == [5.0, 7.0, 9.0]
    for t in (5, 6, 7, 9):
        np.testing.assert_array_equal(np.array(m.GetPointsAttr().Get(t)),
                                      np.array(o.GetPointsAttr().Get(t)))
    pv = UsdGeom.PrimvarsAPI(m).GetPrimvar("normals")
    assert pv.GetInterpolation() == "faceVarying" and pv.IsIndexed()
    np.testing.assert_array_equal(np.array(pv.ComputeFlattened()),
                                  np.array(UsdGeom.PrimvarsAPI(o).GetPrimvar("normals")
                                           .ComputeFlattened()))
    assert set(res.moved["/Hero/Geo/Box"]) >= {"points", "primvars:normals",
                                               "primvars:normals:indices"}
    subsets = {s.GetPrim().GetName(): list(s.GetIndicesAttr().Get())
               for s in UsdGeom.Subset.GetAllGeomSubsets(m)}
    assert subsets == {"front": [0], "bottom": [1]}
    assert UsdGeom.Subset.ValidateFamily(m, "face", "materialBind")[0]


def test_init_bad_input(tmp_path):
    nomesh = tmp_path / "nomesh.usda"
    _synthetic(nomesh, mesh=False)
    with pytest.raises(VdError, match=r"nomesh\.usda.*/Hero.*no Mesh"):
        init_shot(nomesh, tmp_path / "a")
    assert not (tmp_path / "a").exists()
    inst = tmp_path / "inst.usda"
    _synthetic(inst, instanceable=True)
    with pytest.raises(VdError, match=r"inst\.usda.*/Hero/Proto.*instanceable"):
        init_shot(inst, tmp_path / "b")
    hero = tmp_path / "hero.usda"
    _synthetic(hero)
    with pytest.raises(VdError, match=r"/Hero/Geo.*--target /Hero/Geo is not a Mesh"):
        init_shot(hero, tmp_path / "c", targets=["/Hero/Geo"])
    with pytest.raises(VdError, match=r"character file does not exist"):
        init_shot(tmp_path / "missing.usda", tmp_path / "d")
    # a folder with a TD's files is refused, and --force replaces only init's own files
    folder = tmp_path / "busy"
    folder.mkdir()
    (folder / "notes.txt").write_text("mine")
    with pytest.raises(VdError, match=r"busy.*not empty.*notes\.txt.*--force"):
        init_shot(hero, folder)
    assert sorted(p.name for p in folder.iterdir()) == ["notes.txt"]
    init_shot(hero, folder, force=True)
    assert (folder / "notes.txt").read_text() == "mine"
    assert (folder / "shot.usda").is_file()


def test_init_cli_json_and_errors(tmp_path, capsys):
    char = _copy("bcn_epileptic.usdc", tmp_path)
    assert main(["init", str(char), "-o", str(tmp_path / "s"), "--target", BCN_MESHES[1],
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["targets"] == [BCN_MESHES[1]] and out["upAxis"] == "Z"
    assert out["skeletons"][0]["joints"] == 54
    assert [m["points"] for m in out["meshes"]] == [1170]
    stage = Usd.Stage.Open(str(tmp_path / "s" / "shot.usda"))
    legs = stage.GetPrimAtPath(BCN_MESHES[0])
    assert not legs.GetVariantSets().HasVariantSet("vdPose")  # not targeted, untouched
    assert main(["init", str(char), "-o", str(tmp_path / "s")]) == 2
    assert "not empty" in capsys.readouterr().err


def _look_camera(centre, target, up, f=1500.0, w=1280, h=960):
    """3x4 pinhole P (pixels, y down) at `centre` looking at `target` (as cli_probe.py)."""
    return look_at_pinhole(centre, target, up, f, w, h)


def _clicks(char: Path, folder: Path) -> tuple[Path, Path, np.ndarray]:
    """Correspondences and pose targets: the rest joints projected through a known camera
    30 degrees off the front, 20 above; returns the files and the true view direction."""
    stage = Usd.Stage.Open(str(char))
    skel = next(UsdSkel.Skeleton(p) for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))
    world = np.array(UsdSkel.Cache().GetSkelQuery(skel).ComputeJointWorldTransforms(
        UsdGeom.XformCache(), True))[:, 3, :3]
    joints = [str(j) for j in skel.GetJointsAttr().Get()]
    up, front = np.array([0, 0, 1.0]), np.array([0, -1.0, 0])
    side = np.cross(up, front)
    look = (world.min(0) + world.max(0)) / 2
    a, e = np.radians(30), np.radians(20)
    d = np.cos(e) * (np.cos(a) * front + np.sin(a) * side) + np.sin(e) * up
    centre = look + 2.2 * float(np.ptp(world[:, 2])) * d
    P = _look_camera(centre, look, up)
    hom = np.c_[world, np.ones(len(world))] @ P.T
    px = hom[:, :2] / hom[:, 2:]
    corr, targets = folder / "clicks.json", folder / "targets.json"
    image = {"width": 1280, "height": 960}
    corr.write_text(json.dumps({"image": image, "points": [
        {"joint": j, "pixel": px[i].tolist()} for i, j in enumerate(joints)]}))
    moved = px.copy()
    hand = [i for i, j in enumerate(joints) if "hand_left" in j.lower()]
    moved[hand] += np.array([0.0, -20.0])
    targets.write_text(json.dumps({"image": image, "targets": {
        j: moved[i].tolist() for i, j in enumerate(joints)}}))
    return corr, targets, -d


def _meta(path: Path) -> tuple:
    layer = Sdf.Layer.FindOrOpen(str(path))
    return (layer.pseudoRoot.GetInfo("upAxis"), layer.pseudoRoot.GetInfo("metersPerUnit"),
            layer.timeCodesPerSecond)


def test_cli_chain_with_into(tmp_path, capsys):
    """init -> recover-camera --into -> pose --into -> add-sample --into -> bake --into ->
    validate on the Blender export, with no hand-written layer. The view space targets the
    Torso only: driving several meshes through the bake is another change (i/multimesh)."""
    char = _copy("bcn_epileptic.usdc", tmp_path)
    before = _sha(char)
    shot_dir = tmp_path / "shot"
    shot = str(shot_dir / "shot.usda")
    corr, targets, true_dir = _clicks(char, tmp_path)

    def run(*argv) -> dict:
        code = main([*argv, "--json"])
        out = capsys.readouterr()
        assert code == 0, out.err
        return json.loads(out.out)

    run("init", str(char), "-o", str(shot_dir), "--target", BCN_MESHES[1])
    rec = run("recover-camera", str(corr), "--into", shot, "--name", "Diag",
              "-o", str(shot_dir / "diag_view.usda"))
    assert rec["key_view_prim"] == "/root/ViewSpace/Diag"  # under the root, the init's space
    err = np.degrees(np.arccos(np.clip(np.dot(rec["view_direction"], true_dir), -1, 1)))
    assert err < 1e-3
    posed = run("pose", "--into", shot, "--camera", rec["camera_prim"], "--targets",
                str(targets), "--variant", "diag", "--no-limits")
    assert posed["rms_px"] < 0.5
    run("add-sample", shot, "--key-view", rec["key_view_prim"], "--pose", "diag",
        "--into", shot, "-o", str(shot_dir / "diag_sample.usda"))
    run("bake", shot, "--camera", rec["camera_prim"], "--frames", "1:3", "--into", shot,
        "-o", str(shot_dir / "bake.usdc"))
    run("guides", shot, "--camera", rec["camera_prim"], "--frames", "1:3", "--into", shot,
        "-o", str(shot_dir / "guides.usda"))
    # deform --into: three torso points seen 6 px to the right in the sketch
    work = Usd.Stage.Open(shot)
    mesh = UsdGeom.Mesh(work.GetPrimAtPath(BCN_MESHES[1]))
    with Usd.EditContext(work, work.GetSessionLayer()):
        mesh.GetPrim().GetVariantSets().GetVariantSet("vdPose").SetVariantSelection("diag")
    pts = np.array(mesh.GetPointsAttr().Get(Usd.TimeCode.Default()), dtype=np.float64)
    xf = np.array(mesh.ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
    P = np.array(rec["camera_matrix"])
    hom = (np.c_[pts, np.ones(len(pts))] @ xf) @ P.T
    px = hom[:, :2] / hom[:, 2:]
    (tmp_path / "pts.json").write_text(json.dumps({"version": 1, "radius": 0.2, "pairs": [
        {"point": i, "pixel": (px[i] + [6.0, 0.0]).tolist()} for i in (10, 200, 400)]}))
    del work
    deformed = run("deform", "--stage", shot, "--camera", rec["key_view_prim"], "--variant",
                   "diag", "--mesh", BCN_MESHES[1], "--points", str(tmp_path / "pts.json"),
                   "--cells", "500", "--into", shot, "-o", str(shot_dir / "deform.usda"))
    assert deformed["rms_px"]["after"] < 0.5
    layer = Sdf.Layer.FindOrOpen(shot)
    layer.Reload()
    assert list(layer.subLayerPaths) == [
        "./bake.usdc", "./deform.usda", "./guides.usda", "./diag_sample.usda",
        "./pose_diag.usda", "./diag_view.usda", "./viewspace.usda", "./rest.usdc",
        "./character.usda"]
    assert (layer.startTimeCode, layer.endTimeCode) == (1.0, 3.0)  # set by bake --into
    for name in ("shot.usda", "diag_view.usda", "pose_diag.usda", "diag_sample.usda",
                 "bake.usdc", "rest.usdc", "viewspace.usda", "guides.usda", "deform.usda"):
        assert _meta(shot_dir / name) == ("Z", 1.0, 24.0), name
    for name in ("pose_diag.usda", "diag_sample.usda", "diag_view.usda", "guides.usda",
                 "deform.usda"):
        assert not list(Sdf.Layer.FindOrOpen(str(shot_dir / name)).subLayerPaths), name
    report = run("validate", shot)
    assert report["errors"] == 0, report["findings"]
    assert _sha(char) == before
    # the pose is visible in the composed shot: with 'diag' selected the torso moved
    stage = Usd.Stage.Open(shot)
    torso = stage.GetPrimAtPath(BCN_MESHES[1])
    vset = torso.GetVariantSets().GetVariantSet("vdPose")
    assert set(vset.GetVariantNames()) == {"rest", "diag"}
    original = Usd.Stage.Open(str(char))
    rest_pts = np.array(UsdGeom.Mesh(original.GetPrimAtPath(BCN_MESHES[1]))
                        .GetPointsAttr().Get())
    with Usd.EditContext(stage, stage.GetSessionLayer()):
        vset.SetVariantSelection("diag")
    diag = np.array(UsdGeom.Mesh(torso).GetPointsAttr().Get(Usd.TimeCode.Default()))
    assert np.linalg.norm(diag - rest_pts, axis=1).max() > 1e-3
    # the bake was made before the deform: at the key camera it is the undeformed key pose
    baked = np.array(UsdGeom.Mesh(torso).GetPointsAttr().Get(1.0))
    np.testing.assert_allclose(baked, pts, atol=1e-5)
    moved_by_deform = np.linalg.norm(diag - pts, axis=1)
    assert moved_by_deform.max() > 1e-4  # the deform layer's variant is what composes


def test_recover_camera_targets_every_mesh_and_add_sample_remedy(tmp_path, capsys):
    """Item 3: several meshes and no --target: every mesh (recover-camera over the plain
    character); an explicit --target wins; add-sample on a view space without a target names
    the flag that fixes it."""
    char = _copy("bcn_epileptic.usdc", tmp_path)
    corr, _, _ = _clicks(char, tmp_path)
    assert main(["recover-camera", str(corr), "--stage", str(char), "--name", "A",
                 "-o", str(tmp_path / "a.usda"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["key_view_prim"] == "/root/ViewSpace/A"  # item 7: under the defaultPrim
    layer = Sdf.Layer.FindOrOpen(str(tmp_path / "a.usda"))
    rel = layer.GetRelationshipAtPath("/root/ViewSpace.vd:target")
    assert sorted(map(str, rel.targetPathList.GetAddedOrExplicitItems())) == sorted(BCN_MESHES)
    assert main(["recover-camera", str(corr), "--stage", str(char), "--name", "B",
                 "--target", BCN_MESHES[2], "-o", str(tmp_path / "b.usda")]) == 0
    b_layer = Sdf.Layer.FindOrOpen(str(tmp_path / "b.usda"))
    rel = b_layer.GetRelationshipAtPath("/root/ViewSpace.vd:target")
    assert list(map(str, rel.targetPathList.GetAddedOrExplicitItems())) == [BCN_MESHES[2]]
    capsys.readouterr()
    assert main(["recover-camera", str(corr), "--stage", str(char), "--name", "C",
                 "--target", "/root/_dummy_root", "-o", str(tmp_path / "c.usda")]) == 2
    assert "--target /root/_dummy_root is not a Mesh" in capsys.readouterr().err
    # a view space with no target: add-sample says how to fix it
    shot = Sdf.Layer.CreateNew(str(tmp_path / "s.usda"))
    shot.subLayerPaths = ["./b.usda", f"./asset/{char.name}"]
    shot.Save()
    nt = Sdf.Layer.FindOrOpen(str(tmp_path / "b.usda"))
    nt.GetRelationshipAtPath("/root/ViewSpace.vd:target").targetPathList.ClearEdits()
    nt.Save()
    assert main(["add-sample", str(tmp_path / "s.usda"), "--key-view", "/root/ViewSpace/B",
                 "--pose", "x", "-o", str(tmp_path / "x.usda")]) == 2
    err = capsys.readouterr().err
    assert "/root/ViewSpace" in err and "recover-camera --target" in err


def test_add_to_shot_order_cycles_and_time_range(tmp_path):
    from vdusd.authoring.layers import add_to_shot

    shot = Sdf.Layer.CreateNew(str(tmp_path / "shot.usda"))
    shot.subLayerPaths = ["./base.usda"]
    shot.Save()
    Sdf.Layer.CreateNew(str(tmp_path / "base.usda")).Save()
    bake = Sdf.Layer.CreateNew(str(tmp_path / "bake.usda"))
    bake.customLayerData = {"vdusd": {"viewSpace": "/V", "camera": "/C", "frames": [1, 2]}}
    bake.Save()
    add_to_shot(tmp_path / "shot.usda", tmp_path / "bake.usda", strongest=True,
                time_range=(4, 9))
    over = Sdf.Layer.CreateNew(str(tmp_path / "over.usda"))
    over.subLayerPaths = ["./shot.usda"]  # a layer written over STAGE = the shot
    over.Save()
    add_to_shot(tmp_path / "shot.usda", tmp_path / "over.usda")
    add_to_shot(tmp_path / "shot.usda", tmp_path / "over.usda")  # again: moved, not repeated
    for layer in (shot, over):
        layer.Reload()
    assert list(shot.subLayerPaths) == ["./bake.usda", "./over.usda", "./base.usda"]
    assert list(over.subLayerPaths) == []  # no cycle
    assert (shot.startTimeCode, shot.endTimeCode) == (4.0, 9.0)
    add_to_shot(tmp_path / "shot.usda", tmp_path / "bake.usda", strongest=True,
                time_range=(0, 100))
    shot.Reload()
    assert (shot.startTimeCode, shot.endTimeCode) == (4.0, 9.0)  # only set where it has none
    with pytest.raises(VdError, match=r"missing\.usda.*--into must name an existing"):
        add_to_shot(tmp_path / "missing.usda", tmp_path / "over.usda")


def test_init_on_the_demo_character(tmp_path):
    """The demo's character already has a rest variant and key poses: through init every
    variant composes to the same points as in the character itself."""
    from vdusd.demo.shot import build_demo

    demo = tmp_path / "demo"
    build_demo(demo, resolution="small", frames=(1, 6), preview=False)
    char = demo / "character.usdc"
    before = _sha(char)
    res = init_shot(char, tmp_path / "shot")
    assert _sha(char) == before and res.view_space == "/Character/ViewSpace"
    assert res.targets == ["/Character/Body"] and res.meshes[0].skinned
    shot, orig = Usd.Stage.Open(str(res.shot)), Usd.Stage.Open(str(char))
    names = None
    for stage in (shot, orig):
        vset = stage.GetPrimAtPath("/Character/Body").GetVariantSets().GetVariantSet("vdPose")
        assert vset.GetVariantSelection() == "rest"
        names = names or vset.GetVariantNames()
        assert vset.GetVariantNames() == names and len(names) > 2
    for name in names:
        got = []
        for stage in (shot, orig):
            prim = stage.GetPrimAtPath("/Character/Body")
            with Usd.EditContext(stage, stage.GetSessionLayer()):
                prim.GetVariantSets().GetVariantSet("vdPose").SetVariantSelection(name)
            got.append(np.array(UsdGeom.Mesh(prim).GetPointsAttr().Get()))
        np.testing.assert_array_equal(got[0], got[1], err_msg=name)


def test_recover_camera_with_vertex_clicks_keeps_the_inits_targets(tmp_path, capsys):
    char = _copy("bcn_epileptic.usdc", tmp_path)
    init_shot(char, tmp_path / "shot")
    corr, _, _ = _clicks(char, tmp_path)
    data = json.loads(corr.read_text())
    stage = Usd.Stage.Open(str(char))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(BCN_MESHES[1]))
    pts = np.array(mesh.GetPointsAttr().Get(), dtype=np.float64)
    xf = np.array(mesh.ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
    assert main(["recover-camera", str(corr), "--stage", str(char), "--name", "J",
                 "-o", str(tmp_path / "j.usda"), "--json"]) == 0
    P = np.array(json.loads(capsys.readouterr().out)["camera_matrix"])
    hom = (np.c_[pts[[5, 50, 500]], np.ones(3)] @ xf) @ P.T
    data["mesh"] = BCN_MESHES[1]
    data["points"] += [{"vertex": v, "pixel": (hom[k, :2] / hom[k, 2]).tolist()}
                       for k, v in enumerate((5, 50, 500))]
    corr.write_text(json.dumps(data))
    shot = str(tmp_path / "shot" / "shot.usda")
    assert main(["recover-camera", str(corr), "--into", shot, "--name", "V",
                 "-o", str(tmp_path / "shot" / "v.usda")]) == 0
    composed = Usd.Stage.Open(shot)
    rel = composed.GetPrimAtPath("/root/ViewSpace").GetRelationship("vd:target")
    assert sorted(map(str, rel.GetTargets())) == sorted(BCN_MESHES)
