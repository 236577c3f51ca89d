"""planner_core.robot: robot descriptions beyond the built-in one: the robot check
(``cmd-planner robot check PARAMS.json``) and mesh URI resolution. docs/robots.md."""

from ._check import check_main, check_robot
from ._report import DerivedFigures, Problem, ProblemCode, RobotReport, Severity
from ._urdf_lines import MESH_SUFFIXES, resolve_mesh_uri

__all__ = [
    "MESH_SUFFIXES",
    "DerivedFigures",
    "Problem",
    "ProblemCode",
    "RobotReport",
    "Severity",
    "check_main",
    "check_robot",
    "resolve_mesh_uri",
]
