"""The tracking ghost: the plan on screen tracked by TVLQR on the full nonlinear model
(``planner_core.simulate``), computed in the background. No viser here."""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

import planner_core as pc

from ._view import PlanView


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

    @classmethod
    def from_simulation(cls, plan: PlanView, sim: Any) -> GhostView:
        st = np.asarray(sim.state)
        return cls(
            plan,
            np.asarray(sim.t_s),
            st[:, :4].copy(),
            float(sim.rms_position_error_m),
            getattr(sim.status, "value", str(sim.status)),
        )

    def summary(self) -> str:
        return (
            f"TVLQR tracking: {self.status}, RMS position error "
            f"{1e3 * self.rms_position_error_m:.1f} mm (the green trail is the simulated path)"
        )


GHOST_DISTURBED = pc.SimulationOptions(
    body_mass_scale=1.15,
    com_height_scale=1.10,
    sensor_noise_std=(0.003, 0.003, 0.005, 0.005, 0.01, 0.01, 0.02, 0.02),
    initial_offset=(0.03, -0.02, 0.05, 0.0, 0.0, 0.0, 0.0, 0.0),
    seed=1,
)
"""The ghost's default: a heavier body with a higher centre of mass than the model, noisy
sensors and a start 3.6 cm off, so the tracking error is visible (the nominal case tracks
to fractions of a millimetre and the ghost would hide inside the robot)."""


class GhostSimulator:
    """Simulates one plan at a time in a background thread (a newer plan supersedes)."""

    def __init__(
        self,
        on_done: Callable[[GhostView], None],
        on_message: Callable[[str], None],
        is_current: Callable[[PlanView], bool],
        simulate_fn: Callable[[Any], Any] = pc.simulate,
    ) -> None:
        self._on_done = on_done
        self._on_message = on_message
        self._is_current = is_current
        self._simulate = simulate_fn
        self._busy = threading.Lock()

    def start(self, view: PlanView, result: Any, options: Any = None) -> threading.Thread:
        def run() -> None:
            with self._busy:
                if not self._is_current(view):
                    return  # superseded by a newer plan
                self._on_message("simulating…")
                try:
                    sim = self._simulate(result) if options is None else self._simulate(result, options)
                except Exception as exc:
                    self._on_message(f"simulation failed: {exc}")
                    return
                self._on_done(GhostView.from_simulation(view, sim))

        th = threading.Thread(target=run, name="scene-ghost", daemon=True)
        th.start()
        return th


class GhostMixin:
    """Showing the tracking ghost (a mixin of ``SceneController``)."""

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
