"""Robots as configuration, end to end: a robot that is not in the repository (written by
the test into a temporary folder, meshes included) is served by ``cmd-planner serve
--robot`` beside a shipped one from ``$CMD_PLANNER_ROBOTS``, listed, planned for and
simulated over HTTP; a broken robot stops the service at start with its report; the CLI
plans and simulates for a given robot."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

import planner_core as pc
import robot_description
from tests._robot_files import NAME as LAB
from tests._robot_files import write_lab_robot
from tests.test_http_common import REPO, ServerProcess

MINI = robot_description.path("mini_cmd/mini_cmd.params.json")

LAB_REQUEST = {
    "robot": LAB,
    "waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 0.6, "y": 0.2, "yaw": 1.0}, {"x": 1.0, "y": -0.1}],
    "limits": {"speed": 0.6, "yaw_rate": 3.0, "accel": 0.8, "yaw_accel": 4.0},
    "options": {"sample_rate": 50},
}


@pytest.fixture(scope="module")
def lab_params(tmp_path_factory):
    return write_lab_robot(tmp_path_factory.mktemp("robots") / "lab_pkg")


@pytest.fixture(scope="module")
def server(lab_params):
    srv = ServerProcess("--robot", str(lab_params), env={"CMD_PLANNER_ROBOTS": str(MINI)}, workers=1).start()
    yield srv
    srv.stop()


def test_robots_lists_each_robot_with_its_own_figures(server, lab_params):
    st, _, body = server.request("GET", "/v1/robots")
    assert st == 200
    doc = json.loads(body)
    names = [r["name"] for r in doc["robots"]]
    assert names == ["cmd_robot", "mini_cmd", LAB] and doc["default"] == "cmd_robot"
    lab = pc.RobotModel.load(params_path=lab_params)
    (entry,) = [r for r in doc["robots"] if r["name"] == LAB]
    assert entry["lambda_m"] == pytest.approx(lab.lambda_m, rel=1e-12)
    assert entry["singularity_yaw_rate_rad_s"] == pytest.approx(lab.singularity_yaw_rate_rad_s, rel=1e-12)
    assert entry["limits"]["torque_limit_Nm"] == lab.torque_limit_Nm.tolist()
    assert entry["wheel_order"] == ["w0", "w1", "w2", "w3"]
    st, _, body = server.request("GET", f"/v1/robots/{LAB}")
    assert st == 200 and json.loads(body)["name"] == LAB
    assert json.loads(body)["wheel_axis_signs"] == [1, 1, -1, -1]
    st, hdrs, body = server.request("GET", "/v1/robots/nope")
    assert st == 404 and hdrs["content-type"].startswith("application/problem+json")
    assert json.loads(body)["known_robots"] == names
    st, _, body = server.request("GET", "/v1/robot")  # the default, as before
    assert st == 200 and json.loads(body)["model"]["name"] == "cmd_robot"


def test_plan_over_http_for_the_temporary_robot(server, lab_params):
    st, _, body = server.request("POST", "/v1/plan", LAB_REQUEST)
    assert st == 200, body[:400]
    doc = json.loads(body)
    assert doc["robot"] == LAB
    # The samples are this robot's: the torques from its own model, not the default's.
    lab = pc.RobotModel.load(params_path=lab_params)
    ref = pc.plan(LAB_REQUEST, model=lab)
    assert doc["duration"] == pytest.approx(ref.duration, rel=1e-9)
    tau = doc["samples"]["torque"]
    assert len(tau[0]) == 4 and max(abs(v) for row in tau for v in row) < 2 * lab.torque_limit_Nm[0]
    # The same request for the default robot is a different plan (a 1.6 m robot, not 0.6 m).
    st, _, body = server.request("POST", "/v1/plan", {k: v for k, v in LAB_REQUEST.items() if k != "robot"})
    assert st == 200 and json.loads(body)["robot"] == "cmd_robot"
    assert json.loads(body)["samples"]["torque"] != tau


def test_simulate_over_http_for_the_temporary_robot(server):
    st, _, body = server.request("POST", "/v1/simulate", LAB_REQUEST)
    assert st == 200, body[:400]
    doc = json.loads(body)
    assert doc["robot"] == LAB
    sim = doc["simulation"]
    assert sim["status"] == "tracked", sim.get("detail")
    assert sim["fell"] is False and math.isfinite(sim["max_position_error"])


def test_unknown_robot_is_a_400_at_robot_listing_the_names(server):
    st, hdrs, body = server.request("POST", "/v1/plan", {**LAB_REQUEST, "robot": "big_one"})
    assert st == 400 and hdrs["content-type"].startswith("application/problem+json")
    doc = json.loads(body)
    assert doc["errors"][0]["pointer"] == "/robot"
    for name in ("cmd_robot", "mini_cmd", LAB):
        assert name in doc["errors"][0]["message"]
    assert doc["known_robots"] == ["cmd_robot", "mini_cmd", LAB]


def test_yaw_rate_limit_is_the_named_robots(server):
    """6.8 rad/s is past the built-in robot's cap (6.67) but well within lab_bot's."""
    req = {**LAB_REQUEST, "limits": {**LAB_REQUEST["limits"], "yaw_rate": 6.8}}
    st, _, _ = server.request("POST", "/v1/plan", req)
    assert st == 200
    st, _, body = server.request("POST", "/v1/plan", {**req, "robot": "cmd_robot"})
    assert st == 400 and json.loads(body)["errors"][0]["pointer"] == "/limits/yaw_rate"


def test_a_broken_robot_stops_the_service_with_its_report(tmp_path, lab_params):
    bad = write_lab_robot(tmp_path / "bad_pkg")
    params = json.loads(bad.read_text())
    for w in params["wheels"]:
        w["handedness"] = 1
    bad.write_text(json.dumps(params, indent=2))
    proc = subprocess.run([sys.executable, "-m", "server", "serve", "--port", "0", "--viser-port", "0",
                           "--workers", "1", "--robot", str(bad)], cwd=REPO, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2
    assert "h_rank" in proc.stderr and str(bad) in proc.stderr and "FAILED" in proc.stderr
    assert '"event": "listening"' not in proc.stderr and '"event":"listening"' not in proc.stderr


def test_cli_plans_and_simulates_for_the_given_robot(tmp_path, lab_params):
    req = tmp_path / "req.json"
    req.write_text(json.dumps({k: v for k, v in LAB_REQUEST.items() if k != "robot"}))
    out = subprocess.run([sys.executable, "-m", "planner_core.cli", "--robot", str(lab_params), str(req)],
                         cwd=REPO, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert json.loads(out.stdout)["robot"] == LAB
    sim = subprocess.run([sys.executable, "-c", "import sys; from planner_core.cli import simulate_main; "
                          "sys.exit(simulate_main(sys.argv[1:]))", "--robot", str(lab_params), str(req)],
                         cwd=REPO, capture_output=True, text=True, timeout=300)
    assert sim.returncode == 0, sim.stderr[-2000:]
    doc = json.loads(sim.stdout)
    assert doc["robot"] == LAB and doc["simulation"]["status"] == "tracked"
    info = subprocess.run([sys.executable, "-m", "planner_core.cli", "--robot", str(lab_params)],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert info.returncode == 0 and json.loads(info.stdout)["name"] == LAB
