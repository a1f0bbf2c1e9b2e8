"""2D joint targets of view-dependent posing (book §3.5.2): the targets file and joint lookup.

TARGETS.json (pixels: origin top-left, x right, y down — the convention of the correspondence
file of camera recovery)::

    {"image": {"width": 1920, "height": 1080},
     "targets": {"Hips/Spine/Chest/Neck/Head": [955.0, 210.5],
                 "LeftHand": [1210.0, 640.0]}}

A key is a joint path of the Skeleton, or a unique suffix of one (``"Neck/Head"``,
``"LeftHand"``): :func:`resolve_joint`. The correspondence-file shape is accepted too:
``"points": [{"joint": ..., "pixel": [x, y]}, ...]`` (entries without ``joint`` are ignored).
Optional top-level ``"skeleton"``: the Skeleton prim path when the stage has several.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from vdusd.errors import VdError
from vdusd.json_input import load_json

__all__ = ["JointTargets", "read_targets_file", "resolve_joint", "resolve_targets"]


@dataclass(frozen=True)
class JointTargets:
    """Joint targets as a targets file gives them.

    targets: joint key (a joint path or a unique suffix of one) → pixel [x, y] (pixels, origin
    top-left, y down). image_size: (W, H) in pixels of the image the pixels belong to, when
    the file says. skeleton: the Skeleton prim path the file names, or None. file: where they
    were read from (for error messages), or None."""

    targets: dict[str, list[float]]
    image_size: tuple[int, int] | None = None
    skeleton: str | None = None
    file: str | None = None


def read_targets_file(path: str | os.PathLike[str]) -> JointTargets:
    """Read a targets file (format in the module docstring). Raises VdError naming the file and
    the offending value on unreadable JSON, no targets, non-finite pixels or a bad image
    size."""
    file = str(path)
    data = load_json(file, what="a targets JSON file")
    if not isinstance(data, dict):
        raise VdError("expected a JSON object with 'targets' (or 'points')", file=file)
    raw: dict[str, object] = {}
    if "targets" in data:
        if not isinstance(data["targets"], dict):
            raise VdError("'targets' must map joint paths to [x, y] pixels", file=file)
        raw.update(data["targets"])
    if "points" in data:
        if not isinstance(data["points"], list):
            raise VdError("'points' must be a list", file=file)
        for i, pt in enumerate(data["points"]):
            if isinstance(pt, dict) and "joint" in pt:
                if "pixel" not in pt:
                    raise VdError(f"points[{i}] has a joint but no pixel", file=file)
                raw[str(pt["joint"])] = pt["pixel"]
    if not raw:
        raise VdError("no joint targets (expected 'targets': {joint: [x, y]})", file=file)
    targets: dict[str, list[float]] = {}
    for key, px in raw.items():
        ok = (isinstance(px, list | tuple) and len(px) == 2
              and all(isinstance(c, int | float) and not isinstance(c, bool) for c in px)
              and all(math.isfinite(float(c)) for c in px))
        if not ok:
            raise VdError(f"target of {key!r} is {px!r}, expected a finite pixel [x, y]",
                          file=file)
        targets[str(key)] = [float(px[0]), float(px[1])]
    size = None
    image = data.get("image")
    if image is not None:
        if not isinstance(image, dict):
            raise VdError("'image' must be an object with width and height", file=file)
        if "width" in image or "height" in image:
            w, h = image.get("width"), image.get("height")
            if not (isinstance(w, int) and isinstance(h, int) and w > 0 and h > 0):
                raise VdError(f"image width/height {w!r}x{h!r} must be positive integers",
                              file=file)
            size = (w, h)
    skel = data.get("skeleton")
    if skel is not None and not isinstance(skel, str):
        raise VdError(f"'skeleton' must be a prim path, got {skel!r}", file=file)
    return JointTargets(targets, size, skel, file)


def resolve_joint(joints: Sequence[str], key: str) -> int:
    """Index in `joints` (UsdSkel joint paths) of the joint named by a full path or by a unique
    path suffix (``"LeftHand"``, ``"Neck/Head"``); VdError when none or several match."""
    joints = list(joints)
    if key in joints:
        return joints.index(key)
    hits = [i for i, j in enumerate(joints) if j.endswith("/" + key)]
    if len(hits) == 1:
        return hits[0]
    if hits:
        raise VdError(f"joint {key!r} is ambiguous: {', '.join(joints[i] for i in hits)}")
    raise VdError(f"no joint {key!r} in the skeleton (expected a joint path or a unique "
                  "suffix of one)")


def resolve_targets(joints: Sequence[str], targets: Mapping[str | int, ArrayLike], *,
                    file: str | None = None) -> dict[int, np.ndarray]:
    """Joint index → pixel (2,) float64 for targets keyed by joint path, unique path suffix or
    joint index. VdError naming `file` for an unknown or ambiguous joint, an index out of
    range, a pixel that is not two finite numbers, or one joint targeted twice (by path and
    by suffix, say)."""
    out: dict[int, np.ndarray] = {}
    keys: dict[str | int, int] = {}
    for key, px in targets.items():
        try:
            if isinstance(key, int | np.integer) and not isinstance(key, bool):
                if not 0 <= int(key) < len(joints):
                    raise VdError(f"joint index {key} out of range 0..{len(joints) - 1}")
                j = int(key)
            else:
                j = resolve_joint(joints, str(key))
        except VdError as exc:
            raise VdError(str(exc), file=file) from None
        try:
            p = np.asarray(px, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            p = np.full(0, np.nan)
        if p.shape != (2,) or not np.all(np.isfinite(p)):
            raise VdError(f"target of {key!r} is {px!r}, expected a finite pixel [x, y]",
                          file=file)
        if j in out:
            first = next(k for k in keys if keys[k] == j)
            raise VdError(f"joint {joints[j]!r} is targeted twice ({first!r} and {key!r}); "
                          "expected one target per joint", file=file)
        out[j] = p
        keys[key] = j
    return out
