"""Start a shot from a character file exactly as a DCC wrote it (``vdusd init``).

The character's own file is never written. The shot folder gets four layers::

    shot.usda        the shot's root: subLayers viewspace.usda, rest.usdc, character.usda;
                     upAxis, metersPerUnit, rates and time range of the character's layer stack
    viewspace.usda   a VdViewSpace under the character's root prim (``/<defaultPrim>/ViewSpace``)
                     targeting every posable Mesh (or the --target ones), VdViewDependentAPI on each
    rest.usdc        each targeted mesh's authored base values (points, normals,
                     primvars:normals(+indices), extent, velocities, ...) in variant ``rest`` of
                     the pose variant set, selected through the pose switch on the character
                     root (:mod:`vdusd.authoring.pose_switch`: one click poses every mesh)
    character.usda   one ``def`` per root prim of the character referencing that prim of the
                     character file (same path, so every prim keeps its path)

**Why a reference, not a sublayer.** A DCC authors ``points`` directly on each mesh. In a layer
stack a local opinion beats every variant (LIVRPS), so with the character sublayered no pose
variant could ever show without rewriting its file. Through a reference its opinions are
weaker than the variants authored in the shot's layer stack, so the ``rest`` variant (and every
later pose variant) wins, while the prim paths stay the character's own. Time offsets of the
character's own internal references are not re-applied to the copied base values (they are
copied from the strongest spec holding a value, as authored).

:func:`init_shot` does it and returns an :class:`InitResult` (what it found and wrote, with
warnings); it never prints.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdSkel

from vdusd.atomic import check_output_path, export_layer
from vdusd.authoring.pose_switch import author_pose_switch
from vdusd.authoring.viewspace import KEY_CAMERAS
from vdusd.errors import VdError
from vdusd.layer_metadata import copy_stage_metadata, layer_stack_metadata
from vdusd.schema import ViewDependentAPI, ViewSpace
from vdusd.schema.pose_variants import DEFAULT_VARIANT_SET, REST_VARIANT, make_rest_variant

__all__ = ["INIT_LAYERS", "InitResult", "MeshInfo", "SkeletonInfo", "init_shot"]

SHOT = "shot.usda"
VIEWSPACE = "viewspace.usda"
REST = "rest.usdc"
CHARACTER = "character.usda"
INIT_LAYERS = (SHOT, VIEWSPACE, REST, CHARACTER)
"""The files :func:`init_shot` writes in the shot folder (and the only ones --force replaces)."""

_BASE_ATTRS = (UsdGeom.Tokens.points, UsdGeom.Tokens.normals, "primvars:normals",
               "primvars:normals:indices", UsdGeom.Tokens.extent, UsdGeom.Tokens.velocities,
               UsdGeom.Tokens.accelerations)


@dataclass
class SkeletonInfo:
    """A Skeleton of the character: prim path, joint count, and rest_vs_bind, the largest
    distance (scene units) between a joint's rest-pose and bind-pose position in skeleton space
    (None when either is missing or cannot be computed)."""

    path: str
    joints: int
    rest_vs_bind: float | None


@dataclass
class MeshInfo:
    """A Mesh of the character: prim path, point count, whether it is skinned (bound to a
    skeleton with joint influences) and which skeleton, whether its points are time-sampled,
    its normals' interpolation (None without authored normals) and its GeomSubsets."""

    path: str
    points: int
    skinned: bool
    skeleton: str | None
    time_sampled: bool
    normals: str | None
    subsets: list[str] = field(default_factory=list)


@dataclass
class InitResult:
    """What :func:`init_shot` found and wrote.

    character: the character file (absolute, never written). folder: the shot folder.
    shot / viewspace / rest / character_layer: the layers written. view_space: the VdViewSpace
    prim path. targets: the meshes it targets. default_prim: the character's root prim name.
    up_axis, meters_per_unit, time_codes_per_second, time_range (None when unauthored): the
    shot's stage metadata, taken from the character's layer stack. moved: per target, the
    attributes moved into the rest variant. warnings: one line each."""

    character: Path
    folder: Path
    shot: Path
    viewspace: Path
    rest: Path
    character_layer: Path
    view_space: str
    targets: list[str]
    default_prim: str | None
    up_axis: str
    meters_per_unit: float
    time_codes_per_second: float
    time_range: tuple[float, float] | None
    skeletons: list[SkeletonInfo]
    meshes: list[MeshInfo]
    moved: dict[str, list[str]]
    variant_set: str
    pose_switch: str | None = None
    warnings: list[str] = field(default_factory=list)

    def to_json(self) -> dict:
        """The result as plain JSON types."""
        return {
            "character": str(self.character), "folder": str(self.folder),
            "shot": str(self.shot), "layers": [str(self.viewspace), str(self.rest),
                                                str(self.character_layer)],
            "viewspace": self.view_space, "targets": self.targets,
            "defaultPrim": self.default_prim, "upAxis": self.up_axis,
            "metersPerUnit": self.meters_per_unit,
            "timeCodesPerSecond": self.time_codes_per_second,
            "timeRange": list(self.time_range) if self.time_range else None,
            "skeletons": [vars(s) for s in self.skeletons],
            "meshes": [vars(m) for m in self.meshes],
            "moved": self.moved, "variantSet": self.variant_set,
            "poseSwitch": self.pose_switch, "warnings": self.warnings,
        }


def _relative(path: Path, folder: Path) -> str:
    rel = Path(os.path.relpath(path, folder)).as_posix()
    return rel if rel.startswith(".") else f"./{rel}"


def _instance_root(prim: Usd.Prim) -> Usd.Prim | None:
    """The instanceable ancestor (or `prim` itself) that makes `prim` an instance, if any."""
    p = prim
    while p and not p.IsPseudoRoot():
        if p.IsInstance():
            return p
        p = p.GetParent()
    return None


def _skeleton_info(skel: UsdSkel.Skeleton) -> SkeletonInfo:
    joints = skel.GetJointsAttr().Get() or []
    rest_vs_bind = None
    try:
        query = UsdSkel.Cache().GetSkelQuery(skel)
        bind = skel.GetBindTransformsAttr().Get()
        if query and bind is not None and len(bind) == len(joints) and len(joints):
            rest = np.asarray(query.ComputeJointSkelTransforms(Usd.TimeCode.Default(), True))
            b = np.asarray(bind, dtype=np.float64)
            if rest.shape == b.shape:
                rest_vs_bind = float(np.linalg.norm(rest[:, 3, :3] - b[:, 3, :3], axis=1).max())
    except Exception:  # a malformed skeleton: reported as unknown, not fatal for init
        rest_vs_bind = None
    return SkeletonInfo(str(skel.GetPath()), len(joints), rest_vs_bind)


def _mesh_info(prim: Usd.Prim) -> MeshInfo:
    mesh = UsdGeom.Mesh(prim)
    pts_attr = mesh.GetPointsAttr()
    pts = pts_attr.Get(Usd.TimeCode.EarliestTime())
    binding = UsdSkel.BindingAPI(prim)
    skel = binding.GetInheritedSkeleton()
    influences = binding.GetJointIndicesPrimvar()
    skinned = bool(skel) and bool(influences) and influences.IsDefined()
    normals = None
    pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar("normals")
    if pv and pv.HasAuthoredValue():
        normals = pv.GetInterpolation()
    elif mesh.GetNormalsAttr().HasAuthoredValue():
        normals = mesh.GetNormalsInterpolation()
    subsets = [str(s.GetPath()) for s in UsdGeom.Subset.GetAllGeomSubsets(mesh)]
    return MeshInfo(str(prim.GetPath()), 0 if pts is None else len(pts), skinned,
                    str(skel.GetPath()) if skel else None, pts_attr.GetNumTimeSamples() > 0,
                    normals, subsets)


def _copy_base_values(char_stage: Usd.Stage, prim: Usd.Prim, rest: Sdf.Layer,
                      file: str) -> None:
    """Copy the strongest spec holding a value of each base attribute of `prim` in the
    character stage into an ``over`` of the same path in `rest` (whole, with Sdf.CopySpec)."""
    path = prim.GetPath()
    Sdf.CreatePrimInLayer(rest, path)
    for name in _BASE_ATTRS:
        attr = prim.GetAttribute(name)
        if not attr or not attr.HasAuthoredValue():
            continue
        for spec in attr.GetPropertyStack(Usd.TimeCode.Default()):
            layer = spec.layer
            if spec.HasDefaultValue() or layer.GetNumTimeSamplesForPath(spec.path) > 0:
                if not Sdf.CopySpec(layer, spec.path, rest, path.AppendProperty(name)):
                    raise VdError(f"cannot copy {name} of the mesh into the rest layer",
                                  file=file, prim=str(path))
                break


def _check_folder(folder: Path, character: Path, force: bool) -> None:
    if folder.exists() and not folder.is_dir():
        raise VdError("-o names an existing file, expected a shot folder", file=str(folder))
    if not folder.exists():
        return
    entries = sorted(p.name for p in folder.iterdir())
    if entries and not force:
        raise VdError(f"shot folder exists and is not empty ({', '.join(entries[:4])}"
                      f"{', ...' if len(entries) > 4 else ''}); give a new folder, or --force "
                      f"to replace only {', '.join(INIT_LAYERS)}", file=str(folder))
    for name in INIT_LAYERS:
        if (folder / name).exists() and (folder / name).resolve() == character.resolve():
            raise VdError(f"--force would overwrite the character file with the shot's {name}",
                          file=str(character))


def init_shot(character: str | os.PathLike[str], folder: str | os.PathLike[str], *,
              targets: list[str] | None = None, variant_set: str = DEFAULT_VARIANT_SET,
              view_space_name: str = "ViewSpace", force: bool = False) -> InitResult:
    """Start a shot in `folder` from the character file `character` (module doc for the
    layout): reference its root prims, move every targeted mesh's authored base values into a
    selected ``rest`` variant of `variant_set` in rest.usdc, and define a VdViewSpace named
    `view_space_name` under the character's defaultPrim (else its only root prim, else at the
    root) targeting `targets` (prim paths; default every Mesh that is not an instance proxy).

    Nothing is written on error: VdError for a missing/unreadable file, no Mesh, a --target
    that is no Mesh, a target inside an instanceable prim, a target with no points, a folder
    that exists and is not empty (unless `force`, which replaces only :data:`INIT_LAYERS`)."""
    char_path = Path(character).absolute()
    file = str(char_path)
    if not char_path.is_file():
        raise VdError("character file does not exist", file=file)
    out = Path(folder).absolute()
    _check_folder(out, char_path, force)
    if not Sdf.Path.IsValidIdentifier(variant_set):
        raise VdError(f"variant set {variant_set!r} is not a valid identifier", file=file)
    src_layer = Sdf.Layer.FindOrOpen(file)
    if src_layer is None:
        raise VdError("USD could not open this file as a layer", file=file)
    stage = Usd.Stage.Open(src_layer, load=Usd.Stage.LoadAll)
    warnings: list[str] = []

    root_prims = [p for p in stage.GetPseudoRoot().GetChildren()]
    if not root_prims:
        raise VdError("the character file has no root prim", file=file)
    default = stage.GetDefaultPrim()
    root = default if default else (root_prims[0] if len(root_prims) == 1 else None)

    everything = [p for p in Usd.PrimRange(stage.GetPseudoRoot(),
                                           Usd.TraverseInstanceProxies(Usd.PrimAllPrimsPredicate))
                  if p.IsA(UsdGeom.Mesh)]
    if targets:
        chosen = []
        for t in targets:
            ok = Sdf.Path.IsValidPathString(t) and Sdf.Path(t).IsAbsoluteRootOrPrimPath()
            prim = stage.GetPrimAtPath(Sdf.Path(t)) if ok else Usd.Prim()
            if not prim or not prim.IsA(UsdGeom.Mesh):
                got = (prim.GetTypeName() or "an untyped prim") if prim else "no prim"
                raise VdError(f"--target {t} is not a Mesh (found {got}); meshes: "
                              f"{', '.join(str(m.GetPath()) for m in everything) or 'none'}",
                              file=file, prim=t)
            chosen.append(prim)
    else:
        if not everything:
            raise VdError("the character has no Mesh (expected at least one UsdGeom.Mesh to "
                          "pose)", file=file, prim=str(root.GetPath()) if root else None)
        chosen = everything
    for prim in chosen:
        inst = _instance_root(prim)
        if inst is not None or prim.IsInstanceProxy():
            where = str(inst.GetPath()) if inst else str(prim.GetPath())
            raise VdError(f"mesh {prim.GetPath()} is inside instanceable prim {where}: a pose "
                          "variant cannot be authored on an instance (make it instanceable = "
                          "false, or name other meshes with --target)", file=file, prim=where)
        if prim.IsInstanceable():
            raise VdError("the mesh is instanceable: a pose variant cannot be authored on its "
                          "instance (make it instanceable = false)", file=file,
                          prim=str(prim.GetPath()))
    meshes = [_mesh_info(p) for p in chosen]
    for m in meshes:
        if m.points == 0:
            raise VdError("the mesh has no points (expected authored points to pose)",
                          file=file, prim=m.path)
        if not m.skinned:
            warnings.append(f"{m.path} is not bound to a skeleton: an unskinned target "
                            "(`vdusd pose` cannot pose it; `vdusd deform` can)")
    skeletons = [_skeleton_info(UsdSkel.Skeleton(p)) for p in stage.Traverse()
                 if p.IsA(UsdSkel.Skeleton)]
    if not skeletons:
        warnings.append("the character has no Skeleton: every target is unskinned")

    if root is not None:
        vs_path = root.GetPath().AppendChild(view_space_name)
    else:
        vs_path = Sdf.Path.absoluteRootPath.AppendChild(view_space_name)
        warnings.append(f"the character has no defaultPrim and {len(root_prims)} root prims: "
                        f"the view space is {vs_path}")
    if stage.GetPrimAtPath(vs_path):
        raise VdError(f"the character already has a prim at {vs_path} (expected none, where "
                      "init puts the view space)", file=file, prim=str(vs_path))

    meta = layer_stack_metadata(stage)
    out.mkdir(parents=True, exist_ok=True)

    def new_layer(name: str) -> Sdf.Layer:
        layer = Sdf.Layer.CreateAnonymous(name)
        copy_stage_metadata(stage, layer)
        if root is not None:
            layer.defaultPrim = root.GetName()
        return layer

    # character.usda: one referencing def per root prim (paths kept)
    char_layer = new_layer(CHARACTER)
    rel_char = _relative(char_path, out)
    for p in root_prims:
        spec = Sdf.CreatePrimInLayer(char_layer, p.GetPath())
        spec.specifier = p.GetSpecifier()
        spec.referenceList.Prepend(Sdf.Reference(rel_char, p.GetPath()))
    # rest.usda: base values moved into the selected rest variant
    rest = new_layer(REST)
    moved: dict[str, list[str]] = {}
    for prim in chosen:
        _copy_base_values(stage, prim, rest, file)
        moved[str(prim.GetPath())] = make_rest_variant(rest, prim.GetPath(), variant_set)
    # viewspace.usda: the view space and the API on each target
    vs_layer = new_layer(VIEWSPACE)
    work_root = Sdf.Layer.CreateAnonymous("init-work.usda")
    # the references are relative to `out`: compose them from an anonymous layer by the
    # absolute path instead, in a scratch copy used only to author the view space
    scratch_char = Sdf.Layer.CreateAnonymous(CHARACTER)
    scratch_char.TransferContent(char_layer)
    for p in root_prims:
        spec = scratch_char.GetPrimAtPath(p.GetPath())
        spec.referenceList.ClearEdits()
        spec.referenceList.Prepend(Sdf.Reference(file, p.GetPath()))
    work_root.subLayerPaths = [vs_layer.identifier, rest.identifier, scratch_char.identifier]
    if root is not None:  # the pose switch goes on the character's root (pose_switch)
        work_root.defaultPrim = root.GetName()
    work = Usd.Stage.Open(work_root)
    with Usd.EditContext(work, Usd.EditTarget(vs_layer)):
        vs = ViewSpace.Define(work, vs_path)
        vs.CreateTargetRel().SetTargets([p.GetPath() for p in chosen])
        UsdGeom.Scope.Define(work, vs_path.AppendChild(KEY_CAMERAS))
        for prim in chosen:
            api = ViewDependentAPI.Apply(work.GetPrimAtPath(prim.GetPath()))
            api.CreatePoseVariantSetAttr(variant_set)
        switch = _rest_switch(work.GetPrimAtPath(vs_path), rest, chosen, variant_set)
    # the view space's ancestors must not retype the character's prims: make them overs
    for anc in vs_path.GetParentPath().GetPrefixes():
        spec = vs_layer.GetPrimAtPath(anc)
        if spec is not None:
            spec.specifier = Sdf.SpecifierOver
            spec.typeName = ""
    del work
    shot = new_layer(SHOT)
    shot.subLayerPaths = [f"./{VIEWSPACE}", f"./{REST}", f"./{CHARACTER}"]
    shot.customLayerData = {"vdusd": {"role": "shot", "character": rel_char}}
    written = {}
    for name, layer in ((CHARACTER, char_layer), (REST, rest), (VIEWSPACE, vs_layer),
                        (SHOT, shot)):
        target = check_output_path(out / name)
        written[name] = export_layer(layer, target, comment=f"vdusd init {char_path.name}")

    up = str(meta.get("upAxis", UsdGeom.GetStageUpAxis(stage)))
    mpu = float(meta.get("metersPerUnit", UsdGeom.GetStageMetersPerUnit(stage)))
    tcps = float(meta.get("timeCodesPerSecond", meta.get("framesPerSecond",
                                                          stage.GetTimeCodesPerSecond())))
    rng = ((float(meta["startTimeCode"]), float(meta["endTimeCode"]))
           if "startTimeCode" in meta and "endTimeCode" in meta else None)
    if rng is None:
        warnings.append("the character's layer stack has no time range: shot.usda has none "
                        "(`vdusd bake --into` sets it)")
    for name in ("upAxis", "metersPerUnit"):
        if name not in meta:
            warnings.append(f"the character authors no {name}: shot.usda states USD's "
                            f"fallback ({up if name == 'upAxis' else mpu})")
    return InitResult(
        character=char_path, folder=out, shot=written[SHOT], viewspace=written[VIEWSPACE],
        rest=written[REST], character_layer=written[CHARACTER], view_space=str(vs_path),
        targets=[str(p.GetPath()) for p in chosen],
        default_prim=root.GetName() if root is not None else None, up_axis=up,
        meters_per_unit=mpu, time_codes_per_second=tcps, time_range=rng, skeletons=skeletons,
        meshes=meshes, moved=moved, variant_set=variant_set, pose_switch=switch,
        warnings=warnings)


def _rest_switch(view_space: Usd.Prim, rest: Sdf.Layer, chosen: list[Usd.Prim],
                 variant_set: str) -> str | None:
    """Make the ``rest`` selection a pose switch on the character root
    (:mod:`vdusd.authoring.pose_switch`): the switch's ``rest`` variant in `rest`, selected on
    the root, and no selection left on the meshes themselves (a local selection on a mesh would
    beat the switch). Returns the switch's prim path, or None where no prim above every mesh
    can hold it (the meshes then keep their own ``rest`` selection)."""
    try:
        root, _ = author_pose_switch(view_space, rest, only=[REST_VARIANT])
    except VdError:
        return None
    rest.GetPrimAtPath(root).variantSelections[variant_set] = REST_VARIANT
    for prim in chosen:
        spec = rest.GetPrimAtPath(prim.GetPath())
        if spec is not None and variant_set in spec.variantSelections:
            del spec.variantSelections[variant_set]
    return str(root)
