"""The last rung of the fallback order: a plan that keeps every limit without an SOS program.

When every SOS rung has failed, or too little of the budget is left for another, the plan is
the closed-form minimum-crackle plan (one nonic per segment, C⁴, through every waypoint and
boundary derivative; :mod:`planner_core.trajectory._unconstrained`) at segment durations
grown until its *exact* peaks (root finding) keep the velocity limits (and, with
``accel_limit=guaranteed``, the acceleration limits and the robot's limits on the check
grid). Each round re-solves the closed form at the new durations, so a moving start or end
keeps its state: durations grow, nothing is time-scaled. With fixed ``options.durations`` it
is one evaluation: it keeps the limits at those durations or the request is a 422 naming
``/options/durations``. The plan is certified in the sense of ``diagnostics.certified``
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
from ..trajectory._unconstrained import closed_form_axes, unconstrained_durations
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
    """The closed-form plan at durations grown until it keeps every limit (module docstring).
    Raises InfeasibleError (fixed durations that break a limit), DeadlineError (the budget
    ran out) or ``why`` (no durations found within ``LAST_RUNG_ROUNDS``)."""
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
            _check_fits_budget(ctx, float(T.sum()))
            tc = time.perf_counter()
            chk = check_trajectory(Trajectory(axes, np.concatenate([[0.0], np.cumsum(T)])), ctx.model, limits)[0]
            check_ms += (time.perf_counter() - tc) * 1e3
        if keeps and (chk is None or chk.ok):
            return _result(ctx, axes, T, T0, cert, chk, limits, why, t_alloc_ms, alloc, notes, round_, check_ms)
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
"""What the robot-limit check costs per grid point, s (about 1e-5 on a loaded 2-core VM: the
full flat map, torques and bounds), doubled: it cannot stop midway, so it starts only if it fits."""


def _check_fits_budget(ctx: PlanContext, duration_s: float) -> bool:
    """Raise DeadlineError when the robot-limit check of a plan this long would end past the
    deadline (a 504 on time, not a plan late); True when it fits or there is no deadline."""
    end = ctx.ladder_deadline(hard=True)
    if end is not None and time.perf_counter() + len(check_grid(duration_s)) * CHECK_COST_S_PER_POINT > end:
        raise DeadlineError(f"no certified plan within options.timeout_ms = {ctx.request.options.timeout_ms:g} ms "
                            f"(the robot-limit check of the last rung's {duration_s:.4g} s plan would not end in time)")
    return True


def _result(ctx: PlanContext, axes, T: np.ndarray, T0: np.ndarray, cert, chk, limits, why: PlanError,
            t_alloc_ms: float, alloc, notes, rounds: int, check_ms: float) -> PlanResult:
    req = ctx.request
    growth = T / T0
    what = ("at the fixed durations" if req.options.durations is not None else
            f"at eq. (13)'s durations grown ×{growth.max():.4g} in {rounds} rounds")
    warning = (f"last rung: no SOS plan ({why}); this is the closed-form minimum-crackle plan {what}, whose exact "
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
        try:
            _check_fits_budget(ctx, float(T.sum()))
        except DeadlineError:  # a report only: the plan goes without it rather than late
            return dataclasses.replace(res, diagnostics=dataclasses.replace(diag, warnings=(
                *diag.warnings, "robot limits: not checked (too little of the budget was left to check this plan)")))
        return report_robot_limits(ctx, res)
    return with_limit_report(ctx, res, chk, limits, held=True, extra_ms=check_ms)
