"""A/B planner timing: two checkouts, the same requests, interleaved in one run.

    nice python tests/bench/ab_planner.py --a /path/to/old/checkout --b . --repeats 15

Each checkout gets its own worker process (its ``planner_core`` first on ``sys.path``);
every request is sent to both, in alternating order, and the in-planner total
(``diagnostics.timings_ms.total``) is collected. Prints per request the median and p95 ms of A
and B, the ratio of the medians, and the plan durations (which must agree unless B changed a
plan).
Requests: the paper's scenarios and seeded 11-waypoint sets from ``bench_planner``
(``--only`` picks some); ``--cpu`` times the worker's CPU time per plan instead of the
in-planner wall total, which a loaded machine's scheduling disturbs less.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

WORKER = r"""
import os, sys, json, time
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, sys.argv[1])
import planner_core as pc
for line in sys.stdin:
    req = json.loads(line)
    try:
        c0 = time.process_time()
        res = pc.plan(req)
        cpu = (time.process_time() - c0) * 1e3
        out = {"ms": cpu if sys.argv[2] == "cpu" else res.diagnostics.timings_ms["total"], "duration": res.duration}
    except Exception as exc:
        out = {"ms": float("nan"), "duration": float("nan"), "error": str(exc)[:100]}
    print(json.dumps(out), flush=True)
"""


def requests(n_random: int) -> dict[str, dict]:
    import numpy as np

    from tests._scenarios import SCENARIOS, request
    from tests.bench.bench_planner import random_request

    out = {p.stem: request(p.stem) for p in sorted(SCENARIOS.glob("*.json"))}
    rng = np.random.default_rng(2019)
    for k in range(n_random):
        out[f"random11_{k}"] = random_request(rng, 11)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--a", required=True, help="checkout A (the old code)")
    ap.add_argument("--b", default=str(ROOT), help="checkout B (the new code)")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--random", type=int, default=4, help="seeded 11-waypoint sets")
    ap.add_argument("--only", nargs="*", help="only these requests (names as printed)")
    ap.add_argument("--cpu", action="store_true",
                    help="time the process's CPU time per plan instead of the wall total (steadier on a shared machine)")
    args = ap.parse_args(argv)
    workers = {k: subprocess.Popen([sys.executable, "-c", WORKER, str(pathlib.Path(p).resolve()),
                                    "cpu" if args.cpu else "wall"],
                                   stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
               for k, p in (("A", args.a), ("B", args.b))}

    def ask(k, req):
        w = workers[k]
        w.stdin.write(json.dumps(req) + "\n")
        w.stdin.flush()
        return json.loads(w.stdout.readline())

    reqs = requests(args.random)
    if args.only:
        reqs = {k: v for k, v in reqs.items() if k in args.only}
    ms = {(name, k): [] for name in reqs for k in "AB"}
    dur = {}
    for name, req in reqs.items():  # warm-up: CasADi builds each NLP size once per process
        for k in "AB":
            dur[(name, k)] = ask(k, req)["duration"]
    for r in range(args.repeats):
        for name, req in reqs.items():
            for k in ("AB" if r % 2 == 0 else "BA"):
                ms[(name, k)].append(ask(k, req)["ms"])
    def p95(v):
        return sorted(v)[min(len(v) - 1, round(0.95 * (len(v) - 1)))]

    print(f"{'request':28s} {'A ms':>8s} {'A p95':>8s} {'B ms':>8s} {'B p95':>8s} {'B/A':>6s}  duration A / B (s)")
    ratios = []
    for name in reqs:
        a, b = statistics.median(ms[(name, 'A')]), statistics.median(ms[(name, 'B')])
        ratios.append(b / a)
        print(f"{name:28s} {a:8.1f} {p95(ms[(name, 'A')]):8.1f} {b:8.1f} {p95(ms[(name, 'B')]):8.1f} {b / a:6.3f}  "
              f"{dur[(name, 'A')]:.6g} / {dur[(name, 'B')]:.6g}")
    print(f"median B/A {statistics.median(ratios):.3f} over {len(ratios)} requests, {args.repeats} repeats each")
    for w in workers.values():
        w.stdin.close()
        w.wait()
    return 0


if __name__ == "__main__":
    sys.exit(main())
