"""The robot: its URDF through pinocchio, the reduced dynamics in closed form, the flat map
forward (flat outputs → states, torques, wheel speeds) and inverse (a measured state → flat
outputs), docs/conventions.md §1–§2."""

from ._dynamics import FlatModelConstants, ReducedDynamics
from ._flatmap import evaluate_flat
from ._inverse import flat_from_state, resolve_start_state
from ._model import RobotModel, RobotModelError, WheelSpec, default_model
from ._samples import ModelSamples, RobotTrajectory, TrajectorySummary

__all__ = [
    "FlatModelConstants",
    "ModelSamples",
    "ReducedDynamics",
    "RobotModel",
    "RobotModelError",
    "RobotTrajectory",
    "TrajectorySummary",
    "WheelSpec",
    "default_model",
    "evaluate_flat",
    "flat_from_state",
    "resolve_start_state",
]
