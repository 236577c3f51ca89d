"""The robot catalog: the built-in robot plus params files, each checked before use, and
looked up by a request's ``robot`` name."""

from __future__ import annotations

import json
import os
import pathlib
import shutil

import pytest

import robot_description
from planner_core import RequestError, RobotModel
from planner_core.robot import (
    ROBOTS_ENV,
    ProblemCode,
    RobotCatalogError,
    load_catalog,
    robot_paths_from_env,
)

ROOT = pathlib.Path(__file__).resolve().parent.parent
MINI = robot_description.path("mini_cmd/mini_cmd.params.json")
BUILTIN = robot_description.path("cmd_robot.params.json")


def copy_mini(dest: pathlib.Path, name: str | None = None) -> pathlib.Path:
    """The mini robot copied (meshes included), optionally renamed."""
    shutil.copytree(MINI.parent, dest)
    params = dest / MINI.name
    if name is not None:
        urdf = dest / "mini_cmd.urdf"
        urdf.write_text(urdf.read_text().replace('<robot name="mini_cmd">', f'<robot name="{name}">'))
    return params


def test_builtin_is_the_default_and_others_are_by_name():
    cat = load_catalog([MINI])
    assert cat.names == ("cmd_robot", "mini_cmd") and cat.default_name == "cmd_robot"
    assert cat.get() is cat.default and cat.get("mini_cmd").name == "mini_cmd"
    mini = RobotModel.load(params_path=MINI)
    s = cat.summary("mini_cmd")
    assert s["lambda_m"] == mini.lambda_m
    assert s["singularity_yaw_rate_rad_s"] == mini.singularity_yaw_rate_rad_s
    assert s["limits"]["max_yaw_rate_rad_s"] == mini.max_yaw_rate_rad_s
    assert s["limits"]["torque_limit_Nm"] == mini.torque_limit_Nm.tolist()
    assert s["wheel_order"] == list(mini.wheel_names) and s["default"] is False
    json.dumps(cat.describe("mini_cmd"))
    assert cat.describe("cmd_robot")["default"] is True


def test_unknown_robot_is_a_request_error_at_robot_listing_the_names():
    cat = load_catalog([MINI])
    with pytest.raises(RequestError) as info:
        cat.get("big_one")
    err = info.value.to_json()
    assert err["errors"][0]["pointer"] == "/robot"
    assert "cmd_robot" in err["errors"][0]["message"] and "mini_cmd" in err["errors"][0]["message"]
    assert "big_one" in err["detail"]


def test_a_broken_robot_is_refused_with_its_report(tmp_path):
    params = copy_mini(tmp_path / "bad")
    data = json.loads(params.read_text())
    data["roller_angle_deg"] = 90
    params.write_text(json.dumps(data, indent=2))
    with pytest.raises(RobotCatalogError) as info:
        load_catalog([MINI, params])
    (report,) = info.value.reports
    assert ProblemCode.ROLLER_ANGLE in report.codes and report.params_path == str(params)


def test_two_robots_with_one_name_are_refused_the_same_file_twice_is_not(tmp_path):
    a = copy_mini(tmp_path / "a")
    with pytest.raises(RobotCatalogError, match="two robots are named 'mini_cmd'"):
        load_catalog([MINI, a])
    assert load_catalog([MINI, MINI, BUILTIN]).names == ("cmd_robot", "mini_cmd")
    b = copy_mini(tmp_path / "b", name="mini_two")
    cat = load_catalog([MINI, b], default="mini_two")
    assert cat.names == ("cmd_robot", "mini_cmd", "mini_two") and cat.default_name == "mini_two"
    with pytest.raises(RobotCatalogError, match="default robot 'nope'"):
        load_catalog([MINI], default="nope")


def test_robots_from_the_environment():
    env = {ROBOTS_ENV: os.pathsep.join(["/robots/a.params.json", "", "/robots/b.params.json"])}
    assert robot_paths_from_env(env) == ["/robots/a.params.json", "/robots/b.params.json"]
    assert robot_paths_from_env({}) == []


def test_without_the_builtin():
    cat = load_catalog([MINI], include_builtin=False, check=False)
    assert cat.names == ("mini_cmd",) and cat.default_name == "mini_cmd"
    with pytest.raises(RobotCatalogError, match="no robots"):
        load_catalog([], include_builtin=False)
