"""The served OpenAPI document: the HTTP layer's own parts (``web_assets/openapi_http.json``:
paths, the problem document, health, robot) with the request and response contract of
:mod:`planner_core` (its JSON Schema, one source of truth) as ``components/schemas``.

The server composes it at start-up, so what it serves is what it validates with. The shipped
``web_assets/openapi.json`` is the same document written out for readers and tools;
regenerate it after changing either source (tests/test_openapi.py checks it is current)::

    python -m server.api._generate_openapi          # writes web_assets/openapi.json
    python -m server.api._generate_openapi --check  # exit 1 if it is stale

Request bodies are validated by planner_core itself (``PlanRequest.from_dict``,
``SimulationOptions.from_dict``); :meth:`OpenApi.errors` gives the same errors for any
component, for tests and tools.
"""

from __future__ import annotations

import itertools
import json
import pathlib
from functools import cached_property
from typing import Any

import jsonschema
from referencing import Registry, Resource
from referencing.jsonschema import DRAFT202012

import planner_core
import web_assets
from planner_core import FieldError

from ._strict_json import pointer_of

WEB_ASSETS = web_assets.directory()
"""Directory of the served static files (the OpenAPI document and the doc page)."""

HTTP_PARTS = WEB_ASSETS / "openapi_http.json"
"""The HTTP layer's own part of the document (hand-written)."""

GENERATED = WEB_ASSETS / "openapi.json"
"""The composed document as shipped (written by ``server.api._generate_openapi``)."""

_DOC_URI = "urn:cmd-planner:openapi"


def _as_component(node: Any) -> Any:
    """A contract definition with its ``#/$defs/`` references pointing into the components."""
    if isinstance(node, dict):
        return {k: (v.replace("#/$defs/", "#/components/schemas/") if k == "$ref" and isinstance(v, str)
                    else _as_component(v)) for k, v in node.items()}
    if isinstance(node, list):
        return [_as_component(v) for v in node]
    return node


def compose(http_document: dict, contract: dict) -> dict:
    """The OpenAPI document: the HTTP parts plus the contract's definitions and limits."""
    doc = json.loads(json.dumps(http_document))
    components = doc.setdefault("components", {})
    own = components.get("schemas", {})
    components["schemas"] = {**{name: _as_component(d) for name, d in contract["$defs"].items()}, **own}
    doc["x-limits"] = {**doc.get("x-limits", {}), **contract["x-limits"]}
    return doc


def render(document: dict) -> str:
    """The document as written to ``web_assets/openapi.json`` (and served)."""
    return json.dumps(document, ensure_ascii=False, indent=2) + "\n"


def generated_document(http_parts: pathlib.Path = HTTP_PARTS) -> dict:
    """The HTTP parts composed with planner_core's contract."""
    return compose(json.loads(http_parts.read_bytes()), planner_core.contract_schema())


class OpenApi:
    """The composed OpenAPI document and validators for its component schemas."""

    def __init__(self, path: pathlib.Path = HTTP_PARTS):
        self.path = path
        contract = planner_core.contract_schema()
        self._contract_names = frozenset(contract["$defs"])
        self.document: dict = compose(json.loads(path.read_bytes()), contract)
        self.raw_bytes: bytes = render(self.document).encode()
        resource = Resource.from_contents(self.document, default_specification=DRAFT202012)
        self._registry = Registry().with_resource(_DOC_URI, resource)
        self._validators: dict[str, jsonschema.Draft202012Validator] = {}
        for name in self.document["components"]["schemas"]:
            schema = {"$ref": f"{_DOC_URI}#/components/schemas/{name}"}
            self._validators[name] = jsonschema.Draft202012Validator(
                schema, registry=self._registry, format_checker=None
            )

    @cached_property
    def limits(self) -> dict:
        """The server limits advertised under ``x-limits``."""
        return dict(self.document.get("x-limits", {}))

    def validator(self, schema_name: str) -> jsonschema.Draft202012Validator:
        return self._validators[schema_name]

    def errors(self, schema_name: str, instance: Any, *, limit: int = 20) -> list[FieldError]:
        """Violations of ``instance`` (at most ``limit``): the contract's own messages for its
        definitions, jsonschema's for the HTTP layer's."""
        if schema_name in self._contract_names:
            return planner_core.schema_errors(schema_name, instance, limit=limit)
        return [FieldError(pointer_of(list(e.absolute_path)), e.message)
                for e in itertools.islice(self._validators[schema_name].iter_errors(instance), limit)]

