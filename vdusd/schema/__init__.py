"""Python surface of the vdusd USD schema (plugInfo/schema.usda)."""

from vdusd.schema.classes import (
    SCHEMA_CLASSES,
    BakeWeightsAPI,
    CameraPath,
    KeyView,
    KeyViewWeightAPI,
    LatticeAPI,
    LatticeBindingAPI,
    PoseSample,
    ProvenanceAPI,
    ReachConeAPI,
    SamplingTimeAPI,
    ViewDependentAPI,
    ViewSpace,
)
from vdusd.schema.rules import BlendSettings, check_blend_settings
from vdusd.schema.tokens import METRICS, PROJECTIONS, SELECTIONS, Tokens

__all__ = ["METRICS", "PROJECTIONS", "SCHEMA_CLASSES", "SELECTIONS", "BakeWeightsAPI",
           "BlendSettings", "CameraPath", "KeyView", "KeyViewWeightAPI", "LatticeAPI",
           "LatticeBindingAPI", "PoseSample", "ProvenanceAPI", "ReachConeAPI",
           "SamplingTimeAPI", "Tokens", "ViewDependentAPI", "ViewSpace", "check_blend_settings"]
