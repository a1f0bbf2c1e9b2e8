"""Find and register the vdusd USD plugin (the codeless schema in plugInfo/)."""

from __future__ import annotations

import os
from pathlib import Path

from vdusd.errors import PluginNotRegisteredError

PLUGIN_NAME = "vdusd"
SCHEMA_TYPES = ("VdViewSpace", "VdKeyView", "VdPoseSample", "VdCameraPath", "VdViewDependentAPI",
                "VdReachConeAPI", "VdLatticeBindingAPI", "VdLatticeAPI", "VdSamplingTimeAPI",
                "VdBakeWeightsAPI", "VdKeyViewWeightAPI", "VdProvenanceAPI")


def plugin_dir() -> Path:
    """The folder holding plugInfo.json: `vdusd/plugInfo` in an installed wheel,
    `<checkout>/plugInfo` in a source checkout or editable install."""
    here = Path(__file__).resolve().parent
    for candidate in (here / "plugInfo", here.parent / "plugInfo"):
        if (candidate / "plugInfo.json").is_file():
            return candidate
    raise PluginNotRegisteredError(
        f"vdusd's plugInfo.json was found neither in {here / 'plugInfo'} nor in "
        f"{here.parent / 'plugInfo'}; reinstall vdusd"
    )


def _schema_known() -> bool:
    from pxr import Usd

    reg = Usd.SchemaRegistry()
    return reg.FindConcretePrimDefinition("VdViewSpace") is not None and (
        reg.FindAppliedAPIPrimDefinition("VdViewDependentAPI") is not None
    )


def register() -> Path:
    """Register the plugin with Plug (unless PXR_PLUGINPATH_NAME already did) and check that
    Usd.SchemaRegistry knows every vdusd type.

    Raises PluginNotRegisteredError with the exact remedy when the schema registry was built
    before registration (usd-core builds it once per process)."""
    from pxr import Plug

    path = plugin_dir()
    registry = Plug.Registry()
    if registry.GetPluginWithName(PLUGIN_NAME) is None:
        registry.RegisterPlugins(str(path))
    if not _schema_known():
        raise PluginNotRegisteredError(
            "the vdusd USD schema is not known to Usd.SchemaRegistry: it was used before vdusd "
            "was imported, and usd-core reads plugins only once. Import vdusd before any other "
            f"USD work, or set PXR_PLUGINPATH_NAME={path}"
            + (os.pathsep + os.environ["PXR_PLUGINPATH_NAME"]
               if os.environ.get("PXR_PLUGINPATH_NAME") else "")
        )
    return path
