"""Deformation benchmark (issue 5, item 7): lattice build, DFFD solve, silhouette matching.

A 50k-point figure (vdusd.demo.figure), a lattice of a few thousand tetrahedra, and a
sketch made from a known smooth deformation of the figure (the head swells, the belly bulges,
the left arm thickens), drawn as a filled silhouette through a key camera and written/read as
a PNG. Algorithm 3.2 then runs with 200 input points proposed along the silhouette (5 rounds).

Printed, all measured in this process:
  * lattice build time (voxelise, Kuhn split, point location, bone association, weights);
  * time per DFFD solve of the 200-point system: ours (auto = sparse normal equations of the
    active block; the SVD and LSMR variants too) against the dense baselines on the same
    system (numpy.linalg.lstsq and the explicit numpy.linalg.pinv of the full 200 × V matrix),
    with ratios baseline / ours; and the same for 3000 input points; one BLAS thread for all;
  * the distance between the mesh silhouette and the sketched outline (px; mean, 95th
    percentile, max), before and after, without and with the radial decay, and the time of one
    full round (silhouette, proposals, back-projection, solve, apply).

    python benchmarks/deform.py [--points 50000] [--cells 3000] [--pairs 200] [--rounds 5]
                                [--damping 0.05] [--radius 0.1] [--repeat 5]
"""

# ruff: noqa: E402  (BLAS thread count must be set before numpy is imported)
from __future__ import annotations

import os

# one BLAS thread for every solver, so that the comparison is like for like on a shared machine
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

import vdusd  # noqa: F401  (registers the schema before any USD work)
from vdusd.authoring.deform.dffd import solve_dffd
from vdusd.authoring.deform.lattice import lattice_for_mesh
from vdusd.authoring.deform.silhouette import (
    mesh_silhouette,
    outline_distance,
    propose_pairs,
    sketch_outline,
)
from vdusd.authoring.deform.view_deform import PointPairs, view_dependent_deform
from vdusd.camera.matrix import compose, look_at_matrix
from vdusd.demo.figure import build_figure
from vdusd.preview.images import write_image

IMAGE = (960, 720)


def best(fn, repeat: int) -> tuple[float, object]:
    """(fastest wall time in seconds, last result) of `repeat` calls."""
    times, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def camera() -> np.ndarray:
    K = np.array([[1100.0, 0, IMAGE[0] / 2], [0, 1100.0, IMAGE[1] / 2], [0, 0, 1]])
    C = np.array([1.2, 1.3, 3.6])
    R = look_at_matrix(C, np.array([0.0, 0.95, 0.0]))
    return compose(K, R, -R @ C)


def known_deformation(p: np.ndarray) -> np.ndarray:
    """A smooth displacement (units of the figure, ~1.8 tall)."""
    head = np.exp(-((p[:, 1] - 1.62) / 0.12) ** 2)
    belly = np.exp(-((p[:, 1] - 1.0) / 0.15) ** 2 - (p[:, 0] / 0.25) ** 2) * (p[:, 2] > 0)
    arm = np.exp(-((p[:, 0] - 0.35) / 0.12) ** 2) * (p[:, 1] > 1.0)
    d = np.zeros_like(p)
    d[:, 0] = 0.05 * head * np.sign(p[:, 0]) + 0.03 * arm
    d[:, 1] = 0.03 * head
    d[:, 2] = 0.07 * belly
    return d


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=50_000)
    ap.add_argument("--cells", type=int, default=3000)
    ap.add_argument("--pairs", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--damping", type=float, default=0.05)
    ap.add_argument("--radius", type=float, default=0.1)
    args = ap.parse_args()

    fig = build_figure(args.points)
    pts = fig.points.astype(np.float64)
    tri = fig.triangles
    print(f"mesh: {len(pts)} points, {len(tri)} triangles; image {IMAGE[0]}x{IMAGE[1]}")

    t_build, L = best(lambda: lattice_for_mesh(pts, tri, fig.skeleton,
                                               target_cells=args.cells), max(1, args.repeat // 2))
    print(f"lattice build: {t_build * 1e3:8.1f} ms  ({L.num_cells} cells, {L.num_vertices} "
          f"vertices, {len(L.joints)} bones)")

    P = camera()
    target = pts + known_deformation(pts)
    with tempfile.TemporaryDirectory() as tmp:
        png = Path(tmp) / "sketch.png"
        mask = mesh_silhouette(target, tri, P, IMAGE).mask
        write_image(png, np.where(mask, 0, 255).astype(np.uint8))
        outline, _ = sketch_outline(png)

    # ---- DFFD solve timing on the first round's system
    ms = mesh_silhouette(pts, tri, P, IMAGE)
    pairs = propose_pairs(ms, outline, max_pairs=args.pairs)
    from vdusd.camera.rays import nearest_point_on_ray

    def system(pp: PointPairs):
        tgt = nearest_point_on_ray(P, pp.pixels, pts[pp.indices])
        return L.barycentric_matrix(pp.indices), tgt - pts[pp.indices]

    B, dq = system(pairs)
    Bd = B.toarray()
    print(f"\nDFFD solve, {B.shape[0]} input points x {B.shape[1]} lattice vertices "
          f"(best of {args.repeat}):")
    t_np, x_np = best(lambda: np.linalg.lstsq(Bd, dq, rcond=None)[0], args.repeat)
    t_pinv, x_pinv = best(lambda: np.linalg.pinv(Bd) @ dq, args.repeat)
    rows = [("numpy.linalg.lstsq (dense, full B) [baseline]", t_np, x_np),
            ("numpy.linalg.pinv  (dense, full B) [baseline]", t_pinv, x_pinv)]
    for method in ("auto", "svd", "normal", "lsmr"):
        t, sol = best(lambda m=method: solve_dffd(B, dq, method=m), args.repeat)
        rows.append((f"vdusd solve_dffd method={method}", t, sol.delta_s))
    for name, t, x in rows:
        dev = np.abs(x - x_np).max()
        print(f"  {name:48s} {t * 1e3:8.2f} ms   lstsq/this {t_np / t:6.1f}x   "
              f"|x - x_lstsq| {dev:.1e}")

    # ---- a larger system: many input points (dense silhouette correspondences)
    rng = np.random.default_rng(0)
    many = rng.choice(len(pts), size=min(3000, len(pts)), replace=False)
    Bm = L.barycentric_matrix(many)
    dqm = known_deformation(pts[many])
    Bmd = Bm.toarray()
    reps = max(1, args.repeat // 2)
    t_np2, x_np2 = best(lambda: np.linalg.lstsq(Bmd, dqm, rcond=None)[0], reps)
    print(f"\nDFFD solve, {Bm.shape[0]} input points x {Bm.shape[1]} lattice vertices "
          f"(best of {reps}):")
    print(f"  {'numpy.linalg.lstsq (dense, full B) [baseline]':48s} {t_np2 * 1e3:8.2f} ms")
    for method in ("auto", "normal", "lsmr"):
        t, sol = best(lambda m=method: solve_dffd(Bm, dqm, method=m), reps)
        res_ours = np.linalg.norm(Bm @ sol.delta_s - dqm)
        res_np = np.linalg.norm(Bm @ x_np2 - dqm)
        print(f"  {'vdusd solve_dffd method=' + method:48s} {t * 1e3:8.2f} ms   "
              f"lstsq/this {t_np2 / t:6.1f}x   residual {res_ours:.2e} (lstsq {res_np:.2e})")

    # ---- Algorithm 3.2 with proposals from the sketch
    from scipy.spatial import cKDTree

    def outline_stats(q: np.ndarray) -> tuple[float, float, float]:
        """(symmetric mean, 95th percentile, max) mesh-silhouette -> outline distance, px."""
        o = mesh_silhouette(q, tri, P, IMAGE).outline
        d = cKDTree(outline.points).query(o.points)[0]
        return outline_distance(o, outline), float(np.percentile(d, 95)), float(d.max())

    before = outline_stats(pts)
    gt_before = np.linalg.norm(pts - target, axis=1).mean()
    print(f"\nAlgorithm 3.2, {args.rounds} rounds of up to {args.pairs} proposed input points, "
          f"damping {args.damping}; silhouette-to-outline distance in px (mean / p95 / max), "
          "mean 3D distance to the true deformed mesh:")
    print(f"  {'before':28s} {before[0]:6.2f} / {before[1]:5.2f} / {before[2]:5.2f} px   "
          f"{gt_before * 1e3:5.1f} mm")
    for radius in (None, args.radius):
        q = pts.copy()
        round_times = []
        for _ in range(args.rounds):
            t = time.perf_counter()
            ms_q = mesh_silhouette(q, tri, P, IMAGE)
            pp = propose_pairs(ms_q, outline, max_pairs=args.pairs)
            q = view_dependent_deform(q, L, P, pp, damping=args.damping, radius=radius).points
            round_times.append(time.perf_counter() - t)
        after = outline_stats(q)
        gt_after = np.linalg.norm(q - target, axis=1).mean()
        label = "after" + ("" if radius is None else f", radial decay r_max {radius:g}")
        print(f"  {label:28s} {after[0]:6.2f} / {after[1]:5.2f} / {after[2]:5.2f} px   "
              f"{gt_after * 1e3:5.1f} mm   before/after (mean) {before[0] / after[0]:4.1f}x   "
              f"{np.median(round_times) * 1e3:.0f} ms per round")
    print("  (a silhouette constrains the mesh only across the view: depth stays as it was)")


if __name__ == "__main__":
    main()
