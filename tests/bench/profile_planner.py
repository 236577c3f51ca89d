"""Where a default-mode plan's time goes: py-spy samples of repeated warm ``plan()`` calls,
summed by pipeline stage, next to the planner's own stage timings.

    nice python tests/bench/profile_planner.py                  # narrow gap and 4 seeded 11-waypoint sets
    nice python tests/bench/profile_planner.py --problem gap --n 200

py-spy is a benchmark extra (``pip install -e .[bench]``). Each sample is charged to the
first stage named in its stack from the outside in (so the root finding inside
certification counts as certification); the share of samples per stage is printed with
the median wall ms per plan and that share of it (the machine's load scales every stage).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import collections
import pathlib
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

STAGES = (
    ("allocation (IPOPT via CasADi)", ("allocate (",)),
    ("robot limits: boundary states", ("unmeetable_robot_limits",)),
    ("robot limits: check grid (full flat map)", ("check_trajectory",)),
    ("certification (exact peaks)", ("certify (planner_core/_certify.py",)),
    ("segment bindings (report)", ("segment_bindings",)),
    ("SDP assemble (sparse matrices)", ("assemble (",)),
    ("SDP solve (Clarabel)", ("solve (planner_core/sos/_conic.py",)),
    ("SDP build (program, layout)", ("build_axis", "prepare_axis")),
    ("active-set checks (root finding)", ("batch_extrema",)),
)
"""(stage, stack-frame markers), in the order a sample's frames are matched."""


def _requests(problem: str) -> list[dict]:
    from tests._scenarios import request
    from tests.bench.bench_planner import random_request

    if problem == "gap":
        return [request("narrow_gap")]
    rng = np.random.default_rng(2019)
    return [random_request(rng, 11) for _ in range(4)]


def loop(problem: str, n: int) -> None:
    import planner_core as pc

    reqs = _requests(problem)
    for r in reqs:
        pc.plan(r)
    for _ in range(n):
        for r in reqs:
            pc.plan(r)


def _stage_of(frames: list[str]) -> str:
    for f in frames:
        for stage, marks in STAGES:
            if any(m in f for m in marks):
                # the solve frame holds the assembly: charge that to the assembly
                if stage.startswith("SDP solve") and any("assemble (" in g for g in frames):
                    return "SDP assemble (sparse matrices)"
                return stage
    return "other (pipeline glue, parsing, result)"


def aggregate(raw: pathlib.Path) -> collections.Counter:
    tot: collections.Counter = collections.Counter()
    for line in raw.read_text().splitlines():
        stack, _, cnt = line.rpartition(" ")
        if "plan (planner_core/pipeline/_plan.py" not in stack:
            continue
        tot[_stage_of(stack.split(";"))] += int(cnt)
    return tot


def stage_timings(problem: str, repeats: int) -> tuple[float, dict[str, float], dict]:
    """Median wall ms per plan and the diagnostics' median stage ms, in this process."""
    import planner_core as pc

    reqs = _requests(problem)
    for r in reqs:
        pc.plan(r)
    walls, stages = [], collections.defaultdict(list)
    extra: dict = {}
    for _ in range(repeats):
        for r in reqs:
            t0 = time.perf_counter()
            res = pc.plan(r)
            walls.append((time.perf_counter() - t0) * 1e3)
            for k, v in res.diagnostics.timings_ms.items():
                stages[k].append(v)
            extra.setdefault("scale", []).append(res.diagnostics.duration_scale)
            extra.setdefault("rounds", []).append(res.diagnostics.robot_limit_rounds)
            extra.setdefault("sdp_iterations", []).append(sum(res.diagnostics.sdp_iterations))
    return statistics.median(walls), {k: statistics.median(v) for k, v in stages.items()}, extra


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", choices=("gap", "r11", "both"), default="both")
    ap.add_argument("--n", type=int, default=60, help="profiled repeats (each over every request of the problem)")
    ap.add_argument("--rate", type=int, default=300, help="py-spy samples per second")
    ap.add_argument("--loop", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.loop:
        loop(args.loop, args.n)
        return 0
    spy = shutil.which("py-spy") or str(pathlib.Path(sys.executable).with_name("py-spy"))
    if not pathlib.Path(spy).exists():
        print("py-spy is not installed (pip install -e .[bench])")
        return 1
    for problem in (("gap", "r11") if args.problem == "both" else (args.problem,)):
        wall, stages, extra = stage_timings(problem, 10)
        with tempfile.TemporaryDirectory() as tmp:
            raw = pathlib.Path(tmp) / "profile.raw"
            subprocess.run([spy, "record", "-r", str(args.rate), "-f", "raw", "-o", str(raw), "--",
                            sys.executable, __file__, "--loop", problem, "--n", str(args.n)],
                           check=True, capture_output=True)
            tot = aggregate(raw)
        n = sum(tot.values())
        label = {"gap": "narrow gap", "r11": "4 seeded 11-waypoint sets (bench_planner seed 2019)"}[problem]
        print(f"\n{label}: median wall {wall:.1f} ms per plan; duration scale {statistics.median(extra['scale']):g}, "
              f"robot-limit rounds {max(extra['rounds'])} (max), SDP iterations {statistics.median(extra['sdp_iterations']):g}")
        print("planner's stage timings (median ms): " + ", ".join(f"{k} {v:.1f}" for k, v in stages.items()))
        print(f"| stage | share of {n} samples | ≈ ms of the median plan |")
        print("|---|---|---|")
        for stage, k in tot.most_common():
            print(f"| {stage} | {100 * k / n:.1f} % | {wall * k / n:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
