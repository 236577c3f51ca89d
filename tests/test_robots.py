"""Physics of every shipped robot, the way the basis tests run over every basis: torques
against pinocchio's RNEA on the full (unreduced) model built here from the URDF and the
params file, the lean's sign, the flatness singularity against central differences of
pinocchio, and the flat map's residual vanishing as a path is flown slower."""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest

import robot_description
from planner_core import RobotModel

ROOT = pathlib.Path(__file__).resolve().parent.parent
SHIPPED = sorted(p for p in robot_description.directory().rglob("*.params.json")
                 if "test_models" not in p.parts)
IDS = [p.name.removesuffix(".params.json") for p in SHIPPED]


def sines(t: np.ndarray, comps, s: float) -> np.ndarray:
    """Derivatives 0..4 of Σ a sin(w t/s + p), exactly: shape (5, N)."""
    out = np.zeros((5, t.size))
    for a, w, p in comps:
        for k in range(5):
            out[k] += a * (w / s) ** k * np.sin(w * t / s + p + k * math.pi / 2)
    return out


def wander(t: np.ndarray, s: float, size_m: float) -> np.ndarray:
    """A smooth flat trajectory over about ``size_m`` that moves in x and y and yaws,
    flown s times slower than at s = 1. Shape (5, N, 3)."""
    f = np.zeros((5, t.size, 3))
    f[:, :, 0] = size_m * sines(t, [(0.8, 1.1, 0.0), (0.2, 2.3, 0.4)], s)
    f[:, :, 1] = size_m * sines(t, [(0.6, 0.7, 1.0), (0.25, 1.9, math.pi / 2)], s)
    f[:, :, 2] = sines(t, [(1.5, 0.8, 0.0)], s)
    f[0, :, 2] += 0.8 * t / s
    f[1, :, 2] += 0.8 / s
    return f


@dataclasses.dataclass
class FullModel:
    """The unreduced pinocchio model and the rolling-constraint map, built independently
    of planner_core (docs/conventions.md §2; the wheel map with each joint's axis sign)."""

    model: pin.Model
    t_map: np.ndarray  # (nv, 4): joint velocities from ζ̇_b
    b_map: np.ndarray  # (nv, 4): generalised force per unit motor torque
    damping: np.ndarray
    iq_lean: int
    iq_wheels: list[int]
    radius_m: float
    size_m: float  # the robot's height, to scale test paths


@pytest.fixture(scope="module", params=SHIPPED, ids=IDS)
def robot(request) -> tuple[RobotModel, FullModel]:
    params_path = request.param
    params = json.loads(params_path.read_text())
    urdf = params_path.parent / params["urdf"]
    model = pin.buildModelFromUrdf(str(urdf), pin.JointModelPlanar())
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    urdf_root = ET.parse(urdf).getroot()
    gm = pin.buildGeomFromUrdf(model, str(urdf), pin.GeometryType.COLLISION)
    cot = 1.0 / math.tan(math.radians(params["roller_angle_deg"]))
    jl = model.getJointId(params["lean_joint"])
    iv_lean = model.joints[jl].idx_v
    t_map, b_map = np.zeros((model.nv, 4)), np.zeros((model.nv, 4))
    t_map[0:3, 0:3] = np.eye(3)
    t_map[iv_lean, 3] = 1.0
    damping, iq_wheels, radius = [], [], None
    for i, w in enumerate(params["wheels"]):
        jid = model.getJointId(w["joint"])
        axis = [float(v) for v in urdf_root.find(f"joint[@name='{w['joint']}']/axis").get("xyz").split()]
        sign = 1.0 if axis[1] > 0 else -1.0
        geoms = [g for g in gm.geometryObjects if g.parentJoint == jid]
        radius = geoms[0].geometry.radius
        lat = data.oMi[jid].translation[1]
        on_body = jl in list(model.supports[jid])
        t_map[model.joints[jid].idx_v] = sign * np.array(
            [1 / radius, w["handedness"] * cot / radius, -lat / radius, -1.0 if on_body else 0.0])
        b_map[model.joints[jid].idx_v, i] = 1.0
        if not on_body:  # the motor sits in the body: its reaction turns the body back
            b_map[iv_lean, i] = -sign
        damping.append(model.damping[model.joints[jid].idx_v])
        iq_wheels.append(model.joints[jid].idx_q)
    size = 2.0 * float(pin.centerOfMass(model, data, pin.neutral(model))[2])  # ~ the robot's height
    return (RobotModel.load(params_path=params_path),
            FullModel(model, t_map, b_map, np.array(damping), model.joints[jl].idx_q, iq_wheels,
                      radius, size))


def rnea_force(full: FullModel, ms, k: int, wheel_angles) -> np.ndarray:
    """Tᵀ(RNEA(q, Tζ̇, Tζ̈) + friction) at sample k: the force H τ must supply."""
    m = full.model
    q = pin.neutral(m)
    q[0], q[1] = ms.x_m[k], ms.y_m[k]
    q[2], q[3] = math.cos(ms.yaw_rad[k]), math.sin(ms.yaw_rad[k])
    q[full.iq_lean] = ms.lean_rad[k]
    for ang, iq in zip(wheel_angles, full.iq_wheels, strict=True):
        q[iq], q[iq + 1] = math.cos(ang), math.sin(ang)
    v, a = full.t_map @ ms.velocity_body[k], full.t_map @ ms.accel_body[k]
    tau = pin.rnea(m, m.createData(), q, v, a) + full.b_map @ (full.damping * (full.b_map.T @ v))
    return full.t_map.T @ tau


def test_independent_wheel_map_is_the_models(robot):
    model, full = robot
    assert model.wheel_radius_m == pytest.approx(full.radius_m, rel=1e-12)
    np.testing.assert_allclose(model.velocity_map, full.t_map, atol=1e-12)
    np.testing.assert_allclose(model.joint_input_map, full.b_map, atol=1e-12)


def test_torques_match_pinocchio_rnea(robot):
    model, full = robot
    t = np.linspace(0.0, 8.0, 41)
    ms = model.evaluate(wander(t, 1.0, full.size_m))
    h_in = full.t_map.T @ full.b_map
    w = np.array([model.wheel_radius_m, 0.0, 0.0, 1.0])
    rng = np.random.default_rng(7)
    worst = 0.0
    for k in range(t.size):
        g = rnea_force(full, ms, k, rng.uniform(-3, 3, 4))
        tau_ref = np.linalg.lstsq(h_in, g, rcond=None)[0]  # minimum-norm
        scale = 1.0 + np.abs(g).max()
        np.testing.assert_allclose(ms.torque_Nm[k], tau_ref, atol=1e-9 * scale)
        assert np.allclose(w @ h_in, 0.0)  # the internal row: no torque reaches it
        assert ms.residual_Nm[k] == pytest.approx(w @ g, abs=1e-9 * scale)
        worst = max(worst, float(np.max(np.abs(ms.torque_Nm[k] - tau_ref))))
    print(f"{model.name}: max |tau - tau_rnea| = {worst:.2e} N m")


def test_full_lean_map_balances_on_rnea(robot):
    model, full = robot
    t = np.linspace(0.0, 8.0, 1601)
    ms = model.evaluate(wander(t, 2.0, full.size_m), t_s=t)
    h_in = full.t_map.T @ full.b_map
    rng = np.random.default_rng(3)
    for k in range(1, t.size - 1, 40):
        g = rnea_force(full, ms, k, rng.uniform(-3, 3, 4))
        np.testing.assert_allclose(h_in @ ms.torque_Nm[k], g, atol=1e-9 * (1 + np.abs(g).max()))


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, -2.5])
def test_forward_acceleration_leans_forward_sideways_does_not(robot, yaw):
    model, _ = robot
    flat = np.zeros((5, 1, 3))
    flat[0, 0, 2] = yaw
    flat[2, 0, :2] = [math.cos(yaw), math.sin(yaw)]  # +1 m/s² along n(φ) = +x_b
    lean = model.evaluate(flat).lean_rad[0]
    # Steady, to first order: A v̇ = D θ.
    assert lean == pytest.approx(model.constants.a_kg_m / model.constants.d_Nm_per_rad, rel=1e-9)
    assert lean > 0.02
    flat[2, 0, :2] = [-math.sin(yaw), math.cos(yaw)]
    assert abs(model.evaluate(flat).lean_rad[0]) < 1e-15


def test_equal_joint_torques_by_axis_sign_drive_forward_and_tip_back(robot):
    model, _ = robot
    signs = np.array([w.axis_sign for w in model.wheels], dtype=float)
    acc = model.dynamics.forward(np.zeros(1), np.zeros((1, 4)), signs[None, :])[0]
    assert acc[0] > 0 and acc[3] < 0 and abs(acc[1]) < 1e-12 and abs(acc[2]) < 1e-12


def test_singularity_matches_pinocchio_central_differences(robot):
    """The flat constants by the recipe of docs/conventions.md §2, applied to pinocchio
    through the independent wheel map: A, B from wᵀM at upright, A' from wᵀh with
    (v_yb, φ̇), D and K from ∂(wᵀh)/∂θ; E = B − K − (A − A')λ; singularity sqrt(D/E)."""
    model, full = robot
    m, d = full.model, full.model.createData()
    w = np.array([full.radius_m, 0.0, 0.0, 1.0])

    def wh(lean: float, zd) -> float:
        q = pin.neutral(m)
        q[full.iq_lean] = lean
        return float(w @ full.t_map.T @ pin.nonLinearEffects(m, d, q, full.t_map @ np.asarray(zd, float)))

    m0 = full.t_map.T @ pin.crba(m, d, pin.neutral(m)) @ full.t_map
    m0 = np.triu(m0) + np.triu(m0, 1).T
    a_c, b_c = (w @ m0)[0], (w @ m0)[3]
    a_prime = -wh(0.0, [0, 1.0, 1.0, 0])
    eps = 1e-5
    d_c = -(wh(eps, [0] * 4) - wh(-eps, [0] * 4)) / (2 * eps)
    k_c = -(wh(eps, [0, 0, 2.0, 0]) - wh(-eps, [0, 0, 2.0, 0])) / (2 * eps) / 4.0 - d_c / 4.0
    lam = b_c / a_c
    e_c = b_c - k_c - (a_c - a_prime) * lam
    sing = math.sqrt(d_c / e_c)
    c = model.constants
    assert c.lambda_m == pytest.approx(lam, rel=1e-9)
    assert c.d_Nm_per_rad == pytest.approx(d_c, rel=1e-7)
    assert c.singularity_yaw_rate_rad_s == pytest.approx(sing, rel=1e-5)
    assert model.max_yaw_rate_rad_s == pytest.approx(model.yaw_rate_safety_fraction * sing, rel=1e-5)
    errs = model.yaw_rate_limit_errors(sing)
    assert errs and errs[0].pointer == "/limits/yaw_rate"
    print(f"{model.name}: singularity {sing:.3f} rad/s, lambda {lam:.4f} m")


def test_residual_vanishes_as_path_is_flown_slower(robot):
    model, full = robot
    first, fullmap = [], []
    for s in (1, 2, 4, 8, 16):
        t = np.linspace(0.0, 8.0 * s, 1601)
        flat = wander(t, s, full.size_m)
        first.append(model.evaluate(flat).summary().flatness_residual)
        fullmap.append(model.evaluate(flat, t_s=t).summary().flatness_residual)
    print(model.name, "first order", " ".join(f"{v:.1e}" for v in first))
    print(model.name, "full map   ", " ".join(f"{v:.1e}" for v in fullmap))
    # First order: O(1/s²) per halving of speed, so ≥ 100× per two halvings.
    for k in range(len(first) - 2):
        assert first[k] / first[k + 2] >= 100.0, (k, first)
    for k in range(len(fullmap)):
        assert fullmap[k] <= 1e-3 * first[k], (k, fullmap, first)
