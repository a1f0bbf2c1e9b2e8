"""Does Blender's USD import show what usd-core composes? Max vertex difference per mesh.

Groundwork for issue 11's "Blender import equals usd-core's composed points" check. Run it with
the project venv (usd-core); it runs itself a second time under Blender-as-a-module (the bpy
venv, which has no usd-core)::

    PYTHONPATH=$PWD python tools/real_assets/blender_check.py STAGE.usd [--frames 1 12 24]
        [--bpy /work/bpyvenv/bin/python] [--json]

1. usd-core (this process): for every Mesh prim, at each frame, the composed ``points`` and the
   points of ``UsdSkel.BakeSkinning`` of an in-memory copy of the stage (what a UsdSkel-aware
   viewer shows), both in world space, then carried into Blender's frame the way its importer
   does with its defaults: times ``metersPerUnit`` (``apply_unit_conversion_scale``) and, for a
   Y-up stage, +90 degrees about X.
2. Blender (``bpy.ops.wm.usd_import`` with its defaults): each imported mesh object's evaluated
   vertices (modifiers on, so an Armature modifier skins them) in world space, at each frame.

Meshes are matched by prim name (Blender names the object after the Mesh prim, or after its
parent Xform when ``merge_parent_xform`` folds the two, and the mesh data after the prim) and by
vertex count. Printed per mesh: vertex counts, whether Blender gave it an Armature modifier, and
per frame the max distance from Blender's vertices to usd-core's composed points and to
BakeSkinning's, in Blender units (metres) and as a fraction of the character's bounding-box
diagonal. Exit status 0 when every mesh matched, 1 otherwise (the numbers are not judged).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

DEFAULT_BPY = "/work/bpyvenv/bin/python"


def usd_reference(stage_path: Path, frames: list[float]) -> dict:
    """usd-core's composed and BakeSkinning points per Mesh prim and frame, in Blender's frame."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel

    stage = Usd.Stage.Open(str(stage_path))
    wrapper = Sdf.Layer.CreateAnonymous(".usda")
    wrapper.subLayerPaths = [str(stage_path.resolve())]
    skinned = Usd.Stage.Open(wrapper)
    if stage.HasAuthoredTimeCodeRange():
        # bake the frames asked for (an interval on a stage with no animation bakes nothing)
        ok = UsdSkel.BakeSkinning(skinned.Traverse(), Gf.Interval(min(frames), max(frames)))
    else:
        ok = UsdSkel.BakeSkinning(skinned.Traverse())  # the default time
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    to_blender = np.eye(3) * mpu
    if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y:
        to_blender = to_blender @ np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
    meshes = {}
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh):
            continue
        other = skinned.GetPrimAtPath(prim.GetPath())
        entry = {"name": prim.GetName(), "parent": prim.GetParent().GetName(),
                 "composed": [], "bakeskinning": []}
        for f in frames:
            for key, p in (("composed", prim), ("bakeskinning", other)):
                pts = np.asarray(UsdGeom.Mesh(p).GetPointsAttr().Get(f), dtype=float)
                m = np.asarray(UsdGeom.Xformable(p).ComputeLocalToWorldTransform(f))
                world = (np.c_[pts, np.ones(len(pts))] @ m)[:, :3]
                entry[key].append((world @ to_blender).tolist())
        entry["points"] = len(entry["composed"][0])
        meshes[str(prim.GetPath())] = entry
    allpts = np.concatenate([np.asarray(e["composed"][0]) for e in meshes.values()])
    size = float(np.linalg.norm(allpts.max(0) - allpts.min(0)))
    return {"meshes": meshes, "frames": frames, "size": size, "bake_ok": bool(ok),
            "metersPerUnit": mpu, "upAxis": str(UsdGeom.GetStageUpAxis(stage))}


def blender_side(stage_path: str, frames: list[float], out_json: str) -> None:
    """Import the stage with Blender's USD importer defaults; write evaluated vertices."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=stage_path)
    scene = bpy.context.scene
    result = {"objects": {}, "frame_range": [scene.frame_start, scene.frame_end],
              "fps": scene.render.fps}
    for f in frames:
        whole = round(f)
        scene.frame_set(whole, subframe=float(f - whole))
        depsgraph = bpy.context.evaluated_depsgraph_get()
        for obj in scene.objects:
            if obj.type != "MESH":
                continue
            ev = obj.evaluated_get(depsgraph)
            mesh = ev.to_mesh()
            co = np.empty(len(mesh.vertices) * 3)
            mesh.vertices.foreach_get("co", co)
            mw = np.array(ev.matrix_world)
            world = co.reshape(-1, 3) @ mw[:3, :3].T + mw[:3, 3]
            ev.to_mesh_clear()
            entry = result["objects"].setdefault(obj.name, {
                "data": obj.data.name, "vertices": len(obj.data.vertices),
                "modifiers": [m.type for m in obj.modifiers],
                "parent": obj.parent.name if obj.parent else None, "frames": []})
            entry["frames"].append(world.tolist())
    Path(out_json).write_text(json.dumps(result))


def match(ref: dict, blend: dict) -> dict[str, str | None]:
    """USD mesh path -> Blender object name (by data/object name, then vertex count)."""
    out: dict[str, str | None] = {}
    taken: set[str] = set()
    for path, e in ref["meshes"].items():
        cands = [n for n, o in blend["objects"].items()
                 if n not in taken and o["vertices"] == e["points"]
                 and (o["data"] == e["name"] or n in (e["name"], e["parent"]))]
        out[path] = cands[0] if cands else None
        if cands:
            taken.add(cands[0])
    return out


def main(argv: list[str]) -> int:
    """Compute both sides and print the per-mesh, per-frame max vertex differences."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("stage", type=Path)
    ap.add_argument("--frames", type=float, nargs="+", default=[1.0])
    ap.add_argument("--bpy", default=DEFAULT_BPY, help="Python with the bpy module")
    ap.add_argument("--json", action="store_true", help="print a JSON summary")
    ap.add_argument("--blender-side", nargs=2, metavar=("FRAMES_JSON", "OUT_JSON"),
                    help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.blender_side:
        blender_side(str(args.stage), json.loads(args.blender_side[0]), args.blender_side[1])
        return 0
    ref = usd_reference(args.stage, args.frames)
    with tempfile.TemporaryDirectory() as tmp:
        out_json = str(Path(tmp) / "blender.json")
        proc = subprocess.run([args.bpy, __file__, str(args.stage.resolve()), "--blender-side",
                               json.dumps(args.frames), out_json], capture_output=True,
                              text=True, check=False, timeout=600)
        if proc.returncode != 0:
            print(proc.stdout[-2000:], proc.stderr[-4000:], file=sys.stderr)
            return 2
        blend = json.loads(Path(out_json).read_text())
    pairs = match(ref, blend)
    summary = {"stage": str(args.stage), "frames": args.frames, "size": ref["size"],
               "upAxis": ref["upAxis"], "metersPerUnit": ref["metersPerUnit"],
               "blender_frame_range": blend["frame_range"], "meshes": {}}
    for path, name in pairs.items():
        e = ref["meshes"][path]
        row: dict = {"usd_points": e["points"], "blender_object": name}
        if name is not None:
            o = blend["objects"][name]
            row.update(blender_vertices=o["vertices"], modifiers=o["modifiers"])
            for key in ("composed", "bakeskinning"):
                row[f"max_vs_{key}"] = [
                    float(np.linalg.norm(np.asarray(b) - np.asarray(u), axis=1).max())
                    for b, u in zip(o["frames"], e[key], strict=True)]
        summary["meshes"][path] = row
    summary["unmatched_blender_objects"] = sorted(set(blend["objects"]) - set(pairs.values()))
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        print(f"{args.stage}: up {ref['upAxis']}, metersPerUnit {ref['metersPerUnit']}, "
              f"size {ref['size']:.4g} (bbox diagonal, Blender units); Blender frame range "
              f"{blend['frame_range']}; frames {args.frames}")
        for path, row in summary["meshes"].items():
            if row["blender_object"] is None:
                print(f"  {path}: {row['usd_points']} points: NO matching Blender mesh")
                continue
            vc = [f"{d:.3g} ({d / ref['size']:.2g})" for d in row["max_vs_composed"]]
            vb = [f"{d:.3g} ({d / ref['size']:.2g})" for d in row["max_vs_bakeskinning"]]
            print(f"  {path} -> {row['blender_object']}: {row['usd_points']} points, "
                  f"{row['blender_vertices']} vertices, modifiers {row['modifiers']}\n"
                  f"    max |Blender - composed points|: {', '.join(vc)}\n"
                  f"    max |Blender - UsdSkel.BakeSkinning|: {', '.join(vb)}")
    return 0 if all(r["blender_object"] for r in summary["meshes"].values()) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
