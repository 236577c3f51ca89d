"""The robots the scene can show and plan for: the models ``cmd-planner serve`` loaded (or
the built-in one), by name, with the default first. No viser here."""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from typing import Any

import planner_core as pc

from ._robot import RobotGeometry, load_geometry


class SceneRobots:
    """Robot name → :class:`planner_core.RobotModel`, in the order given, and the default."""

    def __init__(self, models: Iterable[pc.RobotModel] = (), default: str | None = None) -> None:
        self.models: dict[str, pc.RobotModel] = {}
        """Robot name → model, in the order given (the built-in one when none is)."""
        for m in models:
            if m.name in self.models and self.models[m.name] is not m:
                raise ValueError(f"two robots are named {m.name!r}")
            self.models[m.name] = m
        if not self.models:
            builtin = pc.default_model()
            self.models[builtin.name] = builtin
        if default is not None and default not in self.models:
            raise ValueError(f"the default robot {default!r} is not loaded; loaded: {', '.join(self.models)}")
        self.default_name: str = default if default is not None else next(iter(self.models))
        """The robot shown at start and planned for when the work names none."""

    @classmethod
    def coerce(cls, robots: Any = None, default: str | None = None) -> SceneRobots:
        """From a :class:`SceneRobots`, a catalog (``.models`` and ``.default_name``, as
        ``planner_core.robot.RobotCatalog``), models, or params files."""
        if isinstance(robots, SceneRobots):
            return robots
        if robots is None:
            return cls((), default)
        if isinstance(getattr(robots, "models", None), Mapping):
            return cls(robots.models.values(), default or getattr(robots, "default_name", None))
        models = [r if isinstance(r, pc.RobotModel) else pc.RobotModel.load(params_path=os.fspath(r))
                  for r in robots]
        return cls(models, default)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.models)

    def resolve(self, name: str | None) -> str:
        """The robot a state names (None: the default). Raises KeyError naming the loaded
        robots for an unknown name."""
        if name is None:
            return self.default_name
        if name not in self.models:
            raise KeyError(f"unknown robot {name!r}; this scene has: {', '.join(self.models)}")
        return name

    def model(self, name: str | None = None) -> pc.RobotModel:
        return self.models[self.resolve(name)]

    def geometry(self, name: str | None = None) -> RobotGeometry:
        return load_geometry(self.model(name))

    def model_for(self, request: Mapping) -> pc.RobotModel:
        """The model a request in the contract's form is for (its ``robot``)."""
        return self.model(request.get("robot"))
