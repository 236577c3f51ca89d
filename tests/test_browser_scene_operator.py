"""The operator's leftovers of issue 16 in Debian's headless Chromium (Playwright), against a
real scene server on an ephemeral loopback port with the real planner: errors that stay,
a dead server shown plainly (D13).

Skips only if ``/usr/bin/chromium`` does not exist.
"""

from __future__ import annotations

import os
import time

import pytest

from server.scene import start_scene
from server.scene._watchdog import BANNER_ID, BANNER_TITLE
from tests.test_browser_scene import CHROMIUM, FLAGS, _until
from tests.test_browser_scene_ops import VIEW

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not os.path.exists(CHROMIUM), reason=f"{CHROMIUM} is absent"),
]

NOTIFICATION_CLOSE_S = 15.0
"""The longest a closing notification stayed up before (D13 measured 10-15 s)."""


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
        yield b
        b.close()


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
        box.press_sequentially("1e9", delay=80)
        page.get_by_text("Yaw refused").first.wait_for(timeout=30_000)
        assert page.get_by_text("beyond ±3600°", exact=False).first.is_visible()
        _until(lambda: box.input_value() == "90", 30, "the box to show the yaw again")
        assert s.waypoints[1].yaw_rad == pytest.approx(math.pi / 2), "the yaw changed"
        # A yaw within range typed the same way is taken.
        box.press("Control+a")
        box.press_sequentially("-30", delay=80)
        _until(lambda: s.waypoints[1].yaw_rad == pytest.approx(math.radians(-30)), 30, "yaw -30°")
        page.close()
    finally:
        h.stop()
