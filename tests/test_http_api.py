"""Every endpoint's happy path against a real server, and the paper's scenarios over HTTP."""

from __future__ import annotations

import itertools
import json
import re

import numpy as np
import pytest
from test_http_common import NARROW_GAP, ServerProcess, scenario_requests

import planner_core
from server.api import OpenApi
from server.api._problem import dumps

pytestmark = pytest.mark.skipif(not hasattr(planner_core, "plan"), reason="planner_core.plan not available yet")


@pytest.fixture(scope="module")
def server():
    srv = ServerProcess(workers=2).start()
    yield srv
    assert srv.stop() == 0


@pytest.fixture(scope="module")
def openapi():
    return OpenApi()


def _conforms(openapi: OpenApi, schema: str, obj) -> None:
    errors = openapi.errors(schema, obj)
    assert not errors, errors


def test_healthz_readyz(server, openapi):
    st, h, body = server.request("GET", "/healthz")
    assert st == 200 and h["content-type"] == "application/json"
    assert json.loads(body)["status"] == "alive"
    st, h, body = server.request("GET", "/readyz")
    ready = json.loads(body)
    assert st == 200 and ready["status"] == "ready" and ready["workers_ready"] == ready["workers"] == 2
    _conforms(openapi, "Health", ready)


def test_openapi_served_is_the_file(server, openapi):
    st, h, body = server.request("GET", "/openapi.json")
    assert st == 200 and h["content-type"].startswith("application/json")
    assert body == openapi.raw_bytes
    assert json.loads(body)["openapi"].startswith("3.1")


def test_doc_page(server):
    st, h, body = server.request("GET", "/")
    assert st == 200 and h["content-type"].startswith("text/html")
    html = body.decode()
    assert "curl" in html and "/v1/plan" in html and "/openapi.json" in html
    # Offline: nothing is fetched from elsewhere (no external scripts, styles or fonts).
    assert "src=" not in html and "<link" not in html and "@import" not in html
    assert "{{VISER_URL}}" not in html


def test_head_has_no_body(server):
    conn = server.connection()
    conn.request("HEAD", "/healthz")
    resp = conn.getresponse()
    assert resp.status == 200 and int(resp.getheader("Content-Length")) > 0
    assert resp.read() == b""
    conn.close()


def test_robot(server, openapi):
    st, _, body = server.request("GET", "/v1/robot")
    assert st == 200
    robot = json.loads(body)
    _conforms(openapi, "Robot", robot)
    assert robot["axes"] == ["S1", "S2", "S3"]
    expected = json.loads(json.dumps(planner_core.default_model().describe(), default=lambda o: o.tolist()))
    assert robot["available"] is True
    assert robot["model"] == expected


def _check_plan(resp: dict, request: dict) -> None:
    """The response against the contract, checked independently of the planner's code."""
    n_wp = len(request["waypoints"])
    assert resp["status"] == "ok"
    T = resp["duration"]
    wt = resp["waypoint_times"]
    assert len(wt) == n_wp and wt[0] == pytest.approx(0.0) and wt[-1] == pytest.approx(T)
    assert all(b > a for a, b in itertools.pairwise(wt))
    assert resp["flat"]["axes"] == ["S1", "S2", "S3"]
    t = np.asarray(resp["samples"]["t"])
    pos = np.asarray(resp["samples"]["flat"]["position"])
    vel = np.asarray(resp["samples"]["flat"]["velocity"])
    assert pos.shape == (len(t), 3) and vel.shape == (len(t), 3)
    rate = request.get("options", {}).get("sample_rate", 100)
    assert t[0] == pytest.approx(0.0) and t[-1] == pytest.approx(T, abs=1.0 / rate + 1e-9)
    for axis, pieces in enumerate(resp["flat"]["pieces"]):
        # Pieces cover [0, T] without gaps; evaluating them ourselves reproduces the samples.
        assert pieces[0]["t0"] == pytest.approx(0.0)
        for a, b in itertools.pairwise(pieces):
            assert b["t0"] == pytest.approx(a["t0"] + a["duration"], abs=1e-9)
        assert pieces[-1]["t0"] + pieces[-1]["duration"] == pytest.approx(T, abs=1e-9)
        starts = np.array([p["t0"] for p in pieces])
        for k in range(0, len(t), max(1, len(t) // 25)):
            i = max(0, int(np.searchsorted(starts, t[k], side="right")) - 1)
            c = np.asarray(pieces[i]["coeffs"])
            tau = t[k] - pieces[i]["t0"]
            assert np.polyval(c[::-1], tau) == pytest.approx(pos[k, axis], abs=1e-6)
            dc = c[1:] * np.arange(1, len(c))
            assert np.polyval(dc[::-1], tau) == pytest.approx(vel[k, axis], abs=1e-6)
    # Waypoints are passed at their times.
    for wp, tw in zip(request["waypoints"], wt, strict=True):
        k = int(np.argmin(np.abs(t - tw)))
        if abs(t[k] - tw) < 1e-9:
            assert pos[k, 0] == pytest.approx(wp["x"], abs=1e-4)
            assert pos[k, 1] == pytest.approx(wp["y"], abs=1e-4)


def test_plan_narrow_gap_matches_in_process(server, openapi):
    st, h, body = server.request("POST", "/v1/plan", NARROW_GAP, headers={"X-Request-Id": "narrow-gap-1"})
    assert st == 200, body[:500]
    assert h["content-type"] == "application/json" and h["x-request-id"] == "narrow-gap-1"
    resp = json.loads(body)
    _conforms(openapi, "PlanResponse", resp)
    _check_plan(resp, NARROW_GAP)
    local = planner_core.plan(NARROW_GAP)
    assert resp["duration"] == pytest.approx(local.duration, rel=1e-6)
    np.testing.assert_allclose(resp["waypoint_times"], local.waypoint_times, rtol=1e-6, atol=1e-9)
    # Access log: the same request id, with per-stage timings.
    rec = server.access_record("narrow-gap-1")
    assert rec["status"] == 200 and rec["path"] == "/v1/plan" and rec["outcome"] == "ok"
    for stage in ("read", "parse", "validate", "queue", "solve", "total"):
        assert stage in rec["timings_ms"], rec
    assert rec["timings_ms"]["total"] >= rec["timings_ms"]["solve"]


@pytest.mark.parametrize("name", sorted(scenario_requests()))
def test_paper_scenarios_over_http(server, openapi, name):
    request = scenario_requests()[name]
    st, _, body = server.request("POST", "/v1/plan", request)
    resp = json.loads(body)
    if st != 200:  # a scenario the planner cannot do must still be a well-formed problem
        _conforms(openapi, "Problem", resp)
        pytest.fail(f"{name}: HTTP {st} {resp.get('detail')}")
    _conforms(openapi, "PlanResponse", resp)
    _check_plan(resp, request)


_TIMINGS = re.compile(rb'"timings_ms":\{[^{}]*\}')


@pytest.mark.parametrize("name", sorted(scenario_requests()))
def test_http_body_is_the_planners_json_byte_for_byte(server, name):
    """The transport (solver process, answer frame, HTTP) changes no byte of a plan: the
    body equals the in-process plan's encoding, timing fields aside."""
    request = scenario_requests()[name]
    st, _, body = server.request("POST", "/v1/plan", request)
    assert st == 200, body[:300]
    local = dumps(planner_core.plan(request).to_json())
    assert _TIMINGS.search(body) is not None  # the masking below does mask something
    assert _TIMINGS.sub(b"", body) == _TIMINGS.sub(b"", local)


def test_generated_request_id_and_keepalive(server):
    conn = server.connection()
    ids = []
    for _ in range(3):
        conn.request("GET", "/healthz")
        r = conn.getresponse()
        r.read()
        assert r.status == 200 and r.getheader("Connection") == "keep-alive"
        ids.append(r.getheader("X-Request-Id"))
    conn.close()
    assert len(set(ids)) == 3 and all(len(i) == 32 for i in ids)
    # An unsafe client id is replaced, not echoed.
    st, h, _ = server.request("GET", "/healthz", headers={"X-Request-Id": "bad id\twith spaces"})
    assert st == 200 and h["x-request-id"] != "bad id\twith spaces"


def test_simulate(server, openapi):
    st, h, body = server.request("POST", "/v1/simulate", NARROW_GAP)
    obj = json.loads(body)
    if not hasattr(planner_core, "simulate"):
        assert st == 501 and h["content-type"] == "application/problem+json"
        _conforms(openapi, "Problem", obj)
        return
    assert st == 200, obj
    _conforms(openapi, "SimulateResponse", obj)
    _check_plan(obj, NARROW_GAP)
    assert isinstance(obj["simulation"], dict) and obj["simulation"]


def test_simulate_bad_option_names_the_field(server):
    if not hasattr(planner_core, "simulate"):
        pytest.skip("no simulator in this build")
    st, _, body = server.request("POST", "/v1/simulate", {**NARROW_GAP, "simulation": {"sim_rate_hz": -5}})
    doc = json.loads(body)
    assert st == 400, doc
    assert any(e["pointer"].startswith("/simulation") for e in doc["errors"]), doc


def test_metrics(server):
    server.request("GET", "/healthz")
    st, h, body = server.request("GET", "/metrics")
    assert st == 200 and h["content-type"].startswith("text/plain")
    text = body.decode()
    assert 'cmd_planner_http_requests_total{route="/healthz",method="GET",status="200"}' in text
    assert "cmd_planner_http_request_duration_seconds_bucket" in text
    assert "cmd_planner_queue_depth 0" in text
    assert "cmd_planner_workers_ready 2" in text
    # Every sample line parses as "name{labels} value".
    for line in text.splitlines():
        if line and not line.startswith("#"):
            name, value = line.rsplit(" ", 1)
            float(value)
            assert name.startswith("cmd_planner_")


def test_the_latency_histogram_is_cumulative():
    """Each observation lands in one bucket and the rendered buckets are cumulative (``le``
    counts every observation at or below its bound, a bound itself included); one past the
    last bound is only in ``+Inf``."""
    from server.api._metrics import LATENCY_BUCKETS_S, Metrics

    m = Metrics()
    seconds = [0.0005, 0.001, 0.003, 0.003, 0.2, 31.0]
    for s in seconds:
        m.observe_request("/v1/plan", "POST", 200, s)
    got = dict(re.findall(r'duration_seconds_bucket\{route="/v1/plan",le="([^"]+)"\} (\d+)', m.render()))
    for b in LATENCY_BUCKETS_S:
        assert int(got[repr(b)]) == sum(1 for s in seconds if s <= b), (b, got)
    assert int(got["+Inf"]) == len(seconds)


def test_previous_warm_start_over_http(server, openapi):
    """A response's warm_start sent back as `previous` replans the same optimum; one from
    another segment count is ignored with a warning; a malformed one is a 400 naming the field."""
    req = {**NARROW_GAP, "options": {**NARROW_GAP.get("options", {}), "sample_rate": 20}}
    st, _, body = server.request("POST", "/v1/plan", req)
    assert st == 200
    first = json.loads(body)
    _conforms(openapi, "WarmStart", first["warm_start"])
    nudged = json.loads(json.dumps(req))
    nudged["waypoints"][1]["x"] += 0.01
    st, _, cold_body = server.request("POST", "/v1/plan", nudged)
    cold = json.loads(cold_body)
    st, _, body = server.request("POST", "/v1/plan", {**nudged, "previous": first["warm_start"]})
    assert st == 200, body[:400]
    warm = json.loads(body)
    _conforms(openapi, "PlanResponse", warm)
    assert warm["diagnostics"]["certified"] and not warm["diagnostics"]["warnings"]
    assert warm["duration"] == pytest.approx(cold["duration"], rel=1e-4)
    # the whole previous response works too
    st, _, body = server.request("POST", "/v1/plan", {**nudged, "previous": first})
    assert st == 200 and json.loads(body)["duration"] == pytest.approx(cold["duration"], rel=1e-4)
    # another segment count: planned cold, with a warning
    shorter = {**nudged, "waypoints": nudged["waypoints"][:-1], "previous": first["warm_start"]}
    st, _, body = server.request("POST", "/v1/plan", shorter)
    assert st == 200
    assert any(w.startswith("previous: not used") for w in json.loads(body)["diagnostics"]["warnings"])
    # malformed
    bad = json.loads(json.dumps(first["warm_start"]))
    bad["allocation"]["x"][0] = "fast"
    st, h, body = server.request("POST", "/v1/plan", {**nudged, "previous": bad})
    assert st == 400 and h["content-type"] == "application/problem+json"
    pointers = [e["pointer"] for e in json.loads(body)["errors"]]
    assert any(p.startswith("/previous") for p in pointers), pointers


def test_base64_samples_over_http(server, openapi):
    """``sample_encoding: base64`` (issue 15): the same plan, its samples packed; unpacked
    they equal the default response's lists bit for bit, and the body is smaller."""
    from planner_core.contract._result import unpack_f64

    st, _, body_lists = server.request("POST", "/v1/plan", NARROW_GAP)
    st2, h, body_packed = server.request("POST", "/v1/plan", {**NARROW_GAP, "sample_encoding": "base64"})
    assert st == st2 == 200 and h["content-type"] == "application/json"
    a, b = json.loads(body_lists), json.loads(body_packed)
    _conforms(openapi, "PlanResponse", b)
    assert b["duration"] == a["duration"] and b["waypoint_times"] == a["waypoint_times"] and b["flat"] == a["flat"]
    sa, sb = a["samples"], b["samples"]
    assert sb["encoding"] == "base64-f64le" and sb["count"] == len(sa["t"])
    assert np.array_equal(unpack_f64(sb["t"]), np.array(sa["t"]))
    for k, rows in sa["flat"].items():
        assert np.array_equal(unpack_f64(sb["flat"][k], 3), np.array(rows)), k
    for k, col in sa["state"].items():
        assert np.array_equal(unpack_f64(sb["state"][k]), np.array(col)), k
    assert np.array_equal(unpack_f64(sb["torque"], sb["torque_columns"]), np.array(sa["torque"]))
    assert len(body_packed) < 0.75 * len(body_lists)
    # simulate packs the plan's samples the same way; a bad value is a 400 naming the field
    st, _, body = server.request("POST", "/v1/simulate", {**NARROW_GAP, "sample_encoding": "base64"})
    assert st == 200 and json.loads(body)["samples"]["encoding"] == "base64-f64le"
    st, _, body = server.request("POST", "/v1/plan", {**NARROW_GAP, "sample_encoding": "floats"})
    assert st == 400 and json.loads(body)["errors"][0]["pointer"] == "/sample_encoding"
