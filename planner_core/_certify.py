"""Certification: the exact continuous-time peaks of a plan (root finding, not sampling)."""

from __future__ import annotations

import dataclasses

import numpy as np

from .contract._types import Limits, SpeedLimit
from .trajectory._polynomial import PiecewisePolynomial, max_planar_norm, piece_abs_peaks


@dataclasses.dataclass(frozen=True)
class Certification:
    """Exact peaks of the three flat outputs against the request's limits."""

    speed_ratio: float
    """max over t of |Ṡ1|, |Ṡ2| (or ‖(Ṡ1, Ṡ2)‖ for an isotropic limit) / speed."""
    yaw_rate_ratio: float
    """max over t of |Ṡ3| / yaw_rate."""
    speed_norm_m_s: float
    """max over t of ‖(Ṡ1, Ṡ2)‖, m/s."""
    peak_accel: tuple[float, float, float]
    """max over t of |S̈| per axis: m/s², m/s², rad/s²."""
    accel_ratio: float
    """max over axes of peak_accel / its limit (accel, accel, yaw_accel)."""

    def velocity_ok(self, tol: float) -> bool:
        """Both velocity ratios within 1 + tol."""
        return self.speed_ratio <= 1 + tol and self.yaw_rate_ratio <= 1 + tol


def certify(axes: tuple[PiecewisePolynomial, ...] | list, limits: Limits, speed_limit: SpeedLimit) -> Certification:
    """The exact peaks of ``axes`` = [S1, S2, S3] (one batched root finding per derivative)."""
    vmax, amax = limits.velocity_vector(), limits.accel_vector()
    peaks = [float(np.max(v)) for v in piece_abs_peaks(axes, 1)]
    acc = tuple(float(np.max(v)) for v in piece_abs_peaks(axes, 2))
    speed_ratio = max(peaks[0], peaks[1]) / vmax[0]
    yaw_ratio = peaks[2] / vmax[2]
    norm = max_planar_norm(axes[0], axes[1])
    if speed_limit == SpeedLimit.ISOTROPIC:
        speed_ratio = norm / vmax[0]
    acc_ratio = max(acc[0] / amax[0], acc[1] / amax[1], acc[2] / amax[2])
    return Certification(float(speed_ratio), float(yaw_ratio), float(norm), acc, float(acc_ratio))
