"""The typed output of :func:`planner_core.plan` and its JSON form (docs/conventions.md §9)."""

from __future__ import annotations

import base64
import dataclasses
import time
from typing import Any

import numpy as np

from .._errors import FieldError, RequestError
from ..trajectory._polynomial import Trajectory
from ._types import PlanRequest
from ._validate import contract_limits

MAX_SAMPLES: int = contract_limits()["max_samples"]
"""Most samples one plan returns (duration × sample_rate + 1); more is a request error."""

SAMPLE_ENCODINGS = ("lists", "base64")
"""How ``samples`` is written: ``lists`` of JSON numbers (the default), or ``base64``: each
array its float64 values, little-endian, row-major, in one base64 string (RFC 4648)."""

PACKED_SAMPLES = "base64-f64le"
"""``samples.encoding`` of the packed form."""

_STATE_ARRAYS = {"x": "x_m", "y": "y_m", "yaw": "yaw_rad", "lean": "lean_rad", "vx": "vx_m_s",
                 "vy": "vy_m_s", "yaw_rate": "yaw_rate_rad_s", "lean_rate": "lean_rate_rad_s"}
"""``samples.state`` member → the :class:`~planner_core.robot.ModelSamples` array it carries."""


def pack_f64(a: np.ndarray) -> str:
    """``a`` as base64 of its float64 values, little-endian, row-major: the values bit for bit
    (``np.frombuffer(base64.b64decode(s), "<f8")`` undoes it), without a Python float each."""
    return base64.b64encode(np.ascontiguousarray(a, dtype="<f8").data).decode("ascii")


def unpack_f64(text: str, columns: int | None = None) -> np.ndarray:
    """:func:`pack_f64` undone: (N,) or, with ``columns``, (N, columns) float64."""
    a = np.frombuffer(base64.b64decode(text, validate=True), dtype="<f8")
    return a if columns is None else a.reshape(-1, columns)


@dataclasses.dataclass(frozen=True)
class SegmentLimit:
    """The constraint that binds one waypoint segment."""

    binding: str
    """The limit with the largest peak / limit in the segment: ``speed``, ``yaw_rate``,
    ``accel``, ``yaw_accel`` (exact peaks), ``lean``, ``torque``, ``wheel_speed`` or
    ``base_speed`` (on the robot-limit check's grid, with its bound between points)."""
    ratio: float
    """That peak / limit (1: the limit is reached; ≤ 1 unless ``accel_limit=allocation``)."""

    def to_json(self) -> dict:
        return {"binding": self.binding, "ratio": self.ratio}


@dataclasses.dataclass(frozen=True)
class RobotLimitsReport:
    """The robot's limits along the plan, from the check on the full flat map."""

    held: bool
    """Whether the planner held them (``accel_limit=guaranteed``) or only checked them."""
    ok: bool
    """Whether every limit holds on the check grid, with its bound between grid points."""
    check_step_s: float
    """The check grid's step, s."""
    lean_limit_rad: float
    """The lean limit used, rad (limits.lean, or the fall limit less a margin)."""
    base_speed_limit_m_s: float | None
    """limits.base_speed, m/s (None: none)."""
    peak_ratio: dict[str, float]
    """Per limit (lean, torque, wheel_speed, base_speed): the largest bound / limit."""

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class Diagnostics:
    """How the plan was made and what it guarantees."""

    mode: str
    """The velocity-constraint mode used."""
    certified: bool
    """True when the exact continuous-time velocity peaks all respect the limits (and the
    acceleration peaks, with ``accel_limit=guaranteed``). The robot's limits are in
    ``robot_limits``."""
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
    duration_scale: float = 1.0
    """``accel_limit=guaranteed``: the uniform scale of the time allocation's durations at
    which the certified program was solved (before any robot-limit growth)."""
    robot_limit_rounds: int = 0
    """Rounds in which segments breaking a robot limit were lengthened."""
    segments: tuple[SegmentLimit, ...] = ()
    """Per waypoint segment, the binding constraint."""
    robot_limits: RobotLimitsReport | None = None
    """The robot-limit check (None: not run, e.g. ``velocity_constraint=none``)."""
    certificate: str = "sos"
    """How the limits were established: ``sos`` (the SOS program, then exact root finding),
    ``exact_peaks`` (root finding only: the last rung, or mode none within its limits),
    ``none`` (not certified)."""

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["segments"] = [sg.to_json() for sg in self.segments]
        d["robot_limits"] = None if self.robot_limits is None else self.robot_limits.to_json()
        d["robot_limits_ok"] = None if self.robot_limits is None else self.robot_limits.ok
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

    def at_time(self, t, derivative: int = 0) -> np.ndarray:
        """[S1, S2, S3] or a derivative (≤ 5) at t: (3,) for scalar t, (N, 3) otherwise."""
        return self.trajectory.at_time(t, derivative)

    def sample(self, rate: float | None = None) -> FlatSamples:
        """Uniform samples at ``rate`` Hz (default: the request's sample_rate)."""
        rate = self.request.options.sample_rate if rate is None else float(rate)
        if self.duration * rate + 1 > MAX_SAMPLES:
            raise RequestError(
                f"{self.duration:.1f} s at {rate:g} Hz would be more than {MAX_SAMPLES} samples",
                [FieldError("/options/sample_rate", f"must be at most {(MAX_SAMPLES - 1) / self.duration:.3g} Hz for this plan")],
            )
        t = self.trajectory.sample_times(rate)
        return FlatSamples(t, self.trajectory.derivatives(t))

    def to_json(self, trajectory: Any = None, *, include_samples: bool = True, model: Any = "default",
                sample_encoding: str = "lists") -> dict:
        """The contract's response (docs/conventions.md §9).

        ``trajectory``: this plan evaluated on its robot (:func:`planner_core.evaluate`), whose
        states, torques and peaks the response carries. Without it the plan is evaluated here
        on ``model`` (a RobotModel, ``"default"``: the one it was planned for, or None: flat
        samples only). ``include_samples=False`` gives the flat pieces and diagnostics only.
        ``sample_encoding`` (:data:`SAMPLE_ENCODINGS`): ``base64`` packs each sample array
        into one string (:func:`pack_f64`; ~40 % of the bytes, no float formatting).
        """
        if sample_encoding not in SAMPLE_ENCODINGS:
            raise ValueError(f"sample_encoding must be one of {SAMPLE_ENCODINGS}, got {sample_encoding!r}")
        t0 = time.perf_counter()
        timings = dict(self.diagnostics.timings_ms)
        # the time an evaluation passed in took counts in the total, as one made here does
        before = sum(trajectory.timings_ms.values()) if trajectory is not None and include_samples else 0.0
        diag = self.diagnostics.to_json()
        out: dict[str, Any] = {
            "status": "ok",
            "duration": self.duration,
            "waypoint_times": [float(v) for v in self.waypoint_times],
            "flat": self.trajectory.to_json(),
        }
        if include_samples:
            if trajectory is None and model is not None:
                from ..pipeline._evaluate import evaluate  # the stage; this module stays model-free

                trajectory = evaluate(self, None if model == "default" else model)
            if trajectory is not None:
                t, flat = trajectory.t_s, trajectory.flat_derivatives
                timings.update(trajectory.timings_ms)
            else:
                s = self.sample()
                t, flat = s.t, s.derivatives
                timings["sampling"] = (time.perf_counter() - t0) * 1e3
            names = ("position", "velocity", "acceleration", "jerk", "snap")
            if sample_encoding == "base64":
                robot = trajectory.robot if trajectory is not None else None
                samples = {"encoding": PACKED_SAMPLES, "count": int(t.shape[0]), "t": pack_f64(t),
                           "flat": {n: pack_f64(flat[k]) for k, n in enumerate(names)}}
                if robot is not None:
                    samples["state"] = {k: pack_f64(getattr(robot, a)) for k, a in _STATE_ARRAYS.items()}
                    samples["torque"] = pack_f64(robot.torque_Nm)
                    samples["torque_columns"] = int(robot.torque_Nm.shape[1])
            else:
                samples = {"t": t.tolist(), "flat": {n: flat[k].tolist() for k, n in enumerate(names)}}
                if trajectory is not None:
                    samples["state"] = trajectory.robot.state_json()
                    samples["torque"] = trajectory.robot.torque_Nm.tolist()
            if trajectory is not None:
                diag.update(trajectory.summary.to_json())
                diag["warnings"] = [*diag["warnings"], *trajectory.warnings]
            out["samples"] = samples
        if self.warm_start is not None:
            out["warm_start"] = self.warm_start.to_json()
        if self.model is not None:
            out["robot"] = self.model.name
        timings["total"] = timings.get("total", 0.0) + before + (time.perf_counter() - t0) * 1e3
        diag["timings_ms"] = {k: round(v, 3) for k, v in timings.items()}
        out["diagnostics"] = diag
        return out
