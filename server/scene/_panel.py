"""The GUI panel: status, playback, waypoint, tracking, plan, import/export and plot
folders, wired to the controller's plain methods."""

from __future__ import annotations

import contextlib
import json
import math
import threading
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

import viser

from ._edits import DEFAULT_LIMITS, LIMIT_NAMES, MODES, OPTION_CHOICES, EditState
from ._playback import slider_max
from ._plots import Plots

if TYPE_CHECKING:
    from ._controller import SceneController

LIMIT_RANGES = {
    "speed": (0.05, 3.0, 0.05, "Speed (m/s)"),
    "yaw_rate": (0.1, 10.0, 0.1, "Yaw rate (rad/s)"),
    "accel": (0.05, 5.0, 0.05, "Accel (m/s²)"),
    "yaw_accel": (0.1, 20.0, 0.1, "Yaw accel (rad/s²)"),
}
"""GUI slider ranges per limit: (min, max, step, label)."""


class Panel:
    """Every GUI element under ``server.gui`` (shared by all tabs). Programmatic updates
    (the animation moving the scrub slider, a selection filling the yaw box) are marked
    thread-locally so their callbacks are ignored: no feedback loops."""

    def __init__(self, server: viser.ViserServer, controller: SceneController) -> None:
        self.server = server
        self.controller = controller
        self._quiet = threading.local()
        g = server.gui
        g.configure_theme(control_width="large")
        self.status_md = g.add_markdown("**CMD planner** — starting…")

        with g.add_folder("Playback"):
            self.play_button = g.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
            self.time_slider = g.add_slider("Time (s)", min=0.0, max=1.0, step=0.01, initial_value=0.0)
            self.speed_slider = g.add_slider("Speed ×", min=0.1, max=3.0, step=0.1, initial_value=1.0)
            self.loop_box = g.add_checkbox("Loop", initial_value=True)

        with g.add_folder("Waypoints"):
            self.sel_dropdown = g.add_dropdown("Selected", ["none"], initial_value="none")
            self.yaw_number = g.add_number("Yaw (deg)", 0.0, step=1.0)
            self.free_yaw_box = g.add_checkbox("Free yaw", initial_value=False)
            self.delete_button = g.add_button("Delete selected", icon=viser.Icon.TRASH)
            self.click_adds_box = g.add_checkbox("Click ground adds waypoint", initial_value=True)
            self.insert_box = g.add_checkbox(
                "Insert on nearest segment",
                initial_value=False,
                hint="Or hold Shift while clicking the ground",
            )
            self.undo_redo = g.add_button_group("Edit", ("Undo", "Redo"))

        with g.add_folder("Tracking", expand_by_default=False):
            self.ghost_box = g.add_checkbox(
                "Show simulated robot",
                initial_value=False,
                hint="The plan tracked by TVLQR on the full nonlinear model, as a translucent ghost",
            )
            self.ghost_md = g.add_markdown("")

        with g.add_folder("Plan"):
            self.mode_dropdown = g.add_dropdown("Constraint", MODES, initial_value="box")
            self.option_dropdowns = {
                name: g.add_dropdown(label, OPTION_CHOICES[name], initial_value=OPTION_CHOICES[name][0], hint=hint)
                for name, label, hint in (
                    ("speed_limit", "Speed limit", "per_axis: |Ṡ1|, |Ṡ2| ≤ speed (the paper); isotropic: ‖(Ṡ1, Ṡ2)‖ ≤ speed"),
                    ("accel_limit", "Accel limit", "guaranteed (default): |S̈| ≤ accel certified, lean/torque/wheel speed held; allocation: a time-allocation knob (the paper)"),
                )
            }
            self.replan_button = g.add_button("Replan", icon=viser.Icon.REFRESH)
            self.limit_sliders: dict[str, Any] = {}
            for name in LIMIT_NAMES:
                # A viser slider carries its own number box: drag or type.
                lo, hi, step, label = LIMIT_RANGES[name]
                self.limit_sliders[name] = g.add_slider(
                    label, min=lo, max=hi, step=step, initial_value=DEFAULT_LIMITS[name]
                )

        with g.add_folder("Import / export", expand_by_default=False):
            self.upload = g.add_upload_button(
                "Import JSON", icon=viser.Icon.UPLOAD, mime_type="application/json"
            )
            self.export_wp_button = g.add_button("Export waypoints", icon=viser.Icon.DOWNLOAD)
            self.export_plan_button = g.add_button("Export plan", icon=viser.Icon.DOWNLOAD)

        with g.add_folder("Plots"):
            self.plots = Plots(g)

        self._wire()

    # ---- programmatic updates

    @contextlib.contextmanager
    def programmatic(self) -> Iterator[None]:
        prev = getattr(self._quiet, "on", False)
        self._quiet.on = True
        try:
            yield
        finally:
            self._quiet.on = prev

    def is_programmatic(self) -> bool:
        return getattr(self._quiet, "on", False)

    # ---- wiring

    def _wire(self) -> None:
        ctl = self.controller

        @self.play_button.on_click
        def _(_: Any) -> None:
            ctl.toggle_play()

        @self.time_slider.on_update
        def _(_: Any) -> None:
            if not self.is_programmatic():
                ctl.seek(float(self.time_slider.value))

        @self.speed_slider.on_update
        def _(_: Any) -> None:
            ctl.set_speed_factor(float(self.speed_slider.value))

        @self.loop_box.on_update
        def _(_: Any) -> None:
            ctl.set_loop(bool(self.loop_box.value))

        @self.sel_dropdown.on_update
        def _(_: Any) -> None:
            if self.is_programmatic():
                return
            v = self.sel_dropdown.value
            ctl.select(None if v == "none" else int(v.split()[0][1:]))

        @self.yaw_number.on_update
        def _(_: Any) -> None:
            if self.is_programmatic() or ctl.selected is None:
                return
            ctl.set_yaw(ctl.selected, math.radians(float(self.yaw_number.value)))

        @self.free_yaw_box.on_update
        def _(_: Any) -> None:
            if self.is_programmatic() or ctl.selected is None:
                return
            sel = ctl.selected
            ctl.set_yaw(sel, None if self.free_yaw_box.value else ctl.yaw_for_unfreeing(sel))

        @self.delete_button.on_click
        def _(_: Any) -> None:
            ctl.delete_selected()

        @self.ghost_box.on_update
        def _(_: Any) -> None:
            ctl.set_show_ghost(bool(self.ghost_box.value))

        @self.click_adds_box.on_update
        def _(_: Any) -> None:
            ctl.click_adds = bool(self.click_adds_box.value)

        @self.insert_box.on_update
        def _(_: Any) -> None:
            ctl.insert_on_segment = bool(self.insert_box.value)

        @self.undo_redo.on_click
        def _(_: Any) -> None:
            if self.undo_redo.value == "Undo":
                ctl.undo()
            else:
                ctl.redo()

        @self.mode_dropdown.on_update
        def _(_: Any) -> None:
            if not self.is_programmatic():
                ctl.set_mode(str(self.mode_dropdown.value))

        for name, handle in self.option_dropdowns.items():
            self._wire_option(name, handle)

        @self.replan_button.on_click
        def _(_: Any) -> None:
            ctl.replan()

        for name in LIMIT_NAMES:
            self._wire_limit(name)

        @self.upload.on_upload
        def _(_: Any) -> None:
            ctl.import_json(self.upload.value.content)

        @self.export_wp_button.on_click
        def _(event: Any) -> None:
            body = json.dumps(ctl.export_waypoints(), indent=1).encode()
            if event.client is not None:
                event.client.send_file_download("cmd_waypoints.json", body, save_immediately=True)

        @self.export_plan_button.on_click
        def _(event: Any) -> None:
            try:
                body = json.dumps(ctl.export_plan()).encode()
            except LookupError:
                ctl._notify("No plan", "There is no plan to export yet.", "warning")
                return
            if event.client is not None:
                event.client.send_file_download("cmd_plan.json", body, save_immediately=True)

    def _wire_option(self, name: str, handle: Any) -> None:
        @handle.on_update
        def _(_: Any) -> None:
            if not self.is_programmatic():
                self.controller.set_option(name, str(handle.value))

    def _wire_limit(self, name: str) -> None:
        slider = self.limit_sliders[name]

        @slider.on_update
        def _(_: Any) -> None:
            if not self.is_programmatic():
                self.controller.set_limit(name, float(slider.value))

    # ---- showing state

    def show_playing(self, playing: bool) -> None:
        with self.programmatic():
            self.play_button.label = "Pause" if playing else "Play"
            self.play_button.icon = viser.Icon.PLAYER_PAUSE if playing else viser.Icon.PLAYER_PLAY

    def show_time(self, t_s: float, duration_s: float | None) -> None:
        with self.programmatic():
            if duration_s is not None and self.time_slider.max != slider_max(duration_s):
                self.time_slider.max = slider_max(duration_s)
            self.time_slider.value = min(t_s, self.time_slider.max)

    def show_state(self, st: EditState, sel: int | None) -> None:
        """Make the GUI show the current state (after an edit, undo, import or selection)."""
        with self.programmatic():
            opts = ["none", *(f"W{i}" for i in range(len(st.waypoints)))]
            if tuple(self.sel_dropdown.options) != tuple(opts):
                self.sel_dropdown.options = opts
            want = "none" if sel is None else f"W{sel}"
            if self.sel_dropdown.value != want:
                self.sel_dropdown.value = want
            has_sel = sel is not None
            self.yaw_number.disabled = not has_sel
            self.free_yaw_box.disabled = not has_sel or sel == 0
            self.delete_button.disabled = not has_sel
            if has_sel:
                w = st.waypoints[sel]
                free = w.yaw_rad is None
                if self.free_yaw_box.value != free:
                    self.free_yaw_box.value = free
                self.yaw_number.disabled = free
                if not free:
                    deg = round(math.degrees(w.yaw_rad), 6)
                    if self.yaw_number.value != deg:
                        self.yaw_number.value = deg
            if self.mode_dropdown.value != st.mode and st.mode in MODES:
                self.mode_dropdown.value = st.mode
            for name, handle in self.option_dropdowns.items():
                want = st.option(name, OPTION_CHOICES[name][0])
                if handle.value != want and want in OPTION_CHOICES[name]:
                    handle.value = want
            for name, v in st.limits:
                h = self.limit_sliders[name]
                if abs(float(h.value) - v) > 1e-12:
                    h.value = v
