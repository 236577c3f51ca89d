"""From a time allocation to a certified plan: the pieces, one program per axis (or the
planar one), the cone fallback and the certification, retried at growing time stretches."""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from .._certify import certify
from .._errors import InfeasibleError, PlanError, SolverError
from ..allocation import Allocation
from ..contract._result import PlanResult
from ..contract._types import AXES, AccelLimit, SpeedLimit, VelocityConstraint, WarmStart
from ..sos import ALL_PIECES, AxisProblem, PieceConstraint, solve_axis, solve_planar
from ..trajectory import PiecewisePolynomial, Trajectory
from ..trajectory._pieces import axis_pieces, breaks
from ._context import PlanContext
from ._diagnostics import diagnostics

CONSTRAINT_OF_MODE = {
    VelocityConstraint.MONOTONE: PieceConstraint.MONOTONE,
    VelocityConstraint.BOX: PieceConstraint.BOX,
    VelocityConstraint.SDSOS: PieceConstraint.SDSOS,
    VelocityConstraint.DSOS: PieceConstraint.DSOS,
    VelocityConstraint.NONE: PieceConstraint.NONE,
}
"""The per-piece constraint each ``velocity_constraint`` mode imposes."""


@dataclasses.dataclass
class SolveTally:
    """Solver effort summed over every stretch tried, failed ones included."""

    build_ms: float = 0.0
    """Program building, ms."""
    solve_ms: float = 0.0
    """Inside the solver, ms."""
    iterations: list[int] = dataclasses.field(default_factory=list)
    """Interior-point iterations per solve."""


@dataclasses.dataclass(frozen=True)
class StretchSolution:
    """The three axes solved at one stretch, before certification."""

    axes: tuple[PiecewisePolynomial, PiecewisePolynomial, PiecewisePolynomial]
    """S1, S2, S3."""
    statuses: tuple[str, ...]
    """Solver status per solve."""
    certified_sides: tuple
    """Per axis, the final active set (or ``ALL_PIECES``)."""
    fallbacks: tuple[tuple[str, bool, str], ...]
    """(axis, infeasible?, solver status) of each axis that fell back to the box cone."""


def _axis_problems(ctx: PlanContext, alloc: Allocation, stretch: float) -> list[AxisProblem]:
    req = ctx.request
    opts = req.options
    knots = req.positions()
    vmax, amax = req.limits.velocity_vector(), req.limits.accel_vector()
    start_d, end_d = req.start.derivatives(), req.end.derivatives()
    r = opts.continuity_order
    guaranteed = opts.accel_limit == AccelLimit.GUARANTEED
    probs: list[AxisProblem] = []
    for a in range(3):
        pcs = axis_pieces(alloc, a, stretch, amax[a], ctx.settings)
        if opts.speed_limit == SpeedLimit.ISOTROPIC and a == 1:  # the coupled allocation gives S1 and S2 the same phases
            pcs = dataclasses.replace(probs[0].pieces, accel_sign=pcs.accel_sign) if pcs.n != probs[0].pieces.n else pcs
        probs.append(AxisProblem(pcs, knots[:, a], start_d[:r, a], end_d[:r, a], vmax[a], order=r,
                                 a_max=amax[a] if guaranteed else None))
    return probs


def _solve_stretch(ctx: PlanContext, probs: list[AxisProblem], ws: WarmStart | None, pointer: str,
                   tally: SolveTally, stalled: list[str] | None = None) -> StretchSolution:
    """Solve the three axes (S1 and S2 together for an isotropic limit); effort goes to
    ``tally``, the statuses of stalled solves whose last iterate was kept to ``stalled``."""
    opts = ctx.request.options
    kind = CONSTRAINT_OF_MODE[opts.velocity_constraint]
    isotropic = opts.speed_limit == SpeedLimit.ISOTROPIC
    axes: list = [None, None, None]
    sides: list = [frozenset(), frozenset(), frozenset()]
    statuses, fallbacks = [], []
    limit_s = ctx.time_left_s()
    if isotropic:
        planar_kind = PieceConstraint.BOX if kind == PieceConstraint.MONOTONE else kind
        sol = solve_planar(probs[0], probs[1], opts.isotropic_directions, planar_kind, opts.solver, limit_s,
                           ctx.settings, pointer if opts.durations is not None else "/limits/speed", stalled)
        for a in (0, 1):
            axes[a] = PiecewisePolynomial(breaks(probs[a].pieces), sol.coeffs[a], probs[a].pieces.degrees)
        tally.build_ms += sol.build_ms
        tally.solve_ms += sol.solve_ms
        tally.iterations.append(sol.iterations)
        statuses.append(sol.status)
    for a in [2] if isotropic else [0, 1, 2]:
        prob = probs[a]
        seed = None
        if ws is not None and ws.pieces_per_axis[a] == prob.pieces.n:
            seed = frozenset(ws.certified_sides[a])
        ctx.check_room("axis")
        limit_s = ctx.time_left_s()  # what the axes before this one left of the budget
        t_axis = time.perf_counter()
        try:
            res = solve_axis(prob, kind, opts.solver, limit_s, ctx.settings, seed, pointer, stalled)
        except (SolverError, InfeasibleError) as exc:
            if kind == PieceConstraint.BOX:
                raise
            # The allocation's acceleration signs do not always admit a monotone
            # certificate, and the diagonally dominant cones (sdsos, dsos) are inner
            # approximations of the PSD one that can miss a thin feasible set (a
            # guaranteed acceleration limit, mostly): the box certificate contains
            # them all, at the same durations.
            limit_s = ctx.time_left_s()  # what is left of the budget, not the stretch's
            res = solve_axis(prob, PieceConstraint.BOX, opts.solver, limit_s, ctx.settings, seed, pointer, stalled)
            fallbacks.append((AXES[a], isinstance(exc, InfeasibleError), getattr(exc, "solver_status", "")))
        ctx.last_cost_s["axis"] = time.perf_counter() - t_axis
        tally.build_ms += res.build_ms
        tally.solve_ms += res.solve_ms
        tally.iterations.append(res.iterations)
        statuses.append(res.status)
        sides[a] = res.certified_sides
        axes[a] = PiecewisePolynomial(breaks(prob.pieces), res.coeffs, prob.pieces.degrees)
    return StretchSolution(tuple(axes), tuple(statuses), tuple(sides), tuple(fallbacks))


def _fallback_warning(kind: PieceConstraint, axis: str, infeasible: bool, status: str) -> str:
    if not infeasible:
        why = f"the {kind.value} program did not solve to optimality ({status})"
    elif kind == PieceConstraint.MONOTONE:
        why = "the monotone certificate was infeasible for the allocation's acceleration signs"
    else:
        why = f"the {kind.value} cone admitted no certificate at these durations"
    return f"{axis}: {why}; the box certificate (PSD Gram matrices) was used"


def plan_from_allocation(ctx: PlanContext, alloc: Allocation, t_alloc_ms: float,
                         ws: WarmStart | None = None, ws_warnings: tuple[str, ...] | list[str] = ()) -> PlanResult:
    """The certified plan on ``alloc``'s durations, at the first stretch that certifies."""
    req = ctx.request
    opts = req.options
    settings = ctx.settings
    guaranteed = opts.accel_limit == AccelLimit.GUARANTEED
    kind = CONSTRAINT_OF_MODE[opts.velocity_constraint]
    if opts.durations is not None:
        stretches: tuple[float, ...] = (1.0,)
    elif guaranteed:  # an infeasible round grows the offending segments instead
        stretches = settings.time_stretches[: settings.guaranteed_stretches]
    else:
        stretches = settings.time_stretches + settings.rescue_stretches
    last_err: PlanError | None = None
    # with fixed durations, an infeasible program is the durations' fault
    pointer = "/options/durations" if opts.durations is not None else "/limits"
    tally = SolveTally()
    cert_ms = 0.0
    for stretch in stretches:
        ctx.check_room("stretch")
        stalled: list[str] = []
        t_stretch = time.perf_counter()
        try:
            sol = _solve_stretch(ctx, _axis_problems(ctx, alloc, stretch), ws, pointer, tally, stalled)
        except (SolverError, InfeasibleError) as exc:
            last_err = exc
            continue
        finally:
            ctx.last_cost_s["stretch"] = time.perf_counter() - t_stretch
        tc = time.perf_counter()
        cert = certify(sol.axes, req.limits, opts.speed_limit)
        cert_ms += (time.perf_counter() - tc) * 1e3
        acc_ok = cert.accel_ratio <= 1 + settings.certify_tol if guaranteed else True
        if not (cert.velocity_ok(settings.certify_tol) and acc_ok):
            last_err = SolverError(
                f"the solution failed certification (speed ratio {cert.speed_ratio:.9f}, "
                f"yaw-rate ratio {cert.yaw_rate_ratio:.9f}, acceleration ratio {cert.accel_ratio:.9f})",
                solver=opts.solver,
                solver_status="certification_failed",
            )
            continue
        warnings = [_fallback_warning(kind, *f) for f in sol.fallbacks]
        if opts.speed_limit == SpeedLimit.ISOTROPIC and kind == PieceConstraint.MONOTONE:
            warnings.append("isotropic speed limit: S1 and S2 are certified with the box family (direction certificates)")
        if stretch > settings.time_stretches[-1]:
            warnings.append(f"durations stretched ×{stretch:g} over the time allocation: no certified plan at "
                            f"×{settings.time_stretches[-1]:g} or less ({last_err})")
        if stalled:
            warnings.append(f"the conic solver stalled ({', '.join(sorted(set(stalled)))}); its last iterate "
                            "certified exactly, so the limits hold, but optimality is not proven")
        warnings.extend(ws_warnings)
        pieces_n = tuple(ax.n_pieces for ax in sol.axes)
        diag = diagnostics(
            ctx, cert, certified=True, time_stretch=stretch,
            allocation_duration_s=float(alloc.segment_durations_s.sum()),
            pieces_per_axis=pieces_n, solver_status=sol.statuses[-1] if sol.statuses else "stationary",
            allocation_iterations=alloc.iterations, sdp_iterations=tuple(tally.iterations),
            timings_ms={"time_allocation": t_alloc_ms, "sdp_build": tally.build_ms, "sdp_solve": tally.solve_ms,
                        "certification": cert_ms, "total": ctx.elapsed_ms()},
            warnings=tuple(warnings),
        )
        warm = WarmStart(
            n_segments=req.n_segments,
            speed_limit=opts.speed_limit.value,
            allocation_x=alloc.x,
            allocation_lam_x=alloc.lam_x,
            allocation_lam_g=alloc.lam_g,
            pieces_per_axis=pieces_n,
            certified_sides=tuple(() if sd is ALL_PIECES else tuple(sorted(sd)) for sd in sol.certified_sides),
        )
        traj = Trajectory(sol.axes, np.concatenate([[0.0], np.cumsum(alloc.segment_durations_s * stretch)]))
        return PlanResult(req, traj, diag, alloc, warm)
    assert last_err is not None
    raise last_err

