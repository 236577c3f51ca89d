"""The robot as the scene draws it: its URDF (meshes resolved as the robot check resolves
them), which joints are the lean and the wheels, and the wheel map that turns a sampled
base motion into wheel joint angles.

Everything here comes from the robot's :class:`planner_core.RobotModel` (its params file
and URDF): the wheel joints, their order and the wheel map are the model's own
(``model.dynamics.wheel_rate_map``), not re-derived here. The URDF is read only for how
``ViserUrdf`` names and poses the moving frames. Frames follow docs/conventions.md §1:
world z up, body x_b forward (the balancing direction), y_b along the wheel axis, the lean
θp a rotation about y_b, positive when the body tips toward +x_b.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path
from typing import Any

import numpy as np

import planner_core as pc


@dataclasses.dataclass(frozen=True)
class WheelGeometry:
    """One wheel, as the model states it (for display and checks)."""

    joint_name: str
    """URDF name of the wheel's continuous joint."""
    offset_y_m: float
    """l_i: the wheel's offset along y_b from the axle centre, metres."""
    handedness: float
    """s_i = ±1: the roller handedness."""
    axis_sign: float
    """+1 if the joint axis is +y_b, -1 if it is -y_b."""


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
    """What the scene needs to pose one robot's URDF from a sampled plan."""

    name: str
    """The robot's name (URDF ``<robot name>``), as requests name it."""
    urdf_path: Path
    """The URDF file."""
    lean_joint: str
    """URDF name of the lean joint (revolute about y_b)."""
    lean_axis_sign: float
    """+1 if the lean joint's axis is +y_b (then the joint angle is θp), -1 if -y_b."""
    wheels: tuple[WheelGeometry, ...]
    """The four wheels, in the model's wheel order (the order of ``samples.torque``)."""
    wheel_rate_map: np.ndarray
    """(4, 4) the model's wheel map: wheel joint rates (rad/s, wheel order) =
    map @ ζ̇_b with ζ̇_b = (v_xb m/s, v_yb m/s, φ̇ rad/s, θ̇p rad/s), docs/conventions.md §2."""
    wheel_radius_m: float
    """r, metres."""
    roller_angle_rad: float
    """γ, the roller angle, radians (π/4 for standard Mecanum)."""
    wheels_on_body: bool
    """True if the wheel joints hang from the leaning body."""
    ground_offset_m: float
    """Height of the URDF root frame above the ground at upright, metres."""
    torque_limits_Nm: tuple[float, ...]
    """Motor torque limit per wheel, N·m, wheel order."""
    moving_joints: tuple[MovingJoint, ...] = ()
    """The lean and wheel joints, for posing their frames directly."""

    def wheel_rates_rad_s(
        self,
        yaw_rad: np.ndarray,
        v_world_m_s: np.ndarray,
        yaw_rate_rad_s: np.ndarray,
        lean_rate_rad_s: np.ndarray,
    ) -> np.ndarray:
        """Wheel joint rates, (N, 4) rad/s, wheel order: the model's wheel map applied to
        the body-frame velocity. ``v_world_m_s`` is (N, 2), the world-frame (vx, vy)."""
        c, s = np.cos(yaw_rad), np.sin(yaw_rad)
        zeta_b = np.column_stack([
            c * v_world_m_s[:, 0] + s * v_world_m_s[:, 1],
            -s * v_world_m_s[:, 0] + c * v_world_m_s[:, 1],
            yaw_rate_rad_s,
            lean_rate_rad_s,
        ])
        return zeta_b @ self.wheel_rate_map.T

    @property
    def wheel_joint_names(self) -> tuple[str, ...]:
        return tuple(w.joint_name for w in self.wheels)

    def joint_config(
        self, lean_rad: float, wheel_angles_rad: np.ndarray, joint_names: tuple[str, ...]
    ) -> np.ndarray:
        """The ``ViserUrdf.update_cfg`` vector (in ``joint_names`` order) for a lean and
        the four wheel joint angles (radians, wheel order)."""
        values = {self.lean_joint: self.lean_axis_sign * lean_rad}
        for w, a in zip(self.wheels, wheel_angles_rad, strict=True):
            values[w.joint_name] = float(a)
        return np.array([values.get(n, 0.0) for n in joint_names], dtype=float)


def load_urdf(urdf_path: Path, *, meshes: bool = True) -> Any:
    """The URDF as ``yourdfpy`` reads it, mesh URIs (``package://``, relative, ``file://``)
    resolved against its folder exactly as the robot check resolves them."""
    import yourdfpy

    folder = Path(urdf_path).parent

    def resolve(fname: str) -> str:  # yourdfpy passes the URI as ``fname=``
        found = pc.robot.resolve_mesh_uri(fname, folder)
        return str(found) if found is not None else fname

    return yourdfpy.URDF.load(
        urdf_path, load_meshes=meshes, build_scene_graph=True, filename_handler=resolve
    )


@functools.lru_cache(maxsize=32)
def _geometry(model: pc.RobotModel) -> RobotGeometry:
    urdf = load_urdf(model.urdf_path, meshes=False)
    joints = urdf.joint_map
    lean = joints[model.lean_joint_name]
    wheel_joints = [joints[n] for n in model.wheel_joint_names]
    lean_axis = np.asarray(lean.axis, dtype=float)
    if abs(abs(lean_axis[1]) - 1.0) > 1e-6:
        raise ValueError(f"{model.urdf_path}: lean joint {lean.name} must turn about ±y_b")
    parent_of = {j.child: j.parent for j in joints.values()}
    from viser import transforms as vtf

    def link_path(link: str) -> str:
        chain = [link]
        while chain[-1] in parent_of:
            chain.append(parent_of[chain[-1]])
        return "/".join(reversed(chain[:-1]))

    moving = []
    for j in [lean, *wheel_joints]:
        origin = j.origin if j.origin is not None else np.eye(4)
        ax = np.asarray(j.axis, dtype=float)
        moving.append(MovingJoint(
            j.name,
            link_path(j.child),
            tuple(float(v) for v in vtf.SO3.from_matrix(np.asarray(origin)[:3, :3]).wxyz),
            tuple(float(v) for v in ax / np.linalg.norm(ax)),
        ))
    # Rest the lowest primitive visual on the ground; with mesh visuals only (not loaded
    # here) the URDF convention holds: the root link's origin is on the ground.
    scene = urdf.scene
    lowest = float(scene.bounds[0][2]) if scene is not None and scene.bounds is not None else 0.0
    return RobotGeometry(
        name=model.name,
        urdf_path=Path(model.urdf_path),
        lean_joint=lean.name,
        lean_axis_sign=float(np.sign(lean_axis[1])),
        wheels=tuple(
            WheelGeometry(w.joint_name, float(w.lateral_offset_m), float(w.handedness), float(w.axis_sign))
            for w in model.wheels
        ),
        wheel_rate_map=np.array(model.dynamics.wheel_rate_map, dtype=float),
        wheel_radius_m=float(model.wheel_radius_m),
        roller_angle_rad=float(model.roller_angle_rad),
        wheels_on_body=bool(model.wheels_on_body),
        ground_offset_m=round(max(0.0, -lowest), 6),
        torque_limits_Nm=tuple(float(v) for v in model.torque_limit_Nm),
        moving_joints=tuple(moving),
    )


def load_geometry(model: pc.RobotModel | None = None) -> RobotGeometry:
    """The scene's geometry of ``model`` (default: the built-in robot), cached per model."""
    return _geometry(model if model is not None else pc.default_model())
