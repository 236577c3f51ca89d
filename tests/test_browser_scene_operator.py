"""The operator's leftovers of issue 16 in Debian's headless Chromium (Playwright), against a
real scene server on an ephemeral loopback port with the real planner: errors that stay,
a dead server shown plainly (D13).

Skips only if ``/usr/bin/chromium`` does not exist.
"""

from __future__ import annotations

import json
import os
import time

import pytest

from server.scene import start_scene
from server.scene._watchdog import BANNER_ID, BANNER_TITLE
from tests._browser import CHROMIUM
from tests.test_browser_scene import _until
from tests.test_browser_scene_ops import VIEW

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not os.path.exists(CHROMIUM), reason=f"{CHROMIUM} is absent"),
]

NOTIFICATION_CLOSE_S = 15.0
"""The longest a closing notification stayed up before (D13 measured 10-15 s)."""


def _open(browser, url):
    page = browser.new_page(viewport=VIEW)
    page.goto(url)
    page.get_by_text("Duration").first.wait_for(timeout=90_000)
    return page


def _banner_shown(page) -> bool:
    return bool(page.evaluate(
        f"() => {{ const b = document.getElementById('{BANNER_ID}');"
        " return !!b && getComputedStyle(b).display !== 'none' && b.getBoundingClientRect().height > 20; }"
    ))


def test_errors_stay_until_dismissed_and_a_dead_server_is_shown_plainly(browser, tmp_path):
    """D13: an error notification is still there after the old 15 s; with the server gone
    a banner across the page names the problem; it goes when the server is back."""
    h = start_scene("127.0.0.1", 0, autosave_path=tmp_path / "autosave.json")
    port = h.port
    try:
        assert h.scene.wait_idle(120)
        page = _open(browser, h.url)
        assert not h.scene.import_json("{not json")  # a refusal every tab is shown
        page.get_by_text("Import refused").first.wait_for(timeout=30_000)
        t_shown = time.monotonic()
        # Alive: no banner (the watchdog's polls succeed) while the error waits.
        while time.monotonic() - t_shown < NOTIFICATION_CLOSE_S + 2.0:
            assert not _banner_shown(page), "the offline banner with the server up"
            time.sleep(1.0)
        assert page.get_by_text("Import refused").first.is_visible(), "the error closed by itself"
        # Dismissed by its close button, it goes.
        note = page.locator(".mantine-Notification-root", has_text="Import refused").first
        note.locator(".mantine-Notification-closeButton").click(force=True)
        _until(lambda: page.get_by_text("Import refused").count() == 0, 30, "the dismissed error to go")
        h.stop()
        _until(lambda: _banner_shown(page), 30, "the offline banner")
        text = page.locator(f"#{BANNER_ID}").inner_text()
        assert BANNER_TITLE in text and "reconnects by itself" in text, text
        box = page.locator(f"#{BANNER_ID}").bounding_box()
        assert box["y"] <= 1 and box["width"] >= VIEW["width"] - 2, box  # across the top
        h = start_scene("127.0.0.1", port, autosave_path=tmp_path / "autosave.json")
        assert h.port == port
        assert h.scene.wait_idle(120)
        _until(lambda: not _banner_shown(page), 60, "the banner to go once the server is back")
        page.get_by_text("This server started at").first.wait_for(timeout=60_000)
        page.close()
    finally:
        h.stop()


def test_typing_1e9_into_the_yaw_box_is_refused_with_a_reason(browser, tmp_path):
    """D6: the yaw box turned a typed "1e9" into 19° without a word (viser's number box
    drops the "e"); now it is refused, the box shows the old yaw, the tab says why."""
    import math

    h = start_scene("127.0.0.1", 0, autosave_path=tmp_path / "autosave.json")
    try:
        s = h.scene
        assert s.wait_idle(120)
        page = _open(browser, h.url)
        page.get_by_role("tab", name="Waypoints").click()
        s.select(1)
        # viser's text box is not tied to its label: the input nearest the label.
        box = page.locator("xpath=//*[normalize-space(text())='Yaw (deg)']/ancestor::*[.//input][1]//input")
        _until(lambda: box.input_value() == "90", 30, "W1's yaw in the box")
        box.click(force=True)
        box.press("Control+a")
        # One input event with the whole text (typing: one event per key, and on this
        # loaded machine keys can come further apart than the box's 0.5 s settle time).
        box.fill("1e9")
        page.get_by_text("Yaw refused").first.wait_for(timeout=30_000)
        assert page.get_by_text("beyond ±3600°", exact=False).first.is_visible()
        _until(lambda: box.input_value() == "90", 30, "the box to show the yaw again")
        assert s.waypoints[1].yaw_rad == pytest.approx(math.pi / 2), "the yaw changed"
        # A yaw within range typed the same way is taken.
        box.press("Control+a")
        box.fill("-30")
        _until(lambda: s.waypoints[1].yaw_rad == pytest.approx(math.radians(-30)), 30, "yaw -30°")
        page.close()
    finally:
        h.stop()


def test_keyboard_shortcuts_and_the_waypoint_context_menu(browser, tmp_path):
    """D14: Delete, Ctrl+Z, Ctrl+Shift+Z, Esc, I and F act on the selected waypoint; a
    Ctrl+click on a waypoint's sphere opens its menu (time and speed, delete, insert after,
    free yaw), and so does a right-button drag on it."""
    from tests.test_browser_scene_ops import _project

    h = start_scene("127.0.0.1", 0, autosave_path=tmp_path / "autosave.json")
    try:
        s = h.scene
        assert s.wait_idle(120)
        page = _open(browser, h.url)
        _until(lambda: h.server.get_clients(), 30, "the tab")
        n = len(s.waypoints)
        w1 = s.waypoints[1]
        s.select(1)

        def keys(key, pred, what):
            page.keyboard.press(key)
            _until(pred, 30, what)

        keys("Delete", lambda: len(s.waypoints) == n - 1, "Delete to delete W1")
        keys("Control+z", lambda: len(s.waypoints) == n, "Ctrl+Z to undo it")
        assert s.waypoints[1] == w1
        keys("Control+Shift+z", lambda: len(s.waypoints) == n - 1, "Ctrl+Shift+Z to redo it")
        keys("Control+z", lambda: len(s.waypoints) == n, "Ctrl+Z again")
        s.select(1)
        keys("Escape", lambda: s.selected is None, "Esc to deselect")
        s.select(1)
        keys("f", lambda: s.waypoints[1].yaw_rad is None, "F to free W1's yaw")
        keys("f", lambda: s.waypoints[1].yaw_rad is not None, "F to fix it again")
        keys("i", lambda: len(s.waypoints) == n + 1 and s.selected == 2, "I to insert after W1")
        keys("Control+z", lambda: len(s.waypoints) == n, "Ctrl+Z")
        assert s.wait_idle(120)
        s.select(None)
        # The context menu: Ctrl+click on W2's sphere (its top: the gizmo lies on the ground).
        cam = next(iter(h.server.get_clients().values())).camera
        w2 = s.waypoints[2]
        u, v = _project(cam, (w2.x_m, w2.y_m, 0.09), VIEW)

        def retried(gesture, pred, what):
            # software WebGL on a loaded machine now and then drops a pointer event
            for _ in range(3):
                gesture()
                try:
                    return _until(pred, 20, what)
                except AssertionError:
                    continue
            raise AssertionError(f"three tries of {what}")

        def ctrl_click():
            page.keyboard.down("Control")
            page.mouse.click(u, v)
            page.keyboard.up("Control")

        retried(ctrl_click, lambda: s.menus_opened >= 1, "a Ctrl+click to open W2's menu")
        # The sphere is a few pixels wide: the menu is for the waypoint the click hit.
        i = s.last_menu[1]
        page.get_by_text(f"Waypoint W{i}").first.wait_for(timeout=30_000)
        assert s.selected == i and len(s.waypoints) == n, "the click added or moved nothing"

        def menu_shows_the_plan_on_screen():
            info = s.passing_info().get(i)
            if info is None:
                return None
            line = page.get_by_text(f"passed at t {info[0]:.2f} s at {info[1]:.2f} m/s")
            return info if line.count() and line.first.is_visible() else None

        t_i, _ = _until(menu_shows_the_plan_on_screen, 20, f"W{i}'s passing time in its menu")
        # The open menu follows a new plan: a lower speed limit passes W{i} later.
        speed = s.state.limits_dict["speed"]
        assert s.set_limit("speed", 0.6 * speed) and s.wait_idle(120)
        t_new, _ = _until(menu_shows_the_plan_on_screen, 20, "the menu to follow the new plan")
        assert t_new > t_i + 0.05, (t_i, t_new)
        page.get_by_role("button", name="Free yaw").click(force=True)
        _until(lambda: s.waypoints[i].yaw_rad is None, 30, "the menu's Free yaw")
        _until(lambda: page.get_by_text(f"Waypoint W{i}").count() == 0, 30, "the menu to close")
        time.sleep(1.0)

        def right_drag():  # a few pixels with the right button held, as a jittery right-click
            page.mouse.move(u, v)
            page.mouse.down(button="right")
            for k in range(1, 6):
                page.mouse.move(u + 3 * k, v)
                time.sleep(0.05)
            page.mouse.up(button="right")

        retried(right_drag, lambda: s.menus_opened >= 2, "a right-button drag to open W2's menu")
        i = s.last_menu[1]
        page.get_by_role("button", name=f"Delete W{i}").click(force=True)
        _until(lambda: len(s.waypoints) == n - 1, 30, "the menu's Delete")
        page.close()
    finally:
        h.stop()


def test_a_refused_import_is_not_shown_beside_vipers_upload_notice(browser, tmp_path):
    """D13: a refused upload showed viser's own "File uploaded successfully." beside the
    refusal. The refusal now stands alone (viser's notice is taken down), and stays."""
    h = start_scene("127.0.0.1", 0, autosave_path=tmp_path / "autosave.json")
    try:
        assert h.scene.wait_idle(120)
        page = _open(browser, h.url)
        page.get_by_role("tab", name="File").click()
        n = len(h.scene.waypoints)
        wps = [{"x": 0.01 * k, "y": 0.0} for k in range(200)]
        wps[0]["yaw"] = 0.0
        page.locator('input[type="file"]').first.set_input_files(files=[{
            "name": "too_many.json", "mimeType": "application/json",
            "buffer": json.dumps({"waypoints": wps}).encode(),
        }])
        page.get_by_text("Import refused").first.wait_for(timeout=30_000)
        t_refused = time.monotonic()
        # viser closes its own notice after a few seconds by itself: it must be gone
        # well before that, while the refusal stays.
        _until(lambda: page.get_by_text("File uploaded successfully").count() == 0
               and page.get_by_text("Uploading too_many.json").count() == 0, 10,
               "viser's upload notice to go")
        assert time.monotonic() - t_refused < 1.5, "viser's upload notice sat beside the refusal"
        assert h.scene.panel.upload_notices.hidden == 1
        time.sleep(3.0)
        assert page.get_by_text("Import refused").first.is_visible()
        assert "at most 64" in page.locator(".mantine-Notification-root", has_text="Import refused").first.inner_text()
        assert len(h.scene.waypoints) == n, "a refused import changed the scene"
        page.close()
    finally:
        h.stop()
