"""What every stage of one plan shares: the request, the settings, the robot and the clock."""

from __future__ import annotations

import dataclasses
import time
from typing import Any

from .._errors import DeadlineError
from .._settings import PlannerSettings
from ..contract._types import PlanRequest


@dataclasses.dataclass(frozen=True)
class PlanContext:
    """One plan's fixed inputs."""

    request: PlanRequest
    """The request, with a measured start state already resolved."""
    settings: PlannerSettings
    """The planner's tuning."""
    singularity_yaw_rate_rad_s: float
    """The robot's flatness singularity, rad/s (for the yaw-rate margin)."""
    t_start: float
    """``time.perf_counter()`` when the plan began, s."""
    deadline: float | None
    """``time.perf_counter()`` by which the plan must end (None: no budget)."""
    model: Any = None
    """The :class:`~planner_core.RobotModel` whose limits the plan keeps (None: none checked)."""

    def time_left_s(self) -> float | None:
        """What is left of the budget, s (at least 1 ms; None without one)."""
        return None if self.deadline is None else max(1e-3, self.deadline - time.perf_counter())

    def check_deadline(self) -> None:
        """Raise DeadlineError once the budget is spent."""
        if self.deadline is not None and time.perf_counter() > self.deadline:
            raise DeadlineError(f"no certified plan within options.timeout_ms = {self.request.options.timeout_ms:g} ms")

    def elapsed_ms(self) -> float:
        return (time.perf_counter() - self.t_start) * 1e3
