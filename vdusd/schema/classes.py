"""Python classes over the codeless vdusd prims, shaped like the classes usdGenSchema generates.

Every class wraps a Usd.Prim and offers ``Define(stage, path)``, ``Get(stage, path)``,
``GetSchemaAttributeNames()`` and, for each schema property ``vd:fooBar``,
``GetFooBarAttr()`` / ``CreateFooBarAttr(defaultValue=None, writeSparsely=False)`` (attributes)
or ``GetFooBarRel()`` / ``CreateFooBarRel()`` (relationships). Property types, defaults and
docs come from the schema registry (plugInfo/generatedSchema.usda), so they cannot drift from
schema.usda.
"""

from __future__ import annotations

from typing import Any, ClassVar

from pxr import Sdf, Usd

import vdusd  # registers the plugin before the schema registry is used


def _accessor_name(prop_name: str) -> str:
    base = prop_name.split(":", 1)[1] if ":" in prop_name else prop_name
    return base[0].upper() + base[1:]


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
            names = [n for n in names if n.startswith("vd:")]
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
        """Apply this single-apply API schema to `prim` (authors apiSchemas)."""
        prim.ApplyAPI(cls.schemaType)
        return cls(prim)

    @classmethod
    def CanApply(cls, prim: Usd.Prim) -> bool:
        return bool(prim.CanApplyAPI(cls.schemaType))


def _install_accessors(cls: type[_SchemaBase]) -> type[_SchemaBase]:
    """Add Get<X>Attr/Create<X>Attr (or Get<X>Rel/Create<X>Rel) for every `vd:` property."""
    d = cls._definition()
    for name in d.GetPropertyNames():
        if not name.startswith("vd:"):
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
    """VdViewDependentAPI: applied to the driven Mesh; names its view spaces and variant set."""

    schemaType = "VdViewDependentAPI"
