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

from ._editing import format_degrees
from ._edits import DEFAULT_LIMITS, LIMIT_NAMES, MODES, OPTION_CHOICES, EditState
from ._limits import placeholder_series
from ._playback import slider_max
from ._plots import Plots
from ._uploads import UploadNotices
from ._watchdog import watchdog_html

if TYPE_CHECKING:
    from ._controller import SceneController

LIMIT_LABELS = {
    "speed": "Speed (m/s)",
    "yaw_rate": "Yaw rate (rad/s)",
    "accel": "Accel (m/s²)",
    "yaw_accel": "Yaw accel (rad/s²)",
}
LIMIT_STEPS = {"speed": 0.05, "yaw_rate": 0.1, "accel": 0.05, "yaw_accel": 0.1}
"""The limit boxes' labels and stepper increments (their ranges come from the planner)."""


YAW_SETTLE_S = 0.5
"""The yaw box applies what was typed this long after the last key, seconds."""


class _Settle:
    """Runs the newest submitted callable once nothing new came for ``delay_s`` seconds."""

    def __init__(self, delay_s: float) -> None:
        self.delay_s = delay_s
        self._lock = threading.Lock()
        self._timer: threading.Timer | None = None
        self._generation = 0

    def submit(self, fn: Any) -> None:
        with self._lock:
            if self._timer is not None:
                self._timer.cancel()
            self._generation += 1
            self._timer = threading.Timer(self.delay_s, self._run, (fn, self._generation))
            self._timer.daemon = True
            self._timer.start()

    def _run(self, fn: Any, generation: int) -> None:
        with self._lock:
            if generation != self._generation:  # cancelled too late: a newer one waits
                return
            self._timer = None
        fn()

    @property
    def pending(self) -> bool:
        """True while a submitted callable waits."""
        with self._lock:
            return self._timer is not None


class Panel:
    """Every GUI element under ``server.gui`` (shared by all tabs). Programmatic updates
    (the animation moving the scrub slider, a selection filling the yaw box) are marked
    thread-locally so their callbacks are ignored: no feedback loops."""

    def __init__(self, server: viser.ViserServer, controller: SceneController) -> None:
        self.server = server
        self.controller = controller
        self._quiet = threading.local()
        self.upload_notices = UploadNotices(server)
        g = server.gui
        g.configure_theme(control_width="large")
        # A dead server cannot say so: the page watches for it itself (D13).
        self.watchdog_html = g.add_html(watchdog_html())
        self.status_md = g.add_markdown("**CMD planner** — starting…")
        # Status and playback above the tabs: visible whatever tab is open, no scrolling
        # at 1280×720.
        names = controller.robots.names
        self.robot_dropdown = g.add_dropdown(
            "Robot", names, initial_value=controller.robot_name,
            hint="The robots this server loaded (cmd-planner serve --robot PARAMS.json): "
                 "switching shows that robot from its own URDF and replans for it",
            visible=len(names) > 1,
        )
        self.play_button = g.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
        self.time_slider = g.add_slider("Time (s)", min=0.0, max=1.0, step=0.01, initial_value=0.0)
        tabs = g.add_tab_group()

        with tabs.add_tab("Limits", viser.Icon.GAUGE):
            self.limit_numbers: dict[str, Any] = {}
            for name in LIMIT_NAMES:
                # A number box without min/max: viser's slider and a bounded box clamp a
                # typed value in the browser without a word; here the server checks it,
                # reverts it and says why.
                lo, hi, why = controller.limit_bounds(name)
                self.limit_numbers[name] = g.add_number(
                    LIMIT_LABELS[name],
                    DEFAULT_LIMITS[name],
                    step=LIMIT_STEPS[name],
                    hint=f"> {lo:g} and ≤ {hi:.3g} ({why})",
                )
            self.mode_dropdown = g.add_dropdown("Constraint", MODES, initial_value="box")
            self.option_dropdowns = {
                name: g.add_dropdown(label, OPTION_CHOICES[name], initial_value=OPTION_CHOICES[name][0], hint=hint)
                for name, label, hint in (
                    ("speed_limit", "Speed limit", "per_axis: |Ṡ1|, |Ṡ2| ≤ speed (the paper); isotropic: ‖(Ṡ1, Ṡ2)‖ ≤ speed"),
                    ("accel_limit", "Accel limit", "guaranteed (default): |S̈| ≤ accel certified, lean/torque/wheel speed held; allocation: a time-allocation knob (the paper)"),
                )
            }
            self.replan_button = g.add_button("Replan", icon=viser.Icon.REFRESH)

        with tabs.add_tab("Waypoints", viser.Icon.MAP_PIN):
            self.sel_dropdown = g.add_dropdown("Selected", ["none"], initial_value="none")
            # A text box: viser's number box drops an "e" in the browser ("1e9" arrived as
            # 19), so what was typed is parsed here and refused with a reason (D6).
            self.yaw_text = g.add_text(
                "Yaw (deg)", "0",
                hint=f"Degrees, within ±3600 (ten turns); applied {YAW_SETTLE_S:g} s after the last key",
            )
            self._yaw_typing = _Settle(YAW_SETTLE_S)
            self.free_yaw_box = g.add_checkbox("Free yaw", initial_value=False)
            self.delete_button = g.add_button("Delete selected", icon=viser.Icon.TRASH)
            self.undo_redo = g.add_button_group("Edit", ("Undo", "Redo"))
            self.click_adds_box = g.add_checkbox("Click ground adds waypoint", initial_value=True)
            self.insert_box = g.add_checkbox(
                "Insert on nearest segment",
                initial_value=False,
                hint="Or hold Shift while clicking the ground",
            )
            self.labels_box = g.add_checkbox("Show labels", initial_value=True)

        with tabs.add_tab("Plots", viser.Icon.CHART_LINE):
            self.plots = Plots(g, placeholder_series(controller.robot_limits, DEFAULT_LIMITS))

        with tabs.add_tab("Playback", viser.Icon.PLAYER_PLAY):
            self.speed_slider = g.add_slider("Speed ×", min=0.1, max=3.0, step=0.1, initial_value=1.0)
            self.loop_box = g.add_checkbox("Loop", initial_value=True)
            self.ghost_box = g.add_checkbox(
                "Show simulated robot",
                initial_value=False,
                hint="The plan tracked by TVLQR on the full nonlinear model, as a translucent ghost",
            )
            self.ghost_disturbed_box = g.add_checkbox(
                "Mismatch + noise",
                initial_value=True,
                hint="Simulate a 15 % heavier body, a 10 % higher centre of mass, noisy sensors and a 3.6 cm start offset",
            )
            self.ghost_md = g.add_markdown("")

        with tabs.add_tab("File", viser.Icon.FILE):
            self.upload = g.add_upload_button(
                "Import JSON", icon=viser.Icon.UPLOAD, mime_type="application/json"
            )
            self.export_wp_button = g.add_button("Export waypoints", icon=viser.Icon.DOWNLOAD)
            self.export_plan_button = g.add_button("Export plan", icon=viser.Icon.DOWNLOAD)

        # Keyboard shortcuts: viser's command palette (Ctrl/Cmd+K) with hotkeys; the
        # palette is also the context menu (delete, insert after, free yaw).
        self.commands = {
            "undo": g.add_command("Undo", hotkey="Z", modifier="cmd/ctrl", icon=viser.Icon.ARROW_BACK_UP),
            "redo": g.add_command("Redo", hotkey="Z", modifier="cmd/ctrl+shift", icon=viser.Icon.ARROW_FORWARD_UP),
            "delete": g.add_command("Delete selected waypoint", hotkey="delete", icon=viser.Icon.TRASH),
            "deselect": g.add_command("Deselect", hotkey="escape"),
            "insert_after": g.add_command("Insert a waypoint after the selected one", hotkey="I"),
            "free_yaw": g.add_command("Toggle free yaw of the selected waypoint", hotkey="F"),
            "labels": g.add_command("Toggle waypoint labels", hotkey="L"),
        }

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

    def _on(self, handle: Any, kind: str) -> Any:
        """Register a callback whose edits are attributed to the tab that caused them."""
        ctl = self.controller

        def deco(fn: Any) -> Any:
            def cb(event: Any) -> None:
                with ctl.acting_as(getattr(event, "client_id", None)):
                    fn(event)

            getattr(handle, kind)(cb)
            return fn

        return deco

    def _wire(self) -> None:
        ctl = self.controller

        @self._on(self.play_button, "on_click")
        def _(_: Any) -> None:
            ctl.toggle_play()

        @self._on(self.robot_dropdown, "on_update")
        def _(_: Any) -> None:
            if not self.is_programmatic():
                ctl.set_robot(str(self.robot_dropdown.value))

        @self._on(self.time_slider, "on_update")
        def _(_: Any) -> None:
            if not self.is_programmatic():
                ctl.seek(float(self.time_slider.value))

        @self._on(self.speed_slider, "on_update")
        def _(_: Any) -> None:
            ctl.set_speed_factor(float(self.speed_slider.value))

        @self._on(self.loop_box, "on_update")
        def _(_: Any) -> None:
            ctl.set_loop(bool(self.loop_box.value))

        @self._on(self.sel_dropdown, "on_update")
        def _(_: Any) -> None:
            if self.is_programmatic():
                return
            v = self.sel_dropdown.value
            ctl.select(None if v == "none" else int(v.split()[0][1:]))

        @self._on(self.yaw_text, "on_update")
        def _(event: Any) -> None:
            if self.is_programmatic() or ctl.selected is None:
                return
            index, text, client = ctl.selected, str(self.yaw_text.value), getattr(event, "client_id", None)

            def apply() -> None:
                with ctl.acting_as(client):
                    if ctl.selected == index:
                        ctl.set_yaw_text(index, text)

            # Each key sends the text: "1e9" is "1", "1e", "1e9"; the last one counts.
            self._yaw_typing.submit(apply)

        @self._on(self.free_yaw_box, "on_update")
        def _(_: Any) -> None:
            if self.is_programmatic() or ctl.selected is None:
                return
            sel = ctl.selected
            ctl.set_yaw(sel, None if self.free_yaw_box.value else ctl.yaw_for_unfreeing(sel))

        @self._on(self.delete_button, "on_click")
        def _(_: Any) -> None:
            ctl.delete_selected()

        @self._on(self.ghost_box, "on_update")
        def _(_: Any) -> None:
            ctl.set_show_ghost(bool(self.ghost_box.value))

        @self._on(self.click_adds_box, "on_update")
        def _(_: Any) -> None:
            ctl.click_adds = bool(self.click_adds_box.value)

        @self._on(self.insert_box, "on_update")
        def _(_: Any) -> None:
            ctl.insert_on_segment = bool(self.insert_box.value)

        @self._on(self.undo_redo, "on_click")
        def _(_: Any) -> None:
            if self.undo_redo.value == "Undo":
                ctl.undo()
            else:
                ctl.redo()

        @self._on(self.mode_dropdown, "on_update")
        def _(_: Any) -> None:
            if not self.is_programmatic():
                ctl.set_mode(str(self.mode_dropdown.value))

        for name, handle in self.option_dropdowns.items():
            self._wire_option(name, handle)

        @self._on(self.ghost_disturbed_box, "on_update")
        def _(_: Any) -> None:
            ctl.set_ghost_disturbed(bool(self.ghost_disturbed_box.value))

        @self._on(self.labels_box, "on_update")
        def _(_: Any) -> None:
            ctl.set_show_labels(bool(self.labels_box.value))

        for key, cmd in self.commands.items():
            self._wire_command(key, cmd)

        @self._on(self.replan_button, "on_click")
        def _(_: Any) -> None:
            ctl.replan()

        for name in LIMIT_NAMES:
            self._wire_limit(name)

        @self._on(self.upload, "on_upload")
        def _(event: Any) -> None:
            ctl.import_json(self.upload.value.content)
            # The import's own notice says what happened: viser's "uploaded successfully"
            # beside a refusal only confused (D13).
            self.upload_notices.hide(getattr(event, "client_id", None))

        @self._on(self.export_wp_button, "on_click")
        def _(event: Any) -> None:
            body = json.dumps(ctl.export_waypoints(), indent=1).encode()
            if event.client is not None:
                event.client.send_file_download("cmd_waypoints.json", body, save_immediately=True)

        @self._on(self.export_plan_button, "on_click")
        def _(event: Any) -> None:
            try:
                body = json.dumps(ctl.export_plan()).encode()
            except LookupError:
                ctl._notify("No plan", "There is no plan to export yet.", "warning")
                return
            if event.client is not None:
                event.client.send_file_download("cmd_plan.json", body, save_immediately=True)

    def _wire_command(self, key: str, cmd: Any) -> None:
        ctl = self.controller
        actions = {
            "undo": ctl.undo,
            "redo": ctl.redo,
            "delete": ctl.delete_selected,
            "deselect": lambda: ctl.select(None),
            "insert_after": ctl.insert_after_selected,
            "free_yaw": ctl.toggle_free_yaw_selected,
            "labels": lambda: ctl.set_show_labels(not ctl.show_labels),
        }

        @self._on(cmd, "on_trigger")
        def _(_: Any) -> None:
            actions[key]()

    def _wire_option(self, name: str, handle: Any) -> None:
        @self._on(handle, "on_update")
        def _(_: Any) -> None:
            if not self.is_programmatic():
                self.controller.set_option(name, str(handle.value))

    def _wire_limit(self, name: str) -> None:
        box = self.limit_numbers[name]

        @self._on(box, "on_update")
        def _(_: Any) -> None:
            if not self.is_programmatic():
                self.controller.set_limit(name, float(box.value))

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

    def show_robot(self, name: str) -> None:
        """The selector and the yaw-rate box's range show robot ``name``."""
        with self.programmatic():
            if self.robot_dropdown.value != name:
                self.robot_dropdown.value = name
            lo, hi, why = self.controller.limit_bounds("yaw_rate")
            self.limit_numbers["yaw_rate"].hint = f"> {lo:g} and ≤ {hi:.3g} ({why})"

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
            self.yaw_text.disabled = not has_sel
            self.free_yaw_box.disabled = not has_sel or sel == 0
            self.delete_button.disabled = not has_sel
            if has_sel:
                w = st.waypoints[sel]
                free = w.yaw_rad is None
                if self.free_yaw_box.value != free:
                    self.free_yaw_box.value = free
                self.yaw_text.disabled = free
                if not free and not self._yaw_typing.pending:  # never under the typist's keys
                    shown = format_degrees(math.degrees(w.yaw_rad))
                    if self.yaw_text.value != shown:
                        self.yaw_text.value = shown
            if self.labels_box.value != self.controller.show_labels:
                self.labels_box.value = self.controller.show_labels
            if self.mode_dropdown.value != st.mode and st.mode in MODES:
                self.mode_dropdown.value = st.mode
            for name, handle in self.option_dropdowns.items():
                want = st.option(name, OPTION_CHOICES[name][0])
                if handle.value != want and want in OPTION_CHOICES[name]:
                    handle.value = want
            for name, v in st.limits:
                h = self.limit_numbers[name]
                if abs(float(h.value) - v) > 1e-12:
                    h.value = v
