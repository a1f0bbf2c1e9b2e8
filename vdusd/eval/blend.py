"""Evaluate one camera state of a view space: selected key views, weights, blended points.

Book §2.2–2.4, §3.6.2 and Algorithm 4.1. The current state is given in the view space prim's
frame: camera centre C (3,), view direction v (3,) (the camera's forward axis, −Z of a USD
camera; normalised here), equivalent focal length f (on USD's default 20.955 mm film back:
``CameraSamples.equivalent_focals``, see vdusd.eval.tuples) and, for view spaces using
sampling order, the sampling time s.

* Current distance and look-at (reported in `Evaluation`): d = |reference_look_at − C| and
  l = C + d·v; for a camera aimed at the reference look-at, l is that point exactly. d = 0 is a
  VdError ("camera at the look-at point").
* Selection and key view weights: `vdusd.eval.selection` (metrics, radial / kNearest /
  barycentric, fallbacks) and `vdusd.eval.weights` (eq. 3.14).
* Projected distance per selected key view k (Algorithm 4.1 line 6, q_v · v̄):
  x_k = d_k (v · v_k) with d_k = (l_k − C) · v, the depth of the key view's look-at l_k along
  the camera axis. For a shared look-at the camera aims at, d_k = d and x_k = d (v · v_k) as in
  the book; in general it reproduces a key camera C = l_k − d_s v_k exactly (x_k = d_s).
* Within-key-view blend over distance, focal length and sampling time: `vdusd.eval.tuples`.
* Pose: m = Σ_k w_k Σ_j β_kj m_j (eq. 2.3–2.4) as a dense (P,) weight vector over all poses,
  then one float32 contraction over the poses with non-zero weight.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from vdusd.errors import VdError
from vdusd.eval.data import ViewSpaceData
from vdusd.eval.selection import KeySelector, Selection
from vdusd.eval.tuples import TupleBlend, TupleTable
from vdusd.schema.rules import check_blend_settings

try:  # BLAS axpy accumulates in place: no gathered (n, N, 3) copy, no temporaries
    from scipy.linalg.blas import saxpy as _saxpy
except ImportError:  # pragma: no cover - scipy is a dependency
    _saxpy = None


@dataclass(frozen=True)
class KeyViewBlend:
    """How one selected key view contributes.

    key: key view index; name: its prim name ('' if unknown); weight: key view weight w_k;
    metric_distance: distance in the selection metric; projected_distance: x_k (view-space
    units); tau, times (2,): sampling-time parameter and bracketing times; gamma (2,), focals
    (2, 2): focal parameter and bracketing focal lengths per time level; beta (2, 2), distances
    (2, 2, 2): distance parameter and bracketing sample distances per (time, focal) level;
    poses, pose_weights: the key view's own pose blend (weights sum to 1, zeros dropped).
    """

    key: int
    name: str
    weight: float
    metric_distance: float
    projected_distance: float
    tau: float
    times: np.ndarray
    gamma: np.ndarray
    focals: np.ndarray
    beta: np.ndarray
    distances: np.ndarray
    poses: np.ndarray
    pose_weights: np.ndarray


@dataclass(frozen=True)
class Evaluation:
    """The result of evaluating one camera state.

    center, direction (unit), focal_length, sampling_time: the state as evaluated; distance:
    d = |reference_look_at − C|; look_at: l = C + d v; keys (r,): selected key views, nearest
    first; key_weights (r,): their weights (sum 1); fallback: a documented selection fallback
    was used; pose_weights (P,) float64: combined weight of every pose (≥ 0, sum 1); points
    (N, 3) float32: the blended pose (None from `Evaluator.weights_only`); key_blends: per
    selected key view details (KeyViewBlend, built on first access).
    """

    center: np.ndarray
    direction: np.ndarray
    focal_length: float
    sampling_time: float
    distance: float
    look_at: np.ndarray
    keys: np.ndarray
    key_weights: np.ndarray
    fallback: bool
    pose_weights: np.ndarray
    points: np.ndarray | None
    _metric_distances: np.ndarray = field(repr=False)
    _projected: np.ndarray = field(repr=False)
    _tuples: TupleBlend = field(repr=False)
    _key_names: tuple[str, ...] = field(repr=False)

    @cached_property
    def key_blends(self) -> tuple[KeyViewBlend, ...]:
        """How each selected key view contributes (same order as `keys`)."""
        tb = self._tuples
        p = self.pose_weights.shape[0]
        out = []
        for q, k in enumerate(self.keys.tolist()):
            pw = np.bincount(tb.poses[q], weights=tb.weights[q], minlength=p)
            nzp = np.flatnonzero(pw)
            out.append(KeyViewBlend(
                key=k,
                name=self._key_names[k] if k < len(self._key_names) else "",
                weight=float(self.key_weights[q]),
                metric_distance=float(self._metric_distances[q]),
                projected_distance=float(self._projected[q]),
                tau=float(tb.tau[q]),
                times=tb.times[q],
                gamma=tb.gamma[q],
                focals=tb.focals[q],
                beta=tb.beta[q],
                distances=tb.distances[q],
                poses=nzp,
                pose_weights=pw[nzp],
            ))
        return tuple(out)


@dataclass(frozen=True)
class ManyWeights:
    """Weights of F camera states: pose_weights (F, P) (rows sum to 1), key_weights (F, K) the
    weight of every key view per frame (rows sum to 1; 0 for unselected key views), fallback
    (F,) whether a documented selection fallback was used."""

    pose_weights: np.ndarray
    key_weights: np.ndarray
    fallback: np.ndarray


def _as_rows(a: object, what: str, frames: int | None = None) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 1 and arr.shape == (3,):
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3 or (frames is not None and arr.shape[0] != frames):
        want = f"({frames}, 3)" if frames is not None else "(3,) or (F, 3)"
        raise VdError(f"{what} has shape {np.shape(a)}, expected {want}")
    return arr


def _as_scalars(a: object, what: str, frames: int) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(frames, float(arr))
    if arr.shape != (frames,):
        raise VdError(f"{what} has shape {np.shape(a)}, expected ({frames},)")
    return arr


def _first_bad(mask: np.ndarray) -> int:
    return int(np.argmax(mask))


class Evaluator:
    """Evaluates a view space for camera states; built once per ViewSpaceData (validates it,
    precomputes the tuple tables and, for barycentric selection, the triangulation).

    Raises VdError for an inconsistent ViewSpaceData (naming the key view when known).
    """

    def __init__(self, data: ViewSpaceData) -> None:
        self.data = data
        s = data.settings
        self._check(data)
        self.key_directions = np.asarray(data.directions, dtype=np.float64)
        self.key_directions = self.key_directions / np.linalg.norm(
            self.key_directions, axis=1, keepdims=True
        )
        self.key_look_ats = np.asarray(data.look_ats, dtype=np.float64).reshape(-1, 3)
        self.reference_look_at = np.asarray(data.reference_look_at, dtype=np.float64).reshape(3)
        # |C - reference look-at| at or below this counts as "camera at the look-at point".
        self._zero_distance = 1e-12 * max(1.0, float(np.abs(self.reference_look_at).max()))
        self.selector = KeySelector(self.key_directions, self.key_look_ats, s)
        self.tuples = TupleTable.from_data(data)
        self.poses = np.ascontiguousarray(data.poses, dtype=np.float32)
        self.num_poses = int(self.poses.shape[0])
        self.num_points = int(self.poses.shape[1])
        self._flat = self.poses.reshape(self.num_poses, -1)

    # ------------------------------------------------------------------ validation

    def _key_label(self, k: int) -> str:
        names = self.data.key_names
        return f"key view {names[k]!r}" if k < len(names) else f"key view {k}"

    def _check(self, data: ViewSpaceData) -> None:
        check_blend_settings(data.settings)  # the one rule set (vdusd.schema.rules)
        dirs = np.asarray(data.directions, dtype=np.float64)
        k = dirs.shape[0] if dirs.ndim == 2 else 0
        if dirs.ndim != 2 or dirs.shape[1] != 3 or k == 0:
            raise VdError(f"view space key directions have shape {dirs.shape}, expected (K>=1, 3)")
        norms = np.linalg.norm(dirs, axis=1)
        bad = ~np.isfinite(norms) | (norms < 1e-12)
        if bad.any():
            i = _first_bad(bad)
            raise VdError(f"{self._key_label(i)}: vd:direction {dirs[i].tolist()} is not a "
                          "non-zero finite vector")
        look = np.asarray(data.look_ats, dtype=np.float64)
        if look.shape != (k, 3) or not np.all(np.isfinite(look)):
            raise VdError(f"key look-at points have shape {look.shape}, expected ({k}, 3) finite")
        ref = np.asarray(data.reference_look_at, dtype=np.float64)
        if ref.size != 3 or not np.all(np.isfinite(ref)):
            raise VdError(f"reference look-at {ref.tolist()} is not a finite 3-vector")
        poses = np.asarray(data.poses)
        if poses.ndim != 3 or poses.shape[2] != 3 or poses.shape[0] == 0:
            raise VdError(f"poses have shape {poses.shape}, expected (P>=1, N, 3)")
        p = poses.shape[0]
        arrays = {
            "sample_key": np.asarray(data.sample_key),
            "sample_distance": np.asarray(data.sample_distance, dtype=np.float64),
            "sample_focal": np.asarray(data.sample_focal, dtype=np.float64),
            "sample_time": np.asarray(data.sample_time, dtype=np.float64),
            "sample_pose": np.asarray(data.sample_pose),
        }
        n_s = arrays["sample_key"].shape
        for name, arr in arrays.items():
            if arr.ndim != 1 or arr.shape != n_s:
                raise VdError(f"{name} has shape {arr.shape}, expected {n_s} like sample_key")
        key = arrays["sample_key"].astype(np.int64)
        if np.any((key < 0) | (key >= k)):
            raise VdError(f"sample_key holds {key.min()}..{key.max()}, expected 0..{k - 1}")
        counts = np.bincount(key, minlength=k)
        if np.any(counts == 0):
            i = _first_bad(counts == 0)
            raise VdError(f"{self._key_label(i)} has no pose samples (VdPoseSample children)")
        checks = (
            ("sample_distance", "vd:distance", lambda a: np.isfinite(a) & (a > 0.0), "> 0"),
            ("sample_focal", "vd:focalLength", lambda a: np.isfinite(a) & (a > 0.0), "> 0"),
            ("sample_time", "vd:samplingTime", np.isfinite, "finite"),
        )
        for name, attr, ok, want in checks:
            bad = ~ok(arrays[name])
            if bad.any():
                j = _first_bad(bad)
                raise VdError(f"{self._key_label(int(key[j]))}: sample {j} {attr} is "
                              f"{arrays[name][j]}, expected {want}")
        pose = arrays["sample_pose"].astype(np.int64)
        if np.any((pose < 0) | (pose >= p)):
            j = _first_bad((pose < 0) | (pose >= p))
            raise VdError(f"{self._key_label(int(key[j]))}: sample {j} pose index {pose[j]} "
                          f"is outside 0..{p - 1}")

    # ------------------------------------------------------------------ evaluation

    def _state(
        self, centers: object, directions: object, focals: object, times: object
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Validated (F, 3) centres, (F, 3) unit directions, (F,) focal lengths, (F,) sampling
        times and (F,) current distances d = |reference_look_at − C|."""
        c = _as_rows(centers, "camera centre")
        f = c.shape[0]
        v = _as_rows(directions, "view direction", f)
        fl = _as_scalars(focals, "focal length", f)
        t = _as_scalars(times, "sampling time", f)
        n = np.sqrt(np.einsum("fc,fc->f", v, v))
        delta = self.reference_look_at - c
        d = np.sqrt(np.einsum("fc,fc->f", delta, delta))
        scale = self._zero_distance
        if not (np.isfinite(c).all() and (n > 1e-12).all() and np.isfinite(n).all()
                and (fl > 0.0).all() and np.isfinite(fl).all() and np.isfinite(t).all()
                and (d > scale).all()):
            self._raise_bad_state(c, n, fl, t, d, v)
        return c, v / n[:, None], fl, t, d

    def _raise_bad_state(
        self, c: np.ndarray, n: np.ndarray, fl: np.ndarray, t: np.ndarray, d: np.ndarray,
        v: np.ndarray,
    ) -> None:
        bad = ~np.all(np.isfinite(c), axis=1)
        if bad.any():
            i = _first_bad(bad)
            raise VdError(f"frame {i}: camera centre {c[i].tolist()} is not finite")
        bad = ~np.isfinite(n) | (n <= 1e-12)
        if bad.any():
            i = _first_bad(bad)
            raise VdError(f"frame {i}: view direction {v[i].tolist()} is not a non-zero vector")
        bad = ~np.isfinite(fl) | (fl <= 0.0)
        if bad.any():
            i = _first_bad(bad)
            raise VdError(f"frame {i}: focal length {fl[i]} is not > 0")
        bad = ~np.isfinite(t)
        if bad.any():
            i = _first_bad(bad)
            raise VdError(f"frame {i}: sampling time {t[i]} is not finite")
        i = _first_bad(~(d > self._zero_distance))
        raise VdError(f"frame {i}: camera at the look-at point {self.reference_look_at.tolist()} "
                      f"(distance {d[i]:g}): no view direction to the character")

    def _weights(
        self, c: np.ndarray, v: np.ndarray, fl: np.ndarray, t: np.ndarray
    ) -> tuple[Selection, np.ndarray, TupleBlend, np.ndarray, np.ndarray]:
        """Selection, projected distances (F, R), tuple blends of the used slots, the (F, R)
        mask of used slots and the dense (F, P) pose weights."""
        sel = self.selector.select(c, v)
        f = sel.keys.shape[0]
        used = sel.keys >= 0
        kk = np.where(used, sel.keys, 0)
        lk = self.key_look_ats[kk]  # (F, R, 3)
        vk = self.key_directions[kk]
        depth = np.einsum("frc,fc->fr", lk - c[:, None, :], v)  # d_k = (l_k - C) . v
        x = depth * np.einsum("frc,fc->fr", vk, v)  # x_k = d_k (v . v_k)
        fi, ri = np.nonzero(used)
        tb = self.tuples.blend(kk[fi, ri], x[fi, ri], fl[fi], t[fi])
        w = tb.weights * sel.weights[fi, ri][:, None]
        flat_index = fi[:, None] * self.num_poses + tb.poses
        dense = np.bincount(flat_index.ravel(), weights=w.ravel(),
                            minlength=f * self.num_poses).reshape(f, self.num_poses)
        return sel, x, tb, used, dense

    def blend(self, pose_weights: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Blended points (N, 3) float32 = Σ_p w_p poses[p] over the poses with non-zero weight
        (one float32 accumulation pass per such pose). `out` (N, 3) float32 may be given."""
        w = np.asarray(pose_weights, dtype=np.float64).ravel()
        if w.shape != (self.num_poses,):
            raise VdError(f"pose weights have shape {w.shape}, expected ({self.num_poses},)")
        nz = np.flatnonzero(w)
        if out is None:
            out = np.empty((self.num_points, 3), dtype=np.float32)
        elif (out.shape != (self.num_points, 3) or out.dtype != np.float32
              or not out.flags.c_contiguous):
            raise VdError(f"blend output has shape {out.shape} {out.dtype}, expected a "
                          f"C-contiguous ({self.num_points}, 3) float32 array")
        flat_out = out.reshape(-1)
        if nz.size == 0:
            flat_out[:] = 0.0
            return out
        np.multiply(self._flat[nz[0]], np.float32(w[nz[0]]), out=flat_out)
        if _saxpy is not None:
            for i in nz[1:]:
                res = _saxpy(self._flat[i], flat_out, a=float(w[i]))
                if res is not flat_out:  # f2py copied instead of updating in place
                    flat_out[:] = res
        elif nz.size > 1:
            flat_out += np.tensordot(w[nz[1:]].astype(np.float32), self._flat[nz[1:]], 1)
        return out

    def _evaluate(
        self, center: object, direction: object, focal_length: float, sampling_time: float,
        with_points: bool, out: np.ndarray | None = None,
    ) -> Evaluation:
        c, v, fl, t, d = self._state(center, direction, focal_length, sampling_time)
        if c.shape[0] != 1:
            raise VdError(f"camera centre has shape {np.shape(center)}, expected (3,)")
        sel, x, tb, used, dense = self._weights(c, v, fl, t)
        pose_w = dense[0]
        slots = used[0]
        return Evaluation(
            center=c[0],
            direction=v[0],
            focal_length=float(fl[0]),
            sampling_time=float(t[0]),
            distance=float(d[0]),
            look_at=c[0] + d[0] * v[0],
            keys=sel.keys[0, slots],
            key_weights=sel.weights[0, slots],
            fallback=bool(sel.fallback[0]),
            pose_weights=pose_w,
            points=self.blend(pose_w, out) if with_points else None,
            _metric_distances=sel.distances[0, slots],
            _projected=x[0, slots],
            _tuples=tb,
            _key_names=tuple(self.data.key_names),
        )

    def evaluate(
        self, center: object, direction: object, focal_length: float,
        sampling_time: float = 0.0, *, out: np.ndarray | None = None,
    ) -> Evaluation:
        """Evaluate one camera state (view space frame): centre C (3,), view direction v (3,)
        (camera forward axis, any non-zero length), equivalent focal length f (> 0; the focal
        length for a camera with USD's default aperture) and sampling time.
        Returns the Evaluation including the blended points (N, 3) float32, written into
        `out` when given (saves allocating 12 bytes per point per call)."""
        return self._evaluate(center, direction, focal_length, sampling_time, True, out)

    def weights_only(
        self, center: object, direction: object, focal_length: float,
        sampling_time: float = 0.0,
    ) -> Evaluation:
        """Like `evaluate` but without blending the points (Evaluation.points is None)."""
        return self._evaluate(center, direction, focal_length, sampling_time, False)

    def weights_many(
        self, centers: object, directions: object, focals: object, times: object = 0.0
    ) -> ManyWeights:
        """Pose and key view weights of F camera states at once: centres (F, 3), view
        directions (F, 3), focal lengths (F,) or scalar, sampling times (F,) or scalar (view
        space frame). A frame with the camera at the look-at point raises VdError naming the
        frame index."""
        c, v, fl, t, _ = self._state(centers, directions, focals, times)
        sel, _, _, used, dense = self._weights(c, v, fl, t)
        f = c.shape[0]
        key_w = np.zeros((f, self.selector.key_directions.shape[0]))
        fi, ri = np.nonzero(used)
        np.add.at(key_w, (fi, sel.keys[fi, ri]), sel.weights[fi, ri])
        return ManyWeights(pose_weights=dense, key_weights=key_w, fallback=sel.fallback)

    def evaluate_many(
        self, centers: object, directions: object, focals: object, times: object = 0.0
    ) -> np.ndarray:
        """Pose weights of F camera states at once (arguments as `weights_many`). Returns the
        (F, P) float64 weight matrix (rows ≥ 0, summing to 1); `blend(W[i])` gives frame i's
        points."""
        c, v, fl, t, _ = self._state(centers, directions, focals, times)
        return self._weights(c, v, fl, t)[4]

    def blend_many(self, pose_weights: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Blended points of several frames at once: (F, P) weights -> (F, N, 3) float32, as one
        float32 matrix product (F, P) @ (P, 3N). Reading every pose once per call instead of once
        per frame makes this several times faster than per-frame `blend` for F of 16-64; weights
        of exactly 1 and 0 reproduce a key pose bit for bit. `out` (F, N, 3) float32 may be
        given."""
        w = np.asarray(pose_weights, dtype=np.float32)
        if w.ndim != 2 or w.shape[1] != self.num_poses:
            raise VdError(f"pose weights have shape {w.shape}, expected (F, {self.num_poses})")
        if out is None:
            out = np.empty((w.shape[0], self.num_points, 3), dtype=np.float32)
        used = np.flatnonzero(w.any(axis=0))  # poses some frame of the chunk uses
        if used.size * 4 < 3 * self.num_poses:  # gathering pays when a quarter is unused
            np.matmul(np.ascontiguousarray(w[:, used]), self._flat[used],
                      out=out.reshape(w.shape[0], -1))
        else:
            np.matmul(w, self._flat, out=out.reshape(w.shape[0], -1))
        return out
