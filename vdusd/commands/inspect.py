"""`vdusd inspect`: a readable summary of every view space of a stage."""

from __future__ import annotations

import argparse

import numpy as np

from vdusd.commands.console import add_common, emit
from vdusd.eval.query import ViewSpaceQuery, find_view_spaces
from vdusd.schema.skinning import bound_skeleton, skinning_is_inert
from vdusd.stage_io import open_stage


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("inspect", help="summarise the view spaces of a stage")
    p.add_argument("stage")
    add_common(p)
    p.set_defaults(func=run)


def describe(q: ViewSpaceQuery) -> dict:
    """A JSON-able description of one view space (every driven mesh under ``targets``, with its
    point count, pose variant set and ``skinning``: "skinned by SKELETON", "inert" (joint
    influences authored, binding made inert, e.g. by a bake layer) or "none";
    ``mesh``/``variantSet`` are the first one's)."""
    d, s = q.data, q.settings
    keys = []
    for k, kv in enumerate(q.key_views):
        idx = np.flatnonzero(d.sample_key == k)
        keys.append({
            "name": kv.name, "path": str(kv.path), "camera": q.key_cameras[k],
            "direction": [round(float(x), 6) for x in d.directions[k]],
            "lookAt": [round(float(x), 6) for x in d.look_ats[k]],
            "imageSize": list(kv.image_size) if kv.image_size else None,
            "cameraMatrix": kv.camera_matrix_values is not None,
            "sketch": kv.sketch,
            "samples": [{"distance": float(d.sample_distance[i]),
                         "focalLength": float(d.sample_focal[i]),
                         "samplingTime": float(d.sample_time[i]),
                         "pose": d.pose_names[d.sample_pose[i]]} for i in idx],
        })
    targets = []
    for t, r in zip(q.targets, q.point_ranges, strict=True):
        skel = bound_skeleton(t.prim)
        targets.append({"mesh": str(t.path), "points": r.stop - r.start,
                        "variantSet": t.variant_set,
                        "skinning": ("skinned by " + str(skel.GetPath())) if skel is not None
                        else "inert" if skinning_is_inert(t.prim) else "none"})
    return {"path": str(q.prim.GetPath()), "mesh": targets[0]["mesh"],
            "points": d.num_points, "variantSet": targets[0]["variantSet"], "targets": targets,
            "settings": {"selection": s.selection, "metric": s.metric,
                         "threshold": s.threshold, "maxKeyViews": s.max_key_views,
                         "alpha": s.alpha, "epsilon": s.epsilon,
                         "useSamplingOrder": s.use_sampling_order},
            "poses": list(d.pose_names), "keyViews": keys}


def describe_bakes(stage) -> tuple[list[dict], list[str]]:
    """How each bake layer of `stage`'s layer stack was made (its ``customLayerData['vdusd']``:
    a bake layer, a farm part or a value-clip set's root; clip topology layers are skipped), as
    JSON-able dicts and readable lines: mode, frames, chunks and chunk size, workers, parts."""
    out, lines = [], []
    for layer in stage.GetLayerStack(includeSessionLayers=False):
        rec = dict(layer.customLayerData).get("vdusd")
        if not isinstance(rec, dict) or not {"viewSpace", "camera", "frames"} <= set(rec):
            continue
        frames = [float(f) for f in rec.get("frames", [])]
        d = {"layer": layer.realPath or layer.identifier, "mode": rec.get("mode", "points"),
             "layout": rec.get("layout", "layer"), "viewSpace": rec["viewSpace"],
             "camera": rec["camera"], "frames": frames, "frameCount": rec.get("frameCount"),
             "frameStep": rec.get("frameStep"), "chunks": rec.get("chunks", 1),
             "chunkSize": rec.get("chunkSize", rec.get("frameCount")),
             "workers": rec.get("workers", 1), "parts": list(rec.get("parts", [])),
             "weights": rec.get("weights", False), "version": rec.get("version")}
        out.append(d)
        span = f"{frames[0]:g}..{frames[1]:g}" if len(frames) == 2 else "default time"
        how = (f"value clips: {d['chunks']} chunk(s) of up to {d['chunkSize']} frames"
               if d["layout"] == "clipSet" else "one layer")
        lines.append(f"bake {layer.identifier}: {d['mode']} of {d['viewSpace']} along "
                     f"{d['camera']}, {d['frameCount']} frame(s) {span}, {how}, "
                     f"{d['workers']} worker(s)")
        if d["parts"]:
            lines.append(f"  parts: {', '.join(d['parts'][:3])}"
                         + (f" … ({len(d['parts'])})" if len(d["parts"]) > 3 else ""))
    return out, lines


def run(args: argparse.Namespace) -> int:
    stage = open_stage(args.stage)
    spaces = [describe(ViewSpaceQuery(p, mesh_descendants=True))
              for p in find_view_spaces(stage)]
    bakes, bake_lines = describe_bakes(stage)
    lines = [f"{args.stage}: {len(spaces)} view space(s)", *bake_lines]
    for vs in spaces:
        s = vs["settings"]
        lines.append(f"{vs['path']}: drives {len(vs['targets'])} mesh(es), {vs['points']} "
                     f"points, {len(vs['poses'])} poses")
        for t in vs["targets"]:
            lines.append(f"  mesh {t['mesh']}: {t['points']} points, variant set "
                         f"{t['variantSet']!r}, skinning {t['skinning']}")
        lines.append(f"  selection {s['selection']}, metric {s['metric']}, threshold "
                     f"{s['threshold']:.4g}, r = {s['maxKeyViews']}, alpha {s['alpha']:g}, "
                     f"epsilon {s['epsilon']:g}, sampling order "
                     f"{'on' if s['useSamplingOrder'] else 'off'}")
        for k in vs["keyViews"]:
            dx, dy, dz = k["direction"]
            lines.append(f"  {k['name']}: v = ({dx:+.3f}, {dy:+.3f}, {dz:+.3f}), look-at "
                         f"{tuple(round(x, 3) for x in k['lookAt'])}, camera {k['camera']}"
                         + (f", sketch {k['sketch']}" if k["sketch"] else ""))
            for smp in k["samples"]:
                lines.append(f"    d = {smp['distance']:.4g}  f = {smp['focalLength']:.4g}  "
                             f"t = {smp['samplingTime']:.4g}  pose {smp['pose']}")
    emit(args, {"stage": args.stage, "viewSpaces": spaces, "bakes": bakes}, lines)
    return 0
