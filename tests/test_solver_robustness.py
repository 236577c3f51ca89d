"""Solver robustness: valid requests get a certified plan or a typed error naming a field.

The three requests of issue 14 (verbatim) each ended in 500 ``solver_failed``; the schema's
extreme limits did too. Every plan here is checked independently of the planner's own
certification: the velocity on a dense grid (plus the exact peak from the piecewise
polynomial's derivative at its critical points) and the waypoints. The last test runs a
seeded slice of the wide sweep (``tests/bench/stress_wide.py``): no failures beyond the
open ones it names (issue 14).
"""

from __future__ import annotations

import collections
import dataclasses
import json
import time

import numpy as np
import pytest

import planner_core as pc
from tests._requests import wide_request
from tests.bench.stress_wide import classify

REGRESSIONS = [
    '{"waypoints":[{"x":0.0,"y":0.0,"yaw":0.0},{"x":-0.9664,"y":-1.096,"yaw":-2.2568},{"x":-1.5162,"y":-1.0975,"yaw":-2.1661},{"x":-1.5745,"y":-0.4968},{"x":-0.1488,"y":0.4451,"yaw":1.8702},{"x":-0.0113,"y":-0.4028,"yaw":0.6201}],"limits":{"speed":0.533,"yaw_rate":3.331,"accel":1.782,"yaw_accel":6.619},"options":{"velocity_constraint":"box","sample_rate":50}}',
    '{"waypoints":[{"x":0.0,"y":0.0,"yaw":0.0},{"x":1.7915,"y":-0.4207,"yaw":1.9276},{"x":0.168,"y":-0.0896},{"x":-0.9732,"y":-1.7458,"yaw":0.3716},{"x":-0.769,"y":-3.5093,"yaw":3.0563},{"x":-0.2465,"y":-3.1773,"yaw":3.5696},{"x":-2.0482,"y":-4.293,"yaw":1.3686}],"limits":{"speed":1.286,"yaw_rate":3.606,"accel":11.461,"yaw_accel":16.852},"options":{"sample_rate":20},"start":{"velocity":[0.165,-0.723,-2.613]}}',
    '{"waypoints":[{"x":0.0,"y":0.0,"yaw":0.0},{"x":-1.9097,"y":-0.1532,"yaw":-2.2974},{"x":-3.6739,"y":0.9197,"yaw":-3.8117},{"x":-4.1101,"y":2.4054,"yaw":-4.1166},{"x":-3.9124,"y":3.9389},{"x":-2.4564,"y":3.0526,"yaw":-4.964},{"x":-0.9197,"y":4.8835,"yaw":-6.9067}],"limits":{"speed":0.734,"yaw_rate":1.67,"accel":9.751,"yaw_accel":17.715},"options":{"sample_rate":20,"accel_limit":"guaranteed"},"start":{"velocity":[-0.107,-0.173,0.199]}}',
]

TOL = 1e-6
"""Relative excess over a limit that counts as a violation (the planner's own acceptance)."""

DEADLINE_MARGIN_MS = 25.0
"""How late past ``timeout_ms`` an answer may come in these tests (the target is 10 ms; the
rest is for a CI machine's scheduling)."""


def _independent_peaks(res: pc.PlanResult, n_grid: int = 4001) -> tuple[np.ndarray, np.ndarray]:
    """(|velocity| peak, |acceleration| peak) per axis on a dense grid plus every piece's
    ends, computed from the coefficients alone (numpy polynomials, not the planner's root finder)."""
    v_peak, a_peak = np.zeros(3), np.zeros(3)
    for a, ax in enumerate(res.trajectory.axes):
        for i in range(len(ax.breaks) - 1):
            T = ax.breaks[i + 1] - ax.breaks[i]
            p = np.polynomial.Polynomial(ax.coeffs[i])
            t = np.linspace(0.0, T, max(8, n_grid // (len(ax.breaks) - 1)))
            dp, ddp = p.deriv(1), p.deriv(2)
            crit = [r.real for r in ddp.roots() if abs(r.imag) < 1e-9 and 0.0 <= r.real <= T]
            ts = np.concatenate([t, crit])
            v_peak[a] = max(v_peak[a], float(np.max(np.abs(dp(ts)))))
            a_peak[a] = max(a_peak[a], float(np.max(np.abs(ddp(t)))))
    return v_peak, a_peak


def _check_plan(req: dict, res: pc.PlanResult) -> None:
    assert res.diagnostics.certified
    parsed = pc.PlanRequest.from_dict(req)
    lim = parsed.limits  # the request's limits with the contract's defaults filled in
    v_peak, a_peak = _independent_peaks(res)
    assert max(v_peak[0], v_peak[1]) <= lim.speed * (1 + TOL)
    assert v_peak[2] <= lim.yaw_rate * (1 + TOL)
    if req.get("options", {}).get("accel_limit", "guaranteed") == "guaranteed":  # the default
        assert max(a_peak[0], a_peak[1]) <= lim.accel * (1 + 1e-4)  # grid, not exact: a little slack
        assert a_peak[2] <= lim.yaw_accel * (1 + 1e-4)
    want = parsed.positions()
    got = res.at_time(res.waypoint_times)
    given = ~np.isnan(want)
    np.testing.assert_allclose(got[given], want[given], atol=1e-7)
    start = np.asarray(req.get("start", {}).get("velocity", [0.0, 0.0, 0.0]))
    np.testing.assert_allclose(res.at_time(np.array([0.0]), 1)[0], start, atol=1e-6)


@pytest.mark.parametrize("case", range(len(REGRESSIONS)))
def test_issue14_regression_request_gets_a_certified_plan(case):
    req = json.loads(REGRESSIONS[case])
    res = pc.plan(req)
    _check_plan(req, res)
    assert res.diagnostics.certificate == "sos"
    # any rescue the planner needed is reported, not silent
    if res.diagnostics.time_stretch > 1.1:
        assert any("stretched" in w for w in res.diagnostics.warnings)


@pytest.mark.parametrize(
    "limits",
    [
        {"speed": 100, "yaw_rate": 6.0, "accel": 1000, "yaw_accel": 1000},
        {"speed": 100, "accel": 1000},
        {"yaw_accel": 1000},
    ],
)
def test_schema_maximum_limits_plan_and_simulate(limits):
    req = {"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 1.0, "y": 0.5, "yaw": 1.0}, {"x": 2.0, "y": -0.5}],
           "limits": limits}
    res = pc.plan(req)
    _check_plan(req, res)
    sim = pc.simulate(res)  # the robot may well fall at these limits; it must not raise
    assert isinstance(sim.status, pc.SimulationStatus) and sim.detail  # e.g. not simulated: leans 75 rad
    json.dumps({**res.to_json(), "simulation": sim.to_json()}, allow_nan=False)  # what /v1/simulate sends


def test_speed_too_small_for_the_distance_is_422_naming_speed():
    req = {"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 1, "y": 0.5, "yaw": 1}],
           "limits": {"speed": 1e-12}, "options": {"sample_rate": 1e-12}}
    with pytest.raises(pc.InfeasibleError) as exc:
        pc.plan(req)
    assert exc.value.errors[0].pointer == "/limits/speed"


def test_a_stalled_time_allocation_falls_back_and_says_so():
    # IPOPT stops at its iteration limit on this one (seconds-long segments, mm/s speeds,
    # an isotropic limit); the rest-to-rest trapezoids stand in and the plan is certified
    req = wide_request(np.random.default_rng([14, 27]), robot_limits=False)
    res = pc.plan(req)
    _check_plan(req, res)
    assert any("time allocation: IPOPT" in w for w in res.diagnostics.warnings), res.diagnostics.warnings


@pytest.mark.parametrize(
    "index, rescue",
    [
        # x moves 3.7 mm at 1.45 mm/s with rest at both ends, each segment two nonics: no
        # certified program up to the search's ×1.97 (infeasible, then stalls); ×3.5 plans
        (227, "durations scaled ×"),
        # 1 mm segments of 0.02-0.04 s before a 310 s yaw turn: with one global time unit the
        # solver returned "Solved" at 1.33× the yaw-rate limit; per-knot units plan it
        (142, "durations stretched ×"),
    ],
)
def test_wide_slice_requests_that_failed_get_a_certified_plan(index, rescue):
    # robot_limits=False: these requests as they failed, before the sweep drew limits.lean etc.
    req = wide_request(np.random.default_rng([14, index]), max_waypoints=CI_MAX_WAYPOINTS, robot_limits=False)
    res = pc.plan(req)
    _check_plan(req, res)
    assert any(w.startswith(rescue) for w in res.diagnostics.warnings), res.diagnostics.warnings


def test_wide_slice_request_that_every_sos_rung_calls_infeasible_gets_the_last_rung():
    # a start at 22 m/s² with 0.2 m/s of headroom, 0.5 s pieces beside 190 s ones: with
    # knot units only beyond a 30× span every rung stalled (500); then Clarabel proved the
    # program infeasible at every stretch (a 422 /limits: at the durations the planner
    # chose). The last rung grows them: the plan that stops at every waypoint, braking first
    req = wide_request(np.random.default_rng([14, 297]), max_waypoints=CI_MAX_WAYPOINTS, robot_limits=False)
    res = pc.plan(req)
    _check_plan(req, res)
    assert res.diagnostics.certificate == "exact_peaks"
    assert any(w.startswith("last rung:") and "infeasible" in w for w in res.diagnostics.warnings)


CI_SLICE = 300
CI_MAX_WAYPOINTS = 4
"""Requests of the CI slice: indices 0..299 of the sweep's seed-14 sequence (the same draws,
with the waypoint count capped at ``CI_MAX_WAYPOINTS``: the sweep draws up to 64, and the
long ones cost seconds each). Deadlines (504) count as answers here, not failures."""


@dataclasses.dataclass(frozen=True)
class SliceOutcome:
    counts: collections.Counter
    """Requests per outcome label (stress_wide's classify)."""
    failed: frozenset[int]
    """Indices of the requests that ended in a solver failure."""


@pytest.fixture(scope="module")
def slice_outcome() -> SliceOutcome:
    counts: collections.Counter = collections.Counter()
    failed = set()
    for i in range(CI_SLICE):
        req = wide_request(np.random.default_rng([14, i]), max_waypoints=CI_MAX_WAYPOINTS)
        label, _ = classify(req, evaluate=False)
        counts[label] += 1
        if label.startswith("FAIL"):
            failed.add(i)
    return SliceOutcome(counts, frozenset(failed))


def test_wide_sweep_slice_is_mostly_answered_with_plans(slice_outcome):
    plans = sum(v for k, v in slice_outcome.counts.items() if k.startswith("plan"))
    assert plans > CI_SLICE // 10, slice_outcome.counts


OPEN_SLICE_FAILURES: frozenset[int] = frozenset()
"""Slice requests still open under issue 14 (docs/benchmarks.md): none since #104 plans."""


def test_wide_sweep_slice_has_no_solver_failures_beyond_the_open_ones(slice_outcome):
    assert slice_outcome.failed <= OPEN_SLICE_FAILURES, slice_outcome


def test_open_slice_failures_are_still_only_solver_failures():
    # a request that plans (or is a 422 naming a field) leaves OPEN_SLICE_FAILURES
    for index in OPEN_SLICE_FAILURES:
        req = wide_request(np.random.default_rng([14, index]), max_waypoints=CI_MAX_WAYPOINTS)
        label, _ = classify(req, evaluate=False)
        assert label.startswith(("FAIL", "504")), (index, label)


def test_slice_request_104_gets_a_certified_plan():
    # mm steps, a 0.016 rad/s yaw rate beside 267 rad/s² yaw accel: a 0.07 s cubic between
    # nonics of 0.24 s and 80 s. The equality polish's least-norm step (E of condition 1e7)
    # put the yaw rate at 1.88× its limit on every rung; polished in units of each piece's
    # limit it stays within 3e-5 of it, and the last rung answers with the closed form
    req = wide_request(np.random.default_rng([14, 104]), max_waypoints=CI_MAX_WAYPOINTS, robot_limits=False)
    res = pc.plan(req)
    _check_plan(req, res)
    assert abs(res.diagnostics.max_yaw_rate_ratio - 1.0) < 1e-3  # the yaw rate is what binds


def test_wide_request_168_with_fixed_durations_is_a_plan_or_a_422_naming_durations():
    # 18 fixed durations of 0.07-91 s at mm steps: Clarabel ended AlmostPrimalInfeasible at
    # every attempt (500); now a certified plan or a 422 naming the durations
    req = wide_request(np.random.default_rng([14, 168]), robot_limits=False)
    assert req["options"]["durations"]
    try:
        res = pc.plan(req)
    except pc.InfeasibleError as exc:
        assert exc.errors[0].pointer.startswith("/options/durations"), exc
        return
    _check_plan(req, res)
    np.testing.assert_allclose(np.diff(res.waypoint_times), req["options"]["durations"], rtol=1e-12)


@pytest.mark.parametrize("index", [104, 169])
def test_an_answer_comes_within_its_deadline(index):
    # slice requests that take seconds (each SOS rung stalls or the allocation wanders): with
    # a 300 ms budget the answer is a certified plan (the last rung) or a 504, on time
    req = wide_request(np.random.default_rng([14, index]), max_waypoints=CI_MAX_WAYPOINTS, robot_limits=False)
    req.setdefault("options", {})["timeout_ms"] = 300.0
    answers = []
    for _ in range(2):  # the first plan of a segment count also compiles its NLP (not interruptible)
        t0 = time.perf_counter()
        try:
            answers.append(pc.plan(req))
        except pc.DeadlineError as exc:
            answers.append(exc)
        elapsed_ms = (time.perf_counter() - t0) * 1e3
    assert elapsed_ms <= 300.0 + DEADLINE_MARGIN_MS, elapsed_ms
    if isinstance(answers[-1], pc.PlanResult):
        _check_plan(req, answers[-1])


def test_polish_keeps_each_piece_velocity_within_its_limit():
    # slice request #104's yaw axis at ×4: Clarabel "solves" it; the least-norm polish of its
    # 1e-7 equality residual moved the 80 s nonic's velocity to 1.88× the limit
    from planner_core._settings import DEFAULT_SETTINGS
    from planner_core.allocation import allocate
    from planner_core.pipeline._context import PlanContext
    from planner_core.pipeline._stretch import _axis_problems
    from planner_core.sos import PieceConstraint, solve_axis

    req = pc.PlanRequest.from_dict(wide_request(np.random.default_rng([14, 104]), max_waypoints=CI_MAX_WAYPOINTS,
                                                robot_limits=False))
    alloc = allocate(req.positions(), req.limits.velocity_vector(), req.limits.accel_vector(),
                     req.start.derivatives()[0], req.end.derivatives()[0])
    ctx = PlanContext(req, DEFAULT_SETTINGS, 8.9, 0.0, None, None)
    prob = _axis_problems(ctx, alloc, 4.0)[2]
    sol = solve_axis(prob, PieceConstraint.BOX, "clarabel", None, DEFAULT_SETTINGS)
    ax = pc.PiecewisePolynomial(np.concatenate([[0.0], np.cumsum(prob.pieces.durations_s)]), sol.coeffs,
                                prob.pieces.degrees)
    t = np.linspace(0.0, ax.breaks[-1], 200_001)
    assert np.max(np.abs(ax.at_time(t, 1))) <= prob.v_max * (1 + 1e-4)


LAST_RUNG_ONLY = pc.PlannerSettings(sos_rungs=False)
"""Every SOS rung skipped, as if each had failed: what remains is the last rung."""


@pytest.mark.parametrize("accel_limit", ["guaranteed", "allocation"])
def test_last_rung_answers_with_a_plan_that_keeps_every_limit(accel_limit):
    req = json.loads(REGRESSIONS[1])  # a moving start, accel 11.5 m/s²
    req["options"]["accel_limit"] = accel_limit
    res = pc.plan(req, settings=LAST_RUNG_ONLY)
    _check_plan(req, res)  # limits by an independent dense check, waypoints, the start velocity
    d = res.diagnostics
    assert d.solver_status == "closed_form" and d.certificate == "exact_peaks"
    assert any(w.startswith("last rung:") for w in d.warnings), d.warnings
    start = pc.PlanRequest.from_dict(req).start.derivatives()
    for k in (1, 2):  # the start state's velocity and acceleration, not a time-scaled copy
        np.testing.assert_allclose(res.at_time(np.array([0.0]), k)[0], start[k - 1], atol=1e-6)
    if accel_limit == "guaranteed":
        assert d.robot_limits is not None and d.robot_limits.held and d.robot_limits.ok


def test_last_rung_with_fixed_durations_too_short_is_422_naming_durations():
    req = {"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 2.0, "y": 0.0, "yaw": 0.0}],
           "limits": {"speed": 1.0}, "options": {"durations": [2.2]}}  # 2 m in 2.2 s from rest to rest at 1 m/s:
    # impossible (its mean 0.91 m/s is within the limit, so only a plan, not the bound, can tell)
    with pytest.raises(pc.InfeasibleError) as exc:
        pc.plan(req, settings=LAST_RUNG_ONLY)
    assert exc.value.errors[0].pointer == "/options/durations"
    req["options"]["durations"] = [6.0]  # the rest-to-rest nonic peaks at 2.46× its mean: 0.82 m/s
    res = pc.plan(req, settings=LAST_RUNG_ONLY)
    _check_plan(req, res)
    np.testing.assert_allclose(res.duration, 6.0)


def test_wide_request_6081_whose_cost_matrix_rounds_indefinite_is_planned():
    # pieces whose durations span decades: the crackle Gram matrix, PSD in exact arithmetic,
    # rounded to an eigenvalue below the factor's ridge and its Cholesky raised LinAlgError
    # (an uncaught crash, a 500 over HTTP); the ridge is now lifted past that eigenvalue
    req = wide_request(np.random.default_rng([14, 6081]), max_waypoints=64)
    res = pc.plan(req)
    _check_plan(req, res)
    assert res.diagnostics.certified
