"""vdusd: view-dependent character animation as a USD schema, evaluator and authoring pipeline.

Importing vdusd registers its codeless USD schema (plugInfo/) with Plug. Import it before any
other USD work, or set PXR_PLUGINPATH_NAME to :func:`vdusd.plugin_path` for tools that never
import vdusd (usdview, DCCs).
"""

from __future__ import annotations

from vdusd._plugin import plugin_dir as plugin_path
from vdusd._plugin import register as _register
from vdusd.errors import PluginNotRegisteredError, VdError

__version__ = "0.1.0"

_register()

__all__ = ["PluginNotRegisteredError", "VdError", "__version__", "plugin_path"]
