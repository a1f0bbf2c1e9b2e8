"""Shared helpers of the camera-path tests (issue 15): a demo shot and the four bad-input
checks, run in-process through ``vdusd.cli.main`` (the real console entry point: exit status,
one stderr line, inputs byte-identical, no file left)."""

from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

import numpy as np
from pxr import Gf, Usd, UsdGeom

RAW = re.compile(r"Traceback|Error in '|Warning: in |Coding Error|anon:0x|pxrInternal", re.I)


def snapshot(folder: Path) -> dict[str, str]:
    """relative path -> content hash (or 'dir'), hidden entries included."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(folder):
        for name in dirnames + filenames:
            p = Path(dirpath, name)
            rel = str(p.relative_to(folder))
            out[rel] = "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def assert_bad_input(argv: list[str], folder: Path, capsys, pattern: str) -> str:
    """Run `vdusd ARGV` in-process; check exit 2, exactly one stderr line ``vdusd CMD: ...``
    matching `pattern`, every file of `folder` byte-identical and nothing new in it."""
    from vdusd.cli import main

    before = snapshot(folder)
    capsys.readouterr()
    status = main(argv)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert status == 2, err
    assert len(lines) == 1, err
    assert lines[0].startswith(f"vdusd {argv[0]}: "), lines[0]
    assert not RAW.search(lines[0]), lines[0]
    assert re.search(pattern, lines[0]), lines[0]
    assert snapshot(folder) == before
    return lines[0]


def world_matrices(stage: Usd.Stage, path: str, times) -> np.ndarray:
    """(F, 4, 4) row-vector local-to-world matrices of the prim at `path`."""
    prim = stage.GetPrimAtPath(path)
    x = UsdGeom.Xformable(prim)
    return np.stack([np.asarray(x.ComputeLocalToWorldTransform(Usd.TimeCode(float(t))))
                     for t in times])


def rotation(axis, angle: float) -> np.ndarray:
    """Column-vector rotation matrix about unit `axis` by `angle` radians (Rodrigues)."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def write_camera(stage: Usd.Stage, path: str, times, centers, rotations, focals=None,
                 parent_offsets=None) -> UsdGeom.Camera:
    """An animated Camera at `path` whose world centre and column-vector rotation at each time
    are `centers`/`rotations`; with `parent_offsets` (F, 3) its parent Xform translates by them
    (an animated ancestor) and the camera's own matrix compensates."""
    if parent_offsets is not None:
        parent = path.rsplit("/", 1)[0]
        xf = UsdGeom.Xform.Define(stage, parent)
        op = xf.AddTranslateOp()
        for t, o in zip(times, parent_offsets, strict=True):
            op.Set(Gf.Vec3d(*map(float, o)), float(t))
    cam = UsdGeom.Camera.Define(stage, path)
    op = cam.MakeMatrixXform()
    for i, t in enumerate(times):
        M = np.eye(4)
        M[:3, :3] = rotations[i].T
        M[3, :3] = centers[i] - (parent_offsets[i] if parent_offsets is not None else 0.0)
        op.Set(Gf.Matrix4d(M.tolist()), float(t))
        if focals is not None:
            cam.CreateFocalLengthAttr().Set(float(focals[i]), float(t))
    if focals is None:
        cam.CreateFocalLengthAttr(35.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(24.0)
    return cam
