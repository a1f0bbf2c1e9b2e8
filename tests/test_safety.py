"""The safety machinery of issue 12 below the commands: the output guard, run cleanup and locks
(vdusd.output_guard), strict stage opening (vdusd.stage_io), the JSON reader
(vdusd.json_input), --frames parsing, the memory budget (vdusd.budget) and the economy SVD of
camera recovery. Property tests (hypothesis, fixed budget) for the JSON readers and --frames:
nothing but VdError ever escapes."""

from __future__ import annotations

import itertools
import json
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pxr import Sdf, Usd

from vdusd import budget, output_guard
from vdusd.errors import VdError
from vdusd.eval.camera_sampling import MAX_FRAMES, parse_frames
from vdusd.json_input import load_json, loads_json, path_str
from vdusd.output_guard import OutputGuard
from vdusd.stage_io import open_layer_for_update, open_stage

PROPS = settings(max_examples=200, deadline=None,
                 suppress_health_check=[HealthCheck.function_scoped_fixture,
                                        HealthCheck.too_slow])


def _layer(path: Path, body: str = "", subs: tuple[str, ...] = ()) -> Path:
    meta = f"(\n    subLayers = [{', '.join(f'@{s}@' for s in subs)}]\n)\n" if subs else ""
    path.write_text(f"#usda 1.0\n{meta}{body}\n")
    return path


@pytest.fixture
def stack(tmp_path: Path) -> Path:
    """shot.usda -> (anim.usda, char.usda); char.usda references prop.usda; a value clip."""
    _layer(tmp_path / "prop.usda", 'def Xform "Prop"\n{\n}')
    _layer(tmp_path / "clip.usda", 'over "Char"\n{\n    float v.timeSamples = { 1: 1 }\n}')
    _layer(tmp_path / "char.usda", 'def Xform "Char" (\n  references = @./prop.usda@</Prop>\n'
           '  clips = {\n   dictionary default = {\n    asset[] assetPaths = [@./clip.usda@]\n'
           '    string primPath = "/Char"\n    double2[] active = [(1, 0)]\n'
           '    double2[] times = [(1, 1)]\n   }\n  }\n) {}')
    _layer(tmp_path / "anim.usda", 'over "Char"\n{\n}')
    _layer(tmp_path / "shot.usda", "", ("./anim.usda", "./char.usda"))
    return tmp_path


# ------------------------------------------------------------------------------------------
# the output guard


def test_guard_knows_every_layer_the_stage_uses(stack: Path) -> None:
    stage = Usd.Stage.Open(str(stack / "shot.usda"))
    guard = OutputGuard.for_stage(stage)
    names = {Path(p).name for p in guard.inputs}
    assert names == {"shot.usda", "anim.usda", "char.usda", "prop.usda", "clip.usda"}
    for name in sorted(names):
        with pytest.raises(VdError, match="refusing to overwrite an input"):
            guard.check(stack / name)
    assert guard.check(stack / "new.usda") == stack / "new.usda"


def test_guard_compares_file_identity_not_spelling(stack: Path, tmp_path: Path) -> None:
    guard = OutputGuard.for_stage(Usd.Stage.Open(str(stack / "shot.usda")))
    os.symlink(stack, tmp_path / "linked")
    os.symlink(stack / "anim.usda", tmp_path / "alias.usda")
    os.link(stack / "prop.usda", tmp_path / "hard.usda")
    sub = tmp_path / "sub"
    sub.mkdir()
    for spelling in (sub / ".." / "char.usda", tmp_path / "linked" / "char.usda",
                     tmp_path / "alias.usda", tmp_path / "hard.usda"):
        with pytest.raises(VdError, match=r"char\.usda|anim\.usda|prop\.usda"):
            guard.check(spelling)


def test_output_checked_before_the_input_is_known_is_refused_when_it_is(stack: Path) -> None:
    guard = OutputGuard()
    guard.check(stack / "anim.usda")  # no inputs yet
    with pytest.raises(VdError, match=r"anim\.usda.*a layer of the input stage"):
        guard.add_stage(Usd.Stage.Open(str(stack / "shot.usda")))


def test_atomic_write_keeps_the_old_file_on_failure_and_leaves_no_temporary(tmp_path) -> None:
    out = tmp_path / "out.txt"
    out.write_text("old")
    guard = OutputGuard()
    with pytest.raises(RuntimeError), guard.atomic(out) as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(".out.txt.vdusd-tmp.")
        assert f"-{os.getpid()}." in tmp.name and tmp.suffix == ".txt"
        tmp.write_text("partial")
        raise RuntimeError("writer failed")
    assert out.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]
    with guard.atomic(out) as tmp:
        tmp.write_text("new")
    assert out.read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_a_symlinked_output_is_replaced_not_written_through(tmp_path: Path) -> None:
    target = tmp_path / "elsewhere.txt"
    target.write_text("keep")
    link = tmp_path / "out.txt"
    os.symlink(target, link)
    with OutputGuard().atomic(link) as tmp:
        tmp.write_text("new")
    assert target.read_text() == "keep" and not link.is_symlink() and link.read_text() == "new"


def test_export_reads_back_and_an_own_output_may_be_rewritten(tmp_path: Path) -> None:
    guard = OutputGuard()
    layer = Sdf.Layer.CreateAnonymous(".usda")
    Sdf.CreatePrimInLayer(layer, "/A")
    out = guard.export(layer, tmp_path / "a.usda")
    stage = Usd.Stage.Open(str(out))
    assert stage.GetPrimAtPath("/A")
    guard.add_stage(stage)  # the guard wrote it: not an input of this run
    guard.export(layer, out)


def test_failed_run_removes_what_it_created_and_keeps_what_existed(tmp_path: Path) -> None:
    (tmp_path / "old.txt").write_text("old")
    run = output_guard.begin_run()
    try:
        folder = output_guard.make_folders(tmp_path / "a" / "b")
        with output_guard.atomic_output(folder / "new.txt") as tmp:
            tmp.write_text("x")
        with output_guard.atomic_output(tmp_path / "old.txt") as tmp:
            tmp.write_text("replaced")
    finally:
        output_guard.end_run(run, ok=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.txt"]
    assert (tmp_path / "old.txt").read_text() == "replaced"  # replaced atomically, not lost


def test_stale_temporaries_of_dead_processes_are_swept(tmp_path: Path) -> None:
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    pid = int(dead.stdout)
    host = output_guard._HOST
    stale = output_guard.temp_path(tmp_path / "bake.usdc").name.replace(
        f"-{os.getpid()}.", f"-{pid}.")
    frame = output_guard.temp_path(tmp_path / "frame.0001.png").name.replace(
        f"-{os.getpid()}.", f"-{pid}.")
    assert stale.startswith(f".bake.usdc.vdusd-tmp.{host}-{pid}.") and stale.endswith(".usdc")
    mine = output_guard.temp_path(tmp_path / "x.usdc").name
    other_host = f".y.usdc.vdusd-tmp.{'0' if host[0] != '0' else '1'}{host[1:]}-{pid}.0a1b.usdc"
    other = ".hidden-user-file"
    for name in (stale, frame, mine, other_host, other):
        (tmp_path / name).write_text("")
    removed = output_guard.sweep_stale(tmp_path, force=True)
    assert sorted(p.name for p in removed) == sorted([stale, frame])
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([mine, other_host, other])


def test_update_lock_serialises_read_modify_write(tmp_path: Path) -> None:
    counter = tmp_path / "n.txt"
    counter.write_text("0")

    def bump() -> None:
        guard = OutputGuard()
        guard.add_file(counter)
        with output_guard.update_lock(counter, guard):
            n = int(counter.read_text())
            time.sleep(0.01)
            with guard.atomic(counter) as tmp:
                tmp.write_text(str(n + 1))

    threads = [threading.Thread(target=bump) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert counter.read_text() == "8"


def test_lock_waits_then_times_out_with_one_line(tmp_path: Path) -> None:
    f = tmp_path / "shot.usda"
    f.write_text("#usda 1.0\n")
    holder = subprocess.Popen([sys.executable, "-c", (
        "import fcntl, sys, time; fd = open(sys.argv[1]); fcntl.flock(fd, fcntl.LOCK_EX); "
        "print('locked', flush=True); time.sleep(30)"), str(f)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        t0 = time.monotonic()
        with pytest.raises(VdError, match=r"shot\.usda.*lock held"), \
                output_guard.update_lock(f, timeout=0.3):
            pass
        assert time.monotonic() - t0 < 5
    finally:
        holder.kill()
        holder.wait()


# ------------------------------------------------------------------------------------------
# strict stage opening


@pytest.mark.parametrize("make, pattern", [
    (lambda d: _layer(d / "s.usda", "", ("./missing.usda",)), r"s\.usda.*missing\.usda"),
    (lambda d: _layer(d / "s.usda", "", ("./s.usda",)), r"cycle"),
    (lambda d: (_layer(d / "b.usda", "", ("./s.usda",)), _layer(d / "s.usda", "", ("./b.usda",)))
     [1], r"cycle"),
    (lambda d: (_layer(d / "bad.usda", 'def "A" {{{'), _layer(d / "s.usda", "", ("./bad.usda",)))
     [1], r"bad\.usda"),
    (lambda d: _layer(d / "s.usda", 'def "A" (references = @./gone.usda@</A>) {}'),
     r"gone\.usda"),
    (lambda d: _layer(d / "s.usda", 'def "A" (payload = @./gone.usda@</A>) {}'), r"gone\.usda"),
    (lambda d: d, r"is a folder"),
    (lambda d: d / "nothing.usda", r"no such file"),
    (lambda d: ((d / "e.usda").write_text(""), d / "e.usda")[1], r"e\.usda.*not a valid usda"),
])
def test_broken_stages_are_one_error_naming_the_layer(tmp_path, capfd, make, pattern) -> None:
    path = make(tmp_path)
    with pytest.raises(VdError, match=pattern) as info:
        open_stage(path)
    msg = str(info.value)
    assert "\n" not in msg and "anon:" not in msg and "Error in" not in msg
    assert capfd.readouterr().err == ""  # no raw USD diagnostic


def test_validate_may_open_a_broken_stage(tmp_path: Path) -> None:
    stage = open_stage(_layer(tmp_path / "s.usda", "", ("./missing.usda",)), strict=False)
    assert stage.GetCompositionErrors()


def test_into_layer_is_checked_before_any_work(tmp_path: Path) -> None:
    _layer(tmp_path / "b.usda", 'def "A" {}')
    shot = _layer(tmp_path / "shot.usda", "", ("./b.usda",))
    with pytest.raises(VdError, match="--into names the output"):
        open_layer_for_update(shot, output=shot)
    with pytest.raises(VdError, match="refusing to overwrite an input"):
        open_layer_for_update(shot, output=tmp_path / "b.usda")
    (tmp_path / "c.usda").write_text("#usda 1.0\n(\n")
    with pytest.raises(VdError, match=r"c\.usda"):
        open_layer_for_update(tmp_path / "c.usda", output=tmp_path / "o.usdc")


# ------------------------------------------------------------------------------------------
# the JSON reader


@pytest.mark.parametrize("text, pattern", [
    ("[" * 5000 + "]" * 5000, r"nested"),
    ('{"a": [' + "1" * 5000 + "]}", r"\$\.a\[0\]: an integer of 5000 digits"),
    ('{"a": {"b": NaN}}', r"\$\.a\.b: NaN"),
    ('[Infinity]', r"\$\[0\]: Infinity"),
    ('{"x y": -Infinity}', r'\$\["x y"\]: -Infinity'),
    ('{"a": 1e400}', r"\$\.a: the number 1e400 overflows"),
    ('{"p": [{"k": 1, "k": 2}]}', r'\$\.p\[0\]: key "k" is given twice'),
    ('{"a": ', r"not valid JSON: .*line 1"),
    ("", r"not valid JSON"),
])
def test_json_failures_name_file_and_path(text, pattern) -> None:
    with pytest.raises(VdError, match=pattern) as info:
        loads_json(text, file="in.json")
    assert str(info.value).startswith("in.json: ")


def test_json_files(tmp_path: Path) -> None:
    f = tmp_path / "a.json"
    f.write_bytes(b"\xef\xbb\xbf" + json.dumps({"a": [1, 2.5, None, True, "x"]}).encode())
    assert load_json(f) == {"a": [1, 2.5, None, True, "x"]}
    (tmp_path / "bad.json").write_bytes(b'{"a": "\xff"}')
    with pytest.raises(VdError, match="UTF-8"):
        load_json(tmp_path / "bad.json")
    with pytest.raises(VdError, match="folder"):
        load_json(tmp_path)
    with pytest.raises(VdError, match="gone"):
        load_json(tmp_path / "none.json", missing="gone")


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**30, 10**30)
    | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=8),
    lambda children: st.lists(children, max_size=4)
    | st.dictionaries(st.text(max_size=5), children, max_size=4), max_leaves=20)


@PROPS
@given(json_values)
def test_valid_json_round_trips(value) -> None:
    assert loads_json(json.dumps(value), file="v.json") == value


@PROPS
@given(st.text(alphabet=st.sampled_from(list('{}[],:"0123456789.eE-+ \nabcfnrtuluNIaIy\\')),
               max_size=60))
def test_any_text_gives_a_value_or_one_vderror(text) -> None:
    try:
        loads_json(text, file="t.json")
    except VdError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("t.json: ")


def _mutations():
    """JSON documents near the shapes the readers expect, with hostile leaves."""
    hostile = st.sampled_from(["NaN", "Infinity", "-Infinity", "1e999", "9" * 400, "true",
                               "null", '"x"', "[]", "{}", "-1", "0", "1.5", "1e9", "-1e9"])
    num = st.floats(-2000, 2000, allow_nan=False).map(repr) | hostile
    pix = st.tuples(num, num).map(lambda t: f"[{t[0]}, {t[1]}]") | hostile
    joint = st.sampled_from(['"LeftHand"', '"Neck/Head"', '"Hips"', '"Nope"', "3", "null"])
    pose = st.lists(st.tuples(joint, pix), max_size=3).map(
        lambda kv: '{"image": {"width": 640, "height": 480}, "targets": {'
        + ", ".join(f"{k if k.startswith(chr(34)) else chr(34) + k + chr(34)}: {v}"
                    for k, v in kv) + "}}")
    pair = st.tuples(num, pix).map(lambda t: f'{{"point": {t[0]}, "pixel": {t[1]}}}')
    points = st.tuples(st.lists(pair, max_size=3), st.sampled_from(["[640, 480]", "[0, 1]",
                                                                    "null", "7"])).map(
        lambda t: f'{{"image_size": {t[1]}, "pairs": [{", ".join(t[0])}]}}')
    world = st.tuples(num, num, num).map(lambda t: f"[{t[0]}, {t[1]}, {t[2]}]") | hostile
    corr_pt = st.tuples(world, pix).map(lambda t: f'{{"world": {t[0]}, "pixel": {t[1]}}}')
    corr = st.tuples(st.lists(corr_pt, max_size=8), num, num).map(
        lambda t: f'{{"image": {{"width": {t[1]}, "height": {t[2]}}}, '
        f'"points": [{", ".join(t[0])}]}}')
    return pose, points, corr


POSE_DOCS, POINT_DOCS, CORR_DOCS = _mutations()


@PROPS
@given(st.one_of(POSE_DOCS, st.text(max_size=40)))
def test_pose_targets_reader_raises_only_vderror(tmp_path, doc) -> None:
    from vdusd.authoring.posing.targets import read_targets_file

    f = tmp_path / "t.json"
    f.write_text(doc)
    try:
        targets = read_targets_file(str(f)).targets
    except VdError:
        return
    assert all(len(v) == 2 and all(math.isfinite(c) for c in v) for v in targets.values())


@PROPS
@given(st.one_of(POINT_DOCS, st.text(max_size=40)))
def test_points_file_reader_raises_only_vderror(tmp_path, doc) -> None:
    from vdusd.authoring.deform.view_deform import read_points_file

    f = tmp_path / "p.json"
    f.write_text(doc)
    try:
        pairs = read_points_file(f)
    except VdError:
        return
    assert np.isfinite(pairs.pixels).all()


@PROPS
@given(st.one_of(CORR_DOCS, st.text(max_size=40)))
def test_correspondence_reader_raises_only_vderror(tmp_path, doc) -> None:
    from vdusd.authoring.camera_recovery.correspondences import load_correspondences

    f = tmp_path / "c.json"
    f.write_text(doc)
    try:
        corr = load_correspondences(f)
    except VdError:
        return
    assert np.isfinite(corr.points3d).all() and np.isfinite(corr.pixels).all()


def test_path_str() -> None:
    assert path_str(()) == "$"
    assert path_str(("joints", 3, "pixel")) == "$.joints[3].pixel"
    assert path_str(("a b", 0)) == '$["a b"][0]'


# ------------------------------------------------------------------------------------------
# --frames


@PROPS
@given(st.one_of(
    st.text(max_size=30),
    st.lists(st.one_of(st.floats(), st.integers(-10**6, 10**6).map(float)), min_size=1,
             max_size=4).map(lambda v: ":".join(repr(x) for x in v)),
    st.lists(st.sampled_from(["nan", "inf", "-inf", "", " ", "1e308", "-1e308", "1e-300", "0",
                              "1", "2", "0.5", "1e6", "-3"]), min_size=1, max_size=4)
    .map(":".join)))
def test_parse_frames_gives_finite_increasing_frames_or_vderror(text) -> None:
    try:
        frames = parse_frames(text)
    except VdError as exc:
        assert "\n" not in str(exc)
        return
    assert 1 <= len(frames) <= MAX_FRAMES
    assert all(math.isfinite(f) for f in frames)
    assert all(b > a for a, b in itertools.pairwise(frames))


def test_parse_frames_values() -> None:
    assert parse_frames("1:5") == [1.0, 2.0, 3.0, 4.0, 5.0]
    assert parse_frames("1:6:2") == [1.0, 3.0, 5.0]
    assert parse_frames(" 7 ") == [7.0]
    for bad in ("", "nan", "inf", "1:inf", "1:1e300:1e-300", "2:1", "1:2:0", "1:2:3:4", "x"):
        with pytest.raises(VdError):
            parse_frames(bad)


# ------------------------------------------------------------------------------------------
# the memory budget and the economy SVD


def test_budget_sizes_and_refusals(monkeypatch) -> None:
    assert budget.parse_size("4G") == 4 << 30 and budget.parse_size("512m") == 512 << 20
    assert budget.parse_size("2.5GiB") == int(2.5 * (1 << 30)) and budget.parse_size("1e3") == 1000
    assert budget.parse_size("1GB") == 10**9 and budget.parse_size("none") is None
    for bad in ("", "lots", "-1G", "1X", "nan"):
        with pytest.raises(VdError):
            budget.parse_size(bad)
    monkeypatch.delenv("VDUSD_MAX_MEMORY", raising=False)
    assert budget.limit() == budget.DEFAULT_BUDGET
    monkeypatch.setenv("VDUSD_MAX_MEMORY", "1M")
    with pytest.raises(VdError, match=r"a bake of 100 frame\(s\) x 1000 point\(s\) needs about "
                       r"1.53 MiB, more than the memory budget 1 MiB"):
        budget.check_bake(100, 1000)
    budget.set_limit(None)
    try:
        assert budget.check_bake(10**6, 10**6) == 16 * 10**12
    finally:
        budget.reset()


def test_dlt_of_100k_points_needs_little_memory_and_is_exact() -> None:
    """The economy SVD of the (2n, 12) DLT matrix: a full-matrices SVD would need U of
    (2n)² doubles, 320 GB at n = 100 000."""
    import tracemalloc

    from vdusd.authoring.camera_recovery.estimate import dlt
    from vdusd.camera.matrix import compose, look_at_matrix, project, relative_difference

    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, size=(100_000, 3))
    C = np.array([0.5, 0.3, 6.0])
    R = look_at_matrix(C, [0.0, 0.0, 0.0])
    P = compose(np.array([[900.0, 0, 640], [0, 900.0, 360], [0, 0, 1]]), R, -R @ C)
    x = project(P, X)
    t0 = time.perf_counter()
    tracemalloc.start()
    try:
        est = dlt(X, x)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert time.perf_counter() - t0 < 10.0  # about 0.1 s on an idle machine
    assert peak < 96 * (1 << 20), peak  # A itself is 19 MB
    assert relative_difference(est, P) < 1e-8


def _peak_rss_kib(argv: list[str], cwd: Path) -> tuple[int, str, int]:
    """(exit status, stderr, peak RSS in KiB) of `vdusd argv` in a fresh process, measured by
    an intermediate process so earlier children of this one do not count."""
    code = ("import resource, subprocess, sys\n"
            "r = subprocess.run(sys.argv[1:], capture_output=True, text=True)\n"
            "sys.stderr.write(r.stderr)\n"
            "print(r.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n")
    env = {k: v for k, v in os.environ.items() if k != "PXR_PLUGINPATH_NAME"}
    env["PYTHONPATH"] = str(REPO)
    proc = subprocess.run([sys.executable, "-c", code, sys.executable, "-m", "vdusd.cli", *argv],
                          capture_output=True, text=True, cwd=cwd, env=env, timeout=300,
                          check=False)
    status, rss = proc.stdout.split()
    return int(status), proc.stderr, int(rss)


@pytest.fixture(scope="module")
def small_shot(tmp_path_factory) -> Path:
    from vdusd.demo.shot import build_demo

    folder = tmp_path_factory.mktemp("budget") / "shot"
    build_demo(folder, resolution="small", frames=(1, 6), preview=False)
    (folder / "points.json").write_text(json.dumps(
        {"image_size": [640, 480], "pairs": [{"point": 1, "pixel": [300.0, 200.0]}]}))
    rng = np.random.default_rng(1)
    pts = [{"world": rng.uniform(-1, 1, 3).tolist(), "pixel": rng.uniform(0, 600, 2).tolist()}
           for _ in range(2000)]
    (folder / "corr.json").write_text(json.dumps({"image": {"width": 640, "height": 640},
                                                  "points": pts}))
    return folder


MEMORY_CASES = {
    "bake": ["bake", "shot.usda", "--camera", "/ShotCamera", "--frames", "1:120:0.001",
             "-o", "o.usdc", "--max-memory", "1M"],  # within 4G it would chunk by itself
    "render": ["render", "shot.usda", "--camera", "/ShotCamera", "--frames", "1",
               "--size", "16384x16384", "-o", "r"],
    "plot": ["plot", "shot.usda", "--size", "100x100", "--dpi", "1000", "-o", "p.png"],
    "deform": ["deform", "--stage", "keyposes.usda", "--camera", "/Character/ViewSpace/Front",
               "--variant", "front", "--points", "points.json", "--cells", "100000000",
               "-o", "d.usda"],
    "recover-camera": ["recover-camera", "corr.json", "-o", "k.usda", "--max-memory", "1M"],
}


def test_refused_runs_stay_small(small_shot: Path) -> None:
    """Each command whose estimate exceeds the budget is refused before it allocates: its peak
    RSS stays within 150 MiB of a run that only opens the stage (the unbounded runs reached
    gigabytes)."""
    status, err, baseline = _peak_rss_kib(["inspect", "shot.usda"], small_shot)
    assert status == 0, err
    for name, argv in MEMORY_CASES.items():
        status, err, rss = _peak_rss_kib(argv, small_shot)
        assert status == 2 and "memory budget" in err and len(err.strip().splitlines()) == 1, \
            (name, err)
        assert rss < baseline + 150 * 1024, (name, rss, baseline)
