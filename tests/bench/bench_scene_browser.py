"""Mouse-up to the new path's pixels, measured in the browser (issue 15's 3D-view target).

    .venv/bin/python tests/bench/bench_scene_browser.py [--n 12] [--ref REV]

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

``--ref REV`` measures REV too, in the same run, interleaved (A, B, A, B): REV's tree is
``git archive``d into /tmp and the scene is imported from there in a subprocess.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the service runs

import argparse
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
      return {latency_ms: hit === null ? null : hit - up, intervals_ms: intervals};
    },
  };
}"""


def measure(n: int, match_px: int, rounds: int = 1) -> dict:
    """``rounds`` × ``n`` drags; the latencies in ms and the frame intervals."""
    from playwright.sync_api import sync_playwright

    from server.scene import start_scene
    from tests.test_browser_scene import CHROMIUM, FLAGS
    from tests.test_browser_scene_ops import _arrow_grip

    h = start_scene("127.0.0.1", 0, autosave_path=None)
    s = h.scene
    assert s.wait_idle(120)
    out: dict = {"latency_ms": [], "server_ms": [], "frame_interval_ms": [], "missed": 0}
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
            page = browser.new_page(viewport=VIEW)
            page.goto(h.url)
            page.get_by_text("Duration").first.wait_for(timeout=120_000)
            page.evaluate(PROBE_JS)
            time.sleep(3.0)
            cam = next(iter(h.server.get_clients().values())).camera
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
                page.mouse.up()
                t_end = time.monotonic() + 30
                while s.plans_drawn == drawn0 and time.monotonic() < t_end:
                    time.sleep(0.02)
                s.wait_idle(60)
                time.sleep(1.5)  # settle: the last frame is the reference
                r = page.evaluate(f"() => window.__probe.stop({match_px})")
                if s.plans_drawn == drawn0 or s.waypoints[2] == w or r["latency_ms"] is None:
                    out["missed"] += 1  # the drag did not catch the gizmo, or no frame matched
                    continue
                out["server_ms"].append(1000.0 * s.last_edit_to_drawn_s)
                out["latency_ms"].append(r["latency_ms"])
                out["frame_interval_ms"] += r["intervals_ms"]
            browser.close()
    finally:
        h.stop()
    return out


def _summary(xs: list[float]) -> str:
    if not xs:
        return "no samples"
    a = np.asarray(xs)
    return (f"median {statistics.median(a):7.1f} ms · p95 {np.percentile(a, 95):7.1f} ms · "
            f"min {a.min():6.1f} · max {a.max():6.1f} · n {len(a)}")


def _print(label: str, r: dict) -> None:
    print(f"{label}: mouse-up → new path's pixels: {_summary(r['latency_ms'])}")
    print(f"{label}: server, drag end → plan sent:  {_summary(r['server_ms'])}")
    print(f"{label}: screencast frame interval:      {_summary(r['frame_interval_ms'])}"
          f" · missed drags {r['missed']}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=12, help="drags per round (default 12)")
    ap.add_argument("--match-px", type=int, default=3)
    ap.add_argument("--ref", help="also measure this git revision, interleaved")
    ap.add_argument("--tree", help=argparse.SUPPRESS)  # internal: import the scene from here
    ap.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.json:
        print(json.dumps(measure(args.n, args.match_px)))
        return 0
    if not args.ref:
        _print("this tree", measure(args.n, args.match_px))
        return 0
    ref_dir = pathlib.Path(tempfile.mkdtemp(prefix="bench_scene_ref_"))
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.ref], check=True, capture_output=True)
    subprocess.run(["tar", "-x", "-C", str(ref_dir)], input=archive.stdout, check=True)
    results = {"A": {"latency_ms": [], "server_ms": [], "frame_interval_ms": [], "missed": 0},
               "B": {"latency_ms": [], "server_ms": [], "frame_interval_ms": [], "missed": 0}}
    half = max(1, args.n // 2)
    for _ in range(2):  # interleaved halves: A, B, A, B
        for key, tree in (("A", ROOT), ("B", ref_dir)):
            cmd = [sys.executable, str(HERE), "--json", "--n", str(half), "--match-px", str(args.match_px),
                   "--tree", str(tree)]
            r = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1])
            for f in ("latency_ms", "server_ms", "frame_interval_ms"):
                results[key][f] += r[f]
            results[key]["missed"] += r["missed"]
    _print("A this tree", results["A"])
    _print(f"B {args.ref}", results["B"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
