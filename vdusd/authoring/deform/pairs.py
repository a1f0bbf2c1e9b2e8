"""Input points of Algorithm 3.2 (book §3.5.4) and the points file that stores them.

:class:`PointPairs` pairs mesh point indices with 2D points of the sketch (and lists clamped
points that must not move); it is what :mod:`vdusd.authoring.deform.view_deform` consumes and
what :mod:`vdusd.authoring.deform.silhouette` proposes, so both import it from here.

Points file (JSON) pairing mesh points with sketch pixels — :func:`read_points_file`::

    {
      "version": 1,
      "image_size": [1280, 720],          # optional: W, H in pixels of the sketch
      "radius": 0.15,                     # optional: r_max of eq. 3.11, mesh units
      "pairs": [                          # input points: mesh point index <-> sketch pixel
        {"point": 1234, "pixel": [612.5, 201.0]},
        ...
      ],
      "clamp": [17, 18, 19]               # optional: mesh points that must not move
    }

Pixel coordinates are continuous, origin at the top-left corner of the image, x right, y down
(the centre of the top-left pixel is (0.5, 0.5)). Extra keys are ignored (``"source"`` marks
pairs proposed by :mod:`vdusd.authoring.deform.silhouette`).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vdusd.atomic import atomic_output
from vdusd.errors import VdError
from vdusd.json_input import load_json

__all__ = ["PointPairs", "merge_pairs", "read_points_file", "write_points_file"]


@dataclass(frozen=True)
class PointPairs:
    """Input points of Algorithm 3.2.

    indices: (m,) int64 mesh point indices; pixels: (m, 2) float64 sketch points (pixels,
    origin top-left, y down); clamp: (c,) int64 mesh points held in place; image_size: (W, H)
    of the sketch when known; radius: r_max of eq. 3.11 when given (mesh units); source: (m,)
    where each pair came from ("manual" or "silhouette")."""

    indices: np.ndarray
    pixels: np.ndarray
    clamp: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    image_size: tuple[int, int] | None = None
    radius: float | None = None
    source: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        idx = np.asarray(self.indices, dtype=np.int64).reshape(-1)
        pix = np.asarray(self.pixels, dtype=np.float64).reshape(-1, 2)
        clamp = np.unique(np.asarray(self.clamp, dtype=np.int64).reshape(-1))
        if pix.shape[0] != idx.shape[0]:
            raise VdError(f"{idx.shape[0]} point indices for {pix.shape[0]} pixels")
        src = tuple(self.source) if self.source else ("manual",) * len(idx)
        if len(src) != len(idx):
            raise VdError(f"{len(src)} pair sources for {len(idx)} pairs")
        object.__setattr__(self, "indices", idx)
        object.__setattr__(self, "pixels", pix)
        object.__setattr__(self, "clamp", clamp)
        object.__setattr__(self, "source", src)

    def __len__(self) -> int:
        return int(self.indices.shape[0])

    def check(self, num_points: int, *, file: str | None = None) -> None:
        """Raise VdError (naming `file` and the offending value) unless every index is a point
        of an N-point mesh, every pixel is finite, no point is paired twice and no clamped
        point is also paired."""
        for what, arr in (("pair point", self.indices), ("clamp point", self.clamp)):
            bad = np.flatnonzero((arr < 0) | (arr >= num_points))
            if bad.size:
                raise VdError(f"{what} index {int(arr[bad[0]])} is not a mesh point "
                              f"(expected 0..{num_points - 1})", file=file)
        if not np.all(np.isfinite(self.pixels)):
            i = int(np.flatnonzero(~np.all(np.isfinite(self.pixels), axis=1))[0])
            raise VdError(f"pair {i} has a non-finite pixel {self.pixels[i].tolist()}", file=file)
        uniq, counts = np.unique(self.indices, return_counts=True)
        if np.any(counts > 1):
            raise VdError(f"mesh point {int(uniq[counts > 1][0])} is paired more than once "
                          "(expected one sketch point per mesh point)", file=file)
        both = np.intersect1d(self.indices, self.clamp)
        if both.size:
            raise VdError(f"mesh point {int(both[0])} is both paired and clamped", file=file)
        if self.image_size is not None:
            check_in_image(self.pixels, self.image_size, file=file)


IMAGE_MARGIN = 1.0
"""How far outside the sketch a target pixel may lie, in image sizes: a pixel beyond one
image width (height) left or right of (above or below) the frame is a typo, not a sketch."""


def check_in_image(pixels: np.ndarray, image_size: tuple[int, int], *,
                   file: str | None = None) -> None:
    """VdError naming `file`, the pair and the pixel when a pixel (origin top-left, y down) lies
    more than IMAGE_MARGIN image sizes outside the W x H image."""
    w, h = float(image_size[0]), float(image_size[1])
    px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    lo = np.array([-IMAGE_MARGIN * w, -IMAGE_MARGIN * h])
    hi = np.array([(1 + IMAGE_MARGIN) * w, (1 + IMAGE_MARGIN) * h])
    bad = np.flatnonzero(np.any((px < lo) | (px > hi), axis=1))
    if bad.size:
        i = int(bad[0])
        raise VdError(f"pair {i} pixel {px[i].tolist()} is far outside the {int(w)}x{int(h)} "
                      f"image (expected x in [{lo[0]:g}, {hi[0]:g}], y in [{lo[1]:g}, "
                      f"{hi[1]:g}])", file=file)


def _as_int(value, what: str, file: str) -> int:
    if (isinstance(value, bool) or not isinstance(value, int | float)
            or not float(value).is_integer()):
        raise VdError(f"{what} is {value!r}, expected an integer", file=file)
    return int(value)


def read_points_file(path: str | os.PathLike[str]) -> PointPairs:
    """Read a points file (format in the module docstring). Raises VdError with the file name
    and the offending value on malformed JSON or entries."""
    file = str(path)
    data = load_json(file, what="a points file", missing="points file does not exist")
    if not isinstance(data, dict):
        raise VdError("points file must hold a JSON object with a 'pairs' list", file=file)
    pairs = data.get("pairs", [])
    if not isinstance(pairs, list):
        raise VdError("'pairs' must be a list of {\"point\": i, \"pixel\": [x, y]}", file=file)
    idx, pix, src = [], [], []
    for n, pair in enumerate(pairs):
        if not isinstance(pair, dict) or "point" not in pair or "pixel" not in pair:
            raise VdError(f"pair {n} is {pair!r}, expected {{\"point\": i, \"pixel\": [x, y]}}",
                          file=file)
        idx.append(_as_int(pair["point"], f"pair {n} point", file))
        px = pair["pixel"]
        if (not isinstance(px, list | tuple) or len(px) != 2
                or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in px)
                or not all(math.isfinite(float(v)) for v in px)):
            raise VdError(f"pair {n} pixel is {px!r}, expected two finite numbers [x, y]",
                          file=file)
        pix.append([float(px[0]), float(px[1])])
        src.append(str(pair.get("source", "manual")))
    clamp_raw = data.get("clamp", [])
    if not isinstance(clamp_raw, list):
        raise VdError(f"'clamp' is {clamp_raw!r}, expected a list of mesh point indices",
                      file=file)
    clamp = [_as_int(v, f"clamp entry {n}", file) for n, v in enumerate(clamp_raw)]
    size = data.get("image_size")
    image_size = None
    if size is not None:
        if (not isinstance(size, list | tuple) or len(size) != 2
                or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0
                           for v in size)):
            raise VdError(f"'image_size' is {size!r}, expected [width, height] in pixels",
                          file=file)
        image_size = (int(size[0]), int(size[1]))
    radius = data.get("radius")
    if radius is not None:
        if (isinstance(radius, bool) or not isinstance(radius, int | float)
                or not math.isfinite(radius) or radius <= 0):
            raise VdError(f"'radius' is {radius!r}, expected a positive number", file=file)
        radius = float(radius)
    if image_size is not None:
        check_in_image(np.array(pix, np.float64), image_size, file=file)
    return PointPairs(np.array(idx, np.int64), np.array(pix, np.float64).reshape(-1, 2),
                      np.array(clamp, np.int64), image_size, radius, tuple(src))


def write_points_file(path: str | os.PathLike[str], pairs: PointPairs) -> Path:
    """Write `pairs` as a points file (atomically), editable and readable by
    :func:`read_points_file`."""
    data: dict = {"version": 1}
    if pairs.image_size is not None:
        data["image_size"] = [int(pairs.image_size[0]), int(pairs.image_size[1])]
    if pairs.radius is not None:
        data["radius"] = float(pairs.radius)
    data["pairs"] = [{"point": int(i), "pixel": [round(float(x), 4), round(float(y), 4)],
                      "source": s}
                     for i, (x, y), s in zip(pairs.indices, pairs.pixels, pairs.source,
                                             strict=True)]
    data["clamp"] = [int(i) for i in pairs.clamp]
    with atomic_output(path) as tmp:
        tmp.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    return Path(path).absolute()


def merge_pairs(manual: PointPairs | None, proposed: PointPairs | None) -> PointPairs:
    """Manual pairs and clamps plus proposed pairs for the other points (a manual pair or a
    clamp of the same mesh point wins). Image size and radius come from `manual` when set."""
    if manual is None and proposed is None:
        raise VdError("no input points (expected a points file or --auto-silhouette)")
    if proposed is None:
        return manual  # type: ignore[return-value]
    if manual is None:
        return proposed
    keep = ~np.isin(proposed.indices, np.concatenate([manual.indices, manual.clamp]))
    return PointPairs(
        np.concatenate([manual.indices, proposed.indices[keep]]),
        np.concatenate([manual.pixels, proposed.pixels[keep]]),
        manual.clamp,
        manual.image_size or proposed.image_size,
        manual.radius if manual.radius is not None else proposed.radius,
        manual.source + tuple(np.array(proposed.source, dtype=object)[keep].tolist()),
    )
