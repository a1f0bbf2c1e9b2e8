"""Dask bake benchmark (issue 13 d): the 100k-point demo baked serially and on Dask workers.

The demo (normals authored on the mesh and in every pose variant, blended and renormalised per
frame) is baked along its camera into a value-clip set of two chunks:

  serial      `vdusd bake --chunk C` (C = half the frames): one process, chunk after chunk;
  workers 1   `vdusd bake --workers 1`: the same chunks on a local cluster of one worker — the
              price of Dask alone (cluster start-up, shipping tasks, each worker opening the
              stage and planning its chunk again);
  workers 2   `vdusd bake --workers 2`: the speed-up on this machine's two cores.

All three run as CLI subprocesses (wall time, best of --repeat, interleaved) and must write the
same clip files byte for byte. Then, on a cluster started once (what `--scheduler` on a running
cluster costs), the library call `bake_distributed(client=...)` is timed against the serial
chunked write in the same process, and Dask's task stream splits its wall time into the
workers' compute and the scheduling overhead (planning in the client, submitting, waiting,
checking and committing the clip set). Target: speed-up >= 1.6 at 2 workers.

The machine is shared: the load average is printed before and after; numbers taken while other
processes use the cores say little about the speed-up.

    python benchmarks/bake_dask.py [--points 100000] [--frames 240] [--repeat 2]
"""

from __future__ import annotations

import argparse
import atexit
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import vdusd  # registers the schema before any USD work
from vdusd.demo.shot import build_demo

ROOT = Path(vdusd.__file__).resolve().parents[1]


def cli(*args: str) -> float:
    """Wall seconds of one `vdusd` command in a subprocess (it must succeed)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "vdusd.cli", *args], env=env, check=True,
                   capture_output=True)
    return time.perf_counter() - t


def timed_chunk(task) -> tuple[float, float]:
    """Run one chunk in a worker: (wall, CPU) seconds it took there."""
    from vdusd.eval.clips import run_chunk

    t, c = time.perf_counter(), time.process_time()
    run_chunk(task)
    return time.perf_counter() - t, time.process_time() - c


def clip_files(root: Path) -> dict[str, bytes]:
    """The clip layers of the set at `root`, by name."""
    return {p.name: p.read_bytes() for p in sorted(root.with_name(f"{root.stem}.clips").iterdir())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--frames", type=int, default=240)
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    load0 = os.getloadavg()
    tmp = Path(tempfile.mkdtemp(prefix="vdusd-bench-dask-"))
    atexit.register(shutil.rmtree, tmp, True)
    demo = tmp / "demo"
    res = build_demo(demo, resolution=args.points, frames=(1, args.frames), preview=False)
    (demo / "bake.usdc").unlink()
    shot = str(demo / "keyposes.usda")  # the shot without its bake layer
    chunk = -(-args.frames // 2)
    outs = {k: tmp / k / "bake.usda" for k in ("serial", "w1", "w2")}
    for o in outs.values():
        o.parent.mkdir()
    base = ["bake", shot, "--camera", "/ShotCamera", "--chunk", str(chunk), "-q"]
    runs = {"serial": [], "w1": ["--workers", "1"], "w2": ["--workers", "2"]}
    best = dict.fromkeys(runs, float("inf"))
    for _ in range(args.repeat):
        for k, extra in runs.items():
            os.sync()
            best[k] = min(best[k], cli(*base, "-o", str(outs[k]), *extra))
    want = clip_files(outs["serial"])
    same = all(clip_files(outs[k]) == want for k in ("w1", "w2"))

    # a cluster started once: the library call, and where its time goes
    import distributed
    from pxr import Usd

    from vdusd.eval.bake import plan_bake
    from vdusd.eval.clips import write_chunked
    from vdusd.eval.distributed import bake_distributed

    t = time.perf_counter()
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address=None, silence_logs=40)
    client = distributed.Client(cluster)
    t_start = time.perf_counter() - t
    stage = Usd.Stage.Open(shot)
    vs, cam = stage.GetPrimAtPath("/Character/ViewSpace"), stage.GetPrimAtPath("/ShotCamera")
    lib_serial = lib_dask = float("inf")
    busy: dict[str, float] = {}
    for r in range(args.repeat + 1):  # the first round warms the workers (imports, stage)
        out_s, out_d = tmp / f"ls{r}" / "bake.usda", tmp / f"ld{r}" / "bake.usda"
        out_s.parent.mkdir()
        out_d.parent.mkdir()
        os.sync()
        t = time.perf_counter()
        write_chunked(plan_bake(vs, cam, out_s, budget=False), chunk)
        ts = time.perf_counter() - t
        os.sync()
        with distributed.get_task_stream(client) as stream:
            t = time.perf_counter()
            bake_distributed(shot, "/Character/ViewSpace", "/ShotCamera", out_d, chunk=chunk,
                             client=client)
            td = time.perf_counter() - t
        if r == 0:
            continue
        lib_serial = min(lib_serial, ts)
        if td < lib_dask:
            lib_dask = td
            busy = {}
            for task in stream.data:
                for ss in task["startstops"]:
                    if ss["action"] == "compute":
                        busy[task["worker"]] = busy.get(task["worker"], 0.0) + \
                            ss["stop"] - ss["start"]
    # the two chunks at once, each timed in its worker: wall against CPU shows whether the
    # cores were free (wall ~ CPU) or shared with other processes (wall >> CPU)
    from vdusd.eval.clips import prepare_chunks

    job = prepare_chunks(shot, "/Character/ViewSpace", "/ShotCamera", tmp / "probe.usda", chunk)
    at_once = client.gather(client.map(timed_chunk, job.tasks, pure=False))
    alone = [client.submit(timed_chunk, t, pure=False).result() for t in job.tasks]
    job.discard()
    client.close()
    cluster.close()
    load1 = os.getloadavg()
    worst = max(busy.values()) if busy else float("nan")

    print(f"vdusd bake on Dask: demo of {res.points} points with normals, {args.frames} frames, "
          f"2 chunks of {chunk}, .usdc clips (best of {args.repeat})")
    print(f"  load average before {load0[0]:.2f}, after {load1[0]:.2f} (2 cores; other "
          "processes on them distort every figure below)")
    print("  CLI, end to end (interpreter start-up included):")
    print(f"    serial --chunk {chunk:<4d}   {best['serial']:7.2f} s")
    print(f"    --workers 1          {best['w1']:7.2f} s   Dask overhead vs serial "
          f"{best['w1'] - best['serial']:+.2f} s")
    print(f"    --workers 2          {best['w2']:7.2f} s   speed-up "
          f"{best['serial'] / best['w2']:.2f}   (target >= 1.6)")
    print(f"    clip files byte-identical to the serial bake: {same}")
    print("  library, on a cluster started once (as with --scheduler):")
    print(f"    cluster start-up {t_start:.2f} s (paid by every --workers run)")
    print(f"    serial write_chunked {lib_serial:7.2f} s;  bake_distributed {lib_dask:7.2f} s;  "
          f"speed-up {lib_serial / lib_dask:.2f}")
    print(f"    workers' compute {', '.join(f'{v:.2f}' for v in busy.values())} s; "
          f"scheduling overhead (wall - busiest worker) {lib_dask - worst:.2f} s")
    print("    per chunk in its worker, wall / CPU s: alone " + ", ".join(
        f"{w:.2f} / {c:.2f}" for w, c in alone) + ";  both at once " + ", ".join(
        f"{w:.2f} / {c:.2f}" for w, c in at_once))
    if not same:
        raise SystemExit("the Dask bakes differ from the serial bake")


if __name__ == "__main__":
    main()
