"""The hostile-client findings of issue 14 (F1-F11, authentication), each reproduced
against a real server on loopback: fair sharing under slow-drip and never-reading
clients, bounded checking of 1 MB hostile bodies, dead idle solver processes, the
reference solver, deadlines that cover the samples, drain, standard gaps, the write-stall
limit and bearer tokens. The minutes-long versions of the attacks are benchmarks
(tests/bench/bench_http.py, figures in docs/service.md)."""

from __future__ import annotations

import http.client
import json
import os
import random
import signal
import socket
import time

import pytest
from test_http_common import (
    SIMPLE,
    ServerProcess,
    hostile_bodies,
    parse_response,
    post_raw,
    probe,
    read_all,
    start_attack,
)

FAULTS = {"CMD_PLANNER_FAULT_INJECTION": "1"}
PER_CLIENT = 8
TOKEN = "s3cret-token_for.tests"


@pytest.fixture(scope="module")
def server():
    srv = ServerProcess("--header-timeout", "1", "--write-stall", "1", "--idle-timeout", "3",
                        "--max-connections-per-client", str(PER_CLIENT), env=FAULTS, workers=2).start()
    yield srv
    assert srv.stop() == 0
    assert "Traceback" not in "\n".join(srv.lines)


@pytest.fixture(scope="module")
def authed():
    srv = ServerProcess("--allow-reference-solver", env={"CMD_PLANNER_API_TOKEN": TOKEN}, workers=1).start()
    yield srv
    assert srv.stop() == 0


def _with_options(base: dict, **options) -> dict:
    req = json.loads(json.dumps(base))
    req.setdefault("options", {}).update(options)
    return req


def _problem(raw_or_body: bytes, status: int, headers: dict | None = None) -> dict:
    doc = json.loads(raw_or_body)
    assert doc["status"] == status and doc["type"].startswith("urn:cmd-planner:")
    if headers is not None:
        assert headers["content-type"] == "application/problem+json"
        assert doc["request_id"] == headers["x-request-id"]
    return doc


# -- F10: standard gaps ---------------------------------------------------------------------

def test_two_host_headers_400(server):
    raw = server.raw(b"GET /healthz HTTP/1.1\r\nHost: a\r\nHost: b\r\nConnection: close\r\n\r\n")
    st, h, body = parse_response(raw)
    assert st == 400 and "Host" in _problem(body, 400, h)["detail"]


def test_absolute_form_target_accepted(server):
    raw = server.raw(f"GET http://127.0.0.1:{server.port}/healthz?x=1 HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                     "Connection: close\r\n\r\n".encode())
    st, _, body = parse_response(raw)
    assert st == 200 and json.loads(body)["status"] == "alive"


@pytest.mark.parametrize("head", [b"GET /healthz HTTP/1.1\nHost: x\n\n", b"GET /healthz HTTP/1.1\r\nHost: x\n\n"],
                         ids=["bare LF everywhere", "bare LF in the headers"])
def test_bare_lf_is_answered_at_once(server, head):
    """Not held until the header deadline (1 s here): 400 as soon as the LF arrives."""
    with socket.create_connection(("127.0.0.1", server.port), timeout=5) as s:
        t0 = time.monotonic()
        s.sendall(head)  # the connection stays open on our side
        raw = read_all(s, 5)
        took = time.monotonic() - t0
    st, h, body = parse_response(raw)
    assert st == 400 and "LF" in _problem(body, 400, h)["detail"]
    assert took < 0.8, f"held for {took:.2f} s"


# -- F5: the reference solver ------------------------------------------------------------------

def test_reference_solver_refused_without_the_flag(server):
    st, h, body = server.request("POST", "/v1/plan", _with_options(SIMPLE, solver="cvxpy"))
    doc = _problem(body, 400, h)
    assert [e["pointer"] for e in doc["errors"]] == ["/options/solver"]
    assert "--allow-reference-solver" in doc["errors"][0]["message"]
    st, _, _ = server.request("POST", "/v1/plan", _with_options(SIMPLE, solver="clarabel"))
    assert st == 200


def test_reference_solver_served_with_the_flag(authed):
    st, _, body = authed.request("POST", "/v1/plan", _with_options(SIMPLE, solver="cvxpy"),
                                 headers={"Authorization": f"Bearer {TOKEN}"})
    assert st == 200, body[:300]


# -- item 8: bearer token ------------------------------------------------------------------------

@pytest.mark.parametrize("auth", [None, "Bearer wrong", f"Basic {TOKEN}", f"Bearer {TOKEN}x", "Bearer"])
def test_token_required(authed, auth):
    headers = {"Authorization": auth} if auth else {}
    for method, path, body in (("POST", "/v1/plan", SIMPLE), ("GET", "/metrics", None), ("GET", "/v1/robot", None),
                               ("GET", "/openapi.json", None)):
        st, h, raw = authed.request(method, path, body, headers=headers)
        assert st == 401, (path, raw[:200])
        assert h["www-authenticate"].startswith("Bearer")
        assert _problem(raw, 401, h)["type"] == "urn:cmd-planner:unauthorized"


def test_probes_stay_open_and_the_token_works(authed):
    assert authed.request("GET", "/healthz")[0] == 200
    assert authed.request("GET", "/readyz")[0] == 200
    st, _, body = authed.request("POST", "/v1/plan", SIMPLE, headers={"Authorization": f"Bearer {TOKEN}"})
    assert st == 200 and json.loads(body)["duration"] > 0


def test_unauthenticated_body_is_not_parsed(authed):
    """401 from the head alone: a malformed body never reaches the JSON parser."""
    st, h, raw = authed.request("POST", "/v1/plan", b"{not json", headers={"Content-Type": "application/json"})
    assert st == 401 and _problem(raw, 401, h)


# -- F6: the deadline covers sampling -----------------------------------------------------------

def test_late_samples_give_504_not_a_late_200(server):
    t0 = time.monotonic()
    st, h, body = server.request("POST", "/v1/plan", _with_options(SIMPLE, timeout_ms=250),
                                 headers={"X-Fault-Inject": "slow_samples:400"})
    took = time.monotonic() - t0
    assert st == 504
    doc = _problem(body, 504, h)
    assert doc["type"] == "urn:cmd-planner:deadline"
    assert took < 0.25 + 0.4 + 1.0


def test_no_200_after_its_deadline(server):
    """Seeded deadlines around the real plan-and-sample time: every 200 finished (first
    byte in to response ready) within its timeout_ms plus 10 ms."""
    rng = random.Random(14)
    statuses = []
    warm = _with_options(SIMPLE, sample_rate=1000)
    for _ in range(2):  # this mode's first plan in each process is slow
        assert server.request("POST", "/v1/plan", warm)[0] == 200
    for _ in range(16):
        server.wait_all_workers()  # a process killed at its deadline is being replaced
        timeout_ms = rng.uniform(5.0, 150.0)
        rid = f"deadline-{rng.getrandbits(32):08x}"
        st, _, _ = server.request("POST", "/v1/plan", _with_options(SIMPLE, timeout_ms=timeout_ms, sample_rate=1000),
                                  headers={"X-Request-Id": rid})
        statuses.append(st)
        assert st in (200, 504)
        t = server.access_record(rid)["timings_ms"]
        if st == 200:
            assert t["total"] - t["write"] <= timeout_ms + 10.0, (timeout_ms, t)
    print(f"\nstatuses {statuses}")


# -- F4: a dead idle solver process ---------------------------------------------------------------

def _live_pids(srv) -> dict[int, int]:
    pids: dict[int, int] = {}
    for r in srv.records():
        if r.get("event") == "worker_ready":
            pids[r["slot"]] = r["pid"]
    return pids


@pytest.mark.parametrize("kill", ["one", "both"])
def test_dead_idle_process_never_fails_a_request(server, kill):
    server.wait_all_workers()
    pids = _live_pids(server)
    victims = [pids[0]] if kill == "one" else list(pids.values())
    for pid in victims:
        os.kill(pid, signal.SIGKILL)
    time.sleep(0.05)  # dead, and (most likely) not yet noticed by the health check
    for _ in range(3):
        st, _, body = server.request("POST", "/v1/plan", SIMPLE, timeout=60)
        assert st == 200, body[:300]
    server.wait_record(lambda r: r.get("event") == "worker_replaced" and r.get("pid") == victims[0],
                       "the replacement of the killed process", 30)
    assert not [r for r in server.records() if r.get("outcome") == "solver_crashed"]


# -- F2: bounded checking ------------------------------------------------------------------------

@pytest.mark.parametrize("case", sorted(hostile_bodies()))
def test_hostile_megabyte_bodies_are_cheap(server, case):
    """Each was 19-25 s of CPU before; now 400 naming the field, and parse + validate in the
    server well inside a quarter second (the benchmark records the figures)."""
    body, pointer = hostile_bodies()[case]
    assert len(body) <= 1 << 20
    rid = "hostile-" + case.replace(" ", "-")
    st, h, raw = server.request("POST", "/v1/plan", body, headers={"Content-Type": "application/json", "X-Request-Id": rid})
    assert st == 400
    doc = _problem(raw, 400, h)
    assert doc["errors"][0]["pointer"] == pointer, doc["errors"][:2]
    t = server.access_record(rid)["timings_ms"]
    assert t.get("parse", 0.0) + t.get("validate", 0.0) < 250.0, t
    assert t["total"] - t["read"] < 250.0, t


# -- F1: fair sharing -----------------------------------------------------------------------------

def test_per_client_connection_cap(server):
    held = [socket.create_connection(("127.0.0.1", server.port), timeout=5) for _ in range(PER_CLIENT)]
    try:
        for s in held:
            s.sendall(b"GET /healthz HTTP/1.1\r\n")  # a partial head holds each slot
        time.sleep(0.2)
        with socket.create_connection(("127.0.0.1", server.port), timeout=5) as extra:
            raw = read_all(extra, 5)
        st, h, body = parse_response(raw)
        assert st == 503 and h["retry-after"] == "1"
        assert "per client" in _problem(body, 503, h)["detail"]
        assert probe(server.port, SIMPLE, timeout=10)[0] == 200  # another address is served
    finally:
        for s in held:
            s.close()


def test_slow_drip_and_never_reading_clients_do_not_lock_others_out(server):
    """40 reconnecting slow-drip clients and 12 never-reading pipeliners from 127.0.0.1;
    a client on 127.0.0.2 gets its plan within 1 s on at least 95 % of tries."""
    attacker = start_attack(server.port, drips=40, pipeliners=12, duration_s=14, request="simple")
    try:
        time.sleep(2.0)  # let the attack take every slot it can
        results = []
        for _ in range(20):
            results.append(probe(server.port, SIMPLE, timeout=1.0))
            time.sleep(0.3)
    finally:
        out, _ = attacker.communicate(timeout=30)
    good = sum(1 for st, dt in results if st == 200 and dt < 1.0)
    print(f"\nattack {out.strip()}; {good}/20 within 1 s; "
          f"slowest {max(dt for _, dt in results) * 1e3:.0f} ms")
    assert json.loads(out)["drip_connects"] > 40  # the attack did reconnect
    assert good >= 19, results


def test_a_newcomer_waits_only_for_the_running_job():
    """One solver process; 127.0.0.1 has a job running and five queued (each sleeps
    0.6 s in the process); a plan from 127.0.0.2 is served next, not after another of
    127.0.0.1's (round-robin gave it the place after one more; least attained service
    gives it the first free process). Checked by order, not by time."""
    import concurrent.futures as cf

    srv = ServerProcess(env=FAULTS, workers=1).start()
    body = json.dumps(SIMPLE).encode()
    done: list[str] = []

    def post(source: str, tag: str, fault: str | None) -> int:
        extra = {"X-Fault-Inject": fault} if fault else {}
        conn = http.client.HTTPConnection("127.0.0.1", srv.port, timeout=60, source_address=(source, 0))
        conn.request("POST", "/v1/plan", body=body, headers={"Content-Type": "application/json", **extra})
        resp = conn.getresponse()
        resp.read()
        conn.close()
        done.append(tag)
        return resp.status

    try:
        with cf.ThreadPoolExecutor(7) as ex:
            futs = [ex.submit(post, "127.0.0.1", f"a{i}", "sleep:600") for i in range(6)]
            time.sleep(0.35)  # a0 runs, a1..a5 wait
            futs.append(ex.submit(post, "127.0.0.2", "b", None))
            statuses = [f.result() for f in futs]
    finally:
        assert srv.stop() == 0
    assert statuses == [200] * 7, statuses
    assert done.index("b") <= 1, done  # only the job that was running when it came


def test_a_retry_that_ignores_retry_after_waits_it_out():
    """F11: one solver process busy and the one queue place taken; a client that retries at
    once on the same connection gets its second 503 only after the first one's Retry-After
    (1 s; the access log says how long it was held). A new connection's first 503 is not held."""
    import concurrent.futures as cf

    srv = ServerProcess("--queue", "1", env=FAULTS, workers=1).start()
    body = json.dumps(SIMPLE).encode()
    try:
        with cf.ThreadPoolExecutor(2) as ex:
            busy = _fill_one_worker_and_queue(srv, ex, body)
            conn = http.client.HTTPConnection("127.0.0.1", srv.port, timeout=30)
            seen = []
            for i in range(3):
                conn.request("POST", "/v1/plan", body=body,
                             headers={"Content-Type": "application/json", "X-Request-Id": f"retry-{i}"})
                resp = conn.getresponse()
                resp.read()
                seen.append((resp.status, resp.getheader("Retry-After"), time.monotonic()))
            conn.close()
            assert [f.result()[0] for f in busy] == [200, 200]
        assert [(st, ra) for st, ra, _ in seen] == [(503, "1")] * 3, seen
        assert seen[1][2] - seen[0][2] >= 0.9 and seen[2][2] - seen[1][2] >= 0.9, seen
        held = [srv.access_record(f"retry-{i}")["timings_ms"].get("held") for i in range(3)]
        assert held[0] is None and held[1] > 800 and held[2] > 800, held
    finally:
        assert srv.stop() == 0


def test_a_repeated_refused_head_is_refused_without_a_parse():
    """Issue 14 item 7: on a kept-alive connection, a request that repeats byte for byte the
    head of one refused with 503 is refused again from a pre-built answer (no parse, no log
    line of its own): the same status, headers and body as the full path gives (date and
    request id aside), each one counted in the metrics, the Retry-After hold kept; a repeat
    that the queue could take now is planned (200)."""
    import concurrent.futures as cf
    import re

    srv = ServerProcess("--queue", "1", "--idle-timeout", "30", env=FAULTS, workers=1).start()
    body = json.dumps(SIMPLE).encode()
    head = (b"POST /v1/plan HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            b"Content-Length: %d\r\n\r\n" % len(body))

    def answer(sock: socket.socket) -> tuple[bytes, bytes]:
        data = b""
        while b"\r\n\r\n" not in data:
            more = sock.recv(65536)
            assert more, data  # closed
            data += more
        h, _, rest = data.partition(b"\r\n\r\n")
        n = int(re.search(rb"Content-Length: (\d+)", h).group(1))
        while len(rest) < n:
            more = sock.recv(65536)
            assert more, rest
            rest += more
        return h, rest

    def norm(h: bytes, b: bytes, rid: bytes) -> tuple[bytes, bytes]:
        h = re.sub(rb"Date: [^\r]*", b"Date: -", h).replace(rid, b"RID")
        h = re.sub(rb"Content-Length: \d+", b"Content-Length: -", h)
        return h, b.replace(rid, b"RID")

    try:
        with cf.ThreadPoolExecutor(2) as ex:
            busy = _fill_one_worker_and_queue(srv, ex, body)
            before = srv.request("GET", "/metrics")[2].decode()
            sock = socket.create_connection(("127.0.0.1", srv.port), timeout=30)
            seen = []
            for _ in range(3):
                sock.sendall(head)  # in two writes, as http.client sends them
                time.sleep(0.05)
                sock.sendall(body)
                h, b = answer(sock)
                seen.append((h, b, time.monotonic()))
            rids = [re.search(rb"X-Request-Id: (\w+)", h).group(1) for h, _, _ in seen]
            assert len(set(rids)) == 3, rids  # a fresh id each, in the header and the body
            first = norm(seen[0][0], seen[0][1], rids[0])
            for (h, b, _), rid in zip(seen, rids, strict=True):
                assert h.startswith(b"HTTP/1.1 503 ") and b"Retry-After: 1\r\n" in h and b"Connection: keep-alive" in h
                assert json.loads(b)["request_id"] == rid.decode() and int(
                    re.search(rb"Content-Length: (\d+)", h).group(1)) == len(b)
                assert norm(h, b, rid) == first  # the repeat path answers as the full path did
            assert seen[1][2] - seen[0][2] >= 0.9 and seen[2][2] - seen[1][2] >= 0.9  # held as before
            after = srv.request("GET", "/metrics")[2].decode()
            assert [f.result()[0] for f in busy] == [200, 200]
            sock.sendall(head + body)  # the queue has room now: the same head is planned
            h, b = answer(sock)
            assert h.startswith(b"HTTP/1.1 200 ") and json.loads(b)["status"] == "ok"
            sock.close()

        def count(text: str, line: str) -> int:
            m = re.search(re.escape(line) + r" (\d+)", text)
            return int(m.group(1)) if m else 0

        line = 'cmd_planner_http_requests_total{route="/v1/plan",method="POST",status="503"}'
        assert count(after, line) - count(before, line) == 3
        line = 'cmd_planner_solver_outcomes_total{outcome="overloaded"}'
        assert count(after, line) - count(before, line) == 3
        time.sleep(0.3)
        recs = [r for r in srv.records() if r.get("event") == "access" and r.get("status") == 503]
        assert sum(1 for r in recs if r.get("repeated_head")) >= 1  # summarised: one line a second
        assert all(r.get("rejected_since_last", 0) >= 1 for r in recs if r.get("repeated_head"))
        full = {r["request_id"] for r in recs if not r.get("repeated_head")}  # a line each: the full path
        assert rids[0].decode() in full and not full & {r.decode() for r in rids[1:]}
    finally:
        assert srv.stop() == 0


def test_the_last_request_a_connection_may_carry_says_close(server):
    """After 1000 requests a keep-alive connection is closed, and the 1000th response says
    so (``Connection: close``) instead of the client finding out from a reset."""
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=30)
    headers = []
    for _ in range(1000):
        conn.request("GET", "/healthz")
        resp = conn.getresponse()
        resp.read()
        headers.append(resp.getheader("Connection"))
    conn.close()
    assert headers[:-1] == ["keep-alive"] * 999 and headers[-1] == "close"


def test_never_reading_client_is_dropped_within_seconds(server):
    """Pipelined GETs of a 31 kB document, never read: the server's sends stall and the
    connection is dropped once no byte moves for --write-stall (1 s here)."""
    with socket.create_connection(("127.0.0.1", server.port), timeout=5) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        one = b"GET /openapi.json HTTP/1.1\r\nHost: x\r\nX-Request-Id: stall-test\r\n\r\n"
        s.sendall(one * 400)
        t0 = time.monotonic()
        rec = server.wait_record(lambda r: r.get("request_id") == "stall-test" and r.get("write_failed"),
                                 "a response dropped for a write stall", 15)
        took = time.monotonic() - t0
    assert rec["status"] == 200 and took < 1.0 + 4.0, took


# -- F9: drain ---------------------------------------------------------------------------------

def test_drain_closes_idle_connections_unread_and_finishes_in_flight():
    srv = ServerProcess("--drain-timeout", "10", env=FAULTS, workers=1).start()
    try:
        idle = socket.create_connection(("127.0.0.1", srv.port), timeout=10)
        idle.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        assert parse_response(idle.recv(65536))[0] == 200  # now idle, kept alive
        busy = socket.create_connection(("127.0.0.1", srv.port), timeout=30)
        busy.sendall(post_raw("/v1/plan", json.dumps(SIMPLE).encode(), extra="X-Fault-Inject: sleep:1500\r\n"))
        time.sleep(0.3)
        srv.proc.send_signal(signal.SIGTERM)
        t0 = time.monotonic()
        idle.settimeout(3)
        assert idle.recv(65536) == b""  # closed by the server, nothing read from it
        closed_after = time.monotonic() - t0
        idle.close()
        st, _, body = parse_response(read_all(busy, 30))
        busy.close()
        assert st == 200, body[:200]
        assert srv.proc.wait(30) == 0
        assert closed_after < 0.5, closed_after
    finally:
        srv.kill()


def _fill_one_worker_and_queue(srv, ex, body: bytes) -> list:
    """Two slow plans (``sleep:4000`` faults) on a one-worker, one-slot server: one runs, one
    is queued, so the next request is refused from its head. Returns their futures."""
    busy = [ex.submit(srv.request, "POST", "/v1/plan", body,
                      {"Content-Type": "application/json", "X-Fault-Inject": "sleep:4000"}) for _ in range(2)]
    end = time.monotonic() + 10
    while time.monotonic() < end:  # until one job runs and one is queued
        text = srv.request("GET", "/metrics")[2].decode()
        if "cmd_planner_queue_depth 1\n" in text and "cmd_planner_workers_busy 1\n" in text:
            break
        time.sleep(0.05)
    return busy
