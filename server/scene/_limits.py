"""The robot's own limits and how the plan on screen stands against them: what the status
calls "certified", what the plots draw as limit lines, and the over-limit stretches marked
on the plots and on the 3D path. Pure: no viser here.

The limits are the request's (speed, yaw rate: certified by the planner) and the robot
model's (fall lean and motor torque from its parameter file; a wheel-speed limit where the
model states one).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

import planner_core as pc

from ._view import PlanView

RATIO_TOLERANCE = 1e-6
"""A sample may reach its limit to this relative tolerance (the certification's own)."""


@dataclasses.dataclass(frozen=True)
class RobotLimits:
    """The robot's limits, from its model."""

    fall_lean_rad: float
    """|lean| beyond this counts as fallen, radians."""
    torque_Nm: float
    """Per-wheel motor torque limit, N·m."""
    yaw_rate_cap_rad_s: float
    """The highest yaw-rate limit the planner accepts (a fraction of the flatness
    singularity), rad/s."""
    wheel_speed_rad_s: float | None
    """Per-wheel speed limit, rad/s (None if the model states none)."""

    @classmethod
    def from_model(cls, model: Any = None) -> RobotLimits:
        m = model if model is not None else pc.default_model()
        wheel = getattr(m, "wheel_speed_limit_rad_s", None)
        return cls(
            fall_lean_rad=float(m.lean_limit_fell_rad),
            torque_Nm=float(np.min(m.torque_limit_Nm)),
            yaw_rate_cap_rad_s=float(m.max_yaw_rate_rad_s),
            wheel_speed_rad_s=float(wheel) if isinstance(wheel, (int, float)) else None,
        )


@dataclasses.dataclass(frozen=True)
class LimitCheck:
    """One quantity of the plan against its limit."""

    name: str
    """"speed", "yaw rate", "lean", "torque" or "wheel speed"."""
    unit: str
    """The unit ``peak`` and ``limit`` are shown in (m/s, rad/s, deg, N·m)."""
    peak: float
    """The largest |value| over the plan, in ``unit``."""
    limit: float | None
    """The limit in ``unit`` (None: no limit known)."""
    peak_t_s: float
    """When the peak happens, seconds."""
    over_s: tuple[float, float] | None
    """First and last sample time over the limit, seconds (None: never over)."""
    over_mask: np.ndarray
    """Per sample: over the limit, (N,) bool."""

    @property
    def ok(self) -> bool:
        return self.over_s is None

    def describe(self) -> str:
        """E.g. "torque 13.06 N·m > 12 N·m (+8.8 %) at t 0.41–0.93 s"."""
        assert self.limit is not None and self.over_s is not None
        pct = 100.0 * (self.peak / self.limit - 1.0)
        a, b = self.over_s
        return (
            f"{self.name} {self.peak:.2f} {self.unit} > {self.limit:.2f} {self.unit} "
            f"(+{pct:.1f} %) at t {a:.2f}–{b:.2f} s"
        )


def _check(name: str, unit: str, mag: np.ndarray, limit: float | None, t: np.ndarray) -> LimitCheck:
    k = int(np.argmax(mag)) if len(mag) else 0
    over = (
        mag > limit * (1 + RATIO_TOLERANCE)
        if limit is not None
        else np.zeros(len(mag), dtype=bool)
    )
    idx = np.flatnonzero(over)
    return LimitCheck(
        name,
        unit,
        float(mag[k]) if len(mag) else 0.0,
        limit,
        float(t[k]) if len(t) else 0.0,
        (float(t[idx[0]]), float(t[idx[-1]])) if len(idx) else None,
        over,
    )


def speed_magnitude(view: PlanView) -> np.ndarray:
    """The speed the planner limits: max(|Ṡ1|, |Ṡ2|) per axis, or ‖(Ṡ1, Ṡ2)‖ with
    ``options.speed_limit = isotropic``, m/s, (N,)."""
    v = view.flat_velocity[:, :2]
    if (view.request.get("options") or {}).get("speed_limit") == "isotropic":
        return np.hypot(v[:, 0], v[:, 1])
    return np.max(np.abs(v), axis=1)


def check_limits(view: PlanView, robot: RobotLimits) -> tuple[LimitCheck, ...]:
    """Every limit the plan must hold, checked on its samples."""
    lim = view.request.get("limits") or {}
    t = view.t_s
    checks = [
        _check("speed", "m/s", speed_magnitude(view), _num(lim.get("speed")), t),
        _check("yaw rate", "rad/s", np.abs(view.flat_velocity[:, 2]), _num(lim.get("yaw_rate")), t),
        _check("lean", "deg", np.degrees(np.abs(view.lean_rad)), math.degrees(robot.fall_lean_rad), t),
    ]
    if view.torque_Nm is not None:
        checks.append(
            _check("torque", "N·m", np.max(np.abs(view.torque_Nm), axis=1), robot.torque_Nm, t)
        )
    checks.append(
        _check(
            "wheel speed",
            "rad/s",
            np.max(np.abs(view.wheel_rate_rad_s), axis=1),
            robot.wheel_speed_rad_s,
            t,
        )
    )
    return tuple(checks)


def _num(v: Any) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None


@dataclasses.dataclass(frozen=True)
class PlotSeries:
    """One plot's data: curves against a symmetric ±limit, all on the same time base."""

    title: str
    """Chart title, with the limit and, when broken, by how much."""
    unit: str
    """The y unit."""
    t_s: np.ndarray
    """Time axis, seconds, (K,)."""
    curves: tuple[tuple[str, str, np.ndarray], ...]
    """(label, colour, values (K,)) per curve."""
    limit: float | None
    """The ±limit in ``unit`` (None: none drawn)."""
    extreme: np.ndarray
    """Per sample, the signed value the limit is checked on (the curve farthest from
    zero; the norm for an isotropic speed limit), (K,)."""
    check: LimitCheck
    """The curves' check (over-limit stretch, peak)."""


_WHEEL_COLOURS = ("#1f77b4", "#2ca02c", "#9467bd", "#8c564b")
CURVES = {
    "speed": (("Ṡ1", "#1f77b4"), ("Ṡ2", "#2ca02c")),
    "yaw_rate": (("Ṡ3", "#9467bd"),),
    "lean": (("θp", "#ff7f0e"),),
    "torque": tuple((f"τ{i}", c) for i, c in enumerate(_WHEEL_COLOURS)),
    "wheel_speed": tuple((f"ψ̇{i}", c) for i, c in enumerate(_WHEEL_COLOURS)),
}
"""Each plot's curves: (label, colour)."""


def plot_series(
    view: PlanView, robot: RobotLimits, max_points: int = 400
) -> dict[str, PlotSeries]:
    """The five plots (speed, yaw_rate, lean, torque, wheel_speed), decimated to at most
    ``max_points`` samples (the last sample and every over-limit sample kept)."""
    checks = {c.name: c for c in check_limits(view, robot)}
    n = len(view.t_s)
    step = max(1, math.ceil(n / max_points))
    keep = np.zeros(n, dtype=bool)
    keep[::step] = True
    keep[-1] = True
    for c in checks.values():
        keep |= c.over_mask
    idx = np.flatnonzero(keep)
    t = view.t_s[idx]
    out: dict[str, PlotSeries] = {}

    def add(key: str, title: str, unit: str, curves: list, check: LimitCheck,
            extreme: np.ndarray | None = None) -> None:
        lim = check.limit
        head = f"{title} ({unit})" + (f" vs ±{lim:.3g}" if lim is not None else ", no limit known")
        if not check.ok:
            head += f" — OVER: {check.describe()}"
        if extreme is None:
            stack = np.vstack([y for _, _, y in curves])
            extreme = stack[np.argmax(np.abs(stack), axis=0), np.arange(stack.shape[1])]
        out[key] = PlotSeries(head, unit, t, tuple(curves), lim, extreme, check)

    v = view.flat_velocity[idx]
    iso = (view.request.get("options") or {}).get("speed_limit") == "isotropic"
    speed_curves = [(lab, c, v[:, i]) for i, (lab, c) in enumerate(CURVES["speed"])]
    add("speed", "Speed" + (" ‖(Ṡ1, Ṡ2)‖" if iso else " per axis"), "m/s", speed_curves,
        checks["speed"], np.hypot(v[:, 0], v[:, 1]) if iso else None)
    add("yaw_rate", "Yaw rate", "rad/s", [(*CURVES["yaw_rate"][0], v[:, 2])], checks["yaw rate"])
    add("lean", "Lean θp", "deg", [(*CURVES["lean"][0], np.degrees(view.lean_rad[idx]))], checks["lean"])
    tq = view.torque_Nm[idx] if view.torque_Nm is not None else np.zeros((len(t), 4))
    tq_check = checks.get("torque") or _check("torque", "N·m", np.zeros(n), robot.torque_Nm, view.t_s)
    add("torque", "Wheel torque", "N·m",
        [(lab, c, tq[:, i]) for i, (lab, c) in enumerate(CURVES["torque"])], tq_check)
    wr = view.wheel_rate_rad_s[idx]
    add("wheel_speed", "Wheel speed", "rad/s",
        [(lab, c, wr[:, i]) for i, (lab, c) in enumerate(CURVES["wheel_speed"])], checks["wheel speed"])
    return out


def placeholder_series(robot: RobotLimits, limits: dict) -> dict[str, PlotSeries]:
    """Flat zero charts with the right series, before the first plan."""
    t = np.array([0.0, 1.0])
    z = np.zeros(2)
    none = np.zeros(2, dtype=bool)

    def ps(key: str, title: str, unit: str, lim: float | None) -> PlotSeries:
        chk = LimitCheck(title, unit, 0.0, lim, 0.0, None, none)
        curves = tuple((lab, c, z) for lab, c in CURVES[key])
        return PlotSeries(f"{title} ({unit})", unit, t, curves, lim, z, chk)

    return {
        "speed": ps("speed", "Speed", "m/s", _num(limits.get("speed"))),
        "yaw_rate": ps("yaw_rate", "Yaw rate", "rad/s", _num(limits.get("yaw_rate"))),
        "lean": ps("lean", "Lean θp", "deg", math.degrees(robot.fall_lean_rad)),
        "torque": ps("torque", "Wheel torque", "N·m", robot.torque_Nm),
        "wheel_speed": ps("wheel_speed", "Wheel speed", "rad/s", robot.wheel_speed_rad_s),
    }
