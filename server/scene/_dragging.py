"""The controller's drag handling: a drag locks its waypoint to one tab, previews the
closed-form plan while it moves, and commits one undo step at release. A mixin of
:class:`SceneController`; no viser here."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ._drags import DragVerdict
from ._edits import EditState, EditWaypoint
from ._preview import preview_request


class DragMixin:
    """Gizmo drags from several tabs (see :class:`SceneController`)."""

    def _break_drags_if_structural(self, old: EditState, new: EditState) -> None:
        """Adding, deleting or restoring waypoints renumbers them: other tabs' drags end."""
        if len(old.waypoints) == len(new.waypoints):
            return
        for client, index in self.drags.break_all(self.actor):
            self._notify(
                "Drag interrupted",
                f"{self.tab_name(self.actor)} changed the waypoint set while you dragged "
                f"W{index}: your drag will not be applied.",
                "error",
                client_id=client,
            )

    def drag_event(
        self, index: int, client_id: int, phase: str, xy: tuple[float, float],
        yaw_rad: float | None = None,
    ) -> None:
        """A gizmo event from tab ``client_id``: ``phase`` start / update / end at its own
        position ``xy`` (metres) and, from the yaw ring, heading ``yaw_rad`` (wrapped). A
        drag locks the waypoint to its tab until release."""
        if yaw_rad is not None:
            with self._lock:
                if (client_id, index) not in self.drags.refused:
                    self._drag_yaw[(client_id, index)] = yaw_rad
        with self._lock:
            if not 0 <= index < len(self._history.current.waypoints):
                return
            if phase == "end":
                verdict, own_xy, holder = self.drags.end(client_id, index)
            elif phase == "start":
                verdict, own_xy, holder = self.drags.start(client_id, index, xy), None, None
            else:
                verdict, own_xy, holder = self.drags.update(client_id, index, xy), None, None
            if verdict is DragVerdict.REFUSED and holder is None:
                holder = self.drags.holders.get(index)
            back = self.drags.holder_xy(index)
            if back is None:
                w = self._history.current.waypoints[index]
                back = (w.x_m, w.y_m)
        if verdict is DragVerdict.HOLDER:
            if phase == "end":
                with self._lock:
                    ring = self._drag_yaw.pop((client_id, index), None)
                with self.acting_as(client_id):
                    if not self._finish_drag(index, own_xy or xy, ring):
                        self._render_preview(None)
                self._render_status()
            else:
                if phase == "start":
                    self._render_waypoints()
                    self._render_status()
                self._submit_preview(index, xy)
            return
        if phase == "update":
            self._render_gizmo(index, back)  # keep showing the holder's position
            return
        if phase == "end":
            self._render_gizmo(index, back)
            if verdict is DragVerdict.REFUSED:
                self._notify(
                    "Drag refused",
                    f"W{index} is held by {self.tab_name(holder)}: your drag was not applied.",
                    "error",  # a refusal stays until dismissed
                    client_id=client_id,
                )
            self._render_waypoints()

    def _finish_drag(self, index: int, xy: tuple[float, float], ring_yaw: float | None) -> bool:
        """One undo step for a drag: the move, and the yaw if the ring turned it."""
        with self._lock:
            st = self._history.current
            wps = list(st.waypoints)
            w = wps[index]
            yaw = w.yaw_rad
            turned = False
            if ring_yaw is not None:
                ref = w.yaw_rad if w.yaw_rad is not None else 0.0
                delta = (ring_yaw - ref + math.pi) % (2 * math.pi) - math.pi
                if abs(delta) > 1e-4:
                    yaw, turned = ref + delta, True  # unwrapped: the nearest turn
            wps[index] = EditWaypoint(float(xy[0]), float(xy[1]), yaw)
            what = f"move W{index}" + (" and turn it" if turned else "")
            return self._commit(st.replace(waypoints=tuple(wps)), what=what, final=True)

    def release_client(self, client_id: int) -> None:
        """A tab left: its drags end without being applied."""
        with self._lock:
            held = [i for i, c in self.drags.holders.items() if c == client_id]
            self.drags.release_client(client_id)
        if held:
            self._render_preview(None)
            self._render_waypoints()
            self._render_status()

    def _submit_preview(self, index: int, xy: tuple[float, float]) -> None:
        with self._lock:
            st = self._history.current
            wps = list(st.waypoints)
            wps[index] = dataclasses.replace(wps[index], x_m=float(xy[0]), y_m=float(xy[1]))
            req = st.replace(waypoints=tuple(wps)).to_request()
            view = self.view
        durations = None
        if view is not None and len(view.waypoint_times_s) == len(wps):
            durations = np.diff(view.waypoint_times_s)
        self._previewer.submit(preview_request(req, durations))

    def _on_preview(self, xy: np.ndarray) -> None:
        with self._lock:
            dragging = bool(self.drags.holders)
        if dragging:
            self._render_preview(xy)
