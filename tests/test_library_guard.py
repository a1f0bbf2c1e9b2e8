"""Library writers called outside a CLI run (no stage registered with a run's guard) still
refuse an output that is one of their input stage's files (issue 12: one output guard),
through vdusd.output_guard — by the file's identity, so a symlink to an input is refused too."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from pxr import Usd

from vdusd.authoring.augment import add_sample_layer
from vdusd.authoring.deform.view_deform import write_key_pose_deformation
from vdusd.demo.shot import build_demo
from vdusd.errors import VdError
from vdusd.output_guard import current_run
from vdusd.preview.guides import build_scene, write_guides
from vdusd.preview.render_stage import render_frames
from vdusd.preview.viewspace_plot import plot_view_space

VS = "/Character/ViewSpace"


@pytest.fixture(scope="module")
def shot(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("guard") / "shot"
    build_demo(folder, resolution="small", frames=(1, 4), preview=False)
    return folder


def _digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.iterdir()
            if p.is_file()}


def _refused(shot: Path, call, name: str) -> None:
    assert current_run() is None  # outside any CLI run
    before = _digests(shot)
    with pytest.raises(VdError) as err:
        call()
    assert name in str(err.value)
    assert _digests(shot) == before


def test_add_sample_layer_refuses_a_layer_of_its_stage(shot: Path) -> None:
    stage = Usd.Stage.Open(str(shot / "shot.usda"))
    kv = stage.GetPrimAtPath(f"{VS}/Front")
    _refused(shot, lambda: add_sample_layer(kv, "front_near", shot / "viewspace.usda",
                                            distance=3.0, focal_length=35.0), "viewspace.usda")


@pytest.mark.parametrize("as_path", [False, True], ids=["stage", "file-name"])
def test_write_key_pose_deformation_refuses_a_layer_of_its_stage(shot: Path, as_path) -> None:
    stage = str(shot / "shot.usda") if as_path else Usd.Stage.Open(str(shot / "shot.usda"))
    # viewspace.usda is a sublayer of shot.usda, not the stage's root file
    _refused(shot, lambda: write_key_pose_deformation(None, stage, shot / "viewspace.usda"),
             "viewspace.usda")


def test_plot_view_space_refuses_a_symlink_to_its_stage(shot: Path, tmp_path: Path) -> None:
    stage = Usd.Stage.Open(str(shot / "shot.usda"))
    scene = build_scene(stage, VS, camera="/ShotCamera")
    link = tmp_path / "plot.png"
    link.symlink_to(shot / "camera.usdc")
    _refused(shot, lambda: plot_view_space(scene, link, stage=stage), "plot.png")
    assert link.is_symlink()


def test_render_frames_refuses_a_symlink_to_its_stage(shot: Path, tmp_path: Path) -> None:
    stage = Usd.Stage.Open(str(shot / "shot.usda"))
    out = tmp_path / "frames"
    out.mkdir()
    (out / "frame.0001.png").symlink_to(shot / "character.usdc")
    _refused(shot, lambda: render_frames(stage, "/ShotCamera", out, frames=[1.0],
                                         size=(64, 48)), "frame.0001.png")
    assert (out / "frame.0001.png").is_symlink()


def test_write_guides_refuses_a_layer_of_its_stage(shot: Path) -> None:
    stage = Usd.Stage.Open(str(shot / "shot.usda"))
    _refused(shot, lambda: write_guides(stage, shot / "viewspace.usda", camera="/ShotCamera"),
             "viewspace.usda")
