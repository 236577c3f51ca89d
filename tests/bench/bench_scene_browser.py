"""Mouse-up to the new path's pixels, measured in the browser (issue 15's 3D-view target).

    .venv/bin/python tests/bench/bench_scene_browser.py [--n 12] [--ref REV]

A real scene server (the narrow gap, the real planner) and Debian's headless Chromium
(Playwright, software WebGL, 1280×720). ``--n`` times the test drags W2's gizmo arrow by
about 50 px with the mouse, alternating direction, and releases it. The page records the
``pointerup`` time itself (a capturing listener on ``window``); Chrome's screencast (CDP
``Page.startScreencast``) delivers every frame the compositor produces with its swap time.
After the plan is drawn and the page has settled, the last frame is the reference: the
latency is from the mouse-up to the first frame after it whose 3D view (left of the GUI
panel) matches the reference (fewer than ``--match-px`` pixels differ by more than 60 in
RGB sum; the cyan preview and the old path both differ by thousands). The frame interval
is printed too: it bounds the resolution.

``--ref REV`` measures REV too, in the same run, interleaved (A, B, A, B, ...): REV's tree
is ``git archive``d into /tmp and the scene is imported from there in a subprocess.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the service runs

import argparse
import base64
import io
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
SCENE_RIGHT_PX = 860  # the GUI panel covers x >= about this at 1280 px
VIEW = {"width": 1280, "height": 720}


def _tree_from_args(argv: list[str]) -> pathlib.Path:
    if "--tree" in argv:
        return pathlib.Path(argv[argv.index("--tree") + 1])
    return ROOT


TREE = _tree_from_args(sys.argv)
sys.path.insert(0, str(TREE))
if TREE != ROOT:
    sys.path.insert(1, str(ROOT))  # the test helpers below come from this tree


def _rgb(jpeg_b64: str) -> np.ndarray:
    from PIL import Image

    img = Image.open(io.BytesIO(base64.b64decode(jpeg_b64))).convert("RGB")
    return np.asarray(img, dtype=np.int16)[:, :SCENE_RIGHT_PX]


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
            page.evaluate("() => { window.__ups = []; window.addEventListener('pointerup',"
                          " e => window.__ups.push(performance.timeOrigin + e.timeStamp), true); }")
            time.sleep(3.0)
            frames: list[tuple[float, str]] = []
            cdp = page.context.new_cdp_session(page)

            def on_frame(ev: dict) -> None:
                frames.append((float(ev["metadata"]["timestamp"]), ev["data"]))
                cdp.send("Page.screencastFrameAck", {"sessionId": ev["sessionId"]})

            cdp.on("Page.screencastFrame", on_frame)
            cdp.send("Page.startScreencast", {"format": "jpeg", "quality": 90, "everyNthFrame": 1})
            cam = next(iter(h.server.get_clients().values())).camera
            for k in range(n * rounds):
                w = s.waypoints[2]
                grip, d = _arrow_grip(cam, w)
                sign = 1.0 if k % 2 == 0 else -1.0
                drawn0 = s.plans_drawn
                page.mouse.move(*grip)
                page.mouse.down()
                for j in range(1, 6):
                    page.mouse.move(*(grip + sign * 10 * j * d))
                    page.wait_for_timeout(60)
                first = len(frames)
                page.mouse.up()
                t_end = time.monotonic() + 30
                while s.plans_drawn == drawn0 and time.monotonic() < t_end:
                    page.wait_for_timeout(20)
                s.wait_idle(60)
                page.wait_for_timeout(1500)  # settle: the last frame is the reference
                t_up_s = page.evaluate("() => window.__ups[window.__ups.length - 1]") / 1000.0
                if s.plans_drawn == drawn0 or s.waypoints[2] == w:
                    out["missed"] += 1  # the drag did not catch the gizmo
                    continue
                out["server_ms"].append(1000.0 * s.last_edit_to_drawn_s)
                ref = _rgb(frames[-1][1])
                hit = None
                for ts, data in frames[first:]:
                    if ts < t_up_s:
                        continue
                    diff = int((np.abs(_rgb(data) - ref).sum(axis=2) > 60).sum())
                    if diff < match_px:
                        hit = ts
                        break
                if hit is None:
                    out["missed"] += 1
                    continue
                out["latency_ms"].append(1000.0 * (hit - t_up_s))
                ts_all = [f[0] for f in frames[first:]]
                out["frame_interval_ms"] += [1000.0 * (b - a) for a, b in itertools.pairwise(ts_all)]
                del frames[:-1]
            cdp.send("Page.stopScreencast")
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
    ap.add_argument("--match-px", type=int, default=150)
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
