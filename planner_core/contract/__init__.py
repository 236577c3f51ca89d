"""The request/response contract (docs/conventions.md §9): typed, frozen request objects,
the plan result and its JSON form."""

from ._result import Diagnostics, FlatSamples, PlanResult
from ._types import (
    AXES,
    MAX_WAYPOINTS,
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
    "MAX_WAYPOINTS",
    "AccelLimit",
    "BoundaryState",
    "Diagnostics",
    "FlatSamples",
    "Limits",
    "PlanOptions",
    "PlanRequest",
    "PlanResult",
    "RobotState",
    "SpeedLimit",
    "VelocityConstraint",
    "WarmStart",
    "Waypoint",
]
