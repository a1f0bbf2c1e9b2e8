"""Plain-numpy form of a view space: what the evaluator kernels consume.

`ViewSpaceQuery` (vdusd.eval.query) reads a USD view space once into a `ViewSpaceData`; the
kernels in vdusd.eval (selection, weights, tuples, blend) never touch USD. All positions and
directions are in the view space prim's local frame (the character's frame); distances in its
units; focal lengths in UsdGeomCamera.focalLength units (mm by convention).

BlendSettings and the valid selection and metric names live with the schema, in
:mod:`vdusd.schema.rules` (one rule set, derived from the schema registry); they are re-exported
here for the kernels.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vdusd.schema.rules import METRICS, SELECTIONS, BlendSettings

__all__ = ["METRICS", "SELECTIONS", "BlendSettings", "ViewSpaceData"]


@dataclass(frozen=True)
class ViewSpaceData:
    """A view space as arrays.

    K key views, S pose samples, P distinct poses of N points.

    directions:       (K, 3) float64, unit view directions (camera centre -> look-at).
    look_ats:         (K, 3) float64, look-at point of each key view.
    sample_key:       (S,) int64, index of the key view a sample belongs to.
    sample_distance:  (S,) float64, distance of the sample's viewpoint from its look-at (> 0).
    sample_focal:     (S,) float64, focal length of the sample (> 0), as authored.
    sample_time:      (S,) float64, sampling time (order) of the sample.
    sample_pose:      (S,) int64, index into `poses` of the sample's key pose.
    poses:            (P, N, 3) float32, every key pose's points, contiguous.
    pose_names:       P variant names, in the order of `poses`.
    key_names:        K prim names of the key views.
    reference_look_at:(3,) float64, the point a shot camera's distance is measured to: the
                      shared vd:lookAt when authored, else the mean of `look_ats`.
    settings:         BlendSettings.
    sample_aperture:  (S,) float64 horizontal aperture of each sample's camera (same units as
                      focal lengths), or None: every sample on USD's default 20.955 mm film
                      back. The focal blend keys on sample_focal / sample_aperture (see
                      vdusd.eval.tuples.equivalent_focal_length).
    """

    directions: np.ndarray
    look_ats: np.ndarray
    sample_key: np.ndarray
    sample_distance: np.ndarray
    sample_focal: np.ndarray
    sample_time: np.ndarray
    sample_pose: np.ndarray
    poses: np.ndarray
    pose_names: tuple[str, ...] = ()
    key_names: tuple[str, ...] = ()
    reference_look_at: np.ndarray = field(default_factory=lambda: np.zeros(3))
    settings: BlendSettings = field(default_factory=BlendSettings)
    sample_aperture: np.ndarray | None = None

    @property
    def num_key_views(self) -> int:
        return int(self.directions.shape[0])

    @property
    def num_points(self) -> int:
        return int(self.poses.shape[1])
