"""Segment durations for the unconstrained mode (paper §III, eq. 13).

Eq. (13) minimises ``Σ crackle + K_t Σ T``. Under a uniform time scaling T → αT of a
rest-to-rest plan the crackle cost scales as α⁻⁹ and every velocity as α⁻¹, so the
optimal scale has a closed form in both cases the API offers:
- ``time_weight`` given: α¹⁰ = 9 J(T₀) / (K_t Σ T₀);
- ``time_weight`` omitted: the α at which the exact continuous-time peak velocity meets
  the limits (the classic "slow the min-crackle plan down until it is legal" baseline).
With non-rest boundary derivatives the scaling is not homogeneous; a bounded bisection
on α handles that case.
"""

from __future__ import annotations

import numpy as np

from ._piecewise import PiecewisePolynomial
from ._sos import AxisPieces, AxisProblem, equality_qp, extract_axis
from ._types import PlanRequest


def shape_durations(req: PlanRequest) -> np.ndarray:
    """Relative segment durations: per segment, the slowest axis's rest-to-rest trapezoid."""
    knots = req.positions()
    filled = knots.copy()
    idx = np.arange(len(knots))
    for a in range(3):
        col = filled[:, a]
        good = ~np.isnan(col)
        col[~good] = np.interp(idx[~good], idx[good], col[good])
    dp = np.abs(np.diff(filled, axis=0))
    vmax, amax = req.limits.velocity_vector(), req.limits.accel_vector()
    t = np.where(dp < vmax**2 / amax, 2.0 * np.sqrt(dp / amax), dp / vmax + vmax / amax)
    return np.maximum(t.max(axis=1), 1e-2)


def _axes_for(req: PlanRequest, T: np.ndarray):
    knots = req.positions()
    r = req.options.continuity_order
    sd, ed = req.start.derivatives(), req.end.derivatives()
    n = len(T)
    pcs = AxisPieces(np.asarray(T, float), (9,) * n, np.arange(n), np.zeros(n, dtype=int))
    vmax = req.limits.velocity_vector()
    cost, axes = 0.0, []
    for a in range(3):
        prob = AxisProblem(pcs, knots[:, a], sd[:r, a], ed[:r, a], vmax[a], order=r)
        t_ref = float(np.median(T))
        j, x, av = equality_qp(prob, t_ref)
        # equality_qp's cost is normalised by t_ref^9 / L²
        cost += j * av.L**2 / t_ref**9
        axes.append(PiecewisePolynomial(np.concatenate([[0.0], np.cumsum(T)]), extract_axis(x, av, pcs), pcs.degrees))
    return cost, axes


def _peak_ratio(req: PlanRequest, axes) -> float:
    vmax = req.limits.velocity_vector()
    return max(ax.max_abs(1)[0] / vmax[a] for a, ax in enumerate(axes))


def unconstrained_durations(req: PlanRequest) -> np.ndarray:
    """Eq. (13) durations along the shape of :func:`shape_durations`."""
    T0 = shape_durations(req)
    cost0, axes0 = _axes_for(req, T0)
    rest = req.start.is_rest and req.end.is_rest
    K = req.options.time_weight
    if rest:
        if K is not None:
            alpha = (9.0 * cost0 / (K * T0.sum())) ** 0.1 if cost0 > 0 else 1.0
        else:
            alpha = _peak_ratio(req, axes0)
        return T0 * max(alpha, 1e-3)
    # non-rest boundaries: bounded bisection / golden search on α
    if K is None:
        lo, hi = 1e-2, 1e2
        for _ in range(40):
            mid = np.sqrt(lo * hi)
            if _peak_ratio(req, _axes_for(req, T0 * mid)[1]) > 1.0:
                lo = mid
            else:
                hi = mid
        return T0 * hi
    f = lambda al: _axes_for(req, T0 * al)[0] + K * al * T0.sum()  # noqa: E731
    lo, hi = np.log(1e-2), np.log(1e2)
    g = (np.sqrt(5) - 1) / 2
    for _ in range(40):
        a, b = hi - g * (hi - lo), lo + g * (hi - lo)
        if f(np.exp(a)) < f(np.exp(b)):
            hi = b
        else:
            lo = a
    return T0 * np.exp(0.5 * (lo + hi))
