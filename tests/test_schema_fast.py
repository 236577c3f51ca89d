"""The compiled schema check (server/api/_schema_fast.py) against jsonschema, the
independent reference: the same valid/invalid answer on every instance."""

from __future__ import annotations

import copy
import json
import random

import pytest

from server.api import OpenApi
from server.api._schema_fast import UnsupportedSchemaError, compile_check, equal
from tests._scenarios import SCENARIOS


@pytest.fixture(scope="module")
def openapi() -> OpenApi:
    return OpenApi()


def _bounds(node, out: set) -> set:
    """Every numeric bound in the document, the values where a check flips."""
    if isinstance(node, dict):
        for k, v in node.items():
            if k in ("minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum") and isinstance(v, (int, float)):
                out.add(v)
            _bounds(v, out)
    elif isinstance(node, list):
        for v in node:
            _bounds(v, out)
    return out


def _paths(node, prefix=()):
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, (*prefix, i))


def _mutate(doc, rng: random.Random, pool: list):
    doc = copy.deepcopy(doc)
    paths = list(_paths(doc))
    path = rng.choice(paths)
    parent = None
    node = doc
    for p in path:
        parent, node = node, node[p]
    op = rng.random()
    if not path:
        return rng.choice(pool) if op < 0.1 else doc
    key = path[-1]
    if op < 0.45:
        parent[key] = copy.deepcopy(rng.choice(pool))
    elif op < 0.6 and isinstance(node, (int, float)) and not isinstance(node, bool):
        parent[key] = node + rng.choice([-1, 1]) * rng.choice([1e-12, 1e-3, 1.0, 1e3])
    elif op < 0.7:
        del parent[key]
    elif op < 0.8 and isinstance(parent, list):
        parent.extend(copy.deepcopy(parent[key]) for _ in range(rng.choice([1, 10, 70])))
    elif op < 0.9 and isinstance(parent, dict):
        parent[rng.choice(["extra", "x", "yaw", "speed", "options", "velocity"])] = copy.deepcopy(rng.choice(pool))
    elif isinstance(node, dict) and node:
        del node[rng.choice(list(node))]
    else:
        parent[key] = float(node) if isinstance(node, int) and not isinstance(node, bool) else node
    return doc


def _pool(openapi: OpenApi) -> list:
    b = sorted(_bounds(openapi.document, set()))
    near = [x + d for x in b for d in (0, -1e-9 * max(1, abs(x)), 1e-9 * max(1, abs(x)))]
    return [True, False, None, 0, 1, -1, 1.0, 2.0, 2.5, "", "box", "none", "monotone", "clarabel", "cvxpy",
            "guaranteed", "x", [], {}, [0.0, 0.0, 0.0], [1, 2], {"x": 0}, {"x": 0, "y": 0}, *near]


def test_every_component_schema_compiles(openapi):
    """The fast path is in use for every schema (a keyword the compiler lacks fails here)."""
    missing = [n for n in openapi.document["components"]["schemas"] if openapi.fast_check(n) is None]
    assert missing == []


@pytest.mark.parametrize("schema_name", ["PlanRequest", "SimulateRequest"])
def test_agrees_with_jsonschema_on_mutated_requests(openapi, schema_name):
    seeds = [json.loads(p.read_text())["request"] for p in sorted(SCENARIOS.glob("*.json"))]
    seeds = [s for s in seeds if s]
    if schema_name == "SimulateRequest":
        seeds = [{**s, "simulation": {"dt": 0.001}} for s in seeds] + seeds
    rng = random.Random(14)
    pool = _pool(openapi)
    fast = openapi.fast_check(schema_name)
    ref = openapi.validator(schema_name)
    counts = {True: 0, False: 0}
    for i in range(3000):
        inst = rng.choice(seeds)
        for _ in range(rng.choice([0, 1, 1, 2, 3])):
            inst = _mutate(inst, rng, pool)
        want = ref.is_valid(inst)
        assert fast(inst) == want, (i, json.dumps(inst)[:600])
        counts[want] += 1
    assert counts[True] > 300 and counts[False] > 300, counts  # both answers are exercised


def test_agrees_with_jsonschema_on_a_real_response(openapi):
    import planner_core

    narrow = json.loads((SCENARIOS / "narrow_gap.json").read_text())["request"]
    doc = json.loads(json.dumps(planner_core.plan(narrow).to_json()))
    rng = random.Random(15)
    pool = _pool(openapi)
    fast, ref = openapi.fast_check("PlanResponse"), openapi.validator("PlanResponse")
    assert fast(doc) and ref.is_valid(doc)
    for i in range(150):
        inst = _mutate(doc, rng, pool)
        assert fast(inst) == ref.is_valid(inst), i


@pytest.mark.parametrize(("schema", "instance", "valid"), [
    ({"type": "number"}, True, False),  # a boolean is not a number
    ({"type": "integer"}, 1.0, True),  # 1.0 is an integer (Draft 6 onwards)
    ({"type": "integer"}, 1.5, False),
    ({"enum": [1, "a"]}, True, False),
    ({"enum": [1, "a"]}, 1.0, True),
    ({"const": [1, {"a": False}]}, [1.0, {"a": False}], True),
    ({"const": [1, {"a": False}]}, [1, {"a": 0}], False),
    ({"exclusiveMinimum": 0}, 0, False),
    ({"exclusiveMinimum": 0}, "a string", True),  # bounds apply to numbers only
    ({"minimum": 0, "maximum": 1}, 1, True),
    ({"prefixItems": [{"type": "string"}], "items": False}, ["a"], True),
    ({"prefixItems": [{"type": "string"}], "items": False}, ["a", 1], False),
    ({"oneOf": [{"type": "number"}, {"minimum": 0}]}, 3, False),  # both branches match
    ({"oneOf": [{"type": "number"}, {"minimum": 0}]}, "s", True),  # only the second
    ({"properties": {"a": {"type": "string"}}, "additionalProperties": False, "required": ["a"]}, {"a": "x"}, True),
    ({"properties": {"a": {"type": "string"}}, "additionalProperties": False}, {"a": "x", "b": 1}, False),
    ({"maxProperties": 1}, {"a": 1, "b": 2}, False),
    ({"minLength": 2, "maxLength": 3}, "éé", True),
    ({"not": {"type": "null"}}, None, False),
])
def test_keyword_semantics_match_jsonschema(schema, instance, valid):
    import jsonschema

    assert jsonschema.Draft202012Validator(schema).is_valid(instance) == valid  # the reference agrees
    assert compile_check({}, schema)(instance) == valid


def test_recursive_reference():
    doc = {"$defs": {"t": {"type": "object", "properties": {"kids": {"type": "array", "items": {"$ref": "#/$defs/t"}}},
                           "additionalProperties": False}}}
    check = compile_check(doc, {"$ref": "#/$defs/t"})
    assert check({"kids": [{"kids": []}, {}]})
    assert not check({"kids": [{"kids": [{"other": 1}]}]})


@pytest.mark.parametrize("schema", [{"pattern": "a+"}, {"patternProperties": {"a": {}}},
                                    {"unevaluatedProperties": False}, {"$ref": "other.json#/x"}])
def test_unsupported_keywords_are_refused(schema):
    with pytest.raises(UnsupportedSchemaError):
        compile_check({}, schema)


def test_equal_is_jsonschemas():
    assert equal(1, 1.0) and not equal(True, 1) and not equal(0, False) and not equal(None, 0)
    assert equal({"a": [1, "x"]}, {"a": [1.0, "x"]}) and not equal([1], [1, 1]) and not equal([], {})
