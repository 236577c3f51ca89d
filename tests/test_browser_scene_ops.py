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
from tests.test_browser_scene import CHROMIUM, FLAGS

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
