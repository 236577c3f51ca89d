"""A small, hardened HTTP/1.1 server on the standard library (socket, selectors, threading).

Why not :mod:`http.server`? Its socket timeout applies per ``recv``, so a client that
drips one byte a second holds a thread forever; it has no connection cap and no body
framing checks. This module keeps the same thread-per-connection model and adds:

- one *total* deadline for the request line, headers and body (slow-drip clients get 408);
- a keep-alive idle limit, and a cap on requests per connection;
- a cap on concurrent connections (extra connections get 503 at once);
- caps on the request line (414), header count and size (431) and body (413);
- ``Content-Length`` required for bodies and digits only (411 missing, 400 malformed),
  ``Transfer-Encoding`` refused (411), obsolete line folding and bad header names refused;
- ``TCP_NODELAY``; the connection is closed whenever a body was not read.

The application is a callable ``handler(request) -> Response``; framing errors are answered
here with an RFC 9457 body built by ``problem_factory``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import email.utils
import http
import re
import selectors
import socket
import threading
import time
import uuid
from collections.abc import Callable

_TOKEN = re.compile(rb"^[!#$%&'*+\-.^_`|~0-9A-Za-z]+$")
_REQUEST_LINE = re.compile(rb"^([A-Z]{1,16}) (\S{1,8192}) HTTP/(\d)\.(\d)$")
_REQUEST_ID = re.compile(r"^[A-Za-z0-9._-]{1,64}$")
_BAD_VALUE = re.compile(rb"[\x00-\x08\x0a-\x1f\x7f]")


@dataclasses.dataclass(frozen=True)
class HttpLimits:
    """Caps and timeouts of the HTTP layer."""

    max_connections: int = 64
    """Concurrent connections; extras are answered 503 and closed."""
    request_timeout_s: float = 10.0
    """Total time from a request's first byte to its last body byte, s (slow-drip guard)."""
    idle_timeout_s: float = 5.0
    """How long an idle keep-alive connection (or a new one) may wait for a first byte, s."""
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
    write_timeout_s: float = 30.0
    """Time allowed to send one response, s."""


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


@dataclasses.dataclass
class Response:
    status: int
    body: bytes = b""
    content_type: str = "application/json"
    headers: dict[str, str] = dataclasses.field(default_factory=dict)
    close: bool = False
    log: dict = dataclasses.field(default_factory=dict)
    """Extra fields for the access log line."""


class HttpError(Exception):
    """A framing error answered by the HTTP layer itself."""

    def __init__(self, status: int, detail: str, *, close: bool = True, headers: dict | None = None,
                 pointer: str | None = None):
        super().__init__(detail)
        self.status = status
        self.detail = detail
        self.close = close
        self.headers = headers or {}
        self.pointer = pointer


class _ClosedError(Exception):
    """The peer closed the connection (or it idled out) between requests."""


class Route:
    """What the server needs to know about a path before reading the body."""

    def __init__(self, methods: tuple[str, ...], needs_json_body: bool = False):
        self.methods = methods
        self.needs_json_body = needs_json_body


ProblemFactory = Callable[[int, str, str, dict], bytes]


class HttpServer:
    """Thread-per-connection HTTP/1.1 server with the caps of :class:`HttpLimits`."""

    def __init__(
        self,
        host: str,
        port: int,
        handler: Callable[[Request], Response],
        routes: dict[str, Route],
        problem_factory: ProblemFactory,
        limits: HttpLimits = HttpLimits(),
        access_log: Callable[[dict], None] | None = None,
        on_connection: Callable[[str], None] | None = None,
    ):
        self.limits = limits
        self.handler = handler
        self.routes = routes
        self.problem = problem_factory
        self.access_log = access_log or (lambda rec: None)
        self.on_connection = on_connection or (lambda event: None)
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.listen(128)
        sock.setblocking(False)
        self._sock = sock
        self.address = sock.getsockname()[:2]
        self._stopping = threading.Event()
        self._lock = threading.Lock()
        self._active = 0
        self._busy = 0
        self._idle_cv = threading.Condition(self._lock)
        self._wake_r, self._wake_w = socket.socketpair()
        self._thread: threading.Thread | None = None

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

    def start(self) -> None:
        self._thread = threading.Thread(target=self._accept_loop, name="http-accept", daemon=True)
        self._thread.start()

    def shutdown(self, drain_timeout_s: float) -> bool:
        """Stop accepting, let in-flight requests finish (up to the bound). True if drained."""
        self._stopping.set()
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")
        if self._thread is not None:
            self._thread.join(5)
        end = time.monotonic() + drain_timeout_s
        with self._lock:
            while self._busy > 0 and time.monotonic() < end:
                self._idle_cv.wait(min(0.1, max(0.0, end - time.monotonic())))
            drained = self._busy == 0
        # Idle keep-alive connections notice the flag within one poll slice.
        end2 = time.monotonic() + 1.0
        with self._lock:
            while self._active > 0 and time.monotonic() < end2:
                self._idle_cv.wait(0.05)
        return drained

    def _accept_loop(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._sock, selectors.EVENT_READ)
        sel.register(self._wake_r, selectors.EVENT_READ)
        try:
            while not self._stopping.is_set():
                for key, _ in sel.select(timeout=1.0):
                    if key.fileobj is self._wake_r:
                        return
                    try:
                        conn, addr = self._sock.accept()
                    except (BlockingIOError, InterruptedError):
                        continue
                    except OSError:
                        continue
                    self._admit(conn, addr)
        finally:
            sel.close()
            with contextlib.suppress(OSError):
                self._sock.close()

    def _admit(self, conn: socket.socket, addr) -> None:
        conn.setblocking(True)
        with contextlib.suppress(OSError):
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with self._lock:
            full = self._active >= self.limits.max_connections
            if not full:
                self._active += 1
        if full:
            self.on_connection("rejected")
            rid = uuid.uuid4().hex
            body = self.problem(503, "overloaded", f"too many concurrent connections (limit {self.limits.max_connections})",
                                {"request_id": rid})
            data = _head(503, "application/problem+json", len(body),
                         {"Retry-After": "1", "Connection": "close", "X-Request-Id": rid}) + body
            try:
                conn.settimeout(0.5)
                conn.sendall(data)
                conn.shutdown(socket.SHUT_WR)
            except OSError:
                pass
            conn.close()
            self.access_log({"event": "access", "request_id": rid, "remote": addr[0], "status": 503,
                             "outcome": "connection_cap"})
            return
        self.on_connection("accepted")
        t = threading.Thread(target=self._serve_connection, args=(conn, addr), daemon=True, name="http-conn")
        t.start()

    # -- one connection ---------------------------------------------------------------------
    def _serve_connection(self, conn: socket.socket, addr) -> None:
        buf = bytearray()
        served = 0
        try:
            while not self._stopping.is_set() and served < self.limits.max_requests_per_connection:
                try:
                    self._wait_first_byte(conn, buf)
                except _ClosedError:
                    return
                with self._lock:
                    self._busy += 1
                try:
                    keep = self._serve_one(conn, addr, buf, served)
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
            with self._lock:
                self._active -= 1
                self._idle_cv.notify_all()

    def _wait_first_byte(self, conn: socket.socket, buf: bytearray) -> None:
        if buf:
            return
        end = time.monotonic() + self.limits.idle_timeout_s
        while True:
            if self._stopping.is_set():
                raise _ClosedError
            remaining = end - time.monotonic()
            if remaining <= 0:
                raise _ClosedError
            conn.settimeout(min(remaining, 0.25))
            try:
                data = conn.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                raise _ClosedError from None
            if not data:
                raise _ClosedError
            buf += data
            return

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

    def _serve_one(self, conn: socket.socket, addr, buf: bytearray, served: int) -> bool:
        t_first = time.perf_counter()
        deadline = time.monotonic() + self.limits.request_timeout_s
        rid = uuid.uuid4().hex
        log: dict = {"event": "access", "request_id": rid, "remote": addr[0]}
        timings: dict[str, float] = {}
        try:
            req, keep = self._read_request(conn, addr, buf, deadline, rid, t_first, timings, log)
        except _ClosedError:
            return False
        except HttpError as err:
            log.update(status=err.status, outcome="framing", detail=err.detail)
            extra = {"request_id": log["request_id"]}
            if err.pointer is not None:
                extra["errors"] = [{"pointer": err.pointer, "message": err.detail}]
            body = self.problem(err.status, _slug(err.status), err.detail, extra)
            headers = {"X-Request-Id": log["request_id"], **err.headers}
            if err.close:
                headers["Connection"] = "close"
            self._send(conn, err.status, "application/problem+json", body, headers,
                       head_only=log.get("method") == "HEAD")
            timings["total"] = (time.perf_counter() - t_first) * 1e3
            log["timings_ms"] = _round(timings)
            self.access_log(log)
            return not err.close
        try:
            resp = self.handler(req)
        except Exception:  # the application must not crash the connection or leak a traceback
            body = self.problem(500, "internal_error", "unexpected server error; it has been logged",
                                {"request_id": req.request_id})
            resp = Response(500, body, "application/problem+json", log={"outcome": "internal_error"})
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
        log["timings_ms"] = _round(req.timings | timings)
        self.access_log(log)
        return keep and ok

    def _read_request(self, conn, addr, buf: bytearray, deadline: float, rid: str, t_first: float,
                      timings: dict, log: dict):
        lim = self.limits
        # Request line.
        self._recv_until(conn, buf, deadline, lambda: b"\r\n" in buf or len(buf) > lim.max_request_line + 2,
                         "the request line did not arrive in time")
        line_end = buf.find(b"\r\n")
        if line_end < 0 or line_end > lim.max_request_line:
            raise HttpError(414, f"request line longer than {lim.max_request_line} bytes")
        line = bytes(buf[:line_end])
        m = _REQUEST_LINE.match(line)
        if not m:
            if len(line) > 0 and b" HTTP/" not in line and _TOKEN.match(line.split(b" ")[0] or b"-"):
                raise HttpError(400, "malformed request line (expected 'METHOD target HTTP/1.1')")
            raise HttpError(400, "malformed request line")
        method = m.group(1).decode()
        target = m.group(2).decode("latin-1")
        version = (int(m.group(3)), int(m.group(4)))
        log.update(method=method, path=target[:200])
        if version[0] != 1:
            raise HttpError(505, "only HTTP/1.0 and HTTP/1.1 are supported")
        # Headers.
        head_cap = line_end + 2 + lim.max_header_bytes
        self._recv_until(conn, buf, deadline, lambda: buf.find(b"\r\n\r\n", 0, head_cap + 4) >= 0 or len(buf) > head_cap + 4,
                         "the request headers did not arrive in time")
        head_end = buf.find(b"\r\n\r\n", 0, head_cap + 4)
        if head_end < 0:
            raise HttpError(431, f"request headers larger than {lim.max_header_bytes} bytes")
        if head_end == line_end:
            raw_headers: list[bytes] = []
        else:
            raw_headers = bytes(buf[line_end + 2 : head_end]).split(b"\r\n")
        del buf[: head_end + 4]
        if len(raw_headers) > lim.max_headers:
            raise HttpError(431, f"more than {lim.max_headers} header fields")
        headers: dict[str, str] = {}
        counts: dict[str, int] = {}
        for raw in raw_headers:
            if raw[:1] in (b" ", b"\t"):
                raise HttpError(400, "obsolete header line folding is not accepted")
            name, sep, value = raw.partition(b":")
            if not sep or not _TOKEN.match(name):
                raise HttpError(400, "malformed header field")
            value = value.strip(b" \t")
            if _BAD_VALUE.search(value):
                raise HttpError(400, f"control character in header {name.decode()!r}")
            key = name.decode("ascii").lower()
            val = value.decode("latin-1")
            counts[key] = counts.get(key, 0) + 1
            headers[key] = f"{headers[key]}, {val}" if key in headers else val
        client_rid = headers.get("x-request-id")
        if client_rid is not None and _REQUEST_ID.match(client_rid):
            rid = client_rid
        log["request_id"] = rid
        if version == (1, 1) and "host" not in headers:
            raise HttpError(400, "HTTP/1.1 requests need a Host header")
        conn_tokens = {t.strip().lower() for t in headers.get("connection", "").split(",")}
        keep = ("close" not in conn_tokens) if version == (1, 1) else ("keep-alive" in conn_tokens)
        # Framing.
        if "transfer-encoding" in headers:
            raise HttpError(411, "Transfer-Encoding is not accepted; send the body with a Content-Length")
        length = 0
        if "content-length" in headers:
            cl = headers["content-length"]
            if counts["content-length"] > 1 or not cl.isascii() or not cl.isdigit() or len(cl) > 12:
                raise HttpError(400, "Content-Length must be a single decimal number")
            length = int(cl)
        path, _, query = target.partition("?")
        route = self.routes.get(path)
        if route is not None and method not in route.methods:
            allow = ", ".join(route.methods)
            err = HttpError(405, f"{method} is not allowed on {path}; allowed: {allow}",
                            close=length > lim.max_body_bytes, headers={"Allow": allow})
            self._discard(conn, buf, length, deadline, err)
            raise err
        if route is None:
            err = HttpError(404, f"no resource at {path[:200]}", close=length > lim.max_body_bytes)
            self._discard(conn, buf, length, deadline, err)
            raise err
        if route.needs_json_body:
            if "content-length" not in headers:
                raise HttpError(411, "a Content-Length header is required")
            if length > lim.max_body_bytes:
                raise HttpError(413, f"body of {length} bytes exceeds the {lim.max_body_bytes}-byte limit")
            ctype = headers.get("content-type", "").split(";")[0].strip().lower()
            if ctype != "application/json":
                raise HttpError(415, f"Content-Type must be application/json, got {ctype or 'none'!r}")
        elif length > lim.max_body_bytes:
            raise HttpError(413, f"body of {length} bytes exceeds the {lim.max_body_bytes}-byte limit")
        if length and headers.get("expect", "").lower() == "100-continue" and len(buf) < length:
            try:
                conn.sendall(b"HTTP/1.1 100 Continue\r\n\r\n")
            except OSError:
                raise _ClosedError from None
        self._recv_until(conn, buf, deadline, lambda: len(buf) >= length, "the request body did not arrive in time")
        body = bytes(buf[:length])
        del buf[:length]
        timings["read"] = (time.perf_counter() - t_first) * 1e3
        req = Request(method, target, path, query, version, headers, body, addr, rid, timings, t_first)
        return req, keep

    def _discard(self, conn, buf: bytearray, length: int, deadline: float, err: HttpError) -> None:
        if err.close or length == 0:
            return
        try:
            self._recv_until(conn, buf, deadline, lambda: len(buf) >= length, "the request body did not arrive in time")
            del buf[:length]
        except HttpError:
            err.close = True

    def _send(self, conn, status: int, ctype: str, body: bytes, headers: dict, head_only: bool) -> bool:
        data = _head(status, ctype, len(body), headers)
        if not head_only:
            data += body
        try:
            conn.settimeout(self.limits.write_timeout_s)
            conn.sendall(data)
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
