"""The planner's tuning, in one frozen object passed down the pipeline.

``plan(request, settings=PlannerSettings(...))`` changes how hard the planner works, never
what it guarantees: every plan is still certified against the request's limits.
"""

from __future__ import annotations

import dataclasses

CERTIFY_TOL = 1e-6
"""A plan is certified when every exact velocity peak is within (1 + CERTIFY_TOL) × its limit."""


@dataclasses.dataclass(frozen=True)
class PlannerSettings:
    """Tuning of the pipeline's loops and tolerances (dimensionless unless named)."""

    active_set_rounds: int = 6
    """Rounds of the active-set certificate strategy before certifying every piece at once
    (0: certify every piece side from the first solve)."""
    active_set_prior: float | None = None
    """Piece sides where the velocity-unconstrained optimum peaks above this fraction of the
    limit are certified from the first round (None: none; the first round is the sampled
    relaxation alone, which predicts the certified solution better, see docs/benchmarks.md)."""
    active_set_near: float = 0.98
    """When a round ends with an uncertified side over the limit, every side whose exact peak
    reaches this fraction of the limit gets a certificate in the next round."""
    time_stretches: tuple[float, ...] = (1.002, 1.01, 1.03, 1.1)
    """Successive stretches of the allocated durations: the trapezoid's minimum time leaves
    the SDP no strict interior where a segment cruises at the limit throughout; each failure
    (solver status or certification) retries with the next."""
    rescue_stretches: tuple[float, ...] = (1.3, 1.8, 2.6, 4.0)
    """Stretches tried after ``time_stretches`` (each use is a warning; not in
    ``accel_limit=guaranteed``). With an acceleration far above speed²/distance the trapezoid
    cruises at the limit almost from rest, and the smooth rest-to-rest nonic replacing it
    peaks at 2.46× its mean speed: no few-percent stretch makes room. Longer durations always
    do (the boundary states are checked to lie inside the limits)."""
    guaranteed_stretches: int = 1
    """``accel_limit=guaranteed`` tries only this many of ``time_stretches``: the duration
    search grows the scale instead (``certified_scale_step``)."""
    certified_accel_scale: float = 1.0
    """κ: ``accel_limit=guaranteed`` allocates with accel / κ (the smooth certified profile
    needs a little more time than the trapezoid for the same velocity change)."""
    certified_first_scale: float = 1.15
    """``accel_limit=guaranteed``: the certified program is first solved at this × the time
    allocation's durations (the smallest feasible scale is 1.07–1.14 on seeded sets)."""
    certified_scale_step: float = 1.08
    """...and at this factor more after each infeasible or stalled solve..."""
    certified_scale_rounds: int = 8
    """...for at most this many solves (1.15 · 1.08⁷ ≈ 1.97)."""
    robot_limit_rounds: int = 8
    """Most re-solves that lengthen the segments breaking a robot limit (lean, torque, wheel
    or base speed); past them the plan is refused, naming the limit."""
    robot_limit_segment_rounds: int = 2
    """Robot-limit rounds that grow the offending segments only; later rounds grow all."""
    robot_limit_growth_min: float = 1.03
    """Smallest growth of an offending segment in one robot-limit round."""
    robot_limit_growth_max: float = 1.5
    """Largest growth of one segment in one robot-limit round."""
    robot_limit_progress: float = 0.9
    """A round whose worst robot-limit ratio is not below this fraction of the last round's
    grows every segment instead (uniform slowing lowers every derivative)."""
    robot_limit_growth_all_min: float = 1.15
    """Smallest uniform growth in such a round..."""
    robot_limit_growth_all_max: float = 10.0
    """...and the largest (a speed far past a wheel's limit needs its whole ratio at once)."""
    allocation_accel_retries: tuple[float, ...] = (1.0, 2.0, 4.0)
    """Accel/yaw_accel multipliers the time allocation tries in turn from a moving start or
    end (its trapezoid can have no solution where a smooth plan has one)."""
    min_piece_fraction: float = 0.08
    """Pieces shorter than this fraction of their segment are merged into a neighbour: they
    add nothing to the motion and ruin the SDP's conditioning (crackle cost ∝ T⁻⁹)."""
    min_piece_cap_s: float = 0.2
    """...but a piece at least this long (s) is never merged away: a single rest-to-rest
    nonic peaks at 2.46× its mean speed, so merging a long cruise's nonics breaks the plan."""
    sign_threshold: float = 1e-3
    """|a| / a_max below which a trapezoid phase counts as unaccelerated (no monotone sign)."""
    sos_rungs: bool = True
    """False: skip the SOS program and answer with the last rung at once (the closed-form plan
    at grown durations: certified, not optimal; for tests and the cheapest answer)."""
    last_rung_reserve_fraction: float = 0.2
    """With a deadline, the SOS rungs stop this fraction of ``timeout_ms`` early so the last
    rung (the closed-form plan at grown durations, docs/method.md) has time to answer..."""
    last_rung_reserve_min_s: float = 0.02
    """...at least this long, s, and at least ``last_rung_reserve_per_segment_s`` per segment..."""
    last_rung_reserve_per_segment_s: float = 0.015
    """...(eq. (13)'s closed-form solves, the exact peaks and the check grow with the
    segments: about 6 ms per segment on a loaded 2-core VM, and the check 10 µs per 10 ms of plan)..."""
    last_rung_reserve_max_s: float = 2.5
    """...at most this long, s, unless the stops' robot check is predicted to need more (a long
    plan: ``pipeline._last_rung.stops_cost_s``), and never more than half the budget."""
    certify_tol: float = CERTIFY_TOL
    """Relative tolerance of the exact certification of every limit."""


DEFAULT_SETTINGS = PlannerSettings()
"""The settings :func:`planner_core.plan` uses when none are given."""
