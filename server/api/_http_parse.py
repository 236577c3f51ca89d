"""Parsing of an HTTP/1.1 request head (RFC 9112), separate from the socket handling in
:mod:`._http`: pure functions on bytes that raise :class:`HttpError` with the status."""

from __future__ import annotations

import dataclasses
import re
import urllib.parse

_TOKEN = re.compile(rb"^[!#$%&'*+\-.^_`|~0-9A-Za-z]+$")
_REQUEST_LINE = re.compile(rb"^([A-Z]{1,16}) (\S{1,8192}) HTTP/(\d)\.(\d)$")
_BAD_VALUE = re.compile(rb"[\x00-\x08\x0a-\x1f\x7f]")
_BARE_LF = re.compile(rb"(?<!\r)\n")
_ABSOLUTE = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*://")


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


@dataclasses.dataclass(frozen=True)
class RequestHead:
    """The request line and header fields of one request."""

    method: str
    """Request method, e.g. ``POST``."""
    target: str
    """The request target as sent (origin-form or absolute-form)."""
    path: str
    """Path of the target (the absolute form's authority dropped)."""
    query: str
    """Query of the target, without ``?``."""
    version: tuple[int, int]
    """HTTP version, ``(1, 1)`` or ``(1, 0)``."""
    headers: dict[str, str]
    """Lower-cased names; repeated fields joined with ``, ``."""
    counts: dict[str, int]
    """How often each (lower-cased) field name appeared."""


def check_line_endings(buf: bytearray | bytes, end: int) -> None:
    """400 at once for a bare LF in the head (``buf[:end]``): RFC 9112 §2.2 lets a server
    refuse it, and waiting for the CRLF that never comes would hold the connection."""
    if _BARE_LF.search(buf, 0, end):
        raise HttpError(400, "bare LF line ending in the request head; lines end with CRLF")


def split_target(target: str) -> tuple[str, str]:
    """(path, query) of an origin-form (``/p?q``) or absolute-form (``http://h/p?q``) target."""
    if _ABSOLUTE.match(target):
        parts = urllib.parse.urlsplit(target)
        if parts.scheme.lower() not in ("http", "https") or not parts.netloc:
            raise HttpError(400, "absolute-form target must be an http(s) URL with a host")
        return parts.path or "/", parts.query
    if not target.startswith("/"):
        raise HttpError(400, "request target must start with '/' or be an absolute http URL")
    path, _, query = target.partition("?")
    return path, query


def parse_head(line: bytes, raw_headers: list[bytes], max_headers: int) -> RequestHead:
    """The request line (without CRLF) and the header lines, checked."""
    m = _REQUEST_LINE.match(line)
    if not m:
        if len(line) > 0 and b" HTTP/" not in line and _TOKEN.match(line.split(b" ")[0] or b"-"):
            raise HttpError(400, "malformed request line (expected 'METHOD target HTTP/1.1')")
        raise HttpError(400, "malformed request line")
    method = m.group(1).decode()
    target = m.group(2).decode("latin-1")
    version = (int(m.group(3)), int(m.group(4)))
    if version[0] != 1:
        raise HttpError(505, "only HTTP/1.0 and HTTP/1.1 are supported")
    if len(raw_headers) > max_headers:
        raise HttpError(431, f"more than {max_headers} header fields")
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
    if version == (1, 1) and "host" not in headers:
        raise HttpError(400, "HTTP/1.1 requests need a Host header")
    if counts.get("host", 0) > 1:
        raise HttpError(400, "more than one Host header (RFC 9112 §3.2)")
    path, query = split_target(target)
    return RequestHead(method, target, path, query, version, headers, counts)


def content_length(head: RequestHead) -> int | None:
    """The body length, None without ``Content-Length``; 411 for ``Transfer-Encoding``."""
    if "transfer-encoding" in head.headers:
        raise HttpError(411, "Transfer-Encoding is not accepted; send the body with a Content-Length")
    if "content-length" not in head.headers:
        return None
    cl = head.headers["content-length"]
    if head.counts["content-length"] > 1 or not cl.isascii() or not cl.isdigit() or len(cl) > 12:
        raise HttpError(400, "Content-Length must be a single decimal number")
    return int(cl)
