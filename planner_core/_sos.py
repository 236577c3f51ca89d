"""The per-axis minimum-crackle program with sum-of-squares velocity certificates (paper §V).

Each piece ``i`` of one flat output is stored in normalised time τ = (t − t0)/T_i ∈ [0, 1]
and normalised position: ``S(t) = p0 + L · Σ_k q_k τ^k``. In those units the velocity
limit of piece i reads ``|dq/dτ| ≤ β_i = v_max T_i / L``.

A polynomial is nonnegative on [0, 1] iff (Lukács/Markov, NOTES §4)
- degree 2d:     p = σ0 + τ(1 − τ) σ1,   σ0 = zᵀG0z (d+1 square), σ1 = zᵀG1z (d square)
- degree 2d + 1: p = τ σ0 + (1 − τ) σ1,  both (d+1) square,
with every Gram matrix PSD. The Gram vectors z use a Chebyshev basis on [0, 1] for
conditioning (any :mod:`planner_core._basis` basis works).
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math

import numpy as np

from ._basis import gram_to_monomial
from ._conic import ConicBuilder

GRAM_BASIS = "chebyshev"
"""Basis of the Gram vectors z(τ)."""

MARGIN = 1e-6
"""Relative tightening of every certified limit, so the solver's own tolerance cannot
push the certified plan past the 1 + 1e-6 acceptance threshold."""


class PieceConstraint(enum.Enum):
    """How a piece's velocity limit is imposed."""

    NONE = "none"
    KNOTS = "knots"
    """Velocity bounded at the piece ends only (the paper's fig. 4 QP): not a guarantee."""
    BOX = "box"
    MONOTONE = "monotone"
    SDSOS = "sdsos"
    DSOS = "dsos"


@dataclasses.dataclass(frozen=True)
class AxisPieces:
    """The piece structure of one flat output."""

    durations_s: np.ndarray
    """(n,) piece durations, seconds."""
    degrees: tuple[int, ...]
    """Polynomial degree per piece (9: nonic, 3: cubic)."""
    segment: np.ndarray
    """(n,) index of the waypoint segment each piece belongs to."""
    accel_sign: np.ndarray
    """(n,) sign of the time allocation's acceleration on each piece (0: none/unknown)."""

    @property
    def n(self) -> int:
        return len(self.degrees)


@dataclasses.dataclass(frozen=True)
class AxisProblem:
    """One flat output's data."""

    pieces: AxisPieces
    knot_values: np.ndarray
    """(n_waypoints,) flat position at each waypoint; NaN where free."""
    start: np.ndarray
    """(r,) derivatives 1..r at the start (physical units)."""
    end: np.ndarray
    """(r,) derivatives 1..r at the end."""
    v_max: float
    """Velocity limit, units/s."""
    order: int = 4
    """Continuity order r."""
    a_max: float | None = None
    """Certified acceleration limit (``accel_limit=guaranteed``), units/s², or None."""


@functools.lru_cache(maxsize=None)
def _deriv_rows(deg: int, n: int, tau: float) -> np.ndarray:
    """Row r with r @ q = d^n/dτ^n (Σ q_k τ^k) at τ."""
    row = np.zeros(deg + 1)
    for k in range(n, deg + 1):
        row[k] = math.factorial(k) / math.factorial(k - n) * tau ** (k - n)
    row.setflags(write=False)
    return row


@functools.lru_cache(maxsize=None)
def _deriv_coeff_matrix(deg: int, n: int) -> np.ndarray:
    """(deg − n + 1, deg + 1) matrix mapping q to the monomial coefficients of q^(n)."""
    M = np.zeros((max(deg - n + 1, 1), deg + 1))
    for k in range(n, deg + 1):
        M[k - n, k] = math.factorial(k) / math.factorial(k - n)
    M.setflags(write=False)
    return M


@functools.lru_cache(maxsize=None)
def _crackle_gram(deg: int) -> np.ndarray:
    """Q with qᵀQq = ∫₀¹ (d⁵q/dτ⁵)² dτ."""
    Q = np.zeros((deg + 1, deg + 1))
    for k in range(5, deg + 1):
        for m in range(5, deg + 1):
            fk = math.factorial(k) / math.factorial(k - 5)
            fm = math.factorial(m) / math.factorial(m - 5)
            Q[k, m] = fk * fm / (k + m - 9)
    Q.setflags(write=False)
    return Q


@functools.lru_cache(maxsize=None)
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


@functools.lru_cache(maxsize=None)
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


@functools.lru_cache(maxsize=None)
def _matching_transform(degree: int) -> np.ndarray:
    """W with W @ (monomial coefficients) = coefficients in MATCH_BASIS (degree ``degree``)."""
    from ._basis import BASES

    if MATCH_BASIS == "monomial":
        W = np.eye(degree + 1)
    else:
        W = np.linalg.inv(BASES[MATCH_BASIS](degree + 1).to_monomial())
    W.setflags(write=False)
    return W


def add_nonneg_poly(
    b: ConicBuilder, idx: np.ndarray, M: np.ndarray, c0: np.ndarray, kind: PieceConstraint
) -> None:
    """Certify ``c0 + M @ x[idx] ≥ 0`` on τ ∈ [0, 1] (monomial coefficients, ascending).

    ``kind`` picks the Gram cone: PSD (box/monotone), scaled diagonally dominant (SOCs) or
    diagonally dominant (linear).
    """
    degree = M.shape[0] - 1
    blocks = certificate_matrices(degree)
    gram_cols = []
    gram_idx = []
    for full, size in blocks:
        g = b.add_vars(full.shape[1])
        gram_idx.append((g, size))
        gram_cols.append((g, full))
    # c0 + M x − Σ full_j g_j = 0
    all_idx = np.concatenate([idx] + [g for g, _ in gram_cols])
    Mrow = np.hstack([M] + [-full for _, full in gram_cols])
    # match coefficients in a well-conditioned basis, not in monomials
    W = _matching_transform(degree)
    b.add_eq(all_idx, W @ Mrow, -(W @ c0))
    for g, size in gram_idx:
        _add_gram_cone(b, g, size, kind)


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


@dataclasses.dataclass(frozen=True)
class AxisVariables:
    """Where one axis lives in the builder, and its scaling."""

    piece_idx: tuple[np.ndarray, ...]
    """Variable indices of each piece's normalised coefficients."""
    p0: float
    """Position offset (the first waypoint's value)."""
    L: float
    """Position scale."""


def axis_scale(prob: AxisProblem) -> tuple[float, float]:
    vals = prob.knot_values[np.isfinite(prob.knot_values)]
    p0 = float(prob.knot_values[0]) if np.isfinite(prob.knot_values[0]) else 0.0
    span = float(np.max(np.abs(vals - p0))) if len(vals) else 0.0
    T = float(np.sum(prob.pieces.durations_s))
    L = max(span, prob.v_max * T / 4.0, 1e-6)
    return p0, L


def build_axis(
    b: ConicBuilder, prob: AxisProblem, constraint: PieceConstraint, t_ref: float, cost_scale: float = 1.0
) -> AxisVariables:
    """Add one axis's variables, cost, continuity, waypoints and velocity certificates.

    ``cost_scale`` multiplies the (already time-normalised) crackle cost; callers pass the
    reciprocal of the equality-constrained optimum so the interior-point solver sees an O(1)
    objective (an unscaled 1e4 objective stalls Clarabel).
    """
    pcs = prob.pieces
    T = pcs.durations_s
    r = prob.order
    p0, L = axis_scale(prob)
    idx = tuple(b.add_vars(d + 1) for d in pcs.degrees)

    # cost: Σ (L² / T^9) ∫(q⁽⁵⁾)² dτ, scaled by t_ref^9 / L² for conditioning
    for i, d in enumerate(pcs.degrees):
        if d >= 5:
            b.add_quadratic(idx[i], 2.0 * cost_scale * (t_ref / T[i]) ** 9 * _crackle_gram(d))

    # boundary derivatives and positions
    last = pcs.n - 1
    b.add_eq(idx[0], _deriv_rows(pcs.degrees[0], 0, 0.0)[None, :], [(prob.knot_values[0] - p0) / L])
    for n in range(1, r + 1):
        b.add_eq(idx[0], _deriv_rows(pcs.degrees[0], n, 0.0)[None, :], [prob.start[n - 1] * T[0] ** n / L])
        b.add_eq(idx[last], _deriv_rows(pcs.degrees[last], n, 1.0)[None, :], [prob.end[n - 1] * T[last] ** n / L])
    if np.isfinite(prob.knot_values[-1]):
        b.add_eq(idx[last], _deriv_rows(pcs.degrees[last], 0, 1.0)[None, :], [(prob.knot_values[-1] - p0) / L])

    # continuity C^r at junctions
    for i in range(pcs.n - 1):
        di, dj = pcs.degrees[i], pcs.degrees[i + 1]
        tmin = min(T[i], T[i + 1])
        cols = np.concatenate([idx[i], idx[i + 1]])
        rows = []
        for n in range(r + 1):
            rows.append(
                np.concatenate(
                    [(tmin / T[i]) ** n * _deriv_rows(di, n, 1.0), -((tmin / T[i + 1]) ** n) * _deriv_rows(dj, n, 0.0)]
                )
            )
        b.add_eq(cols, np.array(rows), np.zeros(r + 1))

    # interior waypoints: position at the start of the first piece of their segment
    for j in range(1, len(prob.knot_values) - 1):
        if not np.isfinite(prob.knot_values[j]):
            continue
        first = int(np.searchsorted(pcs.segment, j, side="left"))
        b.add_eq(idx[first], _deriv_rows(pcs.degrees[first], 0, 0.0)[None, :], [(prob.knot_values[j] - p0) / L])

    # velocity limits
    if constraint != PieceConstraint.NONE:
        for i, d in enumerate(pcs.degrees):
            beta = prob.v_max * T[i] / L * (1.0 - MARGIN)
            _velocity_limit(b, idx[i], d, beta, constraint, int(pcs.accel_sign[i]), prob, i)
    if prob.a_max is not None:
        for i, d in enumerate(pcs.degrees):
            alpha = prob.a_max * T[i] ** 2 / L * (1.0 - MARGIN)
            M2 = _deriv_coeff_matrix(d, 2)
            kind = constraint if constraint in (PieceConstraint.SDSOS, PieceConstraint.DSOS) else PieceConstraint.BOX
            c0 = np.zeros(M2.shape[0])
            c0[0] = alpha
            add_nonneg_poly(b, idx[i], -M2, c0, kind)
            add_nonneg_poly(b, idx[i], M2, c0, kind)
    return AxisVariables(idx, p0, L)


def _velocity_limit(b, idx, deg, beta, constraint, sign, prob: AxisProblem, i: int) -> None:
    M1 = _deriv_coeff_matrix(deg, 1)
    if constraint == PieceConstraint.KNOTS:
        rows = np.array([_deriv_rows(deg, 1, 0.0), _deriv_rows(deg, 1, 1.0)])
        b.add_le(idx, np.vstack([rows, -rows]), np.full(4, beta))
        return
    use_monotone = constraint == PieceConstraint.MONOTONE and deg >= 4 and sign != 0
    if use_monotone:
        # a fixed boundary acceleration of the other sign would make the certificate infeasible
        pcs = prob.pieces
        if i == 0 and prob.order >= 2 and prob.start[1] * sign < 0:
            use_monotone = False
        if i == pcs.n - 1 and prob.order >= 2 and prob.end[1] * sign < 0:
            use_monotone = False
    if use_monotone:
        M2 = _deriv_coeff_matrix(deg, 2)
        add_nonneg_poly(b, idx, sign * M2, np.zeros(M2.shape[0]), PieceConstraint.MONOTONE)
        rows = np.array([_deriv_rows(deg, 1, 0.0), _deriv_rows(deg, 1, 1.0)])
        b.add_le(idx, np.vstack([rows, -rows]), np.full(4, beta))
        return
    kind = PieceConstraint.BOX if constraint in (PieceConstraint.MONOTONE, PieceConstraint.BOX) else constraint
    c0 = np.zeros(M1.shape[0])
    c0[0] = beta
    add_nonneg_poly(b, idx, -M1, c0, kind)  # β − q' ≥ 0
    add_nonneg_poly(b, idx, M1, c0, kind)  # β + q' ≥ 0


def extract_axis(x: np.ndarray, av: AxisVariables, pieces: AxisPieces) -> np.ndarray:
    """(n, 10) physical coefficients (ascending powers of t − t0, seconds), zero padded."""
    out = np.zeros((pieces.n, 10))
    for i, d in enumerate(pieces.degrees):
        q = x[av.piece_idx[i]]
        out[i, : d + 1] = av.L * q / pieces.durations_s[i] ** np.arange(d + 1)
    out[:, 0] += av.p0
    return out


def equality_qp(prob: AxisProblem, t_ref: float) -> tuple[float, np.ndarray, AxisVariables]:
    """The equality-constrained minimum-crackle optimum (no velocity limit), by a sparse KKT solve.

    Returns (cost in the normalised units of :func:`build_axis` with ``cost_scale=1``, x, layout).
    """
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    b = ConicBuilder()
    av = build_axis(b, prob, PieceConstraint.NONE, t_ref)
    P, _, A, rhs, _ = b.assemble()
    Pf = (P + P.T - sp.diags(P.diagonal())).tocsc()
    m = A.shape[0]
    K = sp.bmat([[Pf, A.T], [A, None]], format="csc")
    rhs_full = np.concatenate([np.zeros(b.n), rhs])
    lu = spla.splu(K)
    sol = lu.solve(rhs_full)
    for _ in range(3):  # iterative refinement: the KKT matrix is badly scaled by nature
        res = rhs_full - K @ sol
        if np.max(np.abs(res)) <= 1e-14 * max(1.0, np.max(np.abs(rhs_full))):
            break
        sol = sol + lu.solve(res)
    x = sol[: b.n]
    return float(0.5 * x @ (Pf @ x)), x, av
