"""Validators for vdusd stages, registered with OpenUSD's UsdValidation framework.

usd-core 26.11's Python bindings expose ``UsdValidation.ValidationRegistry().RegisterPrimValidator``
and ``RegisterStageValidator`` taking a ``ValidatorMetadata`` and a Python callable, so the vdusd
checks are real UsdValidation validators: after :func:`register_validators` they are found by
name (``vdusd:...``) or keyword (``vdusd``) through the registry, run inside a
``UsdValidation.ValidationContext`` beside the stock validators, and report
``UsdValidation.ValidationError`` objects whose sites name the offending prim.

The checks (validator name → what it reports):

* ``vdusd:ViewSpaceTarget`` (VdViewSpace): vd:target names one or more existing Meshes (or
  prims with Meshes with the pose variant set under them), each with the pose variant set; a
  view space with no target is an error (it drives nothing, the bake refuses it); blending
  settings keep the one rule set of :mod:`vdusd.schema.rules`
  (selection and metric among the schema's allowedTokens, threshold >= 0, maxKeyViews a whole
  number >= 1, alpha >= 1, epsilon > 0), each broken rule one error with the rule's message.
* ``vdusd:PoseVariantPointCount`` (VdViewSpace): for every driven mesh
  (:func:`vdusd.schema.query.resolve_targets`), every variant of its pose variant set
  has points, as many as the base mesh (its own points: the strongest non-variant opinion,
  else its rest variant, else the composed value), enough for the mesh topology, and finite;
  so does every bake time sample of the mesh.
* ``vdusd:PoseSampleVariant`` (VdPoseSample): vd:pose names an existing variant of the target
  mesh's pose variant set; distance and focal length finite and > 0; sampling time finite.
* ``vdusd:ViewDirection`` (VdKeyView, VdCameraPath): vd:direction is finite and unit (to 1e-6),
  at the default and every time sample; vd:lookAt finite.
* ``vdusd:KeyViewCamera`` (VdKeyView, VdPoseSample): vd:camera targets exist and are
  UsdGeom.Camera prims; a key view without a camera is a warning.
* ``vdusd:PoseSamplesSorted`` (VdKeyView): the VdPoseSample children are sorted by distance
  (ties by focal length, then sampling time) and no two share (distance, focal length,
  sampling time); a key view without samples is an error.
* ``vdusd:UndrivenPoseMesh`` (stage): a warning for every skinned Mesh (UsdSkel-bound, with
  joint influences) that has pose variants but that no view space drives (its key poses would
  never reach a bake).
* ``vdusd:BakeTimeRange`` (stage): every bake layer of the stage (a layer whose customLayerData
  holds vdusd bake provenance) has time samples covering the time range over which its camera
  (and the camera's ancestors' transforms) is animated.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdValidation

import vdusd  # noqa: F401  (registers the schema plugin before the schema registry is used)
from vdusd.errors import VdError
from vdusd.schema.classes import CameraPath, KeyView
from vdusd.schema.pose_variants import pose_variant_set, read_variant_values
from vdusd.schema.query import (
    KeyViewQuery,
    PoseSampleQuery,
    TargetQuery,
    resolve_targets,
    view_space_of,
)
from vdusd.schema.rules import BLEND_RULES, blend_settings_problems, fallback
from vdusd.schema.skinning import has_joint_influences
from vdusd.schema.tokens import Tokens

KEYWORD = "vdusd"
UNIT_TOLERANCE = 1e-6

_E = UsdValidation.ValidationErrorType.Error
_W = UsdValidation.ValidationErrorType.Warn


# ----------------------------------------------------------------------------------------------
# helpers


def _err(name: str, prim: Usd.Prim, message: str, *, warn: bool = False,
         attr: str | None = None) -> UsdValidation.ValidationError:
    path = prim.GetPath() if attr is None else prim.GetPath().AppendProperty(attr)
    site = UsdValidation.ValidationErrorSite(prim.GetStage(), path)
    return UsdValidation.ValidationError(name, _W if warn else _E, [site], message)


def _stage_err(name: str, stage: Usd.Stage, path: Sdf.Path | str, message: str, *,
               warn: bool = False) -> UsdValidation.ValidationError:
    site = UsdValidation.ValidationErrorSite(stage, Sdf.Path(str(path)))
    return UsdValidation.ValidationError(name, _W if warn else _E, [site], message)


def _targets(view_space: Usd.Prim) -> tuple[TargetQuery, ...]:
    """Every Mesh the view space drives (its vd:target problems are vdusd:ViewSpaceTarget's)."""
    return resolve_targets(view_space, mesh_descendants=True).targets


#: The name of a mesh's pose variant set (kept under its old name for callers).
pose_variant_set_name = pose_variant_set


def variant_points(mesh: Usd.Prim, variant_set: str) -> dict[str, tuple[object | None, str]]:
    """Per variant of `variant_set` on `mesh` (composed names): (its ``points`` as USD composes
    them for the variant, or None; identifier of the layer holding them, or ""), read without
    switching selections (:func:`vdusd.schema.pose_variants.read_variant_values`)."""
    values = read_variant_values(mesh, variant_set)
    return {n: (None, "") if v is None or v.value is None else (v.value, v.layer)
            for n, v in values.items()}


def base_point_count(mesh: Usd.Prim) -> tuple[int | None, str]:
    """(number of points of the base mesh, where it came from): see
    :meth:`vdusd.schema.query.TargetQuery.base_point_count`."""
    return TargetQuery(mesh).base_point_count()


def _vec(value) -> np.ndarray | None:
    if value is None:
        return None
    return np.asarray(list(value), dtype=np.float64)


# ----------------------------------------------------------------------------------------------
# validators (each: (prim, timeRange) -> list[ValidationError], or (stage, timeRange))


def check_view_space_target(prim: Usd.Prim, time_range=None) -> list:
    """vdusd:ViewSpaceTarget on a VdViewSpace."""
    name = "ViewSpaceTarget"
    out = []
    found = resolve_targets(prim, mesh_descendants=True)
    if not found.paths:
        out.append(_err(name, prim, "vd:target has no targets: the view space drives no mesh "
                        "(expected one or more Meshes, or a prim with posable Meshes under it)",
                        attr=Tokens.vdTarget))
    else:
        for problem in found.problems:
            out.append(_err(name, prim, problem.message, attr=Tokens.vdTarget))
        for target in found.targets:
            if not target.has_variant_set:
                out.append(_err(name, prim, f"target mesh {target.path} has no variant set "
                                f"{target.variant_set!r} holding the key poses",
                                attr=Tokens.vdTarget))
    # the blending settings: the one rule set of vdusd.schema.rules, one error per broken rule
    values = {}
    for rule in BLEND_RULES:
        attr = prim.GetAttribute(rule.attr)
        values[rule.field] = attr.Get() if attr else fallback(Tokens.VdViewSpace, rule.attr)
    for attr_name, message in blend_settings_problems(values):
        out.append(_err(name, prim, message, attr=attr_name))
    return out


def check_pose_variant_point_count(prim: Usd.Prim, time_range=None) -> list:
    """vdusd:PoseVariantPointCount on a VdViewSpace (checks its target mesh)."""
    name = "PoseVariantPointCount"
    out = []
    for target in _targets(prim):  # no target: reported by vdusd:ViewSpaceTarget
        out.extend(_point_count_findings(name, target))
    return out


def _point_count_findings(name: str, target: TargetQuery) -> list:
    mesh, vset = target.prim, target.variant_set
    count, source = target.base_point_count()
    geom = target.mesh
    indices = geom.GetFaceVertexIndicesAttr().Get()
    needed = int(np.max(np.asarray(indices))) + 1 if indices is not None and len(indices) else 0
    out = []
    mpath = mesh.GetPath()
    if count is not None and count < needed:
        out.append(_err(name, mesh, f"base mesh has {count} points ({source}) but "
                        f"faceVertexIndices reach point {needed - 1}", attr="points"))
    expected = count if count is not None else needed
    for vname, vv in sorted(target.variant_points.items()):
        value, layer_id = (None, "") if vv is None else (vv.value, vv.layer)
        if value is None:
            out.append(_err(name, mesh, f"pose variant {vset}={vname} authors no points "
                            f"(expected {expected})", attr="points"))
            continue
        arr = np.asarray(value, dtype=np.float64).reshape(-1, 3)
        if arr.shape[0] != expected:
            out.append(_err(name, mesh, f"pose variant {vset}={vname} has {arr.shape[0]} points "
                            f"in {layer_id}, the base mesh {mpath} has {expected}",
                            attr="points"))
        elif not np.all(np.isfinite(arr)):
            bad = int(np.argwhere(~np.isfinite(arr))[0, 0])
            out.append(_err(name, mesh, f"pose variant {vset}={vname} point {bad} is not finite",
                            attr="points"))
    attr = geom.GetPointsAttr()
    for t in attr.GetTimeSamples():
        value = attr.Get(t)
        n = len(value) if value is not None else 0
        if n != expected:
            out.append(_err(name, mesh, f"points time sample {t:g} has {n} points, the base "
                            f"mesh has {expected}", attr="points"))
            break
    return out


def check_pose_sample_variant(prim: Usd.Prim, time_range=None) -> list:
    """vdusd:PoseSampleVariant on a VdPoseSample."""
    name = "PoseSampleVariant"
    out = []
    sample = PoseSampleQuery(prim)
    for attr_name, value in ((Tokens.vdDistance, sample.distance),
                             (Tokens.vdFocalLength, sample.focal_length)):
        if value is None or not (math.isfinite(value) and value > 0):
            out.append(_err(name, prim, f"{attr_name} is {value}, expected finite and > 0",
                            attr=attr_name))
    st = sample.sampling_time
    if st is not None and not math.isfinite(st):
        out.append(_err(name, prim, f"vd:samplingTime is {st}, expected finite",
                        attr=Tokens.vdSamplingTime))
    pose = sample.pose
    if not pose:
        out.append(_err(name, prim, "vd:pose is empty, expected the name of a pose variant",
                        attr=Tokens.vdPose_))
        return out
    vs = view_space_of(prim)
    if vs is None:
        out.append(_err(name, prim, "pose sample is not under a VdViewSpace", warn=True))
        return out
    for target in _targets(vs):  # no target: reported by vdusd:ViewSpaceTarget
        names = list(target.variant_names)
        if pose not in names:
            have = ", ".join(names) if names else "none"
            out.append(_err(name, prim, f"vd:pose {pose!r} is not a variant of {target.path}"
                            f"'s variant set {target.variant_set!r} (variants: {have})",
                            attr=Tokens.vdPose_))
    return out


def _direction_problem(v: np.ndarray | None) -> str | None:
    if v is None:
        return "is not authored"
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        return f"{v.tolist()} is not finite"
    n = float(np.linalg.norm(v))
    if abs(n - 1.0) > UNIT_TOLERANCE:
        return f"{v.tolist()} has length {n:.9g}, expected a unit vector"
    return None


def check_view_direction(prim: Usd.Prim, time_range=None) -> list:
    """vdusd:ViewDirection on a VdKeyView or VdCameraPath."""
    name = "ViewDirection"
    out = []
    schema = KeyView(prim) if prim.IsA(Tokens.VdKeyView) else CameraPath(prim)
    attr = schema.GetDirectionAttr()
    if not attr:
        return [_err(name, prim, "vd:direction is missing", attr=Tokens.vdDirection)]
    samples = attr.GetTimeSamples()
    times = [Usd.TimeCode.Default()] if not samples else [Usd.TimeCode(t) for t in samples]
    for t in times:
        problem = _direction_problem(_vec(attr.Get(t)))
        if problem:
            when = "" if t.IsDefault() else f" at time {t.GetValue():g}"
            out.append(_err(name, prim, f"vd:direction{when} {problem}", attr=Tokens.vdDirection))
            break
    attr = schema.GetLookAtAttr()
    if attr and attr.HasAuthoredValue():
        samples = attr.GetTimeSamples()
        times = [Usd.TimeCode.Default()] if not samples else [Usd.TimeCode(t) for t in samples]
        for t in times:
            v = _vec(attr.Get(t))
            if v is None or not np.all(np.isfinite(v)):
                out.append(_err(name, prim, f"vd:lookAt {None if v is None else v.tolist()} is "
                                "not finite", attr=Tokens.vdLookAt))
                break
    return out


def check_key_view_camera(prim: Usd.Prim, time_range=None) -> list:
    """vdusd:KeyViewCamera on a VdKeyView or VdPoseSample."""
    name = "KeyViewCamera"
    is_key_view = prim.IsA(Tokens.VdKeyView)
    targets = list((KeyViewQuery(prim) if is_key_view else PoseSampleQuery(prim)).cameras)
    if not targets:
        if is_key_view:
            return [_err(name, prim, "key view has no vd:camera (no key camera to look through)",
                         warn=True, attr=Tokens.vdCamera)]
        return []
    out = []
    if len(targets) > 1:
        out.append(_err(name, prim, f"vd:camera has {len(targets)} targets, expected one",
                        attr=Tokens.vdCamera))
    for t in targets:
        cam = prim.GetStage().GetPrimAtPath(t)
        if not cam:
            out.append(_err(name, prim, f"vd:camera target {t} does not exist",
                            attr=Tokens.vdCamera))
        elif not cam.IsA(UsdGeom.Camera):
            out.append(_err(name, prim, f"vd:camera target {t} is a "
                            f"{cam.GetTypeName() or 'typeless prim'}, expected a Camera",
                            attr=Tokens.vdCamera))
    return out


def check_pose_samples_sorted(prim: Usd.Prim, time_range=None) -> list:
    """vdusd:PoseSamplesSorted on a VdKeyView."""
    name = "PoseSamplesSorted"
    samples = KeyViewQuery(prim).samples
    if not samples:
        return [_err(name, prim, "key view has no VdPoseSample children (no key pose)")]
    keys = []
    for s in samples:  # a value missing (schema not registered) sorts as NaN: never "unsorted"
        vals = tuple(math.nan if v is None else v
                     for v in (s.distance, s.focal_length, s.sampling_time))
        keys.append((vals, s.name))
    out = []
    for (k0, n0), (k1, n1) in itertools.pairwise(keys):
        if k1 < k0:
            out.append(_err(name, prim, f"pose samples are not sorted by distance: {n1} "
                            f"(distance {k1[0]:g}, focal {k1[1]:g}, time {k1[2]:g}) follows {n0} "
                            f"(distance {k0[0]:g}, focal {k0[1]:g}, time {k0[2]:g})"))
            break
    seen: dict[tuple, str] = {}
    for k, n in keys:
        if k in seen:
            out.append(_err(name, prim, f"pose samples {seen[k]} and {n} share distance {k[0]:g}, "
                            f"focal length {k[1]:g} and sampling time {k[2]:g}; expected unique "
                            "tuples"))
        else:
            seen[k] = n
    return out


BAKE_KEYS = ("vdusd", "vdusd:bake", "vdBake")


def bake_provenance(layer: Sdf.Layer) -> dict | None:
    """The vdusd bake provenance dictionary of `layer`'s customLayerData, or None when the layer
    is not a vdusd bake layer."""
    data = layer.customLayerData or {}
    for key in BAKE_KEYS:
        value = data.get(key)
        if isinstance(value, dict):
            inner = value.get("bake") if isinstance(value.get("bake"), dict) else value
            if any(k in inner for k in ("camera", "cameraPath", "camera_path")):
                return dict(inner)
    return None


def _bake_camera_path(prov: dict) -> str | None:
    for k in ("camera", "cameraPath", "camera_path"):
        v = prov.get(k)
        if v:
            return str(v)
    return None


def _animated_range(prim: Usd.Prim) -> tuple[float, float] | None:
    """(first, last) time sample over the attributes of `prim` and the xformOps of its
    ancestors, i.e. the time range over which the camera moves or changes; None if static."""
    times: list[float] = []
    for attr in prim.GetAttributes():
        times.extend(attr.GetTimeSamples())
    p = prim.GetParent()
    while p and not p.IsPseudoRoot():
        xf = UsdGeom.Xformable(p)
        if xf:
            for op in xf.GetOrderedXformOps():
                times.extend(op.GetAttr().GetTimeSamples())
        p = p.GetParent()
    if not times:
        return None
    return min(times), max(times)


def _layer_sample_range(layer: Sdf.Layer) -> tuple[float, float] | None:
    times: list[float] = []

    def visit(path: Sdf.Path) -> None:
        if path.IsPropertyPath():
            times.extend(layer.ListTimeSamplesForPath(path))

    layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    if not times:
        return None
    return min(times), max(times)


def check_bake_time_range(stage: Usd.Stage, time_range=None) -> list:
    """vdusd:BakeTimeRange on the stage."""
    name = "BakeTimeRange"
    out = []
    for layer in stage.GetLayerStack(includeSessionLayers=False):
        prov = bake_provenance(layer)
        if prov is None:
            continue
        cam_path = _bake_camera_path(prov)
        if not cam_path or not Sdf.Path.IsValidPathString(cam_path):
            out.append(_stage_err(name, stage, Sdf.Path.absoluteRootPath,
                                  f"bake layer {layer.identifier} names no valid camera in its "
                                  f"provenance ({cam_path!r})"))
            continue
        cam = stage.GetPrimAtPath(cam_path)
        if not cam or not cam.IsA(UsdGeom.Camera):
            out.append(_stage_err(name, stage, cam_path, f"bake layer {layer.identifier} was "
                                  f"baked for camera {cam_path}, which is not a Camera on this "
                                  "stage"))
            continue
        cam_range = _animated_range(cam)
        if cam_range is None:
            continue
        bake_range = _layer_sample_range(layer)
        if bake_range is None:
            out.append(_stage_err(name, stage, cam_path, f"bake layer {layer.identifier} has no "
                                  f"time samples but camera {cam_path} is animated over "
                                  f"{cam_range[0]:g}..{cam_range[1]:g}"))
            continue
        if bake_range[0] > cam_range[0] + 1e-9 or bake_range[1] < cam_range[1] - 1e-9:
            out.append(_stage_err(name, stage, cam_path, f"bake layer {layer.identifier} covers "
                                  f"time {bake_range[0]:g}..{bake_range[1]:g} but camera "
                                  f"{cam_path} is animated over {cam_range[0]:g}.."
                                  f"{cam_range[1]:g}; re-bake over the camera's range"))
    return out


def check_undriven_pose_mesh(stage: Usd.Stage, time_range=None) -> list:
    """vdusd:UndrivenPoseMesh on the stage: a warning per skinned Mesh with pose variants that
    no view space drives."""
    name = "UndrivenPoseMesh"
    driven: set[Sdf.Path] = set()
    meshes = []
    for prim in stage.Traverse():
        if prim.IsA(Tokens.VdViewSpace):
            driven.update(t.path for t in _targets(prim))
        elif prim.IsA(UsdGeom.Mesh):
            meshes.append(prim)
    out = []
    for prim in meshes:
        if prim.GetPath() in driven or not has_joint_influences(prim):
            continue
        vset = pose_variant_set(prim)
        if not prim.GetVariantSets().HasVariantSet(vset):
            continue
        names = [n for n in prim.GetVariantSets().GetVariantSet(vset).GetVariantNames()
                 if n != "rest"]
        if names:
            out.append(_stage_err(name, stage, prim.GetPath(), f"skinned mesh {prim.GetPath()} "
                                  f"has pose variants ({', '.join(names)} in {vset!r}) but no "
                                  "view space drives it: add it to a view space's vd:target",
                                  warn=True))
    return out


@dataclass(frozen=True)
class _Spec:
    name: str
    doc: str
    fn: Callable
    schema_types: tuple[str, ...] = ()
    stage: bool = False


VALIDATORS: tuple[_Spec, ...] = (
    _Spec("ViewSpaceTarget", "vd:target names existing Meshes with the pose variant set; "
          "blending settings in range.", check_view_space_target, (Tokens.VdViewSpace,)),
    _Spec("PoseVariantPointCount", "Every pose variant (and bake sample) of the target mesh has "
          "the base mesh's point count.", check_pose_variant_point_count, (Tokens.VdViewSpace,)),
    _Spec("PoseSampleVariant", "vd:pose names an existing pose variant; distance and focal "
          "length > 0.", check_pose_sample_variant, (Tokens.VdPoseSample,)),
    _Spec("ViewDirection", "vd:direction is unit and finite; vd:lookAt finite.",
          check_view_direction, (Tokens.VdKeyView, Tokens.VdCameraPath)),
    _Spec("KeyViewCamera", "vd:camera targets exist and are cameras.", check_key_view_camera,
          (Tokens.VdKeyView, Tokens.VdPoseSample)),
    _Spec("PoseSamplesSorted", "A key view's pose samples are sorted by distance and unique.",
          check_pose_samples_sorted, (Tokens.VdKeyView,)),
    _Spec("UndrivenPoseMesh", "A skinned mesh with pose variants is driven by a view space.",
          check_undriven_pose_mesh, (), stage=True),
    _Spec("BakeTimeRange", "A bake layer's time samples cover its camera's animated range.",
          check_bake_time_range, (), stage=True),
)


def validator_names() -> list[str]:
    """Registered names of the vdusd validators (``vdusd:<Check>``)."""
    return [f"{KEYWORD}:{s.name}" for s in VALIDATORS]


def _typed(fn: Callable, types: tuple[str, ...]) -> Callable:
    """Wrap a prim check so it only looks at prims of `types` and never leaks an exception into
    UsdValidation (an unexpected failure becomes an error finding on that prim)."""

    def task(prim, time_range=None):
        if prim.IsPseudoRoot() or (types and not any(prim.IsA(t) for t in types)):
            return []
        try:
            return fn(prim, time_range)
        except Exception as exc:  # a validator must report, never crash the run
            return [_err("InternalError", prim, f"{fn.__name__} failed: {exc}")]

    return task


def _stage_task(fn: Callable) -> Callable:
    def task(stage, time_range=None):
        try:
            return fn(stage, time_range)
        except Exception as exc:
            return [_stage_err("InternalError", stage, Sdf.Path.absoluteRootPath,
                               f"{fn.__name__} failed: {exc}")]

    return task


def register_validators() -> list[str]:
    """Register the vdusd validators with UsdValidation's registry (idempotent: once per
    process). Returns their names."""
    reg = UsdValidation.ValidationRegistry()
    for spec in VALIDATORS:
        full = f"{KEYWORD}:{spec.name}"
        if reg.HasValidator(full):
            continue
        md = UsdValidation.ValidatorMetadata(name=full, doc=spec.doc, keywords=[KEYWORD],
                                             schemaTypes=list(spec.schema_types),
                                             isTimeDependent=False)
        if spec.stage:
            reg.RegisterStageValidator(md, _stage_task(spec.fn))
        else:
            reg.RegisterPrimValidator(md, _typed(spec.fn, spec.schema_types))
    return validator_names()


#: Keywords of stock validators that only make sense for particular deliveries.
SKIP_STOCK_KEYWORDS = ("UsdzValidators",)


def stock_validators(*, include_usdz: bool = False) -> list:
    """UsdValidation's stock (non-vdusd, non-suite) validators. Those with the keyword
    'UsdzValidators' (USDZ packaging rules) are left out unless `include_usdz`."""
    reg = UsdValidation.ValidationRegistry()
    out = []
    for v in reg.GetOrLoadAllValidators():
        md = v.GetMetadata()
        if md.isSuite or md.name.startswith(f"{KEYWORD}:"):
            continue
        if not include_usdz and any(k in SKIP_STOCK_KEYWORDS for k in md.GetKeywords()):
            continue
        out.append(v)
    return out


@dataclass(frozen=True)
class Finding:
    """One validation finding: severity ('error', 'warning', 'info'), the validator and error
    names, the site (prim or property path, or a layer identifier) and the message."""

    severity: str
    validator: str
    name: str
    path: str
    message: str

    def line(self) -> str:
        """One human-readable line: ``ERROR <path>: <message> [<validator>]``."""
        return f"{self.severity.upper()} {self.path}: {self.message} [{self.validator}]"

    def as_dict(self) -> dict:
        return asdict(self)


def _severity(err) -> str:
    t = err.GetType()
    if t == UsdValidation.ValidationErrorType.Error:
        return "error"
    if t == UsdValidation.ValidationErrorType.Warn:
        return "warning"
    return "info"


def _finding(err) -> Finding:
    v = err.GetValidator()
    vname = v.GetMetadata().name if v else ""
    ident = err.GetIdentifier()
    ename = str(err.GetName())
    paths = []
    for site in err.GetSites():
        if site.IsPrim() or site.IsProperty():
            prop = site.GetProperty() if site.IsProperty() else None
            paths.append(str(prop.GetPath() if prop else site.GetPrim().GetPath()))
        elif site.GetLayer():
            paths.append(site.GetLayer().identifier)
    path = ", ".join(paths) if paths else "/"
    if not vname and "." in str(ident):
        vname = str(ident).rsplit(".", 1)[0]
    return Finding(_severity(err), vname, ename, path, _one_line(err.GetMessage()))


def check_validator_names(names: Iterable[str], option: str = "--only") -> list[str]:
    """`names` as a list after checking each is a registered validator (vdusd or stock);
    VdError naming the first unknown ones (CLI exit status 2) otherwise."""
    register_validators()
    reg = UsdValidation.ValidationRegistry()
    names = list(names)
    unknown = [n for n in names if not reg.HasValidator(n)]
    if unknown:
        raise VdError(f"{option}: unknown validator(s) {', '.join(unknown)}; known vdusd "
                      f"validators: {', '.join(validator_names())} (`vdusd validate --list` "
                      "lists them all)")
    return names


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _failure_message(exc: Exception) -> str:
    """A one-line description of an exception raised inside a validator (pxr Tf errors are
    reduced to their messages, repeats dropped)."""
    import re

    from pxr import Tf

    if isinstance(exc, Tf.ErrorException):
        # each argument: "Error in 'Function' at line N in file F : 'the message'"
        parts = []
        for arg in exc.args or (str(exc),):
            m = re.search(r" : '(.*)'\s*$", str(arg), re.S)
            parts.append(_one_line(m.group(1) if m else str(arg)))
        text = "; ".join(dict.fromkeys(p for p in parts if p))
    else:
        text = f"{type(exc).__name__}: {exc}"
    return _one_line(text) or type(exc).__name__


def _run_validators(stage: Usd.Stage, validators: list) -> tuple[list, list[Finding]]:
    """Run `validators` on `stage`: (UsdValidation errors, failure findings). All run in one
    ValidationContext; when that raises (a stock validator can: e.g. MissingReferenceValidator
    on an unparsable sublayer), each runs alone so the others' findings survive and every
    failing validator becomes one error finding naming it, never a traceback."""
    try:
        return list(UsdValidation.ValidationContext(validators).Validate(stage)), []
    except Exception:  # re-run one by one to attribute the failure
        pass
    errors: list = []
    failures: list[Finding] = []
    where = stage.GetRootLayer().identifier
    for v in validators:
        name = v.GetMetadata().name
        try:
            errors.extend(UsdValidation.ValidationContext([v]).Validate(stage))
        except Exception as exc:  # a validator must report, never crash the run
            failures.append(Finding("error", name, "ValidatorFailed", where,
                                    f"validator {name} failed: {_failure_message(exc)}"))
    return errors, failures


def validate_stage(stage: Usd.Stage, *, stock: bool = True,
                   only: Iterable[str] | None = None, skip: Iterable[str] = ()) -> list[Finding]:
    """Run the vdusd validators (and, with `stock`, UsdValidation's stock validators) on `stage`.

    only: run just these validator names (vdusd or stock). skip: validator names to leave out.
    Unknown names in either raise VdError. A validator that raises (instead of reporting)
    becomes one error finding ``ValidatorFailed`` naming it, on the root layer.
    Returns the findings sorted by severity (errors first), path, validator."""
    register_validators()
    reg = UsdValidation.ValidationRegistry()
    skip_set = set(check_validator_names(skip, "--skip"))
    if only:
        names = check_validator_names(only, "--only")
        validators = [reg.GetOrLoadValidatorByName(n) for n in names]
    else:
        validators = list(reg.GetOrLoadValidatorsByName(validator_names()))
        if stock:
            usdz = stage.GetRootLayer().identifier.lower().endswith(".usdz")
            validators += stock_validators(include_usdz=usdz)
    validators = [v for v in validators if v.GetMetadata().name not in skip_set]
    if not validators:
        return []
    errors, failures = _run_validators(stage, validators)
    findings = {_finding(e) for e in errors if not e.HasNoError()} | set(failures)
    order = {"error": 0, "warning": 1, "info": 2}
    return sorted(findings, key=lambda f: (order.get(f.severity, 3), f.path, f.validator,
                                           f.message))


