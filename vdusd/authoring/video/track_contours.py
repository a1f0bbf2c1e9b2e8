"""Track a character's contours through a video with Kalman active contours and carry the 2D
skeleton tied to them (book §4.3.2; formats in docs/contours.md).

:func:`read_contours` reads CONTOURS.json (the contours drawn on the first frame and the joints),
:func:`read_corrections` a correction (control points at frame k that re-initialise the tracker
there), :func:`track` runs one :class:`~vdusd.authoring.video.kalman_contour.ContourFilter` per
contour over the frames and :func:`track_document` makes TRACK.json of the result. Pixels are
measured from the top-left corner, x right, y down; frames are counted from 1.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import cv2
import numpy as np

from vdusd.authoring.video.contours import (
    SHAPE_SPACE_ALIASES,
    SHAPE_SPACES,
    SplineContour,
    min_control_points,
    shape_space,
)
from vdusd.authoring.video.kalman_contour import ContourFilter, Dynamics, Measurement
from vdusd.authoring.video.skeleton2d import joint_positions, tie_joint
from vdusd.errors import VdError
from vdusd.json_input import at, describe, fail, integer, load_json, number, vector

DEGREE_NAMES = {1: "linear", 2: "quadratic", 3: "cubic"}
LOST_FRACTION = 0.25
"""A contour that finds edges on fewer than this fraction of its samples is reported."""


@dataclass(frozen=True)
class ContourSpec:
    """One contour of CONTOURS.json: control points (N, 2) px on the first frame."""

    name: str
    closed: bool
    control_points: np.ndarray
    shape_space: str = "affine"
    degree: int = 3
    dynamics: Dynamics = field(default_factory=Dynamics)
    measurement: Measurement = field(default_factory=Measurement)


@dataclass(frozen=True)
class JointSpec:
    """A joint of the 2D skeleton on the first frame, tied to contour `contour`."""

    name: str
    contour: str
    pixel: np.ndarray


@dataclass(frozen=True)
class TrackSpec:
    """CONTOURS.json: the image size, the contours and the joints."""

    width: int
    height: int
    contours: list[ContourSpec]
    joints: list[JointSpec]
    file: str = "CONTOURS.json"


# ------------------------------------------------------------------------------------------
# reading


def _points(value, file: str, where: tuple, width: int, height: int, *,
            check_image: bool = True) -> np.ndarray:
    pts = at({"v": value}, ("v",), file, list, expected="a list of [x, y] pixels")
    out = np.array([vector(p, 2, file, (*where, i), "[x, y] in pixels")
                    for i, p in enumerate(pts)], dtype=np.float64).reshape(-1, 2)
    if check_image:
        off = ~((out[:, 0] >= 0) & (out[:, 0] <= width) & (out[:, 1] >= 0)
                & (out[:, 1] <= height))
        if off.any():
            i = int(np.argmax(off))
            raise fail(file, (*where, i), f"control point ({out[i, 0]:g}, {out[i, 1]:g}) is off "
                       f"the {width}x{height} image (pixels from the top-left, y down)")
    return out


def _settings(doc: dict, key: str, file: str, where: tuple, cls, limits: dict) -> object:
    """A Dynamics / Measurement from the optional object at JSON path where + key of `doc`
    (the whole file), with the names of `limits`."""
    block = at(doc, (*where, key), file, dict, expected="an object", default=None)
    if block is None:
        return cls()
    kwargs = {}
    for name, value in block.items():
        if name not in limits:
            raise fail(file, (*where, key, name), f"unknown setting (expected one of "
                       f"{', '.join(sorted(limits))})")
        low, high, what = limits[name]
        if name == "iterations":
            kwargs[name] = integer(value, file, (*where, key, name), low=1, high=10,
                                   what="an integer 1..10")
        else:
            kwargs[name] = number(value, file, (*where, key, name), low=low, high=high,
                                  what=what)
    if cls is Measurement and kwargs.get("min_search_px", Measurement.min_search_px) > \
            kwargs.get("search_px", Measurement.search_px):
        raise fail(file, (*where, key), "min_search_px is larger than search_px")
    return cls(**kwargs)


DYNAMICS_LIMITS = {
    "velocity": (0.0, 1.0, "a number in [0, 1]"),
    "template_bias": (0.0, 0.99, "a number in [0, 0.99]"),
    "process_noise_px": (1e-3, 1e4, "a number of pixels in [0.001, 10000]"),
    "init_noise_px": (1e-3, 1e4, "a number of pixels in [0.001, 10000]"),
}
MEASUREMENT_LIMITS = {
    "noise_px": (1e-3, 1e3, "a number of pixels in [0.001, 1000]"),
    "search_px": (0.5, 1e3, "a number of pixels in [0.5, 1000]"),
    "min_search_px": (0.5, 1e3, "a number of pixels in [0.5, 1000]"),
    "gate_sigmas": (0.5, 100.0, "a number in [0.5, 100]"),
    "min_contrast": (0.0, 1e4, "a gradient in gray levels per pixel, >= 0"),
    "step_px": (0.05, 2.0, "a number of pixels in [0.05, 2]"),
    "iterations": (1, 10, "an integer 1..10"),
}


def read_contours(path: str) -> TrackSpec:
    """Read and check CONTOURS.json (docs/contours.md). VdError (one line naming the file and
    the JSON path) for a malformed file, control points off the image, fewer control points
    than the spline's order, duplicate names, an unknown shape space, joints that reference an
    unknown contour, or a joint that cannot be tied to its contour."""
    file = str(path)
    doc = load_json(file, what="a CONTOURS.json of B-spline contours")
    at(doc, (), file, dict, expected="an object with image, contours and joints")
    width = integer(at(doc, ("image", "width"), file, (int, float), expected="a width in pixels"),
                    file, ("image", "width"), low=1, high=1 << 16,
                    what="a positive width in pixels")
    height = integer(at(doc, ("image", "height"), file, (int, float),
                        expected="a height in pixels"),
                     file, ("image", "height"), low=1, high=1 << 16,
                     what="a positive height in pixels")
    items = at(doc, ("contours",), file, list, expected="a list of contours")
    if not items:
        raise fail(file, ("contours",), "is empty; expected at least one contour")
    contours: list[ContourSpec] = []
    names: set[str] = set()
    for i in range(len(items)):
        where = ("contours", i)
        at(doc, where, file, dict, expected="a contour object")
        name = at(doc, (*where, "name"), file, str, expected="a contour name")
        if not name.strip():
            raise fail(file, (*where, "name"), "is empty; expected a contour name")
        if name in names:
            raise fail(file, (*where, "name"), f"contour {name!r} is given twice")
        names.add(name)
        closed = at(doc, (*where, "closed"), file, bool, expected="true or false",
                    default=True)
        degree = integer(at(doc, (*where, "degree"), file, (int, float),
                            expected="a spline degree", default=3),
                         file, (*where, "degree"), low=1, high=5,
                         what="a spline degree 1..5 (3: cubic)")
        kind_text = at(doc, (*where, "shape_space"), file, str, expected="a shape space",
                       default="affine")
        kind = SHAPE_SPACE_ALIASES.get(kind_text)
        if kind is None:
            raise fail(file, (*where, "shape_space"), f"got {describe(kind_text)}, expected one "
                       f"of {', '.join(SHAPE_SPACES)}")
        pts = _points(at(doc, (*where, "control_points"), file, list,
                         expected="a list of [x, y] pixels"),
                      file, (*where, "control_points"), width, height)
        need = min_control_points(degree)
        if len(pts) < need:
            raise fail(file, (*where, "control_points"),
                       f"contour {name!r} has {len(pts)} control points; a "
                       f"{DEGREE_NAMES.get(degree, f'degree-{degree}')} B-spline (order "
                       f"{need}) needs at least {need}")
        if float(np.ptp(pts, axis=0).max()) < 1.0:
            raise fail(file, (*where, "control_points"),
                       f"contour {name!r}: the control points span less than a pixel")
        dyn = _settings(doc, "dynamics", file, where, Dynamics, DYNAMICS_LIMITS)
        meas = _settings(doc, "measurement", file, where, Measurement, MEASUREMENT_LIMITS)
        contours.append(ContourSpec(name, bool(closed), pts, kind, degree, dyn, meas))
    joints: list[JointSpec] = []
    jitems = at(doc, ("joints",), file, list, expected="a list of joints", default=[])
    jnames: set[str] = set()
    by_name = {c.name: c for c in contours}
    for i, _j in enumerate(jitems):
        where = ("joints", i)
        at(doc, where, file, dict, expected="a joint object")
        name = at(doc, (*where, "name"), file, str, expected="a joint name")
        if name in jnames:
            raise fail(file, (*where, "name"), f"joint {name!r} is given twice")
        jnames.add(name)
        cname = at(doc, (*where, "contour"), file, str, expected="a contour name")
        if cname not in by_name:
            raise fail(file, (*where, "contour"), f"joint {name!r} references unknown contour "
                       f"{cname!r} (contours: {', '.join(sorted(by_name))})")
        pixel = np.array(vector(at(doc, (*where, "pixel"), file, list, expected="[x, y]"), 2,
                                file, (*where, "pixel"), "[x, y] in pixels"))
        joints.append(JointSpec(name, cname, pixel))
    return TrackSpec(width, height, contours, joints, file)


def read_corrections(paths: Iterable[str], spec: TrackSpec) -> dict[int, dict[str, np.ndarray]]:
    """Frame -> {contour: control points (N, 2) px} from correction files. A file holds one
    correction ``{"frame": k, "contours": {"name": [[x, y], ...]}}`` or several
    ``{"corrections": [...]}`` (a TRACK.json frame entry, edited, is a correction). VdError for
    an unknown contour, a wrong control point count, a frame < 1 or a frame corrected twice."""
    by_name = {c.name: c for c in spec.contours}
    out: dict[int, dict[str, np.ndarray]] = {}
    for path in paths:
        file = str(path)
        doc = load_json(file, what="a correction of control points")
        at(doc, (), file, dict, expected="an object with frame and contours")
        if "corrections" in doc:
            entries = [(("corrections", i), e) for i, e in enumerate(
                at(doc, ("corrections",), file, list, expected="a list of corrections"))]
        else:
            entries = [((), doc)]
        for where, _entry in entries:
            at(doc, where, file, dict, expected="a correction object")
            frame = integer(at(doc, (*where, "frame"), file, (int, float), expected="a frame"),
                            file, (*where, "frame"), low=1, what="a frame number >= 1")
            cmap = at(doc, (*where, "contours"), file, dict, expected="an object of contours")
            if not cmap:
                raise fail(file, (*where, "contours"), "is empty; expected control points of "
                           "at least one contour")
            slot = out.setdefault(frame, {})
            for name, value in cmap.items():
                cw = (*where, "contours", name)
                if name not in by_name:
                    raise fail(file, cw, f"unknown contour {name!r} (contours: "
                               f"{', '.join(sorted(by_name))})")
                if name in slot:
                    raise fail(file, cw, f"contour {name!r} is corrected twice at frame {frame}")
                pts = _points(value, file, cw, spec.width, spec.height, check_image=False)
                n = len(by_name[name].control_points)
                if len(pts) != n:
                    raise fail(file, cw, f"has {len(pts)} control points; contour {name!r} has "
                               f"{n}")
                slot[name] = pts
    return out


# ------------------------------------------------------------------------------------------
# tracking


@dataclass
class FrameTrack:
    """One frame of the track: control points (N, 2), joints (2,), RMS residuals (px) and the
    fraction of samples that found an edge, by contour / joint name."""

    frame: int
    contours: dict[str, np.ndarray]
    joints: dict[str, np.ndarray]
    residual_px: dict[str, float]
    found: dict[str, float]


@dataclass
class TrackResult:
    """The whole track and the warnings of the run."""

    width: int
    height: int
    fps: float | None
    frames: list[FrameTrack]
    warnings: list[str]
    seconds: float = 0.0


def build_filters(spec: TrackSpec, per_span: int = 8) -> dict[str, ContourFilter]:
    """One filter per contour, its template the drawn control points."""
    out = {}
    for c in spec.contours:
        space = shape_space(c.shape_space, c.control_points)
        curve = SplineContour.build(len(c.control_points), c.degree, c.closed, per_span)
        out[c.name] = ContourFilter(space, curve, c.dynamics, c.measurement)
    return out


def tie_joints(spec: TrackSpec) -> dict[str, tuple[str, np.ndarray]]:
    """Joint -> (contour, weights (N,)) on the first frame (:mod:`skeleton2d`)."""
    by_name = {c.name: c for c in spec.contours}
    return {j.name: (j.contour, tie_joint(by_name[j.contour].control_points, j.pixel,
                                          name=j.name, contour=j.contour, file=spec.file))
            for j in spec.joints}


def prepare(frame: np.ndarray, smooth_px: float) -> np.ndarray:
    """The gray float32 frame smoothed by a Gaussian of `smooth_px` px (0: none)."""
    img = np.ascontiguousarray(frame, dtype=np.float32)
    if smooth_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), smooth_px)
    return img


def track(frames: Iterable[np.ndarray], spec: TrackSpec, *,
          corrections: dict[int, dict[str, np.ndarray]] | None = None,
          smooth_px: float = 1.0, per_span: int = 8, fps: float | None = None,
          on_frame: Callable[[int], None] | None = None) -> TrackResult:
    """Track `spec`'s contours through `frames` (gray (H, W) images, 0..255, frame 1 first):
    on frame 1 every filter starts at its template (and learns each sample's edge polarity),
    each later frame is predicted (eq. 4.2) and assimilated (eq. 4.3); a correction at frame k
    re-initialises the named contours there at the given control points (projected on their
    shape space), before that frame's assimilation. The joints follow their contours."""
    import time

    start = time.perf_counter()
    filters = build_filters(spec, per_span)
    ties = tie_joints(spec)
    corrections = corrections or {}
    out: list[FrameTrack] = []
    low: dict[str, list[int]] = {c.name: [] for c in spec.contours}
    n = 0
    for n, raw in enumerate(frames, start=1):
        if raw.shape[:2] != (spec.height, spec.width):
            raise VdError(f"frame {n} is {raw.shape[1]}x{raw.shape[0]} but the contours were "
                          f"drawn on a {spec.width}x{spec.height} image", file=spec.file)
        img = prepare(raw, smooth_px)
        fixes = corrections.get(n, {})
        ctrl, res, found = {}, {}, {}
        for name, f in filters.items():
            if n == 1:
                f.reset(np.zeros(f.space.dim))
                f.learn_polarity(img)
            if name in fixes:
                f.reset(f.space.project(fixes[name]))
            elif n > 1:
                f.predict()
            fit = f.assimilate(img)
            ctrl[name], res[name], found[name] = fit.control_points, fit.residual_px, \
                fit.found_fraction
            if fit.found_fraction < LOST_FRACTION:
                low[name].append(n)
        joints = {j: joint_positions(w, ctrl[c]) for j, (c, w) in ties.items()}
        out.append(FrameTrack(n, ctrl, joints, res, found))
        if on_frame is not None:
            on_frame(n)
    warnings = []
    late = sorted(k for k in corrections if k > n)
    if late:
        warnings.append(f"corrections at frames {', '.join(map(str, late))} are after the last "
                        f"frame {n} and were not used")
    for name, bad in low.items():
        if bad:
            warnings.append(f"contour {name!r} found edges on fewer than "
                            f"{LOST_FRACTION:.0%} of its samples at frames "
                            f"{_ranges(bad)}: the track may be lost there (give a correction "
                            "with --correct)")
    return TrackResult(spec.width, spec.height, fps, out, warnings,
                       time.perf_counter() - start)


def _ranges(frames: list[int]) -> str:
    """'3-5, 9' of [3, 4, 5, 9]."""
    parts, i = [], 0
    while i < len(frames):
        j = i
        while j + 1 < len(frames) and frames[j + 1] == frames[j] + 1:
            j += 1
        parts.append(str(frames[i]) if i == j else f"{frames[i]}-{frames[j]}")
        i = j + 1
    return ", ".join(parts)


def _r(v: float, digits: int = 3) -> float | None:
    return None if not math.isfinite(v) else round(float(v), digits)


def track_document(result: TrackResult) -> dict:
    """TRACK.json of `result` (docs/contours.md): pixels rounded to 1/1000 px; a residual is
    null on a frame where the contour found no edge."""
    image: dict = {"width": result.width, "height": result.height}
    if result.fps:
        image["fps"] = round(result.fps, 6)
    return {
        "image": image,
        "frames": [{
            "frame": ft.frame,
            "contours": {k: np.round(v, 3).tolist() for k, v in ft.contours.items()},
            "joints": {k: np.round(v, 3).tolist() for k, v in ft.joints.items()},
            "residual_px": {k: _r(v) for k, v in ft.residual_px.items()},
        } for ft in result.frames],
    }
