"""The 3D view draws any robot from its own URDF: every shipped robot and one written by
the test into a temporary folder, mesh visuals included (STL and OBJ, by ``package://``
and relative URIs), standing on the ground, its wheels spun by its own wheel map, planned
for with its own model (a real viser server)."""

from __future__ import annotations

import json
import pathlib
import xml.etree.ElementTree as ET

import numpy as np
import pytest

import planner_core as pc
import robot_description
from server.scene import start_scene
from tests._robot_files import write_lab_robot

SHIPPED = sorted(p for p in robot_description.directory().rglob("*.params.json")
                 if "test_models" not in p.parts)


def _robots(tmp_path_factory) -> list[pathlib.Path]:
    return [*SHIPPED, write_lab_robot(tmp_path_factory.mktemp("scene_robots") / "lab_pkg")]


@pytest.fixture(scope="module", params=["cmd_robot", "mini_cmd", "lab_bot"])
def drawn(request, tmp_path_factory):
    params_path = next(p for p in _robots(tmp_path_factory) if p.name.startswith(request.param))
    model = pc.RobotModel.load(params_path=params_path)
    urdf = params_path.parent / json.loads(params_path.read_text())["urdf"]
    h = start_scene("127.0.0.1", 0, urdf_path=urdf, autosave_path=None,
                    plan_fn=lambda req: pc.plan(req, model=model))
    assert h.scene.wait_idle(120), "first plan did not finish"
    yield model, urdf, h
    h.stop()


def test_every_visual_is_drawn_meshes_included(drawn):
    model, urdf, h = drawn
    visuals = ET.parse(urdf).getroot().findall("link/visual")
    meshes = [v for v in visuals if v.find("geometry/mesh") is not None]
    drawn_meshes = h.scene.nodes._urdf._meshes
    assert len(drawn_meshes) == len(visuals)
    if model.name != "cmd_robot":
        assert meshes, "the example robots have mesh visuals"


def test_robot_stands_on_the_ground(drawn):
    _, _, h = drawn
    assert h.scene.geometry.ground_offset_m == pytest.approx(0.0, abs=1e-6)


def test_wheels_spin_by_the_robots_own_wheel_map(drawn):
    model, _, h = drawn
    g = h.scene.geometry
    assert [w.joint_name for w in g.wheels] == list(model.wheel_joint_names)
    np.testing.assert_allclose([w.offset_y_m for w in g.wheels], [w.lateral_offset_m for w in model.wheels])
    assert [int(w.axis_sign) for w in g.wheels] == [w.axis_sign for w in model.wheels]
    assert [int(w.handedness) for w in g.wheels] == [w.handedness for w in model.wheels]
    assert g.wheel_radius_m == pytest.approx(model.wheel_radius_m)
