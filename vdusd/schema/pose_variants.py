"""Pose variants: one variant per key pose on the driven mesh, overriding points/normals/extent.

Variants are written with Sdf straight into the stage's current edit target (no selection is
switched and nothing is recomposed per pose), under the variant set named by
VdViewDependentAPI (default ``vdPose``). No selection is authored, so the mesh shows its base
points until a TD picks a variant.
"""

from __future__ import annotations

import numpy as np
from pxr import Sdf, Usd, UsdGeom, Vt

from vdusd.errors import VdError

DEFAULT_VARIANT_SET = "vdPose"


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
    edit target, overriding ``points`` (point3f[]), ``extent`` and, when given, ``normals``
    (normal3f[], interpolation as authored on the mesh).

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
    if normals is not None:
        nrm = np.asarray(normals, dtype=np.float32)
        if nrm.ndim != 2 or nrm.shape[1] != 3 or not np.all(np.isfinite(nrm)):
            raise VdError(f"normals of pose {name!r} must be a finite (M, 3) array",
                          file=file, prim=str(path))
    layer = stage.GetEditTarget().GetLayer()
    with Sdf.ChangeBlock():
        write_variant_spec(layer, path, variant_set, name, pts, nrm)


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
                       points: np.ndarray, normals: np.ndarray | None = None) -> None:
    """Low-level: author the variant spec (points, extent, normals) into `layer` with Sdf."""
    prim_spec = layer.GetPrimAtPath(path) or Sdf.CreatePrimInLayer(layer, path)
    vspec = _fresh_variant(prim_spec, variant_set, name)
    pa = Sdf.AttributeSpec(vspec, UsdGeom.Tokens.points, Sdf.ValueTypeNames.Point3fArray)
    pa.default = Vt.Vec3fArray.FromNumpy(points)
    ea = Sdf.AttributeSpec(vspec, UsdGeom.Tokens.extent, Sdf.ValueTypeNames.Float3Array)
    ea.default = points_extent(points)
    if normals is not None:
        na = Sdf.AttributeSpec(vspec, UsdGeom.Tokens.normals, Sdf.ValueTypeNames.Normal3fArray)
        na.default = Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(normals, dtype=np.float32))


def pose_variant_names(prim: Usd.Prim, variant_set: str = DEFAULT_VARIANT_SET) -> list[str]:
    """Names of the variants of `variant_set` on `prim` (empty when there is no such set)."""
    vsets = prim.GetVariantSets()
    if not vsets.HasVariantSet(variant_set):
        return []
    return list(vsets.GetVariantSet(variant_set).GetVariantNames())


def read_pose_variants(prim: Usd.Prim, names: list[str] | None = None,
                       variant_set: str = DEFAULT_VARIANT_SET,
                       ) -> tuple[list[str], np.ndarray]:
    """Read the ``points`` of pose variants straight from the variant specs of `prim`'s prim
    stack (strongest opinion first), without switching selections or recomposing.

    Returns (names, (P, N, 3) float32 contiguous array). Raises VdError when a requested
    variant is missing or has no points, or when the point counts differ from the base mesh."""
    found: dict[str, tuple[object, str]] = {}
    for spec in prim.GetPrimStack():
        vsets = spec.variantSets
        if variant_set not in vsets:
            continue
        for vname, vspec in vsets[variant_set].variants.items():
            if vname in found:
                continue
            attr = vspec.primSpec.attributes.get(UsdGeom.Tokens.points)
            if attr is not None and attr.default is not None:
                found[vname] = (attr.default, spec.layer.identifier)
    wanted = list(names) if names is not None else sorted(found)
    mesh = UsdGeom.Mesh(prim)
    base = mesh.GetPointsAttr().Get() if mesh else None
    count = len(base) if base is not None else None
    file = prim.GetStage().GetRootLayer().identifier
    out = None
    for i, vname in enumerate(wanted):
        if vname not in found:
            have = ", ".join(sorted(found)) or "none"
            raise VdError(f"pose variant {vname!r} not found in variant set {variant_set!r} "
                          f"(variants with points: {have})", file=file, prim=str(prim.GetPath()))
        value, layer_id = found[vname]
        arr = np.asarray(value, dtype=np.float32)
        if count is None:
            count = arr.shape[0]
        if arr.shape != (count, 3):
            raise VdError(f"pose variant {vname!r} has {arr.shape[0]} points, the base mesh has "
                          f"{count}", file=layer_id, prim=str(prim.GetPath()))
        if out is None:
            out = np.empty((len(wanted), count, 3), dtype=np.float32)
        out[i] = arr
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


def _base_value(prim: Usd.Prim, variant_set: str, name: str):
    """The mesh's own (unposed) value of attribute ``name``: the strongest default authored
    outside the pose variant set, or else in its ``rest`` variant (where
    :func:`vdusd.schema.pose_variants.make_rest_variant` moves the base pose) — read from the
    variant specs directly, so the current selection does not matter. None when neither
    exists."""
    rest = None
    for spec in prim.GetPrimStack():
        path = spec.path
        if path.ContainsPrimVariantSelection():
            vs = path.GetVariantSelection()
            if vs and vs[0] == variant_set:
                continue  # a selected pose variant (or rest, found below): not the base
        attr = spec.attributes.get(name)
        if attr is not None and attr.default is not None:
            return attr.default
        if rest is None and variant_set in spec.variantSets:
            variants = spec.variantSets[variant_set].variants
            if REST_VARIANT in variants:
                rattr = variants[REST_VARIANT].primSpec.attributes.get(name)
                if rattr is not None and rattr.default is not None:
                    rest = rattr.default
    return rest


def base_points(prim: Usd.Prim, variant_set: str) -> np.ndarray:
    """The mesh's base points (see :func:`_base_value`), float64 (N, 3)."""
    value = _base_value(prim, variant_set, UsdGeom.Tokens.points)
    if value is None:
        value = UsdGeom.Mesh(prim).GetPointsAttr().Get()
    if value is None:
        raise VdError("mesh has no points", file=prim.GetStage().GetRootLayer().identifier,
                      prim=str(prim.GetPath()))
    return np.asarray(value, dtype=np.float64)


def base_normals(prim: Usd.Prim, variant_set: str) -> np.ndarray | None:
    """The mesh's base normals (see :func:`_base_value`), float64, or None when not authored."""
    value = _base_value(prim, variant_set, UsdGeom.Tokens.normals)
    return None if value is None else np.asarray(value, dtype=np.float64)
