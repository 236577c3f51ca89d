"""planner_core: velocity-constrained minimum-crackle trajectories for a collinear Mecanum
drive (CMD) balancing robot. Pure computation: no HTTP, no viser.

The entry point is :func:`plan`; see ``README.md`` and ``../shared/design/NOTES.md``.
"""

from ._errors import (
    DeadlineError,
    FieldError,
    InfeasibleError,
    PlanError,
    PlanStatus,
    RequestError,
    SolverError,
)
from ._flatmap import FlatModelConstants, ModelSamples
from ._model import RobotModel, RobotModelError, WheelSpec, default_model
from ._piecewise import PiecewisePolynomial, Trajectory
from ._plan import plan, robot_singularity_rad_s
from ._result import Diagnostics, FlatSamples, PlanResult
from ._simulate import STATE_NAMES, SimulationOptions, SimulationResult, SimulationStatus, simulate
from ._tvlqr import DEFAULT_Q_DIAG, PAPER_Q_DIAG
from ._types import (
    AXES,
    AccelLimit,
    BoundaryState,
    Limits,
    PlanOptions,
    PlanRequest,
    RobotState,
    SpeedLimit,
    VelocityConstraint,
    Waypoint,
)

__all__ = [
    "DEFAULT_Q_DIAG",
    "PAPER_Q_DIAG",
    "STATE_NAMES",
    "FlatModelConstants",
    "ModelSamples",
    "RobotModel",
    "RobotModelError",
    "SimulationOptions",
    "SimulationResult",
    "SimulationStatus",
    "WheelSpec",
    "default_model",
    "simulate",
    "Diagnostics",
    "FlatSamples",
    "PiecewisePolynomial",
    "PlanResult",
    "Trajectory",
    "plan",
    "robot_singularity_rad_s",
    "AXES",
    "AccelLimit",
    "BoundaryState",
    "DeadlineError",
    "FieldError",
    "InfeasibleError",
    "Limits",
    "PlanError",
    "PlanOptions",
    "PlanRequest",
    "PlanStatus",
    "RequestError",
    "RobotState",
    "SolverError",
    "SpeedLimit",
    "VelocityConstraint",
    "Waypoint",
]
