"""Frames of a video for the contour tracker: a movie OpenCV's VideoCapture reads, or an image
sequence given as a printf pattern (``frames/frame.%04d.png``; PNG, JPEG, TIFF with OpenCV, EXR
with OpenImageIO). Frames are gray float32 images on a 0..255 scale (EXR values are scaled by
255), counted from 1.

(A minimal reader for this tracker; the lead merges it with the camera tracker's video_io.)
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from vdusd.errors import VdError

_PATTERN = re.compile(r"%(0?)(\d*)d")


@dataclass
class FrameSource:
    """An opened video: `count` frames of `width` x `height` pixels at `fps` (None when not
    known). Iterating yields gray float32 frames (H, W) in order."""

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

    def __iter__(self) -> Iterator[np.ndarray]:
        if self._files is not None:
            for f in self._files:
                yield _read_image(f, self.path, (self.width, self.height))
            return
        cap = cv2.VideoCapture(self.path)
        try:
            n = 0
            while True:
                ok, frame = cap.read()
                if not ok:
                    break
                n += 1
                yield _gray(frame)
            if n == 0:
                raise VdError("no frame could be decoded (expected a movie OpenCV reads)",
                              file=self.path)
        finally:
            cap.release()


def _gray(img: np.ndarray) -> np.ndarray:
    """A gray float32 image, 0..255, from an 8/16-bit or float image with 1, 3 or 4 channels
    (OpenCV's BGR order)."""
    a = np.asarray(img)
    if a.ndim == 3:
        if a.shape[2] == 4:
            a = a[:, :, :3]
        a = cv2.cvtColor(a, cv2.COLOR_BGR2GRAY) if a.shape[2] == 3 else a[:, :, 0]
    if a.dtype == np.uint16:
        return a.astype(np.float32) / 257.0
    if a.dtype.kind == "f":
        return (a.astype(np.float32) * 255.0)
    return a.astype(np.float32)


def _read_image(path: Path, video: str, size: tuple[int, int] | None) -> np.ndarray:
    if path.suffix.lower() == ".exr":
        import OpenImageIO as oiio  # noqa: N813

        buf = oiio.ImageBuf(str(path))
        if buf.has_error:
            raise VdError(f"cannot read frame {path.name}: {buf.geterror().strip()}", file=video)
        px = buf.get_pixels(oiio.FLOAT)
        img = _gray(px[:, :, [2, 1, 0]] if px.ndim == 3 and px.shape[2] >= 3 else px)
    else:
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise VdError(f"cannot read frame {path.name} (not an image OpenCV reads)",
                          file=video)
        img = _gray(raw)
    if size is not None and (img.shape[1], img.shape[0]) != size:
        raise VdError(f"frame {path.name} is {img.shape[1]}x{img.shape[0]}, the first frame "
                      f"{size[0]}x{size[1]}", file=video)
    return img


def _sequence_files(pattern: str) -> list[Path]:
    """The files of a printf pattern, in frame order (contiguous from the first one found)."""
    p = Path(pattern)
    m = list(_PATTERN.finditer(p.name))
    if len(m) != 1:
        raise VdError("an image-sequence pattern needs one %d or %0Nd field (e.g. "
                      "frame.%04d.png)", file=pattern)
    folder = p.parent
    mm = m[0]
    head, tail = p.name[:mm.start()], p.name[mm.end():]
    width = int(mm.group(2)) if mm.group(2) else 0
    digits = rf"\d{{{width}}}" if mm.group(1) else r"\d+"
    rx = re.compile(re.escape(head) + f"({digits})" + re.escape(tail) + "$")
    if not folder.is_dir():
        raise VdError("no such folder for the image sequence", file=pattern)
    found = {}
    for entry in os.scandir(folder):
        hit = rx.match(entry.name)
        if hit and entry.is_file():
            found[int(hit.group(1))] = Path(entry.path)
    if not found:
        return []
    first = min(found)
    files = []
    n = first
    while n in found:
        files.append(found[n])
        n += 1
    return files


def open_frames(path: str | os.PathLike[str]) -> FrameSource:
    """Open the video `path` (module docstring) and read its first frame's size. VdError for a
    missing or unreadable file, a sequence with no frame, or a movie OpenCV cannot decode."""
    text = str(path)
    if _PATTERN.search(Path(text).name):
        files = _sequence_files(text)
        if not files:
            raise VdError("no frame matches the image-sequence pattern (expected e.g. "
                          "frame.0001.png next to it)", file=text)
        first = _read_image(files[0], text, None)
        return FrameSource(text, first.shape[1], first.shape[0], len(files), None, files)
    p = Path(text)
    if p.is_dir():
        raise VdError("is a folder; expected a movie file or an image-sequence pattern "
                      "(frames/frame.%04d.png)", file=text)
    if not p.exists():
        raise VdError("no such file (expected a movie file or an image-sequence pattern)",
                      file=text)
    if p.stat().st_size == 0:
        raise VdError("the video file is empty", file=text)
    cap = cv2.VideoCapture(text)
    try:
        if not cap.isOpened():
            raise VdError("cannot open the video (not a movie OpenCV reads; for an image "
                          "sequence give a pattern such as frame.%04d.png)", file=text)
        ok, frame = cap.read()
        if not ok or frame is None:
            raise VdError("the video has no frame OpenCV can decode", file=text)
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    finally:
        cap.release()
    if count <= 0:
        count = sum(1 for _ in FrameSource(text, frame.shape[1], frame.shape[0], 0, None))
    return FrameSource(text, frame.shape[1], frame.shape[0], count,
                       fps if fps > 0 and np.isfinite(fps) else None)
