"""Bounded validation over HTTP (issue 14): against the real server, the largest valid warm
start is planned and hostile bodies within the size cap that get past the parser's size
bounds are rejected naming the field, each checked in well under a second of the HTTP
process's CPU (the figures print; tests/bench/bench_contract.py measures them)."""

from __future__ import annotations

import json
import os

import pytest
from test_http_common import ServerProcess

from tests._requests import largest_warm_start

WAYPOINTS = [{"x": 0.0, "y": 0.0, "yaw": 0.25}, {"x": 1.5, "y": -0.5}, {"x": 2.0, "y": 1.0, "yaw": -1.0}]
CPU_BOUND_MS = 500.0
"""Generous bound on a loaded 2-core machine (the issue's target is 50 ms; see docs/service.md)."""


@pytest.fixture(scope="module")
def server():
    srv = ServerProcess(workers=1).start()
    yield srv
    assert srv.stop() == 0
    assert "Traceback" not in "\n".join(srv.lines)


def _process_cpu_s(pid: int) -> float:
    """User + system CPU of one process (not its children: the solver processes), s."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _post(server, body: bytes, rid: str):
    cpu0 = _process_cpu_s(server.proc.pid)
    st, _, raw = server.request("POST", "/v1/plan", body,
                                headers={"Content-Type": "application/json", "X-Request-Id": rid})
    cpu_s = _process_cpu_s(server.proc.pid) - cpu0
    timings = server.access_record(rid)["timings_ms"]
    return st, json.loads(raw), timings, cpu_s


def _hostile_bodies() -> dict[str, tuple[bytes, str]]:
    """About 1 MB each, every array within its bound, so the schema itself must reject them."""
    ws = largest_warm_start()
    ws["allocation"]["lam_g"][-1] = "junk"
    unknown = {f"k{i}": 1 for i in range(1000)}
    members = {"waypoints": [{"x": 0.0, "y": float(i), "yaw": 0.0, **unknown} for i in range(64)]}
    strings = {"waypoints": WAYPOINTS, "previous": {**ws, "allocation": {
        k: ["x" * 40] * 2048 for k in ("x", "lam_x", "lam_g")}}}
    return {
        "largest warm start, last value a string": (
            json.dumps({"waypoints": WAYPOINTS, "previous": ws}).encode(), "/previous/allocation/lam_g/2047"),
        "64 waypoints of 1000 unknown members": (json.dumps(members).encode(), "/waypoints/0/k0"),
        "6144 strings for numbers": (json.dumps(strings).encode(), "/previous/allocation/x/0"),
    }


def test_the_largest_valid_warm_start_is_planned(server):
    body = json.dumps({"waypoints": WAYPOINTS, "previous": largest_warm_start()}).encode()
    st, doc, t, cpu_s = _post(server, body, "largest-warm-start")
    assert st == 200, doc
    # a warm start from another plan is a hint only: ignored, and said so
    assert any(w.startswith("previous: not used") for w in doc["diagnostics"]["warnings"]), doc["diagnostics"]
    assert t["check_cpu"] < CPU_BOUND_MS, t
    print(f"\nlargest valid warm start ({len(body) / 1e3:.0f} kB): parse + validate {t['check_cpu']:.1f} ms CPU "
          f"in the HTTP thread; HTTP process {cpu_s * 1e3:.0f} ms CPU in all")


@pytest.mark.parametrize("case", sorted(_hostile_bodies()))
def test_a_hostile_body_is_rejected_cheaply_naming_the_field(server, case):
    body, pointer = _hostile_bodies()[case]
    assert len(body) <= 1 << 20
    st, doc, t, cpu_s = _post(server, body, "bounded-" + case.replace(" ", "-").replace(",", ""))
    assert st == 400, doc
    assert doc["errors"][0]["pointer"] == pointer, doc["errors"][:3]
    assert len(doc["errors"]) <= 20
    assert t["check_cpu"] < CPU_BOUND_MS and cpu_s < CPU_BOUND_MS / 1e3 + 0.1, (t, cpu_s)
    print(f"\n{case} ({len(body) / 1e6:.2f} MB): 400 at {pointer}, parse + validate {t['check_cpu']:.1f} ms CPU; "
          f"HTTP process {cpu_s * 1e3:.0f} ms CPU")
