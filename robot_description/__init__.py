"""The robot descriptions shipped with the planner (URDFs, params files, test models), as
package data, so an installed wheel finds them as a source checkout does.

    import robot_description
    robot_description.path("cmd_robot.params.json")   # a pathlib.Path on the file system
"""

from __future__ import annotations

import pathlib
from importlib import resources

__all__ = ["directory", "path"]


def directory() -> pathlib.Path:
    """This package's folder. A real folder, since pinocchio and viser open URDFs and their
    meshes by file name; an install inside a zip archive is refused here, not later."""
    root = resources.files(__name__)
    if not isinstance(root, pathlib.Path):
        raise RuntimeError(f"{__name__} must be installed as files on disk, not as {root!r}")
    return root


def path(name: str) -> pathlib.Path:
    """The shipped file ``name`` (relative to this package, e.g. ``"test_models/pendulum.urdf"``)."""
    return directory() / name
