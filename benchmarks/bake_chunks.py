"""Chunked-bake memory benchmark: peak RSS of a bake in value clips does not grow with frames.

Builds one shot (the procedural figure at 100k points, 8 key views x 2 samples, an orbiting
camera sampled at every frame up to the longest run), then bakes it in a fresh subprocess per
frame count with ``vdusd.eval.clips.bake_chunked(..., chunk)`` and reads the subprocess's peak
resident set size (``resource.getrusage(RUSAGE_SELF).ru_maxrss`` at its end) and, on Linux, the
peak during the bake alone (VmHWM after resetting it through /proc/self/clear_refs once the
stage is open). Prints each peak and the ratio of the longest to the shortest run. Target:
ratio <= 1.3 (issue 13 b) for 240 and 2 400 frames in chunks of 48.

With --reference it also bakes the shortest run as one layer (no chunks) for comparison: its
peak grows with the frame count (every frame is held until the layer is saved).

    python benchmarks/bake_chunks.py [--points 100000] [--frames 240 2400] [--chunk 48]
                                     [--reference]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DIRECTIONS = [(0, 0, -1), (0, 0, 1), (1, 0, 0), (-1, 0, 0), (0, -1, 0), (0, 1, 0),
              (0.577, -0.577, -0.577), (-0.577, -0.577, 0.577)]

CHILD = r"""
import json, resource, sys, time
from pxr import Usd
import vdusd
from vdusd.eval.bake import bake
from vdusd.eval.clips import bake_chunked
shot, out, n, chunk = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
stage = Usd.Stage.Open(shot)
vs, cam = stage.GetPrimAtPath("/Character/ViewSpace"), stage.GetPrimAtPath("/ShotCamera")
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def hwm():
    with open("/proc/self/status") as f:
        return next(int(ln.split()[1]) for ln in f if ln.startswith("VmHWM:"))


try:  # Linux: reset the high-water mark, so the bake's own peak is measured too
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")
    reset = True
except OSError:
    reset = False
t = time.perf_counter()
frames = [float(f) for f in range(1, n + 1)]
if chunk > 0:
    res = bake_chunked(vs, cam, out, chunk, frames=frames)
    clips = len(res.clips)
else:
    bake(vs, cam, out, frames=frames)
    clips = 0
print(json.dumps({"peak_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                  "before_kib": before, "seconds": time.perf_counter() - t, "clips": clips,
                  "bake_peak_kib": hwm() if reset else None}))
"""


def build_shot(folder: Path, points: int, frames: int) -> Path:
    """The benchmark shot (as benchmarks/bake.py builds it), camera sampled at 1..`frames`."""
    import vdusd  # noqa: F401
    from vdusd.authoring.layers import KeySample, MeshData, orbit_camera, write_view_space
    from vdusd.authoring.posing.skeleton import pose_points
    from vdusd.demo.figure import build_figure, random_pose

    rng = np.random.default_rng(7)
    fig = build_figure(points)
    poses = np.stack([random_pose(fig.skeleton, rng, 0.25) for _ in range(16)])
    skinned = pose_points(fig.skeleton, fig.points, fig.joint_indices, fig.joint_weights, poses)
    look_at = (0.0, 0.95, 0.0)
    samples = [KeySample(f"p{k}_{s}", skinned[2 * k + s], d, 3.0 + 2.0 * s, 35.0,
                         look_at=look_at, key_view=f"K{k}" if s == 0 else None)
               for k, d in enumerate(DIRECTIONS) for s in range(2)]
    mesh = MeshData(fig.points, fig.face_vertex_counts, fig.face_vertex_indices,
                    write_normals=False)
    files = write_view_space(folder, samples, mesh=mesh, look_at=look_at,
                             write_camera=lambda st: orbit_camera(st, frames=(1, frames),
                                                                  look_at=look_at,
                                                                  radius=(5.0, 2.5)))
    return Path(files.shot)


def run_child(shot: Path, out: Path, frames: int, chunk: int) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env["VDUSD_MAX_MEMORY"] = "0"  # measure, do not refuse
    proc = subprocess.run([sys.executable, "-c", CHILD, str(shot), str(out), str(frames),
                           str(chunk)], capture_output=True, text=True, env=env, check=False)
    if proc.returncode != 0:
        raise SystemExit(proc.stderr[-3000:])
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--frames", type=int, nargs="+", default=[240, 2400])
    ap.add_argument("--chunk", type=int, default=48)
    ap.add_argument("--reference", action="store_true",
                    help="also bake the shortest run as one layer (no chunks)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="vdusd-bench-chunks-"))
    try:
        t = time.perf_counter()
        (tmp / "shot").mkdir()
        shot = build_shot(tmp / "shot", args.points, max(args.frames))
        print(f"vdusd chunked-bake memory benchmark: {args.points} points, 16 poses, chunks of "
              f"{args.chunk} frames, .usdc clips (shot built in {time.perf_counter() - t:.1f} s)")
        peaks, during = [], []
        for n in args.frames:
            out = tmp / f"bake{n}" / "bake.usda"
            out.parent.mkdir()
            r = run_child(shot, out, n, args.chunk)
            size = sum(p.stat().st_size for p in out.parent.rglob("*") if p.is_file())
            peaks.append(r["peak_kib"])
            during.append(r["bake_peak_kib"])
            own = (f", during the bake {r['bake_peak_kib'] / 1024:.1f} MiB"
                   if r["bake_peak_kib"] else "")
            print(f"  {n:6d} frames: peak RSS {r['peak_kib'] / 1024:8.1f} MiB (after opening the "
                  f"stage {r['before_kib'] / 1024:.1f} MiB{own}), {r['clips']} clips, "
                  f"{size / 2**20:.0f} MiB on disk, {r['seconds']:.1f} s")
            shutil.rmtree(out.parent)
        ratio = peaks[-1] / peaks[0]
        print(f"peak RSS ratio {max(args.frames)} / {min(args.frames)} frames: {ratio:.3f} "
              f"(target <= 1.3)")
        if all(during):
            print(f"peak RSS during the bake, ratio {max(args.frames)} / {min(args.frames)} "
                  f"frames: {during[-1] / during[0]:.3f}")
        if args.reference:
            n = min(args.frames)
            out = tmp / "single.usdc"
            r = run_child(shot, out, n, 0)
            own = (f" (during the bake {r['bake_peak_kib'] / 1024:.1f} MiB)"
                   if r["bake_peak_kib"] else "")
            print(f"  reference, one layer of {n} frames: peak RSS {r['peak_kib'] / 1024:.1f} "
                  f"MiB{own}, {r['seconds']:.1f} s")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
