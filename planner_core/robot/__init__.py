"""planner_core.robot: robot descriptions beyond the built-in one: the robot check
(``cmd-planner robot check PARAMS.json``) and mesh URI resolution. docs/robots.md."""

from ._catalog import (
    ROBOTS_ENV,
    RobotCatalog,
    RobotCatalogError,
    load_catalog,
    robot_paths_from_env,
)
from ._check import check_and_load, check_main, check_robot
from ._report import DerivedFigures, Problem, ProblemCode, RobotReport, Severity
from ._urdf_lines import MESH_SUFFIXES, resolve_mesh_uri

__all__ = [
    "MESH_SUFFIXES",
    "ROBOTS_ENV",
    "DerivedFigures",
    "Problem",
    "ProblemCode",
    "RobotCatalog",
    "RobotCatalogError",
    "RobotReport",
    "Severity",
    "check_and_load",
    "check_main",
    "check_robot",
    "load_catalog",
    "resolve_mesh_uri",
    "robot_paths_from_env",
]
