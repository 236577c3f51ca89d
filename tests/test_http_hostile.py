"""Hostile inputs against a real server: each gets the right 4xx with a problem+json body
naming the field, and the server stays healthy."""

from __future__ import annotations

import copy
import json
import socket
import threading
import time

import pytest
from test_http_common import NARROW_GAP, SIMPLE, ServerProcess, parse_response, post_raw, read_all

REQUEST_TIMEOUT_S = 1.5
IDLE_TIMEOUT_S = 1.0
MAX_CONNECTIONS = 6
MAX_BODY = 4096


@pytest.fixture(scope="module")
def server():
    srv = ServerProcess(
        "--request-timeout", str(REQUEST_TIMEOUT_S),
        "--idle-timeout", str(IDLE_TIMEOUT_S),
        "--max-connections", str(MAX_CONNECTIONS),
        "--max-body-bytes", str(MAX_BODY),
        workers=1,
    ).start()
    yield srv
    assert srv.stop() == 0
    text = "\n".join(srv.lines)
    assert "Traceback" not in text  # no stray tracebacks even in the server's own log


@pytest.fixture(autouse=True)
def still_healthy(server):
    yield
    st, _, _ = server.request("GET", "/healthz", timeout=10)
    assert st == 200


def _problem(status_expected: int, raw: bytes) -> dict:
    status, headers, body = parse_response(raw)
    assert status == status_expected, raw[:400]
    assert headers["content-type"] == "application/problem+json"
    assert headers.get("x-request-id")
    doc = json.loads(body)
    assert doc["status"] == status_expected and doc["type"].startswith("urn:cmd-planner:")
    assert doc["request_id"] == headers["x-request-id"]
    assert "Traceback" not in body.decode()
    return doc


def _post(server, body: bytes, ctype="application/json"):
    return server.request("POST", "/v1/plan", body, headers={"Content-Type": ctype})


def _pointers(doc: dict) -> list[str]:
    return [e["pointer"] for e in doc["errors"]]


# -- strict JSON ------------------------------------------------------------------------------

BAD_JSON = {
    "nan": (b'{"waypoints":[{"x":NaN,"y":0,"yaw":0},{"x":1,"y":0}]}', "/waypoints/0/x"),
    "infinity": (b'{"waypoints":[{"x":0,"y":0,"yaw":0},{"x":1,"y":-Infinity}]}', "/waypoints/1/y"),
    "overflow_float": (b'{"waypoints":[{"x":0,"y":0,"yaw":0},{"x":1e400,"y":0}]}', "/waypoints/1/x"),
    "overflow_int": (b'{"waypoints":[{"x":0,"y":0,"yaw":0},{"x":1,"y":0}],"limits":{"speed":' + b"9" * 400 + b"}}", "/limits/speed"),
    "duplicate_key": (b'{"waypoints":[{"x":0,"y":0,"yaw":0},{"x":1,"x":2,"y":0}]}', "/waypoints/1/x"),
    "duplicate_top": (b'{"waypoints":[],"waypoints":[{"x":0,"y":0,"yaw":0},{"x":1,"y":0}]}', "/waypoints"),
    # objects of scalars, and lists of them, are checked in bulk: the colons inside strings
    # must still be counted exactly, and an overflow found at its member
    "duplicate_key_colon_string": (b'{"waypoints":[{"x":0,"y":0,"yaw":0},{"x":1,"y":0,"yaw":1,"yaw":"a:b"}]}',
                                   "/waypoints/1/yaw"),
    "overflow_in_objects": (b'{"waypoints":[{"x":0,"y":0,"yaw":0},{"x":1,"y":0}],"z":[{"a":"s","b":1},{"c":1e400}]}',
                            "/z/1/c"),
    "overflow_mixed_members": (b'{"waypoints":[{"x":0,"y":0,"yaw":0},{"x":1,"y":0}],'
                               b'"options":{"solver":"a:b","timeout_ms":-1e400}}', "/options/timeout_ms"),
    "too_deep": (b'{"waypoints":[{"x":0,"y":0,"yaw":0},{"x":1,"y":0}],"options":{"durations":' + b"[" * 200 + b"]" * 200 + b"}}", "/options/durations" + "/0" * 30),  # the 33rd container
    "syntax": (b'{"waypoints": [', ""),
    "not_utf8": (b'{"waypoints": "\xff"}', ""),
    "trailing": (b'{"waypoints":[{"x":0,"y":0,"yaw":0},{"x":1,"y":0}]} {}', ""),
}


@pytest.mark.parametrize("case", sorted(BAD_JSON))
def test_strict_json(server, case):
    body, pointer = BAD_JSON[case]
    doc = _problem(400, server.raw(post_raw("/v1/plan", body)))
    assert doc["type"] == "urn:cmd-planner:invalid_json"
    assert _pointers(doc) == [pointer]


def _with(path: str, value, base=SIMPLE):
    req = copy.deepcopy(base)
    obj = req
    keys = path.strip("/").split("/")
    for k in keys[:-1]:
        obj = obj[int(k)] if isinstance(obj, list) else obj.setdefault(k, {})
    if isinstance(obj, list):
        obj[int(keys[-1])] = value
    else:
        obj[keys[-1]] = value
    return req


BAD_FIELDS = {
    "bool_for_number": (_with("/waypoints/1/x", True), "/waypoints/1/x"),
    "string_for_number": (_with("/limits/speed", "fast"), "/limits/speed"),
    "negative_speed": (_with("/limits/speed", -1.0), "/limits/speed"),
    "zero_yaw_rate": (_with("/limits/yaw_rate", 0), "/limits/yaw_rate"),
    "bool_in_vector": (_with("/start/velocity", [0, True, 0]), "/start/velocity/1"),
    "short_vector": (_with("/start/velocity", [0, 0]), "/start/velocity"),
    "unknown_field": (_with("/limits/sped", 1.0), "/limits/sped"),
    "unknown_top": (_with("/foo", 1), "/foo"),
    "missing_waypoints": ({"limits": {"speed": 1.0}}, "/waypoints"),
    "missing_y": (_with("/waypoints/1", {"x": 1.0}), "/waypoints/1/y"),
    "first_yaw_missing": (_with("/waypoints/0", {"x": 0, "y": 0}), "/waypoints/0/yaw"),
    "one_waypoint": (_with("/waypoints", [{"x": 0, "y": 0, "yaw": 0}]), "/waypoints"),
    "too_many_waypoints": (_with("/waypoints", [{"x": i * 0.1, "y": 0, "yaw": 0} for i in range(65)]), "/waypoints"),
    "huge_coordinate": (_with("/waypoints/1/x", 1e9), "/waypoints/1/x"),
    "bad_enum": (_with("/options/velocity_constraint", "fast"), "/options/velocity_constraint"),
    "sample_rate_cap": (_with("/options/sample_rate", 5000), "/options/sample_rate"),
    "sample_count_cap": (_with("/waypoints/1/x", 5000.0, _with("/options/sample_rate", 1000)), "/options/sample_rate"),
    # 100 m at 1 mm/s of base speed: at least 9·10⁴ s, refused before a worker plans it
    "base_speed_sample_count_cap": (_with("/limits/base_speed", 0.001, _with("/waypoints/1/x", 100.0,
                                          _with("/options/sample_rate", 1.0, _with("/options/velocity_constraint", "box")))),
                                    "/limits/base_speed"),
    "timeout_too_long": (_with("/options/timeout_ms", 3_600_000), "/options/timeout_ms"),
    "timeout_negative": (_with("/options/timeout_ms", -5), "/options/timeout_ms"),
    "duplicate_waypoint": (_with("/waypoints/1", {"x": 0, "y": 0, "yaw": 0}), "/waypoints/1"),
    "durations_count": (_with("/options/durations", [1.0, 2.0]), "/options/durations"),
    "not_an_object": ([1, 2, 3], ""),
    "start_not_object": (_with("/start", 5), "/start"),
}


@pytest.mark.parametrize("case", sorted(BAD_FIELDS))
def test_bad_fields_name_the_pointer(server, case):
    body, pointer = BAD_FIELDS[case]
    st, h, raw = _post(server, json.dumps(body).encode())
    assert st == 400, raw[:300]
    assert h["content-type"] == "application/problem+json"
    doc = json.loads(raw)
    assert doc["type"] == "urn:cmd-planner:invalid_request"
    assert pointer in _pointers(doc), doc
    assert all(e["message"] for e in doc["errors"])


def test_valid_request_after_errors(server):
    st, _, body = _post(server, json.dumps(SIMPLE).encode())
    assert st == 200, body[:300]


# -- framing ----------------------------------------------------------------------------------

def _req(head: str, body: bytes = b"") -> bytes:
    return head.replace("\n", "\r\n").encode() + b"\r\n" + body


def test_missing_content_length_411(server):
    _problem(411, server.raw(_req("POST /v1/plan HTTP/1.1\nHost: x\nContent-Type: application/json\nConnection: close\n")))


def test_transfer_encoding_refused_411(server):
    body = json.dumps(SIMPLE).encode()
    chunked = f"{len(body):x}\r\n".encode() + body + b"\r\n0\r\n\r\n"
    raw = server.raw(_req("POST /v1/plan HTTP/1.1\nHost: x\nContent-Type: application/json\nTransfer-Encoding: chunked\n", chunked))
    _problem(411, raw)
    assert raw.count(b"HTTP/1.1 ") == 1  # closed: the chunked body was not taken as a second request


def test_te_and_cl_smuggling_refused(server):
    raw = server.raw(_req("POST /v1/plan HTTP/1.1\nHost: x\nContent-Type: application/json\nContent-Length: 4\nTransfer-Encoding: chunked\n",
                          b"0\r\n\r\nGET /healthz HTTP/1.1\r\nHost: x\r\n\r\n"))
    assert parse_response(raw)[0] in (400, 411)
    assert raw.count(b"HTTP/1.1 ") == 1


@pytest.mark.parametrize("value", ["+12", "12 3", "0x10", "-1", "1e3", "١٢"])
def test_malformed_content_length_400(server, value):
    head = f"POST /v1/plan HTTP/1.1\nHost: x\nContent-Type: application/json\nContent-Length: {value}\n"
    _problem(400, server.raw(head.replace("\n", "\r\n").encode("utf-8") + b"\r\n{}"))


def test_duplicate_content_length_400(server):
    _problem(400, server.raw(_req("POST /v1/plan HTTP/1.1\nHost: x\nContent-Type: application/json\nContent-Length: 2\nContent-Length: 3\n", b"{}")))


def test_body_too_large_413_without_reading(server):
    t0 = time.monotonic()
    with socket.create_connection(("127.0.0.1", server.port), timeout=10) as s:
        s.sendall(_req(f"POST /v1/plan HTTP/1.1\nHost: x\nContent-Type: application/json\nContent-Length: {MAX_BODY + 1}\n"))
        raw = read_all(s)  # answered before the body is sent, and closed
    doc = _problem(413, raw)
    assert str(MAX_BODY) in doc["detail"]
    assert time.monotonic() - t0 < REQUEST_TIMEOUT_S


@pytest.mark.parametrize("ctype", ["text/plain", "application/x-www-form-urlencoded", "application/jsonp", ""])
def test_content_type_415(server, ctype):
    body = json.dumps(SIMPLE).encode()
    extra = f"Content-Type: {ctype}\n" if ctype else ""
    raw = server.raw(_req(f"POST /v1/plan HTTP/1.1\nHost: x\n{extra}Content-Length: {len(body)}\n", body))
    _problem(415, raw)
    assert parse_response(raw)[1]["connection"] == "close"  # body not read: connection closed


def test_content_type_with_charset_ok(server):
    st, _, body = _post(server, json.dumps(SIMPLE).encode(), "application/json; charset=utf-8")
    assert st == 200, body[:200]


def test_request_line_too_long_414(server):
    _problem(414, server.raw(f"GET /{'a' * 9000} HTTP/1.1\r\nHost: x\r\n\r\n".encode()))


def test_headers_too_large_431(server):
    _problem(431, server.raw(_req("GET /healthz HTTP/1.1\nHost: x\n" + f"X-Big: {'b' * 20000}\n")))


def test_too_many_headers_431(server):
    _problem(431, server.raw(_req("GET /healthz HTTP/1.1\nHost: x\n" + "".join(f"X-H{i}: 1\n" for i in range(100)))))


def test_obsolete_folding_400(server):
    _problem(400, server.raw(_req("GET /healthz HTTP/1.1\nHost: x\nX-A: 1\n  continued\n")))


def test_space_before_colon_400(server):
    _problem(400, server.raw(_req("GET /healthz HTTP/1.1\nHost : x\n")))


def test_missing_host_400(server):
    _problem(400, server.raw(_req("GET /healthz HTTP/1.1\n")))


def test_bad_version_505(server):
    _problem(505, server.raw(_req("GET /healthz HTTP/2.0\nHost: x\n")))


def test_garbage_request_line_400(server):
    _problem(400, server.raw(b"\x16\x03\x01\x02\x00\x01\x00\x01\xfc\x03\x03\r\n\r\n"))


def test_unknown_path_404_keeps_alive(server):
    with socket.create_connection(("127.0.0.1", server.port), timeout=10) as s:
        s.sendall(_req("POST /nope HTTP/1.1\nHost: x\nContent-Type: application/json\nContent-Length: 2\n", b"{}")
                  + _req("GET /healthz HTTP/1.1\nHost: x\nConnection: close\n"))
        raw = read_all(s)
    first, _, rest = raw.partition(b"HTTP/1.1 200")
    _problem(404, first)
    assert rest  # the second request on the same connection was served


def test_method_not_allowed_405(server):
    raw = server.raw(_req("DELETE /v1/plan HTTP/1.1\nHost: x\nConnection: close\n"))
    _problem(405, raw)
    assert parse_response(raw)[1]["allow"] == "POST"
    st, h, _ = server.request("POST", "/healthz", b"{}", headers={"Content-Type": "application/json"})
    assert st == 405 and h["allow"] == "GET, HEAD"


def test_expect_100_continue(server):
    body = json.dumps(SIMPLE).encode()
    with socket.create_connection(("127.0.0.1", server.port), timeout=30) as s:
        s.sendall(_req(f"POST /v1/plan HTTP/1.1\nHost: x\nContent-Type: application/json\nContent-Length: {len(body)}\nExpect: 100-continue\nConnection: close\n"))
        s.settimeout(5)
        interim = s.recv(100)
        assert interim.startswith(b"HTTP/1.1 100 Continue\r\n\r\n")
        s.sendall(body)
        raw = read_all(s, 30)
    assert parse_response(raw)[0] == 200


def test_fault_header_ignored_without_env(server):
    st, _, body = server.request("POST", "/v1/plan", SIMPLE, headers={"X-Fault-Inject": "crash"})
    assert st == 200, body[:200]


# -- timeouts and caps ------------------------------------------------------------------------

def test_slow_drip_is_cut_off_and_others_are_served(server):
    payload = post_raw("/v1/plan", json.dumps(NARROW_GAP).encode())
    result = {}

    def drip():
        t0 = time.monotonic()
        with socket.create_connection(("127.0.0.1", server.port), timeout=10) as s:
            try:
                for b in payload:
                    s.sendall(bytes([b]))
                    time.sleep(0.2)
            except OSError:
                pass  # the server closed the connection on us
            result["raw"] = read_all(s, 5)
        result["held_s"] = time.monotonic() - t0

    t = threading.Thread(target=drip)
    t.start()
    time.sleep(0.3)
    # Meanwhile other clients are served promptly.
    for _ in range(3):
        t1 = time.monotonic()
        st, _, _ = server.request("GET", "/healthz", timeout=5)
        assert st == 200 and time.monotonic() - t1 < 1.0
    t.join(30)
    _problem(408, result["raw"])
    assert result["held_s"] < REQUEST_TIMEOUT_S + 1.0


def test_keepalive_idle_limit(server):
    with socket.create_connection(("127.0.0.1", server.port), timeout=10) as s:
        s.sendall(_req("GET /healthz HTTP/1.1\nHost: x\n"))
        time.sleep(0.2)
        first = s.recv(65536)
        assert parse_response(first)[0] == 200
        t0 = time.monotonic()
        rest = read_all(s, 10)  # nothing more is sent: the server closes after the idle limit
        idle = time.monotonic() - t0
    assert rest == b""
    assert IDLE_TIMEOUT_S - 0.3 < idle < IDLE_TIMEOUT_S + 1.0


def test_connection_cap_503(server):
    held = [socket.create_connection(("127.0.0.1", server.port), timeout=5) for _ in range(MAX_CONNECTIONS)]
    try:
        for s in held:  # a partial request keeps each connection busy until the deadline
            s.sendall(b"GET /healthz HTTP/1.1\r\n")
        time.sleep(0.2)
        with socket.create_connection(("127.0.0.1", server.port), timeout=5) as extra:
            raw = read_all(extra, 5)
        _problem(503, raw)
        assert parse_response(raw)[1]["retry-after"] == "1"
    finally:
        for s in held:
            s.close()
    time.sleep(0.3)
    st, _, _ = server.request("GET", "/healthz")  # capacity is back once they are gone
    assert st == 200


def test_metrics_count_errors(server):
    st, _, body = server.request("GET", "/metrics")
    text = body.decode()
    assert st == 200
    assert 'status="400"' in text and 'status="415"' in text
    assert 'cmd_planner_connections_total{event="rejected"}' in text


def test_head_error_has_no_body(server):
    with socket.create_connection(("127.0.0.1", server.port), timeout=10) as s:
        s.sendall(_req("HEAD /nope HTTP/1.1\nHost: x\n") + _req("GET /healthz HTTP/1.1\nHost: x\nConnection: close\n"))
        raw = read_all(s)
    head, _, rest = raw.partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 404") and b"Content-Length: " in head
    assert rest.startswith(b"HTTP/1.1 200")  # no body after the HEAD answer: the next response follows
