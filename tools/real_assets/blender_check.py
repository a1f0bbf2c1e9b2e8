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

With ``--make-baked-shot FIXTURE DIR`` it first builds a baked shot in DIR from a character
file (see :func:`make_baked_shot`: the character referenced, two key poses per skinned mesh
as pose variants, a view space driving every mesh, a camera through both key cameras and
between them, baked with ``vdusd.eval.bake``) and checks that shot: the issue-11 check that
Blender, usd-core and UsdSkel agree on a bake (no double skinning)::

    PYTHONPATH=$PWD /work/venv/bin/python tools/real_assets/blender_check.py \
        --make-baked-shot tests/fixtures/real/bcn_epileptic_anim.usdc /tmp/bcn_baked \
        --frames 1 2 3 --tolerance 1e-5

``--tolerance REL`` judges the numbers: exit status 1 when a mesh differs from usd-core's
composed points by more than REL times the character's size at any frame. This is an optional
check, not in CI (Blender is heavy); tests/test_multimesh.py checks usd-core against
UsdSkel.BakeSkinning in CI.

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


def _look_at(eye, centre, up):
    from pxr import Gf

    return Gf.Matrix4d().SetLookAt(Gf.Vec3d(*eye), Gf.Vec3d(*centre), Gf.Vec3d(*up)).GetInverse()


def make_baked_shot(character: Path, folder: Path) -> Path:
    """Build and bake a shot over `character` in `folder`; returns the shot's path.

    shot.usda references the character's defaultPrim; poses.usda holds two key poses per Mesh
    with joint influences (a shear "lean" and a 1.1 scale "stretch" about the character's
    centre) as pose variants; viewspace.usda a view space under the defaultPrim targeting the
    defaultPrim (every posable Mesh under it), key views from -up x right and -right with key
    cameras at distance 2 diagonals; camera.usda /BakeCam at the two key cameras (frames 1, 2)
    and between them (3); bake.usdc the bake, added as the strongest sublayer."""
    import shutil

    from pxr import Sdf, Usd, UsdGeom

    import vdusd  # noqa: F401
    from vdusd.authoring.viewspace import add_pose_sample, define_key_view, define_view_space
    from vdusd.eval.bake import bake
    from vdusd.schema.pose_variants import write_pose_variant
    from vdusd.schema.skinning import has_joint_influences

    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(character, folder / f"character{character.suffix}")
    src = Usd.Stage.Open(str(folder / f"character{character.suffix}"))
    root_prim = src.GetDefaultPrim()
    if not root_prim:
        raise SystemExit(f"{character}: no defaultPrim to reference")
    root = root_prim.GetPath()
    shot = Sdf.Layer.CreateNew(str(folder / "shot.usda"))
    shot.subLayerPaths = ["./camera.usda", "./viewspace.usda", "./poses.usda"]
    for key in ("upAxis", "metersPerUnit", "framesPerSecond", "timeCodesPerSecond"):
        if src.GetRootLayer().pseudoRoot.HasInfo(key):
            shot.pseudoRoot.SetInfo(key, src.GetRootLayer().pseudoRoot.GetInfo(key))
    shot.startTimeCode, shot.endTimeCode = 1, 3
    spec = Sdf.CreatePrimInLayer(shot, root)
    spec.specifier, spec.typeName = Sdf.SpecifierDef, root_prim.GetTypeName()
    spec.referenceList.prependedItems.append(
        Sdf.Reference(f"./character{character.suffix}", root))
    shot.defaultPrim = root.name
    for name in ("camera.usda", "viewspace.usda", "poses.usda"):
        Sdf.Layer.CreateNew(str(folder / name)).Save()
    shot.Save()
    stage = Usd.Stage.Open(str(folder / "shot.usda"))
    meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh) and has_joint_influences(p)]
    if not meshes:
        raise SystemExit(f"{character}: no skinned Mesh")
    up = np.array([0.0, 0, 1]) if UsdGeom.GetStageUpAxis(stage) == "Z" else np.array([0.0, 1, 0])
    right = np.array([1.0, 0, 0])
    cache = UsdGeom.XformCache()
    world = {}
    for m in meshes:
        pts = np.asarray(UsdGeom.Mesh(m).GetPointsAttr().Get(), dtype=np.float64)
        M = np.asarray(cache.GetLocalToWorldTransform(m))
        world[m.GetPath()] = pts @ M[:3, :3] + M[3, :3]
    allw = np.concatenate(list(world.values()))
    centre_w = 0.5 * (allw.min(0) + allw.max(0))
    size = float(np.linalg.norm(allw.max(0) - allw.min(0)))
    stage.SetEditTarget(Usd.EditTarget(Sdf.Layer.Find(str(folder / "poses.usda"))))
    for m in meshes:
        M = np.asarray(cache.GetLocalToWorldTransform(m))
        pw = world[m.GetPath()]
        height = (pw - centre_w) @ up
        lean = pw + 0.2 * height[:, None] * right
        stretch = centre_w + 1.1 * (pw - centre_w)
        inv = np.linalg.inv(M)
        for name, w in (("lean", lean), ("stretch", stretch)):
            local = (w @ inv[:3, :3] + inv[3, :3]).astype(np.float32)
            write_pose_variant(stage, m.GetPath(), name, local)
    vs_path = root.AppendChild("ViewSpace")
    stage.SetEditTarget(Usd.EditTarget(Sdf.Layer.Find(str(folder / "viewspace.usda"))))
    define_view_space(stage, vs_path, meshes[0].GetPath())
    stage.GetPrimAtPath(vs_path).GetRelationship("vd:target").SetTargets([root])
    vs_world = np.asarray(cache.GetLocalToWorldTransform(stage.GetPrimAtPath(vs_path)))
    vs_inv = np.linalg.inv(vs_world)
    centre_vs = centre_w @ vs_inv[:3, :3] + vs_inv[3, :3]
    dist, eyes = 2.0 * size, []
    front = np.cross(up, right)
    for kname, d_w, pose in (("Front", -front, "lean"), ("Side", -right, "stretch")):
        d_vs = d_w @ vs_inv[:3, :3]
        d_vs = d_vs / np.linalg.norm(d_vs)
        define_key_view(stage, vs_path, kname, direction=tuple(d_vs), look_at=tuple(centre_vs))
        eye = centre_w - dist * d_w
        eyes.append(eye)
        # the sample distance is measured in the view space frame
        add_pose_sample(stage, vs_path.AppendChild(kname),
                        distance=float(np.linalg.norm((eye - centre_w) @ vs_inv[:3, :3])),
                        focal_length=50.0, pose=pose)
    stage.SetEditTarget(Usd.EditTarget(Sdf.Layer.Find(str(folder / "camera.usda"))))
    cam = UsdGeom.Camera.Define(stage, "/BakeCam")
    cam.CreateFocalLengthAttr(50.0)
    cam.CreateClippingRangeAttr((0.01 * size, 10 * size))
    op = cam.AddTransformOp()
    mid = centre_w + dist * (front + right) / np.sqrt(2.0)
    for t, eye in ((1, eyes[0]), (2, eyes[1]), (3, mid)):
        op.Set(_look_at(eye, centre_w, up), t)
    for name in ("camera.usda", "viewspace.usda", "poses.usda"):
        Sdf.Layer.Find(str(folder / name)).Save()
    result = bake(stage.GetPrimAtPath(vs_path), stage.GetPrimAtPath("/BakeCam"),
                  folder / "bake.usdc", frames=[1.0, 2.0, 3.0])
    for w in result.warnings:
        print(f"bake: {w}", file=sys.stderr)
    shot = Sdf.Layer.FindOrOpen(str(folder / "shot.usda"))
    shot.subLayerPaths.insert(0, "./bake.usdc")
    shot.Save()
    return folder / "shot.usda"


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
    ap.add_argument("stage", type=Path, nargs="?")
    ap.add_argument("--make-baked-shot", nargs=2, type=Path, metavar=("CHARACTER", "DIR"),
                    help="build and bake a shot over CHARACTER in DIR, then check it")
    ap.add_argument("--tolerance", type=float, default=None, metavar="REL",
                    help="exit 1 when a mesh differs from the composed points by more than "
                    "REL x the character's size")
    ap.add_argument("--frames", type=float, nargs="+", default=[1.0])
    ap.add_argument("--bpy", default=DEFAULT_BPY, help="Python with the bpy module")
    ap.add_argument("--json", action="store_true", help="print a JSON summary")
    ap.add_argument("--blender-side", nargs=2, metavar=("FRAMES_JSON", "OUT_JSON"),
                    help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.blender_side:
        blender_side(str(args.stage), json.loads(args.blender_side[0]), args.blender_side[1])
        return 0
    if args.make_baked_shot:
        args.stage = make_baked_shot(args.make_baked_shot[0].resolve(),
                                     args.make_baked_shot[1].resolve())
    if args.stage is None:
        ap.error("give a STAGE or --make-baked-shot CHARACTER DIR")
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
    worst = max((d for r in summary["meshes"].values() for d in r.get("max_vs_composed", [])),
                default=float("nan"))
    summary["worst_vs_composed"] = worst
    summary["worst_vs_composed_relative"] = worst / ref["size"]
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
        print(f"worst |Blender - composed points| / size: "
              f"{summary['worst_vs_composed_relative']:.3g}")
    matched = all(r["blender_object"] for r in summary["meshes"].values())
    within = (args.tolerance is None
              or summary["worst_vs_composed_relative"] <= args.tolerance)
    return 0 if matched and within else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
