"""Evaluation as a stage: a plan on a robot, through the full flat map."""

from __future__ import annotations

import time

from ..contract._result import PlanResult
from ..robot import RobotModel, default_model
from ..robot._samples import RobotTrajectory


def evaluate(
    result: PlanResult,
    model: RobotModel | None = None,
    *,
    rate_hz: float | None = None,
    lean_newton_max_iterations: int | None = None,
) -> RobotTrajectory:
    """The plan's uniform samples at ``rate_hz`` (default: the request's ``sample_rate``) and
    the robot's states, torques, wheel speeds and residual at them (the full flat map: the lean
    solves the full model's internal equation along the sample times).

    ``model``: the robot (default: the one the plan was made for, else
    :func:`~planner_core.default_model`). ``lean_newton_max_iterations`` caps the full lean
    solve (0 gives the first-order map). Raises RequestError if there would be more than
    ``MAX_SAMPLES`` samples.
    """
    model = model if model is not None else (result.model if result.model is not None else default_model())
    t0 = time.perf_counter()
    s = result.sample(rate_hz)
    t1 = time.perf_counter()
    ms = model.evaluate(s.derivatives[:5], t_s=s.t, lean_newton_max_iterations=lean_newton_max_iterations)
    t2 = time.perf_counter()
    return RobotTrajectory(
        t_s=s.t,
        flat_derivatives=s.derivatives,
        robot=ms,
        summary=ms.summary(),
        warnings=tuple(ms.limit_warnings(model.lean_limit_fell_rad)),
        timings_ms={"sampling": (t1 - t0) * 1e3, "model": (t2 - t1) * 1e3},
    )
