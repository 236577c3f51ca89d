"""The isotropic speed limit: S1 and S2 in one program with ‖(Ṡ1, Ṡ2)‖ ≤ speed certified in
continuous time.

For K directions α_k = kπ/K over a half-turn, |cos α_k Ṡ1 + sin α_k Ṡ2| ≤ speed·cos(π/2K):
each two-sided, together a regular 2K-gon with circumradius ``speed``, inscribed in the
circle, so ‖(Ṡ1, Ṡ2)‖ ≤ speed is guaranteed, not approximated (conservative by at most
1 − cos(π/2K): 1.9 % for K = 8). Certificates enter by the same exact active set as box.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from .._settings import PlannerSettings
from ..trajectory._hermite import deriv_coeff_matrix, sample_rows
from ..trajectory._polynomial import batch_extrema
from ._active_set import RoundBudget, reference_time, solve_optimal
from ._axis_program import MARGIN, RELAXATION_SAMPLES, build_axis, extract_axis
from ._certificates import PieceConstraint, add_nonneg_poly
from ._conic import ConicBuilder
from ._layout import AxisProblem, prepare_axis, reweighted


@dataclasses.dataclass(frozen=True)
class PlanarSolution:
    """S1 and S2 of the planar program."""

    coeffs: tuple[np.ndarray, np.ndarray]
    """(n, 10) physical coefficients of S1 and of S2 (same pieces)."""
    status: str
    """The backend's status of the last solve."""
    iterations: int
    """Interior-point iterations over every round."""
    build_ms: float
    """Wall time spent building the programs, ms."""
    solve_ms: float
    """Wall time inside the solver, ms."""


def solve_planar(p1: AxisProblem, p2: AxisProblem, K: int, kind: PieceConstraint, backend: str, time_limit_s,
                 settings: PlannerSettings, pointer: str = "/limits/speed",
                 stalled: list[str] | None = None) -> PlanarSolution:
    """Solve S1 and S2 under the K-direction polygon (see the module docstring)."""
    budget = RoundBudget.of(time_limit_s)
    pcs = p1.pieces
    T = pcs.durations_s
    t_ref = reference_time(p1)
    tb = time.perf_counter()
    prep1, prep2 = prepare_axis(p1, t_ref), prepare_axis(p2, t_ref)
    # one objective, J1 + J2 in physical units (normalised layouts carry L² each)
    w1, w2 = prep1.L**2, prep2.L**2
    norm = w1 * prep1.j_star + w2 * prep2.j_star
    prep1, prep2 = reweighted(prep1, w1, norm), reweighted(prep2, w2, norm)
    build_ms = (time.perf_counter() - tb) * 1e3
    solve_ms, iterations = 0.0, 0
    alphas = np.arange(K) * np.pi / K
    cs = np.stack([np.cos(alphas), np.sin(alphas)], axis=1)  # (K, 2)
    limit = p1.v_max * np.cos(np.pi / (2 * K))
    bound = limit * (1.0 - MARGIN)
    scale = 1.0 / max(prep1.L, prep2.L)
    # per piece: velocity at the relaxation's samples as rows on [knots of S1, knots of S2]
    samples = []
    for i, d in enumerate(pcs.degrees):
        S = sample_rows(d, RELAXATION_SAMPLES, 1)
        samples.append((prep1.L * scale * (S @ prep1.pieces[i][1]), prep2.L * scale * (S @ prep2.pieces[i][1])))
    # active set over (piece, direction, side): side +1 bounds v·α_k ≤ limit, −1 bounds ≥ −limit
    active: set[tuple[int, int, int]] = set()
    kind_i = PieceConstraint.BOX if kind in (PieceConstraint.BOX, PieceConstraint.MONOTONE) else kind
    rounds = settings.active_set_rounds
    for round_ in range(rounds + 1):
        if round_ == rounds:
            active = {(i, k, sd) for i in range(pcs.n) for k in range(K) for sd in (1, -1)}
        budget.next_round()
        tb = time.perf_counter()
        b = ConicBuilder()
        av1 = build_axis(b, p1, PieceConstraint.KNOTS, t_ref, prep=prep1, sos_pieces=frozenset())
        av2 = build_axis(b, p2, PieceConstraint.KNOTS, t_ref, prep=prep2, sos_pieces=frozenset())
        for i in range(pcs.n):  # sampled direction bounds where there is no certificate
            A1, A2 = samples[i]
            rows, rhs = [], []
            for k in range(K):
                for sd in (1, -1):
                    if (i, k, sd) not in active:  # in units of the piece's limit, like the certificates
                        rows.append(sd * np.hstack([cs[k, 0] * A1, cs[k, 1] * A2]) / (limit * T[i] * scale))
                        rhs.append(np.full(A1.shape[0], 1.0 - MARGIN))
            if rows:
                idx = np.concatenate([av1.piece_idx[i], av2.piece_idx[i]])
                b.add_le(idx, np.vstack(rows), np.concatenate(rhs))
        for i, k, sd in sorted(active):
            d = pcs.degrees[i]
            M1 = deriv_coeff_matrix(d, 1)
            # physical velocity along α_k, times T_i: c L1 q1' + s L2 q2'
            Mw = np.hstack([cs[k, 0] * av1.L * (M1 @ av1.maps[i]), cs[k, 1] * av2.L * (M1 @ av2.maps[i])])
            idx = np.concatenate([av1.piece_idx[i], av2.piece_idx[i]])
            c0 = np.zeros(Mw.shape[0])
            c0[0] = 1.0 - MARGIN  # in units of the piece's limit, limit·T_i
            add_nonneg_poly(b, idx, -sd * Mw / (limit * T[i]), c0, kind_i)
        budget.last_build_s = time.perf_counter() - tb
        build_ms += budget.last_build_s * 1e3
        sol = solve_optimal(b, backend, budget.solve_limit(), pointer, "the isotropic speed limit", stalled)
        solve_ms += sol.solve_ms
        iterations += sol.iterations
        c1 = extract_axis(sol.x, av1, p1.pieces, p1.v_max)
        c2 = extract_axis(sol.x, av2, p2.pieces, p2.v_max)
        if round_ == rounds:
            break
        d1 = c1[:, 1:] * np.arange(1, 10)
        d2 = c2[:, 1:] * np.arange(1, 10)
        over, near = set(), set()
        for k in range(K):
            lo, hi = batch_extrema(cs[k, 0] * d1 + cs[k, 1] * d2, T)
            for sd, peak in ((1, hi), (-1, -lo)):
                over |= {(int(i), k, sd) for i in np.nonzero(peak > bound * (1.0 + 1e-9))[0]}
                near |= {(int(i), k, sd) for i in np.nonzero(peak > settings.active_set_near * limit)[0]}
        if over <= active:  # feasible for the all-directions program, optimal for a relaxation
            break
        active |= near
    return PlanarSolution((c1, c2), sol.solver_status, iterations, build_ms, solve_ms)
