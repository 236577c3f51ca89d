"""The last rung of the fallback order: a plan that keeps every limit without an SOS program.

When every SOS rung has failed, or too little of the budget is left for another, the plan is
the closed-form minimum-crackle plan (one nonic per segment, C⁴, through every waypoint and
boundary derivative; :mod:`planner_core.trajectory._unconstrained`) at segment durations
grown until its *exact* peaks (root finding) keep the velocity limits (and, with
``accel_limit=guaranteed``, the acceleration limits and the robot's limits on the check
grid). Each round re-solves the closed form at the new durations, so a moving start or end
keeps its state: durations grow, nothing is time-scaled. With fixed ``options.durations`` it
is one evaluation: it keeps the limits at those durations or the request is a 422 naming
``/options/durations``. Where that plan cannot keep the limits (its growth runs away, or
its closed form is singular: durations many decades apart), the plan that stops at every
waypoint does: rest-to-rest nonic smoothsteps, whose peaks are closed forms (velocity
315/128 · Δ/T, acceleration 9.37 · Δ/T²), so each segment's duration is known at once; a
segment at a moving start or end is searched on a grid, else a brake to rest at a free point
comes first (a launch into a moving end last). Either plan is certified in the sense of
``diagnostics.certified`` (exact peaks within 1 + 1e-6 of every limit), not optimal for the
SOS program: the warnings say so (docs/method.md §6, "The last rung").
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import scipy.optimize  # noqa: F401  (eq. (13)'s L-BFGS-B: imported here, not 1 s into a budget)

from .._certify import certify
from .._errors import DeadlineError, FieldError, InfeasibleError, PlanError
from ..contract._result import PlanResult
from ..contract._types import AccelLimit, SpeedLimit
from ..robot._limits import (
    CHECK_COST_MARGIN,
    CHECK_MARGIN,
    LIMIT_POINTER,
    RobotLimitKind,
    broken_limit_errors,
    check_grid,
    check_trajectory,
)
from ..trajectory import PiecewisePolynomial, Trajectory
from ..trajectory._unconstrained import (
    ORDERS,
    REVERSED,
    SMOOTHSTEP_VELOCITY_PEAK,
    StopEnds,
    brake_position,
    closed_form_axes,
    filled_knots,
    nonic_peak_ratios,
    nonic_pieces,
    prelude_end,
    stop_durations,
    stop_plan,
    unconstrained_durations,
)
from ._context import PlanContext
from ._diagnostics import diagnostics
from ._guaranteed import STOPS_CHECKS, report_robot_limits, robot_limits_of, with_limit_report

LAST_RUNG_ROUNDS = 60
"""Most growth rounds of the last rung's durations (each a closed-form solve and exact peaks)."""

MAX_SEGMENT_S = 1e5
"""The longest segment the last rung tries, s (past it, it gives up with the SOS rungs' error)."""

LAST_RUNG_SLACK = 1.001
"""Growth beyond the ratio the peaks predict, so a round does not end just over a limit."""

LAST_RUNG_STALL = 0.98
"""A round whose predicted growth is not below this fraction of the last round's grows by
at least 1.5 (from a moving start the peaks are not monotone in the durations)."""


def start_durations(ctx: PlanContext) -> np.ndarray:
    """The last rung's first durations: fixed ones, else eq. (13)'s (the unconstrained mode's:
    the crackle-optimal shape, scaled so its exact velocity peak meets the limits). The time
    allocation's are no start: beside a 0.08 s segment the closed form spends a 28 s one's
    free crackle on a velocity 5000× its limit."""
    req = ctx.request
    if req.options.durations is not None:
        return np.array(req.options.durations, float)
    end = ctx.ladder_deadline(hard=True)
    # half of what is left at most: the growth rounds and the robot-limit check need the rest
    with np.errstate(all="ignore"):
        return unconstrained_durations(req, None if end is None else 0.5 * (time.perf_counter() + end))


def plan_last_rung(ctx: PlanContext, why: PlanError, t_alloc_ms: float = 0.0,
                   alloc=None, notes: tuple[str, ...] | list[str] = ()) -> PlanResult:
    """The closed-form plan at durations grown until it keeps every limit, else the plan that
    stops at every waypoint (module docstring). Raises InfeasibleError (fixed durations that
    break a limit), DeadlineError (the budget ran out) or ``why`` (neither found a plan)."""
    # the stops are cheap but for their robot check: the smooth plan gets only what is left
    # beyond that, so a smooth plan that fails late still leaves the stops their time
    smooth = ctx
    if ctx.deadline is not None:
        smooth = dataclasses.replace(ctx, deadline=ctx.deadline - stops_cost_s(ctx.request), reserve_s=0.0)
    try:
        if smooth.out_of_time(hard=True):
            raise DeadlineError("no time left for the smooth closed-form plan")
        res = _plan_smooth(smooth, why, t_alloc_ms, alloc, notes)
        return _shorter_stops(ctx, res, why, t_alloc_ms, alloc, notes)
    except DeadlineError as exc:
        if exc is not why and ctx.out_of_time(hard=True):
            raise
    except InfeasibleError as exc:
        if exc is why:  # the smooth plan gave up (the SOS rungs' own 422 stands for now)
            return _plan_stops(ctx, why, t_alloc_ms, alloc, notes)
        if ctx.request.options.durations is None:
            raise
        try:  # fixed durations: the stops may keep the limits where the smooth plan does not
            return _plan_stops(ctx, why, t_alloc_ms, alloc, notes)
        except PlanError:
            raise exc from None
    except PlanError as exc:
        if exc is not why:
            raise  # out of time
    return _plan_stops(ctx, why, t_alloc_ms, alloc, notes)


def _shorter_stops(ctx: PlanContext, res: PlanResult, why: PlanError, t_alloc_ms: float, alloc, notes) -> PlanResult:
    """``res`` or, when shorter, the plan that stops at every waypoint: where eq. (13) meets
    durations decades apart, its smooth plan can be 100× longer than the stops' closed forms."""
    req = ctx.request
    if req.options.durations is not None or not (req.start.is_rest and req.end.is_rest):
        return res
    if float(stop_durations(req, accel=True).sum()) >= STOPS_PREFERRED_BELOW * res.duration:
        return res
    try:
        stops = _plan_stops(ctx, why, t_alloc_ms, alloc, notes)
    except PlanError:
        stops = None  # out of time: the smooth plan stands
    best = stops if stops is not None and stops.duration < STOPS_PREFERRED_BELOW * res.duration else res
    timings = {**best.diagnostics.timings_ms, "total": ctx.elapsed_ms()}  # the try counts
    return dataclasses.replace(best, diagnostics=dataclasses.replace(best.diagnostics, timings_ms=timings))


STOPS_PREFERRED_BELOW = 0.5
"""The stops replace a smooth last-rung plan only when shorter than this fraction of it (a
stop at every waypoint is a worse motion than a smooth pass: only a large gain pays for it)."""


def _plan_smooth(ctx: PlanContext, why: PlanError, t_alloc_ms: float, alloc, notes) -> PlanResult:
    """The closed-form minimum-crackle plan at eq. (13)'s durations, grown uniformly until its
    exact peaks (and the robot check) keep every limit; raises ``why`` when it cannot."""
    req = ctx.request
    opts = req.options
    tol = ctx.settings.certify_tol
    guaranteed = opts.accel_limit == AccelLimit.GUARANTEED
    fixed = opts.durations is not None
    limits = robot_limits_of(ctx) if guaranteed else None
    try:
        T0 = start_durations(ctx)
    except (np.linalg.LinAlgError, ValueError, FloatingPointError) as exc:
        raise why from exc
    T = T0.copy()
    worst_prev = math.inf
    check_ms = 0.0
    chk = None
    for round_ in range(LAST_RUNG_ROUNDS):
        ctx.check_deadline(hard=True)
        if not (np.all(np.isfinite(T)) and np.all(T > 0.0) and float(T.max()) <= MAX_SEGMENT_S):
            raise why  # the growth ran away (a moving boundary state whose peak grows with time)
        try:
            with np.errstate(all="ignore"):
                axes = tuple(closed_form_axes(req, T))
                cert = certify(axes, req.limits, opts.speed_limit)
        except (np.linalg.LinAlgError, ValueError, FloatingPointError) as exc:
            raise why from exc  # durations so far apart that the closed form is singular
        if not all(np.isfinite(v) for v in (cert.speed_ratio, cert.yaw_rate_ratio, cert.accel_ratio)):
            raise why
        keeps = cert.velocity_ok(tol) and (not guaranteed or cert.accel_ratio <= 1 + tol)
        chk = None
        if keeps and limits is not None:
            tc = time.perf_counter()
            chk = check_trajectory(Trajectory(axes, np.concatenate([[0.0], np.cumsum(T)])), ctx.model, limits,
                                   deadline=ctx.ladder_deadline(hard=True))[0]
            check_ms += (time.perf_counter() - tc) * 1e3
        if keeps and (chk is None or chk.ok):
            what = ("the closed-form minimum-crackle plan at the fixed durations" if fixed else
                    f"the closed-form minimum-crackle plan at eq. (13)'s durations grown ×{(T / T0).max():.4g} "
                    f"in {round_} rounds")
            return _result(ctx, axes, np.concatenate([[0.0], np.cumsum(T)]), float((T / T0).max()), float(T0.sum()),
                           cert, chk, limits, why, t_alloc_ms, alloc, notes, what, check_ms)
        if fixed:
            if not keeps:
                names = [("speed", cert.speed_ratio), ("yaw_rate", cert.yaw_rate_ratio)]
                if guaranteed:
                    names.append(("accel/yaw_accel", cert.accel_ratio))
                broken = ", ".join(f"{n} ×{r:.4g}" for n, r in names if r > 1 + tol)
                raise InfeasibleError(
                    f"no certified plan at these fixed durations: the SOS program did not solve ({why}) and the "
                    f"closed-form plan at them breaks {broken}",
                    [FieldError("/options/durations", "too short for these limits (no certified plan found)")])
            raise InfeasibleError("these fixed durations break a robot limit",
                                  broken_limit_errors(chk, "/options/durations"))
        # every segment grows alike, by what a uniform time scaling predicts (exact for a
        # plan from rest to rest: velocity ∝ 1/g, acceleration ∝ 1/g²); the closed form is
        # re-solved at the new durations, so a moving start or end keeps its state
        want = max(cert.speed_ratio, cert.yaw_rate_ratio, math.sqrt(cert.accel_ratio) if guaranteed else 0.0,
                   chk.uniform_growth() if chk is not None else 1.0)
        if want > LAST_RUNG_STALL * worst_prev:
            want = max(want, 1.5)  # a moving boundary made the peak grow with the durations
        worst_prev = want
        T = T * max(want * LAST_RUNG_SLACK, 1.0 + 10 * tol)
    raise why


CHECK_COST_S_PER_POINT = 1.5e-5
"""A prior for what the robot-limit check costs per grid point, s (about 1e-5 on a loaded
2-core VM: the full flat map, torques and bounds): what the stops' budget is sized by."""


MOVING_END_GRID = np.geomspace(1e-3, 1e3, 73)
"""Durations tried for a segment at a moving start or end, × its rest-to-rest duration (the
peak is not monotone in the duration there: a start acceleration overshoots more the longer
the segment, a short one must cover its distance fast)."""


def stops_cost_s(req) -> float:
    """What the plan that stops at every waypoint is expected to take, s: its robot check (two
    rounds with ``accel_limit=guaranteed``, the report's one otherwise) and 5 ms for the rest."""
    guaranteed = req.options.accel_limit == AccelLimit.GUARANTEED
    try:
        with np.errstate(all="ignore"):
            T = (np.array(req.options.durations, float) if req.options.durations is not None
                 else stop_durations(req, True))
    except (ValueError, FloatingPointError):
        return 5e-3
    if not np.all(np.isfinite(T)):
        return 5e-3
    # the check starts only if its pilot's prediction × CHECK_COST_MARGIN fits
    return 5e-3 + len(check_grid(float(T.sum()))) * CHECK_COST_S_PER_POINT * CHECK_COST_MARGIN * (STOPS_CHECKS if guaranteed else 1)


STOP_ROUNDS = 8
"""Most robot-limit rounds of the stops (each grows the offending segments and re-checks)."""

BRAKE_GRID_S = np.geomspace(1e-4, 1e4, 97)
"""Brake (launch) durations tried, s, when a moving start's (end's) segment cannot keep the
limits on its own."""


def _plan_stops(ctx: PlanContext, why: PlanError, t_alloc_ms: float, alloc, notes) -> PlanResult:
    """The plan that stops at every waypoint (:func:`~planner_core.trajectory._unconstrained.stop_plan`):
    rest-to-rest segments at the closed-form durations that keep the velocity and
    acceleration limits exactly (in either ``accel_limit`` mode); a segment at a moving start or
    end at the shortest duration of ``MOVING_END_GRID`` that keeps them, else a brake to rest
    (a launch from rest) at the shortest duration of ``BRAKE_GRID_S`` that does; then the
    segments that break a robot limit on the check grid grown, re-checked. Raises ``why`` when
    no durations keep every limit, DeadlineError when the budget runs out."""
    req = ctx.request
    tol = ctx.settings.certify_tol
    guaranteed = req.options.accel_limit == AccelLimit.GUARANTEED
    limits = robot_limits_of(ctx) if guaranteed else None
    fixed = req.options.durations is not None

    def keeps_accel(v_ratio, a_ratio):
        return (v_ratio <= 1 + tol) & (a_ratio <= 1 + tol)

    def keeps_velocity(v_ratio, a_ratio):
        return v_ratio <= 1 + tol

    # the acceleration limit first in either mode: without it a brake from a moving start can
    # take 0.1 ms (no robot could follow); with accel_limit=allocation, velocity alone after
    keeps = keeps_accel
    ends = StopEnds()
    if fixed:
        T = np.array(req.options.durations, float)
        keeps = keeps_accel if guaranteed else keeps_velocity
    else:
        for keeps in (keeps_accel,) if guaranteed else (keeps_accel, keeps_velocity):
            try:
                # with accel_limit=allocation a fade is no reason to keep the acceleration,
                # which is not a limit there: velocity alone first (#3: 17 s, not 647 s)
                T, ends = _stop_durations(ctx, keeps, accel=keeps is keeps_accel,
                                          fade=guaranteed or keeps is keeps_velocity)
                break
            except ValueError as exc:
                if keeps is keeps_velocity or guaranteed:
                    raise _unmet_boundary(exc, why) from exc
    T0 = T.copy()
    check_ms = 0.0
    moving = {0: "start", req.n_segments - 1: "end"}
    moving = {j: side for j, side in moving.items()
              if not fixed and not (req.start if side == "start" else req.end).is_rest}
    last_ratio = None
    for round_ in range(STOP_ROUNDS):
        ctx.check_deadline(hard=True)
        if not (np.all(np.isfinite(T)) and float(T.max()) <= MAX_SEGMENT_S):
            raise why
        with np.errstate(all="ignore"):
            sp = stop_plan(req, T, ends)
            cert = certify(sp.axes, req.limits, req.options.speed_limit)
        if not keeps(max(cert.speed_ratio, cert.yaw_rate_ratio), cert.accel_ratio):
            raise why  # a moving end's segment broke a limit once grown for the robot
        chk = None
        if limits is not None:
            tc = time.perf_counter()
            chk = check_trajectory(Trajectory(sp.axes, sp.waypoint_times), ctx.model, limits,
                                   deadline=ctx.ladder_deadline(hard=True))[0]
            check_ms += (time.perf_counter() - tc) * 1e3
        if chk is None or chk.ok:
            at = "the fixed durations" if fixed else "their closed-form durations"
            if round_:
                at += f", grown up to ×{(T / T0).max():.4g} for the robot"
            pieces = [f"a {d:.4g} s {k}" for k, d in (
                ("fade of the start's acceleration", ends.prelude_s), ("brake from the start state", ends.brake_s),
                ("launch into the end state", ends.launch_s), ("rise to the end's acceleration", ends.postlude_s))
                if d > 0]
            what = (f"the plan that stops at every waypoint (rest-to-rest nonics at {at}"
                    + "".join(f", {e}" for e in pieces) + ")")
            return _result(ctx, sp.axes, sp.waypoint_times, float((T / T0).max()), float(T0.sum()), cert, chk,
                           limits, why, t_alloc_ms, alloc, notes, what, check_ms)
        if fixed:
            raise why
        ratio = np.max(np.stack(list(chk.ratio.values())), axis=0)
        # a moving end's segment whose robot limit did not fall as it grew: the start (end)
        # velocity held while the yaw turns it sideways on a Mecanum drive; a brake to rest
        # (a launch from rest) keeps that velocity for a moment only
        stuck = [side for j, side in moving.items() if ratio[j] > 1.0 and last_ratio is not None
                 and ratio[j] >= STOP_STUCK_RATIO * last_ratio[j]
                 and (ends.brake_s if side == "start" else ends.launch_s) == 0.0]
        last_ratio = ratio
        if stuck:
            switched = np.zeros(len(T), bool)
            switched[[j for j, side in moving.items() if side in stuck]] = True
            grown = T
            try:
                T, ends = _stop_durations(ctx, keeps, accel=keeps is keeps_accel, fade=True,
                                          brake_sides=(*stuck, *(("start",) if ends.brake_s > 0 else ()),
                                                       *(("end",) if ends.launch_s > 0 else ())))
            except ValueError as exc:
                raise _unmet_boundary(exc, why) from None
            # a switched segment starts again from its closed form; elsewhere the robot
            # rounds' growth stands
            T0 = np.where(switched, T, T0)
            T, last_ratio = np.where(switched, T, np.maximum(T, grown)), None
            continue
        # a brake (launch) keeps its duration: it was checked on the robot alone, and a
        # longer one from a moving state need not keep the velocity and acceleration limits
        T = T * chk.growth(max_growth=4.0, min_growth=1.05)
    raise why


class UnmetBoundaryError(ValueError):
    """No brake to rest from a boundary state (a launch into it), after any fade of
    ``PRELUDE_GRID_S``, keeps the robot's limits: the brake is a piece of its own, so the
    boundary state and the limits alone decide this."""

    def __init__(self, side: str, kinds: set[RobotLimitKind]):
        super().__init__(f"no brake from the {side} state keeps the robot's limits")
        self.side = side
        self.kinds = kinds


def _unmet_boundary(exc: ValueError, why: PlanError) -> PlanError:
    """The error of a plan whose stops found no brake: a 422 naming the boundary and the robot
    limits when it was the robot's (#836: a -17 rad/s² end yaw acceleration under a 0.0079
    rad/s yaw-rate limit is reached only by a yaw jerk whose lean needs 10⁴× the torque),
    else the SOS rungs' own error (an InfeasibleError of theirs stands)."""
    if not isinstance(exc, UnmetBoundaryError) or isinstance(why, InfeasibleError):
        return why
    side = exc.side
    names = ", ".join(sorted(k.value for k in exc.kinds))
    how = ("the brakes to rest from it, after a fade of its acceleration" if side == "start" else
           "the launches from rest into it, with a rise to its acceleration")
    grid = f"{PRELUDE_GRID_S[0]:g}–{PRELUDE_GRID_S[-1]:g} s"
    msg = (f"no plan found from this {side} state: {how} of {grid}, that keep the speed and acceleration "
           f"limits break the robot's {names} limit")
    errs = [FieldError(f"/{side}", f"{how} ({grid}) within the speed and acceleration limits break the "
                                   f"robot's {names} limit")]
    errs += [FieldError(LIMIT_POINTER[k], f"broken by every brake from /{side} that keeps the speed and acceleration limits")
             for k in sorted(exc.kinds, key=lambda k: k.value)]
    return InfeasibleError(f"{msg} (the SOS rungs: {why})", errs)


STOP_STUCK_RATIO = 0.98
"""A moving end's segment whose worst robot-limit ratio stays above this fraction of the last
round's after growing is stuck: the stops brake (launch) there instead."""


def _stop_durations(ctx: PlanContext, keeps, accel: bool, brake_sides: tuple[str, ...] = (),
                    fade: bool = True) -> tuple[np.ndarray, StopEnds]:
    """(T, ends) of the stops: closed forms for the rest-to-rest segments, a moving end's
    segment searched (``_moving_end_duration``), else a brake or launch (``_brake_duration``)
    and the closed forms again from its free point. ``brake_sides`` ("start", "end") brake or
    launch at once; ``fade``: a brake may start with a fade (``_brake_duration``). ValueError
    when neither keeps the limits."""
    req = ctx.request
    moving = [(j, side) for j, side in ((0, "start"), (req.n_segments - 1, "end"))
              if not (req.start if side == "start" else req.end).is_rest]
    guaranteed = req.options.accel_limit == AccelLimit.GUARANTEED
    ends = StopEnds()
    for side in brake_sides:
        if not (req.start if side == "start" else req.end).is_rest:
            ends = _brake_duration(ctx, side, keeps, ends, fade)
    for _ in range(3):  # each pass may switch one side to a brake or launch
        # the brake's and launch's free points do not depend on the segments' durations
        knots = stop_plan(req, np.ones(req.n_segments), ends).segment_knots()
        T = stop_durations(req, accel, knots)
        if guaranteed and req.limits.base_speed is not None:
            # a rest-to-rest segment is straight: its base speed is its planar flat speed,
            # c_v·|Δxy|/T, but for the lean's share (the robot check's margin and a little more)
            dxy = np.hypot(*np.diff(knots[:, :2], axis=0).T)
            T = np.maximum(T, SMOOTHSTEP_VELOCITY_PEAK * dxy * BASE_SPEED_SLACK
                           / ((1.0 - CHECK_MARGIN) * req.limits.base_speed))
        switched = False
        for j, side in moving:
            if (ends.brake_s if side == "start" else ends.launch_s) > 0:
                continue
            try:
                T[j] = _moving_end_duration(ctx, T, j, keeps, ends)
            except ValueError:
                ends = _brake_duration(ctx, side, keeps, ends, fade)
                switched = True
                break
        if not switched:
            return T, ends
    raise ValueError("no stop durations keep the limits")


def _first_keeping(ctx: PlanContext, T: np.ndarray, C: np.ndarray, keeps) -> int:
    """Index of the first of the candidate nonics ``C`` (3, K, 10) over ``T`` (K,) that keeps
    the limits (exact peaks, one batch); ValueError when none does."""
    req = ctx.request
    ctx.check_deadline(hard=True)
    with np.errstate(all="ignore"):
        v, a = nonic_peak_ratios(T, C, req.limits.velocity_vector(), req.limits.accel_vector(),
                                 req.options.speed_limit == SpeedLimit.ISOTROPIC)
    ok = np.flatnonzero(keeps(v, a))
    if ok.size == 0:
        raise ValueError("no candidate duration keeps the limits")
    return int(ok[0])


def _moving_end_duration(ctx: PlanContext, T: np.ndarray, j: int, keeps, ends: StopEnds | None = None) -> float:
    """The shortest duration of ``MOVING_END_GRID`` × ``T[j]`` at which segment j alone (at a
    moving start or end, the other end at rest unless it is the plan's moving end too) keeps
    the limits; raises DeadlineError past the deadline, ValueError when none does."""
    ends = StopEnds() if ends is None else ends
    d = stop_plan(ctx.request, T, ends).knot_derivatives
    k = j + ends.before  # segment j's piece
    Tg = T[j] * MOVING_END_GRID
    K = len(Tg)
    C = nonic_pieces(Tg, np.repeat(d[k : k + 1], K, axis=0), np.repeat(d[k + 1 : k + 2], K, axis=0))
    return float(Tg[_first_keeping(ctx, Tg, C, keeps)])


def _brake_duration(ctx: PlanContext, side: str, keeps, ends: StopEnds, fade: bool = True) -> StopEnds:
    """``ends`` with a brake from the start state to rest (``side="end"``: a launch from rest
    into the end state) at the shortest duration of ``BRAKE_GRID_S`` that keeps the limits
    (and, with ``accel_limit=guaranteed``, the robot's); where none does, the shortest prelude
    of ``PRELUDE_GRID_S`` (postlude) that lets one (``fade``). DeadlineError past the
    deadline, ValueError when neither keeps them."""
    req = ctx.request
    knots = filled_knots(req)
    # the launch is the reversed brake: its peaks are the same, so one search serves both
    state = req.start.derivatives() if side == "start" else req.end.derivatives() * REVERSED
    p0 = knots[0] if side == "start" else knots[-1]
    limits = robot_limits_of(ctx) if req.options.accel_limit == AccelLimit.GUARANTEED else None
    key_brake, key_prelude = ("brake_s", "prelude_s") if side == "start" else ("launch_s", "postlude_s")
    try:
        brake = _shortest_brake(ctx, side, state, p0, keeps, limits)
        return dataclasses.replace(ends, **{key_brake: brake, key_prelude: 0.0})
    except ValueError as exc:
        if not fade:
            raise
        no_fade = exc
    # a start acceleration (or jerk) near its limit: a single brake nonic carries it over its
    # whole length and overshoots; a short fade to zero acceleration first, then the brake
    # every candidate's fade rated in one batch of exact peaks, as the other grid searches
    K = len(PRELUDE_GRID_S)
    start1 = np.zeros((K, ORDERS, 3))
    start1[:, 0], start1[:, 1:] = p0, state
    end1 = np.stack([prelude_end(state, p0, float(tau)) for tau in PRELUDE_GRID_S])
    with np.errstate(all="ignore"):
        v, a = nonic_peak_ratios(PRELUDE_GRID_S, nonic_pieces(PRELUDE_GRID_S, start1, end1),
                                 req.limits.velocity_vector(), req.limits.accel_vector(),
                                 req.options.speed_limit == SpeedLimit.ISOTROPIC)
    robot_kinds: set[RobotLimitKind] = set()
    for k in np.flatnonzero(keeps(v, a)):
        ctx.check_deadline(hard=True)
        tau = float(PRELUDE_GRID_S[k])
        try:
            brake = _shortest_brake(ctx, side, end1[k, 1:], end1[k, 0], keeps, limits,
                                    prelude=(tau, start1[k], end1[k]))
        except UnmetBoundaryError as exc:
            robot_kinds |= exc.kinds
            continue
        except ValueError:
            continue
        return dataclasses.replace(ends, **{key_brake: brake, key_prelude: tau})
    if isinstance(no_fade, UnmetBoundaryError):
        robot_kinds |= no_fade.kinds
    if robot_kinds:
        raise UnmetBoundaryError(side, robot_kinds)
    raise ValueError("no brake keeps the limits")


BASE_SPEED_SLACK = 1.02
"""The stops' rest-to-rest durations are sized for ``limits.base_speed`` with this much room
for the lean's share of the base's speed (its peak 2.46× the limit on request #187 when only
the robot rounds saw it; the rounds then ran out)."""

PRELUDE_GRID_S = np.geomspace(1e-5, 1e2, 36)
"""Prelude (postlude) durations tried, s, where no brake (launch) alone keeps the limits."""

BRAKE_ROBOT_TRIES = 12
"""Brake durations (the next ones up ``BRAKE_GRID_S``, to ×10) the robot check tries
beyond the shortest that keeps the velocity and acceleration limits."""


def _shortest_brake(ctx: PlanContext, side: str, state: np.ndarray, p0: np.ndarray, keeps, limits,
                    prelude: tuple[float, np.ndarray, np.ndarray] | None = None) -> float:
    """The shortest duration of ``BRAKE_GRID_S`` at which the brake from ``state`` (orders
    1..4, (4, 3); the reversed end state for ``side="end"``) at ``p0`` to rest keeps the
    limits, and ``limits`` (the robot's, or None) on the brake alone, forward in time (after
    ``prelude`` (τ, its start data, its end data) when given). ValueError when none does."""
    K = len(BRAKE_GRID_S)
    start = np.zeros((K, ORDERS, 3))
    end = np.zeros((K, ORDERS, 3))
    start[:, 0], start[:, 1:] = p0, state
    end[:, 0] = brake_position(state, p0, BRAKE_GRID_S)
    first = _first_keeping(ctx, BRAKE_GRID_S, nonic_pieces(BRAKE_GRID_S, start, end), keeps)
    if limits is None:
        return float(BRAKE_GRID_S[first])
    flip = np.vstack([[1.0], REVERSED])  # orders 0..4 run backwards
    # a brake at the acceleration limit may lean past the robot's: one short check each
    kinds: set[RobotLimitKind] = set()
    last = math.inf
    for k in range(first, min(first + BRAKE_ROBOT_TRIES, K)):
        Tb = float(BRAKE_GRID_S[k])
        pieces = [(Tb, start[k], end[k])]
        if prelude is not None:
            pieces.insert(0, prelude)
        if side == "end":  # forward in time: each piece reversed, in reverse order
            pieces = [(T, b * flip, a * flip) for T, a, b in reversed(pieces)]
        dur = np.array([T for T, _, _ in pieces])
        breaks = np.concatenate([[0.0], np.cumsum(dur)])
        C = [nonic_pieces(np.array([T]), a[None], b[None]) for T, a, b in pieces]
        axes = tuple(PiecewisePolynomial(breaks, np.concatenate([c[ax] for c in C]), (9,) * len(C))
                     for ax in range(3))
        chk = check_trajectory(Trajectory(axes, breaks[[0, -1]]), ctx.model, limits,
                               deadline=ctx.ladder_deadline(hard=True))[0]
        if chk.ok:
            return Tb
        worst = max(chk.ratio, key=lambda kind: float(np.max(chk.ratio[kind])))
        kinds.add(worst)
        ratio = chk.worst_ratio()
        if ratio >= STOP_STUCK_RATIO * last:
            break  # a longer brake does not help: the fade (or the state itself) breaks it
        last = ratio
    raise UnmetBoundaryError(side, kinds)


def _result(ctx: PlanContext, axes, waypoint_times: np.ndarray, growth: float, start_duration_s: float, cert,
            chk, limits, why: PlanError, t_alloc_ms: float, alloc, notes, what: str, check_ms: float) -> PlanResult:
    req = ctx.request
    warning = (f"last rung: no SOS plan ({why}); this is {what}, whose exact "
               "peaks (root finding) keep every limit: certified, but not the SOS program's optimum")
    diag = diagnostics(
        ctx, cert, certified=True, time_stretch=growth,
        allocation_duration_s=start_duration_s, pieces_per_axis=(axes[0].n_pieces,) * 3, solver_status="closed_form",
        allocation_iterations=getattr(alloc, "iterations", 0) if alloc is not None else 0, sdp_iterations=(),
        timings_ms={"time_allocation": t_alloc_ms, "sdp_build": 0.0, "sdp_solve": 0.0, "certification": 0.0,
                    "total": ctx.elapsed_ms()},
        warnings=(*notes, warning), certificate="exact_peaks",
    )
    res = PlanResult(req, Trajectory(tuple(axes), np.asarray(waypoint_times, float)), diag, alloc, None)
    if limits is None:  # accel_limit=allocation: the robot's limits reported, not held
        return report_robot_limits(ctx, res)
    return with_limit_report(ctx, res, chk, limits, held=True, extra_ms=check_ms)
