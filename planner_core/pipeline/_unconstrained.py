"""``velocity_constraint=none`` (paper §III): one nonic per segment, the closed-form
equality QP, eq. (13) durations; the limits are reported, not enforced."""

from __future__ import annotations

import time

import numpy as np

from .._certify import certify
from ..contract._result import PlanResult
from ..sos import AxisProblem, PieceConstraint, solve_axis
from ..trajectory import PiecewisePolynomial, Trajectory
from ..trajectory._pieces import breaks, single_nonic_pieces
from ..trajectory._unconstrained import closed_form_axes, unconstrained_durations
from ._context import PlanContext
from ._diagnostics import diagnostics


def plan_unconstrained(ctx: PlanContext) -> PlanResult:
    """The unconstrained minimum-crackle plan and its (uncertified) peaks."""
    req = ctx.request
    opts = req.options
    knots = req.positions()
    r = opts.continuity_order
    start_d, end_d = req.start.derivatives(), req.end.derivatives()
    vmax = req.limits.velocity_vector()
    t0 = time.perf_counter()
    T = np.array(opts.durations, float) if opts.durations is not None else unconstrained_durations(req)
    t_alloc = (time.perf_counter() - t0) * 1e3
    tb = time.perf_counter()
    if r == 4:
        axes = closed_form_axes(req, T)
    else:  # lower continuity orders leave end derivatives free per nonic: the general form
        axes = []
        for a in range(3):
            pcs = single_nonic_pieces(T)
            prob = AxisProblem(pcs, knots[:, a], start_d[:r, a], end_d[:r, a], vmax[a], order=r)
            sol = solve_axis(prob, PieceConstraint.NONE, "clarabel", None, ctx.settings)
            axes.append(PiecewisePolynomial(breaks(pcs), sol.coeffs, pcs.degrees))
    qp_ms = (time.perf_counter() - tb) * 1e3
    tc = time.perf_counter()
    cert = certify(axes, req.limits, opts.speed_limit)
    certified = cert.velocity_ok(ctx.settings.certify_tol)
    cert_ms = (time.perf_counter() - tc) * 1e3
    diag = diagnostics(
        ctx, cert, certified=certified, time_stretch=1.0, allocation_duration_s=float(T.sum()),
        pieces_per_axis=(len(T),) * 3, solver_status="kkt", allocation_iterations=0, sdp_iterations=(),
        timings_ms={"time_allocation": t_alloc, "sdp_build": 0.0, "sdp_solve": qp_ms,
                    "certification": cert_ms, "total": ctx.elapsed_ms()},
        warnings=() if certified else ("unconstrained mode: the velocity limits are not enforced and are exceeded",),
        certificate="exact_peaks",
    )
    return PlanResult(req, Trajectory(tuple(axes), np.concatenate([[0.0], np.cumsum(T)])), diag, None)
