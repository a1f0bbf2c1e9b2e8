"""The demo end to end: built from nothing, reopened in a fresh process, validated — Y up in
metres and Z up in centimetres."""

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


FRAMES = {"Y-up-m": ("Y", 1.0), "Z-up-cm": ("Z", 0.01)}


@pytest.fixture(scope="module", params=list(FRAMES))
def demo(request, tmp_path_factory: pytest.TempPathFactory) -> Path:
    up, mpu = FRAMES[request.param]
    out = tmp_path_factory.mktemp("demo") / "shot"
    proc = subprocess.run([sys.executable, "-m", "vdusd.cli", "demo", "--out", str(out),
                           "--frames", "48", "--up-axis", up, "--meters-per-unit", str(mpu),
                           "--json"], capture_output=True, text=True,
                          cwd=REPO, env=dict(os.environ), timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["points"] >= 20_000 and summary["frames"] == 48
    assert (summary["up_axis"], summary["meters_per_unit"]) == (up, mpu)
    return out


def demo_frame(demo: Path):
    """The FigureFrame the demo in folder `demo` was built in (read from its shot layer)."""
    from vdusd.demo.figure import FigureFrame

    layer = Sdf.Layer.FindOrOpen(str(demo / "shot.usda"))
    return FigureFrame(layer.pseudoRoot.GetInfo("upAxis"),
                       layer.pseudoRoot.GetInfo("metersPerUnit"))


def test_demo_layers_and_fresh_process(demo: Path) -> None:
    names = {"shot.usda", "character.usdc", "viewspace.usda", "camera.usdc", "bake.usdc",
             "keyposes.usda", "guides.usdc"}
    assert {p.name for p in demo.iterdir()} >= names
    frame = demo_frame(demo)
    for name in names:  # every layer states the frame it was built in
        layer = Sdf.Layer.FindOrOpen(str(demo / name))  # held: a spec dies with its layer
        assert layer.pseudoRoot.GetInfo("upAxis") == frame.up_axis, name
        assert layer.pseudoRoot.GetInfo("metersPerUnit") == pytest.approx(
            frame.meters_per_unit), name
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
up = np.array([0.0, 0.0, 1.0]) if UsdGeom.GetStageUpAxis(s) == "Z" else np.array([0.0, 1.0, 0.0])
height = float(np.ptp(a @ up))
across = max(float(np.ptp(a[:, i])) for i in range(3) if up[i] == 0)
print(len(a), float(np.abs(a - b).max()), height, across)
"""
    proc = run_fresh(code, env_extra={"PXR_PLUGINPATH_NAME": str(REPO / "plugInfo")},
                     with_repo=False)
    assert proc.returncode == 0, proc.stderr
    n, diff, height, across = proc.stdout.split()
    assert int(n) >= 20_000 and float(diff) > 0.01 * frame.scale
    # the figure stands upright: about 1.8 m (plus raised arms) along the up axis, less across
    assert 1.6 * frame.scale < float(height) < 2.5 * frame.scale
    assert float(across) < float(height)


def test_demo_key_cameras_reproduce_key_poses(demo: Path, tmp_path: Path) -> None:
    """Ground truth independent of the stage: the figure skinned into each demo key pose."""
    from vdusd.authoring.posing.skeleton import pose_points
    from vdusd.demo.figure import build_figure, demo_key_poses

    frame = demo_frame(demo)
    fig = build_figure("default")
    local = demo_key_poses(fig.skeleton)
    truth = {name: frame.points(pose_points(fig.skeleton, fig.points, fig.joint_indices,
                                            fig.joint_weights, m)) for name, m in local.items()}
    stage = Usd.Stage.Open(str(demo / "shot.usda"))
    q = ViewSpaceQuery(stage.GetPrimAtPath(VS))
    assert sorted(info.pose for info in q.samples) == sorted(truth)
    for info in q.samples:
        res = bake(stage, VS, info.camera, tmp_path / "k.usda", frames=[1.0])
        layer = Sdf.Layer.FindOrOpen(str(tmp_path / "k.usda"))
        layer.Reload()
        pts = np.asarray(layer.QueryTimeSample(Sdf.Path("/Character/Body.points"), 1.0))
        np.testing.assert_allclose(pts, truth[info.pose], atol=1e-5 * frame.scale,
                                   err_msg=info.path)
        assert res.pose_weights.max() == 1.0


@pytest.mark.parametrize("layer", ["shot.usda", "guides.usdc"])
def test_demo_layers_pass_omni_asset_validate(demo: Path, layer: str) -> None:
    assert (demo / "preview" / "contact_sheet.png").is_file()
    exe = Path(sys.executable).parent / "omni_asset_validate"
    proc = subprocess.run([str(exe), str(demo / layer)], capture_output=True, text=True,
                          env={"PXR_PLUGINPATH_NAME": str(REPO / "plugInfo"),
                               "PATH": "/usr/bin:/bin"}, timeout=600, check=False)
    assert_validator_clean(proc.stdout + proc.stderr)
