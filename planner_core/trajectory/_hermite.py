"""Derivative rows of polynomials on the normalised piece time τ ∈ [0, 1], and the Hermite
maps from end derivatives to coefficients: the one copy every program and closed form uses.

Coefficients are monomial, ascending powers of τ (``q(τ) = Σ q_k τ^k``).
"""

from __future__ import annotations

import functools
import math

import numpy as np


@functools.cache
def deriv_rows(deg: int, n: int, tau: float) -> np.ndarray:
    """Row r with r @ q = d^n/dτ^n (Σ q_k τ^k) at τ."""
    row = np.zeros(deg + 1)
    for k in range(n, deg + 1):
        row[k] = math.factorial(k) / math.factorial(k - n) * tau ** (k - n)
    row.setflags(write=False)
    return row


@functools.cache
def deriv_coeff_matrix(deg: int, n: int) -> np.ndarray:
    """(deg − n + 1, deg + 1) matrix mapping q to the monomial coefficients of q^(n)."""
    M = np.zeros((max(deg - n + 1, 1), deg + 1))
    for k in range(n, deg + 1):
        M[k - n, k] = math.factorial(k) / math.factorial(k - n)
    M.setflags(write=False)
    return M


@functools.cache
def sample_rows(deg: int, n_samples: int, derivative: int) -> np.ndarray:
    """(n_samples, deg + 1): rows r with r @ q = q^(derivative)(τ_k) at Chebyshev–Lobatto
    points τ_k (both ends included)."""
    if n_samples <= 2:
        taus = np.array([0.0, 1.0])
    else:
        taus = 0.5 * (1.0 - np.cos(np.pi * np.arange(n_samples) / (n_samples - 1)))
    rows = np.array([deriv_rows(deg, derivative, float(t)) for t in taus])
    rows.setflags(write=False)
    return rows


@functools.cache
def crackle_gram(deg: int) -> np.ndarray:
    """Q with qᵀQq = ∫₀¹ (d⁵q/dτ⁵)² dτ."""
    Q = np.zeros((deg + 1, deg + 1))
    for k in range(5, deg + 1):
        for m in range(5, deg + 1):
            fk = math.factorial(k) / math.factorial(k - 5)
            fm = math.factorial(m) / math.factorial(m - 5)
            Q[k, m] = fk * fm / (k + m - 9)
    Q.setflags(write=False)
    return Q


@functools.cache
def hermite_inverse(deg: int) -> np.ndarray:
    """H⁻¹ with q = H⁻¹ u for end data u = [q⁽ⁿ⁾(0), n ≤ m] + [q⁽ⁿ⁾(1), n ≤ m], m = (deg − 1)/2."""
    m = (deg - 1) // 2
    H = np.array([deriv_rows(deg, n, 0.0) for n in range(m + 1)] + [deriv_rows(deg, n, 1.0) for n in range(m + 1)])
    Hi = np.linalg.inv(H)
    Hi.setflags(write=False)
    return Hi
