"""The planning pipeline: time allocation → pieces → SOS program per axis → certification."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping

import numpy as np

from ._allocation import Allocation, allocate
from ._conic import BACKENDS, ConicBuilder, ConicStatus
from ._errors import (
    DeadlineError,
    FieldError,
    InfeasibleError,
    PlanError,
    RequestError,
    SolverError,
)
from ._piecewise import (
    PiecewisePolynomial,
    Trajectory,
    batch_abs_max,
    batch_extrema,
    max_planar_norm,
)
from ._result import CERTIFY_TOL, Diagnostics, PlanResult
from ._sos import (
    MARGIN,
    AxisPieces,
    AxisProblem,
    PieceConstraint,
    build_axis,
    extract_axis,
    monotone_piece,
    prepare_axis,
    reweighted,
    unconstrained_coeffs,
)
from ._types import AXES, AccelLimit, PlanRequest, SpeedLimit, VelocityConstraint, WarmStart

FALLBACK_SINGULARITY_RAD_S = 8.78
"""The paper prototype's flatness singularity, used only when no robot model is available."""

MIN_PIECE_FRACTION = 0.08
"""Pieces shorter than this fraction of their segment are merged into a neighbour: they add
nothing to the motion and ruin the SDP's conditioning (crackle cost ∝ T⁻⁹)."""

MIN_PIECE_CAP_S = 0.2
"""...but a piece of at least this long is never merged away: on a long segment 8 % is
seconds, and merging the accelerating nonics of a 30 m cruise into one nonic left a program
no smooth plan can meet (a single rest-to-rest nonic peaks at 2.46× its mean speed)."""

TIME_STRETCHES = (1.002, 1.01, 1.03, 1.1)
"""Successive stretches of the allocated durations. The trapezoid's minimum time leaves
the SDP without a strict interior where a segment cruises at the limit throughout; a few
per mille restore one. Each failure (solver status or certification) retries with the next."""

RESCUE_STRETCHES = (1.3, 1.8, 2.6, 4.0)
"""Stretches tried after ``TIME_STRETCHES`` (reported in ``diagnostics.warnings``). With an
acceleration far above speed²/distance the trapezoid cruises at the limit almost from
rest; the smooth rest-to-rest nonic that replaces it peaks at 2.46× its mean speed, so no
few-percent stretch makes it feasible. Longer durations always make room for the speed
limit (the boundary states are checked to lie inside it), so the last rung is generous."""

SIGN_THRESHOLD = 1e-3
"""|a| / a_max below which a trapezoid phase counts as unaccelerated (no monotone sign)."""


def robot_singularity_rad_s() -> tuple[float, float]:
    """(singularity yaw rate, safe yaw-rate limit) of the default robot, rad/s."""
    try:
        from ._model import default_model

        m = default_model()
        return float(m.constants.singularity_yaw_rate_rad_s), float(m.max_yaw_rate_rad_s)
    except ImportError:
        return FALLBACK_SINGULARITY_RAD_S, FALLBACK_SINGULARITY_RAD_S


def plan(request: PlanRequest | Mapping, *, warm_start: PlanResult | WarmStart | None = None) -> PlanResult:
    """Plan a trajectory. Raises a :class:`~planner_core.PlanError` subclass on failure.

    ``warm_start`` (or the request's ``previous``): the last plan, to seed the time
    allocation and the certificates' active set. It never changes what is guaranteed.
    """
    t_start = time.perf_counter()
    req = request if isinstance(request, PlanRequest) else PlanRequest.from_dict(request)
    singular, yaw_cap = robot_singularity_rad_s()
    if req.limits.yaw_rate >= yaw_cap:
        raise RequestError(
            f"limits.yaw_rate {req.limits.yaw_rate:g} rad/s is at or above the robot's safe yaw-rate "
            f"limit {yaw_cap:.3g} rad/s (flatness singularity at {singular:.3g} rad/s)",
            [FieldError("/limits/yaw_rate", f"must be below {yaw_cap:.4g} rad/s")],
        )
    if req.start_state is not None:
        from ._model import default_model
        from ._replan import resolve_start_state

        req = resolve_start_state(req, default_model().constants)
    deadline = None if req.options.timeout_ms is None else t_start + req.options.timeout_ms / 1e3
    if req.options.velocity_constraint == VelocityConstraint.NONE:
        result = _plan_unconstrained(req, t_start, singular)
    else:
        result = _plan_constrained(req, warm_start, t_start, deadline, singular)
    return result


# ---------------------------------------------------------------------------------------


def _check_boundaries(req: PlanRequest) -> None:
    vmax = req.limits.velocity_vector()
    amax = req.limits.accel_vector()
    errs = []
    names = ("speed", "speed", "yaw_rate")
    for side, b in (("start", req.start), ("end", req.end)):
        v = np.asarray(b.velocity)
        for a in range(3):
            if abs(v[a]) > vmax[a] * (1 - 1e-9):
                errs.append(
                    FieldError(
                        f"/{side}/velocity/{a}",
                        f"|{v[a]:g}| is not below limits.{names[a]} = {vmax[a]:g}",
                    )
                )
        if req.options.speed_limit == SpeedLimit.ISOTROPIC and np.hypot(v[0], v[1]) > vmax[0] * (1 - 1e-9):
            errs.append(FieldError(f"/{side}/velocity", "planar speed is not below limits.speed"))
        if req.options.accel_limit == AccelLimit.GUARANTEED:
            acc = np.asarray(b.acceleration)
            for a in range(3):
                if abs(acc[a]) > amax[a] * (1 - 1e-9):
                    errs.append(
                        FieldError(f"/{side}/acceleration/{a}", f"|{acc[a]:g}| exceeds the guaranteed accel limit")
                    )
    if errs:
        raise InfeasibleError(
            "a boundary state violates the limits, so no trajectory from it can respect them", errs
        )


def _axis_pieces(alloc: Allocation, a: int, stretch: float, a_max: float) -> AxisPieces:
    durs, degs, segs, signs = [], [], [], []
    n_seg = len(alloc.segment_durations_s)
    for j in range(n_seg):
        T = alloc.segment_durations_s[j] * stretch
        ph = np.maximum(alloc.phase_durations_s[a, j], 0.0)
        ph = ph / ph.sum() * T if ph.sum() > 0 else np.array([0.5 * T, 0.0, 0.5 * T])
        acc = alloc.phase_accel[a, j]
        sgn = [int(np.sign(x)) if abs(x) > SIGN_THRESHOLD * a_max else 0 for x in acc]
        pieces = [[ph[0], 9, sgn[0]], [ph[1], 3, 0], [ph[2], 9, sgn[1]]]
        first_overall, last_overall = j == 0, j == n_seg - 1
        tiny = min(MIN_PIECE_FRACTION * T, MIN_PIECE_CAP_S)
        # the cruise piece goes first if short
        if pieces[1][0] < tiny:
            share = pieces[1][0] / 2
            pieces[0][0] += share
            pieces[2][0] += share
            pieces[1][0] = 0.0
        for k in (0, 2):
            if pieces[k][0] >= tiny or pieces[k][0] == 0.0:
                continue
            at_boundary = (k == 0 and first_overall) or (k == 2 and last_overall)
            if pieces[1][0] > 0 and not at_boundary:
                pieces[1][0] += pieces[k][0]  # the cruise absorbs it
                pieces[k][0] = 0.0
            else:
                other = 2 - k
                if pieces[1][0] > 0:  # a boundary nonic must stay: it absorbs the cruise
                    pieces[k][0] += pieces[1][0]
                    pieces[1][0] = 0.0
                    pieces[k][2] = 0
                elif pieces[other][0] > 0:
                    pieces[other][0] += pieces[k][0]
                    pieces[other][2] = 0
                    pieces[k][0] = 0.0
        kept = [p for p in pieces if p[0] > 0]
        if (kept and kept[0][1] == 3 and first_overall) or (kept and kept[-1][1] == 3 and last_overall):
            kept = [[T, 9, 0]]
        for d, deg, s in kept:
            durs.append(d)
            degs.append(deg)
            segs.append(j)
            signs.append(s)
    return AxisPieces(np.array(durs), tuple(degs), np.array(segs), np.array(signs))


def _single_nonic_pieces(T: np.ndarray) -> AxisPieces:
    n = len(T)
    return AxisPieces(np.asarray(T, float), (9,) * n, np.arange(n), np.zeros(n, dtype=int))


def _constraint_kind(mode: VelocityConstraint) -> PieceConstraint:
    return {
        VelocityConstraint.MONOTONE: PieceConstraint.MONOTONE,
        VelocityConstraint.BOX: PieceConstraint.BOX,
        VelocityConstraint.SDSOS: PieceConstraint.SDSOS,
        VelocityConstraint.DSOS: PieceConstraint.DSOS,
        VelocityConstraint.NONE: PieceConstraint.NONE,
    }[mode]


def _breaks(pieces: AxisPieces) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(pieces.durations_s)])


def _is_stationary(prob: AxisProblem) -> bool:
    """The axis never moves: every given knot equals the first and both ends are at rest."""
    k = prob.knot_values[np.isfinite(prob.knot_values)]
    return bool(np.all(k == k[0]) and not np.any(prob.start) and not np.any(prob.end))


STALLED_STATUSES = frozenset({ConicStatus.INACCURATE, ConicStatus.NUMERICAL_ERROR, ConicStatus.ITERATION_LIMIT})
"""Conic outcomes whose last iterate is kept as a candidate (AlmostSolved, InsufficientProgress,
NumericalError, MaxIterations): the exact certification decides whether it is a plan, so a
stall near the optimum is recovered from instead of failing the stretch."""


def _solve_optimal(b: ConicBuilder, backend: str, time_limit_s, pointer: str, what: str,
                   stalled: list[str] | None = None):
    """Solve with ``backend``; anything but OPTIMAL raises the typed error it means, except
    that with ``stalled`` given a stalled solve's finite last iterate is returned and its
    status appended to ``stalled`` (the caller certifies it exactly)."""
    sol = BACKENDS[backend].solve(b, time_limit_s=time_limit_s)
    if sol.status == ConicStatus.OPTIMAL:
        return sol
    if stalled is not None and sol.status in STALLED_STATUSES and sol.x is not None:
        stalled.append(sol.solver_status)
        return sol
    _raise_for(sol, backend, pointer, what)


def _raise_for(sol, backend: str, pointer: str, what: str):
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


ACTIVE_SET_ROUNDS = 6
"""Rounds of the active-set certificate strategy before certifying every piece at once."""

ACTIVE_SET_PRIOR: float | None = None
"""Piece sides where the velocity-unconstrained optimum peaks above this fraction of the
limit are certified from the first round (None: none; the first round is the sampled
relaxation alone). With the sampled relaxation (``_sos.RELAXATION_SAMPLES``) the first
round predicts the certified solution well, and guessing from the unconstrained optimum
certifies more sides than needed. PSD-cone iterations per 11-waypoint plan on 45 seeded
sets: 635 with none, 1029 with the sides it violates (> 1.0), 1628 with those above 0.9."""

ACTIVE_SET_NEAR = 0.98
"""When a round ends with an uncertified side over the limit, every side whose exact peak
reaches this fraction of the limit gets a certificate in the next round."""


def _solve_axis(
    prob: AxisProblem,
    kind: PieceConstraint,
    backend: str,
    time_limit_s: float | None,
    initial_sides: frozenset[tuple[int, int]] | None = None,
    pointer: str = "/limits",
    stalled: list[str] | None = None,
):
    """Solve one axis. Returns (coefficients, status, iterations, build ms, solve ms,
    certified sides: the final active set, or None when every piece was certified).

    For the box family (box, sdsos, dsos) certificates are added by an active set: start
    with the velocity bounded at the relaxation's samples only, find every piece whose
    *exact* peak (root finding) exceeds or nears the limit on either side, certify that
    side, re-solve. The final solution satisfies the limit on every piece (checked exactly)
    and is optimal for a relaxation of the all-pieces program, hence optimal for it too; it
    is just cheaper to find. A guaranteed acceleration limit's sides enter the same way.
    The monotone mode does it per piece: a piece gets the mode's certificates once its
    exact velocity or acceleration sign breaks the program (``_monotone_violations``).
    """
    if _is_stationary(prob):  # the constant is optimal (zero crackle) and trivially within limits
        coeffs = np.zeros((prob.pieces.n, 10))
        coeffs[:, 0] = prob.knot_values[0]
        return coeffs, "stationary", 0, 0.0, 0.0, frozenset()
    nonic = prob.pieces.durations_s[np.array(prob.pieces.degrees) >= 5]
    t_ref = float(np.median(nonic)) if len(nonic) else float(np.median(prob.pieces.durations_s))
    tb = time.perf_counter()
    prep = prepare_axis(prob, t_ref)
    build_ms = (time.perf_counter() - tb) * 1e3
    solve_ms = 0.0
    iterations = 0
    if kind == PieceConstraint.NONE and prob.a_max is None:
        return unconstrained_coeffs(prep, prob.pieces), "closed_form", 0, build_ms, 0.0, frozenset()
    active_set = kind in (PieceConstraint.BOX, PieceConstraint.SDSOS, PieceConstraint.DSOS)
    T = prob.pieces.durations_s
    sos: frozenset[tuple[int, int]] | None = None
    c_unc = unconstrained_coeffs(prep, prob.pieces)
    lo, hi = batch_extrema(c_unc[:, 1:] * np.arange(1, 10), T)
    exact_equalities = not prep.E.shape[0] or np.abs(prep.E @ prep.v_star - prep.e).max() <= 1e-10 * (
        1.0 + np.abs(prep.e).max()
    )
    if prob.a_max is None and exact_equalities and _meets_program(c_unc, (lo, hi), prob, kind):
        # the equality-constrained optimum already satisfies every constraint of the
        # program (checked exactly, by root finding): it is the constrained optimum too
        return c_unc, "unconstrained_optimum", 0, build_ms, 0.0, frozenset()
    acc: frozenset[tuple[int, int]] | None = None  # acceleration sides certified (None: all)
    # monotone: the pieces that carry the mode's certificates (None: all), by the same
    # active set, without an acceleration limit
    mono: frozenset[int] | None = frozenset() if kind == PieceConstraint.MONOTONE and prob.a_max is None else None
    if active_set:
        # first guess of the active set: where the equality-constrained optimum (the plan
        # without velocity limits) comes near or over the limit, on that side
        sos = _near_limit(c_unc, T, prob.v_max, ACTIVE_SET_PRIOR, (lo, hi)) if ACTIVE_SET_PRIOR else frozenset()
        if initial_sides:  # the previous plan's certified sides (a warm start)
            sos = sos | frozenset(q for q in initial_sides if q[0] < prob.pieces.n)
        if prob.a_max is not None:
            acc = frozenset()
    for round_ in range(ACTIVE_SET_ROUNDS + 2):
        if round_ >= ACTIVE_SET_ROUNDS:
            sos = acc = mono = None  # give up on the active set: certify everything
        tb = time.perf_counter()
        b = ConicBuilder()
        av = build_axis(b, prob, kind, t_ref, prep=prep, sos_pieces=sos, accel_sides=acc, monotone_pieces=mono)
        build_ms += (time.perf_counter() - tb) * 1e3
        # A stalled solve (numerical error, AlmostSolved) goes on with its last iterate
        # (``stalled``): the exact checks below and the final certification decide; if it
        # is no plan, the caller retries with longer durations.
        sol = _solve_optimal(b, backend, time_limit_s, pointer, "the velocity-constrained program", stalled)
        solve_ms += sol.solve_ms
        iterations += sol.iterations
        coeffs = extract_axis(sol.x, av, prob.pieces)
        if mono is not None:
            bad = _monotone_violations(coeffs, prob, mono)
            if not bad:
                break
            mono = mono | bad
            continue
        if sos is None:
            break
        lo, hi = batch_extrema(coeffs[:, 1:] * np.arange(1, 10), T)
        # Done when no uncertified side passes the (margined) limit: the solution is then
        # feasible for the all-sides box program (on an interval a nonnegative polynomial
        # has a PSD certificate, Lukács) and optimal for a relaxation of it, hence optimal
        # for it. For sdsos/dsos only the active sides carry the smaller cone's certificate
        # (an uncertified side's exists in the PSD cone, not necessarily in theirs): the
        # result lies between box and the all-sides sdsos/dsos optimum, never above it.
        over = _near_limit(coeffs, T, prob.v_max, (1.0 - MARGIN) * (1.0 + 1e-9), (lo, hi))
        done = not (over - sos) and max(hi.max(), -lo.min()) <= prob.v_max * (1.0 + CERTIFY_TOL)
        grown = sos | _near_limit(coeffs, T, prob.v_max, ACTIVE_SET_NEAR, (lo, hi))
        if acc is not None:  # the same for the acceleration sides
            a_ext = batch_extrema(coeffs[:, 2:] * (np.arange(2, 10) * np.arange(1, 9)), T)
            a_over = _near_limit(coeffs, T, prob.a_max, (1.0 - MARGIN) * (1.0 + 1e-9), a_ext)
            done = done and not (a_over - acc) and max(a_ext[1].max(), -a_ext[0].min()) <= prob.a_max * (1.0 + CERTIFY_TOL)
            a_grown = acc | _near_limit(coeffs, T, prob.a_max, ACTIVE_SET_NEAR, a_ext)
        else:
            a_grown = acc
        if done:
            break
        if grown == sos and a_grown == acc and round_ < ACTIVE_SET_ROUNDS - 1:
            sos = acc = None  # a certified side itself is over (solver accuracy): certify all next
            continue
        sos, acc = grown, a_grown
    return coeffs, sol.solver_status, iterations, build_ms, solve_ms, sos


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


def _certify(axes, req: PlanRequest):
    """Exact peaks: (speed ratio, yaw-rate ratio, planar speed norm, |S̈| per axis)."""
    vmax = req.limits.velocity_vector()
    # one batched root-finding call per derivative order for all three axes
    T = np.concatenate([np.diff(ax.breaks) for ax in axes])
    owner = np.concatenate([np.full(len(ax.breaks) - 1, a) for a, ax in enumerate(axes)])
    vel = batch_abs_max(np.vstack([ax.derivative_coeffs(1) for ax in axes]), T)
    accel = batch_abs_max(np.vstack([ax.derivative_coeffs(2) for ax in axes]), T)
    peaks = [float(np.max(vel[owner == a])) for a in range(3)]
    acc = tuple(float(np.max(accel[owner == a])) for a in range(3))
    speed_ratio = max(peaks[0], peaks[1]) / vmax[0]
    yaw_ratio = peaks[2] / vmax[2]
    norm = max_planar_norm(axes[0], axes[1])
    if req.options.speed_limit == SpeedLimit.ISOTROPIC:
        speed_ratio = norm / vmax[0]
    return speed_ratio, yaw_ratio, norm, acc


ACCEL_START_SCALE = 2.2
"""``accel_limit=guaranteed``: the time allocation runs with accel / κ, κ = 2.2. A smooth
rest-to-rest velocity change peaks at 35/16 ≈ 2.19× its mean acceleration, so the
trapezoid's own limit is never feasible for the nonics. (Starting from κ = 1 and growing
only the offending segments gave longer plans: a median 1.60× the box mode's duration
against 1.38× on 12 seeded 11-waypoint sets, since the velocity-only plan's peaks
overstate how much each segment must grow.)"""

ACCEL_GROWTH_ROUNDS = 6
"""``accel_limit=guaranteed``: at most this many rounds of growing the offending segments."""

ACCEL_GROWTH_MAX = 1.3
"""Largest growth of one segment's duration in one round."""

ACCEL_GROWTH_ALL = 1.1
"""Growth of every segment in a round where no segment offends without the limit, yet the
certified program is infeasible (a thin interior)."""


MODE_FALLBACK = {
    VelocityConstraint.BOX: VelocityConstraint.MONOTONE,
    VelocityConstraint.SDSOS: VelocityConstraint.MONOTONE,
    VelocityConstraint.DSOS: VelocityConstraint.MONOTONE,
    VelocityConstraint.MONOTONE: VelocityConstraint.BOX,
}
"""When a mode's program fails (a solver failure, not infeasibility) at every stretch, the
plan is made once more with this certificate family (reported in the warnings). The
fallback order as a whole: the next stretch (``TIME_STRETCHES``, then
``RESCUE_STRETCHES``); per axis, sdsos/dsos → box's PSD cones; last, this mode."""

ALLOCATION_ACCEL_RETRIES = (1.0, 2.0, 4.0)
"""Accel/yaw_accel multipliers the time allocation tries in turn from a moving start or end
(``accel_limit=allocation`` only)."""


def _usable_warm_start(req: PlanRequest, warm_start) -> tuple[WarmStart | None, list[str]]:
    """The warm start to use (the argument, else the request's ``previous``) and a warning
    when one was given but does not fit this request."""
    ws = warm_start if warm_start is not None else req.previous
    if isinstance(ws, PlanResult):
        ws = ws.warm_start
    if ws is None:
        return None, []
    why = None
    if ws.n_segments != req.n_segments:
        why = f"it has {ws.n_segments} segments, this request {req.n_segments}"
    elif ws.speed_limit != req.options.speed_limit.value:
        why = f"it was planned with speed_limit {ws.speed_limit!r}"
    if why:
        return None, [f"previous: not used ({why})"]
    return ws, []


def _plan_constrained(req, warm_start, t_start, deadline, singular) -> PlanResult:
    _check_boundaries(req)
    opts = req.options
    guaranteed = opts.accel_limit == AccelLimit.GUARANTEED
    kappa = ACCEL_START_SCALE if guaranteed else 1.0
    ws, ws_warnings = _usable_warm_start(req, warm_start)
    t0 = time.perf_counter()
    moving = bool(np.any(req.start.derivatives()[0]) or np.any(req.end.derivatives()[0]))
    # From a moving start the trapezoid (accel a knob, not a limit, unless guaranteed) may
    # have no solution where the smooth plan has one: allocate with a bolder knob, and say so.
    knobs = ALLOCATION_ACCEL_RETRIES if moving and not guaranteed and opts.durations is None else (1.0,)
    for k, boost in enumerate(knobs):
        try:
            alloc = allocate(
                req.positions(),
                req.limits.velocity_vector(),
                req.limits.accel_vector() * boost / kappa,
                req.start.derivatives()[0],
                req.end.derivatives()[0],
                accel_weight=opts.accel_weight,
                fixed_durations=None if opts.durations is None else np.array(opts.durations),
                coupled_xy=opts.speed_limit == SpeedLimit.ISOTROPIC,
                planar_speed_factor=float(np.cos(np.pi / (2 * opts.isotropic_directions))),
                warm_start=ws,
            )
        except (InfeasibleError, SolverError):
            if k == len(knobs) - 1:
                raise
            continue
        if boost != 1.0:
            ws_warnings = [
                *ws_warnings,
                f"time allocation: no trapezoid keeps accel/yaw_accel from this start state; allocated "
                f"with {boost:g}× (an aggressiveness knob here, not a limit)",
            ]
        break
    t_alloc = (time.perf_counter() - t0) * 1e3
    if alloc.fallback:
        ws_warnings = [*ws_warnings, f"time allocation: {alloc.fallback}; the rest-to-rest trapezoid durations "
                                     "were used instead of the minimum-time allocation"]
    try:
        if not guaranteed or opts.durations is not None:
            return _plan_from_allocation(req, alloc, t_start, t_alloc, deadline, singular, kappa, ws, ws_warnings)
        return _plan_guaranteed(req, alloc, t_start, t_alloc, deadline, singular, kappa, ws, ws_warnings)
    except SolverError as exc:
        # the last rung of the fallback order: the other certificate family (box ↔ monotone)
        other = MODE_FALLBACK.get(opts.velocity_constraint)
        if deadline is not None and time.perf_counter() > deadline:
            # out of time before the fallback could run: a deadline, not a solver failure
            raise DeadlineError(f"no certified plan within options.timeout_ms = {opts.timeout_ms:g} ms "
                                f"(last: {exc})") from exc
        if other is None or guaranteed:
            raise  # (the guaranteed mode has its own rescue: growing the offending segments)
        alt = dataclasses.replace(req, options=dataclasses.replace(opts, velocity_constraint=other))
        note = [*ws_warnings, f"the {opts.velocity_constraint.value} program failed at every stretch ({exc}); "
                              f"planned with the {other.value} certificate instead"]
        res = _plan_from_allocation(alt, alloc, t_start, t_alloc, deadline, singular, kappa, None, note)
        return dataclasses.replace(res, request=req)


def _plan_guaranteed(req, alloc, t_start, t_alloc, deadline, singular, kappa, ws, ws_warnings) -> PlanResult:
    """``accel_limit=guaranteed``: certify |S̈| ≤ accel on every piece; where the durations
    make that infeasible, lengthen the offending segments only and re-solve.

    The first round uses the allocation made with accel / κ. When its certified program is
    infeasible, the velocity-only program with the same durations (what the plan would be
    without an acceleration limit) shows where the acceleration is too high: each segment
    whose exact peak |S̈| / accel is r > 1 grows by √r (at a fixed displacement the
    acceleration scales as 1/T²), at least 2 % and at most ``ACCEL_GROWTH_MAX``; the others
    keep their durations. At most ``ACCEL_GROWTH_ROUNDS`` rounds, each warm-started from
    the last one's active set.
    """
    velocity_only = dataclasses.replace(req, options=dataclasses.replace(req.options, accel_limit=AccelLimit.ALLOCATION))
    amax = req.limits.accel_vector()
    last_err: PlanError | None = None
    for round_ in range(ACCEL_GROWTH_ROUNDS + 1):
        if round_:
            probe = _plan_from_allocation(velocity_only, alloc, t_start, t_alloc, deadline, singular, kappa, ws, ())
            ratio = _segment_accel_ratio(probe.trajectory, amax)
            grow = np.where(ratio > 1.0, np.clip(np.sqrt(ratio), 1.02, ACCEL_GROWTH_MAX), 1.0)
            if np.all(grow == 1.0):  # no segment offends without the limit: give all room
                grow = np.full_like(grow, ACCEL_GROWTH_ALL)
            alloc = _grown_allocation(alloc, grow)
            ws = probe.warm_start
        try:
            res = _plan_from_allocation(req, alloc, t_start, t_alloc, deadline, singular, kappa, ws, ws_warnings)
        except (SolverError, InfeasibleError) as exc:
            last_err = exc
            continue
        if round_:
            res = dataclasses.replace(res, diagnostics=dataclasses.replace(res.diagnostics, accel_growth_rounds=round_))
        return res
    assert last_err is not None
    raise InfeasibleError(
        f"accel_limit=guaranteed: no certified plan after {ACCEL_GROWTH_ROUNDS} rounds of lengthening "
        f"the offending segments (last: {last_err})",
        [FieldError("/options/accel_limit", "no plan with a guaranteed acceleration limit was found")],
    )


def _segment_accel_ratio(traj: Trajectory, amax: np.ndarray) -> np.ndarray:
    """(n_seg,) max over axes and pieces of exact |S̈| / accel within each waypoint segment."""
    wt = traj.waypoint_times
    out = np.zeros(len(wt) - 1)
    for a, ax in enumerate(traj.axes):
        peaks = batch_abs_max(ax.derivative_coeffs(2), np.diff(ax.breaks)) / amax[a]
        mid = 0.5 * (ax.breaks[:-1] + ax.breaks[1:])
        seg = np.clip(np.searchsorted(wt, mid, side="right") - 1, 0, len(out) - 1)
        np.maximum.at(out, seg, peaks)
    return out


def _grown_allocation(alloc: Allocation, grow: np.ndarray) -> Allocation:
    """The allocation with segment j's durations × grow[j] (phases too; accelerations / grow²)."""
    return dataclasses.replace(
        alloc,
        segment_durations_s=alloc.segment_durations_s * grow,
        phase_durations_s=alloc.phase_durations_s * grow[None, :, None],
        phase_accel=alloc.phase_accel / grow[None, :, None] ** 2,
        knot_velocity=alloc.knot_velocity,
    )


def _plan_from_allocation(req, alloc, t_start, t_alloc, deadline, singular, kappa, ws=None, ws_warnings=()) -> PlanResult:
    opts = req.options
    knots = req.positions()
    vmax, amax = req.limits.velocity_vector(), req.limits.accel_vector()
    start_d, end_d = req.start.derivatives(), req.end.derivatives()
    r = opts.continuity_order
    guaranteed = opts.accel_limit == AccelLimit.GUARANTEED
    isotropic = opts.speed_limit == SpeedLimit.ISOTROPIC
    kind = _constraint_kind(opts.velocity_constraint)
    if opts.durations is not None:
        stretches: tuple[float, ...] = (1.0,)
    elif guaranteed:  # an infeasible round grows the offending segments instead
        stretches = TIME_STRETCHES[:2]
    else:
        stretches = TIME_STRETCHES + RESCUE_STRETCHES
    last_err: PlanError | None = None
    # with fixed durations, an infeasible program is the durations' fault
    pointer = "/options/durations" if opts.durations is not None else "/limits"
    build_ms = solve_ms = cert_ms = 0.0
    iters: list[int] = []
    for stretch in stretches:
        if deadline is not None and time.perf_counter() > deadline:
            raise DeadlineError(f"no certified plan within options.timeout_ms = {opts.timeout_ms:g} ms")
        axes: list = [None, None, None]
        statuses, pieces_n, fallbacks = [], [0, 0, 0], []
        stalled: list[str] = []
        sides: list[frozenset] = [frozenset(), frozenset(), frozenset()]
        try:
            probs = []
            for a in range(3):
                pcs = _axis_pieces(alloc, a, stretch, amax[a] / kappa)
                if isotropic and a == 1:  # the coupled allocation gives S1 and S2 the same phases
                    pcs = dataclasses.replace(probs[0].pieces, accel_sign=pcs.accel_sign) if pcs.n != probs[0].pieces.n else pcs
                probs.append(
                    AxisProblem(
                        pcs,
                        knots[:, a],
                        start_d[:r, a],
                        end_d[:r, a],
                        vmax[a],
                        order=r,
                        a_max=amax[a] if guaranteed else None,
                    )
                )
            limit_s = None if deadline is None else max(1e-3, deadline - time.perf_counter())
            todo = [2] if isotropic else [0, 1, 2]
            if isotropic:
                planar_kind = PieceConstraint.BOX if kind == PieceConstraint.MONOTONE else kind
                (c0, c1), status, it, bms, sms = _solve_planar(
                    probs[0], probs[1], opts.isotropic_directions, planar_kind, opts.solver, limit_s,
                    pointer if opts.durations is not None else "/limits/speed", stalled,
                )
                axes[0] = PiecewisePolynomial(_breaks(probs[0].pieces), c0, probs[0].pieces.degrees)
                axes[1] = PiecewisePolynomial(_breaks(probs[1].pieces), c1, probs[1].pieces.degrees)
                pieces_n[0], pieces_n[1] = probs[0].pieces.n, probs[1].pieces.n
                build_ms += bms
                solve_ms += sms
                iters.append(it)
                statuses.append(status)
            for a in todo:
                prob = probs[a]
                seed = None
                if ws is not None and ws.pieces_per_axis[a] == prob.pieces.n:
                    seed = frozenset(ws.certified_sides[a])
                try:
                    coeffs, status, it, bms, sms, sides[a] = _solve_axis(prob, kind, opts.solver, limit_s, seed, pointer,
                                                                         stalled)
                except (SolverError, InfeasibleError) as exc:
                    if kind == PieceConstraint.BOX:
                        raise
                    # The allocation's acceleration signs do not always admit a monotone
                    # certificate, and the diagonally dominant cones (sdsos, dsos) are inner
                    # approximations of the PSD one that can miss a thin feasible set (a
                    # guaranteed acceleration limit, mostly): the box certificate contains
                    # them all, at the same durations.
                    if deadline is not None:  # what is left of the budget, not the stretch's
                        limit_s = max(1e-3, deadline - time.perf_counter())
                    coeffs, status, it, bms, sms, sides[a] = _solve_axis(
                        prob, PieceConstraint.BOX, opts.solver, limit_s, seed, pointer, stalled
                    )
                    fallbacks.append((AXES[a], isinstance(exc, InfeasibleError), getattr(exc, "solver_status", "")))
                build_ms += bms
                solve_ms += sms
                iters.append(it)
                statuses.append(status)
                pieces_n[a] = prob.pieces.n
                axes[a] = PiecewisePolynomial(_breaks(prob.pieces), coeffs, prob.pieces.degrees)
        except (SolverError, InfeasibleError) as exc:
            last_err = exc
            continue
        tc = time.perf_counter()
        speed_ratio, yaw_ratio, norm, acc = _certify(axes, req)
        acc_ratio = max(acc[0] / amax[0], acc[1] / amax[1], acc[2] / amax[2])
        acc_ok = acc_ratio <= 1 + CERTIFY_TOL if guaranteed else True
        cert_ms += (time.perf_counter() - tc) * 1e3
        certified = speed_ratio <= 1 + CERTIFY_TOL and yaw_ratio <= 1 + CERTIFY_TOL and acc_ok
        if not certified:
            last_err = SolverError(
                f"the solution failed certification (speed ratio {speed_ratio:.9f}, "
                f"yaw-rate ratio {yaw_ratio:.9f}, acceleration ratio {acc_ratio:.9f})",
                solver=opts.solver,
                solver_status="certification_failed",
            )
            continue
        seg_T = alloc.segment_durations_s * stretch
        wt = np.concatenate([[0.0], np.cumsum(seg_T)])
        traj = Trajectory(tuple(axes), wt)
        total = (time.perf_counter() - t_start) * 1e3
        def why(infeasible: bool, status: str) -> str:
            if not infeasible:
                return f"the {kind.value} program did not solve to optimality ({status})"
            if kind == PieceConstraint.MONOTONE:
                return "the monotone certificate was infeasible for the allocation's acceleration signs"
            return f"the {kind.value} cone admitted no certificate at these durations"

        warnings = [f"{ax}: {why(inf, st)}; the box certificate (PSD Gram matrices) was used" for ax, inf, st in fallbacks]
        if isotropic and kind == PieceConstraint.MONOTONE:
            warnings.append("isotropic speed limit: S1 and S2 are certified with the box family (direction certificates)")
        if stretch > TIME_STRETCHES[-1]:
            warnings.append(f"durations stretched ×{stretch:g} over the time allocation: no certified plan at "
                            f"×{TIME_STRETCHES[-1]:g} or less ({last_err})")
        if stalled:
            warnings.append(f"the conic solver stalled ({', '.join(sorted(set(stalled)))}); its last iterate "
                            "certified exactly, so the limits hold, but optimality is not proven")
        warnings.extend(ws_warnings)
        diag = Diagnostics(
            mode=opts.velocity_constraint.value,
            certified=True,
            max_speed_ratio=float(speed_ratio),
            max_yaw_rate_ratio=float(yaw_ratio),
            max_speed_norm=float(norm),
            peak_accel=acc,
            peak_accel_ratio=float(max(acc[0], acc[1]) / amax[0]),
            time_stretch=float(stretch),
            allocation_duration_s=float(alloc.segment_durations_s.sum()),
            pieces_per_axis=tuple(pieces_n),
            solver_status=statuses[-1] if statuses else "stationary",
            allocation_iterations=alloc.iterations,
            sdp_iterations=tuple(iters),
            yaw_rate_margin=float(1.0 - yaw_ratio * vmax[2] / singular),
            timings_ms={
                "time_allocation": t_alloc,
                "sdp_build": build_ms,
                "sdp_solve": solve_ms,
                "certification": cert_ms,
                "total": total,
            },
            warnings=tuple(warnings),
            allocation_accel_scale=float(kappa),
        )
        warm = WarmStart(
            n_segments=req.n_segments,
            speed_limit=opts.speed_limit.value,
            allocation_x=alloc.x,
            allocation_lam_x=alloc.lam_x,
            allocation_lam_g=alloc.lam_g,
            pieces_per_axis=(pieces_n[0], pieces_n[1], pieces_n[2]),
            certified_sides=tuple(tuple(sorted(sd or ())) for sd in sides),
        )
        return PlanResult(req, traj, diag, alloc, warm)
    assert last_err is not None
    raise last_err


def _solve_planar(p1: AxisProblem, p2: AxisProblem, K: int, kind: PieceConstraint, backend: str, time_limit_s,
                  pointer: str = "/limits/speed", stalled: list[str] | None = None):
    """S1 and S2 in one program with ‖(Ṡ1, Ṡ2)‖ ≤ speed certified in continuous time.

    For K directions α_k = kπ/K over a half-turn, |cos α_k Ṡ1 + sin α_k Ṡ2| ≤ speed·cos(π/2K):
    each two-sided, together a regular 2K-gon with circumradius ``speed``, inscribed in the
    circle, so ‖(Ṡ1, Ṡ2)‖ ≤ speed is guaranteed, not approximated (conservative by at most
    1 − cos(π/2K): 1.9 % for K = 8). Certificates enter by the same exact active set as box.
    """
    from ._sos import (
        RELAXATION_SAMPLES,
        _deriv_coeff_matrix,
        _velocity_sample_rows,
        add_nonneg_poly,
    )

    pcs = p1.pieces
    T = pcs.durations_s
    nonic = T[np.array(pcs.degrees) >= 5]
    t_ref = float(np.median(nonic)) if len(nonic) else float(np.median(T))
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
        S = _velocity_sample_rows(d, RELAXATION_SAMPLES)
        samples.append((prep1.L * scale * (S @ prep1.pieces[i][1]), prep2.L * scale * (S @ prep2.pieces[i][1])))
    # active set over (piece, direction, side): side +1 bounds v·α_k ≤ limit, −1 bounds ≥ −limit
    active: set[tuple[int, int, int]] = set()
    kind_i = PieceConstraint.BOX if kind in (PieceConstraint.BOX, PieceConstraint.MONOTONE) else kind
    for round_ in range(ACTIVE_SET_ROUNDS + 1):
        if round_ == ACTIVE_SET_ROUNDS:
            active = {(i, k, sd) for i in range(pcs.n) for k in range(K) for sd in (1, -1)}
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
            M1 = _deriv_coeff_matrix(d, 1)
            # physical velocity along α_k, times T_i: c L1 q1' + s L2 q2'
            Mw = np.hstack([cs[k, 0] * av1.L * (M1 @ av1.maps[i]), cs[k, 1] * av2.L * (M1 @ av2.maps[i])])
            idx = np.concatenate([av1.piece_idx[i], av2.piece_idx[i]])
            c0 = np.zeros(Mw.shape[0])
            c0[0] = 1.0 - MARGIN  # in units of the piece's limit, limit·T_i
            add_nonneg_poly(b, idx, -sd * Mw / (limit * T[i]), c0, kind_i)
        build_ms += (time.perf_counter() - tb) * 1e3
        sol = _solve_optimal(b, backend, time_limit_s, pointer, "the isotropic speed limit", stalled)
        solve_ms += sol.solve_ms
        iterations += sol.iterations
        c1 = extract_axis(sol.x, av1, p1.pieces)
        c2 = extract_axis(sol.x, av2, p2.pieces)
        if round_ == ACTIVE_SET_ROUNDS:
            break
        d1 = c1[:, 1:] * np.arange(1, 10)
        d2 = c2[:, 1:] * np.arange(1, 10)
        over, near = set(), set()
        for k in range(K):
            lo, hi = batch_extrema(cs[k, 0] * d1 + cs[k, 1] * d2, T)
            for sd, peak in ((1, hi), (-1, -lo)):
                over |= {(int(i), k, sd) for i in np.nonzero(peak > bound * (1.0 + 1e-9))[0]}
                near |= {(int(i), k, sd) for i in np.nonzero(peak > ACTIVE_SET_NEAR * limit)[0]}
        if over <= active:  # feasible for the all-directions program, optimal for a relaxation
            break
        active |= near
    return (c1, c2), sol.solver_status, iterations, build_ms, solve_ms


def _plan_unconstrained(req: PlanRequest, t_start: float, singular: float) -> PlanResult:
    """Paper §III: one nonic per segment, closed-form equality QP, eq. (13) durations."""
    from ._unconstrained import closed_form_axes, unconstrained_durations

    opts = req.options
    knots = req.positions()
    r = opts.continuity_order
    start_d, end_d = req.start.derivatives(), req.end.derivatives()
    vmax = req.limits.velocity_vector()
    t0 = time.perf_counter()
    if opts.durations is not None:
        T = np.array(opts.durations, float)
    else:
        T = unconstrained_durations(req)
    t_alloc = (time.perf_counter() - t0) * 1e3
    tb = time.perf_counter()
    if r == 4:
        axes = closed_form_axes(req, T)
    else:  # lower continuity orders leave end derivatives free per nonic: the general form
        axes = []
        for a in range(3):
            pcs = _single_nonic_pieces(T)
            prob = AxisProblem(pcs, knots[:, a], start_d[:r, a], end_d[:r, a], vmax[a], order=r)
            coeffs, *_ = _solve_axis(prob, PieceConstraint.NONE, "clarabel", None)
            axes.append(PiecewisePolynomial(_breaks(pcs), coeffs, pcs.degrees))
    qp_ms = (time.perf_counter() - tb) * 1e3
    tc = time.perf_counter()
    speed_ratio, yaw_ratio, norm, acc = _certify(axes, req)
    certified = speed_ratio <= 1 + CERTIFY_TOL and yaw_ratio <= 1 + CERTIFY_TOL
    cert_ms = (time.perf_counter() - tc) * 1e3
    wt = np.concatenate([[0.0], np.cumsum(T)])
    diag = Diagnostics(
        mode="none",
        certified=bool(certified),
        max_speed_ratio=float(speed_ratio),
        max_yaw_rate_ratio=float(yaw_ratio),
        max_speed_norm=float(norm),
        peak_accel=acc,
        peak_accel_ratio=float(max(acc[0], acc[1]) / req.limits.accel),
        time_stretch=1.0,
        allocation_duration_s=float(T.sum()),
        pieces_per_axis=(len(T),) * 3,
        solver_status="kkt",
        allocation_iterations=0,
        sdp_iterations=(),
        yaw_rate_margin=float(1.0 - yaw_ratio * vmax[2] / singular),
        timings_ms={
            "time_allocation": t_alloc,
            "sdp_build": 0.0,
            "sdp_solve": qp_ms,
            "certification": cert_ms,
            "total": (time.perf_counter() - t_start) * 1e3,
        },
        warnings=() if certified else ("unconstrained mode: the velocity limits are not enforced and are exceeded",),
    )
    return PlanResult(req, Trajectory(tuple(axes), wt), diag, None)


__all__ = ["plan", "robot_singularity_rad_s"]
