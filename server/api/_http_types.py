"""The HTTP layer's value types: limits, request, response, route."""

from __future__ import annotations

import dataclasses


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
    hold_retried_503: bool = True
    """A 503 answering a retry sent on the same connection before the previous 503's
    ``Retry-After`` had passed is sent only once it has (the thread sleeps: a client that
    retries at once costs one refusal per connection per ``Retry-After``, not thousands)."""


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


def route_key(routes: dict[str, Route], path: str) -> str | None:
    """The route table's key for ``path``: the path itself, or a template whose last
    segment is ``{name}`` (e.g. ``/v1/robots/{name}``) matching one non-empty segment."""
    if path in routes:
        return path
    head, _, last = path.rpartition("/")
    key = head + "/{name}"
    return key if last and key in routes else None


