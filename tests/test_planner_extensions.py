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
    free = pc.plan({**req, "options": {"velocity_constraint": "box", "accel_limit": "allocation"}})
    res = pc.plan({**req, "options": {"velocity_constraint": "box", "accel_limit": "guaranteed"}})
    a = _dense(res, 2)
    assert np.abs(a[:, :2]).max() <= LIMITS["accel"] * (1 + 1e-6)
    assert np.abs(a[:, 2]).max() <= LIMITS["yaw_accel"] * (1 + 1e-6)
    assert max(res.diagnostics.peak_accel[:2]) <= LIMITS["accel"] * (1 + 1e-6)
    # the paper's mode exceeds accel (it is only an allocation knob) and is faster
    assert max(free.diagnostics.peak_accel[:2]) > LIMITS["accel"]
    assert res.duration >= free.duration
    assert res.diagnostics.certified


def _full_model_lean_bound(model, accel_n, speed_perp, yaw_rate, n=20001):
    """A bound on |θp| along any lean that solves the full internal equation
    r = wᵀ(M_ζ(θp) ζ̈_b + h_ζ(θp, ζ̇_b)) = 0 (the full flat map's) while |n·S̈| ≤ accel_n,
    |n⊥·Ṡ| ≤ speed_perp and |φ̇| ≤ yaw_rate, away from its two ends.

    With p = S − λθp n the equation reads A(θ) n·S̈ + A_w(θ) φ̇ n⊥·Ṡ + J(θ) θ̈p − P(θ, φ̇, θ̇p) = 0,
    where J(θ) = wᵀM_ζ(θ)·[−λ, 0, 0, 1] = (1 − cos θ) m l (λ − r) ≥ 0 and P(θ, φ̇, 0) = D sin θ
    + O(φ̇²) is the quasi-static restoring torque. At an interior peak of |θp|, θ̇p = 0 and θ̈p
    has the opposite sign of θp (the maximum principle), so sign(θ)·P(θ, φ̇, 0) ≤ A(θ)·accel_n
    + |A_w(θ) φ̇|·speed_perp there. Return the largest |θ| < π/2 where that can hold (inf if
    up to π/2), on a grid, rounded up by one grid step."""
    dyn, lam = model.dynamics, model.lambda_m
    th = np.linspace(-np.pi / 2, np.pi / 2, 2 * n + 1)[1:-1]
    k = th.size

    def r(s_n, beta, om, v_xb=0.0):  # the internal residual at θ̇p = θ̈p = 0 (n⊥·S̈ = φ̈ = 0)
        zd = np.stack([np.full(k, v_xb), beta - lam * th * om, np.full(k, om), np.zeros(k)], axis=1)
        zdd = np.stack([np.full(k, s_n + om * beta), np.zeros(k), np.zeros(k), np.zeros(k)], axis=1)
        return dyn.internal_jacobian(th, zd, zdd)

    base, _, _, dr_dzdd = r(0.0, 0.0, 0.0)
    # the structure the statement uses: no v̇_yb, φ̈ or v_xb in r, J ≥ 0, P linear in φ̇²
    assert np.abs(dr_dzdd[:, 1:3]).max() < 1e-12 and np.abs(r(0.0, 0.0, 0.0, v_xb=1.0)[0] - base).max() < 1e-12
    assert np.all(dr_dzdd @ np.array([-lam, 0.0, 0.0, 1.0]) >= -1e-12)
    spin = r(0.0, 0.0, yaw_rate)[0]
    assert np.abs(r(0.0, 0.0, 0.5 * yaw_rate)[0] - (0.75 * base + 0.25 * spin)).max() < 1e-9
    restoring = np.minimum(-np.sign(th) * base, -np.sign(th) * spin)  # worst φ̇² in [0, ω²]
    drive = (np.abs(r(1.0, 0.0, 0.0)[0] - base) * accel_n
             + np.abs(r(0.0, 1.0, yaw_rate)[0] - spin) * speed_perp)
    possible = np.abs(th)[restoring <= drive]
    step = th[1] - th[0]
    return np.inf if possible.max() >= np.pi / 2 - 2 * step else float(possible.max() + step)


def test_guaranteed_acceleration_bounds_the_lean():
    req = {**request("narrow_gap"), "options": {"velocity_constraint": "box", "accel_limit": "guaranteed"}}
    res = pc.plan(req)
    out = res.to_json()
    model = pc.default_model()
    m = model.constants
    lim = res.request.limits
    # |n·S̈| ≤ √2·accel, |n⊥·Ṡ| ≤ √2·speed (per axis), |φ̇| ≤ its exact peak
    omega = res.diagnostics.max_yaw_rate_ratio * lim.yaw_rate
    a_n, v_perp = np.sqrt(2) * lim.accel, np.sqrt(2) * lim.speed

    def first_order(a, v, om):  # θp,0 = (A n·S̈ + A_w φ̇ n⊥·Ṡ) / (D − E φ̇²)
        return (m.a_kg_m * a + m.a_wheel_kg_m * om * v) / (m.d_Nm_per_rad - m.e_kg_m2 * om**2)

    bound = _full_model_lean_bound(model, a_n, v_perp, omega)
    lean = np.abs(out["samples"]["state"]["lean"])
    print(f"\nmax lean {lean.max():.4f} rad; bound {bound:.4f} (first order {first_order(a_n, v_perp, omega):.4f})"
          f" at {omega:.2f} rad/s")
    # the plan starts and ends at rest (zero lean), so the peak is inside; the samples carry the
    # three-point differences' O(h²) error (5e-6 rad at 100 Hz on the narrow gap)
    assert out["diagnostics"]["lean_map"] == "full"
    assert max(lean[0], lean[-1]) < 1e-9
    assert lean.max() <= bound + 1e-4
    assert out["diagnostics"]["max_lean"] <= bound + 1e-4
    # The first-order bound is only first order: the full model's is close to it at low yaw
    # rates (gravity goes as sin θ, the drive as A(θ) ∝ 3.54 + 12.34 cos θ), but the
    # centrifugal terms soften it at high ones, and at 6 rad/s it reaches past the fall limit.
    full0, first0 = _full_model_lean_bound(model, a_n, v_perp, 0.0), first_order(a_n, v_perp, 0.0)
    assert full0 < first0 and first0 - full0 < 0.01 * first0
    assert _full_model_lean_bound(model, a_n, v_perp, 4.5) > first_order(a_n, v_perp, 4.5)
    assert _full_model_lean_bound(model, a_n, v_perp, 6.0) > model.lean_limit_fell_rad > first_order(a_n, v_perp, 6.0)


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


def test_dsos_falls_back_to_box_cones_per_axis():
    """A diagonally dominant Gram matrix can miss the thin feasible set a limit that is
    active in the optimum leaves (here a guaranteed acceleration limit, from a moving start;
    a seeded request of tests/bench/stress_planner.py). The axis it fails on is certified
    with PSD cones at the same durations instead, the response says which, and every limit
    still holds exactly."""
    req = {"waypoints": [{"x": 0.0, "y": 0.0, "yaw": 0.0}, {"x": -1.195, "y": -1.463}],
           "limits": LIMITS,
           "start": {"velocity": [-0.017152688838844306, 0.00610231829540138, -1.9705255424499661],
                     "acceleration": [0.100110285529601, -0.08099295198853185, 0.0]}}
    box = pc.plan({**req, "options": {"velocity_constraint": "box", "accel_limit": "guaranteed"}})
    res = pc.plan({**req, "options": {"velocity_constraint": "dsos", "accel_limit": "guaranteed"}})
    fell_back = [w.split(":")[0] for w in res.diagnostics.warnings if "dsos cone admitted no certificate" in w]
    print(f"\ndsos + guaranteed: box cones on {fell_back}; duration {res.duration:.3f} s (box {box.duration:.3f} s)")
    assert fell_back and set(fell_back) <= {"S1", "S2", "S3"}
    assert res.diagnostics.certified
    a, v = _dense(res, 2), _dense(res, 1)
    assert np.abs(a[:, :2]).max() <= LIMITS["accel"] * (1 + 1e-6)
    assert np.abs(a[:, 2]).max() <= LIMITS["yaw_accel"] * (1 + 1e-6)
    assert np.abs(v[:, :2]).max() <= LIMITS["speed"] * (1 + 1e-6)
    # the fallback keeps the durations: the plan is as long as box's
    assert res.duration == pytest.approx(box.duration, rel=1e-9)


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
    first = pc.plan({**request("narrow_gap"), "options": {"accel_limit": "allocation"}})
    t = np.array([0.9])
    ms = pc.default_model().evaluate(first.trajectory.derivatives(t, 5))
    state = {
        "x": float(ms.x_m[0]), "y": float(ms.y_m[0]), "yaw": float(ms.yaw_rad[0]), "lean": float(ms.lean_rad[0]),
        "vx": float(ms.vx_m_s[0]), "vy": float(ms.vy_m_s[0]),
        "yaw_rate": float(ms.yaw_rate_rad_s[0]), "lean_rate": float(ms.lean_rate_rad_s[0]),
    }
    req = {"waypoints": [{"x": 0, "y": 0, "yaw": 0}, *request("narrow_gap")["waypoints"][2:]],
           "limits": request("narrow_gap")["limits"], "start": {"state": state},
           "options": {"accel_limit": "allocation"}}
    res = pc.plan(req)
    assert res.diagnostics.certified
    # the new plan starts at the flat output and velocity the robot is at (the flat map's inverse)
    np.testing.assert_allclose(res.at_time(0.0), first.at_time(0.9), atol=1e-9)
    np.testing.assert_allclose(res.at_time(0.0, 1), first.at_time(0.9, 1), atol=1e-9)
    # Along the lean direction the lean fixes the acceleration, through the full internal
    # equation r = wᵀ(M_ζ ζ̈_b + h_ζ) = 0 at the measured lean and rates (as the response's
    # full flat map poses its first sample). r is affine in n·S̈ (slope A(θ) = wᵀM_ζ(θ)·e_x),
    # so n·S̈ moves from the first plan's by −(r_first + J(θ)·Δθ̈p) / A(θ): r_first is the
    # first-order map's residual at that state, J(θ) = wᵀM_ζ(θ)·[−λ, 0, 0, 1] the θ̈p
    # coefficient and Δθ̈p the change of the first-order θ̈p (the replan starts with zero snap).
    model = pc.default_model()
    phi = state["yaw"]
    n = np.array([np.cos(phi), np.sin(phi)])
    w_m = model.dynamics.internal_row @ model.dynamics.mass_matrix(np.array([state["lean"]]))[0]
    new_first = model.evaluate(res.trajectory.derivatives(np.array([0.0]), 5))
    d_accel = float(new_first.lean_accel_rad_s2[0] - ms.lean_accel_rad_s2[0])
    lam_u = np.array([-model.lambda_m, 0.0, 0.0, 1.0])
    moved = -(float(ms.residual_Nm[0]) + (w_m @ lam_u) * d_accel) / w_m[0]
    a_new, a_old = res.at_time(0.0, 2)[:2] @ n, first.at_time(0.9, 2)[:2] @ n
    # (the affine slope also holds θ̈p,0's own dependence on n·S̈, A_w φ̇²/(D − E φ̇²)·J/A ≈ 1e-6)
    assert a_new - a_old == pytest.approx(moved, rel=1e-5, abs=1e-12)
    # … so the new plan starts exactly at the measured pose and lean (through the forward map)
    st0 = res.to_json()["samples"]["state"]
    for name in ("x", "y", "yaw", "lean"):
        assert st0[name][0] == pytest.approx(state[name], abs=1e-9), name
    # The lean rate cannot be exact: the full map's first-sample rate is θ̇p,0 (the measured
    # rate, by the inverse) plus the one-sided difference of its correction δ = θp − θp,0
    # over the first three samples, which depends on how the plan goes on (half of it, here,
    # on the crackle the optimiser picks at t = 0), not on the state. The correction balances
    # the first-order residual r₀ (δ ≈ r₀ / (D − E φ̇²)), so the gap is δ̇ ≈ ṙ₀ / (D − E φ̇²);
    # 10 % covers the differences' O(h²) and the linearisation in δ.
    c = model.constants
    eps = 1e-5
    r0 = model.evaluate(res.trajectory.derivatives(np.array([0.0, eps, 2 * eps]), 5)).residual_Nm
    r0_rate = (-3 * r0[0] + 4 * r0[1] - r0[2]) / (2 * eps)
    gap = r0_rate / (c.d_Nm_per_rad - c.e_kg_m2 * state["yaw_rate"] ** 2)
    print(f"\nlean-rate gap {st0['lean_rate'][0] - state['lean_rate']:.3e} rad/s, predicted {gap:.3e}")
    assert st0["lean_rate"][0] - state["lean_rate"] == pytest.approx(gap, rel=0.1, abs=1e-9)


def test_start_state_cannot_be_mixed_with_derivatives():
    req = {"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 1, "y": 0}],
           "start": {"state": {"x": 0, "y": 0, "yaw": 0, "lean": 0}, "velocity": [0, 0, 0]}}
    with pytest.raises(pc.RequestError) as err:
        pc.plan(req)
    assert err.value.errors[0].pointer == "/start/velocity"


def test_response_states_and_torques_are_the_full_flat_maps():
    """The response's samples come from the full flat map (the lean solves the full model's
    internal equation along the sample times), so the torques drive the modelled robot along
    the plan; if the lean solve fails, they are the first-order map's, and say so."""
    res = pc.plan({**request("narrow_gap"), "options": {"accel_limit": "allocation"}})
    out = res.to_json()
    d, st = out["diagnostics"], out["samples"]["state"]
    model = pc.default_model()
    s = res.sample()
    full = model.evaluate(s.derivatives[:5], t_s=s.t)
    first = model.evaluate(s.derivatives[:5])
    assert full.lean_map == "full"
    np.testing.assert_array_equal(st["lean"], full.lean_rad)
    np.testing.assert_array_equal(out["samples"]["torque"], full.torque_Nm)
    assert d["lean_map"] == "full" and d["flatness_residual"] < 1e-12
    assert d["max_lean"] == max(abs(v) for v in st["lean"])
    assert d["max_torque"] == np.abs(out["samples"]["torque"]).max()
    assert d["max_lean_correction"] == pytest.approx(np.abs(full.lean_rad - first.lean_rad).max(), rel=1e-12)
    assert 0.01 < d["max_lean_correction"] < 0.05  # 1.4° on the narrow gap
    assert first.summary().flatness_residual > 0.05  # what the first-order map left
    # Newton gives up: the first-order map, flagged
    out = res.to_json(pc.evaluate(res, lean_newton_max_iterations=0))
    assert out["diagnostics"]["lean_map"] == "first_order" and out["diagnostics"]["max_lean_correction"] is None
    np.testing.assert_array_equal(out["samples"]["state"]["lean"], first.lean_rad)
    assert out["diagnostics"]["flatness_residual"] == first.summary().flatness_residual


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
    assert pointers == {"/previous/certified_sides/1/0/1", "/previous/allocation/lam_g/0"}, pointers


def test_replanning_where_the_trapezoid_cannot_keep_the_accel_knob():
    """At 1.2 s of the narrow gap the robot yaws at 0.68 rad/s 6 cm before a waypoint whose
    yaw it must meet: no trapezoid with accel/yaw_accel as given fits, though the smooth plan
    does it. The allocation retries with a bolder knob, says so, and the plan is certified."""
    req = {**request("narrow_gap"), "options": {"accel_limit": "allocation"}}
    first = pc.plan(req)
    t = 1.2
    d = [first.at_time(t, k) for k in range(5)]
    rest = [w for w, tw in zip(req["waypoints"], first.waypoint_times, strict=True) if tw > t]
    new = {
        **req,
        "waypoints": [{"x": float(d[0][0]), "y": float(d[0][1]), "yaw": float(d[0][2])}, *rest],
        "start": {"velocity": d[1].tolist(), "acceleration": d[2].tolist(), "jerk": d[3].tolist(), "snap": d[4].tolist()},
    }
    res = pc.plan(new)
    assert res.diagnostics.certified
    assert any(w.startswith("time allocation: no trapezoid keeps") for w in res.diagnostics.warnings)
    np.testing.assert_allclose(res.at_time(0.0, 1), d[1], atol=1e-6)


@settings(max_examples=8, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(req=planar_requests(max_waypoints=8), moved=st.floats(-0.05, 0.05), mode=st.sampled_from(["box", "monotone"]))
def test_warm_replanning_is_exact_and_certified(req, moved, mode):
    """A warm start (the previous response's warm_start, as JSON) never changes what is
    guaranteed: the warm plan is certified, meets the moved waypoint, and is as long as the
    cold plan of the same request up to the allocation's tolerance."""
    req = {**req, "options": {"velocity_constraint": mode}}
    first = pc.plan(req)
    nudged = {**req, "waypoints": [dict(w) for w in req["waypoints"]]}
    nudged["waypoints"][-1]["x"] += moved
    cold = pc.plan(nudged)
    warm = pc.plan({**nudged, "previous": json.loads(json.dumps(first.warm_start.to_json()))})
    assert warm.diagnostics.certified and warm.diagnostics.max_speed_ratio <= 1 + 1e-6
    assert np.abs(_dense(warm, 1)[:, :2]).max() <= LIMITS["speed"] * (1 + 1e-6)
    np.testing.assert_allclose(warm.at_time(warm.duration)[:2], [nudged["waypoints"][-1]["x"], nudged["waypoints"][-1]["y"]], atol=1e-6)
    assert warm.duration == pytest.approx(cold.duration, rel=1e-3)


def test_a_plan_the_robot_cannot_follow_says_so():
    """The paper's fig. 4 request (accel 2.0 m/s²) is certified for its velocity limits, but
    the flat outputs' limits bound neither lean nor torque: its lean passes the robot's fall
    limit and its torques the motors'. The response says so in words, with the numbers the
    model computes; the default (guaranteed) mode brings both back within limits."""
    req = {**request("fig4_three_waypoints"), "options": {"accel_limit": "allocation"}}
    model = pc.default_model()
    out = pc.plan(req).to_json()
    d = out["diagnostics"]
    lean_limit = model.lean_limit_fell_rad
    torque_limit = float(np.min(model.describe()["torque_limit_Nm"]))
    assert d["certified"]
    assert d["max_lean"] >= lean_limit and d["torque_limit_exceeded"]
    falls = [w for w in d["warnings"] if "fall limit" in w]
    motors = [w for w in d["warnings"] if "motor limit" in w]
    assert len(falls) == 1 and f"{d['max_lean']:.3f} rad" in falls[0]
    assert len(motors) == 1 and f"{d['max_torque']:.2f} N m" in motors[0]
    assert d["max_torque"] > torque_limit
    safe = pc.plan({**req, "options": {"accel_limit": "guaranteed"}}).to_json()["diagnostics"]
    assert safe["max_lean"] < lean_limit and not safe["torque_limit_exceeded"]
    assert not [w for w in safe["warnings"] if "fall limit" in w or "motor limit" in w]
    # and a plan within the robot's limits carries no such warning
    ok = pc.plan(request("narrow_gap")).to_json()["diagnostics"]
    assert ok["max_lean"] < lean_limit and not ok["warnings"]


@pytest.mark.parametrize(
    "change, pointer",
    [
        ({"limits": {**LIMITS, "accel": 1e-9}}, "/limits/accel"),
        ({"limits": {**LIMITS, "yaw_accel": 1e-9}}, "/limits/yaw_accel"),
        ({"options": {"durations": [0.5]}}, ["/options/durations/0", "/limits/speed"]),
        ({"options": {"durations": [0.5], "speed_limit": "isotropic"}}, ["/options/durations/0", "/limits/speed"]),
    ],
    ids=["accel far too small", "yaw_accel far too small", "fixed duration too short",
         "fixed duration too short, isotropic"],
)
def test_infeasible_requests_name_the_field(change, pointer):
    """A 2 m, 1 rad move: at 1e-9 m/s² (rad/s²) its rest-to-rest trapezoid alone takes
    2·√(d/a) ≈ 9e4 s (6e4 s), past the allocation's 1e4 s per segment; in 0.5 s it would
    average 4 m/s against a 1 m/s limit."""
    req = {"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 2, "y": 0, "yaw": 1.0}], "limits": LIMITS, **change}
    with pytest.raises(pc.InfeasibleError) as exc:
        pc.plan(req)
    assert [e.pointer for e in exc.value.errors] == (pointer if isinstance(pointer, list) else [pointer])
    assert exc.value.status == pc.PlanStatus.INFEASIBLE
