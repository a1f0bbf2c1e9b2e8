"""What ``vdusd inspect`` and the guides say about transplanted, extended and seamed paths."""

from __future__ import annotations

import json

from pxr import Usd, UsdGeom

from vdusd.schema.provenance import read_provenance

PATH_METHODS = ("transplant", "extend", "seam")


def _time_range(prim: Usd.Prim) -> tuple[float, float] | None:
    times: set[float] = set()
    if prim.IsA(UsdGeom.Camera):
        for op in UsdGeom.Xformable(prim).GetOrderedXformOps():
            times.update(op.GetTimeSamples())
    else:
        for name in ("vd:direction", "vd:lookAt", "vd:distance"):
            a = prim.GetAttribute(name)
            if a:
                times.update(a.GetTimeSamples())
    return (min(times), max(times)) if times else None


def describe_paths(stage: Usd.Stage) -> list[dict]:
    """One JSON-able entry per Camera or VdCameraPath of `stage` whose provenance method is
    transplant, extend or seam: prim, type, method, source file, the provenance frame range
    (the source camera's frames for a transplant, the new segment's for an extension, the
    seam's frames for a seam), the frames the prim itself covers and the detail (parsed
    JSON when it is JSON)."""
    out = []
    for prim in stage.Traverse():
        if not (prim.IsA(UsdGeom.Camera) or prim.IsA("VdCameraPath")):
            continue
        prov = read_provenance(prim)
        if prov is None or prov.method not in PATH_METHODS:
            continue
        try:
            detail = json.loads(prov.detail) if prov.detail else None
        except ValueError:
            detail = prov.detail
        out.append({"prim": str(prim.GetPath()), "type": prim.GetTypeName(),
                    "method": prov.method, "source": prov.source,
                    "frameRange": list(prov.frame_range) if prov.frame_range else None,
                    "frames": list(r) if (r := _time_range(prim)) else None,
                    "detail": detail})
    return out


def path_lines(entries: list[dict]) -> list[str]:
    """Readable lines for :func:`describe_paths` entries."""
    what = {"transplant": "source frames", "extend": "new segment", "seam": "seam"}
    lines = []
    for e in entries:
        rng = e["frameRange"]
        own = e["frames"]
        d = e["detail"] if isinstance(e["detail"], dict) else {}
        src_cam = d.get("camera")
        if e["method"] == "seam" and d:
            kf, vd = f"keyframed {d.get('keyframedCamera')}", f"view-dependent {d.get('vdCamera')}"
            src_cam = f"{vd} -> {kf}" if d.get("first") == "vd" else f"{kf} -> {vd}"
        lines.append(
            f"{e['prim']} ({e['type']}): {e['method']} from {e['source'] or '?'}"
            + (f" {src_cam}" if src_cam else "")
            + (f", {what[e['method']]} {rng[0]:g}..{rng[1]:g}" if rng else "")
            + (f", frames {own[0]:g}..{own[1]:g}" if own else ""))
    return lines
