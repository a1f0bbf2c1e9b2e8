"""Provenance of key views, pose samples and camera paths (VdProvenanceAPI, book 4.4).

A multimodal view space composes key views made from sketches, video and motion capture as
separate layers over one character; each records the file and the method it came from, so
``inspect`` and the guides can say which is which. Transplanted, extended and seamed camera
paths record their source camera and frame range the same way.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from pxr import Gf, Sdf, Usd

from vdusd.errors import VdError
from vdusd.schema.classes import ProvenanceAPI

METHODS = ("manual", "sketch", "video", "mocap", "transplant", "extend", "seam")
"""The values of ``vd:provenance:method`` (the schema's allowedTokens)."""


@dataclass(frozen=True)
class Provenance:
    """What VdProvenanceAPI says about one prim."""

    method: str
    source: str | None = None
    """The source file as authored (an asset path), or None."""
    detail: str | None = None
    frame_range: tuple[float, float] | None = None
    """First and last source frame (or time code), or None."""


def record_provenance(prim: Usd.Prim, method: str, source: str | os.PathLike[str] | None = None,
                      *, detail: str | None = None,
                      frame_range: tuple[float, float] | None = None) -> None:
    """Apply VdProvenanceAPI to `prim` (a VdKeyView, VdPoseSample, VdCameraPath or Camera) in
    the stage's edit target and author its method, source file, detail and frame range."""
    if method not in METHODS:
        raise VdError(f"provenance method {method!r} is not one of {', '.join(METHODS)}",
                      prim=str(prim.GetPath()))
    if not ProvenanceAPI.CanApply(prim):
        raise VdError(f"VdProvenanceAPI cannot be applied to a {prim.GetTypeName() or 'typeless'} "
                      "prim (expected a VdKeyView, VdPoseSample, VdCameraPath or Camera)",
                      prim=str(prim.GetPath()))
    api = ProvenanceAPI.Apply(prim)
    api.CreateProvenanceMethodAttr(method)
    if source is not None:
        api.CreateProvenanceSourceAttr(Sdf.AssetPath(os.fspath(source)))
    if detail is not None:
        api.CreateProvenanceDetailAttr(detail)
    if frame_range is not None:
        api.CreateProvenanceFrameRangeAttr(Gf.Vec2d(float(frame_range[0]),
                                                    float(frame_range[1])))


def read_provenance(prim: Usd.Prim) -> Provenance | None:
    """The provenance `prim` records, or None when VdProvenanceAPI is not applied."""
    if not prim or not prim.HasAPI("VdProvenanceAPI"):
        return None
    api = ProvenanceAPI(prim)
    source = api.GetProvenanceSourceAttr().Get()
    rng = api.GetProvenanceFrameRangeAttr().Get()
    return Provenance(
        method=str(api.GetProvenanceMethodAttr().Get() or "manual"),
        source=(source.path or None) if source is not None else None,
        detail=api.GetProvenanceDetailAttr().Get() or None,
        frame_range=(float(rng[0]), float(rng[1])) if rng is not None else None)
