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
from ._types import (
    AXES,
    AccelLimit,
    BoundaryState,
    Limits,
    PlanOptions,
    PlanRequest,
    SpeedLimit,
    VelocityConstraint,
    Waypoint,
)

__all__ = [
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
    "SolverError",
    "SpeedLimit",
    "VelocityConstraint",
    "Waypoint",
]
