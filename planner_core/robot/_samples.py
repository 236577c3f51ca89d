"""Robot states, wheel torques and wheel speeds along a plan: what the flat map returns."""

from __future__ import annotations

import dataclasses

import numpy as np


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

    def torque_json(self) -> list[list[float]]:
        """``samples.torque``: N × 4 in wheel order."""
        return self.torque_Nm.tolist()

    def summary(self) -> dict:
        """Diagnostics: max |lean| (rad), max |torque| (N m) and whether a motor limit is
        exceeded, the flatness residual (max relative, and max N m), max |φ̇| as a
        fraction of the singularity, the base's peak planar speed over the samples (m/s),
        which lean map made them (``lean_map``) and the full map's largest lean
        correction (rad; None for the first-order map)."""
        correction = (None if self.lean_correction_rad is None or self.n == 0
                      else float(np.max(np.abs(self.lean_correction_rad))))
        if self.n == 0:
            return {"max_lean": 0.0, "max_torque": 0.0, "torque_limit_exceeded": False,
                    "flatness_residual": 0.0, "flatness_residual_Nm": 0.0,
                    "max_yaw_rate_singularity_ratio": 0.0, "max_base_speed": 0.0,
                    "lean_map": self.lean_map, "max_lean_correction": correction}
        max_abs_torque = np.max(np.abs(self.torque_Nm), axis=0)
        return {
            "max_lean": float(np.max(np.abs(self.lean_rad))),
            "max_torque": float(np.max(max_abs_torque)),
            "torque_limit_exceeded": bool(np.any(max_abs_torque > self.torque_limit_Nm)),
            "flatness_residual": float(np.max(self.residual_rel)),
            "flatness_residual_Nm": float(np.max(np.abs(self.residual_Nm))),
            "max_yaw_rate_singularity_ratio": float(
                np.max(np.abs(self.yaw_rate_rad_s)) / self.singularity_yaw_rate_rad_s),
            # the base, not the flat output: it swings ahead of S while the body leans
            "max_base_speed": float(np.max(np.hypot(self.vx_m_s, self.vy_m_s))),
            "lean_map": self.lean_map,
            "max_lean_correction": correction,
        }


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
                "follows the acceleration) or set options.accel_limit = \"guaranteed\"")
        peak = np.max(np.abs(self.torque_Nm), axis=0)
        over = np.nonzero(peak > self.torque_limit_Nm)[0]
        if len(over):
            w = int(over[np.argmax(peak[over] / self.torque_limit_Nm[over])])
            out.append(
                f"the plan needs {peak[w]:.2f} N m on wheel {w}, above its motor limit "
                f"{self.torque_limit_Nm[w]:.2f} N m ({len(over)} of 4 wheels over): lower limits.accel "
                "or limits.speed, or set options.accel_limit = \"guaranteed\"")
        return out
