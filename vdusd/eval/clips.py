"""Chunked bakes as USD value clips, farm parts, and stitching parts into one clip set.

A long bake is written as *value clips*: one complete bake layer per chunk of frames, and three
small layers that make USD compose them as one animation. For ``-o OUT.usda`` (or .usdc/.usd)::

    OUT.usda                     the layer a shot sublayers (``--into``): the ``clips`` metadata
                                 on the anchor prim (the driven meshes' common ancestor), its
                                 subLayers = [./OUT.topology.usda], the time range, units and
                                 rates, and the provenance (customLayerData['vdusd'],
                                 layout "clipSet")
    OUT.topology.usda            the static opinions of the bake: the overs, attribute
                                 declarations, normals interpolation and indices, inert
                                 skinning, weights names (everything but time samples)
    OUT.manifest.usda            the attributes the clips hold time samples for (USD reads it
                                 instead of opening every clip)
    OUT.clips/OUT.0001-0048.usdc one bake layer per chunk, named by its first and last frame
    OUT.clips/OUT.0049-0096.usdc (``m0005`` for frame -5, ``12p5`` for 12.5), each a complete
                                 bake layer of its frames (it opens and composes on its own)

Every layer carries the stage's up axis, units and rates (a sublayer with another
timeCodesPerSecond would be rescaled). USD interpolates across clip boundaries (the samples
bracketing a time come from whichever clips hold them), so the composed values equal a single
bake at every frame and between frames.

A *part* (``vdusd bake --frames A:B -o part.usdc``, or :func:`bake_part`) is one bake layer of
some frames; :func:`stitch` assembles parts into the same layout, referencing the parts where
they are (relative asset paths) instead of ``OUT.clips/``. It refuses parts made from different
view spaces, cameras, settings or shots, parts that lack frames they claim, overlaps and gaps
(unless allowed: where parts overlap, the part that starts later wins from its first frame to its
last; frames in a gap are interpolated by USD between the neighbouring frames). Stitching is
idempotent: the same parts give byte-identical files.

Every set appears atomically (:class:`vdusd.output_guard.FileSet`): the files are written into a
temporary folder beside OUT and renamed into place, root last; a failure leaves the old files as
they were and no new one.

For distributed runs (Dask), :func:`prepare_chunks` plans once and gives picklable
:class:`ChunkTask` s; :func:`run_chunk` bakes one in any process; :meth:`ChunkedBake.finish`
assembles what they wrote.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Sdf, Vt

from vdusd import budget
from vdusd.errors import VdError
from vdusd.eval.bake import (
    BakePlan,
    BakeResult,
    bake_arrays,
    plan_bake,
    result_of,
    write_bake_layer,
)
from vdusd.output_guard import FileSet, active_guard
from vdusd.stage_io import open_layer

AUTO_CHUNK_MIN = 24
"""Fewest frames per chunk when a bake over the memory budget chunks by itself (one second at
24 fps): a budget that cannot hold that many frames refuses the bake, as before chunking."""
AUTO_CHUNK_SHARE = 0.5
"""Share of the memory budget one chunk may use when the chunk size is chosen automatically."""
LAYER_FIELDS = ("upAxis", "metersPerUnit", "timeCodesPerSecond", "framesPerSecond")
"""Layer metadata every layer of a clip set carries (the first part's)."""
COMPARED = (("viewSpace", "view spaces"), ("camera", "cameras"), ("meshes", "driven meshes"),
            ("settings", "blend settings"), ("mode", "output modes"),
            ("weights", "--weights settings"))
"""Provenance entries every part of a stitch must share, and what the refusal calls them."""


# ------------------------------------------------------------------------------------------
# layout


@dataclass(frozen=True)
class ClipSetLayout:
    """The files of a clip set written to `root` (see the module docstring)."""

    root: Path
    topology: Path
    manifest: Path
    clips_dir: Path

    @classmethod
    def of(cls, out: str | os.PathLike[str]) -> ClipSetLayout:
        root = Path(out).absolute()
        stem = root.stem
        return cls(root, root.with_name(f"{stem}.topology.usda"),
                   root.with_name(f"{stem}.manifest.usda"), root.with_name(f"{stem}.clips"))

    def clip_path(self, first: float, last: float) -> Path:
        """Where the chunk of frames `first`..`last` goes: ``OUT.clips/OUT.FIRST-LAST.usdc``."""
        return self.clips_dir / f"{self.root.stem}.{frame_label(first)}-{frame_label(last)}.usdc"

    def clip_paths(self, times: np.ndarray, ranges: Sequence[tuple[int, int]]) -> list[Path]:
        """The clip files of chunks `ranges` of frames `times`: :meth:`clip_path`, or
        ``OUT.c0001-0003.usdc`` (chunk 1 of 3) for every chunk when frames closer than the
        names' resolution would give two chunks one name."""
        paths = [self.clip_path(times[lo], times[hi - 1]) for lo, hi in ranges]
        if len(set(paths)) == len(paths):
            return paths
        n = len(ranges)
        return [self.clips_dir / f"{self.root.stem}.c{k + 1:04d}-{n:04d}.usdc"
                for k in range(n)]

    def own_clips(self) -> list[Path]:
        """Clip layers of an earlier set already in ``OUT.clips/`` (named as :meth:`clip_path`
        names them): what a new set replaces."""
        if not self.clips_dir.is_dir():
            return []
        pat = re.compile(rf"^{re.escape(self.root.stem)}\.c?[0-9mp]+-[0-9mp]+\.usdc$")
        return sorted(p for p in self.clips_dir.iterdir() if pat.match(p.name) and p.is_file())


def frame_label(frame: float) -> str:
    """A frame in a file name: 0048, m0005 (frame -5), 12p5 (frame 12.5)."""
    sign = "m" if frame < 0 else ""
    whole, _, fraction = f"{abs(float(frame)):.6f}".rstrip("0").rstrip(".").partition(".")
    return f"{sign}{int(whole):04d}" + (f"p{fraction}" if fraction else "")


def chunk_ranges(count: int, chunk: int) -> list[tuple[int, int]]:
    """[lo, hi) index ranges of `count` frames in chunks of `chunk` (the last may be shorter)."""
    return [(lo, min(lo + chunk, count)) for lo in range(0, count, chunk)]


def check_chunk(chunk: object, frame_count: int, *, file: str | None = None) -> int:
    """`chunk` as a frames-per-chunk count: VdError unless it is an integer from 1 to the
    bake's `frame_count`."""
    if isinstance(chunk, bool) or not isinstance(chunk, int | np.integer):
        raise VdError(f"--chunk {chunk!r} is not a whole number of frames", file=file)
    if chunk <= 0:
        raise VdError(f"--chunk {chunk} must be at least 1 frame", file=file)
    if chunk > frame_count:
        raise VdError(f"--chunk {chunk} is more than the bake's {frame_count} frame(s) (expected "
                      f"1..{frame_count})", file=file)
    return int(chunk)


# ------------------------------------------------------------------------------------------
# chunk sizes and the memory budget


def chunk_bytes(plan: BakePlan, frames: int) -> int:
    """Bytes a layer of `frames` frames of `plan` holds before it is saved (the budget's
    estimate: :func:`vdusd.budget.bake_bytes`; blend-shape bakes hold a few floats a frame)."""
    if getattr(plan, "mode", "points") != "points":
        poses = len(plan.query.data.pose_names)
        return budget.bake_bytes(1, plan.num_points, arrays=2 * poses) + frames * poses * 16
    return budget.bake_bytes(frames, plan.num_points, arrays=bake_arrays(plan.query))


def choose_chunk(plan: BakePlan, chunk: int | None) -> int | None:
    """Frames per clip for `plan`: `chunk` checked (:func:`check_chunk`) and its chunk checked
    against the budget; or, without `chunk`, None when the whole bake fits the budget, else
    the largest chunk using at most AUTO_CHUNK_SHARE of it (at least AUTO_CHUNK_MIN frames;
    VdError when even that does not fit), with a warning in ``plan.warnings``."""
    n = plan.frame_count
    file = str(plan.out_path)
    if chunk is not None:
        chunk = check_chunk(chunk, n, file=file)
        _require_times(plan, file)
        budget.check(chunk_bytes(plan, chunk), f"a chunk of {chunk} frame(s) x "
                     f"{plan.num_points} point(s)", "use a smaller --chunk")
        return chunk
    whole = chunk_bytes(plan, n)
    cap = budget.limit()
    if cap is None or whole <= cap:
        return None
    per_frame = max(1.0, (chunk_bytes(plan, 2) - chunk_bytes(plan, 1)))
    size = int(min(n, max(1, (cap * AUTO_CHUNK_SHARE - chunk_bytes(plan, 0)) // per_frame)))
    floor = min(n, AUTO_CHUNK_MIN)
    if size < floor or n == 1:
        # not even the smallest chunk fits: refused with the budget's own message
        budget.check_bake(n, plan.num_points, arrays=bake_arrays(plan.query))
    size = max(size, floor)
    _require_times(plan, file)
    layout = ClipSetLayout.of(plan.out_path)
    plan.warnings.append(
        f"a bake of {n} frames x {plan.num_points} points needs about "
        f"{budget.format_bytes(whole)}, more than the memory budget {budget.format_bytes(cap)}: "
        f"written as value clips of {size} frames ({layout.clips_dir.name}/, "
        f"{layout.topology.name}, {layout.manifest.name}) that {layout.root.name} composes")
    return size


def budget_gate(chunk: int | None, out: str | os.PathLike[str] | None = None):
    """The memory check :func:`plan_bake` runs before it samples the camera (its `budget`):
    with `chunk`, the chunk (checked by :func:`check_chunk`) must fit the budget; without, a
    bake over the budget passes when value clips of AUTO_CHUNK_MIN frames fit in
    AUTO_CHUNK_SHARE of it (:func:`choose_chunk` then picks the size), else it is refused
    before any big array, as an unchunked bake always was."""
    file = None if out is None else str(Path(out).absolute())

    def check(frames: int, points: int, *, arrays: int = 1) -> None:
        if chunk is not None:
            size = check_chunk(chunk, frames, file=file)
            budget.check(budget.bake_bytes(size, points, arrays=arrays),
                         f"a chunk of {size} frame(s) x {points} point(s)",
                         "use a smaller --chunk")
            return
        cap = budget.limit()
        whole = budget.bake_bytes(frames, points, arrays=arrays)
        if cap is None or whole <= cap:
            return
        floor = min(frames, AUTO_CHUNK_MIN)
        least = budget.bake_bytes(floor, points, arrays=arrays)
        if frames <= 1 or least > cap * AUTO_CHUNK_SHARE:
            budget.check(whole, f"a bake of {frames} frame(s) x {points} point(s)",
                         f"even value clips of {floor} frames need "
                         f"{budget.format_bytes(least)}: bake fewer frames (--frames A:B:STEP)")

    return check


def _require_times(plan: BakePlan, file: str) -> None:
    if not np.isfinite(np.asarray(plan.cam.times, dtype=float)).all():
        raise VdError("a chunked bake needs time-sampled frames (the camera has no time samples "
                      "and no --frames was given: nothing to split)", file=file)


# ------------------------------------------------------------------------------------------
# parts: reading and checking them


@dataclass
class PartInfo:
    """One part (a bake layer of some frames) as :func:`stitch` sees it."""

    path: Path
    record: dict
    """Its ``customLayerData['vdusd']``."""
    times: np.ndarray
    """The time codes it holds samples at (sorted)."""
    sampled: list[str]
    """Paths of its time-sampled attributes."""
    metadata: dict
    """Its LAYER_FIELDS."""
    order: int = 0

    @property
    def first(self) -> float:
        return float(self.times[0])

    @property
    def last(self) -> float:
        return float(self.times[-1])

    @property
    def step(self) -> float:
        return float(self.record.get("frameStep", 0.0) or 0.0)

    @property
    def name(self) -> str:
        return self.path.name


def _plain(value):
    """customLayerData values as plain Python (Vt arrays -> lists, dictionaries -> dicts)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, str | bool | int | float) or value is None:
        return value
    try:
        return [_plain(v) for v in value]
    except TypeError:
        return value


def _frames_text(times: np.ndarray, limit: int = 4) -> str:
    shown = ", ".join(f"{t:g}" for t in times[:limit])
    return shown + (f" … ({len(times)} frames)" if len(times) > limit else "")


def read_part(path: str | os.PathLike[str]) -> PartInfo:
    """Read and check one part: a layer ``vdusd bake`` wrote (its provenance names the view
    space, camera and frames), not a clip set's root, whose time-sampled attributes all hold
    the same frames, and exactly the frames its provenance records (first, last, count and
    step). VdError naming the file otherwise."""
    p = Path(path).absolute()
    layer = open_layer(p)
    record = _plain(dict(layer.customLayerData).get("vdusd", {}))
    file = str(p)
    if not isinstance(record, dict) or not {"viewSpace", "camera", "frames"} <= set(record):
        raise VdError("is not a vdusd bake layer (no customLayerData['vdusd'] naming its view "
                      "space, camera and frames): expected a part written by vdusd bake",
                      file=file)
    if record.get("layout") == "clipSet":
        raise VdError("is the root of a clip set, expected a part (a bake layer of some frames "
                      "written by vdusd bake --frames A:B)", file=file)
    record.setdefault("mode", "points")
    record.setdefault("weights", False)
    sampled: list[str] = []
    times: np.ndarray | None = None

    def visit(path: Sdf.Path) -> None:
        nonlocal times
        if not path.IsPropertyPath() or layer.GetNumTimeSamplesForPath(path) == 0:
            return
        t = np.asarray(layer.ListTimeSamplesForPath(path), dtype=float)
        if times is not None and not np.array_equal(t, times):
            missing = np.setdiff1d(times, t) if len(t) < len(times) else np.setdiff1d(t, times)
            raise VdError(f"{path} and {sampled[0]} hold different frames (e.g. "
                          f"{_frames_text(missing)}): an incomplete part", file=file)
        times = t
        sampled.append(str(path))

    layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    if times is None or not len(times):
        raise VdError("holds no time samples (expected a part of a time-sampled bake)",
                      file=file)
    declared = record.get("frames") or []
    count = int(record.get("frameCount", len(times)))
    step = float(record.get("frameStep", 0.0) or 0.0)
    if len(declared) == 2 and count >= 1:
        a, b = float(declared[0]), float(declared[1])
        if step > 0 and count > 1:
            expected = a + step * np.arange(count)
        else:
            expected = np.array([a, b][:count]) if count <= 2 else None
        tol = 1e-9 * max(1.0, abs(a), abs(b))
        if expected is not None:
            missing = expected[~np.isclose(expected[:, None], times[None, :], rtol=0,
                                           atol=tol).any(axis=1)]
            extra = times[~np.isclose(times[:, None], expected[None, :], rtol=0,
                                      atol=tol).any(axis=1)]
            if missing.size:
                raise VdError(f"misses frame(s) {_frames_text(missing)} of the {count} frames "
                              f"{a:g}..{b:g} it records ({len(times)} time samples of "
                              f"{sampled[0]}): an incomplete part, bake it again", file=file)
            if extra.size:
                raise VdError(f"holds frame(s) {_frames_text(extra)} outside the {count} frames "
                              f"{a:g}..{b:g} it records", file=file)
        elif len(times) != count or abs(times[0] - a) > tol or abs(times[-1] - b) > tol:
            raise VdError(f"holds {len(times)} frames {times[0]:g}..{times[-1]:g} where it "
                          f"records {count} frames {a:g}..{b:g}: an incomplete part", file=file)
    meta = {"upAxis": layer.pseudoRoot.GetInfo("upAxis")
            if layer.pseudoRoot.HasInfo("upAxis") else None,
            "metersPerUnit": layer.pseudoRoot.GetInfo("metersPerUnit")
            if layer.pseudoRoot.HasInfo("metersPerUnit") else None,
            "timeCodesPerSecond": layer.timeCodesPerSecond,
            "framesPerSecond": layer.framesPerSecond}
    return PartInfo(p, record, times, sampled, meta)


def check_compatible(parts: Sequence[PartInfo]) -> list[str]:
    """VdError naming two parts when they differ in view space, camera, driven meshes, blend
    settings, mode, weights, frame step, rates, units or up axis, or come from differently
    named shot files; returns warnings (same shot file names in other folders, other vdusd
    versions)."""
    warnings: list[str] = []
    first = parts[0]
    for other in parts[1:]:
        pair = f"parts {first.name} and {other.name}"
        for key, what in COMPARED:
            a, b = first.record.get(key), other.record.get(key)
            if a != b:
                shown = (f" ({a} vs {b})" if len(str(a)) + len(str(b)) < 120 else "")
                raise VdError(f"{pair} were baked from different {what}{shown}: stitch parts of "
                              "one bake", file=str(other.path))
        for key in LAYER_FIELDS:
            a, b = first.metadata.get(key), other.metadata.get(key)
            if a != b:
                raise VdError(f"{pair} have different {key} ({a} vs {b}): stitch parts of one "
                              "bake", file=str(other.path))
        sa, sb = first.step, other.step
        if sa > 0 and sb > 0 and not math.isclose(sa, sb, rel_tol=1e-9):
            raise VdError(f"{pair} were baked with different frame steps ({sa:g} vs {sb:g})",
                          file=str(other.path))
        src_a = [Path(s).name for s in first.record.get("sourceLayers", [])]
        src_b = [Path(s).name for s in other.record.get("sourceLayers", [])]
        if src_a != src_b:
            raise VdError(f"{pair} were baked from different shots ({', '.join(src_a[:2])} vs "
                          f"{', '.join(src_b[:2])}): stitch parts of one bake",
                          file=str(other.path))
        if first.record.get("sourceLayers") != other.record.get("sourceLayers"):
            msg = (f"{pair} name their shot's layers in different folders (farm machines "
                   "mounting the shot elsewhere?); stitching them as one bake")
            if msg not in warnings:
                warnings.append(msg)
        if first.record.get("version") != other.record.get("version"):
            warnings.append(f"{pair} were baked by vdusd {first.record.get('version')} and "
                            f"{other.record.get('version')}")
        if set(first.sampled) != set(other.sampled):
            diff = sorted(set(first.sampled) ^ set(other.sampled))
            raise VdError(f"{pair} hold different animated attributes (e.g. {diff[0]}): stitch "
                          "parts of one bake", file=str(other.path))
    return warnings


@dataclass
class Coverage:
    """Which part gives each frame of a stitched set."""

    frames: np.ndarray
    """Every frame some part holds (sorted, unique)."""
    active: list[tuple[float, int]]
    """The clip set's ``active`` entries: (first frame, part index) at each change of part."""
    gaps: list[tuple[float, float]]
    """(last frame before, first frame after) of each gap."""
    overlaps: list[tuple[int, int, float, float]]
    """(part a, part b, first, last frame both hold) of each overlap."""
    step: float


def coverage(parts: Sequence[PartInfo]) -> Coverage:
    """The frames of `parts` and who gives each: where parts overlap, the part that starts
    later wins (ties: the one given later) from its first frame to its last; gaps are spans
    between consecutive frames longer than the parts' frame step."""
    steps = [p.step for p in parts if p.step > 0]
    step = min(steps) if steps else 0.0
    frames = np.unique(np.concatenate([p.times for p in parts]))
    scale = 1e-9 * max(1.0, float(np.abs(frames).max()))
    owner = np.full(len(frames), -1)
    rank = sorted(range(len(parts)), key=lambda i: (parts[i].first, parts[i].order))
    for i in rank:  # later-starting parts overwrite
        inside = (frames >= parts[i].first - scale) & (frames <= parts[i].last + scale)
        owner[inside] = i
    active = [(float(frames[k]), int(owner[k])) for k in range(len(frames))
              if k == 0 or owner[k] != owner[k - 1]]
    overlaps = []
    for x, i in enumerate(rank):
        for j in rank[x + 1:]:
            lo, hi = max(parts[i].first, parts[j].first), min(parts[i].last, parts[j].last)
            if lo <= hi + scale:
                overlaps.append((i, j, lo, hi))
    gaps = []
    if step > 0 and len(frames) > 1:
        d = np.diff(frames)
        for k in np.flatnonzero(d > step * (1 + 1e-6) + scale):
            gaps.append((float(frames[k]), float(frames[k + 1])))
    return Coverage(frames, active, gaps, overlaps, step)


# ------------------------------------------------------------------------------------------
# writing a clip set


@dataclass
class StitchResult:
    """What :func:`stitch` (or a chunked bake) wrote."""

    path: Path
    """The clip set's root layer (what a shot sublayers)."""
    files: list[Path]
    """Every file written: root, topology, manifest (and the clips of a chunked bake)."""
    clips: list[Path]
    """The clip layers the set composes, in frame order."""
    frames: np.ndarray
    """Every frame the clips hold."""
    warnings: list[str] = field(default_factory=list)
    gaps: list[tuple[float, float]] = field(default_factory=list)
    overlaps: list[tuple[str, str, float, float]] = field(default_factory=list)


def _relative(target: Path, base: Path) -> str:
    rel = Path(os.path.relpath(target, base)).as_posix()
    return rel if rel.startswith(".") else f"./{rel}"


def _copy_metadata(src: dict, layer: Sdf.Layer) -> None:
    if src.get("upAxis") is not None:
        layer.pseudoRoot.SetInfo("upAxis", src["upAxis"])
    if src.get("metersPerUnit") is not None:
        layer.pseudoRoot.SetInfo("metersPerUnit", src["metersPerUnit"])
    layer.timeCodesPerSecond = src["timeCodesPerSecond"]
    layer.framesPerSecond = src["framesPerSecond"]


def _anchors(sampled: Sequence[str]) -> list[Sdf.Path]:
    """Prims to author the clip metadata on: the deepest common ancestor of every animated
    attribute's prim, or each top-level prim when they share none."""
    prims = [Sdf.Path(p).GetPrimPath() for p in sampled]
    common = prims[0]
    for p in prims[1:]:
        while not p.HasPrefix(common):
            common = common.GetParentPath()
    if common != Sdf.Path.absoluteRootPath:
        return [common]
    roots = sorted({p.GetPrefixes()[0] for p in prims})
    return roots


def _write_topology(src: Path, dst: Path, meta: dict) -> None:
    """Every spec of the part `src` without its time samples (the static opinions), with the
    layer metadata `meta` and the part's default prim."""
    part = Sdf.Layer.FindOrOpen(str(src))
    layer = Sdf.Layer.CreateNew(str(dst))
    _copy_metadata(meta, layer)
    if part.HasDefaultPrim():
        layer.defaultPrim = part.defaultPrim

    def value(spec_type, field_name, *rest) -> bool:
        return field_name != "timeSamples"

    def children(*rest) -> bool:
        return True

    for prim in part.rootPrims:
        Sdf.CopySpec(part, prim.path, layer, prim.path, value, children)
    layer.customLayerData = {"vdusd": {"layout": "topology",
                                       "viewSpace": part.customLayerData["vdusd"]["viewSpace"]}}
    if not layer.Save():
        raise VdError("USD could not write the topology layer", file=str(dst))


def _write_manifest(src: Path, sampled: Sequence[str], dst: Path) -> None:
    """The clip manifest: a declaration (type, variability) of each animated attribute."""
    part = Sdf.Layer.FindOrOpen(str(src))
    layer = Sdf.Layer.CreateNew(str(dst))
    for path in sampled:
        a = part.GetAttributeAtPath(Sdf.Path(path))
        prim = Sdf.CreatePrimInLayer(layer, a.path.GetPrimPath())
        prim.specifier = Sdf.SpecifierOver
        Sdf.AttributeSpec(prim, a.name, a.typeName, a.variability)
    if not layer.Save():
        raise VdError("USD could not write the clip manifest", file=str(dst))


def _vt(value):
    """customLayerData values USD can write in any format: lists as Vt arrays (strings, ints,
    doubles), dictionaries converted entry by entry."""
    if isinstance(value, dict):
        return {k: _vt(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        if all(isinstance(v, str) for v in value):
            return Vt.StringArray(list(value))
        if all(isinstance(v, int) and not isinstance(v, bool) for v in value):
            return Vt.IntArray(list(value))
        return Vt.DoubleArray([float(v) for v in value])
    return value


def _write_root(dst: Path, layout: ClipSetLayout, parts: Sequence[PartInfo],
                assets: Sequence[str], cov: Coverage, extra: dict) -> None:
    first = parts[0]
    layer = Sdf.Layer.CreateNew(str(dst))
    _copy_metadata(first.metadata, layer)
    layer.startTimeCode, layer.endTimeCode = float(cov.frames[0]), float(cov.frames[-1])
    part_layer = Sdf.Layer.FindOrOpen(str(first.path))
    if part_layer.HasDefaultPrim():
        layer.defaultPrim = part_layer.defaultPrim
    layer.subLayerPaths = [_relative(layout.topology, layout.root.parent)]
    record = dict(first.record)
    for key in ("chunkOf",):
        record.pop(key, None)
    record.update({
        "layout": "clipSet",
        "frames": Vt.DoubleArray([float(cov.frames[0]), float(cov.frames[-1])]),
        "frameCount": len(cov.frames), "frameStep": cov.step,
        "chunks": len(parts), "chunkSize": max(len(p.times) for p in parts),
        "workers": int(max(int(p.record.get("workers", 1)) for p in parts)),
        "parts": Vt.StringArray(list(assets)),
        "gaps": len(cov.gaps), "overlaps": len(cov.overlaps),
    })
    record.update(extra)
    layer.customLayerData = {"vdusd": _vt(record)}
    manifest = _relative(layout.manifest, layout.root.parent)
    active = Vt.Vec2dArray([(t, float(i)) for t, i in cov.active])
    lo, hi = float(cov.frames[0]), float(cov.frames[-1])
    times = Vt.Vec2dArray([(lo, lo), (hi, hi)] if hi > lo else [(lo, lo)])
    for anchor in _anchors(first.sampled):
        spec = Sdf.CreatePrimInLayer(layer, anchor)
        spec.specifier = Sdf.SpecifierOver
        spec.SetInfo("clips", {"default": {
            "assetPaths": Sdf.AssetPathArray([Sdf.AssetPath(a) for a in assets]),
            "primPath": str(anchor),
            "active": active,
            "times": times,
            "manifestAssetPath": Sdf.AssetPath(manifest),
        }})
    if not layer.Save():
        raise VdError("USD could not write the clip set's root layer", file=str(dst))


def _check_same_rigs(parts: Sequence[PartInfo]) -> None:
    """Blend-shape parts share one rig only when they blend the same poses (each part's rig
    holds the poses its own frames use): VdError naming two parts whose rigs differ."""
    def channels(part: PartInfo) -> dict[str, list[str]]:
        layer = Sdf.Layer.FindOrOpen(str(part.path))
        out = {}
        for path in part.sampled:
            spec = layer.GetAttributeAtPath(Sdf.Path(path))
            owner = spec.owner if spec is not None else None
            names = owner.attributes.get("blendShapes") if owner is not None else None
            if names is not None and names.default is not None:
                out[str(owner.path)] = list(names.default)
        return out

    first = channels(parts[0])
    for other in parts[1:]:
        if channels(other) != first:
            raise VdError(f"parts {parts[0].name} and {other.name} hold different blend-shape "
                          "rigs (their frames use different poses): bake blend-shape bakes in "
                          "chunks with vdusd bake --chunk, or stitch points parts",
                          file=str(other.path))


def _assemble(fileset: FileSet, layout: ClipSetLayout, parts: list[PartInfo],
              asset_of: list[Path], *, allow_gaps: bool, allow_overlaps: bool,
              extra: dict, topology_written: bool = False) -> StitchResult:
    """Check `parts`, write topology (unless `topology_written`: a blend-shape rig the
    chunked bake wrote), manifest and root into `fileset` (clips referenced at `asset_of`,
    their final paths) and commit the set."""
    warnings = check_compatible(parts)
    if parts[0].record.get("mode") == "blendshapes" and not topology_written:
        _check_same_rigs(parts)
    cov = coverage(parts)
    if cov.overlaps and not allow_overlaps:
        i, j, lo, hi = cov.overlaps[0]
        raise VdError(f"parts {parts[i].name} ({parts[i].first:g}..{parts[i].last:g}) and "
                      f"{parts[j].name} ({parts[j].first:g}..{parts[j].last:g}) overlap at frames "
                      f"{lo:g}..{hi:g} (--allow-overlaps: the later-starting part wins there)",
                      file=str(parts[j].path))
    if cov.gaps and not allow_gaps:
        a, b = cov.gaps[0]
        before = next(p.name for p in parts if np.isclose(p.times, a).any())
        after = next(p.name for p in parts if np.isclose(p.times, b).any())
        raise VdError(f"no part holds the frames between {a:g} ({before}) and {b:g} ({after}) "
                      f"at step {cov.step:g}: a part is missing (--allow-gaps: USD interpolates "
                      "them)", file=str(parts[0].path))
    for a, b in cov.gaps:
        warnings.append(f"frames between {a:g} and {b:g} are in no part: USD interpolates them")
    for i, j, lo, hi in cov.overlaps:
        winner = parts[j] if parts[j].first >= parts[i].first else parts[i]
        warnings.append(f"parts {parts[i].name} and {parts[j].name} overlap at frames "
                        f"{lo:g}..{hi:g}: {winner.name} gives them")
    base = layout.root.parent
    assets = [_relative(a, base) for a in asset_of]
    if not topology_written:
        _write_topology(parts[0].path, fileset.add(layout.topology), parts[0].metadata)
    _write_manifest(parts[0].path, parts[0].sampled, fileset.add(layout.manifest))
    _write_root(fileset.add(layout.root), layout, parts, assets, cov, extra)
    stale = [p for p in layout.own_clips() if p not in set(asset_of)]
    files = fileset.commit(stale=stale)
    if layout.clips_dir.is_dir() and not any(layout.clips_dir.iterdir()):
        layout.clips_dir.rmdir()
    return StitchResult(layout.root, files, list(asset_of), cov.frames, warnings, cov.gaps,
                        [(parts[i].name, parts[j].name, lo, hi) for i, j, lo, hi in cov.overlaps])


def stitch(parts: Sequence[str | os.PathLike[str]], out: str | os.PathLike[str], *,
           allow_gaps: bool = False, allow_overlaps: bool = False,
           provenance: dict | None = None) -> StitchResult:
    """Assemble the bake layers `parts` (farm tasks' ``vdusd bake --frames A:B`` outputs, any
    order) into a value-clip set at `out` (see the module docstring) that references them where
    they are. Refuses (VdError naming the parts) parts of different view spaces, cameras,
    settings, modes or shots, parts missing frames they record, overlaps (unless
    `allow_overlaps`: the later-starting part wins) and gaps (unless `allow_gaps`: USD
    interpolates the missing frames). `provenance` adds entries to the root's record (e.g.
    ``{"workers": 4}``). Idempotent: the same parts give the same files."""
    if not parts:
        raise VdError("no parts to stitch (expected bake layers written by vdusd bake --frames)")
    layout = ClipSetLayout.of(out)
    guard = active_guard()
    infos = []
    seen: dict[Path, int] = {}
    for k, p in enumerate(parts):
        info = read_part(p)
        real = info.path.resolve()
        if real in seen:
            raise VdError(f"is given twice (parts {seen[real] + 1} and {k + 1})",
                          file=str(info.path))
        seen[real] = k
        info.order = k
        guard.add_file(info.path, "a part to stitch")
        infos.append(info)
    if layout.root.suffix not in (".usd", ".usda", ".usdc"):
        raise VdError("output must end in .usd, .usda or .usdc", file=str(layout.root))
    for a in (layout.root, layout.topology, layout.manifest):
        guard.check(a)
    order = sorted(range(len(infos)), key=lambda i: (infos[i].first, infos[i].order))
    infos = [infos[i] for i in order]
    for k, info in enumerate(infos):
        info.order = order[k]
    with FileSet(layout.root) as fileset:
        return _assemble(fileset, layout, infos, [i.path for i in infos],
                         allow_gaps=allow_gaps, allow_overlaps=allow_overlaps,
                         extra=dict(provenance or {}))


# ------------------------------------------------------------------------------------------
# chunked bakes: one plan, chunk by chunk; and the same as independent tasks


@dataclass(frozen=True)
class ChunkTask:
    """One chunk of a chunked bake as a picklable task (paths and strings only): bake frames
    `frames` of `view_space` along `camera` on the stage `stage` into `out`."""

    stage: str
    view_space: str
    camera: str
    frames: tuple[float, ...]
    out: str
    mode: str = "points"
    weights: bool = False
    index: int = 0
    count: int = 1


def bake_part(stage_path: str | os.PathLike[str], view_space: str, camera: str,
              frames: str | Sequence[float], out: str | os.PathLike[str], *,
              mode: str = "points", weights: bool = False, quiet: bool = True,
              provenance: dict | None = None) -> Path:
    """Bake frames `frames` (``"A:B[:STEP]"`` or time codes) of the view space at the prim
    path `view_space` along the camera prim path `camera` of the stage file `stage_path` into
    the bake layer `out` (a *part*: what ``vdusd bake --frames A:B -o out`` writes). All
    arguments are paths and strings, so it runs in any worker process. Returns `out`."""
    from vdusd.eval.camera_sampling import parse_frames
    from vdusd.stage_io import open_stage

    stage = open_stage(stage_path)
    times = parse_frames(frames) if isinstance(frames, str) else [float(f) for f in frames]
    prim = stage.GetPrimAtPath(view_space) if Sdf.Path.IsValidPathString(view_space) else None
    if not prim:
        raise VdError("no prim at the view space path (expected a VdViewSpace)",
                      file=str(stage_path), prim=view_space)
    kwargs = {} if mode == "points" else {"mode": mode}
    plan = plan_bake(prim, camera, out, frames=times, weights=weights, **kwargs)
    plan.provenance.update(provenance or {})
    return write_bake_layer(plan, 0, plan.frame_count, quiet=quiet)


def _write_weights_clip(plan: BakePlan, rig, lo: int, hi: int, out: Path, quiet: bool
                        ) -> Path:
    """A blend-shape clip: the header and frames ``[lo, hi)``'s weights of `plan` (the rig is
    in the set's topology layer), written atomically."""
    from vdusd.atomic import atomic_output
    from vdusd.eval.bake import write_header
    from vdusd.eval.blendshapes import write_weights

    with atomic_output(out, stage=plan.stage) as tmp:
        tmp.unlink()
        layer = Sdf.Layer.CreateNew(str(tmp))
        write_header(layer, plan, lo, hi, out)
        write_weights(layer, plan, rig, lo, hi, quiet=quiet)
        if not layer.Save():
            raise VdError("USD could not write the clip layer", file=str(out))
        del layer
    return out


def run_chunk(task: ChunkTask) -> str:
    """Bake one :class:`ChunkTask` (in any process); returns the file it wrote. Points mode
    only: a blend-shape bake's clips share the whole plan's rig, so they are written from one
    plan (:meth:`ChunkedBake.write_serial`; a few floats per frame)."""
    if task.mode != "points":
        raise VdError("blend-shape chunks share one rig and are written from one plan "
                      "(ChunkedBake.write_serial), not as separate tasks", file=task.out)
    return str(bake_part(task.stage, task.view_space, task.camera, list(task.frames), task.out,
                         mode=task.mode, weights=task.weights,
                         provenance={"chunkOf": Vt.IntArray([task.index + 1, task.count])}))


@dataclass
class ChunkedBake:
    """A chunked bake in progress: its plan, its chunks as tasks writing into a temporary
    folder beside the output, and the file set that makes them appear together."""

    plan: BakePlan
    layout: ClipSetLayout
    chunk: int
    ranges: list[tuple[int, int]]
    tasks: list[ChunkTask]
    fileset: FileSet
    rig_written: bool = False

    def write_serial(self, quiet: bool = True) -> list[Path]:
        """Write every chunk in this process from the one plan (bounded memory: one chunk's
        layer at a time). In blend-shape mode the rig (the whole plan's used poses) goes into
        the topology layer once and each clip holds only its frames' weights."""
        written = []
        rig = self._write_rig() if self.plan.mode == "blendshapes" else None
        for (lo, hi), task in zip(self.ranges, self.tasks, strict=True):
            self.plan.provenance["chunkOf"] = Vt.IntArray([task.index + 1, task.count])
            if rig is None:
                written.append(write_bake_layer(self.plan, lo, hi, out_path=Path(task.out),
                                                quiet=quiet))
            else:
                written.append(_write_weights_clip(self.plan, rig, lo, hi, Path(task.out),
                                                   quiet))
        self.plan.provenance.pop("chunkOf", None)
        return written

    def _write_rig(self):
        """The blend-shape rig of the whole plan, authored into the set's topology layer."""
        from vdusd.eval.bake import write_header
        from vdusd.eval.blendshapes import author_rig

        path = self.fileset.add(self.layout.topology)
        layer = Sdf.Layer.CreateNew(str(path))
        write_header(layer, self.plan, 0, self.plan.frame_count, self.layout.topology)
        layer.customLayerData = {"vdusd": {"layout": "topology", "mode": "blendshapes",
                                           "viewSpace": str(self.plan.query.prim.GetPath())}}
        rig = author_rig(layer, self.plan)
        if not layer.Save():
            raise VdError("USD could not write the topology layer", file=str(path))
        self.rig_written = True
        return rig

    def finish(self, *, workers: int = 1, extra: dict | None = None) -> StitchResult:
        """Check the chunks the tasks wrote and commit the clip set (root, topology, manifest
        and the clips) into place at once."""
        try:
            parts = []
            for k, task in enumerate(self.tasks):
                info = read_part(task.out)
                info.order = k
                parts.append(info)
            record = {"workers": int(workers), "chunkSize": self.chunk}
            record.update(extra or {})
            finals = self.layout.clip_paths(np.asarray(self.plan.cam.times, dtype=float),
                                            self.ranges)
            result = _assemble(self.fileset, self.layout, parts, finals, allow_gaps=False,
                               allow_overlaps=False, extra=record,
                               topology_written=self.rig_written)
        except BaseException:
            self.fileset.discard()
            raise
        result.warnings[:0] = self.plan.warnings
        return result

    def discard(self) -> None:
        """Remove what the chunks wrote (nothing of the output appears)."""
        self.fileset.discard()


def prepare_chunks(stage_path: str | os.PathLike[str] | None, view_space, camera, out,
                   chunk: int | None, *, frames: Sequence[float] | None = None,
                   mode: str = "points", weights: bool = False,
                   plan: BakePlan | None = None) -> ChunkedBake:
    """Plan a chunked bake once (every check, the weights of every frame) and return its
    :class:`ChunkedBake`: the chunks of `chunk` frames (None: chosen by the memory budget, see
    :func:`choose_chunk`) as :class:`ChunkTask` s writing into a temporary folder beside `out`.
    Run them (:meth:`ChunkedBake.write_serial`, or :func:`run_chunk` in worker processes),
    then :meth:`ChunkedBake.finish`. `view_space` and `camera` are prim paths of the stage
    file `stage_path` (or prims / schema objects when `plan` is given or `stage_path` is
    None)."""
    if plan is None:
        if stage_path is not None:
            from vdusd.stage_io import open_stage

            stage = open_stage(stage_path)
            vs = stage.GetPrimAtPath(str(view_space)) \
                if Sdf.Path.IsValidPathString(str(view_space)) else None
            if not vs:
                raise VdError("no prim at the view space path (expected a VdViewSpace)",
                              file=str(stage_path), prim=str(view_space))
            view_space = vs
        kwargs = {} if mode == "points" else {"mode": mode}
        gate = budget_gate(chunk, out) if mode == "points" else False
        plan = plan_bake(view_space, camera, out, frames=frames, weights=weights, budget=gate,
                         **kwargs)
    size = choose_chunk(plan, chunk)
    if size is None:
        size = plan.frame_count
    layout = ClipSetLayout.of(plan.out_path)
    if layout.root.suffix not in (".usd", ".usda", ".usdc"):
        raise VdError("output must end in .usd, .usda or .usdc", file=str(layout.root))
    ranges = chunk_ranges(plan.frame_count, size)
    guard = active_guard(plan.stage)
    for a in (layout.root, layout.topology, layout.manifest):
        guard.check(a)
    fileset = FileSet(layout.root, stage=plan.stage)
    try:
        stage_file = stage_path if stage_path is not None else \
            plan.stage.GetRootLayer().realPath
        times = np.asarray(plan.cam.times, dtype=float)
        tasks = []
        for k, ((lo, hi), final) in enumerate(zip(ranges, layout.clip_paths(times, ranges),
                                                  strict=True)):
            tmp = fileset.add(final)
            tasks.append(ChunkTask(str(stage_file), str(plan.query.prim.GetPath()),
                                   str(plan.cam.camera), tuple(float(t) for t in times[lo:hi]),
                                   str(tmp), getattr(plan, "mode", "points"), plan.weights, k,
                                   len(ranges)))
    except BaseException:
        fileset.discard()
        raise
    return ChunkedBake(plan, layout, size, ranges, tasks, fileset)


@dataclass
class ChunkedBakeResult(BakeResult):
    """A :class:`BakeResult` of a bake written as value clips."""

    files: list[Path] = field(default_factory=list)
    clips: list[Path] = field(default_factory=list)
    chunk: int = 0


def write_chunked(plan: BakePlan, chunk: int | None, *, quiet: bool = True,
                  ) -> ChunkedBakeResult:
    """Write `plan` as a value-clip set in chunks of `chunk` frames (None: chosen by the
    budget), chunk by chunk in this process; the set appears at once."""
    job = prepare_chunks(None, None, None, None, chunk, plan=plan)
    try:
        job.write_serial(quiet=quiet)
    except BaseException:
        job.discard()
        raise
    done = job.finish()
    res = result_of(plan, done.path)
    out = ChunkedBakeResult(**res.__dict__, files=done.files, clips=done.clips, chunk=job.chunk)
    out.warnings = list(dict.fromkeys(out.warnings + done.warnings))
    return out


def bake_chunked(view_space, camera, out, chunk: int | None = None, *,
                 frames: list[float] | None = None, weights: bool = False, quiet: bool = True,
                 mode: str = "points") -> BakeResult:
    """:func:`vdusd.eval.bake.bake` with value clips: plan once; with `chunk` write clips of
    `chunk` frames; without, a single layer when the bake fits the memory budget, else clips
    of a size the budget allows (with a warning saying so)."""
    kwargs = {} if mode == "points" else {"mode": mode}
    # a blend-shape bake holds a few floats per frame: unchunked, the rig's own estimate
    # (poses x points) is its budget, and it never needs to chunk itself
    gate = budget_gate(chunk, out) if mode == "points" else chunk is None
    plan = plan_bake(view_space, camera, out, frames=frames, weights=weights, budget=gate,
                     **kwargs)
    size = choose_chunk(plan, chunk) if mode == "points" or chunk is not None else None
    if size is None:
        write_bake_layer(plan, 0, plan.frame_count, quiet=quiet)
        return result_of(plan)
    return write_chunked(plan, size, quiet=quiet)


__all__ = [
    "AUTO_CHUNK_MIN",
    "ChunkTask",
    "ChunkedBake",
    "ChunkedBakeResult",
    "ClipSetLayout",
    "Coverage",
    "PartInfo",
    "StitchResult",
    "bake_chunked",
    "bake_part",
    "budget_gate",
    "check_chunk",
    "choose_chunk",
    "chunk_ranges",
    "coverage",
    "frame_label",
    "prepare_chunks",
    "read_part",
    "run_chunk",
    "stitch",
    "write_chunked",
]
