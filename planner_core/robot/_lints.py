"""The URDF lints of the robot check, one function per concern (docs/robots.md lists
each code). Geometry is taken at the zero configuration in the root link's frame."""

from __future__ import annotations

import itertools
import math
import pathlib
from typing import TYPE_CHECKING

import numpy as np

from ._report import ProblemCode as C
from ._report import Severity
from ._urdf_lines import MESH_SUFFIXES, JointPose, UrdfTree, origin_transform, resolve_mesh_uri

if TYPE_CHECKING:
    from ._check import _Checker

_TOL = 1e-6  # geometry tolerance (m, and unit-vector components)
_MATCH_TOL = 1e-9  # params copies of URDF values must match as RobotModel requires
_Y = np.array([0.0, 1.0, 0.0])
_WARN = Severity.WARNING


def lint_urdf(ck: _Checker, params: dict, tree: UrdfTree, urdf_dir: pathlib.Path) -> None:
    _root(ck, params, tree)
    wheels = _wheels(ck, params, tree)
    _lean(ck, params, tree, wheels)
    _joints(ck, params, tree)
    _rank(ck, params, wheels)
    _inertias(ck, tree)
    _com(ck, params, tree)
    _meshes(ck, tree, urdf_dir)


def _root(ck: _Checker, params: dict, tree: UrdfTree) -> None:
    root_link = params.get("root_link")
    if root_link is not None and root_link not in tree.links:
        ck.params_problem(C.MISSING_LINK, "/root_link",
                          f"root link {root_link!r} is not a link of {pathlib.Path(ck.urdf_file).name}")
    elif len(tree.roots) != 1:
        ck.urdf_problem(C.ROOT_LINK, tree.root, (
            f"the URDF must be one tree with one root link (the non-leaning axle); it has "
            f"{len(tree.roots)}: {', '.join(tree.roots) or 'none (a loop)'}"))
    elif root_link is not None and tree.roots[0] != root_link:
        ck.urdf_problem(C.ROOT_LINK, tree.links[tree.roots[0]],
                        f"the URDF's root link is {tree.roots[0]!r}, the params file says {root_link!r}")


def _wheels(ck: _Checker, params: dict, tree: UrdfTree) -> list[tuple[int, dict, JointPose, float]]:
    """Lint the wheels; return (index, params entry, pose, radius) of those that exist."""
    found = []
    for i, w in enumerate(params.get("wheels", [])):
        if not isinstance(w, dict) or not isinstance(w.get("joint"), str):
            continue
        jp = tree.joints.get(w["joint"])
        if jp is None:
            ck.params_problem(C.MISSING_JOINT, f"/wheels/{i}/joint", (
                f"wheel joint {w['joint']!r} is not a joint of {pathlib.Path(ck.urdf_file).name}"
                + _unlisted(params, tree, "continuous")))
            continue
        if jp.type not in ("continuous", "revolute"):
            ck.urdf_problem(C.WHEEL_JOINT_TYPE, jp.element,
                            f"a wheel joint must be continuous (it is {jp.type!r})")
            continue
        link = tree.links.get(jp.child)
        cyl = link.findall("collision/geometry/cylinder") if link is not None else []
        if len(cyl) != 1:
            ck.urdf_problem(C.WHEEL_GEOMETRY, link if link is not None else jp.element, (
                f"wheel link {jp.child!r} needs exactly one collision cylinder (the planner reads "
                f"the wheel radius from it); it has {len(cyl)}"))
            continue
        found.append((i, w, jp, float(cyl[0].get("radius", "nan"))))
    if not found:
        return found
    radii = [r for *_, r in found]
    if max(radii) - min(radii) > _MATCH_TOL or not all(r > 0 for r in radii):
        for _, _, jp, r in found:
            ck.urdf_problem(C.WHEEL_GEOMETRY, tree.links[jp.child],
                            f"the wheels must share one positive radius; this one is {r:g} m "
                            f"(all: {', '.join(f'{v:g}' for v in radii)})")
        return []
    r = radii[0]
    # Collinear: every axis parallel to the first, every centre on the first's line.
    _, _, j0, _ = found[0]
    for _, _, jp, _ in found[1:]:
        off = np.cross(jp.position_m - j0.position_m, j0.axis)
        if np.linalg.norm(np.cross(jp.axis, j0.axis)) > _TOL or np.linalg.norm(off) > _TOL:
            ck.urdf_problem(C.WHEEL_AXES_NOT_COLLINEAR, jp.element, (
                f"wheel axes must lie on one line (the axle): {jp.name} turns about "
                f"{_v(jp.axis)} through {_v(jp.position_m)} m, {j0.name} about {_v(j0.axis)} "
                f"through {_v(j0.position_m)} m"))
            return []
    if np.linalg.norm(np.cross(j0.axis, _Y)) > _TOL:
        ck.urdf_problem(C.WHEEL_AXES_NOT_COLLINEAR, j0.element, (
            f"the wheels share an axle along {_v(j0.axis)}, but REP-103 puts the axle along y "
            "(x forward, y left, z up): turn the root link's frame"))
        return []
    for _, _, jp, _ in found:
        x, _, z = jp.position_m
        if abs(x) > _TOL or abs(z - r) > _TOL:
            ck.urdf_problem(C.WHEEL_GEOMETRY, jp.element, (
                f"the wheel centre is at x={x:g}, z={z:g} m; the root link's origin must be on "
                f"the ground directly under the axle (x=0, z=r={r:g} m)"))
    lats = [float(jp.position_m[1]) for _, _, jp, _ in found]
    if len(found) == 4 and not all(a > b for a, b in itertools.pairwise(lats)):
        ck.params_problem(C.WHEEL_ORDER, "/wheels", (
            "the wheel order is left (+y_b) to right, but the URDF puts these wheels at y = "
            + ", ".join(f"{v:+g}" for v in lats) + " m: torques and wheel rates follow the "
            "params order, so check it is the order you mean"), _WARN)
    _mismatches(ck, params, tree, found, r)
    return found


def _mismatches(ck: _Checker, params: dict, tree: UrdfTree, found: list, r: float) -> None:
    """The params file's copies of URDF values (RobotModel refuses a mismatch)."""
    if "wheel_radius_m" in params and abs(params["wheel_radius_m"] - r) > _MATCH_TOL:
        ck.urdf_problem(C.PARAMS_URDF_MISMATCH, tree.links[found[0][2].child],
                        f"/wheel_radius_m is {params['wheel_radius_m']:g} m, the URDF's wheel "
                        f"collision cylinders have radius {r:g} m")
    for i, w, jp, _ in found:
        lat, sign = float(jp.position_m[1]), 1 if jp.axis[1] > 0 else -1
        if isinstance(w.get("lateral_offset_m"), int | float) and abs(w["lateral_offset_m"] - lat) > _MATCH_TOL:
            ck.urdf_problem(C.PARAMS_URDF_MISMATCH, jp.element,
                            f"/wheels/{i}/lateral_offset_m is {w['lateral_offset_m']:g} m, the URDF "
                            f"puts the wheel centre at y = {lat:g} m")
        if w.get("axis_sign", sign) != sign:
            ck.urdf_problem(C.PARAMS_URDF_MISMATCH, jp.element,
                            f"/wheels/{i}/axis_sign is {w['axis_sign']:+d}, the URDF's joint axis "
                            f"is {_v(jp.axis)} ({sign:+d} y_b)")
        lim, dyn = jp.element.find("limit"), jp.element.find("dynamics")
        effort = float(lim.get("effort")) if lim is not None and lim.get("effort") else None
        if effort is not None and "motor_torque_limit_Nm" in params \
                and abs(effort - params["motor_torque_limit_Nm"]) > _MATCH_TOL:
            ck.urdf_problem(C.PARAMS_URDF_MISMATCH, jp.element,
                            f"/motor_torque_limit_Nm is {params['motor_torque_limit_Nm']:g} N m, this "
                            f"joint's <limit effort> is {effort:g} N m")
        damping = float(dyn.get("damping", 0.0)) if dyn is not None else 0.0
        if "viscous_friction_Nm_s_per_rad" in params \
                and abs(damping - params["viscous_friction_Nm_s_per_rad"]) > 1e-12:
            ck.urdf_problem(C.PARAMS_URDF_MISMATCH, jp.element,
                            f"/viscous_friction_Nm_s_per_rad is {params['viscous_friction_Nm_s_per_rad']:g}"
                            f", this joint's <dynamics damping> is {damping:g} N m s/rad")


def _lean(ck: _Checker, params: dict, tree: UrdfTree, wheels: list) -> None:
    name = params.get("lean_joint")
    jp = tree.joints.get(name) if isinstance(name, str) else None
    if jp is None:
        if isinstance(name, str):
            ck.params_problem(C.MISSING_JOINT, "/lean_joint", (
                f"lean joint {name!r} is not a joint of {pathlib.Path(ck.urdf_file).name}"
                + _unlisted(params, tree, "revolute")))
        return
    if jp.type != "revolute":
        ck.urdf_problem(C.LEAN_JOINT_NOT_REVOLUTE, jp.element, (
            f"the lean joint must be revolute (with limits), it is {jp.type!r}"))
        return
    if np.linalg.norm(jp.axis - _Y) > _TOL:
        ck.urdf_problem(C.LEAN_AXIS, jp.element, (
            f"the lean joint must turn about the axle, +y_b (a positive lean tips the body "
            f"forward, toward +x_b); its axis is {_v(jp.axis)} in the root frame"))
        return
    if wheels:
        _, _, j0, r = wheels[0]
        off = np.cross(jp.position_m - j0.position_m, _Y)
        if np.linalg.norm(off) > _TOL:
            ck.urdf_problem(C.LEAN_AXIS, jp.element, (
                f"the lean joint must sit on the axle (x=0, z=r={r:g} m); it is at "
                f"{_v(jp.position_m)} m"))


def _wheel_joint_names(params: dict) -> set:
    return {w.get("joint") for w in params.get("wheels", []) if isinstance(w, dict)}


def _unlisted(params: dict, tree: UrdfTree, jtype: str) -> str:
    """A hint naming the URDF's joints of this type that the params file does not name."""
    named = _wheel_joint_names(params) | {params.get("lean_joint")}
    free = [j.name for j in tree.joints.values() if j.type == jtype and j.name not in named]
    return f" (its unlisted {jtype} joints: {', '.join(free)})" if free else ""


def _joints(ck: _Checker, params: dict, tree: UrdfTree) -> None:
    wheel_joints = _wheel_joint_names(params)
    moving = [j for j in tree.joints.values() if j.type != "fixed"]
    spinning = [j for j in moving if j.type == "continuous" and j.name != params.get("lean_joint")]
    # A misnamed joint is reported once, as missing (with the unlisted names as a hint).
    hinted = set()
    if params.get("lean_joint") not in tree.joints:
        hinted.add("revolute")
    if any(n not in tree.joints for n in wheel_joints):
        hinted.add("continuous")
    if len(spinning) != 4:
        ck.urdf_problem(C.WHEEL_COUNT, tree.root, (
            f"a collinear Mecanum drive has four wheel joints (continuous); the URDF has "
            f"{len(spinning)}: {', '.join(j.name for j in spinning) or 'none'}"))
    for j in moving:
        if j.name != params.get("lean_joint") and j.name not in wheel_joints and j.type not in hinted:
            ck.urdf_problem(C.EXTRA_JOINT, j.element, (
                f"{j.type} joint {j.name!r} is neither the lean joint nor a wheel in the params "
                "file: the planner's model has only those (make it fixed, or list it)"))


def _rank(ck: _Checker, params: dict, wheels: list) -> None:
    """H = Tᵀ B has rank 3 exactly when the rows [1, s_i cot γ, −l_i] span R³."""
    gamma = params.get("roller_angle_deg")
    if len(wheels) != 4 or not isinstance(gamma, int | float) or not 0 < gamma < 90:
        return
    s = [w.get("handedness") for _, w, _, _ in wheels]
    if any(v not in (-1, 1) for v in s):
        return
    cot = 1.0 / math.tan(math.radians(gamma))
    rows = np.array([[1.0, si * cot, -float(jp.position_m[1])] for si, (_, _, jp, _) in zip(s, wheels, strict=True)])
    rank = int(np.linalg.matrix_rank(rows, tol=1e-9))
    if rank < 3:
        ck.params_problem(C.H_RANK, "/wheels", (
            f"with handedness s = ({', '.join(f'{v:+d}' for v in s)}) the input matrix H has rank "
            f"{rank}, not 3: the four wheels cannot drive, strafe and turn independently. A "
            "collinear Mecanum drive needs both roller directions, e.g. (+1, -1, -1, +1)"))


def _inertias(ck: _Checker, tree: UrdfTree) -> None:
    for name, link in tree.links.items():
        inertial = link.find("inertial")
        if inertial is None:
            continue
        mass_el, i_el = inertial.find("mass"), inertial.find("inertia")
        try:
            m = float(mass_el.get("value")) if mass_el is not None else 0.0
            g = {k: float(i_el.get(k, "0")) if i_el is not None else 0.0
                 for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
        except (TypeError, ValueError):
            ck.urdf_problem(C.URDF_PARSE, inertial, f"link {name!r}: a malformed mass or inertia",
                            element=f"link {name}")
            continue
        tensor = np.array([[g["ixx"], g["ixy"], g["ixz"]], [g["ixy"], g["iyy"], g["iyz"]],
                           [g["ixz"], g["iyz"], g["izz"]]])
        if m < 0 or not math.isfinite(m):
            ck.urdf_problem(C.MASS_NOT_POSITIVE, mass_el, f"link {name!r} has mass {m:g} kg", element=f"link {name}")
            continue
        if not np.any(tensor):
            if m > 0:
                ck.urdf_problem(C.INERTIA_NOT_POSITIVE_DEFINITE, i_el if i_el is not None else inertial,
                                f"link {name!r} is a point mass ({m:g} kg, zero inertia): fine for a "
                                "test model, not for a real part", _WARN, element=f"link {name}")
            continue
        eig = np.sort(np.linalg.eigvalsh(tensor))
        scale = max(abs(eig[-1]), 1e-300)
        if eig[0] <= 1e-12 * scale:
            ck.urdf_problem(C.INERTIA_NOT_POSITIVE_DEFINITE, i_el, (
                f"link {name!r}: the inertia tensor must be positive definite; its principal "
                f"moments are {', '.join(f'{v:.4g}' for v in eig)} kg m²"), element=f"link {name}")
        elif eig[0] + eig[1] < eig[2] * (1 - 1e-9):
            ck.urdf_problem(C.INERTIA_TRIANGLE, i_el, (
                f"link {name!r}: principal moments {', '.join(f'{v:.4g}' for v in eig)} kg m² "
                "break the triangle inequality (the two smaller must sum to at least the largest): "
                "no physical body has them"), element=f"link {name}")


def _com(ck: _Checker, params: dict, tree: UrdfTree) -> None:
    name = params.get("lean_joint")
    jp = tree.joints.get(name) if isinstance(name, str) else None
    if jp is None or jp.type != "revolute":
        return
    mass, moment = 0.0, np.zeros(3)
    for link_name in tree.subtree(name):
        link, pose = tree.links.get(link_name), tree.link_poses.get(link_name)
        inertial = link.find("inertial") if link is not None else None
        if inertial is None or pose is None:
            continue
        try:
            m = float(inertial.find("mass").get("value"))
            c = (pose @ origin_transform(inertial.find("origin")))[:3, 3]
        except (AttributeError, TypeError, ValueError):
            continue  # reported by _inertias
        mass, moment = mass + m, moment + m * c
    if mass <= 0:
        ck.urdf_problem(C.COM_NOT_ABOVE_AXLE, jp.element,
                        "the leaning body (everything below the lean joint) has no mass")
        return
    com = moment / mass - jp.position_m
    if com[2] <= _TOL:
        ck.urdf_problem(C.COM_NOT_ABOVE_AXLE, jp.element, (
            f"the leaning body's centre of mass is {-com[2]:.4g} m below the lean axis: the "
            "planner is for a body that balances above its axle (D = m g l > 0); a body hanging "
            "below it is a pendulum that needs no balancing"))
    elif abs(com[0]) > 1e-3 * com[2]:
        ck.urdf_problem(C.COM_NOT_ABOVE_AXLE, jp.element, (
            f"the leaning body's centre of mass is {com[0]:+.4g} m ahead of the axle at zero lean, "
            "so the robot cannot stand still upright: the planner takes lean 0 as the balance point"),
            _WARN)


def _meshes(ck: _Checker, tree: UrdfTree, urdf_dir: pathlib.Path) -> None:
    for name, link in tree.links.items():
        for mesh in link.iter("mesh"):
            uri = mesh.get("filename", "")
            if not uri.lower().endswith(MESH_SUFFIXES):
                ck.urdf_problem(C.MESH_FORMAT, mesh, (
                    f"link {name!r}: mesh {uri!r} is not STL, DAE or OBJ, so the 3D view cannot "
                    "draw it"), Severity.WARNING, element=f"link {name}")
            elif resolve_mesh_uri(uri, urdf_dir) is None:
                ck.urdf_problem(C.MESH_MISSING, mesh, (
                    f"link {name!r}: mesh {uri!r} is not found (package:// and relative URIs are "
                    f"resolved against {urdf_dir}); the planner does not need it, the 3D view does"),
                    Severity.WARNING, element=f"link {name}")


def _v(x: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:.4g}" + "" for v in np.where(np.abs(x) < 1e-12, 0.0, x)) + ")"
