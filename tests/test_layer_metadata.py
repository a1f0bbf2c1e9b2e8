"""Tests of vdusd.layer_metadata: stage metadata from the input's layer stack, never USD's
fallback when a sublayer has an opinion; and the layers vdusd writes carrying it."""

from __future__ import annotations

import json

import numpy as np
from conftest import look_at_usd_camera
from pxr import Sdf, Usd, UsdGeom

import vdusd  # noqa: F401  (registers the plugin)
from vdusd.cli import main
from vdusd.layer_metadata import STAGE_METADATA, copy_stage_metadata, layer_stack_metadata

CHARACTER = {"upAxis": "Z", "metersPerUnit": 0.01, "timeCodesPerSecond": 30.0,
             "framesPerSecond": 30.0, "startTimeCode": 1.0, "endTimeCode": 48.0}


def _layer(folder, name: str, sublayers=(), offsets=None, **info) -> Sdf.Layer:
    layer = Sdf.Layer.CreateNew(str(folder / name))
    layer.subLayerPaths = list(sublayers)
    for i, off in enumerate(offsets or []):
        layer.subLayerOffsets[i] = off
    for key, value in info.items():
        layer.pseudoRoot.SetInfo(key, value)
    layer.Save()
    return layer


def _reopen(path) -> Usd.Stage:
    """A stage on `path` (the layers written by _layer are saved and released)."""
    return Usd.Stage.Open(str(path))


def test_root_without_metadata_takes_the_sublayered_character(tmp_path) -> None:
    _layer(tmp_path, "character.usda", **CHARACTER)
    _layer(tmp_path, "shot.usda", ["./character.usda"])
    stage = _reopen(tmp_path / "shot.usda")
    # what USD itself reports: the root layer's fallbacks
    assert UsdGeom.GetStageUpAxis(stage) == "Y" and not stage.HasAuthoredTimeCodeRange()
    found = layer_stack_metadata(stage)
    assert {k: found[k] for k in STAGE_METADATA} == CHARACTER
    out = Sdf.Layer.CreateAnonymous("out.usda")
    written = copy_stage_metadata(stage, out)
    assert written == CHARACTER
    for key, value in CHARACTER.items():
        assert out.pseudoRoot.HasInfo(key) and out.pseudoRoot.GetInfo(key) == value
    assert out.subLayerPaths == [] and not out.comment  # only the fields asked for


def test_first_opinion_in_strength_order(tmp_path) -> None:
    """root → A → A1, root → B: A1 is stronger than B (depth first), the root strongest."""
    _layer(tmp_path, "a1.usda", metersPerUnit=0.01, upAxis="Z", startTimeCode=5.0)
    _layer(tmp_path, "a.usda", ["./a1.usda"], framesPerSecond=25.0)
    _layer(tmp_path, "b.usda", metersPerUnit=1.0, upAxis="Y", framesPerSecond=12.0,
           endTimeCode=9.0)
    _layer(tmp_path, "root.usda", ["./a.usda", "./b.usda"], upAxis="Y")
    stage = _reopen(tmp_path / "root.usda")
    names = [layer.GetDisplayName() for layer in stage.GetLayerStack(False)]
    assert names == ["root.usda", "a.usda", "a1.usda", "b.usda"]
    found = layer_stack_metadata(stage)
    assert found["upAxis"] == "Y"  # the root's own
    assert found["metersPerUnit"] == 0.01  # a1 beats b
    assert found["framesPerSecond"] == 25.0
    assert found["startTimeCode"] == 5.0  # a1 has no rate of its own: taken as a's 25
    assert found["endTimeCode"] == 9.0 * 25.0 / 12.0  # b's time code 9 at its own 12 per s


def test_time_range_mapped_by_offsets_and_rates(tmp_path) -> None:
    _layer(tmp_path, "anim.usda", timeCodesPerSecond=48.0, startTimeCode=0.0, endTimeCode=96.0)
    _layer(tmp_path, "shifted.usda", startTimeCode=1.0, endTimeCode=48.0)
    # a rate of 24 in the root halves the 48-per-second layer's time codes
    _layer(tmp_path, "root24.usda", ["./anim.usda"], timeCodesPerSecond=24.0)
    found = layer_stack_metadata(_reopen(tmp_path / "root24.usda"))
    assert (found["startTimeCode"], found["endTimeCode"]) == (0.0, 48.0)
    assert found["timeCodesPerSecond"] == 24.0
    # no rate in the root: the layer's own rate is adopted, times unchanged
    _layer(tmp_path, "root.usda", ["./anim.usda"])
    found = layer_stack_metadata(_reopen(tmp_path / "root.usda"))
    assert (found["startTimeCode"], found["endTimeCode"], found["timeCodesPerSecond"]) == \
        (0.0, 96.0, 48.0)
    # an authored sublayer offset (offset 10, scale 2), nested under another (offset 100)
    _layer(tmp_path, "mid.usda", ["./shifted.usda"], [Sdf.LayerOffset(10, 2)])
    _layer(tmp_path, "top.usda", ["./mid.usda"], [Sdf.LayerOffset(100)])
    found = layer_stack_metadata(_reopen(tmp_path / "top.usda"))
    assert (found["startTimeCode"], found["endTimeCode"]) == (112.0, 206.0)


def test_fallbacks_and_muted_layers(tmp_path) -> None:
    _layer(tmp_path, "char.usda", **CHARACTER)
    _layer(tmp_path, "empty.usda")
    _layer(tmp_path, "root.usda", ["./empty.usda"])
    stage = _reopen(tmp_path / "root.usda")
    out = Sdf.Layer.CreateAnonymous()
    written = copy_stage_metadata(stage, out)
    # nobody authors anything: the stage's own values, and no invented time range
    assert written == {"upAxis": "Y", "metersPerUnit": 0.01, "timeCodesPerSecond": 24.0,
                       "framesPerSecond": 24.0}
    assert not out.HasStartTimeCode() and not out.HasEndTimeCode()
    assert copy_stage_metadata(stage, Sdf.Layer.CreateAnonymous(), fallbacks=False) == {}
    _layer(tmp_path, "root2.usda", ["./char.usda"])
    stage = _reopen(tmp_path / "root2.usda")
    stage.MuteLayer(str(tmp_path / "char.usda"))
    assert "upAxis" not in layer_stack_metadata(stage)


def _camera(stage: Usd.Stage, path: str, center, target) -> None:
    look_at_usd_camera(stage, path, center, target, size=(1920, 1080))


def test_pose_layer_carries_the_characters_metadata(tmp_path, capsys) -> None:
    """`vdusd pose -o` over a root layer without metadata that sublayers a Z-up, centimetre
    character writes the character's upAxis, metersPerUnit, rates and time range."""
    from vdusd.demo.figure import build_figure, write_figure

    fig = build_figure("small")
    stage = Usd.Stage.CreateNew(str(tmp_path / "character.usda"))
    for key, value in CHARACTER.items():
        stage.GetRootLayer().pseudoRoot.SetInfo(key, value)
    write_figure(stage, fig)
    _camera(stage, "/Cam", [2.2, 1.6, 3.0], [0.0, 1.0, 0.0])
    stage.GetRootLayer().Save()
    del stage
    _layer(tmp_path, "shot.usda", ["./character.usda"])
    # one target: the left hand's rest position seen through the camera, moved by 30 px
    shot = _reopen(tmp_path / "shot.usda")
    frustum = UsdGeom.Camera(shot.GetPrimAtPath("/Cam")).GetCamera(
        Usd.TimeCode.Default()).frustum
    clip = np.array(frustum.ComputeViewMatrix()) @ np.array(frustum.ComputeProjectionMatrix())
    hand = fig.skeleton.joint_positions()[fig.skeleton.index("LeftHand")]
    h = np.append(hand, 1.0) @ clip
    px = [(h[0] / h[3] + 1) * 960 + 30, (1 - h[1] / h[3]) * 540]
    tfile = tmp_path / "targets.json"
    tfile.write_text(json.dumps({"image": {"width": 1920, "height": 1080},
                                 "targets": {"LeftHand": px}}))
    out = tmp_path / "pose.usda"
    del shot
    code = main(["pose", "--stage", str(tmp_path / "shot.usda"), "--camera", "/Cam",
                 "--targets", str(tfile), "--variant", "reach", "-o", str(out)])
    capsys.readouterr()
    assert code == 0
    layer = Sdf.Layer.FindOrOpen(str(out))
    for key, value in CHARACTER.items():
        assert layer.pseudoRoot.HasInfo(key), key
        assert layer.pseudoRoot.GetInfo(key) == value, key
