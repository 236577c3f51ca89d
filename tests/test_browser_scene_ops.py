"""The 3D view as an operator drives it, in Debian's headless Chromium (Playwright), against
a real scene server on an ephemeral loopback port with the real planner: the plots draw,
two tabs editing the same waypoint, the layout at 1280×720.

Skips only if ``/usr/bin/chromium`` does not exist (``apt-get install -y chromium``).
"""

from __future__ import annotations

import io
import os
import re
import time

import numpy as np
import pytest

from server.scene import start_scene
from tests.test_browser_scene import CHROMIUM, FLAGS, _until

VIEW = {"width": 1280, "height": 720}

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not os.path.exists(CHROMIUM), reason=f"{CHROMIUM} is absent"),
]


def _rgb(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
        yield b
        b.close()


@pytest.fixture
def scene(tmp_path):
    h = start_scene("127.0.0.1", 0, autosave_path=tmp_path / "autosave.json")
    assert h.scene.wait_idle(120)
    yield h
    h.stop()


def _open(browser, scene):
    page = browser.new_page(viewport=VIEW)
    page.goto(scene.url)
    page.get_by_text("Duration").first.wait_for(timeout=90_000)
    return page


def test_plots_draw_their_curves_on_a_seconds_axis(browser, scene):
    """D1: the charts draw (a NaN in any series blanked them) on an axis in seconds."""
    page = _open(browser, scene)
    chart = page.locator(".uplot").first
    chart.wait_for(timeout=30_000)
    chart.evaluate("e => e.scrollIntoView()", timeout=90_000)
    scene.scene.seek(1.013)  # a cursor in the chart
    time.sleep(1.5)
    # uPlot draws tick labels on its canvas; the legend shows the hovered x as text.
    over = chart.locator(".u-over")
    box = over.bounding_box()
    page.mouse.move(box["x"] + 0.5 * box["width"], box["y"] + 0.5 * box["height"])
    time.sleep(0.5)
    legend = chart.locator(".u-legend").inner_text()
    m = re.search(r"t \(s\):?\s*(.*?)\s*now", legend, re.S)
    assert m, legend
    assert not re.search(r"/|am|pm", m.group(1)), f"a date axis: {legend!r}"
    t_hover = float(m.group(1))
    assert 0.5 < t_hover < scene.scene.view.duration_s, t_hover  # mid-chart, in seconds
    img = _rgb(chart.screenshot(animations="disabled", timeout=60_000))
    # Ṡ1 is drawn in #1f77b4 and the ±limit lines in #d62728.
    blue = (np.abs(img - (31, 119, 180)).sum(axis=2) < 60).sum()
    red = (np.abs(img - (214, 39, 40)).sum(axis=2) < 60).sum()
    assert blue > 150, f"the speed curve is not drawn ({blue} px)"
    assert red > 300, f"the limit lines are not drawn ({red} px)"
    page.close()


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serve(env, viser_port):
    import subprocess
    import sys
    import urllib.request

    proc = subprocess.Popen(
        [sys.executable, "-m", "server", "serve", "--port", "0", "--viser-port", str(viser_port),
         "--workers", "1", "--no-warm"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )

    def up():
        try:
            urllib.request.urlopen(f"http://127.0.0.1:{viser_port}/", timeout=1).close()
            return True
        except OSError:
            return proc.poll() is not None and pytest.fail("serve exited")

    _until(up, 90, "the served 3D view")
    return proc


def test_serve_autosaves_by_default_and_a_reconnecting_tab_is_told(browser, tmp_path):
    """D2: `cmd-planner serve` autosaves to the per-user default; after a SIGKILL and a
    restart the work is restored and the open tab, reconnecting, says so."""
    import json
    import signal

    env = {**os.environ, "XDG_STATE_HOME": str(tmp_path / "state")}
    saved = tmp_path / "state" / "cmd-planner" / "scene_autosave.json"
    port = _free_port()
    proc = _serve(env, port)
    try:
        page = browser.new_page(viewport=VIEW)
        page.goto(f"http://127.0.0.1:{port}/")
        page.get_by_text("Duration").first.wait_for(timeout=90_000)
        page.get_by_text("No autosave yet").first.wait_for(timeout=10_000)
        page.mouse.click(300, 600)  # the ground in front of the camera: adds a waypoint
        page.get_by_text("5 waypoints").first.wait_for(timeout=30_000)
        _until(lambda: saved.exists() and len(json.loads(saved.read_text())["waypoints"]) == 5,
               20, "the autosave")
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)
        proc = _serve(env, port)
        # The same tab reconnects by itself and is told what the restart restored.
        page.get_by_text("Restored 5 waypoints").first.wait_for(timeout=90_000)
        page.get_by_text("This server started at").first.wait_for(timeout=30_000)
        assert page.get_by_text("5 waypoints").count() >= 1
        page.close()
    finally:
        with __import__("contextlib").suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)
