"""Segment durations from the minimum-time trapezoidal NLP (paper §VI, eq. 15), in CasADi/IPOPT.

Per axis a and segment j the nonic–cubic–nonic pieces become constant-acceleration,
constant-velocity and constant-acceleration phases (durations t1, t2, t3; accelerations
a1, a3; cruise velocity vc). The three axes share the segment durations T_j (the waypoint
times); inside a segment their phase durations may differ. Minimise
``Σ T_j + K_a Σ (a/a_max)² t`` subject to |a| ≤ a_max, |v| ≤ v_max, t ≥ 0 and position and
velocity continuity.

Parametrisation: each accelerating phase carries its velocity change d = a·t instead of its
acceleration. Velocity continuity becomes linear (vc = v0 + d1, v1 = vc + d3), the
acceleration limit becomes the linear |d| ≤ a_max·t, the regulariser K_a d²/t is convex,
and only the position rows stay bilinear. On 48 seeded random sets (3–11 waypoints) IPOPT
needed 2.6× fewer iterations than with (t, a) variables (256 against 664 for the
11-waypoint sets) for the same durations to 1e-5.

The NLP is built once per segment count (and coupling) and cached: every request datum —
waypoints, free yaws, limits, boundary velocities, fixed durations — enters through
variable bounds and one parameter, so a new request reuses the compiled solver.
"""

from __future__ import annotations

import dataclasses
import functools
import threading
import time

import numpy as np

from .._errors import FieldError, InfeasibleError

# variable layout per axis and segment: t1, t2, t3, d1, d3, vc ; per axis and knot: p, v
_SEG_VARS = 6
_KNOT_VARS = 2
MIN_SEGMENT_S = 1e-2
"""Shortest segment duration the allocation may return, s."""
MAX_SEGMENT_S = 1e4
"""Longest segment duration the allocation may return, s."""


@dataclasses.dataclass(frozen=True)
class Allocation:
    """The time allocation's result."""

    segment_durations_s: np.ndarray
    """(n_seg,) waypoint-to-waypoint durations, s."""
    phase_durations_s: np.ndarray
    """(3 axes, n_seg, 3 phases) durations of the accelerate / cruise / accelerate phases, s."""
    phase_accel: np.ndarray
    """(3, n_seg, 2) accelerations of the two accelerating phases (units/s²)."""
    knot_velocity: np.ndarray
    """(3, n_seg + 1) trapezoid velocities at the waypoints."""
    iterations: int
    """IPOPT iterations."""
    solve_ms: float
    """Wall time in IPOPT, ms."""
    x: np.ndarray
    """The raw solution vector (warm start for the next plan)."""
    lam_x: np.ndarray
    lam_g: np.ndarray
    fallback: str = ""
    """Why IPOPT's answer was not used and the rest-to-rest trapezoids were ('': it was)."""


_IPOPT_OK = {"Solve_Succeeded", "Solved_To_Acceptable_Level"}
_IPOPT_INFEASIBLE = {"Infeasible_Problem_Detected", "Local_Infeasibility"}


def map_ipopt_status(status: str) -> str:
    """IPOPT return status → 'ok' | 'infeasible' | 'failed'."""
    if status in _IPOPT_OK:
        return "ok"
    if status in _IPOPT_INFEASIBLE:
        return "infeasible"
    return "failed"


_LOCK = threading.Lock()


ACCEL_REGULARISER_EPS_S = 1e-3
"""The K_a term is written K_a (Δv)² / (t + ε) / a_max², i.e. K_a a² t for phases much
longer than ε: finite as a phase vanishes."""


_DEADLINE_STOPS: dict = {}
"""Per (n_seg, coupled_xy): the IPOPT iteration callback that stops a solve at its deadline."""


def _deadline_stop(nx: int, ng: int, n_p: int):
    """An IPOPT iteration callback that asks IPOPT to stop once ``time.perf_counter()`` passes
    its ``deadline`` attribute (None: never); set under ``_LOCK`` before each solve."""
    import casadi as ca

    class DeadlineStop(ca.Callback):
        def __init__(self):
            ca.Callback.__init__(self)
            self.deadline = None
            self.construct("deadline_stop", {})

        def get_n_in(self):
            return ca.nlpsol_n_out()

        def get_n_out(self):
            return 1

        def get_name_in(self, i):
            return ca.nlpsol_out(i)

        def get_name_out(self, i):
            return "ret"

        def get_sparsity_in(self, i):
            size = {"f": 1, "x": nx, "lam_x": nx, "g": ng, "lam_g": ng, "lam_p": n_p}.get(ca.nlpsol_out(i))
            return ca.Sparsity(0, 0) if size is None else ca.Sparsity.dense(size)

        def eval(self, arg):
            return [1 if self.deadline is not None and time.perf_counter() > self.deadline else 0]

    return DeadlineStop()


@functools.lru_cache(maxsize=64)
def _solver(n_seg: int, coupled_xy: bool):
    """A compiled IPOPT solver for n_seg segments (coupled_xy: S1 and S2 share phase durations)."""
    import casadi as ca

    nx = 3 * (n_seg * _SEG_VARS + (n_seg + 1) * _KNOT_VARS) + n_seg
    x = ca.SX.sym("x", nx)
    ka = ca.SX.sym("ka", 4)  # K_a, and 1/a_max² for the three axes
    g = []
    obj = 0
    T = x[3 * (n_seg * _SEG_VARS + (n_seg + 1) * _KNOT_VARS) :]

    def seg(a, j):
        base = a * (n_seg * _SEG_VARS + (n_seg + 1) * _KNOT_VARS) + j * _SEG_VARS
        return [x[base + k] for k in range(_SEG_VARS)]

    def knot(a, j):
        base = a * (n_seg * _SEG_VARS + (n_seg + 1) * _KNOT_VARS) + n_seg * _SEG_VARS + j * _KNOT_VARS
        return x[base], x[base + 1]

    for j in range(n_seg):
        obj += T[j]
    ineq = []
    for a in range(3):
        for j in range(n_seg):
            t1, t2, t3, d1, d3, vc = seg(a, j)  # d1, d3: the accelerating phases' velocity changes
            p0, v0 = knot(a, j)
            p1, v1 = knot(a, j + 1)
            g.append(t1 + t2 + t3 - T[j])
            g.append(vc - v0 - d1)
            g.append(v1 - vc - d3)
            g.append(p1 - p0 - (v0 * t1 + 0.5 * d1 * t1 + vc * (t2 + t3) + 0.5 * d3 * t3))
            eps = ACCEL_REGULARISER_EPS_S
            obj += ka[0] * ka[1 + a] * (d1**2 / (t1 + eps) + d3**2 / (t3 + eps))
            amax = 1.0 / ca.sqrt(ka[1 + a])
            ineq.extend([d1 - amax * t1, -d1 - amax * t1, d3 - amax * t3, -d3 - amax * t3])
    n_eq = len(g)
    if coupled_xy:
        for j in range(n_seg):
            s0, s1 = seg(0, j), seg(1, j)
            g.extend([s0[0] - s1[0], s0[1] - s1[1], s0[2] - s1[2]])
        n_eq = len(g)
        # planar norms: cruise and waypoint speeds, and the two accelerations (≤ limit²)
        for j in range(n_seg):
            s0, s1 = seg(0, j), seg(1, j)
            g.append(s0[5] ** 2 + s1[5] ** 2)
            g.append(s0[3] ** 2 + s1[3] ** 2 - s0[0] ** 2 / ka[1])  # ‖Δv‖ ≤ a_max t, squared
            g.append(s0[4] ** 2 + s1[4] ** 2 - s0[2] ** 2 / ka[1])
        for j in range(n_seg + 1):
            g.append(knot(0, j)[1] ** 2 + knot(1, j)[1] ** 2)
    n_ineq = len(ineq)
    g.extend(ineq)
    nlp = {"x": x, "p": ka, "f": obj, "g": ca.vertcat(*g)}
    stop = _DEADLINE_STOPS[(n_seg, coupled_xy)] = _deadline_stop(nx, len(g), 4)
    opts = {
        "iteration_callback": stop,
        "ipopt.print_level": 0,
        "print_time": False,
        "ipopt.sb": "yes",
        "ipopt.tol": 1e-5,
        "ipopt.acceptable_tol": 1e-4,
        "ipopt.max_iter": 500,
        "ipopt.mu_strategy": "monotone",
        "ipopt.warm_start_bound_push": 1e-9,
        "ipopt.warm_start_mult_bound_push": 1e-9,
    }
    solver = ca.nlpsol("trapezoid", "ipopt", nlp, opts)
    solver_warm = ca.nlpsol(
        "trapezoid_warm", "ipopt", nlp, {**opts, "ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-3}
    )
    return solver, solver_warm, nx, n_eq, len(g) - n_eq - n_ineq, n_ineq


def _infeasible_fields(status: str, t_rest: np.ndarray) -> list[FieldError]:
    """Which request fields an infeasible allocation points at (free durations; fixed ones
    never make it infeasible, they go to the SDP as they are): the acceleration limits
    whose rest-to-rest trapezoid alone passes ``MAX_SEGMENT_S`` on some segment (a limit far
    too small for the distances); else the limits as a whole."""
    out = []
    for a, name in ((0, "accel"), (1, "accel"), (2, "yaw_accel")):
        worst = float(np.max(t_rest[a], initial=0.0))
        pointer = f"/limits/{name}"
        if worst > MAX_SEGMENT_S and pointer not in (e.pointer for e in out):
            out.append(FieldError(pointer, f"too small for these waypoints: a segment would take about {worst:.3g} s "
                                           f"(at most {MAX_SEGMENT_S:g} s)"))
    return out or [FieldError("/limits", f"IPOPT: {status}")]


def allocate(
    knots: np.ndarray,
    v_max: np.ndarray,
    a_max: np.ndarray,
    start_velocity: np.ndarray,
    end_velocity: np.ndarray,
    *,
    accel_weight: float = 1e-2,
    fixed_durations: np.ndarray | None = None,
    coupled_xy: bool = False,
    planar_speed_factor: float = 1.0,
    warm_start=None,
    max_iter_s: float | None = None,
    deadline: float | None = None,
) -> Allocation:
    """Solve eq. (15). ``knots``: (n_wp, 3) waypoint flat positions, NaN = free.

    ``deadline``: ``time.perf_counter()`` at which IPOPT is stopped (then the rest-to-rest
    trapezoids stand in, as for any IPOPT stall; None: no limit).

    ``warm_start``: anything with ``x``, ``lam_x``, ``lam_g`` of this NLP's sizes (an
    :class:`Allocation` or a :class:`~planner_core.WarmStart`); other sizes are ignored.
    """
    n_wp = knots.shape[0]
    n_seg = n_wp - 1
    solver, solver_warm, nx, ng, n_norm, n_ineq = _solver(n_seg, coupled_xy)
    inf = np.inf
    lbx = np.full(nx, -inf)
    ubx = np.full(nx, inf)
    x0 = np.zeros(nx)
    per_axis = n_seg * _SEG_VARS + (n_seg + 1) * _KNOT_VARS
    T_off = 3 * per_axis

    # a rough initial guess: rest-to-rest trapezoids per axis, the slowest axis sets T
    filled = knots.copy()
    for a in range(3):
        col = filled[:, a]
        if np.isnan(col).any():
            idx = np.arange(n_wp)
            good = ~np.isnan(col)
            col[~good] = np.interp(idx[~good], idx[good], col[good])
    dp = np.diff(filled, axis=0)
    t_rest = np.zeros((3, n_seg))
    for a in range(3):
        d = np.abs(dp[:, a])
        tri = 2.0 * np.sqrt(d / a_max[a])
        trap = d / v_max[a] + v_max[a] / a_max[a]
        t_rest[a] = np.where(d < v_max[a] ** 2 / a_max[a], tri, trap)
    if fixed_durations is None:
        # no segment is faster than its distance at the speed limit: past MAX_SEGMENT_S the
        # request has no plan (and IPOPT would only wander off in search of one)
        for a, name in ((0, "speed"), (1, "speed"), (2, "yaw_rate")):
            t_min = float(np.max(np.abs(dp[:, a]), initial=0.0)) / v_max[a]
            if t_min > MAX_SEGMENT_S:
                raise InfeasibleError(
                    "the time allocation found no trajectory within the limits",
                    [FieldError(f"/limits/{name}", f"too small for these waypoints: a segment would take at least "
                                                   f"{t_min:.3g} s (at most {MAX_SEGMENT_S:g} s)")],
                )
    T0 = np.maximum(t_rest.max(axis=0), 0.1)
    if fixed_durations is not None:
        T0 = np.asarray(fixed_durations, float)

    for a in range(3):
        base = a * per_axis
        for j in range(n_seg):
            s = base + j * _SEG_VARS
            lbx[s : s + 3] = 0.0
            lbx[s + 5] = -v_max[a]
            ubx[s + 5] = v_max[a]
            # a feasible rest-to-rest trapezoid filling T0[j] (accel-limited, symmetric)
            d = dp[j, a]
            Tj = T0[j]
            disc = max(0.0, 1.0 - 4.0 * abs(d) / (a_max[a] * Tj**2))
            tau = max(0.5 * Tj * (1.0 - np.sqrt(disc)), 1e-6)
            acc = np.sign(d) * abs(d) / (tau * (Tj - tau)) if abs(d) > 0 else 0.0
            vc = acc * tau
            x0[s : s + 6] = [tau, Tj - 2 * tau, tau, acc * tau, -acc * tau, vc]
        for j in range(n_wp):
            k = base + n_seg * _SEG_VARS + j * _KNOT_VARS
            if not np.isnan(knots[j, a]):
                lbx[k] = ubx[k] = knots[j, a]
            x0[k] = filled[j, a]
            x0[k + 1] = 0.0
            lbx[k + 1] = -v_max[a]
            ubx[k + 1] = v_max[a]
        k0 = base + n_seg * _SEG_VARS
        kn = base + n_seg * _SEG_VARS + n_seg * _KNOT_VARS
        lbx[k0 + 1] = ubx[k0 + 1] = start_velocity[a]
        lbx[kn + 1] = ubx[kn + 1] = end_velocity[a]
        x0[k0 + 1] = start_velocity[a]
        x0[kn + 1] = end_velocity[a]
    if fixed_durations is not None:
        lbx[T_off:] = ubx[T_off:] = fixed_durations
    else:
        lbx[T_off:] = MIN_SEGMENT_S
        ubx[T_off:] = MAX_SEGMENT_S
    x0[T_off:] = T0
    p = np.concatenate([[accel_weight], 1.0 / np.asarray(a_max, float) ** 2])
    lbg = np.concatenate([np.zeros(ng), np.full(n_norm + n_ineq, -np.inf)])
    ubg = np.zeros(ng + n_norm + n_ineq)
    if n_norm:
        v_pl = v_max[0] * planar_speed_factor
        per_seg = np.tile([v_pl**2, 0.0, 0.0], n_seg)
        ubg[ng : ng + n_norm] = np.concatenate([per_seg, np.full(n_seg + 1, v_pl**2)])
        # the start/end speeds are fixed; keep the knot bounds feasible for them
        ubg[ng + 3 * n_seg] = max(ubg[ng + 3 * n_seg], float(np.sum(start_velocity[:2] ** 2)))
        ubg[ng + n_norm - 1] = max(ubg[ng + n_norm - 1], float(np.sum(end_velocity[:2] ** 2)))
    args = {"x0": x0, "lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg, "p": p}
    use = solver
    if (
        warm_start is not None
        and warm_start.x.shape == (nx,)
        and warm_start.lam_x.shape == (nx,)
        and warm_start.lam_g.shape == (len(lbg),)
    ):
        args["x0"] = np.clip(warm_start.x, lbx, ubx)
        args["lam_x0"] = warm_start.lam_x
        args["lam_g0"] = warm_start.lam_g
        use = solver_warm
    # Attempts: the warm start (if any), the trapezoid guess, then a slower cruise-only guess.
    # IPOPT can report local infeasibility from a poor start on this bilinear NLP; only
    # when every start fails is the request called infeasible.
    attempts = [(use, args)]
    if use is solver_warm:
        attempts.append((solver, {**args, "x0": x0}))
    alt = x0.copy()
    if fixed_durations is None:
        alt[T_off:] = 2.0 * T0
    for a in range(3):
        base = a * per_axis
        for j in range(n_seg):
            sgi = base + j * _SEG_VARS
            Tj = alt[T_off + j]
            alt[sgi : sgi + 6] = [0.0, Tj, 0.0, 0.0, 0.0, float(np.clip(dp[j, a] / Tj, -v_max[a], v_max[a]))]
    attempts.append((solver, {**{k: v for k, v in args.items() if k not in ("lam_x0", "lam_g0")}, "x0": alt}))
    t0 = time.perf_counter()
    iters = 0
    for use, a_args in attempts:
        with _LOCK:  # casadi function objects are not re-entrant across threads
            _DEADLINE_STOPS[(n_seg, coupled_xy)].deadline = deadline
            sol = use(**a_args)
            stats = use.stats()
        iters += int(stats.get("iter_count", 0))
        status = stats.get("return_status", "unknown")
        outcome = map_ipopt_status(status)
        if outcome == "ok":
            break
    ms = (time.perf_counter() - t0) * 1e3
    if outcome == "infeasible" and fixed_durations is None:
        raise InfeasibleError("the time allocation found no trajectory within the limits", _infeasible_fields(status, t_rest))
    if outcome != "ok":
        # Fixed durations the trapezoid cannot realise (it is accel-limited, the nonics are
        # not) still define the pieces: a plain nonic–cubic–nonic split, no monotone signs.
        # Whether a smooth plan exists is then the SDP's question. The same split over the
        # rest-to-rest trapezoids' durations stands in when IPOPT stalls (not infeasible).
        fallback = "" if fixed_durations is not None else f"IPOPT: {status}"
        if fixed_durations is not None:
            T = np.asarray(fixed_durations, float)
        else:
            T = t_rest.max(axis=0)
            if coupled_xy:  # the planar speed limit binds along the segment's direction
                d_pl = np.hypot(dp[:, 0], dp[:, 1])
                v_pl = v_max[0] * planar_speed_factor
                T = np.maximum(T, d_pl / v_pl + v_pl / a_max[0])
            T = np.clip(T, MIN_SEGMENT_S, MAX_SEGMENT_S)
        phases = np.tile(np.array([0.25, 0.5, 0.25])[None, None, :], (3, n_seg, 1)) * T[None, :, None]
        return Allocation(T, phases, np.zeros((3, n_seg, 2)), np.zeros((3, n_wp)), iters, ms,
                          np.asarray(sol["x"]).ravel(), np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_g"]).ravel(),
                          fallback=fallback)
    xs = np.asarray(sol["x"]).ravel()
    phases = np.zeros((3, n_seg, 3))
    acc = np.zeros((3, n_seg, 2))
    kv = np.zeros((3, n_wp))
    for a in range(3):
        base = a * per_axis
        for j in range(n_seg):
            s = base + j * _SEG_VARS
            phases[a, j] = np.maximum(xs[s : s + 3], 0.0)
            tt = phases[a, j, [0, 2]]
            acc[a, j] = np.where(tt > 1e-9, xs[s + 3 : s + 5] / np.maximum(tt, 1e-300), 0.0)
        for j in range(n_wp):
            kv[a, j] = xs[base + n_seg * _SEG_VARS + j * _KNOT_VARS + 1]
    T = xs[T_off:]
    return Allocation(
        segment_durations_s=T,
        phase_durations_s=phases,
        phase_accel=acc,
        knot_velocity=kv,
        iterations=iters,
        solve_ms=ms,
        x=xs,
        lam_x=np.asarray(sol["lam_x"]).ravel(),
        lam_g=np.asarray(sol["lam_g"]).ravel(),
    )
