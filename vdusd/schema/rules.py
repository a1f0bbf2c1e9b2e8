"""The one rule set of a view space's blending settings: valid tokens, defaults and ranges.

Every reader and writer of the settings goes through this module: the Python API
(:class:`BlendSettings`, ``vdusd.eval.blend.Evaluator``), the USD reader
(``vdusd.eval.query.ViewSpaceQuery``), the writer (``vdusd.authoring.viewspace``) and the
validator (``vdusd:ViewSpaceTarget``). So ``vdusd bake``, ``vdusd inspect``, ``vdusd validate``
and the Python API refuse the same values with the same message.

* The valid tokens (``SELECTIONS``, ``METRICS``, ``PROJECTIONS``) are the ``allowedTokens`` of
  ``VdViewSpace.vd:selection``, ``VdViewSpace.vd:metric`` and ``VdKeyView.vd:projection`` in the
  schema registry, and the defaults of :class:`BlendSettings` are VdViewSpace's fallbacks: no
  Python copy of plugInfo/schema.usda.
* The ranges (:data:`BLEND_RULES`) follow the book, §3.6.2:

  - ``vd:alpha`` >= 1: "α ≥ 1.0" right below equation 3.14 (values 2 to 4 are typical). The
    weights (1/d)^α would work for any α > 0, but below 1 they fall off more slowly than
    inverse distance, which the book rules out.
  - ``vd:epsilon`` > 0: the book's exact-key-pose rule is "when any d < ε, that weight is 1 and
    all others 0", with ε "a very small number like 1e-6". With ε = 0 the rule could never
    fire (no distance is < 0), so a camera a rounding error away from a key camera would not
    reproduce the key pose exactly.
  - ``vd:threshold`` >= 0 (not NaN; +inf allowed: every key view lies within it): d_thresh is
    a distance "decided by the animator". 0 selects only key views the camera sits exactly on,
    else the nearest key view alone (the radial fallback).
  - ``vd:maxKeyViews`` a whole number >= 1: r, the size of the r-closest set.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from pxr import Usd

import vdusd  # noqa: F401  (registers the schema plugin before the schema registry is used)
from vdusd.errors import PluginNotRegisteredError, VdError

__all__ = [
    "BLEND_RULES",
    "METRICS",
    "PROJECTIONS",
    "SELECTIONS",
    "BlendSettings",
    "Rule",
    "allowed_tokens",
    "blend_settings_problems",
    "check_blend_settings",
    "fallback",
    "read_blend_settings",
]


def _definition(schema_type: str) -> Usd.PrimDefinition:
    reg = Usd.SchemaRegistry()
    d = reg.FindConcretePrimDefinition(schema_type) or reg.FindAppliedAPIPrimDefinition(
        schema_type)
    if d is None:
        raise PluginNotRegisteredError(f"schema type {schema_type} is unknown to "
                                       "Usd.SchemaRegistry; import vdusd first")
    return d


def allowed_tokens(schema_type: str, prop: str) -> tuple[str, ...]:
    """The ``allowedTokens`` of attribute `prop` of `schema_type` in the schema registry."""
    spec = _definition(schema_type).GetSchemaAttributeSpec(prop)
    tokens = spec.GetInfo("allowedTokens") if spec is not None else None
    if not tokens:
        raise PluginNotRegisteredError(f"{schema_type}.{prop} declares no allowedTokens")
    return tuple(str(t) for t in tokens)


def fallback(schema_type: str, prop: str) -> Any:
    """The schema fallback of attribute `prop` of `schema_type` (None when it has none)."""
    return _definition(schema_type).GetAttributeFallbackValue(prop)


SELECTIONS: tuple[str, ...] = allowed_tokens("VdViewSpace", "vd:selection")
METRICS: tuple[str, ...] = allowed_tokens("VdViewSpace", "vd:metric")
PROJECTIONS: tuple[str, ...] = allowed_tokens("VdKeyView", "vd:projection")


# ----------------------------------------------------------------------------------------------
# the ranges


def _number(value: Any) -> float | None:
    if isinstance(value, bool):
        return None
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


def _at_least_one(value: Any) -> bool:
    x = _number(value)
    return x is not None and math.isfinite(x) and x >= 1.0


def _positive(value: Any) -> bool:
    x = _number(value)
    return x is not None and math.isfinite(x) and x > 0.0


def _non_negative(value: Any) -> bool:
    x = _number(value)
    return x is not None and not math.isnan(x) and x >= 0.0


def _count(value: Any) -> bool:
    x = _number(value)
    return x is not None and math.isfinite(x) and x == int(x) and x >= 1


@dataclass(frozen=True)
class Rule:
    """One setting's rule: the VdViewSpace attribute, the BlendSettings field, what is
    expected (the words of the message) and the test."""

    attr: str
    field: str
    expected: str
    ok: Callable[[Any], bool]

    def message(self, value: Any) -> str:
        """The one message for `value` breaking this rule: ``<attr> is <value>, expected ...``."""
        return f"{self.attr} is {value!r}, expected {self.expected}"


BLEND_RULES: tuple[Rule, ...] = (
    Rule("vd:selection", "selection", f"one of {', '.join(SELECTIONS)}",
         lambda v: v in SELECTIONS),
    Rule("vd:metric", "metric", f"one of {', '.join(METRICS)}", lambda v: v in METRICS),
    Rule("vd:threshold", "threshold", "a number >= 0 (d_thresh, book 3.6.2)", _non_negative),
    Rule("vd:maxKeyViews", "max_key_views", "a whole number >= 1 (r, book 3.6.2)", _count),
    Rule("vd:alpha", "alpha", "a finite number >= 1 (book equation 3.14)", _at_least_one),
    Rule("vd:epsilon", "epsilon", "a finite number > 0 (book 3.6.2)", _positive),
)


# ----------------------------------------------------------------------------------------------
# the settings


@dataclass(frozen=True)
class BlendSettings:
    """The blending settings of a VdViewSpace (see plugInfo/schema.usda for their meaning).
    Defaults are the schema's fallbacks; constructing settings outside :data:`BLEND_RULES`
    raises VdError with the rule's message."""

    selection: str = str(fallback("VdViewSpace", "vd:selection"))
    metric: str = str(fallback("VdViewSpace", "vd:metric"))
    threshold: float = float(fallback("VdViewSpace", "vd:threshold"))
    max_key_views: int = int(fallback("VdViewSpace", "vd:maxKeyViews"))
    alpha: float = float(fallback("VdViewSpace", "vd:alpha"))
    epsilon: float = float(fallback("VdViewSpace", "vd:epsilon"))
    use_sampling_order: bool = bool(fallback("VdViewSpace", "vd:useSamplingOrder"))

    def __post_init__(self) -> None:
        check_blend_settings(self)


def blend_settings_problems(settings: BlendSettings | Mapping[str, Any]) -> list[tuple[str, str]]:
    """(attribute name, message) for every rule of :data:`BLEND_RULES` that `settings` (a
    BlendSettings or a mapping of its field names to values) breaks, in rule order."""
    values = settings if isinstance(settings, Mapping) else {
        r.field: getattr(settings, r.field) for r in BLEND_RULES}
    return [(r.attr, r.message(values[r.field])) for r in BLEND_RULES
            if r.field in values and not r.ok(values[r.field])]


def check_blend_settings(settings: BlendSettings | Mapping[str, Any], *,
                         file: str | None = None, prim: str | None = None,
                         file_of: Callable[[str], str | None] | None = None) -> None:
    """Raise VdError with the message of the first rule `settings` breaks (nothing when it
    keeps them all). The error names `file` (or ``file_of(attribute name)``, e.g. the layer
    authoring that attribute) and `prim` when given."""
    problems = blend_settings_problems(settings)
    if problems:
        attr, message = problems[0]
        where = file_of(attr) if file_of is not None else file
        raise VdError(message, file=where, prim=prim)


def read_blend_settings(prim: Usd.Prim, *, file_of: Callable[[str], str | None] | None = None,
                        ) -> BlendSettings:
    """The BlendSettings of a VdViewSpace prim (authored values, else the schema's fallbacks).
    VdError naming the prim (and ``file_of(attribute)`` or the root layer) when a value breaks
    its rule."""
    def get(name: str) -> Any:
        attr = prim.GetAttribute(name)
        return attr.Get() if attr else fallback("VdViewSpace", name)

    values = {r.field: get(r.attr) for r in BLEND_RULES}
    values["use_sampling_order"] = bool(get("vd:useSamplingOrder"))
    path = str(prim.GetPath())
    if file_of is None:
        root = prim.GetStage().GetRootLayer()
        check_blend_settings(values, file=root.identifier, prim=path)
    else:
        check_blend_settings(values, file_of=file_of, prim=path)
    return BlendSettings(selection=str(values["selection"]), metric=str(values["metric"]),
                         threshold=float(values["threshold"]),
                         max_key_views=int(values["max_key_views"]),
                         alpha=float(values["alpha"]), epsilon=float(values["epsilon"]),
                         use_sampling_order=values["use_sampling_order"])
