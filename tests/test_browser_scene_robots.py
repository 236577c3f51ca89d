"""A robot that is not in the repository, drawn in Debian's headless Chromium (Playwright):
the test copies mini_cmd into a temporary folder under another name and colour (its STL and
OBJ meshes, ``package://`` and relative URIs included), serves it with
``cmd-planner serve --robot PARAMS.json`` next to the built-in robot, picks it in the view's
robot selector, and checks that its colour appears in the 3D view where the built-in robot
was. Skips only if ``/usr/bin/chromium`` does not exist.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import time

import numpy as np
import pytest

import robot_description
from tests.test_browser_scene import CHROMIUM, FLAGS, _until
from tests.test_browser_scene_ops import VIEW, _free_port, _rgb

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not os.path.exists(CHROMIUM), reason=f"{CHROMIUM} is absent"),
]

NAME = "their_cmd"
TEAL = (0.0, 0.6, 0.6)
"""The copy's body colour (mini_cmd's is orange, the built-in robot's blue)."""
TEAL_MIN_PX = 40
"""The copy is 0.40 m tall: a few hundred pixels at the default camera, mostly its body."""
SCENE_RIGHT_PX = 860  # the GUI panel covers x >= about this at 1280 px


def write_their_robot(folder) -> str:
    """mini_cmd copied into ``folder`` (another package name: its ``package://mini_cmd``
    URIs resolve against the URDF's folder) as robot ``their_cmd`` in teal."""
    src = robot_description.directory() / "mini_cmd"
    dest = folder / "their_pkg"
    shutil.copytree(src, dest, ignore=shutil.ignore_patterns("*.py", "__pycache__"))
    (dest / "mini_cmd.urdf").unlink()
    urdf = (src / "mini_cmd.urdf").read_text()
    assert urdf.count('<robot name="mini_cmd">') == 1 and "0.95 0.55 0.12 1" in urdf
    urdf = urdf.replace('<robot name="mini_cmd">', f'<robot name="{NAME}">')
    urdf = urdf.replace("0.95 0.55 0.12 1", " ".join(str(c) for c in TEAL) + " 1")
    (dest / f"{NAME}.urdf").write_text(urdf)
    params = json.loads((src / "mini_cmd.params.json").read_text())
    params.update(name=NAME, urdf=f"{NAME}.urdf")
    (dest / "mini_cmd.params.json").unlink()
    path = dest / f"{NAME}.params.json"
    path.write_text(json.dumps(params, indent=2))
    return str(path)


def _teal_px(img: np.ndarray) -> int:
    """Pixels of the teal body under any lighting: green ≈ blue, well above red."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(((g > 70) & (np.abs(g - b) < 30) & (g - r > 50)).sum())


def test_a_served_robot_from_a_temp_folder_is_drawn_after_picking_it(tmp_path):
    import subprocess
    import sys
    import urllib.request

    from playwright.sync_api import sync_playwright

    params = write_their_robot(tmp_path)
    port = _free_port()
    env = {**os.environ, "XDG_STATE_HOME": str(tmp_path / "state")}
    proc = subprocess.Popen(
        [sys.executable, "-m", "server", "serve", "--port", "0", "--viser-port", str(port),
         "--workers", "1", "--no-warm", "--no-autosave", "--robot", params],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True,
    )

    def up():
        try:
            urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=1).close()
            return True
        except OSError:
            if proc.poll() is not None:
                pytest.fail(f"serve exited: {proc.stderr.read().decode()[-2000:]}")
            return False

    try:
        _until(up, 120, "the served 3D view")
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
            page = browser.new_page(viewport=VIEW)
            page.goto(f"http://127.0.0.1:{port}/")
            page.get_by_text("Duration").first.wait_for(timeout=120_000)
            page.get_by_text("robot cmd_robot", exact=False).first.wait_for(timeout=30_000)
            time.sleep(2.0)

            def scene_px():
                return _rgb(page.screenshot(timeout=120_000))[:, :SCENE_RIGHT_PX]

            before = scene_px()
            assert _teal_px(before) < 50, "teal before the robot is picked"
            # force: software WebGL starves the animation frames Playwright's stability
            # check waits for
            page.get_by_label("Robot", exact=True).click(force=True)
            page.get_by_role("option", name=NAME).click(force=True)
            page.get_by_text(f"robot {NAME}", exact=False).first.wait_for(timeout=60_000)
            page.get_by_text("Duration").first.wait_for(timeout=60_000)
            shots: list[np.ndarray] = []

            def teal_drawn() -> bool:
                shots.append(scene_px())
                return _teal_px(shots[-1]) > TEAL_MIN_PX

            _until(teal_drawn, 90, "the picked robot's teal body in the 3D view", poll_s=2.0)
            after = shots[-1]
            changed = int((np.abs(after - before).sum(axis=2) > 60).sum())
            print(f"teal px {_teal_px(before)} -> {_teal_px(after)}, {changed} px changed")
            assert changed > 2000, f"only {changed} px changed"
            browser.close()
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
