"""The robots the service plans for: ``GET /v1/robots``, ``GET /v1/robots/{name}``,
``GET /v1/robot`` (the default), and the check of a request's ``robot`` name, all over
the catalog the service checked at start (docs/robots.md)."""

from __future__ import annotations

import dataclasses

import planner_core as pc
from planner_core.robot import RobotCatalog

ROBOTS_PATH = "/v1/robots"
ROBOT_PATH_TEMPLATE = "/v1/robots/{name}"


def robots_body(catalog: RobotCatalog) -> dict:
    """``GET /v1/robots``: every loaded robot in brief, the default first."""
    return {"default": catalog.default_name, "robots": [catalog.summary(n) for n in catalog.names]}


def robot_name_from_path(path: str) -> str:
    """The ``{name}`` of ``/v1/robots/{name}``."""
    return path[len(ROBOTS_PATH) + 1:]


def robot_body(catalog: RobotCatalog, name: str) -> dict | None:
    """``GET /v1/robots/{name}``: one robot in full; None if there is no such robot."""
    return catalog.describe(name) if name in catalog.models else None


def default_robot_body(catalog: RobotCatalog) -> dict:
    """``GET /v1/robot``: the default robot, as before there were several."""
    return {
        "available": True,
        "model": catalog.default.describe(),
        "default_limits": dataclasses.asdict(pc.Limits()),
        "axes": list(pc.AXES),
        "robots": list(catalog.names),
    }


def unknown_robot(catalog: RobotCatalog, name: object) -> pc.RequestError | None:
    """The request error for a ``robot`` the service does not have (None if it has it)."""
    if name is None or (isinstance(name, str) and name in catalog.models):
        return None
    try:
        catalog.resolve_name(str(name))
    except pc.RequestError as err:
        return err
    return None
