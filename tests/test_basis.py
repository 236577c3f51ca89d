"""The same tests over every basis (python-control flatsys style)."""

import math

import numpy as np
import pytest

from planner_core.trajectory import BASES, gram_to_monomial, triu_colmajor


@pytest.mark.parametrize("name", sorted(BASES))
@pytest.mark.parametrize("size", [1, 2, 4, 5, 10])
def test_monomial_conversion_reproduces_every_derivative(name, size):
    basis = BASES[name](size)
    C = basis.to_monomial()
    tau = np.linspace(0.0, 1.0, 13)
    rng = np.random.default_rng(size)
    b = rng.normal(size=size)
    mono = C @ b
    for k in range(size + 1):
        direct = basis.matrix(k, tau) @ b
        # independent: differentiate the monomial form by the power rule
        dk = np.array([math.factorial(j) / math.factorial(j - k) * mono[j] if j >= k else 0.0 for j in range(size)])
        via_mono = np.polynomial.polynomial.polyval(tau, dk[k:]) if k < size else np.zeros_like(tau)
        np.testing.assert_allclose(direct, via_mono, rtol=1e-9, atol=1e-7 * max(1.0, np.abs(via_mono).max()))


@pytest.mark.parametrize("name", sorted(BASES))
def test_basis_is_linearly_independent(name):
    for size in (1, 3, 6, 9):
        assert np.linalg.matrix_rank(BASES[name](size).to_monomial()) == size


@pytest.mark.parametrize("name", sorted(BASES))
@pytest.mark.parametrize("size", [1, 2, 4, 5])
def test_gram_map_matches_quadratic_form(name, size):
    rng = np.random.default_rng(7 + size)
    R = rng.normal(size=(size, size))
    X = R @ R.T
    Mg, (r, c) = gram_to_monomial(name, size)
    coeffs = Mg @ X[r, c]
    tau = np.linspace(0, 1, 17)
    Z = BASES[name](size).matrix(0, tau)
    expected = np.einsum("ti,ij,tj->t", Z, X, Z)
    np.testing.assert_allclose(np.polynomial.polynomial.polyval(tau, coeffs), expected, rtol=1e-8, atol=1e-8)


def test_triangle_order_is_clarabels_column_major_upper():
    r, c = triu_colmajor(3)
    assert list(zip(r.tolist(), c.tolist(), strict=True)) == [(0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2)]
