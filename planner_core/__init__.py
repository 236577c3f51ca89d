"""planner_core: velocity-constrained minimum-crackle trajectories for a collinear Mecanum
drive (CMD) balancing robot. Pure computation: no HTTP, no viser.

The entry point is :func:`plan`; see ``README.md`` and ``docs/conventions.md``. The
subpackages follow the pipeline: ``contract`` (request and result types), ``allocation``
(time allocation), ``trajectory`` (polynomials, pieces), ``sos`` (the certified programs),
``_certify``, ``robot`` (model and flat map), ``simulation`` (TVLQR tracking), ``pipeline``.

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
from ._settings import DEFAULT_SETTINGS, PlannerSettings
from .contract import (
    AXES,
    MAX_SAMPLES,
    MAX_WAYPOINTS,
    AccelLimit,
    BoundaryState,
    Diagnostics,
    FlatSamples,
    Limits,
    PlanOptions,
    PlanRequest,
    PlanResult,
    RobotState,
    SpeedLimit,
    VelocityConstraint,
    WarmStart,
    Waypoint,
    contract_schema,
    schema_errors,
)
from .pipeline import duration_lower_bound_s, evaluate, plan, refuse_sample_cap, respond
from .robot import (
    FlatModelConstants,
    ModelSamples,
    RobotModel,
    RobotModelError,
    RobotTrajectory,
    TrajectorySummary,
    WheelSpec,
    default_model,
)
from .simulation import (
    DEFAULT_Q_DIAG,
    PAPER_Q_DIAG,
    STATE_NAMES,
    SimulationOptions,
    SimulationResult,
    SimulationStatus,
    simulate,
)
from .trajectory import PiecewisePolynomial, Trajectory


def robot_singularity_rad_s() -> tuple[float, float]:
    """(singularity yaw rate, safe yaw-rate limit) of the default robot, rad/s."""
    m = default_model()
    return float(m.constants.singularity_yaw_rate_rad_s), float(m.max_yaw_rate_rad_s)


__all__ = [
    "AXES",
    "DEFAULT_Q_DIAG",
    "DEFAULT_SETTINGS",
    "MAX_SAMPLES",
    "MAX_WAYPOINTS",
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
    "PlannerSettings",
    "RequestError",
    "RobotModel",
    "RobotModelError",
    "RobotState",
    "RobotTrajectory",
    "SimulationOptions",
    "SimulationResult",
    "SimulationStatus",
    "SolverError",
    "SpeedLimit",
    "Trajectory",
    "TrajectorySummary",
    "VelocityConstraint",
    "WarmStart",
    "Waypoint",
    "WheelSpec",
    "contract_schema",
    "default_model",
    "duration_lower_bound_s",
    "evaluate",
    "plan",
    "refuse_sample_cap",
    "respond",
    "robot_singularity_rad_s",
    "schema_errors",
    "simulate",
]
