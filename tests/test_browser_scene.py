"""The 3D scene in a real browser: Debian's Chromium, headless, driven by Playwright, against
a real scene server on an ephemeral loopback port with the real planner.

It waits for the GUI, clicks Play and Pause, clicks the ground to add a waypoint (and checks
the server saw it, in a second tab too), takes a screenshot (copied to
``docs/screenshot_scene.png`` when CMD_PLANNER_WRITE_DOCS=1) and checks that the robot's pixels are in the 3D view by
hiding the robot and comparing.

Nothing is installed at run time: Chromium comes from the system (``apt-get install -y
chromium``); ``playwright install`` is never needed. The test skips only if
``/usr/bin/chromium`` does not exist.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from server.scene import start_scene
from tests._browser import CHROMIUM, FLAGS

DOCS = Path(__file__).resolve().parents[1] / "docs"
VIEW = {"width": 1280, "height": 800}
PANEL_LEFT_PX = 870  # the GUI panel covers x >= this at 1280 px
TARGET = (2.5, 0.6, 0.0)  # where the browser clicks the ground: beyond the last waypoint

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(
        not os.path.exists(CHROMIUM),
        reason=f"{CHROMIUM} is absent: install Debian's chromium (apt-get install -y chromium)",
    ),
]


def _until(pred, timeout_s: float, what: str, poll_s: float = 0.1):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(poll_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def _project(camera, point) -> tuple[float, float]:
    """Pixel (u, v) of a world point in a client's view (OpenCV camera convention)."""
    from viser import transforms as vtf

    R = vtf.SO3(np.asarray(camera.wxyz)).as_matrix()
    pc = R.T @ (np.asarray(point, dtype=float) - np.asarray(camera.position))
    assert pc[2] > 0, "the point is behind the camera"
    f = (VIEW["height"] / 2) / np.tan(camera.fov / 2)
    return VIEW["width"] / 2 + f * pc[0] / pc[2], VIEW["height"] / 2 + f * pc[1] / pc[2]


def _png_to_array(png: bytes) -> np.ndarray:
    import io

    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)


@pytest.fixture
def scene(tmp_path):
    h = start_scene("127.0.0.1", 0, autosave_path=tmp_path / "autosave.json")
    assert h.scene.wait_idle(120)
    yield h
    h.stop()


def test_scene_in_headless_chromium(scene, tmp_path):
    from playwright.sync_api import sync_playwright

    s = scene.scene
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
        try:
            page = browser.new_page(viewport=VIEW)
            page.goto(scene.url)
            # The GUI text first, then the server seeing the client.
            page.get_by_text("Duration").first.wait_for(timeout=60_000)
            _until(lambda: len(scene.server.get_clients()) >= 1, 30, "the server to see the client")
            n0 = len(s.waypoints)
            page.get_by_text(f"{n0} waypoints").first.wait_for(timeout=30_000)

            # A second tab sees the same shared scene.
            page2 = browser.new_page(viewport=VIEW)
            page2.goto(scene.url)
            page2.get_by_text(f"{n0} waypoints").first.wait_for(timeout=60_000)
            _until(lambda: len(scene.server.get_clients()) >= 2, 30, "the second tab")

            # Close the "Software WebGL rendering detected" notification if it shows.
            note = page.get_by_text("Software WebGL rendering detected")
            if note.count():
                page.locator(".mantine-Notification-closeButton").first.click()

            # Play, then Pause.
            page.get_by_role("button", name="Play").click()
            _until(lambda: s.playing, 15, "the server to start playback")
            page.get_by_role("button", name="Pause").click(timeout=90_000)
            _until(lambda: not s.playing, 15, "the server to pause playback")
            t_paused = s.t_s
            assert t_paused > 0.0

            # Click the ground where the world point TARGET is seen (projected with the
            # client's own camera) to add a waypoint there.
            client = next(iter(scene.server.get_clients().values()))
            u, v = _project(client.camera, TARGET)
            assert 0 < u < PANEL_LEFT_PX and 0 < v < VIEW["height"], (u, v)
            page.mouse.click(u, v)
            _until(lambda: len(s.waypoints) == n0 + 1, 20, "the server to see the new waypoint")
            new = s.waypoints[-1]
            assert new.yaw_rad is None
            # Within a few pixels' worth of ground of the target.
            assert np.hypot(new.x_m - TARGET[0], new.y_m - TARGET[1]) < 0.05, new
            assert s.wait_idle(120)
            assert s.last_error is None, s.last_error
            assert len(s.view.request["waypoints"]) == n0 + 1
            # Both tabs show the new count.
            page.get_by_text(f"{n0 + 1} waypoints").first.wait_for(timeout=30_000)
            page2.get_by_text(f"{n0 + 1} waypoints").first.wait_for(timeout=30_000)
            page2.close()

            # Pose the robot mid-plan (leaning), let software WebGL render, screenshot.
            s.seek(0.3)
            time.sleep(4.0)
            shot = page.screenshot()
            s.robot_root.visible = False
            time.sleep(4.0)
            hidden = page.screenshot()
            s.robot_root.visible = True
        finally:
            browser.close()

    a, b = _png_to_array(shot), _png_to_array(hidden)
    view_a, view_b = a[:, :PANEL_LEFT_PX], b[:, :PANEL_LEFT_PX]
    # Not blank: the 3D area has structure (grid, path, robot), not one flat colour.
    assert view_a.std() > 5.0
    # The robot's pixels: what changes when only the robot is hidden.
    changed = np.any(np.abs(view_a - view_b) > 40, axis=2)
    assert changed.sum() > 2000, f"only {changed.sum()} pixels belong to the robot"
    # ... and they include its blue and dark (wheel) materials.
    blue = (view_a[..., 2] > view_a[..., 0] + 60) & changed
    assert blue.sum() > 100, "the robot's blue body panels are not visible"

    out = tmp_path / "screenshot_scene.png"
    out.write_bytes(shot)
    print(f"\nscreenshot: {out} ({changed.sum()} robot pixels)")
    if os.environ.get("CMD_PLANNER_WRITE_DOCS") == "1":  # refresh docs/ on request only
        DOCS.mkdir(exist_ok=True)
        shutil.copyfile(out, DOCS / "screenshot_scene.png")
