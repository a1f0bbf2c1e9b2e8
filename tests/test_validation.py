"""vdusd validators: registered with UsdValidation, each fires on a stage built to break it and
stays silent on a good shot; `vdusd validate` output and exit codes."""

from __future__ import annotations

import json
import math

import pytest
from pxr import Gf, Sdf, Usd, UsdValidation, Vt

import vdusd  # noqa: F401
from vdusd.validation import register_validators, validate_stage, validator_names

VS = "/Character/ViewSpace"


@pytest.fixture(scope="module")
def shot(tmp_path_factory):
    from see_shots import bake_shot, make_shot

    folder = tmp_path_factory.mktemp("vshot")
    return bake_shot(make_shot(folder, frames=(1, 6)))


def open_session(path) -> Usd.Stage:
    """Open the shot and direct edits to its session layer (the files stay untouched)."""
    stage = Usd.Stage.Open(str(path))
    stage.SetEditTarget(Usd.EditTarget(stage.GetSessionLayer()))
    return stage


def vd_findings(stage, name: str | None = None):
    found = validate_stage(stage, stock=False)
    return [f for f in found if name is None or f.validator == f"vdusd:{name}"]


def test_registered_with_usd_validation():
    names = register_validators()
    assert names == validator_names()
    reg = UsdValidation.ValidationRegistry()
    for n in names:
        assert reg.HasValidator(n)
        md = reg.GetValidatorMetadata(n)
        assert "vdusd" in md.GetKeywords()
    assert {m.name for m in reg.GetValidatorMetadataForKeyword("vdusd")} >= set(names)
    # second registration is a no-op
    assert register_validators() == names


def test_good_shot_is_silent(shot):
    stage = Usd.Stage.Open(str(shot))
    assert validate_stage(stage) == []  # vdusd and stock validators


def test_view_space_target(shot):
    stage = open_session(shot)
    vs = stage.GetPrimAtPath(VS)
    vs.GetRelationship("vd:target").SetTargets([Sdf.Path("/Character/Missing")])
    f = vd_findings(stage, "ViewSpaceTarget")
    assert len(f) == 1 and f[0].severity == "error"
    assert f[0].path == f"{VS}.vd:target" and "does not exist" in f[0].message
    vs.GetRelationship("vd:target").SetTargets([Sdf.Path("/Character")])
    assert "expected a Mesh" in vd_findings(stage, "ViewSpaceTarget")[0].message
    vs.GetRelationship("vd:target").SetTargets([Sdf.Path("/Character/Body")])
    vs.GetAttribute("vd:alpha").Set(0.5)
    f = vd_findings(stage, "ViewSpaceTarget")
    assert len(f) == 1 and "vd:alpha is 0.5" in f[0].message


def test_pose_variant_point_count(shot):
    stage = open_session(shot)
    layer = stage.GetSessionLayer()
    spec = Sdf.CreatePrimInLayer(layer, "/Character/Body")
    vset = Sdf.VariantSetSpec(spec, "vdPose")
    var = Sdf.VariantSpec(vset, "poseShort")
    a = Sdf.AttributeSpec(var.primSpec, "points", Sdf.ValueTypeNames.Point3fArray)
    a.default = Vt.Vec3fArray([(0, 0, 0)] * 5)
    spec.variantSetNameList.prependedItems.append("vdPose")
    f = vd_findings(stage, "PoseVariantPointCount")
    assert len(f) == 1
    assert f[0].path == "/Character/Body.points"
    assert "poseShort has 5 points" in f[0].message
    # a bake sample with the wrong count is reported too
    Sdf.AttributeSpec(spec, "points", Sdf.ValueTypeNames.Point3fArray)
    layer.SetTimeSample(Sdf.Path("/Character/Body.points"), 3.0, Vt.Vec3fArray([(0, 0, 0)] * 4))
    msgs = [x.message for x in vd_findings(stage, "PoseVariantPointCount")]
    assert any("time sample 3 has 4 points" in m for m in msgs)


def test_pose_sample_names_existing_variant(shot):
    stage = open_session(shot)
    sample = stage.GetPrimAtPath(f"{VS}/Left/S0")
    sample.GetAttribute("vd:pose").Set("poseNowhere")
    f = vd_findings(stage, "PoseSampleVariant")
    assert len(f) == 1 and f[0].path == f"{VS}/Left/S0.vd:pose"
    assert "'poseNowhere' is not a variant" in f[0].message
    sample.GetAttribute("vd:pose").Set("poseLeft")
    sample.GetAttribute("vd:distance").Set(-2.0)
    f = vd_findings(stage, "PoseSampleVariant")
    assert len(f) == 1 and "vd:distance is -2.0" in f[0].message


@pytest.mark.parametrize("value, text", [((0.0, 0.0, -2.0), "has length 2"),
                                         ((math.nan, 0.0, 1.0), "not finite"),
                                         ((0.0, 0.6, 0.81), "expected a unit vector")])
def test_view_direction_unit_and_finite(shot, value, text):
    stage = open_session(shot)
    stage.GetPrimAtPath(f"{VS}/Back").GetAttribute("vd:direction").Set(Gf.Vec3d(*value))
    f = vd_findings(stage, "ViewDirection")
    assert len(f) == 1 and f[0].path == f"{VS}/Back.vd:direction" and text in f[0].message


def test_camera_path_directions_checked_at_every_sample(shot):
    stage = open_session(shot)
    path = stage.DefinePrim("/CameraPath", "VdCameraPath")
    attr = path.GetAttribute("vd:direction")
    attr.Set(Gf.Vec3d(0, 0, -1), 1.0)
    attr.Set(Gf.Vec3d(0, 0, -1.5), 2.0)
    f = vd_findings(stage, "ViewDirection")
    assert len(f) == 1 and f[0].path == "/CameraPath.vd:direction"
    assert "at time 2" in f[0].message


def test_key_view_cameras_exist_and_are_cameras(shot):
    stage = open_session(shot)
    kv = stage.GetPrimAtPath(f"{VS}/Top")
    kv.GetRelationship("vd:camera").SetTargets([Sdf.Path("/Nowhere")])
    f = vd_findings(stage, "KeyViewCamera")
    assert len(f) == 1 and f[0].severity == "error" and "/Nowhere does not exist" in f[0].message
    kv.GetRelationship("vd:camera").SetTargets([Sdf.Path("/Character/Body")])
    assert "is a Mesh, expected a Camera" in vd_findings(stage, "KeyViewCamera")[0].message
    kv.GetRelationship("vd:camera").SetTargets([])
    f = vd_findings(stage, "KeyViewCamera")
    assert len(f) == 1 and f[0].severity == "warning" and f[0].path == f"{VS}/Top.vd:camera"
    # a pose sample's own camera is checked too
    kv.GetRelationship("vd:camera").SetTargets([Sdf.Path(f"{VS}/KeyCameras/Top")])
    stage.GetPrimAtPath(f"{VS}/Top/S0").GetRelationship("vd:camera").SetTargets(
        [Sdf.Path(f"{VS}/Front")])
    f = vd_findings(stage, "KeyViewCamera")
    assert len(f) == 1 and f[0].path == f"{VS}/Top/S0.vd:camera" and "VdKeyView" in f[0].message


def test_samples_sorted_and_unique(shot):
    stage = open_session(shot)
    s = stage.DefinePrim(f"{VS}/Front/S9", "VdPoseSample")
    stage.GetPrimAtPath(f"{VS}/Front").SetChildrenReorder(["S9", "S0"])
    assert [c.GetName() for c in stage.GetPrimAtPath(f"{VS}/Front").GetChildren()] == \
        ["S9", "S0"]
    s.GetAttribute("vd:distance").Set(9.0)
    s.GetAttribute("vd:focalLength").Set(50.0)
    s.GetAttribute("vd:pose").Set("poseFront")
    f = vd_findings(stage, "PoseSamplesSorted")
    assert len(f) == 1 and f[0].path == f"{VS}/Front" and "not sorted" in f[0].message
    s.GetAttribute("vd:distance").Set(4.0)  # same tuple as S0
    f = vd_findings(stage, "PoseSamplesSorted")
    assert len(f) == 1 and "S9 and S0 share distance 4" in f[0].message
    stage.GetPrimAtPath(f"{VS}/Front/S9").SetActive(False)
    stage.GetPrimAtPath(f"{VS}/Front/S0").SetActive(False)
    f = vd_findings(stage, "PoseSamplesSorted")
    assert len(f) == 1 and "no VdPoseSample" in f[0].message


def test_bake_time_range_covers_camera(tmp_path):
    from see_shots import bake_shot, make_shot

    from vdusd.authoring.layers import ShotFiles, write_shot_layer
    from vdusd.eval.bake import bake

    shot = make_shot(tmp_path, frames=(1, 6))
    stage = Usd.Stage.Open(str(shot))
    bake(stage, VS, "/ShotCamera", tmp_path / "short.usda", frames=[1.0, 2.0, 3.0])
    del stage
    write_shot_layer(ShotFiles.in_folder(tmp_path), ["./short.usda"])
    f = vd_findings(Usd.Stage.Open(str(shot)), "BakeTimeRange")
    assert len(f) == 1 and f[0].path == "/ShotCamera"
    assert "covers time 1..3" in f[0].message and "animated over 1..6" in f[0].message
    bake_shot(shot)
    assert vd_findings(Usd.Stage.Open(str(shot)), "BakeTimeRange") == []


def test_stock_validators_run(shot):
    root = Sdf.Layer.CreateAnonymous(".usda")  # no defaultPrim, upAxis, metersPerUnit
    root.subLayerPaths = [str(shot)]
    stage = Usd.Stage.Open(root)
    found = validate_stage(stage)
    assert any(f.validator.startswith("usdValidation:") and "defaultPrim" in f.message
               for f in found)
    assert validate_stage(stage, stock=False) == []


def test_validate_cli(shot, tmp_path, capsys):
    from vdusd.cli import main

    assert main(["validate", str(shot)]) == 0
    out = capsys.readouterr().out
    assert "0 error(s)" in out
    # a broken copy: one bad direction in a stronger layer
    bad = tmp_path / "bad.usda"
    layer = Sdf.Layer.CreateNew(str(bad))
    layer.subLayerPaths = [str(shot)]
    layer.defaultPrim = "Character"
    layer.pseudoRoot.SetInfo("upAxis", "Y")
    layer.pseudoRoot.SetInfo("metersPerUnit", 1.0)
    st = Usd.Stage.Open(layer)
    st.GetPrimAtPath(f"{VS}/Left").GetAttribute("vd:direction").Set(Gf.Vec3d(2, 0, 0))
    layer.Save()
    assert main(["validate", str(bad)]) == 1
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].startswith(f"ERROR {VS}/Left.vd:direction:")
    assert "[vdusd:ViewDirection]" in lines[0]
    assert main(["validate", str(bad), "--json"]) == 1
    data = json.loads(capsys.readouterr().out)
    assert data["errors"] == 1 and data["findings"][0]["validator"] == "vdusd:ViewDirection"
    assert main(["validate", str(bad), "--skip", "vdusd:ViewDirection"]) == 0
    capsys.readouterr()
    assert main(["validate", str(tmp_path / "missing.usda")]) == 2
    garbage = tmp_path / "garbage.usda"
    garbage.write_text("#usda 1.0\ndef Xform \"A\" {{{\n")
    assert main(["validate", str(garbage)]) == 2
    assert main(["validate", str(shot), "--only", "vdusd:NoSuch"]) == 2
    assert main(["validate", "--list", str(shot)]) == 0
    assert "vdusd:PoseSamplesSorted" in capsys.readouterr().out


def test_validator_never_crashes_the_run(shot):
    """An exception inside a check becomes an error finding on that prim."""
    from vdusd.validation import _typed

    stage = Usd.Stage.Open(str(shot))

    def broken(prim, time_range=None):
        raise RuntimeError("cannot read")

    errs = _typed(broken, ("VdKeyView",))(stage.GetPrimAtPath(f"{VS}/Front"), None)
    assert len(errs) == 1 and "broken failed: cannot read" in errs[0].GetMessage()
    assert _typed(broken, ("VdKeyView",))(stage.GetPrimAtPath("/Character/Body"), None) == []
