"""Bake benchmark: 100k points, 8 key views x 2 samples, 240 frames, .usdc output.

Prints, measured side by side in this process:
  (a) evaluation alone (weights + blend) in frames per second;
  (b) total bake time / the raw floor: writing the same 240 point arrays with Sdf into a .usdc;
  (c) total bake time / UsdSkel.BakeSkinning of a skinned mesh of the same size, same frames.
  (d) ``--as blendshapes`` against the points bake: bake time ratio and layer size ratio.
Targets: (a) >= 1000 frames/s, (b) <= 1.25, (c) <= 1.0, (d) time <= 0.2, size <= 0.05.

With --normals the mesh authors vertex normals (and every pose variant carries its own): the
bake then writes a normals array per frame too (the key poses' normals blended), and the floor
writes the same number of arrays.

    python benchmarks/bake.py [--points 100000] [--frames 240] [--repeat 3] [--normals]
"""

from __future__ import annotations

import argparse
import atexit
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

import vdusd  # noqa: F401  (registers the schema before any USD work)
from vdusd.authoring.layers import KeySample, MeshData, orbit_camera, write_view_space
from vdusd.authoring.posing.skeleton import pose_points, write_skel_animation
from vdusd.demo.figure import build_figure, random_pose
from vdusd.eval.bake import bake
from vdusd.eval.blend import Evaluator
from vdusd.eval.camera_sampling import sample_camera
from vdusd.eval.query import ViewSpaceQuery

DIRECTIONS = [(0, 0, -1), (0, 0, 1), (1, 0, 0), (-1, 0, 0), (0, -1, 0), (0, 1, 0),
              (0.577, -0.577, -0.577), (-0.577, -0.577, 0.577)]


def interleaved_best(fns: list, repeat: int, outputs: list | None = None) -> list[float]:
    """Best time of each function over `repeat` rounds, run in turn (a, b, c, a, b, c, ...),
    each after os.sync() and after deleting its previous output (untimed: freeing a 300 MB
    file on ext4 costs 0.1-0.2 s that neither side should be charged), so no run pays for
    another's dirty pages or deleted blocks."""
    best = [float("inf")] * len(fns)
    for _ in range(repeat):
        for k, fn in enumerate(fns):
            if outputs and outputs[k] is not None:
                outputs[k].unlink(missing_ok=True)
            os.sync()
            t = time.perf_counter()
            fn()
            best[k] = min(best[k], time.perf_counter() - t)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--frames", type=int, default=240)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--normals", action="store_true",
                    help="author vertex normals on the mesh and its pose variants")
    args = ap.parse_args()
    rng = np.random.default_rng(7)
    fig = build_figure(args.points)
    n = len(fig.points)
    poses = np.stack([random_pose(fig.skeleton, rng, 0.25) for _ in range(16)])
    skinned = pose_points(fig.skeleton, fig.points, fig.joint_indices, fig.joint_weights, poses)
    look_at = (0.0, 0.95, 0.0)
    samples = [KeySample(f"p{k}_{s}", skinned[2 * k + s], d, 3.0 + 2.0 * s, 35.0, look_at=look_at,
                         key_view=f"K{k}" if s == 0 else None)
               for k, d in enumerate(DIRECTIONS) for s in range(2)]
    tmp = Path(tempfile.mkdtemp(prefix="vdusd-bench-"))
    atexit.register(shutil.rmtree, tmp, True)
    mesh = MeshData(fig.points, fig.face_vertex_counts, fig.face_vertex_indices,
                    write_normals=args.normals)
    f0, f1 = 1, args.frames
    (tmp / "shot").mkdir()
    files = write_view_space(tmp / "shot", samples, mesh=mesh, look_at=look_at,
                             write_camera=lambda st: orbit_camera(st, frames=(f0, f1),
                                                                  look_at=look_at,
                                                                  radius=(5.0, 2.5)))
    stage = Usd.Stage.Open(str(files.shot))
    vs = stage.GetPrimAtPath("/Character/ViewSpace")
    cam = sample_camera(stage.GetPrimAtPath("/ShotCamera"), vs, range(f0, f1 + 1))
    evaluator = Evaluator(ViewSpaceQuery(vs).data)
    out = np.empty((args.frames, evaluator.num_points, 3), dtype=np.float32)

    def evaluate_all() -> None:
        w = evaluator.weights_many(cam.centers, cam.directions, cam.equivalent_focals,
                                   cam.sampling_times).pose_weights
        for s in range(0, args.frames, 32):
            evaluator.blend_many(w[s:s + 32], out=out[s:s + 32])

    (t_eval,) = interleaved_best([evaluate_all], args.repeat)
    arrays = list(out)

    def floor() -> None:
        layer = Sdf.Layer.CreateNew(str(tmp / "floor.usdc"))
        spec = Sdf.CreatePrimInLayer(layer, "/Character/Body")
        attr = Sdf.AttributeSpec(spec, "points", Sdf.ValueTypeNames.Point3fArray)
        nattr = Sdf.AttributeSpec(spec, "normals", Sdf.ValueTypeNames.Normal3fArray) \
            if args.normals else None
        for i, a in enumerate(arrays):
            layer.SetTimeSample(attr.path, float(f0 + i), Vt.Vec3fArray.FromNumpy(a))
            if nattr is not None:
                layer.SetTimeSample(nattr.path, float(f0 + i), Vt.Vec3fArray.FromNumpy(a))
        layer.Save()

    def our_bake() -> None:
        bake(stage, "/Character/ViewSpace", "/ShotCamera", tmp / "bake.usdc")

    def bs_bake() -> None:
        bake(stage, "/Character/ViewSpace", "/ShotCamera", tmp / "bake_bs.usdc",
             mode="blendshapes")

    # UsdSkel: the same mesh skinned by a 240-frame SkelAnimation, baked by BakeSkinning
    skel_stage_path = tmp / "skel.usda"

    def skel_bake() -> None:
        layer = Sdf.Layer.FindOrOpen(str(skel_stage_path))
        layer.Reload(force=True)
        st = Usd.Stage.Open(layer)
        UsdSkel.BakeSkinning(UsdSkel.Root(st.GetPrimAtPath("/Character")), Gf.Interval(f0, f1))
        st.GetRootLayer().Export(str(tmp / "skel_baked.usdc"))

    from vdusd.authoring.posing.skeleton import define_skinned_mesh

    st = Usd.Stage.CreateNew(str(skel_stage_path))
    define_skinned_mesh(st, "/Character", "Body", fig.points, fig.face_vertex_counts,
                        fig.face_vertex_indices, fig.skeleton, fig.joint_indices,
                        fig.joint_weights, None)
    anim_poses = np.stack([random_pose(fig.skeleton, rng, 0.25) for _ in range(args.frames)])
    write_skel_animation(st, "/Character/Anim", fig.skeleton, anim_poses,
                         [float(f) for f in range(f0, f1 + 1)], bind_to="/Character/Skel")
    st.SetStartTimeCode(f0)
    st.SetEndTimeCode(f1)
    st.GetRootLayer().Save()
    del st

    t_floor, t_bake, t_skel, t_bs = interleaved_best(
        [floor, our_bake, skel_bake, bs_bake], args.repeat,
        [tmp / "floor.usdc", tmp / "bake.usdc", tmp / "skel_baked.usdc", tmp / "bake_bs.usdc"])
    baked = Sdf.Layer.FindOrOpen(str(tmp / "bake.usdc"))
    assert baked.GetNumTimeSamplesForPath("/Character/Body.points") == args.frames
    bs_layer = Sdf.Layer.FindOrOpen(str(tmp / "bake_bs.usdc"))
    weights_path = "/Character/VdBlendSkeleton/VdBlendWeights.blendShapeWeights"
    assert bs_layer.GetNumTimeSamplesForPath(weights_path) == args.frames
    shapes = len(bs_layer.GetPrimAtPath("/Character/Body").nameChildren)
    size_pts = (tmp / "bake.usdc").stat().st_size
    size_bs = (tmp / "bake_bs.usdc").stat().st_size
    print(f"vdusd bake benchmark: {n} points, {len(samples)} samples in {len(DIRECTIONS)} key "
          f"views, {args.frames} frames, .usdc (best of {args.repeat})"
          + (", with vertex normals" if args.normals else ""))
    print(f"(a) evaluation alone          {args.frames / t_eval:10.0f} frames/s   "
          f"(target >= 1000)")
    print(f"(b) bake / raw Sdf write floor {t_bake / t_floor:9.2f}            "
          f"(bake {t_bake:.3f} s, floor {t_floor:.3f} s; target <= 1.25)")
    print(f"(c) bake / UsdSkel.BakeSkinning {t_bake / t_skel:8.2f}            "
          f"(BakeSkinning {t_skel:.3f} s; target <= 1.0)")
    print(f"(d) --as blendshapes / points: time {t_bs / t_bake:.3f} (bake {t_bs:.3f} s; target "
          f"<= 0.2), layer size {size_bs / size_pts:.4f} ({size_bs / 1e6:.1f} MB vs "
          f"{size_pts / 1e6:.1f} MB; target <= 0.05; {shapes} BlendShape prims)")
    _ = UsdGeom


if __name__ == "__main__":
    main()
