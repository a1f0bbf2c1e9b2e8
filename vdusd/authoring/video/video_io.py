"""Reading a video: frames of a movie or an image sequence, and a keyed mask (book §4.3.1).

:func:`read_frames` reads every frame of

* a movie file OpenCV's ``VideoCapture`` reads (mp4, avi, mov, ...): fps from the container;
* an image sequence given as a printf pattern (``shot/frame.%04d.png``; the numbers need not
  start at 0 or 1 but must be consecutive), PNG / JPEG / TIFF read by OpenCV, EXR (and any
  other format) by OpenImageIO; floating-point frames (linear EXR) are clipped to [0, 1] and
  given the sRGB transfer curve before they become 8-bit. A sequence has no fps of its own:
  ``fps`` (default 24) is returned.

Frames come back as one uint8 array (N, H, W) in grey, or (N, H, W, 3) in RGB: pixels with the
origin at the top-left corner, x right, y down, as everywhere in vdusd. The frame numbers of
vdusd's video inputs count from 1 (frame 1 is ``frames[0]``).

:func:`load_mask` reads a MASK.json (``{"image": {"width": W, "height": H}, "keys": [{"frame":
1, "polygons": [[[x, y], ...], ...]}, ...]}``) and :func:`mask_for_frame` rasterises it: the
polygons of the two keys around a frame interpolated vertex by vertex (same polygon count and
vertex count in every key), held constant before the first key and after the last.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vdusd.errors import VdError

DEFAULT_SEQUENCE_FPS = 24.0
_PATTERN = re.compile(r"%0?(\d*)d")
_CV_EXTS = {".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".pgm", ".ppm", ".webp"}


def _protect(path: str) -> None:
    from vdusd.output_guard import protect_file

    protect_file(path, "an input video")


def sequence_files(pattern: str) -> list[Path]:
    """The files of an image-sequence pattern ``frame.%04d.png`` in frame order: the numbers
    present in the folder, which must be consecutive. VdError when there are none or a number
    is missing."""
    m = _PATTERN.search(os.path.basename(pattern))
    if m is None:
        raise VdError("is not a printf pattern (expected e.g. frame.%04d.png)", file=pattern)
    folder = Path(pattern).parent
    name = os.path.basename(pattern)
    head, tail = name[:m.start()], name[m.end():]
    width = int(m.group(1) or 0)
    rx = re.compile(re.escape(head) + r"(\d+)" + re.escape(tail) + r"\Z")
    found: dict[int, Path] = {}
    try:
        entries = os.listdir(folder if str(folder) else ".")
    except OSError as exc:
        raise VdError(f"cannot list the sequence's folder: {exc.strerror or exc}",
                      file=pattern) from None
    for entry in entries:
        mm = rx.match(entry)
        if mm and (width == 0 or len(mm.group(1)) >= width):
            found[int(mm.group(1))] = folder / entry
    if not found:
        raise VdError("no frame of the image sequence exists (empty video)", file=pattern)
    numbers = sorted(found)
    missing = sorted(set(range(numbers[0], numbers[-1] + 1)) - set(numbers))
    if missing:
        raise VdError(f"frame {missing[0]} of the image sequence {numbers[0]}..{numbers[-1]} "
                      "is missing (expected consecutive frame numbers)", file=pattern)
    return [found[n] for n in numbers]


def _to_uint8(img: np.ndarray) -> np.ndarray:
    """An image of any numeric dtype as uint8: integers rescaled from their range, floats
    (linear light) clipped to [0, 1] and given the sRGB curve."""
    if img.dtype == np.uint8:
        return img
    if np.issubdtype(img.dtype, np.integer):
        return (img.astype(np.float64) * (255.0 / np.iinfo(img.dtype).max) + 0.5
                ).astype(np.uint8)
    x = np.clip(np.nan_to_num(img.astype(np.float64), nan=0.0), 0.0, 1.0)
    srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return (srgb * 255.0 + 0.5).astype(np.uint8)


def _read_image(path: Path) -> np.ndarray:
    """One frame file as (H, W, 3) RGB or (H, W) grey uint8; VdError when unreadable."""
    import cv2

    _protect(str(path))
    if path.suffix.lower() in _CV_EXTS:
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is not None:
            if img.ndim == 3:
                img = cv2.cvtColor(img[:, :, :3], cv2.COLOR_BGR2RGB)
            return _to_uint8(img)
    import OpenImageIO as oiio  # noqa: N813

    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise VdError(f"cannot read the frame: {oiio.geterror() or 'unknown format'}",
                      file=str(path))
    try:
        spec = inp.spec()
        fmt = oiio.UINT8 if spec.format == oiio.UINT8 else oiio.FLOAT
        data = inp.read_image(0, 0, 0, min(spec.nchannels, 3), fmt)
        if data is None:
            raise VdError(f"cannot read the frame's pixels: {inp.geterror()}", file=str(path))
    finally:
        inp.close()
    data = np.asarray(data)
    if data.ndim == 3 and data.shape[2] == 1:
        data = data[:, :, 0]
    return _to_uint8(data)


def _color(img: np.ndarray, gray: bool) -> np.ndarray:
    import cv2

    if gray:
        return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    return img if img.ndim == 3 else np.repeat(img[:, :, None], 3, axis=2)


def _check_budget(n: int, h: int, w: int, c: int) -> None:
    from vdusd import budget

    budget.check(float(n) * h * w * c, f"reading {n} frames of {w}x{h}")


def read_frames(path: str | os.PathLike[str], *, gray: bool = True,
                fps: float | None = None) -> tuple[np.ndarray, float]:
    """Every frame of the video `path` and its frame rate: (frames, fps).

    frames: uint8 (N, H, W) grey (``gray=True``) or (N, H, W, 3) RGB; fps in frames per
    second (the movie's own, else `fps`, else 24 for an image sequence; `fps` overrides a
    movie's rate too when given). VdError (one line naming the file) for a file that does not
    exist or cannot be decoded, a video with no frame, or frames of different sizes."""
    text = os.fspath(path)
    if _PATTERN.search(os.path.basename(text)):
        files = sequence_files(text)
        first = _color(_read_image(files[0]), gray)
        _check_budget(len(files), first.shape[0], first.shape[1], 1 if gray else 3)
        out = np.empty((len(files), *first.shape), np.uint8)
        out[0] = first
        for i, f in enumerate(files[1:], start=1):
            img = _color(_read_image(f), gray)
            if img.shape != first.shape:
                raise VdError(f"frame is {img.shape[1]}x{img.shape[0]}, expected "
                              f"{first.shape[1]}x{first.shape[0]} like the first frame",
                              file=str(f))
            out[i] = img
        return out, float(fps) if fps else DEFAULT_SEQUENCE_FPS
    p = Path(text)
    if p.is_dir():
        raise VdError("is a folder, expected a movie file or an image-sequence pattern such as "
                      "frame.%04d.png", file=text)
    if not p.is_file():
        raise VdError("no such video file", file=text)
    if p.stat().st_size == 0:
        raise VdError("the video file is empty (0 bytes)", file=text)
    if p.suffix.lower() in _CV_EXTS or p.suffix.lower() == ".exr":
        img = _color(_read_image(p), gray)
        return img[None], float(fps) if fps else DEFAULT_SEQUENCE_FPS
    return _read_movie(p, gray, fps)


def _read_movie(p: Path, gray: bool, fps: float | None) -> tuple[np.ndarray, float]:
    import cv2

    _protect(str(p))
    cap = cv2.VideoCapture(str(p))
    try:
        if not cap.isOpened():
            raise VdError("OpenCV cannot open the video (not a movie format it decodes; an "
                          "image sequence is given as a pattern such as frame.%04d.png)",
                          file=str(p))
        rate = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        frames: list[np.ndarray] = []
        while True:
            ok, img = cap.read()
            if not ok or img is None:
                break
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if gray else cv2.COLOR_BGR2RGB)
            if frames and img.shape != frames[0].shape:
                raise VdError(f"frame {len(frames) + 1} has another size than frame 1",
                              file=str(p))
            if not frames:
                count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 1)
                _check_budget(max(count, 1), img.shape[0], img.shape[1], 1 if gray else 3)
            frames.append(img)
    finally:
        cap.release()
    if not frames:
        raise VdError("the video has no frame OpenCV can decode (empty or unreadable video)",
                      file=str(p))
    if fps:
        rate = float(fps)
    elif not (math.isfinite(rate) and rate > 0):
        rate = DEFAULT_SEQUENCE_FPS
    return np.stack(frames), rate


# ------------------------------------------------------------------------------------------
# masks


@dataclass(frozen=True)
class MaskKeys:
    """A keyed mask: ``frames`` (k,) frame numbers counted from 1, ascending; ``polygons`` a
    list of k lists of (n_j, 2) float arrays (pixels, top-left origin, y down), the same count
    and vertex counts in every key; ``image_size`` (W, H) the pixels are measured on."""

    frames: np.ndarray
    polygons: list[list[np.ndarray]]
    image_size: tuple[int, int]
    file: str = "<mask>"


def load_mask(path: str | os.PathLike[str]) -> MaskKeys:
    """Read MASK.json (module docstring) through :func:`vdusd.json_input.load_json`. VdError
    naming the JSON path for a missing image size, no key, a frame number < 1 or given twice,
    a polygon with fewer than 3 vertices or non-finite pixels, or keys whose polygons cannot
    be interpolated (other polygon or vertex counts than the first key)."""
    from vdusd import json_input as ji

    file = os.fspath(path)
    doc = ji.load_json(file, what="a MASK.json")
    width = ji.integer(ji.at(doc, ("image", "width"), file, (int, float),
                             expected="the image width in pixels"), file, ("image", "width"),
                       low=1, what="a positive image width")
    height = ji.integer(ji.at(doc, ("image", "height"), file, (int, float),
                              expected="the image height in pixels"), file,
                        ("image", "height"), low=1, what="a positive image height")
    keys = ji.at(doc, ("keys",), file, list, expected="a list of keys")
    if not keys:
        raise ji.fail(file, ("keys",), "is empty; expected at least one key")
    frames: list[int] = []
    polys: list[list[np.ndarray]] = []
    for i in range(len(keys)):
        fr = ji.integer(ji.at(doc, ("keys", i, "frame"), file, (int, float),
                              expected="a frame number counted from 1"), file,
                        ("keys", i, "frame"), low=1, what="a frame number >= 1")
        if fr in frames:
            raise ji.fail(file, ("keys", i, "frame"), f"frame {fr} is keyed twice")
        plist = ji.at(doc, ("keys", i, "polygons"), file, list,
                      expected="a list of polygons")
        key_polys = []
        for j, poly in enumerate(plist):
            where = ("keys", i, "polygons", j)
            if not isinstance(poly, list) or len(poly) < 3:
                raise ji.fail(file, where, f"got {ji.describe(poly)}, expected a polygon of "
                              "at least 3 [x, y] vertices")
            key_polys.append(np.array([ji.vector(v, 2, file, (*where, k))
                                       for k, v in enumerate(poly)], dtype=np.float64))
        if polys:
            ref = polys[0]
            shape = [len(p) for p in key_polys]
            if shape != [len(p) for p in ref]:
                raise ji.fail(file, ("keys", i, "polygons"),
                              f"has polygons of {shape} vertices, expected "
                              f"{[len(p) for p in ref]} like key 0 (keys are interpolated "
                              "vertex by vertex)")
        frames.append(fr)
        polys.append(key_polys)
    order = np.argsort(frames)
    return MaskKeys(np.asarray(frames)[order], [polys[k] for k in order], (width, height),
                    file)


def mask_polygons(mask: MaskKeys, frame: int) -> list[np.ndarray]:
    """The mask's polygons (pixels) at `frame` (counted from 1): linear interpolation vertex
    by vertex between the keys around it, the nearest key outside the keyed range."""
    f = mask.frames
    if frame <= f[0]:
        return [p.copy() for p in mask.polygons[0]]
    if frame >= f[-1]:
        return [p.copy() for p in mask.polygons[-1]]
    k = int(np.searchsorted(f, frame, side="right")) - 1
    a = (frame - f[k]) / float(f[k + 1] - f[k])
    return [(1.0 - a) * p + a * q for p, q in zip(mask.polygons[k], mask.polygons[k + 1],
                                                   strict=True)]


def mask_for_frame(mask: MaskKeys, frame: int, image_size: Sequence[int],
                   dilate_px: int = 0) -> np.ndarray:
    """Boolean (H, W) image, True inside the mask's polygons at `frame` (counted from 1),
    rescaled from the mask's image size to `image_size` (W, H) and dilated by `dilate_px`."""
    import cv2

    w, h = int(image_size[0]), int(image_size[1])
    sx, sy = w / mask.image_size[0], h / mask.image_size[1]
    out = np.zeros((h, w), np.uint8)
    # vdusd pixels have the top-left pixel's centre at (0.5, 0.5), OpenCV's at (0, 0)
    polys = [np.round((p * [sx, sy] - 0.5) * 16).astype(np.int32)
             for p in mask_polygons(mask, frame)]
    if polys:
        cv2.fillPoly(out, polys, 1, lineType=cv2.LINE_8, shift=4)
    if dilate_px > 0 and polys:
        k = 2 * int(dilate_px) + 1
        out = cv2.dilate(out, np.ones((k, k), np.uint8))
    return out.astype(bool)


__all__ = ["DEFAULT_SEQUENCE_FPS", "MaskKeys", "load_mask", "mask_for_frame", "mask_polygons",
           "read_frames", "sequence_files"]
