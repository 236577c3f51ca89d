"""The last rung's plan that stops at every waypoint, and the robot check's deadline.

References are independent of the planner: segment peaks from numpy polynomials on a dense
grid plus their critical points, and the smoothstep's peaks from its derivative's roots.
"""

from __future__ import annotations

import itertools
import json
import time

import numpy as np
import pytest

import planner_core as pc
from planner_core._errors import DeadlineError, SolverError
from planner_core._settings import DEFAULT_SETTINGS
from planner_core.pipeline import _last_rung
from planner_core.pipeline._context import PlanContext
from planner_core.robot import RobotLimits, _limits, default_model
from planner_core.robot._limits import check_trajectory
from planner_core.trajectory import PiecewisePolynomial, Trajectory
from planner_core.trajectory._unconstrained import stop_axes, stop_durations
from tests.test_solver_robustness import REGRESSIONS, _check_plan

WHY = SolverError("every SOS rung failed (test)", solver="clarabel")
"""The error the last rung is handed, as if every SOS rung had failed."""

FAR_YAW = {"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 0.0005, "y": 0, "yaw": 0},
                         {"x": 0.001, "y": 0, "yaw": -6.0}, {"x": 0.0015, "y": 0, "yaw": -6.0}],
           "limits": {"speed": 1.5, "yaw_rate": 0.04, "accel": 40, "yaw_accel": 0.16},
           "options": {"accel_limit": "allocation"}}
"""Half-millimetre steps beside a 6 rad turn at 0.04 rad/s: segment durations six decades
apart, where the smooth closed-form plan is singular and gives up."""


def _ctx(req: dict) -> PlanContext:
    return PlanContext(pc.PlanRequest.from_dict(req), DEFAULT_SETTINGS, 8.9, time.perf_counter(), None,
                       default_model())


def _segment_peaks(axes, order: int) -> np.ndarray:
    """(n_seg, 3) max |S_a^(order)| per segment, from numpy polynomials (grid + critical points)."""
    out = np.zeros((axes[0].n_pieces, 3))
    for a, ax in enumerate(axes):
        for i in range(ax.n_pieces):
            T = ax.breaks[i + 1] - ax.breaks[i]
            d = np.polynomial.Polynomial(ax.coeffs[i]).deriv(order)
            crit = [r.real for r in d.deriv().roots() if abs(r.imag) < 1e-9 and 0.0 <= r.real <= T]
            ts = np.concatenate([np.linspace(0.0, T, 2001), crit])
            out[i, a] = float(np.max(np.abs(d(ts))))
    return out


@pytest.mark.parametrize("speed_limit", ["per_axis", "isotropic"])
@pytest.mark.parametrize("accel", [False, True])
def test_stop_durations_are_the_tight_closed_forms(speed_limit, accel):
    rng = np.random.default_rng(7)
    for _ in range(5):
        n = int(rng.integers(2, 9))
        wps = [{"x": 0.0, "y": 0.0, "yaw": 0.0}] + [
            {"x": float(x), "y": float(y), "yaw": float(w)}
            for x, y, w in zip(*(rng.normal(0, s, n) for s in (2.0, 2.0, 1.5)), strict=True)]
        lim = {k: float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
               for k, lo, hi in (("speed", 0.1, 3), ("yaw_rate", 0.1, 3), ("accel", 0.2, 10), ("yaw_accel", 0.2, 10))}
        req = pc.PlanRequest.from_dict({"waypoints": wps, "limits": lim, "options": {"speed_limit": speed_limit}})
        T = stop_durations(req, accel)
        axes = stop_axes(req, T)
        v = _segment_peaks(axes, 1)
        if speed_limit == "isotropic":  # a straight segment: the planar speed is the norm of the peaks
            v = np.column_stack([np.hypot(v[:, 0], v[:, 1]), np.zeros(len(v)), v[:, 2]])
        ratio = v / req.limits.velocity_vector()
        if accel:
            acc = _segment_peaks(axes, 2)
            if speed_limit == "isotropic":
                acc = np.column_stack([np.hypot(acc[:, 0], acc[:, 1]), np.zeros(len(acc)), acc[:, 2]])
            ratio = np.maximum(ratio, acc / req.limits.accel_vector())
        worst = ratio.max(axis=1)
        assert np.all(worst <= 1.0 + 1e-9), worst
        assert np.all(worst >= 1.0 - 1e-6), worst  # each segment is as short as its binding limit allows
        # every interior waypoint is a full stop: derivatives 1..4 vanish there
        d = np.stack([ax.derivatives_at(ax.breaks[1:-1], 5)[1:] for ax in axes])
        np.testing.assert_allclose(d, 0.0, atol=1e-9)


def test_last_rung_stops_where_the_smooth_plan_gives_up():
    ctx = _ctx(FAR_YAW)
    with pytest.raises(SolverError):
        _last_rung._plan_smooth(ctx, WHY, 0.0, None, ())
    res = _last_rung.plan_last_rung(ctx, WHY)
    _check_plan(FAR_YAW, res)
    d = res.diagnostics
    assert d.certificate == "exact_peaks" and d.solver_status == "closed_form"
    assert any("stops at every waypoint" in w for w in d.warnings), d.warnings
    assert d.max_yaw_rate_ratio == pytest.approx(1.0, abs=1e-6)  # the 6 rad turn binds


@pytest.mark.parametrize("accel_limit", ["allocation", "guaranteed"])
def test_stops_plan_from_a_moving_start_keeps_every_limit(accel_limit):
    req = json.loads(REGRESSIONS[1])  # a moving start, accel 11.5 m/s²
    req["options"]["accel_limit"] = accel_limit
    res = _last_rung._plan_stops(_ctx(req), WHY, 0.0, None, ())
    _check_plan(req, res)  # the limits, the waypoints and the start velocity, independently
    start = pc.PlanRequest.from_dict(req).start.derivatives()
    np.testing.assert_allclose(res.at_time(np.array([0.0]), 2)[0], start[1], atol=1e-6)
    if accel_limit == "guaranteed":
        rl = res.diagnostics.robot_limits
        assert rl is not None and rl.held and rl.ok


def test_robot_check_refuses_to_start_past_its_deadline():
    # a 369 s plan: 36 900 grid points, far more than the pilot evaluation
    req = pc.PlanRequest.from_dict(FAR_YAW)
    T = stop_durations(req, False)
    traj = Trajectory(tuple(stop_axes(req, T)), np.concatenate([[0.0], np.cumsum(T)]))
    model = default_model()
    limits = RobotLimits.from_model(model)
    t0 = time.perf_counter()
    with pytest.raises(DeadlineError):
        check_trajectory(traj, model, limits, deadline=time.perf_counter() + 1e-3)
    assert time.perf_counter() - t0 < 0.5  # the pilot alone, not the whole grid
    with pytest.raises(DeadlineError):  # it would fit, but not with 1000 more of its size after it
        check_trajectory(traj, model, limits, deadline=time.perf_counter() + 5.0, checks_after=1000)
    # ... unless it fits, alone, before or_before (an SOS plan's check within the rungs' deadline)
    check_trajectory(traj, model, limits, deadline=time.perf_counter() + 5.0, checks_after=1000,
                     or_before=time.perf_counter() + 5.0)
    free, _ = check_trajectory(traj, model, limits)
    timed, _ = check_trajectory(traj, model, limits, deadline=time.perf_counter() + 60.0)
    assert free.ratio.keys() == timed.ratio.keys()
    for kind in free.ratio:  # the same check, bit for bit, with a deadline it meets
        np.testing.assert_array_equal(free.ratio[kind], timed.ratio[kind])


@pytest.mark.parametrize("accel_limit", ["allocation", "guaranteed"])
def test_stops_brake_from_a_moving_start_that_its_segment_cannot_absorb(accel_limit):
    # moving away from waypoint 1 at 0.9 of the speed limit and accelerating away: no single
    # nonic from this state to rest at waypoint 1 keeps the limits, so the plan brakes first
    req = {"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 0.01, "y": 0.3, "yaw": 0}, {"x": 1.0, "y": 0.3, "yaw": 0.5}],
           "limits": {"speed": 1.0, "accel": 2.0}, "options": {"accel_limit": accel_limit},
           "start": {"velocity": [-0.54, -0.72, 0.0], "acceleration": [-1.5, 0.0, 0.0]}}
    ctx = _ctx(req)
    with pytest.raises(ValueError):
        _last_rung._moving_end_duration(ctx, stop_durations(ctx.request, True), 0,
                                        lambda v, a: (v <= 1 + 1e-6) & (a <= 1 + 1e-6))
    res = _last_rung._plan_stops(ctx, WHY, 0.0, None, ())
    _check_plan(req, res)  # velocity, acceleration, waypoints, start velocity: independently
    assert any("brake from the start state" in w for w in res.diagnostics.warnings), res.diagnostics.warnings
    np.testing.assert_allclose(res.at_time(np.array([0.0]), 2)[0], [-1.5, 0.0, 0.0], atol=1e-9)
    brake_end = res.trajectory.axes[0].breaks[1]  # the brake's own piece ends at rest, before waypoint 1
    assert 0.0 < brake_end < res.waypoint_times[1]
    for k in (1, 2, 3, 4):
        np.testing.assert_allclose(res.at_time(np.array([brake_end]), k)[0], 0.0, atol=1e-9)
    acc = _segment_peaks(res.trajectory.axes, 2)  # the brake keeps accel in either mode
    assert acc[:, :2].max() <= 2.0 * (1 + 1e-6)


@pytest.mark.parametrize("speed_limit", ["per_axis", "isotropic"])
def test_batched_candidate_peaks_match_certify(speed_limit):
    # the stops' grid searches rate every candidate in one batch: the same exact peaks as
    # certify() on each candidate alone
    from planner_core._certify import certify
    from planner_core.trajectory import PiecewisePolynomial
    from planner_core.trajectory._unconstrained import nonic_peak_ratios, nonic_pieces

    rng = np.random.default_rng(3)
    K = 12
    T = np.exp(rng.uniform(-3, 3, K))
    start, end = rng.normal(size=(K, 5, 3)), rng.normal(size=(K, 5, 3))
    req = pc.PlanRequest.from_dict({"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 1, "y": 0, "yaw": 0}],
                                    "limits": {"speed": 0.7, "yaw_rate": 1.3, "accel": 2.1, "yaw_accel": 3.4},
                                    "options": {"speed_limit": speed_limit}})
    C = nonic_pieces(T, start, end)
    v, a = nonic_peak_ratios(T, C, req.limits.velocity_vector(), req.limits.accel_vector(),
                             speed_limit == "isotropic")
    for k in range(K):
        axes = [PiecewisePolynomial(np.array([0.0, T[k]]), C[ax, k : k + 1], (9,)) for ax in range(3)]
        cert = certify(axes, req.limits, req.options.speed_limit)
        assert v[k] == pytest.approx(max(cert.speed_ratio, cert.yaw_rate_ratio), rel=1e-9)
        assert a[k] == pytest.approx(cert.accel_ratio, rel=1e-9)
        for ax in range(3):  # and the pieces meet their end data
            np.testing.assert_allclose(axes[ax].derivatives_at(np.array([0.0, T[k]]), 5)[:, 0], start[k, :, ax],
                                       rtol=1e-8, atol=1e-8)
            np.testing.assert_allclose(axes[ax].derivatives_at(np.array([0.0, T[k]]), 5)[:, 1], end[k, :, ax],
                                       rtol=1e-4, atol=1e-5)  # powers of t up to 20⁹ s⁹: rounding


def test_last_rung_takes_the_stops_when_the_smooth_plan_is_far_longer():
    # 0.2 mm steps beside a 3 rad turn at 0.02 rad/s: eq. (13) stretches the smooth plan to
    # about 68 000 s where the stops need about 370 s
    req = {"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 0.0002, "y": 0, "yaw": 0},
                         {"x": 0.0004, "y": 0, "yaw": -3.0}, {"x": 0.0006, "y": 0, "yaw": -3.0}],
           "limits": {"speed": 1.5, "yaw_rate": 0.02, "accel": 40, "yaw_accel": 0.16},
           "options": {"accel_limit": "allocation"}}
    ctx = _ctx(req)
    smooth = _last_rung._plan_smooth(ctx, WHY, 0.0, None, ())
    res = _last_rung.plan_last_rung(ctx, WHY)
    _check_plan(req, res)
    assert any("stops at every waypoint" in w for w in res.diagnostics.warnings)
    assert res.duration < _last_rung.STOPS_PREFERRED_BELOW * smooth.duration


def test_stops_brake_where_a_moving_start_breaks_a_robot_limit_that_growth_cannot_fix():
    # 4.5 m/s forward (0.75 of the wheels' 60 rad/s) while turning at 0.9 of a 0.05 rad/s yaw
    # rate: the 300 m segment keeps its speed while the body turns, and on 45° Mecanum rollers
    # a diagonal velocity needs up to √2 more wheel speed; a longer segment keeps the speed,
    # so only a brake to rest helps. Wide-sweep request #58 was this (a 504, no plan).
    req = {"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 300, "y": 0, "yaw": 1.5}, {"x": 300.5, "y": 0, "yaw": 1.5}],
           "limits": {"speed": 6.0, "yaw_rate": 0.05, "accel": 3.0, "yaw_accel": 1.0},
           "options": {"accel_limit": "guaranteed"}, "start": {"velocity": [4.5, 0.0, 0.045]}}
    ctx = _ctx(req)
    model, limits = ctx.model, RobotLimits.from_model(ctx.model)
    T = stop_durations(ctx.request, True)
    T[0] = _last_rung._moving_end_duration(ctx, T, 0, lambda v, a: (v <= 1 + 1e-6) & (a <= 1 + 1e-6))
    for grow in (1.0, 2.0):  # without a brake, growing the moving segment leaves the wheels over
        Tg = T * np.array([grow, 1.0])
        sp = _last_rung.stop_plan(ctx.request, Tg)
        chk, _ = check_trajectory(Trajectory(sp.axes, sp.waypoint_times), model, limits)
        assert chk.ratio[pc.robot.RobotLimitKind.WHEEL_SPEED][0] > 1.0, grow
    res = _last_rung._plan_stops(ctx, WHY, 0.0, None, ())
    _check_plan(req, res)  # velocity, acceleration, waypoints, start velocity: independently
    assert any("brake from the start state" in w for w in res.diagnostics.warnings), res.diagnostics.warnings
    rl = res.diagnostics.robot_limits
    assert rl is not None and rl.held and rl.ok
    again, _ = check_trajectory(res.trajectory, model, limits)  # the robot's limits, re-checked
    assert again.ok, again.binding()


def test_prelude_fades_the_start_acceleration_along_the_smoothstep():
    # the prelude's nonic from (v0, a0) to prelude_end is the fade a0·(1 − s(t/τ)), s the C³
    # smoothstep: compared with that profile integrated numerically (trapezoid rule)
    from planner_core.trajectory._unconstrained import nonic_pieces, prelude_end

    rng = np.random.default_rng(11)
    for tau in (1e-3, 0.4, 7.0):
        # from the origin: a 1 ms piece at 1 m (or 1 m/s) loses (1 m / 1 mm)·ε of its
        # acceleration to rounding (the exact peaks certify the plan's own coefficients)
        p0, v0, a0 = np.zeros(3), rng.normal(size=3), rng.normal(size=3)
        state = np.stack([v0, a0, np.zeros(3), np.zeros(3)])
        end = prelude_end(state, p0, tau)
        start = np.concatenate([p0[None], state])[None]
        C = nonic_pieces(np.array([tau]), start, end[None])  # (3, 1, 10)
        t = np.linspace(0.0, tau, 20001)
        x = t / tau
        fade = 1.0 - (35 * x**4 - 84 * x**5 + 70 * x**6 - 20 * x**7)
        for ax in range(3):
            acc = np.polynomial.Polynomial(C[ax, 0]).deriv(2)(t)
            np.testing.assert_allclose(acc, a0[ax] * fade, atol=1e-7 * (1 + abs(a0[ax])))
            assert np.max(np.abs(acc)) <= abs(a0[ax]) * (1 + 1e-7)  # the fade never overshoots
            v = v0[ax] + np.concatenate([[0.0], np.cumsum((acc[1:] + acc[:-1]) / 2 * np.diff(t))])
            p = p0[ax] + np.concatenate([[0.0], np.cumsum((v[1:] + v[:-1]) / 2 * np.diff(t))])
            assert end[1, ax] == pytest.approx(v[-1], abs=1e-8 * (1 + tau))
            assert end[0, ax] == pytest.approx(p[-1], abs=1e-8 * (1 + tau * tau))
        np.testing.assert_array_equal(end[2:], 0.0)


@pytest.mark.parametrize("side", ["start", "end"])
def test_stops_fade_a_boundary_acceleration_no_single_brake_absorbs(side):
    # wide-sweep request #262's start: moving at 0.13 of the speed limit and accelerating on at
    # 0.68 of the acceleration limit (the yaw at 0.38 and 0.84): a single brake nonic carries
    # that acceleration over its whole length and overshoots the limit at every duration; a
    # fade to zero acceleration first (at the end: a rise from zero after the launch) lets
    # the brake keep it
    acc = np.array([-0.00115322, 0.0319664, 0.00889335]) * (1 if side == "start" else -1)  # run backwards
    state = {"velocity": [-0.0180483, 0.119207, 0.404841], "acceleration": acc.tolist()}
    req = {"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 0.5, "y": 0.2, "yaw": 1.0}, {"x": 1.0, "y": 0.0, "yaw": 2.0}],
           "limits": {"speed": 0.9, "yaw_rate": 1.056, "accel": 0.047, "yaw_accel": 0.01054},
           "options": {"accel_limit": "guaranteed"}, side: state}
    ctx = _ctx(req)
    keeps = lambda v, a: (v <= 1 + 1e-6) & (a <= 1 + 1e-6)
    p = ctx.request
    bstate = (p.start.derivatives() if side == "start"
              else p.end.derivatives() * _last_rung.REVERSED)
    knots = _last_rung.filled_knots(p)
    with pytest.raises(ValueError):
        _last_rung._shortest_brake(ctx, side, bstate, knots[0 if side == "start" else -1], keeps, None)
    res = _last_rung._plan_stops(ctx, WHY, 0.0, None, ())
    want = "fade of the start's acceleration" if side == "start" else "rise to the end's acceleration"
    assert any(want in w for w in res.diagnostics.warnings), res.diagnostics.warnings
    v_peak, a_peak = _independent_peaks_of(res)
    assert v_peak[2] <= 1.056 * (1 + 1e-6) and a_peak[2] <= 0.01054 * (1 + 1e-4)
    assert max(a_peak[:2]) <= 0.047 * (1 + 1e-4) and max(v_peak[:2]) <= 0.9 * (1 + 1e-6)
    t_b = np.array([0.0 if side == "start" else res.duration])
    # (a 1 ms piece: its velocity term outweighs its acceleration term 10⁵-fold in the Hermite
    # solve, so the acceleration is met to a relative 10⁻⁶)
    np.testing.assert_allclose(res.at_time(t_b, 1)[0], state["velocity"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(res.at_time(t_b, 2)[0], state["acceleration"], rtol=1e-6, atol=1e-12)
    got = res.at_time(res.waypoint_times)
    np.testing.assert_allclose(got, p.positions(), atol=1e-7)
    rl = res.diagnostics.robot_limits
    assert rl is not None and rl.held and rl.ok
    # the motors' torque through the fade (rise) and its brake, on a grid far finer than the
    # check's, with the pointwise first-order map (the old 1 ms fade needed 36× the torque)
    b = np.unique(np.concatenate([ax.breaks for ax in res.trajectory.axes]))
    edge = b[:3] if side == "start" else b[-3:]
    t = np.unique(np.concatenate([np.linspace(lo, hi, 4001) for lo, hi in itertools.pairwise(edge)]))
    torque = ctx.model.evaluate(res.trajectory.derivatives(t, 5)).torque_Nm
    assert np.max(np.abs(torque) / RobotLimits.from_model(ctx.model).torque_Nm) <= 1.0
    # with accel_limit=allocation the acceleration is no limit: the stops keep the velocity
    # alone rather than fade and brake for minutes (wide request #3: 17 s, not 647 s)
    req["options"]["accel_limit"] = "allocation"
    loose = _last_rung._plan_stops(_ctx(req), WHY, 0.0, None, ())
    assert not any("fade" in w or "rise to" in w for w in loose.diagnostics.warnings), loose.diagnostics.warnings
    assert loose.duration < res.duration


def _independent_peaks_of(res):
    from tests.test_solver_robustness import _independent_peaks

    return _independent_peaks(res)


def test_stops_size_their_segments_for_the_base_speed_limit():
    # a base-speed limit far below the flat speed limit: the stops' closed forms take it in
    # (a straight rest-to-rest segment's base speed is about its planar speed), so the robot
    # rounds need not find it segment by segment (request #187 ran out of rounds)
    req = {"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 0.4, "y": 0.3, "yaw": 0.2}, {"x": 0.9, "y": -0.2, "yaw": 0.0},
                         {"x": 1.2, "y": 0.4, "yaw": -0.3}],
           "limits": {"speed": 0.5, "yaw_rate": 1.0, "accel": 1.0, "yaw_accel": 2.0, "base_speed": 0.05},
           "options": {"accel_limit": "guaranteed"}}
    ctx = _ctx(req)
    res = _last_rung._plan_stops(ctx, WHY, 0.0, None, ())
    _check_plan(req, res)
    assert not any("grown up to" in w for w in res.diagnostics.warnings), res.diagnostics.warnings
    t = np.linspace(0.0, res.duration, 40001)
    ms = ctx.model.evaluate(res.trajectory.derivatives(t, 5), t_s=t)  # the full model, not the check grid
    base = np.hypot(ms.vx_m_s, ms.vy_m_s)
    assert base.max() <= 0.05
    assert base.max() >= 0.9 * 0.05  # sized for it, not far slower


def test_duration_lower_bound_is_below_a_base_speed_limited_plan():
    # the bound of the sample-cap refusal may never refuse a plan that exists: the same
    # request's stops plan (its base speed checked on the full model) lasts longer
    req = {"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 2.0, "y": 1.0, "yaw": 0.2}, {"x": 4.0, "y": -1.0, "yaw": 0.0},
                         {"x": 4.5, "y": -1.2}],
           "limits": {"speed": 0.5, "yaw_rate": 1.0, "accel": 1.0, "yaw_accel": 2.0, "base_speed": 0.1},
           "options": {"accel_limit": "guaranteed"}}
    ctx = _ctx(req)
    res = _last_rung._plan_stops(ctx, WHY, 0.0, None, ())
    _check_plan(req, res)
    bound = pc.duration_lower_bound_s(ctx.request, ctx.model)
    assert bound <= res.duration
    # closed form: the base (S − λθp n) travels each segment's distance less 2λ·lean, at most
    # 1.05× base_speed; the last segment is shorter than 2λ·lean and keeps its speed bound
    lam, lean = ctx.model.constants.lambda_m, RobotLimits.from_model(ctx.model).lean_rad
    d = [np.hypot(2.0, 1.0), np.hypot(2.0, 2.0), np.hypot(0.5, 0.2)]
    axis = [2.0 / 0.5, 2.0 / 0.5, 0.5 / 0.5]
    expected = sum(max(a, (x - 2 * lam * lean * 1.05) / (0.1 * 1.05)) for x, a in zip(d, axis, strict=True))
    assert bound == pytest.approx(expected, rel=1e-9)
    assert bound > sum(axis) + 5.0  # the base speed, not the flat speed, sets it


def test_a_plan_whose_base_speed_alone_overruns_the_sample_cap_is_refused_before_planning():
    # wide-sweep #548 in small: 100 m at 1 mm/s is at least ~10⁵ s, 10⁵ samples at 1 Hz; it
    # planned for the whole budget, then timed out (504)
    req = {"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 100.0, "y": 0.0}],
           "limits": {"speed": 1.0, "yaw_rate": 1.0, "accel": 1.0, "yaw_accel": 1.0, "base_speed": 0.001},
           "options": {"sample_rate": 1.0, "timeout_ms": 60000}}
    with pytest.raises(pc.RequestError) as err:
        pc.plan(req)
    pointers = [e.pointer for e in err.value.errors]
    assert pointers == ["/options/sample_rate", "/limits/base_speed"], err.value
    # without base_speed the same request is within the cap: the bound, not the schema, refused it
    del req["limits"]["base_speed"]
    pc.refuse_sample_cap(pc.PlanRequest.from_dict(req), default_model())


def test_check_grid_splits_pieces_shorter_than_its_step():
    t = _limits.check_grid(1.0, np.array([0.0, 1e-5, 0.3, 1.0]))
    inside = t[(t > 0) & (t < 1e-5)]
    assert len(inside) == _limits.CHECK_FINE_POINTS - 1
    assert t[0] == 0.0 and t[-1] == 1.0 and np.all(np.diff(t) > 0)
    assert np.array_equal(_limits.check_grid(1.0, np.array([0.0, 0.3, 1.0])), _limits.check_grid(1.0))
    # graded out of it: no interval more than 3.5× its neighbour (a coarse interval beside the
    # piece's steep inside took its curvature and bounded #262's 0.89 torque as 1.19); seeded
    # random plans of 0.1–10⁴ s with pieces of 1 µs–1 s, clustered or apart
    rng = np.random.default_rng(7)
    for _ in range(500):
        dur = 10 ** rng.uniform(-1, 4)
        breaks = np.sort(np.concatenate([[0.0, dur], rng.uniform(0, dur, rng.integers(1, 6))]))
        for j in rng.integers(0, len(breaks) - 1, 3):
            breaks = np.sort(np.append(breaks, breaks[j] + 10 ** rng.uniform(-6, 0)))
        breaks = breaks[breaks <= dur]
        t = _limits.check_grid(dur, breaks)
        h = np.diff(t)
        assert t[0] == 0.0 and t[-1] == dur and np.all(h > 0)
        assert np.max(np.maximum(h[1:] / h[:-1], h[:-1] / h[1:])) <= 3.5, breaks
        for lo, hi in itertools.pairwise(breaks):
            if hi - lo > 1e-9 * dur:
                assert np.count_nonzero((t > lo) & (t < hi)) >= _limits.CHECK_FINE_POINTS - 1, (breaks, lo, hi)
    # on a non-uniform grid the interval bound still covers a parabola's chord sag exactly
    tt = np.array([0.0, 0.1, 0.15, 0.5, 0.55])
    f = 1.0 - (tt - 0.3) ** 2 * 4
    bound = _limits._interval_bound(f, tt)
    fine = np.linspace(0.0, 0.55, 5501)
    for k in range(len(tt) - 1):
        seg = fine[(fine >= tt[k]) & (fine <= tt[k + 1])]
        assert np.abs(1.0 - (seg - 0.3) ** 2 * 4).max() <= bound[k] + 1e-12


END_YAW_KICK = {
    "waypoints": [{"x": 0.0, "y": 0.0, "yaw": 0.0}, {"x": 0.0003, "y": 0.0047, "yaw": 1.4},
                  {"x": -0.0021, "y": 0.0022}],
    "limits": {"speed": 0.2019, "yaw_rate": 0.007901, "accel": 0.01792, "yaw_accel": 26.13},
    "options": {"velocity_constraint": "box", "sample_rate": 1.0},
    "end": {"velocity": [0.0627696, 0.0919939, 0.00128064], "acceleration": [-0.0104624, 0.0024356, -17.3454]},
}
"""Wide-sweep #836's end state (3 of its 60 waypoints): -17 rad/s² of yaw acceleration under a
0.0079 rad/s yaw-rate limit. Within the limit's 0.0066 rad/s of room the yaw acceleration
must rise in under 0.8 ms, and the planar acceleration with it in the shared rise; the snap
that takes leans the robot at a rate whose torque is 10³–10⁶× the motors'."""


def test_a_rise_shorter_than_the_check_step_is_checked_inside_it():
    # the old 0.01 s grid stepped over a 0.1 ms rise and passed it (its interval bound from the
    # second differences saw nothing); a dense first-order evaluation of that piece is the reference
    ctx = _ctx(END_YAW_KICK)
    req = ctx.request
    tau = 1e-4
    state = req.end.derivatives() * _last_rung.REVERSED
    p0 = _last_rung.filled_knots(req)[-1]
    start = np.zeros((_last_rung.ORDERS, 3))
    start[0], start[1:] = p0, state
    end = _last_rung.prelude_end(state, p0, tau)
    flip = np.vstack([[1.0], _last_rung.REVERSED])
    a, b = end * flip, start * flip  # forward in time: from the rise's start into the end state
    C = _last_rung.nonic_pieces(np.array([tau]), a[None], b[None])
    axes = tuple(PiecewisePolynomial(np.array([0.0, tau]), C[ax], (9,)) for ax in range(3))
    traj = Trajectory(axes, np.array([0.0, tau]))
    limits = RobotLimits.from_model(ctx.model)
    t = np.linspace(0.0, tau, 2001)
    first_order = ctx.model.evaluate(traj.derivatives(t, 5))  # pointwise, no grid, no ODE
    assert np.abs(first_order.torque_Nm).max() > 10 * limits.torque_Nm.max()
    assert not check_trajectory(traj, ctx.model, limits)[0].ok


def test_an_end_state_no_launch_reaches_gets_a_422_naming_it():
    # every launch into #836's end state, after any rise, breaks the motors' torque: the stops
    # say so with the boundary and the limit, not the SOS rungs' time-out (a 504 before)
    ctx = _ctx(END_YAW_KICK)
    with pytest.raises(pc.InfeasibleError) as err:
        _last_rung._plan_stops(ctx, DeadlineError("the SDP hit its time budget (test)"), 0.0, None, ())
    pointers = [e.pointer for e in err.value.errors]
    assert pointers == ["/end", "/limits/accel"], err.value
    assert "torque" in str(err.value)
    # the SOS rungs' own infeasibility stands where they found one
    why = pc.InfeasibleError("the SOS program is infeasible (test)")
    with pytest.raises(pc.InfeasibleError) as err:
        _last_rung._plan_stops(ctx, why, 0.0, None, ())
    assert err.value is why


def test_brake_position_closed_form_is_the_free_end_of_the_minimum_crackle_solve():
    # the brake's free end by the numerical KKT solve (solve_axes, end position NaN = free)
    # against the closed form p0 + Σ BRAKE_REACH[k]·T^(k+1)·start[k], 1e-4 to 1e4 s
    from planner_core.trajectory._unconstrained import brake_position, solve_axes

    rng = np.random.default_rng(3)
    Ts = np.geomspace(1e-4, 1e4, 17)
    for T in Ts:
        state, p0 = rng.normal(size=(4, 3)), rng.normal(size=3)
        d, _ = solve_axes(np.array([T]), np.vstack([p0, np.full(3, np.nan)]), state, np.zeros((4, 3)))
        scale = np.abs(p0) + np.abs(T ** np.arange(1, 5)[:, None] * state).sum(axis=0)
        assert np.all(np.abs(brake_position(state, p0, T) - d[1, 0]) <= 1e-12 * scale)
    batch = brake_position(state, p0, Ts)
    assert batch.shape == (len(Ts), 3)
    np.testing.assert_allclose(batch[-1], brake_position(state, p0, Ts[-1]), rtol=1e-14)
