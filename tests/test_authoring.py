"""Writing view spaces as layers, reopening them, augmentation and bad input."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, assert_validator_clean, axis_samples, box_mesh, run_fresh
from pxr import Sdf, Usd, UsdGeom

from vdusd.authoring.layers import (
    KeySample,
    ShotAuthoring,
    add_key_sample,
    orbit_camera,
    write_view_space,
)
from vdusd.errors import VdError
from vdusd.eval.data import BlendSettings
from vdusd.eval.query import ViewSpaceQuery
from vdusd.schema import KeyView, ViewDependentAPI, ViewSpace

VS = "/Character/ViewSpace"
MESH = "/Character/Body"


def _open(folder: Path) -> Usd.Stage:
    return Usd.Stage.Open(str(folder / "shot.usda"))


def test_layers_compose_and_variants_switch(shot_dir: Path) -> None:
    stage = _open(shot_dir)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(MESH))
    base = np.asarray(mesh.GetPointsAttr().Get())
    np.testing.assert_allclose(base, box_mesh().points)
    vset = mesh.GetPrim().GetVariantSets().GetVariantSet("vdPose")
    assert sorted(vset.GetVariantNames()) == sorted(["rest"] + [f"pose{n}" for n in
                                                    ["Front", "Back", "Left", "Right", "Top",
                                                     "Bottom"]])
    # switching the selection in a session layer shows that key pose (points, normals, extent)
    expected = {s.pose_name: s.points for s in axis_samples(box_mesh())}
    with Usd.EditContext(stage, stage.GetSessionLayer()):
        for name, pts in expected.items():
            vset.SetVariantSelection(name)
            got = np.asarray(mesh.GetPointsAttr().Get())
            np.testing.assert_allclose(got, pts, atol=1e-7)
            ext = np.asarray(mesh.GetExtentAttr().Get())
            np.testing.assert_allclose(ext, [pts.min(0), pts.max(0)], atol=1e-7)
            assert len(mesh.GetNormalsAttr().Get()) == len(pts)
    with Usd.EditContext(stage, stage.GetSessionLayer()):
        vset.ClearVariantSelection()
    # the base pose is the selected "rest" variant
    assert vset.GetVariantSelection() == "rest"
    np.testing.assert_allclose(np.asarray(mesh.GetPointsAttr().Get()), base)


def test_typed_prims_and_relationships(shot_dir: Path) -> None:
    stage = _open(shot_dir)
    vs = ViewSpace.Get(stage, VS)
    assert vs and vs.GetTargetRel().GetTargets() == [Sdf.Path(MESH)]
    kvs = vs.GetKeyViews()
    assert [k.GetPath().name for k in kvs] == ["Front", "Back", "Left", "Right", "Top", "Bottom"]
    for kv in kvs:
        cam = stage.GetPrimAtPath(kv.GetCameraRel().GetTargets()[0])
        assert cam.IsA(UsdGeom.Camera)
        # the key camera looks along the key view direction from look-at - d v
        world = np.asarray(UsdGeom.Camera(cam).ComputeLocalToWorldTransform(0))
        v = np.asarray(kv.GetDirectionAttr().Get())
        np.testing.assert_allclose(-world[2, :3], v, atol=1e-12)
        np.testing.assert_allclose(world[3, :3], -4.0 * v, atol=1e-12)
        (sample,) = kv.GetPoseSamples()
        assert sample.GetDistanceAttr().Get() == 4.0
    # one direction for the view space -> mesh relation: vd:target (above); the mesh carries
    # VdViewDependentAPI with its pose variant set and lists no view spaces
    api = ViewDependentAPI(stage.GetPrimAtPath(MESH))
    assert api and api.GetPoseVariantSetAttr().Get() == "vdPose"
    assert not stage.GetPrimAtPath(MESH).GetProperty("vd:viewSpaces")


@pytest.mark.parametrize("ext", [".usda", ".usdc"])
def test_reopen_in_fresh_process_with_only_plugin_path(tmp_path: Path, ext: str) -> None:
    """Write the shot's layers as .usda and as .usdc and check them in a process that never
    imports vdusd: typed prims, fallbacks, docs and variants are intact."""
    files = write_view_space(tmp_path, axis_samples(box_mesh()), mesh=box_mesh(), extension=ext)
    assert files.viewspace.suffix == ext and files.character.suffix == ext
    out = files.shot
    code = f"""
from pxr import Usd, UsdGeom
import sys
s = Usd.Stage.Open({str(out)!r})
vs = s.GetPrimAtPath({VS!r})
assert vs.GetTypeName() == "VdViewSpace" and vs.IsA("VdViewSpace"), vs
assert vs.GetPrimDefinition().GetDocumentation().startswith("A view space")
a = vs.GetAttribute("vd:alpha")
assert a.Get() == 2.0
scratch = Usd.Stage.CreateInMemory()
fresh = scratch.DefinePrim("/x", "VdPoseSample")
assert fresh.GetAttribute("vd:focalLength").Get() == 50.0  # schema fallback, unauthored
assert vs.GetPrimDefinition().GetPropertyDocumentation("vd:alpha").startswith("Exponent alpha")
assert Usd.SchemaRegistry.GetTypeFromName("VdKeyView").typeName == "VdKeyView"
kv = s.GetPrimAtPath({VS!r} + "/Front")
assert kv.IsA("VdKeyView") and kv.GetAttribute("vd:projection").Get() == "perspective"
smp = kv.GetChildren()[0]
assert smp.IsA("VdPoseSample") and smp.GetAttribute("vd:pose").Get() == "poseFront"
assert smp.GetAttribute("vd:samplingTime").Get() == 0.0
m = s.GetPrimAtPath({MESH!r})
assert m.HasAPI("VdViewDependentAPI")
names = m.GetVariantSets().GetVariantSet("vdPose").GetVariantNames()
assert len(names) == 7 and "rest" in names, names
assert "vdusd" not in sys.modules
print("ok")
"""
    proc = run_fresh(code, env_extra={"PXR_PLUGINPATH_NAME": str(REPO / "plugInfo")},
                     with_repo=False)
    assert proc.stdout.strip() == "ok", proc.stderr


def test_query_reads_everything(shot_dir: Path) -> None:
    stage = _open(shot_dir)
    q = ViewSpaceQuery(stage.GetPrimAtPath(VS))
    d = q.data
    samples = axis_samples(box_mesh())
    assert d.poses.dtype == np.float32 and d.poses.flags.c_contiguous
    assert d.poses.shape == (6, len(box_mesh().points), 3)
    for k, s in enumerate(samples):
        np.testing.assert_allclose(d.directions[k], s.direction)
        np.testing.assert_array_equal(d.poses[d.sample_pose[k]], s.points)
    assert d.settings == BlendSettings()
    np.testing.assert_allclose(d.reference_look_at, 0.0)


def test_shared_direction_shares_key_view_sorted_by_distance(tmp_path: Path) -> None:
    mesh = box_mesh(2)
    pts = mesh.points
    tilt = math.radians(0.2)  # within the 0.5 degree tolerance
    samples = [KeySample("far", pts * 1.1, (0, 0, -1), 6.0, key_view="Front"),
               KeySample("near", pts * 0.9, (math.sin(tilt), 0, -math.cos(tilt)), 2.0),
               KeySample("mid", pts, (0, 0, -1), 4.0),
               KeySample("side", pts * 1.2, (1, 0, 0), 4.0, key_view="Side")]
    files = write_view_space(tmp_path, samples, mesh=mesh)
    stage = Usd.Stage.Open(str(files.shot))
    kvs = ViewSpace.Get(stage, VS).GetKeyViews()
    assert [k.GetPath().name for k in kvs] == ["Front", "Side"]
    dists = [s.GetDistanceAttr().Get() for s in kvs[0].GetPoseSamples()]
    assert dists == [2.0, 4.0, 6.0]
    assert [s.GetPoseAttr().Get() for s in kvs[0].GetPoseSamples()] == ["near", "mid", "far"]


def _specs(layer: Sdf.Layer) -> dict[str, object]:
    out: dict[str, object] = {}

    def visit(path: Sdf.Path) -> None:
        spec = layer.GetObjectAtPath(path)
        if isinstance(spec, Sdf.AttributeSpec):
            out[str(path)] = spec.default
        elif isinstance(spec, Sdf.RelationshipSpec):
            out[str(path)] = list(spec.targetPathList.explicitItems)

    layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    return out


def test_augmentation_is_one_call_and_leaves_the_rest_untouched(shot_dir: Path) -> None:
    before = {k: _specs(Sdf.Layer.OpenAsAnonymous(str(shot_dir / f)))
              for k, f in (("vs", "viewspace.usda"), ("ch", "character.usdc"))}
    mesh = box_mesh()
    shot = ShotAuthoring.open(shot_dir)
    kv, _sp = add_key_sample(shot, KeySample("frontNear", mesh.points * 0.5, (0, 0, -1), 2.0))
    shot.save(("character", "viewspace"))
    assert kv == f"{VS}/Front"
    after = {k: _specs(Sdf.Layer.OpenAsAnonymous(str(shot_dir / f)))
             for k, f in (("vs", "viewspace.usda"), ("ch", "character.usdc"))}
    for key in before:
        changed = {p for p, v in before[key].items() if after[key].get(p) != v}
        assert changed == set(), changed  # every prior opinion is untouched
    stage = _open(shot_dir)
    q = ViewSpaceQuery(stage.GetPrimAtPath(VS))
    front = [i for i in range(len(q.data.sample_key)) if q.data.sample_key[i] == 0]
    assert sorted(q.data.sample_distance[front]) == [2.0, 4.0]
    kv_prim = KeyView.Get(stage, kv)
    assert [s.GetDistanceAttr().Get() for s in kv_prim.GetPoseSamples()] == [2.0, 4.0]


def _bad(tmp_path: Path, **change) -> VdError:
    mesh = box_mesh(2)
    samples = axis_samples(mesh)
    for key, value in change.items():
        setattr(samples[0], key, value)
    folder = tmp_path / "bad"
    folder.mkdir()
    with pytest.raises(VdError) as err:
        write_view_space(folder, samples, mesh=mesh)
    assert list(folder.iterdir()) == [], "nothing may be written when validation fails"
    assert "\n" not in str(err.value)
    return err.value


def test_bad_pose_point_count(tmp_path: Path) -> None:
    e = _bad(tmp_path, points=box_mesh(2).points[:-1])
    assert "points, the base mesh has" in str(e)


@pytest.mark.parametrize("direction", [(0, 0, 0), (np.nan, 0, 1), (np.inf, 0, 0)])
def test_bad_direction(tmp_path: Path, direction) -> None:
    e = _bad(tmp_path, direction=direction)
    assert "view direction" in str(e) and "Front" in str(e)


@pytest.mark.parametrize("field,value", [("distance", -1.0), ("distance", float("nan")),
                                         ("focal_length", 0.0), ("focal_length", float("inf"))])
def test_bad_distance_or_focal(tmp_path: Path, field: str, value: float) -> None:
    e = _bad(tmp_path, **{field: value})
    assert "must be finite and > 0" in str(e)


def test_duplicate_sample_rejected(tmp_path: Path) -> None:
    mesh = box_mesh(2)
    samples = [KeySample("a", mesh.points, (0, 0, -1), 3.0),
               KeySample("b", mesh.points * 2, (0, 0, -1), 3.0)]
    with pytest.raises(VdError, match=r"already has a sample with distance 3\.0"):
        write_view_space(tmp_path, samples, mesh=mesh)
    assert list(tmp_path.iterdir()) == []


def test_target_not_a_mesh(tmp_path: Path) -> None:
    from vdusd.authoring.viewspace import define_view_space

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.Xform.Define(stage, "/Character/Body")
    with pytest.raises(VdError, match="must be a Mesh, found Xform"):
        define_view_space(stage, VS, "/Character/Body")
    assert not stage.GetPrimAtPath(VS)


def test_query_errors_name_file_prim_and_value(shot_dir: Path) -> None:
    stage = _open(shot_dir)
    vs_layer = Sdf.Layer.FindOrOpen(str(shot_dir / "viewspace.usda"))
    sample = f"{VS}/Left/S0"
    with Usd.EditContext(stage, vs_layer):
        stage.GetPrimAtPath(sample).GetAttribute("vd:pose").Set("noSuchPose")
    with pytest.raises(VdError) as err:
        ViewSpaceQuery(stage.GetPrimAtPath(VS))
    msg = str(err.value)
    assert "viewspace.usda" in msg and sample in msg and "'noSuchPose'" in msg
    with Usd.EditContext(stage, vs_layer):
        stage.GetPrimAtPath(sample).GetAttribute("vd:pose").Set("poseLeft")
        stage.GetPrimAtPath(f"{VS}/Top").GetAttribute("vd:direction").Set((0, 0, 0))
    with pytest.raises(VdError, match="Top: vd:direction"):
        ViewSpaceQuery(stage.GetPrimAtPath(VS))


def test_query_rejects_variant_with_wrong_point_count(shot_dir: Path) -> None:
    stage = _open(shot_dir)
    ch = Sdf.Layer.FindOrOpen(str(shot_dir / "character.usdc"))
    from vdusd.schema.pose_variants import write_variant_spec

    write_variant_spec(ch, Sdf.Path(MESH), "vdPose", "poseLeft", np.zeros((5, 3), np.float32))
    with pytest.raises(VdError, match="'poseLeft' has 5 points, the base mesh has"):
        ViewSpaceQuery(stage.GetPrimAtPath(VS))


def test_plugin_not_registered_message() -> None:
    code = """
from pxr import Usd
s = Usd.Stage.CreateInMemory()
s.DefinePrim('/V', 'VdViewSpace')
try:
    import vdusd
except ImportError as e:
    print(type(e).__name__, str(e))
"""
    proc = run_fresh(code)
    assert proc.stdout.startswith("PluginNotRegisteredError"), proc.stderr
    assert "PXR_PLUGINPATH_NAME=" in proc.stdout


def test_shot_validates_with_omni_asset_validator(shot_dir: Path) -> None:
    import shutil
    import subprocess
    import sys

    exe = shutil.which("omni_asset_validate") or str(Path(sys.executable).parent /
                                                     "omni_asset_validate")
    env = {"PXR_PLUGINPATH_NAME": str(REPO / "plugInfo"), "PATH": "/usr/bin:/bin"}
    proc = subprocess.run([exe, str(shot_dir / "shot.usda")], capture_output=True, text=True,
                          env=env, timeout=300, check=False)
    assert_validator_clean(proc.stdout + proc.stderr)


def test_orbit_camera_layer_time_range(tmp_path: Path) -> None:
    files = write_view_space(tmp_path, axis_samples(box_mesh(2)), mesh=box_mesh(2),
                             write_camera=lambda st: orbit_camera(st, frames=(10, 20)))
    stage = Usd.Stage.Open(str(files.shot))
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (10.0, 20.0)


def test_cli_add_sample_as_a_layer(shot_dir: Path, tmp_path: Path) -> None:
    import json
    import subprocess
    import sys

    out = tmp_path / "augment.usda"
    cmd = [sys.executable, "-m", "vdusd.cli", "add-sample", str(shot_dir / "shot.usda"),
           "--key-view", f"{VS}/Front", "--pose", "poseBack", "--distance", "2.0",
           "--focal-length", "50", "-o", str(out), "--json"]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["sample"] == f"{VS}/Front/S1"
    before = (shot_dir / "viewspace.usda").read_text()
    stage = Usd.Stage.Open(str(out))  # the new layer alone: only the sample, as overs
    assert stage.GetPrimAtPath(f"{VS}/Front/S1").GetAttribute("vd:distance").Get() == 2.0
    root = Sdf.Layer.CreateAnonymous(".usda")
    root.subLayerPaths = [str(out), str(shot_dir / "shot.usda")]
    composed = Usd.Stage.Open(root)
    q = ViewSpaceQuery(composed.GetPrimAtPath(VS))
    front = q.data.sample_key == 0
    assert sorted(q.data.sample_distance[front]) == [2.0, 4.0]
    assert (shot_dir / "viewspace.usda").read_text() == before  # input untouched
    bad = subprocess.run(cmd[:7] + ["--pose", "nope", "-o", str(tmp_path / "x.usda")],
                         capture_output=True, text=True, check=False, cwd=REPO)
    assert bad.returncode == 2 and "'nope' does not exist" in bad.stderr
    assert not (tmp_path / "x.usda").exists()


def test_add_sample_layer_on_a_key_view_prim(shot_dir: Path, tmp_path: Path, capsys) -> None:
    """The library behind `vdusd add-sample`, given the KeyView schema object and the camera
    prim: distance and focal length measured on the camera (checked against Gf's frustum in the
    view space frame), only the new sample in the layer, nothing printed."""
    from vdusd.authoring.augment import AddedSample, add_sample_layer

    stage = _open(shot_dir)
    kv = KeyView.Get(stage, f"{VS}/Front")
    cam = stage.GetPrimAtPath("/ShotCamera")
    out = tmp_path / "augment.usda"
    res = add_sample_layer(kv, "poseBack", out, camera=cam, time=5.0)
    assert isinstance(res, AddedSample) and capsys.readouterr() == ("", "")
    centre = np.array(UsdGeom.Camera(cam).GetCamera(5.0).frustum.GetPosition())
    vs_world = np.array(UsdGeom.XformCache(5.0).GetLocalToWorldTransform(
        stage.GetPrimAtPath(VS)))
    centre_vs = np.append(centre, 1.0) @ np.linalg.inv(vs_world)
    look = np.array(kv.GetLookAtAttr().Get())
    assert res.distance == pytest.approx(np.linalg.norm(look - centre_vs[:3]), rel=1e-9)
    assert res.focal_length == pytest.approx(
        UsdGeom.Camera(cam).GetFocalLengthAttr().Get(5.0), rel=1e-6)
    assert (res.output, res.sample, res.key_view, res.pose, res.camera) == (
        out, f"{VS}/Front/S1", f"{VS}/Front", "poseBack", "/ShotCamera")
    alone = Usd.Stage.Open(str(out))
    sp = alone.GetPrimAtPath(res.sample)
    assert sp.GetAttribute("vd:distance").Get() == pytest.approx(res.distance)
    assert sp.GetRelationship("vd:camera").GetTargets() == [Sdf.Path("/ShotCamera")]
    layer = Sdf.Layer.FindOrOpen(str(out))  # overs down to the one new (def) sample
    specs: list[Sdf.Path] = []
    layer.Traverse(Sdf.Path.absoluteRootPath, specs.append)
    prims = sorted(str(q) for q in specs if q.IsPrimPath())
    assert prims == sorted(["/Character", VS, f"{VS}/Front", res.sample])
    assert [layer.GetPrimAtPath(q).specifier for q in prims] == [
        Sdf.SpecifierDef if q == res.sample else Sdf.SpecifierOver for q in prims]
    # an explicit distance and focal length need no camera; a missing pose is refused
    res2 = add_sample_layer(kv.GetPrim(), "poseLeft", tmp_path / "b.usda", distance=3.0,
                            focal_length=20.0, sampling_time=2.0)
    assert (res2.distance, res2.focal_length, res2.sampling_time, res2.camera) == (
        3.0, 20.0, 2.0, None)
    with pytest.raises(VdError, match="'nope' does not exist"):
        add_sample_layer(kv, "nope", tmp_path / "c.usda", distance=3.0, focal_length=20.0)
    assert not (tmp_path / "c.usda").exists()
