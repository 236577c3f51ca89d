"""The last rung's plan that stops at every waypoint, and the robot check's deadline.

References are independent of the planner: segment peaks from numpy polynomials on a dense
grid plus their critical points, and the smoothstep's peaks from its derivative's roots.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

import planner_core as pc
from planner_core._errors import DeadlineError, SolverError
from planner_core._settings import DEFAULT_SETTINGS
from planner_core.pipeline import _last_rung
from planner_core.pipeline._context import PlanContext
from planner_core.robot import RobotLimits, default_model
from planner_core.robot._limits import check_trajectory
from planner_core.trajectory import Trajectory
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
