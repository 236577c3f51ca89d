"""The command-line tools, run as a user runs them (subprocesses, real files)."""

import json
import subprocess
import sys

import pytest

from tests._scenarios import SCENARIOS


def _run(*args, stdin=None):
    return subprocess.run(
        [sys.executable, "-m", "planner_core.cli", *args], capture_output=True, text=True, input=stdin, timeout=300
    )


def test_cmd_plan_prints_the_contract_for_a_scenario_file():
    p = _run(str(SCENARIOS / "narrow_gap.json"), "--accel-limit", "allocation")  # the paper's 2.9 s
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["status"] == "ok"
    assert out["diagnostics"]["certified"] is True
    assert out["duration"] == pytest.approx(2.9, rel=0.05)
    n = len(out["samples"]["t"])
    assert len(out["samples"]["flat"]["velocity"]) == n and len(out["samples"]["torque"]) == n
    assert set(out["samples"]["state"]) >= {"x", "y", "yaw", "lean", "vx", "vy", "yaw_rate", "lean_rate"}
    assert [len(p) for p in out["flat"]["pieces"]] == out["diagnostics"]["pieces_per_axis"]


def test_cmd_plan_overrides_and_stdin():
    req = json.loads((SCENARIOS / "fig4_three_waypoints.json").read_text())["request"]
    p = _run("-", "--mode", "box", "--no-samples", stdin=json.dumps(req))
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["diagnostics"]["mode"] == "box" and "samples" not in out


def test_cmd_plan_previous_warm_starts_from_a_saved_response(tmp_path):
    first = _run(str(SCENARIOS / "two_turns.json"), "--no-samples")
    assert first.returncode == 0, first.stderr
    saved = tmp_path / "previous.json"
    saved.write_text(first.stdout)
    again = _run(str(SCENARIOS / "two_turns.json"), "--no-samples", "--previous", str(saved))
    assert again.returncode == 0, again.stderr
    a, b = json.loads(first.stdout), json.loads(again.stdout)
    assert b["diagnostics"]["warnings"] == [] and b["duration"] == pytest.approx(a["duration"], rel=1e-4)
    # the same problem from its own optimum: IPOPT has (almost) nothing left to do
    assert b["diagnostics"]["allocation_iterations"] < a["diagnostics"]["allocation_iterations"]


def test_cmd_plan_bad_request_names_the_field_and_exits_2():
    p = _run("-", stdin=json.dumps({"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": "a", "y": 0}]}))
    assert p.returncode == 2
    err = json.loads(p.stderr)
    assert err["errors"][0]["pointer"] == "/waypoints/1/x"
    assert "Traceback" not in p.stderr


def test_cmd_plan_infeasible_start_exits_3():
    req = {"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 1, "y": 0}], "start": {"velocity": [2.0, 0, 0]}}
    p = _run("-", stdin=json.dumps(req))
    assert p.returncode == 3
    assert json.loads(p.stderr)["errors"][0]["pointer"] == "/start/velocity/0"


def test_cmd_plan_robot():
    p = _run("--robot")
    assert p.returncode == 0, p.stderr
    robot = json.loads(p.stdout)
    assert 8.0 < robot["singularity_yaw_rate_rad_s"] < 10.0


def _run_sim(*args, stdin=None):
    return subprocess.run(
        [sys.executable, "-c", "import sys; from planner_core.cli import simulate_main; sys.exit(simulate_main())", *args],
        capture_output=True, text=True, input=stdin, timeout=300,
    )


def test_cmd_simulate_tracks_the_plan_and_takes_simulation_options():
    req = json.loads((SCENARIOS / "two_turns.json").read_text())["request"]
    p = _run_sim("-", stdin=json.dumps({**req, "simulation": {"linearization": "trajectory"}}))
    assert p.returncode == 0, p.stderr
    sim = json.loads(p.stdout)["simulation"]
    assert sim["status"] == "tracked" and not sim["fell"]
    assert sim["options"]["linearization"] == "trajectory"
    bad = _run_sim("-", stdin=json.dumps({**req, "simulation": {"sim_rate_hz": -5}}))
    assert bad.returncode == 2
    assert json.loads(bad.stderr)["errors"][0]["pointer"] == "/simulation/sim_rate_hz"
