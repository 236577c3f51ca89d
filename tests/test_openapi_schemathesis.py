"""Schemathesis against the served /openapi.json: bounded, seeded examples; no 500s, and
responses (status codes, content types, bodies, headers) conform to the document; data
that violates the schema is rejected."""

from __future__ import annotations

import pathlib
import shutil
import subprocess
import sys

import pytest
from test_http_common import ServerProcess

SCHEMATHESIS = shutil.which("schemathesis") or str(pathlib.Path(sys.executable).parent / "schemathesis")

pytestmark = [
    pytest.mark.skipif(not pathlib.Path(SCHEMATHESIS).exists(), reason="schemathesis not installed"),
]

CHECKS = ",".join([
    "not_a_server_error",
    "status_code_conformance",
    "content_type_conformance",
    "response_headers_conformance",
    "response_schema_conformance",
    "negative_data_rejection",
    "unsupported_method",
    "allow_header_conformance",
])


@pytest.fixture(scope="module")
def server():
    srv = ServerProcess(workers=2).start()
    yield srv
    assert srv.stop() == 0


# 503 (overload) and 504 (the request's own timeout_ms too short) are documented outcomes;
# a 500 is always a failure.
CONFIG = """
[[operations]]
include-name = "POST /v1/plan"
checks.not_a_server_error.expected-statuses = ["2xx", "4xx", "503", "504"]

[[operations]]
include-name = "POST /v1/simulate"
checks.not_a_server_error.expected-statuses = ["2xx", "4xx", "503", "504"]
"""


def test_schemathesis(server, tmp_path):
    config = tmp_path / "schemathesis.toml"
    config.write_text(CONFIG)
    cmd = [
        SCHEMATHESIS, "--config-file", str(config), "run", f"http://127.0.0.1:{server.port}/openapi.json",
        "--checks", CHECKS,
        "--max-examples", "15", "--seed", "20261213", "--workers", "1",
        "--request-timeout", "70", "--no-color", "--generation-database", "none",
        "--suppress-health-check", "all",
    ]
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=540)
    out = proc.stdout + proc.stderr
    print(out[-2500:])
    assert proc.returncode == 0, out[-6000:]
    assert "generated" in out
    # The server logged no unexpected exception while being fuzzed.
    assert not [r for r in server.records() if r.get("event") == "worker_exception"]
