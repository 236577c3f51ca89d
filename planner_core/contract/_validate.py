"""The JSON Schema of the contract (``schema.json``, package data) and validation against it.

One document, JSON Schema 2020-12, holds every request and response definition under
``$defs``; :func:`schema_errors` checks an instance against one of them and turns the
violations into :class:`~planner_core.FieldError` with RFC 6901 pointers.

Two validators read the one schema: jsonschema-rs (compiled, about 20 µs for a typical
request) decides whether an instance is valid; only an invalid one is walked again by
jsonschema (Python) for field-naming messages. tests/test_contract.py checks on generated
valid and invalid requests that the two verdicts agree. Validation is bounded: every array
of the schema has a ``maxItems`` (docs/conventions.md §9), an array longer than that is
reported without walking its items, the Python walk asks jsonschema-rs about each array
item first (and descends only into the invalid ones), no message formats a whole instance,
and at most ``limit`` errors are collected.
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
import jsonschema_rs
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
def _definition(definition: str) -> dict:
    doc = _document()
    if definition not in doc["$defs"]:
        raise KeyError(f"no definition {definition!r} in the contract")
    return _inlined(doc, doc["$defs"][definition])


@functools.cache
def _validator(definition: str) -> jsonschema.Draft202012Validator:
    return _Validator(_definition(definition))


@functools.cache
def _fast_validator(definition: str) -> jsonschema_rs.Draft202012Validator:
    return jsonschema_rs.Draft202012Validator(_definition(definition))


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


def is_valid(definition: str, instance: Any) -> bool:
    """Whether ``instance`` conforms to ``$defs/definition`` (jsonschema-rs). NaN and infinity
    are not JSON numbers there, so every number the contract reads is finite; members it
    ignores (the rest of a whole previous response) are not looked at."""
    try:
        return _fast_validator(definition).is_valid(instance)
    except (ValueError, TypeError, OverflowError):  # what JSON cannot hold (e.g. a non-string key)
        return False


_RS_ITEMS: dict[int, tuple[Any, jsonschema_rs.Draft202012Validator]] = {}


def _rs_item_validator(items: Any) -> jsonschema_rs.Draft202012Validator:
    """jsonschema-rs for an ``items`` subschema of the inlined definitions (kept alive with it)."""
    hit = _RS_ITEMS.get(id(items))
    if hit is None or hit[0] is not items:
        hit = _RS_ITEMS[id(items)] = (items, jsonschema_rs.Draft202012Validator(items))
    return hit[1]


def _rs_ok(validator: jsonschema_rs.Draft202012Validator, item: Any) -> bool:
    try:
        return validator.is_valid(item)
    except (ValueError, TypeError, OverflowError):
        return False


def _items(validator, items, instance, schema):
    """jsonschema's ``items``, bounded: an array over ``maxItems`` is not walked (``maxItems``
    reports it), and only the items jsonschema-rs finds invalid are walked in Python."""
    if not validator.is_type(instance, "array"):
        return
    total = len(instance)
    if total > schema.get("maxItems", math.inf):
        return
    prefix = len(schema.get("prefixItems", ()))
    if total <= prefix:
        return
    if items is False:
        yield ValidationError(f"accepts at most {prefix} items, got {total}")
        return
    fast = _rs_item_validator(items) if isinstance(items, dict) else None
    for index in range(prefix, total):
        item = instance[index]
        if fast is not None and _rs_ok(fast, item):
            continue
        yield from validator.descend(instance=item, schema=items, path=index)


def _prefix_items(validator, prefix_items, instance, schema):
    if not validator.is_type(instance, "array") or len(instance) > schema.get("maxItems", math.inf):
        return
    for (index, item), subschema in zip(enumerate(instance), prefix_items, strict=False):
        yield from validator.descend(instance=item, schema=subschema, schema_path=index, path=index)


def _max_items(validator, bound, instance, schema):
    if validator.is_type(instance, "array") and len(instance) > bound:
        yield ValidationError(f"accepts at most {bound} items, got {len(instance)}")


def _min_items(validator, bound, instance, schema):
    if validator.is_type(instance, "array") and len(instance) < bound:
        yield ValidationError(f"needs at least {bound} items, got {len(instance)}")


def _type(validator, types, instance, schema):
    types = types if isinstance(types, list) else [types]
    if not any(validator.is_type(instance, t) for t in types):
        if isinstance(instance, float) and not math.isfinite(instance) and "number" in types:
            yield ValidationError("must be finite")
        else:
            yield ValidationError(f"must be {' or '.join(types)}, got {_json_type(instance)}")


def _is_number(_checker, instance) -> bool:
    """JSON numbers: NaN and infinity are not (as in jsonschema-rs, so the verdicts agree)."""
    if isinstance(instance, bool) or not isinstance(instance, (int, float)):
        return False
    return not isinstance(instance, float) or math.isfinite(instance)


def _enum(validator, enums, instance, schema):
    if all(not jsonschema._utils.equal(each, instance) for each in enums):
        yield ValidationError(f"must be one of {enums}")


def _const(validator, const, instance, schema):
    if not jsonschema._utils.equal(instance, const):
        yield ValidationError(f"must be {json.dumps(const)}")


def _additional_properties(validator, additional, instance, schema):
    if not validator.is_type(instance, "object"):
        return
    if "patternProperties" in schema:
        yield from jsonschema._keywords.additionalProperties(validator, additional, instance, schema)
        return
    known = schema.get("properties", {})
    extras = [k for k in instance if k not in known]
    if isinstance(additional, dict):
        for extra in extras:
            yield from validator.descend(instance[extra], additional, path=extra)
    elif not additional and extras:
        yield ValidationError(f"has {len(extras)} unknown fields")  # named one by one in _field_errors


def _one_of(validator, one_of, instance, schema):
    all_errors = []
    valid = 0
    for index, subschema in enumerate(one_of):
        errs = list(itertools.islice(validator.descend(instance, subschema, schema_path=index), MAX_ERRORS))
        if errs:
            all_errors.extend(errs)
        else:
            valid += 1
    if valid == 0:
        yield ValidationError("is not valid under any of the given schemas", context=all_errors)
    elif valid > 1:
        yield ValidationError("is valid under more than one of the given schemas")


def _any_of(validator, any_of, instance, schema):
    all_errors = []
    for index, subschema in enumerate(any_of):
        errs = list(itertools.islice(validator.descend(instance, subschema, schema_path=index), MAX_ERRORS))
        if not errs:
            return
        all_errors.extend(errs)
    yield ValidationError("is not valid under any of the given schemas", context=all_errors)


# tuples are arrays too: the dataclasses' own JSON forms and Python callers use them; NaN is
# not a number (Python callers can pass it, JSON cannot); the
# keywords that could walk or print a whole large instance are replaced by bounded ones
_Validator = jsonschema.validators.extend(
    jsonschema.Draft202012Validator,
    validators={"items": _items, "prefixItems": _prefix_items, "maxItems": _max_items, "minItems": _min_items,
                "type": _type, "enum": _enum, "const": _const, "oneOf": _one_of, "anyOf": _any_of,
                "additionalProperties": _additional_properties},
    type_checker=jsonschema.Draft202012Validator.TYPE_CHECKER.redefine_many({
        "array": lambda _checker, instance: isinstance(instance, (list, tuple)), "number": _is_number}),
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
    """:func:`schema_errors`, or, when there are none, non-finite numbers (JSON has none;
    Python callers may pass NaN or infinity, which JSON Schema's ``number`` admits), at most
    ``limit``. A valid instance costs one compiled check (:func:`is_valid`)."""
    if is_valid(definition, instance):
        return []
    out = schema_errors(definition, instance, pointer=pointer, limit=limit)
    # only a schema-valid instance is walked for them: its arrays are within their bounds
    return out or _non_finite(instance, pointer, limit)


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
    try:
        if _fast_validator(definition).is_valid(instance):
            return []
    except (ValueError, TypeError, OverflowError):
        pass  # the Python walk names what is wrong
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
            branch = [e for e in err.context if e.relative_schema_path[0] == best.relative_schema_path[0]]
            return [fe for e in branch if len(e.absolute_path) > len(err.absolute_path) or e is best
                    for fe in _field_errors(e, prefix)]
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
        extras = list(itertools.islice((k for k in err.instance if k not in allowed), MAX_ERRORS))
        if extras:
            msg = f"unknown field (expected one of {sorted(allowed)})"
            return [FieldError(pointer_of([*path, k], prefix), msg) for k in extras]
    if err.validator == "type" and err.message != "must be finite":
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
