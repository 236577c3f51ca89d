"""A small, hardened HTTP/1.1 server on the standard library (socket, select, threading).

Why not :mod:`http.server`? Its socket timeout applies per ``recv``, so a client that
drips one byte a second holds a thread forever; it has no connection cap and no body
framing checks. This module keeps the same thread-per-connection model and adds:

- fair sharing: a cap on concurrent connections per client (peer address) under the
  global cap; extras get a pre-built 503 at accept, without a thread or a parse;
- a short header deadline (line and headers), a minimum body data rate and one total
  deadline per request (slow-drip clients get 408 and their thread back);
- a write-stall limit: a client that stops reading is dropped once a send makes no
  progress for ``write_stall_s``;
- a keep-alive idle limit, and a cap on requests per connection;
- caps on the request line (414), header count and size (431) and body (413);
- ``Content-Length`` required for bodies and digits only (411 missing, 400 malformed),
  ``Transfer-Encoding`` refused (411), bare LF, obsolete folding, two ``Host`` fields and
  bad header names refused (400) as soon as they arrive; absolute-form targets accepted;
- a ``precheck`` hook that can answer (401, 503) from the head alone, before a body is read;
- drain: idle connections are closed at once, unread; a request that arrives after the
  drain began gets 503 ``draining``; requests in flight finish.

The application is a callable ``handler(request) -> Response``; errors are answered here
with the RFC 9457 bodies of :mod:`._problem`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import email.utils
import http
import itertools
import os
import re
import select
import socket
import threading
import time
from collections.abc import Callable

from ._http_parse import HttpError, check_line_endings, content_length, parse_head
from ._problem import PROBLEM_JSON, problem_bytes

_REQUEST_ID = re.compile(r"^[A-Za-z0-9._-]{1,64}$")
_DISCARD_MAX = 65536
"""A refused request's body up to this size is read and dropped to keep the connection."""


@dataclasses.dataclass(frozen=True)
class HttpLimits:
    """Caps and timeouts of the HTTP layer."""

    max_connections: int = 256
    """Concurrent connections in all; extras are answered 503 and closed."""
    max_connections_per_client: int = 16
    """Concurrent connections from one peer address; extras are answered 503 and closed."""
    header_timeout_s: float = 3.0
    """Time for a request line and headers from the request's first byte (and for a new
    connection's first byte), s."""
    min_body_rate_bytes_s: float = 8192.0
    """Slowest accepted body upload after a ``header_timeout_s`` grace, bytes/s."""
    request_timeout_s: float = 10.0
    """Total time from a request's first byte to its last body byte, s."""
    idle_timeout_s: float = 5.0
    """How long an idle keep-alive connection may wait for its next request, s."""
    max_request_line: int = 8192
    """Longest request line, bytes (414 beyond)."""
    max_header_bytes: int = 16384
    """Total size of the header block, bytes (431 beyond)."""
    max_headers: int = 64
    """Most header fields (431 beyond)."""
    max_body_bytes: int = 1 << 20
    """Largest accepted body, bytes (413 beyond)."""
    max_requests_per_connection: int = 1000
    """Requests served on one keep-alive connection before it is closed."""
    write_stall_s: float = 2.0
    """A response send that makes no progress for this long drops the connection, s."""
    write_timeout_s: float = 30.0
    """Total time allowed to send one response, s."""


@dataclasses.dataclass
class Request:
    """A parsed request, handed to the application."""

    method: str
    target: str
    path: str
    query: str
    version: tuple[int, int]
    headers: dict[str, str]
    """Lower-cased names; repeated fields joined with ``, ``."""
    body: bytes
    client: tuple[str, int]
    request_id: str
    timings: dict[str, float]
    """Per-stage times, ms (``read`` is filled by the server)."""
    t_start: float
    """``time.perf_counter()`` at the request's first byte."""
    t_start_monotonic: float = 0.0
    """``time.monotonic()`` at the request's first byte (deadlines count from it)."""


@dataclasses.dataclass
class Response:
    status: int
    body: bytes = b""
    content_type: str = "application/json"
    headers: dict[str, str] = dataclasses.field(default_factory=dict)
    close: bool = False
    log: dict = dataclasses.field(default_factory=dict)
    """Extra fields for the access log line."""


class _ClosedError(Exception):
    """The peer closed the connection (or it idled out) between requests."""


@dataclasses.dataclass(frozen=True)
class Route:
    """What the server needs to know about a path before reading the body."""

    methods: tuple[str, ...]
    """Allowed methods (405 with ``Allow`` otherwise)."""
    needs_json_body: bool = False
    """POST with a JSON body: ``Content-Length`` and ``Content-Type`` are required."""
    handler: str = ""
    """Name of the application's method that answers it."""


class HttpServer:
    """Thread-per-connection HTTP/1.1 server with the caps of :class:`HttpLimits`."""

    def __init__(
        self,
        host: str,
        port: int,
        handler: Callable[[Request], Response],
        routes: dict[str, Route],
        limits: HttpLimits = HttpLimits(),
        access_log: Callable[[dict], None] | None = None,
        on_connection: Callable[[str], None] | None = None,
        precheck: Callable[[Request, Route], Response | None] | None = None,
    ):
        self.limits = limits
        self.handler = handler
        self.routes = routes
        self.precheck = precheck or (lambda req, route: None)
        self.access_log = access_log or (lambda rec: None)
        self.on_connection = on_connection or (lambda event: None)
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.listen(512)
        sock.setblocking(False)
        self._sock = sock
        self.address = sock.getsockname()[:2]
        self._stopping = threading.Event()
        self.drain_started = float("inf")
        """``time.monotonic()`` when the drain began (inf before)."""
        self._lock = threading.Lock()
        self._active = 0
        self._per_client: dict[str, int] = {}
        self._busy = 0
        self._idle_cv = threading.Condition(self._lock)
        self._wake_r, self._wake_w = os.pipe()
        self._thread: threading.Thread | None = None
        self._rid_prefix = os.urandom(8).hex()  # + a 16-digit counter: 32 hex digits, as a uuid4 hex
        self._rid_counter = itertools.count()
        self._reject_log: dict[str, list] = {}

    # -- lifecycle ------------------------------------------------------------------------
    @property
    def port(self) -> int:
        return self.address[1]

    @property
    def active_connections(self) -> int:
        return self._active

    @property
    def draining(self) -> bool:
        return self._stopping.is_set()

    def new_request_id(self) -> str:
        return f"{self._rid_prefix}{next(self._rid_counter):016x}"

    def start(self) -> None:
        self._thread = threading.Thread(target=self._accept_loop, name="http-accept", daemon=True)
        self._thread.start()

    def shutdown(self, drain_timeout_s: float) -> bool:
        """Stop accepting, close idle connections, let in-flight requests finish (up to the
        bound). True if drained."""
        self.drain_started = time.monotonic()
        self._stopping.set()
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")  # never read: every waiter sees it readable
        if self._thread is not None:
            self._thread.join(5)
        end = time.monotonic() + drain_timeout_s
        with self._lock:
            while self._busy > 0 and time.monotonic() < end:
                self._idle_cv.wait(min(0.1, max(0.0, end - time.monotonic())))
            drained = self._busy == 0
        end2 = time.monotonic() + 1.0
        with self._lock:
            while self._active > 0 and time.monotonic() < end2:
                self._idle_cv.wait(0.05)
        return drained

    def _accept_loop(self) -> None:
        try:
            while not self._stopping.is_set():
                ready, _, _ = select.select([self._sock, self._wake_r], [], [], 1.0)
                if self._wake_r in ready:
                    return
                for _ in range(64):  # accept a burst before selecting again
                    try:
                        conn, addr = self._sock.accept()
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        break
                    self._admit(conn, addr)
        finally:
            with contextlib.suppress(OSError):
                self._sock.close()

    def _admit(self, conn: socket.socket, addr) -> None:
        peer = addr[0]
        lim = self.limits
        with self._lock:
            if self._active >= lim.max_connections:
                why = f"too many concurrent connections (limit {lim.max_connections})"
                reason = "connection_cap"
            elif self._per_client.get(peer, 0) >= lim.max_connections_per_client:
                why = f"too many concurrent connections from {peer} (limit {lim.max_connections_per_client} per client)"
                reason = "client_connection_cap"
            else:
                why = reason = ""
                self._active += 1
                self._per_client[peer] = self._per_client.get(peer, 0) + 1
        if why:
            self._reject(conn, peer, why, reason)
            return
        self.on_connection("accepted")
        try:
            t = threading.Thread(target=self._serve_connection, args=(conn, addr), daemon=True, name="http-conn")
            t.start()
        except RuntimeError:  # no thread to be had: give the slot back
            self._release(peer)
            self._reject(conn, peer, "the server cannot take another connection now", "threads")

    def _reject(self, conn: socket.socket, peer: str, why: str, reason: str) -> None:
        """503 at accept: a few microseconds (no thread, no read, no parse)."""
        self.on_connection("rejected")
        rid = self.new_request_id()
        body = problem_bytes(503, "overloaded", why, request_id=rid)
        data = _head(503, PROBLEM_JSON, len(body), {"Retry-After": "1", "Connection": "close", "X-Request-Id": rid}) + body
        try:
            conn.setblocking(False)
            conn.send(data)  # fits the empty send buffer; never waits
            conn.shutdown(socket.SHUT_WR)
        except OSError:
            pass
        conn.close()
        # One log line per reason and second, with a count: a flood must not become a log flood.
        now = time.monotonic()
        entry = self._reject_log.setdefault(reason, [0.0, 0])
        entry[1] += 1
        if now - entry[0] >= 1.0:
            self.access_log({"event": "access", "request_id": rid, "remote": peer, "status": 503,
                             "outcome": reason, "rejected_since_last": entry[1]})
            entry[0], entry[1] = now, 0

    def _release(self, peer: str) -> None:
        with self._lock:
            self._active -= 1
            n = self._per_client.get(peer, 1) - 1
            if n > 0:
                self._per_client[peer] = n
            else:
                self._per_client.pop(peer, None)
            self._idle_cv.notify_all()

    # -- one connection ---------------------------------------------------------------------
    def _serve_connection(self, conn: socket.socket, addr) -> None:
        buf = bytearray()
        served = 0
        try:
            with contextlib.suppress(OSError):
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            while served < self.limits.max_requests_per_connection:
                wait = self.limits.header_timeout_s if served == 0 else self.limits.idle_timeout_s
                try:
                    self._wait_first_byte(conn, buf, wait)
                except _ClosedError:
                    return
                with self._lock:
                    self._busy += 1
                try:
                    keep = self._serve_one(conn, addr, buf)
                finally:
                    with self._lock:
                        self._busy -= 1
                        self._idle_cv.notify_all()
                served += 1
                if not keep:
                    return
        except Exception:  # never let a connection thread die noisily
            return
        finally:
            with contextlib.suppress(OSError):
                conn.close()
            self._release(addr[0])

    def _wait_first_byte(self, conn: socket.socket, buf: bytearray, timeout_s: float) -> None:
        """Until the next request's first byte. On drain: an idle connection with nothing
        waiting is closed unread; bytes already waiting are read (the request gets 503)."""
        if buf:
            return
        ready, _, _ = select.select([conn, self._wake_r], [], [], timeout_s)
        if conn not in ready:
            if self._wake_r not in ready:
                raise _ClosedError  # idle limit
            ready, _, _ = select.select([conn], [], [], 0)
            if not ready:
                raise _ClosedError  # draining: close before reading anything
        try:
            conn.settimeout(0)
            data = conn.recv(65536)
        except (BlockingIOError, InterruptedError):
            raise _ClosedError from None
        except OSError:
            raise _ClosedError from None
        if not data:
            raise _ClosedError
        buf += data

    def _recv_until(self, conn: socket.socket, buf: bytearray, deadline: float, cond: Callable[[], bool],
                    on_timeout: str) -> None:
        while not cond():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise HttpError(408, on_timeout)
            conn.settimeout(remaining)
            try:
                data = conn.recv(65536)
            except TimeoutError:
                raise HttpError(408, on_timeout) from None
            except OSError:
                raise _ClosedError from None
            if not data:
                raise _ClosedError
            buf += data

    def _serve_one(self, conn: socket.socket, addr, buf: bytearray) -> bool:
        t_first = time.perf_counter()
        t_mono = time.monotonic()
        rid = self.new_request_id()
        log: dict = {"event": "access", "request_id": rid, "remote": addr[0]}
        timings: dict[str, float] = {}
        try:
            req, keep, resp = self._read_request(conn, addr, buf, t_mono, rid, t_first, timings, log)
        except _ClosedError:
            return False
        except HttpError as err:
            log.update(status=err.status, outcome="framing", detail=err.detail)
            extra = {"request_id": log["request_id"]}
            errors = [{"pointer": err.pointer, "message": err.detail}] if err.pointer is not None else []
            body = problem_bytes(err.status, _slug(err.status), err.detail, errors, **extra)
            headers = {"X-Request-Id": log["request_id"], **err.headers}
            if err.close:
                headers["Connection"] = "close"
            self._send(conn, err.status, PROBLEM_JSON, body, headers, head_only=log.get("method") == "HEAD")
            timings["total"] = (time.perf_counter() - t_first) * 1e3
            log["timings_ms"] = _round(timings)
            self.access_log(log)
            return not err.close
        if resp is None:
            try:
                resp = self.handler(req)
            except Exception:  # the application must not crash the connection or leak a traceback
                body = problem_bytes(500, "internal_error", "unexpected server error; it has been logged",
                                     request_id=req.request_id)
                resp = Response(500, body, PROBLEM_JSON, log={"outcome": "internal_error"})
        keep = keep and not resp.close and not self._stopping.is_set()
        headers = {"X-Request-Id": req.request_id, **resp.headers}
        headers["Connection"] = "keep-alive" if keep else "close"
        if keep and req.version == (1, 0):
            headers["Keep-Alive"] = f"timeout={int(self.limits.idle_timeout_s)}"
        t_w = time.perf_counter()
        ok = self._send(conn, resp.status, resp.content_type, resp.body, headers, head_only=req.method == "HEAD")
        timings["write"] = (time.perf_counter() - t_w) * 1e3
        timings["total"] = (time.perf_counter() - t_first) * 1e3
        log.update(method=req.method, path=req.path, status=resp.status, bytes_in=len(req.body),
                   bytes_out=len(resp.body), **resp.log)
        if not ok:
            log["write_failed"] = True
        log["timings_ms"] = _round(req.timings | timings)
        self.access_log(log)
        return keep and ok

    def _read_request(self, conn, addr, buf: bytearray, t_mono: float, rid: str, t_first: float,
                      timings: dict, log: dict):
        """(request, keep_alive, early_response): the response is set when the precheck or
        the drain answered from the head alone."""
        lim = self.limits
        deadline = t_mono + lim.request_timeout_s
        head_deadline = min(deadline, t_mono + lim.header_timeout_s)

        def line_done() -> bool:
            nl = buf.find(b"\n")
            if nl >= 0:
                check_line_endings(buf, nl + 1)
                return True
            return len(buf) > lim.max_request_line + 2

        self._recv_until(conn, buf, head_deadline, line_done, "the request line did not arrive in time")
        line_end = buf.find(b"\r\n")
        if line_end < 0 or line_end > lim.max_request_line:
            raise HttpError(414, f"request line longer than {lim.max_request_line} bytes")
        log["path"] = bytes(buf[:min(line_end, 200)]).decode("latin-1").partition(" ")[2][:200]
        head_cap = line_end + 2 + lim.max_header_bytes

        def head_done() -> bool:
            end = buf.find(b"\r\n\r\n", 0, head_cap + 4)
            check_line_endings(buf, end + 4 if end >= 0 else min(len(buf), head_cap + 4))
            return end >= 0 or len(buf) > head_cap + 4

        self._recv_until(conn, buf, head_deadline, head_done, "the request headers did not arrive in time")
        head_end = buf.find(b"\r\n\r\n", 0, head_cap + 4)
        if head_end < 0:
            raise HttpError(431, f"request headers larger than {lim.max_header_bytes} bytes")
        line = bytes(buf[:line_end])
        raw_headers = [] if head_end == line_end else bytes(buf[line_end + 2 : head_end]).split(b"\r\n")
        del buf[: head_end + 4]
        head = parse_head(line, raw_headers, lim.max_headers)
        log.update(method=head.method, path=head.path[:200])
        client_rid = head.headers.get("x-request-id")
        if client_rid is not None and _REQUEST_ID.match(client_rid):
            rid = client_rid
        log["request_id"] = rid
        conn_tokens = {t.strip().lower() for t in head.headers.get("connection", "").split(",")}
        keep = ("close" not in conn_tokens) if head.version == (1, 1) else ("keep-alive" in conn_tokens)
        length = content_length(head)
        body_len = length or 0
        body_deadline = min(deadline, time.monotonic() + lim.header_timeout_s + body_len / lim.min_body_rate_bytes_s)
        route = self.routes.get(head.path)
        if route is not None and head.method not in route.methods:
            allow = ", ".join(route.methods)
            err = HttpError(405, f"{head.method} is not allowed on {head.path}; allowed: {allow}",
                            close=body_len > lim.max_body_bytes, headers={"Allow": allow})
            self._discard(conn, buf, body_len, body_deadline, err)
            raise err
        if route is None:
            err = HttpError(404, f"no resource at {head.path[:200]}", close=body_len > lim.max_body_bytes)
            self._discard(conn, buf, body_len, body_deadline, err)
            raise err
        if route.needs_json_body:
            if length is None:
                raise HttpError(411, "a Content-Length header is required")
            if length > lim.max_body_bytes:
                raise HttpError(413, f"body of {length} bytes exceeds the {lim.max_body_bytes}-byte limit")
            ctype = head.headers.get("content-type", "").split(";")[0].strip().lower()
            if ctype != "application/json":
                raise HttpError(415, f"Content-Type must be application/json, got {ctype or 'none'!r}")
        elif body_len > lim.max_body_bytes:
            raise HttpError(413, f"body of {length} bytes exceeds the {lim.max_body_bytes}-byte limit")
        req = Request(head.method, head.target, head.path, head.query, head.version, head.headers, b"",
                      addr, rid, timings, t_first, t_mono)
        early = None
        if t_mono >= self.drain_started:
            body = problem_bytes(503, "draining", "the server is shutting down; retry on a new connection",
                                 request_id=rid)
            early = Response(503, body, PROBLEM_JSON, headers={"Retry-After": "1"}, close=True,
                             log={"outcome": "draining"})
        else:
            early = self.precheck(req, route)
        if early is not None:
            if body_len and (body_len > _DISCARD_MAX or not self._drop_body(conn, buf, body_len, body_deadline)):
                early.close = True
            timings["read"] = (time.perf_counter() - t_first) * 1e3
            return req, keep, early
        if body_len and head.headers.get("expect", "").lower() == "100-continue" and len(buf) < body_len:
            try:
                conn.sendall(b"HTTP/1.1 100 Continue\r\n\r\n")
            except OSError:
                raise _ClosedError from None
        self._recv_until(conn, buf, body_deadline, lambda: len(buf) >= body_len,
                         "the request body did not arrive in time (or slower than "
                         f"{lim.min_body_rate_bytes_s:g} bytes/s)")
        req.body = bytes(buf[:body_len])
        del buf[:body_len]
        timings["read"] = (time.perf_counter() - t_first) * 1e3
        return req, keep, None

    def _drop_body(self, conn, buf: bytearray, length: int, deadline: float) -> bool:
        try:
            self._recv_until(conn, buf, deadline, lambda: len(buf) >= length, "")
        except (HttpError, _ClosedError):
            return False
        del buf[:length]
        return True

    def _discard(self, conn, buf: bytearray, length: int, deadline: float, err: HttpError) -> None:
        if err.close or length == 0:
            return
        if not self._drop_body(conn, buf, length, deadline):
            err.close = True

    def _send(self, conn, status: int, ctype: str, body: bytes, headers: dict, head_only: bool) -> bool:
        """Send a response; False (drop the connection) on a stall or the total limit."""
        data = _head(status, ctype, len(body), headers)
        if not head_only:
            data += body
        view = memoryview(data)
        end = time.monotonic() + self.limits.write_timeout_s
        try:
            conn.settimeout(self.limits.write_stall_s)  # per send: no progress for this long
            off = 0
            while off < len(view):
                if time.monotonic() > end:
                    return False
                off += conn.send(view[off:])
            return True
        except OSError:
            return False


def _head(status: int, ctype: str, length: int, headers: dict) -> bytes:
    try:
        reason = http.HTTPStatus(status).phrase
    except ValueError:
        reason = "Unknown"
    lines = [
        f"HTTP/1.1 {status} {reason}",
        f"Date: {email.utils.formatdate(usegmt=True)}",
        "Server: cmd-planner",
        f"Content-Type: {ctype}",
        f"Content-Length: {length}",
        "X-Content-Type-Options: nosniff",
    ]
    lines += [f"{k}: {v}" for k, v in headers.items()]
    return ("\r\n".join(lines) + "\r\n\r\n").encode("latin-1")


_SLUGS = {
    400: "invalid_request",
    404: "not_found",
    405: "method_not_allowed",
    408: "request_timeout",
    411: "length_required",
    413: "payload_too_large",
    414: "uri_too_long",
    415: "unsupported_media_type",
    431: "headers_too_large",
    503: "overloaded",
    505: "http_version_not_supported",
}


def _slug(status: int) -> str:
    return _SLUGS.get(status, "error")


def _round(t: dict) -> dict:
    return {k: round(v, 3) for k, v in t.items()}
