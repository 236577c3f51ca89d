"""Segment durations for the certified program (``accel_limit=guaranteed``, the default).

The time allocation's trapezoid meets ``accel`` with constant-acceleration phases; the
smooth plan cannot (a rest-to-rest nonic peaks at 35/16 of its mean acceleration), but the
certified program flattens its profile toward the limit where it must. So the trapezoid's
own durations (at accel, not accel / 2.2), uniformly scaled, are nearly feasible. Each
segment becomes two nonics of equal length (the trapezoid's phase split, with its short
accelerating phases, needs a larger scale: about 1.2×; 0.25/0.5/0.25 nonic–cubic–nonic
about 1.10× but 1.5× the pieces; one nonic about 1.25×). Smallest feasible scale by
bisection on 20 seeded sets of 4 and 11 waypoints: median 1.11–1.125×, largest 1.1375×.

1. **Scale search.** Solve the certified program at ``first_scale`` × the allocation's
   durations; while it is infeasible (or stalls), multiply the scale by ``scale_step``.
   (Shrinking the segments that keep slack afterwards gained 0–2 % for another solve.)
2. **Robot limits.** Check the plan on the full flat map (``_robot_limits``); grow only the
   segments that break a limit (by ρ^½ for lean and torque, which follow the acceleration,
   ρ for speeds), re-solve warm-started, at most ``limit_rounds`` times.

Replaces the allocation at accel / 2.2 and its growth rounds (1.39× box's durations).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from ._errors import FieldError, InfeasibleError, SolverError


@dataclasses.dataclass(frozen=True)
class TimingSettings:
    """How the certified program's durations are searched."""

    first_scale: float = 1.15
    """First uniform scale of the time allocation's durations (dimensionless)."""
    scale_step: float = 1.08
    """Factor the scale grows by after an infeasible or stalled solve."""
    scale_rounds: int = 8
    """Most certified solves in the scale search (1.15 · 1.08⁷ ≈ 1.97)."""
    limit_rounds: int = 8
    """Most re-solves for broken robot limits."""
    limit_growth_max: float = 1.5
    """Largest growth of one segment in one robot-limit round."""
    limit_growth_min: float = 1.03
    """Smallest growth of an offending segment in one robot-limit round."""
    limit_progress: float = 0.9
    """A round whose worst robot-limit ratio is not below this fraction of the last round's
    grows every segment instead (by √ratio, at least ``limit_growth_all_min``)."""
    limit_growth_all_min: float = 1.1
    """Smallest uniform growth in such a round."""


@dataclasses.dataclass(frozen=True)
class TimingReport:
    """How the durations were found."""

    scale: float
    """The uniform scale of the allocation's durations the scale search ended at."""
    scale_solves: int
    """Certified solves in the scale search (the failed ones included)."""
    limit_rounds: int
    """Robot-limit rounds that grew segments."""
    durations_s: np.ndarray
    """(n_seg,) final segment durations, s."""


def fit_durations(
    solve: Callable[[np.ndarray, Any], Any],
    base_durations_s: np.ndarray,
    settings: TimingSettings = TimingSettings(),
    check: Callable[[Any], Any] | None = None,
    limit_pointer: Callable[[Any], list[FieldError]] | None = None,
) -> tuple[Any, Any, TimingReport]:
    """Run the scale search and the robot-limit rounds.

    ``solve(durations, previous)`` returns a plan or raises InfeasibleError/SolverError
    (``previous``: the last plan, to warm-start from); ``check(plan)`` returns a
    ``RobotLimitCheck`` (None: no robot limits). Returns (plan, last check, report).
    """
    T0 = np.asarray(base_durations_s, float)
    scale = settings.first_scale
    last_err: Exception | None = None
    res = None
    solves = 0
    for _ in range(settings.scale_rounds):
        solves += 1
        try:
            res = solve(scale * T0, None)
            break
        except (InfeasibleError, SolverError) as exc:
            last_err = exc
            scale *= settings.scale_step
    if res is None:
        assert last_err is not None
        raise last_err
    T = scale * T0
    chk = None if check is None else check(res)
    rounds = 0
    boost = np.ones(len(T0))
    worst_prev = np.inf
    while chk is not None and not chk.ok:
        if rounds >= settings.limit_rounds:
            errs = limit_pointer(chk) if limit_pointer else [FieldError("/limits", "a robot limit is broken")]
            raise InfeasibleError(
                f"no plan keeps the robot's limits after {rounds} rounds of lengthening the offending segments", errs)
        rounds += 1
        worst = chk.worst_ratio()
        if worst > settings.limit_progress * worst_prev:
            # growing the offending segments did not pay: slow the whole plan down, which
            # lowers every derivative (a uniformly time-scaled plan stays feasible)
            g = np.full(len(T), float(np.clip(worst**0.5, settings.limit_growth_all_min, settings.limit_growth_max)))
        else:
            g = chk.growth(settings.limit_growth_max, settings.limit_growth_min, boost)
        boost = np.where(chk.offending_segments(), 2.0 * boost, 1.0)
        worst_prev = worst
        T = T * g
        try:
            res = solve(T, res)
        except (InfeasibleError, SolverError):
            T = T * settings.scale_step  # longer everywhere gives the program room
            res = solve(T, res)
        chk = check(res)
    return res, chk, TimingReport(float(scale), solves, rounds, T)
