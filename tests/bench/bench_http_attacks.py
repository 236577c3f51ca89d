"""The hostile-client benchmarks of issue 14, run through ``bench_http.py --suite ...``
(figures in docs/service.md). Each starts real servers on loopback; the attackers run in
their own processes so they never share the measuring client's GIL.

- ``attack`` (F1): 200 reconnecting slow-drip clients (1 byte/s) and 64 clients that
  pipeline narrow-gap plans and never read, all from 127.0.0.1; a normal client on
  127.0.0.2 sends a plan on a new connection every 0.25 s. Counted: 200 within 1 s.
  ``--baseline COMMIT`` runs the same against another commit's server (A/B), ``--repeat
  N`` interleaves N rounds; ``--pin`` puts the server (and its solver processes) on the
  last core and the attackers (nice +5) and the probe on the others. Each row has the
  probe's server-side stage times and the load average.
- ``hostile`` (F2, issue 14 item 4): every kind of body near the 1 MB cap (refused by the
  parser's size bounds, refused by the schema, the largest valid ones): the handler
  thread's CPU to its verdict (access log) and the HTTP process's CPU; then a normal
  narrow-gap plan's latency idle and while four senders post each of three hostile bodies
  in a loop. ``--baseline COMMIT`` runs the same against another commit's server, phases
  interleaved.
- ``overload`` (F11): the server and its solver processes pinned to one core, this load
  generator to the other (``taskset``); 8 and then 128 keep-alive clients (on 32 loopback
  addresses) post narrow-gap plans and retry at once on 503, phases interleaved; 200s/s.
- ``refusal`` (issue 14 item 7): first the refusal alone, in process (the thread CPU of
  one kept-alive repeat of a refused head, through the fast path and the full path); then
  the HTTP process's CPU per 503 answered on a kept-alive connection (a full queue;
  clients that honour ``Retry-After``).
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import http.client
import json
import os
import pathlib
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time

from test_http_common import (
    NARROW_GAP,
    REPO,
    ServerProcess,
    hostile_bodies,
    largest_valid_body,
    probe,
    schema_hostile_bodies,
    start_attack,
)


def _pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


def _baseline_checkout(commit: str) -> pathlib.Path:
    """The tree of ``commit`` exported to a temporary folder (``git archive``: no worktree,
    no branch), run with this checkout's virtual environment. An existing folder is used as
    it is (e.g. this tree with another commit's ``server/api``, to A/B the server alone)."""
    if pathlib.Path(commit).is_dir():
        return pathlib.Path(commit).resolve()
    sha = subprocess.run(["git", "rev-parse", commit], cwd=REPO, check=True, capture_output=True,
                         text=True).stdout.strip()
    path = pathlib.Path(tempfile.gettempdir()) / f"cmd-planner-baseline-{sha[:12]}"
    if not (path / "server").exists():
        path.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(["git", "archive", sha], cwd=REPO, check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(path)], input=archive, check=True)
    return path


# -- F1 ---------------------------------------------------------------------------------------

def _load() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def _pinning() -> tuple[str | None, str | None]:
    """(server cpus, attacker cpus) for ``taskset -c``: the last core for the server and
    its solver processes, the others for the attackers and this process; None on one core."""
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        return None, None
    return str(cpus[-1]), ",".join(map(str, cpus[:-1]))


def attack(args) -> None:
    targets = [("this tree", REPO)]
    if args.baseline:
        targets.append((f"baseline {args.baseline}", _baseline_checkout(args.baseline)))
    server_cpus, attack_cpus = _pinning() if args.pin else (None, None)
    if attack_cpus:
        os.sched_setaffinity(0, {int(c) for c in attack_cpus.split(",")})
    print(f"attack: 200 slow-drip + 64 never-reading pipeliners from 127.0.0.1 for {args.duration:.0f} s; "
          f"probe from 127.0.0.2 every 0.25 s; --workers {args.workers}; server defaults otherwise; "
          f"server on CPU {server_cpus or 'any'}, attackers (nice +5) and probe on CPU {attack_cpus or 'any'}")
    print("| server | tries | 200 within 1 s | p50 ms | p95 ms | max ms | statuses | attack reconnects | "
          "probe's server-side median ms (read / validate / queue / worker / write / total) | load |")
    print("|---|---:|---:|---:|---:|---:|---|---|---|---|")
    for _ in range(args.repeat):
        for label, repo in targets:
            srv = ServerProcess(workers=args.workers, repo=repo, cpus=server_cpus).start()
            try:
                attacker = start_attack(srv.port, 200, 64, args.duration + 3, "narrow_gap", cpus=attack_cpus,
                                        nice=5 if attack_cpus else 0)
                time.sleep(3.0)
                results, rids = [], []
                end = time.monotonic() + args.duration
                while time.monotonic() < end:
                    rid = f"probe-{len(results)}"
                    results.append(probe(srv.port, NARROW_GAP, timeout=5.0, request_id=rid))
                    rids.append(rid)
                    time.sleep(0.25)
                out, _ = attacker.communicate(timeout=60)
                load = _load()
                time.sleep(0.3)
                recs = {r.get("request_id"): r.get("timings_ms", {}) for r in srv.records() if r.get("event") == "access"}
            finally:
                srv.stop()
            good = sum(1 for st, dt in results if st == 200 and dt < 1.0)
            lat = [dt * 1e3 for _, dt in results]
            statuses = dict(collections.Counter(str(st) for st, _ in results))
            parts = []
            for k in ("read", "validate", "queue", "worker", "write", "total"):
                xs = [recs[r][k] for r in rids if r in recs and k in recs[r]]
                parts.append(f"{statistics.median(xs):.0f}" if xs else "-")
            print(f"| {label} | {len(results)} | {good} ({100 * good / len(results):.1f} %) | {statistics.median(lat):.0f} | "
                  f"{_pct(lat, 0.95):.0f} | {max(lat):.0f} | {statuses} | {out.strip()} | {' / '.join(parts)} | {load} |",
                  flush=True)


# -- F2 ---------------------------------------------------------------------------------------

_SENDER = """
import http.client, sys, threading, time
body = open(sys.argv[2], "rb").read()
stop = time.monotonic() + float(sys.argv[3])
def send():
    while time.monotonic() < stop:
        try:
            c = http.client.HTTPConnection("127.0.0.1", int(sys.argv[1]), timeout=120)
            c.request("POST", "/v1/plan", body=body, headers={"Content-Type": "application/json",
                                                                "X-Request-Id": "hostile-load"})
            c.getresponse().read()
            c.close()
        except OSError:
            time.sleep(0.05)
ts = [threading.Thread(target=send) for _ in range(4)]
[t.start() for t in ts]
[t.join() for t in ts]
"""


def _process_cpu_s(pid: int) -> float:
    """User + system CPU of one process and its dead threads (not its children), s."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _bodies() -> dict[str, tuple[bytes, int]]:
    """Every kind of body near the 1 MB cap: what the parser's size bounds refuse, what the
    schema must refuse (every array within its bound), and the largest valid ones."""
    out = {name: (body, 400) for name, (body, _) in hostile_bodies().items()}
    out |= {name: (body, 400) for name, (body, _) in schema_hostile_bodies().items()}
    out["largest valid warm start"] = (largest_valid_body(), 200)
    out["valid, whole previous response of 1 MB"] = (largest_valid_body(padded=True), 200)
    return out


_LOADS = ("340k array items", "largest warm start, last value a string", "72 objects of 1024 mixed members")
"""The bodies the four hostile senders post: the issue's, and two the schema must reject."""


def hostile(args) -> None:
    """F2 / issue 14 item 4, A/B: each body's cost in the HTTP process (the handler thread's
    CPU to its verdict from the access log, and the whole process's CPU), then a normal plan's
    latency idle and under four senders of each load, phases interleaved across the servers."""
    targets = {"this tree": REPO}
    if args.baseline:
        targets[f"baseline {args.baseline}"] = _baseline_checkout(args.baseline)
    servers = {label: ServerProcess(workers=args.workers, repo=repo).start() for label, repo in targets.items()}
    bodies = _bodies()
    files = {}
    try:
        print(f"F2: bodies near the 1 MB cap, {args.reps} of each in turn per server (keep-alive off); "
              f"--workers {args.workers}; load average {os.getloadavg()[0]:.1f}")
        print("| body | size | server | status | first pointer | verdict CPU median ms | max | HTTP process CPU mean ms |")
        print("|---|---:|---|---:|---|---:|---:|---:|")
        for name, (body, want) in bodies.items():
            for label, srv in servers.items():
                cpu, sts, ptr = [], set(), ""
                proc0 = _process_cpu_s(srv.proc.pid)
                for i in range(args.reps):
                    rid = f"cost-{i}-{abs(hash(name))}"
                    st, _, raw = srv.request("POST", "/v1/plan", body, headers={"Content-Type": "application/json",
                                                                                "X-Request-Id": rid}, timeout=300)
                    sts.add(st)
                    doc = json.loads(raw)
                    ptr = (doc.get("errors") or [{}])[0].get("pointer", "-") if st != 200 else "-"
                    t = srv.access_record(rid)["timings_ms"]
                    cpu.append(t.get("verdict_cpu", t.get("check_cpu", float("nan"))))
                proc_ms = (_process_cpu_s(srv.proc.pid) - proc0) / args.reps * 1e3
                status = "/".join(map(str, sorted(sts))) + ("" if sts == {want} else f" (want {want})")
                print(f"| {name} | {len(body) / 1e6:.2f} MB | {label} | {status} | `{ptr or '(root)'}` | "
                      f"{statistics.median(cpu):.1f} | {max(cpu):.1f} | {proc_ms:.0f} |")
        for name in _LOADS:
            with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as f:
                f.write(bodies[name][0])
            files[name] = f.name
        plan = json.dumps(NARROW_GAP).encode()
        conns = {label: http.client.HTTPConnection("127.0.0.1", srv.port, timeout=600)
                 for label, srv in servers.items()}

        def one(label: str) -> float:
            t0 = time.perf_counter()
            conns[label].request("POST", "/v1/plan", body=plan, headers={"Content-Type": "application/json"})
            r = conns[label].getresponse()
            r.read()
            assert r.status == 200, r.status
            return (time.perf_counter() - t0) * 1e3

        phases = ("idle", *_LOADS)
        lat = {label: {ph: [] for ph in phases} for label in servers}
        answered = {label: collections.Counter() for label in servers}
        rounds = 6  # short phases, many times over: the machine's load bursts spread over all of them
        per_phase = max(5, args.n // rounds)
        for rnd in range(rounds):
            order = list(servers) if rnd % 2 == 0 else list(servers)[::-1]
            for label in order:
                for ph in phases:
                    conns[label].close()  # a fresh keep-alive connection: the old one may have idled out
                    conns[label] = http.client.HTTPConnection("127.0.0.1", servers[label].port, timeout=600)
                    one(label)
                    sender = None
                    if ph != "idle":
                        # nice +5, as the attack suite's: the senders stand for clients on other machines
                        sender = subprocess.Popen(["nice", "-n", "5", sys.executable, "-c", _SENDER,
                                                   str(servers[label].port), files[ph], "900"])
                        time.sleep(1.0)
                    lat[label][ph] += [one(label) for _ in range(per_phase)]
                    if sender is not None:
                        sender.kill()
                        sender.wait()
        for label, srv in servers.items():
            for r in srv.records():
                if r.get("request_id") == "hostile-load" and r.get("status"):
                    answered[label][r["status"]] += 1
        for c in conns.values():
            c.close()
        print(f"\nnormal narrow-gap plan on a keep-alive connection: {per_phase} per phase, {rounds} rounds of "
              f"(idle, then four senders (nice +5) of each load in a loop), servers alternating; load average "
              f"{os.getloadavg()[0]:.1f}")
        print("| server | phase | n | median ms | p99 ms | p99 / idle p99 |")
        print("|---|---|---:|---:|---:|---:|")
        for label in servers:
            idle99 = _pct(lat[label]["idle"], 0.99)
            for ph in phases:
                xs = lat[label][ph]
                print(f"| {label} | {ph} | {len(xs)} | {statistics.median(xs):.1f} | {_pct(xs, 0.99):.1f} | "
                      f"{_pct(xs, 0.99) / idle99:.2f} |")
            print(f"hostile bodies answered by {label}: {dict(answered[label])}")
    finally:
        for path in files.values():
            os.unlink(path)
        for srv in servers.values():
            srv.stop()


# -- F11 --------------------------------------------------------------------------------------

def _overload_phase(port: int, clients: int, duration_s: float, body: bytes) -> tuple[float, dict]:
    """``clients`` keep-alive clients on 32 loopback addresses posting ``body`` and retrying
    at once on 503, for ``duration_s`` after a 3 s ramp: (200s per second, status counts)."""
    stop = threading.Event()
    counts: collections.Counter = collections.Counter()
    lock = threading.Lock()

    def client(i: int) -> None:
        src = f"127.0.0.{10 + i % 32}"
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=120, source_address=(src, 0))
        while not stop.is_set():
            try:
                conn.request("POST", "/v1/plan", body=body, headers={"Content-Type": "application/json"})
                r = conn.getresponse()
                r.read()
                key = str(r.status) if r.status != 503 or r.getheader("Retry-After") else "503 without Retry-After"
                if r.getheader("Connection") == "close":
                    conn.close()
                    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=120, source_address=(src, 0))
            except (OSError, http.client.HTTPException):
                key = "error"
                conn.close()
                conn = http.client.HTTPConnection("127.0.0.1", port, timeout=120, source_address=(src, 0))
            with lock:
                counts[key] += 1
        conn.close()

    with cf.ThreadPoolExecutor(clients) as ex:
        futs = [ex.submit(client, i) for i in range(clients)]
        time.sleep(3.0)  # ramp up, not counted
        with lock:
            counts.clear()
        t0 = time.monotonic()
        time.sleep(duration_s)
        with lock:
            snap = dict(counts)
        wall = time.monotonic() - t0
        stop.set()
        for fu in futs:
            fu.result()
    return snap.get("200", 0) / wall, snap


def overload(args) -> None:
    """F11: goodput at 8 and 128 clients, this tree (and ``--baseline``, both servers up
    for the whole run, phases interleaved: 8, 128, 8, 128 clients, each target in turn)."""
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        print("overload needs two cores")
        return
    server_cpu, client_cpu = str(cpus[-1]), cpus[0]
    os.sched_setaffinity(0, {client_cpu})
    targets = [("this tree", REPO)]
    if args.baseline:
        targets.append((f"baseline {args.baseline}", _baseline_checkout(args.baseline)))
    body = json.dumps(NARROW_GAP).encode()
    rows = []
    servers = {}
    load0 = _load()
    try:
        for label, repo in targets:
            servers[label] = ServerProcess(workers=args.workers, repo=repo, cpus=server_cpu).start()
        for clients in (8, 128, 8, 128):
            for label, srv in servers.items():
                rate, snap = _overload_phase(srv.port, clients, args.duration, body)
                rows.append((label, clients, rate, snap))
                print(f"  {label}, {clients} clients: {rate:.1f} 200s/s {snap}", flush=True)
    finally:
        for srv in servers.values():
            srv.stop()
    print(f"overload: each server + {args.workers} solver processes on CPU {server_cpu}, load generator on CPU "
          f"{client_cpu}; narrow-gap plans, retry at once on 503; {args.duration:.0f} s per phase after a 3 s ramp; "
          f"{load0} at the start, {_load()} at the end")
    print("| server | clients | 200s per second | statuses |")
    print("|---|---:|---:|---|")
    for label, clients, rate, snap in rows:
        print(f"| {label} | {clients} | {rate:.1f} | {snap} |")
    for label in servers:
        r8 = statistics.mean(r for lb, c, r, _ in rows if lb == label and c == 8)
        r128 = statistics.mean(r for lb, c, r, _ in rows if lb == label and c == 128)
        print(f"{label}: 128-client goodput / 8-client goodput: {r128 / r8:.2f}")


# -- the refusal path (issue 14 item 7) -------------------------------------------------------

def _refusal_phase(port: int, pid: int, clients: int, duration_s: float, body: bytes) -> tuple[collections.Counter, float, float]:
    """``clients`` keep-alive connections (16 loopback addresses) that post ``body``, read the
    answer and wait its ``Retry-After`` before the next request on the same connection:
    (status counts, the HTTP process's CPU s, wall s), both counted after a 2 s ramp (every
    connection open and past its first request)."""
    stop = threading.Event()
    counts: collections.Counter = collections.Counter()
    lock = threading.Lock()

    def client(i: int) -> None:
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30, source_address=(f"127.0.0.{10 + i % 16}", 0))
        first = True
        while not stop.is_set():
            try:
                conn.request("POST", "/v1/plan", body=body, headers={"Content-Type": "application/json"})
                r = conn.getresponse()
                r.read()
                with lock:
                    counts[("first " if first else "") + str(r.status)] += 1
                first = False
                if r.getheader("Connection") == "close":
                    conn.close()
                    first = True
                stop.wait(float(r.getheader("Retry-After") or 1))
            except (OSError, http.client.HTTPException):
                conn.close()
                first = True
                with lock:
                    counts["error"] += 1
                stop.wait(0.1)
        conn.close()

    threads = [threading.Thread(target=client, args=(i,), daemon=True) for i in range(clients)]
    for t in threads:
        t.start()
    stop.wait(2.0)
    with lock:
        counts.clear()
        c0, t0 = _process_cpu_s(pid), time.monotonic()
    stop.wait(duration_s)
    with lock:
        snap = collections.Counter(counts)
        cpu_s, wall_s = _process_cpu_s(pid) - c0, time.monotonic() - t0
    stop.set()
    for t in threads:
        t.join(35)
    return snap, cpu_s, wall_s


def _refusal_in_process(rounds: int = 2, n: int = 3000) -> dict[str, list[float]]:
    """The refusal alone, without the transport: the thread CPU of one ``_serve_one`` for a
    kept-alive request repeating a head the precheck refused, through the fast path (the
    repeat's template) and through the full path (no ``refuse_repeat``: parse, precheck,
    response, access-log record), on a real :class:`HttpServer` over a socketpair whose
    answers are drained outside the timed call; no hold (its sleep is no CPU)."""
    from server.api._http import HttpLimits, HttpServer, Response, Route, _ConnectionState
    from server.api._problem import PROBLEM_JSON, problem_bytes

    routes = {"/v1/plan": Route(("POST",), needs_json_body=True, handler="plan")}

    def precheck(req, route):
        return Response(503, problem_bytes(503, "overloaded", "busy", request_id=req.request_id), PROBLEM_JSON,
                        headers={"Retry-After": "1"}, log={"outcome": "overloaded"})

    body = json.dumps(NARROW_GAP).encode()
    head = (b"POST /v1/plan HTTP/1.1\r\nHost: 127.0.0.1:8000\r\nAccept-Encoding: identity\r\n"
            b"Content-Length: %d\r\nContent-Type: application/json\r\n\r\n" % len(body))
    out: dict[str, list[float]] = {"fast path": [], "full path": []}
    for _ in range(rounds):
        for label in out:
            srv = HttpServer("127.0.0.1", 0, lambda req: None, routes, HttpLimits(hold_retried_503=False),
                             access_log=lambda rec: json.dumps(rec), precheck=precheck,
                             refuse_repeat=(lambda peer, route: ("overloaded", "busy")) if label == "fast path" else None)
            a, b = socket.socketpair()
            state, buf, ts = _ConnectionState(), bytearray(), []
            for _ in range(n):
                b.sendall(head + body)
                buf += a.recv(65536)
                t0 = time.thread_time()
                srv._serve_one(a, ("127.0.0.5", 1), buf, state)
                ts.append(time.thread_time() - t0)
                b.recv(65536)
            out[label] += ts[100:]  # the first ones build the templates
            a.close()
            b.close()
            srv._sock.close()
    return out


def refusal(args) -> None:
    """Issue 14 item 7: the HTTP process's CPU per 503 on a kept-alive connection. Each server
    runs one solver process and a queue of one, kept full by two blocking clients (fault
    injection: each job sleeps 3 s); 64 keep-alive clients then post narrow-gap plans and
    wait the 503's Retry-After before the next. CPU per refusal = (the HTTP process's CPU
    with the refusers − without them) / refusals, phases interleaved across the servers."""
    inproc = _refusal_in_process()
    print("the refusal in process (this tree; thread CPU of one kept-alive repeat of a refused head, no transport): "
          + "; ".join(f"{k} median {statistics.median(v) * 1e6:.1f} us, mean {statistics.mean(v) * 1e6:.1f} us"
                      for k, v in inproc.items()), flush=True)
    targets = {"this tree": REPO}
    if args.baseline:
        targets[f"baseline {args.baseline}"] = _baseline_checkout(args.baseline)
    env = {"CMD_PLANNER_FAULT_INJECTION": "1"}
    servers = {label: ServerProcess("--queue", "1", "--no-warm", workers=1, repo=repo, env=env).start()
               for label, repo in targets.items()}
    stop = threading.Event()
    blocker_body = json.dumps({**NARROW_GAP, "options": {"velocity_constraint": "none", "sample_rate": 1}}).encode()

    def blocker(port: int) -> None:
        while not stop.is_set():
            try:
                c = http.client.HTTPConnection("127.0.0.1", port, timeout=30, source_address=("127.0.0.3", 0))
                c.request("POST", "/v1/plan", body=blocker_body,
                          headers={"Content-Type": "application/json", "X-Fault-Inject": "sleep:3000"})
                r = c.getresponse()
                r.read()
                c.close()
                if r.status == 503:
                    stop.wait(0.2)
            except (OSError, http.client.HTTPException):
                stop.wait(0.05)

    blockers = [threading.Thread(target=blocker, args=(srv.port,), daemon=True)  # one running, one queued, one ready
                for srv in servers.values() for _ in range(3)]
    for t in blockers:
        t.start()
    body = json.dumps(NARROW_GAP).encode()
    rows: dict[str, list] = {label: [] for label in servers}
    try:
        time.sleep(2.0)
        for rnd in range(args.repeat):
            order = list(servers) if rnd % 2 == 0 else list(servers)[::-1]
            for label in order:
                pid = servers[label].proc.pid
                c0, t0 = _process_cpu_s(pid), time.monotonic()
                time.sleep(args.duration)
                idle_cpu_s = (_process_cpu_s(pid) - c0) / (time.monotonic() - t0)
                counts, cpu_s, wall = _refusal_phase(servers[label].port, pid, 64, args.duration, body)
                busy_cpu_s = cpu_s / wall
                n = counts.get("503", 0)
                per = (busy_cpu_s - idle_cpu_s) * wall / n * 1e6 if n else float("nan")
                rows[label].append((per, n, dict(counts), idle_cpu_s, busy_cpu_s))
                print(f"  {label}: {per:.0f} us per kept-alive 503 ({n} of them; {dict(counts)}); "
                      f"process CPU {idle_cpu_s * 100:.1f} % idle, {busy_cpu_s * 100:.1f} % refusing", flush=True)
    finally:
        stop.set()
        for srv in servers.values():
            srv.stop()
    print(f"refusal: 64 keep-alive clients honouring Retry-After against a full queue, {args.duration:.0f} s per "
          f"phase, {args.repeat} rounds; {_load()}")
    print("| server | kept-alive 503s | HTTP process CPU per 503, median of rounds, us | per round, us |")
    print("|---|---:|---:|---|")
    for label, rs in rows.items():
        pers = [r[0] for r in rs]
        print(f"| {label} | {sum(r[1] for r in rs)} | {statistics.median(pers):.0f} | "
              f"{' / '.join(f'{p:.0f}' for p in pers)} |")


def run(args) -> None:
    {"attack": attack, "hostile": hostile, "overload": overload, "refusal": refusal}[args.suite](args)
