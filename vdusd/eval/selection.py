"""Metrics on the view space envelope and r-closest key view selection (book §2.2, §3.6.2).

Everything here works on stacks of F camera states at once and on all K key views at once;
positions and directions are in the view space prim's frame.

Metrics (distance between the current view and key view k):

* ``geodesic``: the great-circle angle between the unit view directions, in radians,
  ``atan2(|v × v_k|, v · v_k)`` (accurate near 0 and near π, unlike ``arccos``).
* ``chordal``: ``|v − v_k|`` = 2 sin(θ/2), the straight line between the unit directions
  (≈ geodesic for close views; not Algorithm 4.1's d(q_v, q_v̄) = d sin θ, see ``weights``).
* ``envelope``: for view spaces whose key look-at points differ (book §2.2 case 2, §4.3.3). Each
  viewpoint is placed on the unit view sphere around its own look-at point, the key view's at
  ``l_k − v_k`` and the current one at ``l − v``, and the metric is ``|(l − v) − (l_k − v_k)|``
  in view-space units. The current look-at is taken, per key view, as the point of the camera's
  forward ray nearest to ``l_k``: ``l = C + ((l_k − C)·v) v``. Then
  ``(l − v) − (l_k − v_k) = p_k + v_k − v`` with ``p_k`` the offset of the camera ray from
  ``l_k`` (perpendicular to v), so the metric is zero exactly at every key camera and, for a
  shared look-at point the camera aims at (p_k = 0), it is the chordal metric.

Selections (``BlendSettings.selection``):

* ``radial``: key views with distance ≤ threshold, nearest first, at most r = max_key_views
  (the cap is vdusd's; §3.6.2 takes every key view within the threshold).
* ``kNearest``: the r nearest key views.
* ``barycentric``: Rademacher's view-dependent geometry (§2.2): the convex hull of the unit key
  directions triangulates the view sphere; the current direction's spherical triangle is the
  hull face whose cone (from the origin) contains v, and the weights are the barycentric
  coordinates of the point where the ray along v meets that face. Only hull faces whose plane
  has the origin strictly on its inner side are spherical triangles (their cones never
  overlap); when the key directions do not surround the origin, some directions lie in no such
  cone.

Fallbacks (documented, never NaN, never a division by zero):

* radial: when no key view lies within the threshold, the nearest key view alone (weight 1).
* barycentric: with fewer than 4 key views, coplanar key directions (no 3-D hull), or a
  direction in no spherical triangle (key directions not surrounding the origin), the 3 nearest
  key views by the metric, weighted like ``kNearest`` (eq. 3.14 with cut-off).
* any selection: a key view closer than epsilon in the metric gets weight 1 alone.

Weights of radial and kNearest come from ``vdusd.eval.weights.inverse_distance_weights``
(eq. 3.14 with the continuity cut-off).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from vdusd.eval.data import METRICS, SELECTIONS, BlendSettings
from vdusd.eval.weights import inverse_distance_weights

_CONE_TOL = 1e-12  # barycentric coordinates down to -tol still count as inside a face cone
_FACE_OFFSET_TOL = 1e-9  # hull faces with plane offset >= -tol are not spherical triangles


def unit_vectors(v: np.ndarray) -> np.ndarray:
    """Rows of `v` (..., 3) scaled to unit length (zero rows stay zero)."""
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0.0, n, 1.0)


def _cross_matrix(key_directions: np.ndarray) -> np.ndarray:
    """(3, 3K) matrix M with (a @ M).reshape(K, 3)[k] = a × b_k for every row vector a."""
    b = np.asarray(key_directions, dtype=np.float64).reshape(-1, 3)
    return np.cross(np.eye(3)[:, None, :], b[None, :, :]).reshape(3, -1)


def _geodesic(a: np.ndarray, b: np.ndarray, cross_m: np.ndarray) -> np.ndarray:
    cross = (a @ cross_m).reshape(a.shape[0], b.shape[0], 3)
    return np.arctan2(np.sqrt(np.einsum("fkc,fkc->fk", cross, cross)), a @ b.T)


def geodesic_distance(directions: np.ndarray, key_directions: np.ndarray) -> np.ndarray:
    """Great-circle angle (radians, in [0, π]) between each unit direction (F, 3) and each unit
    key direction (K, 3): (F, K), computed as atan2(|a × b|, a · b)."""
    a = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(key_directions, dtype=np.float64).reshape(-1, 3)
    return _geodesic(a, b, _cross_matrix(b))


def chordal_distance(directions: np.ndarray, key_directions: np.ndarray) -> np.ndarray:
    """|v − v_k| between each unit direction (F, 3) and each unit key direction (K, 3): (F, K)."""
    a = np.asarray(directions, dtype=np.float64)[:, None, :]
    b = np.asarray(key_directions, dtype=np.float64)[None, :, :]
    return np.linalg.norm(a - b, axis=-1)


def envelope_distance(
    centers: np.ndarray,
    directions: np.ndarray,
    key_directions: np.ndarray,
    key_look_ats: np.ndarray,
) -> np.ndarray:
    """Distance on the envelope (view-space units), (F, K):
    |(l − v) − (l_k − v_k)| with the current look-at l = C + ((l_k − C)·v) v, the point of the
    camera's forward ray nearest to key view k's look-at l_k.

    centers (F, 3) camera centres C, directions (F, 3) unit view directions v, key_directions
    (K, 3) unit v_k, key_look_ats (K, 3) l_k.
    """
    c = np.asarray(centers, dtype=np.float64)[:, None, :]
    v = np.asarray(directions, dtype=np.float64)[:, None, :]
    vk = np.asarray(key_directions, dtype=np.float64)[None, :, :]
    lk = np.asarray(key_look_ats, dtype=np.float64)[None, :, :]
    rel = c - lk  # (F, K, 3) camera centre relative to the key look-at
    perp = rel - np.sum(rel * v, axis=-1, keepdims=True) * v  # = l - l_k
    return np.linalg.norm(perp + vk - v, axis=-1)


def metric_distances(
    metric: str,
    centers: np.ndarray,
    directions: np.ndarray,
    key_directions: np.ndarray,
    key_look_ats: np.ndarray,
) -> np.ndarray:
    """(F, K) distances in `metric` ('geodesic', 'chordal' or 'envelope') between F camera
    states (centres (F, 3), unit directions (F, 3)) and K key views."""
    if metric == "geodesic":
        return geodesic_distance(directions, key_directions)
    if metric == "chordal":
        return chordal_distance(directions, key_directions)
    if metric == "envelope":
        return envelope_distance(centers, directions, key_directions, key_look_ats)
    raise ValueError(f"unknown metric {metric!r}, expected one of {METRICS}")


class SphericalTriangulation:
    """Spherical triangulation of unit key directions: the convex hull of the directions
    (scipy.spatial.ConvexHull), built once.

    `faces` (T, 3) holds key view indices of the spherical triangles (hull faces whose plane has
    the origin strictly inside), `valid` says whether a 3-D hull exists at all (False for fewer
    than 4 key views or coplanar directions) and `surrounds_origin` whether the triangles cover
    the whole sphere. A key direction repeated by another key view (same direction, other
    look-at) is a single hull vertex: only one of them appears in triangles; the other is still
    reached by the epsilon rule and by the nearest fallback.
    """

    def __init__(self, key_directions: np.ndarray) -> None:
        dirs = unit_vectors(np.asarray(key_directions, dtype=np.float64).reshape(-1, 3))
        self.faces = np.zeros((0, 3), dtype=np.int64)
        self._inverse = np.zeros((0, 3, 3), dtype=np.float64)
        self.valid = False
        self.surrounds_origin = False
        if dirs.shape[0] < 4:
            return
        try:
            hull = ConvexHull(dirs)
        except (QhullError, ValueError):
            return  # coplanar / degenerate directions: no 3-D hull
        offsets = hull.equations[:, 3]
        proper = offsets < -_FACE_OFFSET_TOL
        faces = hull.simplices[proper].astype(np.int64)
        if faces.shape[0] == 0:
            return
        mats = np.transpose(dirs[faces], (0, 2, 1))  # (T, 3, 3), columns = face vertices
        dets = np.linalg.det(mats)
        ok = np.abs(dets) > 1e-12
        faces, mats = faces[ok], mats[ok]
        if faces.shape[0] == 0:
            return
        self.faces = faces
        self._inverse = np.linalg.inv(mats)
        self.valid = True
        self.surrounds_origin = bool(np.all(offsets < -_FACE_OFFSET_TOL))

    def locate(self, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Containing spherical triangle of each unit direction (F, 3).

        Returns (keys (F, 3) int64, weights (F, 3) float64, found (F,) bool): the triangle's key
        view indices and the barycentric coordinates of the ray/face intersection (≥ 0, sum 1).
        Rows with found False (no triangle contains the direction) hold keys −1, weights 0.
        """
        v = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        f = v.shape[0]
        keys = np.full((f, 3), -1, dtype=np.int64)
        weights = np.zeros((f, 3), dtype=np.float64)
        if not self.valid:
            return keys, weights, np.zeros(f, dtype=bool)
        lam = np.einsum("tij,fj->fti", self._inverse, v)  # (F, T, 3): v = M @ lam
        worst = lam.min(axis=-1)  # (F, T)
        best = np.argmax(worst, axis=1)  # most interior face per row
        rows = np.arange(f)
        found = worst[rows, best] >= -_CONE_TOL
        lam_best = np.clip(lam[rows, best], 0.0, None)
        total = lam_best.sum(axis=-1, keepdims=True)
        found &= total[:, 0] > 0.0
        keys[found] = self.faces[best[found]]
        weights[found] = lam_best[found] / total[found]
        return keys, weights, found


@dataclass(frozen=True)
class Selection:
    """The r-closest key views of F camera states.

    keys:      (F, R) int64 key view indices, nearest first, −1 for unused slots.
    weights:   (F, R) float64 key view weights, ≥ 0, each row summing to 1 (0 in unused slots).
    distances: (F, R) float64 metric distances of the selected key views (inf in unused slots).
    fallback:  (F,) bool, True where a documented fallback was used (nothing within the radial
               threshold; barycentric direction in no triangle or no hull).
    """

    keys: np.ndarray
    weights: np.ndarray
    distances: np.ndarray
    fallback: np.ndarray


def _nearest(
    dist: np.ndarray, r: int, alpha: float, epsilon: float, threshold: float | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Radial (threshold given) or k-nearest selection over (F, K) distances; see module doc.
    Returns keys, weights, distances (each (F, R)) and the fallback flags (F,)."""
    f, k = dist.shape
    width = min(r, k)
    order = np.argsort(dist, axis=1, kind="stable")
    sorted_d = dist[np.arange(f)[:, None], order]
    keys = order[:, :width].astype(np.int64)
    dsel = sorted_d[:, :width]
    beyond = sorted_d[:, width] if k > width else np.full(f, np.inf)
    if threshold is None:
        valid = np.ones((f, width), dtype=bool)
        cutoff = beyond
        fallback = np.zeros(f, dtype=bool)
    else:
        valid = dsel <= threshold
        cutoff = np.minimum(beyond, threshold)
        fallback = ~valid.any(axis=1)
        valid[fallback, 0] = True  # nothing within the threshold: the nearest alone
        cutoff = np.where(fallback, np.inf, cutoff)
    w = inverse_distance_weights(dsel, alpha, epsilon, cutoff, valid)
    if threshold is not None and fallback.any():
        w[fallback] = 0.0
        w[fallback, 0] = 1.0
    keys = np.where(valid, keys, -1)
    dsel = np.where(valid, dsel, np.inf)
    return keys, w, dsel, fallback


class KeySelector:
    """r-closest key view selection of one view space, built once (holds the triangulation).

    key_directions (K, 3) unit key view directions, key_look_ats (K, 3) key look-at points,
    settings the view space's BlendSettings.
    """

    def __init__(
        self, key_directions: np.ndarray, key_look_ats: np.ndarray, settings: BlendSettings
    ) -> None:
        if settings.selection not in SELECTIONS:
            raise ValueError(f"unknown selection {settings.selection!r}, expected {SELECTIONS}")
        if settings.metric not in METRICS:
            raise ValueError(f"unknown metric {settings.metric!r}, expected {METRICS}")
        self.key_directions = unit_vectors(key_directions)
        self.key_look_ats = np.asarray(key_look_ats, dtype=np.float64).reshape(-1, 3)
        self.settings = settings
        self._cross = _cross_matrix(self.key_directions)
        self.triangulation = (
            SphericalTriangulation(self.key_directions)
            if settings.selection == "barycentric"
            else None
        )

    @property
    def width(self) -> int:
        """R: the number of key view slots of a Selection."""
        k = self.key_directions.shape[0]
        if self.settings.selection == "barycentric":
            return min(3, k)
        return min(int(self.settings.max_key_views), k)

    def distances(self, centers: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """(F, K) metric distances from F camera states (centres (F, 3), unit directions (F, 3))
        to every key view."""
        if self.settings.metric == "geodesic":  # hot path: precomputed cross-product matrix
            return _geodesic(directions, self.key_directions, self._cross)
        return metric_distances(
            self.settings.metric, centers, directions, self.key_directions, self.key_look_ats
        )

    def select(self, centers: np.ndarray, directions: np.ndarray) -> Selection:
        """Select and weight the r-closest key views of F camera states (centres (F, 3), unit
        view directions (F, 3), view space frame)."""
        s = self.settings
        centers = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
        directions = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        dist = self.distances(centers, directions)
        alpha, eps = float(s.alpha), float(s.epsilon)
        if s.selection == "radial":
            keys, w, dsel, fb = _nearest(dist, int(s.max_key_views), alpha, eps,
                                         float(s.threshold))
            return Selection(keys, w, dsel, fb)
        if s.selection == "kNearest":
            keys, w, dsel, fb = _nearest(dist, int(s.max_key_views), alpha, eps, None)
            return Selection(keys, w, dsel, fb)
        return self._barycentric(directions, dist, alpha, eps)

    def _barycentric(
        self, directions: np.ndarray, dist: np.ndarray, alpha: float, eps: float
    ) -> Selection:
        assert self.triangulation is not None
        f = dist.shape[0]
        width = self.width
        keys, w, dsel, _ = _nearest(dist, width, alpha, eps, None)  # fallback: 3 nearest
        tri_keys, tri_w, found = self.triangulation.locate(directions)
        if found.any():
            rows = np.nonzero(found)[0]
            col = rows[:, None]
            tk = tri_keys[rows]
            td = dist[col, tk]
            order = np.argsort(td, axis=1, kind="stable")  # nearest first
            local = np.arange(rows.size)[:, None]
            keys[rows] = tk[local, order]
            w[rows] = tri_w[rows][local, order]
            dsel[rows] = td[local, order]
        # Within epsilon of a key view: that key view alone (exact key pose).
        nearest = np.argmin(dist, axis=1)
        near_d = dist[np.arange(f), nearest]
        exact = near_d < eps
        if exact.any():
            keys[exact] = -1
            keys[exact, 0] = nearest[exact]
            w[exact] = 0.0
            w[exact, 0] = 1.0
            dsel[exact] = np.inf
            dsel[exact, 0] = near_d[exact]
        return Selection(keys, w, dsel, ~found & ~exact)
