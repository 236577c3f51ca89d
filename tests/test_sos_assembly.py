"""The SDP builder's shortcuts give exactly what the plain constructions give.

The program Clarabel sees must not change when its assembly gets faster (plans are compared
to 1e-12 across commits, docs/benchmarks.md): each shortcut is checked here against the
dense or scipy construction it replaces, entry for entry.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from planner_core.sos._certificates import (
    PieceConstraint,
    _matching_transform,
    add_nonneg_poly,
    certificate_matrices,
)
from planner_core.sos._conic import SQRT2, ConicBuilder, _csc
from planner_core.trajectory._polynomial import taylor_shift


def _same_csc(a: sp.csc_matrix, b: sp.csc_matrix) -> None:
    assert a.shape == b.shape
    np.testing.assert_array_equal(a.indptr, b.indptr)
    np.testing.assert_array_equal(a.indices, b.indices)
    np.testing.assert_array_equal(a.data, b.data)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("duplicates", [False, True])
def test_csc_matches_scipy_conversion(seed, duplicates):
    rng = np.random.default_rng(seed)
    m, n = 37, 23
    cells = rng.choice(m * n, size=200, replace=duplicates)
    rows, cols = cells // n, cells % n
    vals = rng.standard_normal(len(cells))
    vals[::17] = 0.0  # explicit zeros are kept, as scipy keeps them
    _same_csc(_csc(rows, cols, vals, (m, n)), sp.coo_matrix((vals, (rows, cols)), shape=(m, n)).tocsc())


def test_assembled_program_equals_the_dense_construction():
    """add_nonneg_poly, the PSD blocks and the diagonal cost against the dense forms they
    replace (hstack of the Gram maps, np.nonzero of −diag(scale), add_quadratic of 2I)."""
    rng = np.random.default_rng(7)
    M, c0 = rng.standard_normal((9, 10)), np.zeros(9)
    c0[0] = 1.0
    new = ConicBuilder()
    x = new.add_vars(10)
    new.add_quadratic_diagonal(x, np.full(10, 2.0))
    add_nonneg_poly(new, x, M, c0, PieceConstraint.BOX)

    ref = ConicBuilder()
    x = ref.add_vars(10)
    ref.add_quadratic(x, 2.0 * np.eye(10))
    grams = [(ref.add_vars(full.shape[1]), full, size) for full, size in certificate_matrices(8)]
    W = _matching_transform(8)
    Mrow = np.hstack([M] + [-full for _, full, _ in grams])
    ref.add_eq(np.concatenate([x] + [g for g, _, _ in grams]), W @ Mrow, -(W @ c0))
    for g, _, size in grams:
        scale = np.array([1.0 if i == j else SQRT2 for j in range(size) for i in range(j + 1)])
        blk, _ = ref._block(g, -np.diag(scale), np.zeros(len(scale)))
        ref._psd.append((blk, size))

    (P1, q1, A1, b1, k1), (P2, q2, A2, b2, k2) = new.assemble(), ref.assemble()
    _same_csc(P1, P2)
    _same_csc(A1, A2)
    np.testing.assert_array_equal(q1, q2)
    np.testing.assert_array_equal(b1, b2)
    assert k1 == k2


@pytest.mark.parametrize("seed", range(3))
def test_taylor_shift_is_the_shifted_polynomial(seed):
    """p(t + s) from the shifted coefficients equals p evaluated at t + s (numpy's polyval)."""
    rng = np.random.default_rng(seed)
    c = rng.standard_normal((6, 10))
    s = rng.uniform(-1.5, 1.5, 6)
    shifted = taylor_shift(c, s)
    for t in np.linspace(-1.0, 1.0, 7):
        want = np.array([np.polynomial.polynomial.polyval(t + si, ci) for ci, si in zip(c, s, strict=True)])
        got = np.array([np.polynomial.polynomial.polyval(t, ci) for ci in shifted])
        np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-11 * np.abs(c).sum())


@pytest.mark.parametrize("seed", range(6))
def test_block_positions_equal_repeat_and_tile_per_block(seed):
    """The crackle Hessian's scatter positions, all blocks at once, against the per-block
    ``np.repeat`` / ``np.tile`` it replaces (same order, so np.add.at sums in the same order)."""
    from planner_core.sos._layout import _block_positions

    rng = np.random.default_rng(seed)
    cols = [rng.choice(300, size=int(rng.integers(1, 12)), replace=False) for _ in range(int(rng.integers(1, 40)))]
    rows, columns = _block_positions(cols)
    np.testing.assert_array_equal(rows, np.concatenate([np.repeat(c, len(c)) for c in cols]))
    np.testing.assert_array_equal(columns, np.concatenate([np.tile(c, len(c)) for c in cols]))
