"""Pose variants: one variant per key pose on the driven mesh, overriding points/normals/extent.

Variants are written with Sdf straight into the stage's current edit target (no selection is
switched and nothing is recomposed per pose), under the variant set named by
VdViewDependentAPI (default ``vdPose``). No selection is authored, so the mesh shows its base
points until a TD picks a variant.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np
from pxr import Pcp, Sdf, Usd, UsdGeom, Vt

from vdusd.errors import VdError
from vdusd.schema.skinning import author_inert_skinning, has_joint_influences
from vdusd.schema.tokens import Tokens

#: The pose variant set of a mesh without VdViewDependentAPI (the schema's fallback of
#: ``vd:poseVariantSet``; tests/test_query.py checks the two agree). The one copy of "vdPose".
DEFAULT_VARIANT_SET = Tokens.vdPose


def _layer_name(stage: Usd.Stage) -> str:
    return stage.GetEditTarget().GetLayer().identifier


def mesh_point_count(stage: Usd.Stage, mesh_path: str | Sdf.Path) -> int:
    """Number of points of the Mesh at `mesh_path` as composed at the default time."""
    prim = stage.GetPrimAtPath(Sdf.Path(str(mesh_path)))
    if not prim or not prim.IsA(UsdGeom.Mesh):
        got = prim.GetTypeName() if prim else "no prim"
        raise VdError(f"expected a Mesh, found {got or 'an untyped prim'}",
                      file=stage.GetRootLayer().identifier, prim=str(mesh_path))
    pts = UsdGeom.Mesh(prim).GetPointsAttr().Get()
    return len(pts) if pts is not None else 0


def check_points(points: np.ndarray, count: int, *, file: str, prim: str, what: str) -> np.ndarray:
    """Return `points` as a contiguous (count, 3) float32 array or raise a one-line VdError."""
    arr = np.asarray(points)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise VdError(f"{what} has shape {arr.shape}, expected ({count}, 3)", file=file, prim=prim)
    if arr.shape[0] != count:
        raise VdError(f"{what} has {arr.shape[0]} points, the base mesh has {count}",
                      file=file, prim=prim)
    if not np.all(np.isfinite(arr)):
        bad = int(np.argwhere(~np.isfinite(arr))[0, 0])
        raise VdError(f"{what} point {bad} is not finite: {arr[bad].tolist()}",
                      file=file, prim=prim)
    return np.ascontiguousarray(arr, dtype=np.float32)


def points_extent(points: np.ndarray) -> Vt.Vec3fArray:
    """The axis-aligned extent [(min), (max)] of (N,3) points, as UsdGeom expects."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    return Vt.Vec3fArray.FromNumpy(np.stack([lo, hi]).astype(np.float32))


def write_pose_variant(
    stage: Usd.Stage,
    mesh_path: str | Sdf.Path,
    name: str,
    points: np.ndarray,
    *,
    normals: np.ndarray | None = None,
    variant_set: str = DEFAULT_VARIANT_SET,
) -> None:
    """Author variant `name` of `variant_set` on the Mesh at `mesh_path` in the stage's current
    edit target, overriding ``points`` (point3f[]), ``extent`` and, when given, the normals in
    the attribute and layout the mesh authors (:func:`read_base_normals`): ``primvars:normals``
    when the mesh authors it, else ``normals``, with the mesh's interpolation. `normals` are
    either one per element of that layout (vertex: N, faceVarying: one per face corner, ...) or,
    for an indexed primvar, one per authored value: then the variant keeps the mesh's
    ``:indices`` (written into the variant too, so a ``rest`` variant holding them does not
    matter); flat values on an indexed primvar block the indices in the variant.

    `points` must have the base mesh's point count and be finite; otherwise a VdError is raised
    and nothing is written. An existing variant of that name is replaced."""
    path = Sdf.Path(str(mesh_path))
    file = _layer_name(stage)
    if not Sdf.Path.IsValidIdentifier(name):
        raise VdError(f"pose variant name {name!r} is not a valid identifier", file=file,
                      prim=str(path))
    count = mesh_point_count(stage, path)
    pts = check_points(points, count, file=file, prim=str(path), what=f"pose {name!r}")
    nrm = None
    layout = None
    if normals is not None:
        nrm = np.asarray(normals, dtype=np.float32)
        if nrm.ndim != 2 or nrm.shape[1] != 3 or not np.all(np.isfinite(nrm)):
            raise VdError(f"normals of pose {name!r} must be a finite (M, 3) array",
                          file=file, prim=str(path))
        layout = _normals_layout(stage.GetPrimAtPath(path), variant_set, len(nrm), file=file,
                                 what=f"normals of pose {name!r}")
    layer = stage.GetEditTarget().GetLayer()
    inert = name != REST_VARIANT and has_joint_influences(stage.GetPrimAtPath(path))
    with Sdf.ChangeBlock():
        write_variant_spec(layer, path, variant_set, name, pts, nrm, normals_layout=layout)
        if inert:  # posed points must not be skinned again (vdusd.schema.skinning)
            author_inert_skinning(layer.GetPrimAtPath(path.AppendVariantSelection(variant_set,
                                                                                  name)))


@dataclass(frozen=True)
class NormalsLayout:
    """Where and how a variant writes normals: attribute `name` (``normals`` or
    ``primvars:normals``), its `interpolation`, and the `indices` to write beside the values
    (an indexed primvar carried per value), ``"block"`` to block them (flat values on an
    indexed primvar) or None (not indexed)."""

    name: str
    interpolation: str | None
    indices: np.ndarray | str | None


def _normals_layout(prim: Usd.Prim, variant_set: str, count: int, *, file: str, what: str,
                    ) -> NormalsLayout:
    """The layout of `count` pose normals on `prim` (see :func:`write_pose_variant`); VdError
    when the count fits neither the mesh's values nor its interpolation's element count."""
    base = read_base_normals(prim, variant_set)
    if base is None:  # the mesh authors no normals: vertex normals in ``normals``
        return NormalsLayout(UsdGeom.Tokens.normals, None, None)
    flat = base.element_count(prim)
    if base.indices is not None and count == len(base.values):
        return NormalsLayout(base.name, base.interpolation, base.indices)
    if flat is not None and count == flat:
        return NormalsLayout(base.name, base.interpolation,
                             "block" if base.indices is not None else None)
    want = [str(len(base.values))] if base.indices is not None else []
    want += [str(flat)] if flat is not None else []
    raise VdError(f"{what} has {count} values, expected {' or '.join(want) or 'none'} for "
                  f"{base.interpolation} {base.name}", file=file, prim=str(prim.GetPath()))


def _fresh_variant(prim_spec: Sdf.PrimSpec, variant_set: str, name: str, *,
                   replace: bool = True) -> Sdf.PrimSpec:
    """The prim spec of variant `name` of `variant_set` on `prim_spec` (the set is created and
    listed when missing). With `replace`, an existing variant of that name is replaced by an
    empty one; otherwise it is kept."""
    if variant_set not in prim_spec.variantSets:
        Sdf.VariantSetSpec(prim_spec, variant_set)
    names = prim_spec.variantSetNameList
    if variant_set not in names.prependedItems and variant_set not in names.explicitItems:
        names.prependedItems.append(variant_set)
    vset = prim_spec.variantSets[variant_set]
    if name in vset.variants:
        if not replace:
            return vset.variants[name].primSpec
        vset.RemoveVariant(vset.variants[name])
    return Sdf.VariantSpec(vset, name).primSpec


def write_variant_spec(layer: Sdf.Layer, path: Sdf.Path, variant_set: str, name: str,
                       points: np.ndarray, normals: np.ndarray | None = None, *,
                       normals_layout: NormalsLayout | None = None) -> None:
    """Low-level: author the variant spec (points, extent, normals) into `layer` with Sdf.
    Normals go to `normals_layout` (default: vertex ``normals``)."""
    prim_spec = layer.GetPrimAtPath(path) or Sdf.CreatePrimInLayer(layer, path)
    vspec = _fresh_variant(prim_spec, variant_set, name)
    pa = Sdf.AttributeSpec(vspec, UsdGeom.Tokens.points, Sdf.ValueTypeNames.Point3fArray)
    pa.default = Vt.Vec3fArray.FromNumpy(points)
    ea = Sdf.AttributeSpec(vspec, UsdGeom.Tokens.extent, Sdf.ValueTypeNames.Float3Array)
    ea.default = points_extent(points)
    if normals is not None:
        lay = normals_layout or NormalsLayout(UsdGeom.Tokens.normals, None, None)
        na = Sdf.AttributeSpec(vspec, lay.name, Sdf.ValueTypeNames.Normal3fArray)
        na.default = Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(normals, dtype=np.float32))
        if lay.interpolation:
            na.SetInfo("interpolation", lay.interpolation)
        if lay.indices is not None:
            ia = Sdf.AttributeSpec(vspec, f"{lay.name}:indices", Sdf.ValueTypeNames.IntArray)
            ia.default = Sdf.ValueBlock() if isinstance(lay.indices, str) else \
                Vt.IntArray.FromNumpy(np.ascontiguousarray(lay.indices, dtype=np.int32))


# ----------------------------------------------------------------------------------------------
# reading pose variants (the one walk over a prim stack's variant specs, and the composed read)


def pose_variant_set(mesh: Usd.Prim) -> str:
    """The name of `mesh`'s pose variant set: VdViewDependentAPI's ``vd:poseVariantSet`` when
    authored (or its schema fallback when the API is applied), else :data:`DEFAULT_VARIANT_SET`."""
    attr = mesh.GetAttribute(Tokens.vdPoseVariantSet)
    value = attr.Get() if attr else None
    return str(value) if value else DEFAULT_VARIANT_SET


def pose_variant_names(prim: Usd.Prim, variant_set: str = DEFAULT_VARIANT_SET) -> list[str]:
    """Names of the variants of `variant_set` on `prim` as composed (empty when there is no such
    set)."""
    vsets = prim.GetVariantSets()
    if not vsets.HasVariantSet(variant_set):
        return []
    return list(vsets.GetVariantSet(variant_set).GetVariantNames())


@dataclass(frozen=True)
class VariantSpec:
    """One variant of a variant set as authored in one layer: `owner` is the prim spec holding
    the variant set, `spec` the variant's prim spec (``/Mesh{set=name}``)."""

    owner: Sdf.PrimSpec
    name: str
    spec: Sdf.PrimSpec

    @property
    def layer(self) -> Sdf.Layer:
        return self.owner.layer


def variant_specs(prim: Usd.Prim, variant_set: str) -> Iterator[VariantSpec]:
    """Every variant spec of `variant_set` authored on a spec of `prim`'s prim stack, strongest
    owner first and, per owner, in authored order. Unselected variants are included: nothing is
    switched or recomposed. The selected variant's own spec (``/Mesh{set=sel}``) is in the prim
    stack too but owns no variant set of the same name, so it is not an owner."""
    for owner in prim.GetPrimStack():
        vsets = owner.variantSets
        if variant_set not in vsets:
            continue
        for name, vspec in vsets[variant_set].variants.items():
            yield VariantSpec(owner, name, vspec.primSpec)


@dataclass(frozen=True)
class VariantValue:
    """The value of one attribute inside one variant: `value` (a Vt array, or None when the
    opinion is a value block) and the identifier of the layer that authors it."""

    value: object | None
    layer: str


def _variant_selections(path: Sdf.Path) -> set[tuple[str, str]]:
    """Every (variant set, variant) selection in `path`, including ancestral ones
    (``/Character{vdPose=a}Body`` gives {("vdPose", "a")})."""
    out = set()
    for p in path.GetPrefixes():
        if p.IsPrimVariantSelectionPath():
            out.add(p.GetVariantSelection())
    return out


def _attribute_opinion(layer: Sdf.Layer, path: Sdf.Path) -> VariantValue | None:
    """The opinion of `layer` on attribute `path` (its earliest time sample when it has samples,
    else its default), or None when the layer has no value opinion there."""
    if layer.GetAttributeAtPath(path) is None:
        return None
    times = layer.ListTimeSamplesForPath(path)
    if times:
        value = layer.QueryTimeSample(path, times[0])
    else:
        spec = layer.GetAttributeAtPath(path)
        if not spec.HasDefaultValue():
            return None
        value = spec.default
    return VariantValue(None if isinstance(value, Sdf.ValueBlock) else value, layer.identifier)


def _fast_variant_values(prim: Usd.Prim, holder: Usd.Prim, variant_set: str, attribute: str,
                         ) -> tuple[dict[str, VariantValue], set[str]] | None:
    """The fast path of :func:`read_variant_values`: values read straight from local variant
    specs. Returns (values found exactly, names whose value needs composition) or None when a
    variant set of that name is authored outside the stage's own layer stack at `holder`'s path
    (on a referenced, inherited or payloaded spec), where only composition gives the strength
    order.

    Exact because every owner spec is in the root layer stack: all of them feed one variant node
    per selection, whose own specs (strongest layer first) are stronger than any arc authored
    inside the variant and than every variant of a weaker arc; so the strongest local variant
    spec with a value opinion decides. A time-sampled opinion is left to composition."""
    stage = prim.GetStage()
    local = {layer.identifier for layer in stage.GetLayerStack(includeSessionLayers=True)}
    hpath = holder.GetPath()
    found: dict[str, VariantValue] = {}
    slow: set[str] = set()
    for vs in variant_specs(holder, variant_set):
        if vs.owner.path != hpath or vs.layer.identifier not in local:
            return None
        if vs.name in found or vs.name in slow:
            continue
        spec_path = vs.spec.path if holder == prim else prim.GetPath().ReplacePrefix(
            hpath, vs.spec.path)
        apath = spec_path.AppendProperty(attribute)
        attr = vs.layer.GetAttributeAtPath(apath)
        if attr is None:
            continue
        if vs.layer.GetNumTimeSamplesForPath(apath):
            slow.add(vs.name)
        elif attr.HasDefaultValue():
            value = attr.default
            found[vs.name] = VariantValue(None if isinstance(value, Sdf.ValueBlock) else value,
                                          vs.layer.identifier)
    return found, slow


def _work_stage(prim: Usd.Prim) -> tuple[Usd.Stage, Sdf.Layer]:
    """A private stage over `prim`'s stage's layers (root, session as a sublayer of a fresh
    session layer, resolver context, load rules), masked to `prim`, whose session layer can
    take variant selections without touching the caller's stage."""
    stage = prim.GetStage()
    session = Sdf.Layer.CreateAnonymous("vdusd-variant-read")
    if stage.GetSessionLayer():
        session.subLayerPaths = [stage.GetSessionLayer().identifier]
    work = Usd.Stage.OpenMasked(stage.GetRootLayer(), session, stage.GetPathResolverContext(),
                                Usd.StagePopulationMask([prim.GetPath()]), Usd.Stage.LoadNone)
    work.SetLoadRules(stage.GetLoadRules())
    return work, session


def _composed_variant_value(prim: Usd.Prim, variant_set: str, name: str, attribute: str,
                            ) -> VariantValue | None:
    """The value of `attribute` as USD composes it from variant `name` of `variant_set` (already
    selected on `prim`'s stage): value resolution over the nodes of `prim`'s prim index that lie
    in a variant arc for that selection (direct or ancestral) and everything composed under it
    (references, payloads, sublayers, nested variants authored inside the variant), strongest
    first. Opinions outside the variant set (a stronger base or bake) are ignored: they would
    hide the pose, not change it."""
    key = (variant_set, name)
    nodes: list = []

    def walk(node, inside: bool) -> None:
        inside = inside or (node.arcType == Pcp.ArcTypeVariant
                            and key in _variant_selections(node.path))
        if inside and node.hasSpecs and node.CanContributeSpecs():
            nodes.append(node)
        for child in node.children:
            walk(child, inside)

    walk(prim.GetPrimIndex().rootNode, False)
    for node in nodes:
        apath = node.path.AppendProperty(attribute)
        for layer in node.layerStack.layers:
            opinion = _attribute_opinion(layer, apath)
            if opinion is not None:
                return opinion
    return None


def read_variant_values(prim: Usd.Prim, variant_set: str, names: Iterable[str] | None = None,
                        attribute: str = UsdGeom.Tokens.points, *,
                        holder: Usd.Prim | None = None, composed: bool = False,
                        ) -> dict[str, VariantValue | None]:
    """Per variant of `variant_set`: the value of `prim`'s `attribute` that the variant holds, as
    USD composes it when the variant is selected — only the variant's own opinions count, a
    stronger opinion outside the variant set (base points authored on the mesh, a bake layer)
    is ignored. None for a variant with no opinion on it. Time-sampled opinions give their
    earliest sample.

    The variant set lives on `holder` (default `prim`; an ancestor such as the character root
    when one variant set holds every mesh's points). `names` default to the composed variant
    names. Plain local variant specs (every owner in the stage's own layer stack, a default
    value authored directly in a variant) are read straight from the specs with Sdf; everything
    else (`composed=True`, variant sets on referenced/inherited/payloaded specs, values only
    reached through arcs inside a variant, time samples) is composed on a private masked stage
    with the selection switched in its session layer — the caller's stage is never edited."""
    holder = holder or prim
    wanted = list(names) if names is not None else pose_variant_names(holder, variant_set)
    out: dict[str, VariantValue | None] = {}
    fast = None if composed else _fast_variant_values(prim, holder, variant_set, attribute)
    if fast is not None:
        found, slow = fast
        for n in wanted:
            if n in found:
                out[n] = found[n]
        listed = set(pose_variant_names(holder, variant_set))
        todo = [n for n in wanted if n not in out and (n in slow or n in listed)]
    else:
        todo = wanted
    if todo:
        work, session = _work_stage(prim)
        spec = Sdf.CreatePrimInLayer(session, holder.GetPath())
        for n in todo:
            spec.variantSelections[variant_set] = n
            wprim = work.GetPrimAtPath(prim.GetPath())
            out[n] = _composed_variant_value(wprim, variant_set, n, attribute) if wprim else None
    return {n: out.get(n) for n in wanted}


def read_pose_variants(prim: Usd.Prim, names: list[str] | None = None,
                       variant_set: str = DEFAULT_VARIANT_SET, *, composed: bool = False,
                       ) -> tuple[list[str], np.ndarray]:
    """The ``points`` of pose variants of `prim` (:func:`read_variant_values`: what USD composes
    for each variant, without switching the caller's selections), default: every variant with
    points, sorted by name.

    Returns (names, (P, N, 3) float32 contiguous array). Raises VdError when a requested
    variant is missing or has no points, or when the point counts differ from the base mesh."""
    values = read_variant_values(prim, variant_set, names, composed=composed)
    if names is None:
        values = {n: values[n] for n in sorted(values) if values[n] is not None
                  and values[n].value is not None}
    wanted = list(values)
    mesh = UsdGeom.Mesh(prim)
    base = mesh.GetPointsAttr().Get() if mesh else None
    count = len(base) if base is not None else None
    file = prim.GetStage().GetRootLayer().identifier
    out = None
    for i, vname in enumerate(wanted):
        vv = values[vname]
        if vv is None or vv.value is None:
            have = ", ".join(sorted(n for n, v in read_variant_values(
                prim, variant_set, composed=composed).items()
                if v is not None and v.value is not None)) or "none"
            raise VdError(f"pose variant {vname!r} not found in variant set {variant_set!r} "
                          f"(variants with points: {have})", file=file, prim=str(prim.GetPath()))
        n = len(vv.value)
        if count is None:
            count = n
        if n != count:
            raise VdError(f"pose variant {vname!r} has {n} points, the base mesh has "
                          f"{count}", file=vv.layer, prim=str(prim.GetPath()))
        if out is None:
            out = np.empty((len(wanted), count, 3), dtype=np.float32)
        out[i] = vv.value  # one copy, straight from the Vt array's buffer
    if out is None:
        out = np.empty((0, count or 0, 3), dtype=np.float32)
    return wanted, out


REST_VARIANT = "rest"
_POSED_ATTRS = (UsdGeom.Tokens.points, UsdGeom.Tokens.normals, "primvars:normals",
                "primvars:normals:indices", UsdGeom.Tokens.extent, UsdGeom.Tokens.velocities,
                UsdGeom.Tokens.accelerations)


def _has_value(layer: Sdf.Layer, spec: Sdf.AttributeSpec) -> bool:
    return spec.HasDefaultValue() or layer.GetNumTimeSamplesForPath(spec.path) > 0


def make_rest_variant(layer: Sdf.Layer, mesh_path: str | Sdf.Path,
                      variant_set: str = DEFAULT_VARIANT_SET, name: str = REST_VARIANT
                      ) -> list[str]:
    """Move the mesh's own values of the attributes a pose changes — ``points``, ``normals``,
    ``primvars:normals`` and ``primvars:normals:indices`` (any interpolation), ``extent``,
    ``velocities``, ``accelerations`` — from its prim spec in `layer` into variant `name` of
    `variant_set`, and select that variant. Returns the names of the attributes moved.

    Each attribute spec is copied whole with ``Sdf.CopySpec`` (default, time samples and every
    other field: interpolation, elementSize, customData, documentation, ...); the prim's own spec
    then keeps its metadata (type, interpolation, elementSize) but no value, so with the
    variant selected every composed value and field equals the original, and with a pose
    variant selected the pose's points show with the same interpolation. Calling it again
    moves only values authored on the prim since (an existing variant `name` is kept).

    A local opinion is stronger than any variant (LIVRPS), so a base mesh whose points are
    authored directly on the prim would hide every pose variant; with the base pose in a
    selected ``rest`` variant, switching the selection shows each key pose. Time-sampled points
    of a bake in a stronger sublayer still win over all variants."""
    path = Sdf.Path(str(mesh_path))
    spec = layer.GetPrimAtPath(path)
    if spec is None:
        raise VdError("no prim spec for the mesh in this layer", file=layer.identifier,
                      prim=str(path))
    moved = []
    with Sdf.ChangeBlock():
        vspec = _fresh_variant(spec, variant_set, name, replace=False)
        for attr_name in _POSED_ATTRS:
            src = spec.attributes.get(attr_name)
            if src is None or not _has_value(layer, src):
                continue
            dst_path = vspec.path.AppendProperty(attr_name)
            if not Sdf.CopySpec(layer, src.path, layer, dst_path):
                raise VdError(f"cannot copy {attr_name} into variant {variant_set}={name}",
                              file=layer.identifier, prim=str(path))
            # the prim keeps the property's fields (type, interpolation) but not its values
            src.ClearDefaultValue()
            src.ClearInfo("timeSamples")
            moved.append(attr_name)
        spec.variantSelections[variant_set] = name
    return moved


def base_value(prim: Usd.Prim, variant_set: str, name: str) -> VariantValue | None:
    """The mesh's own (unposed) value of attribute `name`: the strongest default authored
    outside the pose variant set, or else the value its ``rest`` variant holds (where
    :func:`make_rest_variant` moves the base pose; :func:`read_variant_values`) — so the current
    selection does not matter. None when neither exists."""
    for spec in prim.GetPrimStack():
        if any(s == variant_set for s, _v in _variant_selections(spec.path)):
            continue  # a selected pose variant (or rest, read below): not the base
        attr = spec.attributes.get(name)
        if attr is not None and attr.default is not None:
            return VariantValue(attr.default, spec.layer.identifier)
    if REST_VARIANT not in pose_variant_names(prim, variant_set):
        return None
    rest = read_variant_values(prim, variant_set, [REST_VARIANT], name)[REST_VARIANT]
    return rest if rest is not None and rest.value is not None else None


def base_points(prim: Usd.Prim, variant_set: str) -> np.ndarray:
    """The mesh's base points (see :func:`base_value`), float64 (N, 3)."""
    found = base_value(prim, variant_set, UsdGeom.Tokens.points)
    value = found.value if found is not None else UsdGeom.Mesh(prim).GetPointsAttr().Get()
    if value is None:
        raise VdError("mesh has no points", file=prim.GetStage().GetRootLayer().identifier,
                      prim=str(prim.GetPath()))
    return np.asarray(value, dtype=np.float64)


@dataclass(frozen=True)
class BaseNormals:
    """A mesh's own (unposed) normals as authored: attribute `name` (``primvars:normals`` or
    ``normals``), `interpolation` (vertex, varying, faceVarying, uniform or constant), `values`
    (M, 3) float32 as authored and `indices` (int32, one per element) for an indexed primvar,
    else None. `layer` is the layer authoring the values."""

    name: str
    interpolation: str
    values: np.ndarray
    indices: np.ndarray | None
    layer: str

    def element_count(self, prim: Usd.Prim) -> int | None:
        """How many normals the interpolation asks for on `prim` (flat, without indices)."""
        mesh = UsdGeom.Mesh(prim)
        if self.interpolation in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
            found = base_value(prim, pose_variant_set(prim), UsdGeom.Tokens.points)
            pts = found.value if found is not None else mesh.GetPointsAttr().Get()
            return None if pts is None else len(pts)
        if self.interpolation == UsdGeom.Tokens.faceVarying:
            fvi = mesh.GetFaceVertexIndicesAttr().Get()
            return None if fvi is None else len(fvi)
        if self.interpolation == UsdGeom.Tokens.uniform:
            counts = mesh.GetFaceVertexCountsAttr().Get()
            return None if counts is None else len(counts)
        return 1 if self.interpolation == UsdGeom.Tokens.constant else None

    def flat(self) -> np.ndarray:
        """(E, 3) float32: one normal per element (the values through the indices)."""
        return self.values if self.indices is None else self.values[self.indices]


def _interpolation_beside(prim: Usd.Prim, name: str, layer: str) -> str | None:
    """The interpolation of attribute `name` authored on a spec of `prim` in layer `layer`
    (the one authoring its base value), or None."""
    for spec in prim.GetPrimStack():
        if spec.layer.identifier != layer:
            continue
        attr = spec.attributes.get(name)
        if attr is not None and attr.HasInfo("interpolation"):
            return str(attr.GetInfo("interpolation"))
    return None


def read_base_normals(prim: Usd.Prim, variant_set: str | None = None) -> BaseNormals | None:
    """The mesh's base normals: ``primvars:normals`` when it has a base value (UsdGeom prefers
    it over ``normals``; DCC exporters write it), else ``normals``; each read like
    :func:`base_value` (authored outside the pose variant set, else in the ``rest`` variant),
    with the interpolation authored beside that value (else the composed one: a stronger layer,
    e.g. a blend-shape bake that re-authors normals per point, does not change what the base
    values mean) and, for the primvar, its base ``:indices``. None when the mesh authors
    neither."""
    variant_set = variant_set or pose_variant_set(prim)
    for name in ("primvars:normals", UsdGeom.Tokens.normals):
        found = base_value(prim, variant_set, name)
        if found is None or found.value is None:
            continue
        attr = prim.GetAttribute(name)
        interp = _interpolation_beside(prim, name, found.layer) or (
            attr.GetMetadata("interpolation") if attr else None)
        if name == UsdGeom.Tokens.normals:
            interp = interp or UsdGeom.Tokens.vertex  # the schema's fallback for normals
        indices = None
        if name.startswith("primvars:"):
            interp = interp or UsdGeom.Tokens.constant  # the primvar fallback
            idx = base_value(prim, variant_set, f"{name}:indices")
            if idx is not None and idx.value is not None and len(idx.value):
                indices = np.asarray(idx.value, dtype=np.int32)
        values = np.asarray(found.value, dtype=np.float32).reshape(-1, 3)
        return BaseNormals(name, str(interp), values, indices, found.layer)
    return None


def base_normals(prim: Usd.Prim, variant_set: str) -> np.ndarray | None:
    """The mesh's base normal values (see :func:`read_base_normals`: ``primvars:normals``, else
    ``normals``), float64, or None when neither is authored. Indexed primvars give their
    values (per index); :func:`read_base_normals` gives the layout."""
    found = read_base_normals(prim, variant_set)
    return None if found is None else np.asarray(found.values, dtype=np.float64)
