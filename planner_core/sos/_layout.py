"""One flat output's program data: the knot-derivative layout, its Hermite maps, the
factored crackle cost and the equality-constrained optimum (no velocity limits).

Each piece ``i`` of one flat output is stored in normalised time τ = (t − t0)/T_i ∈ [0, 1]
and normalised position: ``S(t) = p0 + L · Σ_k q_k τ^k``. In those units the velocity
limit of piece i reads ``|dq/dτ| ≤ β_i = v_max T_i / L``.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np

from ..trajectory._hermite import crackle_gram, deriv_rows, hermite_inverse
from ..trajectory._pieces import AxisPieces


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



def axis_scale(prob: AxisProblem) -> tuple[float, float]:
    vals = prob.knot_values[np.isfinite(prob.knot_values)]
    p0 = float(prob.knot_values[0]) if np.isfinite(prob.knot_values[0]) else 0.0
    span = float(np.max(np.abs(vals - p0))) if len(vals) else 0.0
    T = float(np.sum(prob.pieces.durations_s))
    L = max(span, prob.v_max * T / 4.0, 1e-6)
    return p0, L


KNOT_UNIT_SPAN = 30.0
"""A knot's time unit stays the global t_ref unless that is more than this factor from the
geometric mean of the knot's two pieces (then it moves to within the factor)."""

KNOT_UNIT_SPAN_RETRY = 10.0
"""The span of a stalled axis's second attempt (``_active_set.solve_axis``): neither span
serves every program (slice request #297 stalls at 30 and is proved infeasible at 10,
#225 plans at 30 and stalls at 10)."""


def knot_time_units(T: np.ndarray, t_ref: float, span: float = KNOT_UNIT_SPAN) -> np.ndarray:
    """(n + 1,) time unit of each knot's derivative unknowns, s: t_ref, clipped to within
    ``KNOT_UNIT_SPAN`` of the geometric mean of the knot's two pieces (an end knot: its
    piece). With t_ref alone, (T_i / t_ref)^k reached 1e17 in the maps of a 300 s cruise
    beside 0.01 s pieces, and Clarabel "solved" plans 33 % over the limit; plans whose
    pieces are within the span of t_ref (nearly all) keep t_ref, so the same program."""
    T = np.asarray(T, float)
    g = np.empty(len(T) + 1)
    g[0], g[-1] = T[0], T[-1]
    g[1:-1] = np.sqrt(T[:-1] * T[1:])
    return np.clip(t_ref, g / span, g * span)


def _hermite_layout(prob: AxisProblem, t_ref: float, span: float = KNOT_UNIT_SPAN):
    """Knot-derivative unknowns v, per-piece maps q_i = G_i v[cols_i], cost P, equalities E v = e."""
    pcs = prob.pieces
    T = pcs.durations_s
    r = prob.order
    n = pcs.n
    p0, L = axis_scale(prob)
    nv = (n + 1) * (r + 1)
    knot = np.arange(nv).reshape(n + 1, r + 1)
    extra = nv
    tau = knot_time_units(T, t_ref, span)
    pieces = []
    E_rows: list[tuple[np.ndarray, np.ndarray, float]] = []
    P_blocks = []
    for i, deg in enumerate(pcs.degrees):
        m = (deg - 1) // 2
        rhos = (T[i] / tau[i], T[i] / tau[i + 1])  # the piece's length in each end knot's time unit
        if m <= r:  # every end derivative is a shared knot unknown: u_map is diagonal
            cols = np.concatenate([knot[i, : m + 1], knot[i + 1, : m + 1]])
            u_map = np.diag([rho**k for rho in rhos for k in range(m + 1)])
        else:
            entries = []
            for side, kn in ((0, knot[i]), (1, knot[i + 1])):
                rho = rhos[side]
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
        G = hermite_inverse(deg) @ u_map
        pieces.append((cols, G))
        if deg >= 5:
            P_blocks.append((cols, (t_ref / T[i]) ** 9 * (G.T @ crackle_gram(deg) @ G)))
        for kn, at, rho in ((knot[i], 0.0, rhos[0]), (knot[i + 1], 1.0, rhos[1])):
            for k in range(m + 1, r + 1):  # a cubic's higher knot derivatives must agree with it
                E_rows.append((np.append(cols, kn[k]), np.append(deriv_rows(deg, k, at) @ G, -(rho**k)), 0.0))
    for k in range(1, r + 1):
        E_rows.append((np.array([knot[0, k]]), np.ones(1), prob.start[k - 1] * tau[0] ** k / L))
        E_rows.append((np.array([knot[n, k]]), np.ones(1), prob.end[k - 1] * tau[n] ** k / L))
    n_wp = len(prob.knot_values)
    knot_of_wp = np.searchsorted(pcs.segment, np.arange(n_wp), side="left")
    knot_of_wp[-1] = n
    for j, val in enumerate(prob.knot_values):
        if np.isfinite(val):
            E_rows.append((knot[knot_of_wp[j], :1], np.ones(1), (val - p0) / L))
    nv = extra
    P = np.zeros((nv, nv))
    if P_blocks:  # one np.add.at in piece order: each entry sums its blocks in that order, as += did
        np.add.at(P, _block_positions([c for c, _ in P_blocks]), np.concatenate([Q.ravel() for _, Q in P_blocks]))
    E = np.zeros((len(E_rows), nv))
    e = np.array([rhs for _, _, rhs in E_rows], float)
    if E_rows:
        np.add.at(E, (np.repeat(np.arange(len(E_rows)), [len(c) for c, _, _ in E_rows]),
                      np.concatenate([c for c, _, _ in E_rows])), np.concatenate([v for _, v, _ in E_rows]))
    return pieces, P, E, e, p0, L


def _block_positions(cols: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(rows, columns) of the square blocks ``cols[b] × cols[b]`` in row-major order, block
    after block: ``np.repeat(c, len(c))`` and ``np.tile(c, len(c))`` per block, concatenated,
    by integer index arithmetic over all blocks at once (two numpy calls per block were the
    layout's largest cost on 11-waypoint plans)."""
    k = np.array([len(c) for c in cols])
    flat = np.concatenate(cols)
    rows = np.repeat(flat, np.repeat(k, k))
    block = np.repeat(np.arange(len(cols)), k * k)
    start = np.concatenate([[0], np.cumsum(k * k)[:-1]])
    offset = np.concatenate([[0], np.cumsum(k)[:-1]])
    within = np.arange(len(rows)) - start[block]
    return rows, flat[offset[block] + within % k[block]]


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


def prepare_axis(prob: AxisProblem, t_ref: float, span: float = KNOT_UNIT_SPAN) -> AxisPrep:
    pieces, P, E, e, p0, L = _hermite_layout(prob, t_ref, span)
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
    shift = RIDGE + 1e-12 * lam
    try:
        R = np.linalg.cholesky(Pr + shift * np.eye(nv)).T
    except np.linalg.LinAlgError:
        # rounding left P (PSD in exact arithmetic) an eigenvalue below −shift (pieces whose
        # durations span decades, wide request #6081): lift it by twice that much
        low = float(np.linalg.eigvalsh(Pr)[0])
        R = np.linalg.cholesky(Pr + (shift + 2.0 * max(-low, 0.0)) * np.eye(nv)).T
    R[np.abs(R) < 1e-14 * np.sqrt(lam)] = 0.0
    return R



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



def unconstrained_coeffs(prep: AxisPrep, pieces: AxisPieces) -> np.ndarray:
    """(n, 10) physical coefficients of the equality-constrained optimum (no velocity limits)."""
    out = np.zeros((pieces.n, 10))
    for i, ((cols, G), d) in enumerate(zip(prep.pieces, pieces.degrees, strict=True)):
        out[i, : d + 1] = prep.L * (G @ prep.v_star[cols]) / pieces.durations_s[i] ** np.arange(d + 1)
    out[:, 0] += prep.p0
    return out
