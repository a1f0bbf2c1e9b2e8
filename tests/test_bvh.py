"""BVH import (issue 14 part 4): the BVH's own forward kinematics, written here from the BVH text
with nothing but per-axis rotation matrices, equals UsdSkel's joint transforms of the written
SkelAnimation; BVH -> USD -> BVH is exact; bad files give one-line errors with exit status 2."""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO
from hypothesis import given, settings
from hypothesis import strategies as st
from pxr import Sdf, Usd, UsdGeom, UsdSkel

from vdusd.authoring.mocap.bvh import parse_bvh, read_bvh, write_bvh
from vdusd.authoring.mocap.capture import bvh_from_capture, read_capture

FIXTURE = REPO / "tests/fixtures/mocap/cmu_01_04_trim.bvh"
CMU_UNIT = 0.056444


# -- ground truth: an independent reading of the BVH text ---------------------------------


def _axis_matrix(axis: str, deg: float) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return {"X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
            "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def reference_fk(text: str) -> tuple[list[str], np.ndarray]:
    """Joint names (end sites as '<parent>_end') and world positions/rotations (F, J, 4, 4) as
    column-vector matrices: p_parent = R p + (offset + positions), rotations in listed order."""
    head, motion = text.split("MOTION")
    tok = head.split()
    joints = []  # (name, parent, offset, channels)
    stack, i = [], 1
    while i < len(tok):
        if tok[i] in ("ROOT", "JOINT"):
            name = tok[i + 1]
            off = [float(x) for x in tok[i + 4:i + 7]]
            i += 7
            ch = []
            if tok[i] == "CHANNELS":
                n = int(tok[i + 1])
                ch = tok[i + 2:i + 2 + n]
                i += 2 + n
            joints.append((name, stack[-1] if stack else -1, off, ch))
            stack.append(len(joints) - 1)
        elif tok[i] == "End":
            off = [float(x) for x in tok[i + 4:i + 7]]
            joints.append((joints[stack[-1]][0] + "_end", stack[-1], off, []))
            i += 8
        elif tok[i] == "}":
            stack.pop()
            i += 1
    lines = [ln for ln in motion.strip().splitlines()][2:]
    rows = np.array([[float(x) for x in ln.split()] for ln in lines])
    out = np.zeros((len(rows), len(joints), 4, 4))
    for f, row in enumerate(rows):
        k = 0
        for j, (_, parent, off, ch) in enumerate(joints):
            R, t = np.eye(3), np.array(off, dtype=float)
            for c in ch:
                v = row[k]
                k += 1
                if c.endswith("position"):
                    t["XYZ".index(c[0])] += v
                else:
                    R = R @ _axis_matrix(c[0], v)
            M = np.eye(4)
            M[:3, :3], M[:3, 3] = R, t
            out[f, j] = M if parent < 0 else out[f, parent] @ M
    return [j[0] for j in joints], out


def _random_bvh(rng: np.random.Generator, frames: int = 7) -> str:
    """Two ROOTs, every joint with its own channel order (positions interleaved anywhere,
    positions on a non-root joint), end sites; values printed with 6 decimals."""
    orders = list(itertools.permutations(["Xrotation", "Yrotation", "Zrotation"]))
    specs = []

    def joint(kind, name, depth, children, positions=False):
        rot = list(orders[rng.integers(len(orders))])
        ch = rot + (["Zposition", "Xposition", "Yposition"] if positions else [])
        if positions:
            rng.shuffle(ch)
        pad = "  " * depth
        off = " ".join(f"{x:.4f}" for x in rng.uniform(-3, 3, 3))
        lines = [f"{pad}{kind} {name}", f"{pad}{{", f"{pad}  OFFSET {off}",
                 f"{pad}  CHANNELS {len(ch)} {' '.join(ch)}"]
        specs.append(len(ch))
        for c in children:
            lines += c(depth + 1)
        if not children:
            e = " ".join(f"{x:.4f}" for x in rng.uniform(-2, 2, 3))
            lines += [f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET {e}", f"{pad}  }}"]
        lines.append(f"{pad}}}")
        return lines

    def j(name, children=(), positions=False):
        return lambda d: joint("JOINT", name, d, list(children), positions)

    text = ["HIERARCHY"]
    text += joint("ROOT", "Hips", 0, [j("Spine", [j("Head"), j("LArm", [j("LHand")])]),
                                      j("Leg", [j("Foot")], positions=True)], positions=True)
    text += joint("ROOT", "Prop", 0, [j("Tip")], positions=True)
    c = sum(specs)
    text += ["MOTION", f"Frames: {frames}", "Frame Time: 0.0333333"]
    vals = rng.uniform(-170, 170, (frames, c))
    text += [" ".join(f"{v:.6f}" for v in row) for row in vals]
    return "\n".join(text) + "\n"


def _main(*args: str) -> dict:
    """Run the CLI in this process (``--json``) and return its summary."""
    import contextlib
    import io

    from vdusd.cli import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        status = main([*args, "--json"])
    assert status == 0
    return json.loads(buf.getvalue())


def _cli(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "PXR_PLUGINPATH_NAME"}
    env["PYTHONPATH"] = str(REPO)
    proc = subprocess.run([sys.executable, "-m", "vdusd.cli", *args], capture_output=True,
                          text=True, cwd=REPO, env=env, timeout=300, check=False)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def _usdskel_world(path: Path) -> tuple[list[str], list[str], np.ndarray, Usd.Stage]:
    stage = Usd.Stage.Open(str(path))
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/Capture/Skeleton"))
    query = UsdSkel.Cache().GetSkelQuery(skel)
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/Capture/Animation"))
    times = anim.GetRotationsAttr().GetTimeSamples()
    world = []
    for t in times:
        xf = UsdGeom.XformCache(Usd.TimeCode(t))
        world.append(np.array(query.ComputeJointWorldTransforms(xf), dtype=np.float64))
    names = [str(n) for n in skel.GetJointNamesAttr().Get()]
    return names, list(times), np.stack(world), stage


def _assert_fk_equal(text: str, usd: Path) -> float:
    names, ref = reference_fk(text)
    got_names, times, world, _ = _usdskel_world(usd)
    assert got_names == names
    assert times == list(range(1, len(ref) + 1))
    ref_rows = np.swapaxes(ref, -1, -2)  # column-vector -> USD row-vector matrices
    pos = ref[..., :3, 3]
    scale = float(np.ptp(pos.reshape(-1, 3), axis=0).max())
    err_t = np.abs(world[..., 3, :3] - ref_rows[..., 3, :3]).max() / scale
    err_r = np.abs(world[..., :3, :3] - ref_rows[..., :3, :3]).max()
    assert err_t <= 1e-6, err_t
    assert err_r <= 1e-6, err_r
    return err_t


def test_random_channel_orders_two_roots_fk_matches_usdskel(tmp_path: Path) -> None:
    text = _random_bvh(np.random.default_rng(7))
    (tmp_path / "r.bvh").write_text(text)
    info = _main("import-bvh", str(tmp_path / "r.bvh"), "--units", "m", "-o",
                 str(tmp_path / "r.usda"))
    assert info["roots"] == ["Hips", "Prop"] and info["frames"] == 7
    assert info["meters_per_unit"] == 1.0 and info["up_axis"] == "Y"
    _assert_fk_equal(text, tmp_path / "r.usda")
    # the library FK agrees with the independent one too
    _, ref = reference_fk(text)
    np.testing.assert_allclose(parse_bvh(text).world_transforms(), np.swapaxes(ref, -1, -2),
                               atol=1e-9)


def test_real_cmu_capture_units_rate_and_fk(tmp_path: Path) -> None:
    out = tmp_path / "cmu.usda"
    info = _main("import-bvh", str(FIXTURE), "--units", str(CMU_UNIT), "-o", str(out))
    assert info["joints"] == 38 and info["end_sites"] == 7 and info["frames"] == 23
    assert info["time_codes_per_second"] == pytest.approx(1 / 0.0083333)
    err = _assert_fk_equal(FIXTURE.read_text(), out)
    assert err < 1e-6
    layer = Sdf.Layer.FindOrOpen(str(out))
    assert layer.pseudoRoot.GetInfo("upAxis") == "Y"
    assert layer.pseudoRoot.GetInfo("metersPerUnit") == pytest.approx(CMU_UNIT)
    assert layer.timeCodesPerSecond == pytest.approx(120.0, rel=1e-4)
    assert (layer.startTimeCode, layer.endTimeCode) == (1.0, 23.0)
    stage = Usd.Stage.Open(str(out))
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(CMU_UNIT)
    # BVH -> USD -> BVH: the same text, value for value
    back = bvh_from_capture(read_capture(out))
    src = read_bvh(FIXTURE)
    assert back.names == src.names
    np.testing.assert_array_equal(back.motion, src.motion)
    assert back.frame_time == src.frame_time
    assert [j.channels for j in back.joints] == [j.channels for j in src.joints]
    np.testing.assert_array_equal([j.offset for j in back.joints], [j.offset for j in src.joints])
    assert write_bvh(back) == write_bvh(src)


def test_skelanimation_without_bvh_values_converts_back(tmp_path: Path) -> None:
    """A TD's SkelAnimation (no bvh:* values): converted to BVH channels, its FK matches."""
    text = _random_bvh(np.random.default_rng(3), frames=4)
    (tmp_path / "r.bvh").write_text(text)
    _main("import-bvh", str(tmp_path / "r.bvh"), "-o", str(tmp_path / "r.usda"))
    layer = Sdf.Layer.FindOrOpen(str(tmp_path / "r.usda"))
    for path in ("/Capture/Animation.bvh:motion", "/Capture/Animation.bvh:frameTime",
                 "/Capture/Skeleton.bvh:channels"):
        layer.GetPropertyAtPath(path).owner.RemoveProperty(layer.GetPropertyAtPath(path))
    layer.Save()
    cap = read_capture(tmp_path / "r.usda")
    assert cap.bvh is None
    bvh = bvh_from_capture(cap)
    assert bvh.frame_time == pytest.approx(1 / 30.0000003, rel=1e-6)
    _, ref = reference_fk(text)
    got = bvh.world_transforms()
    scale = float(np.ptp(ref[..., :3, 3].reshape(-1, 3), axis=0).max())
    assert np.abs(got[..., 3, :3] - np.swapaxes(ref, -1, -2)[..., 3, :3]).max() / scale < 1e-6


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10_000))
def test_write_parse_is_exact(seed: int) -> None:
    bvh = parse_bvh(_random_bvh(np.random.default_rng(seed), frames=3))
    again = parse_bvh(write_bvh(bvh))
    assert again.names == bvh.names
    np.testing.assert_array_equal(again.motion, bvh.motion)
    np.testing.assert_array_equal(again.parents, bvh.parents)
    np.testing.assert_array_equal(again.local_transforms(), bvh.local_transforms())


# -- bad input: one line, exit 2, inputs unchanged, nothing written --------------------------

GOOD = FIXTURE.read_text()
_ROWS = GOOD.split("Frame Time: .0083333\n")[1]


def _bad(kind: str) -> str:
    if kind == "hierarchy":
        return GOOD.replace("\tJOINT RHipJoint\n\t{", "\tJOINT RHipJoint\n", 1)
    if kind == "unclosed":
        return GOOD.replace("}\nMOTION", "MOTION")
    if kind == "channel":
        return GOOD.replace("CHANNELS 3 Zrotation Yrotation Xrotation", "CHANNELS 3 Zrotation "
                            "Yrotation Wrotation", 1)
    if kind == "frames":
        return GOOD.replace("Frames: 23", "Frames: 24")
    if kind == "row":
        return GOOD.replace(_ROWS.splitlines()[3], _ROWS.splitlines()[3] + " 1.0")
    if kind == "nan":
        return GOOD.replace("12.7330 17.7998", "12.7330 nan", 1)
    raise AssertionError(kind)


@pytest.mark.parametrize("kind, pattern", [
    ("hierarchy", r"bad hierarchy"), ("unclosed", r"bad hierarchy.*not closed"),
    ("channel", r"unknown channel 'Wrotation'"), ("frames", r"Frames: 24.*23 rows"),
    ("row", r"frame 4 has 97 values, expected 96"), ("nan", r"frame 4.*Yposition.*nan"),
])
def test_bad_bvh_one_line_exit_2(tmp_path: Path, kind: str, pattern: str, capsys) -> None:
    import re

    from vdusd.cli import main

    src = tmp_path / "bad.bvh"
    src.write_text(_bad(kind))
    before = hashlib.sha256(src.read_bytes()).hexdigest()
    argv = ["import-bvh", str(src), "-o", str(tmp_path / "out.usda")]
    if kind == "nan":  # one case in a fresh process, the console script as users run it
        proc = _cli(*argv, check=False)
        status, err = proc.returncode, proc.stderr
    else:
        status = main(argv)
        err = capsys.readouterr().err
    assert status == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("vdusd import-bvh: "), err
    assert "Traceback" not in err and str(src) in lines[0]
    assert re.search(pattern, lines[0]), lines[0]
    assert hashlib.sha256(src.read_bytes()).hexdigest() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.bvh"]
