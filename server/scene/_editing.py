"""The controller's editing operations: moves, yaws, additions, deletions, selection,
limits and options, undo/redo, import/export. A mixin of :class:`SceneController` (it
uses the controller's lock, history and hooks); no viser here."""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

import numpy as np

import planner_core as pc

from ._edits import LIMIT_NAMES, MODES, OPTION_CHOICES, EditLabel, EditState, EditWaypoint

MAX_YAW_RAD = 20 * math.pi
"""The yaw box accepts at most ten turns either way (a typo, not a plan)."""


def format_degrees(deg: float) -> str:
    """Degrees as the yaw box shows them: at most six decimals, no trailing zeros."""
    out = f"{deg:.6f}".rstrip("0").rstrip(".")
    return "0" if out in ("-0", "") else out


def ground_hit(
    origin: tuple[float, float, float], direction: tuple[float, float, float]
) -> tuple[float, float] | None:
    """Where the ray meets the ground z = 0 in front of the camera (None if it does not)."""
    oz, dz = float(origin[2]), float(direction[2])
    if abs(dz) < 1e-9:
        return None
    s = -oz / dz
    if s <= 0:
        return None
    return float(origin[0] + s * direction[0]), float(origin[1] + s * direction[1])


class EditingMixin:
    """Edits of the shared waypoint set (see :class:`SceneController`)."""

    def move_waypoint(self, index: int, x_m: float, y_m: float) -> bool:
        """Move waypoint ``index`` on the ground (what a gizmo drag end does)."""
        with self._lock:
            st = self._history.current
            if not 0 <= index < len(st.waypoints):
                return False
            wps = list(st.waypoints)
            wps[index] = dataclasses.replace(wps[index], x_m=float(x_m), y_m=float(y_m))
            return self._commit(st.replace(waypoints=tuple(wps)), what=f"move W{index}")

    def set_yaw(self, index: int, yaw_rad: float | None) -> bool:
        """Fix waypoint ``index``'s yaw (radians, unwrapped) or free it (None). The first
        waypoint's yaw cannot be freed (it is the start pose)."""
        with self._lock:
            st = self._history.current
            if not 0 <= index < len(st.waypoints):
                return False
            if yaw_rad is None and index == 0:
                self._notify(
                    "Yaw required",
                    "The first waypoint is the start pose: its yaw cannot be free.",
                    "warning",
                )
                self._render_edit()
                return False
            if yaw_rad is not None and not (math.isfinite(yaw_rad) and abs(yaw_rad) <= MAX_YAW_RAD):
                self._notify(
                    "Yaw refused",
                    f"{math.degrees(yaw_rad) if math.isfinite(yaw_rad) else yaw_rad!r}° is beyond "
                    f"±{math.degrees(MAX_YAW_RAD):.0f}° (ten turns); kept the old yaw.",
                    "error",
                    client_id=self.actor,
                )
                self._render_edit()
                return False
            wps = list(st.waypoints)
            wps[index] = dataclasses.replace(
                wps[index], yaw_rad=None if yaw_rad is None else float(yaw_rad)
            )
            what = f"free yaw W{index}" if yaw_rad is None else f"yaw W{index}"
            return self._commit(
                st.replace(waypoints=tuple(wps)),
                what=what,
                control=None if yaw_rad is None else f"yaw:{index}",
            )

    def set_yaw_text(self, index: int, text: str) -> bool:
        """Fix waypoint ``index``'s yaw to what was typed, in degrees (the yaw box: a text
        box, because viser's number box drops an "e" in the browser, so "1e9" arrived as 19).
        Anything but a finite number within ±3600° (ten turns) is refused: the box reverts
        and the tab is told why."""
        typed = str(text).strip().removesuffix("°").strip()
        reason = None
        try:
            deg = float(typed)
        except ValueError:
            reason = "is not a number of degrees" if typed else "is empty"
        else:
            if not math.isfinite(deg):
                reason = "is not a finite number"
            elif abs(math.radians(deg)) > MAX_YAW_RAD:
                reason = f"is {deg:g}°, beyond ±{math.degrees(MAX_YAW_RAD):.0f}° (ten turns)"
        if reason is None:
            return self.set_yaw(index, math.radians(deg))
        with self._lock:
            wps = self._history.current.waypoints
            old = wps[index].yaw_rad if 0 <= index < len(wps) else None
        kept = "free" if old is None else f"{format_degrees(math.degrees(old))}°"
        self._notify("Yaw refused", f"“{str(text)[:40]}” {reason}; the yaw stays {kept}.", "error",
                     client_id=self.actor)
        self._render_edit()
        return False

    def add_waypoint(self, x_m: float, y_m: float, *, insert: bool | None = None) -> int:
        """Add a waypoint at (x, y): at the end, or (``insert``, default: the GUI toggle)
        on the nearest segment. The new waypoint has a free yaw. Returns its index."""
        with self._lock:
            st = self._history.current
            wps = list(st.waypoints)
            do_insert = self.insert_on_segment if insert is None else insert
            p = np.array([x_m, y_m], dtype=float)
            if do_insert and len(wps) >= 2:
                best, best_d = 1, math.inf
                for i in range(len(wps) - 1):
                    a = np.array([wps[i].x_m, wps[i].y_m])
                    b = np.array([wps[i + 1].x_m, wps[i + 1].y_m])
                    ab = b - a
                    s = float(np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-12), 0.0, 1.0))
                    d = float(np.linalg.norm(a + s * ab - p))
                    if d < best_d:
                        best, best_d = i + 1, d
                index = best
            else:
                index = len(wps)
            wps.insert(index, EditWaypoint(float(x_m), float(y_m), None))
            self._commit(st.replace(waypoints=tuple(wps)), what=f"add W{index}")
            self.selected = index
        self._render_edit()
        return index

    def click_ground(
        self,
        ray_origin: tuple[float, float, float],
        ray_direction: tuple[float, float, float],
        *,
        insert: bool | None = None,
        pick_radius_m: float = 0.0,
    ) -> int | None:
        """A click in the 3D view: add a waypoint where the ray meets the ground, or, within
        ``pick_radius_m`` of a waypoint, select that one. Returns the new waypoint's index,
        or None if nothing was added."""
        hit = ground_hit(ray_origin, ray_direction)
        if hit is None:
            return None
        wps = self.waypoints
        d = [math.hypot(w.x_m - hit[0], w.y_m - hit[1]) for w in wps]
        k = int(np.argmin(d))
        if d[k] <= pick_radius_m:
            self.select(k)
            return None
        if not self.click_adds:
            return None
        return self.add_waypoint(hit[0], hit[1], insert=insert)

    def delete_waypoint(self, index: int) -> bool:
        """Delete waypoint ``index`` (at least two must remain)."""
        with self._lock:
            st = self._history.current
            if not 0 <= index < len(st.waypoints):
                return False
            if len(st.waypoints) <= 2:
                self._notify(
                    "Cannot delete", "A plan needs at least two waypoints.", "warning",
                    client_id=self.actor,
                )
                return False
            holder = self.drags.holders.get(index)
            if holder is not None and holder != self.actor:
                self._notify(
                    "Cannot delete",
                    f"W{index} is being dragged by {self.tab_name(holder)}.",
                    "warning",
                    client_id=self.actor,
                )
                return False
            wps = list(st.waypoints)
            del wps[index]
            if index == 0 and wps[0].yaw_rad is None:
                # The new start pose needs a yaw: keep the deleted start's.
                wps[0] = dataclasses.replace(wps[0], yaw_rad=st.waypoints[0].yaw_rad)
            ok = self._commit(st.replace(waypoints=tuple(wps)), what=f"delete W{index}")
            self.selected = None if not wps else min(index, len(wps) - 1)
        self._render_edit()
        return ok

    def insert_after_selected(self) -> int | None:
        """Insert a waypoint halfway to the next one (or beyond the last) after the
        selected one. Returns its index."""
        with self._lock:
            sel, wps = self.selected, self._history.current.waypoints
            if sel is None:
                return None
            a = wps[sel]
            if sel + 1 < len(wps):
                b = wps[sel + 1]
                x, y = 0.5 * (a.x_m + b.x_m), 0.5 * (a.y_m + b.y_m)
            else:
                p = wps[sel - 1] if sel > 0 else EditWaypoint(a.x_m - 0.5, a.y_m, None)
                x, y = 2 * a.x_m - p.x_m, 2 * a.y_m - p.y_m
            st = self._history.current
            new = list(st.waypoints)
            new.insert(sel + 1, EditWaypoint(x, y, None))
            self._commit(st.replace(waypoints=tuple(new)), what=f"insert W{sel + 1}")
            self.selected = sel + 1
        self._render_edit()
        return sel + 1

    def toggle_free_yaw_selected(self) -> bool:
        with self._lock:
            sel = self.selected
            if sel is None:
                return False
            free = self._history.current.waypoints[sel].yaw_rad is None
        return self.set_yaw(sel, self.yaw_for_unfreeing(sel) if free else None)

    def set_show_labels(self, show: bool) -> None:
        self.show_labels = bool(show)
        self._render_edit()

    def delete_selected(self) -> bool:
        with self._lock:
            sel = self.selected
        return sel is not None and self.delete_waypoint(sel)

    def select(self, index: int | None) -> None:
        """Select waypoint ``index`` (None: no selection) for the yaw controls and delete."""
        with self._lock:
            n = len(self._history.current.waypoints)
            self.selected = index if index is not None and 0 <= index < n else None
        self._render_edit()

    def limit_bounds(self, name: str) -> tuple[float, float, str]:
        """(exclusive low, inclusive high, why the high) for a limit, SI units: the
        contract's ranges, and for the yaw rate the robot's cap below its singularity."""
        if name == "yaw_rate":
            cap = self.robot_limits.yaw_rate_cap_rad_s
            return 0.0, cap, f"the robot's yaw-rate cap {cap:.2f} rad/s (below its flatness singularity)"
        high = {"speed": 100.0, "accel": 1000.0, "yaw_accel": 1000.0}[name]
        return 0.0, high, f"the contract's maximum {high:g}"

    def set_limit(self, name: str, value: float) -> bool:
        """Set one of the four limits (SI units) and replan. A value out of range is
        refused: the control reverts and the tab is told why."""
        if name not in LIMIT_NAMES:
            return False
        lo, hi, why = self.limit_bounds(name)
        reason = None
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            reason = "not a finite number"
        elif value <= lo:
            reason = f"must be above {lo:g}"
        elif value > hi:
            reason = f"above {why}"
        if reason is not None:
            with self._lock:
                old = self._history.current.limits_dict[name]
            self._notify(
                f"{name.replace('_', ' ')} refused",
                f"{value!r} {reason}; kept {old:g}.",
                "error",
                client_id=self.actor,
            )
            self._render_edit()
            return False
        with self._lock:
            st = self._history.current
            lim = st.limits_dict
            lim[name] = float(value)
            return self._commit(
                st.replace(limits=tuple((k, lim[k]) for k in LIMIT_NAMES)),
                what=f"{name.replace('_', ' ')} {value:g}",
                control=f"limit:{name}",
            )

    def set_option(self, name: str, value: str) -> bool:
        """Set ``options.speed_limit`` (per_axis / isotropic) or ``options.accel_limit``
        (allocation / guaranteed) and replan."""
        if value not in OPTION_CHOICES.get(name, ()):
            return False
        with self._lock:
            return self._commit(
                self._history.current.with_option(name, value), what=f"{name} {value}"
            )

    def set_mode(self, mode: str) -> bool:
        """Set the velocity-constraint mode (box / monotone / sdsos / dsos / none) and replan."""
        if mode not in MODES:
            return False
        with self._lock:
            return self._commit(self._history.current.replace(mode=mode), what=f"mode {mode}")

    def undo(self) -> bool:
        """Undo the newest edit of the shared history, whichever tab made it (the status
        shows whose it is; undoing another tab's edit tells every tab)."""
        return self._step_history(self._history.undo, "undid", self._history.undo_label)

    def redo(self) -> bool:
        return self._step_history(self._history.redo, "redid", self._history.redo_label)

    def _step_history(self, step: Any, verb: str, label: EditLabel | None) -> bool:
        """Undo or redo; a selection past the end of the restored waypoints is dropped."""
        with self._lock:
            old = self._history.current
            ok = step()
            if ok:
                self._break_drags_if_structural(old, self._history.current)
                me = self.tab_name(self.actor)
                if label is not None and label.author != me:
                    self._notify(
                        f"{me} {verb} an edit", f"{me} {verb} “{label.what}” by {label.author}.",
                        "info",
                    )
            if (
                ok
                and self.selected is not None
                and self.selected >= len(self._history.current.waypoints)
            ):
                self.selected = None
        if ok:
            self._after_state_change()
        return ok

    def set_robot(self, name: str) -> bool:
        """Show and plan for robot ``name`` (one of :attr:`robots`): an undoable edit. A
        yaw-rate limit at or above that robot's cap is lowered below it, and the tab is told."""
        if name not in self.robots.models:
            self._notify("Unknown robot", f"{name!r} is not loaded; this scene has: "
                         f"{', '.join(self.robots.names)}.", "error", client_id=self.actor)
            self._render_edit()
            return False
        cap = float(self.robots.model(name).max_yaw_rate_rad_s)
        with self._lock:
            st = self._history.current
            if self.robots.resolve(st.robot) == name:
                return False
            lim = st.limits_dict
            lowered = None
            if math.isfinite(cap) and lim["yaw_rate"] >= cap:
                lowered = lim["yaw_rate"]
                lim["yaw_rate"] = math.floor(cap * 0.999 * 10) / 10  # one decimal, below the cap
            new = st.replace(robot=name, limits=tuple((k, lim[k]) for k in LIMIT_NAMES))
            ok = self._commit(new, what=f"robot {name}")
        if ok and lowered is not None:
            self._notify(
                "Yaw rate lowered",
                f"{name}'s yaw-rate cap is {cap:.2f} rad/s (below its flatness singularity): "
                f"the limit went from {lowered:g} to {lim['yaw_rate']:g} rad/s.", "warning",
            )
        return ok

    def replan(self) -> int:
        """Plan the current state now (the Replan button). Returns the generation."""
        return self._schedule_replan(debounce=False)

    def import_json(self, text: str | bytes) -> bool:
        """Load a waypoint set / request / scenario / exported plan (contract JSON)."""
        try:
            data = json.loads(text)
            new = EditState.from_json(data)
            pc.PlanRequest.from_dict(new.to_request())  # the contract's own checks, first
            if new.robot is not None and new.robot not in self.robots.models:
                raise pc.RequestError("unknown robot", [pc.FieldError(
                    "/robot", f"unknown robot {new.robot!r}; this scene has: "
                              f"{', '.join(self.robots.names)}")])
        except pc.RequestError as exc:
            fields = "; ".join(f"{e.pointer}: {e.message}" for e in exc.errors) or str(exc)
            self._notify("Import refused", f"{fields}. Nothing was changed.", "error",
                         client_id=self.actor)
            return False
        except (ValueError, UnicodeDecodeError) as exc:
            self._notify(
                "Import refused", f"Not a waypoint set in the contract format: {exc}. "
                "Nothing was changed.", "error", client_id=self.actor,
            )
            return False
        with self._lock:
            self.selected = None
            if new.robot is None:  # a file that names no robot is for the robot on screen
                new = new.replace(robot=self._history.current.robot)
        self._commit(new, what=f"import {len(new.waypoints)} waypoints")
        self._notify("Imported", f"{len(new.waypoints)} waypoints, mode {new.mode}, robot "
                     f"{self.robots.resolve(new.robot)}.", "info")
        return True

    def export_waypoints(self) -> dict:
        """The current waypoint set, limits, mode and robot as a request in the contract
        format."""
        st = self.state
        return st.replace(robot=self.robots.resolve(st.robot)).to_request()

    def export_plan(self) -> dict:
        """The plan on screen as the contract's response, with its ``request`` added.
        Raises LookupError if no plan has been made yet."""
        view = self.view
        if view is None:
            raise LookupError("no plan yet")
        out = dict(view.response)
        out["request"] = view.request
        return out

    def yaw_for_unfreeing(self, index: int) -> float:
        """The yaw a freed waypoint gets when fixed again: the plan's yaw there, else 0."""
        view = self.view
        if view is not None and index < len(view.waypoint_times_s):
            return float(view.pose_at(float(view.waypoint_times_s[index])).yaw_rad)
        return 0.0
