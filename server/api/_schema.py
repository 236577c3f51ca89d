"""Request validation against ``web_assets/openapi.json``, the single source of truth.

The OpenAPI 3.1 document's ``components/schemas`` are JSON Schema 2020-12; they are
compiled once with :mod:`jsonschema` and every request body is checked against them
(a compiled yes/no check, :mod:`._schema_fast`, goes first; jsonschema runs only for a
body it rejects, to name the errors). Errors come back as :class:`planner_core.FieldError` with RFC 6901 pointers.
"""

from __future__ import annotations

import json
import pathlib
from functools import cached_property
from typing import Any

import jsonschema
from jsonschema.exceptions import ValidationError
from referencing import Registry, Resource
from referencing.jsonschema import DRAFT202012

import web_assets
from planner_core import FieldError

from ._schema_fast import Check, UnsupportedSchemaError, compile_check
from ._strict_json import pointer_of

WEB_ASSETS = web_assets.directory()
"""Directory of the served static files (the OpenAPI document and the doc page)."""

_DOC_URI = "urn:cmd-planner:openapi"


class OpenApi:
    """The loaded OpenAPI document and validators for its component schemas."""

    def __init__(self, path: pathlib.Path = WEB_ASSETS / "openapi.json"):
        self.path = path
        self.raw_bytes: bytes = path.read_bytes()
        self.document: dict = json.loads(self.raw_bytes)
        resource = Resource.from_contents(self.document, default_specification=DRAFT202012)
        self._registry = Registry().with_resource(_DOC_URI, resource)
        self._validators: dict[str, jsonschema.Draft202012Validator] = {}
        self._checks: dict[str, Check | None] = {}
        for name in self.document["components"]["schemas"]:
            schema = {"$ref": f"{_DOC_URI}#/components/schemas/{name}"}
            self._validators[name] = jsonschema.Draft202012Validator(
                schema, registry=self._registry, format_checker=None
            )
            try:
                self._checks[name] = compile_check(self.document, {"$ref": f"#/components/schemas/{name}"})
            except UnsupportedSchemaError:  # jsonschema alone, as before
                self._checks[name] = None

    @cached_property
    def limits(self) -> dict:
        """The server limits advertised under ``x-limits``."""
        return dict(self.document.get("x-limits", {}))

    def validator(self, schema_name: str) -> jsonschema.Draft202012Validator:
        return self._validators[schema_name]

    def fast_check(self, schema_name: str) -> Check | None:
        """The compiled yes/no check of ``schema_name`` (None: the schema needs jsonschema)."""
        return self._checks[schema_name]

    def errors(self, schema_name: str, instance: Any, *, limit: int = 20) -> list[FieldError]:
        """Every schema violation of ``instance`` (up to ``limit``), most specific first."""
        check = self._checks[schema_name]
        if check is not None and check(instance):  # ~30 us instead of jsonschema's ~700 us
            return []
        out: list[FieldError] = []
        seen: set[tuple[str, str]] = set()
        errors = sorted(
            self._validators[schema_name].iter_errors(instance),
            key=lambda e: (list(map(str, e.absolute_path)), e.validator),
        )
        for err in errors:
            for fe in _field_errors(err):
                key = (fe.pointer, fe.message)
                if key not in seen:
                    seen.add(key)
                    out.append(fe)
            if len(out) >= limit:
                break
        return out


def _field_errors(err: ValidationError) -> list[FieldError]:
    path = list(err.absolute_path)
    if err.validator in ("oneOf", "anyOf") and err.context:
        # Report the branch that got furthest rather than "is not valid under any".
        best = max(err.context, key=lambda e: (len(e.absolute_path), e.validator != "type"))
        if best.validator != "type" or len(best.absolute_path) > len(err.absolute_path):
            return _field_errors(best)
        types: list[str] = []
        for e in err.context:
            if e.validator == "type":
                types += e.validator_value if isinstance(e.validator_value, list) else [e.validator_value]
        if types:
            want = " or ".join(dict.fromkeys(types))
            return [FieldError(pointer_of(path), f"must be {want}, got {_json_type(err.instance)}")]
    if err.validator == "required":
        missing = [p for p in err.validator_value if isinstance(err.instance, dict) and p not in err.instance]
        return [FieldError(pointer_of([*path, p]), "is required") for p in missing] or [
            FieldError(pointer_of(path), err.message)
        ]
    if err.validator in ("additionalProperties", "unevaluatedProperties") and isinstance(err.instance, dict):
        allowed = set((err.schema.get("properties") or {}).keys())
        extras = [k for k in err.instance if k not in allowed]
        if extras:
            return [
                FieldError(pointer_of([*path, k]), f"unknown field (expected one of {sorted(allowed)})")
                for k in extras
            ]
    if err.validator == "type":
        want = err.validator_value
        want_s = " or ".join(want) if isinstance(want, list) else want
        got = _json_type(err.instance)
        return [FieldError(pointer_of(path), f"must be {want_s}, got {got}")]
    return [FieldError(pointer_of(path), _short(err))]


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
    v = err.validator
    val = err.validator_value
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
