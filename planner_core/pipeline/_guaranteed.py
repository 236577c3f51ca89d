"""``accel_limit=guaranteed`` (the default): |S̈| ≤ accel and yaw_accel certified on every
piece, the robot's limits held on the full flat map, at durations searched against the
certified program (:mod:`._timing`); and the robot-limit report every constrained plan
carries (``accel_limit=allocation`` checks them without holding them)."""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from .._errors import FieldError, InfeasibleError
from ..allocation import Allocation
from ..contract._result import PlanResult, RobotLimitsReport, SegmentLimit
from ..contract._types import WarmStart
from ..robot._limits import (
    CHECK_MARGIN,
    RobotLimitCheck,
    RobotLimits,
    boundary_errors,
    boundary_violations,
    broken_limit_errors,
    check_trajectory,
)
from ..trajectory import Trajectory, batch_abs_max
from ._context import PlanContext
from ._stretch import plan_from_allocation
from ._timing import fit_durations

CERTIFIED_SPLIT = np.array([0.5, 0.0, 0.5])
"""Each segment of the certified program: two nonics of equal length (see :mod:`._timing`)."""


def certified_allocation(alloc: Allocation, durations_s: np.ndarray) -> Allocation:
    """``alloc`` at ``durations_s``, each segment split into two equal nonics; the trapezoid's
    acceleration signs (for the monotone mode) kept, its accelerations scaled by 1/growth²."""
    T = np.asarray(durations_s, float)
    g = T / alloc.segment_durations_s
    return dataclasses.replace(
        alloc,
        segment_durations_s=T,
        phase_durations_s=np.tile(CERTIFIED_SPLIT[None, None, :], (3, len(T), 1)) * T[None, :, None],
        phase_accel=alloc.phase_accel / g[None, :, None] ** 2,
    )


def robot_limits_of(ctx: PlanContext) -> RobotLimits | None:
    """The limits the plan must keep on ``ctx.model`` (None without a model)."""
    if ctx.model is None:
        return None
    lim = ctx.request.limits
    return RobotLimits.from_model(ctx.model, lean_rad=lim.lean, base_speed_m_s=lim.base_speed)


def unmeetable_robot_limits(ctx: PlanContext) -> list[FieldError]:
    """Field errors for the robot limits a boundary state alone breaks (no duration changes
    what the robot does at the start or the end); empty without a model."""
    limits = robot_limits_of(ctx)
    if limits is None:
        return []
    req = ctx.request
    ends = []
    for b, p in ((req.start, req.positions()[0]), (req.end, req.positions()[-1])):
        flat = np.zeros((5, 3))
        flat[0] = np.nan_to_num(p)
        flat[1:] = b.derivatives()
        ends.append(flat)
    return boundary_errors(boundary_violations(ends[0], ends[1], ctx.model, limits), req.start_state is not None)


def plan_guaranteed(ctx: PlanContext, alloc: Allocation, t_alloc_ms: float, ws: WarmStart | None,
                    ws_warnings) -> PlanResult:
    """The certified plan: the scale search and robot-limit rounds of :func:`._timing.fit_durations`
    (fixed ``options.durations``: one solve, and a broken robot limit is refused)."""
    limits = robot_limits_of(ctx)

    def solve(T: np.ndarray, previous: PlanResult | None) -> PlanResult:
        w = previous.warm_start if previous is not None else ws
        return plan_from_allocation(ctx, certified_allocation(alloc, T), t_alloc_ms, w, ws_warnings)

    def check(res: PlanResult) -> RobotLimitCheck:
        return check_trajectory(res.trajectory, ctx.model, limits)[0]

    tc = time.perf_counter()
    if ctx.request.options.durations is not None:
        res = solve(alloc.segment_durations_s, None)
        chk = None if limits is None else check(res)
        if chk is not None and not chk.ok:
            raise InfeasibleError("these fixed durations break a robot limit",
                                  broken_limit_errors(chk, "/options/durations"))
        scale, rounds = 1.0, 0
    else:
        res, chk, rep = fit_durations(solve, alloc.segment_durations_s, ctx.settings,
                                      None if limits is None else check, broken_limit_errors)
        scale, rounds = rep.scale, rep.limit_rounds
    return with_limit_report(ctx, res, chk, limits, held=True, extra_ms=(time.perf_counter() - tc) * 1e3,
                             duration_scale=scale, robot_limit_rounds=rounds)


def report_robot_limits(ctx: PlanContext, res: PlanResult) -> PlanResult:
    """``accel_limit=allocation``: the same check and binding constraints, reported only."""
    limits = robot_limits_of(ctx)
    tc = time.perf_counter()
    chk = None if limits is None else check_trajectory(res.trajectory, ctx.model, limits)[0]
    return with_limit_report(ctx, res, chk, limits, held=False, extra_ms=(time.perf_counter() - tc) * 1e3)


def with_limit_report(ctx: PlanContext, res: PlanResult, chk: RobotLimitCheck | None, limits: RobotLimits | None, *,
                      held: bool, extra_ms: float, **fields) -> PlanResult:
    """``res`` with ``segments``, ``robot_limits`` and the given diagnostics fields filled in."""
    d = res.diagnostics
    report = None
    if chk is not None and limits is not None:
        report = RobotLimitsReport(
            held=held, ok=chk.ok, check_step_s=chk.step_s, lean_limit_rad=limits.lean_rad,
            base_speed_limit_m_s=limits.base_speed_m_s,
            peak_ratio={k.value: v * 1.0 for k, v in chk.peak_ratio.items()})
    timings = dict(d.timings_ms)
    timings["robot_limits"] = extra_ms
    timings["total"] = ctx.elapsed_ms()
    return dataclasses.replace(res, diagnostics=dataclasses.replace(
        d, segments=segment_bindings(ctx, res.trajectory, chk), robot_limits=report, timings_ms=timings, **fields))


def segment_bindings(ctx: PlanContext, traj: Trajectory, chk: RobotLimitCheck | None) -> tuple[SegmentLimit, ...]:
    """Per waypoint segment, the limit with the largest peak / limit: exact peaks of Ṡ and S̈
    per piece (root finding), robot limits from the check (relative to the limit itself)."""
    lim = ctx.request.limits
    wt = traj.waypoint_times
    n = len(wt) - 1
    names, ratios = [], []
    for k, (ax_names, vec) in ((1, (("speed", "speed", "yaw_rate"), lim.velocity_vector())),
                               (2, (("accel", "accel", "yaw_accel"), lim.accel_vector()))):
        per = {}
        for a, ax in enumerate(traj.axes):
            peaks = batch_abs_max(ax.derivative_coeffs(k), np.diff(ax.breaks)) / vec[a]
            mid = 0.5 * (ax.breaks[:-1] + ax.breaks[1:])
            seg = np.clip(np.searchsorted(wt, mid, side="right") - 1, 0, n - 1)
            out = per.setdefault(ax_names[a], np.zeros(n))
            np.maximum.at(out, seg, peaks)
        for name, r in per.items():
            names.append(name)
            ratios.append(r)
    if chk is not None:
        for kind, r in chk.ratio.items():
            names.append(kind.value)
            ratios.append(r * (1.0 - CHECK_MARGIN))
    stack = np.stack(ratios)
    best = np.argmax(stack, axis=0)
    return tuple(SegmentLimit(names[b], float(stack[b, j])) for j, b in enumerate(best))


__all__ = ["certified_allocation", "plan_guaranteed", "report_robot_limits", "unmeetable_robot_limits"]
