"""A robot that is not in the repository, written into a folder by the tests: a URDF with
STL and OBJ mesh visuals (a ``package://`` and a relative URI), its meshes and its params
file. 0.6 m tall, wheels on bogies, one mirrored motor pair; inertias from its boxes."""

from __future__ import annotations

import json
import pathlib
import struct

NAME = "lab_bot"
RADIUS_M = 0.06
WHEEL_Y_M = (0.13, 0.07, -0.07, -0.13)
WHEEL_MASS_KG = 0.3
EFFORT_NM = 2.5
DAMPING = 0.005


def _box_mesh(sx: float, sy: float, sz: float) -> tuple[list, list]:
    v = [(x * sx / 2, y * sy / 2, z * sz / 2) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = [f for a, b, c, d in quads for f in ((a, b, c), (a, c, d))]
    return v, faces


def _write_stl(path: pathlib.Path, mesh) -> None:
    verts, faces = mesh
    out = [b"lab_bot".ljust(80, b" "), struct.pack("<I", len(faces))]
    for f in faces:
        out.append(struct.pack("<12fH", 0.0, 0.0, 0.0, *verts[f[0]], *verts[f[1]], *verts[f[2]], 0))
    path.write_bytes(b"".join(out))


def _write_obj(path: pathlib.Path, mesh) -> None:
    verts, faces = mesh
    path.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in verts)
                    + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces))


def _box_link(name: str, m: float, xyz: tuple, size: tuple, uri: str) -> str:
    a, b, c = size
    i = (m * (b * b + c * c) / 12, m * (a * a + c * c) / 12, m * (a * a + b * b) / 12)
    o = " ".join(str(v) for v in xyz)
    return f"""  <link name="{name}">
    <inertial><origin xyz="{o}"/><mass value="{m}"/>
      <inertia ixx="{i[0]}" ixy="0" ixz="0" iyy="{i[1]}" iyz="0" izz="{i[2]}"/></inertial>
    <visual><origin xyz="{o}"/><geometry><mesh filename="{uri}"/></geometry></visual>
    <collision><origin xyz="{o}"/><geometry><box size="{a} {b} {c}"/></geometry></collision>
  </link>
"""


def write_lab_robot(folder: pathlib.Path) -> pathlib.Path:
    """Write the robot into ``folder`` (created; its name is the package name for
    ``package://`` URIs); return the params file's path."""
    folder.mkdir(parents=True, exist_ok=True)
    meshes = folder / "meshes"
    meshes.mkdir(exist_ok=True)
    pkg = folder.name
    r = RADIUS_M
    parts = [  # name, mass, centre above the lean axis, size, mesh file
        ("body_link", 3.0, (0, 0, 0.12), (0.16, 0.22, 0.20), "body.stl"),
        ("tower_link", 0.8, (0, 0, 0.33), (0.06, 0.10, 0.22), "tower.obj"),
        ("top_link", 0.9, (0, 0, 0.48), (0.14, 0.18, 0.08), "top.stl"),
    ]
    for *_, size, fname in parts:
        (_write_stl if fname.endswith(".stl") else _write_obj)(meshes / fname, _box_mesh(*size))
    _write_obj(meshes / "wheel.obj", _box_mesh(2 * r, 0.04, 2 * r))
    _write_stl(meshes / "axle.stl", _box_mesh(0.04, 0.30, 0.04))
    _write_stl(meshes / "bogie.stl", _box_mesh(0.10, 0.02, 0.03))
    iw_perp = WHEEL_MASS_KG * (3 * r * r + 0.04 * 0.04) / 12
    out = ['<?xml version="1.0"?>\n', f'<robot name="{NAME}">\n',
           _box_link("axle_link", 0.8, (0, 0, r), (0.04, 0.30, 0.04), f"package://{pkg}/meshes/axle.stl")]
    for side, y in (("left", 0.1), ("right", -0.1)):
        out.append(_box_link(f"{side}_bogie_link", 0.2, (0, 0, 0), (0.10, 0.02, 0.03),
                             f"package://{pkg}/meshes/bogie.stl"))
        out.append(f'  <joint name="{side}_bogie_joint" type="fixed"><parent link="axle_link"/>'
                   f'<child link="{side}_bogie_link"/><origin xyz="0 {y} {r}"/></joint>\n')
    for k, y in enumerate(WHEEL_Y_M):
        side, by = ("left", 0.1) if y > 0 else ("right", -0.1)
        axis = "0 1 0" if y > 0 else "0 -1 0"
        out.append(f"""  <link name="wheel_{k}_link">
    <inertial><mass value="{WHEEL_MASS_KG}"/>
      <inertia ixx="{iw_perp}" ixy="0" ixz="0" iyy="{WHEEL_MASS_KG * r * r / 2}" iyz="0" izz="{iw_perp}"/></inertial>
    <visual><geometry><mesh filename="meshes/wheel.obj"/></geometry></visual>
    <collision><origin rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="{r}" length="0.04"/></geometry></collision>
  </link>
  <joint name="wheel_{k}_joint" type="continuous"><parent link="{side}_bogie_link"/><child link="wheel_{k}_link"/>
    <origin xyz="0 {round(y - by, 9)} 0"/><axis xyz="{axis}"/>
    <limit effort="{EFFORT_NM}" velocity="50"/><dynamics damping="{DAMPING}"/></joint>
""")
    out.append(_box_link(*parts[0][:4], f"package://{pkg}/meshes/{parts[0][4]}"))
    out.append(f'  <joint name="tilt" type="revolute"><parent link="axle_link"/><child link="body_link"/>'
               f'<origin xyz="0 0 {r}"/><axis xyz="0 1 0"/>'
               '<limit lower="-0.8" upper="0.8" effort="0" velocity="20"/></joint>\n')
    for name, m, xyz, size, fname in parts[1:]:
        out.append(_box_link(name, m, xyz, size, f"meshes/{fname}"))
        out.append(f'  <joint name="{name}_fix" type="fixed"><parent link="body_link"/>'
                   f'<child link="{name}"/></joint>\n')
    out.append("</robot>\n")
    (folder / f"{NAME}.urdf").write_text("".join(out))
    params = {
        "name": NAME, "urdf": f"{NAME}.urdf", "root_link": "axle_link", "lean_joint": "tilt",
        "wheels": [{"name": f"w{k}", "joint": f"wheel_{k}_joint", "axis_sign": 1 if y > 0 else -1,
                    "handedness": (1, -1, -1, 1)[k], "lateral_offset_m": y}
                   for k, y in enumerate(WHEEL_Y_M)],
        "roller_angle_deg": 45.0, "wheel_radius_m": r, "motor_torque_limit_Nm": EFFORT_NM,
        "viscous_friction_Nm_s_per_rad": DAMPING, "lean_limit_fell_rad": 0.6,
        "yaw_rate_safety_fraction": 0.75, "gravity_m_s2": 9.81,
    }
    path = folder / f"{NAME}.params.json"
    path.write_text(json.dumps(params, indent=2))
    return path
