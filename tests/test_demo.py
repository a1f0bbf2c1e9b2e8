"""The demo end to end: built from nothing, reopened in a fresh process, validated."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, assert_validator_clean, run_fresh
from pxr import Sdf, Usd

from vdusd.eval.bake import bake
from vdusd.eval.query import ViewSpaceQuery

VS = "/Character/ViewSpace"


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("demo") / "shot"
    proc = subprocess.run([sys.executable, "-m", "vdusd.cli", "demo", "--out", str(out),
                           "--frames", "48", "--json"], capture_output=True, text=True,
                          cwd=REPO, env=dict(os.environ), timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["points"] >= 20_000 and summary["frames"] == 48
    return out


def test_demo_layers_and_fresh_process(demo: Path) -> None:
    assert {p.name for p in demo.iterdir()} >= {"shot.usda", "character.usdc", "viewspace.usda",
                                                "camera.usdc", "bake.usdc"}
    code = f"""
import numpy as np
from pxr import Usd, UsdGeom, UsdSkel
s = Usd.Stage.Open({str(demo / 'shot.usda')!r})
vs = s.GetPrimAtPath({VS!r})
assert vs.IsA("VdViewSpace")
keys = [c.GetName() for c in vs.GetChildren() if c.IsA("VdKeyView")]
assert keys == ["Front", "Back", "Left", "Right", "Top", "Bottom"], keys
front = s.GetPrimAtPath({VS!r} + "/Front")
assert len([c for c in front.GetChildren() if c.IsA("VdPoseSample")]) == 3
m = UsdGeom.Mesh(s.GetPrimAtPath("/Character/Body"))
assert m.GetPrim().HasAPI(UsdSkel.BindingAPI)
a, b = (np.asarray(m.GetPointsAttr().Get(t)) for t in (1, 30))
print(len(a), float(np.abs(a - b).max()))
"""
    proc = run_fresh(code, env_extra={"PXR_PLUGINPATH_NAME": str(REPO / "plugInfo")},
                     with_repo=False)
    assert proc.returncode == 0, proc.stderr
    n, diff = proc.stdout.split()
    assert int(n) >= 20_000 and float(diff) > 0.01


def test_demo_key_cameras_reproduce_key_poses(demo: Path, tmp_path: Path) -> None:
    """Ground truth independent of the stage: the figure skinned into each demo key pose."""
    from vdusd.authoring.posing.skeleton import pose_points
    from vdusd.demo.figure import build_figure, demo_key_poses

    fig = build_figure("default")
    local = demo_key_poses(fig.skeleton)
    truth = {name: pose_points(fig.skeleton, fig.points, fig.joint_indices, fig.joint_weights,
                               m) for name, m in local.items()}
    stage = Usd.Stage.Open(str(demo / "shot.usda"))
    q = ViewSpaceQuery(stage.GetPrimAtPath(VS))
    assert sorted(info.pose for info in q.samples) == sorted(truth)
    for info in q.samples:
        res = bake(stage, VS, info.camera, tmp_path / "k.usda", frames=[1.0])
        layer = Sdf.Layer.FindOrOpen(str(tmp_path / "k.usda"))
        layer.Reload()
        pts = np.asarray(layer.QueryTimeSample(Sdf.Path("/Character/Body.points"), 1.0))
        np.testing.assert_allclose(pts, truth[info.pose], atol=1e-5, err_msg=info.path)
        assert res.pose_weights.max() == 1.0


@pytest.mark.parametrize("layer", ["shot.usda", "guides.usdc"])
def test_demo_layers_pass_omni_asset_validate(demo: Path, layer: str) -> None:
    assert (demo / "preview" / "contact_sheet.png").is_file()
    exe = Path(sys.executable).parent / "omni_asset_validate"
    proc = subprocess.run([str(exe), str(demo / layer)], capture_output=True, text=True,
                          env={"PXR_PLUGINPATH_NAME": str(REPO / "plugInfo"),
                               "PATH": "/usr/bin:/bin"}, timeout=600, check=False)
    assert_validator_clean(proc.stdout + proc.stderr)
