"""Bakes on Dask (issue 13 d): `vdusd bake --workers N` / `--scheduler ADDR` write the clip set a
serial `--chunk` bake writes, byte for byte; a worker that dies mid-chunk gets the chunk run
again; a chunk that fails for good leaves no output; an unreachable scheduler is one line, exit
2, within the timeout; the default install never imports Dask. The serial bake (one process,
one plan) is the ground truth; every output is reopened from its files."""

from __future__ import annotations

import functools
import json
import os
import sys
import time
from contextlib import ExitStack
from pathlib import Path

import numpy as np
import pytest
from conftest import axis_samples, box_mesh, run_fresh
from pxr import Sdf, Usd

from vdusd.authoring.layers import orbit_camera, write_view_space
from vdusd.cli import main
from vdusd.errors import VdError
from vdusd.eval.bake import bake

MESH = "/Character/Body"
FRAMES = 24
CHUNK = 8


@pytest.fixture(scope="module")
def shot(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 24-frame shot of the six-axis box view space (normals authored)."""
    folder = tmp_path_factory.mktemp("dask") / "shot"
    folder.mkdir()
    mesh = box_mesh()
    write_view_space(folder, axis_samples(mesh), mesh=mesh,
                     write_camera=lambda st: orbit_camera(st, frames=(1, FRAMES),
                                                          look_at=(0, 0, 0)))
    return folder / "shot.usda"


@pytest.fixture(scope="module")
def serial(shot: Path) -> Path:
    """The serial chunked bake (`vdusd bake --chunk 8`): the bytes every Dask bake must give."""
    out = shot.parent.parent / "serial" / "bake.usda"
    out.parent.mkdir()
    assert main(["bake", str(shot), "--camera", "/ShotCamera", "-o", str(out), "--chunk",
                 str(CHUNK), "-q"]) == 0
    return out


@pytest.fixture(scope="module")
def client():
    """The local cluster `--workers 2` starts (2 worker processes), its worker deaths allowed
    once per task."""
    pytest.importorskip("distributed")
    from vdusd.eval.distributed import connect

    with ExitStack() as stack:
        c, count = connect(stack, workers=2, retries=1)
        assert count == 2 and len(c.nthreads()) == 2
        yield c


def _files(root: Path) -> dict[str, bytes]:
    """Every file of the clip set at `root` (root, topology, manifest, clips), by name."""
    names = [root, root.with_name(f"{root.stem}.topology.usda"),
             root.with_name(f"{root.stem}.manifest.usda"),
             *sorted(root.with_name(f"{root.stem}.clips").iterdir())]
    return {p.name: p.read_bytes() for p in names}


def _record(root: Path) -> dict:
    return dict(Sdf.Layer.OpenAsAnonymous(str(root)).customLayerData["vdusd"])


def assert_same_set(got: Path, want: Path, workers: int) -> None:
    """`got` holds byte for byte the files of `want` but the root, whose provenance differs only
    in workers and engine."""
    a, b = _files(got), _files(want)
    assert sorted(a) == sorted(b)
    assert len([n for n in a if n.endswith(".usdc")]) == -(-FRAMES // CHUNK)
    for name in a:
        if name != got.name:
            assert a[name] == b[name], name
    ra, rb = _record(got), _record(want)
    assert ra.pop("workers") == workers and rb.pop("workers") == 1
    assert ra.pop("engine") == "dask" and "engine" not in rb
    assert ra == rb


def _composed(shot: Path, root: Path) -> dict[str, list]:
    """points, extent and normals of the mesh at every frame, the bake composed over the shot."""
    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.subLayerPaths = [str(root), str(shot)]
    stage = Usd.Stage.Open(layer)
    prim = stage.GetPrimAtPath(MESH)
    return {name: [np.asarray(prim.GetAttribute(name).Get(float(f)))
                   for f in range(1, FRAMES + 1)] for name in ("points", "extent", "normals")}


def test_dask_bake_is_bitwise_the_serial_bake(shot: Path, serial: Path, client,
                                              tmp_path: Path,
                                              capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "dask" / "bake.usda"
    out.parent.mkdir()
    assert main(["bake", str(shot), "--camera", "/ShotCamera", "-o", str(out), "--chunk",
                 str(CHUNK), "--scheduler", client.scheduler.address, "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] == FRAMES and summary["chunk"] == CHUNK
    assert_same_set(out, serial, workers=2)
    # and the composed values equal an unchunked serial bake, bit for bit, at every frame
    whole = tmp_path / "whole.usdc"
    stage = Usd.Stage.Open(str(shot))
    bake(stage.GetPrimAtPath("/Character/ViewSpace"), stage.GetPrimAtPath("/ShotCamera"), whole)
    got, want = _composed(shot, out), _composed(shot, whole)
    for name in want:
        for g, w in zip(got[name], want[name], strict=True):
            assert g.dtype == w.dtype and np.array_equal(g, w), name


def _die_once(task, marker: str):
    """Kill the worker process (no exception, no cleanup) the first time chunk 2 runs."""
    from vdusd.eval.clips import run_chunk

    if task.index == 1 and not os.path.exists(marker):
        Path(marker).write_text(str(os.getpid()))
        os._exit(3)
    return run_chunk(task)


def _always_fail(task):
    raise RuntimeError(f"disk full while writing chunk {task.index + 1}")


def test_worker_death_is_retried(shot: Path, serial: Path, client, tmp_path: Path) -> None:
    import cloudpickle

    from vdusd.eval.distributed import bake_distributed

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    client.wait_for_workers(2, timeout=60)
    marker = tmp_path / "died"
    out = tmp_path / "retried" / "bake.usda"
    out.parent.mkdir()
    res = bake_distributed(shot, "/Character/ViewSpace", "/ShotCamera", out, chunk=CHUNK,
                           client=client, runner=functools.partial(_die_once,
                                                                   marker=str(marker)))
    assert marker.exists() and int(marker.read_text()) != os.getpid()  # a worker died
    assert len(res.clips) == 3 and res.path == out
    assert_same_set(out, serial, workers=2)


def test_failed_chunk_leaves_no_output(shot: Path, client, tmp_path: Path) -> None:
    import cloudpickle

    from vdusd.eval.distributed import bake_distributed

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    folder = tmp_path / "out"
    folder.mkdir()
    out = folder / "bake.usda"
    out.write_text("#usda 1.0\n# an earlier bake\n")
    with pytest.raises(VdError, match=r"chunk \d/3 \(frames .*\) failed on the Dask cluster "
                                      r"after 1 retries: RuntimeError: disk full") as err:
        bake_distributed(shot, "/Character/ViewSpace", "/ShotCamera", out, chunk=CHUNK,
                         client=client, runner=_always_fail, retries=1)
    assert "\n" not in str(err.value) and str(out) in str(err.value)
    assert out.read_text() == "#usda 1.0\n# an earlier bake\n"
    assert [p.name for p in folder.iterdir()] == ["bake.usda"]  # no clips, no temporary folder


def test_unreachable_scheduler_is_one_line(shot: Path, tmp_path: Path,
                                           capsys: pytest.CaptureFixture) -> None:
    pytest.importorskip("distributed")
    out = tmp_path / "bake.usda"
    t = time.perf_counter()
    status = main(["bake", str(shot), "--camera", "/ShotCamera", "-o", str(out), "--scheduler",
                   "tcp://127.0.0.1:9", "--connect-timeout", "1.5", "-q"])
    elapsed = time.perf_counter() - t
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1, err
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1:9 within 1.5 s" in err[0]
    assert elapsed < 1.5 + 8.0  # the timeout plus planning the bake on a loaded machine
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == []


@pytest.mark.parametrize("args, message", [
    (["--workers", "0"], "--workers 0 must be at least 1 worker process"),
    (["--workers", "2", "--chunk", "0"], "--chunk 0 must be at least 1 frame"),
    (["--scheduler", "tcp://127.0.0.1:9", "--connect-timeout", "0"],
     "--connect-timeout 0.0 must be a positive number of seconds"),
])
def test_bad_distributed_arguments(shot: Path, tmp_path: Path, capsys: pytest.CaptureFixture,
                                   args: list[str], message: str) -> None:
    pytest.importorskip("distributed")
    before = shot.read_bytes()
    out = tmp_path / "bake.usda"
    assert main(["bake", str(shot), "--camera", "/ShotCamera", "-o", str(out), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not out.exists() and shot.read_bytes() == before


def test_default_install_does_not_import_dask(shot: Path, tmp_path: Path) -> None:
    out = tmp_path / "plain.usdc"
    code = ("import sys\nfrom vdusd.cli import main\n"
            f"status = main(['bake', {str(shot)!r}, '--camera', '/ShotCamera', '-o', "
            f"{str(out)!r}, '-q'])\n"
            "print(status, 'dask' in sys.modules, 'distributed' in sys.modules, flush=True)\n"
            # without Dask installed, --workers says how to install it
            "sys.modules['distributed'] = None\n"
            f"print(main(['bake', {str(shot)!r}, '--camera', '/ShotCamera', '-o', "
            f"{str(tmp_path / 'd.usda')!r}, '--workers', '2', '-q']))\n")
    proc = run_fresh(code)
    assert proc.stdout.split() == ["0", "False", "False", "2"], proc.stderr
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and 'pip install "vdusd[dask]"' in err[0], proc.stderr
    assert out.exists() and not (tmp_path / "d.usda").exists()
