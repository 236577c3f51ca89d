"""The planning pipeline: time allocation → pieces → SOS program per axis → certification."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping

import numpy as np

from ._allocation import Allocation, allocate
from ._conic import BACKENDS, ConicBuilder, ConicStatus
from ._errors import DeadlineError, FieldError, InfeasibleError, PlanError, RequestError, SolverError
from ._piecewise import PiecewisePolynomial, Trajectory, batch_abs_max, max_planar_norm
from ._result import CERTIFY_TOL, Diagnostics, PlanResult
from ._sos import AxisPieces, AxisProblem, PieceConstraint, build_axis, extract_axis
from ._types import AXES, AccelLimit, PlanRequest, SpeedLimit, VelocityConstraint

FALLBACK_SINGULARITY_RAD_S = 8.78
"""The paper prototype's flatness singularity, used only when no robot model is available."""

MIN_PIECE_FRACTION = 0.08
"""Pieces shorter than this fraction of their segment are merged into a neighbour: they add
nothing to the motion and ruin the SDP's conditioning (crackle cost ∝ T⁻⁹)."""

TIME_STRETCHES = (1.002, 1.01, 1.03, 1.1)
"""Successive stretches of the allocated durations. The trapezoid's minimum time leaves
the SDP without a strict interior where a segment cruises at the limit throughout; a few
per mille restore one. Each failure (solver status or certification) retries with the next."""

SIGN_THRESHOLD = 1e-3
"""|a| / a_max below which a trapezoid phase counts as unaccelerated (no monotone sign)."""


def robot_singularity_rad_s() -> tuple[float, float]:
    """(singularity yaw rate, safe yaw-rate limit) of the default robot, rad/s."""
    try:
        from ._model import default_model

        m = default_model()
        return float(m.constants.singularity_yaw_rate_rad_s), float(m.max_yaw_rate_rad_s)
    except ImportError:
        return FALLBACK_SINGULARITY_RAD_S, FALLBACK_SINGULARITY_RAD_S


def plan(request: PlanRequest | Mapping, *, warm_start: PlanResult | None = None) -> PlanResult:
    """Plan a trajectory. Raises a :class:`~planner_core.PlanError` subclass on failure."""
    t_start = time.perf_counter()
    req = request if isinstance(request, PlanRequest) else PlanRequest.from_dict(request)
    singular, yaw_cap = robot_singularity_rad_s()
    if req.limits.yaw_rate >= yaw_cap:
        raise RequestError(
            f"limits.yaw_rate {req.limits.yaw_rate:g} rad/s is at or above the robot's safe yaw-rate "
            f"limit {yaw_cap:.3g} rad/s (flatness singularity at {singular:.3g} rad/s)",
            [FieldError("/limits/yaw_rate", f"must be below {yaw_cap:.4g} rad/s")],
        )
    deadline = None if req.options.timeout_ms is None else t_start + req.options.timeout_ms / 1e3
    if req.options.velocity_constraint == VelocityConstraint.NONE:
        result = _plan_unconstrained(req, t_start, singular)
    else:
        result = _plan_constrained(req, warm_start, t_start, deadline, singular)
    return result


# ---------------------------------------------------------------------------------------


def _check_boundaries(req: PlanRequest) -> None:
    vmax = req.limits.velocity_vector()
    amax = req.limits.accel_vector()
    errs = []
    names = ("speed", "speed", "yaw_rate")
    for side, b in (("start", req.start), ("end", req.end)):
        v = np.asarray(b.velocity)
        for a in range(3):
            if abs(v[a]) > vmax[a] * (1 - 1e-9):
                errs.append(
                    FieldError(
                        f"/{side}/velocity/{a}",
                        f"|{v[a]:g}| is not below limits.{names[a]} = {vmax[a]:g}",
                    )
                )
        if req.options.speed_limit == SpeedLimit.ISOTROPIC and np.hypot(v[0], v[1]) > vmax[0] * (1 - 1e-9):
            errs.append(FieldError(f"/{side}/velocity", "planar speed is not below limits.speed"))
        if req.options.accel_limit == AccelLimit.GUARANTEED:
            acc = np.asarray(b.acceleration)
            for a in range(3):
                if abs(acc[a]) > amax[a] * (1 - 1e-9):
                    errs.append(
                        FieldError(f"/{side}/acceleration/{a}", f"|{acc[a]:g}| exceeds the guaranteed accel limit")
                    )
    if errs:
        raise InfeasibleError(
            "a boundary state violates the limits, so no trajectory from it can respect them", errs
        )


def _axis_pieces(alloc: Allocation, a: int, stretch: float, a_max: float) -> AxisPieces:
    durs, degs, segs, signs = [], [], [], []
    n_seg = len(alloc.segment_durations_s)
    for j in range(n_seg):
        T = alloc.segment_durations_s[j] * stretch
        ph = np.maximum(alloc.phase_durations_s[a, j], 0.0)
        ph = ph / ph.sum() * T if ph.sum() > 0 else np.array([0.5 * T, 0.0, 0.5 * T])
        acc = alloc.phase_accel[a, j]
        sgn = [int(np.sign(x)) if abs(x) > SIGN_THRESHOLD * a_max else 0 for x in acc]
        pieces = [[ph[0], 9, sgn[0]], [ph[1], 3, 0], [ph[2], 9, sgn[1]]]
        first_overall, last_overall = j == 0, j == n_seg - 1
        tiny = MIN_PIECE_FRACTION * T
        # the cruise piece goes first if short
        if pieces[1][0] < tiny:
            share = pieces[1][0] / 2
            pieces[0][0] += share
            pieces[2][0] += share
            pieces[1][0] = 0.0
        for k in (0, 2):
            if pieces[k][0] >= tiny or pieces[k][0] == 0.0:
                continue
            at_boundary = (k == 0 and first_overall) or (k == 2 and last_overall)
            if pieces[1][0] > 0 and not at_boundary:
                pieces[1][0] += pieces[k][0]  # the cruise absorbs it
                pieces[k][0] = 0.0
            else:
                other = 2 - k
                if pieces[1][0] > 0:  # a boundary nonic must stay: it absorbs the cruise
                    pieces[k][0] += pieces[1][0]
                    pieces[1][0] = 0.0
                    pieces[k][2] = 0
                elif pieces[other][0] > 0:
                    pieces[other][0] += pieces[k][0]
                    pieces[other][2] = 0
                    pieces[k][0] = 0.0
        kept = [p for p in pieces if p[0] > 0]
        if kept and kept[0][1] == 3 and first_overall or kept and kept[-1][1] == 3 and last_overall:
            kept = [[T, 9, 0]]
        for d, deg, s in kept:
            durs.append(d)
            degs.append(deg)
            segs.append(j)
            signs.append(s)
    return AxisPieces(np.array(durs), tuple(degs), np.array(segs), np.array(signs))


def _single_nonic_pieces(T: np.ndarray) -> AxisPieces:
    n = len(T)
    return AxisPieces(np.asarray(T, float), (9,) * n, np.arange(n), np.zeros(n, dtype=int))


def _constraint_kind(mode: VelocityConstraint) -> PieceConstraint:
    return {
        VelocityConstraint.MONOTONE: PieceConstraint.MONOTONE,
        VelocityConstraint.BOX: PieceConstraint.BOX,
        VelocityConstraint.SDSOS: PieceConstraint.SDSOS,
        VelocityConstraint.DSOS: PieceConstraint.DSOS,
        VelocityConstraint.NONE: PieceConstraint.NONE,
    }[mode]


def _breaks(pieces: AxisPieces) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(pieces.durations_s)])


def _is_stationary(prob: AxisProblem) -> bool:
    """The axis never moves: every given knot equals the first and both ends are at rest."""
    k = prob.knot_values[np.isfinite(prob.knot_values)]
    return bool(np.all(k == k[0]) and not np.any(prob.start) and not np.any(prob.end))


def _solve_axis(prob: AxisProblem, kind: PieceConstraint, backend: str, time_limit_s: float | None):
    if _is_stationary(prob):  # the constant is optimal (zero crackle) and trivially within limits
        coeffs = np.zeros((prob.pieces.n, 10))
        coeffs[:, 0] = prob.knot_values[0]
        return coeffs, "stationary", 0, 0.0, 0.0
    nonic = prob.pieces.durations_s[np.array(prob.pieces.degrees) >= 5]
    t_ref = float(np.median(nonic)) if len(nonic) else float(np.median(prob.pieces.durations_s))
    tb = time.perf_counter()
    b = ConicBuilder()
    unconstrained = kind == PieceConstraint.NONE and prob.a_max is None
    av = build_axis(b, prob, kind, t_ref)
    build_ms = (time.perf_counter() - tb) * 1e3
    if unconstrained:
        return extract_axis(None, av, prob.pieces), "closed_form", 0, build_ms, 0.0
    sol = BACKENDS[backend].solve(b, time_limit_s=time_limit_s)
    if sol.status == ConicStatus.INFEASIBLE:
        raise InfeasibleError(
            f"the velocity-constrained program is infeasible ({backend}: {sol.solver_status})",
            [FieldError("/limits", "no smooth trajectory meets these limits with these durations")],
        )
    if sol.status == ConicStatus.TIME_LIMIT:
        raise DeadlineError(f"the SDP hit its time budget ({backend}: {sol.solver_status})")
    if sol.status != ConicStatus.OPTIMAL:
        raise SolverError(
            f"the SDP solver did not reach an optimal solution ({backend}: {sol.solver_status})",
            solver=backend,
            solver_status=sol.solver_status,
        )
    return extract_axis(sol.x, av, prob.pieces), sol.solver_status, sol.iterations, build_ms, sol.solve_ms


def _certify(axes, req: PlanRequest):
    """Exact peaks: (speed ratio, yaw-rate ratio, planar speed norm, |S̈| per axis)."""
    vmax = req.limits.velocity_vector()
    peaks = [float(np.max(batch_abs_max(ax.derivative_coeffs(1), np.diff(ax.breaks)))) for ax in axes]
    speed_ratio = max(peaks[0], peaks[1]) / vmax[0]
    yaw_ratio = peaks[2] / vmax[2]
    norm = max_planar_norm(axes[0], axes[1])
    if req.options.speed_limit == SpeedLimit.ISOTROPIC:
        speed_ratio = norm / vmax[0]
    acc = tuple(float(np.max(batch_abs_max(ax.derivative_coeffs(2), np.diff(ax.breaks)))) for ax in axes)
    return speed_ratio, yaw_ratio, norm, acc


def _plan_constrained(req, warm_start, t_start, deadline, singular) -> PlanResult:
    _check_boundaries(req)
    opts = req.options
    knots = req.positions()
    vmax, amax = req.limits.velocity_vector(), req.limits.accel_vector()
    start_d, end_d = req.start.derivatives(), req.end.derivatives()
    r = opts.continuity_order
    t0 = time.perf_counter()
    alloc = allocate(
        knots,
        vmax,
        amax,
        start_d[0],
        end_d[0],
        accel_weight=opts.accel_weight,
        fixed_durations=None if opts.durations is None else np.array(opts.durations),
        coupled_xy=opts.speed_limit == SpeedLimit.ISOTROPIC,
        warm_start=None if warm_start is None else warm_start.allocation,
    )
    t_alloc = (time.perf_counter() - t0) * 1e3
    kind = _constraint_kind(opts.velocity_constraint)
    stretches = (1.0,) if opts.durations is not None else TIME_STRETCHES
    last_err: PlanError | None = None
    build_ms = solve_ms = cert_ms = 0.0
    iters: list[int] = []
    for stretch in stretches:
        if deadline is not None and time.perf_counter() > deadline:
            raise DeadlineError(f"no certified plan within options.timeout_ms = {opts.timeout_ms:g} ms")
        axes, statuses, pieces_n, fallbacks = [], [], [], []
        try:
            for a in range(3):
                pcs = _axis_pieces(alloc, a, stretch, amax[a])
                prob = AxisProblem(
                    pcs,
                    knots[:, a],
                    start_d[:r, a],
                    end_d[:r, a],
                    vmax[a],
                    order=r,
                    a_max=amax[a] if opts.accel_limit == AccelLimit.GUARANTEED else None,
                )
                limit_s = None if deadline is None else max(1e-3, deadline - time.perf_counter())
                try:
                    coeffs, status, it, bms, sms = _solve_axis(prob, kind, opts.solver, limit_s)
                except (SolverError, InfeasibleError):
                    if kind != PieceConstraint.MONOTONE:
                        raise
                    # The allocation's acceleration signs do not always admit a monotone
                    # certificate; the box certificate is a strict relaxation of it.
                    coeffs, status, it, bms, sms = _solve_axis(prob, PieceConstraint.BOX, opts.solver, limit_s)
                    fallbacks.append(AXES[a])
                build_ms += bms
                solve_ms += sms
                iters.append(it)
                statuses.append(status)
                pieces_n.append(pcs.n)
                axes.append(PiecewisePolynomial(_breaks(pcs), coeffs, pcs.degrees))
        except (SolverError, InfeasibleError) as exc:
            last_err = exc
            continue
        tc = time.perf_counter()
        speed_ratio, yaw_ratio, norm, acc = _certify(axes, req)
        acc_ok = True
        if opts.accel_limit == AccelLimit.GUARANTEED:
            acc_ok = max(acc[0] / amax[0], acc[1] / amax[1], acc[2] / amax[2]) <= 1 + CERTIFY_TOL
        cert_ms += (time.perf_counter() - tc) * 1e3
        certified = speed_ratio <= 1 + CERTIFY_TOL and yaw_ratio <= 1 + CERTIFY_TOL and acc_ok
        if not certified:
            last_err = SolverError(
                f"the solution failed certification (speed ratio {speed_ratio:.9f}, "
                f"yaw-rate ratio {yaw_ratio:.9f})",
                solver=opts.solver,
                solver_status="certification_failed",
            )
            continue
        seg_T = alloc.segment_durations_s * stretch
        wt = np.concatenate([[0.0], np.cumsum(seg_T)])
        traj = Trajectory(tuple(axes), wt)
        total = (time.perf_counter() - t_start) * 1e3
        diag = Diagnostics(
            mode=opts.velocity_constraint.value,
            certified=True,
            max_speed_ratio=float(speed_ratio),
            max_yaw_rate_ratio=float(yaw_ratio),
            max_speed_norm=float(norm),
            peak_accel=acc,
            peak_accel_ratio=float(max(acc[0], acc[1]) / amax[0]),
            time_stretch=float(stretch),
            allocation_duration_s=float(alloc.segment_durations_s.sum()),
            pieces_per_axis=tuple(pieces_n),
            solver_status=statuses[-1],
            allocation_iterations=alloc.iterations,
            sdp_iterations=tuple(iters),
            yaw_rate_margin=float(1.0 - yaw_ratio * vmax[2] / singular),
            timings_ms={
                "time_allocation": t_alloc,
                "sdp_build": build_ms,
                "sdp_solve": solve_ms,
                "certification": cert_ms,
                "total": total,
            },
            warnings=tuple(
                f"{ax}: the monotone certificate was infeasible for the allocation's acceleration signs; "
                "the box certificate was used" for ax in fallbacks
            ),
        )
        return PlanResult(req, traj, diag, alloc)
    assert last_err is not None
    raise last_err


def _plan_unconstrained(req: PlanRequest, t_start: float, singular: float) -> PlanResult:
    """Paper §III: one nonic per segment, closed-form equality QP, eq. (13) durations."""
    from ._unconstrained import unconstrained_durations

    opts = req.options
    knots = req.positions()
    r = opts.continuity_order
    start_d, end_d = req.start.derivatives(), req.end.derivatives()
    vmax = req.limits.velocity_vector()
    t0 = time.perf_counter()
    if opts.durations is not None:
        T = np.array(opts.durations, float)
    else:
        T = unconstrained_durations(req)
    t_alloc = (time.perf_counter() - t0) * 1e3
    tb = time.perf_counter()
    axes = []
    for a in range(3):
        pcs = _single_nonic_pieces(T)
        prob = AxisProblem(pcs, knots[:, a], start_d[:r, a], end_d[:r, a], vmax[a], order=r)
        coeffs, *_ = _solve_axis(prob, PieceConstraint.NONE, "clarabel", None)
        axes.append(PiecewisePolynomial(_breaks(pcs), coeffs, pcs.degrees))
    qp_ms = (time.perf_counter() - tb) * 1e3
    tc = time.perf_counter()
    speed_ratio, yaw_ratio, norm, acc = _certify(axes, req)
    certified = speed_ratio <= 1 + CERTIFY_TOL and yaw_ratio <= 1 + CERTIFY_TOL
    cert_ms = (time.perf_counter() - tc) * 1e3
    wt = np.concatenate([[0.0], np.cumsum(T)])
    diag = Diagnostics(
        mode="none",
        certified=bool(certified),
        max_speed_ratio=float(speed_ratio),
        max_yaw_rate_ratio=float(yaw_ratio),
        max_speed_norm=float(norm),
        peak_accel=acc,
        peak_accel_ratio=float(max(acc[0], acc[1]) / req.limits.accel),
        time_stretch=1.0,
        allocation_duration_s=float(T.sum()),
        pieces_per_axis=(len(T),) * 3,
        solver_status="kkt",
        allocation_iterations=0,
        sdp_iterations=(),
        yaw_rate_margin=float(1.0 - yaw_ratio * vmax[2] / singular),
        timings_ms={
            "time_allocation": t_alloc,
            "sdp_build": 0.0,
            "sdp_solve": qp_ms,
            "certification": cert_ms,
            "total": (time.perf_counter() - t_start) * 1e3,
        },
        warnings=() if certified else ("unconstrained mode: the velocity limits are not enforced and are exceeded",),
    )
    return PlanResult(req, Trajectory(tuple(axes), wt), diag, None)


__all__ = ["plan", "robot_singularity_rad_s", "dataclasses"]
