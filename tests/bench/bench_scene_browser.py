"""Mouse-up to the new path's pixels, measured in the browser (issue 15's 3D-view target).

    .venv/bin/python tests/bench/bench_scene_browser.py [--n 12] [--ref REV]
    .venv/bin/python tests/bench/bench_scene_browser.py --first-render 10 [--ref REV]
    .venv/bin/python tests/bench/bench_scene_browser.py --preview 6 [--ref REV]

A real scene server (the narrow gap, the real planner) and Debian's headless Chromium
(Playwright, software WebGL, 1280×720). ``--n`` times the test drags W2's gizmo arrow by
about 50 px with the mouse, alternating direction, and releases it. In the page, a
capturing ``pointerup`` listener on ``window`` stamps the release, and a
``requestAnimationFrame`` probe (registered after the viewer's render loop, so it runs
right after each render) reads the WebGL canvas back (every 4th pixel each way) and stamps
each rendered frame. Once the plan is drawn and the page has settled, the last frame is the
reference: the latency is from the release to the first frame after it that equals the
reference (at most ``--match-px`` sampled pixels differ by more than 60 in RGB sum; the
cyan preview and the old path differ by hundreds). Frames the viewer did not render read
back as all zero and are skipped. The frame interval is printed too: it bounds the
resolution.

``--preview N``: instead, N slow drags of W2 (2 s each, a mouse step every 16 ms): the
live preview's rate as the browser draws it. Each rendered frame is read back and its cyan
preview pixels (the colour only the preview has) located; a frame whose cyan centroid
moved by more than half a pixel is a new preview drawn. Printed per drag: previews drawn
per second in the browser, previews the server sent per second, and frames per second.

``--ref REV`` measures REV too, in the same run, interleaved (A, B, A, B): REV's tree is
``git archive``d into /tmp and the scene is imported from there in a subprocess.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the service runs

import argparse
import itertools
import json
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve()
ROOT = HERE.parents[2]
VIEW = {"width": 1280, "height": 720}


def _tree_from_args(argv: list[str]) -> pathlib.Path:
    if "--tree" in argv:
        return pathlib.Path(argv[argv.index("--tree") + 1])
    return ROOT


TREE = _tree_from_args(sys.argv)
sys.path.insert(0, str(TREE))
if TREE != ROOT:
    sys.path.insert(1, str(ROOT))  # the test helpers below come from this tree


PROBE_JS = """() => {
  const canvas = [...document.querySelectorAll('canvas')]
    .sort((a, b) => b.width * b.height - a.width * a.height)[0];
  const gl = canvas.getContext('webgl2') || canvas.getContext('webgl');
  let frames = [], ups = [], on = false;
  window.addEventListener('pointerup', e => { if (on) ups.push(e.timeStamp); }, true);
  function sample() {
    const W = gl.drawingBufferWidth, H = gl.drawingBufferHeight;
    const buf = new Uint8Array(W * H * 4);
    gl.readPixels(0, 0, W, H, gl.RGBA, gl.UNSIGNED_BYTE, buf);
    const out = [];
    let any = false;
    for (let y = 0; y < H; y += 4) for (let x = 0; x < W; x += 4) {
      const i = 4 * (y * W + x);
      out.push(buf[i], buf[i + 1], buf[i + 2]);
      any = any || buf[i] || buf[i + 1] || buf[i + 2];
    }
    return any ? out : null;
  }
  function tick(t) {
    if (on) { const px = sample(); if (px) frames.push({t, px}); }
    requestAnimationFrame(tick);
  }
  requestAnimationFrame(tick);
  window.__probe = {
    start() { frames = []; ups = []; on = true; },
    stop(matchPx) {
      on = false;
      if (!ups.length || !frames.length) return {latency_ms: null, intervals_ms: []};
      const up = ups[ups.length - 1], ref = frames[frames.length - 1].px;
      let hit = null;
      for (const f of frames) {
        if (f.t < up) continue;
        let diff = 0;
        for (let i = 0; i < ref.length; i += 3) {
          if (Math.abs(f.px[i] - ref[i]) + Math.abs(f.px[i + 1] - ref[i + 1])
              + Math.abs(f.px[i + 2] - ref[i + 2]) > 60) diff++;
        }
        if (diff <= matchPx) { hit = f.t; break; }
      }
      const after = frames.filter(f => f.t >= up).map(f => f.t);
      const intervals = after.slice(1).map((t, i) => t - after[i]);
      return {latency_ms: hit === null ? null : hit - up, intervals_ms: intervals,
              up_epoch_ms: performance.timeOrigin + up,
              hit_epoch_ms: hit === null ? null : performance.timeOrigin + hit};
    },
  };
}"""


def measure(n: int, match_px: int, rounds: int = 1) -> dict:
    """``rounds`` × ``n`` drags; the latencies in ms and the frame intervals."""
    from playwright.sync_api import sync_playwright

    from server.scene import start_scene
    from tests.test_browser_scene_ops import _arrow_grip

    h = start_scene("127.0.0.1", 0, autosave_path=None)
    s = h.scene
    assert s.wait_idle(120)
    out: dict = {"latency_ms": [], "server_ms": [], "frame_interval_ms": [], "missed": 0,
                 "to_server_ms": [], "to_pixels_ms": []}
    # Wall-clock stamps of the server's side, for the split (the bench's own wrappers).
    ends: list[float] = []
    statuses: list[float] = []
    drag_event, render_status = s.drag_event, s._render_status

    def stamped_drag_event(index, client_id, phase, *a, **k):
        if phase == "end":
            ends.append(time.time())
        return drag_event(index, client_id, phase, *a, **k)

    def stamped_render_status(*a, **k):
        r = render_status(*a, **k)
        statuses.append(time.time())
        return r

    s.drag_event, s._render_status = stamped_drag_event, stamped_render_status
    try:
        with sync_playwright() as p:
            browser, page, cam = _open_page(p, h, PROBE_JS)
            for k in range(n * rounds):
                w = s.waypoints[2]
                grip, d = _arrow_grip(cam, w)
                sign = 1.0 if k % 2 == 0 else -1.0
                drawn0 = s.plans_drawn
                page.evaluate("() => window.__probe.start()")
                page.mouse.move(*grip)
                page.mouse.down()
                for j in range(1, 6):
                    page.mouse.move(*(grip + sign * 10 * j * d))
                    page.wait_for_timeout(60)
                ends.clear()
                page.mouse.up()
                t_end = time.monotonic() + 30
                while s.plans_drawn == drawn0 and time.monotonic() < t_end:
                    time.sleep(0.005)
                seen_s = time.time()
                s.wait_idle(60)
                time.sleep(1.5)  # settle: the last frame is the reference
                r = page.evaluate(f"() => window.__probe.stop({match_px})")
                if s.plans_drawn == drawn0 or s.waypoints[2] == w or r["latency_ms"] is None:
                    out["missed"] += 1  # the drag did not catch the gizmo, or no frame matched
                    continue
                out["server_ms"].append(1000.0 * s.last_edit_to_drawn_s)
                out["latency_ms"].append(r["latency_ms"])
                out["frame_interval_ms"] += r["intervals_ms"]
                sent = max((t for t in statuses if t <= seen_s), default=None)
                if ends and sent is not None:
                    out["to_server_ms"].append(1000.0 * ends[0] - r["up_epoch_ms"])
                    out["to_pixels_ms"].append(r["hit_epoch_ms"] - 1000.0 * sent)
            browser.close()
    finally:
        h.stop()
    return out


PREVIEW_JS = """() => {
  const canvas = [...document.querySelectorAll('canvas')]
    .sort((a, b) => b.width * b.height - a.width * a.height)[0];
  const gl = canvas.getContext('webgl2') || canvas.getContext('webgl');
  let frames = [], on = false;
  function tick(t) {
    if (on) {
      const W = gl.drawingBufferWidth, H = gl.drawingBufferHeight;
      const buf = new Uint8Array(W * H * 4);
      gl.readPixels(0, 0, W, H, gl.RGBA, gl.UNSIGNED_BYTE, buf);
      let n = 0, sx = 0, sy = 0, any = false;
      for (let y = 0; y < H; y += 2) for (let x = 0; x < W; x += 2) {
        const i = 4 * (y * W + x), r = buf[i], g = buf[i + 1], b = buf[i + 2];
        any = any || r || g || b;
        // the preview's cyan (0, 170, 220), shaded: no red, blue above green
        if (r < 60 && g > 110 && b > 170 && b > g + 20) { n++; sx += x; sy += y; }
      }
      if (any) frames.push({t, n, cx: n ? sx / n : 0, cy: n ? sy / n : 0});
    }
    requestAnimationFrame(tick);
  }
  requestAnimationFrame(tick);
  window.__preview = {
    start() { frames = []; on = true; },
    stop() { on = false; return frames; },
  };
}"""


def measure_preview(n: int) -> dict:
    """``n`` slow drags: previews drawn per second in the browser and sent by the server."""
    from playwright.sync_api import sync_playwright

    from server.scene import start_scene
    from tests.test_browser_scene_ops import _arrow_grip

    h = start_scene("127.0.0.1", 0, autosave_path=None)
    s = h.scene
    assert s.wait_idle(120)
    out: dict = {"browser_hz": [], "server_hz": [], "fps": []}
    sent = {"n": 0}
    render_preview = s._render_preview

    def counted(xy):
        if xy is not None:
            sent["n"] += 1
        return render_preview(xy)

    s._render_preview = counted
    try:
        with sync_playwright() as p:
            browser, page, cam = _open_page(p, h, PREVIEW_JS)
            for k in range(n):
                grip, d = _arrow_grip(cam, s.waypoints[2])
                sign = 1.0 if k % 2 == 0 else -1.0
                page.mouse.move(*grip)
                page.mouse.down()
                page.mouse.move(*(grip + sign * 4 * d))
                time.sleep(0.3)  # the drag has begun: the first preview is on its way
                page.evaluate("() => window.__preview.start()")
                n0, t0 = sent["n"], time.monotonic()
                steps = 120
                for j in range(steps):
                    page.mouse.move(*(grip + sign * (4 + 0.5 * j) * d))
                    page.wait_for_timeout(16)
                dur = time.monotonic() - t0
                frames = page.evaluate("() => window.__preview.stop()")
                server_n = sent["n"] - n0
                page.mouse.up()
                s.wait_idle(60)
                time.sleep(1.5)
                seen = [f for f in frames if f["n"] > 20]
                moves = sum(1 for a, b in itertools.pairwise(seen)
                            if abs(a["cx"] - b["cx"]) + abs(a["cy"] - b["cy"]) > 0.5)
                if len(frames) < 2:
                    continue
                span_s = (frames[-1]["t"] - frames[0]["t"]) / 1000.0
                out["browser_hz"].append(moves / span_s)
                out["server_hz"].append(server_n / dur)
                out["fps"].append((len(frames) - 1) / span_s)
            browser.close()
    finally:
        h.stop()
    return out


def _open_page(p, h, probe_js: str):
    """(browser, page, camera): headless Chromium on the scene at 1280×720 once the GUI is up,
    ``probe_js`` installed, 3 s for the first frames to settle."""
    from tests.test_browser_scene import CHROMIUM, FLAGS

    browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
    page = browser.new_page(viewport=VIEW)
    page.goto(h.url)
    page.get_by_text("Duration").first.wait_for(timeout=120_000)
    page.evaluate(probe_js)
    time.sleep(3.0)
    return browser, page, next(iter(h.server.get_clients().values())).camera


def _summary_hz(xs: list) -> str:
    return _summary(xs, "/s", tail=5)  # a rate's bad tail is its low one


def _print_preview(label: str, r: dict) -> None:
    print(f"{label}: previews drawn in the browser: {_summary_hz(r['browser_hz'])}")
    print(f"{label}: previews sent by the server:   {_summary_hz(r['server_hz'])}")
    print(f"{label}: frames rendered during a drag:  {_summary_hz(r['fps'])}")


FIRST_RENDER_JS = """
window.__first = {status: null, robot: null};
(() => {
  let looping = false;
  function robot() {
    const c = [...document.querySelectorAll('canvas')].sort((a, b) => b.width * b.height - a.width * a.height)[0];
    const gl = c.getContext('webgl2') || c.getContext('webgl');
    const W = gl.drawingBufferWidth, H = gl.drawingBufferHeight;
    const buf = new Uint8Array(W * H * 4);
    gl.readPixels(0, 0, W, H, gl.RGBA, gl.UNSIGNED_BYTE, buf);
    let blue = 0;
    for (let i = 0; i < buf.length; i += 4 * 4) if (buf[i + 2] > buf[i] + 60) blue++;
    if (blue > 75) window.__first.robot = performance.now();  // the robot's blue body panels
    else requestAnimationFrame(robot);
  }
  const timer = setInterval(() => {
    if (window.__first.status === null && document.body && document.body.innerText.includes('Duration'))
      window.__first.status = performance.now();
    // Only once the viewer owns the canvas's context (three.js marks it): then this
    // frame callback is queued after the viewer's render loop and reads its frame.
    const c = document.querySelector('canvas[data-engine]');
    if (!looping && c) { looping = true; requestAnimationFrame(robot); }
    if (window.__first.status !== null && window.__first.robot !== null) clearInterval(timer);
  }, 50);
})();
"""


def first_render(n: int) -> dict:
    """``n`` fresh browser contexts (empty caches) open the page: seconds from navigation
    start to the status text, and to the robot's blue body in the 3D view (read back from
    the WebGL canvas after each render)."""
    from playwright.sync_api import sync_playwright

    from server.scene import start_scene
    from tests.test_browser_scene import CHROMIUM, FLAGS

    h = start_scene("127.0.0.1", 0, autosave_path=None)
    assert h.scene.wait_idle(120)
    out: dict = {"status_s": [], "robot_s": []}
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
            for _ in range(n):
                ctx = browser.new_context(viewport=VIEW)
                ctx.add_init_script(FIRST_RENDER_JS)
                page = ctx.new_page()
                page.goto(h.url)
                t0 = time.monotonic()
                r = {"status": None, "robot": None}
                while time.monotonic() - t0 < 120 and (r["status"] is None or r["robot"] is None):
                    page.wait_for_timeout(200)
                    r = page.evaluate("() => window.__first")
                out["status_s"].append(None if r["status"] is None else r["status"] / 1000.0)
                out["robot_s"].append(None if r["robot"] is None else r["robot"] / 1000.0)
                ctx.close()
            browser.close()
    finally:
        h.stop()
    return out


def _summary_s(xs: list) -> str:
    a = np.asarray([x for x in xs if x is not None])
    if not len(a):
        return "no samples"
    return (f"median {statistics.median(a):6.2f} s · p95 {np.percentile(a, 95):6.2f} s · "
            f"min {a.min():5.2f} · max {a.max():5.2f} · n {len(a)} of {len(xs)}")


def _summary(xs: list[float], unit: str = "ms", tail: int = 95) -> str:
    """Median, the ``tail`` percentile, min, max and count of ``xs`` in ``unit``."""
    if not xs:
        return "no samples"
    a = np.asarray(xs)
    return (f"median {statistics.median(a):7.1f} {unit} · p{tail} {np.percentile(a, tail):7.1f} {unit} · "
            f"min {a.min():6.1f} · max {a.max():6.1f} · n {len(a)}")


def _print(label: str, r: dict) -> None:
    print(f"{label}: mouse-up → new path's pixels: {_summary(r['latency_ms'])}")
    print(f"{label}: server, drag end → plan sent:  {_summary(r['server_ms'])}")
    if r.get("to_server_ms"):
        print(f"{label}:   split: mouse-up → server gets the end: {_summary(r['to_server_ms'])}")
        print(f"{label}:   split: plan sent → its pixels:         {_summary(r['to_pixels_ms'])}")
    print(f"{label}: rendered-frame interval:        {_summary(r['frame_interval_ms'])}"
          f" · missed drags {r['missed']}")


def _archive(rev: str) -> pathlib.Path:
    """``git archive`` of ``rev`` unpacked into a fresh folder under /tmp."""
    ref_dir = pathlib.Path(tempfile.mkdtemp(prefix="bench_scene_ref_"))
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], check=True, capture_output=True)
    subprocess.run(["tar", "-x", "-C", str(ref_dir)], input=archive.stdout, check=True)
    return ref_dir


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=12, help="drags per round (default 12)")
    ap.add_argument("--match-px", type=int, default=3)
    ap.add_argument("--ref", help="also measure this git revision, interleaved")
    ap.add_argument("--first-render", type=int, default=0, metavar="N",
                    help="instead: N fresh pages, goto to status text and to the robot drawn")
    ap.add_argument("--preview", type=int, default=0, metavar="N",
                    help="instead: N slow drags, the live preview's rate in the browser")
    ap.add_argument("--tree", help=argparse.SUPPRESS)  # internal: import the scene from here
    ap.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.preview:
        if args.json:
            print(json.dumps(measure_preview(args.preview)))
            return 0
        if not args.ref:
            _print_preview("this tree", measure_preview(args.preview))
            return 0
        ref_dir = _archive(args.ref)
        res = {"A": {}, "B": {}}
        for _ in range(2):  # interleaved halves: A, B, A, B
            for key, tree in (("A", ROOT), ("B", ref_dir)):
                cmd = [sys.executable, str(HERE), "--json", "--preview", str(max(1, args.preview // 2)),
                       "--tree", str(tree)]
                r = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1])
                for f, v in r.items():
                    res[key].setdefault(f, []).extend(v)
        _print_preview("A this tree", res["A"])
        _print_preview(f"B {args.ref}", res["B"])
        return 0
    if args.first_render and args.json:
        print(json.dumps(first_render(args.first_render)))
        return 0
    if args.first_render and args.ref:
        ref_dir = _archive(args.ref)
        res = {"A": {"status_s": [], "robot_s": []}, "B": {"status_s": [], "robot_s": []}}
        for _ in range(2):  # interleaved halves: A, B, A, B
            for key, tree in (("A", ROOT), ("B", ref_dir)):
                cmd = [sys.executable, str(HERE), "--json", "--first-render", str(max(1, args.first_render // 2)),
                       "--tree", str(tree)]
                r = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1])
                for f in ("status_s", "robot_s"):
                    res[key][f] += r[f]
        for key, label in (("A", "A this tree"), ("B", f"B {args.ref}")):
            print(f"{label}: navigation → status text:      {_summary_s(res[key]['status_s'])}")
            print(f"{label}: navigation → robot in 3D view: {_summary_s(res[key]['robot_s'])}")
        return 0
    if args.first_render:
        r = first_render(args.first_render)
        print(f"navigation → status text:      {_summary_s(r['status_s'])}")
        print(f"navigation → robot in 3D view: {_summary_s(r['robot_s'])}")
        return 0
    if args.json:
        print(json.dumps(measure(args.n, args.match_px)))
        return 0
    if not args.ref:
        _print("this tree", measure(args.n, args.match_px))
        return 0
    ref_dir = _archive(args.ref)
    results = {"A": {"latency_ms": [], "server_ms": [], "frame_interval_ms": [], "missed": 0},
               "B": {"latency_ms": [], "server_ms": [], "frame_interval_ms": [], "missed": 0}}
    half = max(1, args.n // 2)
    for _ in range(2):  # interleaved halves: A, B, A, B
        for key, tree in (("A", ROOT), ("B", ref_dir)):
            cmd = [sys.executable, str(HERE), "--json", "--n", str(half), "--match-px", str(args.match_px),
                   "--tree", str(tree)]
            r = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1])
            for f in ("latency_ms", "server_ms", "frame_interval_ms", "to_server_ms", "to_pixels_ms"):
                results[key].setdefault(f, [])
                results[key][f] += r.get(f, [])
            results[key]["missed"] += r["missed"]
    _print("A this tree", results["A"])
    _print(f"B {args.ref}", results["B"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
