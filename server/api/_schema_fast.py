"""A JSON Schema 2020-12 subset compiled to nested Python checks: is an instance valid?

jsonschema walks its validator objects and builds error generators even for a valid
instance: 0.7 ms for the narrow-gap request, the largest part of the HTTP overhead
(issue 15). The compiled check answers the yes/no question in tens of microseconds;
:class:`server.api._schema.OpenApi` asks it first and runs jsonschema only for an
instance it rejects (jsonschema's errors are the answer the client gets, so a
disagreement there could only cost time, never a wrong 400).

The check follows jsonschema's own semantics keyword by keyword (booleans are not
numbers, ``1.0`` is an integer, ``enum``/``const`` compare as jsonschema's ``equal``;
keywords apply only to their own JSON type). A schema using any keyword that
jsonschema implements and this module does not raises :class:`UnsupportedSchemaError` at
compile time, so the caller falls back to jsonschema for that schema; keywords
jsonschema ignores (``description``, ``x-…``) are ignored here too.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable
from typing import Any

import jsonschema

Check = Callable[[Any], bool]

_IMPLEMENTED = frozenset({
    "$ref", "type", "enum", "const",
    "minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum",
    "minLength", "maxLength",
    "items", "prefixItems", "minItems", "maxItems",
    "properties", "required", "additionalProperties", "minProperties", "maxProperties",
    "allOf", "anyOf", "oneOf", "not",
    "format",  # an annotation: the validators are built with format_checker=None
})

_JSONSCHEMA_KEYWORDS = frozenset(jsonschema.Draft202012Validator.VALIDATORS)
"""Every keyword jsonschema acts on; the rest (``description``, ``x-…``) it ignores."""


class UnsupportedSchemaError(ValueError):
    """The schema uses a keyword (or a ``$ref``) this compiler does not handle."""


def _is_number(x: Any) -> bool:
    t = type(x)
    return t is float or t is int or (t is not bool and isinstance(x, numbers.Number))


def _is_integer(x: Any) -> bool:
    t = type(x)
    if t is int:
        return True
    if t is float:
        return x.is_integer()
    if isinstance(x, bool):
        return False
    return isinstance(x, int) or (isinstance(x, float) and x.is_integer())


_TYPES: dict[str, Check] = {
    "object": lambda x: isinstance(x, dict),
    "array": lambda x: isinstance(x, list),
    "string": lambda x: isinstance(x, str),
    "boolean": lambda x: isinstance(x, bool),
    "null": lambda x: x is None,
    "number": _is_number,
    "integer": _is_integer,
}


def equal(one: Any, two: Any) -> bool:
    """jsonschema's equality: ``True`` is not ``1``, ``1`` is ``1.0``, containers recurse."""
    if one is two:
        return True
    if isinstance(one, str) or isinstance(two, str):
        return one == two
    if isinstance(one, list) and isinstance(two, list):
        return len(one) == len(two) and all(equal(a, b) for a, b in zip(one, two, strict=True))
    if isinstance(one, dict) and isinstance(two, dict):
        return one.keys() == two.keys() and all(equal(v, two[k]) for k, v in one.items())
    if isinstance(one, bool) or isinstance(two, bool):
        return type(one) is type(two) and one == two
    if isinstance(one, (list, dict)) or isinstance(two, (list, dict)):
        return False
    return one == two


def _pointer(document: Any, ref: str) -> Any:
    if not ref.startswith("#"):
        raise UnsupportedSchemaError(f"$ref {ref!r} is not inside the document")
    node = document
    for part in ref[1:].split("/")[1:]:
        part = part.replace("~1", "/").replace("~0", "~")
        try:
            node = node[int(part)] if isinstance(node, list) else node[part]
        except (KeyError, IndexError, ValueError) as exc:
            raise UnsupportedSchemaError(f"$ref {ref!r} does not resolve") from exc
    return node


class _Compiler:
    def __init__(self, document: Any):
        self.document = document
        self._refs: dict[str, list[Check | None]] = {}

    def ref(self, ref: str) -> Check:
        cell = self._refs.get(ref)
        if cell is None:  # a cell first, so that a recursive reference finds it
            cell = self._refs[ref] = [None]
            cell[0] = self.compile(_pointer(self.document, ref))

        def check(x: Any, cell=cell) -> bool:
            return cell[0](x)

        return cell[0] if cell[0] is not None else check

    def compile(self, schema: Any) -> Check:
        if schema is True or schema == {}:
            return lambda x: True
        if schema is False:
            return lambda x: False
        if not isinstance(schema, dict):
            raise UnsupportedSchemaError(f"a schema must be an object or a boolean, got {schema!r}")
        unknown = (set(schema) & _JSONSCHEMA_KEYWORDS) - _IMPLEMENTED
        if unknown or "$id" in schema or "$anchor" in schema:
            raise UnsupportedSchemaError(f"keywords {sorted(unknown or {'$id/$anchor'})}")
        checks: list[Check] = []
        if "$ref" in schema:
            checks.append(self.ref(schema["$ref"]))
        if "type" in schema:
            names = schema["type"] if isinstance(schema["type"], list) else [schema["type"]]
            try:
                tests = tuple(_TYPES[n] for n in names)
            except (KeyError, TypeError) as exc:
                raise UnsupportedSchemaError(f"type {schema['type']!r}") from exc
            checks.append(tests[0] if len(tests) == 1 else (lambda x, tests=tests: any(t(x) for t in tests)))
        if "enum" in schema:
            values = list(schema["enum"])
            strings = frozenset(v for v in values if isinstance(v, str))
            others = [v for v in values if not isinstance(v, str)]
            checks.append(lambda x, s=strings, o=others: (x in s) if isinstance(x, str) else any(equal(x, v) for v in o))
        if "const" in schema:
            checks.append(lambda x, c=schema["const"]: equal(x, c))
        checks += self._numbers(schema)
        if "minLength" in schema or "maxLength" in schema:
            lo, hi = schema.get("minLength", 0), schema.get("maxLength", math.inf)
            checks.append(lambda x, lo=lo, hi=hi: not isinstance(x, str) or lo <= len(x) <= hi)
        arr = self._array(schema)
        if arr is not None:
            checks.append(arr)
        obj = self._object(schema)
        if obj is not None:
            checks.append(obj)
        for key, combine in (("allOf", all), ("anyOf", any)):
            if key in schema:
                subs = tuple(self.compile(s) for s in schema[key])
                checks.append(lambda x, subs=subs, combine=combine: combine(c(x) for c in subs))
        if "oneOf" in schema:
            subs = tuple(self.compile(s) for s in schema["oneOf"])
            checks.append(lambda x, subs=subs: sum(1 for c in subs if c(x)) == 1)
        if "not" in schema:
            negated = self.compile(schema["not"])
            checks.append(lambda x, c=negated: not c(x))
        if not checks:
            return lambda x: True
        if len(checks) == 1:
            return checks[0]
        tup = tuple(checks)

        def every(x: Any, tup=tup) -> bool:
            for c in tup:  # a loop, not all(genexpr): no generator per node  # noqa: SIM110
                if not c(x):
                    return False
            return True

        return every

    def _numbers(self, schema: dict) -> list[Check]:
        out: list[Check] = []
        for key, ok in (("minimum", lambda x, b: x >= b), ("maximum", lambda x, b: x <= b),
                        ("exclusiveMinimum", lambda x, b: x > b), ("exclusiveMaximum", lambda x, b: x < b)):
            if key in schema:
                bound = schema[key]
                if not _is_number(bound):
                    raise UnsupportedSchemaError(f"{key} {bound!r}")
                out.append(lambda x, b=bound, ok=ok: not _is_number(x) or ok(x, b))
        return out

    def _array(self, schema: dict) -> Check | None:
        if not any(k in schema for k in ("items", "prefixItems", "minItems", "maxItems")):
            return None
        prefix = tuple(self.compile(s) for s in schema.get("prefixItems", ()))
        rest = self.compile(schema["items"]) if "items" in schema else None
        lo, hi = schema.get("minItems", 0), schema.get("maxItems", math.inf)
        n_prefix = len(prefix)

        def check(x: Any) -> bool:
            if not isinstance(x, list):
                return True
            if not lo <= len(x) <= hi:
                return False
            for c, v in zip(prefix, x, strict=False):
                if not c(v):
                    return False
            if rest is not None:
                for i in range(n_prefix, len(x)):
                    if not rest(x[i]):
                        return False
            return True

        return check

    def _object(self, schema: dict) -> Check | None:
        keys = ("properties", "required", "additionalProperties", "minProperties", "maxProperties")
        if not any(k in schema for k in keys):
            return None
        props = {k: self.compile(s) for k, s in schema.get("properties", {}).items()}
        required = tuple(schema.get("required", ()))
        extra = schema.get("additionalProperties", True)
        extra_check = None if extra is True else self.compile(extra)
        lo, hi = schema.get("minProperties", 0), schema.get("maxProperties", math.inf)

        def check(x: Any) -> bool:
            if not isinstance(x, dict):
                return True
            if not lo <= len(x) <= hi:
                return False
            for k in required:
                if k not in x:
                    return False
            for k, v in x.items():
                c = props.get(k)
                if c is not None:
                    if not c(v):
                        return False
                elif extra_check is not None and not extra_check(v):
                    return False
            return True

        return check


def compile_check(document: Any, schema: Any) -> Check:
    """A function ``instance -> bool`` equal to jsonschema's (Draft 2020-12, no format
    checking) ``is_valid`` of ``schema``, whose ``$ref``\\ s point into ``document``.
    Raises :class:`UnsupportedSchemaError` when the schema needs what is not compiled here."""
    return _Compiler(document).compile(schema)
