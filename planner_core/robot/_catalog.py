"""The robots a process serves: the built-in one plus any given as params files, each
checked before it is used, looked up by name (a request's ``robot``)."""

from __future__ import annotations

import dataclasses
import math
import os
import pathlib
from collections.abc import Iterable, Mapping

from .._errors import FieldError, RequestError
from ._check import check_and_load
from ._model import RobotModel, default_model
from ._report import RobotReport

ROBOTS_ENV = "CMD_PLANNER_ROBOTS"
"""Environment variable with more robots' params files, separated by ``os.pathsep``
(``:``), for containers; ``--robot`` options add to it."""


class RobotCatalogError(ValueError):
    """A robot failed its check, or two robots share a name; ``reports`` say why."""

    def __init__(self, message: str, reports: Iterable[RobotReport] = ()):
        super().__init__(message)
        self.reports = tuple(reports)


def robot_paths_from_env(environ: Mapping[str, str] | None = None) -> list[str]:
    """The params files named by ``$CMD_PLANNER_ROBOTS`` (empty entries skipped)."""
    raw = (os.environ if environ is None else environ).get(ROBOTS_ENV, "")
    return [p for p in raw.split(os.pathsep) if p.strip()]


def _finite(v: float) -> float | None:
    return v if math.isfinite(v) else None


@dataclasses.dataclass(frozen=True, eq=False)
class RobotCatalog:
    """Robots by name, the default first."""

    models: Mapping[str, RobotModel]
    """Robot name → model, in the order loaded (the built-in first)."""
    default_name: str
    """The robot a request without ``robot`` is planned for."""
    params_paths: Mapping[str, str]
    """Robot name → its params file (what a worker process loads)."""

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.models)

    @property
    def default(self) -> RobotModel:
        return self.models[self.default_name]

    def resolve_name(self, name: str | None, pointer: str = "/robot") -> str:
        """The robot a request names (None: the default). Unknown names raise a
        :class:`RequestError` at ``pointer`` that lists the known ones."""
        if name is None:
            return self.default_name
        if name in self.models:
            return name
        known = ", ".join(self.names)
        raise RequestError(f"unknown robot {name!r}; this service has: {known}",
                           [FieldError(pointer, f"must be one of the loaded robots: {known}")])

    def get(self, name: str | None = None, pointer: str = "/robot") -> RobotModel:
        """The model a request names (None: the default)."""
        return self.models[self.resolve_name(name, pointer)]

    def summary(self, name: str) -> dict:
        """One robot in brief (``GET /v1/robots``): λ, singularity, limits, wheel order."""
        m = self.models[name]
        return {
            "name": name,
            "default": name == self.default_name,
            "lambda_m": m.lambda_m,
            "singularity_yaw_rate_rad_s": _finite(m.singularity_yaw_rate_rad_s),
            "limits": {
                "max_yaw_rate_rad_s": _finite(m.max_yaw_rate_rad_s),
                "torque_limit_Nm": m.torque_limit_Nm.tolist(),
                "lean_limit_rad": m.lean_limit_fell_rad,
            },
            "wheel_order": list(m.wheel_names),
            "mass_kg": m.mass_kg,
            "wheel_radius_m": m.wheel_radius_m,
        }

    def describe(self, name: str) -> dict:
        """One robot in full (``GET /v1/robots/{name}``): the model's own description."""
        return {**self.models[name].describe(), "default": name == self.default_name,
                "params": pathlib.Path(self.params_paths[name]).name}


def load_catalog(params_paths: Iterable[str | os.PathLike] = (), *, default: str | None = None,
                 include_builtin: bool = True, check: bool = True) -> RobotCatalog:
    """The built-in robot (unless ``include_builtin`` is False) and the robots whose params
    files are given. With ``check`` (the default) each goes through the robot check and
    any error raises :class:`RobotCatalogError` carrying every report; a process that has
    already checked them (a solver worker) passes ``check=False``."""
    models: dict[str, RobotModel] = {}
    paths: dict[str, str] = {}
    failed: list[RobotReport] = []

    def add(model: RobotModel, path: pathlib.Path) -> None:
        if model.name in models:
            if pathlib.Path(paths[model.name]).resolve() == path.resolve():
                return  # the same file twice (e.g. the built-in named again)
            raise RobotCatalogError(
                f"two robots are named {model.name!r}: {paths[model.name]} and {path}; "
                "robots are looked up by their URDF <robot name>, so rename one")
        models[model.name] = model
        paths[model.name] = str(path)

    if include_builtin:
        builtin = default_model()
        if check:
            report, _ = check_and_load(builtin.params_path)
            if not report.ok:
                failed.append(report)
        add(builtin, builtin.params_path)
    for raw in params_paths:
        path = pathlib.Path(raw)
        if check:
            report, model = check_and_load(path)
            if not report.ok or model is None:
                failed.append(report)
                continue
        else:
            model = RobotModel.load(params_path=path)
        add(model, path)
    if failed:
        raise RobotCatalogError(
            f"{len(failed)} robot description(s) failed the robot check", failed)
    if not models:
        raise RobotCatalogError("no robots: give at least one params file")
    name = default if default is not None else next(iter(models))
    if name not in models:
        raise RobotCatalogError(f"the default robot {name!r} is not loaded; loaded: {', '.join(models)}")
    return RobotCatalog(models, name, paths)
