"""Python surface of the vdusd USD schema (plugInfo/schema.usda)."""

from vdusd.schema.classes import CameraPath, KeyView, PoseSample, ViewDependentAPI, ViewSpace
from vdusd.schema.tokens import METRICS, PROJECTIONS, SELECTIONS, Tokens

__all__ = ["METRICS", "PROJECTIONS", "SELECTIONS", "CameraPath", "KeyView", "PoseSample",
           "Tokens", "ViewDependentAPI", "ViewSpace"]
