"""vdusd validators: registered with UsdValidation, each fires on a stage built to break it and
stays silent on a good shot; `vdusd validate` output and exit codes."""

from __future__ import annotations

import json
import math

import pytest
from pxr import Gf, Sdf, Usd, UsdValidation, Vt

import vdusd
from vdusd.schema.validators import register_validators, validate_stage, validator_names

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
    # a group drives the posable Meshes under it; one with none under it is reported
    vs.GetRelationship("vd:target").SetTargets([Sdf.Path("/Character")])
    assert vd_findings(stage, "ViewSpaceTarget") == []
    vs.GetRelationship("vd:target").SetTargets([Sdf.Path(VS)])
    assert "expected a Mesh" in vd_findings(stage, "ViewSpaceTarget")[0].message
    vs.GetRelationship("vd:target").SetTargets([])
    f = vd_findings(stage, "ViewSpaceTarget")
    assert len(f) == 1 and f[0].severity == "error" and "drives no mesh" in f[0].message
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
    from vdusd.schema.validators import _typed

    stage = Usd.Stage.Open(str(shot))

    def broken(prim, time_range=None):
        raise RuntimeError("cannot read")

    errs = _typed(broken, ("VdKeyView",))(stage.GetPrimAtPath(f"{VS}/Front"), None)
    assert len(errs) == 1 and "broken failed: cannot read" in errs[0].GetMessage()
    assert _typed(broken, ("VdKeyView",))(stage.GetPrimAtPath("/Character/Body"), None) == []


# ------------------------------------------------------------ review fixes (issue 6 follow-up)

def _broken_sublayer_stage(folder):
    """root.usda (complete metadata) sublayering an unparsable layer: the stage opens (USD skips
    the sublayer), but usdUtilsValidators:MissingReferenceValidator raises Tf.ErrorException."""
    (folder / "bad.usda").write_text('#usda 1.0\ndef Xform "A" {{{\n')
    root = folder / "root.usda"
    root.write_text('#usda 1.0\n(\n    defaultPrim = "W"\n    metersPerUnit = 1\n'
                    '    subLayers = [@./bad.usda@]\n    upAxis = "Y"\n)\n\ndef Xform "W"\n{\n}\n')
    return root


def test_a_raising_validator_becomes_one_error_finding(tmp_path):
    stage = Usd.Stage.Open(str(_broken_sublayer_stage(tmp_path)))
    name = "usdUtilsValidators:MissingReferenceValidator"
    reg = UsdValidation.ValidationRegistry()
    with pytest.raises(Exception):  # noqa: B017  (the stock validator itself raises)
        UsdValidation.ValidationContext([reg.GetOrLoadValidatorByName(name)]).Validate(stage)
    found = validate_stage(stage)
    failed = [f for f in found if f.name == "ValidatorFailed"]
    assert len(failed) == 1
    f = failed[0]
    assert f.severity == "error" and f.validator == name
    assert name in f.message and "bad.usda:2" in f.message and "\n" not in f.message
    # the other validators still report (the composition error of the broken sublayer)
    assert any(x.validator == "usdValidation:CompositionErrorTest" for x in found)
    assert all("\n" not in x.line() for x in found)


def test_validate_cli_reports_a_raising_validator_without_traceback(tmp_path, capsys):
    from vdusd.cli import main

    root = _broken_sublayer_stage(tmp_path)
    assert main(["validate", str(root)]) == 1
    out = capsys.readouterr().out
    assert "Traceback" not in out
    lines = [ln for ln in out.splitlines()
             if "[usdUtilsValidators:MissingReferenceValidator]" in ln]
    assert len(lines) == 1 and lines[0].startswith("ERROR ") and "failed:" in lines[0]
    assert main(["validate", str(root), "--json"]) == 1
    data = json.loads(capsys.readouterr().out)
    assert any(f["name"] == "ValidatorFailed" for f in data["findings"])


def _listing(folder):
    return sorted(p.name for p in folder.iterdir())


def test_validate_list_needs_no_stage(tmp_path, capsys, monkeypatch):
    from vdusd.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["validate", "--list"]) == 0
    out = capsys.readouterr().out
    assert all(n in out for n in validator_names())
    assert "usdUtilsValidators:MissingReferenceValidator" in out
    assert main(["validate", "--list", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["validators"]
    assert {r["name"] for r in rows if r["vdusd"]} == set(validator_names())
    assert main(["validate"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--list" in err
    assert _listing(tmp_path) == []


@pytest.mark.parametrize("option", ["--skip", "--only"])
def test_validate_unknown_validator_name_exits_2(shot, tmp_path, capsys, option):
    from vdusd.cli import main

    before = _listing(shot.parent)
    rc = main(["validate", str(shot), option, "vdusd:ViewDirection", option, "vdusd:NoSuch"])
    err = capsys.readouterr().err
    assert rc == 2
    assert len(err.strip().splitlines()) == 1
    assert f"{option}: unknown validator(s) vdusd:NoSuch" in err
    assert "vdusd:ViewDirection," in err  # the known ones are listed, the good name not blamed
    assert _listing(shot.parent) == before
    with pytest.raises(vdusd.VdError, match="--skip: unknown validator"):
        validate_stage(Usd.Stage.Open(str(shot)), skip=["nope"])


def test_validators_are_silent_on_the_demo_shot(tmp_path):
    from vdusd.demo.shot import build_demo

    demo = build_demo(tmp_path / "demo", resolution="small", frames=(1, 12))
    shot = demo.files.shot
    stage = Usd.Stage.Open(str(shot))
    assert validate_stage(stage) == []  # every vdusd and stock validator
    for extra in demo.extras.values():  # the guides layer and the unbaked key-pose shot
        if str(extra).endswith((".usda", ".usdc")):
            assert validate_stage(Usd.Stage.Open(str(extra))) == [], extra
    # ... and they do look at it: one bad direction is found
    bad = open_session(shot)
    kv = next(p for p in bad.Traverse() if p.IsA("VdKeyView"))
    kv.GetAttribute("vd:direction").Set(Gf.Vec3d(0.0, 0.0, -2.0))
    found = validate_stage(bad)
    assert [(f.validator, f.path) for f in found] == [
        ("vdusd:ViewDirection", f"{kv.GetPath()}.vd:direction")]
