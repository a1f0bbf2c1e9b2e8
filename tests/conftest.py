"""Shared fixtures: small view spaces built through the public authoring API."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, UsdGeom

import vdusd  # registers the plugin before any USD schema work
from vdusd.authoring.layers import KeySample, MeshData, orbit_camera, write_view_space

REPO = Path(__file__).resolve().parents[1]


def box_mesh(n: int = 4) -> MeshData:
    """A subdivided cube surface of quads (n x n per face), centred at the origin, side 1."""
    g = np.linspace(-0.5, 0.5, n + 1)
    u, v = np.meshgrid(g, g, indexing="ij")
    faces_pts, counts, idx = [], [], []
    off = 0
    for axis in range(3):
        for sign in (-1.0, 1.0):
            p = np.zeros((n + 1, n + 1, 3))
            a, b = [i for i in range(3) if i != axis]
            p[..., axis] = 0.5 * sign
            p[..., a], p[..., b] = u, v
            faces_pts.append(p.reshape(-1, 3))
            for i in range(n):
                for j in range(n):
                    q = [i * (n + 1) + j, (i + 1) * (n + 1) + j, (i + 1) * (n + 1) + j + 1,
                         i * (n + 1) + j + 1]
                    if sign < 0:
                        q = q[::-1]
                    idx.extend(off + k for k in q)
                    counts.append(4)
            off += (n + 1) ** 2
    return MeshData(np.concatenate(faces_pts).astype(np.float32), np.asarray(counts),
                    np.asarray(idx))


AXES = {"Front": (0, 0, -1), "Back": (0, 0, 1), "Left": (1, 0, 0), "Right": (-1, 0, 0),
        "Top": (0, -1, 0), "Bottom": (0, 1, 0)}


def axis_samples(mesh: MeshData, distance: float = 4.0) -> list[KeySample]:
    """Six key samples, one per axis direction, each a distinct known deformation of the box."""
    out = []
    for k, (name, d) in enumerate(AXES.items()):
        scale = np.ones(3, dtype=np.float32)
        scale[k % 3] = 1.0 + 0.25 * (k + 1)
        pts = mesh.points * scale + np.float32(0.01 * k)
        out.append(KeySample(pose_name=f"pose{name}", points=pts, direction=d,
                             distance=distance, focal_length=50.0, key_view=name))
    return out


@pytest.fixture
def box() -> MeshData:
    return box_mesh()


@pytest.fixture
def shot_dir(tmp_path: Path, box: MeshData) -> Path:
    """A shot folder with the six-axis view space on the box and an orbiting camera."""
    folder = tmp_path / "shot"
    folder.mkdir()
    write_view_space(folder, axis_samples(box), mesh=box,
                     write_camera=lambda st: orbit_camera(st, frames=(1, 24),
                                                          look_at=(0, 0, 0)))
    return folder


def run_fresh(code: str, *, env_extra: dict[str, str] | None = None, with_repo: bool = True,
              ) -> subprocess.CompletedProcess:
    """Run Python `code` in a fresh interpreter (its own USD schema registry)."""
    env = {k: v for k, v in os.environ.items() if k != "PXR_PLUGINPATH_NAME"}
    env.update(env_extra or {})
    if with_repo:
        env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                          timeout=120, check=False, cwd=tempfile.gettempdir())



def assert_validator_clean(out: str) -> None:
    """omni_asset_validate's summary says 0 failures and 0 errors (warnings are allowed)."""
    assert "Summary per Severity" in out, out[-3000:]
    assert re.search(r"Failures: 0\b", out) and re.search(r"Errors: 0\b", out), out[-3000:]
    bad = [ln for ln in out.splitlines() if ln.startswith(("ERROR", "CRITICAL"))]
    assert not bad, bad


def look_at_usd_camera(stage, path: str, center, target, *, focal: float = 30.0,
                       aperture: float = 36.0, size: tuple[int, int] = (1920, 1080)):
    """Ground truth built from first principles (independent of vdusd.camera): a UsdGeomCamera
    at `center` looking at `target` with +Y up, `focal` mm on an `aperture` mm film back whose
    vertical aperture matches the W x H `size`."""
    c = np.asarray(center, float)
    fwd = np.asarray(target, float) - c
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3], m[3, :3] = right, up, -fwd, c
    cam = UsdGeom.Camera.Define(stage, path)
    cam.AddTransformOp().Set(Gf.Matrix4d(m.tolist()))
    cam.CreateFocalLengthAttr(focal)
    cam.CreateHorizontalApertureAttr(aperture)
    cam.CreateVerticalApertureAttr(aperture * size[1] / size[0])
    return cam


def look_at_pinhole(centre, target, up, f: float = 1500.0, w: int = 1280, h: int = 960
                    ) -> np.ndarray:
    """Ground truth: the 3x4 pinhole P (pixels, origin top-left, y down; focal f px, principal
    point at the image centre) at `centre` looking at `target` with world `up`."""
    centre, target = np.asarray(centre, float), np.asarray(target, float)
    z = (target - centre) / np.linalg.norm(target - centre)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
    return K @ np.c_[R, -R @ centre]


__all__ = ["AXES", "REPO", "assert_validator_clean", "axis_samples", "box_mesh", "look_at_pinhole",
           "look_at_usd_camera", "run_fresh",
           "vdusd"]
