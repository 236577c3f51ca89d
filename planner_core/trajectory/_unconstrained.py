"""The unconstrained mode (paper §III): one nonic per segment, solved in closed form, and
segment durations from eq. (13).

Closed form. With C⁴ continuity a nonic is fixed by its derivatives 0..4 at both ends, so
the unknowns are those derivatives at every waypoint (positions only where a yaw is free),
and the crackle cost is a banded quadratic in them (Richter, Bry & Roy's unconstrained
formulation): one small symmetric solve per axis, no KKT system, no iterative solver.

Eq. (13). Minimise ``Σ_axes J(T) + K_t Σ T``. The envelope theorem gives the exact gradient
of the optimal crackle J*(T) with respect to each duration (the free derivatives are at
their optimum), so L-BFGS-B converges in a few dozen cheap evaluations. Under a uniform
scaling T → αT a rest-to-rest plan's crackle scales as α⁻⁹ and its velocities as α⁻¹: the
optimal *shape* does not depend on K_t, only its scale does. ``time_weight`` omitted picks
the scale at which the exact peak velocity meets the limits.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import TYPE_CHECKING

import numpy as np

from ._hermite import crackle_gram, hermite_inverse
from ._polynomial import PiecewisePolynomial, _self_convolve, batch_abs_max

if TYPE_CHECKING:
    from ..contract._types import PlanRequest

ORDERS = 5
"""Derivative orders 0..4 per knot."""


@functools.cache
def _hermite9() -> tuple[np.ndarray, np.ndarray]:
    """(Hinv, Qh): nonic coefficients q = Hinv u from normalised end data u (orders 0..4 at τ=0,
    then τ=1), and Qh with uᵀQh u = ∫₀¹ (q⁽⁵⁾)² dτ."""
    Hinv = hermite_inverse(9)  # end data orders 0..4 at τ = 0, then τ = 1
    Qh = Hinv.T @ crackle_gram(9) @ Hinv
    Qh = 0.5 * (Qh + Qh.T)
    Qh.setflags(write=False)
    return Hinv, Qh


_ORDER_OF = np.tile(np.arange(ORDERS), 2)  # derivative order of each end datum


def _segment_hessians(T: np.ndarray) -> np.ndarray:
    """(n, 10, 10): crackle of segment j as a quadratic form in its physical end derivatives."""
    _, Qh = _hermite9()
    s = T[:, None] ** _ORDER_OF[None, :]  # u = s · d (normalised from physical)
    return (T[:, None, None] ** -9.0) * Qh[None] * s[:, :, None] * s[:, None, :]


def solve_axes(T: np.ndarray, knots: np.ndarray, start: np.ndarray, end: np.ndarray):
    """Closed-form minimum-crackle nonics through the knots.

    T: (n,) durations; knots: (n+1, A) positions (NaN = free); start, end: (4, A)
    derivatives 1..4. Returns (d, J): d (n+1, 5, A) the knot derivatives, J (A,) the crackle.
    """
    n = len(T)
    A = knots.shape[1]
    M = _segment_hessians(T)
    nv = (n + 1) * ORDERS
    H = np.zeros((nv, nv))
    for j in range(n):
        H[ORDERS * j : ORDERS * j + 10, ORDERS * j : ORDERS * j + 10] += M[j]
    d = np.zeros((n + 1, ORDERS, A))
    known = np.zeros((n + 1, ORDERS), dtype=bool)
    known[0, 1:] = known[n, 1:] = True
    d[0, 1:] = start
    d[n, 1:] = end
    J = np.zeros(A)
    # group axes by their pattern of free knots (S1, S2 always share one solve)
    patterns: dict[bytes, list[int]] = {}
    for a in range(A):
        patterns.setdefault(np.isnan(knots[:, a]).tobytes(), []).append(a)
    for key, axes in patterns.items():
        free_pos = np.frombuffer(key, dtype=bool)
        kn = known.copy()
        kn[:, 0] = ~free_pos
        dd = d[:, :, axes].copy()
        dd[~free_pos, 0, :] = knots[~free_pos][:, axes]
        flat_known = kn.ravel()
        x = dd.reshape(nv, len(axes))
        f = ~flat_known
        if f.any():
            Hff = H[np.ix_(f, f)]
            rhs = -H[np.ix_(f, flat_known)] @ x[flat_known]
            # Jacobi scaling: derivative orders and T⁻⁹ weights spread the diagonal widely
            dg = np.sqrt(np.maximum(np.diag(Hff), 1e-300))
            Hs = Hff / dg[:, None] / dg[None, :]
            try:
                x[f] = np.linalg.solve(Hs, rhs / dg[:, None]) / dg[:, None]
            except np.linalg.LinAlgError:
                x[f] = np.linalg.lstsq(Hs, rhs / dg[:, None], rcond=None)[0] / dg[:, None]
        d[:, :, axes] = x.reshape(n + 1, ORDERS, len(axes))
        J[axes] = np.einsum("va,vw,wa->a", x, H, x)
    return d, J


def coefficients(T: np.ndarray, d: np.ndarray, a: int) -> np.ndarray:
    """(n, 10) physical coefficients (powers of t − t0) of axis a's nonics."""
    Hinv, _ = _hermite9()
    u = np.concatenate([d[:-1, :, a], d[1:, :, a]], axis=1) * T[:, None] ** _ORDER_OF[None, :]
    q = u @ Hinv.T
    return q / T[:, None] ** np.arange(10)[None, :]


def crackle_and_gradient(T: np.ndarray, knots, start, end) -> tuple[float, np.ndarray]:
    """Σ_axes J*(T) and its exact gradient dJ*/dT (envelope theorem)."""
    d, J = solve_axes(T, knots, start, end)
    M = _segment_hessians(T)
    D = _ORDER_OF.astype(float)
    g = np.zeros(len(T))
    for j in range(len(T)):
        Mj = M[j]
        dM = (-9.0 * Mj + D[:, None] * Mj + Mj * D[None, :]) / T[j]
        h = np.concatenate([d[j], d[j + 1]], axis=0)  # (10, A)
        g[j] = float(np.einsum("va,vw,wa->", h, dM, h))
    return float(J.sum()), g


def shape_durations(req: PlanRequest) -> np.ndarray:
    """Initial durations: per segment, the slowest axis's rest-to-rest trapezoid."""
    dp = np.abs(np.diff(filled_knots(req), axis=0))
    vmax, amax = req.limits.velocity_vector(), req.limits.accel_vector()
    t = np.where(dp < vmax**2 / amax, 2.0 * np.sqrt(dp / amax), dp / vmax + vmax / amax)
    return np.maximum(t.max(axis=1), 1e-2)


def _boundaries(req: PlanRequest):
    return req.positions(), req.start.derivatives(), req.end.derivatives()


class _OutOfTimeError(Exception):
    """The deadline passed inside an optimisation (its best point so far is kept)."""


def _past(deadline: float | None) -> bool:
    return deadline is not None and time.perf_counter() > deadline


def eq13_durations(req: PlanRequest, K: float, T0: np.ndarray, deadline: float | None = None) -> np.ndarray:
    """argmin_T Σ J*(T) + K Σ T, by L-BFGS-B on log T with the exact gradient (``deadline``:
    ``time.perf_counter()`` at which the best point so far is returned)."""
    from scipy.optimize import minimize

    knots, sd, ed = _boundaries(req)

    # durations stay within [T0/20, 20·T0]: beyond that the plan is degenerate anyway
    lo, hi = np.log(T0 / 20.0), np.log(T0 * 20.0)
    best = [np.inf, np.log(T0)]

    def f(logT):
        if _past(deadline):
            raise _OutOfTimeError
        T = np.exp(np.clip(logT, lo, hi))
        J, g = crackle_and_gradient(T, knots, sd, ed)
        if J + K * T.sum() < best[0]:
            best[0], best[1] = J + K * T.sum(), np.array(logT, float)
        return J + K * T.sum(), T * (g + K)

    # unbounded (bounds made L-BFGS-B stop after one step here); the clip guards the range
    try:
        x = minimize(f, np.log(T0), jac=True, method="L-BFGS-B", options={"maxiter": 300}).x
    except _OutOfTimeError:
        x = best[1]
    return np.exp(np.clip(x, lo, hi))


def peak_ratio(req: PlanRequest, T: np.ndarray) -> float:
    """Exact max over t and axes of |Ṡ_a| / limit_a for the closed-form plan with durations T."""
    knots, sd, ed = _boundaries(req)
    d, _ = solve_axes(T, knots, sd, ed)
    vmax = req.limits.velocity_vector()
    worst = 0.0
    for a in range(3):
        c = coefficients(T, d, a)
        dc = c[:, 1:] * np.arange(1, 10)
        worst = max(worst, float(np.max(batch_abs_max(dc, T))) / vmax[a])
    return worst


def unconstrained_durations(req: PlanRequest, deadline: float | None = None) -> np.ndarray:
    """Eq. (13) durations; with ``time_weight`` omitted, scaled so the peak velocity meets the
    limits (``deadline``: ``time.perf_counter()`` past which the searches stop where they are)."""
    knots, sd, ed = _boundaries(req)
    T0 = shape_durations(req)
    J0, _ = crackle_and_gradient(T0, knots, sd, ed)
    K = req.options.time_weight
    k_shape = K if K is not None else max(9.0 * J0 / T0.sum(), 1e-12)
    T = eq13_durations(req, k_shape, T0, deadline)
    if K is not None:
        return T
    rest = req.start.is_rest and req.end.is_rest
    if rest:  # homogeneous: the optimal shape is K-independent; scale it onto the limits
        return T * peak_ratio(req, T)
    lo, hi = 1e-2, 1e2  # non-homogeneous: bisection on the scale of the eq. (13) shape
    if peak_ratio(req, T * hi) > 1.0:
        # A start/end velocity or acceleration makes the peak non-monotone in the scale (long
        # plans overshoot from the boundary state), so bracket the first feasible scale.
        grid = np.geomspace(lo, hi, 41)
        ratios = np.array([np.inf if _past(deadline) else peak_ratio(req, T * s) for s in grid])
        feasible = np.flatnonzero(ratios <= 1.0)
        if feasible.size == 0:  # the limits are unreachable: the least-violating scale
            return T * grid[int(np.argmin(ratios))]
        k = int(feasible[0])
        if k == 0:
            return T * grid[0]
        lo, hi = float(grid[k - 1]), float(grid[k])
    for _ in range(50):
        if _past(deadline):
            break
        mid = math.sqrt(lo * hi)
        if peak_ratio(req, T * mid) > 1.0:
            lo = mid
        else:
            hi = mid
        if hi / lo < 1 + 1e-9:
            break
    return T * hi


def closed_form_axes(req: PlanRequest, T: np.ndarray) -> list[PiecewisePolynomial]:
    """The three flat outputs of the unconstrained plan with segment durations T."""
    knots, sd, ed = _boundaries(req)
    d, _ = solve_axes(T, knots, sd, ed)
    breaks = np.concatenate([[0.0], np.cumsum(T)])
    return [PiecewisePolynomial(breaks, coefficients(T, d, a), (9,) * len(T)) for a in range(3)]


def filled_knots(req: PlanRequest) -> np.ndarray:
    """(n+1, 3) waypoint positions with each free yaw interpolated from its neighbours by index."""
    filled = req.positions().copy()
    idx = np.arange(len(filled))
    for a in range(3):
        col = filled[:, a]
        good = ~np.isnan(col)
        col[~good] = np.interp(idx[~good], idx[good], col[good])
    return filled


REVERSED = np.array([-1.0, 1.0, -1.0, 1.0])[:, None]
"""Multiplies derivative orders 1..4 (rows) to run a state backwards in time (odd orders flip)."""


@dataclasses.dataclass(frozen=True)
class StopEnds:
    """The pieces the plan that stops adds at a moving start and end (each 0: none)."""

    brake_s: float = 0.0
    """The brake to rest at a free point, from the start state (or the prelude's end), s."""
    launch_s: float = 0.0
    """The launch from rest at a free point into the end state (or the postlude's start), s."""
    prelude_s: float = 0.0
    """Before the brake: the start's acceleration taken to zero along a smoothstep, s."""
    postlude_s: float = 0.0
    """After the launch: the end's acceleration brought up from zero (a reversed prelude), s."""

    @property
    def before(self) -> int:
        """Pieces before the first rest-to-rest segment."""
        return int(self.prelude_s > 0) + int(self.brake_s > 0)

    @property
    def after(self) -> int:
        """Pieces after the last rest-to-rest segment."""
        return int(self.postlude_s > 0) + int(self.launch_s > 0)


@dataclasses.dataclass(frozen=True)
class StopPlan:
    """The plan that stops at every waypoint (the last rung's second strategy)."""

    axes: tuple[PiecewisePolynomial, PiecewisePolynomial, PiecewisePolynomial]
    """S1 (m), S2 (m), S3 (rad): one nonic per piece."""
    waypoint_times: np.ndarray
    """(n + 1,) time at which each waypoint is passed, s."""
    knot_derivatives: np.ndarray
    """(m + 1, 5, 3) derivative orders 0..4 of the flat outputs at every piece boundary (m, m,
    rad, per s^k): the start, the prelude's end, the brake's free point, the waypoints, the
    launch's free point, the postlude's start, the end."""
    ends: StopEnds
    """The brake, launch, prelude and postlude in the plan."""

    def segment_knots(self) -> np.ndarray:
        """(n + 1, 3) where the rest-to-rest segments begin and end (a brake's free point in
        place of the start, a launch's in place of the end)."""
        k = self.knot_derivatives[:, 0]
        return k[self.ends.before : len(k) - self.ends.after]


BRAKE_REACH = np.array([1 / 2, 3 / 28, 1 / 84, 1 / 1680])
"""Where the unit brake comes to rest: the minimum-crackle nonic over T = 1 from a unit
velocity, acceleration, jerk or snap alone ends this far on (the free end's optimality
condition; tests/test_last_rung.py solves it numerically). The brake is linear in its start
and scales with T, so it ends at p0 + Σ_k BRAKE_REACH[k]·T^(k+1)·start[k]."""


def brake_position(start: np.ndarray, p0: np.ndarray, T: float | np.ndarray) -> np.ndarray:
    """(3,) where the minimum-crackle nonic from ``p0`` with ``start`` (derivatives 1..4, (4, 3))
    comes to rest after T seconds, its end position free: the brake before the first stop.
    ``T`` (K,): (K, 3), one per duration (closed form, no solve: the stops search 97 of them)."""
    T = np.asarray(T, float)
    powers = T[..., None] ** np.arange(1, 5)  # (..., 4)
    return p0 + (powers * BRAKE_REACH) @ np.asarray(start, float)


_ACCEL_FADE = np.polynomial.Polynomial([1.0, 0.0, 0.0, 0.0, -35.0, 84.0, -70.0, 20.0])
"""1 − s(x), s the C³ smoothstep 35x⁴ − 84x⁵ + 70x⁶ − 20x⁷: the prelude's acceleration
profile, a fraction of the start's, whose first three derivatives vanish at both ends."""
_FADE_VELOCITY = float(_ACCEL_FADE.integ()(1.0))
"""∫₀¹ (1 − s): the velocity the fading acceleration adds, per a₀·τ (1/2)."""
_FADE_POSITION = float(_ACCEL_FADE.integ().integ()(1.0))
"""∫₀¹∫₀ˣ (1 − s): the position it adds, per a₀·τ²."""


def prelude_end(start: np.ndarray, p0: np.ndarray, tau: float) -> np.ndarray:
    """(5, 3) derivative orders 0..4 where the prelude from ``p0`` with ``start``
    (derivatives 1..4, (4, 3)) ends after ``tau`` seconds: the start's acceleration faded to
    zero along 1 − s (jerk and snap zero at the end), position and velocity as that profile
    gives them. A single brake's nonic carries the start's acceleration (and jerk) over its
    whole length and overshoots it; from this end the brake starts at zero acceleration."""
    v0, a0 = start[0], start[1]
    out = np.zeros((ORDERS, 3))
    out[0] = p0 + v0 * tau + a0 * tau * tau * _FADE_POSITION
    out[1] = v0 + a0 * tau * _FADE_VELOCITY
    return out


def stop_plan(req: PlanRequest, T: np.ndarray, ends: StopEnds | None = None) -> StopPlan:
    """The plan that stops at every waypoint: one nonic per segment with derivatives 1..4 zero
    at each interior waypoint, so a rest-to-rest segment is the nonic smoothstep, whose exact
    peaks are closed forms. The start and end states are kept: at the segment's own end, or,
    with ``ends.brake_s`` (``launch_s``) > 0, by a brake from the start state to rest at the free
    point :func:`brake_position` before the first segment (a launch from rest to the end state
    after the last, its start free), T then timing the segments from and to those points; a
    prelude (postlude) before the brake (after the launch) first fades the start's (end's)
    acceleration (:func:`prelude_end`)."""
    ends = StopEnds() if ends is None else ends
    _, sd, ed = _boundaries(req)
    knots = filled_knots(req)
    n = len(T)
    zero = np.zeros((ORDERS - 1, 3))
    head_p, head_d = [knots[0]], [sd]
    if ends.prelude_s > 0:
        pe = prelude_end(sd, knots[0], ends.prelude_s)
        head_p.append(pe[0])
        head_d.append(pe[1:])
    if ends.brake_s > 0:
        head_p.append(brake_position(head_d[-1], head_p[-1], ends.brake_s))
        head_d.append(zero)
    # the end side is the start side of the reversed motion: from the end state backwards
    tail_p, tail_d = [knots[-1]], [ed]
    state_r, at_r = ed * REVERSED, knots[-1]
    if ends.postlude_s > 0:
        pe = prelude_end(state_r, at_r, ends.postlude_s)
        tail_p.insert(0, pe[0])
        tail_d.insert(0, pe[1:] * REVERSED)
        state_r, at_r = pe[1:], pe[0]
    if ends.launch_s > 0:
        tail_p.insert(0, brake_position(state_r, at_r, ends.launch_s))
        tail_d.insert(0, zero)
    pts = [*head_p, *knots[1:-1], *tail_p]
    dur = np.concatenate([[x for x in (ends.prelude_s, ends.brake_s) if x > 0], T,
                          [x for x in (ends.launch_s, ends.postlude_s) if x > 0]])
    d = np.zeros((len(pts), ORDERS, 3))
    d[:, 0] = pts
    for i, di in enumerate(head_d):
        d[i, 1:] = di
    for i, di in enumerate(tail_d):
        d[len(pts) - len(tail_d) + i, 1:] = di
    breaks = np.concatenate([[0.0], np.cumsum(dur)])
    C = np.stack([coefficients(dur, d, a) for a in range(3)])  # (3, pieces, 10)
    # a prelude (postlude) lasts milliseconds: its nonic from positions stored absolutely
    # would lose ε·|p|/τ² of its acceleration (1e-4 relative at 1 m, 0.1 ms); from its own
    # increment, it meets the boundary state to rounding
    if ends.prelude_s > 0:
        inc = prelude_end(sd, np.zeros(3), ends.prelude_s)[0]
        C[:, 0] = _local_piece(ends.prelude_s, d[0:2], np.zeros(3), inc) + _constant(knots[0])
    if ends.postlude_s > 0:
        inc = prelude_end(ed * REVERSED, np.zeros(3), ends.postlude_s)[0]
        C[:, -1] = _local_piece(ends.postlude_s, d[-2:], inc, np.zeros(3)) + _constant(knots[-1])
    axes = tuple(PiecewisePolynomial(breaks, C[a], (9,) * len(dur)) for a in range(3))
    first = ends.before
    wt = np.concatenate([[0.0], breaks[first + 1 : first + n + 1]])
    wt[-1] = breaks[-1]
    return StopPlan(axes, wt, d, ends)


def _local_piece(tau: float, d2: np.ndarray, p_start: np.ndarray, p_end: np.ndarray) -> np.ndarray:
    """(3, 10) one nonic per axis over ``tau`` between the end data ``d2`` (2, 5, 3) with their
    positions replaced by the local ``p_start``, ``p_end`` (3,)."""
    loc = d2.copy()
    loc[0, 0], loc[1, 0] = p_start, p_end
    return np.stack([coefficients(np.array([tau]), loc, a)[0] for a in range(3)])


def _constant(p: np.ndarray) -> np.ndarray:
    """(3, 10) coefficients of the constant polynomials ``p`` (3,)."""
    out = np.zeros((3, 10))
    out[:, 0] = p
    return out


def stop_axes(req: PlanRequest, T: np.ndarray) -> list[PiecewisePolynomial]:
    """The three flat outputs of :func:`stop_plan` with no brake or launch."""
    return list(stop_plan(req, T).axes)


def _smoothstep_peaks() -> tuple[float, float]:
    """(max s', max |s''|) of the nonic smoothstep s(τ) on [0, 1] (s' = 630 τ⁴ (1 − τ)⁴)."""
    ds = np.polynomial.Polynomial([0, 0, 0, 0, 1]) * np.polynomial.Polynomial([1, -1]) ** 4 * 630.0
    d2, d3 = ds.deriv(), ds.deriv(2)
    crit = [r.real for r in d3.roots() if abs(r.imag) < 1e-12 and 0.0 <= r.real <= 1.0]
    return float(ds(0.5)), float(max(abs(d2(r)) for r in crit))


SMOOTHSTEP_VELOCITY_PEAK, SMOOTHSTEP_ACCEL_PEAK = _smoothstep_peaks()
"""A rest-to-rest nonic over distance Δ in time T peaks at c_v Δ / T (c_v = 315/128) in
velocity and at c_a Δ / T² in acceleration."""


def stop_durations(req: PlanRequest, accel: bool, knots: np.ndarray | None = None) -> np.ndarray:
    """(n,) the shortest durations at which every rest-to-rest segment of :func:`stop_plan`
    between ``knots`` (default: the waypoints, free yaws filled) keeps the velocity limits
    (``accel``: and the acceleration limits), per axis or, with ``speed_limit=isotropic``, as
    a planar norm (the segment is a straight line); at least 1 ms. Segments at a moving start
    or end are not covered by these closed forms."""
    from ..contract._types import SpeedLimit

    dp = np.abs(np.diff(filled_knots(req) if knots is None else knots, axis=0))  # (n, 3)
    vmax, amax = req.limits.velocity_vector(), req.limits.accel_vector()
    if req.options.speed_limit == SpeedLimit.ISOTROPIC:
        dp = np.column_stack([np.hypot(dp[:, 0], dp[:, 1]), np.zeros(len(dp)), dp[:, 2]])
    T = (SMOOTHSTEP_VELOCITY_PEAK * dp / vmax).max(axis=1)
    if accel:
        T = np.maximum(T, np.sqrt(SMOOTHSTEP_ACCEL_PEAK * dp / amax).max(axis=1))
    return np.maximum(T * (1.0 + 1e-9), 1e-3)


def nonic_pieces(T: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """(3, K, 10) coefficients (powers of t − t0) of K independent nonics, one per axis, with
    durations T (K,) and end data ``start``, ``end`` (K, 5, 3): derivative orders 0..4."""
    Hinv, _ = _hermite9()
    s = T[:, None] ** _ORDER_OF[None, :]
    u = np.concatenate([start, end], axis=1) * s[:, :, None]  # (K, 10, 3)
    q = np.einsum("kia,ji->akj", u, Hinv)
    return q / (T[None, :, None] ** np.arange(10)[None, None, :])


def nonic_peak_ratios(T: np.ndarray, C: np.ndarray, velocity: np.ndarray, accel: np.ndarray,
                      isotropic: bool) -> tuple[np.ndarray, np.ndarray]:
    """(K,) exact peak velocity / limit and (K,) peak acceleration / limit of the nonics
    ``C`` (3, K, 10) over [0, T_k], as :func:`planner_core._certify.certify` measures them
    (the planar norm with ``isotropic``; acceleration per axis), in one batch per derivative."""
    k = np.arange(1, 10)
    d1 = C[:, :, 1:] * k
    d2 = d1[:, :, 1:] * k[:-1]
    vel = np.stack([batch_abs_max(d1[a], T) for a in range(3)])  # (3, K)
    acc = np.stack([batch_abs_max(d2[a], T) for a in range(3)])
    if isotropic:
        planar = np.sqrt(batch_abs_max(_self_convolve(d1[0]) + _self_convolve(d1[1]), T))
        v_ratio = np.maximum(planar / velocity[0], vel[2] / velocity[2])
    else:
        v_ratio = np.max(vel / velocity[:, None], axis=0)
    return v_ratio, np.max(acc / accel[:, None], axis=0)
