"""B-spline contours and their shape spaces (Blake & Isard, *Active Contours*, ch. 3-4; book
§4.3.2).

A contour is a uniform B-spline of degree ``degree`` (order ``degree + 1``) over N control points
in image pixels (origin top-left, x right, y down). A *closed* contour is periodic (N spans); an
*open* one is clamped (it starts at its first and ends at its last control point; N - degree
spans). Either needs at least ``degree + 1`` control points.

Control points are flattened in Blake & Isard's order ``X = (x_0 .. x_{N-1}, y_0 .. y_{N-1})``.
A *shape space* maps a shape vector Q (d values) to control points linearly,
``X = X̄ + W Q``, with the template X̄ (the contour drawn on the first frame) at Q = 0:

* ``similarity`` (Euclidean similarity, d = 4): translation, and rotation-scale about the
  template's centroid, ``W = [[1, 0, x̄-c_x, -(ȳ-c_y)], [0, 1, ȳ-c_y, x̄-c_x]]``;
* ``affine`` (d = 6): translation and the four linear terms about the centroid;
* ``free`` (d = 2N): every control point moves on its own (W = I).

Since a B-spline curve is an affine combination of its control points, an affine map of the
control points maps the curve (and any joint tied to them) exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vdusd.errors import VdError

SHAPE_SPACES = ("similarity", "affine", "free")
SHAPE_SPACE_ALIASES = {"euclidean": "similarity", "euclidean-similarity": "similarity",
                       "similarity": "similarity", "affine": "affine", "free": "free",
                       "spline": "free"}


def min_control_points(degree: int) -> int:
    """The fewest control points a B-spline of `degree` has (its order, degree + 1)."""
    return int(degree) + 1


def n_spans(n_ctrl: int, degree: int, closed: bool) -> int:
    """Number of parameter spans: N for a closed (periodic) curve, N - degree for an open one."""
    return n_ctrl if closed else n_ctrl - degree


def _basis(knots: np.ndarray, degree: int, s: np.ndarray, n_basis: int
           ) -> tuple[np.ndarray, np.ndarray]:
    """Values and first derivatives (len(s), n_basis) of the B-spline basis on `knots` at the
    parameters `s` (scipy's BSpline with identity coefficients: column i is basis i)."""
    from scipy.interpolate import BSpline

    spline = BSpline(knots, np.eye(n_basis), degree, extrapolate=False)
    B = np.nan_to_num(spline(s))
    dB = np.nan_to_num(spline.derivative()(s))
    return B, dB


def basis_matrices(n_ctrl: int, degree: int, closed: bool, s) -> tuple[np.ndarray, np.ndarray]:
    """(B, dB), each (len(s), n_ctrl): curve points ``r(s) = B @ P`` and tangents
    ``r'(s) = dB @ P`` for control points P (n_ctrl, 2), at parameters `s` in
    [0, n_spans] (uniform knots, unit spacing; a closed curve wraps at n_spans)."""
    s = np.asarray(s, dtype=np.float64).ravel()
    if closed:
        n_ext = n_ctrl + degree
        knots = np.arange(n_ext + degree + 1, dtype=np.float64) - degree
        # spans [0, n_ctrl) of the extended curve whose control points wrap around
        B, dB = _basis(knots, degree, np.mod(s, n_ctrl), n_ext)
        fold = np.arange(n_ext) % n_ctrl
        Bf = np.zeros((s.size, n_ctrl))
        dBf = np.zeros((s.size, n_ctrl))
        np.add.at(Bf.T, fold, B.T)
        np.add.at(dBf.T, fold, dB.T)
        return Bf, dBf
    spans = n_ctrl - degree
    inner = np.arange(1, spans, dtype=np.float64)
    knots = np.concatenate([np.zeros(degree + 1), inner, np.full(degree + 1, float(spans))])
    return _basis(knots, degree, np.clip(s, 0.0, spans), n_ctrl)


def sample_params(n_ctrl: int, degree: int, closed: bool, per_span: int) -> np.ndarray:
    """Evenly spaced curve parameters, `per_span` per span (an open curve includes its end)."""
    spans = n_spans(n_ctrl, degree, closed)
    count = spans * per_span
    if closed:
        return np.arange(count, dtype=np.float64) / per_span
    return np.linspace(0.0, float(spans), count + 1)


@dataclass(frozen=True)
class ShapeSpace:
    """The linear map ``X = template + W @ Q`` from a shape vector Q (d,) to flattened control
    points X (2N,) in pixels (x block then y block), and its pseudo-inverse."""

    kind: str
    template: np.ndarray  # (2N,)
    W: np.ndarray  # (2N, d)

    @property
    def dim(self) -> int:
        """d, the number of shape parameters."""
        return int(self.W.shape[1])

    @property
    def n_ctrl(self) -> int:
        """N, the number of control points."""
        return int(self.template.size // 2)

    def control_points(self, Q: np.ndarray) -> np.ndarray:
        """Control points (N, 2) in pixels of the shape vector Q (d,)."""
        X = self.template + self.W @ np.asarray(Q, dtype=np.float64)
        return X.reshape(2, -1).T

    def project(self, points: np.ndarray) -> np.ndarray:
        """The shape vector Q (d,) whose control points are nearest (least squares, pixels) to
        `points` (N, 2)."""
        X = np.asarray(points, dtype=np.float64).T.ravel() - self.template
        return np.linalg.lstsq(self.W, X, rcond=None)[0]

    def similarity_projector(self) -> np.ndarray:
        """(d, d) the projector taking a shape vector to its Euclidean-similarity part
        (translation, rotation and scale of the template about its centroid), orthogonal in
        control-point space: ``T = W⁺ Π W`` with Π the orthogonal projector on the similarity
        modes of X. ``(I - T) Q`` is the shape's deformation beyond a similarity (zero for the
        similarity space)."""
        Ws = shape_space("similarity", self.template.reshape(2, -1).T).W
        proj = Ws @ np.linalg.pinv(Ws)
        return np.linalg.pinv(self.W) @ proj @ self.W

    def mode_reach(self) -> np.ndarray:
        """(d,) for each mode, the largest displacement (px) of any control point per unit Q:
        a unit of process noise on mode j moves the point it moves most by reach[j] pixels."""
        n = self.n_ctrl
        disp = np.hypot(self.W[:n], self.W[n:])
        return np.maximum(disp.max(axis=0), 1e-9)


def shape_space(kind: str, control_points: np.ndarray) -> ShapeSpace:
    """The shape space `kind` ("similarity", "affine" or "free") around the template
    `control_points` (N, 2) pixels (see the module docstring)."""
    kind = SHAPE_SPACE_ALIASES.get(kind, kind)
    P = np.asarray(control_points, dtype=np.float64)
    n = P.shape[0]
    c = P.mean(axis=0)
    x, y = P[:, 0] - c[0], P[:, 1] - c[1]
    one, zero = np.ones(n), np.zeros(n)
    if kind == "similarity":
        W = np.block([[one[:, None], zero[:, None], x[:, None], -y[:, None]],
                      [zero[:, None], one[:, None], y[:, None], x[:, None]]])
    elif kind == "affine":
        W = np.block([[one[:, None], zero[:, None], x[:, None], zero[:, None], zero[:, None],
                       y[:, None]],
                      [zero[:, None], one[:, None], zero[:, None], y[:, None], x[:, None],
                       zero[:, None]]])
    elif kind == "free":
        W = np.eye(2 * n)
    else:
        raise VdError(f"unknown shape space {kind!r} (expected one of {', '.join(SHAPE_SPACES)})")
    return ShapeSpace(kind, P.T.ravel().copy(), W)


@dataclass(frozen=True)
class SplineContour:
    """A B-spline contour's geometry: `n_ctrl` control points of `degree`, closed or open, and
    the sampling matrices at `params` (M,): points ``B @ P`` and tangents ``dB @ P``."""

    n_ctrl: int
    degree: int
    closed: bool
    params: np.ndarray
    B: np.ndarray  # (M, N)
    dB: np.ndarray  # (M, N)

    @classmethod
    def build(cls, n_ctrl: int, degree: int, closed: bool, per_span: int = 8) -> SplineContour:
        """Sampling matrices for `per_span` samples per span."""
        s = sample_params(n_ctrl, degree, closed, per_span)
        B, dB = basis_matrices(n_ctrl, degree, closed, s)
        return cls(n_ctrl, degree, closed, s, B, dB)

    def points(self, ctrl: np.ndarray) -> np.ndarray:
        """Curve samples (M, 2) in pixels of control points `ctrl` (N, 2)."""
        return self.B @ ctrl

    def normals(self, ctrl: np.ndarray) -> np.ndarray:
        """Unit normals (M, 2) at the samples: the tangent turned by +90° in image axes
        ((tx, ty) -> (-ty, tx)), i.e. to the right of the direction of travel on screen with y
        down. Degenerate tangents give (0, 0)."""
        t = self.dB @ ctrl
        n = np.stack([-t[:, 1], t[:, 0]], axis=1)
        length = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, length, out=np.zeros_like(n), where=length > 1e-12)


def dense_curve(ctrl: np.ndarray, degree: int, closed: bool, per_span: int = 64) -> np.ndarray:
    """The curve of control points `ctrl` (N, 2) sampled densely (per_span samples a span)."""
    return SplineContour.build(len(ctrl), degree, closed, per_span).points(
        np.asarray(ctrl, dtype=np.float64))
