"""Reading a video: frames of a movie or an image sequence, and a keyed mask (book §4.3.1).

One reader serves every video command (track-camera, track-contours, from-video).
:func:`open_video` opens

* a movie file OpenCV's ``VideoCapture`` reads (mp4, avi, mov, ...): fps from the container;
* an image sequence given as a printf pattern (``shot/frame.%04d.png``, one ``%d`` / ``%0Nd``
  field; the numbers need not start at 0 or 1 but must be consecutive), PNG / JPEG / TIFF read
  by OpenCV, EXR (and any other format) by OpenImageIO. A sequence has no fps of its own;
* a single image file (a video of one frame),

and returns a :class:`FrameSource` (size, frame count, fps, the files it reads, which the
output guard is told are inputs) that streams frames one at a time
(:meth:`FrameSource.iter_frames`) or reads them all (:meth:`FrameSource.read_all`);
:func:`read_frames` is the latter in one call.

**Pixel values.** Frames come back grey (H, W) or RGB (H, W, 3), as uint8 or as float32 on the
same 0..255 scale without quantisation (16-bit frames keep their precision). Integer frames are
display-referred and rescaled from their range; floating-point frames (linear light, as EXR)
are clipped to [0, 1] and given the sRGB transfer curve, so an EXR sequence of the linear light
of a PNG sequence reads as the PNG sequence.

**Pixel coordinates.** vdusd's pixels have the origin at the top-left corner of the image, x
right, y down, and the top-left pixel's centre at (0.5, 0.5): pixel (column i, row j) covers
[i, i + 1] x [j, j + 1] and the image spans [0, W] x [0, H]. OpenCV puts the top-left pixel's
centre at (0, 0); :func:`cv_pixels` and :func:`vd_pixels` convert (every call into OpenCV's
geometry or sampling goes through them). The frame numbers of vdusd's video inputs count from 1
(frame 1 is the first frame).

:func:`load_mask` reads a MASK.json (``{"image": {"width": W, "height": H}, "keys": [{"frame":
1, "polygons": [[[x, y], ...], ...]}, ...]}``) and :func:`mask_for_frame` rasterises it: the
polygons of the two keys around a frame interpolated vertex by vertex (same polygon count and
vertex count in every key), held constant before the first key and after the last.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vdusd.errors import VdError

DEFAULT_SEQUENCE_FPS = 24.0
_PATTERN = re.compile(r"%(0?)(\d*)d")
_CV_EXTS = {".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".pgm", ".ppm", ".webp"}
_EXAMPLE = "frame.%04d.png"


def cv_pixels(xy: np.ndarray) -> np.ndarray:
    """vdusd pixel coordinates (top-left pixel centre at (0.5, 0.5)) as OpenCV's (top-left
    pixel centre at (0, 0)): ``xy - 0.5``, any shape (..., 2)."""
    return np.asarray(xy) - 0.5


def vd_pixels(xy: np.ndarray) -> np.ndarray:
    """OpenCV pixel coordinates as vdusd's: ``xy + 0.5`` (the inverse of :func:`cv_pixels`)."""
    return np.asarray(xy) + 0.5


def is_sequence_pattern(path: str | os.PathLike[str]) -> bool:
    """True when the file name of `path` holds a printf frame field (``%d``, ``%04d``)."""
    return _PATTERN.search(os.path.basename(os.fspath(path))) is not None


def sequence_files(pattern: str | os.PathLike[str]) -> list[Path]:
    """The files of an image-sequence pattern ``frame.%04d.png`` in frame order: the numbers
    present in the folder (``%04d``: at least 4 digits, as printf writes them), which must be
    consecutive. VdError when the name has no field or several, the folder does not exist,
    no file matches (an empty video) or a number is missing."""
    text = os.fspath(pattern)
    name = os.path.basename(text)
    fields = list(_PATTERN.finditer(name))
    if len(fields) != 1:
        raise VdError(f"an image-sequence pattern needs one %d or %0Nd field (e.g. {_EXAMPLE})",
                      file=text)
    m = fields[0]
    folder = Path(text).parent
    head, tail = name[:m.start()], name[m.end():]
    width = int(m.group(2) or 0)
    rx = re.compile(re.escape(head) + r"(\d+)" + re.escape(tail) + r"\Z")
    if not (folder if str(folder) else Path(".")).is_dir():
        raise VdError("no such folder for the image sequence", file=text)
    found: dict[int, Path] = {}
    try:
        entries = os.listdir(folder if str(folder) else ".")
    except OSError as exc:
        raise VdError(f"cannot list the sequence's folder: {exc.strerror or exc}",
                      file=text) from None
    for entry in entries:
        mm = rx.match(entry)
        if mm and (width == 0 or len(mm.group(1)) >= width) and (folder / entry).is_file():
            found[int(mm.group(1))] = folder / entry
    if not found:
        raise VdError("no frame matches the image-sequence pattern (an empty video; expected "
                      f"files such as {_PATTERN.sub('0001', _EXAMPLE)} beside it)", file=text)
    numbers = sorted(found)
    missing = sorted(set(range(numbers[0], numbers[-1] + 1)) - set(numbers))
    if missing:
        raise VdError(f"frame {missing[0]} of the image sequence {numbers[0]}..{numbers[-1]} "
                      "is missing (expected consecutive frame numbers)", file=text)
    return [found[n] for n in numbers]


def _display(img: np.ndarray) -> np.ndarray:
    """An image of any numeric dtype as float32 on a 0..255 display scale: integers rescaled
    from their range, floats (linear light) clipped to [0, 1] and given the sRGB curve."""
    if img.dtype == np.uint8:
        return img.astype(np.float32)
    if np.issubdtype(img.dtype, np.integer):
        return (img.astype(np.float64) * (255.0 / np.iinfo(img.dtype).max)).astype(np.float32)
    x = np.clip(np.nan_to_num(img.astype(np.float64), nan=0.0), 0.0, 1.0)
    srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return (srgb * 255.0).astype(np.float32)


def _convert(img: np.ndarray, gray: bool, dtype) -> np.ndarray:
    """`img` (H, W) or (H, W, 3) RGB of any dtype as grey / RGB of `dtype` (uint8 or
    float32, both 0..255; see the module docstring). 8-bit frames read as uint8 are converted
    by OpenCV in 8 bits, the others in float and rounded once."""
    import cv2

    if img.dtype != np.uint8 or dtype != np.uint8:
        img = _display(img)
    if gray and img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    elif not gray and img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    if dtype == np.uint8 and img.dtype != np.uint8:
        return np.clip(img + 0.5, 0, 255).astype(np.uint8)
    return img.astype(dtype, copy=False)


def _read_image(path: Path) -> np.ndarray:
    """One frame file as (H, W, 3) RGB or (H, W) grey, in the file's own dtype; VdError when
    unreadable."""
    import cv2

    if path.suffix.lower() in _CV_EXTS:
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is not None:
            if img.ndim == 3 and img.shape[2] == 1:
                img = img[:, :, 0]
            elif img.ndim == 3:
                img = cv2.cvtColor(img[:, :, :3], cv2.COLOR_BGR2RGB)
            return img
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
    if data.ndim == 3 and data.shape[2] in (1, 2):
        data = data[:, :, 0]
    return data


def _check_budget(n: int, h: int, w: int, c: int, itemsize: int) -> None:
    from vdusd import budget

    budget.check(float(n) * h * w * c * itemsize, f"reading {n} frames of {w}x{h}")


@dataclass
class FrameSource:
    """An opened video: `count` frames of `width` x `height` pixels; `fps` the movie's frame
    rate (None for an image sequence or a movie that does not say). Read it with
    :meth:`iter_frames` (one frame at a time) or :meth:`read_all`."""

    path: str
    width: int
    height: int
    count: int
    fps: float | None
    _files: list[Path] | None = field(default=None, repr=False)

    @property
    def files(self) -> list[str]:
        """The files the video is read from (the movie, or every frame of a sequence)."""
        return [str(f) for f in self._files] if self._files is not None else [self.path]

    @property
    def size(self) -> tuple[int, int]:
        """(W, H) in pixels."""
        return self.width, self.height

    def rate(self, override: float | None = None) -> float:
        """Frames per second: `override` when given, else the movie's, else 24."""
        return float(override) if override else (self.fps or DEFAULT_SEQUENCE_FPS)

    def iter_frames(self, *, gray: bool = True, dtype=np.uint8) -> Iterator[np.ndarray]:
        """The frames in order, frame 1 first, each (H, W) grey or (H, W, 3) RGB of `dtype`
        (np.uint8 or np.float32, 0..255). VdError for a frame of another size than the first
        or a movie with no decodable frame."""
        if self._files is not None:
            for f in self._files:
                img = _convert(_read_image(f), gray, dtype)
                if img.shape[:2] != (self.height, self.width):
                    raise VdError(f"frame is {img.shape[1]}x{img.shape[0]}, expected "
                                  f"{self.width}x{self.height} like the first frame",
                                  file=str(f))
                yield img
            return
        import cv2

        cap = cv2.VideoCapture(self.path)
        try:
            n = 0
            while True:
                ok, img = cap.read()
                if not ok or img is None:
                    break
                n += 1
                if img.ndim == 3:
                    img = cv2.cvtColor(img[:, :, :3], cv2.COLOR_BGR2RGB)
                img = _convert(img, gray, dtype)
                if img.shape[:2] != (self.height, self.width):
                    raise VdError(f"frame {n} has another size than frame 1", file=self.path)
                yield img
        finally:
            cap.release()
        if n == 0:
            raise VdError("the video has no frame OpenCV can decode (an empty or unreadable "
                          "video)", file=self.path)

    def read_all(self, *, gray: bool = True, dtype=np.uint8) -> np.ndarray:
        """Every frame as one array (N, H, W) or (N, H, W, 3) of `dtype`, after a memory
        budget check (:mod:`vdusd.budget`)."""
        c = 1 if gray else 3
        _check_budget(max(self.count, 1), self.height, self.width, c, np.dtype(dtype).itemsize)
        frames = list(self.iter_frames(gray=gray, dtype=dtype))
        return np.stack(frames)


def open_video(path: str | os.PathLike[str]) -> FrameSource:
    """Open the video `path` (module docstring): its size from the first frame, its frame
    count and fps; every file it reads is registered with the current run's output guard as
    an input. VdError (one line naming the file) for a file or folder that does not exist, a
    folder, an empty file, a movie OpenCV cannot open or decode, or a sequence with no frame
    or a gap."""
    from vdusd.output_guard import protect_file

    text = os.fspath(path)
    if is_sequence_pattern(text):
        files = sequence_files(text)
        for f in files:
            protect_file(str(f), "an input video frame")
        first = _read_image(files[0])
        return FrameSource(text, first.shape[1], first.shape[0], len(files), None, files)
    p = Path(text)
    if p.is_dir():
        raise VdError(f"is a folder; expected a movie file or an image-sequence pattern such "
                      f"as {_EXAMPLE}", file=text)
    if not p.is_file():
        raise VdError(f"no such file (expected a movie file or an image-sequence pattern such "
                      f"as {_EXAMPLE})", file=text)
    if p.stat().st_size == 0:
        raise VdError("the video file is empty (0 bytes)", file=text)
    protect_file(text, "an input video")
    if p.suffix.lower() in _CV_EXTS or p.suffix.lower() == ".exr":
        first = _read_image(p)
        return FrameSource(text, first.shape[1], first.shape[0], 1, None, [p])
    import cv2

    cap = cv2.VideoCapture(text)
    try:
        if not cap.isOpened():
            raise VdError("cannot open the video: OpenCV cannot open it as a movie (an image "
                          f"sequence is given as a pattern such as {_EXAMPLE})", file=text)
        ok, frame = cap.read()
        if not ok or frame is None:
            raise VdError("the video has no frame OpenCV can decode (an empty or unreadable "
                          "video)", file=text)
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        rate = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    finally:
        cap.release()
    src = FrameSource(text, frame.shape[1], frame.shape[0], count,
                      rate if math.isfinite(rate) and rate > 0 else None)
    if count <= 0:
        src.count = sum(1 for _ in src.iter_frames())
    return src


def read_frames(path: str | os.PathLike[str], *, gray: bool = True,
                fps: float | None = None, dtype=np.uint8) -> tuple[np.ndarray, float]:
    """Every frame of the video `path` and its frame rate: (frames, fps).

    frames: (N, H, W) grey (``gray=True``) or (N, H, W, 3) RGB of `dtype` (uint8 or float32,
    0..255); fps in frames per second (`fps` when given, else the movie's own, else 24). The
    errors of :func:`open_video` and :meth:`FrameSource.iter_frames`."""
    video = open_video(path)
    frames = video.read_all(gray=gray, dtype=dtype)
    return frames, video.rate(fps)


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
    return mask_from_document(ji.load_json(file, what="a MASK.json"), file)


def mask_from_document(doc: dict, file: str = "<mask>") -> MaskKeys:
    """A MASK.json document already in memory (e.g. a synthetic video's ``mask_doc``) as
    MaskKeys, with the checks of :func:`load_mask` (errors name `file`)."""
    from vdusd import json_input as ji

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
    polys = [np.round(cv_pixels(p * [sx, sy]) * 16).astype(np.int32)
             for p in mask_polygons(mask, frame)]
    if polys:
        cv2.fillPoly(out, polys, 1, lineType=cv2.LINE_8, shift=4)
    if dilate_px > 0 and polys:
        k = 2 * int(dilate_px) + 1
        out = cv2.dilate(out, np.ones((k, k), np.uint8))
    return out.astype(bool)


__all__ = ["DEFAULT_SEQUENCE_FPS", "FrameSource", "MaskKeys", "cv_pixels",
           "is_sequence_pattern", "load_mask", "mask_for_frame", "mask_from_document",
           "mask_polygons", "open_video",
           "read_frames", "sequence_files", "vd_pixels"]
