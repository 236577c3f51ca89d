"""``accel_limit=guaranteed`` (the default): |S̈| ≤ accel and yaw_accel certified on every
piece, the robot's limits held on the full flat map, at durations searched against the
certified program (:mod:`._timing`); and the robot-limit report every constrained plan
carries (``accel_limit=allocation`` checks them without holding them)."""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from .._errors import DeadlineError, FieldError, InfeasibleError
from ..allocation import Allocation
from ..contract._result import PlanResult, RobotLimitsReport, SegmentLimit
from ..contract._types import SpeedLimit, WarmStart
from ..robot._limits import (
    CHECK_MARGIN,
    RobotLimitCheck,
    RobotLimits,
    boundary_errors,
    boundary_violations,
    broken_limit_errors,
    check_trajectory,
)
from ..trajectory import Trajectory
from ..trajectory._polynomial import piece_abs_peaks
from ._context import PlanContext
from ._stretch import plan_from_allocation
from ._timing import fit_durations

CRUISE_KEPT = 0.5
"""A segment where some axis's trapezoid cruises for at least this fraction of it keeps
that cruise as a cubic (one nonic cannot hold a speed for long); the other segments are two
nonics of equal length, which the certified program meets at shorter durations."""

ACCEL_PHASE_WIDENING = 2.2
"""In a segment that keeps its cruise, each accelerating phase gets this × its trapezoid
length (accel / 2 instead of accel: a smooth velocity change within the limit needs about
twice the trapezoid's time), and the segment the time that costs, (c − 1)(t1 + t3)/2."""


@dataclasses.dataclass(frozen=True)
class CertifiedShape:
    """The certified program's segment shape, from the time allocation at accel."""

    base_durations_s: np.ndarray
    """(n_seg,) durations at scale 1, s (a cruising segment's with its widened phases)."""
    scale_weight: np.ndarray
    """(n_seg,) how much of the scale applies to each segment: 1 for the two-nonic ones,
    the accelerating share for a cruising one (its cruise needs no more time)."""
    phases_s: np.ndarray
    """(3, n_seg, 3) phase durations at scale 1 (two-nonic segments: T/2, 0, T/2)."""

    first_scale: float
    """The scale search's first scale: a cruising segment takes its base duration there."""

    def durations(self, scale: float) -> np.ndarray:
        """(n_seg,) durations at ``scale``: two-nonic segments × scale; a cruising segment
        × (1 + (scale / first_scale − 1) · its accelerating share), as its widened phases
        already give the smooth profile room."""
        cruise = self.scale_weight < 1.0
        return self.base_durations_s * np.where(
            cruise, 1.0 + (scale / self.first_scale - 1.0) * self.scale_weight, scale)


TIGHT_ACCEL = 0.5
"""An axis's trapezoid phase whose |acceleration| reaches this fraction of the limit is
time-critical: its segment takes the whole scale."""

STOPS_CHECKS = 2
"""Robot checks the last rung's plan that stops at every waypoint is budgeted for with
``accel_limit=guaranteed`` (its first and one growth round: ``_last_rung.stops_cost_s``)."""


def certified_shape(alloc: Allocation, accel_max: np.ndarray, sign_threshold: float, first_scale: float,
                    coupled_xy: bool = False) -> CertifiedShape:
    """Which segments keep a cruise, their widened phases, and the two-nonic split elsewhere.
    Only the phases that accelerate count (a still axis's trapezoid phases are arbitrary)."""
    T = alloc.segment_durations_s
    ph = alloc.phase_durations_s
    acc = np.abs(alloc.phase_accel) / accel_max[:, None, None]  # (3, n_seg, 2)
    active = acc > sign_threshold
    accel_time = ph[:, :, 0] * active[:, :, 0] + ph[:, :, 2] * active[:, :, 1]  # (3, n_seg)
    moving = active.any(axis=2)
    cruising_axis = moving & (ph[:, :, 1] >= CRUISE_KEPT * T[None, :])
    tight_elsewhere = np.any(moving & ~cruising_axis & (acc.max(axis=2) >= TIGHT_ACCEL), axis=0)
    cruising = cruising_axis.any(axis=0) & ~tight_elsewhere
    c = ACCEL_PHASE_WIDENING
    extra = np.where(cruising, (c - 1.0) * np.max(accel_time * cruising_axis, axis=0) / 2.0, 0.0)
    base = T + extra
    out = np.zeros_like(ph)
    wide = ph * np.array([c, 0.0, c])
    wide[:, :, 1] = base[None, :] - wide[:, :, 0] - wide[:, :, 2]
    keep = cruising[None, :] & cruising_axis & (wide[:, :, 1] > 0.0)
    out[keep] = wide[keep]
    halves = ~keep
    out[..., 0] = np.where(halves, 0.5 * base[None, :], out[..., 0])
    out[..., 2] = np.where(halves, 0.5 * base[None, :], out[..., 2])
    if coupled_xy:  # an isotropic limit couples S1 and S2: one piece structure for both
        out[1] = out[0]
    share = np.max(c * accel_time * keep, axis=0) / base
    return CertifiedShape(base, np.where(cruising, np.clip(share, 0.0, 0.999), 1.0), out, first_scale)


def _moving_ends_unscaled(ctx: PlanContext, shape: CertifiedShape) -> CertifiedShape:
    """A segment that starts (or ends) the plan in motion keeps its allocated duration: its
    time is set by where the motion already goes (a yawing start must meet the next yaw;
    more time there means braking harder), not by how long a velocity change takes."""
    req = ctx.request
    w = shape.scale_weight.copy()
    for j, b in ((0, req.start), (len(w) - 1, req.end)):
        if np.any(b.derivatives()[0]):
            w[j] = 0.0
    return shape if np.array_equal(w, shape.scale_weight) else dataclasses.replace(shape, scale_weight=w)


def certified_allocation(alloc: Allocation, shape: CertifiedShape, durations_s: np.ndarray) -> Allocation:
    """``alloc`` at ``durations_s`` with ``shape``'s phases, stretched per segment to them; the
    trapezoid's acceleration signs (for the monotone mode) kept, its accelerations / growth²."""
    T = np.asarray(durations_s, float)
    g = T / shape.base_durations_s
    g_alloc = T / alloc.segment_durations_s
    return dataclasses.replace(alloc, segment_durations_s=T, phase_durations_s=shape.phases_s * g[None, :, None],
                               phase_accel=alloc.phase_accel / g_alloc[None, :, None] ** 2)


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

    shape = certified_shape(alloc, ctx.request.limits.accel_vector(), ctx.settings.sign_threshold,
                            ctx.settings.certified_first_scale,
                            ctx.request.options.speed_limit == SpeedLimit.ISOTROPIC)
    shapes = [shape.durations]
    held = _moving_ends_unscaled(ctx, shape)
    if held is not shape:
        shapes.insert(0, held.durations)

    def solve(T: np.ndarray, previous: PlanResult | None) -> PlanResult:
        w = previous.warm_start if previous is not None else ws
        return plan_from_allocation(ctx, certified_allocation(alloc, shape, T), t_alloc_ms, w, ws_warnings)

    check_ms = [0.0]

    def check(res: PlanResult) -> RobotLimitCheck:
        tc = time.perf_counter()
        # before the SOS rungs' deadline, or later: a found SOS plan is a better answer than
        # the last rung's, so its check may run into the last rung's reserve if the stops'
        # two checks still fit after it (a 1281 s plan's 0.3 s check, refused 0.2 s before
        # the rungs' deadline with 5 s left, gave a 3041 s plan that stops)
        out = check_trajectory(res.trajectory, ctx.model, limits, deadline=ctx.deadline,
                               checks_after=STOPS_CHECKS, or_before=ctx.ladder_deadline())[0]
        check_ms[0] += (time.perf_counter() - tc) * 1e3
        return out

    if ctx.request.options.durations is not None:
        res = solve(alloc.segment_durations_s, None)
        chk = None if limits is None else check(res)
        if chk is not None and not chk.ok:
            raise InfeasibleError("these fixed durations break a robot limit",
                                  broken_limit_errors(chk, "/options/durations"))
        scale, rounds = 1.0, 0
    else:
        res, chk, rep = fit_durations(solve, shapes, ctx.settings,
                                      None if limits is None else check, broken_limit_errors)
        scale, rounds = rep.scale, rep.limit_rounds
        if rep.warnings:
            res = dataclasses.replace(res, diagnostics=dataclasses.replace(
                res.diagnostics, warnings=(*res.diagnostics.warnings, *rep.warnings)))
    return with_limit_report(ctx, res, chk, limits, held=True, extra_ms=check_ms[0],
                             duration_scale=scale, robot_limit_rounds=rounds)


def report_robot_limits(ctx: PlanContext, res: PlanResult) -> PlanResult:
    """``accel_limit=allocation``: the same check and binding constraints, reported only."""
    limits = robot_limits_of(ctx)
    tc = time.perf_counter()
    try:
        chk = None if limits is None else check_trajectory(res.trajectory, ctx.model, limits,
                                                           deadline=ctx.ladder_deadline(hard=True))[0]
    except DeadlineError:  # a report only: the plan goes without it rather than late
        return dataclasses.replace(res, diagnostics=dataclasses.replace(res.diagnostics, warnings=(
            *res.diagnostics.warnings, "robot limits: not checked (too little of the budget was left to check this plan)")))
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
    timings["robot_limits"] = extra_ms  # the checks on the full flat map (all rounds)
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
        axis_peaks = piece_abs_peaks(traj.axes, k)  # certification's, memoised on the axes
        for a, ax in enumerate(traj.axes):
            peaks = axis_peaks[a] / vec[a]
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
