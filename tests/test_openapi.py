"""web_assets/openapi.json is a sound OpenAPI 3.1 document, the server's routes match it,
and validation against it gives pointers that name real places in the request."""

from __future__ import annotations

import copy
import json

import jsonschema
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_http_common import NARROW_GAP, SIMPLE, scenario_requests

import planner_core as pc
from server.api import ApiServer, OpenApi
from server.api._strict_json import escape_pointer_token


@pytest.fixture(scope="module")
def api():
    return OpenApi()


def _refs(node, out):
    if isinstance(node, dict):
        for k, v in node.items():
            if k == "$ref":
                out.append(v)
            else:
                _refs(v, out)
    elif isinstance(node, list):
        for v in node:
            _refs(v, out)
    return out


def _resolve(doc, ref: str):
    assert ref.startswith("#/"), ref
    node = doc
    for tok in ref[2:].split("/"):
        node = node[tok.replace("~1", "/").replace("~0", "~")]
    return node


def test_document_shape(api):
    doc = api.document
    assert doc["openapi"].startswith("3.1.")
    assert doc["info"]["title"] and doc["info"]["version"]
    for ref in _refs(doc, []):
        _resolve(doc, ref)  # every $ref resolves
    for schema in doc["components"]["schemas"].values():
        jsonschema.Draft202012Validator.check_schema(schema)
    for path, item in doc["paths"].items():
        for method, op in item.items():
            assert "responses" in op and op["summary"], (path, method)
            for code, resp in op["responses"].items():
                content = resp.get("content", {})
                if code[0] in "45" and (path, code) != ("/readyz", "503"):
                    # Every documented error is an RFC 9457 problem document.
                    assert list(content) == ["application/problem+json"], (path, code)
                    assert content["application/problem+json"]["schema"]["$ref"].endswith("/Problem")


def test_routes_match_the_document(api):
    documented = set(api.document["paths"])
    served = set(ApiServer.ROUTES) - {"/index.html"}
    assert documented == served
    for path, route in ApiServer.ROUTES.items():
        if path in api.document["paths"]:
            methods = {m.upper() for m in api.document["paths"][path]}
            assert methods <= set(route.methods), path


def test_examples_and_scenarios_validate(api):
    example = api.document["paths"]["/v1/plan"]["post"]["requestBody"]["content"]["application/json"]["example"]
    assert api.errors("PlanRequest", example) == []
    assert api.errors("PlanRequest", NARROW_GAP) == []
    assert api.errors("PlanRequest", SIMPLE) == []
    for name, req in scenario_requests().items():
        assert api.errors("PlanRequest", req) == [], name
        assert api.errors("SimulateRequest", req) == [], name


def test_limits_agree_with_the_planner(api):
    wp = api.document["components"]["schemas"]["PlanRequest"]["properties"]["waypoints"]
    assert wp["maxItems"] == pc.MAX_WAYPOINTS == api.limits["max_waypoints"]
    from server.api import MAX_SAMPLES

    assert api.limits["max_samples"] == MAX_SAMPLES
    enum = api.document["components"]["schemas"]["PlanOptions"]["properties"]["velocity_constraint"]["enum"]
    assert set(enum) == {v.value for v in pc.VelocityConstraint}


def _exists(instance, pointer: str) -> bool:
    """Whether the pointer names a value in ``instance``, or a missing member of an object in it."""
    if pointer == "":
        return True
    node = instance
    toks = [t.replace("~1", "/").replace("~0", "~") for t in pointer[1:].split("/")]
    for i, tok in enumerate(toks):
        last = i == len(toks) - 1
        if isinstance(node, dict):
            if tok not in node:
                return last  # a required member that is missing
            node = node[tok]
        elif isinstance(node, list):
            if not tok.isdigit() or int(tok) >= len(node):
                return False
            node = node[int(tok)]
        else:
            return False
    return True


_json_leaf = st.one_of(
    st.none(), st.booleans(), st.integers(-10**6, 10**6),
    st.floats(allow_nan=False, allow_infinity=False, width=64), st.text(max_size=5),
)


@st.composite
def _mutated(draw):
    """A valid request with one value somewhere replaced by arbitrary JSON."""
    req = copy.deepcopy(draw(st.sampled_from([NARROW_GAP, SIMPLE])))
    paths = []

    def walk(node, path):
        paths.append(path)
        if isinstance(node, dict):
            for k, v in node.items():
                walk(v, [*path, k])
        elif isinstance(node, list):
            for i, v in enumerate(node):
                walk(v, [*path, i])

    walk(req, [])
    path = draw(st.sampled_from(paths[1:]))
    value = draw(st.one_of(_json_leaf, st.lists(_json_leaf, max_size=3),
                           st.dictionaries(st.text(max_size=4), _json_leaf, max_size=2)))
    node = req
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    return req


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
@given(_mutated())
def test_validation_pointers_name_real_places(req):
    api = _API
    errors = api.errors("PlanRequest", req)
    if not errors:
        try:
            pc.PlanRequest.from_dict(req)
        except pc.RequestError as err:
            errors = list(err.errors)
    for e in errors:
        assert e.message
        assert _exists(req, e.pointer), (e, json.dumps(req))


_API = OpenApi()


def test_pointer_escaping():
    assert escape_pointer_token("a/b~c") == "a~1b~0c"
    errs = _API.errors("PlanRequest", {**SIMPLE, "a/b": 1})
    assert [e.pointer for e in errs] == ["/a~1b"]


def test_the_shipped_document_is_the_generated_one():
    """web_assets/openapi.json is what ``python -m server.api._generate_openapi`` writes from
    its two sources (the HTTP parts and planner_core's contract), and what the server serves."""
    from server.api._schema import GENERATED, generated_document, render

    text = render(generated_document())
    assert GENERATED.read_text(encoding="utf-8") == text, "stale: run python -m server.api._generate_openapi"
    assert OpenApi().raw_bytes == text.encode()
