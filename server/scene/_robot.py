"""The robot as the scene draws it: its URDF, which joints are the lean and the wheels, and
the Mecanum kinematics that turn a sampled base motion into wheel angles.

Everything here reads ``robot_description/`` (the URDF and its parameter file); nothing
about the robot's geometry is typed in by hand. Frames follow docs/conventions.md §1: world z up,
body x_b forward (the balancing direction), y_b along the wheel axis, the lean θp a
rotation about y_b, positive when the body tips toward +x_b.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

import robot_description

ROBOT_DIR = robot_description.directory()
"""Where the project's robot description lives."""

DEFAULT_URDF = ROBOT_DIR / "cmd_robot.urdf"
"""The project's robot."""


@dataclasses.dataclass(frozen=True)
class WheelGeometry:
    """One wheel, as the rolling constraint (docs/conventions.md §2) needs it."""

    joint_name: str
    """URDF name of the wheel's continuous joint."""
    offset_y_m: float
    """l_i: the wheel's offset along y_b from the axle centre, metres."""
    handedness: float
    """s_i = ±1: the roller handedness."""
    axis_sign: float
    """+1 if the joint axis is +y_b, -1 if it is -y_b (the joint angle is axis_sign·ψ_i)."""


@dataclasses.dataclass(frozen=True)
class MovingJoint:
    """A revolute or continuous joint, as the scene poses it without forward kinematics."""

    name: str
    """URDF joint name."""
    child_path: str
    """The child link's scene path below the URDF root, e.g. ``body_link`` or
    ``left_bogie_link/wheel_left_outer_link`` (how ``ViserUrdf`` names its frames)."""
    origin_wxyz: tuple[float, float, float, float]
    """The joint origin's rotation (parent → joint frame), quaternion (w, x, y, z)."""
    axis: tuple[float, float, float]
    """Unit joint axis in the joint frame."""

    def child_wxyz(self, q_rad: float) -> np.ndarray:
        """The child frame's orientation in the parent frame at joint angle ``q_rad``."""
        h = 0.5 * q_rad
        b = np.array([math.cos(h), *(math.sin(h) * np.asarray(self.axis))])
        a = np.asarray(self.origin_wxyz)
        w1, x1, y1, z1 = a
        w2, x2, y2, z2 = b
        return np.array(
            [
                w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            ]
        )


@dataclasses.dataclass(frozen=True)
class RobotGeometry:
    """What the scene needs to pose the URDF from a sampled plan."""

    urdf_path: Path
    """The URDF file."""
    lean_joint: str
    """URDF name of the lean joint (revolute about y_b)."""
    lean_axis_sign: float
    """+1 if the lean joint's axis is +y_b (then the joint angle is θp), -1 if -y_b."""
    wheels: tuple[WheelGeometry, ...]
    """The four wheels, in the documented wheel order (the order of ``samples.torque``)."""
    wheel_radius_m: float
    """r, metres."""
    roller_angle_rad: float
    """γ, the roller angle, radians (π/4 for standard Mecanum)."""
    wheels_on_body: bool
    """True if the wheel joints hang from the leaning body (then ψ̇_i includes −θ̇p)."""
    ground_offset_m: float
    """Height of the URDF root frame above the ground at upright, metres."""
    torque_limits_Nm: tuple[float, ...]
    """Motor torque limit per wheel, N·m (empty if the parameter file gives none)."""
    moving_joints: tuple[MovingJoint, ...] = ()
    """The lean and wheel joints, for posing their frames directly."""

    def wheel_rates_rad_s(
        self,
        yaw_rad: np.ndarray,
        v_world_m_s: np.ndarray,
        yaw_rate_rad_s: np.ndarray,
        lean_rate_rad_s: np.ndarray,
    ) -> np.ndarray:
        """ψ̇_i, (N, 4), from the Mecanum rolling constraint of docs/conventions.md §2.

        ``v_world_m_s`` is (N, 2): the world-frame base velocity (vx, vy).
        """
        c, s = np.cos(yaw_rad), np.sin(yaw_rad)
        v_xb = c * v_world_m_s[:, 0] + s * v_world_m_s[:, 1]
        v_yb = -s * v_world_m_s[:, 0] + c * v_world_m_s[:, 1]
        cot = 1.0 / math.tan(self.roller_angle_rad)
        out = np.empty((len(yaw_rad), len(self.wheels)))
        for i, w in enumerate(self.wheels):
            rate = (
                v_xb - w.offset_y_m * yaw_rate_rad_s + w.handedness * v_yb * cot
            ) / self.wheel_radius_m
            if self.wheels_on_body:
                rate = rate - lean_rate_rad_s
            out[:, i] = rate
        return out

    def joint_config(
        self, lean_rad: float, wheel_angles_rad: np.ndarray, joint_names: tuple[str, ...]
    ) -> np.ndarray:
        """The ``ViserUrdf.update_cfg`` vector (in ``joint_names`` order) for a lean and
        the four wheel angles ψ_i (radians, wheel order)."""
        values = {self.lean_joint: self.lean_axis_sign * lean_rad}
        for w, a in zip(self.wheels, wheel_angles_rad, strict=True):
            values[w.joint_name] = w.axis_sign * float(a)
        return np.array([values.get(n, 0.0) for n in joint_names], dtype=float)


def _params_for(urdf_path: Path) -> dict[str, Any]:
    for cand in (urdf_path.with_suffix(".params.json"), urdf_path.parent / "cmd_robot.params.json"):
        if cand.exists():
            try:
                data = json.loads(cand.read_text())
            except (OSError, ValueError):
                return {}
            return data if isinstance(data, dict) else {}
    return {}


def _find(d: Any, *keys: str) -> Any:
    """The first of ``keys`` found in ``d`` or in one of its nested dicts."""
    if not isinstance(d, dict):
        return None
    for k in keys:
        if k in d:
            return d[k]
    for v in d.values():
        if isinstance(v, dict):
            r = _find(v, *keys)
            if r is not None:
                return r
    return None


def load_geometry(urdf_path: Path | None = None) -> RobotGeometry:
    """Read the URDF (and its ``.params.json``) and find the lean and wheel joints.

    The lean joint is the revolute joint about y; the wheels are the continuous joints
    about y, in the order the parameter file gives (else URDF order).
    """
    import yourdfpy

    path = Path(urdf_path) if urdf_path is not None else DEFAULT_URDF
    urdf = yourdfpy.URDF.load(path, load_meshes=False, build_scene_graph=True)
    params = _params_for(path)

    joints = urdf.joint_map
    revolute = [j for j in joints.values() if j.type == "revolute"]
    continuous = [j for j in joints.values() if j.type == "continuous"]
    lean_name = _find(params, "lean_joint", "lean_joint_name")
    lean = joints.get(lean_name) if isinstance(lean_name, str) else None
    if lean is None:
        named = [j for j in revolute if "lean" in j.name.lower()]
        lean = (named or revolute or [None])[0]
    if lean is None:
        raise ValueError(f"{path}: no revolute lean joint found")

    order = _find(params, "wheel_joints", "wheel_joint_names", "wheel_order")
    wheel_entries = _find(params, "wheels")
    if isinstance(order, list) and all(isinstance(n, str) and n in joints for n in order):
        wheel_joints = [joints[n] for n in order]
    elif isinstance(wheel_entries, list) and all(
        isinstance(w, dict) and w.get("joint") in joints for w in wheel_entries
    ):
        wheel_joints = [joints[w["joint"]] for w in wheel_entries]
    else:
        wheel_joints = continuous
    if len(wheel_joints) != 4:
        raise ValueError(f"{path}: expected 4 wheel joints, found {[j.name for j in wheel_joints]}")

    def per_wheel(key_list: tuple[str, ...], default: list[float]) -> list[float]:
        v = _find(params, *key_list)
        if isinstance(v, list) and len(v) == 4 and all(isinstance(x, (int, float)) for x in v):
            return [float(x) for x in v]
        if isinstance(wheel_entries, list) and len(wheel_entries) == 4:
            got = [
                next((w[k] for k in key_list if isinstance(w, dict) and k in w), None)
                for w in wheel_entries
            ]
            if all(isinstance(x, (int, float)) for x in got):
                return [float(x) for x in got]
        return default

    handedness = per_wheel(("handedness", "roller_handedness", "s"), [1.0, -1.0, 1.0, -1.0])
    limits = per_wheel(
        ("torque_limit_Nm", "torque_limits_Nm", "motor_torque_limit_Nm", "torque_limit"), []
    )
    scalar_limit = _find(params, "torque_limit_Nm", "motor_torque_limit_Nm")
    if not limits and isinstance(scalar_limit, (int, float)):
        limits = [float(scalar_limit)] * 4

    radius = _find(params, "wheel_radius_m", "wheel_radius", "radius_m")
    if not isinstance(radius, (int, float)):
        radius = None
        link = urdf.link_map[wheel_joints[0].child]
        for vis in link.visuals:
            if vis.geometry is not None and vis.geometry.cylinder is not None:
                radius = float(vis.geometry.cylinder.radius)
                break
        if radius is None:
            raise ValueError(f"{path}: wheel radius not found (no params file, no cylinder)")
    gamma = _find(params, "roller_angle_rad", "gamma_rad")
    gamma_deg = _find(params, "roller_angle_deg")
    if isinstance(gamma, (int, float)):
        gamma = float(gamma)
    elif isinstance(gamma_deg, (int, float)):
        gamma = math.radians(float(gamma_deg))
    else:
        gamma = math.pi / 4

    # The wheel offsets l_i along y_b: from the URDF, in the axle (lean parent) frame.
    wheels = []
    for j, s in zip(wheel_joints, handedness, strict=True):
        t = urdf.get_transform(j.child, lean.parent)
        axis = np.asarray(j.axis if j.axis is not None else (1.0, 0.0, 0.0), dtype=float)
        axis_world = t[:3, :3] @ axis
        if abs(abs(axis_world[1]) - 1.0) > 1e-6:
            raise ValueError(
                f"{path}: wheel joint {j.name} must turn about ±y_b, axis {axis_world}"
            )
        wheels.append(
            WheelGeometry(j.name, float(t[1, 3]), float(s), float(np.sign(axis_world[1])))
        )
    lean_axis = np.asarray(lean.axis, dtype=float)
    if abs(abs(lean_axis[1]) - 1.0) > 1e-6:
        raise ValueError(f"{path}: lean joint {lean.name} must turn about ±y_b")
    parent_of = {j.child: j.parent for j in joints.values()}

    def ancestors(link: str) -> set[str]:
        out = set()
        while link in parent_of:
            link = parent_of[link]
            out.add(link)
        return out

    wheels_on_body = any(lean.child in ancestors(j.child) for j in wheel_joints)

    from viser import transforms as vtf

    def link_path(link: str) -> str:
        chain = [link]
        while chain[-1] in parent_of:
            chain.append(parent_of[chain[-1]])
        return "/".join(reversed(chain[:-1]))

    moving = []
    for j in [lean, *wheel_joints]:
        origin = j.origin if j.origin is not None else np.eye(4)
        wxyz = vtf.SO3.from_matrix(np.asarray(origin)[:3, :3]).wxyz
        ax = np.asarray(j.axis, dtype=float)
        moving.append(
            MovingJoint(
                j.name,
                link_path(j.child),
                tuple(float(v) for v in wxyz),
                tuple(float(v) for v in ax / np.linalg.norm(ax)),
            )
        )

    # Rest the lowest visual point on the ground.
    scene = urdf.scene
    lowest = (
        # without primitive visuals (meshes are not loaded here) the URDF convention holds:
        # the root link's origin is on the ground (docs/robots.md)
        float(scene.bounds[0][2]) if scene is not None and scene.bounds is not None else 0.0
    )
    return RobotGeometry(
        urdf_path=path,
        lean_joint=lean.name,
        lean_axis_sign=float(np.sign(lean_axis[1])),
        wheels=tuple(wheels),
        wheel_radius_m=float(radius),
        roller_angle_rad=gamma,
        wheels_on_body=wheels_on_body,
        ground_offset_m=round(max(0.0, -lowest), 6),
        torque_limits_Nm=tuple(limits),
        moving_joints=tuple(moving),
    )
