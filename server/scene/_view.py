"""A plan as the scene draws it: sampled arrays in SI units, built from the JSON contract's
response (docs/conventions.md §9), plus the geometry and plot data derived from them.

Pure numpy: no viser here, so tests can check the numbers directly.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from ._robot import RobotGeometry


@dataclasses.dataclass(frozen=True)
class PlanView:
    """One plan, sampled. Arrays have N rows, one per sample time."""

    t_s: np.ndarray
    """Sample times, seconds from the plan start, (N,)."""
    flat_position: np.ndarray
    """[S1, S2, S3] (m, m, rad), world frame, (N, 3)."""
    flat_velocity: np.ndarray
    """[Ṡ1, Ṡ2, Ṡ3] (m/s, m/s, rad/s), world frame, (N, 3)."""
    base_xy_m: np.ndarray
    """Base (axle centre) position (x, y), world frame, metres, (N, 2)."""
    yaw_rad: np.ndarray
    """Yaw φ, unwrapped, radians, (N,)."""
    lean_rad: np.ndarray
    """Lean θp about y_b, radians, positive toward +x_b, (N,)."""
    v_world_m_s: np.ndarray
    """Base velocity (vx, vy), world frame, m/s, (N, 2)."""
    yaw_rate_rad_s: np.ndarray
    """φ̇, rad/s, (N,)."""
    lean_rate_rad_s: np.ndarray
    """θ̇p, rad/s, (N,)."""
    wheel_rate_rad_s: np.ndarray
    """ψ̇_i from the rolling constraint, rad/s, (N, 4), wheel order."""
    wheel_angle_rad: np.ndarray
    """ψ_i integrated from 0 at t = 0, radians, (N, 4), wheel order."""
    torque_Nm: np.ndarray | None
    """Wheel torques, N·m, (N, 4), wheel order; None if the plan carries none."""
    has_state: bool
    """False if the response had no ``samples.state`` (the base is then drawn at S, upright)."""
    duration_s: float
    """Plan duration, seconds."""
    waypoint_times_s: np.ndarray
    """Time at which each waypoint is passed, seconds."""
    response: dict
    """The plan in the JSON contract's response form."""
    request: dict
    """The request that produced it, in the contract's form."""

    @classmethod
    def from_response(cls, response: dict, request: dict, geometry: RobotGeometry) -> PlanView:
        samples = response["samples"]
        t = np.asarray(samples["t"], dtype=float)
        flat = samples["flat"]
        pos = np.asarray(flat["position"], dtype=float).reshape(-1, 3)
        vel = np.asarray(flat["velocity"], dtype=float).reshape(-1, 3)
        state = samples.get("state") or {}
        has_state = all(len(state.get(k, ())) == len(t) for k in ("x", "y", "yaw", "lean"))
        if has_state:

            def col(name: str, fallback: np.ndarray) -> np.ndarray:
                v = state.get(name)
                return (
                    np.asarray(v, dtype=float) if v is not None and len(v) == len(t) else fallback
                )

            xy = np.column_stack([col("x", pos[:, 0]), col("y", pos[:, 1])])
            yaw = col("yaw", pos[:, 2])
            lean = col("lean", np.zeros_like(t))
            v = np.column_stack([col("vx", vel[:, 0]), col("vy", vel[:, 1])])
            yaw_rate = col("yaw_rate", vel[:, 2])
            lean_rate = col("lean_rate", np.gradient(lean, t) if len(t) > 1 else np.zeros_like(t))
        else:
            xy, yaw, lean = pos[:, :2].copy(), pos[:, 2].copy(), np.zeros_like(t)
            v, yaw_rate, lean_rate = vel[:, :2].copy(), vel[:, 2].copy(), np.zeros_like(t)
        rates = geometry.wheel_rates_rad_s(yaw, v, yaw_rate, lean_rate)
        angles = np.zeros_like(rates)
        if len(t) > 1:
            dt = np.diff(t)[:, None]
            angles[1:] = np.cumsum(0.5 * (rates[1:] + rates[:-1]) * dt, axis=0)
        torque = samples.get("torque")
        torque_arr = (
            np.asarray(torque, dtype=float).reshape(-1, 4)
            if torque is not None and len(torque) == len(t)
            else None
        )
        return cls(
            t_s=t,
            flat_position=pos,
            flat_velocity=vel,
            base_xy_m=xy,
            yaw_rad=yaw,
            lean_rad=lean,
            v_world_m_s=v,
            yaw_rate_rad_s=yaw_rate,
            lean_rate_rad_s=lean_rate,
            wheel_rate_rad_s=rates,
            wheel_angle_rad=angles,
            torque_Nm=torque_arr,
            has_state=has_state,
            duration_s=float(response.get("duration", t[-1] if len(t) else 0.0)),
            waypoint_times_s=np.asarray(response.get("waypoint_times", []), dtype=float),
            response=response,
            request=request,
        )

    def pose_at(self, t: float) -> RobotPose:
        """The robot's pose at time ``t`` (clamped to [0, duration]), linearly interpolated
        between samples (exact at sample times)."""
        ts = self.t_s
        t = float(min(max(t, ts[0]), ts[-1]))
        k = int(np.searchsorted(ts, t, side="right")) - 1
        k = min(max(k, 0), len(ts) - 1)
        if k == len(ts) - 1 or ts[k + 1] <= ts[k]:
            a, k1 = 0.0, k
        else:
            a, k1 = (t - ts[k]) / (ts[k + 1] - ts[k]), k + 1

        def lerp(arr: np.ndarray) -> Any:
            return (1 - a) * arr[k] + a * arr[k1]

        xy = lerp(self.base_xy_m)
        return RobotPose(
            t_s=t,
            x_m=float(xy[0]),
            y_m=float(xy[1]),
            yaw_rad=float(lerp(self.yaw_rad)),
            lean_rad=float(lerp(self.lean_rad)),
            wheel_angle_rad=np.asarray(lerp(self.wheel_angle_rad), dtype=float),
        )

    # ---- geometry for the scene ----------------------------------------------------

    def speed_ratio(self, speed_limit_m_s: float) -> np.ndarray:
        """Per-sample speed relative to the limit, (N,): max(|Ṡ1|, |Ṡ2|) / speed, the
        quantity the planner limits and certifies (per flat axis, docs/conventions.md §4)."""
        return np.max(np.abs(self.flat_velocity[:, :2]), axis=1) / speed_limit_m_s

    def path_segments(
        self, speed_limit_m_s: float, z_m: float = 0.005
    ) -> tuple[np.ndarray, np.ndarray]:
        """The base path (x, y) as line segments (N-1, 2, 3) and their colours
        (N-1, 2, 3) uint8, coloured by :meth:`speed_ratio` (green at rest, yellow at half,
        red at the limit, magenta above 1 + 1e-6: a violation, e.g. in mode "none")."""
        p = np.column_stack([self.base_xy_m, np.full(len(self.t_s), z_m)])
        seg = np.stack([p[:-1], p[1:]], axis=1)
        cols = speed_colours(self.speed_ratio(speed_limit_m_s))
        return seg, np.stack([cols[:-1], cols[1:]], axis=1)

    def flat_segments(self, z_m: float = 0.002) -> np.ndarray:
        """The flat-output path (S1, S2) as line segments, (N-1, 2, 3)."""
        p = np.column_stack([self.flat_position[:, :2], np.full(len(self.t_s), z_m)])
        return np.stack([p[:-1], p[1:]], axis=1)

    def yaw_arrows(
        self, interval_s: float = 0.25, length_m: float = 0.18, z_m: float = 0.01
    ) -> np.ndarray:
        """Arrows along the heading x_b = (cos φ, sin φ) every ``interval_s``: three segments
        each (shaft and two head strokes), (3·K, 2, 3)."""
        n = max(2, math.floor(self.duration_s / interval_s) + 1)
        segs = []
        for t in np.linspace(self.t_s[0], self.t_s[-1], n):
            pose = self.pose_at(float(t))
            base = np.array([pose.x_m, pose.y_m, z_m])
            d = np.array([math.cos(pose.yaw_rad), math.sin(pose.yaw_rad), 0.0])
            side = np.array([-d[1], d[0], 0.0])
            tip = base + length_m * d
            segs.append([base, tip])
            segs.append([tip, tip - 0.35 * length_m * d + 0.2 * length_m * side])
            segs.append([tip, tip - 0.35 * length_m * d - 0.2 * length_m * side])
        return np.asarray(segs, dtype=float)


@dataclasses.dataclass(frozen=True)
class RobotPose:
    """The robot at one instant."""

    t_s: float
    """Plan time, seconds."""
    x_m: float
    """Base x, world frame, metres."""
    y_m: float
    """Base y, world frame, metres."""
    yaw_rad: float
    """Yaw, radians (unwrapped)."""
    lean_rad: float
    """Lean θp, radians, positive toward +x_b."""
    wheel_angle_rad: np.ndarray
    """ψ_i, radians, wheel order, (4,)."""

    def wxyz(self) -> np.ndarray:
        """The base orientation: a rotation by yaw about +z, as a quaternion (w, x, y, z)."""
        return np.array([math.cos(self.yaw_rad / 2), 0.0, 0.0, math.sin(self.yaw_rad / 2)])


def speed_colours(ratio: np.ndarray) -> np.ndarray:
    """Map speed ratios (N,) to RGB uint8 (N, 3): green at 0, yellow at 0.5, red at 1,
    magenta above 1 + 1e-6 (a limit violation)."""
    r = np.clip(ratio, 0.0, 1.0)
    red = np.where(r < 0.5, 2 * r, 1.0)
    green = np.where(r < 0.5, 1.0, 2 * (1 - r))
    rgb = np.column_stack([red, green, np.zeros_like(r)])
    over = ratio > 1 + 1e-6
    rgb[over] = (1.0, 0.0, 1.0)
    return (np.clip(rgb, 0, 1) * 255 * np.array([0.9, 0.75, 1.0])).astype(np.uint8)
