"""The status text at the top of the panel: the plan on screen against every limit, a
replanning indicator, and the last error (kept until a plan replaces it). Pure: no viser."""

from __future__ import annotations

import dataclasses

from ._limits import LimitCheck
from ._view import PlanView


@dataclasses.dataclass(frozen=True)
class Verdict:
    """What the status headline says about the plan on screen."""

    certified: bool
    """True only if the planner certified it and every limit holds on its samples."""
    text: str
    """The headline, markdown."""
    broken: tuple[LimitCheck, ...]
    """The limits it breaks (empty when certified)."""


def verdict(view: PlanView, checks: tuple[LimitCheck, ...], mode: str) -> Verdict:
    d = view.response.get("diagnostics", {}) or {}
    broken = tuple(c for c in checks if not c.ok)
    if broken:
        parts = "; ".join(c.describe() for c in broken)
        return Verdict(False, f"⚠ **LIMIT EXCEEDED**: {parts}", broken)
    if mode == "none":
        return Verdict(False, "limits not enforced (mode none); none exceeded on the samples", ())
    if not d.get("certified"):
        return Verdict(False, "**NOT certified** by the planner", ())
    return Verdict(True, "limits **certified** (speed, yaw rate; lean and torque within the robot's)", ())


def status_markdown(
    *,
    n_waypoints: int,
    mode: str,
    view: PlanView | None,
    checks: tuple[LimitCheck, ...],
    error: str | None,
    planning: bool,
    extra: tuple[str, ...] = (),
    robot: str | None = None,
) -> str:
    """The status as markdown lines."""
    on = f" · robot `{robot}`" if robot else ""
    lines = [f"**CMD planner**{on} · {n_waypoints} waypoints · mode `{mode}`"]
    if planning:
        lines.append("⏳ **replanning…**")
    if view is not None:
        v = verdict(view, checks, mode)
        lines.append(f"Duration **{view.duration_s:.3f} s** · {v.text}")
        peaks = []
        for c in checks:
            if c.limit is not None:
                peaks.append(f"{c.name} {c.peak:.2f}/{c.limit:.2f} {c.unit}")
            else:
                peaks.append(f"{c.name} {c.peak:.1f} {c.unit} (no limit known)")
        lines.append("Peak/limit: " + ", ".join(peaks))
        d = view.response.get("diagnostics", {}) or {}
        tm = d.get("timings_ms") or {}
        total = sum(float(x) for x in tm.values() if isinstance(x, (int, float)))
        if tm:
            lines.append(f"Solve {total:.0f} ms")
        for w in d.get("warnings") or ():
            lines.append(f"Planner warning: {w}")
        if not view.has_state:
            lines.append("_(no robot state in the plan: drawn at the flat outputs, upright)_")
    elif not error:
        lines.append("planning the first plan…")
    if error:
        lines.append(f"❌ **Last edit rejected.** {error}. Showing the last good plan.")
    lines.extend(extra)
    return "  \n".join(lines)
