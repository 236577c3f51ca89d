"""The JSON Schema of the contract (``schema.json``, package data) and validation against it.

One document, JSON Schema 2020-12, holds every request and response definition under
``$defs``; :func:`schema_errors` checks an instance against one of them and turns the
violations into :class:`~planner_core.FieldError` with RFC 6901 pointers. Validation is
bounded: arrays carry ``maxItems`` before ``items`` (so an oversized array fails on its
length before its items are walked) and at most ``limit`` errors are collected.
"""

from __future__ import annotations

import copy
import functools
import importlib.resources
import itertools
import json
import math
from typing import Any

import jsonschema
from jsonschema.exceptions import ValidationError

from .._errors import FieldError

MAX_ERRORS = 20
"""Most schema violations one validation reports."""


@functools.cache
def _document() -> dict:
    text = importlib.resources.files(__package__).joinpath("schema.json").read_text(encoding="utf-8")
    return json.loads(text)


def contract_schema() -> dict:
    """The contract's JSON Schema document (a copy): definitions under ``$defs``, limits
    under ``x-limits``."""
    return copy.deepcopy(_document())


def contract_limits() -> dict:
    """The contract's limits (``x-limits``): ``max_waypoints``, ``max_samples``."""
    return dict(_document()["x-limits"])


@functools.cache
def _validator(definition: str) -> jsonschema.Draft202012Validator:
    doc = _document()
    if definition not in doc["$defs"]:
        raise KeyError(f"no definition {definition!r} in the contract")
    return _Validator(_inlined(doc, doc["$defs"][definition]))


def _inlined(doc: dict, node: Any) -> Any:
    """``node`` with every (local, non-recursive) ``$ref`` replaced by its target: validation
    then skips the reference resolver, about half of its time on a typical request."""
    if isinstance(node, dict):
        if "$ref" in node:
            target: Any = doc
            for token in node["$ref"].removeprefix("#/").split("/"):
                target = target[token.replace("~1", "/").replace("~0", "~")]
            target = _inlined(doc, target)
            rest = {k: _inlined(doc, v) for k, v in node.items() if k != "$ref"}
            return {**target, **rest} if set(rest) <= {"description"} else {"allOf": [target], **rest}
        return {k: _inlined(doc, v) for k, v in node.items()}
    if isinstance(node, list):
        return [_inlined(doc, v) for v in node]
    return node


# tuples are arrays too: the dataclasses' own JSON forms and Python callers use them
_Validator = jsonschema.validators.extend(
    jsonschema.Draft202012Validator,
    type_checker=jsonschema.Draft202012Validator.TYPE_CHECKER.redefine(
        "array", lambda _checker, instance: isinstance(instance, (list, tuple))),
)


def escape_pointer_token(token: str | int) -> str:
    """One RFC 6901 reference token."""
    return str(token).replace("~", "~0").replace("/", "~1")


def pointer_of(path, prefix: str = "") -> str:
    """The RFC 6901 pointer of a path of keys and indices, under ``prefix``."""
    return prefix + "".join("/" + escape_pointer_token(p) for p in path)


MAX_NUMBERS_CHECKED = 200_000
"""The finiteness walk stops after this many values (more than any valid request holds)."""


def contract_errors(definition: str, instance: Any, *, pointer: str = "", limit: int = MAX_ERRORS) -> list[FieldError]:
    """:func:`schema_errors`, then non-finite numbers (JSON has none, Python callers may pass
    NaN or infinity, which JSON Schema's ``number`` admits), at most ``limit`` in all."""
    out = schema_errors(definition, instance, pointer=pointer, limit=limit)
    if len(out) < limit:
        seen = {e.pointer for e in out}
        out += [e for e in _non_finite(instance, pointer, limit - len(out)) if e.pointer not in seen]
    return out


def _non_finite(instance: Any, pointer: str, limit: int) -> list[FieldError]:
    out: list[FieldError] = []
    stack = [(instance, pointer)]
    budget = MAX_NUMBERS_CHECKED
    while stack and len(out) < limit and budget > 0:
        node, ptr = stack.pop()
        budget -= 1
        if isinstance(node, float):
            if not math.isfinite(node):
                out.append(FieldError(ptr, "must be finite"))
        elif isinstance(node, dict):
            stack.extend((v, f"{ptr}/{escape_pointer_token(k)}") for k, v in node.items())
        elif isinstance(node, (list, tuple)):
            stack.extend((v, f"{ptr}/{i}") for i, v in enumerate(node))
    return sorted(out, key=lambda e: e.pointer)


def schema_errors(definition: str, instance: Any, *, pointer: str = "", limit: int = MAX_ERRORS) -> list[FieldError]:
    """Violations of ``$defs/definition`` by ``instance`` (at most ``limit``, most specific
    first), pointers under ``pointer``. Empty when it conforms."""
    errors = sorted(
        itertools.islice(_validator(definition).iter_errors(instance), limit),
        key=lambda e: (list(map(str, e.absolute_path)), e.validator),
    )
    out: list[FieldError] = []
    seen: set[tuple[str, str]] = set()
    for err in errors:
        for fe in _field_errors(err, pointer):
            if (fe.pointer, fe.message) not in seen:
                seen.add((fe.pointer, fe.message))
                out.append(fe)
    return out[:limit]


def _field_errors(err: ValidationError, prefix: str) -> list[FieldError]:
    path = list(err.absolute_path)
    if err.validator in ("oneOf", "anyOf") and err.context:
        # report the branch that got furthest rather than "is not valid under any"
        best = max(err.context, key=lambda e: (len(e.absolute_path), e.validator != "type"))
        if best.validator != "type" or len(best.absolute_path) > len(err.absolute_path):
            return _field_errors(best, prefix)
        types: list[str] = []
        for e in err.context:
            if e.validator == "type":
                types += e.validator_value if isinstance(e.validator_value, list) else [e.validator_value]
        if types:
            want = " or ".join(dict.fromkeys(types))
            return [FieldError(pointer_of(path, prefix), f"must be {want}, got {_json_type(err.instance)}")]
    if err.validator == "required":
        missing = [p for p in err.validator_value if isinstance(err.instance, dict) and p not in err.instance]
        return [FieldError(pointer_of([*path, p], prefix), "is required") for p in missing] or [
            FieldError(pointer_of(path, prefix), err.message)
        ]
    if err.validator in ("additionalProperties", "unevaluatedProperties") and isinstance(err.instance, dict):
        allowed = set((err.schema.get("properties") or {}).keys())
        extras = [k for k in err.instance if k not in allowed]
        if extras:
            return [FieldError(pointer_of([*path, k], prefix), f"unknown field (expected one of {sorted(allowed)})")
                    for k in extras]
    if err.validator == "type":
        want = err.validator_value
        want_s = " or ".join(want) if isinstance(want, list) else want
        return [FieldError(pointer_of(path, prefix), f"must be {want_s}, got {_json_type(err.instance)}")]
    return [FieldError(pointer_of(path, prefix), _short(err))]


def _json_type(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "boolean"
    if isinstance(v, (int, float)):
        return "number"
    if isinstance(v, str):
        return "string"
    if isinstance(v, list):
        return "array"
    return "object"


def _short(err: ValidationError) -> str:
    v, val = err.validator, err.validator_value
    if v == "minimum":
        return f"must be >= {val}"
    if v == "maximum":
        return f"must be <= {val}"
    if v == "exclusiveMinimum":
        return f"must be > {val}"
    if v == "exclusiveMaximum":
        return f"must be < {val}"
    if v == "minItems":
        return f"needs at least {val} items, got {len(err.instance)}"
    if v == "maxItems":
        return f"accepts at most {val} items, got {len(err.instance)}"
    if v == "enum":
        return f"must be one of {val}"
    if v == "const":
        return f"must be {json.dumps(val)}"
    msg = err.message
    return msg if len(msg) <= 200 else msg[:197] + "..."
