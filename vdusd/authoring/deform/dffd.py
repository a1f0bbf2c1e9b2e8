"""Direct free-form deformation (DFFD) on a tetrahedral lattice (book §3.5.3, eq. 3.9–3.10).

Mesh points are barycentric combinations of lattice vertices, ``q = B S`` (eq. 3.9), with B
the sparse (points × lattice vertices) matrix of blending functions — here the barycentric
coordinates of each point in its tetrahedron (:meth:`Lattice.barycentric_matrix`). Given
displacements ``Δq`` of some points (the *input points*), DFFD finds the change of the control
points ``ΔS`` with ``Δq = B ΔS`` (eq. 3.10) in the least-squares sense, and of all such
solutions the one of minimal norm: ``ΔS = B⁺ Δq`` with ``B⁺`` the pseudoinverse. The x, y and z
coordinates are three independent systems with the same matrix.

Points clamped by giving themselves as targets (``Δq = 0``) are rows of the same system; they
stay where they are whenever the system is consistent (the usual case: 4 barycentric unknowns
per row, few rows per cell). ``row_weights`` turns it into a weighted least-squares problem,
e.g. to make clamps stiffer than moves when there are more constraints than a cell can meet.

Only the columns of B that some input row touches can be non-zero in the minimal-norm
solution (a column of zeros contributes nothing to B ΔS but adds to |ΔS|), so every solver
works on the *active* columns: the vertices of the cells holding input points, at most four
per row. Solvers:

* ``"svd"`` — the dense pseudoinverse of the active block from its singular value
  decomposition (the book's method); singular values below ``rcond`` × the largest are
  treated as zero; reports the numerical rank.
* ``"normal"`` — the minimal-norm solution written as ``ΔS = Bᵀ (B Bᵀ + ε I)⁻¹ Δq``, one sparse
  LU factorisation of the (rows × rows) matrix ``B Bᵀ`` (sparse: two rows interact only when
  their cells share a vertex) with a tiny Tikhonov term ``ε`` relative to its diagonal so that
  rank deficient systems stay solvable (it acts like a pseudoinverse cut-off near
  ``sqrt(ε)``). Tens of times faster than the SVD; what ``"auto"`` uses.
* ``"lsmr"`` — ``scipy.sparse.linalg.lsmr`` from a zero start (which converges to the
  minimal-norm least-squares solution), per coordinate.

Units: displacements in the lattice's frame units (stage units); the matrix is unitless.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from vdusd.errors import VdError

__all__ = ["METHODS", "DffdSolution", "apply_dffd", "radial_decay_weights", "solve_dffd"]

METHODS = ("auto", "svd", "normal", "lsmr")

@dataclass(frozen=True)
class DffdSolution:
    """Result of a DFFD solve.

    delta_s: (V, 3) float64 lattice vertex displacements (zero outside the active columns).
    residual: (m, 3) float64 ``B ΔS − Δq`` at the input rows (unweighted), in frame units.
    active: (k,) int64 lattice vertices the solution may move.
    rank: numerical rank of the (weighted) active block (-1 when not computed).
    method: the solver used."""

    delta_s: np.ndarray
    residual: np.ndarray
    active: np.ndarray
    rank: int
    method: str

    @property
    def max_residual(self) -> float:
        """Largest residual length over the input rows (frame units)."""
        if self.residual.size == 0:
            return 0.0
        return float(np.linalg.norm(self.residual, axis=1).max())


def _svd_solve(A: np.ndarray, rhs: np.ndarray, rcond: float, damping: float
               ) -> tuple[np.ndarray, int]:
    """Minimal-norm (damped) least-squares solution of A X = rhs from the SVD of A: the
    pseudoinverse ``V diag(1/s) Uᵀ`` (singular values below rcond × the largest dropped), or
    with damping λ > 0 the damped pseudoinverse ``V diag(s / (s² + λ²)) Uᵀ``."""
    U, s, Vt = np.linalg.svd(A, full_matrices=False)
    if s.size == 0 or s[0] == 0:
        return np.zeros((A.shape[1], rhs.shape[1])), 0
    keep = s > rcond * s[0]
    safe = np.where(keep, s, 1.0)
    inv = np.where(keep, safe / (safe * safe + damping * damping), 0.0)
    return Vt.T @ (inv[:, None] * (U.T @ rhs)), int(keep.sum())


def _normal_solve(A: sp.csr_matrix, rhs: np.ndarray, tikhonov: float, damping: float
                  ) -> np.ndarray:
    """ΔS = Aᵀ (A Aᵀ + (λ² + ε) I)⁻¹ rhs, λ the damping and ε = tikhonov × the mean diagonal
    of A Aᵀ (a tiny term that keeps rank deficient systems solvable); one sparse LU."""
    G = (A @ A.T).tocsc()
    eps = tikhonov * float(G.diagonal().mean()) if G.shape[0] else 0.0
    G = G + (damping * damping + eps) * sp.identity(G.shape[0], format="csc")
    lu = spla.splu(G)
    return A.T @ lu.solve(np.ascontiguousarray(rhs))


def _lsmr_solve(A: sp.csr_matrix, rhs: np.ndarray, tol: float, damping: float) -> np.ndarray:
    out = np.zeros((A.shape[1], rhs.shape[1]))
    for d in range(rhs.shape[1]):
        out[:, d] = spla.lsmr(A, rhs[:, d], damp=damping, atol=tol, btol=tol,
                              maxiter=20 * A.shape[1])[0]
    return out


def solve_dffd(
    B: sp.spmatrix | np.ndarray,
    delta_q: np.ndarray,
    *,
    row_weights: np.ndarray | None = None,
    method: str = "auto",
    rcond: float = 1e-10,
    tikhonov: float = 1e-12,
    damping: float = 0.0,
) -> DffdSolution:
    """Solve eq. 3.10, ``Δq = B ΔS``, for the minimal-norm least-squares ``ΔS`` (V, 3).

    B: (m, V) blending matrix of the input points (sparse or dense). delta_q: (m, 3) wanted
    displacements of the input points (zero rows clamp). row_weights: optional (m,) positive
    weights w_i; the solve then minimises ``sum_i w_i |B_i ΔS − Δq_i|²``. method: one of
    :data:`METHODS` (see the module docstring). damping: λ ≥ 0 of damped least squares,
    ``min |W^½ (B ΔS − Δq)|² + λ² |ΔS|²`` (0: the plain pseudoinverse of the book; a small
    λ such as 0.01–0.05 keeps nearly conflicting input points, e.g. two close points of one
    cell asked to move apart, from producing huge lattice displacements). Raises VdError on
    bad shapes or values."""
    if method not in METHODS:
        raise VdError(f"unknown DFFD method {method!r}, expected one of {', '.join(METHODS)}")
    Bs = sp.csr_matrix(B, dtype=np.float64)
    dq = np.asarray(delta_q, dtype=np.float64)
    m, nv = Bs.shape
    if dq.ndim != 2 or dq.shape != (m, 3):
        raise VdError(f"point displacements have shape {dq.shape}, expected ({m}, 3)")
    if not np.all(np.isfinite(dq)) or not np.all(np.isfinite(Bs.data)):
        raise VdError("DFFD input contains NaN or infinite values")
    if not np.isfinite(damping) or damping < 0:
        raise VdError(f"DFFD damping {damping} is not a non-negative number")
    if m == 0:
        return DffdSolution(np.zeros((nv, 3)), np.zeros((0, 3)), np.zeros(0, np.int64), 0,
                            method)
    if row_weights is not None:
        w = np.asarray(row_weights, dtype=np.float64).reshape(-1)
        if w.shape != (m,) or not np.all(np.isfinite(w)) or np.any(w <= 0):
            raise VdError(f"row weights must be {m} positive finite numbers")
        sw = np.sqrt(w)
    else:
        sw = np.ones(m)
    Bs.eliminate_zeros()
    active = np.unique(Bs.indices).astype(np.int64)
    A = Bs[:, active]
    Aw = sp.diags(sw) @ A
    rhs = sw[:, None] * dq
    method_used = "normal" if method == "auto" else method
    rank = -1
    if method_used == "svd":
        x, rank = _svd_solve(Aw.toarray(), rhs, rcond, damping)
    elif method_used == "normal":
        x = _normal_solve(sp.csr_matrix(Aw), rhs, tikhonov, damping)
    else:
        x = _lsmr_solve(sp.csr_matrix(Aw), rhs, 1e-14, damping)
    delta_s = np.zeros((nv, 3))
    delta_s[active] = x
    residual = A @ x - dq
    return DffdSolution(delta_s, np.asarray(residual), active, rank, method_used)


def radial_decay_weights(points: np.ndarray, centers: np.ndarray, r_max: float) -> np.ndarray:
    """Eq. 3.11 for every point (N, 3): ``w = [1 − (d / r_max)²]²`` for the distance d to a
    moved point (m, 3) closer than r_max, 0 at d ≥ r_max, 1 at d = 0; when several moved points
    are in range, the maximum weight is kept. Distances in the points' frame units."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    c = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    r = float(r_max)
    if not np.isfinite(r) or r <= 0:
        raise VdError(f"radial decay radius {r_max} is not positive")
    w = np.zeros(len(p))
    if len(c) == 0 or len(p) == 0:
        return w
    from scipy.spatial import cKDTree

    pairs = cKDTree(c).sparse_distance_matrix(cKDTree(p), r, output_type="coo_matrix")
    d = pairs.data
    inside = d < r
    val = (1.0 - (d[inside] / r) ** 2) ** 2
    np.maximum.at(w, pairs.col[inside], val)
    # sparse_distance_matrix drops exact zero distances (no entry): those points are centres
    exact = cKDTree(c).query(p, distance_upper_bound=r)[0] == 0
    w[exact] = 1.0
    return w


def apply_dffd(points: np.ndarray, B_all: sp.spmatrix, delta_s: np.ndarray,
               weights: np.ndarray | None = None) -> np.ndarray:
    """Deformed points (N, 3) float64: ``q + w ⊙ (B ΔS)`` for mesh points q (N, 3), their
    blending matrix B_all (N, V), lattice displacements ΔS (V, 3) and optional per-point
    weights w (N,) (the radial decay of eq. 3.11; all ones when omitted)."""
    q = np.asarray(points, dtype=np.float64)
    disp = np.asarray(B_all @ np.asarray(delta_s, dtype=np.float64))
    if disp.shape != q.shape:
        raise VdError(f"blending matrix maps to {disp.shape}, points are {q.shape}")
    if weights is not None:
        disp = disp * np.asarray(weights, dtype=np.float64).reshape(-1, 1)
    return q + disp
