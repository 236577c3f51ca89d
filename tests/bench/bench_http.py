"""End-to-end HTTP latency and throughput of ``cmd-planner serve`` against in-process
``planner_core.plan()``, measured in the same run on the same machine.

    /tmp/venv/bin/python tests/bench/bench_http.py [--n 40] [--workers 2]

Cases: the narrow gap (../shared/scenarios/narrow_gap.json) and 11 random waypoints in one
flat output (the paper's fig. 5/6 setting, seeded). For each: in-process plan() and
plan()+to_json()+json.dumps (what a worker does), then HTTP with 1 client (sequential,
keep-alive) and 4 concurrent clients against a server with --workers N. Prints a table of
median / p99 latency, the throughput of the 4-client run, and the overhead of HTTP + JSON +
process dispatch (HTTP median minus in-process plan() median; and the server's own figure
from its access log: total time minus the solve time reported by the worker).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # the same threading as a server worker, for a fair comparison

import argparse
import concurrent.futures as cf
import http.client
import json
import pathlib
import statistics
import sys
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve()
sys.path.insert(0, str(HERE.parents[1]))  # tests/, for test_http_common
from test_http_common import NARROW_GAP, SCENARIOS, ServerProcess  # noqa: E402

import planner_core  # noqa: E402


def random_waypoints(n: int = 11, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    xs = np.concatenate([[0.0], rng.uniform(-2.0, 2.0, n - 1)])
    return {
        "waypoints": [{"x": float(x), "y": 0.0, "yaw": 0.0} for x in xs],
        "limits": {"speed": 1.0, "yaw_rate": 6.0, "accel": 1.1, "yaw_accel": 5.4},
    }


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(round(q * (len(s) - 1))))]


def in_process(request: dict, n: int) -> tuple[list[float], list[float]]:
    planner_core.plan(request)  # warm
    plain, with_json = [], []
    for _ in range(n):
        t0 = time.perf_counter()
        res = planner_core.plan(request)
        t1 = time.perf_counter()
        json.dumps(res.to_json())
        t2 = time.perf_counter()
        plain.append((t1 - t0) * 1e3)
        with_json.append((t2 - t0) * 1e3)
    return plain, with_json


def http_client(port: int, body: bytes, n: int, tag: str) -> list[tuple[float, int, str]]:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=120)
    out = []
    for i in range(n):
        rid = f"{tag}-{i}"
        t0 = time.perf_counter()
        conn.request("POST", "/v1/plan", body=body,
                     headers={"Content-Type": "application/json", "X-Request-Id": rid})
        resp = conn.getresponse()
        resp.read()
        out.append(((time.perf_counter() - t0) * 1e3, resp.status, rid))
        if resp.getheader("Connection") == "close":
            conn.close()
            conn = http.client.HTTPConnection("127.0.0.1", port, timeout=120)
    conn.close()
    return out


def run_http(srv: ServerProcess, request: dict, clients: int, n: int, tag: str):
    body = json.dumps(request).encode()
    http_client(srv.port, body, 2, f"{tag}-warm")
    t0 = time.perf_counter()
    with cf.ThreadPoolExecutor(clients) as ex:
        results = [r for rs in ex.map(lambda c: http_client(srv.port, body, n, f"{tag}-c{c}"), range(clients)) for r in rs]
    wall = time.perf_counter() - t0
    lat = [dt for dt, st, _ in results if st == 200]
    errors = [st for _, st, _ in results if st != 200]
    return lat, errors, wall, [rid for _, st, rid in results if st == 200]


def server_timings(srv: ServerProcess, rids: list[str]) -> list[dict]:
    wanted = set(rids)
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        recs = [r for r in srv.records() if r.get("event") == "access" and r.get("request_id") in wanted]
        if len(recs) >= len(wanted):
            break
        time.sleep(0.05)
    return [r["timings_ms"] for r in recs]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=40, help="requests per client")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    narrow = NARROW_GAP
    p = SCENARIOS / "narrow_gap.json"
    if p.exists():
        narrow = json.loads(p.read_text())["request"]
    cases = {"narrow gap": narrow, "11 random waypoints": random_waypoints()}

    print(f"machine: {os.cpu_count()} cores; server --workers {args.workers}; {args.n} requests per client")
    srv = ServerProcess(workers=args.workers).start()
    rows = []
    try:
        for name, req in cases.items():
            plain, with_json = in_process(req, args.n)
            rows.append((name, "in-process plan()", 1, statistics.median(plain), pct(plain, 0.99), None, ""))
            rows.append((name, "in-process plan()+JSON", 1, statistics.median(with_json), pct(with_json, 0.99), None, ""))
            for clients in (1, 4):
                tag = f"{name.split()[0]}-{clients}"
                lat, errors, wall, rids = run_http(srv, req, clients, args.n, tag)
                thr = len(lat) / wall
                tim = server_timings(srv, rids)
                note = ""
                if tim:
                    med = {k: statistics.median(t.get(k, 0.0) for t in tim)
                           for k in ("total", "worker", "solve", "serialize", "validate", "queue")}
                    note = (f"server total {med['total']:.1f}, in worker {med['worker']:.1f} "
                            f"(plan {med['solve']:.1f} + JSON {med['serialize']:.1f}), "
                            f"validate {med['validate']:.2f}, queue {med['queue']:.2f}")
                if errors:
                    note += f"; non-200: {sorted(set(errors))} x{len(errors)}"
                rows.append((name, "HTTP", clients, statistics.median(lat), pct(lat, 0.99), thr, note))
            http1 = next(r for r in rows if r[0] == name and r[1] == "HTTP" and r[2] == 1)
            rows.append((name, "overhead: HTTP (1 client) - in-process plan()+JSON", 1,
                         http1[3] - statistics.median(with_json), None, None, ""))
    finally:
        code = srv.stop()
    print()
    print(f"| case | path | clients | median ms | p99 ms | throughput req/s | notes |")
    print("|---|---|---:|---:|---:|---:|---|")
    for name, path, clients, med, p99, thr, note in rows:
        p99s = f"{p99:.1f}" if p99 is not None else ""
        thrs = f"{thr:.1f}" if thr is not None else ""
        print(f"| {name} | {path} | {clients} | {med:.2f} | {p99s} | {thrs} | {note} |")
    print(f"\nserver exit code after SIGTERM: {code}")


if __name__ == "__main__":
    main()
