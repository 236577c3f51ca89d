"""``cmd-planner robot check PARAMS.json``: lint a robot description and print what the
planner derives from it.

The lints read the params file and the URDF themselves (to name the file, the joint or
link and the line); the figures come from :class:`planner_core.RobotModel` only, so the
check reports exactly the numbers the planner plans with. A description the model
refuses still gets every lint that applies.
"""

from __future__ import annotations

import json
import math
import pathlib
import re
import xml.etree.ElementTree as ET
from collections.abc import Callable
from typing import Any

import numpy as np

from ._lints import lint_urdf
from ._model import RobotModel
from ._report import DerivedFigures, Problem, ProblemCode, RobotReport, Severity
from ._urdf_lines import UrdfTree, build_tree, line_of, parse_with_lines


def _json_positions(text: str) -> dict[str, int]:
    """JSON pointer → character offset of its member key (or array element) in ``text``,
    which must be valid JSON."""
    dec, ws, out = json.JSONDecoder(), re.compile(r"\s*"), {}

    def value(i: int, ptr: str) -> int:
        i = ws.match(text, i).end()
        out.setdefault(ptr, i)
        if text[i] in "{[":
            close, k = ("}" if text[i] == "{" else "]"), 0
            i = ws.match(text, i + 1).end()
            while text[i] != close:
                if close == "}":
                    key_at = i
                    key, i = json.decoder.scanstring(text, i + 1)
                    child = f"{ptr}/{key.replace('~', '~0').replace('/', '~1')}"
                    out[child] = key_at
                    i = value(ws.match(text, i).end() + 1, child)
                else:
                    i = value(i, f"{ptr}/{k}")
                    k += 1
                i = ws.match(text, i).end()
                if text[i] == ",":
                    i = ws.match(text, i + 1).end()
            return i + 1
        return dec.raw_decode(text, i)[1]

    value(0, "")
    return out


class _Checker:
    """Collects problems while walking one description."""

    def __init__(self, params_path: pathlib.Path) -> None:
        self.params_path = params_path
        self.params_file = str(params_path)
        self.problems: list[Problem] = []
        self.params_text = ""
        self.params_pos: dict[str, int] = {}
        self.urdf_file = ""

    # ---------------------------------------------------------------- recording
    def params_problem(self, code: ProblemCode, pointer: str, message: str,
                       severity: Severity = Severity.ERROR) -> None:
        pos = self.params_pos.get(pointer)
        while pos is None and "/" in pointer:  # fall back to the nearest member present
            pointer_up = pointer.rsplit("/", 1)[0]
            pos = self.params_pos.get(pointer_up)
            pointer = pointer_up if pos is None else pointer
        line = self.params_text.count("\n", 0, pos) + 1 if pos is not None else None
        self.problems.append(Problem(code, message, self.params_file, pointer or None, line, severity))

    def urdf_problem(self, code: ProblemCode, el: ET.Element | None, message: str,
                     severity: Severity = Severity.ERROR, element: str | None = None) -> None:
        """A problem at ``el`` (its line); ``element`` names it if ``el`` has no name."""
        if element is None and el is not None:
            element = f"{el.tag} {el.get('name', '')}".strip()
        self.problems.append(Problem(code, message, self.urdf_file, element, line_of(el), severity))

    # ---------------------------------------------------------------- params
    def read_params(self) -> dict | None:
        try:
            self.params_text = self.params_path.read_text(encoding="utf-8")
        except OSError as exc:
            self.problems.append(Problem(ProblemCode.PARAMS_UNREADABLE,
                                         f"cannot read the params file: {exc.strerror}", self.params_file))
            return None
        try:
            params = json.loads(self.params_text)
        except json.JSONDecodeError as exc:
            self.problems.append(Problem(ProblemCode.PARAMS_UNREADABLE,
                                         f"not valid JSON: {exc.msg} (column {exc.colno})",
                                         self.params_file, None, exc.lineno))
            return None
        self.params_pos = _json_positions(self.params_text)
        if not isinstance(params, dict):
            self.params_problem(ProblemCode.PARAMS_INVALID, "", "the params file must be a JSON object")
            return None
        return params

    def check_params(self, p: dict) -> bool:
        """Types and ranges of the params file; False if the URDF cannot be looked at."""
        bad = ProblemCode.PARAMS_INVALID

        def need(key: str, ok: Callable[[Any], bool], what: str, required: bool = True) -> bool:
            if key not in p:
                if required:
                    self.params_problem(bad, f"/{key}", f"missing {key!r}: {what}")
                return not required
            if not ok(p[key]):
                self.params_problem(bad, f"/{key}", f"{key} must be {what}, got {p[key]!r}")
                return False
            return True

        def number(v: Any) -> bool:
            return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)

        urdf_ok = need("urdf", lambda v: isinstance(v, str) and v != "", "the URDF's path, relative to this file")
        need("lean_joint", lambda v: isinstance(v, str), "the URDF name of the lean joint")
        need("root_link", lambda v: isinstance(v, str), "the URDF root link's name", required=False)
        if need("roller_angle_deg", number, "a number of degrees"):
            gamma = p["roller_angle_deg"]
            if not 0.0 < gamma < 90.0:
                self.params_problem(ProblemCode.ROLLER_ANGLE, "/roller_angle_deg", (
                    f"a roller angle of {gamma:g}° cannot drive a collinear Mecanum base: at 0° the "
                    "rollers lock (cot γ is infinite), at 90° they spin freely and nothing pushes "
                    "sideways; Mecanum wheels have 0° < γ < 90°, usually 45°"))
        need("lean_limit_fell_rad", lambda v: number(v) and 0 < v < math.pi / 2, "in (0, π/2) rad")
        need("yaw_rate_safety_fraction", lambda v: number(v) and 0 < v <= 1, "in (0, 1]")
        need("gravity_m_s2", lambda v: number(v) and v > 0, "a positive number (m/s²)", required=False)
        need("wheel_radius_m", lambda v: number(v) and v > 0, "a positive number (m)", required=False)
        need("motor_torque_limit_Nm", lambda v: number(v) and v > 0, "a positive number (N m)", required=False)
        need("viscous_friction_Nm_s_per_rad", lambda v: number(v) and v >= 0,
             "a non-negative number (N m s/rad)", required=False)
        wheels = p.get("wheels")
        if not isinstance(wheels, list):
            self.params_problem(bad, "/wheels", "missing 'wheels': a list of four wheels, left to right")
            return urdf_ok
        if len(wheels) != 4:
            self.params_problem(ProblemCode.WHEEL_COUNT, "/wheels", (
                f"a collinear Mecanum drive has exactly four wheels on its axle; the params file "
                f"lists {len(wheels)}"))
        names = [w.get("name") for w in wheels if isinstance(w, dict)]
        for i, w in enumerate(wheels):
            ptr = f"/wheels/{i}"
            if not isinstance(w, dict):
                self.params_problem(bad, ptr, "each wheel must be an object with name, joint and handedness")
                continue
            for key in ("name", "joint"):
                if not isinstance(w.get(key), str):
                    self.params_problem(bad, f"{ptr}/{key}", f"wheel {i} needs a string {key!r}")
            if w.get("handedness") not in (-1, 1) or isinstance(w.get("handedness"), bool):
                self.params_problem(bad, f"{ptr}/handedness", (
                    f"handedness must be +1 or -1 (the roller direction s_i in "
                    f"ψ̇_i = (v_xb − l_i φ̇ + s_i v_yb cot γ)/r), got {w.get('handedness')!r}"))
            if "axis_sign" in w and (w["axis_sign"] not in (-1, 1) or isinstance(w["axis_sign"], bool)):
                self.params_problem(bad, f"{ptr}/axis_sign", f"axis_sign must be +1 or -1, got {w['axis_sign']!r}")
            if "lateral_offset_m" in w and not number(w["lateral_offset_m"]):
                self.params_problem(bad, f"{ptr}/lateral_offset_m", "lateral_offset_m must be a number (m)")
            if names.count(w.get("name")) > 1:
                self.params_problem(bad, f"{ptr}/name", f"wheel name {w.get('name')!r} is used twice")
        return urdf_ok

    # ---------------------------------------------------------------- URDF
    def read_urdf(self, urdf_path: pathlib.Path) -> UrdfTree | None:
        self.urdf_file = str(urdf_path)
        try:
            text = urdf_path.read_text(encoding="utf-8")
        except OSError as exc:
            self.params_problem(ProblemCode.URDF_UNREADABLE, "/urdf",
                                f"cannot read the URDF {urdf_path}: {exc.strerror}")
            return None
        try:
            root = parse_with_lines(text)
        except ET.ParseError as exc:
            self.problems.append(Problem(ProblemCode.URDF_PARSE, f"the URDF is not well-formed XML: {exc}",
                                         self.urdf_file, None, exc.position[0]))
            return None
        if root.tag != "robot":
            self.urdf_problem(ProblemCode.URDF_PARSE, root, f"the root element is <{root.tag}>, not <robot>")
            return None
        for el in (*root.findall("link"), *root.findall("joint")):
            if not el.get("name"):
                self.urdf_problem(ProblemCode.URDF_PARSE, el, f"a <{el.tag}> without a name")
                return None
        try:
            return build_tree(root)
        except ValueError as exc:
            self.urdf_problem(ProblemCode.URDF_PARSE, root, f"a malformed number: {exc}")
            return None


def check_robot(params_path: str | pathlib.Path) -> RobotReport:
    """Lint a robot description (its params file and the URDF it names) and, if the
    planner's model loads it, report the figures the planner derives."""
    return check_and_load(params_path)[0]


def check_and_load(params_path: str | pathlib.Path) -> tuple[RobotReport, RobotModel | None]:
    """:func:`check_robot`, and the model it loaded (None if it did not load)."""
    params_path = pathlib.Path(params_path)
    ck = _Checker(params_path)
    params = ck.read_params()
    urdf_path = None
    if params is not None and ck.check_params(params):
        urdf_path = (params_path.parent / params["urdf"]).resolve()
        tree = ck.read_urdf(urdf_path)
        if tree is not None:
            lint_urdf(ck, params, tree, urdf_path.parent)
    model = _load(ck, params_path) if params is not None and urdf_path is not None else None
    figures = _figures(model) if model is not None else None
    report = RobotReport(str(params_path), str(urdf_path) if urdf_path else None, figures,
                         tuple(ck.problems))
    return report, model


def _load(ck: _Checker, params_path: pathlib.Path) -> RobotModel | None:
    """The planner's own model; a refusal is a problem only if no lint explained it."""
    try:
        return RobotModel.load(params_path=params_path)
    except Exception as exc:  # RobotModelError, or a KeyError/TypeError from a bad params file
        if not any(p.severity is Severity.ERROR for p in ck.problems):
            ck.problems.append(Problem(ProblemCode.MODEL_REJECTED,
                                       f"the planner's model refuses this robot: {exc}", ck.params_file))
        return None


def _figures(model: RobotModel) -> DerivedFigures:
    """The figures of a loaded model, as the planner has them."""
    c = model.constants
    h = model.dynamics.input_matrix
    sv = np.linalg.svd(h, compute_uv=False)
    rank = int(np.sum(sv > 1e-9 * sv[0])) if sv[0] > 0 else 0
    return DerivedFigures(
        name=model.name, mass_kg=model.mass_kg, body_mass_kg=model.body_mass_kg,
        body_com_height_m=model.body_com_height_m, wheel_radius_m=model.wheel_radius_m,
        roller_angle_deg=math.degrees(model.roller_angle_rad), a_kg_m=c.a_kg_m,
        b_kg_m2=c.b_kg_m2, d_Nm_per_rad=c.d_Nm_per_rad, e_kg_m2=c.e_kg_m2, k_kg_m2=c.k_kg_m2,
        a_wheel_kg_m=c.a_wheel_kg_m, lambda_m=c.lambda_m,
        singularity_yaw_rate_rad_s=c.singularity_yaw_rate_rad_s,
        max_yaw_rate_rad_s=model.max_yaw_rate_rad_s,
        lean_rad_per_m_s2=c.a_kg_m / c.d_Nm_per_rad,
        wheel_order=model.wheel_names, torque_limit_Nm=tuple(model.torque_limit_Nm.tolist()),
        wheel_rate_map=np.array(model.dynamics.wheel_rate_map, dtype=float),
        input_matrix_rank=rank, input_matrix_singular_values=tuple(float(v) for v in sv))



def check_main(argv: list[str] | None = None, prog: str = "cmd-planner robot check") -> int:
    """Check robot descriptions; print each report. Exit 0 if all can be served, 1 if not."""
    import argparse
    import sys

    ap = argparse.ArgumentParser(prog=prog, description=(
        "Lint a robot description (params file + the URDF it names) and print what the "
        "planner derives from it (docs/robots.md)."))
    ap.add_argument("params", nargs="+", metavar="PARAMS.json", help="robot params file(s)")
    ap.add_argument("--json", action="store_true", help="print the reports as JSON")
    args = ap.parse_args(argv)
    reports = [check_robot(p) for p in args.params]
    if args.json:
        out = [r.to_json() for r in reports]
        print(json.dumps(out[0] if len(out) == 1 else out, indent=2))
    else:
        print("\n\n".join(r.format() for r in reports))
    sys.stdout.flush()
    return 0 if all(r.ok for r in reports) else 1
