"""Tests of vdusd.authoring.deform.dffd: eq. 3.9-3.10 by the pseudoinverse, clamps, eq. 3.11."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from vdusd.authoring.deform import dffd
from vdusd.authoring.deform.lattice import build_lattice
from vdusd.errors import VdError


@pytest.fixture(scope="module")
def blob():
    m = trimesh.creation.icosphere(subdivisions=4)
    pts = np.asarray(m.vertices) * [0.4, 1.0, 0.3]
    return pts, build_lattice(pts, np.asarray(m.faces), target_cells=1500)


def _one_per_cell(L, rng, count):
    """`count` mesh points, no two in the same cell (a consistent DFFD system)."""
    order = rng.permutation(L.num_points)
    _, first = np.unique(L.cell[order], return_index=True)
    return order[rng.choice(first, size=count, replace=False)]


def _smooth_field(S):
    return np.column_stack([0.05 * np.sin(2 * S[:, 1]), 0.03 * S[:, 0] * S[:, 1],
                            0.04 * np.cos(3 * S[:, 0])])


@pytest.mark.parametrize("method", ["svd", "normal", "lsmr", "auto"])
def test_dffd_moves_input_points_exactly_with_minimal_norm(blob, method) -> None:
    pts, L = blob
    rng = np.random.default_rng(0)
    rows = _one_per_cell(L, rng, 120)
    dS_true = _smooth_field(L.points)
    q_new = L.interpolate(L.points + dS_true, rows)
    B = L.barycentric_matrix(rows)
    sol = dffd.solve_dffd(B, q_new - pts[rows], method=method)
    assert sol.max_residual < 1e-8
    moved = dffd.apply_dffd(pts[rows], B, sol.delta_s)
    np.testing.assert_allclose(moved, q_new, atol=1e-8)
    # minimal norm: equals numpy's pseudoinverse of the dense matrix (independent computation)
    ref = np.linalg.pinv(B.toarray()) @ (q_new - pts[rows])
    np.testing.assert_allclose(sol.delta_s, ref, atol=1e-6 * np.abs(ref).max())
    assert np.linalg.norm(sol.delta_s) <= np.linalg.norm(dS_true) + 1e-12
    # vertices of no input cell do not move
    untouched = np.setdiff1d(np.arange(L.num_vertices), L.tets[L.cell[rows]].ravel())
    assert np.all(sol.delta_s[untouched] == 0)


def test_clamped_points_stay_put(blob) -> None:
    pts, L = blob
    rng = np.random.default_rng(1)
    rows = _one_per_cell(L, rng, 80)
    moved, clamped = rows[:40], rows[40:]
    # also clamp a second point in the cell of a moved point (still consistent: 2 rows / cell)
    same_cell = np.flatnonzero((L.cell == L.cell[moved[0]]) & (np.arange(L.num_points)
                                                              != moved[0]))[:1]
    clamped = np.concatenate([clamped, same_cell])
    allrows = np.concatenate([moved, clamped])
    dq = np.zeros((len(allrows), 3))
    dq[:40] = rng.normal(scale=0.02, size=(40, 3))
    B_all = L.barycentric_matrix()
    sol = dffd.solve_dffd(B_all[allrows], dq)
    out = dffd.apply_dffd(pts, B_all, sol.delta_s)
    np.testing.assert_allclose(out[clamped], pts[clamped], atol=1e-10)
    np.testing.assert_allclose(out[moved], pts[moved] + dq[:40], atol=1e-10)
    assert np.linalg.norm(out - pts, axis=1).max() > 0.01


def test_weighted_clamps_win_in_an_overdetermined_cell(blob) -> None:
    _pts, L = blob
    counts = np.bincount(L.cell, minlength=L.num_cells)
    cell = int(np.argmax(counts))
    inside = np.flatnonzero(L.cell == cell)
    assert len(inside) >= 6  # more rows than the cell's 4 vertices can satisfy
    moved, clamped = inside[:1], inside[1:]
    rows = np.concatenate([moved, clamped])
    dq = np.zeros((len(rows), 3))
    dq[0] = [0.05, 0.0, 0.0]
    B = L.barycentric_matrix(rows)
    loose = dffd.solve_dffd(B, dq)
    stiff = dffd.solve_dffd(B, dq, row_weights=np.r_[1.0, np.full(len(clamped), 1e4)])
    drift = lambda s: np.abs(s.residual[1:]).max()  # noqa: E731
    assert drift(stiff) < 0.05 * drift(loose)


def test_damping_bounds_conflicting_moves(blob) -> None:
    pts, L = blob
    # two nearly coincident points of one cell asked to move apart: the pseudoinverse needs a
    # huge lattice displacement, damped least squares does not
    cell = int(np.argmax(np.bincount(L.cell)))
    inside = np.flatnonzero(L.cell == cell)
    d = np.linalg.norm(pts[inside][:, None] - pts[inside][None], axis=2)
    d[np.diag_indices_from(d)] = np.inf
    i, j = np.unravel_index(np.argmin(d), d.shape)
    rows = inside[[i, j]]
    dq = np.array([[0.02, 0, 0], [-0.02, 0, 0]])
    B = L.barycentric_matrix(rows)
    plain = dffd.solve_dffd(B, dq)
    damped = dffd.solve_dffd(B, dq, damping=0.05)
    assert np.abs(damped.delta_s).max() < np.abs(plain.delta_s).max()
    assert np.abs(damped.delta_s).max() < 1.0
    # damping -> 0 tends to the pseudoinverse
    tiny = dffd.solve_dffd(B, dq, damping=1e-9)
    np.testing.assert_allclose(tiny.delta_s, plain.delta_s, atol=1e-6)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), r=st.floats(0.05, 2.0))
def test_radial_decay_matches_eq_3_11(seed: int, r: float) -> None:
    rng = np.random.default_rng(seed)
    centers = rng.uniform(-1, 1, size=(3, 3))
    pts = np.concatenate([rng.uniform(-1.5, 1.5, size=(300, 3)), centers])
    w = dffd.radial_decay_weights(pts, centers, r)
    d = np.linalg.norm(pts[:, None] - centers[None], axis=2)  # (n, 3)
    per = np.where(d < r, (1 - (d / r) ** 2) ** 2, 0.0)
    np.testing.assert_allclose(w, per.max(axis=1), atol=1e-12)
    assert np.all(w[d.min(axis=1) >= r] == 0)
    assert np.all(w[-3:] == 1.0)
    assert np.all((w >= 0) & (w <= 1))


def test_bad_inputs() -> None:
    B = sp.csr_matrix(np.eye(3, 5))
    with pytest.raises(VdError):
        dffd.solve_dffd(B, np.zeros((2, 3)))
    with pytest.raises(VdError):
        dffd.solve_dffd(B, np.full((3, 3), np.nan))
    with pytest.raises(VdError):
        dffd.solve_dffd(B, np.zeros((3, 3)), method="magic")
    with pytest.raises(VdError):
        dffd.solve_dffd(B, np.zeros((3, 3)), row_weights=np.array([1.0, -1.0, 1.0]))
    with pytest.raises(VdError):
        dffd.radial_decay_weights(np.zeros((1, 3)), np.zeros((1, 3)), 0.0)
