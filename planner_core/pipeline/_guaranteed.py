"""``accel_limit=guaranteed``: certify |S̈| ≤ accel on every piece; where the durations make
that infeasible, lengthen the offending segments only and re-solve.

The first round uses the allocation made with accel / κ. When its certified program is
infeasible, the velocity-only program with the same durations (what the plan would be
without an acceleration limit) shows where the acceleration is too high: each segment whose
exact peak |S̈| / accel is r > 1 grows by √r (at a fixed displacement the acceleration
scales as 1/T²), within [accel_growth_min, accel_growth_max]; the others keep their
durations. At most ``accel_growth_rounds`` rounds, each warm-started from the last one's
active set.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .._errors import FieldError, InfeasibleError, PlanError, SolverError
from ..allocation import Allocation
from ..contract._result import PlanResult
from ..contract._types import AccelLimit, WarmStart
from ..trajectory import Trajectory, batch_abs_max
from ._context import PlanContext
from ._stretch import plan_from_allocation


def plan_guaranteed(ctx: PlanContext, alloc: Allocation, t_alloc_ms: float, kappa: float,
                    ws: WarmStart | None, ws_warnings) -> PlanResult:
    """The certified plan with a guaranteed acceleration limit (see the module docstring)."""
    req = ctx.request
    settings = ctx.settings
    velocity_only = dataclasses.replace(
        ctx, request=dataclasses.replace(req, options=dataclasses.replace(req.options, accel_limit=AccelLimit.ALLOCATION)))
    amax = req.limits.accel_vector()
    last_err: PlanError | None = None
    for round_ in range(settings.accel_growth_rounds + 1):
        if round_:
            probe = plan_from_allocation(velocity_only, alloc, t_alloc_ms, kappa, ws, ())
            ratio = segment_accel_ratio(probe.trajectory, amax)
            grow = np.where(ratio > 1.0, np.clip(np.sqrt(ratio), settings.accel_growth_min, settings.accel_growth_max), 1.0)
            if np.all(grow == 1.0):  # no segment offends without the limit: give all room
                grow = np.full_like(grow, settings.accel_growth_all)
            alloc = grown_allocation(alloc, grow)
            ws = probe.warm_start
        try:
            res = plan_from_allocation(ctx, alloc, t_alloc_ms, kappa, ws, ws_warnings)
        except (SolverError, InfeasibleError) as exc:
            last_err = exc
            continue
        if round_:
            res = dataclasses.replace(res, diagnostics=dataclasses.replace(res.diagnostics, accel_growth_rounds=round_))
        return res
    assert last_err is not None
    raise InfeasibleError(
        f"accel_limit=guaranteed: no certified plan after {settings.accel_growth_rounds} rounds of lengthening "
        f"the offending segments (last: {last_err})",
        [FieldError("/options/accel_limit", "no plan with a guaranteed acceleration limit was found")],
    )


def segment_accel_ratio(traj: Trajectory, amax: np.ndarray) -> np.ndarray:
    """(n_seg,) max over axes and pieces of exact |S̈| / accel within each waypoint segment."""
    wt = traj.waypoint_times
    out = np.zeros(len(wt) - 1)
    for a, ax in enumerate(traj.axes):
        peaks = batch_abs_max(ax.derivative_coeffs(2), np.diff(ax.breaks)) / amax[a]
        mid = 0.5 * (ax.breaks[:-1] + ax.breaks[1:])
        seg = np.clip(np.searchsorted(wt, mid, side="right") - 1, 0, len(out) - 1)
        np.maximum.at(out, seg, peaks)
    return out


def grown_allocation(alloc: Allocation, grow: np.ndarray) -> Allocation:
    """The allocation with segment j's durations × grow[j] (phases too; accelerations / grow²)."""
    return dataclasses.replace(
        alloc,
        segment_durations_s=alloc.segment_durations_s * grow,
        phase_durations_s=alloc.phase_durations_s * grow[None, :, None],
        phase_accel=alloc.phase_accel / grow[None, :, None] ** 2,
        knot_velocity=alloc.knot_velocity,
    )
