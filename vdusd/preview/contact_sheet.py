"""Contact sheets: images in a grid, each with its label (frame number or key view name).

Layout of a sheet with `rows` × `columns` cells of `cell_w` × `cell_h` image pixels: a margin
of `margin` pixels around and between cells, and above every image a label band of
`label_height` pixels. Cell i (row-major) has its image's top-left corner at

    x = margin + (i % columns) * (cell_w + margin)
    y = margin + (i // columns) * (cell_h + label_height + margin) + label_height

Images smaller or of another aspect than the cell are scaled to fit (aspect kept) and centred.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vdusd.errors import VdError
from vdusd.preview.images import to_rgb


@dataclass
class ContactSheet:
    """A composed sheet (uint8 RGB (H, W, 3)) and its grid geometry in pixels."""

    image: np.ndarray
    rows: int
    columns: int
    cell_w: int
    cell_h: int
    label_height: int
    margin: int

    def cell_origin(self, i: int) -> tuple[int, int]:
        """(x, y) pixel of the top-left corner of cell i's image area."""
        r, c = divmod(int(i), self.columns)
        x = self.margin + c * (self.cell_w + self.margin)
        y = self.margin + r * (self.cell_h + self.label_height + self.margin) + self.label_height
        return x, y


def _as_uint8_rgb(img: np.ndarray) -> np.ndarray:
    a = np.asarray(img)
    if a.dtype != np.uint8:
        a = np.clip(np.rint(a.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)
    return to_rgb(a)


def _fit(img: np.ndarray, cell_w: int, cell_h: int, background: np.ndarray) -> np.ndarray:
    import cv2

    h, w = img.shape[:2]
    s = min(cell_w / w, cell_h / h)
    nw, nh = max(1, round(w * s)), max(1, round(h * s))
    if (nw, nh) != (w, h):
        interp = cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR
        img = cv2.resize(img, (nw, nh), interpolation=interp)
    cell = np.empty((cell_h, cell_w, 3), dtype=np.uint8)
    cell[:] = background
    ox, oy = (cell_w - nw) // 2, (cell_h - nh) // 2
    cell[oy:oy + nh, ox:ox + nw] = img
    return cell


def contact_sheet(images: Sequence[np.ndarray], labels: Sequence[str] | None = None, *,
                  columns: int | None = None, cell_size: tuple[int, int] | None = None,
                  label_height: int = 22, margin: int = 6,
                  background=(32, 32, 36), label_color=(235, 235, 235)) -> ContactSheet:
    """Lay `images` (any mix of (H, W[, C]) uint8 or float in [0, 1]) out in a grid.

    columns: cells per row (default ceil(sqrt(n))). cell_size: (w, h) of each image area
    (default: the largest image's size). Each cell gets its label (default: its index) drawn
    with cv2.putText in the band above it. Returns the ContactSheet."""
    import cv2

    imgs = [_as_uint8_rgb(im) for im in images]
    n = len(imgs)
    if n == 0:
        raise VdError("a contact sheet needs at least one image")
    labels = [str(i) for i in range(n)] if labels is None else [str(s) for s in labels]
    if len(labels) != n:
        raise VdError(f"{len(labels)} labels for {n} images")
    cols = int(columns) if columns else math.ceil(math.sqrt(n))
    if cols <= 0:
        raise VdError(f"columns must be positive, got {cols}")
    cols = min(cols, n)
    rows = math.ceil(n / cols)
    if cell_size is None:
        cw = max(im.shape[1] for im in imgs)
        ch = max(im.shape[0] for im in imgs)
    else:
        cw, ch = int(cell_size[0]), int(cell_size[1])
    bg = np.asarray(background, dtype=np.uint8)
    H = margin + rows * (ch + label_height + margin)
    W = margin + cols * (cw + margin)
    sheet = np.empty((H, W, 3), dtype=np.uint8)
    sheet[:] = bg
    out = ContactSheet(sheet, rows, cols, cw, ch, label_height, margin)
    scale = max(0.35, min(0.8, label_height / 30.0))
    for i, (im, text) in enumerate(zip(imgs, labels, strict=True)):
        x, y = out.cell_origin(i)
        sheet[y:y + ch, x:x + cw] = _fit(im, cw, ch, bg)
        baseline_y = y - max(4, label_height // 4)
        cv2.putText(sheet, text, (x + 2, baseline_y), cv2.FONT_HERSHEY_SIMPLEX, scale,
                    tuple(int(v) for v in label_color), 1, cv2.LINE_AA)
    return out


def paired_sheet(top: Sequence[np.ndarray | None], bottom: Sequence[np.ndarray],
                 labels: Sequence[str], **kwargs) -> ContactSheet:
    """Two rows, one column per entry: `top[i]` (e.g. a key view's sketch, or None for a blank
    cell) above `bottom[i]` (its render) — the layout of the book's Fig. 3.12. Top cells are
    labelled "<label> sketch", bottom cells "<label>"."""
    n = len(bottom)
    if len(top) != n or len(labels) != n:
        raise VdError(f"paired sheet needs as many sketches ({len(top)}) and labels "
                      f"({len(labels)}) as renders ({n})")
    ref = _as_uint8_rgb(bottom[0]) if n else None
    if ref is None:
        raise VdError("a paired sheet needs at least one render")
    blanks = []
    for t in top:
        if t is None:
            blank = np.zeros_like(ref)
            blank[:] = np.asarray(kwargs.get("background", (32, 32, 36)), dtype=np.uint8)
            blanks.append(blank)
        else:
            blanks.append(t)
    names = [f"{s} sketch" if t is not None else f"{s} (no sketch)"
             for s, t in zip(labels, top, strict=True)]
    kwargs.setdefault("cell_size", (ref.shape[1], ref.shape[0]))
    return contact_sheet(list(blanks) + list(bottom), names + [str(s) for s in labels],
                         columns=n, **kwargs)
