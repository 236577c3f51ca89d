"""The interactive 3D scene: the robot from its URDF animated along the plan, the plan's
geometry and plots, and waypoint editing that replans in the background.

Threading model
---------------
- viser runs sync callbacks on a thread pool: they can overlap and arrive out of order.
  Every callback is a thin wrapper over a plain method of :class:`PlannerScene`, and those
  methods change the editable state only under ``self._lock`` (one lock, short sections,
  no planning inside it).
- Planning happens in :class:`ReplanWorker`'s thread: latest edit wins, superseded plans
  are discarded, the GUI never waits.
- Playback runs in its own thread at ``anim_rate_hz`` (30 Hz default, 50 Hz at most: an
  unthrottled loop starves viser's network thread).
- Programmatic GUI updates (the animation moving the scrub slider, a selection filling
  the yaw box) are marked thread-locally so their callbacks are ignored: no feedback loops.

All scene nodes and GUI elements live in ``server.scene`` / ``server.gui`` and are shared
by every browser tab (late joiners get them replayed), so all tabs show the same state.
"""

from __future__ import annotations

import asyncio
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
import viser
from viser.extras import ViserUrdf

from ._edits import (
    DEFAULT_LIMITS,
    LIMIT_NAMES,
    MODES,
    OPTION_CHOICES,
    EditHistory,
    EditState,
    EditWaypoint,
    atomic_write_json,
    load_autosave,
)
from ._robot import RobotGeometry, load_geometry
from ._view import PlanView, RobotPose
from ._worker import PlanOutcome, ReplanWorker

MAX_ANIM_RATE_HZ = 50.0
"""Never animate faster than this (VISER.md: delivery tops out near 60 batches/s)."""

SCENE_SAMPLE_RATE_HZ = 50.0
"""``options.sample_rate`` of the scene's plan requests: enough for 30 Hz playback and plots."""

LIMIT_RANGES = {
    "speed": (0.05, 3.0, 0.05, "Speed (m/s)"),
    "yaw_rate": (0.1, 10.0, 0.1, "Yaw rate (rad/s)"),
    "accel": (0.05, 5.0, 0.05, "Accel (m/s²)"),
    "yaw_accel": (0.1, 20.0, 0.1, "Yaw accel (rad/s²)"),
}
"""GUI slider ranges per limit: (min, max, step, label)."""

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

COLOUR_FIXED_YAW = (40, 90, 220)
COLOUR_FREE_YAW = (240, 150, 30)
COLOUR_SELECTED = (250, 215, 0)
COLOUR_FAILED = (220, 30, 30)
COLOUR_FLAT_PATH = (170, 170, 205)
COLOUR_YAW_ARROW = (60, 60, 60)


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


class _WarmPlanner:
    """``planner_core.plan`` warm-started from the previous good plan when the edit kept
    the waypoint count and mode (the time allocation then starts from its durations)."""

    def __init__(self) -> None:
        self._last: tuple[int, str, Any] | None = None

    def __call__(self, request: dict) -> Any:
        import planner_core

        key = (len(request["waypoints"]), request.get("options", {}).get("velocity_constraint"))
        warm = self._last[2] if self._last is not None and self._last[:2] == key else None
        result = planner_core.plan(request, warm_start=warm)
        self._last = (*key, result)
        return result


def _ground_hit(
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


def _wxyz_z(yaw: float) -> tuple[float, float, float, float]:
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def _simulate_fn() -> Callable[[Any], Any] | None:
    """``planner_core.simulate`` if the tracking simulation is available."""
    try:
        import planner_core

        fn = getattr(planner_core, "simulate", None)
        if fn is None:
            from planner_core._simulate import simulate as fn
        return fn
    except ImportError:
        return None


@dataclasses.dataclass(frozen=True)
class GhostView:
    """The closed-loop (TVLQR) simulation of one plan, for the ghost robot."""

    plan: PlanView
    """The plan that was tracked."""
    t_s: np.ndarray
    """Controller instants, seconds, (M,)."""
    pose: np.ndarray
    """Simulated (x, y, yaw, lean) at those instants, (M, 4): m, m, rad, rad."""
    rms_position_error_m: float
    """RMS tracking error of the base position, metres."""
    status: str
    """The simulation's status."""

    def pose_at(self, t: float) -> np.ndarray:
        return np.array([np.interp(t, self.t_s, self.pose[:, i]) for i in range(4)])


def _slider_max(duration_s: float) -> float:
    """The scrub slider's end: the duration rounded up to 0.01 s (a readable label)."""
    return max(math.ceil(duration_s * 100 - 1e-9) / 100, 0.01)


class PlannerScene:
    """The scene's state and behaviour. Plain methods (``move_waypoint``, ``add_waypoint``,
    ``click_ground``, ``undo``, ``seek``, ...) are what the GUI callbacks call; tests call
    them directly."""

    def __init__(
        self,
        server: viser.ViserServer,
        *,
        urdf_path: Path | None = None,
        autosave_path: Path | None = None,
        initial_state: EditState | None = None,
        plan_fn: Callable[[dict], Any] | None = None,
        anim_rate_hz: float = 30.0,
        debounce_s: float = 0.05,
    ) -> None:
        self.server = server
        self.geometry: RobotGeometry = load_geometry(urdf_path)
        self.autosave_path = Path(autosave_path) if autosave_path is not None else None
        self.anim_rate_hz = float(min(max(anim_rate_hz, 1.0), MAX_ANIM_RATE_HZ))

        self._lock = threading.RLock()
        self._draw_lock = threading.Lock()
        self._autosave_lock = threading.Lock()
        self._quiet = threading.local()
        restored = load_autosave(self.autosave_path)
        self.restored_from_autosave = restored is not None and initial_state is None
        start = initial_state or restored or NARROW_GAP
        self._history = EditHistory(start)
        self._generation = 0
        self.view: PlanView | None = None
        """The last good plan on screen (None until the first plan arrives)."""
        self.last_error: str | None = None
        """Why the newest edit has no plan, or None if it has one."""
        self.failed_waypoints: frozenset[int] = frozenset()
        self.notices: list[Notice] = []
        self.selected: int | None = None
        self.insert_on_segment = False
        self.click_adds = True
        self.plans_drawn = 0
        self.last_edit_to_drawn_s: float | None = None
        """Seconds from the edit (drag end, click, button) to its plan drawn (debounce,
        planning and drawing)."""
        self.last_draw_s: float | None = None
        """Seconds spent drawing the last plan (scene nodes, plots, status)."""
        self.show_ghost = False
        """Whether the simulated (TVLQR) robot is shown beside the planned one."""
        self.ghost: GhostView | None = None
        """The simulation of the plan on screen (None until asked for and computed)."""
        self._ghost_busy = threading.Lock()
        self._result_for_view: dict[int, Any] = {}
        self.anim_frames = 0
        """Robot poses sent by the playback thread."""
        self.anim_thread_cpu_s = 0.0
        """CPU time used by the playback thread, seconds."""
        self.last_pose: RobotPose | None = None
        self.last_cfg: np.ndarray | None = None

        # Playback state (under self._lock).
        self.t_s = 0.0
        self.playing = False
        self.speed_factor = 1.0
        self.loop = True
        self._pose_dirty = True
        self._node_click_at: dict[int, float] = {}

        self._build_scene()
        self._build_gui()
        self._sync_waypoint_nodes()
        self._sync_gui_from_state()
        self._apply_pose_now()

        self._worker = ReplanWorker(
            plan_fn or _WarmPlanner(), self._on_outcome, debounce_s=debounce_s
        )
        self._stop = threading.Event()
        self._anim_thread = threading.Thread(
            target=self._anim_loop, name="scene-playback", daemon=True
        )
        self._anim_thread.start()
        self._schedule_replan(debounce=False)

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

    # ------------------------------------------------------------------ editing

    def _commit(self, new: EditState, *, replan: bool = True) -> bool:
        """Make ``new`` the current state (undoable), autosave, resync, replan."""
        with self._lock:
            changed = self._history.push(new)
            if not changed:
                return False
            n = len(new.waypoints)
            if self.selected is not None and self.selected >= n:
                self.selected = n - 1
        self._after_state_change(replan=replan)
        return True

    def _after_state_change(self, *, replan: bool = True) -> None:
        self._autosave()
        self._sync_waypoint_nodes()
        self._sync_gui_from_state()
        if replan:
            self._schedule_replan()

    def move_waypoint(self, index: int, x_m: float, y_m: float) -> bool:
        """Move waypoint ``index`` on the ground (what a gizmo drag end does)."""
        with self._lock:
            st = self._history.current
            if not 0 <= index < len(st.waypoints):
                return False
            wps = list(st.waypoints)
            wps[index] = dataclasses.replace(wps[index], x_m=float(x_m), y_m=float(y_m))
            return self._commit(st.replace(waypoints=tuple(wps)))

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
                self._sync_gui_from_state()
                return False
            if yaw_rad is not None and not math.isfinite(yaw_rad):
                return False
            wps = list(st.waypoints)
            wps[index] = dataclasses.replace(
                wps[index], yaw_rad=None if yaw_rad is None else float(yaw_rad)
            )
            return self._commit(st.replace(waypoints=tuple(wps)))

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
            self._commit(st.replace(waypoints=tuple(wps)))
            self.selected = index
        self._sync_waypoint_nodes()
        self._sync_gui_from_state()
        return index

    def click_ground(
        self,
        ray_origin: tuple[float, float, float],
        ray_direction: tuple[float, float, float],
        *,
        insert: bool | None = None,
    ) -> int | None:
        """A click in the 3D view: add a waypoint where the ray meets the ground.
        Returns the new waypoint's index, or None if the ray misses the ground or clicking
        to add is switched off."""
        if not self.click_adds:
            return None
        hit = _ground_hit(ray_origin, ray_direction)
        if hit is None:
            return None
        return self.add_waypoint(hit[0], hit[1], insert=insert)

    def delete_waypoint(self, index: int) -> bool:
        """Delete waypoint ``index`` (at least two must remain)."""
        with self._lock:
            st = self._history.current
            if not 0 <= index < len(st.waypoints):
                return False
            if len(st.waypoints) <= 2:
                self._notify("Cannot delete", "A plan needs at least two waypoints.", "warning")
                return False
            wps = list(st.waypoints)
            del wps[index]
            if index == 0 and wps[0].yaw_rad is None:
                # The new start pose needs a yaw: keep the deleted start's.
                wps[0] = dataclasses.replace(wps[0], yaw_rad=st.waypoints[0].yaw_rad)
            ok = self._commit(st.replace(waypoints=tuple(wps)))
            self.selected = None if not wps else min(index, len(wps) - 1)
        self._sync_waypoint_nodes()
        self._sync_gui_from_state()
        return ok

    def delete_selected(self) -> bool:
        with self._lock:
            sel = self.selected
        return sel is not None and self.delete_waypoint(sel)

    def select(self, index: int | None) -> None:
        """Select waypoint ``index`` (None: no selection) for the yaw controls and delete."""
        with self._lock:
            n = len(self._history.current.waypoints)
            self.selected = index if index is not None and 0 <= index < n else None
        self._sync_waypoint_nodes()
        self._sync_gui_from_state()

    def set_limit(self, name: str, value: float) -> bool:
        """Set one of the four limits (SI units) and replan."""
        if name not in LIMIT_NAMES or not (
            isinstance(value, (int, float)) and math.isfinite(value) and value > 0
        ):
            return False
        with self._lock:
            st = self._history.current
            lim = st.limits_dict
            lim[name] = float(value)
            return self._commit(st.replace(limits=tuple((k, lim[k]) for k in LIMIT_NAMES)))

    def set_option(self, name: str, value: str) -> bool:
        """Set ``options.speed_limit`` (per_axis / isotropic) or ``options.accel_limit``
        (allocation / guaranteed) and replan."""
        if value not in OPTION_CHOICES.get(name, ()):
            return False
        with self._lock:
            return self._commit(self._history.current.with_option(name, value))

    def set_mode(self, mode: str) -> bool:
        """Set the velocity-constraint mode (box / monotone / sdsos / dsos / none) and replan."""
        if mode not in MODES:
            return False
        with self._lock:
            return self._commit(self._history.current.replace(mode=mode))

    def undo(self) -> bool:
        return self._step_history(self._history.undo)

    def redo(self) -> bool:
        return self._step_history(self._history.redo)

    def _step_history(self, step: Any) -> bool:
        """Undo or redo; a selection past the end of the restored waypoints is dropped."""
        with self._lock:
            ok = step()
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
        except (ValueError, UnicodeDecodeError) as exc:
            self._notify(
                "Import failed", f"Not a waypoint set in the contract format: {exc}", "error"
            )
            return False
        with self._lock:
            self.selected = None
        self._commit(new)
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

    def set_show_ghost(self, show: bool, *, wait: bool = False) -> None:
        """Show or hide the simulated (TVLQR) robot. Simulates the plan on screen in the
        background when needed (``wait``: block until done, for tests)."""
        with self._lock:
            self.show_ghost = bool(show)
            view = self.view
        self._ghost_root.visible = bool(show) and self.ghost is not None and self.ghost.plan is view
        if show and view is not None and (self.ghost is None or self.ghost.plan is not view):
            th = self._start_ghost_simulation(view)
            if wait and th is not None:
                th.join()
        self._pose_dirty = True

    def _start_ghost_simulation(self, view: PlanView) -> threading.Thread | None:
        fn = _simulate_fn()
        result = self._result_for_view.get(id(view))
        if fn is None or result is None:
            return None

        def run() -> None:
            with self._ghost_busy:
                if self.view is not view:
                    return  # superseded by a newer plan
                self._ghost_md.content = "simulating…"
                try:
                    sim = fn(result)
                except Exception as exc:
                    self._ghost_md.content = f"simulation failed: {exc}"
                    return
                st = np.asarray(sim.state)
                ghost = GhostView(
                    view,
                    np.asarray(sim.t_s),
                    st[:, :4].copy(),
                    float(sim.rms_position_error_m),
                    getattr(sim.status, "value", str(sim.status)),
                )
                with self._lock:
                    self.ghost = ghost
                    self._pose_dirty = True
                self._ghost_root.visible = self.show_ghost and self.view is view
                self._ghost_md.content = (
                    f"TVLQR tracking: {ghost.status}, RMS position error "
                    f"{1e3 * ghost.rms_position_error_m:.1f} mm"
                )

        th = threading.Thread(target=run, name="scene-ghost", daemon=True)
        th.start()
        return th

    # ------------------------------------------------------------------ playback

    def play(self) -> None:
        with self._lock:
            if self.view is not None and self.t_s >= self.view.duration_s - 1e-9:
                self.t_s = 0.0
            self.playing = True
        self._sync_play_button()

    def pause(self) -> None:
        with self._lock:
            self.playing = False
            self._pose_dirty = True
        self._sync_play_button()
        self._apply_pose_now()

    def toggle_play(self) -> None:
        if self.playing:
            self.pause()
        else:
            self.play()

    def seek(self, t_s: float) -> None:
        """Put the robot at plan time ``t_s`` (clamped to the plan)."""
        with self._lock:
            dur = self.view.duration_s if self.view is not None else 0.0
            self.t_s = float(min(max(t_s, 0.0), dur))
            self._pose_dirty = True
        self._apply_pose_now()

    def set_speed_factor(self, factor: float) -> None:
        with self._lock:
            self.speed_factor = float(min(max(factor, 0.05), 10.0))

    def set_loop(self, loop: bool) -> None:
        with self._lock:
            self.loop = bool(loop)

    def _advance(self, dt_s: float) -> None:
        with self._lock:
            if not self.playing or self.view is None:
                return
            dur = self.view.duration_s
            t = self.t_s + dt_s * self.speed_factor
            if t > dur:
                if self.loop and dur > 0:
                    t = t % dur
                else:
                    t = dur
                    self.playing = False
                    self._sync_play_button()
            self.t_s = t
            self._pose_dirty = True

    def _anim_loop(self) -> None:
        period = 1.0 / self.anim_rate_hz
        last = time.perf_counter()
        next_tick = last
        slider_every = max(1, round(self.anim_rate_hz / 10))  # the slider at ~10 Hz
        cursor_every = max(1, round(self.anim_rate_hz / 4))  # plot cursors at ~4 Hz
        tick = 0
        while not self._stop.is_set():
            now = time.perf_counter()
            self._advance(now - last)
            last = now
            with self._lock:
                dirty, playing = self._pose_dirty, self.playing
            if dirty:
                try:
                    self._apply_pose_now(
                        update_slider=(tick % slider_every == 0) or not playing,
                        update_cursor=(tick % cursor_every == 0) or not playing,
                    )
                except Exception:
                    if self._stop.is_set():
                        return
                    import traceback

                    traceback.print_exc()
                self.anim_frames += 1
            tick += 1
            self.anim_thread_cpu_s = time.thread_time()
            next_tick += period
            sleep = next_tick - time.perf_counter()
            if sleep < 0:  # fell behind: do not try to catch up with a burst
                next_tick = time.perf_counter()
                sleep = 0.0
            self._stop.wait(sleep)

    def _apply_pose_now(self, *, update_slider: bool = True, update_cursor: bool = True) -> None:
        """Draw the robot at the current playback time (one atomic batch)."""
        with self._lock:
            view, t = self.view, self.t_s
            self._pose_dirty = False
        if view is None:
            w0 = self.state.waypoints[0]
            pose = RobotPose(0.0, w0.x_m, w0.y_m, w0.yaw_rad or 0.0, 0.0, np.zeros(4))
        else:
            pose = view.pose_at(t)
        cfg = self.geometry.joint_config(pose.lean_rad, pose.wheel_angle_rad, self._joint_names)
        with self.server.atomic():
            self._robot_root.position = (pose.x_m, pose.y_m, self.geometry.ground_offset_m)
            self._robot_root.wxyz = pose.wxyz()
            if self._joint_frames is not None:
                for k, mj, handle in self._joint_frames:
                    handle.wxyz = mj.child_wxyz(float(cfg[k]))
            else:
                self._urdf.update_cfg(cfg)
            ghost = self.ghost
            if ghost is not None and self.show_ghost and ghost.plan is view:
                g = ghost.pose_at(t)
                self._ghost_root.position = (g[0], g[1], self.geometry.ground_offset_m)
                self._ghost_root.wxyz = _wxyz_z(g[2])
                if self._ghost_lean is not None:
                    lean_mj = next(
                        mj
                        for mj in self.geometry.moving_joints
                        if mj.name == self.geometry.lean_joint
                    )
                    self._ghost_lean.wxyz = lean_mj.child_wxyz(self.geometry.lean_axis_sign * g[3])
        self.last_pose, self.last_cfg = pose, cfg
        if update_slider:
            with self._programmatic():
                if view is not None and self._time_slider.max != _slider_max(view.duration_s):
                    self._time_slider.max = _slider_max(view.duration_s)
                self._time_slider.value = min(pose.t_s, self._time_slider.max)
        if update_cursor and view is not None:
            self._update_plots(view, pose.t_s)

    @contextlib.contextmanager
    def _programmatic(self) -> Iterator[None]:
        prev = getattr(self._quiet, "on", False)
        self._quiet.on = True
        try:
            yield
        finally:
            self._quiet.on = prev

    def _is_programmatic(self) -> bool:
        return getattr(self._quiet, "on", False)

    # ------------------------------------------------------------------ planning

    def _schedule_replan(self, *, debounce: bool = True) -> int:
        with self._lock:
            self._generation += 1
            gen = self._generation
            req = self._history.current.to_request(sample_rate_hz=SCENE_SAMPLE_RATE_HZ)
        self._worker.submit(gen, req, debounce=debounce)
        self._set_status_line("planning…")
        return gen

    def wait_idle(self, timeout: float = 60.0) -> bool:
        """Block until the newest edit's plan is drawn or rejected (tests, benchmarks)."""
        return self._worker.wait_idle(timeout)

    def _on_outcome(self, outcome: PlanOutcome) -> None:
        if outcome.ok:
            try:
                response = outcome.result.to_json()
                view = PlanView.from_response(response, outcome.request, self.geometry)
            except Exception as exc:
                outcome = dataclasses.replace(outcome, result=None, error=exc)
            else:
                with self._lock:
                    self.view = view
                    self.last_error = None
                    self.failed_waypoints = frozenset()
                    self.t_s = min(self.t_s, view.duration_s)
                    self._pose_dirty = True
                with self._lock:
                    self._result_for_view = {id(view): outcome.result}
                self._draw_plan(view)
                if self.show_ghost:
                    self._ghost_root.visible = False  # until the new plan is simulated
                    self._start_ghost_simulation(view)
                self._apply_pose_now()
                self._sync_waypoint_nodes()
                self._update_status()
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
        kept = "the last good plan is kept on screen" if self.view is not None else "no plan yet"
        self._notify(title, f"{detail} — {kept}.", "error")
        self._sync_waypoint_nodes()
        self._update_status()

    # ------------------------------------------------------------------ notifications, autosave

    def _notify(self, title: str, body: str, kind: str = "info") -> None:
        notice = Notice(title, body, kind, time.time())
        with self._lock:
            self.notices.append(notice)
            del self.notices[:-100]
        color = {"error": "red", "warning": "yellow", "info": "blue"}.get(kind, "blue")
        for client in list(self.server.get_clients().values()):
            with contextlib.suppress(Exception):  # a client that just left
                client.add_notification(
                    title, body, color=color, auto_close_seconds=10.0 if kind != "error" else 15.0
                )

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

    # ------------------------------------------------------------------ scene construction

    def _build_scene(self) -> None:
        s = self.server.scene
        s.set_up_direction("+z")
        s.add_grid("/ground", width=12.0, height=12.0, plane="xy", cell_size=0.25, section_size=1.0)
        self._robot_root = s.add_frame("/robot", show_axes=False)
        self._urdf = ViserUrdf(self.server, Path(self.geometry.urdf_path), root_node_name="/robot")
        # The simulated (TVLQR) robot: a translucent copy, hidden until asked for.
        self._ghost_root = s.add_frame("/ghost", show_axes=False, visible=False)
        self._ghost_urdf = ViserUrdf(
            self.server,
            Path(self.geometry.urdf_path),
            root_node_name="/ghost",
            mesh_color_override=(0.55, 0.85, 0.55, 0.35),
        )
        self._ghost_lean = s.get_handle_by_name(
            "/ghost/visual/"
            + next(
                mj.child_path
                for mj in self.geometry.moving_joints
                if mj.name == self.geometry.lean_joint
            )
        )
        self._joint_names = tuple(self._urdf.get_actuated_joint_names())
        # Pose the lean and wheel frames directly (5 rotations) instead of running the
        # URDF's forward kinematics every frame; fixed joints never move.
        self._joint_frames = []
        for mj in self.geometry.moving_joints:
            handle = s.get_handle_by_name(f"/robot/visual/{mj.child_path}")
            if handle is None:
                self._joint_frames = None
                break
            self._joint_frames.append((self._joint_names.index(mj.name), mj, handle))
        self._wp_handles: list[dict[str, Any]] = []
        self.server.initial_camera.position = (0.9, -3.3, 2.5)
        self.server.initial_camera.look_at = (1.6, 0.2, 0.4)

        @s.on_click()
        async def _(event: viser.SceneClickEvent) -> None:
            await self._on_scene_click(event, insert=None)

        @s.on_click(modifier="shift")
        async def _(event: viser.SceneClickEvent) -> None:
            await self._on_scene_click(event, insert=True)

    async def _on_scene_click(self, event: viser.SceneClickEvent, *, insert: bool | None) -> None:
        # Async so that it runs in order after a waypoint sphere's click (also async):
        # a click that selected a waypoint must not also add one.
        if time.monotonic() - self._node_click_at.get(event.client_id, -1.0) < 0.5:
            return
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(
            None, lambda: self.click_ground(event.ray_origin, event.ray_direction, insert=insert)
        )

    def _sync_waypoint_nodes(self) -> None:
        """Create, update or remove the waypoint spheres, labels, yaw marks and gizmos."""
        with self._lock:
            wps = self._history.current.waypoints
            sel, failed = self.selected, self.failed_waypoints
        with self._draw_lock:
            s = self.server.scene
            while len(self._wp_handles) > len(wps):
                h = self._wp_handles.pop()
                h["gizmo"].remove()
            for i, w in enumerate(wps):
                if i >= len(self._wp_handles):
                    self._wp_handles.append(self._make_waypoint_nodes(i))
                h = self._wp_handles[i]
                free = w.yaw_rad is None
                key = (w, i == sel, i in failed)
                if h.get("key") == key:
                    continue
                h["key"] = key
                h["gizmo"].position = (w.x_m, w.y_m, 0.0)
                colour = (
                    COLOUR_FAILED
                    if i in failed
                    else COLOUR_SELECTED
                    if i == sel
                    else (COLOUR_FREE_YAW if free else COLOUR_FIXED_YAW)
                )
                h["sphere"].color = colour
                yaw_txt = "free yaw" if free else f"{math.degrees(w.yaw_rad):.0f}°"
                h["label"].text = f"W{i} · {yaw_txt}"
                h["yaw"] = s.add_line_segments(
                    f"/waypoints/wp_{i}/yaw", *self._yaw_mark(w), thickness=0.012
                )

    def _yaw_mark(self, w: EditWaypoint) -> tuple[np.ndarray, np.ndarray]:
        """A fixed yaw: an arrow along x_b. A free yaw: a dashed ring."""
        if w.yaw_rad is None:
            angles = np.linspace(0, 2 * math.pi, 25)
            pts = np.column_stack([0.13 * np.cos(angles), 0.13 * np.sin(angles), np.full(25, 0.01)])
            segs = np.stack([pts[0:-1:2], pts[1::2]], axis=1)
            return segs, np.array(COLOUR_FREE_YAW, dtype=np.uint8)
        d = np.array([math.cos(w.yaw_rad), math.sin(w.yaw_rad), 0.0])
        side = np.array([-d[1], d[0], 0.0])
        z = np.array([0.0, 0.0, 0.01])
        tip = z + 0.25 * d
        segs = np.array(
            [[z, tip], [tip, tip - 0.07 * d + 0.05 * side], [tip, tip - 0.07 * d - 0.05 * side]]
        )
        return segs, np.array(COLOUR_FIXED_YAW, dtype=np.uint8)

    def _make_waypoint_nodes(self, i: int) -> dict[str, Any]:
        s = self.server.scene
        gizmo = s.add_transform_controls(
            f"/waypoints/wp_{i}",
            scale=0.35,
            active_axes=(True, True, False),
            disable_rotations=True,
            depth_test=False,
        )
        sphere = s.add_icosphere(
            f"/waypoints/wp_{i}/sphere",
            radius=0.05,
            color=COLOUR_FIXED_YAW,
            subdivisions=2,
            position=(0.0, 0.0, 0.05),
        )
        label = s.add_label(f"/waypoints/wp_{i}/label", f"W{i}", position=(0.0, 0.0, 0.16))

        @gizmo.on_update
        def _(event: viser.TransformControlsEvent) -> None:
            if event.phase == "end":
                pos = event.target.position
                self.move_waypoint(i, float(pos[0]), float(pos[1]))

        @sphere.on_click
        async def _(event: Any) -> None:
            self._node_click_at[event.client_id] = time.monotonic()
            loop = asyncio.get_running_loop()
            await loop.run_in_executor(None, lambda: self.select(i))

        return {"gizmo": gizmo, "sphere": sphere, "label": label}

    def _draw_plan(self, view: PlanView) -> None:
        s = self.server.scene
        limits = view.request.get("limits", {})
        speed = float(limits.get("speed", DEFAULT_LIMITS["speed"]))
        seg, cols = view.path_segments(speed)
        with self._draw_lock, self.server.atomic():
            self._path = s.add_line_segments("/plan/path", seg, cols, thickness=0.02)
            self._flat_path = s.add_line_segments(
                "/plan/flat_path",
                view.flat_segments(),
                np.array(COLOUR_FLAT_PATH, dtype=np.uint8),
                thickness=0.008,
            )
            self._yaw_arrows = s.add_line_segments(
                "/plan/yaw_arrows",
                view.yaw_arrows(),
                np.array(COLOUR_YAW_ARROW, dtype=np.uint8),
                thickness=0.01,
            )
        with self._programmatic():
            self._time_slider.max = _slider_max(view.duration_s)
        self._plot_base = view.plot_series(limits or DEFAULT_LIMITS, self.geometry.torque_limits_Nm)
        self._update_plots(view, self.t_s)

    # ------------------------------------------------------------------ GUI

    def _build_gui(self) -> None:
        g = self.server.gui
        g.configure_theme(control_width="large")
        self._status_md = g.add_markdown("**CMD planner** — starting…")
        self._status_line = ""

        with g.add_folder("Playback"):
            self._play_button = g.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
            self._time_slider = g.add_slider(
                "Time (s)", min=0.0, max=1.0, step=0.01, initial_value=0.0
            )
            self._speed_slider = g.add_slider(
                "Speed ×", min=0.1, max=3.0, step=0.1, initial_value=1.0
            )
            self._loop_box = g.add_checkbox("Loop", initial_value=True)

        with g.add_folder("Waypoints"):
            self._sel_dropdown = g.add_dropdown("Selected", ["none"], initial_value="none")
            self._yaw_number = g.add_number("Yaw (deg)", 0.0, step=1.0)
            self._free_yaw_box = g.add_checkbox("Free yaw", initial_value=False)
            self._delete_button = g.add_button("Delete selected", icon=viser.Icon.TRASH)
            self._click_adds_box = g.add_checkbox("Click ground adds waypoint", initial_value=True)
            self._insert_box = g.add_checkbox(
                "Insert on nearest segment",
                initial_value=False,
                hint="Or hold Shift while clicking the ground",
            )
            buttons = g.add_button_group("Edit", ("Undo", "Redo"))
            self._undo_redo = buttons

        with g.add_folder("Tracking", expand_by_default=False):
            self._ghost_box = g.add_checkbox(
                "Show simulated robot",
                initial_value=False,
                disabled=_simulate_fn() is None,
                hint="The plan tracked by TVLQR on the full nonlinear model, as a translucent ghost",
            )
            self._ghost_md = g.add_markdown("")

        with g.add_folder("Plan"):
            self._mode_dropdown = g.add_dropdown("Constraint", MODES, initial_value="box")
            self._option_dropdowns = {
                name: g.add_dropdown(label, OPTION_CHOICES[name], initial_value=OPTION_CHOICES[name][0], hint=hint)
                for name, label, hint in (
                    ("speed_limit", "Speed limit", "per_axis: |Ṡ1|, |Ṡ2| ≤ speed (the paper); isotropic: ‖(Ṡ1, Ṡ2)‖ ≤ speed"),
                    ("accel_limit", "Accel limit", "allocation: a time-allocation knob (the paper); guaranteed: |S̈| ≤ accel certified"),
                )
            }
            self._replan_button = g.add_button("Replan", icon=viser.Icon.REFRESH)
            self._limit_sliders: dict[str, Any] = {}
            for name in LIMIT_NAMES:
                # A viser slider carries its own number box: drag or type.
                lo, hi, step, label = LIMIT_RANGES[name]
                self._limit_sliders[name] = g.add_slider(
                    label, min=lo, max=hi, step=step, initial_value=DEFAULT_LIMITS[name]
                )

        with g.add_folder("Import / export", expand_by_default=False):
            self._upload = g.add_upload_button(
                "Import JSON", icon=viser.Icon.UPLOAD, mime_type="application/json"
            )
            self._export_wp_button = g.add_button("Export waypoints", icon=viser.Icon.DOWNLOAD)
            self._export_plan_button = g.add_button("Export plan", icon=viser.Icon.DOWNLOAD)

        with g.add_folder("Plots"):
            self._plots = self._build_plots()
        self._plot_base: dict[str, tuple[np.ndarray, ...]] | None = None

        self._wire_gui()

    def _build_plots(self) -> dict[str, Any]:
        g = self.server.gui
        z = np.zeros(2)
        t = np.array([0.0, 1.0])
        cursor = {"label": "now", "stroke": "#000000", "width": 1.5, "dash": [4, 4]}

        def lim(label: str) -> dict:
            return {"label": label, "stroke": "#d62728", "width": 1, "dash": [6, 4]}

        plots = {
            "speed": g.add_uplot(
                (t, z, z, z, z, z),
                (
                    {"label": "t (s)"},
                    {"label": "Ṡ1 (m/s)", "stroke": "#1f77b4", "width": 2},
                    {"label": "Ṡ2 (m/s)", "stroke": "#2ca02c", "width": 2},
                    lim("+speed"),
                    lim("−speed"),
                    cursor,
                ),
                title="Flat speed per axis vs ±limit",
                aspect=1.6,
            ),
            "yaw_rate": g.add_uplot(
                (t, z, z, z, z),
                (
                    {"label": "t (s)"},
                    {"label": "Ṡ3 (rad/s)", "stroke": "#9467bd", "width": 2},
                    lim("+yaw rate"),
                    lim("−yaw rate"),
                    cursor,
                ),
                title="Yaw rate vs ±limit",
                aspect=1.6,
            ),
            "lean": g.add_uplot(
                (t, z, z),
                (
                    {"label": "t (s)"},
                    {"label": "lean (deg)", "stroke": "#ff7f0e", "width": 2},
                    cursor,
                ),
                title="Lean θp",
                aspect=1.6,
            ),
            "torque": g.add_uplot(
                (t, z, z, z, z, z, z, z),
                (
                    {"label": "t (s)"},
                    *(
                        {"label": f"τ{i} (N·m)", "stroke": c, "width": 1.5}
                        for i, c in enumerate(("#1f77b4", "#2ca02c", "#9467bd", "#8c564b"))
                    ),
                    lim("+motor limit"),
                    lim("−motor limit"),
                    cursor,
                ),
                title="Wheel torques vs motor limits",
                aspect=1.6,
            ),
        }
        return plots

    def plot_data(self, name: str) -> tuple[np.ndarray, ...]:
        """The data currently in plot ``name`` (speed, yaw_rate, lean, torque)."""
        return tuple(np.asarray(a) for a in self._plots[name].data)

    def _update_plots(self, view: PlanView, t_now: float) -> None:
        base = self._plot_base
        if base is None:
            return
        for name, series in base.items():
            t = series[0]
            k = int(np.searchsorted(t, t_now))
            ys = [np.interp(t_now, t, s) for s in series[1:]]
            finite = np.concatenate([s[np.isfinite(s)] for s in series[1:]] + [np.zeros(1)])
            lo, hi = float(finite.min()), float(finite.max())
            t2 = np.insert(t, [k, k], [t_now, t_now])
            cols = [np.insert(s, [k, k], [y, y]) for s, y in zip(series[1:], ys, strict=True)]
            cursor = np.full(len(t2), np.nan)
            cursor[k], cursor[k + 1] = lo, hi
            self._plots[name].data = (t2, *cols, cursor)

    def _wire_gui(self) -> None:
        @self._play_button.on_click
        def _(_: Any) -> None:
            self.toggle_play()

        @self._time_slider.on_update
        def _(_: Any) -> None:
            if not self._is_programmatic():
                self.seek(float(self._time_slider.value))

        @self._speed_slider.on_update
        def _(_: Any) -> None:
            self.set_speed_factor(float(self._speed_slider.value))

        @self._loop_box.on_update
        def _(_: Any) -> None:
            self.set_loop(bool(self._loop_box.value))

        @self._sel_dropdown.on_update
        def _(_: Any) -> None:
            if self._is_programmatic():
                return
            v = self._sel_dropdown.value
            self.select(None if v == "none" else int(v.split()[0][1:]))

        @self._yaw_number.on_update
        def _(_: Any) -> None:
            if self._is_programmatic() or self.selected is None:
                return
            self.set_yaw(self.selected, math.radians(float(self._yaw_number.value)))

        @self._free_yaw_box.on_update
        def _(_: Any) -> None:
            if self._is_programmatic() or self.selected is None:
                return
            sel = self.selected
            self.set_yaw(sel, None if self._free_yaw_box.value else self._yaw_for_unfreeing(sel))

        @self._delete_button.on_click
        def _(_: Any) -> None:
            self.delete_selected()

        @self._ghost_box.on_update
        def _(_: Any) -> None:
            self.set_show_ghost(bool(self._ghost_box.value))

        @self._click_adds_box.on_update
        def _(_: Any) -> None:
            self.click_adds = bool(self._click_adds_box.value)

        @self._insert_box.on_update
        def _(_: Any) -> None:
            self.insert_on_segment = bool(self._insert_box.value)

        @self._undo_redo.on_click
        def _(_: Any) -> None:
            if self._undo_redo.value == "Undo":
                self.undo()
            else:
                self.redo()

        @self._mode_dropdown.on_update
        def _(_: Any) -> None:
            if not self._is_programmatic():
                self.set_mode(str(self._mode_dropdown.value))

        for name, handle in self._option_dropdowns.items():
            def _wire(name: str = name, handle: Any = handle) -> None:
                @handle.on_update
                def _(_: Any) -> None:
                    if not self._is_programmatic():
                        self.set_option(name, str(handle.value))

            _wire()

        @self._replan_button.on_click
        def _(_: Any) -> None:
            self.replan()

        for name in LIMIT_NAMES:
            self._wire_limit(name)

        @self._upload.on_upload
        def _(_: Any) -> None:
            self.import_json(self._upload.value.content)

        @self._export_wp_button.on_click
        def _(event: Any) -> None:
            body = json.dumps(self.export_waypoints(), indent=1).encode()
            if event.client is not None:
                event.client.send_file_download("cmd_waypoints.json", body, save_immediately=True)

        @self._export_plan_button.on_click
        def _(event: Any) -> None:
            try:
                body = json.dumps(self.export_plan()).encode()
            except LookupError:
                self._notify("No plan", "There is no plan to export yet.", "warning")
                return
            if event.client is not None:
                event.client.send_file_download("cmd_plan.json", body, save_immediately=True)

    def _wire_limit(self, name: str) -> None:
        slider = self._limit_sliders[name]

        @slider.on_update
        def _(_: Any) -> None:
            if not self._is_programmatic():
                self.set_limit(name, float(slider.value))

    def _yaw_for_unfreeing(self, index: int) -> float:
        """The yaw a freed waypoint gets when fixed again: the plan's yaw there, else 0."""
        view = self.view
        if view is not None and index < len(view.waypoint_times_s):
            return float(view.pose_at(float(view.waypoint_times_s[index])).yaw_rad)
        return 0.0

    def _sync_play_button(self) -> None:
        playing = self.playing
        with self._programmatic():
            self._play_button.label = "Pause" if playing else "Play"
            self._play_button.icon = viser.Icon.PLAYER_PAUSE if playing else viser.Icon.PLAYER_PLAY

    def _sync_gui_from_state(self) -> None:
        """Make the GUI show the current state (after an edit, undo, import or selection)."""
        with self._lock:
            st = self._history.current
            sel = self.selected
        with self._programmatic():
            opts = ["none", *(f"W{i}" for i in range(len(st.waypoints)))]
            if tuple(self._sel_dropdown.options) != tuple(opts):
                self._sel_dropdown.options = opts
            want = "none" if sel is None else f"W{sel}"
            if self._sel_dropdown.value != want:
                self._sel_dropdown.value = want
            has_sel = sel is not None
            self._yaw_number.disabled = not has_sel
            self._free_yaw_box.disabled = not has_sel or sel == 0
            self._delete_button.disabled = not has_sel
            if has_sel:
                w = st.waypoints[sel]
                free = w.yaw_rad is None
                if self._free_yaw_box.value != free:
                    self._free_yaw_box.value = free
                self._yaw_number.disabled = free
                if not free:
                    deg = round(math.degrees(w.yaw_rad), 6)
                    if self._yaw_number.value != deg:
                        self._yaw_number.value = deg
            if self._mode_dropdown.value != st.mode and st.mode in MODES:
                self._mode_dropdown.value = st.mode
            for name, handle in self._option_dropdowns.items():
                want = st.option(name, OPTION_CHOICES[name][0])
                if handle.value != want and want in OPTION_CHOICES[name]:
                    handle.value = want
            for name, v in st.limits:
                h = self._limit_sliders[name]
                if abs(float(h.value) - v) > 1e-12:
                    h.value = v

    def _set_status_line(self, line: str) -> None:
        self._status_line = line
        self._update_status()

    def _update_status(self) -> None:
        with self._lock:
            view, err, st = self.view, self.last_error, self._history.current
            drawn = self.plans_drawn
        lines = [f"**CMD planner** · {len(st.waypoints)} waypoints · mode `{st.mode}`"]
        if view is not None:
            d = view.response.get("diagnostics", {}) or {}
            cert = d.get("certified")
            cert_txt = (
                "limits **certified**"
                if cert
                else (
                    "limits not enforced (mode none)" if st.mode == "none" else "**NOT certified**"
                )
            )
            lines.append(f"Duration **{view.duration_s:.3f} s** · {cert_txt}")
            ratios = []
            for key, label in (("max_speed_ratio", "speed"), ("max_yaw_rate_ratio", "yaw rate")):
                if isinstance(d.get(key), (int, float)):
                    ratios.append(f"{label} {100 * d[key]:.1f}%")
            if ratios:
                lines.append("Peak / limit: " + ", ".join(ratios))
            extra = []
            if isinstance(d.get("max_lean"), (int, float)):
                extra.append(f"lean {math.degrees(d['max_lean']):.1f}°")
            if isinstance(d.get("max_torque"), (int, float)):
                extra.append(f"torque {d['max_torque']:.2f} N·m")
            if extra:
                lines.append("Max: " + ", ".join(extra))
            tm = d.get("timings_ms") or {}
            if tm:
                lines.append(
                    "Solve (ms): "
                    + ", ".join(
                        f"{k.replace('_', ' ')} {float(v):.1f}"
                        for k, v in tm.items()
                        if isinstance(v, (int, float))
                    )
                )
            if not view.has_state:
                lines.append("_(no robot state in the plan: drawn at the flat outputs, upright)_")
        if err:
            lines.append(f"**Last edit rejected.** {err}. Showing the last good plan.")
        elif self._status_line == "planning…" and drawn == 0:
            lines.append("planning…")
        self._status_md.content = "  \n".join(lines)

    # ------------------------------------------------------------------ lifecycle

    @property
    def robot_root(self) -> viser.FrameHandle:
        return self._robot_root

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self._joint_names

    def stop(self) -> None:
        self._stop.set()
        self._anim_thread.join(timeout=5.0)
        self._worker.stop()
