"""The per-axis minimum-crackle program with sum-of-squares velocity certificates (paper §V).

:func:`build_axis` adds one flat output (its layout from :mod:`._layout`) to a conic
builder with the certificates of :mod:`._certificates`; :func:`extract_axis` reads the
physical coefficients back.
"""

from __future__ import annotations

import dataclasses
import enum

import numpy as np

from ..trajectory._hermite import deriv_coeff_matrix, deriv_rows, sample_rows
from ..trajectory._pieces import AxisPieces
from ._certificates import PieceConstraint, add_nonneg_poly
from ._conic import ConicBuilder
from ._layout import AxisPrep, AxisProblem, prepare_axis

MARGIN = 1e-5
"""Relative tightening of every certified limit, so the solver's own tolerance cannot
push the certified plan past the 1 + 1e-6 acceptance threshold."""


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
samples were within noise of 3 (docs/benchmarks.md)."""


class AllPieces(enum.Enum):
    """Every piece, both sides: the program without an active set."""

    ALL = "all"


ALL_PIECES = AllPieces.ALL
"""Certify every piece (and both sides): the value of an active set that holds everything."""

Sides = frozenset[tuple[int, int]] | AllPieces
"""(piece, side) pairs with a certificate (side +1: v ≤ limit, −1: v ≥ −limit), or ALL_PIECES."""

PieceSet = frozenset[int] | AllPieces
"""Pieces with a certificate, or ALL_PIECES."""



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



def build_axis(
    b: ConicBuilder,
    prob: AxisProblem,
    constraint: PieceConstraint,
    t_ref: float,
    *,
    prep: AxisPrep | None = None,
    sos_pieces: Sides = ALL_PIECES,
    accel_sides: Sides = ALL_PIECES,
    monotone_pieces: PieceSet = ALL_PIECES,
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
    3. ``sos_pieces`` (``ALL_PIECES``: every piece, both sides) holds (piece, side) pairs that get a
       continuous-time certificate: side +1 certifies v ≤ v_max, side −1 certifies
       v ≥ −v_max. A side without a certificate is bounded at ``RELAXATION_SAMPLES``
       points of its piece (an active-set relaxation, see
       :func:`planner_core.sos._active_set.solve_axis`); with ``constraint=KNOTS`` the pieces get
       their end velocities bounded only (the planar program adds its own certificates).
    4. ``accel_sides``, with ``prob.a_max``: the same for |S̈| ≤ a_max (``ALL_PIECES``: every piece,
       both sides, certified).
    5. ``monotone_pieces``, in monotone mode (``ALL_PIECES``: every piece): the pieces that get the
       mode's certificates; the others are bounded at the relaxation's samples only (the
       velocity on both sides and, on a signed nonic, sign·S̈ ≥ 0), plus their end
       velocities. Every sampled row is implied by the piece's certificate.
    """
    prep = prep or prepare_axis(prob, t_ref)
    nv = prep.R.shape[0]
    v = b.add_template(_cost_and_equalities(prep))[:nv]
    pcs = prob.pieces
    T = pcs.durations_s
    L = prep.L
    idxs = tuple(v[cols] for cols, _ in prep.pieces)
    maps = tuple(G for _, G in prep.pieces)
    zero = None
    if sos_pieces is not ALL_PIECES and constraint in (PieceConstraint.BOX, PieceConstraint.SDSOS, PieceConstraint.DSOS):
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
            M1 = deriv_coeff_matrix(d, 1) @ maps[i]
            # in units of the piece's limit, so the solver's tolerance is relative to it
            unit = prob.v_max * T[i] / L
            c0 = np.zeros(M1.shape[0])
            c0[0] = 1.0 - MARGIN
            add_nonneg_poly(b, idxs[i], -side * M1 / unit, c0, kind)
    elif constraint == PieceConstraint.MONOTONE and monotone_pieces is not ALL_PIECES:
        for i, d in enumerate(pcs.degrees):
            unit = prob.v_max * T[i] / L
            G = maps[i] / unit
            if i in monotone_pieces:
                _velocity_limit(b, idxs[i], np.zeros(d + 1), G, d, 1.0 - MARGIN, constraint,
                                int(pcs.accel_sign[i]), prob, i)
                continue
            Mv = sample_rows(d, RELAXATION_SAMPLES, 1) @ G
            rows, rhs = [Mv, -Mv], [np.full(2 * Mv.shape[0], 1.0 - MARGIN)]
            if monotone_piece(prob, i):  # −sign·q''(τ_k) ≤ 0
                rows.append(-int(pcs.accel_sign[i]) * (sample_rows(d, RELAXATION_SAMPLES, 2) @ G))
                rhs.append(np.zeros(Mv.shape[0]))
            b.add_le(idxs[i], np.vstack(rows), np.concatenate(rhs))
    elif constraint != PieceConstraint.NONE:
        for i, d in enumerate(pcs.degrees):
            unit = prob.v_max * T[i] / L
            zero = np.zeros(d + 1)
            # every piece certified on both sides, or (an active set of another kind, e.g.
            # the planar program's axes) the piece-end velocities bounded only
            kind = constraint if sos_pieces is ALL_PIECES else PieceConstraint.KNOTS
            _velocity_limit(b, idxs[i], zero, maps[i] / unit, d, 1.0 - MARGIN, kind, int(pcs.accel_sign[i]), prob, i)
    if prob.a_max is not None:
        # |q''| ≤ a_max on every piece (accel_sides ALL_PIECES), or, in the active-set rounds, a
        # certificate on the (piece, side) pairs of ``accel_sides`` and the acceleration
        # bounded at the relaxation's samples elsewhere (implied by the limit, as for v)
        kind = constraint if constraint in (PieceConstraint.SDSOS, PieceConstraint.DSOS) else PieceConstraint.BOX
        M2s = _accel_maps(prep, prob)
        for i in range(pcs.n):
            M2 = M2s[i]
            c0 = np.zeros(M2.shape[0])
            c0[0] = 1.0 - MARGIN
            sides = (1, -1) if accel_sides is ALL_PIECES else tuple(sd for sd in (1, -1) if (i, sd) in accel_sides)
            for sd in sides:
                add_nonneg_poly(b, idxs[i], -sd * M2, c0, kind)
            if accel_sides is not ALL_PIECES and len(sides) < 2:
                rows, cols, vals, rhs = _accel_sampled(prep, prob, i, sides)
                b.add_le_triplets(rows, v[cols], vals, rhs)
    q_unc = tuple(G @ prep.v_star[cols] for cols, G in prep.pieces)
    return AxisVariables(idxs, maps, prep.p0, L, prep.j_star, q_unc, v, prep.E, prep.e)


def _cost_and_equalities(prep: AxisPrep) -> ConicBuilder:
    """The part of every round's program that the active set does not change: knot unknowns
    v, y = R v with cost ‖y‖², and the layout's equalities E v = e (memoised on ``prep``)."""
    hit = prep.blocks.get("cost_and_equalities")
    if hit is None:
        hit = ConicBuilder()
        R = prep.R
        nv = R.shape[0]
        v = hit.add_vars(nv)
        y = hit.add_vars(nv)
        hit.add_quadratic(y, 2.0 * np.eye(nv))
        hit.add_eq(np.concatenate([v, y]), np.hstack([R, -np.eye(nv)]), np.zeros(nv))
        if prep.E.shape[0]:
            hit.add_eq(v, prep.E, prep.e)
        prep.blocks["cost_and_equalities"] = hit
    return hit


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
        Ms = sample_rows(d, RELAXATION_SAMPLES, 1) @ G / (prob.v_max * T[i] / prep.L)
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



def _accel_maps(prep: AxisPrep, prob: AxisProblem) -> list[np.ndarray]:
    """Per piece, the acceleration map in units of its limit (a_max·T_i²/L) (memoised on
    ``prep``: every active-set round of the axis uses the same maps)."""
    key = ("accel_maps",)
    hit = prep.blocks.get(key)
    if hit is None:
        T = prob.pieces.durations_s
        hit = [deriv_coeff_matrix(d, 2) @ G / (prob.a_max * T[i] ** 2 / prep.L)
               for i, ((_, G), d) in enumerate(zip(prep.pieces, prob.pieces.degrees, strict=True))]
        prep.blocks[key] = hit
    return hit


def _accel_sampled(prep: AxisPrep, prob: AxisProblem, i: int, sides: tuple[int, ...]):
    """Triplets (local rows, knot-unknown columns, values, rhs) of piece i's sampled rows
    ±q''(τ_k) ≤ β on the sides not in ``sides``, as ``add_le`` builds them (memoised)."""
    key = ("accel_sampled", RELAXATION_SAMPLES, i, sides)
    hit = prep.blocks.get(key)
    if hit is None:
        cols, G = prep.pieces[i]
        d = prob.pieces.degrees[i]
        Ms = sample_rows(d, RELAXATION_SAMPLES, 2) @ G / (prob.a_max * prob.pieces.durations_s[i] ** 2 / prep.L)
        M = np.vstack([sd * Ms for sd in (1, -1) if sd not in sides])
        rr, cc = np.nonzero(M)
        hit = (rr, np.asarray(cols)[cc], M[rr, cc], np.full(M.shape[0], 1.0 - MARGIN))
        prep.blocks[key] = hit
    return hit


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
    M1 = deriv_coeff_matrix(deg, 1)
    ends = np.array([deriv_rows(deg, 1, 0.0), deriv_rows(deg, 1, 1.0)])
    if constraint == PieceConstraint.KNOTS:
        Me = ends @ Bq
        b.add_le(w_idx, np.vstack([Me, -Me]), np.concatenate([beta - ends @ q0, beta + ends @ q0]))
        return
    use_monotone = constraint == PieceConstraint.MONOTONE and monotone_piece(prob, i)
    if use_monotone:
        M2 = deriv_coeff_matrix(deg, 2)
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


def extract_axis(x: np.ndarray | None, av: AxisVariables, pieces: AxisPieces,
                 v_max: float | None = None) -> np.ndarray:
    """(n, 10) physical coefficients (ascending powers of t − t0, seconds), zero padded.

    ``x=None`` gives the equality-constrained (unconstrained-velocity) optimum. ``v_max``
    (units/s): lets the polish keep each piece's velocity change small in its own limit.
    """
    if x is not None and av.v_idx is not None and av.E is not None and av.E.shape[0]:
        x = polish_equalities(x, av, None if v_max is None else v_max * pieces.durations_s / av.L)
    out = np.zeros((pieces.n, 10))
    for i, d in enumerate(pieces.degrees):
        q = av.q_unconstrained[i] if x is None else av.maps[i] @ x[av.piece_idx[i]]
        out[i, : d + 1] = av.L * q / pieces.durations_s[i] ** np.arange(d + 1)
    out[:, 0] += av.p0
    return out


def polish_equalities(x: np.ndarray, av: AxisVariables, velocity_units: np.ndarray | None = None) -> np.ndarray:
    """x with its knot unknowns moved by the least-norm step onto ``E v = e``.

    An interior-point solution meets the equalities only to the solver's feasibility
    tolerance (1e-7 of the normalised problem): waypoints and the C⁴ joints of the cubic
    pieces would be off by that much. The step is of that size too where E is well
    conditioned; the exact certification runs on the polished plan. ``velocity_units``
    ((n,) each piece's limit in normalised units, v_max·T_i/L): where the least-norm step
    would move some piece's velocity by more than a tenth of ``MARGIN`` of its limit (an E
    of condition 1e7, pieces of 0.07 s beside 80 s: slice request #104's 1e-7 residual
    became a 0.02 step and a plan 1.88× over its yaw-rate limit), the step is the one that
    moves the pieces' velocities least instead, in units of their limits; if that one moves
    them too, only the rows with one unknown (waypoints, boundary derivatives) are met
    exactly and a cubic's joints keep the solver's accuracy.
    """
    v = x[av.v_idx]
    r = av.E @ v - av.e
    if np.abs(r).max(initial=0.0) <= 1e-13:  # already exact (Clarabel's presolve often is)
        return x
    step = _least_norm_step(av.E, r)
    if velocity_units is not None and _velocity_shift(step, av, velocity_units) > POLISH_SHIFT:
        weighted = _limit_weighted_step(r, av, velocity_units)
        if weighted is not None and _velocity_shift(weighted, av, velocity_units) <= POLISH_SHIFT:
            step = weighted
        else:
            # no exact polish keeps the velocities: meet the one-unknown rows (waypoints,
            # boundary derivatives) exactly and leave the cubic joints at the solver's accuracy
            step = _single_unknown_step(r, av)
    out = np.array(x, float, copy=True)
    out[av.v_idx] = v - step
    return out


def _least_norm_step(E: np.ndarray, r: np.ndarray) -> np.ndarray:
    """argmin ‖s‖ subject to E s = r: Eᵀ (E Eᵀ)⁻¹ r by a sparse LU (E is a few nonzeros per
    row; a dense least-squares SVD of a 64-waypoint axis took 2 s), else least squares
    (dependent rows)."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    Es = sp.csr_matrix(E)
    try:
        step = Es.T @ spla.splu((Es @ Es.T).tocsc()).solve(r)
        if np.all(np.isfinite(step)) and np.abs(Es @ step - r).max() <= 1e-6 * np.abs(r).max():
            return np.asarray(step)
    except RuntimeError:  # singular: dependent equalities
        pass
    return np.linalg.lstsq(E, r, rcond=None)[0]


POLISH_SHIFT = 0.1 * MARGIN
"""Largest velocity change, in units of a piece's limit, that the equality polish may make."""


def _single_unknown_step(r: np.ndarray, av: AxisVariables) -> np.ndarray:
    """The step that meets exactly the rows of ``E`` with one unknown (and leaves the rest)."""
    step = np.zeros(len(av.v_idx))
    for k, row in enumerate(av.E):
        nz = np.flatnonzero(row)
        if len(nz) == 1:
            step[nz[0]] = r[k] / row[nz[0]]
    return step


def _layout_pieces(av: AxisVariables) -> list[np.ndarray]:
    """Per piece, the layout positions (indices into ``v``) of its knot unknowns."""
    pos = {int(b): k for k, b in enumerate(av.v_idx)}
    return [np.array([pos[int(b)] for b in idx], dtype=int) for idx in av.piece_idx]


def _velocity_shift(step: np.ndarray, av: AxisVariables, units: np.ndarray) -> float:
    """A bound on the largest change of any piece's velocity, in units of its limit, that
    ``step`` (on the layout's unknowns) makes: Σ_k k·|Δq_k| / unit_i."""
    worst = 0.0
    for i, cols in enumerate(_layout_pieces(av)):
        dq = av.maps[i] @ step[cols]
        worst = max(worst, float(np.sum(np.arange(len(dq)) * np.abs(dq))) / units[i])
    return worst


def _limit_weighted_step(r: np.ndarray, av: AxisVariables, units: np.ndarray) -> np.ndarray | None:
    """argmin Σ_i ‖maps_i Δ_i‖² / unit_i² subject to E Δ = r (a sparse KKT solve), or None
    if that system is singular."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    nv = len(av.v_idx)
    rows, cols, vals = [], [], []
    for i, c in enumerate(_layout_pieces(av)):
        A = av.maps[i] / units[i]
        H = A.T @ A
        rows.append(np.repeat(c, len(c)))
        cols.append(np.tile(c, len(c)))
        vals.append(H.ravel())
    H = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(nv, nv)).tocsc()
    ridge = 1e-12 * max(float(H.diagonal().max(initial=0.0)), 1e-300)
    E = sp.csc_matrix(av.E)
    K = sp.bmat([[H + ridge * sp.identity(nv), E.T], [E, None]], format="csc")
    try:
        sol = spla.splu(K).solve(np.concatenate([np.zeros(nv), r]))
    except RuntimeError:  # singular
        return None
    step = sol[:nv]
    return step if np.all(np.isfinite(step)) else None
