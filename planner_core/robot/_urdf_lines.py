"""The URDF as a tree with line numbers, a kinematic walk at the zero configuration and
mesh URI resolution: what the robot check needs to point at a file, an element and a line.

The planner's numbers come from :class:`planner_core.RobotModel` (pinocchio); this only
locates things, so a description the model refuses can still be reported element by element.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import urllib.parse
import xml.etree.ElementTree as ET
from xml.parsers import expat

import numpy as np

MESH_SUFFIXES = (".stl", ".dae", ".obj")
"""Mesh formats the 3D view draws (case-insensitive)."""


def parse_with_lines(text: str) -> ET.Element:
    """Parse XML; every element carries its start line in the ``__line__`` attribute.
    Raises ``ET.ParseError`` (with ``.position``) on malformed XML."""
    builder = ET.TreeBuilder()
    parser = expat.ParserCreate()

    def start(tag: str, attrs: dict[str, str]) -> None:
        builder.start(tag, {**attrs, "__line__": str(parser.CurrentLineNumber)})

    parser.StartElementHandler = start
    parser.EndElementHandler = builder.end
    parser.CharacterDataHandler = builder.data
    try:
        parser.Parse(text, True)
    except expat.ExpatError as exc:
        err = ET.ParseError(f"{expat.ErrorString(exc.code)}: line {exc.lineno}, column {exc.offset}")
        err.position = (exc.lineno, exc.offset)
        raise err from None
    return builder.close()


def line_of(el: ET.Element | None) -> int | None:
    """The start line of an element parsed by :func:`parse_with_lines`."""
    if el is None:
        return None
    raw = el.get("__line__")
    return int(raw) if raw else None


def _floats(text: str | None, n: int) -> np.ndarray:
    if text is None:
        return np.zeros(n)
    vals = [float(v) for v in text.split()]
    if len(vals) != n:
        raise ValueError(f"expected {n} numbers, got {text!r}")
    return np.array(vals)


def rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def origin_transform(el: ET.Element | None) -> np.ndarray:
    """4×4 transform of an ``<origin>`` element (identity if absent)."""
    t = np.eye(4)
    if el is not None:
        t[:3, :3] = rpy_matrix(_floats(el.get("rpy"), 3))
        t[:3, 3] = _floats(el.get("xyz"), 3)
    return t


@dataclasses.dataclass(frozen=True)
class JointPose:
    """A joint at the zero configuration, in the root link's frame."""

    name: str
    """URDF joint name."""
    type: str
    """URDF joint type."""
    parent: str
    """Parent link name."""
    child: str
    """Child link name."""
    position_m: np.ndarray
    """(3,) joint origin in the root frame (m)."""
    axis: np.ndarray
    """(3,) unit joint axis in the root frame (zero for fixed joints)."""
    element: ET.Element
    """The ``<joint>`` element (with ``__line__``)."""


@dataclasses.dataclass(frozen=True)
class UrdfTree:
    """The URDF's links and joints and their poses at the zero configuration."""

    root: ET.Element
    """The ``<robot>`` element."""
    links: dict[str, ET.Element]
    """Link name → ``<link>`` element."""
    joints: dict[str, JointPose]
    """Joint name → its pose (joints whose parent is not reachable from a root are absent)."""
    link_poses: dict[str, np.ndarray]
    """Link name → 4×4 pose of its frame in the root frame."""
    roots: tuple[str, ...]
    """Links that are no joint's child."""
    parent_joint: dict[str, str]
    """Child link name → the joint above it."""

    def subtree(self, joint_name: str) -> list[str]:
        """The links moved by a joint (its child and everything below)."""
        below = {j.parent: [] for j in self.joints.values()}
        for j in self.joints.values():
            below.setdefault(j.parent, []).append(j.child)
        out, todo = [], [self.joints[joint_name].child]
        while todo:
            link = todo.pop()
            out.append(link)
            todo.extend(below.get(link, []))
        return out


def build_tree(root: ET.Element) -> UrdfTree:
    """Walk the URDF from its root link at the zero configuration. Raises ``ValueError``
    on malformed numbers."""
    links = {el.get("name", ""): el for el in root.findall("link")}
    raw = {}
    for el in root.findall("joint"):
        parent, child = el.find("parent"), el.find("child")
        raw[el.get("name", "")] = (el, parent.get("link", "") if parent is not None else "",
                                   child.get("link", "") if child is not None else "")
    parent_joint = {child: name for name, (_, _, child) in raw.items()}
    roots = tuple(name for name in links if name not in parent_joint)
    poses: dict[str, np.ndarray] = {name: np.eye(4) for name in roots[:1]}
    joints: dict[str, JointPose] = {}
    todo = list(poses)
    while todo:
        link = todo.pop()
        for name, (el, parent, child) in raw.items():
            if parent != link or name in joints:
                continue
            frame = poses[link] @ origin_transform(el.find("origin"))
            jtype = el.get("type", "")
            axis = np.zeros(3)
            if jtype not in ("fixed", "floating", "planar"):
                ax = el.find("axis")
                local = _floats(ax.get("xyz") if ax is not None else None, 3) if ax is not None \
                    else np.array([1.0, 0.0, 0.0])
                norm = float(np.linalg.norm(local))
                axis = frame[:3, :3] @ (local / norm) if norm > 0 else np.zeros(3)
            joints[name] = JointPose(name, jtype, parent, child, frame[:3, 3].copy(), axis, el)
            if child not in poses:
                poses[child] = frame
                todo.append(child)
    return UrdfTree(root, links, joints, poses, roots, parent_joint)


def resolve_mesh_uri(uri: str, urdf_dir: str | pathlib.Path) -> pathlib.Path | None:
    """The file a URDF mesh URI names, or None if no such file exists.

    ``file://`` and absolute paths are taken as they are; a relative path is resolved
    against the URDF's folder; ``package://PKG/REST`` is ``REST`` in the nearest folder named
    ``PKG`` that holds the URDF, else ``PKG/REST`` under the URDF's folder or an ancestor,
    else ``REST`` under the URDF's folder (a package may be renamed when copied)."""
    urdf_dir = pathlib.Path(urdf_dir).resolve()
    candidates: list[pathlib.Path] = []
    if uri.startswith("package://"):
        pkg, _, rest = uri[len("package://"):].partition("/")
        rest_path = pathlib.PurePosixPath(urllib.parse.unquote(rest))
        for folder in (urdf_dir, *urdf_dir.parents):
            if folder.name == pkg:
                candidates.append(folder / rest_path)
            candidates.append(folder / pkg / rest_path)
        candidates.append(urdf_dir / rest_path)
    elif uri.startswith("file://"):
        candidates.append(pathlib.Path(urllib.parse.unquote(urllib.parse.urlparse(uri).path)))
    else:
        path = pathlib.Path(urllib.parse.unquote(uri))
        candidates.append(path if path.is_absolute() else urdf_dir / path)
    for cand in candidates:
        if cand.is_file():
            return cand
    return None
