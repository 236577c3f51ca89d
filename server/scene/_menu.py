"""A waypoint's context menu (issue 16 D14): a small window, for the one tab that asked,
with what a hover would show (the passing time and speed) and the waypoint's actions.

viser 1.1.1 reports no plain right-click and no hover on scene nodes; it reports a
Ctrl/Cmd+click and a right-button drag on them, so either opens the menu (docs/scene.md).
"""

from __future__ import annotations

import contextlib
import math
from typing import TYPE_CHECKING, Any

import viser

if TYPE_CHECKING:
    from ._scene import PlannerScene


def menu_text(scene: PlannerScene, index: int) -> str:
    """The menu's first line: the waypoint, its yaw, when the plan passes it and how fast."""
    with scene._lock:
        wps = scene._history.current.waypoints
        if not 0 <= index < len(wps):
            return f"W{index} is gone."
        w = wps[index]
    yaw = "free yaw" if w.yaw_rad is None else f"yaw {math.degrees(w.yaw_rad):.0f}°"
    passing = scene.passing_info().get(index)
    when = (f" · passed at t {passing[0]:.2f} s at {passing[1]:.2f} m/s" if passing is not None
            else " · not on the plan on screen yet")
    return f"**W{index}** at ({w.x_m:.2f}, {w.y_m:.2f}) m · {yaw}{when}"


def open_waypoint_menu(
    scene: PlannerScene, client: viser.ClientHandle, index: int
) -> tuple[Any, Any]:
    """Select waypoint ``index`` and open its menu in ``client``'s tab. Returns the modal
    and its first line's markdown handle (the scene rewrites it when a new plan lands)."""
    ctl = scene
    with ctl.acting_as(client.client_id):
        ctl.select(index)
    with scene._lock:
        free = scene._history.current.waypoints[index].yaw_rad is None
    modal = client.gui.add_modal(f"Waypoint W{index}")
    with modal:
        text = client.gui.add_markdown(menu_text(scene, index))
        delete = client.gui.add_button(f"Delete W{index}", icon=viser.Icon.TRASH, color="red")
        insert = client.gui.add_button(f"Insert a waypoint after W{index}", icon=viser.Icon.PLUS)
        yaw = client.gui.add_button("Fix yaw" if free else "Free yaw", disabled=index == 0,
                                    hint="The first waypoint is the start pose: its yaw stays fixed"
                                    if index == 0 else None)
        close = client.gui.add_button("Close")

    def closed() -> None:
        scene.forget_menu(client.client_id, modal)
        with contextlib.suppress(Exception):  # the tab may have gone
            modal.close()

    def action(fn: Any) -> Any:
        def cb(_: Any) -> None:
            closed()
            with ctl.acting_as(client.client_id):
                ctl.select(index)
                fn()

        return cb

    delete.on_click(action(ctl.delete_selected))
    insert.on_click(action(ctl.insert_after_selected))
    yaw.on_click(action(ctl.toggle_free_yaw_selected))
    close.on_click(lambda _: closed())
    return modal, text
