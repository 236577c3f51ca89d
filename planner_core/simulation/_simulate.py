"""Closed-loop tracking in simulation (paper §VII): the full nonlinear reduced model from
the URDF, the planned torques as feed-forward, TVLQR feedback.

The reference states and feed-forward torques are the flat map's with the sample times
(``RobotModel.evaluate(flat, t_s=...)``): the lean solves the full model's internal
equation along the plan, so the reference is a trajectory of the plant itself and nothing
is left unbalanced about the lean axis.

The plant is ``M_ζ(θp) ζ̈_b + h_ζ(θp, ζ̇_b) = H τ`` exactly as pinocchio gives it (the
closed form of ``planner_core.robot.ReducedDynamics``, no small-angle or dropped
terms), integrated with fixed-step RK4 at ``sim_rate_hz``. The controller runs at
``control_rate_hz`` with a zero-order hold: τ = sat(τ_plan + K_k (X_plan − X_measured)).
The whole closed loop is one CasADi function mapped over the control steps, so a 10 s
plan at 1 kHz costs a few tens of milliseconds.

State X = [x, y, φ, θp, v_xb, v_yb, φ̇, θ̇p] (m, m, rad, rad, m/s, m/s, rad/s, rad/s):
world position and yaw, lean, then body-frame velocities.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import time
from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np

from ..robot import RobotModel, TrajectorySummary, default_model
from ._options import SimulationOptions
from ._plant import rollout
from ._tvlqr import tvlqr_gains

STATE_NAMES = ("x", "y", "yaw", "lean", "vx_body", "vy_body", "yaw_rate", "lean_rate")
"""Names of the 8 simulated state components, in order."""
REFERENCE_SPACING_S = 0.005
"""The reference and feed-forward come from the flat map on a grid at most this fine
(s): it holds the controller instants and the mid-interval feed-forward instants."""


class SimulationStatus(str, enum.Enum):
    """Outcome of a simulation."""

    TRACKED = "tracked"
    """The robot stayed upright to the end."""
    FELL = "fell"
    """|lean| passed the robot's fall limit; the history stops there."""
    DIVERGED = "diverged"
    """The state became non-finite (or absurd); the history stops there."""
    NOT_SIMULATED = "not_simulated"
    """The plan itself is outside what the model means (yaw rate at the flatness
    singularity, or a planned lean beyond the fall limit): nothing was simulated."""


class FlatTrajectory(Protocol):
    """What :func:`simulate` needs from a plan (``PlanResult`` has it)."""

    @property
    def duration(self) -> float: ...

    def at_time(self, t: Any, derivative: int = 0) -> np.ndarray: ...


@dataclasses.dataclass(frozen=True, eq=False)
class SimulationResult:
    """A simulated run of a plan."""

    status: SimulationStatus
    """Outcome."""
    detail: str
    """What happened, for a person."""
    t_s: np.ndarray
    """(M,) controller instants (s)."""
    state: np.ndarray
    """(M, 8) simulated state at those instants (see ``STATE_NAMES``)."""
    reference: np.ndarray
    """(M, 8) planned state at those instants."""
    torque_Nm: np.ndarray
    """(M, 4) torques applied over [t_k, t_k+1), wheel order (N m)."""
    torque_ff_Nm: np.ndarray
    """(M, 4) planned feed-forward torques (N m)."""
    rms_error_m: tuple[float, float]
    """RMS tracking error of the base position, world [x, y], over the plan (m)."""
    rms_position_error_m: float
    """RMS of the Euclidean position error (m)."""
    max_position_error_m: float
    """Largest Euclidean position error (m)."""
    rms_yaw_error_rad: float
    """RMS yaw error (rad)."""
    rms_lean_error_rad: float
    """RMS lean error (rad)."""
    max_lean_rad: float
    """Largest |lean| reached (rad)."""
    peak_torque_Nm: float
    """Largest |applied torque| (N m)."""
    saturated_fraction: float
    """Fraction of controller steps at which some torque was clipped."""
    fell: bool
    """Whether |lean| passed the fall limit."""
    fell_time_s: float | None
    """When it fell (s), None if it did not."""
    planned: TrajectorySummary
    """The plan's own peaks on the model (lean, torque, wheel speed, residual)."""
    warnings: tuple[str, ...]
    """Things a user should know (e.g. planned torques beyond the motor limits)."""
    options: SimulationOptions
    """The options used."""
    timings_ms: dict
    """Wall time per stage (ms)."""

    def to_json(self, *, include_states: bool = True) -> dict:
        """The ``simulation`` member of a response."""
        def num(v: float) -> float | None:  # strict JSON: no NaN (not simulated)
            return float(v) if math.isfinite(v) else None

        out: dict[str, Any] = {
            "status": self.status.value,
            "detail": self.detail,
            "rms_error": {"x": num(self.rms_error_m[0]), "y": num(self.rms_error_m[1]),
                          "position": num(self.rms_position_error_m),
                          "yaw": num(self.rms_yaw_error_rad),
                          "lean": num(self.rms_lean_error_rad)},
            "max_position_error": num(self.max_position_error_m),
            "max_lean": num(self.max_lean_rad),
            "peak_torque": num(self.peak_torque_Nm),
            "saturated_fraction": self.saturated_fraction,
            "fell": self.fell,
            "fell_time": self.fell_time_s,
            "planned": self.planned.to_json(),
            "warnings": list(self.warnings),
            "options": self.options.to_json(),
            "timings_ms": {k: round(v, 3) for k, v in self.timings_ms.items()},
        }
        if include_states:
            out["t"] = self.t_s.tolist()
            out["state"] = {n: self.state[:, i].tolist() for i, n in enumerate(STATE_NAMES)}
            out["reference"] = {n: self.reference[:, i].tolist()
                                for i, n in enumerate(STATE_NAMES)}
            out["torque"] = self.torque_Nm.tolist()
        return out



# ----------------------------------------------------------------------------- simulate
def _flat_at(plan: FlatTrajectory, t: np.ndarray) -> np.ndarray:
    tc = np.clip(t, 0.0, plan.duration)
    flat = np.stack([np.asarray(plan.at_time(tc, derivative=k), dtype=float).reshape(-1, 3)
                     for k in range(5)])
    after = t > plan.duration
    if np.any(after):  # hold the final pose at rest after the plan
        flat[1:, after, :] = 0.0
    return flat


def _state_of(ms) -> np.ndarray:
    return np.column_stack([ms.x_m, ms.y_m, ms.yaw_rad, ms.lean_rad, ms.velocity_body])


def simulate(plan: FlatTrajectory, options: SimulationOptions | Mapping | None = None, *,
             model: RobotModel | None = None) -> SimulationResult:
    """Track ``plan`` (a ``PlanResult`` or anything with ``duration`` and
    ``at_time(t, derivative)``) in closed loop on the simulated robot.

    ``model`` is the planner's RobotModel (default: the one the plan was made for, else the
    project's robot); the plant is
    ``model.perturbed(...)`` when the options ask for a mismatch."""
    t_start = time.perf_counter()
    if options is None:
        options = SimulationOptions()
    elif isinstance(options, Mapping):
        options = SimulationOptions.from_dict(options)
    else:
        options.validate()
    if model is None:  # the robot the plan was made for, else the default one
        model = getattr(plan, "model", None) or default_model()
    opts = options
    dt = 1.0 / opts.control_rate_hz
    substeps = round(opts.sim_rate_hz / opts.control_rate_hz)
    total = float(plan.duration) + opts.settle_s
    n = max(1, math.ceil(total / dt - 1e-9))
    t = np.arange(n + 1) * dt
    timings: dict[str, float] = {}

    # Reference states at the controller instants, feed-forward at mid-interval
    # (second-order accurate for a held torque), from one evaluation of the full flat map
    # (the lean solves the full model's internal equation) on a grid holding both, no
    # coarser than REFERENCE_SPACING_S.
    t0 = time.perf_counter()
    per_half = max(1, math.ceil(0.5 * dt / REFERENCE_SPACING_S - 1e-9))
    t_grid = np.arange(2 * per_half * n + 1) * (0.5 * dt / per_half)
    ms_grid = model.evaluate(_flat_at(plan, t_grid), t_s=t_grid)
    x_ref = _state_of(ms_grid)[:: 2 * per_half]
    u_ff = ms_grid.torque_Nm[per_half :: 2 * per_half]
    planned = ms_grid.summary()
    timings["reference"] = (time.perf_counter() - t0) * 1e3
    warnings: list[str] = []
    if ms_grid.lean_map != "full":
        warnings.append("the full lean equation did not converge along this plan: the "
                        "reference is the first-order flat map")
    limit = model.torque_limit_Nm
    if planned.torque_limit_exceeded:
        warnings.append(f"planned torque {planned.max_torque_Nm:.2f} N m exceeds the motor "
                        f"limit {float(np.max(limit)):.2f} N m")

    def empty(status: SimulationStatus, detail: str) -> SimulationResult:
        z = np.zeros((0, 8))
        return SimulationResult(
            status, detail, np.zeros(0), z, z, np.zeros((0, 4)), np.zeros((0, 4)),
            (math.nan, math.nan), math.nan, math.nan, math.nan, math.nan, math.nan, 0.0,
            0.0, False, None, planned, tuple(warnings), opts,
            {**timings, "total": (time.perf_counter() - t_start) * 1e3})

    yaw_cap = model.max_yaw_rate_rad_s
    max_rate = float(np.max(np.abs(ms_grid.yaw_rate_rad_s)))
    if max_rate >= yaw_cap:
        return empty(SimulationStatus.NOT_SIMULATED,
                     f"planned yaw rate {max_rate:.3f} rad/s reaches the robot's limit "
                     f"{yaw_cap:.3f} rad/s (flatness singularity "
                     f"{model.singularity_yaw_rate_rad_s:.3f} rad/s): the planned states and "
                     "torques are not meaningful there")
    if planned.max_lean_rad >= model.lean_limit_fell_rad:
        return empty(SimulationStatus.NOT_SIMULATED,
                     f"planned lean {planned.max_lean_rad:.3f} rad is beyond the fall limit "
                     f"{model.lean_limit_fell_rad:.3f} rad: the plan itself falls over")

    t0 = time.perf_counter()
    if opts.feedback:
        gains = tvlqr_gains(model.dynamics, x_ref[:-1], u_ff, dt, opts.q_diag, opts.r_diag,
                            opts.linearization)
    else:
        gains = np.zeros((n, 4, 8))
    timings["tvlqr"] = (time.perf_counter() - t0) * 1e3

    t0 = time.perf_counter()
    plant = model
    if opts.body_mass_scale != 1.0 or opts.com_height_scale != 1.0:
        plant = model.perturbed(body_mass_scale=opts.body_mass_scale,
                                com_height_scale=opts.com_height_scale)
    rng = np.random.default_rng(opts.seed)
    noise = rng.normal(size=(n, 8)) * np.asarray(opts.sensor_noise_std)
    push = np.zeros((n, 3))
    if opts.push_time_s is not None and opts.push_time_s < t[-1]:
        k = min(n - 1, round(opts.push_time_s / dt))
        push[k, 0:2] = opts.push_impulse_N_s
        push[k, 2] = (opts.push_height_m if opts.push_height_m is not None
                      else plant.body_com_height_m)
    umax = np.tile(limit if opts.saturate_torque else np.full(4, np.inf), (n, 1))
    x0 = x_ref[0] + np.asarray(opts.initial_offset)
    roll = rollout(plant.dynamics, substeps, dt, n, True, True)
    k_flat = gains.transpose(1, 0, 2).reshape(4, n * 8)  # [K_0 | K_1 | …]
    timings["build"] = (time.perf_counter() - t0) * 1e3
    t0 = time.perf_counter()
    xs, us = roll(x0, k_flat, x_ref[:-1].T, u_ff.T, noise.T, push.T, umax.T)
    timings["integrate"] = (time.perf_counter() - t0) * 1e3
    states = np.vstack([x0[None], np.asarray(xs).T])  # state at t_0 .. t_n
    torques = np.asarray(us).T  # applied over [t_k, t_k+1)

    # Falls and divergence: cut the history at the first bad instant.
    status, detail = SimulationStatus.TRACKED, "tracked the plan upright to the end"
    fell_time = None
    bad = ~np.all(np.isfinite(states), axis=1) | (np.abs(states[:, 3]) > 1.5)
    fall = np.abs(states[:, 3]) > model.lean_limit_fell_rad
    if np.any(fall | bad):
        k_end = int(np.argmax(fall | bad))
        if fall[k_end] and not bad[k_end]:
            status = SimulationStatus.FELL
            fell_time = float(t[k_end])
            detail = (f"fell at t = {fell_time:.2f} s: |lean| passed "
                      f"{model.lean_limit_fell_rad:.2f} rad")
        else:
            status = SimulationStatus.DIVERGED
            detail = f"diverged at t = {t[k_end]:.2f} s"
            if np.any(fall[: k_end + 1]):
                status = SimulationStatus.FELL
                fell_time = float(t[int(np.argmax(fall))])
        states, t, x_ref_c = states[: k_end + 1], t[: k_end + 1], x_ref[: k_end + 1]
        torques, u_ff = torques[:k_end], u_ff[:k_end]
    else:
        x_ref_c = x_ref
    m = states.shape[0]
    in_plan = t <= plan.duration + 1e-9
    err = states - x_ref_c
    e_xy = err[in_plan, 0:2] if np.any(in_plan) else err[:, 0:2]
    e_norm = np.linalg.norm(e_xy, axis=1)
    clip = np.abs(torques) >= limit[None, :] * (1 - 1e-12) if opts.saturate_torque \
        else np.zeros_like(torques, dtype=bool)
    timings["total"] = (time.perf_counter() - t_start) * 1e3
    return SimulationResult(
        status=status, detail=detail, t_s=t, state=states, reference=x_ref_c,
        torque_Nm=torques, torque_ff_Nm=u_ff,
        rms_error_m=(float(np.sqrt(np.mean(e_xy[:, 0] ** 2))),
                     float(np.sqrt(np.mean(e_xy[:, 1] ** 2)))),
        rms_position_error_m=float(np.sqrt(np.mean(e_norm ** 2))),
        max_position_error_m=float(np.max(e_norm)),
        rms_yaw_error_rad=float(np.sqrt(np.mean(err[in_plan, 2] ** 2))) if m else math.nan,
        rms_lean_error_rad=float(np.sqrt(np.mean(err[in_plan, 3] ** 2))) if m else math.nan,
        max_lean_rad=float(np.max(np.abs(states[:, 3]))),
        peak_torque_Nm=float(np.max(np.abs(torques))) if torques.size else 0.0,
        saturated_fraction=float(np.mean(np.any(clip, axis=1))) if torques.size else 0.0,
        fell=fell_time is not None, fell_time_s=fell_time, planned=planned,
        warnings=tuple(warnings), options=opts, timings_ms=timings)
