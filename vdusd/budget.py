"""Memory budget: estimate from a command's arguments what it will allocate, before it does.

Each estimate is a simple upper-bound formula (bytes) of the arrays the command holds at once;
the constants were measured on this code (peak RSS above a run that only opens the stage, small
demo shot: a 2 397-frame bake of 1 998 points with normals +117 MiB, a 2048x2048 render
+336 MiB, a 13x6 inch plot at 400 dpi +86 MiB, a 30 000-cell deformation lattice +34 MiB).
When an estimate exceeds the budget the command is refused with one line giving the estimate,
the budget and what to change, before it allocates anything large.

The budget is ``DEFAULT_BUDGET`` (4 GiB, a workstation's share for one tool), or the
``VDUSD_MAX_MEMORY`` environment variable, or a command's ``--max-memory SIZE`` option (e.g.
``16G``, ``512M``, ``2.5GiB``, plain bytes; ``0`` or ``none`` means no limit).

========================  ===========================================================
command                   estimate
========================  ===========================================================
bake                      frames x points x 16 B x arrays (points, normals: 12 B each per
                          frame, held in the layer until it is saved, plus a margin)
render                    width x height x 96 B (z, triangle id, colour, depth buffers and
                          the scan conversion's per-pixel temporaries)
plot                      (width x dpi) x (height x dpi) x 10 B (RGBA canvas and its copies)
deform                    lattice cells x 2 KiB (tetrahedra, adjacency, DFFD system)
recover-camera            points x 2 rows x 12 columns x 8 B x 8 copies (economy SVD,
                          refinement Jacobians, RANSAC samples)
========================  ===========================================================
"""

from __future__ import annotations

import math
import os
import re

from vdusd.errors import VdError

GIB = 1 << 30
MIB = 1 << 20
DEFAULT_BUDGET = 4 * GIB
"""Bytes one command may estimate to allocate unless told otherwise."""

BAKE_BYTES_PER_POINT_FRAME = 16
RENDER_BYTES_PER_PIXEL = 96
PLOT_BYTES_PER_PIXEL = 10
DEFORM_BYTES_PER_CELL = 2048
RECOVER_BYTES_PER_POINT = 2 * 12 * 8 * 8

_LIMIT: list[int | None] = []
_UNITS = {"": 1, "b": 1, "k": 1 << 10, "kb": 10**3, "kib": 1 << 10, "m": MIB, "mb": 10**6,
          "mib": MIB, "g": GIB, "gb": 10**9, "gib": GIB, "t": 1 << 40, "tb": 10**12,
          "tib": 1 << 40}


def parse_size(text: str, *, what: str = "--max-memory") -> int | None:
    """Bytes from ``16G`` / ``512M`` / ``2.5GiB`` / ``1e9`` (K, M, G, T are powers of 1024,
    KB, MB, GB, TB powers of 1000); None for ``0`` / ``none`` / ``unlimited`` (no limit)."""
    s = str(text).strip().lower()
    if s in ("0", "none", "unlimited", "off"):
        return None
    m = re.fullmatch(r"([0-9]*\.?[0-9]+(?:e[+-]?[0-9]+)?)\s*([a-z]*)", s)
    if not m or m.group(2) not in _UNITS:
        raise VdError(f"{what} {text!r} is not a size (expected e.g. 8G, 512M, 2.5GiB or bytes)")
    value = float(m.group(1)) * _UNITS[m.group(2)]
    if not math.isfinite(value) or value < 1:
        raise VdError(f"{what} {text!r} is not a positive size")
    return int(value)


def set_limit(limit: int | str | None) -> None:
    """Set the budget of this process (bytes, a size string, or None for no limit)."""
    _LIMIT[:] = [parse_size(limit) if isinstance(limit, str) else limit]


def reset() -> None:
    """Back to the default / environment budget."""
    _LIMIT.clear()


def limit() -> int | None:
    """The budget in bytes (None: no limit)."""
    if _LIMIT:
        return _LIMIT[0]
    env = os.environ.get("VDUSD_MAX_MEMORY")
    if env:
        return parse_size(env, what="VDUSD_MAX_MEMORY")
    return DEFAULT_BUDGET


def format_bytes(n: float) -> str:
    """1.5 GiB, 320 MiB, 12 KiB, 100 B."""
    for unit, size in (("TiB", 1 << 40), ("GiB", GIB), ("MiB", MIB), ("KiB", 1 << 10)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{int(n)} B"


def check(estimate: float, what: str, hint: str = "") -> float:
    """VdError when `estimate` bytes exceed the budget: "`what` needs about X, more than the
    memory budget Y (`hint`; or raise it with --max-memory)". Returns the estimate."""
    cap = limit()
    if cap is not None and not estimate <= cap:
        size = format_bytes(estimate) if math.isfinite(estimate) else "unbounded memory"
        tip = f"{hint}; or " if hint else ""
        raise VdError(f"{what} needs about {size}, more than the memory budget "
                      f"{format_bytes(cap)} ({tip}raise it with --max-memory)")
    return estimate


def bake_bytes(frames: int, points: int, *, arrays: int = 1) -> int:
    """Bytes a bake holds: every frame's `arrays` point-sized float3 arrays (points, normals)
    stay in the layer until it is saved (12 B per point, plus a margin)."""
    return int(frames) * int(points) * BAKE_BYTES_PER_POINT_FRAME * max(1, int(arrays))


def check_bake(frames: int, points: int, *, arrays: int = 1, mesh=None) -> float:
    """Refuse a bake of `frames` x `points` beyond the budget (see :func:`bake_bytes`). With
    `mesh` (the UsdGeom.Mesh baked), normals count as a second array when it authors them."""
    if mesh is not None:
        from pxr import UsdGeom

        pv = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("normals")
        if (pv and pv.HasAuthoredValue()) or mesh.GetNormalsAttr().HasAuthoredValue():
            arrays = max(arrays, 2)
    return check(bake_bytes(frames, points, arrays=arrays),
                 f"a bake of {frames} frame(s) x {points} point(s)",
                 "bake fewer frames (--frames A:B:STEP) or in chunks")


def check_image(width: int, height: int, *, what: str = "rendering") -> float:
    """Refuse a render of `width` x `height` pixels beyond the budget."""
    return check(float(width) * float(height) * RENDER_BYTES_PER_PIXEL,
                 f"{what} at {width}x{height} pixels", "use a smaller --size")


def check_figure(width_in: float, height_in: float, dpi: float) -> float:
    """Refuse a matplotlib figure of `width_in` x `height_in` inches at `dpi` beyond the
    budget."""
    px_w, px_h = width_in * dpi, height_in * dpi
    return check(px_w * px_h * PLOT_BYTES_PER_PIXEL,
                 f"a {width_in:g}x{height_in:g} inch figure at {dpi:g} dpi "
                 f"({px_w:.0f}x{px_h:.0f} pixels)", "use a smaller --size or --dpi")


def check_cells(cells: int) -> float:
    """Refuse a deformation lattice of about `cells` tetrahedra beyond the budget."""
    return check(float(cells) * DEFORM_BYTES_PER_CELL, f"a lattice of {cells} cells",
                 "use fewer --cells")


def check_points(points: int, *, what: str = "camera recovery") -> float:
    """Refuse a camera recovery from `points` correspondences beyond the budget."""
    return check(float(points) * RECOVER_BYTES_PER_POINT, f"{what} from {points} points",
                 "use fewer correspondences")
