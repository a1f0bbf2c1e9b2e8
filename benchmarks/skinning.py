"""Benchmark: figure build, FK and linear blend skinning against UsdSkel in the same run.

vdusd's skinning is UsdSkel's (``skeleton.PointSkinner`` for arrays, a SkinningQuery on a
private stage; ``skeleton.skin_mesh`` on the character's stage); "ours" measures its wrapping
(skinning transforms, numpy <-> Vt) against a bare ``SkinningQuery.ComputeSkinnedPoints``
call. The numpy FK is the IK's.

Run: /tmp/vdenv/bin/python benchmarks/skinning.py [--points 100000] [--repeat 20]
Prints best-of-N times (the machine is shared; the minimum is the least noisy statistic) and
ratios (ours / baseline; < 1 means faster than the baseline).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from pxr import Usd, UsdSkel, Vt

import vdusd  # noqa: F401
from vdusd.authoring.posing import skeleton as sk
from vdusd.demo import figure as fg


def _best_time(fn, repeat: int) -> float:
    fn()  # warm up
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.min(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=20)
    args = ap.parse_args()

    t_build = _best_time(lambda: fg.build_figure(), 5)
    fig = fg.build_figure(args.points)
    s = fig.skeleton
    n = len(fig.points)
    print(f"build_figure('default'): {t_build * 1e3:.1f} ms")

    pose = fg.random_pose(s, np.random.default_rng(0), 0.4)

    # FK: ours vs UsdSkel.ConcatJointTransforms
    topo = UsdSkel.Topology(list(s.joints))
    vt_local = Vt.Matrix4dArray.FromNumpy(pose)
    t_fk = _best_time(lambda: s.world_transforms(pose), args.repeat * 10)
    t_fk_usd = _best_time(lambda: UsdSkel.ConcatJointTransforms(topo, vt_local),
                            args.repeat * 10)
    print(f"FK {s.num_joints} joints: ours {t_fk * 1e6:.1f} us, UsdSkel "
          f"{t_fk_usd * 1e6:.1f} us, ratio {t_fk / t_fk_usd:.2f}")

    batch = np.stack([fg.random_pose(s, np.random.default_rng(i), 0.4) for i in range(1000)])
    vt_batch = [Vt.Matrix4dArray.FromNumpy(b) for b in batch]
    t_fkb = _best_time(lambda: s.world_transforms(batch), 5)
    t_fkb_usd = _best_time(lambda: [UsdSkel.ConcatJointTransforms(topo, b) for b in vt_batch],
                             5)
    print(f"FK 1000 poses batched: ours {t_fkb * 1e3:.2f} ms, UsdSkel (loop) "
          f"{t_fkb_usd * 1e3:.2f} ms, ratio {t_fkb / t_fkb_usd:.2f}")

    # LBS: ours (prepared deformer) vs UsdSkel SkinningQuery.ComputeSkinnedPoints
    stage = Usd.Stage.CreateInMemory()
    mesh_path, skel_path = fg.write_figure(stage, fig)
    sk.write_skel_animation(stage, "/Character/Anim", s, pose, 1.0, bind_to=skel_path)
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(stage.GetPrimAtPath("/Character")), Usd.PrimDefaultPredicate)
    skel_q = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath(skel_path)))
    skin_q = cache.GetSkinningQuery(stage.GetPrimAtPath(mesh_path))
    xf = skel_q.ComputeSkinningTransforms(1.0)
    rest_vt = Vt.Vec3fArray.FromNumpy(fig.points)

    def usd_lbs() -> None:
        p = Vt.Vec3fArray(rest_vt)
        skin_q.ComputeSkinnedPoints(xf, p, 1.0)

    skinner = sk.PointSkinner(s, fig.points, fig.joint_indices, fig.joint_weights)
    skin = s.skinning_transforms(pose)
    t_ours = _best_time(lambda: skinner.skin(pose), args.repeat)
    t_full = _best_time(
        lambda: sk.pose_points(s, fig.points, fig.joint_indices, fig.joint_weights, pose),
        args.repeat)
    t_mesh = _best_time(lambda: sk.skin_mesh(stage, mesh_path, pose, points=fig.points),
                        args.repeat)
    t_usd = _best_time(usd_lbs, args.repeat)
    p = Vt.Vec3fArray(rest_vt)
    skin_q.ComputeSkinnedPoints(xf, p, 1.0)
    err = float(np.abs(skinner.skin(pose) - np.array(p)).max())
    xf_err = float(np.abs(skin - np.array(xf)).max())
    print(f"LBS {n} points x 4 influences: ours (PointSkinner, prepared) {t_ours * 1e3:.2f} ms "
          f"(with setup {t_full * 1e3:.2f} ms; skin_mesh on the stage {t_mesh * 1e3:.2f} ms), "
          f"UsdSkel {t_usd * 1e3:.2f} ms, ratio {t_ours / t_usd:.2f}, max |diff| {err:.2e} "
          f"(skinning transforms {xf_err:.1e})")

if __name__ == "__main__":
    main()
