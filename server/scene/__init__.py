"""The 3D view: a viser scene of the CMD robot from its URDF, animated along the plan, with
interactive waypoint editing that replans in the background.

``cmd-planner serve`` calls :func:`start_scene`; ``python -m server.scene`` runs it alone.
This package uses :mod:`planner_core` and never imports ``server.api`` (nor vice versa).
See ``docs/scene.md``.
"""

from ._edits import EditHistory, EditState, EditWaypoint, atomic_write_json, load_autosave
from ._robot import DEFAULT_URDF, RobotGeometry, WheelGeometry, load_geometry
from ._scene import NARROW_GAP, Notice, PlannerScene
from ._server import SceneHandle, start_scene
from ._view import PlanView, RobotPose, speed_colours
from ._worker import PlanOutcome, ReplanWorker

__all__ = [
    "DEFAULT_URDF",
    "NARROW_GAP",
    "EditHistory",
    "EditState",
    "EditWaypoint",
    "Notice",
    "PlanOutcome",
    "PlanView",
    "PlannerScene",
    "ReplanWorker",
    "RobotGeometry",
    "RobotPose",
    "SceneHandle",
    "WheelGeometry",
    "atomic_write_json",
    "load_autosave",
    "load_geometry",
    "speed_colours",
    "start_scene",
]
