"""The sketch pipeline end to end through the CLI, on ground truth built here: a known pose seen
through a known camera is the "sketch"; recover-camera, pose, add-sample and bake must bring
that pose back when the shot camera sits at the recovered key camera. It runs on the demo built
Y up in metres and Z up in centimetres."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, assert_validator_clean
from pxr import Sdf, Usd, UsdGeom

from vdusd.authoring.layers import ShotFiles, write_shot_layer
from vdusd.camera.matrix import compose, look_at_matrix, project
from vdusd.demo.figure import FigureFrame, build_figure

VS = "/Character/ViewSpace"


def _cli(*args: str) -> dict:
    proc = subprocess.run([sys.executable, "-m", "vdusd.cli", *args, "--json"],
                          capture_output=True, text=True, cwd=REPO, env=dict(os.environ),
                          timeout=300, check=False)
    assert proc.returncode == 0, (args[0], proc.stderr)
    return json.loads(proc.stdout)


@pytest.mark.parametrize("up, mpu", [("Y", 1.0), ("Z", 0.01)], ids=["Y-up-m", "Z-up-cm"])
def test_sketch_to_bake(tmp_path: Path, up: str, mpu: float) -> None:
    shot = tmp_path / "shot"
    _cli("demo", "--out", str(shot), "--points", "small", "--frames", "12", "--up-axis", up,
         "--meters-per-unit", str(mpu))
    frame = FigureFrame(up, mpu)
    stage0 = Usd.Stage.Open(str(shot / "shot.usda"))
    assert UsdGeom.GetStageUpAxis(stage0) == up
    assert UsdGeom.GetStageMetersPerUnit(stage0) == pytest.approx(mpu)
    del stage0
    fig = build_figure("small")
    skel = fig.skeleton
    joints = frame.points(skel.rest_world()[:, 3, :3])  # the demo's joints, in its frame
    # the "sketch": the rest pose seen from a new direction, 45 degrees between front and left,
    # through a known projective camera (pixels from the top-left, y down), upright in the image
    W, H = 1280, 960
    look = frame.points([0.0, 0.95, 0.0])
    centre = look + 3.5 * frame.scale * frame.directions(
        [np.sin(np.pi / 4), 0.15, np.cos(np.pi / 4)])
    R = look_at_matrix(centre, look, frame.up)  # rows: camera x right, y down, z forward
    K = np.array([[1400.0, 0.0, W / 2], [0.0, 1400.0, H / 2], [0.0, 0.0, 1.0]])
    P = compose(K, R, -R @ centre)
    px = project(P, joints)
    corr = {"image": {"width": W, "height": H},
            "points": [{"name": n, "world": joints[i].tolist(), "pixel": px[i].tolist()}
                       for i, n in enumerate(skel.joints)]}
    (tmp_path / "diag.json").write_text(json.dumps(corr))
    rec = _cli("recover-camera", str(tmp_path / "diag.json"), "--model", "projective",
               "--name", "Diagonal", "-o", str(tmp_path / "diag_view.usda"))
    assert rec["rms_px"] < 1e-6
    np.testing.assert_allclose(rec["view_direction"],
                               (look - centre) / np.linalg.norm(look - centre), atol=1e-6)
    # compose the recovered key view over the shot and pose the character through it
    files = ShotFiles.in_folder(shot)
    write_shot_layer(files, [str(tmp_path / "diag_view.usda"), "./bake.usdc"])
    targets = {"image": {"width": W, "height": H},
               "targets": {j: px[i].tolist() for i, j in enumerate(skel.joints)}}
    (tmp_path / "targets.json").write_text(json.dumps(targets))
    posed = _cli("pose", "--stage", str(files.shot), "--camera", rec["camera_prim"],
                 "--targets", str(tmp_path / "targets.json"), "--variant", "diagonal",
                 "--limits", "humanoid", "-o", str(tmp_path / "diag_pose.usdc"))
    assert posed["rms_px"] < 0.5
    # the preset, told the stage's up axis, maps all 20 limbs and spine joints of the demo
    # (its reach cone arrays go in the pose layer: a crate file, for the asset validator)
    assert len(posed["limits_preset"]) == posed["limits"] == 20
    # the pose layer sublayers the shot; add the sample, then make a shot of all of it
    added = _cli("add-sample", str(tmp_path / "diag_pose.usdc"), "--key-view",
                 rec["key_view_prim"], "--pose", "diagonal", "-o",
                 str(tmp_path / "diag_sample.usda"))
    assert abs(added["distance"] - rec["distance"]) < 1e-6  # C to the key view look-at
    final = Sdf.Layer.CreateNew(str(tmp_path / "final.usda"))
    final.subLayerPaths = ["./diag_sample.usda", "./diag_pose.usdc"]
    final.pseudoRoot.SetInfo("upAxis", up)
    final.pseudoRoot.SetInfo("metersPerUnit", mpu)
    final.defaultPrim = "Character"
    final.Save()
    out = _cli("bake", str(tmp_path / "final.usda"), "--camera", rec["camera_prim"],
               "--frames", "1", "-o", str(tmp_path / "diag_bake.usdc"))
    assert out["frames"] == 1
    baked = np.asarray(Sdf.Layer.FindOrOpen(str(tmp_path / "diag_bake.usdc"))
                       .QueryTimeSample(Sdf.Path("/Character/Body.points"), 1.0))
    stage = Usd.Stage.Open(str(tmp_path / "final.usda"))
    vset = stage.GetPrimAtPath("/Character/Body").GetVariantSets().GetVariantSet("vdPose")
    with Usd.EditContext(stage, stage.GetSessionLayer()):
        vset.SetVariantSelection("diagonal")
    expected = np.asarray(stage.GetPrimAtPath("/Character/Body").GetAttribute("points").Get(
        Usd.TimeCode.Default()))
    assert len(baked) == len(fig.points)
    np.testing.assert_allclose(baked, expected, atol=1e-5 * frame.scale)
    # the key pose is the rest pose seen from the diagonal: the figure stands along the up axis
    height = np.ptp(baked @ frame.up)
    assert height == pytest.approx(fig.height * frame.scale, rel=0.05)
    # everything the pipeline wrote composes into a stage the asset validator accepts
    final.subLayerPaths = ["./diag_bake.usdc", "./diag_sample.usda", "./diag_pose.usdc"]
    final.Save()
    proc = subprocess.run([str(Path(sys.executable).parent / "omni_asset_validate"),
                           str(tmp_path / "final.usda")], capture_output=True, text=True,
                          env={"PXR_PLUGINPATH_NAME": str(REPO / "plugInfo"),
                               "PATH": "/usr/bin:/bin"}, timeout=600, check=False)
    assert_validator_clean(proc.stdout + proc.stderr)
