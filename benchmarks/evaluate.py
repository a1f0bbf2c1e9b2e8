"""Evaluator speed: 100k points, 8 key views × 2 distance samples, a 240-frame orbit + dolly.

Prints, measured side by side in this run:
  * weights alone (Evaluator.weights_only, one call per frame), frames/s;
  * weights + blend (Evaluator.evaluate, one call per frame; into a reused `out` array and into
    a fresh array each frame), frames/s;
  * batched weights (Evaluator.evaluate_many over all frames) + per-frame blend, frames/s —
    the bake's path;
  * the floor: a bare float32 np.tensordot of 4 contiguous poses per frame (no selection, no
    gather), and each figure's time per frame ÷ the floor's.

Usage: python benchmarks/evaluate.py [--frames 240] [--points 100000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from vdusd.eval.blend import Evaluator
from vdusd.eval.data import BlendSettings, ViewSpaceData


def build(points: int, seed: int = 0) -> ViewSpaceData:
    """8 key directions (the six axes and two diagonals), samples at distances 3 and 6."""
    rng = np.random.default_rng(seed)
    dirs = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1],
                     [1, 1, 1], [-1, 1, -1]], dtype=np.float64)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    k = dirs.shape[0]
    sample_key = np.repeat(np.arange(k), 2)
    s = sample_key.size
    base = rng.normal(size=(points, 3)).astype(np.float32)
    poses = base[None] + 0.1 * rng.normal(size=(s, points, 3)).astype(np.float32)
    return ViewSpaceData(
        directions=dirs,
        look_ats=np.zeros((k, 3)),
        sample_key=sample_key,
        sample_distance=np.tile([3.0, 6.0], k),
        sample_focal=np.full(s, 50.0),
        sample_time=np.zeros(s),
        sample_pose=np.arange(s),
        poses=poses,
        key_names=tuple(f"key{i}" for i in range(k)),
        reference_look_at=np.zeros(3),
        settings=BlendSettings(selection="radial", metric="geodesic", max_key_views=4),
    )


def camera_path(frames: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An orbit rising over the character while dollying in from 7 to 2.5 units."""
    u = np.linspace(0.0, 1.0, frames)
    az, el = 2.0 * np.pi * u, 0.6 * np.sin(np.pi * u)
    pos_dir = np.stack([np.cos(el) * np.cos(az), np.sin(el), np.cos(el) * np.sin(az)], axis=1)
    dist = 7.0 - 4.5 * u
    centers = pos_dir * dist[:, None]
    return centers, -pos_dir, np.full(frames, 50.0)


def best_time(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=240)
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()

    data = build(args.points)
    ev = Evaluator(data)
    centers, dirs, focals = camera_path(args.frames)
    n = args.frames

    def weights_alone():
        for i in range(n):
            ev.weights_only(centers[i], dirs[i], focals[i])

    def weights_and_blend():
        for i in range(n):
            ev.evaluate(centers[i], dirs[i], focals[i])

    out = np.empty((args.points, 3), dtype=np.float32)

    def weights_and_blend_out():
        for i in range(n):
            ev.evaluate(centers[i], dirs[i], focals[i], out=out)

    def batched():
        w = ev.evaluate_many(centers, dirs, focals)
        for i in range(n):
            ev.blend(w[i], out=out)

    w4 = np.full(4, 0.25, dtype=np.float32)
    four = np.ascontiguousarray(data.poses[:4])

    def floor():
        for _ in range(n):
            np.tensordot(w4, four, 1)

    weights_alone()  # warm up
    w = ev.evaluate_many(centers, dirs, focals)
    nz = (w > 0).sum(axis=1)
    keys = ev.weights_many(centers, dirs, focals).key_weights
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"cpus {os.cpu_count()}, load average {load:.2f}, "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}")
    print(f"view space: {data.num_key_views} key views x 2 samples, {args.points} points, "
          f"{n} frames; per frame: {np.mean((keys > 0).sum(axis=1)):.2f} key views, "
          f"{nz.mean():.2f} poses blended (max {nz.max()})")

    t_floor = best_time(floor, args.repeat) / n
    rows = [
        ("weights alone (weights_only)", best_time(weights_alone, args.repeat) / n),
        ("weights + blend (evaluate, out=)", best_time(weights_and_blend_out, args.repeat) / n),
        ("weights + blend (evaluate, new array)", best_time(weights_and_blend, args.repeat) / n),
        ("evaluate_many + blend (bake path)", best_time(batched, args.repeat) / n),
        ("evaluate_many alone", best_time(lambda: ev.evaluate_many(centers, dirs, focals),
                                          args.repeat) / n),
        ("floor: bare tensordot of 4 poses", t_floor),
    ]
    print(f"{'':38s} {'ms/frame':>9s} {'frames/s':>10s} {'÷ floor':>8s}")
    for name, t in rows:
        print(f"{name:38s} {t * 1e3:9.3f} {1.0 / t:10.0f} {t / t_floor:8.2f}")


if __name__ == "__main__":
    main()
