"""(About 510 lines: the state, its one lock, the render hooks, the robot shown and the planning
outcomes stay together; editing, drags, playback and the ghost are already split out.)

The scene's controller (editing, drags, playback and the ghost are mixed in from :mod:`._editing`,
:mod:`._dragging`, :mod:`._playback` and :mod:`._ghost`):
the operator's edits, undo/redo, planning outcomes, playback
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
import math
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

import planner_core as pc

from ._dragging import DragMixin
from ._drags import DragLocks
from ._editing import EditingMixin
from ._edits import (
    DEFAULT_LIMITS,
    LIMIT_NAMES,
    AutosaveRead,
    EditHistory,
    EditLabel,
    EditState,
    EditWaypoint,
    atomic_write_json,
    read_autosave,
)
from ._ghost import GhostMixin, GhostSimulator, GhostView
from ._limits import LimitCheck, RobotLimits, check_limits
from ._playback import PlaybackClock, PlaybackMixin
from ._preview import Previewer
from ._replanner import PlanOutcome, Replanner
from ._robots import SceneRobots
from ._view import PlanView, RobotPose

COALESCE_S = 1.0
"""Changes of the same control by the same tab closer than this are one undo step (a
slider drag, a held stepper)."""

CONTROL_DEBOUNCE_S = 0.35
"""Replan this long after a control stops changing (one drag, one replan)."""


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
    """``planner_core.plan`` for the robot the request names, warm-started from the
    previous good plan when the edit kept the robot, the waypoint count and the mode (the
    time allocation then starts from its durations)."""

    def __init__(self, robots: SceneRobots | None = None) -> None:
        self._robots = robots if robots is not None else SceneRobots()
        self._last: tuple[str, int, str, Any] | None = None

    def __call__(self, request: dict) -> Any:
        model = self._robots.model_for(request)
        key = (model.name, len(request["waypoints"]),
               request.get("options", {}).get("velocity_constraint"))
        warm = self._last[3] if self._last is not None and self._last[:3] == key else None
        result = pc.plan(request, model=model, warm_start=warm)
        self._last = (*key, result)
        return result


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

class SceneController(EditingMixin, DragMixin, PlaybackMixin, GhostMixin):
    """The scene's state and behaviour. Plain methods (``move_waypoint``, ``add_waypoint``,
    ``click_ground``, ``undo``, ``seek``, ...) are what the GUI callbacks call; tests call
    them directly. Subclasses draw by overriding the ``_render_*`` hooks."""

    def __init__(
        self,
        robots: SceneRobots | None = None,
        *,
        autosave_path: Path | None = None,
        initial_state: EditState | None = None,
        plan_fn: Callable[[dict], Any] | None = None,
        debounce_s: float = 0.05,
    ) -> None:
        self.robots = robots if robots is not None else SceneRobots()
        """The robots the scene can show and plan for (a selector switches)."""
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
        start = initial_state or restored or NARROW_GAP
        if start.robot is not None and start.robot not in self.robots.models:
            self.start_note = (self.start_note or "") + (
                f" It was for robot {start.robot!r}, which this server does not load: "
                f"shown as {self.robots.default_name}.")
            start = start.replace(robot=None)
        self._history = EditHistory(start)
        self.robot_name = self.robots.resolve(start.robot)
        """The robot shown and planned for (the current state's, else the default)."""
        self.geometry = self.robots.geometry(self.robot_name)
        """How that robot's URDF is posed (its own wheel map)."""
        self.robot_limits = RobotLimits.from_model(self.robots.model(self.robot_name))
        """That robot's own limits (fall lean, motor torque, yaw-rate cap)."""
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
        self._joint_names = tuple(mj.name for mj in self.geometry.moving_joints)
        self._ghost_sim = GhostSimulator(
            self._on_ghost_done, self._render_ghost_message, lambda v: self.view is v,
            simulate_fn=lambda result, options=None: pc.simulate(result, options, model=result.model),
        )
        self._replanner = Replanner(
            plan_fn or WarmPlanner(self.robots), self._on_outcome, debounce_s=debounce_s
        )
        self._actor = threading.local()
        self._last_control: tuple[tuple[str | None, int | None], float] | None = None
        self._good_state: EditState | None = None
        self.drags = DragLocks()
        self._drag_yaw: dict[tuple[int, int], float] = {}
        """Which tab holds which waypoint (under ``self._lock``)."""
        self._previewer = Previewer(
            self._on_preview, lambda req: pc.plan(req, model=self.robots.model_for(req))
        )

    # ------------------------------------------------------------------ hooks

    def _render_edit(self) -> None:
        """The waypoint nodes and the panel show the current state (after any edit)."""

    def _render_waypoints(self) -> None:
        """The waypoint nodes show the current state (colours, failed ones)."""

    def _render_plan(self, view: PlanView) -> None:
        """Draw a new plan: path, plots (their cursor at the playback time) and the time
        slider."""

    def _render_status(self) -> None:
        """Refresh the status text."""

    def _render_pose(
        self, pose: RobotPose, cfg: np.ndarray, ghost_pose: np.ndarray | None, *,
        update_slider: bool, update_cursor: bool, joint_names: tuple[str, ...] = (),
    ) -> None:
        """Draw the robot (and the ghost) at one instant; ``cfg`` is in ``joint_names``
        order (the robot's whose pose it is)."""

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

    def _render_robot(self) -> None:
        """Draw :attr:`robot_name`'s URDF (after a robot switch, or undoing one)."""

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

    def _commit(
        self, new: EditState, *, what: str = "edit", replan: bool = True, control: str | None = None,
        final: bool = False,
    ) -> bool:
        """Make ``new`` the current state (undoable), autosave, resync, replan. Repeated
        changes of one ``control`` by one tab within :data:`COALESCE_S` are one undo step
        and one (debounced) replan. A ``final`` edit (a drag's release: nothing follows it)
        is planned at once, without the debounce."""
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
            replan=replan,
            debounce_s=0.0 if final else CONTROL_DEBOUNCE_S if control is not None else None,
        )
        return True

    def _after_state_change(self, *, replan: bool = True, debounce_s: float | None = None) -> None:
        self.start_note = None
        self._sync_robot()
        self._autosave()
        self._render_edit()
        if replan:
            self._schedule_replan(debounce_s=debounce_s)

    def _draw_batch(self) -> contextlib.AbstractContextManager[None]:
        """A context in which everything drawn reaches every tab as one update (viser's
        ``atomic()`` in the scene): one redraw per plan in the browser, not one per node."""
        return contextlib.nullcontext()
    def _sync_robot(self) -> None:
        """Show the robot the current state names, if it is not the one shown."""
        with self._lock:
            name = self.robots.resolve(self._history.current.robot)
            if name == self.robot_name:
                return
            self.robot_name = name
            self.geometry = self.robots.geometry(name)
            self.robot_limits = RobotLimits.from_model(self.robots.model(name))
            self.ghost = None
            self._pose_dirty = True
        self._render_robot()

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
            req["robot"] = self.robot_name  # the response then says which robot it is for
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
                name = self.robots.resolve(outcome.request.get("robot"))
                view = PlanView.from_response(response, outcome.request, self.robots.geometry(name))
            except Exception as exc:
                outcome = dataclasses.replace(outcome, result=None, error=exc)
            else:
                checks = check_limits(view, RobotLimits.from_model(self.robots.model(name)))
                with self._lock:
                    self.view = view
                    if self._replanner.is_latest(outcome.generation):
                        self._good_state = self._history.current
                    self.limit_checks = checks
                    self.last_error = None
                    self.failed_waypoints = frozenset()
                    self.clock.t_s = min(self.clock.t_s, view.duration_s)
                    # Not marked dirty for the playback thread: the pose is drawn in
                    # the plan's batch below, and a tick in between would send the
                    # pose and the five charts again outside it (one more window,
                    # one more frame in the browser).
                    self._result_for_view = {id(view): outcome.result}
                with self._draw_batch():
                    self._render_plan(view)
                    if not self.drags.holders:
                        self._render_preview(None)
                    if self.show_ghost:
                        self._render_ghost_visible(False)  # until the new plan is simulated
                        self._start_ghost_simulation(view)
                    # The plan's hook already set the slider and the charts (their
                    # cursor included) at this time: the pose alone, not the five
                    # charts' data computed and queued a second time.
                    self._apply_pose_now(update_slider=False, update_cursor=False)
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
