"""The typed output of :func:`planner_core.plan` and its JSON form (docs/conventions.md §9)."""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from .._errors import FieldError, RequestError
from ..trajectory._polynomial import Trajectory
from ._types import PlanRequest

MAX_SAMPLES = 200_000
"""Most samples one plan returns (duration × sample_rate); more is a request error."""


@dataclasses.dataclass(frozen=True)
class Diagnostics:
    """How the plan was made and what it guarantees."""

    mode: str
    """The velocity-constraint mode used."""
    certified: bool
    """True when the exact continuous-time velocity peaks all respect the limits (and the
    acceleration peaks, with ``accel_limit=guaranteed``)."""
    max_speed_ratio: float
    """Exact max over t of |Ṡ1|, |Ṡ2| (or ‖(Ṡ1, Ṡ2)‖ for isotropic limits) / speed."""
    max_yaw_rate_ratio: float
    """Exact max over t of |Ṡ3| / yaw_rate."""
    max_speed_norm: float
    """Exact max over t of ‖(Ṡ1, Ṡ2)‖, m/s (the speed a diagonal move really reaches)."""
    peak_accel: tuple[float, float, float]
    """Exact max |S̈| per axis: m/s², m/s², rad/s². Exceeds ``accel`` unless guaranteed."""
    peak_accel_ratio: float
    """max(|S̈1|, |S̈2|) / accel."""
    time_stretch: float
    """Factor applied to the time allocation's durations so the SDP has a strict interior
    (1 + a few ‰ unless a retry needed more)."""
    allocation_duration_s: float
    """Total duration of the trapezoidal time allocation, s (before the stretch)."""
    pieces_per_axis: tuple[int, int, int]
    """Number of polynomial pieces per flat output after removing tiny ones."""
    solver_status: str
    """Backend status of the last solve (e.g. Clarabel's 'Solved')."""
    allocation_iterations: int
    """IPOPT iterations of the time allocation (0 when durations were fixed or unused)."""
    sdp_iterations: tuple[int, ...]
    """Interior-point iterations per SDP solve."""
    yaw_rate_margin: float
    """1 − max|Ṡ3| / (the robot's flatness-singularity yaw rate): how far from the singularity."""
    timings_ms: dict[str, float]
    """Wall time per stage, ms: time_allocation, sdp_build, sdp_solve, certification,
    (sampling, model when sampled) and total."""
    warnings: tuple[str, ...] = ()
    """Anything a user should know (e.g. an uncertified unconstrained plan)."""
    allocation_accel_scale: float = 1.0
    """κ: the time allocation ran with accel / κ (κ > 1 only with ``accel_limit=guaranteed``)."""
    accel_growth_rounds: int = 0
    """``accel_limit=guaranteed``: rounds in which the offending segments were lengthened."""

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["peak_accel"] = list(self.peak_accel)
        d["pieces_per_axis"] = list(self.pieces_per_axis)
        d["sdp_iterations"] = list(self.sdp_iterations)
        d["warnings"] = list(self.warnings)
        d["timings_ms"] = {k: round(v, 3) for k, v in self.timings_ms.items()}
        return d


@dataclasses.dataclass(frozen=True)
class FlatSamples:
    """Uniform samples of the flat outputs."""

    t: np.ndarray
    """(N,) sample times, s, from 0 to the duration inclusive."""
    derivatives: np.ndarray
    """(6, N, 3): derivative order 0..5 (position … crackle) of [S1, S2, S3], world frame."""


@dataclasses.dataclass(frozen=True)
class PlanResult:
    """A planned trajectory (ruckig's OutputParameter + Trajectory in one object)."""

    request: PlanRequest
    """The request, as parsed."""
    trajectory: Trajectory
    """The flat outputs as piecewise polynomials."""
    diagnostics: Diagnostics
    """Certification figures and timings."""
    allocation: Any = None
    """The time allocation, or None for the unconstrained mode."""
    warm_start: Any = None
    """A :class:`~planner_core.WarmStart` for the next plan (``plan(..., warm_start=)`` or
    JSON ``previous``), or None for the unconstrained mode."""
    model: Any = dataclasses.field(default=None, compare=False, repr=False)
    """The :class:`~planner_core.RobotModel` it was planned for (None: not recorded)."""

    def with_model(self, model: Any) -> PlanResult:
        """This result, recording the robot it was planned for."""
        return dataclasses.replace(self, model=model)

    @property
    def duration(self) -> float:
        """Total duration, s."""
        return self.trajectory.duration

    @property
    def waypoint_times(self) -> np.ndarray:
        """(n_waypoints,) time each waypoint is passed, s."""
        return self.trajectory.waypoint_times

    @property
    def status(self) -> str:
        return "ok"

    def at_time(self, t, derivative: int = 0) -> np.ndarray:
        """[S1, S2, S3] or a derivative (≤ 5) at t: (3,) for scalar t, (N, 3) otherwise."""
        return self.trajectory.at_time(t, derivative)

    def sample(self, rate: float | None = None) -> FlatSamples:
        """Uniform samples at ``rate`` Hz (default: the request's sample_rate)."""
        rate = self.request.options.sample_rate if rate is None else float(rate)
        if self.duration * rate > MAX_SAMPLES:
            raise RequestError(
                f"{self.duration:.1f} s at {rate:g} Hz would be more than {MAX_SAMPLES} samples",
                [FieldError("/options/sample_rate", f"must be at most {MAX_SAMPLES / self.duration:.3g} Hz for this plan")],
            )
        t = self.trajectory.sample_times(rate)
        return FlatSamples(t, self.trajectory.derivatives(t))

    def to_json(self, *, include_samples: bool = True, model: Any = "default") -> dict:
        """The contract's response. ``model``: a RobotModel, ``"default"`` or None (no
        states/torques)."""
        t0 = time.perf_counter()
        timings = dict(self.diagnostics.timings_ms)
        diag = self.diagnostics.to_json()
        out: dict[str, Any] = {
            "status": "ok",
            "duration": self.duration,
            "waypoint_times": [float(v) for v in self.waypoint_times],
            "flat": self.trajectory.to_json(),
        }
        if include_samples:
            s = self.sample()
            names = ("position", "velocity", "acceleration", "jerk", "snap")
            samples: dict[str, Any] = {
                "t": s.t.tolist(),
                "flat": {n: s.derivatives[k].tolist() for k, n in enumerate(names)},
            }
            timings["sampling"] = (time.perf_counter() - t0) * 1e3
            m = _resolve_model(model)
            if m is not None:
                t1 = time.perf_counter()
                ms = m.evaluate(s.derivatives[:5], t_s=s.t)  # the full flat map
                samples["state"] = ms.state_json()
                samples["torque"] = np.asarray(ms.torque_Nm).tolist()
                diag.update(ms.summary())
                diag["warnings"] = [*diag["warnings"], *ms.limit_warnings(m.lean_limit_fell_rad)]
                timings["model"] = (time.perf_counter() - t1) * 1e3
            out["samples"] = samples
        if self.warm_start is not None:
            out["warm_start"] = self.warm_start.to_json()
        timings["total"] = timings.get("total", 0.0) + (time.perf_counter() - t0) * 1e3
        diag["timings_ms"] = {k: round(v, 3) for k, v in timings.items()}
        out["diagnostics"] = diag
        return out


def _resolve_model(model):
    if model is None:
        return None
    if model != "default":
        return model
    from ..robot import default_model

    return default_model()
