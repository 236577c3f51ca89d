"""Robot states, wheel torques and wheel speeds along a plan: what the flat map returns."""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class TrajectorySummary:
    """The robot's peaks along a plan's samples (``diagnostics`` in a response)."""

    max_lean_rad: float
    """max |θp|, rad."""
    max_torque_Nm: float
    """max |τ| over the four motors, N m."""
    torque_limit_exceeded: bool
    """Whether some motor's peak |τ| is above its limit."""
    flatness_residual: float
    """max |unactuated residual| / the generalised-force scale (dimensionless)."""
    flatness_residual_Nm: float
    """max |unactuated residual|, N m."""
    max_yaw_rate_singularity_ratio: float
    """max |φ̇| / the flatness singularity (dimensionless)."""
    max_base_speed_m_s: float
    """max ‖(ẋ, ẏ)‖ of the base (axle centre), world frame, m/s."""
    max_wheel_speed_rad_s: float
    """max |ψ̇| over the four wheel joints, rad/s."""
    lean_map: str
    """``"full"`` or ``"first_order"``: how the lean was obtained."""
    max_lean_correction_rad: float | None
    """max |θp − first-order θp|, rad (None for the first-order map)."""

    def to_json(self) -> dict:
        """The summary's members of ``diagnostics`` (docs/conventions.md §9)."""
        return {
            "max_lean": self.max_lean_rad,
            "max_torque": self.max_torque_Nm,
            "torque_limit_exceeded": self.torque_limit_exceeded,
            "flatness_residual": self.flatness_residual,
            "flatness_residual_Nm": self.flatness_residual_Nm,
            "max_yaw_rate_singularity_ratio": self.max_yaw_rate_singularity_ratio,
            "max_base_speed": self.max_base_speed_m_s,
            "max_wheel_speed": self.max_wheel_speed_rad_s,
            "lean_map": self.lean_map,
            "max_lean_correction": self.max_lean_correction_rad,
        }


@dataclasses.dataclass(frozen=True, eq=False)
class ModelSamples:
    """Robot states, wheel torques and the flat map's residual at N samples."""

    x_m: np.ndarray
    """(N,) base (axle centre) x, world frame (m)."""
    y_m: np.ndarray
    """(N,) base y, world frame (m)."""
    yaw_rad: np.ndarray
    """(N,) yaw φ = S3, unwrapped (rad)."""
    lean_rad: np.ndarray
    """(N,) lean θp about y_b, positive toward +x_b (rad)."""
    vx_m_s: np.ndarray
    """(N,) base velocity along world x (m/s)."""
    vy_m_s: np.ndarray
    """(N,) base velocity along world y (m/s)."""
    yaw_rate_rad_s: np.ndarray
    """(N,) φ̇ (rad/s)."""
    lean_rate_rad_s: np.ndarray
    """(N,) θ̇p (rad/s)."""
    lean_accel_rad_s2: np.ndarray
    """(N,) θ̈p (rad/s²)."""
    velocity_body: np.ndarray
    """(N, 4) ζ̇_b = [v_xb (m/s), v_yb (m/s), φ̇ (rad/s), θ̇p (rad/s)], body frame."""
    accel_body: np.ndarray
    """(N, 4) ζ̈_b = [v̇_xb (m/s²), v̇_yb (m/s²), φ̈, θ̈p (rad/s²)], derivatives of the
    body-frame components."""
    torque_Nm: np.ndarray
    """(N, 4) wheel motor torques τ = H⁺(M_ζ ζ̈ + h_ζ), in the documented wheel order (N m)."""
    wheel_rate_rad_s: np.ndarray
    """(N, 4) wheel joint rates ψ̇ (relative to the axle link), wheel order (rad/s)."""
    residual_Nm: np.ndarray
    """(N,) unactuated residual wᵀ(M_ζ ζ̈ + h_ζ): the torque about the lean axis the
    flat map leaves unbalanced (N m, signed)."""
    residual_rel: np.ndarray
    """(N,) |residual_Nm| / residual_scale_Nm (dimensionless)."""
    residual_scale_Nm: float
    """The generalised-force scale: the largest Σ_j |w_j (M_ζ ζ̈ + h_ζ)_j| along the
    trajectory, i.e. the size of the torques the internal equation balances (N m);
    at least 1e-6 × D × 1 rad."""
    torque_limit_Nm: np.ndarray
    """(4,) motor torque limits, wheel order (N m)."""
    singularity_yaw_rate_rad_s: float
    """The model's flatness singularity sqrt(D/E) (rad/s)."""
    lean_map: str = "first_order"
    """How the lean was obtained: ``"first_order"`` (the pointwise map of docs/conventions.md §2) or
    ``"full"`` (the full model's internal equation solved along the sample times)."""
    lean_correction_rad: np.ndarray | None = None
    """(N,) θp minus the first-order lean (rad); None for the first-order map."""
    lean_newton_iterations: int = 0
    """Newton iterations of the full lean solve (0 for the first-order map)."""

    @property
    def n(self) -> int:
        return int(self.x_m.shape[0])

    def state_json(self) -> dict:
        """``samples.state`` of the JSON contract (docs/conventions.md §9): lists of floats."""
        return {
            "x": self.x_m.tolist(),
            "y": self.y_m.tolist(),
            "yaw": self.yaw_rad.tolist(),
            "lean": self.lean_rad.tolist(),
            "vx": self.vx_m_s.tolist(),
            "vy": self.vy_m_s.tolist(),
            "yaw_rate": self.yaw_rate_rad_s.tolist(),
            "lean_rate": self.lean_rate_rad_s.tolist(),
        }

    def summary(self) -> TrajectorySummary:
        """The peaks over the samples (zero for no samples)."""
        correction = (None if self.lean_correction_rad is None or self.n == 0
                      else float(np.max(np.abs(self.lean_correction_rad))))
        if self.n == 0:
            return TrajectorySummary(0.0, 0.0, False, 0.0, 0.0, 0.0, 0.0, 0.0, self.lean_map, correction)
        max_abs_torque = np.max(np.abs(self.torque_Nm), axis=0)
        return TrajectorySummary(
            max_lean_rad=float(np.max(np.abs(self.lean_rad))),
            max_torque_Nm=float(np.max(max_abs_torque)),
            torque_limit_exceeded=bool(np.any(max_abs_torque > self.torque_limit_Nm)),
            flatness_residual=float(np.max(self.residual_rel)),
            flatness_residual_Nm=float(np.max(np.abs(self.residual_Nm))),
            max_yaw_rate_singularity_ratio=float(
                np.max(np.abs(self.yaw_rate_rad_s)) / self.singularity_yaw_rate_rad_s),
            # the base, not the flat output: it swings ahead of S while the body leans
            max_base_speed_m_s=float(np.max(np.hypot(self.vx_m_s, self.vy_m_s))),
            max_wheel_speed_rad_s=float(np.max(np.abs(self.wheel_rate_rad_s))),
            lean_map=self.lean_map,
            max_lean_correction_rad=correction,
        )

    def limit_warnings(self, lean_limit_rad: float) -> list[str]:
        """What the robot cannot do of this plan, in words: a lean at or past the fall
        limit, a torque above a motor's limit (the flat outputs' limits do not bound either)."""
        out = []
        if self.n == 0:
            return out
        lean = float(np.max(np.abs(self.lean_rad)))
        if lean >= lean_limit_rad:
            out.append(
                f"the plan leans {lean:.3f} rad ({np.degrees(lean):.1f}°), at or beyond the fall limit "
                f"{lean_limit_rad:.3f} rad: the robot cannot follow it; lower limits.accel (the lean "
                "follows the acceleration) or plan with the default options.accel_limit, \"guaranteed\", which holds them")
        peak = np.max(np.abs(self.torque_Nm), axis=0)
        over = np.nonzero(peak > self.torque_limit_Nm)[0]
        if len(over):
            w = int(over[np.argmax(peak[over] / self.torque_limit_Nm[over])])
            out.append(
                f"the plan needs {peak[w]:.2f} N m on wheel {w}, above its motor limit "
                f"{self.torque_limit_Nm[w]:.2f} N m ({len(over)} of 4 wheels over): lower limits.accel "
                "or limits.speed, or plan with the default options.accel_limit, \"guaranteed\", which holds them")
        return out


@dataclasses.dataclass(frozen=True, eq=False)
class RobotTrajectory:
    """A plan evaluated on a robot (:func:`planner_core.evaluate`): uniform samples of the flat
    outputs and the robot's states, torques, wheel speeds and residual at them."""

    t_s: np.ndarray
    """(N,) sample times, s, from 0 to the duration inclusive."""
    flat_derivatives: np.ndarray
    """(6, N, 3): derivative order 0..5 of [S1, S2, S3], world frame (m, rad, per s^k)."""
    robot: ModelSamples
    """States, torques, wheel speeds and the flat map's residual at the samples."""
    summary: TrajectorySummary
    """The peaks along the samples."""
    warnings: tuple[str, ...]
    """What the robot cannot do of this plan (a lean past the fall limit, a torque over a
    motor's limit), in words."""
    timings_ms: dict[str, float]
    """Wall time of ``sampling`` and ``model`` (the flat map), ms."""
