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
import warnings

import numpy as np

from ._basis import gram_to_monomial
from ._conic import ConicBuilder

GRAM_BASIS = "chebyshev"
"""Basis of the Gram vectors z(τ)."""

MARGIN = 1e-5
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


@functools.cache
def _deriv_rows(deg: int, n: int, tau: float) -> np.ndarray:
    """Row r with r @ q = d^n/dτ^n (Σ q_k τ^k) at τ."""
    row = np.zeros(deg + 1)
    for k in range(n, deg + 1):
        row[k] = math.factorial(k) / math.factorial(k - n) * tau ** (k - n)
    row.setflags(write=False)
    return row


@functools.cache
def _deriv_coeff_matrix(deg: int, n: int) -> np.ndarray:
    """(deg − n + 1, deg + 1) matrix mapping q to the monomial coefficients of q^(n)."""
    M = np.zeros((max(deg - n + 1, 1), deg + 1))
    for k in range(n, deg + 1):
        M[k - n, k] = math.factorial(k) / math.factorial(k - n)
    M.setflags(write=False)
    return M


RELAXATION_SAMPLES = 3
"""Velocity samples per piece (Chebyshev–Lobatto points in τ, both ends included: here the
ends and the midpoint) that bound a piece side without a certificate in the active-set
relaxation. Every sampled bound is implied by the continuous-time limit, so the program
stays a relaxation of the certified one; the samples make its solution land near where the
certified one does, so the first round names most piece sides that need a certificate.
More samples predict a little better but cost more than they save, most of all in the
isotropic program (2K rows per sample): on seeded 11-waypoint sets, with identical plans,
9 → 3 samples took box from 65 to 54 ms median (965 → 841 interior-point iterations on
16 sets) and the isotropic mode from 192–212 to 105–116 ms (449 → 359 on 12 sets); 2 or 4
samples were within noise of 3."""


@functools.cache
def _sample_rows(deg: int, n_samples: int, derivative: int) -> np.ndarray:
    """(n_samples, deg + 1): rows r with r @ q = q^(derivative)(τ_k) at Chebyshev–Lobatto
    points τ_k (both ends included)."""
    if n_samples <= 2:
        taus = np.array([0.0, 1.0])
    else:
        taus = 0.5 * (1.0 - np.cos(np.pi * np.arange(n_samples) / (n_samples - 1)))
    rows = np.array([_deriv_rows(deg, derivative, float(t)) for t in taus])
    rows.setflags(write=False)
    return rows


def _velocity_sample_rows(deg: int, n_samples: int) -> np.ndarray:
    """Rows giving q'(τ_k) at the relaxation's sample points."""
    return _sample_rows(deg, n_samples, 1)


def _accel_sample_rows(deg: int, n_samples: int) -> np.ndarray:
    """Rows giving q''(τ_k) at the same points."""
    return _sample_rows(deg, n_samples, 2)


@functools.cache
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
    from ._basis import BASES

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
    """Where one axis lives in the builder, and its scaling.

    Piece i's normalised monomial coefficients are ``q_i = maps[i] @ x[piece_idx[i]]``.
    """

    piece_idx: tuple[np.ndarray, ...]
    """Builder indices of the knot unknowns each piece depends on."""
    maps: tuple[np.ndarray, ...]
    """(deg + 1, len(piece_idx[i])) Hermite maps from those unknowns to coefficients."""
    p0: float
    """Position offset (the first waypoint's value)."""
    L: float
    """Position scale."""
    unconstrained_cost: float
    """Normalised crackle cost of the equality-constrained optimum."""
    q_unconstrained: tuple[np.ndarray, ...]
    """Per piece: coefficients of the equality-constrained optimum (no velocity limits)."""
    v_idx: np.ndarray | None = None
    """Builder indices of all knot unknowns, in the layout's order."""
    E: np.ndarray | None = None
    """The layout's equalities ``E v = e`` (waypoints, boundary derivatives, cubic joints)."""
    e: np.ndarray | None = None


def axis_scale(prob: AxisProblem) -> tuple[float, float]:
    vals = prob.knot_values[np.isfinite(prob.knot_values)]
    p0 = float(prob.knot_values[0]) if np.isfinite(prob.knot_values[0]) else 0.0
    span = float(np.max(np.abs(vals - p0))) if len(vals) else 0.0
    T = float(np.sum(prob.pieces.durations_s))
    L = max(span, prob.v_max * T / 4.0, 1e-6)
    return p0, L


@functools.cache
def _hermite_inverse(deg: int) -> np.ndarray:
    """H⁻¹ with q = H⁻¹ u for end data u = [q⁽ⁿ⁾(0), n ≤ m] + [q⁽ⁿ⁾(1), n ≤ m], m = (deg − 1)/2."""
    m = (deg - 1) // 2
    H = np.array([_deriv_rows(deg, n, 0.0) for n in range(m + 1)] + [_deriv_rows(deg, n, 1.0) for n in range(m + 1)])
    Hi = np.linalg.inv(H)
    Hi.setflags(write=False)
    return Hi


def _hermite_layout(prob: AxisProblem, t_ref: float):
    """Knot-derivative unknowns v, per-piece maps q_i = G_i v[cols_i], cost P, equalities E v = e."""
    pcs = prob.pieces
    T = pcs.durations_s
    r = prob.order
    n = pcs.n
    p0, L = axis_scale(prob)
    nv = (n + 1) * (r + 1)
    knot = np.arange(nv).reshape(n + 1, r + 1)
    extra = nv
    pieces = []
    E_rows: list[tuple[np.ndarray, np.ndarray, float]] = []
    P_blocks = []
    for i, deg in enumerate(pcs.degrees):
        m = (deg - 1) // 2
        rho = T[i] / t_ref
        entries = []
        for side, kn in ((0, knot[i]), (1, knot[i + 1])):
            for k in range(m + 1):
                row = side * (m + 1) + k
                if k <= r:
                    entries.append((row, int(kn[k]), rho**k))
                else:  # not shared with the neighbour (continuity order < 4): local unknown
                    entries.append((row, extra, rho**k))
                    extra += 1
        cols = np.array(sorted({e[1] for e in entries}))
        pos = {c: j for j, c in enumerate(cols)}
        u_map = np.zeros((2 * (m + 1), len(cols)))
        for row, c, val in entries:
            u_map[row, pos[c]] += val
        G = _hermite_inverse(deg) @ u_map
        pieces.append((cols, G))
        if deg >= 5:
            P_blocks.append((cols, (t_ref / T[i]) ** 9 * (G.T @ _crackle_gram(deg) @ G)))
        for kn, tau in ((knot[i], 0.0), (knot[i + 1], 1.0)):
            for k in range(m + 1, r + 1):  # a cubic's higher knot derivatives must agree with it
                E_rows.append((np.append(cols, kn[k]), np.append(_deriv_rows(deg, k, tau) @ G, -(rho**k)), 0.0))
    for k in range(1, r + 1):
        E_rows.append((np.array([knot[0, k]]), np.ones(1), prob.start[k - 1] * t_ref**k / L))
        E_rows.append((np.array([knot[n, k]]), np.ones(1), prob.end[k - 1] * t_ref**k / L))
    for j, val in enumerate(prob.knot_values):
        if np.isfinite(val):
            k = n if j == len(prob.knot_values) - 1 else int(np.searchsorted(pcs.segment, j, side="left"))
            E_rows.append((np.array([knot[k, 0]]), np.ones(1), (val - p0) / L))
    nv = extra
    P = np.zeros((nv, nv))
    for cols, Q in P_blocks:
        P[np.ix_(cols, cols)] += Q
    E = np.zeros((len(E_rows), nv))
    e = np.zeros(len(E_rows))
    for k, (cols, vals, rhs) in enumerate(E_rows):
        np.add.at(E[k], cols, vals)
        e[k] = rhs
    return pieces, P, E, e, p0, L


@dataclasses.dataclass(frozen=True)
class AxisPrep:
    """The solver-independent part of one axis's program (reused across active-set rounds)."""

    pieces: tuple
    """Per piece: (knot-unknown indices, Hermite map to normalised coefficients)."""
    E: np.ndarray
    """Equality rows on the knot unknowns (waypoints, boundary derivatives, cruise cubics)."""
    e: np.ndarray
    R: np.ndarray
    """Upper-triangular factor of the (normalised) crackle Hessian: cost = ‖R v‖²."""
    p0: float
    L: float
    j_star: float
    v_star: np.ndarray
    """Knot unknowns of the equality-constrained optimum."""
    P: np.ndarray
    """The normalised crackle Hessian on the knot unknowns."""
    blocks: dict = dataclasses.field(default_factory=dict, compare=False, repr=False)
    """Memo of constraint blocks that every active-set round of this axis shares."""


def prepare_axis(prob: AxisProblem, t_ref: float) -> AxisPrep:
    pieces, P, E, e, p0, L = _hermite_layout(prob, t_ref)
    v_star, j_star = _equality_optimum(P, E, e)
    return AxisPrep(tuple(pieces), E, e, _factor(P, j_star), p0, L, j_star, v_star, P)


def reweighted(prep: AxisPrep, weight: float, norm: float) -> AxisPrep:
    """The same axis with cost ``weight · J / norm`` (programs that couple axes share one norm)."""
    return dataclasses.replace(prep, R=_factor(prep.P * weight, norm), blocks={})


RIDGE = 1e-7
"""Absolute ridge on the normalised cost (whose optimum is O(1) in O(1) unknowns): it
perturbs the optimal cost by ~1e-5 relative and keeps directions the crackle cannot see
(e.g. a free yaw between cruise cubics) from leaving the solver a flat objective."""


def _factor(P: np.ndarray, norm: float) -> np.ndarray:
    """Upper-triangular R with RᵀR = P / norm + RIDGE·I, band kept exact."""
    nv = P.shape[0]
    if not norm > 1e-12:
        # no crackle is needed (a stationary or crackle-free axis): the normalised unknowns
        # are O(1) by construction, so the raw cost is O(1) too. (Comparing j* with the
        # largest diagonal instead, as before, misfired on plans whose piece durations differ
        # tenfold: the diagonal spans ~1e14 there, the cost was divided by it, the solver saw
        # an objective of 1e-6 below its ridge and tolerance, and the crackle came out up to
        # 2.4× the optimum.)
        norm = 1.0
    Pr = P / norm
    lam = max(float(np.max(np.diag(Pr))) if nv else 1.0, 1e-300)
    R = np.linalg.cholesky(Pr + (RIDGE + 1e-12 * lam) * np.eye(nv)).T
    R[np.abs(R) < 1e-14 * np.sqrt(lam)] = 0.0
    return R


def build_axis(
    b: ConicBuilder,
    prob: AxisProblem,
    constraint: PieceConstraint,
    t_ref: float,
    *,
    prep: AxisPrep | None = None,
    sos_pieces: frozenset[tuple[int, int]] | None = None,
    accel_sides: frozenset[tuple[int, int]] | None = None,
    monotone_pieces: frozenset[int] | None = None,
) -> AxisVariables:
    """Add one axis: knot unknowns, the factored crackle cost and the velocity certificates.

    Formulation (each step is what keeps an interior-point solver accurate here):
    1. Unknowns are the derivatives 0..r at every piece junction (knot), in units of L and a
       global time unit t_ref; each piece is the Hermite interpolant of its two knots, so
       C^r continuity holds by construction (the knot-derivative form of Richter, Bry &
       Roy). A coefficient formulation chains C⁴ rows through every piece, and its KKT
       system stalls Clarabel ("AlmostSolved") on plans of a few dozen pieces.
    2. The crackle cost, normalised by the equality-constrained optimum J*, enters as
       ‖y‖² with y = R v, R the banded Cholesky factor: the objective the solver sees is
       perfectly conditioned, and the program stays sparse.
    3. ``sos_pieces`` (None: every piece, both sides) holds (piece, side) pairs that get a
       continuous-time certificate: side +1 certifies v ≤ v_max, side −1 certifies
       v ≥ −v_max. A side without a certificate is bounded at ``RELAXATION_SAMPLES``
       points of its piece (an active-set relaxation, see
       :func:`planner_core._plan._solve_axis`); with ``constraint=KNOTS`` the pieces get
       their end velocities bounded only (the planar program adds its own certificates).
    4. ``accel_sides``, with ``prob.a_max``: the same for |S̈| ≤ a_max (None: every piece,
       both sides, certified).
    5. ``monotone_pieces``, in monotone mode (None: every piece): the pieces that get the
       mode's certificates; the others are bounded at the relaxation's samples only (the
       velocity on both sides and, on a signed nonic, sign·S̈ ≥ 0), plus their end
       velocities. Every sampled row is implied by the piece's certificate.
    """
    prep = prep or prepare_axis(prob, t_ref)
    R = prep.R
    nv = R.shape[0]
    v = b.add_vars(nv)
    y = b.add_vars(nv)
    b.add_quadratic(y, 2.0 * np.eye(nv))
    b.add_eq(np.concatenate([v, y]), np.hstack([R, -np.eye(nv)]), np.zeros(nv))
    if prep.E.shape[0]:
        b.add_eq(v, prep.E, prep.e)
    pcs = prob.pieces
    T = pcs.durations_s
    L = prep.L
    idxs = tuple(v[cols] for cols, _ in prep.pieces)
    maps = tuple(G for _, G in prep.pieces)
    zero = None
    if sos_pieces is not None and constraint in (PieceConstraint.BOX, PieceConstraint.SDSOS, PieceConstraint.DSOS):
        # the active-set rounds: every side sampled (one memoised block), the chosen sides
        # certified on top (their samples are implied by the certificate, so redundant)
        rr, cc, vals, rhs, owner = _sampled_block(prep, prob)
        if sos_pieces:  # drop the samples of certified sides (implied by the certificate)
            n = pcs.n
            certified = np.zeros(2 * n, bool)
            certified[[2 * i + (0 if side > 0 else 1) for i, side in sos_pieces]] = True
            keep_row = ~certified[owner]
            new_row = np.cumsum(keep_row) - 1
            keep = keep_row[rr]
            rr, cc, vals, rhs = new_row[rr[keep]], cc[keep], vals[keep], rhs[keep_row]
        b.add_le_triplets(rr, v[cc], vals, rhs)
        kind = PieceConstraint.BOX if constraint == PieceConstraint.BOX else constraint
        for i, side in sorted(sos_pieces):
            d = pcs.degrees[i]
            M1 = _deriv_coeff_matrix(d, 1) @ maps[i]
            # in units of the piece's limit, so the solver's tolerance is relative to it
            unit = prob.v_max * T[i] / L
            c0 = np.zeros(M1.shape[0])
            c0[0] = 1.0 - MARGIN
            add_nonneg_poly(b, idxs[i], -side * M1 / unit, c0, kind)
    elif constraint == PieceConstraint.MONOTONE and monotone_pieces is not None:
        for i, d in enumerate(pcs.degrees):
            unit = prob.v_max * T[i] / L
            G = maps[i] / unit
            if i in monotone_pieces:
                _velocity_limit(b, idxs[i], np.zeros(d + 1), G, d, 1.0 - MARGIN, constraint,
                                int(pcs.accel_sign[i]), prob, i)
                continue
            Mv = _velocity_sample_rows(d, RELAXATION_SAMPLES) @ G
            rows, rhs = [Mv, -Mv], [np.full(2 * Mv.shape[0], 1.0 - MARGIN)]
            if monotone_piece(prob, i):  # −sign·q''(τ_k) ≤ 0
                rows.append(-int(pcs.accel_sign[i]) * (_accel_sample_rows(d, RELAXATION_SAMPLES) @ G))
                rhs.append(np.zeros(Mv.shape[0]))
            b.add_le(idxs[i], np.vstack(rows), np.concatenate(rhs))
    elif constraint != PieceConstraint.NONE:
        for i, d in enumerate(pcs.degrees):
            unit = prob.v_max * T[i] / L
            zero = np.zeros(d + 1)
            # every piece certified on both sides, or (an active set of another kind, e.g.
            # the planar program's axes) the piece-end velocities bounded only
            kind = constraint if sos_pieces is None else PieceConstraint.KNOTS
            _velocity_limit(b, idxs[i], zero, maps[i] / unit, d, 1.0 - MARGIN, kind, int(pcs.accel_sign[i]), prob, i)
    if prob.a_max is not None:
        # |q''| ≤ a_max on every piece (accel_sides None), or, in the active-set rounds, a
        # certificate on the (piece, side) pairs of ``accel_sides`` and the acceleration
        # bounded at the relaxation's samples elsewhere (implied by the limit, as for v)
        kind = constraint if constraint in (PieceConstraint.SDSOS, PieceConstraint.DSOS) else PieceConstraint.BOX
        for i, d in enumerate(pcs.degrees):
            # in units of the piece's limit (a_max·T_i²/L)
            M2 = _deriv_coeff_matrix(d, 2) @ maps[i] / (prob.a_max * T[i] ** 2 / L)
            c0 = np.zeros(M2.shape[0])
            c0[0] = 1.0 - MARGIN
            sides = (1, -1) if accel_sides is None else tuple(sd for sd in (1, -1) if (i, sd) in accel_sides)
            for sd in sides:
                add_nonneg_poly(b, idxs[i], -sd * M2, c0, kind)
            if accel_sides is not None and len(sides) < 2:
                Ms = _accel_sample_rows(d, RELAXATION_SAMPLES) @ maps[i] / (prob.a_max * T[i] ** 2 / L)
                rows = [sd * Ms for sd in (1, -1) if sd not in sides]
                b.add_le(idxs[i], np.vstack(rows), np.full(Ms.shape[0] * len(rows), 1.0 - MARGIN))
    q_unc = tuple(G @ prep.v_star[cols] for cols, G in prep.pieces)
    return AxisVariables(idxs, maps, prep.p0, L, prep.j_star, q_unc, v, prep.E, prep.e)


def _sampled_block(prep: AxisPrep, prob: AxisProblem):
    """Triplets (rows, knot-unknown columns, values, rhs) of ±q'(τ_k) ≤ β at the
    relaxation's sample points of every piece, both sides, and each row's owner
    2·piece + (0 for the upper side, 1 for the lower) (memoised on ``prep``)."""
    key = ("sampled", RELAXATION_SAMPLES)
    hit = prep.blocks.get(key)
    if hit is not None:
        return hit
    T = prob.pieces.durations_s
    rr, cc, vals, rhs, owner = [], [], [], [], []
    row = 0
    for i, ((cols, G), d) in enumerate(zip(prep.pieces, prob.pieces.degrees, strict=True)):
        # in units of the piece's limit (v_max·T_i/L), like its certificates
        Ms = _velocity_sample_rows(d, RELAXATION_SAMPLES) @ G / (prob.v_max * T[i] / prep.L)
        beta = 1.0 - MARGIN
        ns, nc = Ms.shape
        for k, sgn in enumerate((1.0, -1.0)):
            rr.append(np.repeat(np.arange(row, row + ns), nc))
            cc.append(np.tile(cols, ns))
            vals.append(sgn * Ms.ravel())
            rhs.append(np.full(ns, beta))
            owner.append(np.full(ns, 2 * i + k))
            row += ns
    out = (np.concatenate(rr), np.concatenate(cc), np.concatenate(vals), np.concatenate(rhs), np.concatenate(owner))
    keep = out[2] != 0.0
    out = (out[0][keep], out[1][keep], out[2][keep], out[3], out[4])
    prep.blocks[key] = out
    return out


def _equality_optimum(P: np.ndarray, E: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, float]:
    """argmin vᵀPv s.t. Ev = e: one dense KKT solve (a 1e-12 relative ridge makes directions
    the crackle cannot see well defined), with iterative refinement; least squares if the
    equalities are dependent."""
    nv, m = P.shape[0], E.shape[0]
    ridge = 1e-12 * max(float(np.max(np.diag(P), initial=0.0)), 1e-300)
    K = np.zeros((nv + m, nv + m))
    K[:nv, :nv] = P + ridge * np.eye(nv)
    K[:nv, nv:] = E.T
    K[nv:, :nv] = E
    rhs = np.concatenate([np.zeros(nv), e])
    import scipy.linalg as sla

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", sla.LinAlgWarning)  # singular: least squares below
            lu = sla.lu_factor(K, check_finite=False)
        sol = sla.lu_solve(lu, rhs, check_finite=False)
        for _ in range(2):
            sol = sol + sla.lu_solve(lu, rhs - K @ sol, check_finite=False)
        if not np.all(np.isfinite(sol)):
            raise np.linalg.LinAlgError
    except (np.linalg.LinAlgError, ValueError, sla.LinAlgWarning):
        # dependent equalities (e.g. a boundary derivative also fixed by a cubic joint):
        # the null-space method, E v = e exactly and the cost minimised over the rest
        U, sv, Vt = np.linalg.svd(E)
        rank = int(np.sum(sv > 1e-12 * max(sv.max(initial=0.0), 1e-300)))
        v_p = Vt[:rank].T @ ((U[:, :rank].T @ e) / sv[:rank])
        N = Vt[rank:].T
        H = N.T @ (P + ridge * np.eye(nv)) @ N
        z = -np.linalg.solve(H, N.T @ (P @ v_p)) if N.shape[1] else np.zeros(0)
        sol = np.concatenate([v_p + N @ z, np.zeros(m)])
    v = sol[:nv]
    return v, float(v @ P @ v)


def monotone_piece(prob: AxisProblem, i: int) -> bool:
    """Whether the monotone mode certifies piece i by the sign of its acceleration (a nonic
    with an allocation sign, unless a fixed boundary acceleration has the other sign, which
    would make that certificate infeasible); the others get box certificates."""
    sign = int(prob.pieces.accel_sign[i])
    if prob.pieces.degrees[i] < 4 or sign == 0:
        return False
    if i == 0 and prob.order >= 2 and prob.start[1] * sign < 0:
        return False
    return not (i == prob.pieces.n - 1 and prob.order >= 2 and prob.end[1] * sign < 0)


def _velocity_limit(b, w_idx, q0, Bq, deg, beta, constraint, sign, prob: AxisProblem, i: int) -> None:
    """|q'(τ)| ≤ β on [0, 1] for q = q0 + Bq w (``KNOTS``: at the piece ends only)."""
    M1 = _deriv_coeff_matrix(deg, 1)
    ends = np.array([_deriv_rows(deg, 1, 0.0), _deriv_rows(deg, 1, 1.0)])
    if constraint == PieceConstraint.KNOTS:
        Me = ends @ Bq
        b.add_le(w_idx, np.vstack([Me, -Me]), np.concatenate([beta - ends @ q0, beta + ends @ q0]))
        return
    use_monotone = constraint == PieceConstraint.MONOTONE and monotone_piece(prob, i)
    if use_monotone:
        M2 = _deriv_coeff_matrix(deg, 2)
        roots = (_rest_order(prob.start, prob.order) if i == 0 else 0,
                 _rest_order(prob.end, prob.order) if i == prob.pieces.n - 1 else 0)
        add_nonneg_poly(b, w_idx, sign * (M2 @ Bq), sign * (M2 @ q0), PieceConstraint.MONOTONE, roots)
        Me = ends @ Bq
        b.add_le(w_idx, np.vstack([Me, -Me]), np.concatenate([beta - ends @ q0, beta + ends @ q0]))
        return
    kind = PieceConstraint.BOX if constraint in (PieceConstraint.MONOTONE, PieceConstraint.BOX) else constraint
    c0 = np.zeros(M1.shape[0])
    c0[0] = beta
    add_nonneg_poly(b, w_idx, -(M1 @ Bq), c0 - M1 @ q0, kind)  # β − q' ≥ 0
    add_nonneg_poly(b, w_idx, M1 @ Bq, c0 + M1 @ q0, kind)  # β + q' ≥ 0


def _rest_order(bd: np.ndarray, order: int) -> int:
    """Multiplicity of the root of S̈ at a boundary: the leading run of zero derivatives ≥ 2."""
    k = 0
    for n in range(2, order + 1):
        if bd[n - 1] != 0.0:
            break
        k += 1
    return k


def extract_axis(x: np.ndarray | None, av: AxisVariables, pieces: AxisPieces) -> np.ndarray:
    """(n, 10) physical coefficients (ascending powers of t − t0, seconds), zero padded.

    ``x=None`` gives the equality-constrained (unconstrained-velocity) optimum.
    """
    if x is not None and av.v_idx is not None and av.E is not None and av.E.shape[0]:
        x = polish_equalities(x, av)
    out = np.zeros((pieces.n, 10))
    for i, d in enumerate(pieces.degrees):
        q = av.q_unconstrained[i] if x is None else av.maps[i] @ x[av.piece_idx[i]]
        out[i, : d + 1] = av.L * q / pieces.durations_s[i] ** np.arange(d + 1)
    out[:, 0] += av.p0
    return out


def polish_equalities(x: np.ndarray, av: AxisVariables) -> np.ndarray:
    """x with its knot unknowns moved by the least-norm step onto ``E v = e``.

    An interior-point solution meets the equalities only to the solver's feasibility
    tolerance (1e-7 of the normalised problem): waypoints and the C⁴ joints of the cubic
    pieces would be off by that much. The step is of that size too, far inside the
    certified limits' margin; the exact certification runs on the polished plan.
    """
    v = x[av.v_idx]
    r = av.E @ v - av.e
    if np.abs(r).max(initial=0.0) <= 1e-13:  # already exact (Clarabel's presolve often is)
        return x
    step = np.linalg.lstsq(av.E, r, rcond=None)[0]
    out = np.array(x, float, copy=True)
    out[av.v_idx] = v - step
    return out


def unconstrained_coeffs(prep: AxisPrep, pieces: AxisPieces) -> np.ndarray:
    """(n, 10) physical coefficients of the equality-constrained optimum (no velocity limits)."""
    out = np.zeros((pieces.n, 10))
    for i, ((cols, G), d) in enumerate(zip(prep.pieces, pieces.degrees, strict=True)):
        out[i, : d + 1] = prep.L * (G @ prep.v_star[cols]) / pieces.durations_s[i] ** np.arange(d + 1)
    out[:, 0] += prep.p0
    return out
