"""Segment durations for the certified program (``accel_limit=guaranteed``, the default).

The time allocation's trapezoid meets ``accel`` with constant-acceleration phases; the
smooth plan cannot (a rest-to-rest nonic peaks at 35/16 of its mean acceleration), but the
certified program flattens its profile toward the limit where it must. So the trapezoid's
own durations (at accel, not accel / 2.2), uniformly scaled, are nearly feasible once each
segment is two nonics of equal length (``_guaranteed.certified_shape``; a segment that
cruises keeps its cubic). Smallest feasible scale by bisection on 20 seeded sets of 4 and
11 waypoints: median 1.11–1.125×, largest 1.1375× (the trapezoid's own phase split needed
about 1.2×, nonic–cubic–nonic at 0.25/0.5/0.25 about 1.10× with 1.5× the pieces and 1.4×
the solve time, one nonic per segment about 1.25×).

1. **Scale search.** Solve the certified program at ``certified_first_scale`` × those
   durations; while it is infeasible (or stalls), multiply the scale by
   ``certified_scale_step``. (Shrinking the segments that keep slack afterwards gained
   0–2 % for another solve.)
2. **Robot limits.** Check the plan on the full flat map (``planner_core.robot._limits``);
   grow only the segments that break a limit (by ρ^½ for lean and torque, which follow the
   acceleration, ρ for speeds), re-solve warm-started; after ``robot_limit_segment_rounds``
   such rounds, or a round that did not lower the worst ratio by 10 %, grow every segment
   by ρ (ρ², ρ⁴ … in the rounds after) instead; at most ``robot_limit_rounds`` rounds,
   then the plan is refused naming the limit.

This replaces the allocation at accel / 2.2 and its growth rounds (1.39× box's
durations); the figures are in tests/bench/bench_limits.py's table (docs/benchmarks.md).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .._errors import FieldError, InfeasibleError, SolverError
from .._settings import PlannerSettings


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
    warnings: tuple[str, ...] = ()
    """The rescues the search needed (for ``diagnostics.warnings``)."""


def fit_durations(
    solve: Callable[[np.ndarray, Any], Any],
    shapes: Sequence[Callable[[float], np.ndarray]],
    settings: PlannerSettings,
    check: Callable[[Any], Any] | None = None,
    limit_pointer: Callable[[Any], list[FieldError]] | None = None,
) -> tuple[Any, Any, TimingReport]:
    """Run the scale search and the robot-limit rounds.

    ``shapes``: functions from a scale to the (n_seg,) durations, tried in turn until one's
    scale search finds a feasible program (e.g. with, then without, the segments next to a
    moving boundary held at their allocated durations). ``solve(durations, previous)``
    returns a plan or raises InfeasibleError/SolverError (``previous``: the last plan, to
    warm-start from); ``check(plan)`` returns a ``RobotLimitCheck`` (None: no robot limits).
    Returns (plan, last check, report).
    """
    last_err: Exception | None = None
    res = None
    solves = 0
    notes: list[str] = []
    for durations_at in shapes:
        scale = settings.certified_first_scale
        for _ in range(settings.certified_scale_rounds):
            solves += 1
            try:
                res = solve(durations_at(scale), None)
                break
            except (InfeasibleError, SolverError) as exc:
                last_err = exc
                scale *= settings.certified_scale_step
        if res is not None:
            break
    if res is None:
        # the rescue scales: where a tight axis makes every segment two nonics, a long cruise
        # at the limit needs far more room than a few 8 % steps give (the rest-to-rest nonic
        # peaks at 2.46× its mean speed), and near that boundary the solver stalls
        searched = scale / settings.certified_scale_step
        for factor in settings.rescue_stretches:
            scale = searched * factor
            solves += 1
            try:
                res = solve(durations_at(scale), None)
            except (InfeasibleError, SolverError) as exc:
                last_err = exc
                continue
            notes.append(f"durations scaled ×{scale:.4g} over the time allocation: no certified plan at "
                         f"×{searched:.4g} or less ({last_err})")
            break
    if res is None:
        assert last_err is not None
        raise last_err
    T0 = np.asarray(durations_at(1.0), float)
    T = np.asarray(durations_at(scale), float)
    chk = None if check is None else check(res)
    rounds = 0
    boost = np.ones(len(T0))
    worst_prev = np.inf
    uniform_exp = 1.0
    while chk is not None and not chk.ok:
        if rounds >= settings.robot_limit_rounds:
            errs = limit_pointer(chk) if limit_pointer else [FieldError("/limits", "a robot limit is broken")]
            raise InfeasibleError(
                f"no plan keeps the robot's limits after {rounds} rounds of lengthening the offending segments", errs)
        rounds += 1
        worst = chk.worst_ratio()
        if rounds > settings.robot_limit_segment_rounds or worst > settings.robot_limit_progress * worst_prev:
            # growing the offending segments did not pay (the certified program reshapes its
            # neighbours, e.g. a long segment between short ones brakes harder): slow the whole
            # plan down, which lowers every derivative (a uniformly time-scaled plan is feasible)
            want = chk.uniform_growth() ** uniform_exp
            g = np.full(len(T), float(np.clip(want, settings.robot_limit_growth_all_min,
                                              settings.robot_limit_growth_all_max)))
            if want <= settings.robot_limit_growth_all_max:
                uniform_exp *= 2.0  # a prediction that fell short: the next uniform round is bolder
        else:
            g = chk.growth(settings.robot_limit_growth_max, settings.robot_limit_growth_min, boost)
        boost = np.where(chk.offending_segments(), 2.0 * boost, 1.0)
        worst_prev = worst
        T = T * g
        res, T, note = _resolve_longer(solve, T, res, settings)
        if note:
            notes.append(note)
        chk = check(res)
    return res, chk, TimingReport(float(scale), solves, rounds, T, tuple(notes))


def _resolve_longer(solve, T: np.ndarray, previous, settings: PlannerSettings) -> tuple[Any, np.ndarray, str]:
    """Solve at ``T``, else longer everywhere (which gives the program room): one certified
    scale step, then the rescue stretches on top. Returns (plan, durations, warning or "")."""
    last_err: Exception | None = None
    for k, factor in enumerate((1.0, settings.certified_scale_step, *settings.rescue_stretches)):
        try:
            out = solve(T * factor, previous)
        except (InfeasibleError, SolverError) as exc:
            last_err = exc
            continue
        note = "" if k < 2 else (f"robot limits: the re-solve at the grown durations failed ({last_err}); "
                                 f"every segment was lengthened ×{factor:g} more")
        return out, T * factor, note
    assert last_err is not None
    raise last_err
