"""RFC 9457 problem documents and compact JSON encoding: the one copy every part of the
API (framing errors, routes, the pool and the solver processes) builds its errors with."""

from __future__ import annotations

from typing import Any

import msgspec

PROBLEM_JSON = "application/problem+json"
"""Media type of every error body."""

URN = "urn:cmd-planner:"
"""Prefix of every problem ``type``; the kind (``invalid_request``, ``deadline``, ...) follows."""


def _default(o: Any) -> Any:
    tolist = getattr(o, "tolist", None)
    if tolist is not None:
        return tolist()
    to_json = getattr(o, "to_json", None)
    if to_json is not None:
        return to_json()
    if hasattr(o, "value"):
        return o.value
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


# msgspec encodes a plan response about 7x faster than json.dumps (docs/service.md).
_ENCODER = msgspec.json.Encoder(enc_hook=_default)


def dumps(obj: Any) -> bytes:
    """Compact JSON bytes (a non-finite float becomes null, never a NaN token)."""
    return _ENCODER.encode(obj)


def problem_body(status: int, kind: str, detail: str, errors=(), *, title: str | None = None, **extra) -> dict:
    """An RFC 9457 body: ``type`` is ``urn:cmd-planner:<kind>``, ``errors`` a list of
    ``{pointer, message}`` (``FieldError``s are converted)."""
    return {
        "type": URN + kind,
        "title": title or kind.replace("_", " "),
        "status": status,
        "detail": detail,
        "errors": [e.to_json() if hasattr(e, "to_json") else e for e in errors],
        **extra,
    }


def problem_bytes(status: int, kind: str, detail: str, errors=(), **extra) -> bytes:
    """:func:`problem_body`, encoded."""
    return dumps(problem_body(status, kind, detail, errors, **extra))
