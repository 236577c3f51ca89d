"""Beyond the paper: isotropic speed, guaranteed acceleration, DSOS/SDSOS, replanning, yaw margin."""

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import planner_core as pc
from tests._scenarios import request

LIMITS = {"speed": 1.0, "yaw_rate": 3.0, "accel": 1.1, "yaw_accel": 5.4}


@st.composite
def planar_requests(draw, max_waypoints=6):
    n = draw(st.integers(2, max_waypoints))
    wps = [{"x": 0.0, "y": 0.0, "yaw": 0.0}]
    x = y = 0.0
    for _ in range(n - 1):
        d = draw(st.floats(0.3, 2.0))
        ang = draw(st.floats(-np.pi, np.pi))
        x, y = x + d * np.cos(ang), y + d * np.sin(ang)
        wps.append({"x": round(x, 3), "y": round(y, 3)})
    return {"waypoints": wps, "limits": LIMITS}


def _dense(res, k, n=20001):
    t = np.linspace(0, res.duration, n)
    return res.at_time(t, k)


def test_diagonal_move_exceeds_speed_per_axis_but_not_isotropic():
    req = {"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 2, "y": 2, "yaw": 0}], "limits": LIMITS}
    per_axis = pc.plan({**req, "options": {"velocity_constraint": "box"}})
    iso = pc.plan({**req, "options": {"velocity_constraint": "box", "speed_limit": "isotropic"}})
    v_pa, v_iso = _dense(per_axis, 1), _dense(iso, 1)
    # per axis, a diagonal move reaches ~√2 × speed; isotropic keeps the norm within it
    assert np.hypot(v_pa[:, 0], v_pa[:, 1]).max() > 1.35
    assert np.hypot(v_iso[:, 0], v_iso[:, 1]).max() <= 1.0 + 1e-6
    assert iso.diagnostics.max_speed_norm <= 1.0 + 1e-6
    assert iso.diagnostics.certified
    assert iso.duration > per_axis.duration


@settings(max_examples=8, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(req=planar_requests(), k=st.sampled_from([4, 8, 16]))
def test_isotropic_limit_holds_exactly(req, k):
    res = pc.plan({**req, "options": {"velocity_constraint": "box", "speed_limit": "isotropic", "isotropic_directions": k}})
    assert res.diagnostics.certified
    v = _dense(res, 1)
    norm = np.hypot(v[:, 0], v[:, 1])
    assert norm.max() <= 1.0 + 1e-6
    # the exact peak (root finding on ‖v‖²) bounds every sample and is attained
    assert res.diagnostics.max_speed_norm >= norm.max() - 1e-9
    assert res.diagnostics.max_speed_norm == pytest.approx(norm.max(), rel=1e-4)


@settings(max_examples=6, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(req=planar_requests(max_waypoints=5))
def test_guaranteed_acceleration_holds_exactly(req):
    free = pc.plan({**req, "options": {"velocity_constraint": "box"}})
    res = pc.plan({**req, "options": {"velocity_constraint": "box", "accel_limit": "guaranteed"}})
    a = _dense(res, 2)
    assert np.abs(a[:, :2]).max() <= LIMITS["accel"] * (1 + 1e-6)
    assert np.abs(a[:, 2]).max() <= LIMITS["yaw_accel"] * (1 + 1e-6)
    assert max(res.diagnostics.peak_accel[:2]) <= LIMITS["accel"] * (1 + 1e-6)
    # the paper's mode exceeds accel (it is only an allocation knob) and is faster
    assert max(free.diagnostics.peak_accel[:2]) > LIMITS["accel"]
    assert res.duration >= free.duration
    assert res.diagnostics.certified


def test_guaranteed_acceleration_grows_only_the_offending_segments(monkeypatch):
    """From the paper's allocation (κ = 1, which no smooth plan can keep), the growth rounds
    lengthen the segments whose acceleration is too high, and only those."""
    import planner_core._plan as plan_mod

    req = {**request("square_twice"), "options": {"velocity_constraint": "box", "accel_limit": "guaranteed"}}
    paper = pc.plan({**req, "options": {"velocity_constraint": "box"}})
    monkeypatch.setattr(plan_mod, "ACCEL_START_SCALE", 1.0)
    res = pc.plan(req)
    d = res.diagnostics
    assert d.certified and d.accel_growth_rounds >= 1
    a = _dense(res, 2)
    lim = res.request.limits
    assert np.abs(a[:, :2]).max() <= lim.accel * (1 + 1e-6) and np.abs(a[:, 2]).max() <= lim.yaw_accel * (1 + 1e-6)
    grown = np.diff(res.waypoint_times) / (np.diff(paper.waypoint_times) / paper.diagnostics.time_stretch)
    print(f"\ngrowth per segment {np.round(grown, 3)} in {d.accel_growth_rounds} rounds")
    assert np.all(grown >= 1.0 - 1e-3)
    assert grown.max() > 1.2 and grown.max() / grown.min() > 1.05  # per segment, not one global factor


def test_guaranteed_acceleration_bounds_the_lean():
    req = {**request("narrow_gap"), "options": {"velocity_constraint": "box", "accel_limit": "guaranteed"}}
    res = pc.plan(req)
    out = res.to_json()
    m = pc.default_model().constants
    lim = res.request.limits
    # θ = (A n·S̈ + A_w φ̇ n⊥·Ṡ) / (D − E φ̇²), with |n·S̈| ≤ √2·accel, |n⊥·Ṡ| ≤ √2·speed
    omega = res.diagnostics.max_yaw_rate_ratio * lim.yaw_rate
    bound = (m.a_kg_m * np.sqrt(2) * lim.accel + m.a_wheel_kg_m * omega * np.sqrt(2) * lim.speed) / (
        m.d_Nm_per_rad - m.e_kg_m2 * omega**2
    )
    assert max(abs(v) for v in out["samples"]["state"]["lean"]) <= bound
    assert out["diagnostics"]["max_lean"] <= bound


@pytest.mark.parametrize("mode", ["sdsos", "dsos"])
def test_conservative_modes_are_certified_and_never_cheaper(mode):
    req = request("narrow_gap")
    box = pc.plan({**req, "options": {"velocity_constraint": "box"}})
    res = pc.plan({**req, "options": {"velocity_constraint": mode}})
    assert res.diagnostics.certified
    v = _dense(res, 1)
    assert np.abs(v[:, 0]).max() <= 1 + 1e-6
    assert res.duration == pytest.approx(box.duration, rel=1e-9)  # same allocation

    def crackle(r):
        t = np.linspace(0, r.duration, 20001)
        return float(np.sum(r.at_time(t, 5) ** 2) * (t[1] - t[0]))

    # DD ⊂ SDD ⊂ PSD: a smaller certificate cone can only cost more crackle
    assert crackle(res) >= crackle(box) * (1 - 1e-3)


def test_replanning_from_the_plans_own_state_reproduces_the_remainder():
    req = {**request("square_twice"), "options": {"velocity_constraint": "box"}}
    first = pc.plan(req)
    t_re = 1.0
    k = int(np.searchsorted(first.waypoint_times, t_re))  # next waypoint after t_re
    pos = first.at_time(t_re)
    start = {name: first.at_time(t_re, i + 1).tolist() for i, name in enumerate(["velocity", "acceleration", "jerk", "snap"])}
    wps = [{"x": float(pos[0]), "y": float(pos[1]), "yaw": float(pos[2])}, *req["waypoints"][k:]]
    remaining = np.diff(np.concatenate([[t_re], first.waypoint_times[k:]])).tolist()
    second = pc.plan(
        {"waypoints": wps, "limits": req["limits"], "start": start,
         "options": {"velocity_constraint": "box", "durations": remaining}}
    )
    free = pc.plan({"waypoints": wps, "limits": req["limits"], "start": start, "options": {"velocity_constraint": "box"}})
    assert second.diagnostics.certified and free.diagnostics.certified
    assert free.duration + t_re == pytest.approx(first.duration, rel=0.05)
    # it starts exactly where and how the robot is moving
    for d in range(1, 5):
        np.testing.assert_allclose(second.at_time(0.0, d), first.at_time(t_re, d), atol=1e-6 * 10**d)
    # with the remaining segment times kept, it finishes the same route on the same path
    assert second.duration + t_re == pytest.approx(first.duration, rel=1e-9)
    # the path: every replanned point lies near the original remainder (and vice versa)
    a_pts = first.at_time(np.linspace(t_re, first.duration, 4000))[:, :2]
    b_pts = second.at_time(np.linspace(0, second.duration, 4000))[:, :2]
    d_ab = np.sqrt(((b_pts[:, None, :] - a_pts[None, ::4, :]) ** 2).sum(-1)).min(axis=1)
    d_ba = np.sqrt(((a_pts[:, None, :] - b_pts[None, ::4, :]) ** 2).sum(-1)).min(axis=1)
    dev = max(d_ab.max(), d_ba.max())
    print(f"\nreplan at {t_re} s: duration {second.duration + t_re:.3f} vs {first.duration:.3f} s, path deviation {dev:.3f} m")
    assert dev < 0.08  # the fresh piece split of the first segment differs from the original


def test_warm_start_reuses_the_allocation():
    req = request("square_twice")
    first = pc.plan(req)
    nudged = {**req, "waypoints": [dict(w) for w in req["waypoints"]]}
    nudged["waypoints"][3]["x"] += 0.01
    cold = pc.plan(nudged)
    warm = pc.plan(nudged, warm_start=first)
    # the same local optimum, to the allocation's IPOPT tolerance (1e-5)
    assert warm.duration == pytest.approx(cold.duration, rel=2e-5)
    assert warm.diagnostics.allocation_iterations <= cold.diagnostics.allocation_iterations


def test_yaw_rate_margin_and_refusal_near_the_singularity():
    model = pc.default_model()
    cap = model.max_yaw_rate_rad_s
    sing = model.constants.singularity_yaw_rate_rad_s
    assert 0.5 * sing < cap < sing
    req = request("two_turns")
    res = pc.plan(req)
    peak = res.diagnostics.max_yaw_rate_ratio * req["limits"]["yaw_rate"]
    assert res.diagnostics.yaw_rate_margin == pytest.approx(1 - peak / sing, rel=1e-9)
    with pytest.raises(pc.RequestError) as err:
        pc.plan({**req, "limits": {**req["limits"], "yaw_rate": cap * 1.01}})
    assert err.value.errors[0].pointer == "/limits/yaw_rate"


def test_replanning_from_a_measured_robot_state():
    first = pc.plan(request("narrow_gap"))
    t = np.array([0.9])
    ms = pc.default_model().evaluate(first.trajectory.derivatives(t, 5))
    state = {
        "x": float(ms.x_m[0]), "y": float(ms.y_m[0]), "yaw": float(ms.yaw_rad[0]), "lean": float(ms.lean_rad[0]),
        "vx": float(ms.vx_m_s[0]), "vy": float(ms.vy_m_s[0]),
        "yaw_rate": float(ms.yaw_rate_rad_s[0]), "lean_rate": float(ms.lean_rate_rad_s[0]),
    }
    req = {"waypoints": [{"x": 0, "y": 0, "yaw": 0}, *request("narrow_gap")["waypoints"][2:]],
           "limits": request("narrow_gap")["limits"], "start": {"state": state}}
    res = pc.plan(req)
    assert res.diagnostics.certified
    # the new plan starts at the flat output and velocity the robot is at (the flat map's inverse)
    np.testing.assert_allclose(res.at_time(0.0), first.at_time(0.9), atol=1e-9)
    np.testing.assert_allclose(res.at_time(0.0, 1), first.at_time(0.9, 1), atol=1e-9)
    # along the lean direction the acceleration agrees too (the lean fixes it) …
    phi = state["yaw"]
    n = np.array([np.cos(phi), np.sin(phi)])
    assert res.at_time(0.0, 2)[:2] @ n == pytest.approx(first.at_time(0.9, 2)[:2] @ n, abs=1e-6)
    # … so the new plan starts at the measured lean and lean rate (through the forward map)
    st0 = res.to_json()["samples"]["state"]
    assert st0["lean"][0] == pytest.approx(state["lean"], abs=1e-6)
    assert st0["lean_rate"][0] == pytest.approx(state["lean_rate"], abs=1e-6)


def test_start_state_cannot_be_mixed_with_derivatives():
    req = {"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 1, "y": 0}],
           "start": {"state": {"x": 0, "y": 0, "yaw": 0, "lean": 0}, "velocity": [0, 0, 0]}}
    with pytest.raises(pc.RequestError) as err:
        pc.plan(req)
    assert err.value.errors[0].pointer == "/start/velocity"


def test_base_speed_is_reported_from_the_states():
    out = pc.plan(request("narrow_gap")).to_json()
    st = out["samples"]["state"]
    expected = max(np.hypot(st["vx"], st["vy"]))
    assert out["diagnostics"]["max_base_speed"] == pytest.approx(expected, rel=1e-12)
    # the base moves with the flat output plus λ·d(θ n)/dt: it exceeds the flat speed limit
    # when the lean changes quickly, which is why the diagnostic exists
    assert out["diagnostics"]["max_base_speed"] > 0.5


def test_previous_in_the_request_warm_starts_and_is_validated():
    req = request("square_twice")
    first = pc.plan(req)
    doc = json.loads(json.dumps(first.to_json(include_samples=False)))
    ws = pc.WarmStart.from_json(doc["warm_start"])
    assert ws.n_segments == len(req["waypoints"]) - 1
    assert ws.pieces_per_axis == first.diagnostics.pieces_per_axis
    nudged = {**req, "waypoints": [dict(w) for w in req["waypoints"]]}
    nudged["waypoints"][3]["x"] += 0.01
    cold = pc.plan(nudged)
    warm = pc.plan({**nudged, "previous": doc})  # the whole previous response
    assert warm.diagnostics.certified and not warm.diagnostics.warnings
    assert warm.duration == pytest.approx(cold.duration, rel=2e-5)
    # the warm start seeds the same allocation optimum in fewer IPOPT iterations
    assert warm.diagnostics.allocation_iterations < cold.diagnostics.allocation_iterations
    # a warm start from another problem size is a hint that does not fit: ignored, said so
    other = pc.plan({**nudged, "waypoints": nudged["waypoints"][:4], "previous": doc["warm_start"]})
    assert any(w.startswith("previous: not used (it has") for w in other.diagnostics.warnings)
    # malformed warm starts name the field
    bad = json.loads(json.dumps(doc["warm_start"]))
    bad["certified_sides"][1] = [[0, 2]]
    bad["allocation"]["lam_g"] = [float("nan")]
    with pytest.raises(pc.RequestError) as exc:
        pc.PlanRequest.from_dict({**nudged, "previous": bad})
    pointers = {e.pointer for e in exc.value.errors}
    assert pointers == {"/previous/certified_sides/1", "/previous/allocation/lam_g"}, pointers
