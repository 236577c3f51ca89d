"""Helpers for the HTTP tests: a real ``cmd-planner serve`` subprocess on an ephemeral
loopback port, and small raw-socket / http.client clients. (No tests in this module.)"""

from __future__ import annotations

import atexit
import contextlib
import http.client
import json
import os
import pathlib
import signal
import socket
import subprocess
import sys
import threading
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
from tests._scenarios import SCENARIOS  # noqa: E402

NARROW_GAP = {
    "waypoints": [
        {"x": 0, "y": 0, "yaw": 0},
        {"x": 0.8, "y": 0, "yaw": 1.5707963267948966},
        {"x": 1.2, "y": 0, "yaw": 1.5707963267948966},
        {"x": 2.0, "y": 0, "yaw": 3.141592653589793},
    ],
    "limits": {"speed": 1.0, "yaw_rate": 6.0, "accel": 1.1, "yaw_accel": 5.4},
}
"""The narrow-gap scenario's request (as in tests/scenarios/narrow_gap.json)."""

SIMPLE = {
    "waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 1, "y": 0, "yaw": 0}],
    "limits": {"speed": 1.0, "yaw_rate": 6.0, "accel": 1.1, "yaw_accel": 5.4},
    "options": {"velocity_constraint": "none", "sample_rate": 20},
}
"""A cheap request (unconstrained QP, one segment) for tests that exercise the machinery."""


def scenario_requests() -> dict[str, dict]:
    out = {}
    for p in sorted(SCENARIOS.glob("*.json")):
        data = json.loads(p.read_text())
        if "request" in data:
            out[p.stem] = data["request"]
    return out


class ServerProcess:
    """``python -m server serve`` on 127.0.0.1 and a free port, logs collected."""

    def __init__(self, *args: str, env: dict | None = None, workers: int = 1, own_group: bool = False,
                 cpus: str | None = None, repo: pathlib.Path | None = None):
        self.args = ["--workers", str(workers), *args]
        self.cpus = cpus  # ``taskset -c`` list for the server and its solver processes
        self.repo = repo or REPO  # another checkout, for A/B benchmarks
        self.own_group = own_group  # its own session and process group, as a shell job has
        # Fault injection is off unless a test asks for it explicitly.
        self.env = {k: v for k, v in os.environ.items() if k != "CMD_PLANNER_FAULT_INJECTION"}
        self.env.update(env or {})
        self.proc: subprocess.Popen | None = None
        self.port: int | None = None
        self.lines: list[str] = []
        self._lock = threading.Lock()
        self._listening = threading.Event()

    def start(self, ready_timeout: float = 240.0) -> ServerProcess:
        cmd = [sys.executable, "-m", "server", "serve", "--host", "127.0.0.1", "--port", "0",
               "--viser-port", "0", *self.args]
        if self.cpus:
            cmd = ["taskset", "-c", self.cpus, *cmd]
        env = dict(self.env)
        if self.repo != REPO:
            env["PYTHONPATH"] = str(self.repo)
        self.proc = subprocess.Popen(cmd, cwd=self.repo, env=env, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE, text=True, bufsize=1,
                                     start_new_session=self.own_group)
        atexit.register(self.kill)  # never leave a server behind if the caller dies
        threading.Thread(target=self._drain, daemon=True).start()
        if not self._listening.wait(60):
            self.kill()
            raise RuntimeError("server did not start:\n" + "\n".join(self.lines[-20:]))
        self.wait_ready(ready_timeout)
        return self

    def _drain(self) -> None:
        assert self.proc is not None and self.proc.stderr is not None
        for line in self.proc.stderr:
            line = line.rstrip("\n")
            with self._lock:
                self.lines.append(line)
            if self.port is None and '"event":"listening"' in line:
                self.port = json.loads(line)["port"]
                self._listening.set()

    def records(self) -> list[dict]:
        out = []
        with self._lock:
            lines = list(self.lines)
        for line in lines:
            with contextlib.suppress(ValueError):
                out.append(json.loads(line))
        return out

    def wait_record(self, predicate, what: str, timeout: float = 5.0) -> dict:
        """The first log record matching ``predicate``, waiting for the log reader to see it."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for r in self.records():
                if predicate(r):
                    return r
            time.sleep(0.05)
        raise AssertionError(f"no log line for {what} within {timeout:g} s")

    def access_record(self, request_id: str, timeout: float = 5.0) -> dict:
        return self.wait_record(
            lambda r: r.get("event") == "access" and r.get("request_id") == request_id,
            f"the access of request id {request_id}",
            timeout,
        )

    def wait_ready(self, timeout: float) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with contextlib.suppress(OSError, http.client.HTTPException):
                status, _, _ = self.request("GET", "/readyz")
                if status == 200:
                    return
            if self.proc.poll() is not None:
                raise RuntimeError("server exited:\n" + "\n".join(self.lines[-30:]))
            time.sleep(0.2)
        raise RuntimeError("server not ready:\n" + "\n".join(self.lines[-30:]))

    def wait_all_workers(self, timeout: float = 120.0) -> None:
        """Until every worker is warm (after a replacement, for example)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            _, _, body = self.request("GET", "/readyz")
            ready = json.loads(body)
            if ready["workers_ready"] == ready["workers"]:
                return
            time.sleep(0.1)
        raise AssertionError("workers did not all come back")

    def connection(self, timeout: float = 60.0) -> http.client.HTTPConnection:
        return http.client.HTTPConnection("127.0.0.1", self.port, timeout=timeout)

    def request(self, method: str, path: str, body: bytes | dict | None = None, headers: dict | None = None,
                timeout: float = 60.0):
        """One request on a fresh connection: (status, headers dict lower-cased, body bytes)."""
        conn = self.connection(timeout)
        try:
            hdrs = dict(headers or {})
            if isinstance(body, dict):
                body = json.dumps(body).encode()
                hdrs.setdefault("Content-Type", "application/json")
            conn.request(method, path, body=body, headers=hdrs)
            resp = conn.getresponse()
            data = resp.read()
            return resp.status, {k.lower(): v for k, v in resp.getheaders()}, data
        finally:
            conn.close()

    def raw(self, data: bytes, timeout: float = 10.0) -> bytes:
        """Send raw bytes, half-close, read until the server closes."""
        with socket.create_connection(("127.0.0.1", self.port), timeout=timeout) as s:
            s.sendall(data)
            return read_all(s, timeout)

    def stop(self, timeout: float = 60.0) -> int:
        if self.proc is None:
            return 0
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        if self.proc is not None and self.own_group:  # and whatever of its group is left
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.proc.pid, signal.SIGKILL)


def read_all(s: socket.socket, timeout: float = 10.0) -> bytes:
    s.settimeout(timeout)
    chunks = []
    while True:
        try:
            d = s.recv(65536)
        except (ConnectionResetError, TimeoutError):
            break
        if not d:
            break
        chunks.append(d)
    return b"".join(chunks)


def parse_response(raw: bytes) -> tuple[int, dict, bytes]:
    """Parse the first HTTP response in ``raw``."""
    head, _, rest = raw.partition(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    status = int(lines[0].split()[1])
    headers = {}
    for ln in lines[1:]:
        k, _, v = ln.partition(":")
        headers[k.strip().lower()] = v.strip()
    n = int(headers.get("content-length", len(rest)))
    return status, headers, rest[:n]


def post_raw(path: str, body: bytes, ctype: str = "application/json", extra: str = "") -> bytes:
    return (
        f"POST {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: {ctype}\r\n"
        f"Content-Length: {len(body)}\r\n{extra}Connection: close\r\n\r\n"
    ).encode() + body


# -- attack and probe clients (the fair-sharing test and tests/bench/bench_http.py) -------------

def _drip(port: int, stop: threading.Event, counts: dict, lock: threading.Lock) -> None:
    """A slow-drip client: a request head at 1 byte/s; reconnects at once when closed."""
    payload = post_raw("/v1/plan", json.dumps(NARROW_GAP).encode())
    while not stop.is_set():
        try:
            s = socket.create_connection(("127.0.0.1", port), timeout=5)
        except OSError:
            time.sleep(0.01)
            continue
        with lock:
            counts["drip_connects"] += 1
        try:
            for b in payload:
                if stop.is_set():
                    break
                s.sendall(bytes([b]))
                if stop.wait(1.0):
                    break
        except OSError:
            pass  # closed by the server: reconnect
        finally:
            s.close()


def _pipeline(port: int, stop: threading.Event, counts: dict, lock: threading.Lock, request: dict) -> None:
    """Pipelines plan requests and never reads; reconnects at once when closed."""
    one = post_raw("/v1/plan", json.dumps(request).encode()).replace(b"Connection: close\r\n", b"")
    while not stop.is_set():
        try:
            s = socket.create_connection(("127.0.0.1", port), timeout=5)
        except OSError:
            time.sleep(0.01)
            continue
        with lock:
            counts["pipeline_connects"] += 1
        s.setblocking(False)
        pending = memoryview(one * 64)
        try:
            while not stop.is_set():  # keep pipelining, never read; a send error means dropped
                try:
                    pending = pending[s.send(pending):] or memoryview(one * 64)
                except BlockingIOError:
                    stop.wait(0.2)  # our send buffer is full: the server stopped reading too
        except OSError:
            pass  # dropped by the server: reconnect
        finally:
            s.close()


def attack(port: float, drips: float, pipeliners: float, duration_s: float, request: str = "narrow_gap") -> dict:
    """Run ``drips`` slow-drip and ``pipeliners`` never-reading clients (pipelining
    ``request``: ``narrow_gap`` or ``simple``) from 127.0.0.1 for ``duration_s``; returns how
    often each reconnected."""
    body = NARROW_GAP if request == "narrow_gap" else SIMPLE
    stop = threading.Event()
    lock = threading.Lock()
    counts = {"drip_connects": 0, "pipeline_connects": 0}
    port = int(port)
    threads = [threading.Thread(target=_drip, args=(port, stop, counts, lock), daemon=True) for _ in range(int(drips))]
    threads += [threading.Thread(target=_pipeline, args=(port, stop, counts, lock, body), daemon=True)
                for _ in range(int(pipeliners))]
    for t in threads:
        t.start()
    stop.wait(duration_s)
    stop.set()
    for t in threads:
        t.join(3)
    return counts


def start_attack(port: int, drips: int, pipeliners: int, duration_s: float, request: str = "narrow_gap",
                 cpus: str | None = None, nice: int = 0) -> subprocess.Popen:
    """:func:`attack` in its own process (its threads must not share the probe's GIL),
    pinned to ``cpus`` (``taskset -c``) when given, ``nice`` steps below the caller (so
    that a probe on the same core stands for a client on another machine)."""
    code = ("import json, sys; sys.path.insert(0, sys.argv[1]); from test_http_common import attack; "
            "a = sys.argv[2:]; print(json.dumps(attack(*map(float, a[:4]), a[4])), flush=True)")
    args = [str(port), str(drips), str(pipeliners), str(duration_s), request]
    pin = ["taskset", "-c", cpus] if cpus else []
    if nice:
        pin = ["nice", "-n", str(nice), *pin]
    return subprocess.Popen([*pin, sys.executable, "-c", code, str(REPO / "tests"), *args], cwd=REPO,
                            stdout=subprocess.PIPE, text=True)


def probe(port: int, body: dict, source: str = "127.0.0.2", timeout: float = 1.0,
          request_id: str | None = None) -> tuple[int | None, float]:
    """One POST /v1/plan on a new connection from ``source``: (status or None, seconds)."""
    t0 = time.perf_counter()
    headers = {"Content-Type": "application/json"}
    if request_id is not None:
        headers["X-Request-Id"] = request_id
    try:
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=timeout, source_address=(source, 0))
        conn.request("POST", "/v1/plan", body=json.dumps(body).encode(), headers=headers)
        resp = conn.getresponse()
        resp.read()
        conn.close()
        return resp.status, time.perf_counter() - t0
    except (OSError, http.client.HTTPException):
        return None, time.perf_counter() - t0


def hostile_bodies() -> dict[str, tuple[bytes, str]]:
    """1 MB bodies that cost 19-25 s of CPU each before issue 14, and the pointer each 400 names."""
    ok2 = b'[{"x":0,"y":0,"yaw":0},{"x":1,"y":0}]'
    return {
        "340k array items": (b'{"waypoints":[' + b",".join([b"1"] * 340_000) + b"]}", "/waypoints"),
        "60k waypoint objects": (b'{"waypoints":[' + b",".join([b'{"x":0,"y":0}'] * 60_000) + b"]}", "/waypoints"),
        "250k durations": (b'{"waypoints":' + ok2 + b',"options":{"durations":[' + b",".join([b"0.5"] * 250_000) + b"]}}",
                           "/options/durations"),
        "90k unknown members": (b"{" + b",".join(b'"k%d":1' % i for i in range(90_000)) + b',"waypoints":' + ok2 + b"}", ""),
        "210k tiny arrays": (b'{"waypoints":' + ok2 + b',"previous":{"warm_start":{"certified_sides":['
                             + b",".join([b"[[0,1],[1,1]]"] * 70_000) + b"]}}}", ""),
    }


def schema_hostile_bodies() -> dict[str, tuple[bytes, str]]:
    """About 1 MB each with every array within its schema bound, so the parser's size checks
    pass them and the schema itself must reject them; and the pointer each 400 names."""
    from tests._requests import largest_warm_start

    wps = [{"x": 0.0, "y": 0.0, "yaw": 0.25}, {"x": 1.5, "y": -0.5}, {"x": 2.0, "y": 1.0, "yaw": -1.0}]
    ws = largest_warm_start()
    ws["allocation"]["lam_g"][-1] = "junk"
    unknown = {f"k{i}": 1 for i in range(1000)}
    members = {"waypoints": [{"x": 0.0, "y": float(i), "yaw": 0.0, **unknown} for i in range(64)]}
    strings = {"waypoints": wps, "previous": {**ws, "allocation": {k: ["x" * 40] * 2048 for k in ("x", "lam_x", "lam_g")}}}
    return {
        "largest warm start, last value a string": (
            json.dumps({"waypoints": wps, "previous": ws}).encode(), "/previous/allocation/lam_g/2047"),
        "64 waypoints of 1000 unknown members": (json.dumps(members).encode(), "/waypoints/0/k0"),
        "6144 strings for numbers": (json.dumps(strings).encode(), "/previous/allocation/x/0"),
        "72 objects of 1024 mixed members": (json.dumps({"waypoints": wps, "z": [_mixed_members()] * 72}).encode(), "/z"),
    }


def _mixed_members() -> dict:
    """1024 members (the most one object may have), strings and numbers alternating: what
    costs the shape check the most per byte."""
    return {f"k{i}": (i if i % 2 else "s:") for i in range(1024)}


def largest_valid_body(padded: bool = False) -> bytes:
    """A valid plan request carrying the largest warm start the schema admits (a hint from
    another plan, so the server ignores it and says so); ``padded``: inside a whole previous
    response whose other members (ignored by the contract) fill the body to about 1 MB."""
    from tests._requests import largest_warm_start

    wps = [{"x": 0.0, "y": 0.0, "yaw": 0.25}, {"x": 1.5, "y": -0.5}, {"x": 2.0, "y": 1.0, "yaw": -1.0}]
    previous: dict = largest_warm_start()
    if padded:
        previous = {"warm_start": previous, "samples": [_mixed_members()] * 64}
    return json.dumps({"waypoints": wps, "previous": previous}).encode()
