"""The cost of the contract: parsing and validating requests, A/B against another checkout.

    nice .venv/bin/python tests/bench/bench_contract.py --baseline /work/main [--rounds 30]
    nice .venv/bin/python tests/bench/bench_contract.py --http --baseline /work/main

Default suite: ``PlanRequest.from_dict`` (schema validation, semantic checks, dataclasses)
on a few request shapes, in two warm processes, this tree's and ``--baseline``'s (a checkout,
by ``PYTHONPATH``), interleaved round by round with the order alternating, so both see the
same machine load; then, in this tree only, the CPU to accept the largest valid warm start
and to reject hostile bodies (issue 14: each within 50 ms).

``--http``: a server of each tree, the narrow gap on a keep-alive connection, interleaved;
per request the client latency minus the worker's plan + sample time from the access log
(HTTP + JSON + validation + dispatch), and the HTTP thread's CPU to parse and check.
Prints medians and p95; the figures go to docs/benchmarks.md and docs/service.md.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import pathlib
import statistics
import subprocess
import sys
import time

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # the same threading as a server worker

HERE = pathlib.Path(__file__).resolve()
ROOT = HERE.parents[2]
sys.path.insert(0, str(HERE.parents[1]))  # tests/, for test_http_common
sys.path.insert(0, str(ROOT))

_WORKER = r"""
import json, sys, time
import planner_core as pc
print(json.dumps({"planner_core": pc.__file__}), flush=True)
cases = json.loads(sys.stdin.readline())
for line in sys.stdin:
    name, n = json.loads(line)
    data = cases[name]
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        pc.PlanRequest.from_dict(data)
        out.append((time.perf_counter() - t0) * 1e3)
    print(json.dumps(out), flush=True)
"""


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


def cases() -> dict[str, dict]:
    import numpy as np

    import planner_core as pc
    from tests._requests import typical_request

    narrow = json.loads((ROOT / "tests" / "scenarios" / "narrow_gap.json").read_text())["request"]
    rng = np.random.default_rng(0)
    eleven = {"waypoints": [{"x": 0.0, "y": 0.0, "yaw": 0.0}]
              + [{"x": float(x), "y": 0.0, "yaw": 0.0} for x in rng.uniform(-2, 2, 10)]}
    six = typical_request(np.random.default_rng([6, 1]))
    warm = pc.plan(six).to_json(include_samples=False)["warm_start"]
    return {"narrow gap": narrow, "11 waypoints": eleven, "6 waypoints, every option kind": six,
            "6 waypoints + warm start": {**six, "previous": warm}}


def from_dict_ab(baseline: pathlib.Path, rounds: int, per_call: int) -> str:
    data = cases()
    procs = {}
    for side, tree in (("baseline", baseline), ("this tree", ROOT)):
        env = {**os.environ, "PYTHONPATH": str(tree)}
        p = subprocess.Popen([sys.executable, "-c", _WORKER], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                             text=True, env=env, cwd="/tmp")
        where = json.loads(p.stdout.readline())["planner_core"]
        assert where.startswith(str(tree)), (side, where)
        p.stdin.write(json.dumps(data) + "\n")
        procs[side] = p

    def call(side: str, name: str, n: int) -> list[float]:
        procs[side].stdin.write(json.dumps([name, n]) + "\n")
        procs[side].stdin.flush()
        return json.loads(procs[side].stdout.readline())

    times = {name: {side: [] for side in procs} for name in data}
    try:
        for name in data:  # warm-up
            for side in procs:
                call(side, name, 50)
        for rnd in range(rounds):
            for name in data:
                for side in (list(procs) if rnd % 2 == 0 else list(procs)[::-1]):
                    times[name][side] += call(side, name, per_call)
    finally:
        for p in procs.values():
            p.stdin.close()
            p.wait(timeout=30)
    lines = [f"PlanRequest.from_dict, {rounds} interleaved rounds of {per_call} calls per side, ms "
             f"(baseline {baseline})", "",
             "| request | baseline median | p95 | this tree median | p95 |", "|---|---:|---:|---:|---:|"]
    for name, t in times.items():
        b, n = t["baseline"], t["this tree"]
        lines.append(f"| {name} | {statistics.median(b):.3f} | {pct(b, 0.95):.3f} | "
                     f"{statistics.median(n):.3f} | {pct(n, 0.95):.3f} |")
    return "\n".join(lines)


def bounded(repeats: int) -> str:
    """CPU of the largest valid warm start and of hostile bodies, this tree, in process."""
    import planner_core as pc
    from tests._requests import largest_warm_start

    wps = [{"x": 0.0, "y": 0.0, "yaw": 0.25}, {"x": 1.5, "y": -0.5}, {"x": 2.0, "y": 1.0, "yaw": -1.0}]
    bad_ws = largest_warm_start()
    bad_ws["allocation"]["lam_g"][-1] = "junk"
    unknown = {f"k{i}": 1 for i in range(1000)}
    ok = {"x": 0.0, "y": 0.0, "yaw": 0.0}
    bodies = {
        "largest valid warm start (accepted)": {"waypoints": wps, "previous": largest_warm_start()},
        "largest warm start, last value a string": {"waypoints": wps, "previous": bad_ws},
        "64 waypoints x 1000 unknown members": {"waypoints": [{**ok, "y": float(i), **unknown} for i in range(64)]},
        "340 000 waypoint items": {"waypoints": [1] * 340_000},
        "60 000 waypoint objects": {"waypoints": [ok] * 60_000},
        "3 x 100 000 certified sides": {"waypoints": wps, "previous": {**largest_warm_start(),
                                                                       "certified_sides": [[[0, 1]] * 100_000] * 3}},
    }
    lines = ["", f"Validation CPU in process (this tree), median of {repeats}, ms", "",
             "| body | size | CPU median | max |", "|---|---:|---:|---:|"]
    for name, body in bodies.items():
        size = len(json.dumps(body))
        cpu = []
        for _ in range(repeats):
            t0 = time.process_time()
            with contextlib.suppress(pc.RequestError):
                pc.PlanRequest.from_dict(body)
            cpu.append((time.process_time() - t0) * 1e3)
        lines.append(f"| {name} | {size / 1e3:.0f} kB | {statistics.median(cpu):.1f} | {max(cpu):.1f} |")
    return "\n".join(lines)


def http_ab(baseline: pathlib.Path, rounds: int) -> str:
    import http.client

    from test_http_common import NARROW_GAP, ServerProcess

    body = json.dumps(NARROW_GAP).encode()
    servers = {"baseline": ServerProcess(workers=1, repo=baseline).start(), "this tree": ServerProcess(workers=1).start()}
    conns = {side: http.client.HTTPConnection("127.0.0.1", s.port, timeout=60) for side, s in servers.items()}
    rids: dict[str, list[tuple[str, float]]] = {side: [] for side in servers}
    try:
        for rnd in range(rounds + 5):
            for side in (list(servers) if rnd % 2 == 0 else list(servers)[::-1]):
                rid = f"bench-contract-{rnd}"
                t0 = time.perf_counter()
                conns[side].request("POST", "/v1/plan", body=body,
                                    headers={"Content-Type": "application/json", "X-Request-Id": rid})
                resp = conns[side].getresponse()
                resp.read()
                assert resp.status == 200, resp.status
                if rnd >= 5:
                    rids[side].append((rid, (time.perf_counter() - t0) * 1e3))
        time.sleep(1.0)
        lines = ["", f"HTTP narrow gap, {rounds} interleaved requests per side (keep-alive, 1 worker), ms", "",
                 "| tree | latency median | overhead median | p95 | parse+check CPU median | p95 |",
                 "|---|---:|---:|---:|---:|---:|"]
        for side, srv in servers.items():
            recs = {r["request_id"]: r for r in srv.records() if r.get("event") == "access"}
            over, cpu, lat = [], [], []
            for rid, ms in rids[side]:
                t = recs[rid]["timings_ms"]
                lat.append(ms)
                over.append(ms - t.get("solve", 0.0) - t.get("sample", 0.0))
                if "check_cpu" in t:
                    cpu.append(t["check_cpu"])
            cpu_s = f"{statistics.median(cpu):.3f} | {pct(cpu, 0.95):.3f}" if cpu else "- | -"
            lines.append(f"| {side} | {statistics.median(lat):.2f} | {statistics.median(over):.2f} | "
                         f"{pct(over, 0.95):.2f} | {cpu_s} |")
        return "\n".join(lines)
    finally:
        for c in conns.values():
            c.close()
        for s in servers.values():
            s.stop()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", type=pathlib.Path, required=True, help="another checkout (e.g. /work/main)")
    ap.add_argument("--rounds", type=int, default=30)
    ap.add_argument("--per-call", type=int, default=20, help="from_dict calls per side per round")
    ap.add_argument("--http", action="store_true", help="the HTTP A/B instead")
    args = ap.parse_args()
    if args.http:
        print(http_ab(args.baseline.resolve(), args.rounds * 2))
        return
    print(from_dict_ab(args.baseline.resolve(), args.rounds, args.per_call))
    print(bounded(5))


if __name__ == "__main__":
    main()
