"""End-to-end HTTP latency and throughput of ``cmd-planner serve`` against in-process
``planner_core.plan()``, measured in the same run on the same machine.

    python tests/bench/bench_http.py [--n 30] [--workers 2]          # latency (below)
    python tests/bench/bench_http.py --n 60 --baseline COMMIT [--sample-encoding both]  # overhead A/B (issue 15)
    python tests/bench/bench_http.py --suite attack [--duration 60] [--baseline COMMIT]
    python tests/bench/bench_http.py --suite hostile [--n 60] [--reps 5] [--baseline COMMIT]
    python tests/bench/bench_http.py --suite overload [--duration 20] [--baseline COMMIT]
    python tests/bench/bench_http.py --suite refusal [--duration 10] [--repeat 3] [--baseline COMMIT]

The three hostile-client suites (issue 14; figures in docs/service.md) are in
``bench_http_attacks.py``: fair sharing under 200 slow-drip + 64 never-reading clients,
a normal plan's latency during four concurrent 1 MB hostile bodies, and goodput at 8 vs
128 clients with the load generator and the server pinned to different cores.

Cases: the narrow gap (tests/scenarios/narrow_gap.json) and 11 random waypoints in one
flat output (the paper's fig. 5/6 setting, seeded).

- 1 client: each round times an in-process ``plan()`` (then ``to_json()`` and
  ``json.dumps`` separately, which is what a worker does) and one HTTP request on a
  keep-alive connection, interleaved so both see the same machine load.
- 4 clients: concurrent keep-alive clients against ``--workers N``; throughput.

The overhead of HTTP + JSON + process dispatch per request is the client's latency minus
the time the worker spent planning and evaluating samples (``solve`` + ``sample`` from the
access log for that very request): transport, framing, strict parsing, schema validation,
queueing, IPC and JSON encoding. The HTTP median minus the in-process plan()+to_json()
median is printed too, but it mixes in load noise.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import http.client
import json
import os
import pathlib
import statistics
import sys
import time

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # the same threading as a server worker, for a fair comparison

HERE = pathlib.Path(__file__).resolve()
sys.path.insert(0, str(HERE.parent))  # tests/bench/, for bench_http_attacks
sys.path.insert(0, str(HERE.parents[1]))  # tests/, for test_http_common
sys.path.insert(0, str(HERE.parents[2]))  # the repository, for tests._scenarios

import numpy as np  # noqa: E402
from test_http_common import NARROW_GAP, REPO, SCENARIOS, ServerProcess  # noqa: E402

import planner_core  # noqa: E402


def random_waypoints(n: int = 11, seed: int = 0) -> dict:
    """``n`` waypoints, S1 uniform in [-2, 2] m, S2 = 0, yaw 0 (one flat output moves)."""
    rng = np.random.default_rng(seed)
    xs = np.concatenate([[0.0], rng.uniform(-2.0, 2.0, n - 1)])
    return {
        "waypoints": [{"x": float(x), "y": 0.0, "yaw": 0.0} for x in xs],
        "limits": {"speed": 1.0, "yaw_rate": 6.0, "accel": 1.1, "yaw_accel": 5.4},
    }


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


class Client:
    def __init__(self, port: int):
        self.port = port
        self.conn = http.client.HTTPConnection("127.0.0.1", port, timeout=120)

    def post(self, body: bytes, rid: str) -> tuple[float, int]:
        t0 = time.perf_counter()
        self.conn.request("POST", "/v1/plan", body=body,
                          headers={"Content-Type": "application/json", "X-Request-Id": rid})
        resp = self.conn.getresponse()
        resp.read()
        dt = (time.perf_counter() - t0) * 1e3
        if resp.getheader("Connection") == "close":
            self.conn.close()
            self.conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=120)
        return dt, resp.status

    def close(self) -> None:
        self.conn.close()


def in_process_once(request: dict) -> tuple[float, float, float] | None:
    t0 = time.perf_counter()
    try:
        res = planner_core.plan(request)
    except planner_core.PlanError:
        return None
    t1 = time.perf_counter()
    doc = res.to_json()
    t2 = time.perf_counter()
    json.dumps(doc)
    t3 = time.perf_counter()
    return (t1 - t0) * 1e3, (t2 - t1) * 1e3, (t3 - t2) * 1e3


def access(srv: ServerProcess, rids: list[str]) -> dict[str, dict]:
    wanted = set(rids)
    end = time.monotonic() + 5
    recs: dict[str, dict] = {}
    while time.monotonic() < end:
        recs = {r["request_id"]: r for r in srv.records()
                if r.get("event") == "access" and r.get("request_id") in wanted}
        if len(recs) >= len(wanted):
            break
        time.sleep(0.05)
    return recs


def overhead_ab(args) -> None:
    """Issue 15's HTTP + JSON + dispatch overhead, this tree against ``--baseline`` in one
    interleaved run: each round plans in process (plan() + to_json() + encoding) and posts
    the same request once to each target on a keep-alive connection. Overhead per request:
    the client's latency minus the solver process's plan + samples for that very request
    (from the access log), so the two servers' solve times do not enter the comparison.
    ``--sample-encoding both`` adds a target: this tree's server asked for
    ``sample_encoding: base64`` on its own connection (the baseline may not know the option)."""
    from bench_http_attacks import _baseline_checkout

    from server.api._problem import dumps

    narrow = json.loads((SCENARIOS / "narrow_gap.json").read_text())["request"]
    lists = json.dumps(narrow).encode()
    packed = json.dumps({**narrow, "sample_encoding": "base64"}).encode()
    base = f"baseline {args.baseline}"
    repos = {"this tree": REPO, base: _baseline_checkout(args.baseline)}
    load0 = os.getloadavg()
    servers = {k: ServerProcess(workers=args.workers, repo=repo).start() for k, repo in repos.items()}
    targets = {"this tree": ("this tree", lists), base: (base, lists)}  # label -> (server, body)
    if args.sample_encoding == "both":
        targets = {"this tree": ("this tree", lists), "this tree, base64 samples": ("this tree", packed),
                   base: (base, lists)}
    elif args.sample_encoding == "base64":
        targets = {k: (k, packed) for k in servers}
    lat: dict[str, list] = {k: [] for k in targets}
    inproc: list[float] = []
    try:
        clients = {k: Client(servers[srv].port) for k, (srv, _) in targets.items()}
        for k, (_, body) in targets.items():
            clients[k].post(body, f"warm-{k}")
        for i in range(args.n):
            t0 = time.perf_counter()
            res = planner_core.plan(narrow)
            dumps(res.to_json())
            inproc.append((time.perf_counter() - t0) * 1e3)
            order = list(targets) if i % 2 == 0 else list(targets)[::-1]
            for j, k in enumerate(order):
                rid = f"ab-{i}-{j}"
                dt, st = clients[k].post(targets[k][1], rid)
                if st == 200:
                    lat[k].append((rid, dt))
        for c in clients.values():
            c.close()
        rows = []
        for k, (srv, _) in targets.items():
            recs = access(servers[srv], [r for r, _ in lat[k]])
            t = [recs[r]["timings_ms"] for r, _ in lat[k] if r in recs]
            over = [dt - recs[r]["timings_ms"]["solve"] - recs[r]["timings_ms"].get("sample", 0.0)
                    for r, dt in lat[k] if r in recs]
            stages = {s: statistics.median([x.get(s, float("nan")) for x in t])
                      for s in ("read", "parse", "validate", "queue", "to_worker", "from_worker", "handoff", "json",
                                "write")}
            pipe = statistics.median([x["worker"] - x["solve"] - x.get("sample", 0.0) - x.get("json", 0.0) for x in t])
            rows.append((k, [dt for _, dt in lat[k]], over, stages, pipe))
    finally:
        for srv in servers.values():
            srv.stop()
    load1 = os.getloadavg()
    print(f"narrow gap, {args.n} interleaved rounds, --workers {args.workers}; load average "
          f"{load0[0]:.2f} at the start, {load1[0]:.2f} at the end")
    print(f"in-process plan()+to_json()+encode: median {statistics.median(inproc):.1f} ms, p95 {pct(inproc, 0.95):.1f} ms")
    print("| server | HTTP median ms | HTTP p95 ms | overhead median ms | overhead p95 ms | "
          "read / parse / validate / queue / pipe (to worker + back) / handoff / json / write (medians, ms) |")
    print("|---|---:|---:|---:|---:|---|")
    for k, http_ms, over, st, pipe in rows:
        parts = " / ".join(f"{v:.2f}" for v in (st["read"], st["parse"], st["validate"], st["queue"]))
        parts += f" / {pipe:.2f} ({st['to_worker']:.2f} + {st['from_worker']:.2f}) / "  # nan: a server without them
        parts += " / ".join(f"{v:.2f}" for v in (st["handoff"], st["json"], st["write"]))
        print(f"| {k} | {statistics.median(http_ms):.1f} | {pct(http_ms, 0.95):.1f} | {statistics.median(over):.2f} | "
              f"{pct(over, 0.95):.2f} | {parts} |")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=30, help="rounds (1 client) and requests per client (4 clients)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--suite", choices=["latency", "attack", "hostile", "overload", "refusal"], default="latency")
    ap.add_argument("--duration", type=float, default=60.0, help="attack / overload: seconds per phase")
    ap.add_argument("--baseline", default=None,
                    help="attack, hostile, overload: also run against this commit; latency: the overhead A/B against it")
    ap.add_argument("--pin", action="store_true",
                    help="attack: the server on the last core, the attackers and the probe on the others")
    ap.add_argument("--repeat", type=int, default=1, help="attack, refusal: rounds (each target once per round)")
    ap.add_argument("--reps", type=int, default=5, help="hostile: requests per body and server")
    ap.add_argument("--sample-encoding", choices=["lists", "base64", "both"], default="lists",
                    help="latency with --baseline: the samples' encoding asked for (both: this tree both ways)")
    args = ap.parse_args()
    if args.suite != "latency":
        import bench_http_attacks

        bench_http_attacks.run(args)
        return
    if args.baseline:
        overhead_ab(args)
        return
    narrow = NARROW_GAP
    p = SCENARIOS / "narrow_gap.json"
    if p.exists():
        narrow = json.loads(p.read_text())["request"]
    cases = {"narrow gap": narrow, "11 random waypoints": random_waypoints()}

    print(f"machine: {os.cpu_count()} cores; server --workers {args.workers}; n = {args.n}")
    srv = ServerProcess(workers=args.workers).start()
    rows: list[tuple] = []
    try:
        for name, req in cases.items():
            body = json.dumps(req).encode()
            tag = name.split()[0]
            client = Client(srv.port)
            in_process_once(req)
            client.post(body, f"{tag}-warm")
            plan_ms, full_ms, http_ms, rids, bad = [], [], [], [], []
            for i in range(args.n):
                r = in_process_once(req)
                if r is not None:
                    plan_ms.append(r[0])
                    full_ms.append(sum(r))
                rid = f"{tag}-1-{i}"
                dt, st = client.post(body, rid)
                if st == 200:
                    http_ms.append(dt)
                    rids.append((rid, dt))
                else:
                    bad.append(st)
            client.close()
            recs = access(srv, [r for r, _ in rids])
            overhead = [dt - recs[r]["timings_ms"]["solve"] - recs[r]["timings_ms"].get("sample", 0.0)
                        for r, dt in rids if r in recs]
            enc = [recs[r]["timings_ms"].get("json", 0.0) for r, _ in rids if r in recs]
            server_side = [recs[r]["timings_ms"]["total"] - recs[r]["timings_ms"]["solve"]
                           - recs[r]["timings_ms"].get("sample", 0.0) for r, _ in rids if r in recs]
            size = None
            if plan_ms:
                rows.append((name, "in-process plan()", 1, statistics.median(plan_ms), pct(plan_ms, 0.99), None, ""))
                rows.append((name, "in-process plan()+to_json()+dumps", 1, statistics.median(full_ms),
                             pct(full_ms, 0.99), None, ""))
            if http_ms:
                size = len(json.dumps(planner_core.plan(req).to_json())) if plan_ms else None
                rows.append((name, "HTTP POST /v1/plan", 1, statistics.median(http_ms), pct(http_ms, 0.99),
                             1e3 / statistics.median(http_ms),
                             (f"response {size / 1024:.0f} KiB; " if size else "") + (f"non-200: {bad}" if bad else "")))
            if overhead:
                rows.append((name, "overhead: HTTP - (worker plan + samples)", 1, statistics.median(overhead),
                             pct(overhead, 0.99), None, f"of which JSON encoding {statistics.median(enc):.1f} ms"))
                rows.append((name, "overhead inside the server: total - (plan + samples)", 1,
                             statistics.median(server_side), pct(server_side, 0.99), None,
                             "first byte in to last byte out, from the access log"))
            if plan_ms and http_ms:
                rows.append((name, "HTTP median - in-process plan()+to_json() median", 1,
                             statistics.median(http_ms) - statistics.median(full_ms), None, None, "load noise included"))
            # 4 concurrent clients.
            def run(c: int, body=body, tag=tag) -> list[tuple[float, int]]:
                cl = Client(srv.port)
                out = [cl.post(body, f"{tag}-4-{c}-{i}") for i in range(args.n)]
                cl.close()
                return out

            t0 = time.perf_counter()
            with cf.ThreadPoolExecutor(4) as ex:
                res = [x for xs in ex.map(run, range(4)) for x in xs]
            wall = time.perf_counter() - t0
            ok = [dt for dt, st in res if st == 200]
            other = sorted({st for _, st in res if st != 200})
            if ok:
                rows.append((name, "HTTP POST /v1/plan", 4, statistics.median(ok), pct(ok, 0.99), len(ok) / wall,
                             f"{len(ok)}/{len(res)} ok" + (f"; other statuses {other}" if other else "")))
    finally:
        code = srv.stop()
    print()
    print("| case | what | clients | median ms | p99 ms | throughput req/s | notes |")
    print("|---|---|---:|---:|---:|---:|---|")
    for name, what, clients, med, p99, thr, note in rows:
        p99s = f"{p99:.1f}" if p99 is not None else ""
        thrs = f"{thr:.1f}" if thr is not None else ""
        print(f"| {name} | {what} | {clients} | {med:.1f} | {p99s} | {thrs} | {note} |")
    print(f"\nserver exit code after SIGTERM: {code}")


if __name__ == "__main__":
    main()
