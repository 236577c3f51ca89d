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
- a keep-alive idle limit, and a cap on requests per connection (the last response says
  ``Connection: close``);
- a retry that ignores ``Retry-After`` on the same connection gets its next 503 only once
  the previous one's ``Retry-After`` has passed (a sleep, not CPU);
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
import email.utils
import http
import itertools
import os
import select
import socket
import threading
import time
from collections.abc import Callable

from ._http_parse import HttpError
from ._http_read import RequestReader
from ._http_types import HttpLimits, Request, Response, Route, _ClosedError
from ._problem import PROBLEM_JSON, problem_bytes

__all__ = ["HttpLimits", "HttpServer", "Request", "Response", "Route"]



class HttpServer(RequestReader):
    """Thread-per-connection HTTP/1.1 server with the caps of :class:`HttpLimits`."""

    def __init__(
        self,
        host: str,
        port: int,
        handler: Callable[[Request], Response],
        routes: dict[str, Route],
        limits: HttpLimits | None = None,
        access_log: Callable[[dict], None] | None = None,
        on_connection: Callable[[str], None] | None = None,
        precheck: Callable[[Request, Route], Response | None] | None = None,
        refuse_repeat: Callable[[str, Route], tuple[str, str] | None] | None = None,
        count_request: Callable[[str, str, int, float], None] | None = None,
    ):
        self.limits = limits or HttpLimits()
        self.handler = handler
        self.routes = routes
        self.precheck = precheck or (lambda req, route: None)
        self.refuse_repeat = refuse_repeat
        """(peer, route) → (problem kind, detail) of a 503 the precheck would give now, or None:
        asked for a request that repeats a refused head on its connection (no parse)."""
        self.count_request = count_request or (lambda path, method, status, seconds: None)
        """(path, method, status, s): a request answered without its own access-log line."""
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
        self._reject_log_lock = threading.Lock()
        self._reject_templates: dict[str, tuple[bytes, bytes, bytes, bytes]] = {}
        self._repeat_templates: dict[tuple[str, str, bool], tuple[bytes, ...]] = {}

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
        """503 at accept: a few microseconds (no thread, no read, no parse; the response is
        a pre-built template with the date and a fresh request id put in)."""
        self.on_connection("rejected")
        rid = self.new_request_id()
        tpl = self._reject_templates.get(why)
        if tpl is None:
            if len(self._reject_templates) > 64:  # the reasons name limits, so few distinct texts
                self._reject_templates.clear()
            body = problem_bytes(503, "overloaded", why, request_id=_RID_MARK).split(_RID_MARK.encode())
            head = _head(503, PROBLEM_JSON, len(rid) + sum(map(len, body)),
                         {"Retry-After": "1", "Connection": "close", "X-Request-Id": _RID_MARK})
            pre, _, post = head.partition(b"Date: ")
            post = post.partition(b"\r\n")[2].split(_RID_MARK.encode())
            tpl = self._reject_templates[why] = (pre + b"Date: ", b"\r\n" + post[0], post[1] + body[0], body[1])
        data = b"".join((tpl[0], _date(), tpl[1], rid.encode(), tpl[2], rid.encode(), tpl[3]))
        try:
            conn.setblocking(False)
            conn.send(data)  # fits the empty send buffer; never waits
            conn.shutdown(socket.SHUT_WR)
        except OSError:
            pass
        conn.close()
        self._log_refusal({"event": "access", "request_id": rid, "remote": peer, "status": 503, "outcome": reason},
                          reason)

    def _log_refusal(self, rec: dict, key: str) -> None:
        """One log line per kind of refusal and second, with a count: a flood must not become a
        log flood (the metrics count every one)."""
        now = time.monotonic()
        with self._reject_log_lock:  # connection threads refuse repeats concurrently
            entry = self._reject_log.setdefault(key, [0.0, 0])
            entry[1] += 1
            if now - entry[0] < 1.0:
                return
            count, entry[0], entry[1] = entry[1], now, 0
        self.access_log({**rec, "rejected_since_last": count})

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
        state = _ConnectionState()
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
                state.last = served + 1 >= self.limits.max_requests_per_connection
                try:
                    keep = self._serve_one(conn, addr, buf, state)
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

    def _serve_one(self, conn: socket.socket, addr, buf: bytearray, state: _ConnectionState | None = None) -> bool:
        state = state or _ConnectionState()
        t_first = time.perf_counter()
        t_mono = time.monotonic()
        repeat = state.refused_head
        state.refused_head = None
        if repeat is not None and self.refuse_repeat is not None:
            kept = self._refuse_repeat(conn, addr, buf, state, repeat, t_first, t_mono)
            if kept is not None:
                return kept
        rid = self.new_request_id()
        log: dict = {"event": "access", "request_id": rid, "remote": addr[0]}
        timings: dict[str, float] = {}
        seen: list = []
        try:
            req, keep, resp = self._read_request(conn, addr, buf, t_mono, rid, t_first, timings, log, seen)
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
        if resp is not None and resp.status == 503 and seen and t_mono < self.drain_started and not resp.close:
            state.refused_head = seen[0]  # refused from its head: a repeat of it needs no parse
        if resp is None:
            try:
                resp = self.handler(req)
            except Exception:  # the application must not crash the connection or leak a traceback
                body = problem_bytes(500, "internal_error", "unexpected server error; it has been logged",
                                     request_id=req.request_id)
                resp = Response(500, body, PROBLEM_JSON, log={"outcome": "internal_error"})
        retry_s = _retry_after_s(resp.headers) if resp.status == 503 else None
        if retry_s is not None and state.refused_at is not None and self.limits.hold_retried_503:
            hold = state.refused_at + retry_s - time.monotonic()
            if hold > 0:  # the client did not wait its Retry-After: it waits here, asleep
                self._stopping.wait(min(hold, retry_s))
                timings["held"] = hold * 1e3
        state.refused_at = time.monotonic() if retry_s is not None else None
        keep = keep and not resp.close and not state.last and not self._stopping.is_set()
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

    def _refuse_repeat(self, conn, addr, buf: bytearray, state: _ConnectionState, repeat,
                       t_first: float, t_mono: float) -> bool | None:
        """A kept-alive request that repeats, byte for byte, the head of the previous one on
        this connection, which was refused from its head (503): refused again while
        ``refuse_repeat`` says so, from a pre-built response, without a parse or a log line
        of its own (issue 14 item 7). What has arrived must be the start of that head; the
        rest of it and the body are read here (clients send the head and the body in two
        writes), within the header deadline from the first byte. Otherwise (other bytes,
        the deadline, the drain), or when it would not be refused now, None: the request
        is served the normal way, its deadlines still counted from ``t_mono``."""
        raw = repeat.raw
        n = len(raw) + repeat.body_len

        def same_start() -> bool:
            return raw.startswith(buf) if len(buf) < len(raw) else buf.startswith(raw)

        if not same_start() or t_mono >= self.drain_started:
            return None
        if len(buf) < n:
            deadline = t_mono + min(self.limits.header_timeout_s, self.limits.request_timeout_s)
            try:
                self._recv_until(conn, buf, deadline, lambda: len(buf) >= n or not same_start(), "")
            except HttpError:  # late: the normal path answers its 408 (the same deadline)
                return None
            except _ClosedError:
                return False
            if not buf.startswith(raw):
                return None
        refused = self.refuse_repeat(addr[0], repeat.route)
        if refused is None:
            return None
        del buf[:n]
        lim = self.limits
        if state.refused_at is not None and lim.hold_retried_503:
            hold = state.refused_at + 1.0 - time.monotonic()  # the template's Retry-After: 1
            if hold > 0:
                self._stopping.wait(hold)
        state.refused_at = time.monotonic()
        keep = repeat.keep and not state.last and not self._stopping.is_set()
        rid = repeat.client_rid or self.new_request_id()
        ok = self._send_data(conn, self._repeat_bytes(refused[0], refused[1], rid, keep))
        self.count_request(repeat.path, repeat.method, 503, time.perf_counter() - t_first)
        self._log_refusal({"event": "access", "request_id": rid, "remote": addr[0], "method": repeat.method,
                           "path": repeat.path, "status": 503, "outcome": refused[0], "repeated_head": True},
                          f"repeat:{refused[0]}")
        if keep and ok:
            state.refused_head = repeat
        return keep and ok

    def _repeat_bytes(self, kind: str, detail: str, rid: str, keep: bool) -> bytes:
        """The 503 for :meth:`_refuse_repeat`, as :meth:`_serve_one` would send it, from a
        template with the date, the length and the request id put in."""
        key = (kind, detail, keep)
        tpl = self._repeat_templates.get(key)
        if tpl is None:
            if len(self._repeat_templates) > 64:  # details carry a wait in ms: bound the cache
                self._repeat_templates.clear()
            mark = _RID_MARK.encode()
            body = problem_bytes(503, kind, detail, request_id=_RID_MARK).split(mark)
            head = _head(503, PROBLEM_JSON, _LENGTH_MARK,
                         {"X-Request-Id": _RID_MARK, "Retry-After": "1", "Connection": "keep-alive" if keep else "close"})
            pre, _, post = head.partition(b"Date: ")
            post = post.partition(b"\r\n")[2]
            mid, _, post = post.partition(str(_LENGTH_MARK).encode())
            post0, _, post1 = post.partition(mark)
            tpl = self._repeat_templates[key] = (pre + b"Date: ", b"\r\n" + mid, post0, post1 + body[0], body[1],
                                                 len(body[0]) + len(body[1]))
        r = rid.encode()
        return b"".join((tpl[0], _date(), tpl[1], b"%d" % (tpl[5] + len(r)), tpl[2], r, tpl[3], r, tpl[4]))

    def _send(self, conn, status: int, ctype: str, body: bytes, headers: dict, head_only: bool) -> bool:
        """Send a response; False (drop the connection) on a stall or the total limit."""
        data = _head(status, ctype, len(body), headers)
        if not head_only:
            data += body
        return self._send_data(conn, data)

    def _send_data(self, conn, data: bytes) -> bool:
        """Send bytes; False (drop the connection) on a stall or the total limit."""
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


class _ConnectionState:
    """What one connection's thread remembers between its requests."""

    __slots__ = ("last", "refused_at", "refused_head")

    def __init__(self) -> None:
        self.last = False
        """The request being served is the last this connection may carry."""
        self.refused_at: float | None = None
        """``time.monotonic()`` when the previous response, a 503 with Retry-After, was sent."""
        self.refused_head = None
        """The previous request's :class:`RepeatableHead` when it was refused from its head."""


def _retry_after_s(headers: dict) -> float | None:
    """A response's ``Retry-After`` in seconds (delay-seconds form only), or None."""
    value = headers.get("Retry-After")
    return float(value) if value is not None and value.isdigit() else None


_RID_MARK = "@@request-id@@"
"""Where a pre-built rejection gets its request id (the same text in JSON and in a header)."""

_LENGTH_MARK = 987654321987
"""Where a pre-built refusal gets its ``Content-Length`` (the request id's length varies)."""

_date_cache: list = [0, b""]


def _date() -> bytes:
    """The ``Date`` value, formatted once a second (``formatdate`` is most of a rejection's cost)."""
    now = int(time.time())
    if _date_cache[0] != now:
        _date_cache[1] = email.utils.formatdate(now, usegmt=True).encode("latin-1")
        _date_cache[0] = now
    return _date_cache[1]


def _head(status: int, ctype: str, length: int, headers: dict) -> bytes:
    try:
        reason = _REASONS[status]
    except KeyError:
        reason = _REASONS[status] = _phrase(status)
    lines = [
        f"HTTP/1.1 {status} {reason}",
        f"Date: {_date().decode('latin-1')}",
        "Server: cmd-planner",
        f"Content-Type: {ctype}",
        f"Content-Length: {length}",
        "X-Content-Type-Options: nosniff",
    ]
    lines += [f"{k}: {v}" for k, v in headers.items()]
    return ("\r\n".join(lines) + "\r\n\r\n").encode("latin-1")


_REASONS: dict[int, str] = {}


def _phrase(status: int) -> str:
    try:
        return http.HTTPStatus(status).phrase
    except ValueError:
        return "Unknown"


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
