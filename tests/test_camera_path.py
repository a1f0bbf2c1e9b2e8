"""VdCameraPath round trips with animated USD cameras."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pxr import Gf, Usd, UsdGeom

from vdusd.authoring.camera_path import camera_from_camera_path, camera_path_from_camera
from vdusd.eval.bake import bake
from vdusd.eval.camera_sampling import sample_camera
from vdusd.schema import CameraPath

VS = "/Character/ViewSpace"


def test_camera_to_path_to_camera(shot_dir: Path, tmp_path: Path) -> None:
    stage = Usd.Stage.Open(str(shot_dir / "shot.usda"))
    # move the character too, so the path must be expressed in the view space frame
    op = UsdGeom.Xformable(stage.GetPrimAtPath("/Character")).AddTranslateOp()
    frames = [float(f) for f in range(1, 25)]
    for f in frames:
        op.Set(Gf.Vec3d(0.1 * f, 0.0, -0.05 * f), Usd.TimeCode(f))
    cp = camera_path_from_camera(stage, "/ShotCamera", VS, "/Paths/Orbit", frames)
    assert cp and CameraPath.Get(stage, "/Paths/Orbit").GetDistanceAttr().GetNumTimeSamples() \
        == len(frames)
    d = np.array([cp.GetDistanceAttr().Get(f) for f in frames])
    assert np.all(d > 0)
    cam = camera_from_camera_path(stage, "/Paths/Orbit", "/Rebuilt")
    vs = stage.GetPrimAtPath(VS)
    a = sample_camera(stage.GetPrimAtPath("/ShotCamera"), vs, frames)
    b = sample_camera(cam.GetPrim(), vs, frames)
    np.testing.assert_allclose(b.centers, a.centers, atol=1e-9)
    np.testing.assert_allclose(b.directions, a.directions, atol=1e-9)
    np.testing.assert_allclose(b.focals, a.focals)
    # baking through the path and through the rebuilt camera gives the same points
    r1 = bake(stage, VS, "/Paths/Orbit", tmp_path / "a.usdc")
    r2 = bake(stage, VS, "/Rebuilt", tmp_path / "b.usdc")
    np.testing.assert_allclose(r1.pose_weights, r2.pose_weights, atol=1e-9)
