"""Starting and stopping the scene's viser server."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import viser

from ._scene import PlannerScene


@dataclasses.dataclass(frozen=True)
class SceneHandle:
    """A running scene. ``stop()`` shuts it down (idempotent)."""

    server: viser.ViserServer
    """The viser server (shared scene and GUI)."""
    scene: PlannerScene
    """The scene's state and the plain methods the GUI callbacks call."""
    host: str
    """The address the server is bound to."""

    @property
    def port(self) -> int:
        """The port actually bound (viser moves on from a busy port; port 0 picks one)."""
        return self.server.get_port()

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "") else self.host
        return f"http://{host}:{self.port}/"

    def stop(self) -> None:
        self.scene.stop()
        self.server.stop()


def start_scene(
    host: str = "127.0.0.1",
    port: int = 8080,
    *,
    autosave_path: str | Path | None = None,
    robots: Any = None,
    default_robot: str | None = None,
    verbose: bool = False,
    **scene_kwargs: Any,
) -> SceneHandle:
    """Start the viser scene on ``host:port`` (loopback by default; ``port=0`` picks a
    free port) and return a handle. With ``autosave_path`` the operator's waypoint set is
    saved atomically after every edit and restored from there on the next start.

    Planning runs in the background: the first plan appears shortly after this returns
    (``handle.scene.wait_idle()`` waits for it).

    ``robots``: the robots to offer (``RobotModel`` objects, params files, or a
    ``planner_core.robot.RobotCatalog``; default: the built-in robot), ``default_robot``
    the one shown first (default: the catalog's default, else the first).
    """
    server = viser.ViserServer(host=host, port=port, label="CMD planner", verbose=verbose)
    try:
        scene = PlannerScene(
            server,
            robots=robots,
            default_robot=default_robot,
            autosave_path=Path(autosave_path) if autosave_path is not None else None,
            **scene_kwargs,
        )
    except BaseException:
        server.stop()
        raise
    return SceneHandle(server=server, scene=scene, host=host)
