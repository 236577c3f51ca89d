"""Benchmark: closed-loop simulation of the paper's scenarios (TVLQR, RK4 at 1 kHz).

    /tmp/venv/bin/python tests/bench/bench_simulate.py

Target (issue 4): the 10 s square at 1 kHz with TVLQR in ≤ 1 s. Prints the wall time per
stage: reference (flat map at the controller instants), tvlqr (linearisation, ZOH
discretisation, Riccati sweep), build (CasADi closed-loop function, plant model), and
integrate (the whole closed loop as one mapped CasADi call).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the service runs: small BLAS, one thread

import json
import pathlib
import time

ROOT = pathlib.Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "tests" / "scenarios"


def main() -> None:
    import planner_core
    from planner_core import SimulationOptions, simulate

    for name in ("narrow_gap", "two_turns", "square_twice"):
        req = json.loads((SCENARIOS / f"{name}.json").read_text())["request"]
        res = planner_core.plan(req)
        for label, opts in (("nominal 1 kHz", SimulationOptions()),
                            ("realistic 1 kHz", SimulationOptions.realistic()),
                            ("nominal 2 kHz", SimulationOptions(sim_rate_hz=2000.0))):
            simulate(res, opts)  # warm: CasADi functions are cached per plant and length
            t0 = time.perf_counter()
            sim = simulate(res, opts)
            wall = (time.perf_counter() - t0) * 1e3
            stages = ", ".join(f"{k} {v:.1f}" for k, v in sim.timings_ms.items() if k != "total")
            print(f"{name:13s} {label:16s} {res.duration:5.2f} s plan: {wall:7.1f} ms "
                  f"({stages}); RMS x/y {sim.rms_error_m[0] * 1e3:.3f}/"
                  f"{sim.rms_error_m[1] * 1e3:.3f} mm, {sim.status.value}")
        t0 = time.perf_counter()
        sim = simulate(res, SimulationOptions(seed=123, body_mass_scale=0.9))
        print(f"{name:13s} cold (new plant)  {(time.perf_counter() - t0) * 1e3:7.1f} ms")


if __name__ == "__main__":
    main()
