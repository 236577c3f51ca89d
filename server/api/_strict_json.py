"""Strict JSON decoding for request bodies.

Python's :mod:`json` accepts things a planning request must not contain: ``NaN`` and
``Infinity``, numbers that overflow a double (``1e400`` silently becomes ``inf``), integers
with thousands of digits, duplicate object keys (the last one silently wins) and nesting
deep enough to exhaust the recursion limit. :func:`loads_strict` rejects each of those with
a :class:`JsonError` that carries an RFC 6901 pointer to the offending value.

It also enforces the schema's array bounds (``maxItems``, by path) and caps object sizes
before any validator walks the value (:class:`ShapeLimits`, :class:`JsonShapeError`): a
1 MB body of 340 000 array items is refused after one ``len()``, not after 340 000 schema
errors.
"""

from __future__ import annotations

import json
import re
from typing import Any

import msgspec

from ._json_shape import (
    MAX_CONTAINERS,
    MAX_INT_DIGITS,
    MAX_KEY_CHARS,
    MAX_MEMBERS,
    Bad,
    Counts,
    JsonError,
    JsonShapeError,
    ShapeLimits,
    escape_pointer_token,
    pointer_of,
    walk,
)

__all__ = [
    "MAX_DEPTH",
    "MAX_INT_DIGITS",
    "JsonError",
    "JsonShapeError",
    "ShapeLimits",
    "escape_pointer_token",
    "loads_strict",
    "pointer_of",
]

MAX_DEPTH = 32
"""Deepest accepted nesting of arrays and objects (a plan request needs 4)."""


def _pairs(pairs: list[tuple[str, Any]]) -> dict | Bad:
    out = dict(pairs)
    if len(out) != len(pairs):
        seen: set[str] = set()
        for k, _ in pairs:
            if k in seen:
                return Bad(f"duplicate key {k!r}", key=k)
            seen.add(k)
    if len(out) > MAX_MEMBERS:
        return Bad(f"has {len(out)} members; at most {MAX_MEMBERS} are accepted", shape=True)
    if out and max(map(len, out)) > MAX_KEY_CHARS:
        return Bad(f"has a key of {max(map(len, out))} characters; at most {MAX_KEY_CHARS} are accepted", shape=True)
    return out


def _constant(name: str) -> Bad:
    return Bad(f"{name} is not valid JSON (numbers must be finite)")


# No parse_float / parse_int hooks: a Python call per number was most of the cost of a
# large body; overflowing numbers are found by the walk instead.
_DECODER = json.JSONDecoder(object_pairs_hook=_pairs, parse_constant=_constant)

_STRUCT = re.compile(r'"(?:[^"\\]|\\.)*"|[\[\]{},:]', re.DOTALL)


def _depth_pointer(text: str, max_depth: int) -> str:
    """Pointer to the first container nested deeper than ``max_depth`` (only called once a
    decoder hit its recursion limit, so the slow token walk runs on such bodies only)."""
    path: list[str | int] = []
    frames: list[list] = []  # [kind, next array index]
    last_string: str | None = None
    for m in _STRUCT.finditer(text):
        tok = m.group(0)
        if tok[0] == '"':
            last_string = tok
            continue
        if tok in "[{":
            if frames:
                path.append(_decode_key(last_string) if frames[-1][0] == "{" else frames[-1][1])
            frames.append([tok, 0])
            if len(frames) > max_depth:
                return pointer_of(path)
        elif tok in "]}":
            if frames:
                frames.pop()
            if path:
                path.pop()
        elif tok == "," and frames and frames[-1][0] == "[":
            frames[-1][1] += 1
    return ""


def _decode_key(token: str | None) -> str:
    if token is None:
        return ""
    try:
        return json.loads(token)
    except ValueError:
        return token.strip('"')


def _strict(body: bytes, shape: ShapeLimits) -> Any:
    """The stdlib decoder with the duplicate-key hook: slower, but names every error."""
    try:
        text = body.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise JsonError("", f"body is not valid UTF-8 (byte {exc.start})") from None
    try:
        value, end = _DECODER.raw_decode(text, _skip_ws(text, 0))
    except json.JSONDecodeError as exc:
        raise JsonError("", f"invalid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except RecursionError:
        raise JsonError(_depth_pointer(text, shape.max_depth), f"nesting deeper than {shape.max_depth} levels") from None
    except ValueError as exc:
        raise JsonError("", f"invalid JSON: {type(exc).__name__}") from None
    if _skip_ws(text, end) != len(text):
        raise JsonError("", f"invalid JSON: extra data after the value at character {end}")
    walk(value, shape, Counts())
    return value


def loads_strict(body: bytes, *, shape: ShapeLimits | None = None) -> Any:
    """Decode a UTF-8 JSON body, rejecting everything a strict API must not accept.

    Raises :class:`JsonError` with a pointer for: invalid UTF-8, a BOM, syntax errors
    (pointer ``""`` and the position in the message), ``NaN``/``Infinity``, numbers that
    overflow, duplicate keys, and nesting deeper than ``shape.max_depth``; and
    :class:`JsonShapeError` for an array longer than ``shape`` allows at its path, an
    object of more than ``MAX_MEMBERS`` members or a key over ``MAX_KEY_CHARS`` characters.

    Bounded cost: msgspec's decoder (C, no hooks) goes first and its value is checked
    against ``shape`` before anything walks the items. If the body has no backslash (so
    strings decode to their own text) and its colons are exactly the members' plus those
    inside strings, no key repeats and that value is returned. Otherwise (or when msgspec
    refuses the body) the stdlib decoder with the duplicate-key hook decides and names
    the error.
    """
    shape = shape or _NO_SHAPE
    if body.startswith(b"\xef\xbb\xbf"):
        raise JsonError("", "body starts with a byte-order mark")
    brackets = body.count(b"[") + body.count(b"{")
    if brackets > MAX_CONTAINERS:
        raise JsonShapeError("", f"has {brackets} arrays and objects; at most {MAX_CONTAINERS} are accepted")
    try:
        quick = msgspec.json.decode(body)
    except (msgspec.DecodeError, RecursionError, ValueError):
        return _strict(body, shape)
    counts = Counts()
    walk(quick, shape, counts)
    if b"\\" in body or body.count(b":") != counts.members + counts.colons:
        return _strict(body, shape)
    return quick


_NO_SHAPE = ShapeLimits()


def _skip_ws(text: str, i: int) -> int:
    n = len(text)
    while i < n and text[i] in " \t\n\r":
        i += 1
    return i
