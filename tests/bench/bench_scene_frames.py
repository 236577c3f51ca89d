"""What one rendered frame of the 3D view costs, by element, in headless Chromium.

    .venv/bin/python tests/bench/bench_scene_frames.py [--seconds 3] [--rounds 2] [--mode orbit|drag]

A real scene server (the narrow gap, the real planner) and Debian's headless Chromium
(Playwright, software WebGL, 1280×720, as tests/_browser.py launches it). For each
candidate the server hides that element (the same ``visible`` flags the product sets) or
changes that setting, the page settles, and then frames are made to come continuously:

- ``orbit``: a ``requestAnimationFrame`` loop in the page turns the camera a little
  (viser's camera controls) and asks the viewer for a render, every frame;
- ``drag``: the mouse drags W2's gizmo arrow slowly (a step every 16 ms), as an operator
  does, with the live preview drawn by the server.

A probe queued after the viewer's render loop stamps each rendered frame and reads one
pixel back (which waits for the GPU process, so that the interval is the frame's whole
cost, not only its JavaScript). Printed: candidate → median frame interval (ms), p90,
frames per second; the candidates interleaved over ``--rounds`` rounds (the machine's load
drifts). The device-pixel-ratio rows reload the page with viser's ``?fixedDpr=``; every
other row runs at ``fixedDpr=1`` (viser's adaptive DPR would otherwise lower it to 0.75
after a few slow seconds and blur the comparison).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the service runs

import argparse
import itertools
import pathlib
import statistics
import sys
import time
from collections.abc import Callable

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
VIEW = {"width": 1280, "height": 720}

PROBE_JS = """() => {
  const canvas = [...document.querySelectorAll('canvas')]
    .sort((a, b) => b.width * b.height - a.width * a.height)[0];
  const gl = canvas.getContext('webgl2') || canvas.getContext('webgl');
  const one = new Uint8Array(4);
  let t = [], on = false, orbit = false, k = 0;
  function tick(now) {
    if (on) {
      gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, one);  // wait for the GPU
      t.push(performance.now());
      if (orbit) {
        const m = window.__viserMutable;
        // A slow turn back and forth: the view stays on the scene.
        m.cameraControl.rotate(0.004 * (Math.floor(k / 150) % 2 ? -1 : 1), 0, false);
        k++;
        m.requestRender();
      }
    }
    requestAnimationFrame(tick);
  }
  requestAnimationFrame(tick);
  window.__frames = {
    start(o) { t = []; on = true; orbit = o; },
    stop() { on = false; return t; },
    info() { const i = window.__viserTestpoints.rendererInfo;
             return {calls: i.render.calls, triangles: i.render.triangles, lines: i.render.lines,
                     programs: (i.programs || []).length, textures: i.memory.textures,
                     geometries: i.memory.geometries}; },
  };
}"""


PLOTS_OPEN = "+ Plots tab open (an addition)"


def _candidates(h) -> dict[str, Callable[[bool], None]]:
    """Candidate → ``apply(hidden)``: hides (True) or restores (False) that element."""
    s = h.scene
    n = s.nodes
    srv = h.server

    def node(*names: str) -> Callable[[bool], None]:
        def apply(hidden: bool) -> None:
            for name in names:
                hd = srv.scene.get_handle_by_name(name)
                if hd is not None:
                    hd.visible = not hidden
        return apply

    def each_wp(key: str) -> Callable[[bool], None]:
        def apply(hidden: bool) -> None:
            for wh in n.wp_handles:
                wh[key].visible = not hidden
        return apply

    def yaw_marks(hidden: bool) -> None:
        for i in range(len(n.wp_handles)):
            hd = srv.scene.get_handle_by_name(f"/waypoints/wp_{i}/yaw")
            if hd is not None:
                hd.visible = not hidden

    def lights(hidden: bool) -> None:
        srv.scene.configure_default_lights(enabled=not hidden, cast_shadow=False)

    def env_map(hidden: bool) -> None:
        if hidden:
            srv.scene.configure_environment_map(None)
        else:
            srv.scene.configure_environment_map("city")  # viser's default preset

    def everything(hidden: bool) -> None:
        for f in (node("/robot", "/ground", "/plan/path", "/plan/flat_path", "/plan/yaw_arrows"),
                  each_wp("gizmo"), lights, env_map):
            f(hidden)

    return {
        "nothing hidden": lambda hidden: None,
        "robot (URDF visuals)": node("/robot"),
        "grid": node("/ground"),
        "path lines (path, flat, arrows)": node("/plan/path", "/plan/flat_path", "/plan/yaw_arrows"),
        "yaw marks": yaw_marks,
        "labels (HTML)": each_wp("label"),
        "waypoint spheres": each_wp("sphere"),
        "waypoints (gizmo+sphere+label+mark)": each_wp("gizmo"),
        "default lights": lights,
        "environment map": env_map,
        "everything above": everything,
        # The charts' tab opened in the panel (the Limits tab is open by default, and a
        # hidden tab's charts are not drawn): an addition too.
        PLOTS_OPEN: lambda hidden: None,
        # An addition, not a removal: the ghost is hidden by default ("hidden" shows it).
        "+ ghost shown (an addition)": lambda hidden: n.show_ghost(hidden),
    }


def _open(p, h, dpr: float | None):
    from tests._browser import CHROMIUM, FLAGS

    browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
    page = browser.new_page(viewport=VIEW)
    page.goto(h.url + (f"?fixedDpr={dpr:g}" if dpr is not None else ""))
    page.get_by_text("Duration").first.wait_for(timeout=120_000)
    page.evaluate(PROBE_JS)
    time.sleep(3.0)
    return browser, page


def _run_one(page, h, mode: str, seconds: float, k: int) -> list[float]:
    if mode == "orbit":
        page.evaluate("() => window.__frames.start(true)")
        time.sleep(seconds)
        t = page.evaluate("() => window.__frames.stop()")
    else:
        from tests.test_browser_scene_ops import _arrow_grip

        s = h.scene
        cam = next(iter(h.server.get_clients().values())).camera
        grip, d = _arrow_grip(cam, s.waypoints[2])
        sign = 1.0 if k % 2 == 0 else -1.0
        page.mouse.move(*grip)
        page.mouse.down()
        page.mouse.move(*(grip + sign * 4 * d))
        time.sleep(0.3)
        page.evaluate("() => window.__frames.start(false)")
        steps = int(seconds / 0.0167)
        for j in range(steps):
            page.mouse.move(*(grip + sign * (4 + 0.5 * j * 120 / steps) * d))
            page.wait_for_timeout(16)
        t = page.evaluate("() => window.__frames.stop()")
        page.mouse.up()
        s.wait_idle(60)
    return [b - a for a, b in itertools.pairwise(t)]


def measure(
    mode: str, seconds: float, rounds: int, dprs: tuple[float, ...],
    report: Callable[[dict, dict, int], None] | None = None,
) -> dict[str, list[float]]:
    """Candidate → frame intervals, ms; ``report(intervals, renderer info, round)`` after
    each round (a long drag run shows its figures as it goes)."""
    from playwright.sync_api import sync_playwright

    from server.scene import start_scene

    h = start_scene("127.0.0.1", 0, autosave_path=None)
    assert h.scene.wait_idle(120)
    out: dict[str, list[float]] = {}
    info: dict[str, dict] = {}
    cands = _candidates(h)
    try:
        with sync_playwright() as p:
            for r in range(rounds):
                browser, page = _open(p, h, 1.0)
                for k, (name, apply) in enumerate(cands.items()):
                    if name == PLOTS_OPEN:
                        page.get_by_role("tab", name="Plots").click()
                    apply(True)
                    time.sleep(1.0)  # the change reaches the page and its first frames pass
                    out.setdefault(name, []).extend(_run_one(page, h, mode, seconds, k + r))
                    info[name] = page.evaluate("() => window.__frames.info()")
                    apply(False)
                    if name == PLOTS_OPEN:
                        page.get_by_role("tab", name="Limits").click()
                    time.sleep(0.5)
                browser.close()
                for dpr in dprs:
                    browser, page = _open(p, h, dpr)
                    name = f"device pixel ratio {dpr:g} (nothing hidden)"
                    out.setdefault(name, []).extend(_run_one(page, h, mode, seconds, r))
                    info[name] = page.evaluate("() => window.__frames.info()")
                    browser.close()
                if report is not None:
                    report(out, info, r + 1)
    finally:
        h.stop()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="frames per candidate, seconds")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--mode", choices=("orbit", "drag"), default="orbit")
    ap.add_argument("--dpr", type=float, nargs="*", default=[0.75, 0.5])
    args = ap.parse_args()

    def report(res: dict, info: dict, done: int) -> None:
        _table(args, res, info, done)

    measure(args.mode, args.seconds, args.rounds, tuple(args.dpr), report)
    return 0


def _table(args: argparse.Namespace, res: dict, info: dict, done: int) -> None:
    base = statistics.median(res["nothing hidden"]) if res.get("nothing hidden") else float("nan")
    print(f"mode {args.mode}, {done} of {args.rounds} rounds × {args.seconds:g} s, 1280×720, software WebGL; "
          f"load {os.getloadavg()[0]:.1f}")
    print(f"{'hidden':40s} {'median ms':>9s} {'p90 ms':>7s} {'fps':>5s} {'Δ ms':>6s} "
          f"{'n':>4s}  draw calls / triangles / lines")
    for name, xs in res.items():
        a = np.asarray(xs)
        if not len(a):
            print(f"{name:40s} no frames")
            continue
        med = statistics.median(a)
        i = info.get(name, {})
        print(f"{name:40s} {med:9.1f} {np.percentile(a, 90):7.1f} {1000 / med:5.1f} "
              f"{med - base:+6.1f} {len(a):4d}  {i.get('calls')} / {i.get('triangles')} / {i.get('lines')}")
    sys.stdout.flush()


if __name__ == "__main__":
    raise SystemExit(main())
