"""Evaluating view spaces: read once (ViewSpaceQuery), select and weight key views, blend poses,
sample cameras over time and bake layers."""

from vdusd.eval.blend import Evaluation, Evaluator, ManyWeights
from vdusd.eval.data import BlendSettings, ViewSpaceData

__all__ = ["BlendSettings", "Evaluation", "Evaluator", "ManyWeights", "ViewSpaceData"]
