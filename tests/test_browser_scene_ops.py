"""The 3D view as an operator drives it, in Debian's headless Chromium (Playwright), against
a real scene server on an ephemeral loopback port with the real planner: the plots draw,
two tabs editing the same waypoint, the layout at 1280×720.

Skips only if ``/usr/bin/chromium`` does not exist (``apt-get install -y chromium``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import os
import re
import time
from pathlib import Path

import numpy as np
import pytest

from server.scene import start_scene
from tests._browser import CHROMIUM
from tests.test_browser_scene import _until

VIEW = {"width": 1280, "height": 720}

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not os.path.exists(CHROMIUM), reason=f"{CHROMIUM} is absent"),
]


def _rgb(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)


@pytest.fixture
def scene(tmp_path):
    h = start_scene("127.0.0.1", 0, autosave_path=tmp_path / "autosave.json")
    assert h.scene.wait_idle(120)
    yield h
    h.stop()


DOCS = Path(__file__).resolve().parents[1] / "docs"


def _docs_shot(page, name):
    """Refresh a screenshot in docs/ on request only (CMD_PLANNER_WRITE_DOCS=1)."""
    if os.environ.get("CMD_PLANNER_WRITE_DOCS") == "1":
        if page.get_by_text("Software WebGL rendering detected").count():
            with contextlib.suppress(Exception):  # the first notification is that one
                page.locator(".mantine-Notification-closeButton").first.click(timeout=5_000)
        time.sleep(1.0)
        page.screenshot(path=str(DOCS / name), timeout=120_000)


def _open(browser, scene):
    page = browser.new_page(viewport=VIEW)
    page.goto(scene.url)
    page.get_by_text("Duration").first.wait_for(timeout=90_000)
    return page


def test_plots_draw_their_curves_on_a_seconds_axis(browser, scene):
    """D1: the charts draw (a NaN in any series blanked them) on an axis in seconds."""
    page = _open(browser, scene)
    page.get_by_role("tab", name="Plots").click()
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
    # The hover a scene node cannot give (docs/scene.md): the legend holds the speed there.
    v = re.search(r"Ṡ1 \(m/s\):?\s*(-?[0-9.]+)", legend)
    assert v, legend
    t_data, _cursor, s1 = scene.scene.plot_data("speed")[:3]
    k = int(np.argmin(np.abs(t_data - t_hover)))
    assert float(v.group(1)) == pytest.approx(float(s1[k]), abs=0.05), (legend, t_data[k], s1[k])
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


def _project(camera, point, view=VIEW) -> np.ndarray:
    from viser import transforms as vtf

    R = vtf.SO3(np.asarray(camera.wxyz)).as_matrix()
    pc = R.T @ (np.asarray(point, dtype=float) - np.asarray(camera.position))
    f = (view["height"] / 2) / np.tan(camera.fov / 2)
    return np.array([view["width"] / 2 + f * pc[0] / pc[2], view["height"] / 2 + f * pc[1] / pc[2]])


def _arrow_grip(camera, w, fraction=0.55):
    """Screen point on waypoint ``w``'s gizmo arrow along its body x axis, and that
    direction. The gizmo is turned to the waypoint's yaw; ``fixed``: GIZMO_PX pixels long
    as if facing the camera at its depth, so the world length is that many pixels' worth."""
    from server.scene._nodes import GIZMO_PX

    p = np.array([w.x_m, w.y_m, 0.0])
    yaw = w.yaw_rad or 0.0
    depth = np.linalg.norm(p - np.asarray(camera.position))
    length_m = GIZMO_PX * 2 * depth * np.tan(camera.fov / 2) / VIEW["height"]
    axis = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    a = _project(camera, p)
    b = _project(camera, p + fraction * length_m * axis)
    d = (b - a) / np.linalg.norm(b - a)
    return b, d


def test_drag_add_undo_and_a_two_tab_conflict(browser, scene):
    """D3 in the browser: tab A drags W2, tab B grabs the same gizmo meanwhile; A's
    release keeps A's position, B is refused and told; then add by click and undo."""
    s = scene.scene
    pa = _open(browser, scene)
    pb = _open(browser, scene)
    _until(lambda: len(scene.server.get_clients()) >= 2, 30, "two tabs")
    ids = sorted(scene.server.get_clients())
    cam = scene.server.get_clients()[ids[0]].camera
    w2 = s.waypoints[2]
    grip, d = _arrow_grip(cam, w2)
    # A grabs W2's arrow and drags it.
    pa.mouse.move(*(grip - 3 * d))
    time.sleep(0.3)
    pa.mouse.move(*grip)  # hover first: the gizmo highlights the arrow it will drag
    time.sleep(0.5)
    pa.mouse.down()
    for k in range(1, 9):
        pa.mouse.move(*(grip + 8 * k * d))
        time.sleep(0.1)
    _until(lambda: 2 in s.drags.holders, 30, "A to hold W2")
    holder = s.drags.holders[2]
    pb.get_by_text(f"held by tab {holder}").first.wait_for(timeout=30_000)
    # B grabs the same gizmo, where A has moved it by now, and pulls the other way.
    time.sleep(1.0)
    gx, gy = s.drags.holder_xy(2)
    grip_b, _ = _arrow_grip(cam, dataclasses.replace(w2, x_m=gx, y_m=gy))
    pb.mouse.move(*(grip_b - 3 * d))
    time.sleep(0.3)
    pb.mouse.move(*grip_b)
    time.sleep(0.5)
    pb.mouse.down()
    for k in range(1, 6):
        pb.mouse.move(*(grip_b - 10 * k * d))
        time.sleep(0.1)
    _until(lambda: s.drags.refused, 30, "B's grab to be refused")
    pa.mouse.up()  # A releases first
    _until(lambda: 2 not in s.drags.holders, 30, "A's release")
    pb.mouse.up()
    assert s.wait_idle(120)
    moved = s.waypoints[2]
    # A's move: along W2's heading (+y for yaw 90°), away from B's direction.
    assert moved.y_m - w2.y_m > 0.05, (w2, moved)
    assert abs(moved.x_m - w2.x_m) < 0.05
    pb.get_by_text("Drag refused").first.wait_for(timeout=30_000)
    _docs_shot(pb, "scene_conflict.png")
    assert [n for n in s.notices if n.title == "Drag refused" and n.client_id != holder]
    assert s.view.request["waypoints"][2]["y"] == pytest.approx(moved.y_m)
    # Add by a click on the ground far from the waypoints, then undo it with Ctrl+Z.
    n = len(s.waypoints)
    pa.mouse.click(300, 620)
    _until(lambda: len(s.waypoints) == n + 1, 30, "the click to add a waypoint")
    pa.keyboard.press("Control+z")
    _until(lambda: len(s.waypoints) == n, 30, "Ctrl+Z to undo the add")
    assert s.waypoints[2] == moved
    pa.close()
    pb.close()


def test_a_limit_violation_is_marked_in_the_status_on_the_path_and_on_the_plot(browser, scene):
    """D4 in the browser: the paper's fig. 4 request at accel 2.0 needs more torque than
    the motors have; the view says so and marks where, in the 3D view and on the chart."""
    s = scene.scene
    fig4 = json.loads((Path(__file__).parent / "scenarios" / "fig4_three_waypoints.json").read_text())
    # the paper's mode: accel only shapes the allocation (the default keeps the motors' limit)
    fig4["request"]["options"] = {**fig4["request"].get("options", {}), "accel_limit": "allocation"}
    assert s.import_json(json.dumps(fig4)) and s.wait_idle(120)
    s.seek(3.85)  # the robot at the over-torque stretch
    page = _open(browser, scene)
    page.get_by_text("LIMIT EXCEEDED").first.wait_for(timeout=60_000)
    assert "limits certified" not in page.locator("body").inner_text()
    # Software WebGL takes seconds for the first frame: look until the band shows.
    deadline, seen = time.monotonic() + 90, 0
    while time.monotonic() < deadline:
        time.sleep(3.0)
        shot = _rgb(page.screenshot(timeout=120_000))[:, :870]
        magenta = (shot[..., 0] > 200) & (shot[..., 2] > 200) & (shot[..., 1] < 80)
        seen = int(magenta.sum())
        if seen > 50:
            break
    assert seen > 50, f"no violation band on the path ({seen} px)"
    _docs_shot(page, "scene_violation.png")
    page.get_by_role("tab", name="Plots").click()
    chart = page.locator(".uplot").nth(3)  # speed, yaw rate, lean, torque
    chart.evaluate("e => e.scrollIntoView()", timeout=90_000)
    time.sleep(1.5)
    assert "OVER" in chart.inner_text()
    img = _rgb(chart.screenshot(animations="disabled", timeout=60_000))
    over = (np.abs(img - (255, 0, 255)).sum(axis=2) < 60).sum()
    assert over > 30, f"the over-limit torque is not marked on the chart ({over} px)"
    _docs_shot(page, "scene_plots.png")
    page.close()


def test_the_default_view_at_1280x720_shows_status_and_limits_without_scrolling(browser, scene):
    """#16 layout: at 1280×720 the status (with its verdict) and every limit box are in
    the viewport as the page opens; neither the page nor the panel has to scroll."""
    page = _open(browser, scene)
    page.get_by_text("limits certified").first.wait_for(timeout=60_000)
    vh = VIEW["height"]
    status = page.get_by_text("Duration").first.bounding_box()
    assert status is not None and status["y"] >= 0 and status["y"] + status["height"] <= vh, status
    for label in ("Speed (m/s)", "Yaw rate (rad/s)", "Accel (m/s²)", "Yaw accel (rad/s²)"):
        box = page.get_by_text(label, exact=True).first.bounding_box()
        assert box is not None and box["y"] + box["height"] <= vh, (label, box)
    replan = page.get_by_role("button", name="Replan").first.bounding_box()
    assert replan is not None and replan["y"] + replan["height"] <= vh, replan
    assert page.evaluate("() => document.scrollingElement.scrollHeight <= window.innerHeight + 1")
    _docs_shot(page, "scene_default_720.png")
    page.close()
