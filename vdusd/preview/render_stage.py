"""Preview renders of a composed stage: the baked animation through a shot camera, and every key
pose through its key camera beside its sketch (book Fig. 3.12).

Meshes are read from the composed stage at each time code (so a bake layer's time-sampled
``points`` are what is drawn), transformed to world space with their local-to-world transform at
that time, and rasterised with :mod:`vdusd.preview.raster` through the camera matrix of the USD
camera at that time (:func:`vdusd.camera.matrix.camera_matrix_from_usd`, world frame). Drawn: every
visible Mesh whose computed purpose is ``default`` or ``render`` (guides and proxies are left
out), in its constant ``displayColor`` when authored. Topology is read and triangulated once per
mesh.

Outputs are all or nothing: everything that can be checked (camera and projection at every
frame, meshes, topology, points at every frame; key views' targets, poses, cameras, sketches)
is checked before any file is written (:func:`plan_frames`, :func:`plan_key_views`), and files
are staged under hidden names and renamed into place only when the whole run has succeeded
(:class:`StagedOutputs`); on any failure no new file or folder is left behind and pre-existing
files are untouched. Errors name the stage's root layer, the prim and the time code.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from vdusd.atomic import check_output_path, temp_path
from vdusd.errors import VdError
from vdusd.preview.contact_sheet import contact_sheet, paired_sheet
from vdusd.preview.images import read_image, write_image
from vdusd.preview.raster import rasterize, shade_triangles, to_uint8, triangulate
from vdusd.progress import Progress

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
    (vertical / horizontal aperture) so pixels stay square. VdError (naming the stage's root
    layer and the camera) when an aperture is not finite and > 0."""
    ha = camera.GetHorizontalApertureAttr().Get(time)
    va = camera.GetVerticalApertureAttr().Get(time)
    ha = 20.955 if ha is None else float(ha)
    va = 15.2908 if va is None else float(va)
    for name, value in (("horizontalAperture", ha), ("verticalAperture", va)):
        if not (math.isfinite(value) and value > 0):
            prim = camera.GetPrim()
            raise VdError(f"{name} {value:g} at time {_tc_label(time)} must be finite and > 0",
                          file=prim.GetStage().GetRootLayer().identifier,
                          prim=str(prim.GetPath()))
    h = width * va / ha
    if not (math.isfinite(h) and h <= 16384):
        prim = camera.GetPrim()
        raise VdError(f"aperture aspect {va:g}/{ha:g} gives an image {width}x{h:g}; give --size",
                      file=prim.GetStage().GetRootLayer().identifier, prim=str(prim.GetPath()))
    return int(width), max(1, round(h))


def _plain(values) -> str:
    """Numbers as a plain nested list (6 significant digits), never numpy reprs."""
    return str(np.round(np.asarray(values, dtype=np.float64), 6).tolist())


def checked_camera_matrix(camera: UsdGeom.Camera, time: Usd.TimeCode,
                          image_size: tuple[int, int]) -> np.ndarray:
    """The camera's 3×4 world-to-pixel matrix at `time`
    (vdusd.camera.matrix.camera_matrix_from_usd),
    after checking its world transform is finite (USD would only warn) and that the result is
    finite; VdError naming the stage's root layer, the camera and the time otherwise."""
    from vdusd.camera import CameraMatrix

    prim = camera.GetPrim()
    file = prim.GetStage().GetRootLayer().identifier
    xf = np.asarray(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time),
                    dtype=np.float64)
    if not np.all(np.isfinite(xf)):
        raise VdError(f"the camera's world transform at time {_tc_label(time)} is not finite "
                      f"({_plain(xf)})", file=file, prim=str(prim.GetPath()))
    P = CameraMatrix.from_usd(camera, time, image_size).matrix
    if not np.all(np.isfinite(P)):
        raise VdError(f"the camera's projection at time {_tc_label(time)} is not finite "
                      f"(camera matrix {_plain(P)})", file=file, prim=str(prim.GetPath()))
    return P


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


def _frame_points(d: MeshDraw, time: Usd.TimeCode, file: str) -> np.ndarray | None:
    """The mesh's local points (n, 3) float64 at `time` (None when it has none then), checked
    against its triangles and for finite values; VdError naming the file, prim and time."""
    pts = UsdGeom.Mesh(d.prim).GetPointsAttr().Get(time)
    if pts is None or len(pts) == 0:
        return None
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    if d.triangles.size and int(d.triangles.max()) >= len(p):
        raise VdError(f"faceVertexIndices reach {int(d.triangles.max())} but points has "
                      f"{len(p)} entries at time {_tc_label(time)}", file=file,
                      prim=str(d.prim.GetPath()))
    bad = ~np.isfinite(p).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise VdError(f"points at time {_tc_label(time)} are not finite ({int(bad.sum())} of "
                      f"{len(p)}; point {i} is {_plain(p[i])})", file=file,
                      prim=str(d.prim.GetPath()))
    return p


def gather_world_points(draws: list[MeshDraw], time: Usd.TimeCode,
                        cache: UsdGeom.XformCache | None = None
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World-space points (N, 3) of every mesh at `time`, the concatenated triangles (T, 3) with
    point offsets and a (T, 3) per-triangle base colour. VdError (naming the stage's root layer,
    the prim and the time) when a mesh's points do not cover its faceVertexIndices or are not
    finite."""
    cache = cache or UsdGeom.XformCache(time)
    cache.SetTime(time)
    pts_all, tri_all, col_all = [], [], []
    offset = 0
    for d in draws:
        p = _frame_points(d, time, d.prim.GetStage().GetRootLayer().identifier)
        if p is None:
            continue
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
    from vdusd.eval.camera_sampling import xform_time_samples

    samples = set(UsdGeom.Camera(camera).GetFocalLengthAttr().GetTimeSamples())
    samples |= xform_time_samples(camera)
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


# --------------------------------------------------------------------------------------------
# all-or-nothing outputs


class StagedOutputs:
    """The files one run writes into a folder, all or nothing.

    Each file is written under a hidden temporary name (``.NAME.vdusd-tmp.HOST-PID.*``, see
    :meth:`path`) and renamed into place by :meth:`commit`; :meth:`abort` deletes the
    temporaries and, when this run created the folder, the folder. So a failure leaves no new
    file (and no new folder) behind and pre-existing files untouched. The folder is checked
    when the object is made (its parent must exist; it must be a writable folder if it exists)
    and created only when the first file is staged."""

    def __init__(self, out_dir: str | os.PathLike[str], stage=None) -> None:
        folder = Path(out_dir).absolute()
        self._stage = stage  # the input stage: no output may be one of its files
        if folder.exists() and not folder.is_dir():
            raise VdError("output path exists and is not a folder", file=str(folder))
        if not folder.parent.is_dir():
            raise VdError("the output folder's parent does not exist", file=str(folder))
        probe = folder if folder.exists() else folder.parent
        if not os.access(probe, os.W_OK):
            raise VdError("output folder is not writable", file=str(folder))
        self.folder = folder
        self.created = False
        self._pending: dict[str, Path] = {}

    def path(self, name: str) -> Path:
        """The temporary path to write the output file `name` to (it keeps the extension)."""
        if not self.folder.exists():
            self.folder.mkdir()
            self.created = True
        check_output_path(self.folder / name, stage=self._stage)  # never an input file
        tmp = temp_path(self.folder / name)  # swept by the next run if this one is killed
        self._pending[name] = tmp
        return tmp

    def final(self, name: str) -> Path:
        """Where the output file `name` will be after :meth:`commit`."""
        return self.folder / name

    def commit(self) -> None:
        """Rename every staged file into place."""
        for name, tmp in self._pending.items():
            os.replace(tmp, self.folder / name)
        self._pending.clear()

    def abort(self) -> None:
        """Delete the staged files, and the folder when this run created it (and it is empty)."""
        for tmp in self._pending.values():
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
        self._pending.clear()
        if self.created:
            with contextlib.suppress(OSError):
                self.folder.rmdir()
            self.created = False


@contextlib.contextmanager
def staged_outputs(out_dir: str | os.PathLike[str], stage=None) -> Iterator[StagedOutputs]:
    """A :class:`StagedOutputs` for `out_dir` (its files checked against the layers of the
    input `stage`), committed when the block succeeds and aborted when it raises
    (KeyboardInterrupt included)."""
    out = StagedOutputs(out_dir, stage)
    try:
        yield out
    except BaseException:
        out.abort()
        raise
    out.commit()


# --------------------------------------------------------------------------------------------
# frames through a shot camera


@dataclass
class FramePlan:
    """Everything `render` needs for the frames, validated before any file is written."""

    camera: Usd.Prim
    times: list[Usd.TimeCode]
    size: tuple[int, int]
    draws: list[MeshDraw]
    matrices: list[np.ndarray]


def plan_frames(stage: Usd.Stage, camera: str, *, frames: list[float] | None = None,
                size: tuple[int, int] | None = None, meshes: list[str] | None = None
                ) -> FramePlan:
    """Resolve and check everything the frame renders need, writing nothing: the camera and
    its projection at every time code, the meshes (`meshes`, else every visible one), their
    topology and their points at every time code. VdError (naming the file, prim and time)
    on the first problem."""
    file = stage.GetRootLayer().identifier
    cam_prim = resolve_render_camera(stage, camera)
    cam = UsdGeom.Camera(cam_prim)
    times = choose_render_frames(stage, cam_prim, frames)
    W, H = size if size else camera_image_size(cam, DEFAULT_WIDTH, times[0])
    draws = renderable_meshes(stage, times[0], meshes)
    if not draws:
        raise VdError("stage has no visible Mesh to render", file=file)
    matrices = []
    for tc in times:
        for d in draws:
            _frame_points(d, tc, file)
        matrices.append(checked_camera_matrix(cam, tc, (W, H)))
    return FramePlan(cam_prim, times, (int(W), int(H)), draws, matrices)


def draw_frames(stage: Usd.Stage, plan: FramePlan, outputs: StagedOutputs, *,
                ext: str = ".png", background=(0.12, 0.12, 0.14), columns: int | None = None,
                thumb_width: int = 320, quiet: bool = True) -> RenderSummary:
    """Rasterise the frames of `plan` and stage them (``frame.NNNN<ext>``) and
    ``contact_sheet.png`` in `outputs` (nothing is in place until it is committed)."""
    import time as _time

    t0 = _time.perf_counter()
    W, H = plan.size
    files, labels, thumbs = [], [], []
    cache = UsdGeom.XformCache()
    render_seconds = 0.0
    with Progress(len(plan.times), "render", quiet=quiet) as progress:
        for i, (tc, P) in enumerate(zip(plan.times, plan.matrices, strict=True)):
            r0 = _time.perf_counter()
            pts, tris, base = gather_world_points(plan.draws, tc, cache)
            colors = shade_triangles(pts, tris, P, base_color=base) if len(tris) else None
            res = rasterize(pts, tris, P, W, H, face_colors=colors, background=background)
            render_seconds += _time.perf_counter() - r0
            t = None if tc.IsDefault() else float(tc.GetValue())
            name = frame_file_name(t, ext)
            write_image(outputs.path(name), res.rgb)
            files.append(str(outputs.final(name)))
            labels.append("default" if t is None else f"{t:g}")
            thumbs.append(_thumb(to_uint8(res.rgb), thumb_width))
            progress.update(i + 1)
    sheet = contact_sheet(thumbs, labels, columns=columns)
    write_image(outputs.path("contact_sheet.png"), sheet.image)
    total = _time.perf_counter() - t0
    return RenderSummary(str(outputs.folder), str(plan.camera.GetPath()), (W, H),
                         [None if tc.IsDefault() else float(tc.GetValue()) for tc in plan.times],
                         files, str(outputs.final("contact_sheet.png")),
                         [str(d.prim.GetPath()) for d in plan.draws],
                         total, render_seconds / max(len(plan.times), 1))


def render_frames(stage: Usd.Stage, camera: str, out_dir: str | os.PathLike[str], *,
                  frames: list[float] | None = None, size: tuple[int, int] | None = None,
                  ext: str = ".png", meshes: list[str] | None = None,
                  background=(0.12, 0.12, 0.14), columns: int | None = None,
                  thumb_width: int = 320, quiet: bool = True) -> RenderSummary:
    """Render the composed animation of `stage` through the camera prim at `camera` into
    `out_dir` (created if missing; its parent must exist): one image per time code
    (``frame.NNNN.png`` or ``.exr``) and ``contact_sheet.png`` (frames in a grid, labelled with
    their frame numbers, thumbnails `thumb_width` pixels wide).

    Everything that can be checked is checked first (:func:`plan_frames`); the files appear
    only when every frame has rendered — on any failure no new file or folder is left behind
    and pre-existing files are untouched (:class:`StagedOutputs`)."""
    plan = plan_frames(stage, camera, frames=frames, size=size, meshes=meshes)
    with staged_outputs(out_dir, stage) as outputs:
        return draw_frames(stage, plan, outputs, ext=ext, background=background,
                           columns=columns, thumb_width=thumb_width, quiet=quiet)


def _thumb(img: np.ndarray, width: int) -> np.ndarray:
    import cv2

    h, w = img.shape[:2]
    if w <= width:
        return img
    return cv2.resize(img, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)


# --------------------------------------------------------------------------------------------
# key poses through their key cameras


@dataclass
class KeyViewJob:
    """One key pose to render, read and checked: world points (N, 3), triangles (T, 3), the
    key camera's P on a W×H image, the base colour and the sketch image (or None)."""

    key_view: Usd.Prim
    sample: Usd.Prim
    camera: Usd.Prim
    pose: str
    points: np.ndarray
    triangles: np.ndarray
    P: np.ndarray
    size: tuple[int, int]
    color: tuple[float, float, float]
    sketch_path: str | None
    sketch: np.ndarray | None


@dataclass
class KeyViewPlan:
    """The key poses to render and the pose samples skipped (no key camera)."""

    jobs: list[KeyViewJob]
    skipped: list[str]


def plan_key_views(stage: Usd.Stage, *, size: tuple[int, int] | None = None) -> KeyViewPlan:
    """Find, read and check every key pose of every view space and its key camera (the
    sample's own vd:camera, else its key view's), writing nothing. Image size: the key view's
    vd:imageSize when authored, else `size`, else 640 wide at the camera's aperture aspect.
    Key poses are read with the view space queries (vdusd.schema.query: what USD composes for
    each pose variant, no selection is switched); a view space driving several meshes shows
    them all in each key view's image. Sketches (vd:sketch) that exist are read. VdError
    (naming the file and prim) on the first problem; samples without a camera are skipped and
    listed."""
    from vdusd.eval.query import find_view_spaces, read_key_views, resolve_targets

    file = stage.GetRootLayer().identifier
    spaces = find_view_spaces(stage)
    if not spaces:
        raise VdError("stage has no VdViewSpace prims (no key views to render)", file=file)
    found = []
    skipped = []
    for vs in spaces:
        resolution = resolve_targets(vs, mesh_descendants=True)
        if resolution.problems or not resolution.targets:
            bad = resolution.problems[0] if resolution.problems else None
            what = ("no vd:target" if bad is None else
                    f"vd:target {bad.target} is "
                    f"{'missing' if bad.type_name is None else bad.type_name or 'a typeless prim'}")
            raise VdError(f"view space's vd:target is not a Mesh ({what})",
                          prim=str(vs.GetPath()), file=file)
        for kv in read_key_views(vs):
            for sp in kv.samples:
                cam_path = sp.camera or kv.camera
                cam = stage.GetPrimAtPath(cam_path) if cam_path else None
                if not cam or not cam.IsA(UsdGeom.Camera):
                    skipped.append(str(sp.path))
                    continue
                found.append((resolution.targets, kv, sp, cam))
    if not found:
        raise VdError("no pose sample has a key camera to render through", file=file)
    mesh_tris: dict[str, np.ndarray] = {}
    cache = UsdGeom.XformCache(Usd.TimeCode.Default())
    tc = Usd.TimeCode.Default()
    jobs = []
    for targets, kv, sp, cam in found:
        pose = sp.pose
        if not pose:
            raise VdError("vd:pose is empty, expected the name of a pose variant", file=file,
                          prim=str(sp.path))
        all_pts, all_tris, offset = [], [], 0
        for target in targets:
            mp = str(target.path)
            m = target.mesh
            if mp not in mesh_tris:
                counts = m.GetFaceVertexCountsAttr().Get()
                idx = m.GetFaceVertexIndicesAttr().Get()
                if counts is None or idx is None:
                    raise VdError("the key view mesh has no faceVertexCounts/faceVertexIndices",
                                  file=file, prim=mp)
                try:
                    mesh_tris[mp] = triangulate(np.asarray(counts), np.asarray(idx))
                except VdError as exc:
                    raise VdError(str(exc), file=file, prim=mp) from None
            tris = mesh_tris[mp]
            local = target.pose_points([pose])[0].astype(np.float64)
            if tris.size and int(tris.max()) >= len(local):
                raise VdError(f"pose {pose!r} has {len(local)} points but faceVertexIndices "
                              f"reach {int(tris.max())}", file=file, prim=mp)
            if not np.isfinite(local).all():
                i = int(np.flatnonzero(~np.isfinite(local).all(axis=1))[0])
                raise VdError(f"pose {pose!r} point {i} is not finite ({_plain(local[i])})",
                              file=file, prim=mp)
            M = np.asarray(cache.GetLocalToWorldTransform(target.prim), dtype=np.float64)
            all_pts.append(local @ M[:3, :3] + M[3, :3])
            all_tris.append(tris + offset)
            offset += len(local)
        pts = all_pts[0] if len(all_pts) == 1 else np.concatenate(all_pts)
        tris = all_tris[0] if len(all_tris) == 1 else np.concatenate(all_tris)
        isz = kv.image_size
        gcam = UsdGeom.Camera(cam)
        if isz is not None and not (isz[0] > 0 and isz[1] > 0):
            raise VdError(f"vd:imageSize {list(isz)} must be positive", file=file,
                          prim=str(kv.path))
        W, H = isz if isz is not None else (size or camera_image_size(gcam, DEFAULT_WIDTH))
        P = checked_camera_matrix(gcam, tc, (W, H))
        color = DEFAULT_COLOR
        dc = targets[0].mesh.GetDisplayColorPrimvar()
        if dc and dc.HasAuthoredValue() and dc.GetInterpolation() == UsdGeom.Tokens.constant:
            v = dc.Get()
            if v is not None and len(v):
                color = tuple(float(c) for c in v[0])
        sketch_path = kv.sketch
        sketch = read_image(sketch_path) if sketch_path and os.path.isfile(sketch_path) else None
        jobs.append(KeyViewJob(kv.prim, sp.prim, cam, pose, pts, tris, P, (W, H), color,
                               sketch_path, sketch))
    return KeyViewPlan(jobs, skipped)


def draw_key_views(plan: KeyViewPlan, outputs: StagedOutputs, *, ext: str = ".png",
                   background=(0.12, 0.12, 0.14), quiet: bool = True) -> dict:
    """Rasterise the key poses of `plan` and stage ``key.<keyView>.<sample><ext>`` and
    ``key_views.png`` (renders under their sketches, Fig. 3.12; without any sketch the renders
    alone in a grid) in `outputs`. Returns the summary dictionary of :func:`render_key_views`."""
    renders, sketches, labels, entries = [], [], [], []
    with Progress(len(plan.jobs), "key views", quiet=quiet, unit="poses") as progress:
        for i, job in enumerate(plan.jobs):
            W, H = job.size
            res = rasterize(job.points, job.triangles, job.P, W, H, base_color=job.color,
                            background=background)
            kv = job.key_view
            name = f"{kv.GetName()}.{job.sample.GetName()}"
            fname = f"key.{name}{ext}"
            write_image(outputs.path(fname), res.rgb)
            renders.append(to_uint8(res.rgb))
            sketches.append(job.sketch)
            labels.append(name if len(list(kv.GetChildren())) > 1 else kv.GetName())
            entries.append({"keyView": str(kv.GetPath()), "sample": str(job.sample.GetPath()),
                            "pose": job.pose, "camera": str(job.camera.GetPath()),
                            "file": str(outputs.final(fname)), "sketch": job.sketch_path,
                            "size": [W, H]})
            progress.update(i + 1)
    thumbs = [_thumb(r, 320) for r in renders]
    tw = max(t.shape[1] for t in thumbs)
    th = max(t.shape[0] for t in thumbs)
    if any(s is not None for s in sketches):
        sheet = paired_sheet([None if s is None else _thumb(s, 320) for s in sketches], thumbs,
                             labels, cell_size=(tw, th))
    else:  # no sketch anywhere: the renders alone, in a grid
        sheet = contact_sheet(thumbs, labels, cell_size=(tw, th))
    write_image(outputs.path("key_views.png"), sheet.image)
    return {"folder": str(outputs.folder), "keyViews": entries,
            "sheet": str(outputs.final("key_views.png")), "skipped": list(plan.skipped)}


def render_key_views(stage: Usd.Stage, out_dir: str | os.PathLike[str], *,
                     size: tuple[int, int] | None = None, ext: str = ".png",
                     background=(0.12, 0.12, 0.14), quiet: bool = True) -> dict:
    """Render every key pose of every view space through its key camera into `out_dir`:
    ``key.<keyView>.<sample>.png`` and ``key_views.png``, the renders under their sketches
    (vd:sketch, where authored) — the layout of the book's Fig. 3.12. See
    :func:`plan_key_views` for the cameras, image sizes and what is checked before any file is
    written; on any failure no new file or folder is left behind. Samples without a camera are
    skipped and reported."""
    plan = plan_key_views(stage, size=size)
    with staged_outputs(out_dir, stage) as outputs:
        return draw_key_views(plan, outputs, ext=ext, background=background, quiet=quiet)
