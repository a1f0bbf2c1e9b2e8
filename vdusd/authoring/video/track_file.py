"""Read a tracked 2D skeleton (TRACK.json, issue 14 part 2) and a joint map (JOINTMAP.json).

TRACK.json (what ``vdusd track-contours`` writes; pixels from the top-left, x right, y down;
frames counted from 1, the video's frame numbers)::

    {"image": {"width": 1280, "height": 720},
     "frames": [{"frame": 1,
                 "contours": {"left_arm": [[x, y], ...]},
                 "joints": {"LeftHand": [x, y], "Head": [x, y]},
                 "residual_px": {"left_arm": 0.4}}, ...]}

Only ``image`` and, per frame, ``frame`` and ``joints`` are used here; ``contours`` and
``residual_px`` are checked for shape (a list of finite [x, y] per contour, a finite number per
contour) and kept. Every failure is one VdError naming the file and the JSON path.

JOINTMAP.json maps the track's joint names to the character's Skeleton joints (a joint path or
a unique path suffix, resolved by :func:`vdusd.authoring.posing.targets.resolve_joint`)::

    {"map": {"LeftHand": "LeftArm/LeftForeArm/LeftHand", "Head": "Head"}}

(a plain object of name -> joint is accepted too). Without a map, each track joint name is
itself looked up as a joint path or unique suffix.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from vdusd.authoring.posing.targets import resolve_joint
from vdusd.errors import VdError
from vdusd.json_input import load_json

__all__ = ["Track", "TrackFrame", "read_joint_map", "read_track", "resolve_joint_map"]


@dataclass(frozen=True)
class TrackFrame:
    """One tracked video frame: its number (from 1), joint name -> pixel (2,) float64, contour
    name -> control points (m, 2), and contour name -> tracking residual in pixels."""

    frame: int
    joints: dict[str, np.ndarray]
    contours: dict[str, np.ndarray] = field(default_factory=dict)
    residual_px: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Track:
    """A TRACK.json: the image size (W, H) in pixels, its frames by number, and the file."""

    image_size: tuple[int, int]
    frames: dict[int, TrackFrame]
    file: str

    @property
    def frame_numbers(self) -> list[int]:
        """The tracked frame numbers, ascending."""
        return sorted(self.frames)


def _pixel(value: object, file: str, where: str) -> np.ndarray:
    ok = (isinstance(value, list) and len(value) == 2
          and all(isinstance(c, int | float) and not isinstance(c, bool) for c in value)
          and all(math.isfinite(float(c)) for c in value))
    if not ok:
        raise VdError(f"{where} is {value!r:.60}, expected a finite pixel [x, y]", file=file)
    return np.array([float(value[0]), float(value[1])])


def read_track(path: str | os.PathLike[str]) -> Track:
    """Read TRACK.json (module docstring). VdError (one line, file and JSON path) when it is
    not an object with image.width/height (positive integers) and a non-empty list of frames,
    each with an integer ``frame`` >= 1 (no frame twice) and ``joints`` mapping names to finite
    pixels; or when ``contours`` / ``residual_px`` have the wrong shape."""
    file = str(path)
    data = load_json(file, what="a TRACK.json file (vdusd track-contours)")
    if not isinstance(data, dict):
        raise VdError("expected a JSON object with 'image' and 'frames'", file=file)
    image = data.get("image")
    if not isinstance(image, dict):
        raise VdError("'image' must be an object with width and height", file=file)
    w, h = image.get("width"), image.get("height")
    if not (isinstance(w, int) and isinstance(h, int) and not isinstance(w, bool)
            and not isinstance(h, bool) and w > 0 and h > 0):
        raise VdError(f"image width/height {w!r}x{h!r} must be positive integers", file=file)
    frames = data.get("frames")
    if not isinstance(frames, list) or not frames:
        raise VdError("'frames' must be a non-empty list of tracked frames", file=file)
    out: dict[int, TrackFrame] = {}
    for i, fr in enumerate(frames):
        where = f"frames[{i}]"
        if not isinstance(fr, dict):
            raise VdError(f"{where} must be an object with 'frame' and 'joints'", file=file)
        num = fr.get("frame")
        if not isinstance(num, int) or isinstance(num, bool) or num < 1:
            raise VdError(f"{where}.frame is {num!r}, expected an integer frame number >= 1",
                          file=file)
        if num in out:
            raise VdError(f"{where}.frame {num} appears twice; expected one entry per frame",
                          file=file)
        joints = fr.get("joints")
        if not isinstance(joints, dict):
            raise VdError(f"{where}.joints must map joint names to [x, y] pixels", file=file)
        jp = {str(k): _pixel(v, file, f"{where}.joints.{k}") for k, v in joints.items()}
        contours = fr.get("contours", {})
        if not isinstance(contours, dict):
            raise VdError(f"{where}.contours must map contour names to control points",
                          file=file)
        cp: dict[str, np.ndarray] = {}
        for name, pts in contours.items():
            if not isinstance(pts, list):
                raise VdError(f"{where}.contours.{name} must be a list of [x, y] pixels",
                              file=file)
            cp[str(name)] = np.array([_pixel(p, file, f"{where}.contours.{name}[{j}]")
                                      for j, p in enumerate(pts)]).reshape(-1, 2)
        res = fr.get("residual_px", {})
        if not isinstance(res, dict):
            raise VdError(f"{where}.residual_px must map contour names to pixels", file=file)
        rp: dict[str, float] = {}
        for name, v in res.items():
            if not (isinstance(v, int | float) and not isinstance(v, bool)
                    and math.isfinite(float(v))):
                raise VdError(f"{where}.residual_px.{name} is {v!r:.40}, expected a finite "
                              "number of pixels", file=file)
            rp[str(name)] = float(v)
        out[num] = TrackFrame(num, jp, cp, rp)
    return Track((w, h), out, file)


def read_joint_map(path: str | os.PathLike[str]) -> dict[str, str]:
    """Read JOINTMAP.json: track joint name -> Skeleton joint (path or unique suffix), from
    ``{"map": {...}}`` or a plain object. VdError naming the file for anything else."""
    file = str(path)
    data = load_json(file, what="a JOINTMAP.json file")
    if isinstance(data, dict) and "map" in data:
        data = data["map"]
    if not isinstance(data, dict) or not data:
        raise VdError("expected {\"map\": {TRACK_JOINT: SKELETON_JOINT, ...}} with at least one "
                      "entry", file=file)
    out: dict[str, str] = {}
    for k, v in data.items():
        if not isinstance(v, str) or not v:
            raise VdError(f"map.{k} is {v!r:.40}, expected a Skeleton joint path or suffix",
                          file=file)
        out[str(k)] = v
    return out


def resolve_joint_map(joints: Sequence[str], track_names: Sequence[str],
                      joint_map: Mapping[str, str] | None, *, file: str | None = None
                      ) -> dict[str, int]:
    """Track joint name -> Skeleton joint index. With `joint_map`, every entry must name a
    joint of the skeleton (VdError naming `file` and the entry otherwise) and two entries may
    not share a joint; without, each of `track_names` that is a joint path or unique suffix is
    used (the others are left out)."""
    out: dict[str, int] = {}
    if joint_map is not None:
        for name, key in joint_map.items():
            try:
                out[name] = resolve_joint(joints, key)
            except VdError as exc:
                raise VdError(f"map.{name}: {exc}", file=file) from None
        seen: dict[int, str] = {}
        for name, j in out.items():
            if j in seen:
                raise VdError(f"map.{seen[j]} and map.{name} both name joint {joints[j]!r}; "
                              "expected one track joint per skeleton joint", file=file)
            seen[j] = name
        return out
    for name in track_names:
        try:
            out[name] = resolve_joint(joints, name)
        except VdError:
            continue
    return out
