"""Building a robot from its URDF and params file: the URDF's facts, pinocchio's model
reduced onto ζ = [x, y, φ, θp] by the Mecanum rolling constraint, the closed form fitted and
verified against pinocchio, and the flat-model constants (docs/conventions.md §2)."""

from __future__ import annotations

import dataclasses
import math
import pathlib
import xml.etree.ElementTree as ET
from typing import Any

import numpy as np
import pinocchio as pin

from ._dynamics import (
    _PAIRS,
    N_FEATURES,
    N_TRIG,
    FlatModelConstants,
    ReducedDynamics,
    trig_basis,
    trig_basis_derivative,
)

_FIT_ANGLES = np.linspace(-math.pi, math.pi, 13, endpoint=False) + 0.1
_FIT_TOL = 1e-9


class RobotModelError(ValueError):
    """The robot description is inconsistent or unsuitable for the flat model."""


@dataclasses.dataclass(frozen=True)
class WheelSpec:
    """One Mecanum wheel, as documented in the params file and read from the URDF."""

    name: str
    """Short name, e.g. ``left_outer``."""
    joint_name: str
    """URDF joint name (continuous, about ±y_b)."""
    lateral_offset_m: float
    """l_i: the wheel centre's offset along y_b (m), from the URDF."""
    handedness: int
    """s_i = ±1: roller handedness in ψ̇_i = (v_xb − l_i φ̇ + s_i v_yb cot γ)/r."""
    axis_sign: int
    """+1 if the joint axis is +y_b, −1 if −y_b (then a positive rate rolls backward)."""
    torque_limit_Nm: float
    """Motor torque limit, URDF ``<limit effort>`` (N m)."""
    friction_Nm_s_per_rad: float
    """Viscous friction on the motor rate relative to the body, URDF damping (N m s/rad)."""
    velocity_limit_rad_s: float = float("inf")
    """Wheel joint speed limit, URDF ``<limit velocity>`` (rad/s; inf when the URDF gives none)."""



def _floats(text: str | None, n: int, default: float = 0.0) -> list[float]:
    if text is None:
        return [default] * n
    vals = [float(v) for v in text.split()]
    if len(vals) != n:
        raise RobotModelError(f"expected {n} numbers, got {text!r}")
    return vals


def _urdf_facts(urdf_xml: str, urdf_path: pathlib.Path) -> dict[str, Any]:
    """Joint axes, limits, damping and wheel collision radii, straight from the XML."""
    try:
        root = ET.fromstring(urdf_xml)
    except ET.ParseError as exc:
        raise RobotModelError(f"cannot parse URDF {urdf_path}: {exc}") from exc
    joints: dict[str, dict[str, Any]] = {}
    children = set()
    for j in root.findall("joint"):
        name = j.get("name", "")
        lim = j.find("limit")
        dyn = j.find("dynamics")
        axis = j.find("axis")
        child = j.find("child")
        child_name = child.get("link", "") if child is not None else ""
        children.add(child_name)
        joints[name] = {
            "type": j.get("type"),
            "child": child_name,
            "axis": _floats(axis.get("xyz") if axis is not None else None, 3, 0.0)
            if axis is not None else [1.0, 0.0, 0.0],
            "effort": float(lim.get("effort")) if lim is not None and lim.get("effort") else None,
            "velocity": float(lim.get("velocity")) if lim is not None and lim.get("velocity") else None,
            "damping": float(dyn.get("damping", 0.0)) if dyn is not None else 0.0,
        }
    links = {}
    for link in root.findall("link"):
        radii = [float(c.get("radius")) for c in link.findall("collision/geometry/cylinder")]
        links[link.get("name", "")] = radii
    roots = [name for name in links if name not in children]
    return {"joints": joints, "links": links, "roots": roots, "name": root.get("name", "")}


def _sym(m: np.ndarray) -> np.ndarray:
    return np.triu(m) + np.triu(m, 1).T



def build_fields(urdf_path: pathlib.Path, params_path: pathlib.Path, params: dict,
                 urdf_xml: str) -> dict[str, Any]:
    """The fields of a :class:`~planner_core.RobotModel` (raises RobotModelError)."""
    facts = _urdf_facts(urdf_xml, urdf_path)
    try:
        model = pin.buildModelFromXML(urdf_xml, pin.JointModelPlanar())
    except Exception as exc:  # pinocchio raises plain RuntimeError/ValueError
        raise RobotModelError(f"pinocchio cannot build {urdf_path}: {exc}") from exc
    g = float(params.get("gravity_m_s2", 9.81))
    model.gravity.linear = np.array([0.0, 0.0, -g])
    data = model.createData()
    nv = model.nv

    root_link = params.get("root_link", facts["roots"][0] if facts["roots"] else "")
    if facts["roots"] != [root_link]:
        raise RobotModelError(f"URDF root link is {facts['roots']}, params say {root_link!r}")

    lean_name = params["lean_joint"]
    if lean_name not in facts["joints"] or not model.existJointName(lean_name):
        raise RobotModelError(f"lean joint {lean_name!r} not in {urdf_path.name}")
    lean_axis = np.array(facts["joints"][lean_name]["axis"], dtype=float)
    if not np.allclose(lean_axis / np.linalg.norm(lean_axis), [0, 1, 0]):
        raise RobotModelError(f"lean joint {lean_name!r} must turn about +y_b, axis {lean_axis}")
    jid_lean = model.getJointId(lean_name)
    iv_lean = model.joints[jid_lean].idx_v
    iq_lean = model.joints[jid_lean].idx_q

    # Wheel geometry from the URDF.
    q0 = pin.neutral(model)
    pin.forwardKinematics(model, data, q0)
    gamma = math.radians(float(params["roller_angle_deg"]))
    cot_g = 1.0 / math.tan(gamma)
    radii = []
    for w in params["wheels"]:
        jf = facts["joints"].get(w["joint"])
        if jf is None or not model.existJointName(w["joint"]):
            raise RobotModelError(f"wheel joint {w['joint']!r} not in {urdf_path.name}")
        radii.extend(facts["links"].get(jf["child"], []))
    if len(radii) < len(params["wheels"]) or max(radii) - min(radii) > 1e-9:
        raise RobotModelError(f"wheel links need one collision cylinder each of equal radius, got {radii}")
    r = float(radii[0])
    if "wheel_radius_m" in params and abs(params["wheel_radius_m"] - r) > 1e-9:
        raise RobotModelError(f"params wheel_radius_m {params['wheel_radius_m']} != URDF {r}")

    t_map = np.zeros((nv, 4))
    t_map[0:3, 0:3] = np.eye(3)  # planar joint: [v_xb, v_yb, φ̇] in the base frame
    t_map[iv_lean, 3] = 1.0
    b_map = np.zeros((nv, 4))
    wheels: list[WheelSpec] = []
    on_body_flags = []
    for i, w in enumerate(params["wheels"]):
        jf = facts["joints"][w["joint"]]
        if jf["type"] not in ("continuous", "revolute"):
            raise RobotModelError(f"wheel joint {w['joint']!r} must be continuous")
        axis = np.array(jf["axis"], dtype=float)
        axis = axis / np.linalg.norm(axis)
        if not np.allclose(np.abs(axis), [0, 1, 0]):
            raise RobotModelError(f"wheel joint {w['joint']!r} axis must be ±y_b, got {axis}")
        sign = 1 if axis[1] > 0 else -1
        if int(w.get("axis_sign", sign)) != sign:
            raise RobotModelError(f"params axis_sign of {w['joint']!r} disagrees with the URDF")
        jid = model.getJointId(w["joint"])
        iv = model.joints[jid].idx_v
        centre = data.oMi[jid].translation
        if abs(centre[2] - r) > 1e-6 or abs(centre[0]) > 1e-9:
            raise RobotModelError(
                f"wheel {w['joint']!r} centre {centre} must sit on the axle, at height r={r}")
        lat = float(centre[1])
        if "lateral_offset_m" in w and abs(w["lateral_offset_m"] - lat) > 1e-9:
            raise RobotModelError(f"params lateral_offset_m of {w['joint']!r} != URDF {lat}")
        on_body = jid_lean in list(model.supports[jid])
        on_body_flags.append(on_body)
        s_i = int(w["handedness"])
        if s_i not in (-1, 1):
            raise RobotModelError(f"handedness of {w['joint']!r} must be ±1")
        t_map[iv, :] = sign * np.array([1.0 / r, s_i * cot_g / r, -lat / r,
                                        -1.0 if on_body else 0.0])
        b_map[iv, i] = 1.0
        if not on_body:
            b_map[iv_lean, i] = -sign  # reaction on the body, about +y_b
        effort = jf["effort"]
        limit = float(params.get("motor_torque_limit_Nm", effort))
        if effort is not None and abs(effort - limit) > 1e-9:
            raise RobotModelError(f"params motor_torque_limit_Nm != URDF effort of {w['joint']!r}")
        fric = float(params.get("viscous_friction_Nm_s_per_rad", jf["damping"]))
        if abs(jf["damping"] - fric) > 1e-12:
            raise RobotModelError(f"params viscous friction != URDF damping of {w['joint']!r}")
        vel = jf["velocity"] if jf["velocity"] is not None and jf["velocity"] > 0 else float("inf")
        wheels.append(WheelSpec(w["name"], w["joint"], lat, s_i, sign, limit, fric, vel))
    if len(set(on_body_flags)) != 1:
        raise RobotModelError("all wheels must hang from the same link (axle or body)")
    if len(wheels) != 4:
        raise RobotModelError(f"a CMD robot here has four wheels, got {len(wheels)}")
    covered = set(np.flatnonzero(np.any(t_map != 0, axis=1)))
    if covered != set(range(nv)):
        raise RobotModelError("the URDF has joints other than the lean and the wheels")
    h_in = t_map.T @ b_map
    sv = np.linalg.svd(h_in, compute_uv=False)
    if not (sv[2] > 1e-6 * sv[0] and sv[3] < 1e-12 * sv[0]):
        raise RobotModelError(f"input matrix H must have rank 3, singular values {sv}")
    _, _, vt = np.linalg.svd(h_in.T)
    w_row = vt[-1] / vt[-1][3]

    # Closed-form reduced model, fitted exactly on a trigonometric basis in the lean.
    basis = trig_basis(_FIT_ANGLES)
    m_vals = np.empty((_FIT_ANGLES.size, 4, 4))
    h_vals = np.empty((_FIT_ANGLES.size, N_FEATURES, 4))
    eye = np.eye(4)
    for k, th in enumerate(_FIT_ANGLES):
        q = pin.neutral(model)
        q[iq_lean] = th
        m_vals[k] = t_map.T @ _sym(pin.crba(model, data, q)) @ t_map
        def nle(zd: np.ndarray, q: np.ndarray = q) -> np.ndarray:
            return t_map.T @ pin.nonLinearEffects(model, data, q, t_map @ zd)
        grav = nle(np.zeros(4))
        diag = [nle(eye[j]) - grav for j in range(4)]
        h_vals[k, 0] = grav
        for f, (j, i2) in enumerate(_PAIRS, start=1):
            h_vals[k, f] = (diag[j] if j == i2
                            else nle(eye[j] + eye[i2]) - grav - diag[j] - diag[i2])
    mass_coeffs = np.linalg.lstsq(basis, m_vals.reshape(_FIT_ANGLES.size, -1), rcond=None)[0]
    bias_coeffs = np.linalg.lstsq(basis, h_vals.reshape(_FIT_ANGLES.size, -1), rcond=None)[0]
    mass_coeffs = mass_coeffs.reshape(N_TRIG, 4, 4)
    bias_coeffs = bias_coeffs.reshape(N_TRIG, N_FEATURES, 4)
    fric = np.array([w.friction_Nm_s_per_rad for w in wheels])
    wheel_rows = [model.joints[model.getJointId(w.joint_name)].idx_v for w in wheels]
    dyn = ReducedDynamics(mass_coeffs=mass_coeffs, bias_coeffs=bias_coeffs, input_matrix=h_in,
                          internal_row=w_row, wheel_rate_map=t_map[wheel_rows],
                          friction_Nm_s_per_rad=fric)
    _verify_fit(model, data, t_map, iq_lean, dyn)

    # Flat-model constants (docs/conventions.md §2), from the reduced model at upright.
    up = trig_basis(np.zeros(1))[0]
    dup = trig_basis_derivative(np.zeros(1))[0]
    w_m = w_row @ (up @ mass_coeffs.reshape(N_TRIG, 16)).reshape(4, 4)
    a_c, b_c = float(w_m[0]), float(w_m[3])
    scale = abs(a_c) + abs(b_c) / max(r, 1e-9)
    if abs(w_m[1]) > 1e-9 * scale or abs(w_m[2]) > 1e-9 * scale:
        raise RobotModelError(f"the robot is not symmetric: wᵀM_ζ at upright = {w_m}")
    f_vy_yaw = 1 + _PAIRS.index((1, 2))
    f_yaw2 = 1 + _PAIRS.index((2, 2))
    a_prime = -float(up @ bias_coeffs[:, f_vy_yaw, :] @ w_row)
    d_c = -float(dup @ bias_coeffs[:, 0, :] @ w_row)
    k_c = -float(dup @ bias_coeffs[:, f_yaw2, :] @ w_row)
    a_w = a_c - a_prime
    lam = b_c / a_c
    e_c = b_c - k_c - a_w * lam
    sing = math.sqrt(d_c / e_c) if e_c > 0 and d_c > 0 else math.inf
    if not (a_c > 0 and d_c > 0):
        raise RobotModelError(f"not an upright-balancing robot: A={a_c}, D={d_c}")
    consts = FlatModelConstants(a_kg_m=a_c, a_prime_kg_m=a_prime, a_wheel_kg_m=a_w, b_kg_m2=b_c,
                                d_Nm_per_rad=d_c, k_kg_m2=k_c, e_kg_m2=e_c, lambda_m=lam,
                                singularity_yaw_rate_rad_s=sing)

    # Masses.
    mass = float(sum(inertia.mass for inertia in model.inertias))
    body_joints = [j for j in range(1, model.njoints) if jid_lean in list(model.supports[j])]
    body_mass = float(sum(model.inertias[j].mass for j in body_joints))
    body_com = sum(model.inertias[j].mass * data.oMi[j].act(model.inertias[j].lever)
                   for j in body_joints) / body_mass
    body_com_h = float(body_com[2] - data.oMi[jid_lean].translation[2])

    return dict(
        name=facts["name"] or params.get("name", "robot"), urdf_path=urdf_path,
        params_path=params_path, lean_joint_name=lean_name, root_link=root_link,
        wheels=tuple(wheels), wheel_radius_m=r, roller_angle_rad=gamma,
        wheels_on_body=on_body_flags[0],
        lean_limit_fell_rad=float(params["lean_limit_fell_rad"]),
        yaw_rate_safety_fraction=float(params["yaw_rate_safety_fraction"]),
        gravity_m_s2=g, mass_kg=mass, body_mass_kg=body_mass, body_com_height_m=body_com_h,
        constants=consts, dynamics=dyn, velocity_map=t_map, joint_input_map=b_map,
        _pin_model=model, _lean_index_q=iq_lean)


def _verify_fit(model: Any, data: Any, t_map: np.ndarray, iq_lean: int,
                dyn: ReducedDynamics) -> None:
    """Check the closed form against pinocchio at random states (fresh angles/velocities)."""
    rng = np.random.default_rng(12345)
    for _ in range(8):
        th = rng.uniform(-1.2, 1.2)
        zd = rng.normal(size=4) * np.array([1.0, 1.0, 5.0, 2.0])
        q = pin.neutral(model)
        q[iq_lean] = th
        m_ref = t_map.T @ _sym(pin.crba(model, data, q)) @ t_map
        h_ref = t_map.T @ pin.nonLinearEffects(model, data, q, t_map @ zd)
        m_fit = dyn.mass_matrix(np.array([th]))[0]
        h_fit = dyn.bias(np.array([th]), zd[None, :], friction=False)[0]
        err_m = np.max(np.abs(m_fit - m_ref)) / max(1.0, np.max(np.abs(m_ref)))
        err_h = np.max(np.abs(h_fit - h_ref)) / max(1.0, np.max(np.abs(h_ref)))
        if err_m > _FIT_TOL or err_h > _FIT_TOL:
            raise RobotModelError(
                f"reduced model is not trigonometric in the lean (fit errors {err_m:.2e}, "
                f"{err_h:.2e}): is there another joint or an asymmetric wheel?")
