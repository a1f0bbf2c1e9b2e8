"""Bake benchmark with and without authored normals, against the raw Sdf floor (issue 13 e).

The 100k-point demo (vdusd.demo.build_demo: a UsdSkel-skinned figure whose mesh and pose
variants author vertex normals) is baked along its 240-frame camera in points mode, and a copy
of it with every normals opinion removed is baked the same way. Each bake is compared with the
raw floor of writing exactly what it writes: the same per-frame arrays (points, extent and,
with normals, normals), read back from the bake, set with Sdf.Layer.SetTimeSample on an over at
the same path and saved as a .usdc. The floor converts each array with Vt.Vec3fArray.FromNumpy
(as benchmarks/bake.py does); the bake converts with vdusd.eval.vtarrays.vec3f_array (one
memmove), so the floor that converts the same way is printed too.

Printed per case (best of --repeat, runs interleaved, each after os.sync() with its previous
output deleted untimed), as wall-clock and as CPU (user + system of every thread) ratios to
the floor; on a shared machine the CPU ratio is the one other load distorts least:
  bake()        the library bake in this process / the floor;
  CLI           `vdusd bake` in a subprocess: the seconds it reports (the bake, without start-up)
                / the floor, and its CPU less that of a start-up alone (interpreter, imports).
Target: bake / floor <= 1.5 with normals.

    python benchmarks/bake_normals.py [--points 100000] [--frames 240] [--repeat 3]
"""

from __future__ import annotations

import argparse
import atexit
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, Vt

import vdusd  # registers the schema before any USD work
from vdusd.demo.shot import build_demo
from vdusd.eval.bake import bake
from vdusd.eval.vtarrays import vec3f_array

ROOT = Path(vdusd.__file__).resolve().parents[1]  # the CLI runs the vdusd imported here
NORMALS = ("normals", "primvars:normals", "primvars:normals:indices")


def cpu_seconds() -> float:
    """User + system CPU seconds of this process and of its waited-for children."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(
        resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def interleaved_best(fns: list, repeat: int, outputs: list) -> list[tuple[float, float]]:
    """Best (wall, CPU) seconds of each function over `repeat` rounds run in turn (a, b, c, a,
    ...), each after os.sync() and after deleting its previous output (untimed). CPU time
    (this process and its children, every thread) is what a loaded, shared machine distorts
    least; wall time is what a user waits."""
    best = [(float("inf"), float("inf"))] * len(fns)
    for _ in range(repeat):
        for k, fn in enumerate(fns):
            outputs[k].unlink(missing_ok=True)
            os.sync()
            c, t = cpu_seconds(), time.perf_counter()
            fn()
            wall, cpu = time.perf_counter() - t, cpu_seconds() - c
            best[k] = (min(best[k][0], wall), min(best[k][1], cpu))
    return best


def strip_normals(folder: Path) -> None:
    """Remove every normals opinion (on prims and inside variants) from the layers of `folder`."""
    for path in sorted(folder.glob("*.usd*")):
        layer = Sdf.Layer.FindOrOpen(str(path))
        doomed: list[Sdf.Path] = []

        def visit(p: Sdf.Path, doomed: list[Sdf.Path] = doomed) -> None:
            if p.IsPropertyPath() and p.name in NORMALS:
                doomed.append(p)

        layer.Traverse(Sdf.Path.absoluteRootPath, visit)
        for p in doomed:
            owner = layer.GetPrimAtPath(p.GetParentPath())
            owner.RemoveProperty(owner.properties[p.name])
        if doomed:
            layer.Save()


def baked_arrays(path: Path) -> list[tuple[str, Sdf.ValueTypeName, list]]:
    """Every time-sampled attribute of the bake layer at `path`: (attribute path, type, [(time,
    value)]), values as Vt arrays."""
    layer = Sdf.Layer.FindOrOpen(str(path))
    out = []
    found: list[Sdf.Path] = []
    layer.Traverse(Sdf.Path.absoluteRootPath,
                   lambda p: found.append(p) if p.IsPropertyPath() else None)
    for p in found:
        times = layer.ListTimeSamplesForPath(p)
        if not times:
            continue
        spec = layer.GetAttributeAtPath(p)
        out.append((str(p), spec.typeName,
                    [(t, layer.QueryTimeSample(p, t)) for t in times]))
    return out


def floor_writer(arrays: list, out: Path, convert=Vt.Vec3fArray.FromNumpy):
    """A function writing `arrays` (:func:`baked_arrays`) with Sdf into a new .usdc at `out`,
    each numpy array made a Vt array by `convert`."""
    def floor() -> None:
        layer = Sdf.Layer.CreateNew(str(out))
        specs = []
        for path, type_name, samples in arrays:
            p = Sdf.Path(path)
            prim = Sdf.CreatePrimInLayer(layer, p.GetPrimPath())
            prim.specifier = Sdf.SpecifierOver
            specs.append((Sdf.AttributeSpec(prim, p.name, type_name), samples))
        frames = len(specs[0][1])
        for i in range(frames):  # frame by frame, as a bake writes
            for spec, samples in specs:
                t, value = samples[i]
                layer.SetTimeSample(spec.path, t, convert(np.asarray(value)))
        layer.Save()
    return floor


def run_case(label: str, shot: Path, tmp: Path, repeat: int) -> dict:
    stage = Usd.Stage.Open(str(shot))
    vs = stage.GetPrimAtPath("/Character/ViewSpace")
    cam = stage.GetPrimAtPath("/ShotCamera")
    lib_out, cli_out, floor_out = (tmp / f"{label}_{k}.usdc" for k in ("lib", "cli", "floor"))
    bake(vs, cam, lib_out)
    arrays = baked_arrays(lib_out)
    reported: list[float] = []

    def lib() -> None:
        bake(vs, cam, lib_out)

    def cli() -> None:
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        res = subprocess.run([sys.executable, "-m", "vdusd.cli", "bake", str(shot), "--camera",
                              "/ShotCamera", "-o", str(cli_out), "--json", "-q"],
                             env=env, check=True, capture_output=True, text=True)
        reported.append(json.loads(res.stdout)["seconds"])

    def startup() -> None:  # the CLI's start-up alone: interpreter, the modules a bake imports
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        subprocess.run([sys.executable, "-c", "from vdusd.cli import build_parser; "
                        "build_parser(); import vdusd.eval.bake, vdusd.authoring.layers"],
                       env=env, check=True, capture_output=True)

    fast_out = tmp / f"{label}_fastfloor.usdc"
    t_floor, t_fast, t_lib, t_cli, t_start = interleaved_best(
        [floor_writer(arrays, floor_out), floor_writer(arrays, fast_out, vec3f_array), lib, cli,
         startup], repeat, [floor_out, fast_out, lib_out, cli_out, tmp / "none"])
    names = sorted({a[0].rsplit(".", 1)[1] for a in arrays})
    size = lib_out.stat().st_size / 2**20
    return {"label": label, "floor": t_floor, "fast": t_fast, "lib": t_lib, "cli": t_cli,
            "startup": t_start, "cli_reported": min(reported), "arrays": names, "mb": size,
            "frames": len(arrays[0][2])}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--frames", type=int, default=240)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="vdusd-bench-normals-"))
    atexit.register(shutil.rmtree, tmp, True)
    demo = tmp / "normals"
    res = build_demo(demo, resolution=args.points, frames=(1, args.frames), preview=False)
    (demo / "bake.usdc").unlink()
    plain = tmp / "plain"
    shutil.copytree(demo, plain)
    strip_normals(plain)
    shot = "keyposes.usda"  # the demo's shot without its bake layer
    rows = [run_case("normals", demo / shot, tmp, args.repeat),
            run_case("plain", plain / shot, tmp, args.repeat)]
    print(f"vdusd bake vs raw Sdf floor: demo of {res.points} points, {args.frames} frames, "
          f".usdc, points mode (best of {args.repeat})")
    print("  ratios to the floor: wall (what a user waits; distorted by other load) and CPU "
          "(user+system, all threads; what the work costs)")
    for r in rows:
        (fw, fc), (lw, lc), (cw, cc), (sw, sc) = r["floor"], r["lib"], r["cli"], r["startup"]
        print(f"  {r['label']:8s} writes {'+'.join(r['arrays'])} ({r['mb']:.0f} MB): "
              f"floor {fw:.3f} s wall, {fc:.3f} s CPU")
        print(f"      bake()   {lw:7.3f} s wall  ratio {lw / fw:5.2f}   {lc:7.3f} s CPU  ratio "
              f"{lc / fc:5.2f}" + ("   (target <= 1.5)" if r["label"] == "normals" else ""))
        print(f"      CLI      {r['cli_reported']:7.3f} s wall  ratio "
              f"{r['cli_reported'] / fw:5.2f}   {cc - sc:7.3f} s CPU  ratio {(cc - sc) / fc:5.2f}"
              f"   (the bake time it reports; CPU less start-up)")
        print(f"               start-up and imports {sw:.3f} s wall, {sc:.3f} s CPU; whole "
              f"command {cw:.3f} s wall, {cc:.3f} s CPU")
        (qw, qc) = r["fast"]
        print(f"      against the floor converting as the bake does (vec3f_array, one memmove "
              f"per array: {qw:.3f} s wall, {qc:.3f} s CPU): bake() {lw / qw:.2f} wall, "
              f"{lc / qc:.2f} CPU")

if __name__ == "__main__":
    main()
