"""Closed-loop tracking in simulation (paper §VII): the full nonlinear reduced model from
the URDF, the planned torques as feed-forward, TVLQR feedback.

The reference states and feed-forward torques are the flat map's with the sample times
(``RobotModel.evaluate(flat, t_s=...)``): the lean solves the full model's internal
equation along the plan, so the reference is a trajectory of the plant itself and nothing
is left unbalanced about the lean axis.

The plant is ``M_ζ(θp) ζ̈_b + h_ζ(θp, ζ̇_b) = H τ`` exactly as pinocchio gives it (the
closed form of ``planner_core._flatmap.ReducedDynamics``, no small-angle or dropped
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
import functools
import math
import time
from collections.abc import Mapping
from typing import Any, Protocol

import casadi as ca
import numpy as np

from ._errors import FieldError, RequestError
from ._flatmap import ReducedDynamics
from ._tvlqr import DEFAULT_Q_DIAG, PAPER_Q_DIAG, PAPER_R_DIAG, casadi_dynamics, tvlqr_gains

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


@dataclasses.dataclass(frozen=True)
class SimulationOptions:
    """How to simulate a plan. Defaults: nominal plant, no noise, the paper's Q and R."""

    sim_rate_hz: float = 1000.0
    """RK4 integration rate (Hz), ≥ 500 and an integer multiple of the control rate."""
    control_rate_hz: float = 100.0
    """Controller rate (Hz); torques are held between updates."""
    q_diag: tuple[float, ...] = DEFAULT_Q_DIAG
    """TVLQR state weights on [x, y, φ, θp, v_xb, v_yb, φ̇, θ̇p] (SI units); the paper's
    are ``planner_core._tvlqr.PAPER_Q_DIAG`` (preset ``paper_gains``)."""
    r_diag: tuple[float, ...] = PAPER_R_DIAG
    """TVLQR torque weights per wheel ((N m)⁻²)."""
    linearization: str = "upright"
    """``upright`` (paper: stationary upright at the planned yaw) or ``trajectory``."""
    feedback: bool = True
    """False: feed-forward torques only (the plant is open-loop unstable)."""
    initial_offset: tuple[float, ...] = (0.0,) * 8
    """Initial state minus the planned initial state, on the 8 state components."""
    body_mass_scale: float = 1.0
    """Plant's body mass (and inertia) / the planner's (parameter mismatch)."""
    com_height_scale: float = 1.0
    """Plant's body COM heights above the lean axis / the planner's."""
    sensor_noise_std: tuple[float, ...] = (0.0,) * 8
    """Standard deviation of white noise on each measured state component (SI units)."""
    push_time_s: float | None = None
    """When a horizontal impulse hits the body (s), or None for no push."""
    push_impulse_N_s: tuple[float, float] = (0.0, 0.0)
    """The push, world frame [x, y] (N s)."""
    push_height_m: float | None = None
    """Height of the push above the lean axis along the body (m); None: the body COM."""
    saturate_torque: bool = True
    """Clip the applied torques at the motor limits."""
    settle_s: float = 0.0
    """Extra time simulated after the plan ends, holding its final state (s)."""
    seed: int = 0
    """Seed of the sensor noise."""

    @classmethod
    def realistic(cls, **overrides: Any) -> SimulationOptions:
        """+10 % body mass, +10 % COM height, sensor noise (2 mm, 2 mm, 5 mrad, 2 mrad,
        1 cm/s, 1 cm/s, 20 mrad/s, 10 mrad/s)."""
        base = dict(body_mass_scale=1.1, com_height_scale=1.1,
                    sensor_noise_std=(0.002, 0.002, 0.005, 0.002, 0.01, 0.01, 0.02, 0.01))
        base.update(overrides)
        return cls(**base)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None, pointer: str = "/simulation"
                  ) -> SimulationOptions:
        """Parse JSON options; unknown or bad fields raise RequestError naming them."""
        if data is None:
            return cls()
        if not isinstance(data, Mapping):
            raise RequestError("simulation options must be an object",
                               [FieldError(pointer, "expected an object")])
        fields = {f.name: f for f in dataclasses.fields(cls)}
        errors: list[FieldError] = []
        kwargs: dict[str, Any] = {}
        preset = data.get("preset")
        for key, value in data.items():
            p = f"{pointer}/{key}"
            if key == "preset":
                if value not in ("nominal", "realistic"):
                    errors.append(FieldError(p, "expected 'nominal' or 'realistic'"))
                continue
            if key == "paper_gains":
                if not isinstance(value, bool):
                    errors.append(FieldError(p, "expected true or false"))
                elif value:
                    kwargs["q_diag"] = PAPER_Q_DIAG
                continue
            if key not in fields:
                errors.append(FieldError(p, "unknown field"))
                continue
            try:
                kwargs[key] = _coerce(key, value)
            except (TypeError, ValueError) as exc:
                errors.append(FieldError(p, str(exc)))
        if errors:
            raise RequestError("invalid simulation options", errors)
        opts = cls.realistic(**kwargs) if preset == "realistic" else cls(**kwargs)
        opts.validate(pointer)
        return opts

    def validate(self, pointer: str = "/simulation") -> None:
        """Raise RequestError (naming the field) for out-of-range values."""
        errs: list[FieldError] = []

        def bad(name: str, msg: str) -> None:
            errs.append(FieldError(f"{pointer}/{name}", msg))

        if not (500.0 <= self.sim_rate_hz <= 20000.0):
            bad("sim_rate_hz", "must be between 500 and 20000 Hz")
        if not (1.0 <= self.control_rate_hz <= self.sim_rate_hz):
            bad("control_rate_hz", "must be between 1 Hz and sim_rate_hz")
        elif abs(self.sim_rate_hz / self.control_rate_hz
                 - round(self.sim_rate_hz / self.control_rate_hz)) > 1e-9:
            bad("control_rate_hz", "sim_rate_hz must be an integer multiple of it")
        if len(self.q_diag) != 8 or any(not (v >= 0 and math.isfinite(v)) for v in self.q_diag):
            bad("q_diag", "expected 8 finite non-negative weights")
        if len(self.r_diag) != 4 or any(not (v > 0 and math.isfinite(v)) for v in self.r_diag):
            bad("r_diag", "expected 4 finite positive weights")
        if self.linearization not in ("upright", "trajectory"):
            bad("linearization", "expected 'upright' or 'trajectory'")
        if len(self.initial_offset) != 8 or not all(map(math.isfinite, self.initial_offset)):
            bad("initial_offset", "expected 8 finite numbers")
        if len(self.sensor_noise_std) != 8 or any(
                not (v >= 0 and math.isfinite(v)) for v in self.sensor_noise_std):
            bad("sensor_noise_std", "expected 8 finite non-negative numbers")
        for name in ("body_mass_scale", "com_height_scale"):
            if not (0.5 <= getattr(self, name) <= 2.0):
                bad(name, "must be between 0.5 and 2")
        if self.push_time_s is not None and not (self.push_time_s >= 0
                                                 and math.isfinite(self.push_time_s)):
            bad("push_time_s", "must be a non-negative time")
        if len(self.push_impulse_N_s) != 2 or not all(
                math.isfinite(v) and abs(v) <= 1000 for v in self.push_impulse_N_s):
            bad("push_impulse_N_s", "expected [x, y] impulse, |each| ≤ 1000 N s")
        if self.push_height_m is not None and not (0 <= self.push_height_m <= 5):
            bad("push_height_m", "must be between 0 and 5 m")
        if not (0.0 <= self.settle_s <= 60.0):
            bad("settle_s", "must be between 0 and 60 s")
        if errs:
            raise RequestError("invalid simulation options", errs)

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


def _coerce(key: str, value: Any) -> Any:
    tuple_fields = {"q_diag", "r_diag", "initial_offset", "sensor_noise_std",
                    "push_impulse_N_s"}
    if key in tuple_fields:
        if not isinstance(value, (list, tuple)) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            raise TypeError("expected a list of numbers")
        return tuple(float(v) for v in value)
    if key in ("feedback", "saturate_torque"):
        if not isinstance(value, bool):
            raise TypeError("expected true or false")
        return value
    if key == "linearization":
        if not isinstance(value, str):
            raise TypeError("expected a string")
        return value
    if key == "seed":
        if not isinstance(value, int) or isinstance(value, bool):
            raise TypeError("expected an integer")
        return value
    if value is None and key in ("push_time_s", "push_height_m"):
        return None
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        raise TypeError("expected a number")
    return float(value)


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
    planned: dict
    """The plan's own model summary (max lean, max torque, limit flags, residual)."""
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
            "planned": self.planned,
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


# ----------------------------------------------------------------------------- plant
@functools.lru_cache(maxsize=16)
def _closed_loop_step(dyn: ReducedDynamics, substeps: int, dt: float, gravity: bool = True,
                      friction: bool = True) -> ca.Function:
    """One controller period: measure, control, push, then ``substeps`` RK4 steps."""
    x, u, xdot, m = casadi_dynamics(dyn, gravity=gravity, friction=friction)
    f = ca.Function("f", [x, u], [xdot])
    mfun = ca.Function("m", [x], [m])
    xs = ca.SX.sym("X", 8)
    kg = ca.SX.sym("K", 4, 8)
    xref = ca.SX.sym("Xref", 8)
    uff = ca.SX.sym("uff", 4)
    noise = ca.SX.sym("noise", 8)
    push = ca.SX.sym("push", 3)  # world impulse x, y (N s), height (m)
    umax = ca.SX.sym("umax", 4)
    err = xref - (xs + noise)
    uu = uff + ca.mtimes(kg, err)
    uu = ca.fmin(ca.fmax(uu, -umax), umax)
    # Push: Δζ̇ = M⁻¹ Jᵀ P_b for a horizontal impulse at height hp on the body.
    c, s = ca.cos(xs[2]), ca.sin(xs[2])
    pb = ca.vertcat(c * push[0] + s * push[1], -s * push[0] + c * push[1])
    th, hp = xs[3], push[2]
    jac = ca.SX.zeros(2, 4)
    jac[0, 0] = 1.0
    jac[0, 3] = hp * ca.cos(th)
    jac[1, 1] = 1.0
    jac[1, 2] = hp * ca.sin(th)
    dz = ca.solve(mfun(xs), ca.mtimes(jac.T, pb))
    xk = xs + ca.vertcat(ca.SX.zeros(4), dz)
    h = dt / substeps
    for _ in range(substeps):
        k1 = f(xk, uu)
        k2 = f(xk + 0.5 * h * k1, uu)
        k3 = f(xk + 0.5 * h * k2, uu)
        k4 = f(xk + h * k3, uu)
        xk = xk + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("step", [xs, kg, xref, uff, noise, push, umax], [xk, uu])


@functools.lru_cache(maxsize=16)
def _rollout(dyn: ReducedDynamics, substeps: int, dt: float, n: int, gravity: bool,
             friction: bool) -> ca.Function:
    return _closed_loop_step(dyn, substeps, dt, gravity, friction).mapaccum("roll", n)


def integrate(dyn: ReducedDynamics, x0: np.ndarray, torque_Nm: np.ndarray, dt: float,
              substeps: int, *, gravity: bool = True, friction: bool = True) -> np.ndarray:
    """Open-loop plant: hold ``torque_Nm[k]`` (N, 4) over step k of length dt, with
    ``substeps`` RK4 steps each. Returns the states (N + 1, 8)."""
    n = torque_Nm.shape[0]
    roll = _rollout(dyn, substeps, float(dt), n, gravity, friction)
    zeros8 = np.zeros((8, n))
    xs, _ = roll(np.asarray(x0, float), np.zeros((4, 8 * n)), zeros8, torque_Nm.T, zeros8,
                 np.zeros((3, n)), np.full((4, n), np.inf))
    return np.vstack([np.asarray(x0, float)[None], np.asarray(xs).T])


def kinetic_energy(dyn: ReducedDynamics, states: np.ndarray) -> np.ndarray:
    """½ ζ̇ᵀ M_ζ(θp) ζ̇ per state row (J), for integrator checks."""
    m = dyn.mass_matrix(states[:, 3])
    zd = states[:, 4:8]
    return 0.5 * np.einsum("ni,nij,nj->n", zd, m, zd)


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
             model: Any = None) -> SimulationResult:
    """Track ``plan`` (a ``PlanResult`` or anything with ``duration`` and
    ``at_time(t, derivative)``) in closed loop on the simulated robot.

    ``model`` is the planner's RobotModel (default: the project's robot); the plant is
    ``model.perturbed(...)`` when the options ask for a mismatch."""
    t_start = time.perf_counter()
    if options is None:
        options = SimulationOptions()
    elif isinstance(options, Mapping):
        options = SimulationOptions.from_dict(options)
    else:
        options.validate()
    if model is None:
        from ._model import default_model
        model = default_model()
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
    if planned["torque_limit_exceeded"]:
        warnings.append(f"planned torque {planned['max_torque']:.2f} N m exceeds the motor "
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
    if planned["max_lean"] >= model.lean_limit_fell_rad:
        return empty(SimulationStatus.NOT_SIMULATED,
                     f"planned lean {planned['max_lean']:.3f} rad is beyond the fall limit "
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
    roll = _rollout(plant.dynamics, substeps, dt, n, True, True)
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
