"""The robot check's typed report: problems (code, file, element, line) and the figures
the planner derives from a robot description."""

from __future__ import annotations

import dataclasses
import enum
import math

import numpy as np


class Severity(str, enum.Enum):
    """How bad a problem is: an error stops the service from serving the robot."""

    ERROR = "error"
    WARNING = "warning"


class ProblemCode(str, enum.Enum):
    """What is wrong; docs/robots.md explains each code and its fix."""

    PARAMS_UNREADABLE = "params_unreadable"
    PARAMS_INVALID = "params_invalid"
    URDF_UNREADABLE = "urdf_unreadable"
    URDF_PARSE = "urdf_parse"
    MISSING_JOINT = "missing_joint"
    MISSING_LINK = "missing_link"
    ROOT_LINK = "root_link"
    EXTRA_JOINT = "extra_joint"
    WHEEL_COUNT = "wheel_count"
    WHEEL_JOINT_TYPE = "wheel_joint_type"
    WHEEL_AXES_NOT_COLLINEAR = "wheel_axes_not_collinear"
    WHEEL_GEOMETRY = "wheel_geometry"
    WHEEL_ORDER = "wheel_order"
    LEAN_JOINT_NOT_REVOLUTE = "lean_joint_not_revolute"
    LEAN_AXIS = "lean_axis_not_axle"
    ROLLER_ANGLE = "roller_angle"
    H_RANK = "h_rank"
    MASS_NOT_POSITIVE = "mass_not_positive"
    INERTIA_NOT_POSITIVE_DEFINITE = "inertia_not_positive_definite"
    INERTIA_TRIANGLE = "inertia_triangle_inequality"
    COM_NOT_ABOVE_AXLE = "com_not_above_axle"
    PARAMS_URDF_MISMATCH = "params_urdf_mismatch"
    MESH_MISSING = "mesh_missing"
    MESH_FORMAT = "mesh_format"
    MODEL_REJECTED = "model_rejected"


@dataclasses.dataclass(frozen=True)
class Problem:
    """One finding of the robot check."""

    code: ProblemCode
    """What kind of problem (stable, for scripts and docs)."""
    message: str
    """What is wrong and what to do, in one or two sentences."""
    file: str
    """The file it is in (the params file or the URDF), as given or resolved."""
    element: str | None = None
    """The joint, link or params member, e.g. ``joint lean_joint``, ``link body_link`` or
    the JSON pointer ``/wheels/2/handedness``; None for the whole file."""
    line: int | None = None
    """1-based line in ``file`` where the element starts; None if unknown."""
    severity: Severity = Severity.ERROR
    """ERROR: the robot cannot be served; WARNING: it can, but something looks wrong."""

    def to_json(self) -> dict:
        return {"code": self.code.value, "severity": self.severity.value,
                "message": self.message, "file": self.file, "element": self.element,
                "line": self.line}

    def format(self) -> str:
        where = self.file + (f":{self.line}" if self.line else "")
        elem = f" [{self.element}]" if self.element else ""
        return f"{where}:{elem} {self.severity.value} {self.code.value}: {self.message}"


@dataclasses.dataclass(frozen=True, eq=False)
class DerivedFigures:
    """What the planner derives from a description (all from ``RobotModel``)."""

    name: str
    """Robot name (URDF ``<robot name>``)."""
    mass_kg: float
    """Total mass (kg)."""
    body_mass_kg: float
    """Mass of the leaning body (kg)."""
    body_com_height_m: float
    """Height of the body's centre of mass above the lean axis, upright (m)."""
    wheel_radius_m: float
    """r: wheel radius (m)."""
    roller_angle_deg: float
    """γ: roller angle (degrees)."""
    a_kg_m: float
    """A: coefficient of v̇_xb in the internal equation (kg m)."""
    b_kg_m2: float
    """B: coefficient of θ̈p (kg m²)."""
    d_Nm_per_rad: float
    """D: gravity stiffness of the lean (N m/rad)."""
    e_kg_m2: float
    """E = B − K − A_w λ (kg m²)."""
    k_kg_m2: float
    """K: centrifugal stiffness (kg m²)."""
    a_wheel_kg_m: float
    """A_w: the wheels' spin-inertia part of A (kg m)."""
    lambda_m: float
    """λ = B/A: the lever of the flat output (m)."""
    singularity_yaw_rate_rad_s: float
    """sqrt(D/E): the flatness singularity's yaw rate (rad/s); inf if none."""
    max_yaw_rate_rad_s: float
    """The yaw-rate cap a plan may use: safety fraction × singularity (rad/s)."""
    lean_rad_per_m_s2: float
    """Steady lean per m/s² of forward acceleration, A/D (rad per m/s²)."""
    wheel_order: tuple[str, ...]
    """Wheel names in the order of torques and wheel rates."""
    torque_limit_Nm: tuple[float, ...]
    """Motor torque limits in wheel order (N m)."""
    wheel_rate_map: np.ndarray
    """(4, 4) T: wheel joint rates ψ̇ = T [v_xb, v_yb, φ̇, θ̇p] (rad/s per m/s, rad/s)."""
    input_matrix_rank: int
    """Rank of H, the map from the four wheel torques to the reduced model (3 is right)."""
    input_matrix_singular_values: tuple[float, ...]
    """H's singular values, largest first."""

    def to_json(self) -> dict:
        def num(v: float) -> float | None:
            return v if math.isfinite(v) else None
        return {
            "name": self.name, "mass_kg": self.mass_kg, "body_mass_kg": self.body_mass_kg,
            "body_com_height_m": self.body_com_height_m, "wheel_radius_m": self.wheel_radius_m,
            "roller_angle_deg": self.roller_angle_deg, "A_kg_m": self.a_kg_m,
            "B_kg_m2": self.b_kg_m2, "D_Nm_per_rad": self.d_Nm_per_rad,
            "E_kg_m2": self.e_kg_m2, "K_kg_m2": self.k_kg_m2, "A_w_kg_m": self.a_wheel_kg_m,
            "lambda_m": self.lambda_m,
            "singularity_yaw_rate_rad_s": num(self.singularity_yaw_rate_rad_s),
            "max_yaw_rate_rad_s": num(self.max_yaw_rate_rad_s),
            "lean_rad_per_m_s2": self.lean_rad_per_m_s2,
            "wheel_order": list(self.wheel_order), "torque_limit_Nm": list(self.torque_limit_Nm),
            "wheel_rate_map": self.wheel_rate_map.tolist(),
            "input_matrix_rank": self.input_matrix_rank,
            "input_matrix_singular_values": list(self.input_matrix_singular_values),
        }

    def format(self) -> list[str]:
        sing = (f"{self.singularity_yaw_rate_rad_s:.3f} rad/s"
                if math.isfinite(self.singularity_yaw_rate_rad_s) else "none")
        lines = [
            f"  mass {self.mass_kg:.3f} kg; leaning body {self.body_mass_kg:.3f} kg, its centre "
            f"of mass {self.body_com_height_m:.4f} m above the axle",
            f"  wheel radius r {self.wheel_radius_m:g} m, roller angle γ {self.roller_angle_deg:g}°",
            f"  A {self.a_kg_m:.5g} kg m   B {self.b_kg_m2:.5g} kg m²   D {self.d_Nm_per_rad:.5g} N m/rad",
            f"  E {self.e_kg_m2:.5g} kg m²   K {self.k_kg_m2:.5g} kg m²   A_w {self.a_wheel_kg_m:.5g} kg m",
            f"  λ = B/A {self.lambda_m:.4f} m",
            f"  singularity sqrt(D/E) {sing}; yaw-rate cap {self.max_yaw_rate_rad_s:.3f} rad/s",
            f"  lean {math.degrees(self.lean_rad_per_m_s2):.2f}° per m/s² of forward acceleration (A/D)",
            "  wheel order " + ", ".join(
                f"{i}:{n} ({t:g} N m)" for i, (n, t) in
                enumerate(zip(self.wheel_order, self.torque_limit_Nm, strict=True))),
            "  wheel map T, ψ̇ = T [v_xb, v_yb, φ̇, θ̇p]:",
        ]
        for name, row in zip(self.wheel_order, self.wheel_rate_map, strict=True):
            lines.append(f"    {name:>14} [" + " ".join(f"{round(v, 9) + 0.0:+9.4f}" for v in row) + " ]")
        lines.append(f"  H rank {self.input_matrix_rank} (needs 3); singular values "
                     + " ".join(f"{v:.4g}" for v in self.input_matrix_singular_values))
        return lines


@dataclasses.dataclass(frozen=True, eq=False)
class RobotReport:
    """The result of checking one robot description."""

    params_path: str
    """The params file checked."""
    urdf_path: str | None
    """The URDF it names (None if the params file could not say)."""
    figures: DerivedFigures | None
    """What the planner derives; None if ``RobotModel`` could not load the robot."""
    problems: tuple[Problem, ...]
    """Everything found, in the order checked."""

    @property
    def errors(self) -> tuple[Problem, ...]:
        return tuple(p for p in self.problems if p.severity is Severity.ERROR)

    @property
    def ok(self) -> bool:
        """True if the robot can be served: it loads and nothing is an error."""
        return self.figures is not None and not self.errors

    @property
    def codes(self) -> set[ProblemCode]:
        return {p.code for p in self.problems}

    def to_json(self) -> dict:
        return {"params": self.params_path, "urdf": self.urdf_path, "ok": self.ok,
                "figures": self.figures.to_json() if self.figures else None,
                "problems": [p.to_json() for p in self.problems]}

    def format(self) -> str:
        name = self.figures.name if self.figures else "?"
        lines = [f"robot {name}: {self.params_path}" + (f" -> {self.urdf_path}" if self.urdf_path else "")]
        if self.figures is not None:
            lines += self.figures.format()
        else:
            lines.append("  (no figures: the planner's model could not be built)")
        for p in self.problems:
            lines.append(p.format())
        n_err, n_warn = len(self.errors), len(self.problems) - len(self.errors)
        lines.append(("OK" if self.ok else "FAILED") + f": {n_err} error(s), {n_warn} warning(s)")
        return "\n".join(lines)
