"""One rule set for the blending settings: the Python API, `vdusd bake`, `vdusd inspect` and
`vdusd validate` refuse the same values with the same message (vdusd.schema.rules)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pxr import Sdf, Usd

from vdusd.authoring.viewspace import define_view_space
from vdusd.cli import main as cli_main
from vdusd.errors import VdError
from vdusd.eval.blend import Evaluator
from vdusd.eval.data import BlendSettings as EvalBlendSettings
from vdusd.eval.data import ViewSpaceData
from vdusd.schema import rules
from vdusd.schema.rules import BlendSettings, check_blend_settings

VS = "/Character/ViewSpace"

# (attribute, USD value, BlendSettings field, Python value, the one message), written out here
# as the ground truth the code must reproduce
BAD = [
    ("vd:alpha", 0.5, "alpha", 0.5,
     "vd:alpha is 0.5, expected a finite number >= 1 (book equation 3.14)"),
    ("vd:epsilon", 0.0, "epsilon", 0.0,
     "vd:epsilon is 0.0, expected a finite number > 0 (book 3.6.2)"),
    ("vd:metric", "manhattan", "metric", "manhattan",
     "vd:metric is 'manhattan', expected one of geodesic, chordal, envelope"),
]
IDS = ["alpha", "epsilon", "metric"]


def _data(s: BlendSettings) -> ViewSpaceData:
    """Two key views with one sample each (a valid ViewSpaceData but for `s`)."""
    return ViewSpaceData(
        directions=np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]),
        look_ats=np.zeros((2, 3)), sample_key=np.array([0, 1]),
        sample_distance=np.array([2.0, 2.0]), sample_focal=np.array([50.0, 50.0]),
        sample_time=np.zeros(2), sample_pose=np.array([0, 1]),
        poses=np.zeros((2, 4, 3), np.float32), key_names=("A", "B"), settings=s)


def _bad_shot(shot_dir: Path, attr: str, value) -> Path:
    """A layer over the shot that authors `attr` = `value` on the view space."""
    path = shot_dir / "bad.usda"
    layer = Sdf.Layer.CreateNew(str(path))
    layer.subLayerPaths = ["./shot.usda"]
    spec = Sdf.CreatePrimInLayer(layer, VS)
    spec.specifier = Sdf.SpecifierOver
    type_name = Sdf.ValueTypeNames.Token if isinstance(value, str) else Sdf.ValueTypeNames.Double
    a = Sdf.AttributeSpec(spec, attr, type_name, Sdf.VariabilityUniform)
    a.default = value
    layer.Save()
    return path


def test_tokens_and_defaults_come_from_the_schema_registry() -> None:
    reg = Usd.SchemaRegistry()
    vs = reg.FindConcretePrimDefinition("VdViewSpace")
    kv = reg.FindConcretePrimDefinition("VdKeyView")
    def tokens(definition, name: str) -> tuple[str, ...]:
        return tuple(definition.GetSchemaAttributeSpec(name).GetInfo("allowedTokens"))

    assert tokens(vs, "vd:selection") == rules.SELECTIONS
    assert tokens(vs, "vd:metric") == rules.METRICS == ("geodesic", "chordal", "envelope")
    assert tokens(kv, "vd:projection") == rules.PROJECTIONS
    d = BlendSettings()
    assert (d.selection, d.metric, d.max_key_views) == ("radial", "geodesic", 4)
    assert (d.alpha, d.epsilon, d.threshold) == (2.0, 1e-6, math.pi / 2)
    assert d.use_sampling_order is False
    # one class, not a copy: the evaluator's BlendSettings is the schema's
    assert EvalBlendSettings is BlendSettings


@pytest.mark.parametrize("attr, usd_value, field, value, message", BAD, ids=IDS)
def test_python_api_refuses(attr, usd_value, field, value, message) -> None:
    with pytest.raises(VdError) as exc:
        BlendSettings(**{field: value})
    assert str(exc.value) == message
    with pytest.raises(VdError) as exc:  # replacing a field goes through the same rule
        dataclasses.replace(BlendSettings(), **{field: value})
    assert str(exc.value) == message
    # settings smuggled past the constructor: the Evaluator refuses them with the same message
    smuggled = BlendSettings()
    object.__setattr__(smuggled, field, value)
    with pytest.raises(VdError) as exc:
        Evaluator(_data(smuggled))
    assert str(exc.value) == message


@pytest.mark.parametrize("attr, usd_value, field, value, message", BAD, ids=IDS)
def test_authoring_refuses_and_writes_nothing(shot_dir, attr, usd_value, field, value,
                                              message) -> None:
    stage = Usd.Stage.Open(str(shot_dir / "shot.usda"))
    layer = Sdf.Layer.CreateAnonymous("edits.usda")
    stage.GetRootLayer().subLayerPaths.insert(0, layer.identifier)
    stage.SetEditTarget(Usd.EditTarget(layer))
    smuggled = BlendSettings()
    object.__setattr__(smuggled, field, value)
    with pytest.raises(VdError) as exc:
        define_view_space(stage, "/Character/Other", "/Character/Body", settings=smuggled)
    # an anonymous layer is named as such, never by its anon:0x... identifier
    assert str(exc.value) == f"an in-memory layer: /Character/Other: {message}"
    assert not layer.GetPrimAtPath("/Character/Other")


@pytest.mark.parametrize("command", ["bake", "inspect"])
@pytest.mark.parametrize("attr, usd_value, field, value, message", BAD, ids=IDS)
def test_bake_and_inspect_exit_2_with_the_rule(shot_dir, capsys, command, attr, usd_value,
                                               field, value, message) -> None:
    bad = _bad_shot(shot_dir, attr, usd_value)
    args = [command, str(bad)]
    if command == "bake":
        args += ["--camera", "/ShotCamera", "--frames", "1:2", "-o", str(shot_dir / "out.usdc")]
    assert cli_main(args) == 2
    err = capsys.readouterr().err.strip()
    # the file is the layer authoring the bad value, the prim the view space
    assert err == f"vdusd {command}: error: {bad}: {VS}: {message}"
    assert not (shot_dir / "out.usdc").exists()


@pytest.mark.parametrize("attr, usd_value, field, value, message", BAD, ids=IDS)
def test_validate_reports_the_rule_as_an_error(shot_dir, capsys, attr, usd_value, field, value,
                                               message) -> None:
    bad = _bad_shot(shot_dir, attr, usd_value)
    assert cli_main(["validate", str(bad), "--no-stock", "--json"]) == 1
    report = json.loads(capsys.readouterr().out)
    vd = [f for f in report["findings"] if f["validator"] == "vdusd:ViewSpaceTarget"]
    assert vd == [{"severity": "error", "validator": "vdusd:ViewSpaceTarget",
                   "name": "ViewSpaceTarget", "path": f"{VS}.{attr}", "message": message}]


def test_the_same_shot_is_accepted_everywhere_when_the_values_are_in_range(shot_dir, capsys,
                                                                           ) -> None:
    """The boundary values of the rules (alpha = 1, threshold = 0) pass all four."""
    path = shot_dir / "edge.usda"
    layer = Sdf.Layer.CreateNew(str(path))
    layer.subLayerPaths = ["./shot.usda"]
    spec = Sdf.CreatePrimInLayer(layer, VS)
    spec.specifier = Sdf.SpecifierOver
    for name, value in (("vd:alpha", 1.0), ("vd:threshold", 0.0), ("vd:epsilon", 1e-12)):
        Sdf.AttributeSpec(spec, name, Sdf.ValueTypeNames.Double,
                          Sdf.VariabilityUniform).default = value
    layer.Save()
    assert cli_main(["inspect", str(path), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)["viewSpaces"][0]["settings"]
    assert (got["alpha"], got["threshold"], got["epsilon"]) == (1.0, 0.0, 1e-12)
    assert cli_main(["bake", str(path), "--camera", "/ShotCamera", "--frames", "1:2", "-q",
                     "-o", str(shot_dir / "edge.usdc")]) == 0
    assert cli_main(["validate", str(path), "--no-stock", "-q"]) == 0
    Evaluator(_data(BlendSettings(alpha=1.0, threshold=0.0, epsilon=1e-12)))


def test_validator_reports_every_broken_rule(shot_dir, capsys) -> None:
    path = shot_dir / "many.usda"
    layer = Sdf.Layer.CreateNew(str(path))
    layer.subLayerPaths = ["./shot.usda"]
    spec = Sdf.CreatePrimInLayer(layer, VS)
    spec.specifier = Sdf.SpecifierOver
    Sdf.AttributeSpec(spec, "vd:alpha", Sdf.ValueTypeNames.Double,
                      Sdf.VariabilityUniform).default = 0.5
    Sdf.AttributeSpec(spec, "vd:maxKeyViews", Sdf.ValueTypeNames.Int,
                      Sdf.VariabilityUniform).default = 0
    layer.Save()
    assert cli_main(["validate", str(path), "--no-stock", "--json"]) == 1
    found = {f["path"]: f["message"] for f in json.loads(capsys.readouterr().out)["findings"]}
    assert found == {
        f"{VS}.vd:alpha": "vd:alpha is 0.5, expected a finite number >= 1 (book equation 3.14)",
        f"{VS}.vd:maxKeyViews": "vd:maxKeyViews is 0, expected a whole number >= 1 (r, book "
                                "3.6.2)",
    }


@settings(max_examples=200, deadline=None)
@given(alpha=st.floats(allow_nan=True, allow_infinity=True),
       epsilon=st.floats(allow_nan=True, allow_infinity=True),
       threshold=st.floats(allow_nan=True, allow_infinity=True),
       r=st.integers(-3, 10))
def test_constructor_and_check_agree_with_the_book_ranges(alpha, epsilon, threshold, r) -> None:
    """BlendSettings accepts exactly alpha in [1, inf), epsilon in (0, inf), threshold in
    [0, inf], r >= 1; and then the check passes too."""
    ok = (math.isfinite(alpha) and alpha >= 1 and math.isfinite(epsilon) and epsilon > 0
          and not math.isnan(threshold) and threshold >= 0 and r >= 1)
    values = dict(alpha=alpha, epsilon=epsilon, threshold=threshold, max_key_views=r)
    if ok:
        check_blend_settings(BlendSettings(**values))
    else:
        with pytest.raises(VdError):
            BlendSettings(**values)
        with pytest.raises(VdError):
            check_blend_settings(values)
