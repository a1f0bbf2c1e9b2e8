"""Blending weights of the selected key views: equation 3.14 of the book (§3.6.2).

    w_k = (1 / d_k)^alpha,   normalised so that sum_k w_k = 1,

where d_k is the distance between the current view and the selected key view k *in the
selection metric* (vdusd uses the same distance for selecting and for weighting: radians for
'geodesic', view-space units for 'chordal' and 'envelope').

Relation to Algorithm 4.1 (line 9), which weights with d(q_v, q_v̄): none of vdusd's metrics is
that distance. In the book q_v = d·v is the current viewpoint and q_v̄ the point eq. 2.2 locates
on the key direction, the projection (d v·v̄) v̄ of q_v, so d(q_v, q_v̄) = d·sin θ (θ the angle
between v and v̄): the distance from the viewpoint to the key view's axis; the common factor d
cancels in the normalisation. sin θ is not proportional to 'chordal' (|v − v̄| = 2 sin(θ/2)) nor
to 'geodesic' (θ); the three agree to first order for close views, and sin θ is 0 again for the
opposite view (θ = π), so vdusd weights with §3.6.2's distance on the envelope instead.

Rules (all vectorised over a leading batch axis, no Python loop per frame):

* Exact key views: when a selected key view lies closer than ``epsilon`` it gets weight 1 and all
  others 0, so its key pose is reproduced exactly (book §3.6.2). With several, the nearest wins.
* Cut-off: the selection keeps only the r closest key views (and, radially, only those within
  the threshold). Plain eq. 3.14 then jumps whenever a key view enters or leaves the selected set,
  because it enters with the non-zero weight (1/d)^alpha. vdusd subtracts the weight a key view
  has where it leaves the set (a term of vdusd's own, not the book's):

      w_k = (1 / d_k)^alpha − (1 / d_c)^alpha,   d_c = the cut-off distance,

  d_c being the threshold (radial) or the distance of the nearest key view *not* selected,
  whichever is smaller. Weights are then zero exactly at the edge of the selection and the
  blended pose is continuous along any camera path. When nothing is cut off (every key view is
  selected, d_c = ∞) this is eq. 3.14 unchanged. It is not Franke & Nielson's modified Shepard
  weight (1/d − 1/R)², which also has zero slope at the radius R; this one keeps eq. 3.14's
  exponent and reaches 0 at d_c with a non-zero slope (continuous, not smooth, there).
* Degenerate rows: if every selected key view lies exactly at the cut-off (all raw weights 0),
  the nearest alone gets weight 1. Weights are never NaN and never divide by zero.
"""

from __future__ import annotations

import numpy as np


def inverse_distance_weights(
    distances: np.ndarray,
    alpha: float,
    epsilon: float,
    cutoff: np.ndarray | float = np.inf,
    valid: np.ndarray | None = None,
) -> np.ndarray:
    """Normalised eq. 3.14 weights for each row of `distances`.

    distances: (..., r) float, metric distances of the selected key views (>= 0).
    alpha:     exponent (>= 1 in the book; any value > 0 works).
    epsilon:   within this distance a key view gets weight 1, all others in its row 0.
    cutoff:    (...,) or scalar, the distance d_c at which a key view leaves the selection
               (np.inf: nothing cut off, plain eq. 3.14).
    valid:     (..., r) bool, which entries are real selections (padding is False); default all.

    Returns (..., r) float64 weights, >= 0, each row summing to 1 (rows without any valid entry
    are all zero).
    """
    d = np.asarray(distances, dtype=np.float64)
    if d.ndim == 1:
        return inverse_distance_weights(
            d[None, :], alpha, epsilon, np.asarray(cutoff, dtype=np.float64).reshape(1),
            None if valid is None else np.asarray(valid, dtype=bool)[None, :],
        )[0]
    lead = d.shape[:-1]
    d = d.reshape(-1, d.shape[-1])
    rows = np.arange(d.shape[0])
    masked = d if valid is None else np.where(np.asarray(valid, dtype=bool).reshape(d.shape),
                                              d, np.inf)
    cut = np.broadcast_to(np.asarray(cutoff, dtype=np.float64), lead).reshape(-1, 1)
    eps = max(float(epsilon), 0.0)

    nearest = np.argmin(masked, axis=-1)  # nearest valid entry per row
    nearest_d = masked[rows, nearest]
    has_valid = nearest_d < np.inf
    # d == 0 can only pass the epsilon test when epsilon == 0: it is exact too, never 1/0.
    exact = has_valid & ((nearest_d < eps) | (nearest_d <= 0.0))

    # Scale by the nearest distance s (the common factor s^alpha cancels in the normalisation):
    # (s/d)^alpha - (s/d_c)^alpha lies in [0, 1], so nothing overflows for any alpha.
    a = float(alpha)
    scale = np.where(exact | ~has_valid, 1.0, nearest_d)[:, None]
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        raw = (scale / masked) ** a - (scale / cut) ** a
    raw = np.where(raw > 0.0, raw, 0.0)  # also removes NaN of the exact rows
    total = raw.sum(axis=-1)
    ok = (total > 0.0) & ~exact
    w = raw / np.where(ok, total, 1.0)[:, None]
    one_hot = ~ok & has_valid
    if not ok.all():
        w[~ok] = 0.0
        w[one_hot, nearest[one_hot]] = 1.0
    return w.reshape(*lead, d.shape[-1])
