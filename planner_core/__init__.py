"""planner_core: velocity-constrained minimum-crackle trajectories for a collinear Mecanum
drive (CMD) balancing robot. Pure computation: no HTTP, no viser.

The entry point is :func:`plan`; see ``README.md`` and ``../shared/design/NOTES.md``.

Importing planner_core before numpy keeps BLAS single-threaded (see ``_threads``): set
``OPENBLAS_NUM_THREADS`` yourself to override.
"""

from . import _threads  # noqa: F401  (first: sets the BLAS thread default before numpy loads)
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
    WarmStart,
    Waypoint,
)

__all__ = [
    "AXES",
    "DEFAULT_Q_DIAG",
    "PAPER_Q_DIAG",
    "STATE_NAMES",
    "AccelLimit",
    "BoundaryState",
    "DeadlineError",
    "Diagnostics",
    "FieldError",
    "FlatModelConstants",
    "FlatSamples",
    "InfeasibleError",
    "Limits",
    "ModelSamples",
    "PiecewisePolynomial",
    "PlanError",
    "PlanOptions",
    "PlanRequest",
    "PlanResult",
    "PlanStatus",
    "RequestError",
    "RobotModel",
    "RobotModelError",
    "RobotState",
    "SimulationOptions",
    "SimulationResult",
    "SimulationStatus",
    "SolverError",
    "SpeedLimit",
    "Trajectory",
    "VelocityConstraint",
    "WarmStart",
    "Waypoint",
    "WheelSpec",
    "default_model",
    "plan",
    "robot_singularity_rad_s",
    "simulate",
]
