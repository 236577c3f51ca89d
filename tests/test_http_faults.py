"""Solver isolation and lifecycle against a real server with test-only fault injection
(``CMD_PLANNER_FAULT_INJECTION=1`` at start; the header is ignored otherwise, see
test_http_hostile.py): hang → 504 then 200, crash → 500 then 200, queue full → 503 with
Retry-After, bounded load, SIGTERM during a solve."""

from __future__ import annotations

import concurrent.futures as cf
import json
import os
import pathlib
import signal
import socket
import statistics
import subprocess
import sys
import time

import pytest
from test_http_common import NARROW_GAP, SIMPLE, ServerProcess, parse_response, post_raw, read_all

import planner_core

pytestmark = pytest.mark.skipif(not hasattr(planner_core, "plan"), reason="planner_core.plan not available yet")

FAULTS = {"CMD_PLANNER_FAULT_INJECTION": "1"}


@pytest.fixture(scope="module")
def server():
    srv = ServerProcess("--queue", "2", env=FAULTS, workers=2).start()
    yield srv
    assert srv.stop() == 0


def _plan(server, fault: str | None = None, timeout_ms: float | None = None, request=SIMPLE):
    req = json.loads(json.dumps(request))
    if timeout_ms is not None:
        req.setdefault("options", {})["timeout_ms"] = timeout_ms
    headers = {"X-Fault-Inject": fault} if fault else {}
    st, h, body = server.request("POST", "/v1/plan", req, headers=headers, timeout=120)
    return st, h, json.loads(body)


def _worker_pids(server) -> set[int]:
    return {r["pid"] for r in server.records() if r.get("event") == "worker_ready"}


def test_hang_gives_504_and_the_worker_is_replaced(server):
    before = _worker_pids(server)
    t0 = time.monotonic()
    st, h, doc = _plan(server, "hang", timeout_ms=800)
    elapsed = time.monotonic() - t0
    assert st == 504 and h["content-type"] == "application/problem+json", doc
    assert doc["type"] == "urn:cmd-planner:deadline" and "800" in doc["detail"]
    assert 0.8 <= elapsed < 3.0
    st, _, doc = _plan(server)
    assert st == 200, doc
    end = time.monotonic() + 60
    while len(_worker_pids(server) - before) < 1 and time.monotonic() < end:
        time.sleep(0.1)
    assert len(_worker_pids(server) - before) == 1  # exactly one new worker process
    restarts = [r for r in server.records() if r.get("event") == "worker_replaced"]
    assert any(r["reason"] == "deadline" for r in restarts)


def test_crash_gives_500_solver_crashed_then_200(server):
    st, _, doc = _plan(server, "crash")
    assert st == 500 and doc["type"] == "urn:cmd-planner:solver_crashed", doc
    assert "Traceback" not in json.dumps(doc)
    for _ in range(3):
        st, _, doc = _plan(server)
        assert st == 200, doc


def test_unexpected_exception_is_500_without_traceback(server):
    st, _, doc = _plan(server, "raise")
    assert st == 500 and doc["type"] == "urn:cmd-planner:internal_error"
    body = json.dumps(doc)
    assert "Traceback" not in body and "injected bug" not in body and "RuntimeError" not in body
    # logged server-side (the worker's stderr reaches the log reader a moment after the reply)
    server.wait_record(lambda r: r.get("event") == "worker_exception", "the worker's exception")
    assert _plan(server)[0] == 200


def test_queue_full_gives_503_with_retry_after(server):
    # 2 workers busy + 2 queued = 4 accepted; the rest are refused at once.
    server.wait_all_workers()
    n = 7
    with cf.ThreadPoolExecutor(n) as ex:
        futs = [ex.submit(_plan, server, "sleep:1500") for _ in range(n)]
        results = [f.result() for f in futs]
    statuses = sorted(st for st, _, _ in results)
    assert statuses.count(200) == 4, statuses
    assert statuses.count(503) == n - 4, statuses
    for st, h, doc in results:
        if st == 503:
            assert h["retry-after"] == "1" and doc["type"] == "urn:cmd-planner:overloaded"
    assert _plan(server)[0] == 200


def test_full_queue_refuses_before_parsing(server):
    """With every process busy and the queue full, a plan is refused from its head: a body
    that is not even JSON gets 503 overloaded with Retry-After, not a 400 from a parse."""
    server.wait_all_workers()
    with cf.ThreadPoolExecutor(4) as ex:
        busy = [ex.submit(_plan, server, "sleep:3000") for _ in range(4)]  # 2 solving + 2 queued
        end = time.monotonic() + 10
        while time.monotonic() < end:  # until the metrics show both processes busy and the queue full
            text = server.request("GET", "/metrics")[2].decode()
            if "cmd_planner_queue_depth 2\n" in text and "cmd_planner_workers_busy 2\n" in text:
                break
            time.sleep(0.05)
        st, h, raw = server.request("POST", "/v1/plan", b"{this is not json", headers={"Content-Type": "application/json"})
        assert st == 503 and h["retry-after"] == "1", raw[:200]
        assert json.loads(raw)["type"] == "urn:cmd-planner:overloaded"
        assert sorted(f.result()[0] for f in busy) == [200] * 4


def test_metrics_after_faults(server):
    _, _, body = server.request("GET", "/metrics")
    text = body.decode()
    assert 'cmd_planner_worker_restarts_total{reason="deadline"}' in text
    assert 'cmd_planner_worker_restarts_total{reason="crash"}' in text
    assert 'cmd_planner_solver_outcomes_total{outcome="overloaded"}' in text
    assert 'cmd_planner_solver_outcomes_total{outcome="ok"}' in text


def test_bounded_load_only_200_or_503(server):
    """6 concurrent clients, 2 workers, queue 2: nothing but 200 and 503 + Retry-After."""
    server.wait_all_workers()
    clients, per_client = 6, 4
    latencies: list[float] = []
    statuses: list[int] = []

    def client(_):
        out = []
        for _ in range(per_client):
            t0 = time.perf_counter()
            st, h, _doc = _plan(server, request=NARROW_GAP)
            out.append((st, time.perf_counter() - t0, h.get("retry-after")))
        return out

    t0 = time.monotonic()
    with cf.ThreadPoolExecutor(clients) as ex:
        for res in ex.map(client, range(clients)):
            for st, dt, retry in res:
                statuses.append(st)
                if st == 200:
                    latencies.append(dt)
                else:
                    assert st == 503 and retry == "1"
    wall = time.monotonic() - t0
    assert wall < 120
    assert statuses.count(200) >= clients  # each client got served at least once on average
    latencies.sort()
    p50 = statistics.median(latencies)
    p99 = latencies[min(len(latencies) - 1, int(0.99 * len(latencies)))]
    print(f"\nload: {len(statuses)} requests, {statuses.count(200)} ok, {statuses.count(503)} 503; "
          f"p50 {p50 * 1e3:.0f} ms, p99 {p99 * 1e3:.0f} ms, wall {wall:.1f} s")


@pytest.mark.parametrize(
    "target, sig",
    [("server", signal.SIGTERM), ("group", signal.SIGTERM), ("group", signal.SIGINT)],
    ids=["SIGTERM to the server (container PID 1)", "SIGTERM to the process group (kill -- -PGID)",
         "SIGINT to the process group (Ctrl-C in a terminal)"],
)
def test_stop_signal_during_solve_completes_and_exits_0(target, sig):
    """The workers ignore stop signals (the server stops them once it has drained), so a
    signal to the whole process group, as a terminal's Ctrl-C or ``kill -- -PGID`` sends,
    drains like one to the server alone."""
    srv = ServerProcess("--drain-timeout", "10", env=FAULTS, workers=1, own_group=target == "group").start()
    try:
        body = json.dumps(SIMPLE).encode()
        s = socket.create_connection(("127.0.0.1", srv.port), timeout=30)
        s.sendall(post_raw("/v1/plan", body, extra="X-Fault-Inject: sleep:1500\r\n"))
        time.sleep(0.4)  # the solve is in flight
        if target == "group":
            os.killpg(srv.proc.pid, sig)
        else:
            srv.proc.send_signal(sig)
        time.sleep(0.3)
        # New connections are refused while draining.
        with pytest.raises(OSError):
            c = socket.create_connection(("127.0.0.1", srv.port), timeout=2)
            c.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
            if not read_all(c, 2):
                raise ConnectionResetError("closed without an answer")
        raw = read_all(s, 30)
        s.close()
        status, _, payload = parse_response(raw)
        assert status == 200, raw[:300]
        assert json.loads(payload)["status"] == "ok"
        assert srv.proc.wait(30) == 0
        events = [r.get("event") for r in srv.records()]
        assert "draining" in events and "stopped" in events
        stopped = next(r for r in srv.records() if r.get("event") == "stopped")
        assert stopped["drained"] is True
    finally:
        srv.kill()


def test_an_exit_without_stop_does_not_hang(tmp_path):
    """The workers ignore SIGTERM; multiprocessing's exit hook SIGTERMs daemon children and
    joins them without a timeout. A process that exits without ``WorkerPool.stop()`` (an
    exception during start-up, an embedding that forgets) must still exit, its worker too."""
    script = tmp_path / "exit_without_stop.py"
    script.write_text(
        "import sys, time\n"
        f"sys.path.insert(0, {str(pathlib.Path(__file__).resolve().parents[1])!r})\n"
        "from server.api._pool import WorkerPool\n"
        "if __name__ == '__main__':\n"
        "    pool = WorkerPool(1, 1, warm=False, log=lambda r: None)\n"
        "    pool.start()\n"
        "    t0 = time.time()\n"
        "    while pool.ready_count < 1 and time.time() - t0 < 60:\n"
        "        time.sleep(0.1)\n"
        "    print(pool._slots[0].proc.pid, flush=True)\n"
    )
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=60)
    took = time.monotonic() - t0
    assert proc.returncode == 0, proc.stderr[-2000:]
    pid = int(proc.stdout.split()[-1])
    print(f"\nexited in {took:.1f} s without stop(); worker {pid}")
    with pytest.raises(ProcessLookupError):  # the worker is gone too
        for _ in range(50):
            os.kill(pid, 0)
            time.sleep(0.1)


def test_an_answer_frame_arrives_whole_or_not_at_all():
    """The solver process's answer frame (one ``sendmsg``, read with ``MSG_WAITALL``) over a
    real socketpair: a 3 MB body (about a hundred of the socket's 32 KiB pieces) arrives
    byte for byte with its header; a pipe closed mid-frame is an EOFError (the pool's
    ``solver_crashed``), never a short body."""
    import threading

    from server.api._solver_process import recv_answer, send_answer

    a, b = socket.socketpair()
    body = os.urandom(3 << 20)
    info = {"outcome": "ok", "solve_ms": 1.5}
    t = threading.Thread(target=send_answer, args=(b, 7, 200, "application/json", info, body))
    t.start()
    assert recv_answer(a) == (7, 200, "application/json", info, body)
    t.join()
    b.sendall((1000).to_bytes(4, "big") + (100).to_bytes(4, "big") + b"ab")  # 2 of its 100-byte header, closed
    b.close()
    with pytest.raises(EOFError):
        recv_answer(a)
    a.close()
