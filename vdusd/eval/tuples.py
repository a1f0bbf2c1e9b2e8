"""Within-key-view blending of pose samples: distance tuples, focal length, sampling order.

Book §2.3 (eq. 2.2–2.3) and Algorithm 4.1 lines 6–8, extended to focal length (end of §2.3)
and sampling order (§2.4). Each key view k has a list of samples (distance d_s, focal length
f_s, sampling time t_s, pose). For a current state with projected distance x (see
``vdusd.eval.blend``: x = d_k (v · v_k)), focal length f and sampling time s:

* Distance (eq. 2.2–2.3): the distinct sample distances are sorted; a binary search
  (``np.searchsorted``) finds d¹ ≤ x < d², β = (x − d¹)/(d² − d¹) and the pose is
  (1 − β) m¹ + β m². Beyond either end β is clamped to [0, 1] (the first/last pose); a singleton
  list gives its pose for every x.
* Focal length (tensor-product rule), keyed on the angle of view: what a focal length does to
  the picture depends on the film back, so the key is the focal length in units of the
  horizontal aperture, f / A_h = 1 / (2 tan(θ_h / 2)) with θ_h the horizontal angle of view.
  It is carried as the *equivalent focal length* on USD's default film back,
  f_eq = f · A₀ / A_h with A₀ = ``DEFAULT_HORIZONTAL_APERTURE`` (20.955 mm): the same key up to
  the constant A₀, so a camera with twice the focal length and twice the aperture gets the same
  blend, and a camera with USD's default aperture keys on its focal length unchanged
  (``equivalent_focal_length``). The samples are grouped into focal levels (distinct f_eq). The
  current f_eq is bracketed between two consecutive levels f_a ≤ f_eq < f_b (clamped at the
  ends, a single level is used alone), γ = (f_eq − f_a)/(f_b − f_a), and the pose is
  (1 − γ) M(f_a) + γ M(f_b), where M(f_a) is the distance blend above over the samples of
  level f_a only. A zoom at a fixed position thus blends between the poses drawn for the
  bracketing angles of view, each at the current distance. γ is linear in f_eq, and f_eq is
  f times a constant when every camera has the same aperture, so such a view space blends
  exactly as it did when the key was the focal length itself.
* Sampling order (only with ``BlendSettings.use_sampling_order``): sampling time becomes the
  outermost axis. The samples are grouped into time levels (distinct sampling times), s is
  bracketed t_a ≤ s < t_b (clamped), τ = (s − t_a)/(t_b − t_a), and the pose is
  (1 − τ) M_a + τ M_b, each M being the focal/distance blend over that time level's samples
  only. Only the samples of the two bracketing sampling times take part, so a camera moving back
  and forth along one direction never mixes the forward and the backward poses.
* Without sampling order, samples that differ only in sampling time (same distance and focal
  length) are averaged with equal weights. With it, exact duplicates (same time, focal length
  and distance) are averaged the same way.

Values closer than 1e-9 (relative) count as equal when forming levels. All weights are ≥ 0 and
sum to 1 per key view. `TupleTable` precomputes the sorted tables once; per query the work is
three vectorised binary searches and a few gathers, for any number of queries at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vdusd.errors import VdError
from vdusd.eval.data import ViewSpaceData

_REL_TOL = 1e-9  # relative tolerance for equal distances / focal lengths / sampling times
_SNAP = 1e-12  # interpolation parameters this close to 0 or 1 are snapped (exact key poses)

DEFAULT_HORIZONTAL_APERTURE = float(np.float32(20.955))
"""UsdGeomCamera's fallback ``horizontalAperture`` (20.955 mm, as the float32 USD stores it):
the film back of a camera that authors none and of a pose sample without a camera, and the film
back on which the blend expresses every focal length (``equivalent_focal_length``)."""


def equivalent_focal_length(focal_length: np.ndarray | float,
                            horizontal_aperture: np.ndarray | float | None = None,
                            ) -> np.ndarray:
    """The focal length giving the same horizontal angle of view on USD's default film back:
    f_eq = f · A₀ / A_h with A₀ = DEFAULT_HORIZONTAL_APERTURE, i.e. A₀ times the focal length
    in units of the aperture, f / A_h = 1 / (2 tan(θ_h / 2)).

    focal_length and horizontal_aperture are in the same units (UsdGeomCamera's, mm by
    convention) and broadcast together; horizontal_aperture None means A₀ (f is returned
    unchanged, bit for bit, as it is for an aperture equal to A₀). Returns float64 in those
    units. VdError when an aperture is not finite and > 0.
    """
    f = np.asarray(focal_length, dtype=np.float64)
    if horizontal_aperture is None:
        return f.copy()
    a = np.asarray(horizontal_aperture, dtype=np.float64)
    bad = ~(np.isfinite(a) & (a > 0.0))
    if bad.any():
        value = float(a[bad].ravel()[0])
        raise VdError(f"horizontal aperture {value!r} must be finite and > 0 (it sets the angle "
                      "of view a focal length is keyed on)")
    return f * (DEFAULT_HORIZONTAL_APERTURE / a)


def group_values(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Group nearly equal values (relative tolerance 1e-9).

    Returns (levels, labels): the distinct levels sorted ascending (each the smallest value of
    its group) and, per input value, the index of its level.
    """
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        return np.zeros(0), np.zeros(0, dtype=np.int64)
    order = np.argsort(v, kind="stable")
    sv = v[order]
    scale = np.maximum(1.0, np.maximum(np.abs(sv[1:]), np.abs(sv[:-1])))
    new = np.diff(sv) > _REL_TOL * scale
    gid = np.concatenate([[0], np.cumsum(new)]).astype(np.int64)
    labels = np.empty(v.size, dtype=np.int64)
    labels[order] = gid
    levels = sv[np.concatenate([[True], new])]
    return levels, labels


class SortedSegments:
    """S sorted arrays of distinct values stored back to back, bracketed in one vectorised
    binary search: the entries are keyed by the complex number segment + 1j·value, which numpy
    orders lexicographically, so ``np.searchsorted`` finds a value inside its own segment."""

    def __init__(self, arrays: list[np.ndarray]) -> None:
        counts = np.array([len(a) for a in arrays], dtype=np.int64)
        if np.any(counts == 0):
            raise ValueError("every segment needs at least one value")
        self.values = np.concatenate([np.asarray(a, dtype=np.float64) for a in arrays])
        self.count = counts
        self.start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        seg = np.repeat(np.arange(len(arrays), dtype=np.float64), counts)
        self._keys = seg + 1j * self.values
        # Per segment: the largest valid lower index and whether a pair exists (n >= 2).
        self._lo_max = self.start + np.maximum(counts - 2, 0)
        self._step = (counts >= 2).astype(np.int64)
        self._all_single = bool(np.all(counts == 1))
        # Per entry: 1 / (next value - value) inside the segment, 0 for a segment's last entry.
        nxt = np.append(self.values[1:], np.inf)
        last = np.zeros(self.values.size, dtype=bool)
        last[self.start + counts - 1] = True
        self._inv_span = np.where(last, 0.0, 1.0 / np.where(last, 1.0, nxt - self.values))

    def bracket(self, segments: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For each query (segment id, value x): the global indices (Q, 2) of the bracketing
        entries v_lo ≤ x < v_hi of that segment and their weights (Q, 2) = (1 − frac, frac),
        frac = (x − v_lo)/(v_hi − v_lo) clamped to [0, 1] (eq. 2.2–2.3) and snapped to 0 or 1
        within 1e-12. A singleton segment gives lo = hi with weights (1, 0)."""
        if self._all_single:  # every segment holds one value: nothing to search
            w = np.zeros((segments.size, 2))
            w[:, 0] = 1.0
            return self.start[segments][:, None] + _PAIR * 0, w
        j = np.searchsorted(self._keys, segments + 1j * x, side="right")  # global: #keys <= q
        start = self.start[segments]
        lo = np.minimum(np.maximum(j - 1, start), self._lo_max[segments])
        frac = (x - self.values[lo]) * self._inv_span[lo]
        frac = np.minimum(np.maximum(frac, 0.0), 1.0)
        near = np.rint(frac)
        frac = np.where(np.abs(frac - near) < _SNAP, near, frac)
        idx = lo[:, None] + _PAIR * self._step[segments][:, None]
        w = frac[:, None] * _PAIR_SIGN + _PAIR_BASE
        return idx, w


_PAIR = np.array([0, 1], dtype=np.int64)
_PAIR_SIGN = np.array([-1.0, 1.0])
_PAIR_BASE = np.array([1.0, 0.0])


@dataclass(frozen=True)
class TupleBlend:
    """Within-key-view blends of Q queries (index order of the query arrays).

    tau:       (Q,) time parameter (weight of time level b); 0 without sampling order.
    times:     (Q, 2) bracketing sampling times (t_a, t_b); (0, 0) without sampling order.
    gamma:     (Q, 2) focal parameter within time level a and b.
    focals:    (Q, 2, 2) bracketing equivalent focal lengths (f_a, f_b) per time level.
    beta:      (Q, 2, 2) distance parameter per (time level, focal level).
    distances: (Q, 2, 2, 2) bracketing sample distances (d¹, d²) per (time, focal) level.
    poses:     (Q, M) int64 pose indices, weights (Q, M) float64 their weights (≥ 0, each row
               sums to 1; entries may repeat a pose or have weight 0).
    """

    tau: np.ndarray
    times: np.ndarray
    gamma: np.ndarray
    focals: np.ndarray
    beta: np.ndarray
    distances: np.ndarray
    poses: np.ndarray
    weights: np.ndarray


class TupleTable:
    """Per key view sorted sample tables (time levels → focal levels → distances → poses),
    built once from a ViewSpaceData. See the module docstring for the blending rules."""

    def __init__(
        self,
        sample_key: np.ndarray,
        sample_distance: np.ndarray,
        sample_focal: np.ndarray,
        sample_time: np.ndarray,
        sample_pose: np.ndarray,
        num_key_views: int,
        use_sampling_order: bool,
    ) -> None:
        sample_key = np.asarray(sample_key, dtype=np.int64)
        dist = np.asarray(sample_distance, dtype=np.float64)
        focal = np.asarray(sample_focal, dtype=np.float64)
        time = np.asarray(sample_time, dtype=np.float64)
        pose = np.asarray(sample_pose, dtype=np.int64)
        self.use_sampling_order = bool(use_sampling_order)
        time_arrays: list[np.ndarray] = []
        focal_arrays: list[np.ndarray] = []
        dist_arrays: list[np.ndarray] = []
        time_child: list[int] = []  # time entry -> focal segment
        focal_child: list[int] = []  # focal entry -> distance segment
        groups: list[np.ndarray] = []  # distance entry -> poses (equal weights)
        for k in range(num_key_views):
            idx = np.nonzero(sample_key == k)[0]
            if idx.size == 0:
                raise ValueError(f"key view {k} has no pose samples")
            if self.use_sampling_order:
                t_levels, t_labels = group_values(time[idx])
            else:
                t_levels, t_labels = np.zeros(1), np.zeros(idx.size, dtype=np.int64)
            time_arrays.append(t_levels)
            for ti in range(t_levels.size):
                sub = idx[t_labels == ti]
                f_levels, f_labels = group_values(focal[sub])
                time_child.append(len(focal_arrays))
                focal_arrays.append(f_levels)
                for fi in range(f_levels.size):
                    sub2 = sub[f_labels == fi]
                    d_levels, d_labels = group_values(dist[sub2])
                    focal_child.append(len(dist_arrays))
                    dist_arrays.append(d_levels)
                    groups.extend(pose[sub2[d_labels == di]] for di in range(d_levels.size))
        self.time_levels = SortedSegments(time_arrays)
        self.focal_levels = SortedSegments(focal_arrays)
        self.distance_levels = SortedSegments(dist_arrays)
        self._time_child = np.asarray(time_child, dtype=np.int64)
        self._focal_child = np.asarray(focal_child, dtype=np.int64)
        width = max(len(g) for g in groups)
        self.group_poses = np.zeros((len(groups), width), dtype=np.int64)
        self.group_weights = np.zeros((len(groups), width), dtype=np.float64)
        for e, g in enumerate(groups):
            self.group_poses[e, : len(g)] = g
            self.group_weights[e, : len(g)] = 1.0 / len(g)

    @classmethod
    def from_data(cls, data: ViewSpaceData) -> TupleTable:
        """The tables of a ViewSpaceData (uses its settings.use_sampling_order), focal levels
        keyed on the samples' equivalent focal lengths (their vd:focalLength on the horizontal
        aperture of their camera, ``sample_aperture``; USD's default aperture when that is
        None). Queries to ``blend`` then take equivalent focal lengths too."""
        aperture = data.sample_aperture
        if aperture is not None:
            aperture = np.asarray(aperture, dtype=np.float64)
            want = np.shape(data.sample_focal)
            if aperture.shape != want:
                raise VdError(f"sample_aperture has shape {aperture.shape}, expected {want} "
                              "like sample_focal")
        return cls(
            data.sample_key,
            data.sample_distance,
            equivalent_focal_length(data.sample_focal, aperture),
            data.sample_time,
            data.sample_pose,
            data.num_key_views,
            data.settings.use_sampling_order,
        )

    def blend(
        self,
        keys: np.ndarray,
        distance: np.ndarray,
        focal_length: np.ndarray,
        sampling_time: np.ndarray,
    ) -> TupleBlend:
        """Blend each query's key view samples.

        keys (Q,) key view indices (≥ 0); distance (Q,) projected distance along the key
        direction (view-space units); focal_length (Q,) equivalent focal lengths
        (``equivalent_focal_length``: the focal length itself for a camera with USD's default
        aperture); sampling_time (Q,) (ignored without sampling order). Returns the
        TupleBlend of the Q queries (its ``focals`` are equivalent focal lengths).
        """
        keys = np.asarray(keys, dtype=np.int64).ravel()
        q = keys.size
        x = np.asarray(distance, dtype=np.float64).ravel()
        f = np.asarray(focal_length, dtype=np.float64).ravel()
        if self.use_sampling_order:
            s = np.asarray(sampling_time, dtype=np.float64).ravel()
        else:
            s = np.zeros(q)
        t_idx, w_t = self.time_levels.bracket(keys, s)  # (Q, 2)
        f_idx, w_f = self.focal_levels.bracket(self._time_child[t_idx].ravel(), np.repeat(f, 2))
        d_idx, w_d = self.distance_levels.bracket(
            self._focal_child[f_idx].ravel(), np.repeat(x, 4)
        )
        f_idx, w_f = f_idx.reshape(q, 2, 2), w_f.reshape(q, 2, 2)
        d_idx, w_d = d_idx.reshape(q, 2, 2, 2), w_d.reshape(q, 2, 2, 2)
        w = w_t[:, :, None, None] * w_f[:, :, :, None] * w_d
        poses = self.group_poses[d_idx]  # (Q, 2, 2, 2, G)
        weights = w[..., None] * self.group_weights[d_idx]
        return TupleBlend(
            tau=w_t[:, 1],
            times=self.time_levels.values[t_idx],
            gamma=w_f[:, :, 1],
            focals=self.focal_levels.values[f_idx],
            beta=w_d[:, :, :, 1],
            distances=self.distance_levels.values[d_idx],
            poses=poses.reshape(q, -1),
            weights=weights.reshape(q, -1),
        )
