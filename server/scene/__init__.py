"""The 3D view: a viser scene of the CMD robot from its URDF, animated along the plan, with
interactive waypoint editing that replans in the background.

``cmd-planner serve`` calls :func:`start_scene`; ``python -m server.scene`` runs it alone.
This package uses :mod:`planner_core` and never imports ``server.api`` (nor vice versa).
See ``docs/scene.md``.

Layout: ``_controller`` (edits, planning outcomes, playback time, notices, autosave; no
viser), ``_replanner`` (the scene's replan thread), ``_playback``, ``_ghost``, ``_status``,
``_edits`` and ``_view`` (pure), and the viser side: ``_nodes`` (3D nodes), ``_panel``
(GUI), ``_plots`` (uPlot charts), ``_scene`` (the controller drawn by them), ``_server``.
"""

from ._controller import NARROW_GAP, Notice, SceneController, WarmPlanner
from ._editing import ground_hit
from ._edits import (
    AutosaveRead,
    EditHistory,
    EditState,
    EditWaypoint,
    atomic_write_json,
    default_autosave_path,
    load_autosave,
    read_autosave,
)
from ._ghost import GhostView
from ._playback import PlaybackClock
from ._replanner import PlanOutcome, Replanner
from ._robot import RobotGeometry, WheelGeometry, load_geometry, load_urdf
from ._robots import SceneRobots
from ._scene import PlannerScene
from ._server import SceneHandle, start_scene
from ._view import PlanView, RobotPose, speed_colours

__all__ = [
    "NARROW_GAP",
    "AutosaveRead",
    "EditHistory",
    "EditState",
    "EditWaypoint",
    "GhostView",
    "Notice",
    "PlanOutcome",
    "PlanView",
    "PlannerScene",
    "PlaybackClock",
    "Replanner",
    "RobotGeometry",
    "RobotPose",
    "SceneController",
    "SceneHandle",
    "SceneRobots",
    "WarmPlanner",
    "WheelGeometry",
    "atomic_write_json",
    "default_autosave_path",
    "ground_hit",
    "load_autosave",
    "load_geometry",
    "load_urdf",
    "read_autosave",
    "speed_colours",
    "start_scene",
]
