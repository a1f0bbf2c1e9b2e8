"""Preview renders of a composed stage: the baked animation through a shot camera, and every key
pose through its key camera beside its sketch (book Fig. 3.12).

Meshes are read from the composed stage at each time code (so a bake layer's time-sampled
``points`` are what is drawn), transformed to world space with their local-to-world transform at
that time, and rasterised with :mod:`vdusd.render.raster` through the camera matrix of the USD
camera at that time (:func:`vdusd.cameras.camera_matrix_from_usd`, world frame). Drawn: every
visible Mesh whose computed purpose is ``default`` or ``render`` (guides and proxies are left
out), in its constant ``displayColor`` when authored. Topology is read and triangulated once per
mesh.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from vdusd.errors import VdError
from vdusd.progress import Progress
from vdusd.render.contact_sheet import contact_sheet, paired_sheet
from vdusd.render.images import read_image, write_image
from vdusd.render.raster import rasterize, shade_triangles, to_uint8, triangulate

DEFAULT_WIDTH = 640
DEFAULT_COLOR = (0.78, 0.76, 0.72)


@dataclass
class MeshDraw:
    """One mesh prepared for drawing: its prim, triangles (T, 3) and base colour."""

    prim: Usd.Prim
    triangles: np.ndarray
    color: tuple[float, float, float]
    num_points: int


def parse_size(text: str) -> tuple[int, int]:
    """``WxH`` → (W, H) pixels; VdError unless both are positive integers."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise VdError(f"--size {text!r} is not WxH (for example 640x480)") from None
    if w <= 0 or h <= 0 or w > 16384 or h > 16384:
        raise VdError(f"--size {text!r}: width and height must be 1..16384")
    return w, h


def camera_image_size(camera: UsdGeom.Camera, width: int = DEFAULT_WIDTH,
                      time: Usd.TimeCode = Usd.TimeCode.Default()) -> tuple[int, int]:
    """(W, H) with W = `width` and H keeping the camera's aperture aspect
    (vertical / horizontal aperture) so pixels stay square."""
    ha = float(camera.GetHorizontalApertureAttr().Get(time) or 20.955)
    va = float(camera.GetVerticalApertureAttr().Get(time) or 15.2908)
    return int(width), max(1, round(width * va / ha))


def renderable_meshes(stage: Usd.Stage, time: Usd.TimeCode = Usd.TimeCode.Default(),
                      only: list[str] | None = None) -> list[MeshDraw]:
    """The meshes to draw: `only` (prim paths) or every Mesh of computed purpose default/render
    that is not invisible at `time`. Triangulated once each."""
    prims: list[Usd.Prim] = []
    if only:
        for p in only:
            prim = stage.GetPrimAtPath(p) if Sdf.Path.IsValidPathString(p) else None
            if not prim or not prim.IsA(UsdGeom.Mesh):
                raise VdError("expected a Mesh to render", file=stage.GetRootLayer().identifier,
                              prim=p)
            prims.append(prim)
    else:
        for prim in stage.Traverse():
            if not prim.IsA(UsdGeom.Mesh):
                continue
            img = UsdGeom.Imageable(prim)
            if img.ComputePurpose() not in (UsdGeom.Tokens.default_, UsdGeom.Tokens.render):
                continue
            if img.ComputeVisibility(time) == UsdGeom.Tokens.invisible:
                continue
            prims.append(prim)
    out = []
    for prim in prims:
        m = UsdGeom.Mesh(prim)
        counts = m.GetFaceVertexCountsAttr().Get(time)
        idx = m.GetFaceVertexIndicesAttr().Get(time)
        if counts is None or idx is None:
            continue
        try:
            tris = triangulate(np.asarray(counts), np.asarray(idx))
        except VdError as exc:
            raise VdError(str(exc), file=stage.GetRootLayer().identifier,
                          prim=str(prim.GetPath())) from None
        color = DEFAULT_COLOR
        dc = m.GetDisplayColorPrimvar()
        if dc and dc.HasAuthoredValue() and dc.GetInterpolation() == UsdGeom.Tokens.constant:
            v = dc.Get(time)
            if v is not None and len(v):
                color = tuple(float(c) for c in v[0])
        pts = m.GetPointsAttr().Get(time)
        out.append(MeshDraw(prim, tris, color, len(pts) if pts is not None else 0))
    return out


def gather_world_points(draws: list[MeshDraw], time: Usd.TimeCode,
                        cache: UsdGeom.XformCache | None = None
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World-space points (N, 3) of every mesh at `time`, the concatenated triangles (T, 3) with
    point offsets and a (T, 3) per-triangle base colour."""
    cache = cache or UsdGeom.XformCache(time)
    cache.SetTime(time)
    pts_all, tri_all, col_all = [], [], []
    offset = 0
    for d in draws:
        m = UsdGeom.Mesh(d.prim)
        pts = m.GetPointsAttr().Get(time)
        if pts is None or len(pts) == 0:
            continue
        p = np.asarray(pts, dtype=np.float64)
        if d.triangles.size and int(d.triangles.max()) >= len(p):
            raise VdError(f"faceVertexIndices reach {int(d.triangles.max())} but points has "
                          f"{len(p)} entries at time {_tc_label(time)}",
                          prim=str(d.prim.GetPath()))
        M = np.asarray(cache.GetLocalToWorldTransform(d.prim), dtype=np.float64)
        pts_all.append(p @ M[:3, :3] + M[3, :3])
        tri_all.append(d.triangles + offset)
        col_all.append(np.broadcast_to(np.asarray(d.color, dtype=np.float64),
                                       (len(d.triangles), 3)))
        offset += len(p)
    if not pts_all:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 3))
    return np.vstack(pts_all), np.vstack(tri_all), np.vstack(col_all)


def _tc_label(tc: Usd.TimeCode) -> str:
    return "default" if tc.IsDefault() else f"{tc.GetValue():g}"


def frame_file_name(t: float | None, ext: str, digits: int = 4) -> str:
    """``frame.0012.png`` for integer frames, ``frame.0012.500.png`` for fractional ones,
    ``frame.default.png`` for the default time."""
    if t is None or not np.isfinite(t):
        return f"frame.default{ext}"
    if float(t).is_integer():
        return f"frame.{int(t):0{digits}d}{ext}" if t >= 0 else f"frame.-{int(-t):0{digits}d}{ext}"
    whole = math.floor(t)
    frac = round((t - whole) * 1000)
    return f"frame.{whole:0{digits}d}.{frac:03d}{ext}"


@dataclass
class RenderSummary:
    """What a render wrote."""

    folder: str
    camera: str
    size: tuple[int, int]
    frames: list[float | None]
    files: list[str]
    contact_sheet: str | None
    meshes: list[str]
    seconds: float = 0.0
    per_frame_seconds: float = 0.0
    key_views: list[dict] = field(default_factory=list)

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def choose_render_frames(stage: Usd.Stage, camera: Usd.Prim, frames: list[float] | None
                         ) -> list[Usd.TimeCode]:
    """Time codes to render: `frames`; else the stage's integer frames start..end when authored;
    else the camera's animated time samples; else the default time."""
    if frames:
        return [Usd.TimeCode(float(f)) for f in frames]
    if stage.HasAuthoredTimeCodeRange():
        lo, hi = stage.GetStartTimeCode(), stage.GetEndTimeCode()
        n = math.floor(hi - lo + 1e-9) + 1
        return [Usd.TimeCode(lo + i) for i in range(n)]
    samples: set[float] = set(UsdGeom.Camera(camera).GetFocalLengthAttr().GetTimeSamples())
    p = camera
    while p and not p.IsPseudoRoot():
        x = UsdGeom.Xformable(p)
        if x:
            samples.update(x.GetTimeSamples())
        p = p.GetParent()
    times = sorted(samples)
    if times:
        return [Usd.TimeCode(t) for t in times]
    return [Usd.TimeCode.Default()]


def resolve_render_camera(stage: Usd.Stage, path: str) -> Usd.Prim:
    """The UsdGeom.Camera at `path`; VdError naming what is there otherwise."""
    prim = stage.GetPrimAtPath(path) if Sdf.Path.IsValidPathString(path) else None
    file = stage.GetRootLayer().identifier
    if not prim:
        raise VdError("no prim at the camera path (expected a Camera)", file=file, prim=path)
    if not prim.IsA(UsdGeom.Camera):
        raise VdError(f"expected a Camera, found {prim.GetTypeName() or 'an untyped prim'}",
                      file=file, prim=path)
    return prim


def render_frames(stage: Usd.Stage, camera: str, out_dir: str | os.PathLike[str], *,
                  frames: list[float] | None = None, size: tuple[int, int] | None = None,
                  ext: str = ".png", meshes: list[str] | None = None,
                  background=(0.12, 0.12, 0.14), columns: int | None = None,
                  thumb_width: int = 320, quiet: bool = True) -> RenderSummary:
    """Render the composed animation of `stage` through the camera prim at `camera` into
    `out_dir` (created if missing; its parent must exist): one image per time code
    (``frame.NNNN.png`` or ``.exr``) and ``contact_sheet.png`` (frames in a grid, labelled with
    their frame numbers, thumbnails `thumb_width` pixels wide)."""
    import time as _time

    from vdusd.cameras import camera_matrix_from_usd

    t0 = _time.perf_counter()
    cam_prim = resolve_render_camera(stage, camera)
    cam = UsdGeom.Camera(cam_prim)
    times = choose_render_frames(stage, cam_prim, frames)
    W, H = size if size else camera_image_size(cam, DEFAULT_WIDTH, times[0])
    folder = _prepare_folder(out_dir)
    draws = renderable_meshes(stage, times[0], meshes)
    if not draws:
        raise VdError("stage has no visible Mesh to render", file=stage.GetRootLayer().identifier)
    files, labels, thumbs = [], [], []
    cache = UsdGeom.XformCache()
    render_seconds = 0.0
    with Progress(len(times), "render", quiet=quiet) as progress:
        for i, tc in enumerate(times):
            r0 = _time.perf_counter()
            pts, tris, base = gather_world_points(draws, tc, cache)
            P = camera_matrix_from_usd(cam, tc, (W, H))
            colors = shade_triangles(pts, tris, P, base_color=base) if len(tris) else None
            res = rasterize(pts, tris, P, W, H, face_colors=colors, background=background)
            render_seconds += _time.perf_counter() - r0
            t = None if tc.IsDefault() else float(tc.GetValue())
            path = folder / frame_file_name(t, ext)
            write_image(path, res.rgb)
            files.append(str(path))
            labels.append("default" if t is None else f"{t:g}")
            img = to_uint8(res.rgb)
            thumbs.append(_thumb(img, thumb_width))
            progress.update(i + 1)
    sheet = contact_sheet(thumbs, labels, columns=columns)
    sheet_path = write_image(folder / "contact_sheet.png", sheet.image)
    total = _time.perf_counter() - t0
    return RenderSummary(str(folder), str(cam_prim.GetPath()), (W, H),
                         [None if tc.IsDefault() else float(tc.GetValue()) for tc in times],
                         files, str(sheet_path), [str(d.prim.GetPath()) for d in draws],
                         total, render_seconds / max(len(times), 1))


def _thumb(img: np.ndarray, width: int) -> np.ndarray:
    import cv2

    h, w = img.shape[:2]
    if w <= width:
        return img
    return cv2.resize(img, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)


def _prepare_folder(out_dir: str | os.PathLike[str]) -> Path:
    folder = Path(out_dir).absolute()
    if folder.exists() and not folder.is_dir():
        raise VdError("output path exists and is not a folder", file=str(folder))
    if not folder.parent.is_dir():
        raise VdError("the output folder's parent does not exist", file=str(folder))
    folder.mkdir(exist_ok=True)
    if not os.access(folder, os.W_OK):
        raise VdError("output folder is not writable", file=str(folder))
    return folder


def render_key_views(stage: Usd.Stage, out_dir: str | os.PathLike[str], *,
                     size: tuple[int, int] | None = None, ext: str = ".png",
                     background=(0.12, 0.12, 0.14), quiet: bool = True) -> dict:
    """Render every key pose of every view space through its key camera (the sample's own
    vd:camera, else its key view's) into `out_dir`: ``key.<keyView>.<sample>.png`` and
    ``key_views.png``, the renders under their sketches (vd:sketch, where authored) — the layout
    of the book's Fig. 3.12 (without any sketch, the renders alone in a grid). Image size: the
    key view's vd:imageSize when authored, else `size`, else 640 wide at the camera's aperture
    aspect. Key poses are read straight from the variant
    specs (no selection is switched). Samples without a camera are skipped and reported."""
    from vdusd.authoring.poses import read_pose_variants
    from vdusd.cameras import camera_matrix_from_usd
    from vdusd.eval.query import find_view_spaces
    from vdusd.guides import _resolve_sketch
    from vdusd.validation import pose_variant_set_name

    folder = _prepare_folder(out_dir)
    spaces = find_view_spaces(stage)
    if not spaces:
        raise VdError("stage has no VdViewSpace prims (no key views to render)",
                      file=stage.GetRootLayer().identifier)
    jobs = []
    skipped = []
    for vs in spaces:
        rel = vs.GetRelationship("vd:target")
        targets = rel.GetForwardedTargets() if rel else []
        mesh = stage.GetPrimAtPath(targets[0]) if targets else None
        if not mesh or not mesh.IsA(UsdGeom.Mesh):
            raise VdError("view space's vd:target is not a Mesh", prim=str(vs.GetPath()),
                          file=stage.GetRootLayer().identifier)
        for kv in vs.GetChildren():
            if not kv.IsA("VdKeyView"):
                continue
            krel = kv.GetRelationship("vd:camera")
            kcams = krel.GetForwardedTargets() if krel else []
            for sp in kv.GetChildren():
                if not sp.IsA("VdPoseSample"):
                    continue
                srel = sp.GetRelationship("vd:camera")
                scams = srel.GetForwardedTargets() if srel else []
                cam_path = (scams or kcams or [None])[0]
                cam = stage.GetPrimAtPath(cam_path) if cam_path else None
                if not cam or not cam.IsA(UsdGeom.Camera):
                    skipped.append(str(sp.GetPath()))
                    continue
                jobs.append((vs, mesh, kv, sp, cam))
    if not jobs:
        raise VdError("no pose sample has a key camera to render through",
                      file=stage.GetRootLayer().identifier)
    mesh_tris: dict[str, np.ndarray] = {}
    renders, sketches, labels, entries = [], [], [], []
    cache = UsdGeom.XformCache(Usd.TimeCode.Default())
    tc = Usd.TimeCode.Default()
    with Progress(len(jobs), "key views", quiet=quiet, unit="poses") as progress:
        for i, (_vs, mesh, kv, sp, cam) in enumerate(jobs):
            mp = str(mesh.GetPath())
            if mp not in mesh_tris:
                m = UsdGeom.Mesh(mesh)
                mesh_tris[mp] = triangulate(np.asarray(m.GetFaceVertexCountsAttr().Get()),
                                            np.asarray(m.GetFaceVertexIndicesAttr().Get()))
            pose = str(sp.GetAttribute("vd:pose").Get() or "")
            _names, arr = read_pose_variants(mesh, [pose], pose_variant_set_name(mesh))
            M = np.asarray(cache.GetLocalToWorldTransform(mesh), dtype=np.float64)
            pts = arr[0].astype(np.float64) @ M[:3, :3] + M[3, :3]
            img_size = kv.GetAttribute("vd:imageSize")
            isz = img_size.Get() if img_size and img_size.HasAuthoredValue() else None
            gcam = UsdGeom.Camera(cam)
            W, H = (int(isz[0]), int(isz[1])) if isz is not None else (
                size or camera_image_size(gcam, DEFAULT_WIDTH))
            P = camera_matrix_from_usd(gcam, tc, (W, H))
            color = DEFAULT_COLOR
            dc = UsdGeom.Mesh(mesh).GetDisplayColorPrimvar()
            if dc and dc.HasAuthoredValue() and dc.GetInterpolation() == UsdGeom.Tokens.constant:
                v = dc.Get()
                if v is not None and len(v):
                    color = tuple(float(c) for c in v[0])
            res = rasterize(pts, mesh_tris[mp], P, W, H, base_color=color, background=background)
            name = f"{kv.GetName()}.{sp.GetName()}"
            path = write_image(folder / f"key.{name}{ext}", res.rgb)
            sketch_path = _resolve_sketch(kv)
            sketch = None
            if sketch_path and os.path.isfile(sketch_path):
                sketch = read_image(sketch_path)
            renders.append(to_uint8(res.rgb))
            sketches.append(sketch)
            labels.append(name if len(list(kv.GetChildren())) > 1 else kv.GetName())
            entries.append({"keyView": str(kv.GetPath()), "sample": str(sp.GetPath()),
                            "pose": pose, "camera": str(cam.GetPath()), "file": str(path),
                            "sketch": sketch_path, "size": [W, H]})
            progress.update(i + 1)
    thumbs = [_thumb(r, 320) for r in renders]
    tw = max(t.shape[1] for t in thumbs)
    th = max(t.shape[0] for t in thumbs)
    if any(s is not None for s in sketches):
        sheet = paired_sheet([None if s is None else _thumb(s, 320) for s in sketches], thumbs,
                             labels, cell_size=(tw, th))
    else:  # no sketch anywhere: the renders alone, in a grid
        sheet = contact_sheet(thumbs, labels, cell_size=(tw, th))
    sheet_path = write_image(folder / "key_views.png", sheet.image)
    return {"folder": str(folder), "keyViews": entries, "sheet": str(sheet_path),
            "skipped": skipped}
