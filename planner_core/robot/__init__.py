"""The robot: its URDF through pinocchio, the reduced dynamics in closed form, the flat map
forward (flat outputs → states, torques, wheel speeds) and inverse (a measured state → flat
outputs), docs/conventions.md §1–§2; robot descriptions beyond the built-in one: the robot
check (``cmd-planner robot check PARAMS.json``), the catalog and mesh URI resolution
(docs/robots.md)."""

from ._catalog import (
    ROBOTS_ENV,
    RobotCatalog,
    RobotCatalogError,
    load_catalog,
    robot_paths_from_env,
)
from ._check import check_and_load, check_main, check_robot
from ._dynamics import FlatModelConstants, ReducedDynamics
from ._flatmap import evaluate_flat
from ._inverse import flat_from_state, resolve_start_state
from ._limits import (
    CHECK_MARGIN,
    CHECK_STEP_S,
    LEAN_MARGIN_RAD,
    RobotLimitCheck,
    RobotLimitKind,
    RobotLimits,
    check_trajectory,
)
from ._model import RobotModel, RobotModelError, WheelSpec, default_model
from ._report import DerivedFigures, Problem, ProblemCode, RobotReport, Severity
from ._samples import ModelSamples, RobotTrajectory, TrajectorySummary
from ._urdf_lines import MESH_SUFFIXES, resolve_mesh_uri

__all__ = [
    "CHECK_MARGIN",
    "CHECK_STEP_S",
    "LEAN_MARGIN_RAD",
    "MESH_SUFFIXES",
    "ROBOTS_ENV",
    "DerivedFigures",
    "FlatModelConstants",
    "ModelSamples",
    "Problem",
    "ProblemCode",
    "ReducedDynamics",
    "RobotCatalog",
    "RobotCatalogError",
    "RobotLimitCheck",
    "RobotLimitKind",
    "RobotLimits",
    "RobotModel",
    "RobotModelError",
    "RobotReport",
    "RobotTrajectory",
    "Severity",
    "TrajectorySummary",
    "WheelSpec",
    "check_and_load",
    "check_main",
    "check_robot",
    "check_trajectory",
    "default_model",
    "evaluate_flat",
    "flat_from_state",
    "load_catalog",
    "resolve_mesh_uri",
    "resolve_start_state",
    "robot_paths_from_env",
]
