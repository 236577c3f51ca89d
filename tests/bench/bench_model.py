"""Benchmark: the robot model's cost per sample and per sampled trajectory.

    /tmp/venv/bin/python tests/bench/bench_model.py

Prints the load time, the cost of ``RobotModel.evaluate`` (flat map + torques + residual)
for the paper's narrow gap and square scenarios sampled at 100 Hz (planned with
``planner_core.plan``), and for 1 … 10 000 samples. Target (issue 3): the 10 s square at
100 Hz adds ≤ 10 ms to a plan.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the service runs: small BLAS, one thread

import json
import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "tests" / "scenarios"


def best_of(fn, repeat: int = 30) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    t0 = time.perf_counter()
    from planner_core import RobotModel
    t_import = time.perf_counter() - t0
    t0 = time.perf_counter()
    model = RobotModel.load()
    t_load = time.perf_counter() - t0
    print(f"import {t_import * 1e3:.0f} ms, RobotModel.load {t_load * 1e3:.0f} ms "
          f"(pinocchio build + closed-form fit + verification)")

    try:
        import planner_core
        for name in ("narrow_gap", "two_turns", "square_twice"):
            path = SCENARIOS / f"{name}.json"
            if not path.exists():
                continue
            req = json.loads(path.read_text())["request"]
            res = planner_core.plan(req)
            s = res.sample(100.0)
            flat = s.derivatives[:5]
            for label, t_s in (("first order", None), ("full map", s.t)):
                dt = best_of(lambda flat=flat, t_s=t_s: model.evaluate(flat, t_s=t_s))
                ms = model.evaluate(flat, t_s=t_s)
                summ = ms.summary()
                extra = (f", {ms.lean_newton_iterations} Newton steps, lean correction up to "
                         f"{np.degrees(np.abs(ms.lean_correction_rad).max()):.2f} deg"
                         if ms.lean_map == "full" else "")
                print(f"{name:13s} {label:11s} {flat.shape[1]:5d} samples at 100 Hz: "
                      f"{dt * 1e3:6.2f} ms ({dt / flat.shape[1] * 1e6:.2f} us/sample); max lean "
                      f"{np.degrees(summ['max_lean']):.1f} deg, max torque "
                      f"{summ['max_torque']:.2f} N m, flatness residual "
                      f"{summ['flatness_residual']:.2e} ({summ['flatness_residual_Nm']:.3g} N m)"
                      + extra)
    except Exception as exc:  # the planner is another module; keep the benchmark usable
        print(f"(paper scenarios skipped: {type(exc).__name__}: {exc})", file=sys.stderr)

    rng = np.random.default_rng(0)
    for n in (1, 10, 100, 1000, 10000):
        flat = rng.normal(size=(5, n, 3)) * 0.3
        dt = best_of(lambda flat=flat: model.evaluate(flat), repeat=10 if n > 1000 else 30)
        print(f"random      {n:6d} samples: {dt * 1e3:8.3f} ms ({dt / n * 1e6:8.2f} us/sample)")
    # the full map needs a trajectory, not random samples: a smooth one at 100 Hz
    for n in (100, 1000, 10000):
        t_s = np.arange(n) * 0.01
        w = 2 * np.pi / 4.0
        flat = np.zeros((5, n, 3))
        for k in range(5):
            flat[k, :, 0] = 0.5 * w**k * np.sin(w * t_s + k * np.pi / 2)
            flat[k, :, 1] = 0.3 * w**k * np.cos(0.7 * w * t_s + k * np.pi / 2) * 0.7**k
        flat[0, :, 2], flat[1, :, 2] = 1.5 * t_s, 1.5
        dt = best_of(lambda flat=flat, t_s=t_s: model.evaluate(flat, t_s=t_s),
                     repeat=10 if n > 1000 else 30)
        print(f"smooth full {n:6d} samples: {dt * 1e3:8.3f} ms ({dt / n * 1e6:8.2f} us/sample)")


if __name__ == "__main__":
    main()
