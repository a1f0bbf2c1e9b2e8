"""Read and write images with OpenImageIO: PNG (8-bit) and OpenEXR (half/float), atomically.

Arrays are (H, W, C) with row 0 at the top. Float arrays are display values in [0, 1] for PNG
(quantised to 8 bits) and written as they are to EXR; uint8 arrays are written as they are to
PNG and scaled to [0, 1] for EXR.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from vdusd.atomic import atomic_output, protect_file
from vdusd.errors import VdError

FORMATS = {".png": "png", ".exr": "exr", ".jpg": "jpeg", ".jpeg": "jpeg", ".tif": "tiff",
           ".tiff": "tiff"}


def _as_hwc(pixels: np.ndarray) -> np.ndarray:
    a = np.asarray(pixels)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.ndim != 3 or a.shape[2] not in (1, 2, 3, 4) or a.shape[0] == 0 or a.shape[1] == 0:
        raise VdError(f"image array has shape {a.shape}, expected (H, W) or (H, W, 1-4)")
    return a


def write_image(path: str | os.PathLike[str], pixels: np.ndarray) -> Path:
    """Write `pixels` to `path` (format from the extension: .png, .exr, .jpg, .tif) through a
    temporary file renamed into place. Returns the absolute path. Raises VdError when the
    extension is unknown or OpenImageIO fails."""
    import OpenImageIO as oiio  # noqa: N813

    out = Path(path)
    ext = out.suffix.lower()
    if ext not in FORMATS:
        raise VdError(f"unknown image extension {ext!r}, expected one of "
                      f"{', '.join(sorted(FORMATS))}", file=str(out))
    a = _as_hwc(pixels)
    if ext == ".exr":
        data = a.astype(np.float32) / 255.0 if a.dtype == np.uint8 else a.astype(np.float32)
        fmt = oiio.HALF
    else:
        if a.dtype == np.uint8:
            data = a
        else:
            data = np.clip(np.rint(a.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)
        fmt = oiio.UINT8
    data = np.ascontiguousarray(data)
    h, w, c = data.shape
    with atomic_output(out) as tmp:
        img = oiio.ImageOutput.create(str(tmp))
        if img is None:
            raise VdError(f"OpenImageIO cannot write {ext} files: {oiio.geterror()}",
                          file=str(out))
        spec = oiio.ImageSpec(w, h, c, fmt)
        if ext == ".exr":
            spec.attribute("compression", "zip")
        if not img.open(str(tmp), spec):
            raise VdError(f"OpenImageIO could not open the file: {img.geterror()}",
                          file=str(out))
        ok = img.write_image(data)
        err = img.geterror()
        img.close()
        if not ok:
            raise VdError(f"OpenImageIO could not write the image: {err}", file=str(out))
    return out.absolute()


def read_image(path: str | os.PathLike[str], *, dtype: str = "uint8") -> np.ndarray:
    """Read an image as an (H, W, C) array: uint8 (`dtype="uint8"`) or float32 in [0, 1]
    (`dtype="float"`). Raises VdError when the file cannot be read."""
    import OpenImageIO as oiio  # noqa: N813

    p = str(path)
    if not os.path.isfile(p):
        raise VdError("image file does not exist", file=p)
    protect_file(p, "an input image")
    inp = oiio.ImageInput.open(p)
    if inp is None:
        raise VdError(f"OpenImageIO cannot read the image: {oiio.geterror()}", file=p)
    try:
        fmt = oiio.UINT8 if dtype == "uint8" else oiio.FLOAT
        data = inp.read_image(0, 0, 0, inp.spec().nchannels, fmt)
        if data is None:
            raise VdError(f"OpenImageIO could not read the pixels: {inp.geterror()}", file=p)
    finally:
        inp.close()
    data = np.asarray(data)
    if data.ndim == 2:
        data = data[:, :, None]
    return data


def to_rgb(pixels: np.ndarray) -> np.ndarray:
    """Any (H, W[, C]) image as (H, W, 3) of the same dtype: grey replicated, alpha dropped
    (composited over white for uint8/float sketches with transparency)."""
    a = _as_hwc(pixels)
    c = a.shape[2]
    if c in (1, 2):
        rgb = np.repeat(a[:, :, :1], 3, axis=2)
        alpha = a[:, :, 1:2] if c == 2 else None
    else:
        rgb = a[:, :, :3]
        alpha = a[:, :, 3:4] if c == 4 else None
    if alpha is None:
        return np.ascontiguousarray(rgb)
    full = 255.0 if a.dtype == np.uint8 else 1.0
    f = rgb.astype(np.float64)
    al = alpha.astype(np.float64) / full
    out = f * al + full * (1.0 - al)
    return out.astype(a.dtype) if a.dtype != np.uint8 else np.rint(out).astype(np.uint8)
