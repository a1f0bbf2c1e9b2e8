"""Sparse bundle adjustment of tracked cameras and background points (book §4.3.1).

The unknowns are, per camera, a rotation and a translation (world to camera: x_c = R X + t,
camera axes x right, y down, z forward), per point its world position, and optionally one
focal length shared by every frame (square pixels, zero skew, principal point fixed). The
residuals are the reprojection errors in pixels of every observation, under a Huber loss.
Rotations are updated on the left, R = exp([w]×) R₀, and the Jacobian is analytic (the SO(3)
left Jacobian for w): each observation's two residuals depend on its camera's six
parameters, its point's three coordinates and the focal length only.

Two solvers reach the same minimum:

* ``"schur"`` (default): Levenberg–Marquardt on the Huber-weighted (IRLS) normal equations
  built block by block from the per-observation Jacobians, the points eliminated by the
  Schur complement (3×3 blocks), the reduced camera system solved by Cholesky: the
  classical bundle adjustment step;
* ``"scipy"``: :func:`scipy.optimize.least_squares` (TRF, Huber loss, LSMR steps) given the
  same residuals and the analytic Jacobian as a sparse matrix (the ``jac_sparsity`` pattern),
  several times slower.

Cameras listed in ``fixed`` keep their pose (the gauge: the first camera). The remaining
gauge freedom (the scale) is absorbed by the damping and does not change the reprojection
errors. :func:`focal_std` gives the standard deviation of a free focal length from the same
normal equations: σ² [S⁺]_ff with S the reduced camera system, σ² the residual variance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from scipy.optimize import least_squares
from scipy.sparse import coo_matrix, csr_matrix
from scipy.spatial.transform import Rotation

Array = np.ndarray


@dataclass
class BundleResult:
    """Refined ``rvecs`` (n_cam, 3), ``tvecs`` (n_cam, 3), ``points`` (n_pts, 3) and
    ``focal_px``; ``residuals`` (n_obs, 2) in pixels at the solution; ``focal_std_px`` the
    standard deviation of a free focal length (NaN when fixed); ``iterations`` of the
    solver."""

    rvecs: Array
    tvecs: Array
    points: Array
    focal_px: float
    residuals: Array
    focal_std_px: float
    iterations: int


def _skew(v: Array) -> Array:
    """Cross-product matrices (n, 3, 3) of vectors v (n, 3)."""
    z = np.zeros(len(v))
    return np.stack([np.stack([z, -v[:, 2], v[:, 1]], -1),
                     np.stack([v[:, 2], z, -v[:, 0]], -1),
                     np.stack([-v[:, 1], v[:, 0], z], -1)], axis=1)


def _left_jacobian(w: Array) -> Array:
    """SO(3) left Jacobians (n, 3, 3) of rotation vectors w (n, 3): d exp(w) Y / dw =
    −[exp(w) Y]× J_l(w)."""
    th = np.linalg.norm(w, axis=1)
    small = th < 1e-8
    ths = np.where(small, 1.0, th)
    a = np.where(small, 0.5 - th ** 2 / 24.0, (1 - np.cos(ths)) / ths ** 2)
    b = np.where(small, 1.0 / 6.0 - th ** 2 / 120.0, (ths - np.sin(ths)) / ths ** 3)
    W = _skew(w)
    return np.eye(3) + a[:, None, None] * W + b[:, None, None] * (W @ W)


def _huber(r: Array, delta: float) -> tuple[float, Array]:
    """(Σ ρ(|r_k|), IRLS weight per observation) of residual pairs r (n, 2) under the Huber
    loss of scale `delta` pixels on the pair's length."""
    e = np.linalg.norm(r, axis=1)
    big = e > delta
    rho = np.where(big, delta * (e - 0.5 * delta), 0.5 * e * e)
    w = np.where(big, delta / np.maximum(e, 1e-300), 1.0)
    return float(np.sum(rho)), w


class _Problem:
    """Residuals and Jacobian blocks of one bundle adjustment (see the module docstring).

    The parameter vector x is [w, t per free camera (6 each); points (3 each); focal]."""

    def __init__(self, rvecs, tvecs, points, focal_px, pp, cam_idx, pt_idx, obs, fixed,
                 free_focal):
        self.R0 = Rotation.from_rotvec(np.asarray(rvecs, float)).as_matrix()
        self.t0 = np.asarray(tvecs, float).copy()
        self.X0 = np.asarray(points, float).copy()
        self.f0 = float(focal_px)
        self.pp = np.asarray(pp, float)
        self.cam_idx = np.asarray(cam_idx, np.int64)
        self.pt_idx = np.asarray(pt_idx, np.int64)
        self.obs = np.asarray(obs, float)
        if np.any(np.diff(self.cam_idx) < 0):
            raise ValueError("observations must be sorted by camera")
        self.n_cam, self.n_pts = len(self.R0), len(self.X0)
        fixed_set = set(fixed)
        self.free_cams = np.array([i for i in range(self.n_cam) if i not in fixed_set],
                                  dtype=np.int64)
        self.col_of = np.full(self.n_cam, -1, np.int64)
        self.col_of[self.free_cams] = np.arange(len(self.free_cams))
        self.free_focal = bool(free_focal)
        self.nc = 6 * len(self.free_cams)
        self.n_cc = self.nc + int(self.free_focal)     # camera-like parameters
        self.n_par = self.nc + 3 * self.n_pts + int(self.free_focal)
        self.seg = np.r_[0, np.cumsum(np.bincount(self.cam_idx, minlength=self.n_cam))]

    def x0(self) -> Array:
        return np.concatenate([np.c_[np.zeros((len(self.free_cams), 3)),
                                     self.t0[self.free_cams]].ravel(), self.X0.ravel(),
                               [self.f0] if self.free_focal else []])

    def unpack(self, x: Array):
        w = np.zeros((self.n_cam, 3))
        tv = self.t0.copy()
        cams = x[:self.nc].reshape(-1, 6)
        w[self.free_cams], tv[self.free_cams] = cams[:, :3], cams[:, 3:]
        Rm = Rotation.from_rotvec(w).as_matrix() @ self.R0
        pts = x[self.nc:self.nc + 3 * self.n_pts].reshape(-1, 3)
        f = float(x[-1]) if self.free_focal else self.f0
        return w, Rm, tv, pts, f

    def _rotate(self, Rm: Array, M: Array, right: bool = False) -> Array:
        """Per observation: R_c X (M (n, 3) rows) or, with `right`, M R_c (M (n, 2, 3))."""
        out = np.empty_like(M)
        for c in range(self.n_cam):
            a, b = self.seg[c], self.seg[c + 1]
            if b > a:
                out[a:b] = M[a:b] @ Rm[c] if right else M[a:b] @ Rm[c].T
        return out

    def residuals(self, x: Array) -> Array:
        """Reprojection errors (n_obs, 2) in pixels (1e6 for a point at the camera)."""
        _, Rm, tv, pts, f = self.unpack(x)
        Xc = self._rotate(Rm, pts[self.pt_idx]) + tv[self.cam_idx]
        with np.errstate(divide="ignore", invalid="ignore"):
            r = f * Xc[:, :2] / Xc[:, 2:3] + self.pp - self.obs
        return np.where(np.isfinite(r), r, 1e6)

    def blocks(self, x: Array) -> tuple[Array, Array, Array | None]:
        """Jacobian blocks per observation: camera (n, 2, 6) (zero for fixed cameras), point
        (n, 2, 3), focal (n, 2) or None."""
        w, Rm, tv, pts, f = self.unpack(x)
        RX = self._rotate(Rm, pts[self.pt_idx])
        Xc = RX + tv[self.cam_idx]
        z = np.where(np.abs(Xc[:, 2]) > 1e-12, Xc[:, 2], 1e-12)
        iz = 1.0 / z
        dp = np.zeros((len(z), 2, 3))  # d pixel / d Xc
        dp[:, 0, 0] = f * iz
        dp[:, 1, 1] = f * iz
        dp[:, 0, 2] = -f * Xc[:, 0] * iz * iz
        dp[:, 1, 2] = -f * Xc[:, 1] * iz * iz
        Jp = self._rotate(Rm, dp, right=True)
        Jc = np.zeros((len(z), 2, 6))
        free = self.col_of[self.cam_idx] >= 0
        if np.any(free):
            Jl = _left_jacobian(w)[self.cam_idx[free]]
            dw = -(_skew(RX[free]) @ Jl)
            Jc[free, :, :3] = dp[free] @ dw
            Jc[free, :, 3:] = dp[free]
        Jf = Xc[:, :2] * iz[:, None] if self.free_focal else None
        return Jc, Jp, Jf

    def sparse_jacobian(self, x: Array) -> csr_matrix:
        """The Jacobian (2 n_obs, n_par) as a sparse matrix (for least_squares)."""
        Jc, Jp, Jf = self.blocks(x)
        n = len(Jp)
        obs = np.arange(n)
        rows2 = (2 * obs)[:, None] + np.arange(2)[None, :]
        col = self.col_of[self.cam_idx]
        free = col >= 0
        r_c = np.broadcast_to(rows2[free][:, :, None], (int(free.sum()), 2, 6))
        c_c = np.broadcast_to((6 * col[free])[:, None, None] + np.arange(6), r_c.shape)
        r_p = np.broadcast_to(rows2[:, :, None], (n, 2, 3))
        c_p = np.broadcast_to((self.nc + 3 * self.pt_idx)[:, None, None] + np.arange(3),
                              r_p.shape)
        rows = [r_c.ravel(), r_p.ravel()]
        cols = [c_c.ravel(), c_p.ravel()]
        vals = [Jc[free].ravel(), Jp.ravel()]
        if Jf is not None:
            rows.append(rows2.ravel())
            cols.append(np.full(2 * n, self.n_par - 1))
            vals.append(Jf.ravel())
        return coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                          shape=(2 * n, self.n_par)).tocsr()

    def normal_equations(self, x: Array, r: Array, wt: Array):
        """IRLS normal equations JᵀWJ, JᵀWr in blocks: U (n_cc, n_cc) dense camera-like
        block, Wm (n_cc, n_pts, 3) dense camera–point block, V (n_pts, 3, 3) point blocks,
        gc (n_cc,), gp (n_pts, 3)."""
        Jc, Jp, Jf = self.blocks(x)
        if Jf is not None:
            Jc = np.concatenate([Jc, Jf[:, :, None]], axis=2)   # (n, 2, 7)
        k = Jc.shape[2]
        wJc = Jc * wt[:, None, None]
        wJp = Jp * wt[:, None, None]
        wJcT, wJpT = wJc.transpose(0, 2, 1), wJp.transpose(0, 2, 1)
        UU = np.matmul(wJcT, Jc)
        gcs = np.matmul(wJcT, r[:, :, None])[:, :, 0]
        WW = np.matmul(wJcT, Jp)           # (n, k, 3)
        VV = np.matmul(wJpT, Jp)
        gps = np.matmul(wJpT, r[:, :, None])[:, :, 0]
        pts = self.pt_idx
        V = np.stack([np.bincount(pts, weights=VV[:, i, j], minlength=self.n_pts)
                      for i in range(3) for j in range(3)], axis=1).reshape(-1, 3, 3)
        gp = np.stack([np.bincount(pts, weights=gps[:, i], minlength=self.n_pts)
                       for i in range(3)], axis=1)
        # camera-like blocks, summed per camera (observations are sorted by camera)
        starts = self.seg[:-1]
        nonempty = self.seg[1:] > starts
        Ucam = np.zeros((self.n_cam, k, k))
        gcam = np.zeros((self.n_cam, k))
        Ucam[nonempty] = np.add.reduceat(UU, starts[nonempty], axis=0)
        gcam[nonempty] = np.add.reduceat(gcs, starts[nonempty], axis=0)
        U = np.zeros((self.n_cc, self.n_cc))
        gc = np.zeros(self.n_cc)
        for c in self.free_cams:
            o = 6 * self.col_of[c]
            U[o:o + 6, o:o + 6] = Ucam[c, :6, :6]
            gc[o:o + 6] = gcam[c, :6]
            if self.free_focal:
                U[o:o + 6, -1] = Ucam[c, :6, 6]
                U[-1, o:o + 6] = Ucam[c, 6, :6]
        if self.free_focal:
            U[-1, -1] = Ucam[:, 6, 6].sum()
            gc[-1] = gcam[:, 6].sum()
        # camera-point coupling, dense (n_cc, n_pts, 3): each (camera, point) pair is one
        # observation
        Wd = np.zeros((self.n_cc, self.n_pts, 3))
        col = self.col_of[self.cam_idx]
        free = col >= 0
        r6 = (6 * col[free])[:, None] + np.arange(6)[None, :]
        Wd[r6, pts[free][:, None], :] = WW[free, :6, :]
        if self.free_focal:
            for j in range(3):
                Wd[-1, :, j] = np.bincount(pts, weights=WW[:, 6, j], minlength=self.n_pts)
        Wm = Wd
        return U, Wm, V, gc, gp


def _block_inverse(V: Array) -> Array:
    """Inverses (n, 3, 3) of the point blocks (a tiny ridge keeps unseen points finite)."""
    ridge = 1e-12 * max(1.0, float(np.abs(V).max(initial=0.0)))
    return np.linalg.inv(V + ridge * np.eye(3))


def _reduced(U: Array, Wm: Array, Vinv: Array) -> tuple[Array, Array]:
    """(S = U − W V⁻¹ Wᵀ, Y = W V⁻¹ (n_cc, n_pts, 3)): the reduced camera system."""
    Y = np.matmul(Wm.transpose(1, 0, 2), Vinv).transpose(1, 0, 2)
    n = len(U)
    return U - Y.reshape(n, -1) @ Wm.reshape(n, -1).T, Y


def _solve_spd(S: Array, b: Array) -> Array:
    try:
        return sla.cho_solve(sla.cho_factor(S, check_finite=False), b, check_finite=False)
    except (np.linalg.LinAlgError, ValueError):
        return sla.lstsq(S, b, check_finite=False)[0]


def _levenberg_marquardt(pb: _Problem, delta: float, max_iter: int) -> tuple[Array, int]:
    """Minimise Σ Huber(|r_k(x)|) by Levenberg–Marquardt on the IRLS-weighted normal
    equations with the points eliminated by the Schur complement (module docstring), until
    an accepted step lowers the cost by less than 1e-7 of it (or no step does). Returns (x,
    iterations)."""
    x = pb.x0()
    r = pb.residuals(x)
    cost, wt = _huber(r, delta)
    lam = 1e-4
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 (the count is returned)
        U, Wm, V, gc, gp = pb.normal_equations(x, r, wt)
        improved = False
        rel = 0.0
        step = np.zeros_like(x)
        while lam < 1e10:
            Ud = U + lam * np.diag(np.maximum(np.diag(U), 1e-9))
            dV = np.maximum(np.diagonal(V, axis1=1, axis2=2), 1e-9)
            Vinv = _block_inverse(V + lam * dV[:, :, None] * np.eye(3))
            S, Y = _reduced(Ud, Wm, Vinv)
            n_cc = len(U)
            dc = _solve_spd(S, -gc + Y.reshape(n_cc, -1) @ gp.ravel())
            rhs = -gp - np.tensordot(dc, Wm, axes=(0, 0))
            dp = np.matmul(Vinv, rhs[:, :, None])[:, :, 0]
            step[:pb.nc] = dc[:pb.nc]
            step[pb.nc:pb.nc + 3 * pb.n_pts] = dp.ravel()
            if pb.free_focal:
                step[-1] = dc[-1]
            x_new = x + step
            r_new = pb.residuals(x_new)
            cost_new, wt_new = _huber(r_new, delta)
            if cost_new < cost:
                rel = (cost - cost_new) / max(cost, 1e-300)
                x, r, wt, cost = x_new, r_new, wt_new, cost_new
                lam = max(lam / 4.0, 1e-10)
                improved = True
                break
            lam *= 6.0
        if not improved or rel < 1e-7 or \
                np.linalg.norm(step) <= 1e-12 * (np.linalg.norm(x) + 1e-12):
            break
    return x, it


def _focal_std(pb: _Problem, x: Array, r: Array) -> float:
    if not pb.free_focal:
        return float("nan")
    wt = np.ones(len(r))
    U, Wm, V, _, _ = pb.normal_equations(x, r, wt)
    S, _ = _reduced(U, Wm, _block_inverse(V))
    dof = max(r.size - pb.n_par + 1, 1)  # one gauge freedom (the scale)
    sigma2 = float(np.sum(r ** 2)) / dof
    cov = np.linalg.pinv(S, rcond=1e-12, hermitian=True)
    return float(np.sqrt(max(sigma2 * cov[-1, -1], 0.0)))


def bundle_adjust(rvecs: Array, tvecs: Array, points: Array, focal_px: float, pp: Array,
                  cam_idx: Array, pt_idx: Array, obs: Array, *, fixed: tuple[int, ...] = (0,),
                  free_focal: bool = False, loss_scale_px: float = 1.0,
                  max_iterations: int = 30, solver: str = "schur") -> BundleResult:
    """Minimise the reprojection error (module docstring). Cameras (n_cam) as rotation
    vectors and translations (world to camera), points (n_pts, 3), one focal length in
    pixels and the principal point `pp` (2,); observations ``obs[k]`` (pixels) of point
    ``pt_idx[k]`` in camera ``cam_idx[k]``, sorted by camera (ValueError otherwise). Huber
    loss of scale `loss_scale_px`; `solver` "schur" or "scipy"; at most `max_iterations`
    Levenberg–Marquardt iterations (residual evaluations for "scipy")."""
    from vdusd import budget

    pb = _Problem(rvecs, tvecs, points, focal_px, pp, cam_idx, pt_idx, obs, fixed, free_focal)
    budget.check(8.0 * 3 * pb.n_cc * pb.n_pts * 3,
                 f"bundle adjustment of {pb.n_cam} cameras and {pb.n_pts} points")
    if solver == "scipy":
        res = least_squares(lambda x: pb.residuals(x).ravel(), pb.x0(),
                            jac=pb.sparse_jacobian, method="trf", loss="huber",
                            f_scale=loss_scale_px, x_scale="jac", max_nfev=max_iterations,
                            xtol=1e-10, ftol=1e-10, gtol=1e-10, tr_solver="lsmr",
                            tr_options={"atol": 1e-10, "btol": 1e-10})
        x, its = res.x, int(res.nfev)
    elif solver == "schur":
        x, its = _levenberg_marquardt(pb, loss_scale_px, max_iterations)
    else:
        raise ValueError(f"unknown bundle adjustment solver {solver!r}")
    _, Rm, tv, pts, f = pb.unpack(x)
    r = pb.residuals(x)
    return BundleResult(Rotation.from_matrix(Rm).as_rotvec(), tv, pts, f, r,
                        _focal_std(pb, x, r), its)


__all__ = ["BundleResult", "bundle_adjust"]
