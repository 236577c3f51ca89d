"""Nonnegativity certificates on [0, 1] (paper §V, docs/conventions.md §4).

A polynomial is nonnegative on [0, 1] iff (Lukács/Markov)
- degree 2d:     p = σ0 + τ(1 − τ) σ1,   σ0 = zᵀG0z (d+1 square), σ1 = zᵀG1z (d square)
- degree 2d + 1: p = τ σ0 + (1 − τ) σ1,  both (d+1) square,
with every Gram matrix PSD. The Gram vectors z use a Chebyshev basis on [0, 1] for
conditioning (any :mod:`planner_core.trajectory` basis works).
"""

from __future__ import annotations

import enum
import functools

import numpy as np

from ..trajectory._basis import BASES, gram_to_monomial
from ._conic import ConicBuilder

GRAM_BASIS = "chebyshev"
"""Basis of the Gram vectors z(τ)."""


class PieceConstraint(enum.Enum):
    """How a piece's velocity limit is imposed."""

    NONE = "none"
    KNOTS = "knots"
    """Velocity bounded at the piece ends only (the paper's fig. 4 QP): not a guarantee."""
    BOX = "box"
    MONOTONE = "monotone"
    SDSOS = "sdsos"
    DSOS = "dsos"



@functools.cache
def nonneg_certificate(degree: int) -> tuple[tuple[np.ndarray, int], ...]:
    """Multipliers and Gram sizes of the Lukács form of a degree-``degree`` polynomial ≥ 0."""
    if degree == 0:
        return ((np.array([1.0]), 1),)
    d, odd = divmod(degree, 2)
    if odd:
        return ((np.array([0.0, 1.0]), d + 1), (np.array([1.0, -1.0]), d + 1))
    out = [(np.array([1.0]), d + 1)]
    if d >= 1:
        out.append((np.array([0.0, 1.0, -1.0]), d))
    return tuple(out)


@functools.cache
def certificate_matrices(degree: int, basis: str = GRAM_BASIS) -> tuple[tuple[np.ndarray, int], ...]:
    """Per Gram block: ((degree+1, n_tri) map from its upper triangle to monomial coeffs, size)."""
    out = []
    for mult, size in nonneg_certificate(degree):
        Mg, _ = gram_to_monomial(basis, size)
        full = np.zeros((degree + 1, Mg.shape[1]))
        for e in range(Mg.shape[1]):
            prod = np.convolve(mult, Mg[:, e])
            full[: len(prod), e] = prod[: degree + 1]
        full.setflags(write=False)
        out.append((full, size))
    return tuple(out)


MATCH_BASIS = "chebyshev"
"""Basis in which the coefficient-matching equalities of a certificate are written."""


@functools.cache
def _matching_transform(degree: int) -> np.ndarray:
    """W with W @ (monomial coefficients) = coefficients in MATCH_BASIS (degree ``degree``)."""
    if MATCH_BASIS == "monomial":
        W = np.eye(degree + 1)
    else:
        W = np.linalg.inv(BASES[MATCH_BASIS](degree + 1).to_monomial())
    W.setflags(write=False)
    return W


@functools.cache
def _division(degree: int, k0: int, k1: int) -> tuple[np.ndarray, np.ndarray]:
    """(mult, D): mult = τ^k0 (1 − τ)^k1 and D with p = mult · (D @ p) for every p it divides."""
    mult = np.array([1.0])
    for _ in range(k0):
        mult = np.convolve(mult, [0.0, 1.0])
    for _ in range(k1):
        mult = np.convolve(mult, [1.0, -1.0])
    dr = degree - k0 - k1
    C = np.zeros((degree + 1, dr + 1))
    for j in range(dr + 1):
        C[j : j + len(mult), j] = mult
    D = np.linalg.pinv(C)
    mult.setflags(write=False)
    D.setflags(write=False)
    return mult, D


def add_nonneg_poly(
    b: ConicBuilder,
    idx: np.ndarray,
    M: np.ndarray,
    c0: np.ndarray,
    kind: PieceConstraint,
    roots: tuple[int, int] = (0, 0),
) -> None:
    """Certify ``c0 + M @ x[idx] ≥ 0`` on τ ∈ [0, 1] (monomial coefficients, ascending).

    ``kind`` picks the Gram cone: PSD (box/monotone), scaled diagonally dominant (SOCs) or
    diagonally dominant (linear). ``roots = (k0, k1)`` declares roots the polynomial has at
    τ = 0 and τ = 1 by construction (e.g. an acceleration that starts from rest): the
    certificate is then written for p / (τ^k0 (1 − τ)^k1), which keeps the SDP strictly
    feasible (facial reduction) instead of pinning Gram entries to zero.
    """
    degree = M.shape[0] - 1
    if roots != (0, 0):
        k0, k1 = roots
        _, D = _division(degree, k0, k1)
        M = D @ M
        c0 = D @ c0
        degree = M.shape[0] - 1
    neg_grams, sizes = _negated_grams(degree)
    g_all = b.add_vars(neg_grams.shape[1])  # every Gram block's triangle, block after block
    # c0 + M x − Σ full_j g_j = 0
    all_idx = np.concatenate([idx, g_all])
    Mrow = np.hstack([M, neg_grams])
    # match coefficients in a well-conditioned basis, not in monomials
    W = _matching_transform(degree)
    b.add_eq(all_idx, W @ Mrow, -(W @ c0))
    start = 0
    for size in sizes:
        n_tri = size * (size + 1) // 2
        _add_gram_cone(b, g_all[start:start + n_tri], size, kind)
        start += n_tri


@functools.cache
def _negated_grams(degree: int) -> tuple[np.ndarray, tuple[int, ...]]:
    """(−[full_1, full_2, …], sizes): the certificate's Gram maps side by side, negated (the
    columns ``add_nonneg_poly`` appends to M), built once per degree."""
    blocks = certificate_matrices(degree)
    out = np.hstack([-full for full, _ in blocks])
    out.setflags(write=False)
    return out, tuple(size for _, size in blocks)


def _add_gram_cone(b: ConicBuilder, g: np.ndarray, size: int, kind: PieceConstraint) -> None:
    if kind in (PieceConstraint.BOX, PieceConstraint.MONOTONE) or size == 1:
        b.add_psd(g, size)
        return
    # position of X[i, j] (i ≤ j) in the column-major upper triangle
    def pos(i, j):
        i, j = min(i, j), max(i, j)
        return j * (j + 1) // 2 + i

    if kind == PieceConstraint.DSOS:
        # X_ii ≥ Σ_{j≠i} u_ij, u_ij ≥ |X_ij|
        pairs = [(i, j) for j in range(size) for i in range(j)]
        u = b.add_vars(len(pairs))
        for k, (i, j) in enumerate(pairs):
            xij = g[pos(i, j)]
            b.add_le(np.array([xij, u[k]]), np.array([[1.0, -1.0], [-1.0, -1.0]]), np.zeros(2))
        for i in range(size):
            ks = [k for k, (a, c) in enumerate(pairs) if i in (a, c)]
            cols = np.concatenate([[g[pos(i, i)]], u[ks]])
            row = np.concatenate([[-1.0], np.ones(len(ks))])
            b.add_le(cols, row[None, :], np.zeros(1))
        return
    # SDSOS: X = Σ_{i<j} E_ij(M^ij), each 2×2 M^ij PSD ⇔ (a + c, a − c, 2 m) ∈ SOC
    pairs = [(i, j) for j in range(size) for i in range(j)]
    m = b.add_vars(3 * len(pairs))  # (a, c, off) per pair
    diag_terms: dict[int, list[int]] = {i: [] for i in range(size)}
    for k, (i, j) in enumerate(pairs):
        a, c, off = m[3 * k], m[3 * k + 1], m[3 * k + 2]
        diag_terms[i].append(a)
        diag_terms[j].append(c)
        # X_ij = off
        b.add_eq(np.array([g[pos(i, j)], off]), np.array([[1.0, -1.0]]), np.zeros(1))
        # SOC: [a + c; a − c; 2 off] — written as b − M x with b = 0
        b.add_soc(
            np.array([a, c, off]),
            -np.array([[1.0, 1.0, 0.0], [1.0, -1.0, 0.0], [0.0, 0.0, 2.0]]),
            np.zeros(3),
        )
    for i in range(size):
        cols = np.concatenate([[g[pos(i, i)]], diag_terms[i]])
        row = np.concatenate([[1.0], -np.ones(len(diag_terms[i]))])
        b.add_eq(cols, row[None, :], np.zeros(1))
