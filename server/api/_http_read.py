"""Reading one request from a connection (for :class:`._http.HttpServer`): waiting for
its first byte (and the drain), the head under its deadline, the precheck, the body under
its minimum rate."""

from __future__ import annotations

import dataclasses
import re
import select
import socket
import time
from collections.abc import Callable

from ._http_parse import HttpError, check_line_endings, content_length, parse_head
from ._http_types import Request, Response, Route, _ClosedError, route_key
from ._problem import PROBLEM_JSON, problem_bytes

_REQUEST_ID = re.compile(r"^[A-Za-z0-9._-]{1,64}$")
_DISCARD_MAX = 65536
"""A refused request's body up to this size is read and dropped to keep the connection."""


@dataclasses.dataclass(frozen=True)
class RepeatableHead:
    """A JSON route's request head as it arrived, and what parsing it gave: a request on the
    same connection that repeats it byte for byte needs no parse to be refused."""

    raw: bytes
    """Request line and header fields, the final blank line included, as received."""
    body_len: int
    """``Content-Length``, bytes."""
    route: Route
    """The route the path matched."""
    method: str
    """Request method."""
    path: str
    """Path of the target (for the log and metrics)."""
    keep: bool
    """Whether the client asked to keep the connection open."""
    client_rid: str | None
    """The client's own ``X-Request-Id`` (None: a fresh one per response)."""


class RequestReader:
    """The reading half of the server; expects ``limits``, ``routes``, ``precheck``,
    ``drain_started`` and ``_wake_r`` (a pipe that becomes readable at drain)."""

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

    def _read_request(self, conn, addr, buf: bytearray, t_mono: float, rid: str, t_first: float,
                      timings: dict, log: dict, seen: list | None = None):
        """(request, keep_alive, early_response): the response is set when the precheck or
        the drain answered from the head alone. ``seen`` receives a :class:`RepeatableHead`
        for a JSON route's head (what a repeat of it may be refused by, unparsed)."""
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
        raw_head = bytes(buf[: head_end + 4])
        line = raw_head[:line_end]
        raw_headers = [] if head_end == line_end else raw_head[line_end + 2 : head_end].split(b"\r\n")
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
        key = route_key(self.routes, head.path)
        route = self.routes[key] if key is not None else None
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
        if seen is not None and route.needs_json_body and head.version == (1, 1):
            seen.append(RepeatableHead(raw_head, body_len, route, head.method, head.path[:200], keep,
                                       rid if client_rid == rid else None))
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

