"""A corpus of hostile inputs across every command (issue 12): each case runs the real console
script in a fresh process on a copy of a demo shot and checks the four promises:

1. exit status 2 (or 130 / 143 for SIGINT / SIGTERM);
2. exactly one line on stderr, starting ``vdusd COMMAND:``, with no traceback, no raw USD C++
   diagnostic, no libpng line and no anonymous layer name (``anon:0x``);
3. every input byte-identical (every file of the workspace is hashed before and after);
4. no new or partial file or folder left (the workspace listing, hidden files included, is
   unchanged).

Cases that are legitimate with odd paths (spaces, unicode, ``..``, symlinked folders) must work.
Set VDUSD_HOSTILE_SRC to another checkout to run the corpus against it (the cases are written
so that the code before issue 12 fails them).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO

SRC = Path(os.environ.get("VDUSD_HOSTILE_SRC", str(REPO)))
NO_CAPS = ["setpriv", "--inh-caps=-all", "--ambient-caps=-all", "--bounding-set=-all", "--"]
RAW = re.compile(r"Traceback|Error in '|Warning: in |Coding Error|libpng|anon:0x|"
                 r"Segmentation|Fatal Python|pxrInternal", re.I)

W, H = 640, 480
KEY = "/Character/ViewSpace/Front"


# ------------------------------------------------------------------------------------------
# the workspace: a small demo shot plus the side inputs the commands read


def _corr_doc() -> dict:
    """Ten non-coplanar world points seen by a known camera (pixels inside the image)."""
    from vdusd.camera.matrix import compose, look_at_matrix, project

    rng = np.random.default_rng(3)
    X = rng.uniform(-0.5, 0.5, size=(10, 3)) + [0.0, 1.0, 0.0]
    K = np.array([[800.0, 0, W / 2], [0, 800.0, H / 2], [0, 0, 1]])
    C = np.array([0.3, 1.2, 4.0])
    R = look_at_matrix(C, [0.0, 1.0, 0.0])
    x = project(compose(K, R, -R @ C), X)
    return {"image": {"width": W, "height": H},
            "points": [{"world": X[i].tolist(), "pixel": x[i].tolist()} for i in range(10)]}


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    from vdusd.demo.shot import build_demo
    from vdusd.preview.images import write_image

    root = tmp_path_factory.mktemp("hostile") / "ws"
    build_demo(root / "shot", resolution="small", frames=(1, 6), preview=False)
    (root / "targets.json").write_text(json.dumps(
        {"image": {"width": W, "height": H},
         "targets": {"Neck/Head": [320.0, 90.0], "LeftHand": [420.0, 250.0]}}))
    (root / "points.json").write_text(json.dumps(
        {"image_size": [W, H], "pairs": [{"point": 1, "pixel": [300.0, 200.0]}]}))
    (root / "corr.json").write_text(json.dumps(_corr_doc()))
    img = np.full((H, W, 3), 255, np.uint8)
    img[100:400, 250:390] = 0
    write_image(root / "sketch.png", img)
    return root


@pytest.fixture
def ws(base: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "ws"
    shutil.copytree(base, dst, symlinks=True)
    return dst


def snapshot(folder: Path) -> dict[str, str]:
    """relative path -> content hash / 'dir' / 'link -> target', hidden entries included."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(folder):
        for name in dirnames + filenames:
            p = Path(dirpath, name)
            rel = str(p.relative_to(folder))
            if p.is_symlink():
                out[rel] = f"link -> {os.readlink(p)}"
            elif p.is_dir():
                out[rel] = "dir"
            else:
                out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def run_cli(argv: list[str], *, cwd: Path, caps: bool = True, timeout: float = 240,
            env_extra: dict | None = None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "PXR_PLUGINPATH_NAME"}
    env["PYTHONPATH"] = str(SRC)
    env.update(env_extra or {})
    cmd = [sys.executable, "-m", "vdusd.cli", *argv]
    if not caps:
        cmd = NO_CAPS + cmd
    return subprocess.run(cmd, capture_output=True, text=True, cwd=cwd, env=env,
                          timeout=timeout, check=False)


def assert_one_error_line(proc: subprocess.CompletedProcess, command: str,
                          pattern: str | None = None) -> str:
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr[-3000:]
    line = lines[0]
    assert line.startswith(f"vdusd {command}: "), line
    assert not RAW.search(line), line
    if pattern is not None:
        assert re.search(pattern, line), line
    return line


# ------------------------------------------------------------------------------------------
# setups that make an input hostile (they run before the workspace is hashed)


def _write(rel: str, text: str | bytes) -> Callable[[Path], None]:
    def setup(ws: Path) -> None:
        p = ws / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(text if isinstance(text, bytes) else text.encode())
    return setup


def _shot_over(rel: str, body: str) -> Callable[[Path], None]:
    """A layer `rel` beside shot.usda composing shot.usda plus `body` metadata/prims."""
    return _write(rel, f'#usda 1.0\n(\n    subLayers = [@./shot.usda@]\n)\n{body}\n')


def _sublayering(rel: str, *subs: str) -> Callable[[Path], None]:
    paths = ", ".join(f"@{s}@" for s in subs)
    return _write(rel, f"#usda 1.0\n(\n    subLayers = [{paths}]\n)\n")


def _truncate(rel: str, keep: int = 300) -> Callable[[Path], None]:
    def setup(ws: Path) -> None:
        p = ws / rel
        p.write_bytes(p.read_bytes()[:keep])
    return setup


def _truncated_copy(src: str, dst: str, keep: int) -> Callable[[Path], None]:
    def setup(ws: Path) -> None:
        (ws / dst).write_bytes((ws / src).read_bytes()[:keep])
    return setup


def _symlink(rel: str, target: str) -> Callable[[Path], None]:
    def setup(ws: Path) -> None:
        os.symlink(target, ws / rel)
    return setup


def _hardlink(rel: str, target: str) -> Callable[[Path], None]:
    def setup(ws: Path) -> None:
        os.link(ws / target, ws / rel)
    return setup


def _chmod(rel: str, mode: int) -> Callable[[Path], None]:
    def setup(ws: Path) -> None:
        os.chmod(ws / rel, mode)
    return setup


def _mkdir(rel: str) -> Callable[[Path], None]:
    def setup(ws: Path) -> None:
        (ws / rel).mkdir(parents=True)
    return setup


def _json_targets(doc: str) -> Callable[[Path], None]:
    return _write("bad.json", doc)


def _clip_stage(rel: str, clip: str, *, create_clip: bool = True) -> Callable[[Path], None]:
    """`rel` sublayers shot.usda and puts a value clip (`clip`) on /Character/Body."""
    def setup(ws: Path) -> None:
        if create_clip:
            (ws / "shot" / clip).write_text(
                '#usda 1.0\nover "Character" {\n over "Body" {\n  float extra.timeSamples = '
                '{ 1: 1, 6: 2 }\n }\n}\n')
        (ws / "shot" / rel).write_text(
            '#usda 1.0\n(\n    subLayers = [@./shot.usda@]\n)\nover "Character" {\n over "Body" '
            f'(\n  clips = {{\n   dictionary default = {{\n    asset[] assetPaths = [@./{clip}@]\n'
            '    string primPath = "/Character/Body"\n    double2[] active = [(1, 0)]\n'
            '    double2[] times = [(1, 1), (6, 6)]\n   }\n  }\n ) {\n }\n}\n')
    return setup


def _chain(*setups: Callable[[Path], None]) -> Callable[[Path], None]:
    def setup(ws: Path) -> None:
        for s in setups:
            s(ws)
    return setup


# ------------------------------------------------------------------------------------------
# the corpus


@dataclass
class Case:
    id: str
    argv: list[str]  # {ws} is the workspace, {shot} its shot folder
    expect: str | None = None  # regex the error line must match
    setup: Callable[[Path], None] | None = None
    status: int = 2
    caps: bool = True  # False: run without root's capabilities (permissions apply)
    xfail: str | None = None
    marks: list = field(default_factory=list)


S = "{shot}/shot.usda"
KP = "{shot}/keyposes.usda"
BAKE = ["bake", S, "--camera", "/ShotCamera"]
POSE = ["pose", "--stage", KP, "--camera", "/ShotCamera", "--targets", "{ws}/targets.json",
        "--variant", "reach", "--time", "1"]
DEFORM = ["deform", "--stage", KP, "--camera", KEY, "--variant", "front", "--points",
          "{ws}/points.json", "--cells", "200"]
ADD = ["add-sample", S, "--key-view", KEY, "--pose", "front", "--distance", "3",
       "--focal-length", "35"]
GUIDES = ["guides", S, "--camera", "/ShotCamera"]
RENDER = ["render", S, "--camera", "/ShotCamera", "--frames", "1:2", "--size", "64x48"]
PLOT = ["plot", S, "--camera", "/ShotCamera", "--size", "4x3", "--dpi", "50"]
RECOVER = ["recover-camera", "{ws}/corr.json", "--stage", KP]
OVERWRITE = r"refusing to overwrite an input"
BROKEN = r"does not compose|could not open|no such file|is a folder|not a valid"

CASES = [
    # --- 1. inputs overwritten: every command, by any path that names an input -------------
    Case("pose-o-character", [*POSE, "-o", "{shot}/character.usdc"], OVERWRITE),
    Case("pose-o-dotdot-viewspace", [*POSE, "-o", "{shot}/../shot/viewspace.usda"], OVERWRITE),
    Case("pose-o-symlinked-folder", [*POSE, "-o", "{ws}/link/camera.usdc"], OVERWRITE,
         _symlink("link", "shot")),
    Case("pose-o-stage-itself", [*POSE, "-o", KP], r"input stage|names the input"),
    Case("deform-o-viewspace", [*DEFORM, "-o", "{shot}/viewspace.usda"], OVERWRITE),
    Case("deform-o-character-dotdot", [*DEFORM, "-o", "{ws}/shot/../shot/character.usdc"],
         OVERWRITE),
    Case("guides-o-viewspace", [*GUIDES, "-o", "{shot}/viewspace.usda"], OVERWRITE),
    Case("guides-o-symlink-to-camera", [*GUIDES, "-o", "{ws}/g.usdc"], OVERWRITE,
         _symlink("g.usdc", "shot/camera.usdc")),
    Case("guides-o-bake-layer", [*GUIDES, "-o", "{shot}/bake.usdc"], OVERWRITE),
    Case("add-sample-o-viewspace", [*ADD, "-o", "{shot}/viewspace.usda"], OVERWRITE),
    Case("add-sample-o-shot", [*ADD, "-o", S], OVERWRITE),
    Case("add-sample-o-hardlink", [*ADD, "-o", "{ws}/vs.usda"], OVERWRITE,
         _hardlink("vs.usda", "shot/viewspace.usda")),
    Case("bake-o-dotdot-viewspace", [*BAKE, "-o", "{shot}/../shot/viewspace.usda"], OVERWRITE),
    Case("bake-o-symlinked-folder", [*BAKE, "-o", "{ws}/link/character.usdc"], OVERWRITE,
         _symlink("link", "shot")),
    Case("bake-o-symlink-file", [*BAKE, "-o", "{ws}/out.usdc"], OVERWRITE,
         _symlink("out.usdc", "shot/character.usdc")),
    Case("bake-o-into-same", [*BAKE, "-o", "{ws}/b.usdc", "--into", "{ws}/b.usdc"],
         r"--into names the output|sublayer itself", _sublayering("b.usdc", "./shot/shot.usda")),
    Case("add-sample-o-into-same", [*ADD, "-o", "{ws}/a.usda", "--into", "{ws}/a.usda"],
         r"--into names the output|sublayer itself", _sublayering("a.usda", "./shot/shot.usda")),
    Case("bake-o-character-into-shot", [*BAKE, "-o", "{shot}/character.usdc", "--into", S],
         OVERWRITE),
    Case("bake-into-missing", [*BAKE, "-o", "{ws}/new.usdc", "--into", "{ws}/none.usda"],
         r"none\.usda.*no such file"),
    Case("bake-into-corrupt", [*BAKE, "-o", "{ws}/new.usdc", "--into", "{ws}/bad.usda"],
         r"bad\.usda", _write("bad.usda", "#usda 1.0\n(\n subLayers = [\n")),
    Case("bake-into-truncated-crate", [*BAKE, "-o", "{ws}/new.usdc", "--into", "{ws}/t.usdc"],
         r"t\.usdc", _write("t.usdc", b"PXR-USDC" + b"\0" * 80)),
    Case("bake-into-folder", [*BAKE, "-o", "{ws}/new.usdc", "--into", "{ws}/shot"],
         r"folder"),
    Case("bake-o-value-clip", ["bake", "{shot}/clipped.usda", "--camera", "/ShotCamera", "-o",
                               "{shot}/clip.usda"], OVERWRITE, _clip_stage("clipped.usda",
                                                                          "clip.usda")),
    Case("bake-o-reference", ["bake", "{shot}/ref.usda", "--camera", "/ShotCamera", "-o",
                              "{ws}/prop.usda"], OVERWRITE, _chain(
        _write("prop.usda", '#usda 1.0\ndef Xform "Prop" {}\n'),
        _shot_over("shot/ref.usda", 'def "Extra" (references = @../prop.usda@</Prop>) {}'))),
    Case("bake-o-payload", ["bake", "{shot}/pay.usda", "--camera", "/ShotCamera", "-o",
                            "{ws}/prop.usda"], OVERWRITE, _chain(
        _write("prop.usda", '#usda 1.0\ndef Xform "Prop" {}\n'),
        _shot_over("shot/pay.usda", 'def "Extra" (payload = @../prop.usda@</Prop>) {}'))),
    Case("recover-camera-o-character", [*RECOVER, "-o", "{shot}/character.usdc"], OVERWRITE),
    Case("recover-camera-o-sublayer-link", [*RECOVER, "-o", "{ws}/link/viewspace.usda"],
         OVERWRITE, _symlink("link", "shot")),
    Case("render-o-is-a-layer", [*RENDER, "-o", "{shot}/camera.usdc"], r"not a folder"),
    Case("plot-o-shot", [*PLOT, "-o", S], r"\.png|overwrite"),
    # --- 2. crashes and non-finite numbers ---------------------------------------------------
    Case("bake-frames-nan", [*BAKE, "-o", "{ws}/o.usdc", "--frames", "nan"], r"finite"),
    Case("bake-frames-inf", [*BAKE, "-o", "{ws}/o.usdc", "--frames", "inf"], r"finite"),
    Case("bake-frames-minus-inf-range", [*BAKE, "-o", "{ws}/o.usdc", "--frames=-inf:5"],
         r"finite"),
    Case("bake-frames-empty", [*BAKE, "-o", "{ws}/o.usdc", "--frames="], r"empty"),
    Case("bake-frames-blank", [*BAKE, "-o", "{ws}/o.usdc", "--frames", " "], r"empty"),
    Case("bake-frames-huge-step-count", [*BAKE, "-o", "{ws}/o.usdc", "--frames",
                                         "1:1e300:1e-300"], r"frames"),
    Case("bake-frames-below-resolution", [*BAKE, "-o", "{ws}/o.usdc", "--frames",
                                          "1e16:1.00000000000001e16:0.5"], r"resolution"),
    Case("bake-frames-four-parts", [*BAKE, "-o", "{ws}/o.usdc", "--frames", "1:2:3:4"],
         r"A:B"),
    Case("bake-frames-words", [*BAKE, "-o", "{ws}/o.usdc", "--frames", "one:two"], r"numbers"),
    Case("render-frames-nan", [*RENDER[:4], "--frames", "nan", "-o", "{ws}/r"], r"finite"),
    Case("render-frames-empty", [*RENDER[:4], "--frames=", "-o", "{ws}/r"], r"empty"),
    Case("guides-frames-nan", [*GUIDES, "--frames", "nan", "-o", "{ws}/g.usda"], r"finite"),
    Case("guides-frames-empty", [*GUIDES, "--frames=", "-o", "{ws}/g.usda"], r"empty"),
    Case("plot-frames-nan", [*PLOT, "--frames", "nan", "-o", "{ws}/p.png"], r"finite"),
    Case("add-sample-time-nan", ["add-sample", S, "--key-view", KEY, "--pose", "front",
                                 "--camera", "/ShotCamera", "--time", "nan", "-o",
                                 "{ws}/a.usda"], r"--time nan"),
    Case("add-sample-distance-inf", [*ADD[:6], "--distance", "inf", "--focal-length", "35",
                                     "-o", "{ws}/a.usda"], r"--distance inf"),
    Case("add-sample-focal-nan", [*ADD[:6], "--distance", "3", "--focal-length", "nan", "-o",
                                  "{ws}/a.usda"], r"--focal-length nan"),
    Case("add-sample-sampling-time-nan", [*ADD, "--sampling-time", "nan", "-o",
                                          "{ws}/a.usda"], r"--sampling-time nan"),
    Case("pose-time-inf", [*POSE[:-2], "--time", "inf", "-o", "{ws}/p.usda"], r"--time inf"),
    # --- 3. memory without a bound ------------------------------------------------------------
    # (a bake over the budget is chunked by itself when a chunk of AUTO_CHUNK_MIN frames fits)
    Case("bake-frames-fine-step", [*BAKE, "-o", "{ws}/o.usdc", "--frames", "1:120:0.001",
                                   "--max-memory", "1M"], r"needs about .*memory budget"),
    Case("bake-small-budget", [*BAKE, "-o", "{ws}/o.usdc", "--max-memory", "100K"],
         r"needs about .*memory budget 100 KiB"),
    Case("bake-bad-budget", [*BAKE, "-o", "{ws}/o.usdc", "--max-memory", "lots"],
         r"--max-memory 'lots' is not a size"),
    Case("render-size-huge", [*RENDER[:6], "--size", "16384x16384", "-o", "{ws}/r"],
         r"needs about .*memory budget"),
    Case("plot-size-dpi-huge", [*PLOT[:4], "--size", "100x100", "--dpi", "1000", "-o",
                                "{ws}/p.png"], r"needs about .*memory budget"),
    Case("deform-cells-huge", [*DEFORM[:-2], "--cells", "100000000", "-o", "{ws}/d.usda"],
         r"needs about .*memory budget"),
    Case("recover-camera-small-budget", [*RECOVER, "-o", "{ws}/k.usda", "--max-memory", "1K"],
         r"needs about .*memory budget"),
    # --- 4. broken stages are errors -----------------------------------------------------------
    Case("bake-missing-sublayer", ["bake", "{ws}/s.usda", "--camera", "/ShotCamera", "-o",
                                   "{ws}/o.usdc"], r"nothere\.usda",
         _sublayering("s.usda", "./nothere.usda", "./shot/shot.usda")),
    Case("bake-self-sublayer", ["bake", "{ws}/s.usda", "--camera", "/ShotCamera", "-o",
                                "{ws}/o.usdc"], r"cycle",
         _sublayering("s.usda", "./s.usda", "./shot/shot.usda")),
    Case("bake-two-layer-cycle", ["bake", "{ws}/a.usda", "--camera", "/ShotCamera", "-o",
                                  "{ws}/o.usdc"], r"cycle",
         _chain(_sublayering("a.usda", "./b.usda", "./shot/shot.usda"),
                _sublayering("b.usda", "./a.usda"))),
    Case("bake-truncated-sublayer", [*BAKE, "-o", "{ws}/o.usdc"], r"character\.usdc",
         _truncate("shot/character.usdc")),
    Case("bake-corrupt-text-sublayer", [*BAKE, "-o", "{ws}/o.usdc"], r"viewspace\.usda",
         _write("shot/viewspace.usda", "#usda 1.0\nover \"Character\" {\n  def \"X\" {{{\n")),
    Case("bake-missing-reference", ["bake", "{shot}/r.usda", "--camera", "/ShotCamera", "-o",
                                    "{ws}/o.usdc"], r"gone\.usda",
         _shot_over("shot/r.usda", 'def "X" (references = @./gone.usda@</A>) {}')),
    Case("bake-missing-payload", ["bake", "{shot}/r.usda", "--camera", "/ShotCamera", "-o",
                                  "{ws}/o.usdc"], r"gone\.usda",
         _shot_over("shot/r.usda", 'def "X" (payload = @./gone.usda@</A>) {}')),
    Case("bake-unresolved-reference-prim", ["bake", "{shot}/r.usda", "--camera", "/ShotCamera",
                                            "-o", "{ws}/o.usdc"], r"Missing",
         _chain(_write("shot/p.usda", '#usda 1.0\ndef "A" {}\n'),
                _shot_over("shot/r.usda", 'def "X" (references = @./p.usda@</Missing>) {}'))),
    Case("bake-missing-value-clip", ["bake", "{shot}/clipped.usda", "--camera", "/ShotCamera",
                                     "-o", "{ws}/o.usdc"], r"clip",
         _clip_stage("clipped.usda", "noclip.usda", create_clip=False)),
    Case("bake-stage-is-folder", ["bake", "{shot}", "--camera", "/ShotCamera", "-o",
                                  "{ws}/o.usdc"], r"is a folder"),
    Case("bake-stage-empty-file", ["bake", "{ws}/e.usda", "--camera", "/ShotCamera", "-o",
                                   "{ws}/o.usdc"], r"e\.usda", _write("e.usda", "")),
    Case("bake-stage-garbage", ["bake", "{ws}/g.usda", "--camera", "/ShotCamera", "-o",
                                "{ws}/o.usdc"], r"g\.usda", _write("g.usda", "hello world\n")),
    Case("bake-stage-truncated-crate", ["bake", "{shot}/bake.usdc", "--camera", "/ShotCamera",
                                        "-o", "{ws}/o.usdc"], r"bake\.usdc",
         _truncate("shot/bake.usdc", 4000)),
    Case("bake-stage-missing", ["bake", "{ws}/nope.usda", "--camera", "/ShotCamera", "-o",
                                "{ws}/o.usdc"], r"no such file"),
    Case("bake-stage-broken-symlink", ["bake", "{ws}/l.usda", "--camera", "/ShotCamera", "-o",
                                       "{ws}/o.usdc"], r"symlink|no such file",
         _symlink("l.usda", "gone.usda")),
    Case("bake-stage-unreadable", [*BAKE, "-o", "{ws}/o.usdc"], r"permission|cannot read",
         _chmod("shot/shot.usda", 0o000), caps=False),
    Case("bake-sublayer-unreadable", [*BAKE, "-o", "{ws}/o.usdc"], r"viewspace\.usda",
         _chmod("shot/viewspace.usda", 0o000), caps=False),
    Case("inspect-missing-sublayer", ["inspect", "{ws}/s.usda"], r"nothere\.usda",
         _sublayering("s.usda", "./nothere.usda", "./shot/shot.usda")),
    Case("guides-missing-sublayer", ["guides", "{ws}/s.usda", "-o", "{ws}/g.usda"],
         r"nothere\.usda", _sublayering("s.usda", "./nothere.usda", "./shot/shot.usda")),
    Case("render-self-cycle", ["render", "{ws}/s.usda", "--camera", "/ShotCamera", "-o",
                               "{ws}/r"], r"cycle",
         _sublayering("s.usda", "./s.usda", "./shot/shot.usda")),
    Case("plot-truncated-sublayer", [*PLOT, "-o", "{ws}/p.png"], r"character\.usdc",
         _truncate("shot/character.usdc")),
    Case("add-sample-missing-sublayer", ["add-sample", "{ws}/s.usda", *ADD[2:], "-o",
                                         "{ws}/a.usda"], r"nothere\.usda",
         _sublayering("s.usda", "./nothere.usda", "./shot/shot.usda")),
    Case("pose-missing-sublayer", ["pose", "--stage", "{ws}/s.usda", *POSE[3:], "-o",
                                   "{ws}/p.usda"], r"nothere\.usda",
         _sublayering("s.usda", "./nothere.usda", "./shot/keyposes.usda")),
    Case("deform-truncated-character", [*DEFORM, "-o", "{ws}/d.usda"], r"character\.usdc",
         _truncate("shot/character.usdc")),
    Case("recover-camera-cycle-stage", ["recover-camera", "{ws}/corr.json", "--stage",
                                        "{ws}/s.usda", "-o", "{ws}/k.usda"], r"cycle",
         _sublayering("s.usda", "./s.usda", "./shot/keyposes.usda")),
    # --- 5. JSON readers ---------------------------------------------------------------------
    Case("pose-json-deep", [*POSE[:6], "{ws}/bad.json", *POSE[7:], "-o", "{ws}/p.usda"],
         r"bad\.json.*nested", _json_targets("[" * 100000 + "]" * 100000)),
    Case("pose-json-huge-int", [*POSE[:6], "{ws}/bad.json", *POSE[7:], "-o", "{ws}/p.usda"],
         r"bad\.json.*digits", _json_targets('{"targets": {"LeftHand": [' + "9" * 5000 +
                                             ', 1]}}')),
    Case("pose-json-nan", [*POSE[:6], "{ws}/bad.json", *POSE[7:], "-o", "{ws}/p.usda"],
         r"bad\.json.*\$\.targets\.LeftHand\[0\].*NaN",
         _json_targets('{"image": {"width": 640, "height": 480}, '
                       '"targets": {"LeftHand": [NaN, 1]}}')),
    Case("pose-json-infinity", [*POSE[:6], "{ws}/bad.json", *POSE[7:], "-o", "{ws}/p.usda"],
         r"bad\.json.*Infinity",
         _json_targets('{"targets": {"LeftHand": [-Infinity, 1]}}')),
    Case("pose-json-overflow", [*POSE[:6], "{ws}/bad.json", *POSE[7:], "-o", "{ws}/p.usda"],
         r"bad\.json.*infinity", _json_targets('{"targets": {"LeftHand": [1e999, 1]}}')),
    Case("pose-json-duplicate-key", [*POSE[:6], "{ws}/bad.json", *POSE[7:], "-o",
                                     "{ws}/p.usda"], r"bad\.json.*\$\.targets.*twice",
         _json_targets('{"image": {"width": 640, "height": 480}, "targets": '
                       '{"LeftHand": [1, 2], "LeftHand": [3, 4]}}')),
    Case("pose-json-wrong-type", [*POSE[:6], "{ws}/bad.json", *POSE[7:], "-o", "{ws}/p.usda"],
         r"bad\.json", _json_targets('{"targets": [["LeftHand", 1, 2]]}')),
    Case("pose-json-syntax", [*POSE[:6], "{ws}/bad.json", *POSE[7:], "-o", "{ws}/p.usda"],
         r"bad\.json.*line 1", _json_targets('{"targets": {')),
    Case("pose-json-not-utf8", [*POSE[:6], "{ws}/bad.json", *POSE[7:], "-o", "{ws}/p.usda"],
         r"bad\.json.*UTF-8", _json_targets(b'{"targets": "\xff\xfe"}')),
    Case("pose-json-folder", [*POSE[:6], "{ws}/shot", *POSE[7:], "-o", "{ws}/p.usda"],
         r"folder"),
    Case("pose-json-bool-pixel", [*POSE[:6], "{ws}/bad.json", *POSE[7:], "-o", "{ws}/p.usda"],
         r"bad\.json", _json_targets('{"image": {"width": 640, "height": 480}, '
                                     '"targets": {"LeftHand": [true, 1]}}')),
    Case("pose-same-joint-twice", [*POSE[:6], "{ws}/bad.json", *POSE[7:], "-o", "{ws}/p.usda"],
         r"LeftHand.*twice|same joint|conflict",
         _json_targets('{"image": {"width": 640, "height": 480}, "targets": {"LeftHand": '
                       '[400, 250], "Hips/Spine/Chest/LeftClavicle/LeftUpperArm/LeftLowerArm/'
                       'LeftHand": [100, 100]}}')),
    Case("deform-json-deep", [*DEFORM[:8], "{ws}/bad.json", *DEFORM[9:], "-o", "{ws}/d.usda"],
         r"bad\.json.*nested", _json_targets('{"pairs": ' + "[" * 50000 + "]" * 50000 + "}")),
    Case("deform-json-huge-int", [*DEFORM[:8], "{ws}/bad.json", *DEFORM[9:], "-o",
                                  "{ws}/d.usda"], r"bad\.json.*\$\.pairs\[0\]\.point.*digits",
         _json_targets('{"pairs": [{"point": ' + "1" * 5000 + ', "pixel": [1, 2]}]}')),
    Case("deform-json-nan", [*DEFORM[:8], "{ws}/bad.json", *DEFORM[9:], "-o", "{ws}/d.usda"],
         r"bad\.json.*NaN", _json_targets('{"pairs": [{"point": 1, "pixel": [NaN, 2]}]}')),
    Case("deform-json-duplicate", [*DEFORM[:8], "{ws}/bad.json", *DEFORM[9:], "-o",
                                   "{ws}/d.usda"], r"bad\.json.*twice",
         _json_targets('{"pairs": [{"point": 1, "point": 2, "pixel": [1, 2]}]}')),
    Case("deform-pixel-far-outside", [*DEFORM[:8], "{ws}/bad.json", *DEFORM[9:], "-o",
                                      "{ws}/d.usda"], r"outside|beyond|image",
         _json_targets('{"image_size": [640, 480], "pairs": [{"point": 1, '
                       '"pixel": [1e9, -1e9]}]}')),
    Case("recover-camera-json-deep", ["recover-camera", "{ws}/bad.json", "-o", "{ws}/k.usda"],
         r"bad\.json.*nested", _json_targets("{\"points\": " + "[" * 100000)),
    Case("recover-camera-json-huge-int", ["recover-camera", "{ws}/bad.json", "-o",
                                          "{ws}/k.usda"], r"bad\.json.*digits",
         _json_targets('{"image": {"width": ' + "7" * 5000 + ', "height": 10}, "points": []}')),
    Case("recover-camera-json-nan", ["recover-camera", "{ws}/bad.json", "-o", "{ws}/k.usda"],
         r"bad\.json.*\$\.points\[0\]\.world\[1\]", _json_targets(
             '{"image": {"width": 640, "height": 480}, "points": '
             '[{"world": [0, NaN, 0], "pixel": [1, 2]}]}')),
    Case("recover-camera-json-duplicate", ["recover-camera", "{ws}/bad.json", "-o",
                                           "{ws}/k.usda"], r"bad\.json.*\$\.image.*twice",
         _json_targets('{"image": {"width": 640, "width": 1280, "height": 480}, '
                       '"points": []}')),
    Case("recover-camera-json-empty", ["recover-camera", "{ws}/bad.json", "-o", "{ws}/k.usda"],
         r"bad\.json", _json_targets("")),
    # --- 6. side effects ----------------------------------------------------------------------
    Case("demo-bad-points-new-folder", ["demo", "--out", "{ws}/new", "--points", "abc"],
         r"abc"),
    Case("demo-bad-points-nested-folders", ["demo", "--out", "{ws}/a/b/c", "--points", "x1"],
         r"x1"),
    Case("demo-too-few-frames", ["demo", "--out", "{ws}/new", "--frames", "1"], r"--frames"),
    Case("demo-out-through-file", ["demo", "--out", "{ws}/targets.json/x", "--points", "small"],
         r"targets\.json"),
    Case("render-bad-camera-new-folder", [*RENDER[:2], "--camera", "/Nope", "--size", "64x48",
                                          "-o", "{ws}/newrender"], r"/Nope"),
    Case("bake-o-missing-folder", [*BAKE, "-o", "{ws}/nodir/o.usdc"], r"folder does not exist"),
    Case("bake-o-is-folder", [*BAKE, "-o", "{ws}/shot"], r"folder"),
    Case("bake-o-wrong-extension", [*BAKE, "-o", "{ws}/o.txt"], r"\.usd"),
    Case("bake-o-read-only-folder", [*BAKE, "-o", "{ws}/ro/o.usdc"], r"not writable",
         _chain(_mkdir("ro"), _chmod("ro", 0o555)), caps=False),
    Case("pose-in-place-read-only-folder", POSE, r"not writable|permission|cannot",
         _chmod("shot", 0o555), caps=False),
    Case("guides-o-read-only-file-folder", [*GUIDES, "-o", "{ws}/ro/g.usda"], r"not writable",
         _chain(_mkdir("ro"), _chmod("ro", 0o555)), caps=False),
    # --- 7. messages --------------------------------------------------------------------------
    Case("deform-corrupt-sketch", ["deform", "--stage", KP, "--camera", KEY, "--variant",
                                   "front", "--auto-silhouette", "{ws}/c.png", "--points",
                                   "{ws}/new.json", "--cells", "200", "-o", "{ws}/d.usda"],
         r"c\.png.*could not read", _truncated_copy("sketch.png", "c.png", 300)),
    Case("bake-camera-zero-focal", ["bake", "{shot}/z.usda", "--camera", "/ShotCamera", "-o",
                                    "{ws}/o.usdc", "--frames", "1"],
         r"z\.usda.*ShotCamera.*focal.*time 1",
         _shot_over("shot/z.usda", 'over "ShotCamera" {\n    float focalLength = 0\n}')),
    Case("add-sample-bad-key-view", [*ADD[:3], "/Character/Nope", *ADD[4:], "-o", "{ws}/a.usda"],
         r"shot\.usda.*Nope"),
    Case("add-sample-negative-distance-names-the-file",
         [*ADD[:6], "--distance", "-1", "--focal-length", "35", "-o", "{ws}/a.usda"],
         r"^vdusd add-sample: error: \S*/shot/shot\.usda: /Character/ViewSpace/Front: distance"),
    Case("add-sample-zero-focal-names-the-file",
         [*ADD[:6], "--distance", "3", "--focal-length", "0", "-o", "{ws}/a.usda"],
         r"^vdusd add-sample: error: \S*/shot/shot\.usda: /Character/ViewSpace/Front: focal"),
]


def _fmt(arg: str, ws: Path) -> str:
    return arg.replace("{ws}", str(ws)).replace("{shot}", str(ws / "shot"))


@pytest.mark.parametrize("case", [
    pytest.param(c, id=c.id, marks=[pytest.mark.xfail(reason=c.xfail, strict=True)]
                 if c.xfail else []) for c in CASES])
def test_hostile_input(case: Case, ws: Path) -> None:
    if case.setup is not None:
        case.setup(ws)
    before = snapshot(ws)
    try:
        proc = run_cli([_fmt(a, ws) for a in case.argv], cwd=ws, caps=case.caps)
    finally:
        for p in [ws, *ws.rglob("*")]:  # let the test clean up what setpriv cases locked
            if not p.is_symlink():
                os.chmod(p, 0o755 if p.is_dir() else 0o644)
    after = snapshot(ws)
    assert proc.returncode == case.status, proc.stderr[-3000:]
    assert_one_error_line(proc, case.argv[0], case.expect)
    assert after == before, {k: (before.get(k), after.get(k))
                             for k in set(before) | set(after) if before.get(k) != after.get(k)}


def test_corpus_covers_every_command() -> None:
    commands = {c.argv[0] for c in CASES}
    assert commands >= {"pose", "deform", "guides", "add-sample", "bake", "recover-camera",
                        "render", "plot", "demo", "inspect"}
    assert len(CASES) >= 100 - len(VALID_PATHS) - 8  # with the valid-path and signal tests


# ------------------------------------------------------------------------------------------
# path tricks that are valid must work


VALID_PATHS = [
    ("spaces-unicode-output", lambda ws: [*BAKE[:1], str(ws / "shot/shot.usda"), *BAKE[2:],
                                          "-o", str(ws / "out dir é/bäke ü.usdc")],
     "out dir é/bäke ü.usdc", _mkdir("out dir é")),
    ("dotdot-new-output", lambda ws: [*BAKE[:1], str(ws / "shot/shot.usda"), *BAKE[2:],
                                      "-o", str(ws / "shot/../new.usdc")], "new.usdc", None),
    ("stage-through-symlinked-folder", lambda ws: [*BAKE[:1], str(ws / "link/shot.usda"),
                                                   *BAKE[2:], "-o", str(ws / "o.usdc")],
     "o.usdc", _symlink("link", "shot")),
    ("unicode-stage-folder", lambda ws: ["guides", str(ws / "shöt  2/shot.usda"), "-o",
                                         str(ws / "shöt  2/g ü.usda")], "shöt  2/g ü.usda",
     lambda ws: shutil.copytree(ws / "shot", ws / "shöt  2")),
]


@pytest.mark.parametrize("name, argv, made, setup", VALID_PATHS, ids=[v[0] for v in VALID_PATHS])
def test_valid_path_tricks_work(ws: Path, name, argv, made, setup) -> None:
    if setup is not None:
        setup(ws)
    inputs = {k: v for k, v in snapshot(ws).items()}
    proc = run_cli(argv(ws), cwd=ws)
    assert proc.returncode == 0, proc.stderr
    assert (ws / made).is_file()
    after = snapshot(ws)
    assert {k: after[k] for k in inputs} == inputs  # inputs untouched
    assert not [k for k in after if ".vdusd-tmp." in k]


# ------------------------------------------------------------------------------------------
# signals, stale temporary files, concurrency


def _popen(argv: list[str], cwd: Path) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k != "PXR_PLUGINPATH_NAME"}
    env["PYTHONPATH"] = str(SRC)
    return subprocess.Popen([sys.executable, "-m", "vdusd.cli", *argv], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_temp(folder: Path, proc: subprocess.Popen, timeout: float = 120) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if any(p.name.startswith(".") for p in folder.iterdir()):
            return True
        time.sleep(0.005)
    return False


LONG_BAKE = "1:600:0.25"  # long enough to be caught writing


@pytest.mark.parametrize("sig, status", [(signal.SIGTERM, 143), (signal.SIGINT, 130)],
                         ids=["SIGTERM", "SIGINT"])
def test_signal_during_bake_removes_temporaries(ws: Path, sig, status) -> None:
    out_dir = ws / "out"
    out_dir.mkdir()
    before = snapshot(ws)
    proc = _popen([*(_fmt(a, ws) for a in BAKE), "--frames", LONG_BAKE, "-o",
                   str(out_dir / "o.usdc")], ws)
    assert _wait_for_temp(out_dir, proc), proc.communicate()[1]
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == status, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "interrupted" in lines[0] and not RAW.search(lines[0]), err
    assert snapshot(ws) == before  # no temporary, no partial output


def test_sigterm_during_render_leaves_no_folder(ws: Path) -> None:
    before = snapshot(ws)
    out = ws / "frames"
    proc = _popen([*(_fmt(a, ws) for a in RENDER[:4]), "--frames", "1:6:0.02", "--size",
                   "320x240", "-o", str(out)], ws)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None and not (
            out.is_dir() and any(p.name.startswith(".") for p in out.iterdir())):
        time.sleep(0.005)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "interrupted (SIGTERM)" in lines[0], err
    assert snapshot(ws) == before


def test_stale_temporary_of_a_killed_run_is_removed_by_the_next_run(ws: Path) -> None:
    out_dir = ws / "out"
    out_dir.mkdir()
    proc = _popen([*(_fmt(a, ws) for a in BAKE), "--frames", LONG_BAKE, "-o",
                   str(out_dir / "o.usdc")], ws)
    assert _wait_for_temp(out_dir, proc), proc.communicate()[1]
    proc.kill()
    proc.communicate(timeout=60)
    stale = [p.name for p in out_dir.iterdir()]
    assert stale and all(f"-{proc.pid}." in n and ".vdusd-tmp." in n for n in stale), stale
    ok = run_cli([*(_fmt(a, ws) for a in BAKE), "--frames", "1:3", "-o",
                  str(out_dir / "o2.usdc")], cwd=ws)
    assert ok.returncode == 0, ok.stderr
    assert sorted(p.name for p in out_dir.iterdir()) == ["o2.usdc"]
    assert "removed 1 temporary file(s) left by an interrupted vdusd run" in ok.stderr


def test_three_pose_runs_into_one_stage_lose_no_variant(ws: Path) -> None:
    """Three `pose` runs write different variants into keyposes.usda at the same time: the
    advisory lock serialises their read-modify-write, so every variant is there."""
    from pxr import Usd

    stage_file = ws / "shot" / "keyposes.usda"
    for rnd in range(2):
        names = [f"reach{rnd}{c}" for c in "abc"]
        procs = [_popen([_fmt(a, ws) for a in POSE[:8]] + [name, "--time", "1", "--quiet"], ws)
                 for name in names]
        for p in procs:
            _, err = p.communicate(timeout=300)
            assert p.returncode == 0, err
        stage = Usd.Stage.Open(str(stage_file))
        vset = stage.GetPrimAtPath("/Character/Body").GetVariantSets().GetVariantSet("vdPose")
        have = set(vset.GetVariantNames())
        assert set(names) <= have, (names, have)
        del stage


def test_two_bakes_into_one_shot_keep_both_sublayers(ws: Path) -> None:
    from pxr import Sdf

    shot = ws / "shot" / "shot.usda"
    procs = [_popen([*(_fmt(a, ws) for a in BAKE), "--frames", "1:3", "-o",
                     str(ws / f"b{i}.usdc"), "--into", str(shot), "--quiet"], ws)
             for i in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    layer = Sdf.Layer.OpenAsAnonymous(str(shot))
    subs = list(layer.subLayerPaths)
    assert {"../b0.usdc", "../b1.usdc"} <= set(subs), subs
