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
315/128 · Δ/T, acceleration 9.37 · Δ/T²), so each segment's duration is known at once; only
a segment at a moving start or end is searched on a grid. The plan is certified in the sense of ``diagnostics.certified``
(exact peaks within 1 + 1e-6 of every limit), not optimal for the SOS program: the
warnings say so (docs/method.md, "The last rung").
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
from ..contract._types import AccelLimit
from ..robot._limits import broken_limit_errors, check_grid, check_trajectory
from ..trajectory import Trajectory
from ..trajectory._polynomial import PiecewisePolynomial
from ..trajectory._unconstrained import (
    closed_form_axes,
    stop_axes,
    stop_durations,
    unconstrained_durations,
)
from ._context import PlanContext
from ._diagnostics import diagnostics
from ._guaranteed import report_robot_limits, robot_limits_of, with_limit_report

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
        smooth = dataclasses.replace(ctx, deadline=ctx.deadline - _stops_cost_s(ctx), reserve_s=0.0)
    try:
        if smooth.out_of_time(hard=True):
            raise DeadlineError("no time left for the smooth closed-form plan")
        res = _plan_smooth(smooth, why, t_alloc_ms, alloc, notes)
        return _shorter_stops(ctx, res, why, t_alloc_ms, alloc, notes)
    except DeadlineError as exc:
        if exc is not why and ctx.out_of_time(hard=True):
            raise
    except InfeasibleError as exc:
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
    if float(stop_durations(req, req.options.accel_limit == AccelLimit.GUARANTEED).sum()) >= res.duration:
        return res
    try:
        stops = _plan_stops(ctx, why, t_alloc_ms, alloc, notes)
    except PlanError:
        return res  # out of time, or the robot check grew the stops: the smooth plan stands
    return stops if stops.duration < res.duration else res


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
            return _result(ctx, axes, T, T0, cert, chk, limits, why, t_alloc_ms, alloc, notes, what, check_ms)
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


def _stops_cost_s(ctx: PlanContext) -> float:
    """What :func:`_plan_stops` is expected to take, s: its robot check (two rounds with
    ``accel_limit=guaranteed``, the report's one otherwise) and 5 ms for the rest."""
    req = ctx.request
    guaranteed = req.options.accel_limit == AccelLimit.GUARANTEED
    T = np.array(req.options.durations, float) if req.options.durations is not None else stop_durations(req, guaranteed)
    return 5e-3 + len(check_grid(float(T.sum()))) * CHECK_COST_S_PER_POINT * (2 if guaranteed else 1)


def _plan_stops(ctx: PlanContext, why: PlanError, t_alloc_ms: float, alloc, notes) -> PlanResult:
    """The plan that stops at every waypoint (:func:`~planner_core.trajectory._unconstrained.stop_axes`):
    rest-to-rest segments at the closed-form durations that keep the velocity (and, with
    ``accel_limit=guaranteed``, acceleration) limits exactly, a segment at a moving start or
    end at the shortest duration of ``MOVING_END_GRID`` that keeps them, then the segments
    that break a robot limit on the check grid grown, re-checked. Raises ``why`` when no
    durations keep every limit, DeadlineError when the budget runs out."""
    req = ctx.request
    tol = ctx.settings.certify_tol
    guaranteed = req.options.accel_limit == AccelLimit.GUARANTEED
    limits = robot_limits_of(ctx) if guaranteed else None
    fixed = req.options.durations is not None

    def keeps(cert) -> bool:
        return cert.velocity_ok(tol) and (not guaranteed or cert.accel_ratio <= 1 + tol)

    T = np.array(req.options.durations, float) if fixed else stop_durations(req, accel=guaranteed)
    if not fixed:
        for j in {0, len(T) - 1}:
            if (j == 0 and not req.start.is_rest) or (j == len(T) - 1 and not req.end.is_rest):
                try:
                    T[j] = _moving_end_duration(ctx, T, j, keeps)
                except ValueError as exc:
                    raise why from exc
    T0 = T.copy()
    check_ms = 0.0
    for round_ in range(LAST_RUNG_ROUNDS):
        ctx.check_deadline(hard=True)
        if not (np.all(np.isfinite(T)) and float(T.max()) <= MAX_SEGMENT_S):
            raise why
        with np.errstate(all="ignore"):
            axes = tuple(stop_axes(req, T))
            cert = certify(axes, req.limits, req.options.speed_limit)
        if not keeps(cert):
            raise why  # a moving end's segment broke a limit once grown for the robot
        chk = None
        if limits is not None:
            tc = time.perf_counter()
            chk = check_trajectory(Trajectory(axes, np.concatenate([[0.0], np.cumsum(T)])), ctx.model, limits,
                                   deadline=ctx.ladder_deadline(hard=True))[0]
            check_ms += (time.perf_counter() - tc) * 1e3
        if chk is None or chk.ok:
            at = "the fixed durations" if fixed else "their closed-form durations"
            if round_:
                at += f", grown up to ×{(T / T0).max():.4g} for the robot"
            what = f"the plan that stops at every waypoint (rest-to-rest nonics at {at})"
            return _result(ctx, axes, T, T0, cert, chk, limits, why, t_alloc_ms, alloc, notes, what, check_ms)
        if fixed:
            raise why
        T = T * chk.growth(max_growth=4.0, min_growth=1.05)
    raise why


def _moving_end_duration(ctx: PlanContext, T: np.ndarray, j: int, keeps) -> float:
    """The shortest duration of ``MOVING_END_GRID`` × ``T[j]`` at which segment j alone (at a
    moving start or end, the other end at rest unless it is the plan's moving end too) keeps
    the limits; raises DeadlineError past the deadline, ValueError when none does."""
    req = ctx.request
    for g in MOVING_END_GRID:
        ctx.check_deadline(hard=True)
        Tj = T.copy()
        Tj[j] = T[j] * g
        with np.errstate(all="ignore"):
            axes = stop_axes(req, Tj)
            one = tuple(PiecewisePolynomial(np.array([0.0, Tj[j]]), ax.coeffs[j : j + 1], (9,)) for ax in axes)
            cert = certify(one, req.limits, req.options.speed_limit)
        if keeps(cert):
            return float(Tj[j])
    raise ValueError(f"no duration keeps the limits on segment {j} from its moving boundary state")


def _result(ctx: PlanContext, axes, T: np.ndarray, T0: np.ndarray, cert, chk, limits, why: PlanError,
            t_alloc_ms: float, alloc, notes, what: str, check_ms: float) -> PlanResult:
    req = ctx.request
    growth = T / T0
    warning = (f"last rung: no SOS plan ({why}); this is {what}, whose exact "
               "peaks (root finding) keep every limit: certified, but not the SOS program's optimum")
    diag = diagnostics(
        ctx, cert, certified=True, time_stretch=float(growth.max()),
        allocation_duration_s=float(T0.sum()), pieces_per_axis=(len(T),) * 3, solver_status="closed_form",
        allocation_iterations=getattr(alloc, "iterations", 0) if alloc is not None else 0, sdp_iterations=(),
        timings_ms={"time_allocation": t_alloc_ms, "sdp_build": 0.0, "sdp_solve": 0.0, "certification": 0.0,
                    "total": ctx.elapsed_ms()},
        warnings=(*notes, warning), certificate="exact_peaks",
    )
    res = PlanResult(req, Trajectory(tuple(axes), np.concatenate([[0.0], np.cumsum(T)])), diag, alloc, None)
    if limits is None:  # accel_limit=allocation: the robot's limits reported, not held
        return report_robot_limits(ctx, res)
    return with_limit_report(ctx, res, chk, limits, held=True, extra_ms=check_ms)
