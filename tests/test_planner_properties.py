"""Hypothesis property tests: random waypoint sets, random start states, free yaws, every mode."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import planner_core as pc

LIMITS = {"speed": 1.0, "yaw_rate": 3.0, "accel": 1.1, "yaw_accel": 5.4}


@st.composite
def requests(draw, max_waypoints=12):
    n = draw(st.integers(2, max_waypoints))
    wps = [{"x": 0.0, "y": 0.0, "yaw": 0.0}]
    x = y = yaw = 0.0
    for _ in range(n - 1):
        dx = draw(st.floats(-2.0, 2.0))
        dy = draw(st.floats(-2.0, 2.0))
        if abs(dx) + abs(dy) < 0.05:
            dx += 0.3
        x, y = x + dx, y + dy
        wp = {"x": round(x, 3), "y": round(y, 3)}
        if draw(st.booleans()):
            yaw = yaw + draw(st.floats(-3.0, 3.0))
            wp["yaw"] = round(yaw, 3)
        wps.append(wp)
    frac = draw(st.floats(0.0, 0.9))
    direction = draw(st.floats(-np.pi, np.pi))
    start = {
        "velocity": [
            frac * LIMITS["speed"] * np.cos(direction),
            frac * LIMITS["speed"] * np.sin(direction),
            draw(st.floats(-0.9, 0.9)) * LIMITS["yaw_rate"],
        ],
        "acceleration": [draw(st.floats(-0.5, 0.5)), draw(st.floats(-0.5, 0.5)), 0.0],
    }
    return {"waypoints": wps, "limits": LIMITS, "start": start}


def _check_plan(req: dict, res: pc.PlanResult, order: int = 4):
    r = pc.PlanRequest.from_dict(req)
    traj = res.trajectory
    assert np.all(np.diff(res.waypoint_times) > 0)
    # waypoints met at waypoint_times (free yaws skipped)
    pos = res.at_time(res.waypoint_times)
    want = r.positions()
    given_ = ~np.isnan(want)
    np.testing.assert_allclose(pos[given_], want[given_], atol=1e-6)
    # boundary derivatives
    sd, ed = r.start.derivatives(), r.end.derivatives()
    for k in range(1, order + 1):
        np.testing.assert_allclose(res.at_time(0.0, k), sd[k - 1], atol=1e-5 * (1 + np.abs(sd[k - 1]).max()) * 10**k / 10)
        np.testing.assert_allclose(res.at_time(res.duration, k), ed[k - 1], atol=1e-5 * 10**k / 10)
    # C^order continuity at every junction of every axis (scale-aware tolerance)
    for ax in traj.axes:
        assert ax.breaks[0] == 0.0 and ax.breaks[-1] == pytest.approx(res.duration, abs=1e-9)
        for i in range(1, ax.n_pieces):
            t = ax.breaks[i]
            for k in range(order + 1):
                c = ax.derivative_coeffs(k)
                left = np.polynomial.polynomial.polyval(t - ax.breaks[i - 1], c[i - 1])
                right = c[i, 0]
                scale = 1 + np.abs(c).max() * 1e-3
                assert left == pytest.approx(right, abs=1e-6 * scale), (i, k)
    s = res.sample(min(50.0, (pc.MAX_SAMPLES - 1) / res.duration))  # within the contract's sample cap
    assert np.all(np.isfinite(s.derivatives))


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
@given(req=requests(), mode=st.sampled_from(["monotone", "box", "sdsos", "dsos"]))
def test_constrained_plans_are_certified_and_meet_the_waypoints(req, mode):
    req = {**req, "options": {"velocity_constraint": mode}}
    # every mode plans: where a conservative cone (sdsos, dsos) or the monotone shape finds
    # no certificate, that axis is certified with box cones at the same durations, and says so
    res = pc.plan(req)
    for w in res.diagnostics.warnings:
        assert "certificate" not in w or "the box certificate (PSD Gram matrices) was used" in w
    d = res.diagnostics
    assert d.certified
    assert d.max_speed_ratio <= 1 + 1e-6 and d.max_yaw_rate_ratio <= 1 + 1e-6
    # the certificate holds independently of the planner's own bookkeeping
    t = np.linspace(0, res.duration, 4001)
    v = res.at_time(t, 1)
    assert np.abs(v[:, :2]).max() <= LIMITS["speed"] * (1 + 1e-6)
    assert np.abs(v[:, 2]).max() <= LIMITS["yaw_rate"] * (1 + 1e-6)
    _check_plan(req, res)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(req=requests())
def test_unconstrained_plans_meet_the_waypoints(req):
    req = {**req, "options": {"velocity_constraint": "none"}}
    res = pc.plan(req)
    _check_plan(req, res)
