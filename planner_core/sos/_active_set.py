"""The per-axis driver: solve one flat output's program, adding certificates by an active set.

For the box family (box, sdsos, dsos) certificates are added by an active set: start with
the velocity bounded at the relaxation's samples only, find every piece whose *exact* peak
(root finding) exceeds or nears the limit on either side, certify that side, re-solve. The
final solution satisfies the limit on every piece (checked exactly) and is optimal for a
relaxation of the all-pieces program, hence optimal for it too; it is just cheaper to find.
A guaranteed acceleration limit's sides enter the same way. The monotone mode does it per
piece: a piece gets the mode's certificates once its exact velocity or acceleration sign
breaks the program (:func:`_monotone_violations`).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from .._errors import DeadlineError, FieldError, InfeasibleError, SolverError
from .._settings import PlannerSettings
from ..trajectory._polynomial import batch_extrema
from ._axis_program import (
    ALL_PIECES,
    MARGIN,
    PieceSet,
    Sides,
    build_axis,
    extract_axis,
    monotone_piece,
)
from ._certificates import PieceConstraint
from ._conic import BACKENDS, ConicBuilder, ConicSolution, ConicStatus
from ._layout import (
    KNOT_UNIT_SPAN,
    KNOT_UNIT_SPAN_RETRY,
    AxisProblem,
    knot_time_units,
    prepare_axis,
    unconstrained_coeffs,
)


@dataclasses.dataclass(frozen=True)
class AxisSolution:
    """One flat output's solved program."""

    coeffs: np.ndarray
    """(n, 10) physical coefficients per piece (ascending powers of t − t0, s), zero padded."""
    status: str
    """The backend's status of the last solve, or how no solve was needed
    (``stationary``, ``closed_form``, ``unconstrained_optimum``)."""
    iterations: int
    """Interior-point iterations over every round."""
    build_ms: float
    """Wall time spent building the programs, ms."""
    solve_ms: float
    """Wall time inside the solver, ms."""
    certified_sides: Sides
    """The final active set of (piece, side) velocity certificates, or ``ALL_PIECES``."""


def reference_time(prob: AxisProblem) -> float:
    """The program's time unit t_ref, s: the median nonic duration (else the median piece)."""
    T = prob.pieces.durations_s
    nonic = T[np.array(prob.pieces.degrees) >= 5]
    return float(np.median(nonic)) if len(nonic) else float(np.median(T))


def is_stationary(prob: AxisProblem) -> bool:
    """The axis never moves: every given knot equals the first and both ends are at rest."""
    k = prob.knot_values[np.isfinite(prob.knot_values)]
    return bool(np.all(k == k[0]) and not np.any(prob.start) and not np.any(prob.end))


STALLED_STATUSES = frozenset({ConicStatus.INACCURATE, ConicStatus.NUMERICAL_ERROR, ConicStatus.ITERATION_LIMIT})
"""Conic outcomes whose last iterate is kept as a candidate (AlmostSolved, InsufficientProgress,
NumericalError, MaxIterations): the exact certification decides whether it is a plan, so a
stall near the optimum is recovered from instead of failing the stretch."""


@dataclasses.dataclass
class RoundBudget:
    """The time budget of one axis's (or the planar program's) active-set rounds."""

    end: float | None
    """``time.perf_counter()`` by which the rounds must end (None: no budget)."""
    last_build_s: float = 0.0
    """How long the last round's program took to build, s (the next one costs about as much)."""

    @classmethod
    def of(cls, time_limit_s: float | None) -> RoundBudget:
        return cls(None if time_limit_s is None else time.perf_counter() + time_limit_s)

    def next_round(self) -> float | None:
        """The solver's time limit for the next round, s; DeadlineError when too little is
        left to build and solve it (a round started without time only overruns)."""
        if self.end is None:
            return None
        left = self.end - time.perf_counter()
        if left <= self.last_build_s:
            raise DeadlineError("the SDP's time budget ran out between active-set rounds")
        return left

    def solve_limit(self) -> float | None:
        """What is left for the solve itself, s (after this round's build)."""
        if self.end is None:
            return None
        left = self.end - time.perf_counter()
        if left <= 0.0:
            raise DeadlineError("the SDP's time budget ran out while its program was built")
        return left


def solve_optimal(b: ConicBuilder, backend: str, time_limit_s, pointer: str, what: str,
                  stalled: list[str] | None = None) -> ConicSolution:
    """Solve with ``backend``; anything but OPTIMAL raises the typed error it means, except
    that with ``stalled`` given a stalled solve's finite last iterate is returned and its
    status appended to ``stalled`` (the caller certifies it exactly)."""
    sol = BACKENDS[backend].solve(b, time_limit_s=time_limit_s)
    if sol.status == ConicStatus.OPTIMAL:
        return sol
    if stalled is not None and sol.status in STALLED_STATUSES and sol.x is not None:
        stalled.append(sol.solver_status)
        return sol
    raise_for(sol, backend, pointer, what)


def raise_for(sol: ConicSolution, backend: str, pointer: str, what: str):
    """The typed error a non-optimal conic status means (inaccurate is a failure, never a plan)."""
    if sol.status == ConicStatus.INFEASIBLE:
        raise InfeasibleError(
            f"{what} is infeasible ({backend}: {sol.solver_status})",
            [FieldError(pointer, "no smooth trajectory meets these limits with these durations")],
        )
    if sol.status == ConicStatus.TIME_LIMIT:
        raise DeadlineError(f"the SDP hit its time budget ({backend}: {sol.solver_status})")
    raise SolverError(
        f"the SDP solver did not reach an optimal solution ({backend}: {sol.solver_status})",
        solver=backend,
        solver_status=sol.solver_status,
    )


def solve_axis(
    prob: AxisProblem,
    kind: PieceConstraint,
    backend: str,
    time_limit_s: float | None,
    settings: PlannerSettings,
    initial_sides: frozenset[tuple[int, int]] | None = None,
    pointer: str = "/limits",
    stalled: list[str] | None = None,
) -> AxisSolution:
    """Solve one axis (see the module docstring); ``initial_sides`` seed the active set. A
    solve that stalls at an iterate breaking the limits is tried once more with the knots'
    time units nearer their pieces (``KNOT_UNIT_SPAN_RETRY``), where that changes them."""
    t0 = time.perf_counter()
    try:
        return _solve_axis(prob, kind, backend, time_limit_s, settings, initial_sides, pointer, stalled)
    except SolverError:
        T = prob.pieces.durations_s
        t_ref = reference_time(prob)
        if np.array_equal(knot_time_units(T, t_ref), knot_time_units(T, t_ref, KNOT_UNIT_SPAN_RETRY)):
            raise
        left = None if time_limit_s is None else time_limit_s - (time.perf_counter() - t0)
        if left is not None and left <= 0.0:
            raise
        return _solve_axis(prob, kind, backend, left, settings, initial_sides, pointer, stalled,
                           span=KNOT_UNIT_SPAN_RETRY)


def _solve_axis(
    prob: AxisProblem,
    kind: PieceConstraint,
    backend: str,
    time_limit_s: float | None,
    settings: PlannerSettings,
    initial_sides: frozenset[tuple[int, int]] | None = None,
    pointer: str = "/limits",
    stalled: list[str] | None = None,
    span: float = KNOT_UNIT_SPAN,
) -> AxisSolution:
    t_entry = time.perf_counter()
    if is_stationary(prob):  # the constant is optimal (zero crackle) and trivially within limits
        coeffs = np.zeros((prob.pieces.n, 10))
        coeffs[:, 0] = prob.knot_values[0]
        return AxisSolution(coeffs, "stationary", 0, 0.0, 0.0, frozenset())
    t_ref = reference_time(prob)
    tb = time.perf_counter()
    prep = prepare_axis(prob, t_ref, span)
    build_ms = (time.perf_counter() - tb) * 1e3
    solve_ms = 0.0
    iterations = 0
    if kind == PieceConstraint.NONE and prob.a_max is None:
        return AxisSolution(unconstrained_coeffs(prep, prob.pieces), "closed_form", 0, build_ms, 0.0, frozenset())
    active_set = kind in (PieceConstraint.BOX, PieceConstraint.SDSOS, PieceConstraint.DSOS)
    T = prob.pieces.durations_s
    sos: Sides = ALL_PIECES
    prior = settings.active_set_prior if active_set else None
    # the equality-constrained optimum and its exact velocity extrema: needed only without an
    # acceleration limit (it may already be the answer) or for the active set's prior
    if prob.a_max is None or prior:
        c_unc = unconstrained_coeffs(prep, prob.pieces)
        lo, hi = batch_extrema(c_unc[:, 1:] * np.arange(1, 10), T)
    if prob.a_max is None:
        exact_equalities = not prep.E.shape[0] or np.abs(prep.E @ prep.v_star - prep.e).max() <= 1e-10 * (
            1.0 + np.abs(prep.e).max()
        )
        if exact_equalities and _meets_program(c_unc, (lo, hi), prob, kind):
            # the equality-constrained optimum already satisfies every constraint of the
            # program (checked exactly, by root finding): it is the constrained optimum too
            return AxisSolution(c_unc, "unconstrained_optimum", 0, build_ms, 0.0, frozenset())
    acc: Sides = ALL_PIECES  # acceleration sides certified
    # monotone: the pieces that carry the mode's certificates, by the same active set,
    # without an acceleration limit
    mono: PieceSet = (
        frozenset() if kind == PieceConstraint.MONOTONE and prob.a_max is None else ALL_PIECES
    )
    if active_set:
        # first guess of the active set: where the equality-constrained optimum (the plan
        # without velocity limits) comes near or over the limit, on that side
        sos = _near_limit(c_unc, T, prob.v_max, prior, (lo, hi)) if prior else frozenset()
        if initial_sides:  # the previous plan's certified sides (a warm start)
            sos = sos | frozenset(q for q in initial_sides if q[0] < prob.pieces.n)
        if prob.a_max is not None:
            acc = frozenset()
    rounds = settings.active_set_rounds
    tol = settings.certify_tol
    n_stalled = len(stalled) if stalled is not None else 0
    budget = RoundBudget(None if time_limit_s is None else t_entry + time_limit_s)
    for round_ in range(rounds + 2):
        if round_ >= rounds:
            sos = acc = mono = ALL_PIECES  # give up on the active set: certify everything
        budget.next_round()
        tb = time.perf_counter()
        b = ConicBuilder()
        av = build_axis(b, prob, kind, t_ref, prep=prep, sos_pieces=sos, accel_sides=acc, monotone_pieces=mono)
        budget.last_build_s = time.perf_counter() - tb
        build_ms += budget.last_build_s * 1e3
        # A stalled solve (numerical error, AlmostSolved) goes on with its last iterate
        # (``stalled``): the exact checks below and the final certification decide; if it
        # is no plan, the caller retries with longer durations.
        sol = solve_optimal(b, backend, budget.solve_limit(), pointer, "the velocity-constrained program", stalled)
        solve_ms += sol.solve_ms
        iterations += sol.iterations
        coeffs = extract_axis(sol.x, av, prob.pieces, prob.v_max)
        if mono is not ALL_PIECES:
            bad = _monotone_violations(coeffs, prob, mono)
            if not bad:
                break
            mono = mono | bad
            continue
        if sos is ALL_PIECES:
            break
        if acc is not ALL_PIECES:  # velocity and acceleration extrema in one batched root finding
            n_p = coeffs.shape[0]
            d2 = np.zeros((n_p, 9))
            d2[:, :8] = coeffs[:, 2:] * (np.arange(2, 10) * np.arange(1, 9))
            both_lo, both_hi = batch_extrema(np.vstack([coeffs[:, 1:] * np.arange(1, 10), d2]), np.concatenate([T, T]))
            lo, hi = both_lo[:n_p], both_hi[:n_p]
            a_ext = (both_lo[n_p:], both_hi[n_p:])
        else:
            lo, hi = batch_extrema(coeffs[:, 1:] * np.arange(1, 10), T)
        # Done when no uncertified side passes the (margined) limit: the solution is then
        # feasible for the all-sides box program (on an interval a nonnegative polynomial
        # has a PSD certificate, Lukács) and optimal for a relaxation of it, hence optimal
        # for it. For sdsos/dsos only the active sides carry the smaller cone's certificate
        # (an uncertified side's exists in the PSD cone, not necessarily in theirs): the
        # result lies between box and the all-sides sdsos/dsos optimum, never above it.
        over = _near_limit(coeffs, T, prob.v_max, (1.0 - MARGIN) * (1.0 + 1e-9), (lo, hi))
        done = not (over - sos) and max(hi.max(), -lo.min()) <= prob.v_max * (1.0 + tol)
        grown = sos | _near_limit(coeffs, T, prob.v_max, settings.active_set_near, (lo, hi))
        if acc is not ALL_PIECES:  # the same for the acceleration sides
            a_over = _near_limit(coeffs, T, prob.a_max, (1.0 - MARGIN) * (1.0 + 1e-9), a_ext)
            done = done and not (a_over - acc) and max(a_ext[1].max(), -a_ext[0].min()) <= prob.a_max * (1.0 + tol)
            a_grown = acc | _near_limit(coeffs, T, prob.a_max, settings.active_set_near, a_ext)
        else:
            a_grown = acc
        if done:
            break
        if grown == sos and a_grown == acc and round_ < rounds - 1:
            sos = acc = ALL_PIECES  # a certified side itself is over (solver accuracy): certify all next
            continue
        sos, acc = grown, a_grown
    if stalled is not None and len(stalled) > n_stalled and not _within_limits(coeffs, prob, tol):
        # a stalled solve's last iterate is a candidate only if it keeps the limits: one that
        # does not is this axis's solver failure (an infeasible program Clarabel could not
        # prove infeasible, mostly), which the caller's cone fallback can still recover
        status = stalled[-1]
        del stalled[n_stalled:]
        raise SolverError(f"the SDP solver stalled ({backend}: {status}) at an iterate that breaks the limits",
                          solver=backend, solver_status=status)
    return AxisSolution(coeffs, sol.solver_status, iterations, build_ms, solve_ms, sos)


def _within_limits(coeffs, prob: AxisProblem, tol: float) -> bool:
    """Whether the exact velocity (and, with one, acceleration) peaks keep the limits."""
    T = prob.pieces.durations_s
    lo, hi = batch_extrema(coeffs[:, 1:] * np.arange(1, 10), T)
    if max(hi.max(), -lo.min()) > prob.v_max * (1.0 + tol):
        return False
    if prob.a_max is None:
        return True
    alo, ahi = batch_extrema(coeffs[:, 2:] * (np.arange(2, 10) * np.arange(1, 9)), T)
    return bool(max(ahi.max(), -alo.min()) <= prob.a_max * (1.0 + tol))


def _monotone_violations(coeffs, prob: AxisProblem, certified: frozenset[int]) -> frozenset[int]:
    """Pieces without a monotone-mode certificate that break the program exactly (root
    finding): a velocity past the margined limit, or, on a signed nonic, an acceleration
    of the wrong sign. None of them: the solution is feasible for the all-pieces program
    and optimal for a relaxation of it, hence optimal for it."""
    T = prob.pieces.durations_s
    free = np.array([i for i in range(prob.pieces.n) if i not in certified], dtype=int)
    if free.size == 0:
        return frozenset()
    lo, hi = batch_extrema(coeffs[free, 1:] * np.arange(1, 10), T[free])
    over = np.maximum(hi, -lo) > prob.v_max * (1.0 - MARGIN) * (1.0 + 1e-9)
    signed = np.array([monotone_piece(prob, int(i)) for i in free])
    if signed.any():
        worst, scale = _signed_accel_floor(coeffs, prob, free[signed])
        # rounding-level negatives are the zeros a rest boundary puts at a piece's end
        over[signed] |= worst < -1e-9 * np.maximum(scale, 1e-300)
    return frozenset(int(i) for i in free[over])


def _signed_accel_floor(coeffs, prob: AxisProblem, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For pieces ``idx``: the exact minimum of sign · S̈ (root finding; sign the
    allocation's) and the largest |S̈|, the scale its rounding errors go with."""
    acc = coeffs[idx, 2:] * (np.arange(2, 10) * np.arange(1, 9))
    alo, ahi = batch_extrema(acc, prob.pieces.durations_s[idx])
    worst = np.where(prob.pieces.accel_sign[idx] > 0, alo, -ahi)
    return worst, np.maximum(np.abs(alo), np.abs(ahi))


def _meets_program(coeffs, extrema, prob: AxisProblem, kind: PieceConstraint) -> bool:
    """Whether these coefficients satisfy the axis program's constraints: the (margined)
    velocity limit on every piece and, in monotone mode, a sign-definite acceleration on
    every signed nonic."""
    lo, hi = extrema
    if max(hi.max(), -lo.min()) > prob.v_max * (1.0 - MARGIN):
        return False
    if kind != PieceConstraint.MONOTONE:
        return True
    pcs = prob.pieces
    signed = np.nonzero((np.array(pcs.degrees) >= 4) & (pcs.accel_sign != 0))[0]
    if len(signed) == 0:
        return True
    worst, scale = _signed_accel_floor(coeffs, prob, signed)
    # rounding-level negatives are the zeros a rest boundary puts at a piece's end
    return bool(np.all(worst >= -1e-9 * float(np.max(scale, initial=0.0))))


def _near_limit(coeffs, T, v_max: float, fraction: float, extrema=None) -> frozenset[tuple[int, int]]:
    """(piece, side) pairs whose exact velocity peak on that side exceeds ``fraction · v_max``
    (side +1: v near +v_max, side −1: v near −v_max)."""
    lo, hi = extrema if extrema is not None else batch_extrema(coeffs[:, 1:] * np.arange(1, 10), T)
    up = np.nonzero(hi > fraction * v_max)[0]
    down = np.nonzero(lo < -fraction * v_max)[0]
    return frozenset([(int(i), 1) for i in up] + [(int(i), -1) for i in down])
