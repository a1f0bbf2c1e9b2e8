"""Stage metadata for the layers vdusd writes, taken from the input stage's layer stack.

USD reads stage metadata (upAxis, metersPerUnit, timeCodesPerSecond, framesPerSecond, the time
range) from the root layer only, so a shot whose root layer sublayers a Z-up, centimetre
character reports USD's fallbacks (Y, 0.01, 24, no range). A layer vdusd writes over such a
stage takes every field from the *first opinion in the stage's root layer stack* instead: the
root layer, then its sublayers depth-first in strength order (session layers and muted layers
excluded), as :func:`layer_stack_metadata` composes them with ``UsdUtils.CopyLayerMetadata``.

The time range of a sublayer is mapped into the root layer's time: by the sublayer offsets
authored on the way down (``subLayerOffsets``, composed), after scaling by the ratio of the
adopted timeCodesPerSecond to the sublayer's own (its timeCodesPerSecond, else its
framesPerSecond, else the adopted rate), so the range written matches the rate written.
"""

from __future__ import annotations

from collections.abc import Iterable

from pxr import Sdf, Usd, UsdGeom, UsdUtils

__all__ = [
    "STAGE_METADATA",
    "TIME_RANGE",
    "copy_stage_metadata",
    "layer_stack_metadata",
    "stage_meters_per_unit",
    "stage_up_axis",
    "up_vector",
]

TIME_RANGE = ("startTimeCode", "endTimeCode")
STAGE_METADATA = ("upAxis", "metersPerUnit", "timeCodesPerSecond", "framesPerSecond",
                  *TIME_RANGE)


def _layer_tree(stage: Usd.Stage) -> list[tuple[Sdf.Layer, Sdf.LayerOffset]]:
    """(layer, composed authored sublayer offset) of the stage's root layer stack, strongest
    first (depth-first, as USD orders a layer stack); muted and unloadable sublayers skipped."""
    out: list[tuple[Sdf.Layer, Sdf.LayerOffset]] = []
    seen: set[str] = set()

    def walk(layer: Sdf.Layer, offset: Sdf.LayerOffset) -> None:
        if layer.identifier in seen:
            return
        seen.add(layer.identifier)
        out.append((layer, offset))
        offsets = list(layer.subLayerOffsets)
        for i, sub_path in enumerate(layer.subLayerPaths):
            sub = Sdf.Layer.FindRelativeToLayer(layer, sub_path)
            if sub is None or stage.IsLayerMuted(sub.identifier):
                continue
            walk(sub, offset * (offsets[i] if i < len(offsets) else Sdf.LayerOffset()))

    walk(stage.GetRootLayer(), Sdf.LayerOffset())
    return out


def _own_rate(layer: Sdf.Layer) -> float | None:
    if layer.HasTimeCodesPerSecond():
        return float(layer.timeCodesPerSecond)
    if layer.HasFramesPerSecond():
        return float(layer.framesPerSecond)
    return None


def layer_stack_metadata(stage: Usd.Stage) -> dict[str, object]:
    """Every layer metadata field authored anywhere in `stage`'s root layer stack, each with
    its first (strongest) opinion: ``UsdUtils.CopyLayerMetadata`` (sublayers skipped, no
    fallbacks baked) of each layer from the weakest to the strongest into one scratch layer,
    so a stronger layer's field replaces a weaker one's. ``startTimeCode``/``endTimeCode`` are
    in the root layer's time (module doc). Keys are Sdf layer field names (``upAxis``,
    ``metersPerUnit``, ``timeCodesPerSecond``, ``framesPerSecond``, ``startTimeCode``,
    ``endTimeCode``, ``defaultPrim``, ``customLayerData``, ...)."""
    tree = _layer_tree(stage)
    rate = next((float(layer.timeCodesPerSecond) for layer, _ in tree
                 if layer.HasTimeCodesPerSecond()), None)
    if rate is None:
        rate = next((float(layer.framesPerSecond) for layer, _ in tree
                     if layer.HasFramesPerSecond()), None)
    scratch = Sdf.Layer.CreateAnonymous("layer-stack-metadata.usda")
    for layer, offset in reversed(tree):
        UsdUtils.CopyLayerMetadata(layer, scratch, skipSublayers=True,
                                   bakeUnauthoredFallbacks=False)
        own = _own_rate(layer)
        ratio = 1.0 if rate is None or own is None or own <= 0 else rate / own
        if layer.HasStartTimeCode():
            scratch.startTimeCode = offset * (float(layer.startTimeCode) * ratio)
        if layer.HasEndTimeCode():
            scratch.endTimeCode = offset * (float(layer.endTimeCode) * ratio)
    root = scratch.pseudoRoot
    return {key: root.GetInfo(key) for key in root.ListInfoKeys()}


def _stage_value(stage: Usd.Stage, key: str) -> object:
    """What USD reports for `key` on `stage` (the root layer's value or USD's fallback)."""
    if key == "upAxis":
        return UsdGeom.GetStageUpAxis(stage)
    if key == "metersPerUnit":
        return UsdGeom.GetStageMetersPerUnit(stage)
    if key == "timeCodesPerSecond":
        return stage.GetTimeCodesPerSecond()
    if key == "framesPerSecond":
        return stage.GetFramesPerSecond()
    return None


def copy_stage_metadata(stage: Usd.Stage, layer: Sdf.Layer, *,
                        fields: Iterable[str] = STAGE_METADATA,
                        fallbacks: bool = True) -> dict[str, object]:
    """Author `fields` of `stage`'s layer stack metadata (:func:`layer_stack_metadata`: the
    first opinion in the root layer stack, never USD's fallback when some layer has one) on
    `layer`'s pseudo-root. A field that no layer of the stack authors gets, with `fallbacks`,
    the stage's own value (USD's fallback: Y up, 0.01 m, 24 per second) so the written layer
    states it explicitly; the time range is never invented (left unset when nobody authors
    it). Returns the fields written and their values."""
    found = layer_stack_metadata(stage)
    written: dict[str, object] = {}
    for key in fields:
        if key in found:
            value = found[key]
        elif fallbacks and key not in TIME_RANGE:
            value = _stage_value(stage, key)
        else:
            continue
        if value is None:
            continue
        layer.pseudoRoot.SetInfo(key, value)
        written[key] = value
    return written


def stage_up_axis(stage: Usd.Stage) -> str:
    """``"Y"`` or ``"Z"``: the up axis of `stage`'s layer stack (:func:`layer_stack_metadata`,
    the first opinion), else what USD reports (``UsdGeom.GetStageUpAxis``, fallback Y)."""
    value = layer_stack_metadata(stage).get("upAxis") or UsdGeom.GetStageUpAxis(stage)
    return "Z" if str(value).upper() == "Z" else "Y"


def stage_meters_per_unit(stage: Usd.Stage) -> float:
    """Metres per scene unit of `stage`'s layer stack (first opinion), else USD's value."""
    value = layer_stack_metadata(stage).get("metersPerUnit")
    return float(value) if value else float(UsdGeom.GetStageMetersPerUnit(stage))


def up_vector(axis: str) -> tuple[float, float, float]:
    """The unit up direction (world) of up axis ``"Y"`` or ``"Z"``."""
    return (0.0, 0.0, 1.0) if str(axis).upper() == "Z" else (0.0, 1.0, 0.0)
