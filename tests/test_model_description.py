"""The robot description itself: it parses (pinocchio via the model, yourdfpy as the
visualiser does), its inertias are physically valid and follow from its geometry, and
the params file agrees with it. References: rigid-body formulas for uniform solids."""

from __future__ import annotations

import json
import math
import pathlib
import shutil
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import yourdfpy

from planner_core import RobotModel, RobotModelError

ROOT = pathlib.Path(__file__).resolve().parent.parent
DESC = ROOT / "robot_description"
URDF = DESC / "cmd_robot.urdf"
PARAMS = DESC / "cmd_robot.params.json"


def _links():
    return ET.parse(URDF).getroot().findall("link")


def _inertia(link) -> tuple[float, np.ndarray] | None:
    inertial = link.find("inertial")
    if inertial is None:
        return None
    m = float(inertial.find("mass").get("value"))
    i = inertial.find("inertia")
    g = {k: float(i.get(k)) for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
    tensor = np.array([[g["ixx"], g["ixy"], g["ixz"]],
                       [g["ixy"], g["iyy"], g["iyz"]],
                       [g["ixz"], g["iyz"], g["izz"]]])
    return m, tensor


def test_yourdfpy_parses_and_lists_lean_and_wheels():
    urdf = yourdfpy.URDF.load(URDF)
    names = set(urdf.actuated_joint_names)
    params = json.loads(PARAMS.read_text())
    expected = {params["lean_joint"]} | {w["joint"] for w in params["wheels"]}
    assert names == expected
    assert urdf.validate()


def test_inertias_valid_and_consistent_with_geometry():
    checked = 0
    for link in _links():
        got = _inertia(link)
        assert got is not None, f"{link.get('name')} has no inertial"
        m, tensor = got
        assert m > 0
        eig = np.linalg.eigvalsh(tensor)
        assert np.all(eig > 0), link.get("name")
        a, b, c = np.sort(eig)
        assert a + b >= c - 1e-12, f"triangle inequality fails for {link.get('name')}"
        # One uniform primitive per link; recompute its inertia from the geometry.
        cols = link.findall("collision")
        assert len(cols) == 1 and len(link.findall("visual")) >= 1
        geom = cols[0].find("geometry")
        origin = cols[0].find("origin")
        rpy = [float(v) for v in origin.get("rpy", "0 0 0").split()]
        box, cyl = geom.find("box"), geom.find("cylinder")
        if box is not None:
            x, y, z = (float(v) for v in box.get("size").split())
            assert rpy == [0, 0, 0]
            ref = np.diag([m * (y * y + z * z) / 12, m * (x * x + z * z) / 12,
                           m * (x * x + y * y) / 12])
        else:
            r, h = float(cyl.get("radius")), float(cyl.get("length"))
            assert np.allclose(rpy, [math.pi / 2, 0, 0])  # axis turned from z to y
            ip = m * (3 * r * r + h * h) / 12
            ref = np.diag([ip, m * r * r / 2, ip])
        np.testing.assert_allclose(tensor, ref, rtol=1e-8, atol=1e-12)
        # The inertial origin is the primitive's centre.
        assert (link.find("inertial/origin").get("xyz") == origin.get("xyz"))
        checked += 1
    assert checked >= 10


def test_human_height_and_wheels_on_ground():
    model = RobotModel.load()
    urdf = yourdfpy.URDF.load(URDF)
    scene = urdf.collision_scene if urdf.collision_scene is not None else urdf.scene
    lo, hi = scene.bounds
    assert 1.5 <= hi[2] <= 1.9, hi
    assert abs(lo[2]) < 1e-9  # the wheels touch the ground at z = 0
    assert model.wheel_radius_m == pytest.approx(0.1)
    print(f"robot bounds {lo} .. {hi}, mass {model.mass_kg} kg")


def test_generator_output_is_committed():
    import importlib.util
    spec = importlib.util.spec_from_file_location("make_urdf", DESC / "make_urdf.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["make_urdf"] = mod  # dataclasses look their module up
    try:
        spec.loader.exec_module(mod)
    finally:
        sys.modules.pop("make_urdf", None)
    assert mod.build() == URDF.read_text()


def test_params_match_urdf():
    params = json.loads(PARAMS.read_text())
    urdf = yourdfpy.URDF.load(URDF)
    fk_y = {}
    for w in params["wheels"]:
        child = urdf.joint_map[w["joint"]].child
        t = urdf.get_transform(child, urdf.base_link)
        fk_y[w["joint"]] = t[1, 3]
        assert t[2, 3] == pytest.approx(params["wheel_radius_m"])
        assert w["lateral_offset_m"] == pytest.approx(t[1, 3], abs=1e-12)
        j = urdf.joint_map[w["joint"]]
        assert j.type == "continuous"
        assert j.limit.effort == params["motor_torque_limit_Nm"]
        assert float(j.dynamics.damping) == params["viscous_friction_Nm_s_per_rad"]
        assert np.allclose(j.axis, [0, w["axis_sign"], 0])
    ys = [fk_y[w["joint"]] for w in params["wheels"]]
    assert ys == sorted(ys, reverse=True), "wheel order runs from left (+y) to right"


def _copy(tmp_path: pathlib.Path) -> tuple[pathlib.Path, dict]:
    shutil.copy(URDF, tmp_path / "cmd_robot.urdf")
    return tmp_path / "p.json", json.loads(PARAMS.read_text())


@pytest.mark.parametrize("edit, message", [
    (lambda p: p.__setitem__("wheel_radius_m", 0.11), "wheel_radius_m"),
    (lambda p: p["wheels"][0].__setitem__("lateral_offset_m", 0.2), "lateral_offset_m"),
    (lambda p: p["wheels"][2].__setitem__("axis_sign", -1), "axis_sign"),
    (lambda p: p.__setitem__("motor_torque_limit_Nm", 3.0), "motor_torque_limit_Nm"),
    (lambda p: [w.__setitem__("handedness", 1) for w in p["wheels"]], "rank 3"),
    (lambda p: p.__setitem__("lean_joint", "nope"), "lean joint"),
])
def test_inconsistent_params_are_refused(tmp_path, edit, message):
    path, params = _copy(tmp_path)
    edit(params)
    path.write_text(json.dumps(params))
    with pytest.raises(RobotModelError, match=message):
        RobotModel.load(params_path=path)
