"""The robot model: the URDF through pinocchio, reduced onto ζ = [x, y, φ, θp] by the
Mecanum rolling constraint (docs/conventions.md §2), and the flat-model constants.

Only this module and ``_build`` import pinocchio in ``planner_core``. Everything the URDF
says (masses, inertias, wheel radius, wheel offsets along the axle, joint axes, motor
effort limits, joint damping) is read from it; ``cmd_robot.params.json`` adds what a URDF
cannot say (wheel order, roller angle and handedness, fall and yaw-rate safety limits)
and repeats a few URDF values for documentation, which are cross-checked here.

The reduced model is turned into exact trigonometric polynomials in the lean
(:class:`planner_core.robot.ReducedDynamics`), verified against pinocchio's CRBA and
RNEA at load time, so that evaluating thousands of samples is a few numpy operations.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import pathlib
import xml.etree.ElementTree as ET
from typing import Any

import numpy as np
import pinocchio as pin

import robot_description

from .._errors import FieldError
from ._build import RobotModelError, WheelSpec, _floats, _sym, build_fields
from ._dynamics import FlatModelConstants, ReducedDynamics
from ._flatmap import evaluate_flat
from ._samples import ModelSamples

ROBOT_DIR = robot_description.directory()
"""Where the default robot description lives (override with ``CMD_PLANNER_ROBOT_PARAMS``)."""
DEFAULT_PARAMS = ROBOT_DIR / "cmd_robot.params.json"


@dataclasses.dataclass(frozen=True, eq=False)
class RobotModel:
    """A CMD robot: description, reduced dynamics, flat-model constants and the flat map.

    Build with :meth:`load` (or the cached :func:`default_model`)."""

    name: str
    """Robot name (URDF ``<robot name>``)."""
    urdf_path: pathlib.Path
    """The URDF file."""
    params_path: pathlib.Path
    """The params file (JSON)."""
    lean_joint_name: str
    """URDF name of the lean joint (revolute about +y_b, axle link → body)."""
    root_link: str
    """URDF root link (the non-leaning axle link; its origin is on the ground)."""
    wheels: tuple[WheelSpec, ...]
    """The four wheels in the documented wheel order (left, +y_b, to right)."""
    wheel_radius_m: float
    """r: wheel radius (m), from the URDF wheel collision cylinders."""
    roller_angle_rad: float
    """γ: roller angle (rad), 45° for standard Mecanum."""
    wheels_on_body: bool
    """True if the wheel joints hang from the leaning body (then ψ̇ is relative to it)."""
    lean_limit_fell_rad: float
    """|lean| beyond this counts as fallen (rad)."""
    yaw_rate_safety_fraction: float
    """Plans must keep |φ̇| below this fraction of the singularity (dimensionless)."""
    gravity_m_s2: float
    """Gravitational acceleration (m/s²)."""
    mass_kg: float
    """Total mass (kg)."""
    body_mass_kg: float
    """Mass of the leaning body (kg)."""
    body_com_height_m: float
    """Height of the body's centre of mass above the lean axis, upright (m)."""
    constants: FlatModelConstants
    """Flat-model constants A, A', A_w, B, D, K, E, λ and the singularity."""
    dynamics: ReducedDynamics
    """The reduced model in closed form (numpy)."""
    velocity_map: np.ndarray
    """(nv, 4) T: pinocchio joint velocities = T ζ̇_b (constant)."""
    joint_input_map: np.ndarray
    """(nv, 4): pinocchio generalised forces per unit wheel torque (+τ on ψ_i, reaction
    on the lean joint)."""
    _pin_model: Any = dataclasses.field(repr=False)
    _lean_index_q: int = dataclasses.field(repr=False)

    # ----------------------------------------------------------------- construction
    @classmethod
    def load(cls, urdf_path: str | os.PathLike | None = None,
             params_path: str | os.PathLike | None = None) -> RobotModel:
        """Load a robot from its params file (default: ``robot_description/``) and URDF
        (default: the params file's ``urdf`` entry, relative to it)."""
        if params_path is None:
            params_path = os.environ.get("CMD_PLANNER_ROBOT_PARAMS", DEFAULT_PARAMS)
        params_path = pathlib.Path(params_path).resolve()
        try:
            params = json.loads(params_path.read_text())
        except (OSError, ValueError) as exc:
            raise RobotModelError(f"cannot read robot params {params_path}: {exc}") from exc
        if urdf_path is None:
            urdf_path = params_path.parent / params["urdf"]
        urdf_path = pathlib.Path(urdf_path).resolve()
        try:
            urdf_xml = urdf_path.read_text()
        except OSError as exc:
            raise RobotModelError(f"cannot read URDF {urdf_path}: {exc}") from exc
        return cls(**build_fields(urdf_path, params_path, params, urdf_xml))

    def perturbed(self, *, body_mass_scale: float = 1.0,
                  com_height_scale: float = 1.0) -> RobotModel:
        """The same robot with the leaning body's mass (and inertias) scaled by
        ``body_mass_scale`` and every body part's centre of mass raised by
        ``com_height_scale`` (along z_b, from the lean axis): a plant that differs from the
        planner's model, for simulation."""
        if not (body_mass_scale > 0 and com_height_scale > 0):
            raise ValueError("scales must be positive")
        root = ET.fromstring(self.urdf_path.read_text())
        parent_of = {j.find("child").get("link"): j for j in root.findall("joint")}
        def in_body(link: str) -> bool:
            while link in parent_of:
                joint = parent_of[link]
                if joint.get("name") == self.lean_joint_name:
                    return True
                link = joint.find("parent").get("link")
            return False
        for link in root.findall("link"):
            inertial = link.find("inertial")
            if inertial is None or not in_body(link.get("name", "")):
                continue
            mass = inertial.find("mass")
            mass.set("value", repr(float(mass.get("value")) * body_mass_scale))
            inertia = inertial.find("inertia")
            for key in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
                inertia.set(key, repr(float(inertia.get(key, "0")) * body_mass_scale))
            origin = inertial.find("origin")
            if origin is not None:
                xyz = _floats(origin.get("xyz"), 3)
                xyz[2] *= com_height_scale
                origin.set("xyz", " ".join(repr(v) for v in xyz))
        params = json.loads(self.params_path.read_text())
        return RobotModel(**build_fields(self.urdf_path, self.params_path, params,
                                         ET.tostring(root, encoding="unicode")))

    # ----------------------------------------------------------------- properties
    @property
    def wheel_names(self) -> tuple[str, ...]:
        return tuple(w.name for w in self.wheels)

    @property
    def wheel_joint_names(self) -> tuple[str, ...]:
        return tuple(w.joint_name for w in self.wheels)

    @property
    def wheel_speed_limit_rad_s(self) -> np.ndarray:
        """(4,) wheel joint speed limits in wheel order, URDF ``<limit velocity>`` (rad/s)."""
        return np.array([w.velocity_limit_rad_s for w in self.wheels])

    @property
    def torque_limit_Nm(self) -> np.ndarray:
        """(4,) motor torque limits in wheel order (N m)."""
        return np.array([w.torque_limit_Nm for w in self.wheels])

    @property
    def lambda_m(self) -> float:
        return self.constants.lambda_m

    @property
    def singularity_yaw_rate_rad_s(self) -> float:
        return self.constants.singularity_yaw_rate_rad_s

    @property
    def max_yaw_rate_rad_s(self) -> float:
        """The largest yaw-rate limit a plan may use: safety fraction × singularity."""
        return self.yaw_rate_safety_fraction * self.constants.singularity_yaw_rate_rad_s

    def yaw_rate_limit_errors(self, yaw_rate_rad_s: float,
                              pointer: str = "/limits/yaw_rate") -> list[FieldError]:
        """Field errors (empty if fine) for a requested yaw-rate limit."""
        if yaw_rate_rad_s < self.max_yaw_rate_rad_s:
            return []
        return [FieldError(pointer, (
            f"yaw_rate {yaw_rate_rad_s:g} rad/s is at or above this robot's limit "
            f"{self.max_yaw_rate_rad_s:.3f} rad/s ({self.yaw_rate_safety_fraction:g} of the "
            f"flatness singularity {self.singularity_yaw_rate_rad_s:.3f} rad/s, where the "
            "lean needed to turn and accelerate grows without bound)"))]

    # ----------------------------------------------------------------- evaluation
    def evaluate(self, flat: np.ndarray, t_s: np.ndarray | None = None, *,
                 lean_newton_max_iterations: int | None = None) -> ModelSamples:
        """States, torques and residual from flat derivatives of shape (≥5, N, 3)
        (orders 0..4 of [S1, S2, S3], world frame). With the sample times ``t_s`` (s,
        strictly increasing), the lean solves the full model's internal equation along
        them; without, it is the pointwise first-order map (``evaluate_flat``)."""
        return evaluate_flat(flat, self.constants, self.dynamics, self.torque_limit_Nm, t_s,
                             lean_newton_max_iterations)

    def describe(self) -> dict:
        """The robot as JSON (``GET /v1/robot``, ``cmd-plan --robot``)."""
        c = self.constants
        return {
            "name": self.name,
            "urdf": self.urdf_path.name,
            "wheel_order": list(self.wheel_names),
            "wheel_joint_names": list(self.wheel_joint_names),
            "lean_joint_name": self.lean_joint_name,
            "root_link": self.root_link,
            "wheel_radius_m": self.wheel_radius_m,
            "wheel_lateral_offsets_m": [w.lateral_offset_m for w in self.wheels],
            "wheel_handedness": [w.handedness for w in self.wheels],
            "wheel_axis_signs": [w.axis_sign for w in self.wheels],
            "roller_angle_rad": self.roller_angle_rad,
            "torque_limit_Nm": self.torque_limit_Nm.tolist(),
            "wheel_speed_limit_rad_s": [v if math.isfinite(v) else None for v in self.wheel_speed_limit_rad_s.tolist()],
            "viscous_friction_Nm_s_per_rad": [w.friction_Nm_s_per_rad for w in self.wheels],
            "mass_kg": self.mass_kg,
            "body_mass_kg": self.body_mass_kg,
            "body_com_height_m": self.body_com_height_m,
            "lean_limit_rad": self.lean_limit_fell_rad,
            "lambda_m": c.lambda_m,
            "singularity_yaw_rate_rad_s": c.singularity_yaw_rate_rad_s
            if math.isfinite(c.singularity_yaw_rate_rad_s) else None,
            "yaw_rate_safety_fraction": self.yaw_rate_safety_fraction,
            "max_yaw_rate_rad_s": self.max_yaw_rate_rad_s
            if math.isfinite(self.max_yaw_rate_rad_s) else None,
            "flat_model": c.to_json(),
            "conventions": {
                "lean": "rotation about +y_b, positive toward +x_b (forward)",
                "torque": "tau_i acts on wheel joint i about its axis (+y_b for axis_sign +1); "
                          "its reaction acts on the body; positive tau drives forward",
                "wheel_rate": "wheel joint rate relative to the axle link (rad/s)",
            },
        }

    # ----------------------------------------------------------------- pinocchio edge
    def configuration(self, lean_rad: float) -> np.ndarray:
        """Pinocchio configuration at the origin, yaw 0, wheels at 0, given lean."""
        q = pin.neutral(self._pin_model)
        q[self._lean_index_q] = lean_rad
        return q

    def pinocchio_reduced(self, lean_rad: float, zeta_dot: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray]:
        """(M_ζ, h_ζ without friction) for one sample, directly from pinocchio's CRBA and
        nonlinear effects: the reference the closed form is checked against."""
        m, d = self._pin_model, self._pin_model.createData()
        q = self.configuration(lean_rad)
        t = self.velocity_map
        mz = t.T @ _sym(pin.crba(m, d, q)) @ t
        hz = t.T @ pin.nonLinearEffects(m, d, q, t @ np.asarray(zeta_dot, dtype=float))
        return mz, hz



@functools.lru_cache(maxsize=1)
def default_model() -> RobotModel:
    """The project's robot (``robot_description/cmd_robot.*``), loaded once."""
    return RobotModel.load()
