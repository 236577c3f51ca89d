"""(Over 400 lines: one class owns the editable state and its lock; splitting it would spread
that lock across modules.)

The scene's controller: the operator's edits, undo/redo, planning outcomes, playback
time, notices and autosave. No viser here: what is drawn is left to hook methods
(``_render_*``) that :class:`~server.scene.PlannerScene` overrides, so the behaviour can be
tested without a browser.

Threading: viser runs sync callbacks on a thread pool, so they can overlap and arrive out of
order. Every public method changes the editable state only under ``self._lock`` (one
re-entrant lock, short sections, no planning inside it). Planning happens in the
:class:`Replanner` thread: latest edit wins, the GUI never waits.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

import planner_core as pc

from ._drags import DragLocks, DragVerdict
from ._edits import (
    DEFAULT_LIMITS,
    LIMIT_NAMES,
    MODES,
    OPTION_CHOICES,
    AutosaveRead,
    EditHistory,
    EditLabel,
    EditState,
    EditWaypoint,
    atomic_write_json,
    read_autosave,
)
from ._ghost import GHOST_DISTURBED, GhostSimulator, GhostView
from ._limits import LimitCheck, RobotLimits, check_limits
from ._playback import PlaybackClock
from ._preview import Previewer, preview_request
from ._replanner import PlanOutcome, Replanner
from ._robot import RobotGeometry
from ._view import PlanView, RobotPose

COALESCE_S = 1.0
"""Changes of the same control by the same tab closer than this are one undo step (a
slider drag, a held stepper)."""

CONTROL_DEBOUNCE_S = 0.35
"""Replan this long after a control stops changing (one drag, one replan)."""

MAX_YAW_RAD = 20 * math.pi
"""The yaw box accepts at most ten turns either way (a typo, not a plan)."""

PICK_RADIUS_PX = 20.0
"""A ground click this close to a waypoint (on screen) selects it instead of adding one."""

SCENE_SAMPLE_RATE_HZ = 50.0
"""``options.sample_rate`` of the scene's plan requests: enough for 30 Hz playback and plots."""

NARROW_GAP = EditState(
    waypoints=(
        EditWaypoint(0.0, 0.0, 0.0),
        EditWaypoint(0.8, 0.0, math.pi / 2),
        EditWaypoint(1.2, 0.0, math.pi / 2),
        EditWaypoint(2.0, 0.0, math.pi),
    ),
    limits=tuple((k, DEFAULT_LIMITS[k]) for k in LIMIT_NAMES),
    mode="box",
)
"""The scene's starting work when there is no autosave: the paper's narrow gap (§7)."""


@dataclasses.dataclass(frozen=True)
class Notice:
    """A notification the scene showed to every connected client."""

    title: str
    """Short headline, e.g. "Plan infeasible"."""
    body: str
    """What happened and why, for a person."""
    kind: str
    """"error", "warning" or "info"."""
    at: float
    """``time.time()`` when it was raised."""
    client_id: int | None = None
    """The one tab it was shown to (None: every tab)."""


class WarmPlanner:
    """``planner_core.plan`` warm-started from the previous good plan when the edit kept
    the waypoint count and mode (the time allocation then starts from its durations)."""

    def __init__(self) -> None:
        self._last: tuple[int, str, Any] | None = None

    def __call__(self, request: dict) -> Any:
        key = (len(request["waypoints"]), request.get("options", {}).get("velocity_constraint"))
        warm = self._last[2] if self._last is not None and self._last[:2] == key else None
        result = pc.plan(request, warm_start=warm)
        self._last = (*key, result)
        return result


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


def _start_note(path: Path | None, read: AutosaveRead | None) -> str | None:
    if path is None or read is None:
        return None if path is not None else "Autosave is off: edits are lost when the server stops."
    if read.state is not None:
        when = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(read.saved_at or 0))
        return (
            f"Restored {len(read.state.waypoints)} waypoints from the autosave {path} "
            f"(saved {when})."
        )
    if read.problem is not None:
        return (
            f"The autosave {path} could not be read ({read.problem}); it was kept as "
            f"{read.moved_to}. Started from the narrow gap."
        )
    return f"No autosave yet at {path}: started from the narrow gap. Edits are saved there."


class SceneController:
    """The scene's state and behaviour. Plain methods (``move_waypoint``, ``add_waypoint``,
    ``click_ground``, ``undo``, ``seek``, ...) are what the GUI callbacks call; tests call
    them directly. Subclasses draw by overriding the ``_render_*`` hooks."""

    def __init__(
        self,
        geometry: RobotGeometry,
        *,
        autosave_path: Path | None = None,
        initial_state: EditState | None = None,
        plan_fn: Callable[[dict], Any] | None = None,
        debounce_s: float = 0.05,
    ) -> None:
        self.geometry = geometry
        self.robot_limits = RobotLimits.from_model()
        """The robot's own limits (fall lean, motor torque, yaw-rate cap)."""
        self.limit_checks: tuple[LimitCheck, ...] = ()
        """The plan on screen against every limit (empty until the first plan)."""
        self.autosave_path = Path(autosave_path) if autosave_path is not None else None
        self._lock = threading.RLock()
        self._autosave_lock = threading.Lock()
        read = read_autosave(self.autosave_path) if initial_state is None else None
        restored = read.state if read is not None else None
        self.restored_from_autosave = restored is not None
        self.started_at = time.time()
        """When this scene started (a tab that reconnects after a restart is told)."""
        self.start_note: str | None = _start_note(self.autosave_path, read)
        """What the start restored (or could not), shown to every tab until the first edit."""
        self._history = EditHistory(initial_state or restored or NARROW_GAP)
        self._generation = 0
        self.view: PlanView | None = None
        """The last good plan on screen (None until the first plan arrives)."""
        self.last_error: str | None = None
        """Why the newest edit has no plan, or None if it has one."""
        self.failed_waypoints: frozenset[int] = frozenset()
        self.notices: list[Notice] = []
        self.selected: int | None = None
        self.insert_on_segment = False
        self.show_labels = True
        """Whether the waypoint labels are drawn."""
        self.click_adds = True
        self.plans_drawn = 0
        self.planning = False
        """True from an edit's submission until its plan is drawn or rejected."""
        self.last_edit_to_drawn_s: float | None = None
        """Seconds from the edit (drag end, click, button) to its plan drawn (debounce,
        planning and drawing)."""
        self.last_draw_s: float | None = None
        """Seconds spent drawing the last plan (scene nodes, plots, status)."""
        self.show_ghost = False
        """Whether the simulated (TVLQR) robot is shown beside the planned one."""
        self.ghost_disturbed = True
        """Simulate the ghost with model mismatch, sensor noise and a start offset."""
        self.ghost: GhostView | None = None
        """The simulation of the plan on screen (None until asked for and computed)."""
        self._result_for_view: dict[int, Any] = {}
        self.clock = PlaybackClock()
        """Playback time and state (under ``self._lock``)."""
        self._pose_dirty = True
        self.last_pose: RobotPose | None = None
        self.last_cfg: np.ndarray | None = None
        self._joint_names = tuple(mj.name for mj in geometry.moving_joints)
        self._ghost_sim = GhostSimulator(
            self._on_ghost_done, self._render_ghost_message, lambda v: self.view is v
        )
        self._replanner = Replanner(plan_fn or WarmPlanner(), self._on_outcome, debounce_s=debounce_s)
        self._actor = threading.local()
        self._last_control: tuple[tuple[str | None, int | None], float] | None = None
        self._good_state: EditState | None = None
        self.drags = DragLocks()
        self._drag_yaw: dict[tuple[int, int], float] = {}
        """Which tab holds which waypoint (under ``self._lock``)."""
        self._previewer = Previewer(self._on_preview)

    # ------------------------------------------------------------------ hooks

    def _render_edit(self) -> None:
        """The waypoint nodes and the panel show the current state (after any edit)."""

    def _render_waypoints(self) -> None:
        """The waypoint nodes show the current state (colours, failed ones)."""

    def _render_plan(self, view: PlanView) -> None:
        """Draw a new plan (path, plots)."""

    def _render_status(self) -> None:
        """Refresh the status text."""

    def _render_pose(
        self, pose: RobotPose, cfg: np.ndarray, ghost_pose: np.ndarray | None, *,
        update_slider: bool, update_cursor: bool,
    ) -> None:
        """Draw the robot (and the ghost) at one instant."""

    def _render_playing(self) -> None:
        """The play button shows whether playback runs."""

    def _render_ghost_visible(self, visible: bool) -> None:
        """Show or hide the ghost robot (and its trail)."""

    def _render_ghost_message(self, text: str) -> None:
        """The tracking folder's text."""

    def _broadcast(self, notice: Notice) -> None:
        """Show a notice to its client (or every connected client)."""

    def _render_preview(self, xy: np.ndarray | None) -> None:
        """Draw the provisional path (K, 2) during a drag; None removes it."""

    def _render_gizmo(self, index: int, xy: tuple[float, float]) -> None:
        """Put waypoint ``index``'s gizmo back at ``xy`` (after a refused drag)."""

    # ------------------------------------------------------------------ properties

    @property
    def state(self) -> EditState:
        """The current editable state (an immutable snapshot)."""
        with self._lock:
            return self._history.current

    @property
    def waypoints(self) -> tuple[EditWaypoint, ...]:
        return self.state.waypoints

    @property
    def generation(self) -> int:
        with self._lock:
            return self._generation

    @property
    def t_s(self) -> float:
        return self.clock.t_s

    @property
    def playing(self) -> bool:
        return self.clock.playing

    # ------------------------------------------------------------------ editing

    # ------------------------------------------------------------------ authors

    @contextlib.contextmanager
    def acting_as(self, client_id: int | None) -> Iterator[None]:
        """Attribute the edits made inside to tab ``client_id`` (thread-local)."""
        prev = getattr(self._actor, "id", None)
        self._actor.id = client_id
        try:
            yield
        finally:
            self._actor.id = prev

    @property
    def actor(self) -> int | None:
        """The tab whose callback is running in this thread (None: the server, a test)."""
        return getattr(self._actor, "id", None)

    @staticmethod
    def tab_name(client_id: int | None) -> str:
        return "server" if client_id is None else f"tab {client_id}"

    def _break_drags_if_structural(self, old: EditState, new: EditState) -> None:
        """Adding, deleting or restoring waypoints renumbers them: other tabs' drags end."""
        if len(old.waypoints) == len(new.waypoints):
            return
        for client, index in self.drags.break_all(self.actor):
            self._notify(
                "Drag interrupted",
                f"{self.tab_name(self.actor)} changed the waypoint set while you dragged "
                f"W{index}: your drag will not be applied.",
                "warning",
                client_id=client,
            )

    def _commit(
        self, new: EditState, *, what: str = "edit", replan: bool = True, control: str | None = None
    ) -> bool:
        """Make ``new`` the current state (undoable), autosave, resync, replan. Repeated
        changes of one ``control`` by one tab within :data:`COALESCE_S` are one undo step
        and one (debounced) replan."""
        with self._lock:
            old = self._history.current
            now = time.monotonic()
            key = (control, self.actor)
            last = self._last_control
            label = EditLabel(what, self.tab_name(self.actor))
            if control is not None and last is not None and last[0] == key and now - last[1] < COALESCE_S:
                changed = self._history.amend(new)
                if changed:
                    self._history.relabel(label)
            else:
                changed = self._history.push(new, label)
            if not changed:
                return False
            self._last_control = (key, now) if control is not None else None
            self._break_drags_if_structural(old, new)
            n = len(new.waypoints)
            if self.selected is not None and self.selected >= n:
                self.selected = n - 1
        self._after_state_change(
            replan=replan, debounce_s=CONTROL_DEBOUNCE_S if control is not None else None
        )
        return True

    def _after_state_change(self, *, replan: bool = True, debounce_s: float | None = None) -> None:
        self.start_note = None
        self._autosave()
        self._render_edit()
        if replan:
            self._schedule_replan(debounce_s=debounce_s)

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

    def replan(self) -> int:
        """Plan the current state now (the Replan button). Returns the generation."""
        return self._schedule_replan(debounce=False)

    def import_json(self, text: str | bytes) -> bool:
        """Load a waypoint set / request / scenario / exported plan (contract JSON)."""
        try:
            data = json.loads(text)
            new = EditState.from_json(data)
            pc.PlanRequest.from_dict(new.to_request())  # the contract's own checks, first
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
        self._commit(new, what=f"import {len(new.waypoints)} waypoints")
        self._notify("Imported", f"{len(new.waypoints)} waypoints, mode {new.mode}.", "info")
        return True

    def export_waypoints(self) -> dict:
        """The current waypoint set, limits and mode as a request in the contract format."""
        return self.state.to_request()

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

    # ------------------------------------------------------------------ ghost

    def set_show_ghost(self, show: bool, *, wait: bool = False) -> None:
        """Show or hide the simulated (TVLQR) robot. Simulates the plan on screen in the
        background when needed (``wait``: block until done, for tests)."""
        with self._lock:
            self.show_ghost = bool(show)
            view = self.view
        self._render_ghost_visible(
            bool(show) and self.ghost is not None and self.ghost.plan is view
        )
        if show and view is not None and (self.ghost is None or self.ghost.plan is not view):
            th = self._start_ghost_simulation(view)
            if wait and th is not None:
                th.join()
        self._pose_dirty = True

    def _start_ghost_simulation(self, view: PlanView) -> threading.Thread | None:
        result = self._result_for_view.get(id(view))
        if result is None:
            return None
        return self._ghost_sim.start(view, result, GHOST_DISTURBED if self.ghost_disturbed else None)

    def set_ghost_disturbed(self, on: bool) -> None:
        """Model mismatch + noise for the ghost on or off; resimulates if it is shown."""
        with self._lock:
            self.ghost_disturbed = bool(on)
            self.ghost = None
            show = self.show_ghost
        if show:
            self.set_show_ghost(True)

    def _on_ghost_done(self, ghost: GhostView) -> None:
        with self._lock:
            self.ghost = ghost
            self._pose_dirty = True
        self._render_ghost_visible(self.show_ghost and self.view is ghost.plan)
        self._render_ghost_message(ghost.summary())

    # ------------------------------------------------------------------ playback

    def play(self) -> None:
        with self._lock:
            self.clock.play(self.view.duration_s if self.view is not None else None)
        self._render_playing()

    def pause(self) -> None:
        with self._lock:
            self.clock.playing = False
            self._pose_dirty = True
        self._render_playing()
        self._apply_pose_now()

    def toggle_play(self) -> None:
        if self.playing:
            self.pause()
        else:
            self.play()

    def seek(self, t_s: float) -> None:
        """Put the robot at plan time ``t_s`` (clamped to the plan)."""
        with self._lock:
            self.clock.seek(t_s, self.view.duration_s if self.view is not None else 0.0)
            self._pose_dirty = True
        self._apply_pose_now()

    def set_speed_factor(self, factor: float) -> None:
        with self._lock:
            self.clock.set_speed_factor(factor)

    def set_loop(self, loop: bool) -> None:
        with self._lock:
            self.clock.loop = bool(loop)

    def _advance(self, dt_s: float) -> None:
        with self._lock:
            if not self.clock.playing or self.view is None:
                return
            stopped = self.clock.advance(dt_s, self.view.duration_s)
            self._pose_dirty = True
        if stopped:
            self._render_playing()

    def _apply_pose_now(self, *, update_slider: bool = True, update_cursor: bool = True) -> None:
        """Draw the robot at the current playback time."""
        with self._lock:
            view, t = self.view, self.clock.t_s
            self._pose_dirty = False
            ghost, show_ghost = self.ghost, self.show_ghost
        if view is None:
            w0 = self.state.waypoints[0]
            pose = RobotPose(0.0, w0.x_m, w0.y_m, w0.yaw_rad or 0.0, 0.0, np.zeros(4))
        else:
            pose = view.pose_at(t)
        cfg = self.geometry.joint_config(pose.lean_rad, pose.wheel_angle_rad, self.joint_names)
        ghost_pose = (
            ghost.pose_at(t) if ghost is not None and show_ghost and ghost.plan is view else None
        )
        self._render_pose(
            pose, cfg, ghost_pose, update_slider=update_slider, update_cursor=update_cursor
        )
        self.last_pose, self.last_cfg = pose, cfg

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The actuated joints, in the order the drawn URDF takes its configuration."""
        return self._joint_names

    # ------------------------------------------------------------------ planning

    def _schedule_replan(self, *, debounce: bool = True, debounce_s: float | None = None) -> int:
        with self._lock:
            self._generation += 1
            gen = self._generation
            req = self._history.current.to_request(sample_rate_hz=SCENE_SAMPLE_RATE_HZ)
            self.planning = True
        self._replanner.submit(gen, req, debounce=debounce, debounce_s=debounce_s)
        self._render_status()
        return gen

    def wait_idle(self, timeout: float = 60.0) -> bool:
        """Block until the newest edit's plan is drawn or rejected (tests, benchmarks)."""
        return self._replanner.wait_idle(timeout)

    def _on_outcome(self, outcome: PlanOutcome) -> None:
        if outcome.ok:
            try:
                response = outcome.result.to_json()
                view = PlanView.from_response(response, outcome.request, self.geometry)
            except Exception as exc:
                outcome = dataclasses.replace(outcome, result=None, error=exc)
            else:
                checks = check_limits(view, self.robot_limits)
                with self._lock:
                    self.view = view
                    if self._replanner.is_latest(outcome.generation):
                        self._good_state = self._history.current
                    self.limit_checks = checks
                    self.last_error = None
                    self.failed_waypoints = frozenset()
                    self.clock.t_s = min(self.clock.t_s, view.duration_s)
                    self._pose_dirty = True
                    self._result_for_view = {id(view): outcome.result}
                self._render_plan(view)
                if not self.drags.holders:
                    self._render_preview(None)
                if self.show_ghost:
                    self._render_ghost_visible(False)  # until the new plan is simulated
                    self._start_ghost_simulation(view)
                self._apply_pose_now()
                with self._lock:
                    if self._replanner.is_latest(outcome.generation):
                        self.planning = False
                self._render_waypoints()
                self._render_status()
                now = time.perf_counter()
                with self._lock:
                    self.plans_drawn += 1
                    self.last_edit_to_drawn_s = now - outcome.submitted_at
                    self.last_draw_s = now - outcome.finished_at
                return
        # Failure: say why, keep the last good plan on screen.
        err = outcome.error
        detail = str(err)
        failed: set[int] = set()
        for fe in getattr(err, "errors", ()) or ():
            parts = str(getattr(fe, "pointer", "")).split("/")
            if len(parts) >= 3 and parts[1] == "waypoints" and parts[2].isdigit():
                failed.add(int(parts[2]))
        title = {
            "infeasible": "Plan infeasible",
            "invalid_request": "Invalid edit",
            "deadline": "Planning timed out",
        }.get(getattr(getattr(err, "status", None), "value", ""), "Planning failed")
        with self._lock:
            self.last_error = f"{title}: {detail}"
            self.failed_waypoints = frozenset(failed)
            if self._replanner.is_latest(outcome.generation):
                self.planning = False
        if not self.drags.holders:
            self._render_preview(None)
        kept = "the last good plan is kept on screen" if self.view is not None else "no plan yet"
        reverted = self._revert_refused_limits(f"{title}: {detail}")
        if reverted:
            kept += f"; the limits went back to {reverted}"
        self._notify(title, f"{detail} — {kept}.", "error")
        self._render_waypoints()
        self._render_status()

    def _revert_refused_limits(self, why: str) -> str | None:
        """A limit edit the planner refused goes back to the limits of the plan on screen
        (an undoable step), so the controls never show a value the plan does not have."""
        with self._lock:
            good, cur = self._good_state, self._history.current
            if good is None or good.limits == cur.limits:
                return None
            if cur.replace(limits=good.limits) != good:
                return None  # more than the limits changed: keep the edit, say why
            self._history.push(good, EditLabel("revert refused limits", "planner"))
            self.last_error = f"{why} (reverted)"
            text = ", ".join(f"{k} {v:g}" for k, v in good.limits)
        self._autosave()
        self._render_edit()
        return text

    def status_extra(self) -> tuple[str, ...]:
        """More status lines (restores, drag locks, undo authors); under the lock."""
        out = []
        for index, client in sorted(self.drags.holders.items()):
            out.append(f"✋ W{index} is held by {self.tab_name(client)} (dragging)")
        u, r = self._history.undo_label, self._history.redo_label
        if u is not None or r is not None:
            out.append(
                "History (shared by all tabs): undo " + (str(u) if u else "—")
                + " · redo " + (str(r) if r else "—")
            )
        if self.start_note:
            out.append(f"_{self.start_note}_")
        return tuple(out)

    # ------------------------------------------------------------------ drags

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
                    "warning",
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
            return self._commit(st.replace(waypoints=tuple(wps)), what=what)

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

    # ------------------------------------------------------------------ notices, autosave

    def _notify(
        self, title: str, body: str, kind: str = "info", *, client_id: int | None = None
    ) -> None:
        notice = Notice(title, body, kind, time.time(), client_id)
        with self._lock:
            self.notices.append(notice)
            del self.notices[:-100]
        self._broadcast(notice)

    def _autosave(self) -> None:
        if self.autosave_path is None:
            return
        with self._autosave_lock:
            data = self.state.to_request()
            data["saved_by"] = "cmd-planner scene autosave"
            try:
                atomic_write_json(self.autosave_path, data)
            except OSError as exc:
                self._notify(
                    "Autosave failed", f"{self.autosave_path}: {exc.strerror or exc}", "warning"
                )

    def stop(self) -> None:
        self._previewer.stop()
        self._replanner.stop()
