"""Benchmarks of the viser scene (server side, real planner, real viser server).

    /tmp/venv/bin/python tests/bench/bench_scene.py [--n 15] [--cpu-seconds 10] [--no-browser]

1. Drag end → new plan drawn. For each case the scene starts with that waypoint set; then
   ``--n`` times a waypoint is moved by a few centimetres (alternating), through the same
   method the gizmo's drag-"end" callback calls, and the time until the new plan's path,
   plots, waypoint nodes and status are all sent is measured. Reported: median and p90 of
   the whole latency, with its parts: the debounce, planning (``diagnostics.timings_ms
   .total``) and drawing. Cases: the narrow gap (tests/scenarios/narrow_gap.json) and
   11 waypoints (random, seeded, in one flat output as in the paper's fig. 5/6; and in the
   plane with free yaws).
2. The playback loop at 30 Hz with one client connected (headless Chromium if
   /usr/bin/chromium exists; ``--no-browser`` measures without a client): the server
   process's CPU share while paused and while playing, the playback thread's own share,
   and the frame rate actually sent.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the service runs: small BLAS, one thread

import argparse
import json
import os
import pathlib
import statistics
import sys
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve()
sys.path.insert(0, str(HERE.parents[2]))

from server.scene import EditState, start_scene  # noqa: E402
from tests.test_browser_scene import CHROMIUM, FLAGS  # noqa: E402  (one browser recipe)

SCENARIOS = HERE.parents[1] / "scenarios"


def narrow_gap() -> EditState:
    return EditState.from_json(json.loads((SCENARIOS / "narrow_gap.json").read_text()))


def eleven_1d(seed: int = 0) -> EditState:
    rng = np.random.default_rng(seed)
    xs = np.concatenate([[0.0], rng.uniform(-2.0, 2.0, 10)])
    return EditState.from_json({"waypoints": [{"x": float(x), "y": 0.0, "yaw": 0.0} for x in xs]})


def eleven_planar(seed: int = 1) -> EditState:
    rng = np.random.default_rng(seed)
    # A meandering walk with ~0.6 m steps, yaw fixed at the start only.
    steps = rng.uniform(0.4, 0.8, 10)
    heading = np.cumsum(rng.uniform(-0.9, 0.9, 10))
    xy = np.vstack(
        [
            [0.0, 0.0],
            np.cumsum(np.column_stack([steps * np.cos(heading), steps * np.sin(heading)]), axis=0),
        ]
    )
    wps = [{"x": float(x), "y": float(y)} for x, y in xy]
    wps[0]["yaw"] = 0.0
    return EditState.from_json({"waypoints": wps})


def pct(xs, q):
    return float(np.percentile(np.asarray(xs), q))


def bench_drag(name: str, state: EditState, n: int, moved: int, dx: float, dy: float) -> dict:
    h = start_scene("127.0.0.1", 0, initial_state=state)
    s = h.scene
    try:
        assert s.wait_idle(300), "first plan timed out"
        if s.last_error:
            return {"case": name, "error": s.last_error}
        w0 = state.waypoints[moved]
        total, plan_ms, draw, failures = [], [], [], 0
        for k in range(n):
            a = 1.0 if k % 2 == 0 else 0.0  # alternate between two nearby positions
            t0 = time.perf_counter()
            s.move_waypoint(moved, w0.x_m + a * dx, w0.y_m + a * dy)  # what the drag end calls
            if not s.wait_idle(300):
                raise RuntimeError("replan timed out")
            t1 = time.perf_counter()
            if s.last_error:
                failures += 1
                continue
            total.append(t1 - t0)
            plan_ms.append(float(s.view.response["diagnostics"]["timings_ms"]["total"]))
            draw.append(s.last_draw_s)
        return {
            "case": name,
            "n": len(total),
            "failures": failures,
            "median_ms": 1e3 * statistics.median(total) if total else float("nan"),
            "p90_ms": 1e3 * pct(total, 90) if total else float("nan"),
            "plan_median_ms": statistics.median(plan_ms) if plan_ms else float("nan"),
            "draw_median_ms": 1e3 * statistics.median(draw) if draw else float("nan"),
            "debounce_ms": 1e3 * s._replanner._debounce_s,
            "samples": len(s.view.t_s),
        }
    finally:
        h.stop()


def bench_cpu(seconds: float, browser: bool) -> dict:
    h = start_scene("127.0.0.1", 0)
    s = h.scene
    pw = page = b = None
    try:
        assert s.wait_idle(300)
        if s.view is None:  # the animation's cost does not depend on the mode
            print(f"  (first plan failed: {s.last_error}; playback measured on mode 'none')")
            s.set_mode("none")
            assert s.wait_idle(300) and s.view is not None
        if browser:
            from playwright.sync_api import sync_playwright

            pw = sync_playwright().start()
            b = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
            page = b.new_page(viewport={"width": 1280, "height": 800})
            page.goto(h.url)
            page.get_by_text("CMD planner").first.wait_for(timeout=60_000)
            time.sleep(3.0)
        clients = len(h.server.get_clients())

        def measure(playing: bool) -> tuple[float, float, float]:
            s.set_loop(True)
            (s.play if playing else s.pause)()
            time.sleep(1.0)
            c0, w0 = time.process_time(), time.perf_counter()
            a0, f0 = s.anim_thread_cpu_s, s.anim_frames
            time.sleep(seconds)
            c1, w1 = time.process_time(), time.perf_counter()
            a1, f1 = s.anim_thread_cpu_s, s.anim_frames
            wall = w1 - w0
            return (c1 - c0) / wall, (a1 - a0) / wall, (f1 - f0) / wall

        idle_share, _, idle_fps = measure(False)
        play_share, play_anim, play_fps = measure(True)
        s.pause()
        return {
            "clients": clients,
            "process_cpu_paused_pct": 100 * idle_share,
            "process_cpu_playing_pct": 100 * play_share,
            "playback_thread_cpu_pct": 100 * play_anim,
            "frames_per_s": play_fps,
            "frames_per_s_paused": idle_fps,
        }
    finally:
        if b is not None:
            b.close()
        if pw is not None:
            pw.stop()
        h.stop()


def bench_preview(name: str, state: EditState, moved: int, seconds: float = 4.0) -> dict:
    """A drag at 30 updates/s for ``seconds``: previews drawn per second and their cost
    (the closed-form plan at fixed durations, planned and sent)."""
    h = start_scene("127.0.0.1", 0, initial_state=state)
    s = h.scene
    try:
        assert s.wait_idle(300)
        w = s.waypoints[moved]
        s.drag_event(moved, 1, "start", (w.x_m, w.y_m))
        p0 = s._previewer.previews
        costs = []
        t0 = time.perf_counter()
        k = 0
        while time.perf_counter() - t0 < seconds:
            k += 1
            s.drag_event(moved, 1, "update", (w.x_m, w.y_m + 0.002 * k))
            time.sleep(1 / 30)
            if s._previewer.last_preview_s is not None:
                costs.append(s._previewer.last_preview_s)
        rate = (s._previewer.previews - p0) / (time.perf_counter() - t0)
        s.drag_event(moved, 1, "end", (w.x_m, w.y_m + 0.002 * k))
        s.wait_idle(300)
        return {"case": name, "previews_per_s": rate, "cost_median_ms": 1e3 * statistics.median(costs)}
    finally:
        h.stop()


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=15)
    ap.add_argument("--cpu-seconds", type=float, default=10.0)
    ap.add_argument("--no-browser", action="store_true")
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} cpus; python {sys.version.split()[0]}")
    rows = [
        bench_drag("narrow gap (4 wp), move W1 in y", narrow_gap(), args.n, 1, 0.0, 0.03),
        bench_drag("11 wp 1-D (fig5/6), move W5 in x", eleven_1d(), args.n, 5, 0.03, 0.0),
        bench_drag("11 wp planar, free yaw, move W5 in y", eleven_planar(), args.n, 5, 0.0, 0.03),
    ]
    print("\n1. drag end -> new plan drawn (server side, real planner)")
    for r in rows:
        if "error" in r:
            print(f"  {r['case']}: first plan failed: {r['error']}")
            continue
        print(
            f"  {r['case']:<40} median {r['median_ms']:7.1f} ms  p90 {r['p90_ms']:7.1f} ms"
            f"  (debounce {r['debounce_ms']:.0f} ms, plan {r['plan_median_ms']:.1f} ms,"
            f" draw {r['draw_median_ms']:.1f} ms; {r['samples']} samples; n={r['n']},"
            f" failed={r['failures']})"
        )
    print("\n1b. live preview during a drag (30 gizmo updates/s)")
    for case, state, moved in (
        ("narrow gap (4 wp), drag W1", narrow_gap(), 1),
        ("11 wp planar, drag W5", eleven_planar(), 5),
    ):
        r = bench_preview(case, state, moved)
        print(
            f"  {r['case']:<40} {r['previews_per_s']:5.1f} previews/s,"
            f" {r['cost_median_ms']:.1f} ms each (median)"
        )
    browser = not args.no_browser and os.path.exists("/usr/bin/chromium")
    c = bench_cpu(args.cpu_seconds, browser)
    print(f"\n2. playback at 30 Hz, {c['clients']} client(s) connected")
    print(f"  server process CPU, paused : {c['process_cpu_paused_pct']:5.1f} % of one core")
    print(f"  server process CPU, playing: {c['process_cpu_playing_pct']:5.1f} % of one core")
    print(f"  playback thread alone      : {c['playback_thread_cpu_pct']:5.1f} % of one core")
    print(
        f"  poses sent: {c['frames_per_s']:.1f} /s playing, {c['frames_per_s_paused']:.1f} /s paused"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
