"""Polynomial bases on the normalised piece time τ ∈ [0, 1].

As in python-control's ``flatsys``, a basis is an abstract class with one method,
:meth:`Basis.eval_deriv`; everything else (monomial conversion, Gram-to-coefficient maps
for sum-of-squares certificates) is derived from it, so the same tests run over every basis.

The planner stores pieces in the monomial basis of τ (the JSON contract uses monomials of
``t − t0`` in seconds). The sum-of-squares certificates use a basis for their Gram vectors
``z(τ)``: a better-conditioned one (Chebyshev on [0, 1] by default) keeps the SDP
well scaled.
"""

from __future__ import annotations

import abc
import functools
import math

import numpy as np


class Basis(abc.ABC):
    """A set of ``size`` polynomials of degree ``< size`` on τ ∈ [0, 1]."""

    def __init__(self, size: int):
        if size < 1:
            raise ValueError("a basis needs at least one function")
        self.size = size
        """Number of basis functions; the highest degree is ``size − 1``."""

    @abc.abstractmethod
    def eval_deriv(self, i: int, k: int, tau: np.ndarray | float) -> np.ndarray:
        """The k-th τ-derivative of basis function i at τ (vectorised over τ)."""

    # -- derived --------------------------------------------------------------------------

    def matrix(self, k: int, tau: np.ndarray | float) -> np.ndarray:
        """(len(τ), size) matrix of k-th derivatives of every basis function."""
        tau = np.atleast_1d(np.asarray(tau, dtype=float))
        return np.stack([self.eval_deriv(i, k, tau) for i in range(self.size)], axis=-1)

    def to_monomial(self) -> np.ndarray:
        """(size, size) matrix C with monomial coefficients ``m = C @ b`` of ``Σ b_i φ_i``.

        Column i holds φ_i's Taylor coefficients at τ = 0: φ_i^(k)(0) / k!.
        """
        return _to_monomial(self)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.size})"


def _to_monomial(basis: Basis) -> np.ndarray:
    key = (type(basis), basis.size)
    cached = _MONO_CACHE.get(key)
    if cached is None:
        n = basis.size
        cached = np.zeros((n, n))
        for k in range(n):
            cached[k, :] = basis.matrix(k, 0.0)[0] / math.factorial(k)
        cached.setflags(write=False)
        _MONO_CACHE[key] = cached
    return cached


_MONO_CACHE: dict = {}


class MonomialBasis(Basis):
    """φ_i(τ) = τ^i."""

    def eval_deriv(self, i: int, k: int, tau):
        tau = np.asarray(tau, dtype=float)
        if k > i:
            return np.zeros_like(tau)
        return (math.factorial(i) / math.factorial(i - k)) * tau ** (i - k)


class ChebyshevBasis(Basis):
    """Chebyshev polynomials of the first kind mapped to [0, 1]: φ_i(τ) = T_i(2τ − 1)."""

    def eval_deriv(self, i: int, k: int, tau):
        tau = np.asarray(tau, dtype=float)
        c = np.zeros(i + 1)
        c[i] = 1.0
        d = np.polynomial.chebyshev.chebder(c, k) if k else c
        return (2.0**k) * np.polynomial.chebyshev.chebval(2.0 * tau - 1.0, d)


class BernsteinBasis(Basis):
    """Bernstein polynomials of degree ``size − 1``: φ_i(τ) = C(n, i) τ^i (1 − τ)^(n − i)."""

    def eval_deriv(self, i: int, k: int, tau):
        tau = np.asarray(tau, dtype=float)
        n = self.size - 1
        coeffs = _bernstein_monomial(n)[:, i]
        poly = np.polynomial.Polynomial(coeffs).deriv(k) if k else np.polynomial.Polynomial(coeffs)
        return poly(tau)


@functools.cache
def _bernstein_monomial(n: int) -> np.ndarray:
    out = np.zeros((n + 1, n + 1))
    for i in range(n + 1):
        for j in range(n - i + 1):  # (1-τ)^(n-i) = Σ_j C(n-i, j) (-τ)^j
            out[i + j, i] = math.comb(n, i) * math.comb(n - i, j) * (-1.0) ** j
    return out


BASES: dict[str, type[Basis]] = {
    "monomial": MonomialBasis,
    "chebyshev": ChebyshevBasis,
    "bernstein": BernsteinBasis,
}
"""Every basis by name; tests run over all of them."""


@functools.cache
def gram_to_monomial(basis_name: str, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Linear map from a symmetric Gram matrix's upper triangle to monomial coefficients.

    For ``σ(τ) = z(τ)ᵀ X z(τ)`` with ``z`` the basis of ``size`` functions, returns
    ``(Mg, iu)`` with ``coeffs(σ) = Mg @ X[iu]`` (degree ``2·size − 2``), where ``iu`` lists
    the upper-triangle entries column by column, the order of Clarabel's PSD triangle cone.
    """
    basis = BASES[basis_name](size)
    C = basis.to_monomial()  # z(τ) = Cᵀ [1, τ, …]
    rows, cols = triu_colmajor(size)
    deg = 2 * size - 2
    Mg = np.zeros((deg + 1, len(rows)))
    for e, (i, j) in enumerate(zip(rows, cols, strict=True)):
        prod = np.convolve(C[:, i], C[:, j])
        Mg[: len(prod), e] = prod * (1.0 if i == j else 2.0)
    Mg.setflags(write=False)
    return Mg, (rows, cols)


@functools.cache
def triu_colmajor(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Row and column indices of an n×n upper triangle, column by column."""
    rows, cols = [], []
    for j in range(n):
        for i in range(j + 1):
            rows.append(i)
            cols.append(j)
    r, c = np.array(rows), np.array(cols)
    r.setflags(write=False)
    c.setflags(write=False)
    return r, c
