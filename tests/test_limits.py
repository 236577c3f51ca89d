"""Limits that hold: the default mode certifies the acceleration limit and keeps the robot's
lean, torque and wheel-speed limits (and limits.base_speed), checked here independently of
the planner: the exact acceleration peak by numpy's polynomial roots of the jerk, the robot
limits on the full flat map at a grid 10× finer than the planner's check."""

from __future__ import annotations

import numpy as np
import pytest

import planner_core as pc
import robot_description
from planner_core.robot import CHECK_STEP_S, LEAN_MARGIN_RAD
from tests._scenarios import request, scenario

SHIPPED = sorted(p for p in robot_description.directory().rglob("*.params.json") if "test_models" not in p.parts)
IDS = [p.name.removesuffix(".params.json") for p in SHIPPED]
TOL = 1e-6


@pytest.fixture(scope="module", params=SHIPPED, ids=IDS)
def robot(request) -> pc.RobotModel:
    return pc.RobotModel.load(params_path=request.param)


def exact_peak_abs(poly: pc.PiecewisePolynomial, k: int) -> float:
    """max |d^k S / dt^k| over the whole axis: at the piece ends and the real roots of the
    next derivative inside each piece (numpy.roots, not the planner's root finder)."""
    ck, ck1 = poly.derivative_coeffs(k), poly.derivative_coeffs(k + 1)
    best = 0.0
    for i, T in enumerate(np.diff(poly.breaks)):
        c, dc = np.trim_zeros(ck[i], "b"), np.trim_zeros(ck1[i], "b")
        ts = [0.0, T]
        if len(dc) > 1:
            r = np.roots(dc[::-1])
            ts += [float(x.real) for x in r if abs(x.imag) < 1e-9 * max(1.0, abs(x)) and 0.0 <= x.real <= T]
        if len(c):
            best = max(best, float(np.max(np.abs(np.polyval(c[::-1], ts)))))
    return best


def fine_model_peaks(res: pc.PlanResult, model: pc.RobotModel):
    """Lean, |τ_i|, |ψ̇_i| and base speed on the full flat map at CHECK_STEP_S / 10."""
    step = CHECK_STEP_S / 10
    t = np.linspace(0.0, res.duration, int(np.ceil(res.duration / step)) + 1)
    return model.evaluate(res.trajectory.derivatives(t, 5), t_s=t)


def random_request(rng: np.random.Generator, n: int, model: pc.RobotModel) -> dict:
    scale = model.wheel_radius_m / 0.1  # the mini robot gets a smaller course
    wps = [{"x": 0.0, "y": 0.0, "yaw": 0.0}]
    x = y = yaw = 0.0
    for _ in range(n - 1):
        d, ang = rng.uniform(0.2, 2.0) * scale, rng.uniform(-np.pi, np.pi)
        x, y = x + d * np.cos(ang), y + d * np.sin(ang)
        wp = {"x": x, "y": y}
        if rng.random() < 0.5:
            yaw += rng.uniform(-2.0, 2.0)
            wp["yaw"] = yaw
        wps.append(wp)
    limits = {
        "speed": float(rng.uniform(0.5, 2.0)),
        "yaw_rate": float(rng.uniform(1.0, 0.7 * model.max_yaw_rate_rad_s)),
        "accel": float(rng.uniform(0.5, 4.0)),
        "yaw_accel": float(rng.uniform(2.0, 20.0)),
    }
    if rng.random() < 0.3:
        limits["base_speed"] = float(limits["speed"] * rng.uniform(0.9, 1.4))
    return {"waypoints": wps, "limits": limits}


@pytest.mark.parametrize("seed", range(6))
def test_default_mode_keeps_every_limit(robot, seed):
    """Random waypoints and limits on both shipped robots: the exact peak |S̈| is within
    accel / yaw_accel, and lean, every motor's torque, every wheel's speed and the base
    speed are within their limits on a grid 10× finer than the planner's check."""
    rng = np.random.default_rng(1000 + seed)
    req = random_request(rng, int(rng.integers(2, 7)), robot)
    res = pc.plan(req, model=robot)
    lim = req["limits"]
    axes = res.trajectory.axes
    assert exact_peak_abs(axes[0], 2) <= lim["accel"] * (1 + TOL)
    assert exact_peak_abs(axes[1], 2) <= lim["accel"] * (1 + TOL)
    assert exact_peak_abs(axes[2], 2) <= lim["yaw_accel"] * (1 + TOL)
    assert exact_peak_abs(axes[0], 1) <= lim["speed"] * (1 + TOL)
    ms = fine_model_peaks(res, robot)
    assert np.max(np.abs(ms.lean_rad)) <= robot.lean_limit_fell_rad - LEAN_MARGIN_RAD
    assert np.all(np.max(np.abs(ms.torque_Nm), axis=0) <= robot.torque_limit_Nm)
    wheel_limit = robot.wheel_speed_limit_rad_s
    assert np.all(np.max(np.abs(ms.wheel_rate_rad_s), axis=0) <= wheel_limit)
    if "base_speed" in lim:
        assert np.max(np.hypot(ms.vx_m_s, ms.vy_m_s)) <= lim["base_speed"]
    segs = res.diagnostics.segments
    assert len(segs) == len(req["waypoints"]) - 1
    assert all(s.binding and 0.0 <= s.ratio <= 1.0 + TOL for s in segs)


def test_fig4_request_in_the_default_mode_stays_upright():
    """The paper's fig. 4 request (accel 2.0): in the default mode within 0.5 rad of lean and
    12 N m; in allocation mode it still leans 0.513 rad and says so."""
    model = pc.default_model()
    res = pc.plan(request("fig4_three_waypoints"))
    ms = fine_model_peaks(res, model)
    assert np.max(np.abs(ms.lean_rad)) <= 0.5
    assert np.max(np.abs(ms.torque_Nm)) <= 12.0
    assert exact_peak_abs(res.trajectory.axes[0], 2) <= 2.0 * (1 + TOL)
    body = res.to_json(include_samples=True)
    assert body["diagnostics"]["robot_limits_ok"] is True
    paper = pc.plan({**request("fig4_three_waypoints"), "options": {"accel_limit": "allocation"}})
    out = paper.to_json(include_samples=True)["diagnostics"]
    assert out["max_lean"] > 0.5
    assert any("fall limit" in w for w in out["warnings"])
    assert out["robot_limits_ok"] is False


@pytest.mark.parametrize("name", ["narrow_gap", "two_turns", "square_twice"])
def test_paper_durations_in_allocation_mode(name):
    """The paper's durations (2.9 / 3.2 / 10 s, within 5 %) are the allocation mode's."""
    sc = scenario(name)
    res = pc.plan({**sc["request"], "options": {"accel_limit": "allocation"}})
    assert res.duration == pytest.approx(sc["paper"]["duration_s"], rel=0.05)


def test_default_mode_is_the_certified_acceleration():
    assert pc.PlanOptions().accel_limit == pc.AccelLimit.GUARANTEED
    res = pc.plan(request("narrow_gap"))
    assert res.diagnostics.peak_accel[0] <= 1.1 * (1 + TOL)
    assert res.diagnostics.peak_accel[2] <= 5.4 * (1 + TOL)


def test_a_start_state_leaning_past_the_limit_is_refused_by_name():
    req = {**request("narrow_gap"),
           "start": {"state": {"x": 0.0, "y": 0.0, "yaw": 0.0, "lean": 0.48}}}
    with pytest.raises(pc.InfeasibleError) as exc:
        pc.plan(req)
    assert any(e.pointer.startswith("/start/state/lean") for e in exc.value.errors), exc.value.errors


def test_a_base_speed_below_the_start_speed_is_refused_by_name():
    req = {**request("narrow_gap"), "start": {"velocity": [0.8, 0.0, 0.0]}}
    req["limits"] = {**req["limits"], "base_speed": 0.5}
    with pytest.raises(pc.InfeasibleError) as exc:
        pc.plan(req)
    assert any(e.pointer.startswith("/limits/base_speed") for e in exc.value.errors), exc.value.errors


def test_a_base_speed_limit_lengthens_the_plan_and_holds():
    """limits.base_speed below what the plan needs (the base swings ahead of S while the
    body leans): the plan grows and the base speed holds on the fine grid."""
    req = {**request("narrow_gap")}
    free = pc.plan(req)
    req["limits"] = {**req["limits"], "base_speed": 0.8}
    res = pc.plan(req)
    ms = fine_model_peaks(res, pc.default_model())
    assert np.max(np.hypot(ms.vx_m_s, ms.vy_m_s)) <= 0.8
    assert res.duration > free.duration
    assert any(s.binding == "base_speed" for s in res.diagnostics.segments)


@pytest.mark.parametrize("options", [{"velocity_constraint": "none"}, {"accel_limit": "allocation"}])
def test_a_robot_limit_the_mode_does_not_hold_is_warned(options):
    # a client that sends limits.base_speed or limits.lean reads them as held; these modes
    # only report the robot's limits, so the answer says so (it was silent)
    req = {"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 1, "y": 0, "yaw": 0}],
           "limits": {"speed": 1.0, "yaw_rate": 6.0, "accel": 1.1, "yaw_accel": 5.4, "base_speed": 0.3, "lean": 0.2},
           "options": options}
    res = pc.plan(req)
    warned = [w for w in res.diagnostics.warnings if "not held" in w]
    assert len(warned) == 1 and "limits.lean and limits.base_speed" in warned[0], res.diagnostics.warnings
    t = np.linspace(0.0, res.duration, 2001)
    base = np.hypot(*res.trajectory.derivatives(t, 5)[1, :, :2].T)  # flat speed: the base's but for the lean's share
    assert base.max() > 0.3  # and indeed not held
    held = pc.plan({**req, "options": {}})
    assert not any("not held" in w for w in held.diagnostics.warnings)
