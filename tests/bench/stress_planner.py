"""Robustness sweep: seeded random requests across every mode and option, outcomes counted.

    python tests/bench/stress_planner.py --seed 12 --n 300

Each request has 2–12 waypoints (±2 m steps, half with a yaw), a random start velocity up
to 0.9 × the limits and a random start acceleration; the mode is box, monotone, sdsos or
dsos, and 15 % get the isotropic speed limit, 15 % the guaranteed acceleration. A plan
must be certified and meet its waypoints; a failure must be a typed ``PlanError``. Prints
the count per outcome (anything else is a CRASH line) and the worst waypoint error.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the service runs: small BLAS, one thread

import argparse
import collections
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))

import planner_core as pc

LIMITS = {"speed": 1.0, "yaw_rate": 3.0, "accel": 1.1, "yaw_accel": 5.4}


def random_request(rng: np.random.Generator) -> dict:
    n = int(rng.integers(2, 13))
    wps = [{"x": 0.0, "y": 0.0, "yaw": 0.0}]
    x = y = yaw = 0.0
    for _ in range(n - 1):
        dx, dy = rng.uniform(-2, 2, 2)
        if abs(dx) + abs(dy) < 0.05:
            dx += 0.3
        x, y = x + dx, y + dy
        wp = {"x": round(float(x), 3), "y": round(float(y), 3)}
        if rng.random() < 0.5:
            yaw += rng.uniform(-3, 3)
            wp["yaw"] = round(float(yaw), 3)
        wps.append(wp)
    frac, direction = rng.uniform(0, 0.9), rng.uniform(-np.pi, np.pi)
    start = {
        "velocity": [frac * np.cos(direction), frac * np.sin(direction), rng.uniform(-0.9, 0.9) * LIMITS["yaw_rate"]],
        "acceleration": [rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), 0.0],
    }
    options = {"velocity_constraint": str(rng.choice(["box", "monotone", "sdsos", "dsos"]))}
    u = rng.random()
    if u < 0.15:
        options["speed_limit"] = "isotropic"
    elif u < 0.3:
        options["accel_limit"] = "guaranteed"
    return {"waypoints": wps, "limits": LIMITS, "start": start, "options": options}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=12)
    ap.add_argument("--n", type=int, default=300)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    outcomes: collections.Counter = collections.Counter()
    worst = 0.0
    t0 = time.time()
    for _ in range(args.n):
        req = random_request(rng)
        opts = req["options"]
        label = (opts["velocity_constraint"], opts.get("speed_limit", ""), opts.get("accel_limit", ""))
        try:
            res = pc.plan(req)
            if not res.diagnostics.certified:
                outcomes[("UNCERTIFIED", *label)] += 1
                continue
            want = pc.PlanRequest.from_dict(req).positions()
            got = res.at_time(res.waypoint_times)
            given = ~np.isnan(want)
            worst = max(worst, float(np.abs(got[given] - want[given]).max()))
            outcomes[("ok", *label)] += 1
        except pc.PlanError as exc:
            outcomes[(f"typed {type(exc).__name__}: {str(exc)[:70]}", *label)] += 1
        except Exception as exc:
            outcomes[(f"CRASH {type(exc).__name__}: {str(exc)[:70]}", *label)] += 1
    for key, count in sorted(outcomes.items(), key=lambda kv: -kv[1]):
        print(f"{count:4d}  {' | '.join(k for k in key if k)}")
    print(f"worst waypoint error {worst:.2e}; {args.n} requests in {time.time() - t0:.0f} s")
    return 1 if any(k[0].startswith(("CRASH", "UNCERTIFIED")) for k in outcomes) else 0


if __name__ == "__main__":
    sys.exit(main())
