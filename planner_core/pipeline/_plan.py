"""The planning pipeline: request → time allocation → pieces → SOS program per axis →
certification (docs/conventions.md §3–§5).

:func:`plan` is the entry point; the stages are :mod:`planner_core.allocation`,
:mod:`planner_core.trajectory`, :mod:`planner_core.sos` and :mod:`planner_core._certify`,
driven by :mod:`._stretch` (time stretches and the cone fallback), :mod:`._guaranteed` (the
acceleration-limit growth rounds) and :mod:`._unconstrained` (``velocity_constraint=none``).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from .._errors import (
    DeadlineError,
    FieldError,
    InfeasibleError,
    PlanError,
    RequestError,
    SolverError,
)
from .._settings import DEFAULT_SETTINGS, PlannerSettings
from ..allocation import allocate
from ..contract._result import PlanResult
from ..contract._types import AccelLimit, PlanRequest, SpeedLimit, VelocityConstraint, WarmStart
from ..robot import RobotLimits, RobotModel, default_model, resolve_start_state
from ._bounds import refuse_sample_cap, refuse_short_durations
from ._context import PlanContext
from ._guaranteed import plan_guaranteed, report_robot_limits, unmeetable_robot_limits
from ._last_rung import plan_last_rung, stops_cost_s
from ._stretch import plan_from_allocation
from ._unconstrained import plan_unconstrained


def plan(
    request: PlanRequest | Mapping,
    *,
    model: RobotModel | None = None,
    warm_start: PlanResult | WarmStart | None = None,
    settings: PlannerSettings | None = None,
) -> PlanResult:
    """Plan a trajectory. Raises a :class:`~planner_core.PlanError` subclass on failure.

    ``model``: the robot (default: :func:`~planner_core.default_model`); it sets the safe
    yaw-rate limit and turns a measured ``start.state`` into flat outputs. ``warm_start``
    (or the request's ``previous``): the last plan, to seed the time allocation and the
    certificates' active set; it never changes what is guaranteed. ``settings``: the
    planner's tuning (:class:`~planner_core.PlannerSettings`).
    """
    t_start = time.perf_counter()
    req = request if isinstance(request, PlanRequest) else PlanRequest.from_dict(request)
    model = default_model() if model is None else model
    if req.robot is not None and req.robot != model.name:
        raise RequestError(
            f"the request names robot {req.robot!r}, but this plan is for {model.name!r}",
            [FieldError("/robot", f"must be {model.name!r} here (pass that robot's model to plan, "
                                  "or serve it: cmd-planner serve --robot PARAMS.json)")])
    settings = DEFAULT_SETTINGS if settings is None else settings
    singular, yaw_cap = model.singularity_yaw_rate_rad_s, model.max_yaw_rate_rad_s
    if req.limits.yaw_rate >= yaw_cap:
        raise RequestError(
            f"limits.yaw_rate {req.limits.yaw_rate:g} rad/s is at or above the robot's safe yaw-rate "
            f"limit {yaw_cap:.3g} rad/s (flatness singularity at {singular:.3g} rad/s)",
            [FieldError("/limits/yaw_rate", f"must be below {yaw_cap:.4g} rad/s")],
        )
    if req.start_state is not None:
        _refuse_fallen_start(req, model)
        req = resolve_start_state(req, model.constants, model.dynamics)
    refuse_sample_cap(req, model)
    refuse_short_durations(req, settings.certify_tol)
    deadline = None if req.options.timeout_ms is None else t_start + req.options.timeout_ms / 1e3
    reserve = 0.0 if deadline is None else min(
        max(min(max(settings.last_rung_reserve_fraction * req.options.timeout_ms / 1e3,
                    settings.last_rung_reserve_min_s, settings.last_rung_reserve_per_segment_s * req.n_segments),
                settings.last_rung_reserve_max_s),
            stops_cost_s(req)),  # a long plan's robot check: the stops must still fit after the SOS rungs
        0.5 * req.options.timeout_ms / 1e3)
    ctx = PlanContext(req, settings, float(singular), t_start, deadline, model, reserve)
    if req.options.velocity_constraint == VelocityConstraint.NONE:
        result = plan_unconstrained(ctx)
    else:
        result = _plan_constrained(ctx, warm_start)
    unheld = _unheld_robot_limits(req)
    if unheld:
        result = dataclasses.replace(result, diagnostics=dataclasses.replace(
            result.diagnostics, warnings=(*result.diagnostics.warnings, unheld)))
    return result.with_model(model)


def _unheld_robot_limits(req: PlanRequest) -> str | None:
    """A warning when the request sets a robot limit this mode reports but does not hold
    (a client that sends ``limits.base_speed`` reads it as held)."""
    named = [f"limits.{k}" for k in ("lean", "base_speed") if getattr(req.limits, k) is not None]
    if not named:
        return None
    if req.options.velocity_constraint == VelocityConstraint.NONE:
        why = 'velocity_constraint "none"'
    elif req.options.accel_limit != AccelLimit.GUARANTEED:
        why = f'accel_limit "{req.options.accel_limit.value}"'
    else:
        return None
    return (f"{' and '.join(named)} not held with {why} (the robot's limits are only reported: "
            "diagnostics.robot_limits); the default mode holds them")


MODE_FALLBACK = {
    VelocityConstraint.BOX: VelocityConstraint.MONOTONE,
    VelocityConstraint.SDSOS: VelocityConstraint.MONOTONE,
    VelocityConstraint.DSOS: VelocityConstraint.MONOTONE,
    VelocityConstraint.MONOTONE: VelocityConstraint.BOX,
}
"""When a mode's program fails (a solver failure, not infeasibility) at every stretch, the
plan is made once more with this certificate family (reported in the warnings). The
fallback order as a whole: a stalled solve's last iterate, certified exactly
(``sos._active_set.STALLED_STATUSES``); the next stretch (``time_stretches``, then
``rescue_stretches``; ``accel_limit=guaranteed``: its scale search, then the rescue scales);
per axis, sdsos/dsos → box's PSD cones; this mode (not with ``accel_limit=guaranteed``);
a coarser piece structure (:func:`_plan_coarse`); last, the closed-form plan at grown
durations (:func:`._last_rung.plan_last_rung`), also when the SOS rungs' budget runs out."""


def _refuse_fallen_start(req: PlanRequest, model: RobotModel) -> None:
    """A measured start state already leaning past the lean limit: no plan from it keeps it."""
    if req.options.accel_limit != AccelLimit.GUARANTEED or req.options.velocity_constraint == VelocityConstraint.NONE:
        return
    limit = RobotLimits.from_model(model, lean_rad=req.limits.lean).lean_rad
    lean = req.start_state.lean
    if abs(lean) > limit:
        msg = f"|{lean:g}| rad is past the lean limit {limit:g} rad"
        raise InfeasibleError("the start state already leans past the lean limit, so no plan from it keeps it",
                              [FieldError("/start/state/lean", msg), FieldError("/limits/lean", msg)])


def _check_boundaries(req: PlanRequest, extra: list[FieldError] | tuple = ()) -> None:
    """Raise InfeasibleError when a boundary state already breaks a limit (``extra``: the
    robot limits it breaks, by name)."""
    vmax = req.limits.velocity_vector()
    amax = req.limits.accel_vector()
    errs = []
    names = ("speed", "speed", "yaw_rate")
    for side, b in (("start", req.start), ("end", req.end)):
        v = np.asarray(b.velocity)
        for a in range(3):
            if abs(v[a]) > vmax[a] * (1 - 1e-9):
                errs.append(FieldError(f"/{side}/velocity/{a}", f"|{v[a]:g}| is not below limits.{names[a]} = {vmax[a]:g}"))
        if req.options.speed_limit == SpeedLimit.ISOTROPIC and np.hypot(v[0], v[1]) > vmax[0] * (1 - 1e-9):
            errs.append(FieldError(f"/{side}/velocity", "planar speed is not below limits.speed"))
        if req.options.accel_limit == AccelLimit.GUARANTEED:
            acc = np.asarray(b.acceleration)
            for a in range(3):
                if abs(acc[a]) > amax[a] * (1 - 1e-9):
                    errs.append(FieldError(f"/{side}/acceleration/{a}", f"|{acc[a]:g}| exceeds the guaranteed accel limit"))
    errs.extend(extra)
    if errs:
        raise InfeasibleError("a boundary state violates the limits, so no trajectory from it can respect them", errs)


def _usable_warm_start(req: PlanRequest, warm_start: Any) -> tuple[WarmStart | None, list[str]]:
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


def _plan_constrained(ctx: PlanContext, warm_start: Any) -> PlanResult:
    req = ctx.request
    settings = ctx.settings
    opts = req.options
    guaranteed = opts.accel_limit == AccelLimit.GUARANTEED
    _check_boundaries(req, unmeetable_robot_limits(ctx) if guaranteed else ())
    ws, ws_warnings = _usable_warm_start(req, warm_start)
    t0 = time.perf_counter()
    moving = bool(np.any(req.start.derivatives()[0]) or np.any(req.end.derivatives()[0]))
    # From a moving start the trapezoid (its accel a shape here: the certified program, or
    # none, decides the limit) may have no solution where the smooth plan has one: allocate
    # with a bolder knob, and say so.
    knobs = settings.allocation_accel_retries if moving and opts.durations is None else (1.0,)
    for k, boost in enumerate(knobs):
        try:
            alloc = allocate(
                req.positions(),
                req.limits.velocity_vector(),
                req.limits.accel_vector() * boost / (settings.certified_accel_scale if guaranteed else 1.0),
                req.start.derivatives()[0],
                req.end.derivatives()[0],
                accel_weight=opts.accel_weight,
                fixed_durations=None if opts.durations is None else np.array(opts.durations),
                coupled_xy=opts.speed_limit == SpeedLimit.ISOTROPIC,
                planar_speed_factor=float(np.cos(np.pi / (2 * opts.isotropic_directions))),
                warm_start=ws,
                deadline=ctx.ladder_deadline(),
            )
        except (InfeasibleError, SolverError):
            if k == len(knobs) - 1:
                raise
            continue
        if boost != 1.0:
            ws_warnings = [
                *ws_warnings,
                f"time allocation: no trapezoid keeps accel/yaw_accel from this start state; allocated "
                f"with {boost:g}× " + ("(its shape only: the plan still keeps accel and yaw_accel)" if guaranteed
                                       else "(an aggressiveness knob here, not a limit)"),
            ]
        break
    t_alloc = (time.perf_counter() - t0) * 1e3
    if alloc.fallback:
        ws_warnings = [*ws_warnings, f"time allocation: {alloc.fallback}; the rest-to-rest trapezoid durations "
                                     "were used instead of the minimum-time allocation"]
    try:
        if not settings.sos_rungs:
            raise SolverError("the SOS rungs are off (PlannerSettings.sos_rungs)", solver=opts.solver)
        return _sos_ladder(ctx, alloc, t_alloc, ws, ws_warnings)
    except (SolverError, DeadlineError) as exc:
        # the last rung: every SOS rung failed, or too little budget is left for another
        if ctx.out_of_time(hard=True):
            raise DeadlineError(f"no certified plan within options.timeout_ms = {opts.timeout_ms:g} ms "
                                f"(last: {exc})") from exc
        return plan_last_rung(dataclasses.replace(ctx, reserve_s=0.0), exc, t_alloc,
                              alloc, ws_warnings)
    except InfeasibleError as exc:
        # "infeasible at these durations" from a conic solve is no proof that no plan exists
        # (the planner chose the durations): the last rung grows them; the 422 stands if it
        # finds none in the budget
        if opts.durations is not None or ctx.out_of_time(hard=True):
            raise
        try:
            return plan_last_rung(dataclasses.replace(ctx, reserve_s=0.0), exc, t_alloc, alloc, ws_warnings)
        except PlanError:
            raise exc from None


def _sos_ladder(ctx: PlanContext, alloc, t_alloc: float, ws: WarmStart | None, ws_warnings) -> PlanResult:
    """The SOS rungs of the fallback order (``MODE_FALLBACK``); raises SolverError when every
    one failed, DeadlineError when the SOS rungs' budget ran out."""
    req = ctx.request
    opts = req.options
    guaranteed = opts.accel_limit == AccelLimit.GUARANTEED
    try:
        if not guaranteed:
            return report_robot_limits(ctx, plan_from_allocation(ctx, alloc, t_alloc, ws, ws_warnings))
        return plan_guaranteed(ctx, alloc, t_alloc, ws, ws_warnings)
    except SolverError as exc:
        # the other certificate family (box ↔ monotone)
        other = MODE_FALLBACK.get(opts.velocity_constraint)
        if ctx.out_of_time():
            # out of time before the fallback could run: a deadline, not a solver failure
            raise DeadlineError(f"no certified plan within options.timeout_ms = {opts.timeout_ms:g} ms "
                                f"(last: {exc})") from exc
        if other is not None and not guaranteed:  # (the guaranteed mode's rescue is its scale search)
            alt = dataclasses.replace(req, options=dataclasses.replace(opts, velocity_constraint=other))
            note = [*ws_warnings, f"the {opts.velocity_constraint.value} program failed at every stretch ({exc}); "
                                  f"planned with the {other.value} certificate instead"]
            try:
                res = plan_from_allocation(dataclasses.replace(ctx, request=alt), alloc, t_alloc, None, note)
                return report_robot_limits(ctx, dataclasses.replace(res, request=req))
            except SolverError as exc2:
                exc = exc2
        return _plan_coarse(ctx, alloc, t_alloc, ws_warnings, exc)


def _plan_coarse(ctx: PlanContext, alloc, t_alloc: float, ws_warnings, exc: SolverError) -> PlanResult:
    """The last rung: the same plan with a coarser piece structure, every piece shorter than
    ``min_piece_fraction`` of its segment merged away whatever its length (a 0.2 s ramp
    beside an hour-long cruise is a conditioning no solver step survives)."""
    settings = ctx.settings
    if not np.isfinite(settings.min_piece_cap_s) or ctx.request.options.durations is not None:
        raise exc
    if ctx.out_of_time():
        raise DeadlineError(f"no certified plan within options.timeout_ms = {ctx.request.options.timeout_ms:g} ms "
                            f"(last: {exc})") from exc
    coarse = dataclasses.replace(ctx, settings=dataclasses.replace(settings, min_piece_cap_s=float("inf")))
    note = [*ws_warnings, f"every stretch failed ({exc}); planned again with pieces under "
                          f"{settings.min_piece_fraction:g} of their segment merged away, whatever their length"]
    if ctx.request.options.accel_limit == AccelLimit.GUARANTEED:
        return plan_guaranteed(coarse, alloc, t_alloc, None, note)
    return report_robot_limits(ctx, plan_from_allocation(coarse, alloc, t_alloc, None, note))
