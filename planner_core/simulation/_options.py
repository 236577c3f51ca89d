"""How to simulate a plan: the ``simulation`` member of a request."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

from .._errors import FieldError, RequestError
from ..contract._validate import contract_errors
from ._tvlqr import DEFAULT_Q_DIAG, PAPER_Q_DIAG, PAPER_R_DIAG


@dataclasses.dataclass(frozen=True)
class SimulationOptions:
    """How to simulate a plan. Defaults: nominal plant, no noise, the paper's Q and R."""

    sim_rate_hz: float = 1000.0
    """RK4 integration rate (Hz), ≥ 500 and an integer multiple of the control rate."""
    control_rate_hz: float = 100.0
    """Controller rate (Hz); torques are held between updates."""
    q_diag: tuple[float, ...] = DEFAULT_Q_DIAG
    """TVLQR state weights on [x, y, φ, θp, v_xb, v_yb, φ̇, θ̇p] (SI units); the paper's
    are ``planner_core.PAPER_Q_DIAG`` (preset ``paper_gains``)."""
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
        """Parse JSON options (validated against the contract's ``SimulationOptions``);
        unknown or bad fields raise RequestError naming them."""
        if data is None:
            return cls()
        errors = contract_errors("SimulationOptions", data, pointer=pointer)
        if errors:
            raise RequestError("invalid simulation options", errors)
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            if key in ("preset", "paper_gains"):
                continue
            if isinstance(value, (list, tuple)):
                kwargs[key] = tuple(float(v) for v in value)
            elif value is None or isinstance(value, (bool, str)):
                kwargs[key] = value
            elif key == "seed":
                kwargs[key] = int(value)
            else:
                kwargs[key] = float(value)
        if data.get("paper_gains"):
            kwargs.setdefault("q_diag", PAPER_Q_DIAG)
        opts = cls.realistic(**kwargs) if data.get("preset") == "realistic" else cls(**kwargs)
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
