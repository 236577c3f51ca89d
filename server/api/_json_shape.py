"""Size bounds of a decoded JSON value, checked before anything walks its items.

:class:`ShapeLimits` holds the schema's ``maxItems`` by path (a small trie) and generic
caps; :func:`walk` checks a decoded value against them, together with nesting depth and
numbers that overflow, at C speed where it can: a list of numbers is checked with one
``max``/``min``, a list of short number lists (certificate pairs) with one flattening.
It also counts object members and the colons inside strings, which lets
:func:`._strict_json.loads_strict` prove a body has no duplicate keys without the slow
stdlib decoder.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Mapping
from typing import Any

MAX_MEMBERS = 1024
"""Most members of one object (a request's largest object has about 12)."""

MAX_KEY_CHARS = 256
"""Longest object key (every field name of the contract is far shorter)."""

DEFAULT_MAX_ITEMS = 65536
"""Longest array where the schema sets no bound (inside a whole previous response)."""

MAX_CONTAINERS = 65536
"""Most ``[`` and ``{`` in a body (an upper bound of its arrays and objects; the largest
valid warm start has about 60 000): counted in the raw bytes, before decoding, because
decoding 200 000 tiny arrays alone costs more than the whole budget of a request."""

MAX_INT_DIGITS = 30
"""Longest accepted integer; anything longer is an overflow, not a coordinate."""

_BIG_INT = 10**MAX_INT_DIGITS
_NUMBER = (int, float, bool)


class JsonError(ValueError):
    """The body is not acceptable JSON; ``pointer`` names the value (``""`` is the root)."""

    def __init__(self, pointer: str, message: str):
        super().__init__(f"{pointer or '/'}: {message}")
        self.pointer = pointer
        self.message = message


class JsonShapeError(JsonError):
    """A size bound of the schema (array length, object size, key length) is broken; found
    before anything walked the oversized value."""


def escape_pointer_token(token: str | int) -> str:
    """One RFC 6901 reference token: ``~`` becomes ``~0`` and ``/`` becomes ``~1``."""
    return str(token).replace("~", "~0").replace("/", "~1")


def pointer_of(path: list[str | int] | tuple[str | int, ...]) -> str:
    """The RFC 6901 pointer of a path of keys and indices."""
    return "".join("/" + escape_pointer_token(p) for p in path)


class Bad:
    """What the strict decoder leaves where a forbidden literal or object stood."""

    __slots__ = ("key", "shape", "why")

    def __init__(self, why: str, shape: bool = False, key: str | None = None):
        self.why = why
        self.shape = shape
        self.key = key
        """A duplicate key: the pointer names it, below the object."""


class _Node:
    __slots__ = ("any", "children", "max_items")

    def __init__(self) -> None:
        self.max_items: int | None = None
        self.children: dict[str, _Node] = {}
        self.any: _Node | None = None


@dataclasses.dataclass(frozen=True)
class ShapeLimits:
    """Array bounds by path, taken from the JSON Schema, and generic size caps."""

    max_items: Mapping[tuple[str, ...], int] = dataclasses.field(default_factory=dict)
    """Path pattern (object keys, ``"*"`` for any array index) → most items allowed."""
    default_max_items: int = DEFAULT_MAX_ITEMS
    """Most items of an array at a path the schema does not bound."""
    max_depth: int = 32
    """Deepest accepted nesting of arrays and objects (a plan request needs 4)."""

    def __post_init__(self) -> None:
        root = _Node()
        for path, bound in self.max_items.items():
            node = root
            for part in path:
                if part == "*":
                    node.any = node.any or _Node()
                    node = node.any
                else:
                    node = node.children.setdefault(part, _Node())
            node.max_items = bound
        object.__setattr__(self, "_root", root)

    @classmethod
    def from_schemas(cls, schemas: dict, roots: tuple[str, ...] = ("PlanRequest", "SimulateRequest"),
                     **kw: Any) -> ShapeLimits:
        """Every ``maxItems`` reachable from ``roots`` (names in ``schemas``, a
        ``components/schemas`` mapping) through ``properties``, ``items``, ``prefixItems``,
        ``$ref`` (``#/components/schemas/...``) and ``oneOf``/``anyOf``/``allOf``; where
        branches disagree the larger bound wins (the validator still checks each)."""
        document = {"components": {"schemas": schemas}}
        out: dict[tuple[str, ...], int] = {}
        seen: set[tuple[int, tuple[str, ...]]] = set()

        def resolve(ref: str) -> Any:
            node: Any = document
            for part in ref.lstrip("#/").split("/"):
                node = node[part.replace("~1", "/").replace("~0", "~")]
            return node

        def visit(node: Any, path: tuple[str, ...]) -> None:
            if not isinstance(node, dict) or (id(node), path) in seen or len(path) > 64:
                return
            seen.add((id(node), path))
            if "$ref" in node:
                visit(resolve(node["$ref"]), path)
            types = node.get("type")
            if "items" in node or "prefixItems" in node or types == "array" or (
                    isinstance(types, list) and "array" in types):
                out[path] = max(out.get(path, 0), node.get("maxItems", DEFAULT_MAX_ITEMS))
            for key in ("oneOf", "anyOf", "allOf"):
                for sub in node.get(key, ()):
                    visit(sub, path)
            for name, sub in (node.get("properties") or {}).items():
                visit(sub, (*path, name))
            if isinstance(node.get("items"), dict):
                visit(node["items"], (*path, "*"))
            for sub in node.get("prefixItems", ()):
                visit(sub, (*path, "*"))

        for root in roots:
            if root in schemas:
                visit(schemas[root], ())
        return cls(out, **kw)


class Counts:
    """Tallies of one walk: object members, and colons inside keys and strings."""

    __slots__ = ("colons", "members")

    def __init__(self) -> None:
        self.members = 0
        self.colons = 0


def _scalar_error(v: Any) -> str | None:
    t = type(v)
    if t is float and v - v != 0.0:
        return "number overflows a double (numbers must be finite)"
    if t is int and (v >= _BIG_INT or v <= -_BIG_INT):
        return f"integer with {len(str(abs(v)))} digits overflows"
    return None


def walk(value: Any, shape: ShapeLimits, counts: Counts) -> None:
    """Raise :class:`JsonShapeError` / :class:`JsonError` (with the pointer) for the first
    broken bound, placeholder or overflowing number in ``value``."""
    if isinstance(value, (list, dict, Bad)):
        _walk(value, shape._root, [], 0, shape, counts)  # type: ignore[attr-defined]
    else:
        why = _scalar_error(value)
        if why is not None:
            raise JsonError("", why)
        if type(value) is str:
            counts.colons += value.count(":")


def _walk(value: Any, node: _Node | None, path: list, depth: int, shape: ShapeLimits, counts: Counts) -> None:
    if type(value) is Bad:
        if value.key is not None:
            raise JsonError(pointer_of([*path, value.key]), value.why)
        raise (JsonShapeError if value.shape else JsonError)(pointer_of(path), value.why)
    if depth >= shape.max_depth:  # depth counts from 0: this is container number depth + 1
        raise JsonError(pointer_of(path), f"nesting deeper than {shape.max_depth} levels")
    if type(value) is dict:
        if len(value) > MAX_MEMBERS:
            raise JsonShapeError(pointer_of(path), f"has {len(value)} members; at most {MAX_MEMBERS} are accepted")
        if _fast_members(value.keys(), list(value.values()), len(value), counts):
            return
        counts.members += len(value)
        children = node.children if node is not None else None
        for k, v in value.items():
            if len(k) > MAX_KEY_CHARS:
                raise JsonShapeError(pointer_of(path), f"has a key of {len(k)} characters; at most {MAX_KEY_CHARS} are accepted")
            counts.colons += k.count(":")
            t = type(v)
            if t is dict or t is list or t is Bad:
                path.append(k)
                _walk(v, children.get(k) if children else None, path, depth + 1, shape, counts)
                path.pop()
            elif t is str:
                counts.colons += v.count(":")
            elif t is float or t is int:
                why = _scalar_error(v)
                if why is not None:
                    raise JsonError(pointer_of([*path, k]), why)
        return
    bound = node.max_items if node is not None and node.max_items is not None else shape.default_max_items
    if len(value) > bound:  # before walking the items
        raise JsonShapeError(pointer_of(path), f"accepts at most {bound} items, got {len(value)}")
    if not value:
        return
    child = node.any if node is not None else None
    if _fast_list(value, child, depth, shape, counts):
        return
    kinds = set(map(type, value))
    if kinds <= _SCALARS and _fast_scalars(value, kinds, counts):
        return
    if kinds == {dict} and depth + 1 < shape.max_depth and max(map(len, value)) <= MAX_MEMBERS:
        keys = list(itertools.chain.from_iterable(value))
        if _fast_members(keys, list(itertools.chain.from_iterable(map(dict.values, value))), len(keys), counts):
            return
    for i, v in enumerate(value):
        t = type(v)
        if t is dict or t is list or t is Bad:
            path.append(i)
            _walk(v, child, path, depth + 1, shape, counts)
            path.pop()
        elif t is str:
            counts.colons += v.count(":")
        elif t is float or t is int:
            why = _scalar_error(v)
            if why is not None:
                raise JsonError(pointer_of([*path, i]), why)


_SCALARS = frozenset({str, int, float, bool, type(None)})


def _fast_scalars(items: list, kinds: set, counts: Counts) -> bool:
    """True when ``items`` (all scalars, of types ``kinds``) were checked in bulk and their
    colons counted; False (counts untouched) when a number must be found one by one."""
    numbers = kinds & {int, float}
    if numbers:
        only = items if kinds <= {int, float, bool} else [v for v in items if type(v) in numbers]
        if not _numbers_ok(only):
            return False
    if str in kinds:
        counts.colons += "".join([v for v in items if type(v) is str] if kinds != {str} else items).count(":")
    return True


def _fast_members(keys, values: list, n_members: int, counts: Counts) -> bool:
    """True when the members (of one object, or of a list of objects) have short keys and
    scalar values and were checked in bulk: members and colons counted. False (counts
    untouched) when the per-member walk must run (containers, an overflow, a long key)."""
    if not n_members:
        return True
    kinds = set(map(type, values))
    if not kinds <= _SCALARS or max(map(len, keys)) > MAX_KEY_CHARS:
        return False
    if not _fast_scalars(values, kinds, counts):
        return False
    counts.colons += "".join(keys).count(":")
    counts.members += n_members
    return True


def _numbers_ok(items: list) -> bool | None:
    """True: all numbers, none overflowing; False: an overflow (find it slowly); None: not
    all numbers."""
    try:
        hi, lo = max(items), min(items)
    except (TypeError, ValueError):
        return None
    if type(hi) not in _NUMBER or type(lo) not in _NUMBER:
        return None
    return not (hi >= _BIG_INT or lo <= -_BIG_INT or hi != hi or lo != lo)


def _fast_list(value: list, child: _Node | None, depth: int, shape: ShapeLimits, counts: Counts) -> bool:
    """True when the list was checked in bulk: all numbers, or all short lists of numbers."""
    ok = _numbers_ok(value)
    if ok is not None:
        return ok
    if type(value[0]) is not list or depth + 1 >= shape.max_depth:
        return False
    if not all(type(v) is list for v in value):
        return False
    bound = child.max_items if child is not None and child.max_items is not None else shape.default_max_items
    if max(map(len, value)) > bound:
        return False
    flat = list(itertools.chain.from_iterable(value))
    return not flat or bool(_numbers_ok(flat))
