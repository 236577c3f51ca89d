"""The plan-then-simulate glue, once: a JSON request in, the contract's JSON response out."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from .._settings import PlannerSettings
from ..robot import RobotModel, default_model
from ..simulation import simulate
from ._evaluate import evaluate
from ._plan import plan


def split_simulation(data: Any) -> tuple[Any, Any]:
    """(the plan request, its ``simulation`` member or None) of a ``/v1/simulate`` request or a
    scenario file holding one."""
    if isinstance(data, Mapping) and "request" in data and "waypoints" not in data:
        data = data["request"]  # a scenario file
    if not isinstance(data, Mapping):
        return data, None
    return {k: v for k, v in data.items() if k != "simulation"}, data.get("simulation")


def respond(
    request: Any,
    *,
    simulate_plan: bool = False,
    include_samples: bool = True,
    model: RobotModel | None = None,
    settings: PlannerSettings | None = None,
) -> dict:
    """Plan ``request`` (a JSON request), evaluate it on ``model`` and, with
    ``simulate_plan``, simulate it with the request's ``simulation`` options: the response
    of ``/v1/plan`` or ``/v1/simulate``. Raises a PlanError subclass on failure."""
    model = default_model() if model is None else model
    plan_part, sim_options = split_simulation(request) if simulate_plan else (request, None)
    result = plan(plan_part, model=model, settings=settings)
    out = result.to_json(evaluate(result, model) if include_samples else None, include_samples=include_samples)
    if simulate_plan:
        out["simulation"] = simulate(result, sim_options, model=model).to_json()
    return out
