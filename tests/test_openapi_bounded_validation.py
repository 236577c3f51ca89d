"""Bounded validation over HTTP (issue 14 item 4): against the real server, the largest valid
warm start is planned, and hostile bodies within the size cap that pass the parser's size
bounds (every array within its ``maxItems``) are rejected by the schema naming the field,
with a bounded number of errors. Their CPU cost is measured by
``tests/bench/bench_http.py --suite hostile`` (docs/service.md), not asserted here."""

from __future__ import annotations

import json

import pytest
from test_http_common import ServerProcess, largest_valid_body, schema_hostile_bodies


@pytest.fixture(scope="module")
def server():
    srv = ServerProcess(workers=1).start()
    yield srv
    assert srv.stop() == 0
    assert "Traceback" not in "\n".join(srv.lines)


def _post(server, body: bytes, rid: str):
    st, _, raw = server.request("POST", "/v1/plan", body,
                                headers={"Content-Type": "application/json", "X-Request-Id": rid})
    return st, json.loads(raw), server.access_record(rid)["timings_ms"]


@pytest.mark.parametrize("padded", [False, True], ids=["warm start", "whole previous response of 1 MB"])
def test_the_largest_valid_warm_start_is_planned(server, padded):
    body = largest_valid_body(padded)
    assert len(body) <= 1 << 20
    st, doc, t = _post(server, body, f"largest-warm-start-{padded}")
    assert st == 200, doc
    # a warm start from another plan is a hint only: ignored, and said so
    assert any(w.startswith("previous: not used") for w in doc["diagnostics"]["warnings"]), doc["diagnostics"]
    print(f"\nlargest valid warm start ({len(body) / 1e3:.0f} kB): parse + checks {t['check_cpu']:.1f} ms CPU")


@pytest.mark.parametrize("case", sorted(schema_hostile_bodies()))
def test_a_hostile_body_is_rejected_naming_the_field(server, case):
    body, pointer = schema_hostile_bodies()[case]
    assert len(body) <= 1 << 20  # within the size cap: the schema, not the cap, rejects it
    st, doc, t = _post(server, body, "bounded-" + case.replace(" ", "-").replace(",", ""))
    assert st == 400, doc
    assert doc["type"] == "urn:cmd-planner:invalid_request"
    assert doc["errors"][0]["pointer"] == pointer, doc["errors"][:3]
    assert 1 <= len(doc["errors"]) <= 20
    assert len(raw := json.dumps(doc)) < 20_000, len(raw)  # no message echoes the instance
    print(f"\n{case} ({len(body) / 1e6:.2f} MB): 400 at {pointer}, parse + checks {t['check_cpu']:.1f} ms CPU")
    assert server.request("GET", "/healthz")[0] == 200
