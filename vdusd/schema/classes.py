"""Python classes over the codeless vdusd prims, shaped like the classes usdGenSchema generates.

Every class wraps a Usd.Prim and offers ``Define(stage, path)``, ``Get(stage, path)``,
``GetSchemaAttributeNames()`` and, for each schema property ``vd:fooBar``,
``GetFooBarAttr()`` / ``CreateFooBarAttr(defaultValue=None, writeSparsely=False)`` (attributes)
or ``GetFooBarRel()`` / ``CreateFooBarRel()`` (relationships). Deeper namespaces are joined in
camel case, and a leading ``primvars:`` is dropped: ``vd:reachCone:joints`` gives
``GetReachConeJointsAttr``, ``primvars:vd:lattice:cell`` gives ``GetLatticeCellAttr``. API
schema classes also offer ``Apply(prim)`` and ``CanApply(prim)`` (which honours the schema's
``apiSchemaCanOnlyApplyTo``). Property types, defaults and docs come from the schema registry
(plugInfo/generatedSchema.usda), so they cannot drift from schema.usda.
"""

from __future__ import annotations

from typing import Any, ClassVar

from pxr import Gf, Sdf, Usd

import vdusd  # registers the plugin before the schema registry is used


def _is_vd_property(prop_name: str) -> bool:
    """Whether `prop_name` is a vdusd property: ``vd:...`` or the primvar ``primvars:vd:...``."""
    return prop_name.removeprefix("primvars:").startswith("vd:")


def _accessor_name(prop_name: str) -> str:
    """``vd:foo:barBaz`` -> ``FooBarBaz``, ``primvars:vd:x`` -> ``X``."""
    parts = prop_name.removeprefix("primvars:").split(":")
    if len(parts) > 1 and parts[0] == "vd":
        parts = parts[1:]
    return "".join(p[0].upper() + p[1:] for p in parts if p)


class _SchemaBase:
    """Common behaviour of the vdusd schema classes."""

    schemaType: ClassVar[str] = ""
    isAPI: ClassVar[bool] = False

    def __init__(self, prim: Usd.Prim | Any | None = None) -> None:
        if isinstance(prim, _SchemaBase):
            prim = prim.GetPrim()
        self._prim = prim if prim is not None else Usd.Prim()

    # -- Usd.SchemaBase-like surface -------------------------------------------------------
    def GetPrim(self) -> Usd.Prim:
        return self._prim

    def GetPath(self) -> Sdf.Path:
        return self._prim.GetPath()

    def __bool__(self) -> bool:
        if not (self._prim and self._prim.IsValid()):
            return False
        if self.isAPI:
            return self._prim.HasAPI(self.schemaType)
        return self._prim.IsA(self.schemaType)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self._prim})"

    @classmethod
    def _definition(cls) -> Usd.PrimDefinition:
        reg = Usd.SchemaRegistry()
        d = (reg.FindAppliedAPIPrimDefinition(cls.schemaType) if cls.isAPI
             else reg.FindConcretePrimDefinition(cls.schemaType))
        if d is None:
            raise vdusd.PluginNotRegisteredError(
                f"schema type {cls.schemaType} is unknown; import vdusd first or set "
                f"PXR_PLUGINPATH_NAME={vdusd.plugin_path()}")
        return d

    @classmethod
    def GetSchemaAttributeNames(cls, includeInherited: bool = True) -> list[str]:
        names = list(cls._definition().GetPropertyNames())
        if not includeInherited:
            names = [n for n in names if _is_vd_property(n)]
        return names

    @classmethod
    def Get(cls, stage: Usd.Stage, path: str | Sdf.Path):
        """The schema object of the prim at `path` (invalid when there is none)."""
        return cls(stage.GetPrimAtPath(Sdf.Path(str(path))))

    def _create_attr(self, name: str, default: Any = None, sparse: bool = False) -> Usd.Attribute:
        d = self._definition()
        spec = d.GetSchemaAttributeSpec(name)
        attr = self._prim.CreateAttribute(name, spec.typeName, False, spec.variability)
        if default is not None:
            if sparse and attr.Get() == default:
                return attr
            attr.Set(default)
        return attr

    def _create_rel(self, name: str) -> Usd.Relationship:
        return self._prim.CreateRelationship(name, False)


class _TypedBase(_SchemaBase):
    @classmethod
    def Define(cls, stage: Usd.Stage, path: str | Sdf.Path):
        """Define (or retype) a prim of this schema type at `path` in the current edit target."""
        return cls(stage.DefinePrim(Sdf.Path(str(path)), cls.schemaType))


class _APIBase(_SchemaBase):
    isAPI = True

    @classmethod
    def Apply(cls, prim: Usd.Prim):
        """Apply this single-apply API schema to `prim` (authors apiSchemas in the current edit
        target). VdError naming the prim when the schema cannot apply to its type
        (``apiSchemaCanOnlyApplyTo``), which ``Usd.Prim.ApplyAPI`` itself does not check."""
        ok, why = cls._can_apply(prim)
        if not ok:
            layer = prim.GetStage().GetEditTarget().GetLayer() if prim else None
            raise vdusd.VdError(f"cannot apply {cls.schemaType}: {why}",
                                file=layer.identifier if layer else None,
                                prim=str(prim.GetPath()) if prim else None)
        prim.ApplyAPI(cls.schemaType)
        return cls(prim)

    @classmethod
    def CanApply(cls, prim: Usd.Prim) -> bool:
        """Whether this API schema may be applied to `prim` (its apiSchemaCanOnlyApplyTo)."""
        return cls._can_apply(prim)[0]

    @classmethod
    def _can_apply(cls, prim: Usd.Prim) -> tuple[bool, str]:
        if not (prim and prim.IsValid()):
            return False, "no valid prim"
        result = prim.CanApplyAPI(cls.schemaType)
        if isinstance(result, tuple):
            return bool(result[0]), str(result[1])
        return bool(result), ""


def _install_accessors(cls: type[_SchemaBase]) -> type[_SchemaBase]:
    """Add Get<X>Attr/Create<X>Attr (or Get<X>Rel/Create<X>Rel) for every `vd:` property."""
    d = cls._definition()
    for name in d.GetPropertyNames():
        if not _is_vd_property(name):
            continue
        acc = _accessor_name(name)
        doc = d.GetPropertyDocumentation(name) or ""
        if d.GetSchemaRelationshipSpec(name):
            def get_rel(self, _n=name):
                return self._prim.GetRelationship(_n)

            def create_rel(self, _n=name):
                return self._create_rel(_n)

            get_rel.__doc__ = create_rel.__doc__ = f"``rel {name}``: {doc}"
            get_rel.__name__, create_rel.__name__ = f"Get{acc}Rel", f"Create{acc}Rel"
            setattr(cls, f"Get{acc}Rel", get_rel)
            setattr(cls, f"Create{acc}Rel", create_rel)
        else:
            spec = d.GetSchemaAttributeSpec(name)

            def get_attr(self, _n=name):
                return self._prim.GetAttribute(_n)

            def create_attr(self, defaultValue=None, writeSparsely=False, _n=name):
                return self._create_attr(_n, defaultValue, writeSparsely)

            uniform = "uniform " if spec.variability == Sdf.VariabilityUniform else ""
            sig = f"{uniform}{spec.typeName} {name}"
            get_attr.__doc__ = create_attr.__doc__ = f"``{sig}``: {doc}"
            get_attr.__name__, create_attr.__name__ = f"Get{acc}Attr", f"Create{acc}Attr"
            setattr(cls, f"Get{acc}Attr", get_attr)
            setattr(cls, f"Create{acc}Attr", create_attr)
    return cls


@_install_accessors
class ViewSpace(_TypedBase):
    """VdViewSpace: key views of one character and the blending settings (book 2.2, 3.6.2)."""

    schemaType = "VdViewSpace"

    def GetKeyViews(self) -> list[KeyView]:
        """The VdKeyView children, in namespace order."""
        return [KeyView(c) for c in self._prim.GetChildren() if c.IsA(KeyView.schemaType)]


@_install_accessors
class KeyView(_TypedBase):
    """VdKeyView: one key view direction with its tuple list of VdPoseSample children."""

    schemaType = "VdKeyView"

    def GetPoseSamples(self) -> list[PoseSample]:
        """The VdPoseSample children, in namespace order."""
        return [PoseSample(c) for c in self._prim.GetChildren() if c.IsA(PoseSample.schemaType)]

    def ComputeLookAt(self) -> Gf.Vec3d:
        """The effective look-at point of this key view, in the view space frame: its own
        authored ``vd:lookAt``, else the enclosing VdViewSpace's authored ``vd:lookAt``, else
        the origin of the view space frame (``vd:lookAt`` has no fallback: unset means "the
        view space's"). A blocked value counts as not authored."""
        own = self.GetLookAtAttr()
        if own and own.HasAuthoredValue():
            return own.Get()
        parent = self._prim.GetParent()
        while parent and not parent.IsPseudoRoot():
            if parent.IsA(ViewSpace.schemaType):
                shared = parent.GetAttribute("vd:lookAt")
                if shared and shared.HasAuthoredValue():
                    return shared.Get()
                break
            parent = parent.GetParent()
        return Gf.Vec3d(0.0, 0.0, 0.0)


@_install_accessors
class PoseSample(_TypedBase):
    """VdPoseSample: one (distance, focal length, sampling time, pose) tuple (book 2.3)."""

    schemaType = "VdPoseSample"


@_install_accessors
class CameraPath(_TypedBase):
    """VdCameraPath: a time-sampled path P(v, d, t) on a view space."""

    schemaType = "VdCameraPath"


@_install_accessors
class ViewDependentAPI(_APIBase):
    """VdViewDependentAPI: applied to the driven Mesh; names its pose variant set."""

    schemaType = "VdViewDependentAPI"


@_install_accessors
class ReachConeAPI(_APIBase):
    """VdReachConeAPI: joint limits (reach cones, twist limits) on a Skeleton (appendix C)."""

    schemaType = "VdReachConeAPI"


@_install_accessors
class LatticeBindingAPI(_APIBase):
    """VdLatticeBindingAPI: a Mesh's embedding in its tetrahedral lattice (book 3.3.1)."""

    schemaType = "VdLatticeBindingAPI"


@_install_accessors
class LatticeAPI(_APIBase):
    """VdLatticeAPI: a TetMesh control lattice's bones and vertex weights (book 3.3.1, 3.5.1)."""

    schemaType = "VdLatticeAPI"


@_install_accessors
class SamplingTimeAPI(_APIBase):
    """VdSamplingTimeAPI: the sampling time (book 2.4) of a UsdGeomCamera's path."""

    schemaType = "VdSamplingTimeAPI"


@_install_accessors
class BakeWeightsAPI(_APIBase):
    """VdBakeWeightsAPI: the key view and pose weights behind every frame of a baked Mesh."""

    schemaType = "VdBakeWeightsAPI"


@_install_accessors
class KeyViewWeightAPI(_APIBase):
    """VdKeyViewWeightAPI: the per-frame blend weight on a key viewpoint's guide glyph."""

    schemaType = "VdKeyViewWeightAPI"


@_install_accessors
class ProvenanceAPI(_APIBase):
    """VdProvenanceAPI: the source file and method a key view, pose sample or path came from."""

    schemaType = "VdProvenanceAPI"


#: Every schema class, typed and API.
SCHEMA_CLASSES: tuple[type[_SchemaBase], ...] = (
    ViewSpace, KeyView, PoseSample, CameraPath, ViewDependentAPI, ReachConeAPI,
    LatticeBindingAPI, LatticeAPI, SamplingTimeAPI, BakeWeightsAPI, KeyViewWeightAPI,
    ProvenanceAPI)
