"""The one place :class:`~planner_core.Diagnostics` is built from the stages' results."""

from __future__ import annotations

from .._certify import Certification
from ..contract._result import Diagnostics
from ._context import PlanContext


def diagnostics(
    ctx: PlanContext,
    cert: Certification,
    *,
    certified: bool,
    time_stretch: float,
    allocation_duration_s: float,
    pieces_per_axis: tuple[int, int, int],
    solver_status: str,
    allocation_iterations: int,
    sdp_iterations: tuple[int, ...],
    timings_ms: dict[str, float],
    warnings: tuple[str, ...],
    certificate: str = "sos",
) -> Diagnostics:
    """Diagnostics of a plan from its certification and the figures of its stages."""
    limits = ctx.request.limits
    return Diagnostics(
        mode=ctx.request.options.velocity_constraint.value,
        certified=bool(certified),
        max_speed_ratio=float(cert.speed_ratio),
        max_yaw_rate_ratio=float(cert.yaw_rate_ratio),
        max_speed_norm=float(cert.speed_norm_m_s),
        peak_accel=cert.peak_accel,
        peak_accel_ratio=float(max(cert.peak_accel[0], cert.peak_accel[1]) / limits.accel),
        time_stretch=float(time_stretch),
        allocation_duration_s=float(allocation_duration_s),
        pieces_per_axis=tuple(pieces_per_axis),
        solver_status=solver_status,
        allocation_iterations=allocation_iterations,
        sdp_iterations=tuple(sdp_iterations),
        yaw_rate_margin=float(1.0 - cert.yaw_rate_ratio * limits.yaw_rate / ctx.singularity_yaw_rate_rad_s),
        timings_ms=timings_ms,
        warnings=tuple(warnings),
        certificate=certificate if certified else "none",
    )
