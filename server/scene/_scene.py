"""The interactive 3D scene: :class:`SceneController` (no viser) drawn by viser's scene
nodes (:mod:`._nodes`), panel (:mod:`._panel`) and plots (:mod:`._plots`), animated by a
playback thread (:mod:`._playback`).

All scene nodes and GUI elements live in ``server.scene`` / ``server.gui`` and are shared
by every browser tab (late joiners get them replayed), so all tabs show the same state.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import viser

from ._controller import NARROW_GAP, PICK_RADIUS_PX, Notice, SceneController
from ._edits import EditState
from ._limits import plot_series
from ._menu import menu_text, open_waypoint_menu
from ._nodes import SceneNodes
from ._panel import Panel
from ._playback import PlaybackLoop
from ._robots import SceneRobots
from ._status import status_markdown
from ._view import PlanView, RobotPose

__all__ = ["NARROW_GAP", "Notice", "PlannerScene"]


class PlannerScene(SceneController):
    """The controller drawn in a viser server."""

    def __init__(
        self,
        server: viser.ViserServer,
        *,
        robots: Any = None,
        default_robot: str | None = None,
        autosave_path: Path | None = None,
        initial_state: EditState | None = None,
        plan_fn: Callable[[dict], Any] | None = None,
        anim_rate_hz: float = 30.0,
        debounce_s: float = 0.05,
        shadows: bool = False,
    ) -> None:
        """``shadows``: the default lights cast shadows (off by default: in a browser
        without a GPU every frame renders the shadow maps in software, and a plan waited
        about twice as long for its pixels; docs/scene.md)."""
        self.server = server
        self._ready = False
        server.scene.configure_default_lights(enabled=True, cast_shadow=shadows)
        super().__init__(
            SceneRobots.coerce(robots, default_robot),
            autosave_path=autosave_path,
            initial_state=initial_state,
            plan_fn=plan_fn,
            debounce_s=debounce_s,
        )
        self.nodes = SceneNodes(server, self.geometry, self)
        self.nodes.pick_radius_m = self._pick_radius_m
        self._joint_names = self.nodes.joint_names
        self.panel = Panel(server, self)
        self.plots = self.panel.plots
        self._menus: dict[int, tuple[int, Any, Any]] = {}
        """Tab → (waypoint index, modal, first-line markdown) of the menu open in it."""
        self._ready = True
        self._render_edit()
        self._apply_pose_now()
        self.anim_frames = 0
        """Robot poses sent by the playback thread."""
        self.menus_opened = 0
        """Waypoint context menus opened (any tab)."""
        self.last_menu: tuple[int, int] | None = None
        """(tab, waypoint index) of the last menu opened."""
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)
        self._loop = PlaybackLoop(anim_rate_hz, self._tick)
        self.anim_rate_hz = self._loop.rate_hz
        self._loop.start()
        self._schedule_replan(debounce=False)

    def _pick_radius_m(self, client: viser.ClientHandle | None, hit: tuple[float, float]) -> float:
        """:data:`PICK_RADIUS_PX` on this tab's screen, in metres on the ground at ``hit``."""
        if client is None:
            return 0.0
        cam = client.camera
        depth = float(np.linalg.norm(np.asarray(cam.position) - np.array([hit[0], hit[1], 0.0])))
        height_px = max(float(getattr(cam, "image_height", 0) or 720), 1.0)
        return PICK_RADIUS_PX * depth * 2.0 * math.tan(float(cam.fov) / 2.0) / height_px

    def _on_connect(self, client: viser.ClientHandle) -> None:
        """Tell a tab (a reconnecting one too) what this server started from."""
        started = time.strftime("%H:%M:%S", time.localtime(self.started_at))
        with self._lock:
            note = self.start_note
            edited = self._history.can_undo
        body = f"This server started at {started}. " + (
            note or ("The work has been edited since." if edited else "")
        )
        with contextlib.suppress(Exception):  # a client that just left
            client.add_notification("CMD planner", body, color="blue", auto_close_seconds=None)

    # ---- the playback thread

    def _tick(self, dt_s: float, k: int) -> None:
        self._advance(dt_s)
        with self._lock:
            dirty, playing = self._pose_dirty, self.clock.playing
        if dirty:
            slider_every = max(1, round(self.anim_rate_hz / 10))  # the slider at ~10 Hz
            cursor_every = max(1, round(self.anim_rate_hz / 2))  # five charts: cursors at ~2 Hz
            self._apply_pose_now(
                update_slider=(k % slider_every == 0) or not playing,
                update_cursor=(k % cursor_every == 0) or not playing,
            )
            self.anim_frames += 1

    @property
    def anim_thread_cpu_s(self) -> float:
        """CPU time used by the playback thread, seconds."""
        return self._loop.cpu_s

    @property
    def robot_root(self) -> viser.FrameHandle:
        return self.nodes.robot_root

    def plot_data(self, name: str) -> tuple[np.ndarray, ...]:
        """The data currently in plot ``name`` (speed, yaw_rate, lean, torque)."""
        return self.plots.data(name)

    # ---- hooks

    def _render_edit(self) -> None:
        if not self._ready:
            return
        self._render_waypoints()
        with self._lock:
            st, sel = self._history.current, self.selected
        self.panel.show_state(st, sel)

    def _render_waypoints(self) -> None:
        if not self._ready:
            return
        with self._lock:
            wps, sel, failed = self._history.current.waypoints, self.selected, self.failed_waypoints
            held = dict(self.drags.holders)
        self.nodes.sync_waypoints(wps, sel, failed, held, self.show_labels, self.passing_info() or None)
        self._refresh_menus()

    def passing_info(self) -> dict[int, tuple[float, float]]:
        """Waypoint index → (the time the plan on screen passes it, s; its speed there,
        m/s); empty while that plan is for another waypoint count."""
        with self._lock:
            n, view = len(self._history.current.waypoints), self.view
        if view is None or len(view.waypoint_times_s) != n:
            return {}
        out = {}
        for i, t in enumerate(view.waypoint_times_s):
            k = min(int(np.searchsorted(view.t_s, t)), len(view.t_s) - 1)
            out[i] = (float(t), float(np.hypot(*view.v_world_m_s[k])))
        return out

    def open_waypoint_menu(self, client: viser.ClientHandle, index: int) -> Any:
        """The waypoint's context menu in ``client``'s tab (a Ctrl+click or right-drag on it)."""
        self.menus_opened += 1
        self.last_menu = (client.client_id, index)
        old = self._menus.pop(client.client_id, None)
        if old is not None:  # one menu per tab: the newer one replaces it
            with contextlib.suppress(Exception):
                old[1].close()
        modal, text = open_waypoint_menu(self, client, index)
        self._menus[client.client_id] = (index, modal, text)
        return modal

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        self._menus.pop(client.client_id, None)
        self.release_client(client.client_id)

    def forget_menu(self, client_id: int, modal: Any) -> None:
        """``modal`` in tab ``client_id`` has closed (a newer one may have replaced it)."""
        if self._menus.get(client_id, (None, None))[1] is modal:
            del self._menus[client_id]

    def _refresh_menus(self) -> None:
        """An open menu's passing time and speed follow the plan on screen: a menu opened
        while a plan was pending said "not on the plan on screen yet" until closed."""
        for cid, (index, _modal, text) in list(self._menus.items()):
            try:
                text.content = menu_text(self, index)
            except Exception:  # the tab has gone
                self._menus.pop(cid, None)

    def _draw_batch(self) -> contextlib.AbstractContextManager[None]:
        return self.server.atomic()

    def _render_plan(self, view: PlanView) -> None:
        self.nodes.draw_plan(view, self.limit_checks)
        self.panel.show_time(self.clock.t_s, view.duration_s)
        self.plots.set_plan(plot_series(view, self.robot_limits), self.clock.t_s)

    def _render_status(self) -> None:
        if not self._ready:
            return
        with self._lock:
            text = status_markdown(
                n_waypoints=len(self._history.current.waypoints),
                mode=self._history.current.mode,
                view=self.view,
                checks=self.limit_checks,
                error=self.last_error,
                planning=self.planning,
                extra=self.status_extra(),
                robot=self.robot_name,
            )
        self.panel.status_md.content = text

    def _render_pose(
        self, pose: RobotPose, cfg: np.ndarray, ghost_pose: np.ndarray | None, *,
        update_slider: bool, update_cursor: bool, joint_names: tuple[str, ...] = (),
    ) -> None:
        if not self._ready:
            return
        self.nodes.set_pose(pose, cfg, ghost_pose, joint_names or None)
        view = self.view
        if update_slider:
            self.panel.show_time(pose.t_s, view.duration_s if view is not None else None)
        if update_cursor and view is not None:
            self.plots.set_cursor(pose.t_s)

    def _render_robot(self) -> None:
        if not self._ready:
            return
        self.nodes.set_robot(self.geometry)
        with self._lock:
            self._joint_names = self.nodes.joint_names
        self.nodes.show_ghost(False)
        self.nodes.draw_ghost_trail(None)
        self.panel.show_robot(self.robot_name)
        self._apply_pose_now()

    def _render_playing(self) -> None:
        self.panel.show_playing(self.clock.playing)

    def _render_ghost_visible(self, visible: bool) -> None:
        self.nodes.show_ghost(visible)
        ghost = self.ghost
        self.nodes.draw_ghost_trail(ghost.pose[:, :2] if visible and ghost is not None else None)

    def _render_ghost_message(self, text: str) -> None:
        self.panel.ghost_md.content = text

    def _render_gizmo(self, index: int, xy: tuple[float, float]) -> None:
        self.nodes.set_gizmo(index, xy)

    def _render_preview(self, xy: np.ndarray | None) -> None:
        if self._ready:
            self.nodes.draw_preview(xy)

    def _broadcast(self, notice: Notice) -> None:
        color = {"error": "red", "warning": "yellow", "info": "blue"}.get(notice.kind, "blue")
        clients = self.server.get_clients()
        if notice.client_id is not None:
            clients = {k: v for k, v in clients.items() if k == notice.client_id}
        for client in list(clients.values()):
            with contextlib.suppress(Exception):  # a client that just left
                client.add_notification(
                    notice.title,
                    notice.body,
                    color=color,
                    auto_close_seconds=None if notice.kind == "error" else 10.0,  # errors stay until dismissed
                )

    def stop(self) -> None:
        self._loop.stop()
        self.nodes.stop()
        super().stop()
