"""The status text at the top of the panel, from the plan on screen and the last error.
Pure: no viser here."""

from __future__ import annotations

import math

from ._view import PlanView


def status_markdown(
    *,
    n_waypoints: int,
    mode: str,
    view: PlanView | None,
    error: str | None,
    planning: bool,
    plans_drawn: int,
) -> str:
    """The status as markdown lines."""
    lines = [f"**CMD planner** · {n_waypoints} waypoints · mode `{mode}`"]
    if view is not None:
        d = view.response.get("diagnostics", {}) or {}
        cert = d.get("certified")
        cert_txt = (
            "limits **certified**"
            if cert
            else ("limits not enforced (mode none)" if mode == "none" else "**NOT certified**")
        )
        if cert and d.get("robot_limits_ok") is False:  # the flat limits hold, the robot's do not
            cert_txt = "flat limits certified · **robot limits broken** (lean/torque/wheel speed)"
        lines.append(f"Duration **{view.duration_s:.3f} s** · {cert_txt}")
        ratios = []
        for key, label in (("max_speed_ratio", "speed"), ("max_yaw_rate_ratio", "yaw rate")):
            if isinstance(d.get(key), (int, float)):
                ratios.append(f"{label} {100 * d[key]:.1f}%")
        if ratios:
            lines.append("Peak / limit: " + ", ".join(ratios))
        extra = []
        if isinstance(d.get("max_lean"), (int, float)):
            extra.append(f"lean {math.degrees(d['max_lean']):.1f}°")
        if isinstance(d.get("max_torque"), (int, float)):
            extra.append(f"torque {d['max_torque']:.2f} N·m")
        if extra:
            lines.append("Max: " + ", ".join(extra))
        tm = d.get("timings_ms") or {}
        if tm:
            lines.append(
                "Solve (ms): "
                + ", ".join(
                    f"{k.replace('_', ' ')} {float(v):.1f}"
                    for k, v in tm.items()
                    if isinstance(v, (int, float))
                )
            )
        if not view.has_state:
            lines.append("_(no robot state in the plan: drawn at the flat outputs, upright)_")
    if error:
        lines.append(f"**Last edit rejected.** {error}. Showing the last good plan.")
    elif planning and plans_drawn == 0:
        lines.append("planning…")
    return "  \n".join(lines)
