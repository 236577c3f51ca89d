"""A duration no plan of a request can beat, and the sample cap it implies, known before planning."""

from __future__ import annotations

import math

import numpy as np

from .._errors import FieldError, InfeasibleError, RequestError
from ..contract._result import MAX_SAMPLES
from ..contract._types import AccelLimit, PlanRequest, SpeedLimit, VelocityConstraint
from ..robot import RobotLimits, RobotModel

BASE_SPEED_BOUND_SLACK = 1.05
"""The base-speed bound assumes a plan this much faster than ``limits.base_speed`` and leaning
this much past ``limits.lean`` (the robot check's grid bounds them between points only to its
margin)."""


LIMIT_NAMED_ABOVE = 1.5
"""The sample-cap error names a limit (speed, yaw rate, base speed) too when it lengthens the
bound this much."""


def _segment_bounds_s(request: PlanRequest, model: RobotModel | None) -> dict[str, np.ndarray]:
    """Per limit that bounds it, (n_seg,) durations no plan can beat, s (0 where it does not;
    ``model`` None: the flat limits only)."""
    r = request
    lim = r.limits
    d = np.diff(r.positions(), axis=0)  # NaN where a yaw is free
    planar = np.hypot(d[:, 0], d[:, 1])
    out = {"speed": (planar if r.options.speed_limit == SpeedLimit.ISOTROPIC
                     else np.maximum(np.abs(d[:, 0]), np.abs(d[:, 1]))) / lim.speed,
           "yaw_rate": np.nan_to_num(np.abs(d[:, 2])) / lim.yaw_rate}
    if (model is not None and lim.base_speed is not None and r.options.accel_limit == AccelLimit.GUARANTEED
            and r.options.velocity_constraint != VelocityConstraint.NONE):
        lean = RobotLimits.from_model(model, lean_rad=lim.lean).lean_rad
        reach_m = 2.0 * model.constants.lambda_m * lean * BASE_SPEED_BOUND_SLACK
        out["base_speed"] = np.maximum(planar - reach_m, 0.0) / (lim.base_speed * BASE_SPEED_BOUND_SLACK)
    return out


def _total_s(terms: dict[str, np.ndarray], without: str | None = None) -> float:
    rest = [v for k, v in terms.items() if k != without]
    total = float(np.sum(np.max(np.stack(rest), axis=0))) if rest else 0.0
    return total if math.isfinite(total) else 0.0


def duration_lower_bound_s(request: PlanRequest, model: RobotModel) -> float:
    """A duration no plan of ``request`` on ``model`` can beat, s: fixed durations' sum, else per
    segment the longest of distance over speed (per axis, or planar with ``speed_limit:
    "isotropic"``), yaw turn over yaw rate and, where the plan keeps the robot's limits, the
    base's travel over ``limits.base_speed``: the base is the flat output less λθp n
    (docs/conventions.md §2), so between waypoints it travels at least the distance less
    2λ·lean limit."""
    if request.options.durations is not None:
        return float(sum(request.options.durations))
    return _total_s(_segment_bounds_s(request, model))


def refuse_sample_cap(request: PlanRequest, model: RobotModel) -> None:
    """RequestError (``/options/sample_rate``, and the limits that set the bound) when even the
    shortest possible plan has more than ``MAX_SAMPLES`` samples: refused before planning, not
    after minutes of it."""
    bound = duration_lower_bound_s(request, model)
    rate = request.options.sample_rate
    if bound * rate + 1 <= MAX_SAMPLES:
        return
    errs = [FieldError("/options/sample_rate", f"must be <= {(MAX_SAMPLES - 1) / max(bound, 1e-9):.3g} Hz for this request")]
    if request.options.durations is None:
        # the limits that set the bound, named too (an operator who lowered the speed to 1e-6
        # m/s is told so, not only about the sample rate)
        terms = _segment_bounds_s(request, model)
        for name in terms:
            plain = _total_s(terms, without=name)
            if bound > LIMIT_NAMED_ABOVE * plain:
                errs.append(FieldError(f"/limits/{name}", f"sets the bound: at {getattr(request.limits, name):g} the "
                                                          f"plan lasts at least {bound:.4g} s (without it {plain:.4g} s)"))
    raise RequestError(f"the plan lasts at least {bound:.4g} s, so {rate:g} Hz gives more than {MAX_SAMPLES} samples",
                       errs)


MAX_DURATION_ERRORS = 8
"""Most segments a too-short-durations error names (the rest are counted)."""


def refuse_short_durations(request: PlanRequest, tol: float) -> None:
    """InfeasibleError naming ``/options/durations/j`` where a fixed duration is shorter than its
    segment's distance over the certified speed (per axis, planar with ``speed_limit:
    "isotropic"``) or its yaw turn over the yaw rate: |Δ| = |∫ velocity| ≤ limit · T, so no
    plan exists, and the SOS program need not spend its budget to find that out (171 of
    the wide sweep's first 201 fixed-duration requests; #1381's 55 segments timed out)."""
    r = request
    if r.options.durations is None or r.options.velocity_constraint == VelocityConstraint.NONE:
        return
    T = np.asarray(r.options.durations, float)
    terms = _segment_bounds_s(r, None)  # the base-speed term needs the robot and carries slack
    names = list(terms)
    need = np.stack([terms[k] for k in names], axis=1)
    short = need > T[:, None] * (1.0 + tol)
    bad = np.flatnonzero(short.any(axis=1))
    if bad.size == 0:
        return
    errs = []
    for j in bad[:MAX_DURATION_ERRORS]:
        a = int(np.argmax(np.where(short[j], need[j], -np.inf)))
        errs.append(FieldError(f"/options/durations/{j}", f"{T[j]:g} s is shorter than the {need[j, a]:.4g} s "
                                                          f"limits.{names[a]} needs for this segment"))
    for a in np.flatnonzero(short.any(axis=0)):
        errs.append(FieldError(f"/limits/{names[a]}", "too low for the fixed durations named"))
    more = f" (and {bad.size - MAX_DURATION_ERRORS} more)" if bad.size > MAX_DURATION_ERRORS else ""
    raise InfeasibleError(f"{bad.size} fixed durations are shorter than their segment's distance over the speed "
                          f"limit or its turn over the yaw-rate limit{more}, so no trajectory keeps them", errs)
