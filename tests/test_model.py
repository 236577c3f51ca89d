"""The robot model against independent references: pinocchio's own RNEA on the full
(unreduced) model, closed forms for simple motions, the hand derivation of the planar
inverted-pendulum limit, and the convergence of the flat map as a path is flown slower."""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest
import yourdfpy
from hypothesis import given, settings
from hypothesis import strategies as st

from planner_core import RobotModel, default_model

ROOT = pathlib.Path(__file__).resolve().parent.parent
URDF = ROOT / "robot_description" / "cmd_robot.urdf"
PARAMS = ROOT / "robot_description" / "cmd_robot.params.json"
PENDULUM = ROOT / "robot_description" / "test_models" / "pendulum.params.json"


# --------------------------------------------------------------------------- helpers
def sines(t: np.ndarray, comps, s: float = 1.0) -> np.ndarray:
    """Derivatives 0..4 of Σ a sin(w t/s + p), exactly: shape (5, N)."""
    out = np.zeros((5, t.size))
    for a, w, p in comps:
        for k in range(5):
            out[k] += a * (w / s) ** k * np.sin(w * t / s + p + k * math.pi / 2)
    return out


def wander(t: np.ndarray, s: float = 1.0) -> np.ndarray:
    """A smooth flat trajectory that moves in x and y and yaws (|φ̇| ≤ 2/s rad/s),
    flown s times slower than at s = 1. Shape (5, N, 3)."""
    f = np.zeros((5, t.size, 3))
    f[:, :, 0] = sines(t, [(0.8, 1.1, 0.0), (0.2, 2.3, 0.4)], s)
    f[:, :, 1] = sines(t, [(0.6, 0.7, 1.0), (0.25, 1.9, math.pi / 2)], s)
    f[:, :, 2] = sines(t, [(1.5, 0.8, 0.0)], s)
    f[0, :, 2] += 0.8 * t / s
    f[1, :, 2] += 0.8 / s
    return f


def smoothstep9(t: np.ndarray, duration: float) -> np.ndarray:
    """Degree-9 smoothstep 0 → 1 over [0, duration] (derivatives 1..4 zero at both ends)
    and its derivatives 0..4: shape (5, N)."""
    c = np.zeros(10)
    c[5:] = [126.0, -420.0, 540.0, -315.0, 70.0]
    p = np.polynomial.Polynomial(c)
    u = np.clip(t / duration, 0.0, 1.0)
    return np.stack([p.deriv(k)(u) / duration ** k if k else p(u) for k in range(5)])


@dataclasses.dataclass
class FullModel:
    """The unreduced pinocchio model and the constraint map, built here independently of
    planner_core from the URDF and the params file (docs/conventions.md §2)."""

    model: pin.Model
    t_map: np.ndarray  # (nv, 4)
    b_map: np.ndarray  # (nv, 4)
    damping: np.ndarray  # (4,)
    iq_lean: int
    iq_wheels: list[int]


@pytest.fixture(scope="module")
def full() -> FullModel:
    params = json.loads(PARAMS.read_text())
    model = pin.buildModelFromUrdf(str(URDF), pin.JointModelPlanar())
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    urdf = yourdfpy.URDF.load(URDF)
    gamma = math.radians(params["roller_angle_deg"])
    jl = model.getJointId(params["lean_joint"])
    t_map = np.zeros((model.nv, 4))
    b_map = np.zeros((model.nv, 4))
    t_map[0:3, 0:3] = np.eye(3)
    t_map[model.joints[jl].idx_v, 3] = 1.0
    damping, iq_wheels = [], []
    for i, w in enumerate(params["wheels"]):
        joint = urdf.joint_map[w["joint"]]
        radius = urdf.link_map[joint.child].collisions[0].geometry.cylinder.radius
        jid = model.getJointId(w["joint"])
        lat = data.oMi[jid].translation[1]
        iv = model.joints[jid].idx_v
        t_map[iv] = [1 / radius, w["handedness"] / math.tan(gamma) / radius, -lat / radius, 0]
        b_map[iv, i] = 1.0
        b_map[model.joints[jl].idx_v, i] = -1.0
        damping.append(float(joint.dynamics.damping))
        iq_wheels.append(model.joints[jid].idx_q)
    return FullModel(model, t_map, b_map, np.array(damping), model.joints[jl].idx_q, iq_wheels)


def rnea_generalized_force(full: FullModel, ms, k: int, wheel_angles=None) -> np.ndarray:
    """T^T (RNEA(q, Tζ̇, Tζ̈) + friction) at sample k: the force H τ must supply."""
    m = full.model
    q = pin.neutral(m)
    q[0], q[1] = ms.x_m[k], ms.y_m[k]
    q[2], q[3] = math.cos(ms.yaw_rad[k]), math.sin(ms.yaw_rad[k])
    q[full.iq_lean] = ms.lean_rad[k]
    for i, iq in enumerate(full.iq_wheels):
        ang = 0.0 if wheel_angles is None else wheel_angles[i]
        q[iq], q[iq + 1] = math.cos(ang), math.sin(ang)
    v = full.t_map @ ms.velocity_body[k]
    a = full.t_map @ ms.accel_body[k]
    tau_joint = pin.rnea(m, m.createData(), q, v, a)
    motor_rate = full.b_map.T @ v  # wheel rate relative to the body
    tau_joint = tau_joint + full.b_map @ (full.damping * motor_rate)
    return full.t_map.T @ tau_joint


# --------------------------------------------------------------------------- RNEA
def test_torques_match_pinocchio_rnea_on_full_model(full):
    model = default_model()
    t = np.linspace(0.0, 8.0, 41)
    ms = model.evaluate(wander(t))
    h_in = full.t_map.T @ full.b_map
    rng = np.random.default_rng(0)
    worst = 0.0
    for k in range(t.size):
        g = rnea_generalized_force(full, ms, k, rng.uniform(-3, 3, 4))
        tau_ref = np.linalg.lstsq(h_in, g, rcond=None)[0]  # minimum-norm
        np.testing.assert_allclose(ms.torque_Nm[k], tau_ref, atol=1e-9, rtol=1e-9)
        w = np.array([model.wheel_radius_m, 0.0, 0.0, 1.0])  # wᵀH = 0 by construction
        assert np.allclose(w @ h_in, 0.0)
        assert ms.residual_Nm[k] == pytest.approx(w @ g, abs=1e-9)
        worst = max(worst, float(np.max(np.abs(ms.torque_Nm[k] - tau_ref))))
    print(f"max |tau - tau_rnea| = {worst:.2e} N m over {t.size} samples")


def test_full_lean_map_balances_the_lean_on_pinocchio_rnea(full):
    """With the sample times, the states, accelerations and torques satisfy the full model:
    the generalised force that pinocchio's RNEA needs on the unreduced model (states and
    accelerations from the map, random wheel angles) is exactly H τ, with nothing left about
    the lean axis (the first-order map leaves up to 4 % of the force scale there)."""
    model = default_model()
    t = np.linspace(0.0, 8.0, 1601)
    ms = model.evaluate(wander(t), t_s=t)
    first = model.evaluate(wander(t))
    assert ms.lean_map == "full" and first.lean_map == "first_order"
    h_in = full.t_map.T @ full.b_map
    w = np.array([model.wheel_radius_m, 0.0, 0.0, 1.0])
    rng = np.random.default_rng(3)
    worst, worst_first = 0.0, 0.0
    for k in range(1, t.size - 1, 20):
        g = rnea_generalized_force(full, ms, k, rng.uniform(-3, 3, 4))
        np.testing.assert_allclose(h_in @ ms.torque_Nm[k], g, atol=1e-9)
        worst = max(worst, abs(w @ g))
        worst_first = max(worst_first, abs(w @ rnea_generalized_force(full, first, k)))
    print(f"unbalanced lean torque on RNEA: full map {worst:.1e} N m, first order "
          f"{worst_first:.2f} N m; max lean correction "
          f"{np.degrees(np.abs(ms.lean_correction_rad).max()):.2f} deg")
    assert worst < 1e-9 and worst_first > 0.5


@settings(max_examples=40, deadline=None)
@given(derivs=st.lists(st.floats(-2.0, 2.0), min_size=15, max_size=15),
       yaw=st.floats(-10.0, 10.0), yaw_rate=st.floats(-5.0, 5.0))
def test_rnea_random_flat_states(full, derivs, yaw, yaw_rate):
    model = default_model()
    flat = np.zeros((5, 1, 3))
    flat[0, 0] = [0.3, -0.2, yaw]
    flat[1:, 0, :] = np.array(derivs).reshape(5, 3)[1:] * np.array([1.0, 1.0, 0.5])
    flat[1, 0, 2] = yaw_rate
    ms = model.evaluate(flat)
    g = rnea_generalized_force(full, ms, 0)
    tau_ref = np.linalg.lstsq(full.t_map.T @ full.b_map, g, rcond=None)[0]
    np.testing.assert_allclose(ms.torque_Nm[0], tau_ref, atol=1e-8 * (1 + np.abs(g).max()))


# --------------------------------------------------------------------------- simple motions
def test_static_balance_zero_torque_and_residual():
    model = default_model()
    flat = np.zeros((5, 3, 3))
    flat[0] = [[1.0, 2.0, 0.3], [0.0, 0.0, 0.0], [-4.0, 1.0, 12.0]]
    ms = model.evaluate(flat)
    assert np.all(ms.lean_rad == 0.0)
    np.testing.assert_allclose(ms.torque_Nm, 0.0, atol=1e-12)
    np.testing.assert_allclose(ms.residual_Nm, 0.0, atol=1e-12)
    np.testing.assert_allclose(ms.x_m, flat[0, :, 0])
    np.testing.assert_allclose(ms.y_m, flat[0, :, 1])
    assert ms.summary().flatness_residual < 1e-9


def _urdf_masses():
    root = ET.parse(URDF).getroot()
    total, wheel_iyy = 0.0, []
    for link in root.findall("link"):
        mass = float(link.find("inertial/mass").get("value"))
        total += mass
        if link.get("name").startswith("wheel_"):
            wheel_iyy.append(float(link.find("inertial/inertia").get("iyy")))
    return total, wheel_iyy


def test_pure_lateral_motion_has_no_lean():
    model = default_model()
    t = np.linspace(0.0, 6.0, 301)
    flat = np.zeros((5, t.size, 3))
    flat[:, :, 1] = sines(t, [(0.7, 1.3, 0.2)])
    ms = model.evaluate(flat)
    assert np.max(np.abs(ms.lean_rad)) == 0.0
    np.testing.assert_allclose(ms.x_m, 0.0, atol=1e-15)
    # Closed form: H τ must supply F_y = (m + Σ I_w cot²γ / r²) ÿ + 4 b ẏ / r² and nothing
    # else; the minimum-norm split is τ_i = s_i r F_y / 4.
    total, wheel_iyy = _urdf_masses()
    r, b = model.wheel_radius_m, 0.02
    params = json.loads(PARAMS.read_text())
    s = np.array([w["handedness"] for w in params["wheels"]])
    f_y = (total + sum(wheel_iyy) / r**2) * flat[2, :, 1] + 4 * b * flat[1, :, 1] / r**2
    np.testing.assert_allclose(ms.torque_Nm, np.outer(r * f_y / 4, s), atol=1e-10)
    np.testing.assert_allclose(ms.residual_Nm, 0.0, atol=1e-10)


def test_pure_yaw_spin_keeps_lean_zero():
    model = default_model()
    t = np.linspace(0.0, 3.0, 101)
    for rate in (1.0, 4.0, -6.0):
        flat = np.zeros((5, t.size, 3))
        flat[0, :, :2] = [0.4, -1.0]
        flat[0, :, 2] = rate * t
        flat[1, :, 2] = rate
        ms = model.evaluate(flat)
        assert np.max(np.abs(ms.lean_rad)) == 0.0
        np.testing.assert_allclose(ms.residual_Nm, 0.0, atol=1e-10)
        # Only friction to overcome: τ_i = b × (−l_i φ̇ / r), the motor's own rate.
        lat = np.array([w.lateral_offset_m for w in model.wheels])
        np.testing.assert_allclose(
            ms.torque_Nm, np.tile(-0.02 * lat * rate / model.wheel_radius_m, (t.size, 1)),
            atol=1e-10)


# --------------------------------------------------------------------------- conventions
def test_forward_acceleration_leans_forward():
    model = default_model()
    for yaw in (0.0, math.pi / 2, -2.5):
        flat = np.zeros((5, 1, 3))
        flat[0, 0, 2] = yaw
        flat[2, 0, :2] = [math.cos(yaw), math.sin(yaw)]  # +1 m/s² along n(φ) = +x_b
        ms = model.evaluate(flat)
        assert ms.lean_rad[0] > 0.05, yaw
        print(f"yaw {yaw:+.2f}: lean {math.degrees(ms.lean_rad[0]):.2f} deg at 1 m/s^2")
        # and sideways acceleration (along y_b) does not lean at all
        flat[2, 0, :2] = [-math.sin(yaw), math.cos(yaw)]
        assert abs(model.evaluate(flat).lean_rad[0]) < 1e-15


def test_torque_signs_and_wheel_order():
    model = default_model()
    dyn = model.dynamics
    zero = np.zeros((1, 4))
    # Equal positive torques at rest: the base accelerates forward, the body tips back.
    acc = dyn.forward(np.zeros(1), zero, np.ones((1, 4)))[0]
    assert acc[0] > 0 and acc[3] < 0 and abs(acc[1]) < 1e-12 and abs(acc[2]) < 1e-12
    # Counter-clockwise yaw acceleration: left wheels (0, 1) back, right wheels (2, 3) on.
    flat = np.zeros((5, 1, 3))
    flat[2, 0, 2] = 3.0
    tau = model.evaluate(flat).torque_Nm[0]
    assert tau[0] < tau[1] < 0 < tau[2] < tau[3]
    # Leftward acceleration: torques follow the roller handedness s = (+, −, −, +).
    flat = np.zeros((5, 1, 3))
    flat[2, 0, 1] = 1.0
    tau = model.evaluate(flat).torque_Nm[0]
    assert np.all(np.sign(tau) == [1, -1, -1, 1])
    assert model.wheel_names == ("left_outer", "left_inner", "right_inner", "right_outer")


# --------------------------------------------------------------------------- convergence
def test_residual_vanishes_as_path_is_flown_slower():
    model = default_model()
    rels, floor, full = [], [], []
    no_aw = dataclasses.replace(
        model.constants, a_wheel_kg_m=0.0,
        e_kg_m2=model.constants.b_kg_m2 - model.constants.k_kg_m2)
    from planner_core.robot import evaluate_flat
    for s in (1, 2, 4, 8, 16):
        t = np.linspace(0.0, 8.0 * s, 1601)
        flat = wander(t, s)
        rels.append(model.evaluate(flat).summary().flatness_residual)
        floor.append(evaluate_flat(flat, no_aw, model.dynamics,
                                   model.torque_limit_Nm).summary().flatness_residual)
        ms = model.evaluate(flat, t_s=t)
        assert ms.lean_map == "full"
        full.append(ms.summary().flatness_residual)
    print("slowdown     1        2        4        8        16")
    print("with A_w    " + " ".join(f"{v:.1e}" for v in rels))
    print("without A_w " + " ".join(f"{v:.1e}" for v in floor))
    print("full map    " + " ".join(f"{v:.1e}" for v in full))
    assert rels[0] < 0.1
    for k in range(len(rels) - 2):
        assert rels[k] / rels[k + 2] >= 100.0, (k, rels)
    # The paper's form (no wheel-spin term) stalls at a floor instead.
    assert floor[-1] > 100 * rels[-1]
    assert floor[2] / floor[4] < 10.0
    # The full map (the lean solves the full internal equation between the first and the
    # last sample) leaves nothing inside the window; what it reports comes from the two
    # end samples, where it keeps the pointwise second-order correction. It is smaller
    # than the first-order map's by far more than 1000× at every speed, and it vanishes
    # faster (≥ 100× per halving, down to rounding).
    for k in range(len(full)):
        assert full[k] <= 1e-3 * rels[k], (k, full, rels)
    assert full[0] < 1e-4
    for k in range(3):
        assert full[k] / full[k + 1] >= 100.0, (k, full)
    assert full[-1] < 1e-13


def test_shape_acceleration_fig3():
    """Paper fig. 3: S1 0 → 1 in 1.5 s at yaw 0; S1 is monotone while the base x first
    moves away from the goal (and overshoots it before settling)."""
    model = default_model()
    t = np.linspace(0.0, 1.5, 301)
    flat = np.zeros((5, t.size, 3))
    flat[:, :, 0] = smoothstep9(t, 1.5)
    ms = model.evaluate(flat)
    assert np.all(np.diff(flat[0, :, 0]) >= 0)
    assert ms.x_m.min() < -0.01 and np.argmin(ms.x_m) < t.size // 2
    assert ms.x_m.max() > 1.01
    assert ms.x_m[0] == pytest.approx(0.0, abs=1e-12)
    assert ms.x_m[-1] == pytest.approx(1.0, abs=1e-12)
    print(f"fig3: base x min {ms.x_m.min():.4f} m at t={t[np.argmin(ms.x_m)]:.2f} s, max "
          f"{ms.x_m.max():.4f} m; max lean {math.degrees(np.abs(ms.lean_rad).max()):.2f} deg, "
          f"max torque {np.abs(ms.torque_Nm).max():.2f} N m, residual "
          f"{ms.summary().flatness_residual:.1e}")


# --------------------------------------------------------------------------- pendulum limit
def test_pendulum_limit_constants_match_hand_derivation():
    """Massless wheels, a point-mass axle (no yaw inertia), a uniform box body of depth a,
    width b, height h, mass m with its COM l above the axle (axle height r). By hand:
    A = r(m_axle + m) + m l, B = r m l + m l² + m(a² + h²)/12, D = m g l,
    K = m l (l + r) + (I_xx − I_zz) = m l (l + r) + m (h² − a²)/12, A_w = 0,
    E = B − K = m a²/6, λ = B/A, singularity sqrt(D/E) = sqrt(6 g l)/a."""
    model = RobotModel.load(params_path=PENDULUM)
    root = ET.parse(PENDULUM.parent / "pendulum.urdf").getroot()
    body = root.find("link[@name='body_link']")
    m = float(body.find("inertial/mass").get("value"))
    l_com = float(body.find("inertial/origin").get("xyz").split()[2])
    a, _b, h = (float(v) for v in body.find("collision/geometry/box").get("size").split())
    m_axle = float(root.find("link[@name='axle_link']/inertial/mass").get("value"))
    r, g = model.wheel_radius_m, 9.81
    a_ref = r * (m_axle + m) + m * l_com
    b_ref = r * m * l_com + m * l_com**2 + m * (a * a + h * h) / 12
    c = model.constants
    assert c.a_kg_m == pytest.approx(a_ref, rel=1e-9)
    assert c.b_kg_m2 == pytest.approx(b_ref, rel=1e-9)
    assert c.d_Nm_per_rad == pytest.approx(m * g * l_com, rel=1e-9)
    assert c.k_kg_m2 == pytest.approx(m * l_com * (l_com + r) + m * (h * h - a * a) / 12, rel=1e-9)
    assert abs(c.a_wheel_kg_m) < 1e-9
    assert c.e_kg_m2 == pytest.approx(m * a * a / 6, rel=1e-8)
    assert c.lambda_m == pytest.approx(b_ref / a_ref, rel=1e-9)
    assert c.singularity_yaw_rate_rad_s == pytest.approx(math.sqrt(6 * g * l_com) / a, rel=1e-8)
    print(f"pendulum limit: lambda {c.lambda_m:.4f} m, singularity "
          f"{c.singularity_yaw_rate_rad_s:.3f} rad/s (docs/conventions.md §2: 10.85)")


def test_constants_match_pinocchio_finite_differences():
    """The recipe of docs/conventions.md §2, applied directly to pinocchio (central differences here, in the
    test only): wᵀM_ζ at upright, wᵀh_ζ with (v_yb, φ̇) ≠ 0, and ∂(wᵀh_ζ)/∂θp."""
    model = default_model()
    w = np.array([model.wheel_radius_m, 0, 0, 1.0])

    def wh(lean, zd):
        return w @ model.pinocchio_reduced(lean, np.array(zd, dtype=float))[1]

    m0, _ = model.pinocchio_reduced(0.0, np.zeros(4))
    c = model.constants
    assert (w @ m0)[0] == pytest.approx(c.a_kg_m, rel=1e-10)
    assert (w @ m0)[3] == pytest.approx(c.b_kg_m2, rel=1e-10)
    assert -wh(0.0, [0, 1.0, 1.0, 0]) == pytest.approx(c.a_prime_kg_m, rel=1e-10)
    eps = 1e-5
    d_fd = -(wh(eps, [0] * 4) - wh(-eps, [0] * 4)) / (2 * eps)
    k_fd = -(wh(eps, [0, 0, 2.0, 0]) - wh(-eps, [0, 0, 2.0, 0])) / (2 * eps) / 4.0 - d_fd / 4.0
    assert d_fd == pytest.approx(c.d_Nm_per_rad, rel=1e-8)
    assert k_fd == pytest.approx(c.k_kg_m2, rel=1e-6)


def test_robot_singularity_and_lean_are_as_designed():
    model = default_model()
    sing = model.singularity_yaw_rate_rad_s
    assert 8.0 <= sing <= 10.0
    lean_per_accel = model.constants.a_kg_m / model.constants.d_Nm_per_rad
    assert math.radians(3) < lean_per_accel < math.radians(12)
    assert model.max_yaw_rate_rad_s > 6.0  # the paper's scenarios use 6 rad/s
    assert model.yaw_rate_limit_errors(6.0) == []
    errs = model.yaw_rate_limit_errors(sing)
    assert errs and errs[0].pointer == "/limits/yaw_rate" and "singularity" in errs[0].message
    d = json.loads(json.dumps(model.describe()))
    assert d["wheel_order"] == list(model.wheel_names)
    assert d["singularity_yaw_rate_rad_s"] == pytest.approx(sing)
    print(f"singularity {sing:.3f} rad/s, max yaw rate {model.max_yaw_rate_rad_s:.3f} rad/s, "
          f"lean {math.degrees(lean_per_accel):.2f} deg per m/s^2, lambda {model.lambda_m:.3f} m")


# --------------------------------------------------------------------------- outputs
def test_state_json_and_summary():
    model = default_model()
    t = np.linspace(0.0, 4.0, 50)
    ms = model.evaluate(wander(t))
    state = ms.state_json()
    assert set(state) == {"x", "y", "yaw", "lean", "vx", "vy", "yaw_rate", "lean_rate"}
    assert all(len(v) == t.size and all(isinstance(x, float) for x in v) for v in state.values())
    # vx, vy are world-frame: rotating the body-frame velocity back by the yaw.
    c, s = np.cos(ms.yaw_rad), np.sin(ms.yaw_rad)
    vxb, vyb = ms.velocity_body[:, 0], ms.velocity_body[:, 1]
    np.testing.assert_allclose(ms.vx_m_s, c * vxb - s * vyb, atol=1e-12)
    np.testing.assert_allclose(ms.vy_m_s, s * vxb + c * vyb, atol=1e-12)
    assert ms.torque_Nm.shape == (t.size, 4)
    summ = ms.summary()
    assert summ.torque_limit_exceeded is False and summ.max_torque_Nm < 12.0
    assert summ.max_wheel_speed_rad_s == np.abs(ms.wheel_rate_rad_s).max()
    fast = model.evaluate(wander(np.linspace(0, 4.0, 200), s=0.5)).summary()
    assert fast.torque_limit_exceeded is (fast.max_torque_Nm > 12.0)
    assert fast.max_torque_Nm > 12.0
    json.dumps(summ.to_json())


@pytest.mark.parametrize("shape", [(4, 10, 3), (5, 10, 2), (5,), (5, 2, 3, 1)])
def test_bad_flat_shape_is_a_clear_error(shape):
    with pytest.raises(ValueError, match="shape"):
        default_model().evaluate(np.zeros(shape))
