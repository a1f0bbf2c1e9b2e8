"""A Kalman filter for one B-spline contour (Blake & Isard ch. 9-10; book eq. 4.1-4.3).

State (eq. 4.1): ``x_n = (Q_{n-1} - Q̄, Q_n - Q̄)`` in a contour's shape space
(:mod:`vdusd.authoring.video.contours`), Q̄ = 0 being the template drawn on the first frame.

Dynamics (eq. 4.2), second-order auto-regressive: ``x_{n+1} = A x_n + (0, w_n)`` with
``A = [[0, I], [A0, A1]]``, ``A1 = (1 + β) G`` and ``A0 = -β G`` with ``G = I - α (I - T)``, T the
projector on the Euclidean-similarity modes: each frame keeps the fraction β of the last frame's
velocity and pulls the shape's *deformation* beyond a similarity of the template (not its
position, orientation or size) back by the fraction α (``template_bias``; α > 0 biases a rigid
part toward its template shape, α = 0 leaves an agile one free; no effect in the similarity
space, already rigid). ``w_n`` ~ N(0, Σw), Σw diagonal with each shape mode moving the control
point it moves most by ``process_noise_px`` px RMS per frame.

Measurements: on the predicted curve, at M samples r̂_i with unit normals n_i, the strongest
intensity edge of the expected polarity is searched along the normal within a validation gate
of ``gate_sigmas`` standard deviations of the predicted normal position (capped at
``search_px``); its signed offset ν_i is the innovation. The measurement model is
``ν_i = h_iᵀ (Q - Q̂) + e_i``, ``h_iᵀ = n_iᵀ [B_i, 0; 0, B_i] W``, e_i ~ N(0, σ²).

Assimilation (eq. 4.3) in information form, as Blake & Isard: the M normal measurements give
the information matrix ``S = Σ h_i h_iᵀ / σ²`` and vector ``z = Σ h_i ν_i / σ²`` on the current
block, and ``P⁺ = (I + P⁻ J)⁻¹ P⁻`` with ``J = [[0, 0], [0, S]]`` (no inverse of P⁻ needed),
``x⁺ = x⁻ + P⁺ (0, z)``: the Kalman gain applied to the normal innovations. The search is
repeated ``iterations`` times from the updated curve (an iterated update around the same
prior: normals re-linearised, the same gate).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from vdusd.authoring.video.contours import ShapeSpace, SplineContour
from vdusd.authoring.video.video_io import cv_pixels


@dataclass(frozen=True)
class Dynamics:
    """Per-contour dynamics and noise settings (pixels, per frame)."""

    velocity: float = 0.8
    """β in [0, 1]: the fraction of the last frame's velocity kept (0: a random walk)."""
    template_bias: float = 0.0
    """α in [0, 1): the fraction of the deviation from the template removed each frame."""
    process_noise_px: float = 2.0
    """RMS random displacement per frame of each shape mode (px, at the point it moves most)."""
    init_noise_px: float = 2.0
    """RMS uncertainty of the drawn (or corrected) contour, per mode (px)."""


@dataclass(frozen=True)
class Measurement:
    """Per-contour edge-search settings."""

    noise_px: float = 1.0
    """σ, the standard deviation of one normal edge measurement (px)."""
    search_px: float = 12.0
    """The longest search along a normal, each side (px)."""
    min_search_px: float = 3.0
    """The shortest search along a normal, each side (px)."""
    gate_sigmas: float = 3.0
    """The validation gate in standard deviations of the predicted normal position."""
    min_contrast: float = 6.0
    """The weakest edge accepted: intensity gradient along the normal (gray levels / px on a
    0..255 scale)."""
    step_px: float = 0.5
    """Spacing of the intensity samples along a normal (px)."""
    iterations: int = 2
    """Edge searches per frame (each from the last update)."""
    appearance_gray: float = 30.0
    """Closed contours: the tolerance (gray levels, a Gaussian's σ) of the intensity just inside
    an edge against the one learned on the first frame (0: no appearance check). It keeps the
    search on the part's own edge when clutter of the same polarity is near."""
    inside_px: float = 2.0
    """How far inside the edge that intensity is read (px)."""


@dataclass
class EdgeSearch:
    """Edges found along the normals: `offset` (M,) px along the normal from the searched
    point (NaN where none passed the gate and the contrast), `sign` (M,) the edge's polarity
    (+1: brighter along the normal)."""

    offset: np.ndarray
    sign: np.ndarray
    inside: np.ndarray | None = None
    """(M,) the intensity `inside_px` inside the edge (NaN where none; None without inward)."""

    @property
    def found(self) -> np.ndarray:
        """(M,) bool: an edge was found."""
        return np.isfinite(self.offset)


def search_edges(image: np.ndarray, points: np.ndarray, normals: np.ndarray,
                 half_length: np.ndarray, meas: Measurement,
                 polarity: np.ndarray | None = None, *, inward: float = 0.0,
                 appearance: np.ndarray | None = None) -> EdgeSearch:
    """The strongest edge along each normal (vectorised over samples and offsets).

    `image` is a float32 gray image (smoothed); `points` (M, 2) in vdusd pixels (top-left pixel
    centre at (0.5, 0.5)) and `normals` (M, 2);
    `half_length` (M,) px the gate each side. With `polarity` (M,) in {-1, 0, +1}, only edges
    whose intensity rises (+1) or falls (-1) along the normal count (0: either). Among the
    edges inside the gate the one with the largest gradient, down-weighted by a Gaussian of its
    distance to the predicted point (σ = the gate), wins; its position is refined to sub-pixel
    by a parabola through the gradient's three samples around the peak. With `inward` (+1 / -1:
    the inside of the part lies along +normal / -normal) the intensity `inside_px` inside each
    candidate is read, and with `appearance` (M,) (first-frame inside intensities; NaN: none)
    candidates are down-weighted by a Gaussian of their difference (σ = appearance_gray)."""
    step = float(meas.step_px)
    reach = float(np.max(half_length)) if half_length.size else 0.0
    k = int(np.ceil(reach / step)) + 1
    t = np.arange(-k, k + 1, dtype=np.float64) * step  # (T,)
    # the samples in OpenCV's pixels (top-left pixel centre at 0, 0) for cv2.remap
    xs = cv_pixels(points[:, 0:1] + normals[:, 0:1] * t[None, :]).astype(np.float32)
    ys = cv_pixels(points[:, 1:2] + normals[:, 1:2] * t[None, :]).astype(np.float32)
    vals = cv2.remap(image, xs, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=float("nan")).astype(np.float64)
    grad = (vals[:, 2:] - vals[:, :-2]) / (2.0 * step)  # at t[1:-1]
    tc = t[1:-1]
    sign = np.sign(grad)
    strength = np.abs(grad) if polarity is None else grad * np.where(
        polarity[:, None] == 0, sign, polarity[:, None])
    inside = np.abs(tc)[None, :] <= half_length[:, None]
    ok = inside & np.isfinite(strength) & (strength >= meas.min_contrast)
    # a local maximum of the gradient magnitude along the normal (an edge, not its flank)
    mag = np.nan_to_num(np.abs(grad), nan=-1.0)
    peak = np.zeros_like(ok)
    peak[:, 1:-1] = (mag[:, 1:-1] >= mag[:, :-2]) & (mag[:, 1:-1] >= mag[:, 2:])
    ok &= peak
    weight = np.exp(-0.5 * (tc[None, :] / np.maximum(half_length[:, None], 1e-6)) ** 2)
    inner = None
    if inward:
        shift = round(inward * meas.inside_px / step)
        cols = np.clip(np.arange(tc.size) + 1 + shift, 0, t.size - 1)
        inner = vals[:, cols]  # (M, T-2): the intensity inside each candidate
        if appearance is not None and meas.appearance_gray > 0:
            diff = np.nan_to_num(inner - appearance[:, None], nan=0.0)
            weight = weight * np.exp(-0.5 * (diff / meas.appearance_gray) ** 2)
    score = np.where(ok, np.nan_to_num(strength) * weight, -np.inf)
    best = np.argmax(score, axis=1)
    rows = np.arange(points.shape[0])
    found = np.isfinite(score[rows, best])
    lo = np.clip(best - 1, 0, tc.size - 1)
    hi = np.clip(best + 1, 0, tc.size - 1)
    g0, gm, gp = mag[rows, best], mag[rows, lo], mag[rows, hi]
    denom = gm - 2.0 * g0 + gp
    delta = np.divide(0.5 * (gm - gp), denom, out=np.zeros_like(g0),
                      where=(np.abs(denom) > 1e-12) & (lo != best) & (hi != best))
    delta = np.clip(delta, -0.5, 0.5)
    offset = np.where(found, tc[best] + delta * step, np.nan)
    inside = None if inner is None else np.where(found, inner[rows, best], np.nan)
    return EdgeSearch(offset, np.where(found, sign[rows, best], 0.0), inside)


def information_update(x: np.ndarray, P: np.ndarray, H: np.ndarray, nu: np.ndarray,
                       sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """The Kalman update (eq. 4.3) of the state x (2d,) = (Q_{n-1}, Q_n), covariance P, by the
    scalar normal measurements ``nu = H (Q_n - Q̂_n) + e`` (H (M, d) on the current block,
    e ~ N(0, sigma² I), pixels), in information form: ``S = Hᵀ H / σ²``, ``z = Hᵀ ν / σ²``,
    ``P⁺ = (I + P J)⁻¹ P`` with ``J = [[0, 0], [0, S]]`` and ``x⁺ = x + P⁺ (0, z)``, equal to
    ``K = P Cᵀ (C P Cᵀ + σ² I)⁻¹`` with ``C = (0, H)`` but costing d x d work, not M x M."""
    d = H.shape[1]
    inv_var = 1.0 / float(sigma) ** 2
    J = np.zeros_like(P)
    J[d:, d:] = inv_var * (H.T @ H)
    z = inv_var * (H.T @ nu)
    P_post = np.linalg.solve(np.eye(P.shape[0]) + P @ J, P)
    P_post = 0.5 * (P_post + P_post.T)
    return x + P_post[:, d:] @ z, P_post


@dataclass
class ContourState:
    """The filter's state: mean x (2d,) = (Q_{n-1}, Q_n) and covariance P (2d, 2d)."""

    x: np.ndarray
    P: np.ndarray


@dataclass
class FrameFit:
    """One contour on one frame: control points (N, 2) px, the RMS normal residual (px) of the
    accepted edges to the updated curve, and the fraction of samples that found an edge."""

    control_points: np.ndarray
    residual_px: float
    found_fraction: float


@dataclass
class ContourFilter:
    """The Kalman active-contour tracker of one contour (module docstring)."""

    space: ShapeSpace
    curve: SplineContour
    dynamics: Dynamics = field(default_factory=Dynamics)
    measurement: Measurement = field(default_factory=Measurement)
    polarity: np.ndarray | None = None
    appearance: np.ndarray | None = None
    state: ContourState | None = None

    def __post_init__(self) -> None:
        d = self.space.dim
        dyn = self.dynamics
        a, b = float(dyn.template_bias), float(dyn.velocity)
        eye = np.eye(d)
        keep = eye - a * (eye - self.space.similarity_projector())
        self.A = np.block([[np.zeros((d, d)), eye], [-b * keep, (1.0 + b) * keep]])
        reach = self.space.mode_reach()
        self.Sw = np.diag((dyn.process_noise_px / reach) ** 2)
        self.S0 = np.diag((dyn.init_noise_px / reach) ** 2)
        n = self.space.n_ctrl
        # H_i (M, d) maps dQ to the normal displacement of sample i: n_i . (B_i W_x, B_i W_y) dQ
        self._BWx = self.curve.B @ self.space.W[:n]
        self._BWy = self.curve.B @ self.space.W[n:]
        self.inward = 0.0
        if self.curve.closed:
            # the inside is where the normals point away from on average (the winding)
            ctrl = self.space.control_points(np.zeros(d))
            pts, nrm = self.curve.points(ctrl), self.curve.normals(ctrl)
            out = float(np.mean(np.sum(nrm * (pts - pts.mean(axis=0)), axis=1)))
            self.inward = -1.0 if out > 0 else 1.0

    # -- state -----------------------------------------------------------------------------

    def reset(self, Q: np.ndarray) -> None:
        """Start from shape Q (d,) at rest: x = (Q, Q), P = [[S0, S0], [S0, S0 + Sw]] (the
        previous shape as uncertain as the current one, the velocity by one frame's noise)."""
        Q = np.asarray(Q, dtype=np.float64)
        S0, Sw = self.S0, self.Sw
        self.state = ContourState(np.concatenate([Q, Q]),
                                  np.block([[S0, S0], [S0, S0 + Sw]]))

    @property
    def Q(self) -> np.ndarray:
        """The current shape vector (d,)."""
        d = self.space.dim
        return self.state.x[d:]

    def control_points(self, Q: np.ndarray | None = None) -> np.ndarray:
        """Control points (N, 2) px of Q (default the current shape)."""
        return self.space.control_points(self.Q if Q is None else Q)

    def predict(self) -> None:
        """x⁻ = A x, P⁻ = A P Aᵀ + [[0, 0], [0, Σw]] (eq. 4.2)."""
        st = self.state
        d = self.space.dim
        P = self.A @ st.P @ self.A.T
        P[d:, d:] += self.Sw
        st.x = self.A @ st.x
        st.P = 0.5 * (P + P.T)

    # -- measurement -----------------------------------------------------------------------

    def _geometry(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        ctrl = self.space.control_points(Q)
        pts = self.curve.points(ctrl)
        nrm = self.curve.normals(ctrl)
        H = nrm[:, 0:1] * self._BWx + nrm[:, 1:2] * self._BWy  # (M, d)
        return pts, nrm, H

    def learn_polarity(self, image: np.ndarray) -> np.ndarray:
        """Record, on the first frame, each sample's edge polarity (+1 / -1; 0 where no edge is
        near the drawn curve) and, for a closed contour, the intensity just inside it: later
        searches only accept edges of the same polarity and prefer the same inside."""
        pts, nrm, H = self._geometry(self.Q)
        d = self.space.dim
        var = np.einsum("md,de,me->m", H, self.state.P[d:, d:], H)
        meas = self.measurement
        half = np.clip(meas.gate_sigmas * np.sqrt(var + meas.noise_px ** 2),
                       meas.min_search_px, meas.search_px)
        found = search_edges(image, pts, nrm, half, meas, inward=self.inward)
        self.polarity = found.sign
        self.appearance = found.inside
        return self.polarity

    def assimilate(self, image: np.ndarray) -> FrameFit:
        """Search edges along the normals of the predicted curve and update the state
        (eq. 4.3, information form; see the module docstring)."""
        st = self.state
        meas = self.measurement
        d = self.space.dim
        x_prior, P_prior = st.x.copy(), st.P
        Qp = x_prior[d:]
        pts, nrm, H = self._geometry(Qp)
        var = np.einsum("md,de,me->m", H, P_prior[d:, d:], H)
        half = np.clip(meas.gate_sigmas * np.sqrt(var + meas.noise_px ** 2), meas.min_search_px,
                       meas.search_px)
        Q_lin = Qp
        x_post, P_post = x_prior, P_prior
        found = np.zeros(H.shape[0], bool)
        nu = np.zeros(0)
        Hf = H[:0]
        for it in range(max(1, int(meas.iterations))):
            if it:
                # re-linearise at the update and gate by its (smaller) uncertainty: clutter
                # edges the prior's wide gate let in fall out
                pts, nrm, H = self._geometry(Q_lin)
                var = np.einsum("md,de,me->m", H, P_post[d:, d:], H)
                half = np.clip(meas.gate_sigmas * np.sqrt(var + meas.noise_px ** 2),
                               meas.min_search_px, meas.search_px)
            edges = search_edges(image, pts, nrm, half, meas, self.polarity,
                                 inward=self.inward, appearance=self.appearance)
            if not edges.found.any():
                break  # keep the last update (and its edges) when a re-search finds none
            found = edges.found
            Hf = H[found]
            # innovation w.r.t. the prior: the edge offset from the linearisation point plus
            # the linearisation point's own normal displacement from the prior
            nu = edges.offset[found] + Hf @ (Q_lin - Qp)
            x_post, P_post = information_update(x_prior, P_prior, Hf, nu, meas.noise_px)
            Q_lin = x_post[d:]
        st.x, st.P = x_post, P_post
        residual = float("nan")
        if found.any():
            # residual of the accepted edges (measured in the last search) to the final curve
            res = nu - Hf @ (Q_lin - Qp)
            residual = float(np.sqrt(np.mean(res ** 2)))
        return FrameFit(self.control_points(), residual, float(found.mean()))
