"""Read-once queries over the vdusd prims, as authored: the one place that reads a view space's
targets, key views (key cameras, camera matrices, image sizes, sketches) and pose samples.

They sit beside the schema (as UsdSkel's SkinningQuery sits beside its schema) and check
nothing beyond what is needed to read: the validators (vdusd.schema.validators) report what
they find as findings, and :class:`vdusd.eval.query.ViewSpaceQuery` builds on them, refusing
bad values with one-line VdErrors, to give the evaluator its arrays. Everything is read once
and cached; nothing is written and no selection of the caller's stage is switched.

* :func:`resolve_targets`: the Meshes a view space drives — every ``vd:target`` that is a Mesh
  (and, with ``mesh_descendants``, every Mesh with a pose variant set under a targeted prim),
  each as a :class:`TargetQuery`, and the targets that are not.
* :class:`TargetQuery`: one driven Mesh, its pose variant set and the variants' points and
  normals (:func:`vdusd.schema.pose_variants.read_variant_values`: what USD composes for each
  variant).
* :class:`KeyViewQuery` / :class:`PoseSampleQuery`: one key view / pose sample, raw values.
* :func:`resolve_sketch`: a key view's ``vd:sketch`` as a file path, relative paths anchored at
  the layer that authors it.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from vdusd.errors import VdError
from vdusd.schema.classes import KeyView, PoseSample, ViewSpace
from vdusd.schema.pose_variants import (
    VariantValue,
    base_value,
    pose_variant_names,
    pose_variant_set,
    read_pose_variants,
    read_variant_values,
)
from vdusd.schema.provenance import Provenance, read_provenance
from vdusd.schema.tokens import Tokens


def authoring_layer(prim: Usd.Prim, prop: str | None = None) -> str:
    """Identifier of the strongest layer with an opinion on `prim` (or on its property `prop`):
    for a prim, the layer that defines it (where its type comes from), else its strongest spec;
    the stage's root layer when nothing is authored."""
    if prop:
        p = prim.GetProperty(prop)
        if p:
            stack = p.GetPropertyStack(Usd.TimeCode.Default())
            if stack:
                return stack[0].layer.identifier
    stack = prim.GetPrimStack()
    defining = [s for s in stack if s.specifier == Sdf.SpecifierDef]
    if defining:
        return defining[0].layer.identifier
    return stack[0].layer.identifier if stack else prim.GetStage().GetRootLayer().identifier


def _targets(rel: Usd.Relationship | None) -> tuple[Sdf.Path, ...]:
    return tuple(rel.GetForwardedTargets()) if rel else ()


def _vec3(value) -> np.ndarray | None:
    return None if value is None else np.asarray(value, dtype=np.float64).reshape(-1)


# ----------------------------------------------------------------------------------------------
# targets


class TargetQuery:
    """One Mesh a view space drives (like UsdSkel.SkinningQuery for a skinned prim): the mesh,
    the name of its pose variant set and its variants' points and normals, read on first use
    and cached.

    `variant_holder` is the prim that carries the variant set: the mesh itself (default), or an
    ancestor when one variant set on the character root holds every mesh's points."""

    def __init__(self, mesh: Usd.Prim, *, variant_holder: Usd.Prim | None = None) -> None:
        self.prim = mesh
        self.path = mesh.GetPath()
        self.mesh = UsdGeom.Mesh(mesh)
        self.variant_holder = variant_holder or mesh
        self.variant_set = pose_variant_set(mesh)
        self._points: dict[str, np.ndarray] = {}

    def __repr__(self) -> str:
        return f"TargetQuery({self.path}, variant set {self.variant_set!r})"

    @cached_property
    def has_variant_set(self) -> bool:
        """True when the variant set is composed on the variant holder."""
        return self.variant_holder.GetVariantSets().HasVariantSet(self.variant_set)

    @cached_property
    def variant_names(self) -> tuple[str, ...]:
        """The composed variant names of the pose variant set (empty when there is none)."""
        return tuple(pose_variant_names(self.variant_holder, self.variant_set))

    @cached_property
    def variant_points(self) -> dict[str, VariantValue | None]:
        """Per variant: its ``points`` value and authoring layer, None when it authors none."""
        return read_variant_values(self.prim, self.variant_set, self.variant_names,
                                   holder=self.variant_holder)

    def pose_points(self, names: Sequence[str]) -> np.ndarray:
        """(P, N, 3) float32 contiguous: the points of pose variants `names`, in that order.
        VdError when one is missing, has no points or not the base mesh's point count."""
        names = list(names)
        missing = list(dict.fromkeys(n for n in names if n not in self._points))
        block = None
        if missing:
            if self.variant_holder == self.prim:
                got, block = read_pose_variants(self.prim, missing, self.variant_set)
            else:
                got, block = missing, self._read_held(missing)
            for i, n in enumerate(got):
                self._points[n] = block[i]
            if missing == names:
                return block
        count = self._points[names[0]].shape[0] if names else len(self.composed_points)
        out = np.empty((len(names), count, 3), dtype=np.float32)
        for i, n in enumerate(names):
            out[i] = self._points[n]
        return out

    def _read_held(self, names: list[str]) -> np.ndarray:
        values = read_variant_values(self.prim, self.variant_set, names,
                                     holder=self.variant_holder)
        file = self.prim.GetStage().GetRootLayer().identifier
        arrays = []
        for n in names:
            vv = values[n]
            if vv is None or vv.value is None:
                raise VdError(f"pose variant {n!r} of {self.variant_holder.GetPath()} holds no "
                              "points for this mesh", file=file, prim=str(self.path))
            arrays.append(np.asarray(vv.value, dtype=np.float32))
        return np.ascontiguousarray(np.stack(arrays))

    def pose_normals(self, name: str) -> np.ndarray | None:
        """(M, 3) float32 normals the pose variant `name` authors (``primvars:normals``, else
        ``normals``), or None when it authors none."""
        for attr in ("primvars:normals", UsdGeom.Tokens.normals):
            vv = read_variant_values(self.prim, self.variant_set, [name], attr,
                                     holder=self.variant_holder)[name]
            if vv is not None and vv.value is not None:
                return np.asarray(vv.value, dtype=np.float32).reshape(-1, 3)
        return None

    @property
    def composed_points(self) -> np.ndarray:
        """The mesh's points as composed now at the default time, (N, 3) float32."""
        pts = self.mesh.GetPointsAttr().Get()
        return np.asarray(pts if pts is not None else [], dtype=np.float32).reshape(-1, 3)

    def base_point_count(self) -> tuple[int | None, str]:
        """(number of points of the base mesh, where it came from): the mesh's own points
        (:func:`vdusd.schema.pose_variants.base_value`: authored outside the pose variant set,
        else in its ``rest`` variant), else the composed default value ("composed"), else
        (None, "")."""
        found = base_value(self.prim, self.variant_set, UsdGeom.Tokens.points)
        if found is not None:
            return len(found.value), found.layer
        value = self.mesh.GetPointsAttr().Get()
        if value is not None:
            return len(value), "composed"
        return None, ""


@dataclass(frozen=True)
class TargetProblem:
    """A ``vd:target`` that gives no driven Mesh: `target` the authored path, `type_name` the
    prim's type (None when there is no prim there, "" when it is typeless)."""

    target: Sdf.Path
    type_name: str | None

    @property
    def found(self) -> str:
        """What is there, for messages: "no prim", "a typeless prim" or the type name."""
        if self.type_name is None:
            return "no prim"
        return self.type_name or "a typeless prim"

    @property
    def message(self) -> str:
        """One line: what the target is and what was expected."""
        if self.type_name is None:
            return f"vd:target {self.target} does not exist, expected a Mesh"
        return f"vd:target {self.target} is a {self.type_name or 'typeless prim'}, expected a Mesh"


@dataclass(frozen=True)
class TargetResolution:
    """The driven meshes of a view space: `paths` its ``vd:target`` targets as authored (after
    forwarding), `targets` one TargetQuery per driven Mesh (no duplicates, in target order) and
    `problems` the targets that give none."""

    paths: tuple[Sdf.Path, ...]
    targets: tuple[TargetQuery, ...]
    problems: tuple[TargetProblem, ...]


def resolve_targets(view_space: Usd.Prim | ViewSpace, *, mesh_descendants: bool = False
                    ) -> TargetResolution:
    """The Meshes `view_space` drives: every ``vd:target`` that is a Mesh and, with
    `mesh_descendants`, every Mesh under a targeted non-Mesh prim that has its pose variant set
    (a Mesh without pose variants under a targeted group is not driven). A target that is
    missing, or not a Mesh (without `mesh_descendants`, or with no such Mesh under it), is a
    :class:`TargetProblem`."""
    prim = view_space.GetPrim() if isinstance(view_space, ViewSpace) else view_space
    stage = prim.GetStage()
    paths = _targets(ViewSpace(prim).GetTargetRel())
    targets: dict[Sdf.Path, TargetQuery] = {}
    problems = []
    for path in paths:
        target = stage.GetPrimAtPath(path)
        if not target:
            problems.append(TargetProblem(path, None))
        elif target.IsA(UsdGeom.Mesh):
            targets.setdefault(path, TargetQuery(target))
        else:
            found = []
            if mesh_descendants:
                for p in Usd.PrimRange(target):
                    if p.IsA(UsdGeom.Mesh):
                        q = TargetQuery(p)
                        if q.has_variant_set:
                            found.append(q)
            if not found:
                problems.append(TargetProblem(path, target.GetTypeName()))
            for q in found:
                targets.setdefault(q.path, q)
    return TargetResolution(paths, tuple(targets.values()), tuple(problems))


# ----------------------------------------------------------------------------------------------
# key views and pose samples


def resolve_sketch(key_view: Usd.Prim) -> str | None:
    """The file of a key view's ``vd:sketch``: the resolver's path when the asset resolves, else
    the authored path, a relative one anchored at the directory of the layer that authors the
    attribute (so a view space layer in another folder than the shot finds its sketches),
    normalised; None when no sketch is authored. The file may not exist (then the anchored path
    is returned, for a warning naming it)."""
    attr = KeyView(key_view).GetSketchAttr()
    if not attr or not attr.HasAuthoredValue():
        return None
    value = attr.Get()
    if value is None:
        return None
    path = value.resolvedPath or value.path
    if not path:
        return None
    if not os.path.isabs(path):
        stack = attr.GetPropertyStack(Usd.TimeCode.Default())
        if stack and not stack[0].layer.anonymous:
            path = os.path.join(os.path.dirname(stack[0].layer.realPath), path)
    return path if "://" in path else os.path.normpath(path)


class PoseSampleQuery:
    """One VdPoseSample as authored: `distance`, `focal_length`, `sampling_time` (floats, or
    None when they have no value), `pose` (the variant name, "" when empty) and its own key
    camera `camera` (first ``vd:camera`` target, or None)."""

    def __init__(self, prim: Usd.Prim) -> None:
        sp = PoseSample(prim)
        self.prim = prim
        self.path = prim.GetPath()
        self.name = prim.GetName()

        def number(attr: Usd.Attribute) -> float | None:
            v = attr.Get() if attr else None
            return None if v is None else float(v)

        self.distance = number(sp.GetDistanceAttr())
        self.focal_length = number(sp.GetFocalLengthAttr())
        self.sampling_time = number(sp.GetSamplingTimeAttr())
        pose_attr = sp.GetPoseAttr()
        self.pose = str(pose_attr.Get() or "") if pose_attr else ""
        self.cameras = _targets(sp.GetCameraRel())
        self.camera = self.cameras[0] if self.cameras else None

    def __repr__(self) -> str:
        return f"PoseSampleQuery({self.path}, pose {self.pose!r})"


class KeyViewQuery:
    """One VdKeyView as authored: `direction` and `look_at` ((3,) float64, None when they have
    no value; `look_at` is the key view's own when authored, else `shared_look_at` — the view
    space's — when given, else the schema's fallback), its key camera `camera` (first
    ``vd:camera`` target, or None), the raw ``vd:cameraMatrix`` values, `image_size`,
    `projection`, the resolved `sketch` and its pose `samples` in namespace order.

    Which camera is the key camera: ``vd:cameraMatrix`` when authored (the recovered P,
    exact, for ``vd:imageSize``), else ``vd:camera`` — see
    :func:`vdusd.eval.query.key_camera_matrix`."""

    def __init__(self, prim: Usd.Prim, *, shared_look_at: np.ndarray | None = None) -> None:
        kv = KeyView(prim)
        self.prim = prim
        self.path = prim.GetPath()
        self.name = prim.GetName()
        self.direction = _vec3(kv.GetDirectionAttr().Get())
        la_attr = kv.GetLookAtAttr()
        own = la_attr.HasAuthoredValue() if la_attr else False
        self.own_look_at = _vec3(la_attr.Get()) if own else None
        if own or shared_look_at is None:
            self.look_at = _vec3(kv.ComputeLookAt())
        else:
            self.look_at = np.asarray(shared_look_at, dtype=np.float64)
        self.cameras = _targets(kv.GetCameraRel())
        self.camera = self.cameras[0] if self.cameras else None
        self.samples = tuple(PoseSampleQuery(s.GetPrim()) for s in kv.GetPoseSamples())

    def __repr__(self) -> str:
        return f"KeyViewQuery({self.path})"

    @cached_property
    def provenance(self) -> Provenance | None:
        """What VdProvenanceAPI records on the key view (method, source file, detail, frame
        range), or None when it is not applied (:func:`vdusd.schema.provenance.read_provenance`)."""
        return read_provenance(self.prim)

    @cached_property
    def camera_matrix_values(self) -> tuple[float, ...] | None:
        """The authored ``vd:cameraMatrix`` values (any count), or None."""
        attr = KeyView(self.prim).GetCameraMatrixAttr()
        values = attr.Get() if attr and attr.HasAuthoredValue() else None
        return None if values is None else tuple(float(v) for v in values)

    @property
    def camera_matrix(self) -> np.ndarray | None:
        """``vd:cameraMatrix`` as a (3, 4) float64 P (view space frame to pixels), or None when
        not authored; VdError when it does not have 12 values."""
        values = self.camera_matrix_values
        if values is None:
            return None
        if len(values) != 12:
            raise VdError(f"vd:cameraMatrix has {len(values)} values, expected 12",
                          file=authoring_layer(self.prim, Tokens.vdCameraMatrix),
                          prim=str(self.path))
        return np.asarray(values, dtype=np.float64).reshape(3, 4)

    @cached_property
    def image_size(self) -> tuple[int, int] | None:
        """``vd:imageSize`` (width, height) in pixels when authored, else None."""
        attr = KeyView(self.prim).GetImageSizeAttr()
        value = attr.Get() if attr and attr.HasAuthoredValue() else None
        return None if value is None else (int(value[0]), int(value[1]))

    @cached_property
    def projection(self) -> str:
        """``vd:projection``: the camera model token the key camera was recovered with."""
        attr = KeyView(self.prim).GetProjectionAttr()
        return str(attr.Get()) if attr and attr.Get() else Tokens.perspective

    @cached_property
    def sketch(self) -> str | None:
        """The sketch file (:func:`resolve_sketch`), or None."""
        return resolve_sketch(self.prim)


def shared_look_at(view_space: Usd.Prim | ViewSpace) -> np.ndarray | None:
    """The view space's own ``vd:lookAt`` (3,) when authored, else None."""
    vs = view_space if isinstance(view_space, ViewSpace) else ViewSpace(view_space)
    attr = vs.GetLookAtAttr()
    return _vec3(attr.Get()) if attr and attr.HasAuthoredValue() else None


def read_key_views(view_space: Usd.Prim | ViewSpace) -> tuple[KeyViewQuery, ...]:
    """A KeyViewQuery for every VdKeyView child of `view_space`, in namespace order, with the
    view space's shared ``vd:lookAt`` as their look-at fallback."""
    vs = view_space if isinstance(view_space, ViewSpace) else ViewSpace(view_space)
    shared = shared_look_at(vs)
    return tuple(KeyViewQuery(kv.GetPrim(), shared_look_at=shared) for kv in vs.GetKeyViews())


def view_space_of(prim: Usd.Prim) -> Usd.Prim | None:
    """The nearest VdViewSpace at or above `prim`, or None."""
    p = prim
    while p and not p.IsPseudoRoot():
        if p.IsA(Tokens.VdViewSpace):
            return p
        p = p.GetParent()
    return None
