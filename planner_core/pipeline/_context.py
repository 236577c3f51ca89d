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
    reserve_s: float = 0.0
    """Seconds before ``deadline`` kept for the last rung: the SOS rungs stop there."""
    last_cost_s: dict = dataclasses.field(default_factory=dict, compare=False)
    """What the last run of each stage took, s (``"axis"``, ``"stretch"``): a stage does not
    start with less of the budget left than its last run took (it would only overrun)."""

    def check_room(self, stage: str) -> None:
        """Raise DeadlineError when less of the SOS rungs' budget is left than ``stage`` last took."""
        end = self.ladder_deadline()
        if end is not None and time.perf_counter() + self.last_cost_s.get(stage, 0.0) > end:
            raise DeadlineError(f"no certified plan within options.timeout_ms = {self.request.options.timeout_ms:g} ms "
                                f"(too little time left for another {stage})")

    def ladder_deadline(self, hard: bool = False) -> float | None:
        """``deadline`` less the last rung's reserve (``hard``: the deadline itself)."""
        if self.deadline is None:
            return None
        return self.deadline if hard else self.deadline - self.reserve_s

    def time_left_s(self, hard: bool = False) -> float | None:
        """What is left of the budget, s (at least 1 ms; None without one)."""
        end = self.ladder_deadline(hard)
        return None if end is None else max(1e-3, end - time.perf_counter())

    def out_of_time(self, hard: bool = False) -> bool:
        """Whether the budget (``hard``: the deadline itself, else the SOS rungs') is spent."""
        end = self.ladder_deadline(hard)
        return end is not None and time.perf_counter() > end

    def check_deadline(self, hard: bool = False) -> None:
        """Raise DeadlineError once the budget is spent (``hard``: the deadline itself)."""
        if self.out_of_time(hard):
            raise DeadlineError(f"no certified plan within options.timeout_ms = {self.request.options.timeout_ms:g} ms")

    def elapsed_ms(self) -> float:
        return (time.perf_counter() - self.t_start) * 1e3
