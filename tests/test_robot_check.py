"""`cmd-planner robot check`: every shipped robot passes clean, and each broken variant
(one property broken per case, written from a shipped robot into tmp_path) is flagged
with the right code, at the right file, element and line."""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import re
import shutil
from collections.abc import Callable

import numpy as np
import pytest

import robot_description
from planner_core import RobotModel
from planner_core.robot import ProblemCode, Severity, check_main, check_robot, resolve_mesh_uri

ROOT = pathlib.Path(__file__).resolve().parent.parent
DESC = robot_description.directory()
SHIPPED = sorted(p for p in DESC.rglob("*.params.json") if "test_models" not in p.parts)


def test_there_are_two_shipped_robots():
    assert {p.name for p in SHIPPED} >= {"cmd_robot.params.json", "mini_cmd.params.json"}


@pytest.mark.parametrize("params", SHIPPED, ids=lambda p: p.stem)
def test_shipped_robot_passes_clean_and_figures_are_the_models(params):
    report = check_robot(params)
    print(report.format())
    assert report.ok and report.problems == ()
    model = RobotModel.load(params_path=params)
    f = report.figures
    assert f.name == model.name and f.lambda_m == model.lambda_m
    assert f.singularity_yaw_rate_rad_s == model.singularity_yaw_rate_rad_s
    assert f.max_yaw_rate_rad_s == pytest.approx(
        model.yaw_rate_safety_fraction * model.singularity_yaw_rate_rad_s, rel=1e-12)
    assert f.wheel_order == model.wheel_names
    assert f.input_matrix_rank == 3
    # ψ̇ = T ζ̇_b is the rolling constraint: rolling forward at 1 m/s turns each wheel at
    # ±1/r (the sign is the joint's axis sign).
    signs = [w.axis_sign for w in model.wheels]
    np.testing.assert_allclose(f.wheel_rate_map[:, 0], np.array(signs) / model.wheel_radius_m)
    # Steady lean: the internal equation at constant acceleration, A v̇ = D θ.
    assert f.lean_rad_per_m_s2 == pytest.approx(model.constants.a_kg_m / model.constants.d_Nm_per_rad)


# ----------------------------------------------------------------------------- variants
@dataclasses.dataclass(frozen=True)
class Case:
    """One broken property."""

    id: str
    code: ProblemCode
    urdf: Callable[[str], str] | None = None
    params: Callable[[dict], None] | None = None
    in_file: str = "urdf"  # which file the problem must point at
    element: str | None = None  # expected element (None: not checked)
    line_pattern: str | None = None  # regex of the line the problem must point at
    robot: str = "cmd_robot"
    severity: Severity = Severity.ERROR


def sub(old: str, new: str, count: int = 1) -> Callable[[str], str]:
    """Replace exactly ``count`` occurrences (fails loudly if the shipped file changed)."""
    def edit(text: str) -> str:
        assert text.count(old) == count, (old, text.count(old))
        return text.replace(old, new)
    return edit


def joint_block(name: str, old: str, new: str) -> Callable[[str], str]:
    """Replace ``old`` inside the ``<joint name=NAME>`` element only."""
    def edit(text: str) -> str:
        start = text.index(f'<joint name="{name}"')
        end = text.index("</joint>", start)
        block = text[start:end]
        assert block.count(old) == 1, (name, old)
        return text[:start] + block.replace(old, new) + text[end:]
    return edit


def link_block(name: str, old: str, new: str) -> Callable[[str], str]:
    def edit(text: str) -> str:
        start = text.index(f'<link name="{name}"')
        end = text.index("</link>", start)
        block = text[start:end]
        assert block.count(old) == 1, (name, old)
        return text[:start] + block.replace(old, new) + text[end:]
    return edit


def body_com_below(text: str) -> str:
    """Every leaning part's centre of mass mirrored below the lean axis (one property:
    where the body's mass sits)."""
    for name in ("body_link", "mast_link", "head_link", "front_pack_link", "rear_pack_link"):
        start = text.index(f'<link name="{name}"')
        end = text.index("</inertial>", start)
        block = text[start:end]
        block = re.sub(r'(<origin xyz="\S+ \S+ )(\S+)"',
                       lambda m: f'{m.group(1)}{-float(m.group(2)):g}"', block, count=1)
        text = text[:start] + block + text[end:]
    return text


def set_key(pointer: str, value) -> Callable[[dict], None]:
    def edit(p: dict) -> None:
        *parents, last = pointer.strip("/").split("/")
        node = p
        for k in parents:
            node = node[int(k)] if isinstance(node, list) else node[k]
        if isinstance(node, list):
            node[int(last)] = value
        else:
            node[last] = value
    return edit


def _all_handedness_plus(p: dict) -> None:
    for w in p["wheels"]:
        w["handedness"] = 1


FIFTH_WHEEL = """  <link name="wheel_extra_link"><inertial><mass value="0.1"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial></link>
  <joint name="wheel_extra_joint" type="continuous">
    <parent link="axle_link"/><child link="wheel_extra_link"/>
    <origin xyz="0 0.3 0.1"/><axis xyz="0 1 0"/>
  </joint>
</robot>"""

CASES = [
    Case("xml_broken", ProblemCode.URDF_PARSE, urdf=sub('<joint name="lean_joint" type="revolute">',
                                                         '<joint name="lean_joint" type="revolute"'),
         line_pattern=r'<parent link="axle_link"/>'),
    Case("lean_joint_missing", ProblemCode.MISSING_JOINT, params=set_key("/lean_joint", "tilt_joint"),
         in_file="params", element="/lean_joint", line_pattern=r'"lean_joint"'),
    Case("wheel_joint_missing", ProblemCode.MISSING_JOINT,
         params=set_key("/wheels/2/joint", "wheel_right_middle_joint"),
         in_file="params", element="/wheels/2/joint", line_pattern=r"wheel_right_middle_joint"),
    Case("root_link_missing", ProblemCode.MISSING_LINK, params=set_key("/root_link", "base_link"),
         in_file="params", element="/root_link", line_pattern=r'"root_link"'),
    Case("three_wheels_in_params", ProblemCode.WHEEL_COUNT, params=lambda p: p["wheels"].pop(),
         in_file="params", element="/wheels", line_pattern=r'"wheels"'),
    Case("five_wheel_joints", ProblemCode.WHEEL_COUNT, urdf=sub("</robot>", FIFTH_WHEEL),
         element="robot cmd_robot", line_pattern=r"<robot name"),
    Case("wheel_off_the_axle_line", ProblemCode.WHEEL_AXES_NOT_COLLINEAR,
         urdf=joint_block("wheel_right_outer_joint", 'xyz="0 -0.055 0"', 'xyz="0.03 -0.055 0"'),
         element="joint wheel_right_outer_joint", line_pattern=r'<joint name="wheel_right_outer_joint"'),
    Case("wheel_axis_tilted", ProblemCode.WHEEL_AXES_NOT_COLLINEAR,
         urdf=joint_block("wheel_left_inner_joint", '<axis xyz="0 1 0"/>', '<axis xyz="0 1 0.2"/>'),
         element="joint wheel_left_inner_joint", line_pattern=r'<joint name="wheel_left_inner_joint"'),
    Case("lean_joint_prismatic", ProblemCode.LEAN_JOINT_NOT_REVOLUTE,
         urdf=sub('<joint name="lean_joint" type="revolute">', '<joint name="lean_joint" type="prismatic">'),
         element="joint lean_joint", line_pattern=r'<joint name="lean_joint"'),
    Case("lean_joint_continuous", ProblemCode.LEAN_JOINT_NOT_REVOLUTE,
         urdf=sub('<joint name="lean_joint" type="revolute">', '<joint name="lean_joint" type="continuous">'),
         element="joint lean_joint", line_pattern=r'<joint name="lean_joint"'),
    Case("lean_about_x", ProblemCode.LEAN_AXIS,
         urdf=joint_block("lean_joint", '<axis xyz="0 1 0"/>', '<axis xyz="1 0 0"/>'),
         element="joint lean_joint", line_pattern=r'<joint name="lean_joint"'),
    Case("lean_above_the_axle", ProblemCode.LEAN_AXIS,
         urdf=joint_block("lean_joint", 'xyz="0 0 0.1"', 'xyz="0 0 0.25"'),
         element="joint lean_joint", line_pattern=r'<joint name="lean_joint"'),
    Case("roller_angle_0", ProblemCode.ROLLER_ANGLE, params=set_key("/roller_angle_deg", 0.0),
         in_file="params", element="/roller_angle_deg", line_pattern=r'"roller_angle_deg"'),
    Case("roller_angle_90", ProblemCode.ROLLER_ANGLE, params=set_key("/roller_angle_deg", 90),
         in_file="params", element="/roller_angle_deg", line_pattern=r'"roller_angle_deg"'),
    Case("one_handedness", ProblemCode.H_RANK, params=_all_handedness_plus,
         in_file="params", element="/wheels", line_pattern=r'"wheels"'),
    Case("inertia_negative", ProblemCode.INERTIA_NOT_POSITIVE_DEFINITE,
         urdf=link_block("body_link", 'ixx="', 'ixx="-'),
         element="link body_link", line_pattern=r'<inertia ixx="-'),
    Case("inertia_triangle", ProblemCode.INERTIA_TRIANGLE,
         urdf=link_block("head_link", 'izz="', 'izz="1'),
         element="link head_link", line_pattern=r'izz="1'),
    Case("body_below_the_axle", ProblemCode.COM_NOT_ABOVE_AXLE, urdf=body_com_below,
         element="joint lean_joint", line_pattern=r'<joint name="lean_joint"'),
    Case("radius_disagrees", ProblemCode.PARAMS_URDF_MISMATCH, params=set_key("/wheel_radius_m", 0.11),
         element="link wheel_left_outer_link", line_pattern=r'<link name="wheel_left_outer_link"'),
    Case("offset_disagrees", ProblemCode.PARAMS_URDF_MISMATCH,
         params=set_key("/wheels/0/lateral_offset_m", 0.2),
         element="joint wheel_left_outer_joint", line_pattern=r'<joint name="wheel_left_outer_joint"'),
    Case("effort_disagrees", ProblemCode.PARAMS_URDF_MISMATCH,
         urdf=joint_block("wheel_right_inner_joint", 'effort="12"', 'effort="10"'),
         element="joint wheel_right_inner_joint", line_pattern=r'<joint name="wheel_right_inner_joint"'),
    Case("damping_disagrees", ProblemCode.PARAMS_URDF_MISMATCH,
         params=set_key("/viscous_friction_Nm_s_per_rad", 0.05),
         element="joint wheel_left_outer_joint", line_pattern=r'<joint name="wheel_left_outer_joint"'),
    Case("axis_sign_disagrees", ProblemCode.PARAMS_URDF_MISMATCH, params=set_key("/wheels/3/axis_sign", -1),
         element="joint wheel_right_outer_joint", line_pattern=r'<joint name="wheel_right_outer_joint"'),
    Case("mast_on_a_hinge", ProblemCode.EXTRA_JOINT,
         urdf=sub('<joint name="mast_joint" type="fixed">', '<joint name="mast_joint" type="revolute">'),
         element="joint mast_joint", line_pattern=r'<joint name="mast_joint"'),
    Case("wheel_without_cylinder", ProblemCode.WHEEL_GEOMETRY,
         urdf=lambda t: _drop_collision(t, "wheel_left_inner_link"),
         element="link wheel_left_inner_link", line_pattern=r'<link name="wheel_left_inner_link"'),
    Case("params_not_json", ProblemCode.PARAMS_UNREADABLE, params=None, in_file="params",
         line_pattern=r'"roller_angle_deg"'),
    Case("wheel_link_mesh_missing", ProblemCode.MESH_MISSING, robot="mini_cmd",
         urdf=sub('filename="meshes/wheel.obj"', 'filename="meshes/wheel_v2.obj"', count=4),
         element="link wheel_left_outer_link", line_pattern=r"wheel_v2.obj", severity=Severity.WARNING),
    Case("package_mesh_missing", ProblemCode.MESH_MISSING, robot="mini_cmd",
         urdf=sub("package://mini_cmd/meshes/head.stl", "package://mini_cmd/meshes/head.ply.stl"),
         element="link head_link", line_pattern=r"head.ply.stl", severity=Severity.WARNING),
    Case("mesh_format", ProblemCode.MESH_FORMAT, robot="mini_cmd",
         urdf=sub("package://mini_cmd/meshes/mast.stl", "package://mini_cmd/meshes/mast.ply"),
         element="link mast_link", line_pattern=r"mast.ply", severity=Severity.WARNING),
]


def _drop_collision(text: str, link: str) -> str:
    start = text.index(f'<link name="{link}"')
    a = text.index("<collision>", start)
    b = text.index("</collision>", a) + len("</collision>")
    return text[:a] + "<!-- no collision -->" + text[b:]


def write_variant(tmp_path: pathlib.Path, case: Case) -> tuple[pathlib.Path, pathlib.Path]:
    """Copy the shipped robot (meshes included) and break one property; return the
    (params, URDF) paths."""
    src_params = next(p for p in SHIPPED if p.name == f"{case.robot}.params.json")
    dest = tmp_path / case.robot
    if case.robot == "cmd_robot":  # shares robot_description/ with the generator
        dest.mkdir()
        for name in ("cmd_robot.urdf", "cmd_robot.params.json"):
            shutil.copy(DESC / name, dest / name)
    else:
        shutil.copytree(src_params.parent, dest)
    params_path = dest / src_params.name
    params = json.loads(params_path.read_text())
    urdf_path = dest / params["urdf"]
    if case.urdf is not None:
        urdf_path.write_text(case.urdf(urdf_path.read_text()))
    if case.params is not None:
        case.params(params)
    text = json.dumps(params, indent=2)
    if case.id == "params_not_json":
        text = text.replace('"roller_angle_deg": 45.0', '"roller_angle_deg": 45.0,,')
    params_path.write_text(text)
    return params_path, urdf_path


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.id)
def test_broken_variant_is_flagged_where_it_is(tmp_path, case):
    params_path, urdf_path = write_variant(tmp_path, case)
    report = check_robot(params_path)
    print(report.format())
    hits = [p for p in report.problems if p.code is case.code]
    assert hits, f"{case.code.value} not among {[p.code.value for p in report.problems]}"
    p = hits[0]
    assert p.severity is case.severity
    target = params_path if case.in_file == "params" else urdf_path
    assert pathlib.Path(p.file).resolve() == target.resolve()
    if case.element is not None:
        assert p.element == case.element
    lines = target.read_text().splitlines()
    expected = [i + 1 for i, text in enumerate(lines) if re.search(case.line_pattern, text)]
    assert p.line in expected, (p.line, expected, p.format())
    # An error means the robot cannot be served; a warning alone does not.
    assert report.ok is (case.severity is Severity.WARNING)
    # The lint explains it; the model's own refusal is not reported on top.
    assert ProblemCode.MODEL_REJECTED not in report.codes


def test_every_problem_code_is_documented():
    doc = (ROOT / "docs" / "robots.md").read_text()
    missing = [c.value for c in ProblemCode if f"`{c.value}`" not in doc]
    assert not missing


def test_every_lint_code_has_a_case_or_a_reason():
    covered = {c.code for c in CASES}
    # PARAMS_INVALID: field checks, covered below; URDF_UNREADABLE: below; ROOT_LINK,
    # WHEEL_ORDER, MASS_NOT_POSITIVE, MODEL_REJECTED: below.
    assert covered | {ProblemCode.PARAMS_INVALID, ProblemCode.URDF_UNREADABLE, ProblemCode.ROOT_LINK,
                      ProblemCode.WHEEL_ORDER, ProblemCode.MASS_NOT_POSITIVE,
                      ProblemCode.MODEL_REJECTED, ProblemCode.WHEEL_JOINT_TYPE} == set(ProblemCode)


@pytest.mark.parametrize(("pointer", "value", "code"), [
    ("/wheels/1/handedness", 0, ProblemCode.PARAMS_INVALID),
    ("/yaw_rate_safety_fraction", 1.5, ProblemCode.PARAMS_INVALID),
    ("/urdf", "nowhere.urdf", ProblemCode.URDF_UNREADABLE),
    ("/wheels/0/name", "left_inner", ProblemCode.PARAMS_INVALID),
])
def test_params_field_problems_name_the_pointer(tmp_path, pointer, value, code):
    case = Case("field", code, params=set_key(pointer, value), in_file="params")
    params_path, _ = write_variant(tmp_path, case)
    report = check_robot(params_path)
    hit = next(p for p in report.problems if p.code is code)
    assert hit.element == pointer and hit.line is not None and not report.ok
    assert pointer.rsplit("/", 1)[-1] in params_path.read_text().splitlines()[hit.line - 1]


def test_wheel_joint_type_root_link_mass_and_order(tmp_path):
    case = Case("several", ProblemCode.WHEEL_JOINT_TYPE,
                urdf=lambda t: joint_block("wheel_left_outer_joint", 'type="continuous"', 'type="prismatic"')(
                    link_block("mast_link", '<mass value="4"/>', '<mass value="-4"/>')(t)),
                params=lambda p: p["wheels"].reverse())
    params_path, _ = write_variant(tmp_path, case)
    codes = check_robot(params_path).codes
    assert {ProblemCode.WHEEL_JOINT_TYPE, ProblemCode.MASS_NOT_POSITIVE} <= codes
    # Wheels listed right to left: a warning only (the order is the params file's to choose).
    case = Case("order", ProblemCode.WHEEL_ORDER, params=lambda p: p["wheels"].reverse())
    (tmp_path / "b").mkdir()
    params_path, _ = write_variant(tmp_path / "b", case)
    report = check_robot(params_path)
    assert report.codes == {ProblemCode.WHEEL_ORDER} and report.ok
    case = Case("two_roots", ProblemCode.ROOT_LINK,
                urdf=sub("</robot>", '  <link name="stray_link"/>\n</robot>'))
    (tmp_path / "c").mkdir()
    params_path, _ = write_variant(tmp_path / "c", case)
    assert ProblemCode.ROOT_LINK in check_robot(params_path).codes


def test_model_rejection_is_reported_when_no_lint_explains_it(tmp_path):
    """A wheel mounted on the body while the others sit on the axle: every lint passes,
    the model refuses (all wheels must hang from the same link)."""
    text = (DESC / "cmd_robot.urdf").read_text()
    case = Case("mixed_mounts", ProblemCode.MODEL_REJECTED, urdf=lambda t: t)
    params_path, urdf_path = write_variant(tmp_path, case)
    # Hang the left bogie (and its two wheels) from the body at the axle: same geometry.
    text = joint_block("left_bogie_joint", '<parent link="axle_link"/>', '<parent link="body_link"/>')(text)
    text = joint_block("left_bogie_joint", 'xyz="0 0.13 0.1"', 'xyz="0 0.13 0"')(text)
    urdf_path.write_text(text)
    report = check_robot(params_path)
    assert report.codes == {ProblemCode.MODEL_REJECTED} and report.figures is None and not report.ok
    assert "same link" in report.problems[0].message


def test_resolve_mesh_uri(tmp_path):
    pkg = tmp_path / "my_robot"
    (pkg / "meshes").mkdir(parents=True)
    (pkg / "meshes" / "a.stl").write_bytes(b"x")
    (pkg / "urdf").mkdir()
    urdf_dir = pkg / "urdf"
    assert resolve_mesh_uri("package://my_robot/meshes/a.stl", urdf_dir) == pkg / "meshes" / "a.stl"
    assert resolve_mesh_uri("package://my_robot/meshes/a.stl", pkg) == pkg / "meshes" / "a.stl"
    assert resolve_mesh_uri("../meshes/a.stl", urdf_dir) == (urdf_dir / "../meshes/a.stl")
    assert resolve_mesh_uri(f"file://{pkg}/meshes/a.stl", tmp_path) == pkg / "meshes" / "a.stl"
    assert resolve_mesh_uri("package://renamed/meshes/a.stl", pkg) == pkg / "meshes" / "a.stl"
    assert resolve_mesh_uri("meshes/b.stl", pkg) is None


def test_check_main_exit_status_and_json(tmp_path, capsys):
    assert check_main([str(p) for p in SHIPPED]) == 0
    out = capsys.readouterr().out
    assert out.count("OK: 0 error(s)") == len(SHIPPED)
    params_path, _ = write_variant(tmp_path, CASES[[c.id for c in CASES].index("one_handedness")])
    assert check_main([str(params_path), "--json"]) == 1
    body = json.loads(capsys.readouterr().out)
    assert body["ok"] is False and body["problems"][0]["code"] == "h_rank"
    assert math.isfinite(body["problems"][0]["line"])
