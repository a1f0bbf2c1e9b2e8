"""ViewSpaceQuery benchmark: read a view space of 32 poses x 100k points into numpy.

Compares, in the same process, ViewSpaceQuery (variant specs read straight with Sdf) with the
naive way (switch the vdPose selection on a session layer and read the composed points once per
pose) and with the floor of reading the same 32 arrays from a plain crate layer with Sdf.

    python benchmarks/query.py [--points 100000] [--poses 32] [--repeat 3]
"""

from __future__ import annotations

import argparse
import atexit
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom, Vt

import vdusd  # noqa: F401  (registers the schema before any USD work)
from vdusd.authoring.layers import KeySample, MeshData, write_view_space
from vdusd.eval.query import ViewSpaceQuery


def best(fn, repeat: int) -> float:
    out = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return min(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--poses", type=int, default=32)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    rng = np.random.default_rng(1)
    n, p = args.points, args.poses
    base = rng.normal(size=(n, 3)).astype(np.float32)
    tris = rng.integers(0, n, size=(n, 3))
    mesh = MeshData(base, np.full(n, 3), tris.reshape(-1), write_normals=False)
    golden = np.pi * (3 - np.sqrt(5))
    samples = []
    for i in range(p):
        z = 1 - 2 * (i + 0.5) / p
        r = np.sqrt(1 - z * z)
        d = (r * np.cos(golden * i), z, r * np.sin(golden * i))
        samples.append(KeySample(f"pose{i}", base + np.float32(0.01 * i), d, 4.0,
                                 key_view=f"K{i}"))
    tmp = Path(tempfile.mkdtemp(prefix="vdusd-query-"))
    atexit.register(shutil.rmtree, tmp, True)
    files = write_view_space(tmp, samples, mesh=mesh)
    stage = Usd.Stage.Open(str(files.shot))
    vs = stage.GetPrimAtPath("/Character/ViewSpace")

    def ours() -> np.ndarray:
        return ViewSpaceQuery(vs).data.poses

    def naive() -> np.ndarray:
        mesh_prim = stage.GetPrimAtPath("/Character/Body")
        vset = mesh_prim.GetVariantSets().GetVariantSet("vdPose")
        out = np.empty((p, n, 3), dtype=np.float32)
        with Usd.EditContext(stage, stage.GetSessionLayer()):
            for i in range(p):
                vset.SetVariantSelection(f"pose{i}")
                out[i] = np.asarray(UsdGeom.Mesh(mesh_prim).GetPointsAttr().Get())
            vset.ClearVariantSelection()
        return out

    plain = Sdf.Layer.CreateNew(str(tmp / "plain.usdc"))
    for i in range(p):
        spec = Sdf.CreatePrimInLayer(plain, f"/P{i}")
        a = Sdf.AttributeSpec(spec, "points", Sdf.ValueTypeNames.Point3fArray)
        a.default = Vt.Vec3fArray.FromNumpy(samples[i].points)
    plain.Save()

    def floor() -> np.ndarray:
        layer = Sdf.Layer.OpenAsAnonymous(str(tmp / "plain.usdc"))
        out = np.empty((p, n, 3), dtype=np.float32)
        for i in range(p):
            out[i] = np.asarray(layer.GetAttributeAtPath(f"/P{i}.points").default)
        return out

    a, b = ours(), naive()
    assert np.array_equal(a[[list(ViewSpaceQuery(vs).data.pose_names).index(f"pose{i}")
                             for i in range(p)]], b)
    t_ours, t_naive, t_floor = (best(f, args.repeat) for f in (ours, naive, floor))
    print(f"ViewSpaceQuery: {p} poses x {n} points (best of {args.repeat})")
    print(f"  ViewSpaceQuery (variant specs, Sdf)   {t_ours * 1e3:8.1f} ms")
    print(f"  switch selection + recompose per pose {t_naive * 1e3:8.1f} ms   "
          f"ratio ours/naive {t_ours / t_naive:.2f}")
    print(f"  floor: same arrays from a plain layer {t_floor * 1e3:8.1f} ms   "
          f"ratio ours/floor {t_ours / t_floor:.2f}")


if __name__ == "__main__":
    main()
