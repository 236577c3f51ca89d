"""The 3D view draws any loaded robot from its own URDF and a selector switches between them
(a real viser server, the real planner): every shipped robot and one written by the test
into a temporary folder, mesh visuals included (STL and OBJ, by ``package://`` and relative
URIs), standing on the ground, planned for with its own model, its wheels spun by its own
wheel map. References: the URDF's own visuals and links, an independent plan and evaluation
by planner_core for the same request, and the rolling constraint in closed form."""

from __future__ import annotations

import json
import math
import pathlib
import xml.etree.ElementTree as ET

import numpy as np
import pytest

import planner_core as pc
import robot_description
from server.scene import EditState, EditWaypoint, start_scene
from tests._robot_files import write_lab_robot

SHIPPED = sorted(p for p in robot_description.directory().rglob("*.params.json")
                 if "test_models" not in p.parts)


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> dict[str, pc.RobotModel]:
    paths = [*SHIPPED, write_lab_robot(tmp_path_factory.mktemp("scene_robots") / "lab_pkg")]
    loaded = [pc.RobotModel.load(params_path=p) for p in paths]
    return {m.name: m for m in loaded}


@pytest.fixture(scope="module")
def scene(models):
    h = start_scene("127.0.0.1", 0, robots=list(models.values()), default_robot="cmd_robot",
                    autosave_path=None)
    assert h.scene.wait_idle(120), "first plan did not finish"
    yield h
    h.stop()


def _link_paths(urdf: pathlib.Path) -> set[str]:
    """Every link's scene path below ``/robot/visual`` (how ViserUrdf names its frames)."""
    root = ET.parse(urdf).getroot()
    parent = {j.find("child").get("link"): j.find("parent").get("link") for j in root.findall("joint")}

    def path(link: str) -> str:
        chain = [link]
        while chain[-1] in parent:
            chain.append(parent[chain[-1]])
        return "/".join(reversed(chain[:-1]))

    return {path(link.get("name")) for link in root.findall("link") if link.get("name") in parent}


def _switch(h, name: str) -> None:
    s = h.scene
    s.set_robot(name)
    assert s.wait_idle(120)
    assert s.last_error is None, s.last_error


@pytest.mark.parametrize("name", ["mini_cmd", "lab_bot", "cmd_robot"])
def test_switching_draws_that_robots_urdf_and_plans_for_it(scene, models, name):
    h, s = scene, scene.scene
    if s.robot_name == name:  # switch away first: the test is of a switch
        _switch(h, next(n for n in models if n != name))
    _switch(h, name)
    model = models[name]
    assert s.robot_name == name and s.panel.robot_dropdown.value == name
    # The plan on screen is this robot's: the request names it and the response says so.
    assert s.view.request["robot"] == name and s.view.response["robot"] == name
    assert f"robot `{name}`" in s.panel.status_md.content
    # Every link of this robot is a node; no link of the other robots is left over.
    mine = _link_paths(model.urdf_path)
    for p in mine:
        assert h.server.scene.get_handle_by_name(f"/robot/visual/{p}") is not None, p
    others = set().union(*(_link_paths(m.urdf_path) for n, m in models.items() if n != name)) - mine
    assert others, "the robots have links of their own"
    for p in others:
        assert h.server.scene.get_handle_by_name(f"/robot/visual/{p}") is None, p
    # Every visual is drawn, the meshes included (the examples have only mesh visuals).
    visuals = ET.parse(model.urdf_path).getroot().findall("link/visual")
    assert len(s.nodes._urdf._meshes) == len(visuals)
    if name != "cmd_robot":
        assert all(v.find("geometry/mesh") is not None for v in visuals)
    # It stands on the ground, and its limits are the ones the status checks against.
    assert s.geometry.ground_offset_m == pytest.approx(0.0, abs=1e-6)
    assert s.robot_limits.torque_Nm == pytest.approx(float(np.min(model.torque_limit_Nm)))
    assert s.robot_limits.yaw_rate_cap_rad_s == pytest.approx(model.max_yaw_rate_rad_s)


@pytest.mark.parametrize("name", ["mini_cmd", "lab_bot"])
def test_wheels_spin_by_the_robots_own_wheel_map(scene, models, name):
    h, s = scene, scene.scene
    _switch(h, name)
    # planner_core's own wheel speeds for an independent plan of the same request.
    ref = pc.evaluate(pc.plan(s.view.request, model=models[name]))
    np.testing.assert_allclose(s.view.t_s, ref.t_s, atol=1e-12)
    np.testing.assert_allclose(s.view.wheel_rate_rad_s, ref.robot.wheel_rate_rad_s, rtol=1e-6, atol=1e-6)
    # The drawn wheel frames turn by the integrated joint angle about their own axis.
    s.seek(0.6 * s.view.duration_s)
    pose = s.last_pose
    for k, w in enumerate(s.geometry.wheels):
        mj = next(m for m in s.geometry.moving_joints if m.name == w.joint_name)
        handle = h.server.scene.get_handle_by_name(f"/robot/visual/{mj.child_path}")
        np.testing.assert_allclose(handle.wxyz, mj.child_wxyz(pose.wheel_angle_rad[k]), atol=1e-9)


def test_a_forward_move_turns_mirrored_motors_backward(models, tmp_path):
    # mini_cmd's right motors are mounted mirrored (axis -y_b): driving forward by dx turns
    # every wheel by dx/r, so the right joints go to -dx/r (closed form, not the model).
    dx = 0.6
    st = EditState((EditWaypoint(0.0, 0.0, 0.0), EditWaypoint(dx, 0.0, 0.0)),
                   (("speed", 1.0), ("yaw_rate", 6.0), ("accel", 1.1), ("yaw_accel", 5.4)),
                   "box", robot="mini_cmd")
    h = start_scene("127.0.0.1", 0, robots=list(models.values()), initial_state=st, autosave_path=None)
    try:
        assert h.scene.wait_idle(120)
        s = h.scene
        assert s.robot_name == "mini_cmd"
        s.seek(s.view.duration_s)
        params = json.loads(models["mini_cmd"].params_path.read_text())
        signs = [w["axis_sign"] for w in params["wheels"]]
        assert signs == [1, 1, -1, -1]
        r = params["wheel_radius_m"]
        np.testing.assert_allclose(s.last_pose.wheel_angle_rad, [a * dx / r for a in signs], rtol=2e-3, atol=2e-3)
    finally:
        h.stop()


def test_switch_is_one_undo_step_and_lowers_a_yaw_rate_above_the_new_cap(scene, models):
    h, s = scene, scene.scene
    _switch(h, "mini_cmd")
    assert s.set_limit("yaw_rate", 10.0)  # fine for mini_cmd (cap 15.9 rad/s)
    assert s.wait_idle(120) and s.last_error is None
    cap = models["cmd_robot"].max_yaw_rate_rad_s
    assert 6.0 < cap < 10.0
    _switch(h, "cmd_robot")
    yaw_rate = s.state.limits_dict["yaw_rate"]
    assert yaw_rate < cap and yaw_rate > cap - 0.2
    assert any(n.title == "Yaw rate lowered" for n in s.notices[-3:])
    assert s.view.response["robot"] == "cmd_robot"
    s.undo()
    assert s.wait_idle(120)
    assert s.robot_name == "mini_cmd" and s.state.limits_dict["yaw_rate"] == 10.0
    assert s.view.response["robot"] == "mini_cmd"
    assert h.server.scene.get_handle_by_name("/robot/visual/body_link/mast_link") is not None
    s.redo()
    assert s.wait_idle(120) and s.robot_name == "cmd_robot"


def test_an_unknown_robot_is_refused_and_an_import_naming_one_too(scene):
    s = scene.scene
    before = s.state
    assert not s.set_robot("no_such_robot")
    assert s.notices[-1].title == "Unknown robot" and "cmd_robot" in s.notices[-1].body
    assert not s.import_json(json.dumps({**before.to_request(), "robot": "no_such_robot"}))
    assert s.notices[-1].title == "Import refused" and "/robot" in s.notices[-1].body
    assert s.state == before
    # An import naming a loaded robot switches to it.
    assert s.import_json(json.dumps({**before.to_request(), "robot": "lab_bot"}))
    assert s.wait_idle(120) and s.robot_name == "lab_bot"
    assert s.export_waypoints()["robot"] == "lab_bot"


def test_autosave_keeps_the_robot_and_an_unloaded_one_falls_back_to_the_default(models, tmp_path):
    path = tmp_path / "autosave.json"
    h = start_scene("127.0.0.1", 0, robots=list(models.values()), autosave_path=path)
    try:
        assert h.scene.wait_idle(120)
        h.scene.set_robot("mini_cmd")
        assert h.scene.wait_idle(120)
    finally:
        h.stop()
    assert json.loads(path.read_text())["robot"] == "mini_cmd"
    h = start_scene("127.0.0.1", 0, robots=list(models.values()), autosave_path=path)
    try:
        assert h.scene.wait_idle(120) and h.scene.robot_name == "mini_cmd"
    finally:
        h.stop()
    h = start_scene("127.0.0.1", 0, autosave_path=path)  # the built-in robot only
    try:
        assert h.scene.wait_idle(120) and h.scene.robot_name == "cmd_robot"
        assert "mini_cmd" in h.scene.start_note and h.scene.view.response["robot"] == "cmd_robot"
        assert not h.scene.panel.robot_dropdown.visible  # one robot: no selector
    finally:
        h.stop()


def test_serve_hands_its_checked_robots_to_the_scene(models):
    # The CLI's own helper, given the catalog the API loaded.
    from planner_core.robot import load_catalog
    from server.__main__ import _start_scene

    catalog = load_catalog([str(models["mini_cmd"].params_path)], default="mini_cmd")
    h = _start_scene("127.0.0.1", _free_port(), None, True, catalog)
    try:
        assert h is not None and h.scene.wait_idle(120)
        assert h.scene.robots.names == ("cmd_robot", "mini_cmd")
        assert h.scene.robot_name == "mini_cmd" and h.scene.view.response["robot"] == "mini_cmd"
        assert h.scene.panel.robot_dropdown.visible
    finally:
        if h is not None:
            h.stop()


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_the_yaw_rate_box_range_follows_the_robot(scene, models):
    s = scene.scene
    for name in ("mini_cmd", "cmd_robot"):
        _switch(scene, name)
        cap = models[name].max_yaw_rate_rad_s
        assert f"{cap:.3g}" in s.panel.limit_numbers["yaw_rate"].hint
        assert not s.set_limit("yaw_rate", math.floor(cap) + 1.0)
