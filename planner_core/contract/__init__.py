"""The request/response contract (docs/conventions.md §9): typed, frozen request objects,
the plan result and its JSON form."""

from ._result import MAX_SAMPLES, Diagnostics, FlatSamples, PlanResult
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
from ._validate import MAX_ERRORS, contract_limits, contract_schema, schema_errors

__all__ = [
    "AXES",
    "MAX_ERRORS",
    "MAX_SAMPLES",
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
    "contract_limits",
    "contract_schema",
    "schema_errors",
]
