"""Strict JSON decoding for request bodies.

Python's :mod:`json` accepts things a planning request must not contain: ``NaN`` and
``Infinity``, numbers that overflow a double (``1e400`` silently becomes ``inf``), integers
with thousands of digits, duplicate object keys (the last one silently wins) and nesting
deep enough to exhaust the recursion limit. :func:`loads_strict` rejects each of those with
a :class:`JsonError` that carries an RFC 6901 pointer to the offending value.

It also enforces the schema's array bounds (``maxItems``, by path) and caps object sizes
while it checks the decoded value, before any validator walks it: a 1 MB body of 340 000
array items is refused after one ``len()``, not after 340 000 schema errors
(:class:`ShapeLimits`, :class:`JsonShapeError`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from collections.abc import Mapping
from typing import Any

MAX_DEPTH = 32
"""Deepest accepted nesting of arrays and objects (a plan request needs 4)."""

MAX_INT_DIGITS = 30
"""Longest accepted integer literal; anything longer is an overflow, not a coordinate."""


class JsonError(ValueError):
    """The body is not acceptable JSON; ``pointer`` names the value (``""`` is the root)."""

    def __init__(self, pointer: str, message: str):
        super().__init__(f"{pointer or '/'}: {message}")
        self.pointer = pointer
        self.message = message


def escape_pointer_token(token: str | int) -> str:
    """One RFC 6901 reference token: ``~`` becomes ``~0`` and ``/`` becomes ``~1``."""
    return str(token).replace("~", "~0").replace("/", "~1")


def pointer_of(path: list[str | int] | tuple[str | int, ...]) -> str:
    """The RFC 6901 pointer of a path of keys and indices."""
    return "".join("/" + escape_pointer_token(p) for p in path)


class JsonShapeError(JsonError):
    """A size bound of the schema (array length, object size, key length) is broken; found
    while parsing, so nothing walked the oversized value."""


MAX_MEMBERS = 1024
"""Most members of one object (a request's largest object has about 12)."""

MAX_KEY_CHARS = 256
"""Longest object key (every field name of the contract is far shorter)."""

DEFAULT_MAX_ITEMS = 65536
"""Longest array where the schema sets no bound (inside a whole previous response)."""


@dataclasses.dataclass(frozen=True)
class ShapeLimits:
    """Array bounds by path, taken from the JSON Schema, and generic size caps."""

    max_items: Mapping[tuple[str, ...], int] = dataclasses.field(default_factory=dict)
    """Path pattern (object keys, ``"*"`` for any array index) → most items allowed."""
    default_max_items: int = DEFAULT_MAX_ITEMS
    """Most items of an array at a path the schema does not bound."""

    @classmethod
    def from_schemas(cls, document: dict, roots: tuple[str, ...] = ("PlanRequest", "SimulateRequest")) -> ShapeLimits:
        """Every ``maxItems`` reachable from the ``roots`` of ``document["components"]["schemas"]``
        through ``properties``, ``items``, ``prefixItems``, ``$ref`` and ``oneOf``/``anyOf``/``allOf``;
        where branches disagree the larger bound wins (the validator still checks each)."""
        out: dict[tuple[str, ...], int] = {}
        seen: set[tuple[int, tuple[str, ...]]] = set()

        def resolve(ref: str) -> dict:
            node: Any = document
            for part in ref.lstrip("#/").split("/"):
                node = node[part.replace("~1", "/").replace("~0", "~")]
            return node

        def walk(node: Any, path: tuple[str, ...]) -> None:
            if not isinstance(node, dict) or (id(node), path) in seen or len(path) > MAX_DEPTH:
                return
            seen.add((id(node), path))
            if "$ref" in node:
                walk(resolve(node["$ref"]), path)
            types = node.get("type")
            is_array = "items" in node or "prefixItems" in node or types == "array" or (
                isinstance(types, list) and "array" in types)
            if is_array:
                bound = node.get("maxItems", DEFAULT_MAX_ITEMS)
                out[path] = max(out.get(path, 0), bound)
            for key in ("oneOf", "anyOf", "allOf"):
                for sub in node.get(key, ()):
                    walk(sub, path)
            for name, sub in (node.get("properties") or {}).items():
                walk(sub, (*path, name))
            if isinstance(node.get("items"), dict):
                walk(node["items"], (*path, "*"))
            for sub in node.get("prefixItems", ()):
                walk(sub, (*path, "*"))

        schemas = document["components"]["schemas"] if "components" in document else document
        if "components" not in document:
            document = {"components": {"schemas": schemas}}
        for root in roots:
            if root in schemas:
                walk(schemas[root], ())
        return cls(out)


class _Bad:
    """A placeholder the decoder leaves where a forbidden literal or oversized object stood."""

    __slots__ = ("shape", "why")

    def __init__(self, why: str, shape: bool = False):
        self.why = why
        self.shape = shape


class _Obj(dict):
    """A JSON object that remembers which keys appeared more than once."""

    __slots__ = ("duplicates",)


def _pairs(pairs: list[tuple[str, Any]]) -> _Obj | _Bad:
    if len(pairs) > MAX_MEMBERS:
        return _Bad(f"has {len(pairs)} members; at most {MAX_MEMBERS} are accepted", shape=True)
    for k, _ in pairs:
        if len(k) > MAX_KEY_CHARS:
            return _Bad(f"has a key of {len(k)} characters; at most {MAX_KEY_CHARS} are accepted", shape=True)
    out = _Obj()
    dups: list[str] = []
    for k, v in pairs:
        if k in out:
            dups.append(k)
        out[k] = v
    out.duplicates = dups
    return out


def _float(text: str) -> float | _Bad:
    v = float(text)
    if not math.isfinite(v):
        return _Bad(f"number {text[:40]} overflows a double")
    return v


def _int(text: str) -> int | _Bad:
    digits = len(text.lstrip("-"))
    if digits > MAX_INT_DIGITS:
        return _Bad(f"integer with {digits} digits overflows")
    return int(text)


def _constant(name: str) -> _Bad:
    return _Bad(f"{name} is not valid JSON (numbers must be finite)")


_DECODER = json.JSONDecoder(
    object_pairs_hook=_pairs, parse_float=_float, parse_int=_int, parse_constant=_constant
)

_STRING = re.compile(r'"(?:[^"\\]|\\.)*"', re.DOTALL)
_STRUCT = re.compile(r'"(?:[^"\\]|\\.)*"|[\[\]{},:]', re.DOTALL)


def _depth_pointer(text: str, max_depth: int) -> str | None:
    """Pointer to the first container nested deeper than ``max_depth``, or None.

    A fast bracket count on the text with strings blanked comes first; the token walk
    that builds the pointer only runs on bodies that are actually too deep.
    """
    stripped = _STRING.sub('""', text)
    if stripped.count("[") + stripped.count("{") <= max_depth:
        return None
    depth = 0
    deepest = 0
    for ch in stripped:
        if ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
            if deepest > max_depth:
                break
        elif ch in "]}":
            depth -= 1
    if deepest <= max_depth:
        return None
    # Walk the structural tokens, tracking the path, to name the too-deep value.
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


def _check(value: Any, path: list[str | int], depth: int, max_depth: int, shape: ShapeLimits) -> None:
    if isinstance(value, _Bad):
        raise (JsonShapeError if value.shape else JsonError)(pointer_of(path), value.why)
    if depth > max_depth:
        raise JsonError(pointer_of(path), f"nesting deeper than {max_depth} levels")
    if isinstance(value, _Obj):
        if value.duplicates:
            key = value.duplicates[0]
            raise JsonError(pointer_of([*path, key]), f"duplicate key {key!r}")
        for k, v in value.items():
            if isinstance(v, (list, dict, _Bad)):
                path.append(k)
                _check(v, path, depth + 1, max_depth, shape)
                path.pop()
    elif isinstance(value, list):
        pattern = tuple("*" if isinstance(p, int) else p for p in path)
        bound = shape.max_items.get(pattern, shape.default_max_items)
        if len(value) > bound:  # before walking the items
            raise JsonShapeError(pointer_of(path), f"accepts at most {bound} items, got {len(value)}")
        for i, v in enumerate(value):
            if isinstance(v, (list, dict, _Bad)):
                path.append(i)
                _check(v, path, depth + 1, max_depth, shape)
                path.pop()


def _plain(value: Any) -> Any:
    """Replace the decoder's dict subclass with plain dicts (picklable, cheap to send)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_plain(v) for v in value]
    return value


def loads_strict(body: bytes, *, max_depth: int = MAX_DEPTH, shape: ShapeLimits | None = None) -> Any:
    """Decode a UTF-8 JSON body, rejecting everything a strict API must not accept.

    Raises :class:`JsonError` with a pointer for: invalid UTF-8, syntax errors (pointer
    ``""`` and the character offset in the message), ``NaN``/``Infinity``, numbers that
    overflow, duplicate keys, and nesting deeper than ``max_depth``; and
    :class:`JsonShapeError` for an array longer than ``shape`` allows at its path, an object
    of more than :data:`MAX_MEMBERS` members or a key over :data:`MAX_KEY_CHARS` characters.
    """
    try:
        text = body.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise JsonError("", f"body is not valid UTF-8 (byte {exc.start})") from None
    if text.startswith("\ufeff"):
        raise JsonError("", "body starts with a byte-order mark")
    deep = _depth_pointer(text, max_depth)
    if deep is not None:
        raise JsonError(deep, f"nesting deeper than {max_depth} levels")
    try:
        value, end = _DECODER.raw_decode(text, _skip_ws(text, 0))
    except json.JSONDecodeError as exc:
        raise JsonError("", f"invalid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except (RecursionError, ValueError) as exc:
        raise JsonError("", f"invalid JSON: {type(exc).__name__}") from None
    if _skip_ws(text, end) != len(text):
        raise JsonError("", f"invalid JSON: extra data after the value at character {end}")
    _check(value, [], 0, max_depth, shape or _NO_SHAPE)
    return _plain(value)


_NO_SHAPE = ShapeLimits()


def _skip_ws(text: str, i: int) -> int:
    n = len(text)
    while i < n and text[i] in " \t\n\r":
        i += 1
    return i
