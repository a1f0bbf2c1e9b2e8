"""Does Blender 5 show a ``vdusd bake --as blendshapes`` layer as animated shape keys that
equal the points-mode bake? Max vertex difference per mesh and frame, relative to the size.

Run it with the project venv (usd-core); it runs itself a second time under Blender-as-a-module
(the bpy venv, which has no usd-core)::

    PYTHONPATH=$PWD /work/venv/bin/python tools/real_assets/blender_blendshapes_check.py \\
        tests/fixtures/real/bcn_epileptic_anim.usdc /tmp/bcn_bs --frames 1 2 3 --tolerance 1e-5

1. usd-core (this process): :func:`blender_check.make_baked_shot` builds a shot over the
   character in DIR (two key poses per skinned mesh, a view space driving every mesh, a camera
   through both key cameras and between them) with the points-mode bake ``bake.usdc``; this
   script bakes the same plan ``--as blendshapes`` into ``bake_blendshapes.usdc`` and writes
   ``shot_blendshapes.usda``, the same shot with that layer in place of the points bake. The
   reference is usd-core's composed points of the points-mode shot, in world space carried into
   Blender's frame (:func:`blender_check.usd_reference`).
2. Blender (``bpy.ops.wm.usd_import`` with its defaults) imports ``shot_blendshapes.usda``: per
   mesh object its shape keys (names, and the keyframes of their animated values), and at each
   frame its evaluated vertices (shape keys and the Armature modifier of the bake's one-joint
   skeleton applied) in world space.

Printed per mesh: its shape keys, how many are animated and with how many keyframes, and per
frame the max distance from Blender's vertices to the points bake, absolute (Blender units) and
relative to the character's bounding-box diagonal. ``--tolerance REL`` judges them: exit status
1 when a mesh has no animated shape key or differs by more than REL x the size at a frame.
Optional: tests/test_blendshapes.py runs it when the bpy interpreter exists
(``VDUSD_BPY``, default /work/bpyvenv/bin/python).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DEFAULT_BPY = "/work/bpyvenv/bin/python"


def make_shots(character: Path, folder: Path, frames: list[float]) -> tuple[Path, Path]:
    """The points-mode shot (``shot.usda``, from :func:`blender_check.make_baked_shot`) and
    ``shot_blendshapes.usda``: the same shot with ``bake_blendshapes.usdc`` (``--as
    blendshapes`` of the same view space, camera and frames) in place of ``bake.usdc``."""
    sys.path.insert(0, str(HERE))
    from blender_check import make_baked_shot
    from pxr import Sdf, Usd

    from vdusd.eval.bake import bake
    from vdusd.eval.query import find_view_spaces

    shot = make_baked_shot(character, folder)
    stage = Usd.Stage.Open(str(shot))
    vs = find_view_spaces(stage)[0]
    result = bake(vs, stage.GetPrimAtPath("/BakeCam"), folder / "bake_blendshapes.usdc",
                  frames=sorted(set(frames) | {1.0, 2.0, 3.0}), mode="blendshapes")
    for w in result.warnings:
        print(f"bake --as blendshapes: {w}", file=sys.stderr)
    src = Sdf.Layer.FindOrOpen(str(shot))
    out = Sdf.Layer.CreateNew(str(folder / "shot_blendshapes.usda"))
    out.TransferContent(src)
    out.subLayerPaths = [p.replace("./bake.usdc", "./bake_blendshapes.usdc")
                         for p in src.subLayerPaths]
    out.Save()
    return shot, folder / "shot_blendshapes.usda"


def _fcurves(action) -> list:
    """Every F-curve of `action` (Blender 5 keeps them in layers / strips / channel bags)."""
    found = []
    if hasattr(action, "layers"):
        for layer in action.layers:
            for strip in layer.strips:
                for bag in getattr(strip, "channelbags", []):
                    found.extend(bag.fcurves)
    if not found and hasattr(action, "fcurves"):
        found.extend(action.fcurves)
    return found


def blender_side(stage_path: str, frames: list[float], out_json: str) -> None:
    """Import the stage with Blender's USD importer defaults; write each mesh object's shape
    keys and evaluated world-space vertices per frame."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=stage_path)
    scene = bpy.context.scene
    result = {"objects": {}, "frame_range": [scene.frame_start, scene.frame_end]}
    for obj in scene.objects:
        if obj.type != "MESH":
            continue
        keys = obj.data.shape_keys
        names = [k.name for k in keys.key_blocks] if keys else []
        animated = {}
        if keys and keys.animation_data and keys.animation_data.action:
            for fc in _fcurves(keys.animation_data.action):
                animated[fc.data_path] = len(fc.keyframe_points)
        result["objects"][obj.name] = {
            "data": obj.data.name, "vertices": len(obj.data.vertices),
            "modifiers": [m.type for m in obj.modifiers], "shape_keys": names,
            "animated": animated, "parent": obj.parent.name if obj.parent else None,
            "frames": []}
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
            result["objects"][obj.name]["frames"].append(world.tolist())
    Path(out_json).write_text(json.dumps(result))


def compare(points_shot: Path, bs_shot: Path, frames: list[float], bpy_python: str) -> dict:
    """Blender's import of `bs_shot` against usd-core's composed points of `points_shot`."""
    sys.path.insert(0, str(HERE))
    from blender_check import match, usd_reference

    ref = usd_reference(points_shot, frames)
    with tempfile.TemporaryDirectory() as tmp:
        out_json = str(Path(tmp) / "blender.json")
        proc = subprocess.run([bpy_python, __file__, str(bs_shot.resolve()), "--blender-side",
                               json.dumps(frames), out_json], capture_output=True, text=True,
                              check=False, timeout=600)
        if proc.returncode != 0:
            raise SystemExit(f"Blender side failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}")
        blend = json.loads(Path(out_json).read_text())
    pairs = match(ref, blend)
    summary = {"points_shot": str(points_shot), "blendshapes_shot": str(bs_shot),
               "frames": frames, "size": ref["size"], "meshes": {}}
    for path, name in pairs.items():
        e = ref["meshes"][path]
        row: dict = {"usd_points": e["points"], "blender_object": name}
        if name is not None:
            o = blend["objects"][name]
            d = [float(np.linalg.norm(np.asarray(b) - np.asarray(u), axis=1).max())
                 for b, u in zip(o["frames"], e["composed"], strict=True)]
            row.update(shape_keys=o["shape_keys"], animated=o["animated"],
                       modifiers=o["modifiers"], max_vs_points_bake=d,
                       relative=[x / ref["size"] for x in d])
        summary["meshes"][path] = row
    rel = [r for row in summary["meshes"].values() for r in row.get("relative", [])]
    summary["worst_relative"] = max(rel, default=float("nan"))
    return summary


def main(argv: list[str]) -> int:
    """Build the two shots, import the blend-shape one in Blender, print the differences."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("character", type=Path)
    ap.add_argument("folder", type=Path, nargs="?")
    ap.add_argument("--frames", type=float, nargs="+", default=[1.0, 2.0, 3.0])
    ap.add_argument("--tolerance", type=float, default=None, metavar="REL")
    ap.add_argument("--bpy", default=DEFAULT_BPY, help="Python with the bpy module")
    ap.add_argument("--json", action="store_true", help="print a JSON summary")
    ap.add_argument("--blender-side", nargs=2, metavar=("FRAMES_JSON", "OUT_JSON"),
                    help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.blender_side:
        blender_side(str(args.character), json.loads(args.blender_side[0]),
                     args.blender_side[1])
        return 0
    if args.folder is None:
        ap.error("give the CHARACTER file and a FOLDER to build the shots in")
    points_shot, bs_shot = make_shots(args.character.resolve(), args.folder.resolve(),
                                      args.frames)
    summary = compare(points_shot, bs_shot, args.frames, args.bpy)
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        print(f"{bs_shot} in Blender vs the points bake {points_shot}: size "
              f"{summary['size']:.4g} (Blender units), frames {args.frames}")
        for path, row in summary["meshes"].items():
            if row["blender_object"] is None:
                print(f"  {path}: NO matching Blender mesh")
                continue
            diffs = ", ".join(f"{d:.3g} ({r:.2g})" for d, r in
                              zip(row["max_vs_points_bake"], row["relative"], strict=True))
            print(f"  {path} -> {row['blender_object']}: shape keys {row['shape_keys']}, "
                  f"animated {row['animated']}, modifiers {row['modifiers']}\n"
                  f"    max |Blender - points bake|: {diffs}")
        print(f"worst |Blender - points bake| / size: {summary['worst_relative']:.3g}")
    ok = all(r["blender_object"] and r["animated"] for r in summary["meshes"].values())
    within = args.tolerance is None or summary["worst_relative"] <= args.tolerance
    return 0 if ok and within else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
