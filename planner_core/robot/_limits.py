"""Robot limits on the full flat map: lean, motor torque, wheel speed and base speed.

The flat outputs' limits (speed, yaw rate, acceleration) are certified in continuous time
by the SOS program. What the robot itself can do is a function of the flat outputs'
derivatives through the full flat map (docs/conventions.md §2), not a polynomial, so it is
checked on a dense grid instead:

- the grid is uniform with a step of at most ``CHECK_STEP_S`` (10 ms) over the whole plan,
  or of duration / (``CHECK_MAX_POINTS`` − 1) for a plan longer than 1000 s (whose motion
  is that slow: the full map of an 8-hour plan at 10 ms took 100 s, past any deadline);
- between two grid points a smooth f stays within its chord plus h²/8 · max|f̈| (the
  linear-interpolation error bound), so each interval's bound is
  ``max(|f_k|, |f_k+1|) + h²/8 · max(|f̈|)`` with f̈ from the grid's second differences
  at the interval's four nearest points;
- a limit holds when every interval's bound is at most ``(1 − CHECK_MARGIN)`` × the limit
  (the margin absorbs the full map's O(h²) discretisation, so a finer grid agrees).
"""

from __future__ import annotations

import bisect
import dataclasses
import enum
import time

import numpy as np

from .._errors import DeadlineError, FieldError
from ._samples import ModelSamples

CHECK_STEP_S = 0.01
"""Largest step of the robot-limit check grid, s (the default sample rate's, so the
response's samples can be the check's)."""

CHECK_MARGIN = 0.01
"""Relative tightening of every robot limit on the check grid."""

LEAN_MARGIN_RAD = 0.05
"""The default lean limit is the params file's fall limit minus this, rad."""


class RobotLimitKind(str, enum.Enum):
    """A robot limit checked on the full flat map."""

    LEAN = "lean"
    """|θp| ≤ limits.lean (rad)."""
    TORQUE = "torque"
    """|τ_i| ≤ motor i's torque limit (N m, params file / URDF effort)."""
    WHEEL_SPEED = "wheel_speed"
    """|ψ̇_i| ≤ wheel joint i's velocity limit (rad/s, URDF)."""
    BASE_SPEED = "base_speed"
    """‖(ẋ, ẏ)‖ of the base ≤ limits.base_speed (m/s)."""


GROWTH_EXPONENT = {
    RobotLimitKind.LEAN: 0.5,  # the lean follows the acceleration, ∝ 1/T²
    RobotLimitKind.TORQUE: 0.5,
    RobotLimitKind.WHEEL_SPEED: 1.0,  # speeds ∝ 1/T
    RobotLimitKind.BASE_SPEED: 1.0,
}
"""A segment whose bound/limit is ρ > 1 grows by ρ^exponent."""


@dataclasses.dataclass(frozen=True)
class RobotLimits:
    """The robot limits a plan must keep."""

    lean_rad: float
    """Largest |lean|, rad."""
    torque_Nm: np.ndarray
    """(4,) motor torque limits, wheel order, N m."""
    wheel_speed_rad_s: np.ndarray
    """(4,) wheel joint velocity limits, wheel order, rad/s."""
    base_speed_m_s: float | None = None
    """Largest planar speed of the base (axle centre), m/s; None: unlimited."""

    @classmethod
    def from_model(cls, model, *, lean_rad: float | None = None, base_speed_m_s: float | None = None) -> RobotLimits:
        """The model's limits; ``lean_rad`` None: ``LEAN_MARGIN_RAD`` below its fall limit."""
        lean = model.lean_limit_fell_rad - LEAN_MARGIN_RAD if lean_rad is None else float(lean_rad)
        return cls(float(lean), np.asarray(model.torque_limit_Nm, float),
                   np.asarray(model.wheel_speed_limit_rad_s, float), base_speed_m_s)


@dataclasses.dataclass(frozen=True)
class RobotLimitCheck:
    """What the check grid found, per waypoint segment."""

    step_s: float
    """The grid's largest step, s (finer inside pieces shorter than it: :func:`check_grid`)."""
    ratio: dict[RobotLimitKind, np.ndarray]
    """Per limit kind: (n_seg,) largest interval bound / (1 − CHECK_MARGIN) limit in the segment."""
    peak: dict[RobotLimitKind, float]
    """Per limit kind: the largest grid value (rad, N m, rad/s, m/s)."""
    peak_ratio: dict[RobotLimitKind, float]
    """Per limit kind: the largest bound / limit over the plan (1 − CHECK_MARGIN: at the check's edge)."""

    @property
    def ok(self) -> bool:
        return all(float(np.max(r, initial=0.0)) <= 1.0 for r in self.ratio.values())

    def offending(self) -> dict[RobotLimitKind, np.ndarray]:
        """Per kind broken somewhere: the (n_seg,) ratios."""
        return {k: r for k, r in self.ratio.items() if float(np.max(r, initial=0.0)) > 1.0}

    def growth(self, max_growth: float, min_growth: float, boost: np.ndarray | None = None) -> np.ndarray:
        """(n_seg,) duration factors: the offending segments grow by ρ^(exponent · boost),
        clipped to [min_growth, max_growth]; the others keep theirs. ``boost`` (n_seg,)
        sharpens a segment that offended last round too (its limit answered less than the
        exponent predicts, e.g. a lean held up by the yaw rate)."""
        n = len(next(iter(self.ratio.values())))
        b = np.ones(n) if boost is None else np.asarray(boost, float)
        g = np.ones(n)
        for kind, r in self.ratio.items():
            over = r > 1.0
            g[over] = np.maximum(g[over], np.clip(r[over] ** (GROWTH_EXPONENT[kind] * b[over]), min_growth, max_growth))
        return g

    def uniform_growth(self) -> float:
        """The growth of every duration that a uniform time scaling predicts keeps every
        limit: the largest ρ^exponent over the broken limits (1 when none is)."""
        return max((float(np.max(r, initial=0.0)) ** GROWTH_EXPONENT[k] for k, r in self.ratio.items()
                    if float(np.max(r, initial=0.0)) > 1.0), default=1.0)

    def worst_ratio(self) -> float:
        """The largest ratio of any limit anywhere."""
        return max((float(np.max(r, initial=0.0)) for r in self.ratio.values()), default=0.0)

    def offending_segments(self) -> np.ndarray:
        """(n_seg,) bool: the segments where some limit is broken."""
        return np.any(np.stack(list(self.ratio.values())) > 1.0, axis=0) if self.ratio else np.zeros(0, bool)

    def binding(self) -> list[tuple[str, float]]:
        """Per segment: (the robot limit with the largest ratio, its ratio)."""
        kinds = list(self.ratio)
        if not kinds:
            return []
        stack = np.stack([self.ratio[k] for k in kinds])
        best = np.argmax(stack, axis=0)
        return [(kinds[b].value, float(stack[b, j])) for j, b in enumerate(best)]


CHECK_MAX_POINTS = 100_001
"""Most points of the check grid (a 1000 s plan at ``CHECK_STEP_S``)."""


CHECK_FINE_POINTS = 8
"""Fewest check intervals in any piece: a piece shorter than this many grid steps is split
into as many of its own (the stops' fades and brakes of 10 µs–10 ms, which the uniform grid
stepped over: a 0.1 ms rise into wide request #836's end state passed while its snap needs
10⁴× the motors' torque; a 1 s piece of a 10⁴ s plan, whose grid step is 0.1 s)."""


CHECK_GRADING = 0.5
"""Near a short piece the check grid's spacing is its piece's eighth plus this times the
distance to it, up to the step (neighbouring intervals then differ by 1.5× or so, at most
3.5× on the tests' seeded random plans, where a uniform grid put a 10 µs interval beside
10 ms ones)."""


def check_grid(duration_s: float, breaks: np.ndarray | None = None) -> np.ndarray:
    """The check grid over [0, duration]: uniform, step ≤ CHECK_STEP_S (at most
    ``CHECK_MAX_POINTS`` points), both ends included; with ``breaks`` (piece breaks, s),
    each piece shorter than ``CHECK_FINE_POINTS`` steps also split into that many intervals,
    graded out to the uniform step on both sides (``CHECK_GRADING``: an interval's curvature
    then comes from intervals of its own size, not the piece's steep inside; a coarse
    interval beside a 6 ms fade bounded wide request #262's 0.89 torque as 1.19)."""
    n = min(max(int(np.ceil(duration_s / CHECK_STEP_S)), 2) + 1, CHECK_MAX_POINTS)
    t = np.linspace(0.0, duration_s, n)
    if breaks is None:
        return t
    b = np.asarray(breaks, float)
    step = t[1] - t[0]
    tiny = 1e-12 * max(duration_s, 1.0)  # closer than rounding: no piece
    short = np.flatnonzero((np.diff(b) < CHECK_FINE_POINTS * step) & (np.diff(b) > CHECK_FINE_POINTS * tiny))
    if short.size == 0:
        return t
    lo, hi = b[short], b[short + 1]
    delta = (hi - lo) / CHECK_FINE_POINTS
    reach = (step - delta) / CHECK_GRADING  # how far out the spacing reaches the step
    # zones: each piece and its graded sides, snapped out to uniform points, merged
    zs = np.clip(np.floor((lo - reach) / step) * step, 0.0, duration_s)
    ze = np.clip(np.ceil((hi + reach) / step) * step, 0.0, duration_s)
    zones: list[list] = []
    for k in np.argsort(zs, kind="stable"):
        piece = (float(lo[k]), float(hi[k]), float(delta[k]))
        if zones and zs[k] <= zones[-1][1]:
            zones[-1][1] = max(zones[-1][1], float(ze[k]))
            zones[-1][2].append(piece)
        else:
            zones.append([float(zs[k]), float(ze[k]), [piece]])
    keep = np.ones(n, bool)
    extra = []
    g = CHECK_GRADING
    for a, e, pieces in zones:
        keep[(t > a) & (t < e)] = False
        marks = sorted({m for p_lo, p_hi, _ in pieces for m in (p_lo, p_hi)})
        los = [p[0] for p in pieces]
        his = [p[1] for p in pieces]
        far = step * (1.0 + g) / g  # a piece farther than this asks for no less than the step

        def spacing(x: float, pieces=pieces, los=los, his=his, far=far) -> float:
            """The next interval from x: δ + G·distance, at its far end for a piece ahead,
            at x for one behind; δ inside (only the pieces within reach: sorted, disjoint)."""
            h = step
            for p_lo, p_hi, d in pieces[bisect.bisect_left(his, x - far):bisect.bisect_right(los, x + far)]:
                h = min(h, (d + g * (p_lo - x)) / (1.0 + g) if x < p_lo else d + g * (x - p_hi) if x > p_hi else d)
            return h

        x, pts = a, []
        while x < e:
            h = max(spacing(x), tiny)  # progress, whatever rounding does
            nxt = x + h
            m = bisect.bisect_right(marks, x + 0.5 * h)
            if m < len(marks) and marks[m] < nxt + 0.5 * h:
                nxt = marks[m]  # a piece's break, not a sliver beside it
            if e - nxt < 0.5 * spacing(min(nxt, e)):
                nxt = e
            pts.append(nxt)
            x = nxt
        extra.append(pts)
    t = np.unique(np.concatenate([t[keep], *[np.asarray(p) for p in extra]]))
    t = t[np.concatenate([[True], np.diff(t) > tiny])]
    t[-1] = duration_s
    return t


def _interval_bound(f: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(N − 1,) bound of |f| on each interval of the grid ``t``: chord ends plus h²/8 · max|f̈|
    (f̈ from the second divided differences at the interval's four nearest points)."""
    a = np.abs(f)
    ends = np.maximum(a[:-1], a[1:])
    if f.shape[0] < 3:
        return ends
    h = np.diff(t)
    d2 = 2.0 * np.abs(np.diff(np.diff(f) / h)) / (h[:-1] + h[1:])  # at points 1..N-2
    d2 = np.concatenate([d2[:1], d2, d2[-1:]])  # ends take their neighbour's
    k = np.maximum.reduce([d2[:-1], d2[1:], np.concatenate([d2[:1], d2[:-2]]), np.concatenate([d2[2:], d2[-1:]])])
    return ends + h * h / 8.0 * k


def evaluate_limits(samples: ModelSamples, t: np.ndarray, waypoint_times: np.ndarray, limits: RobotLimits) -> RobotLimitCheck:
    """Check ``samples`` (a ModelSamples on the uniform grid ``t``) against ``limits``."""
    h = float(np.max(np.diff(t)))
    n_seg = len(waypoint_times) - 1
    # each interval counts for every segment it touches (a waypoint may fall inside it)
    seg_lo = np.clip(np.searchsorted(waypoint_times, t[:-1], side="right") - 1, 0, n_seg - 1)
    seg_hi = np.clip(np.searchsorted(waypoint_times, t[1:], side="left") - 1, 0, n_seg - 1)
    scale = 1.0 - CHECK_MARGIN
    series: dict[RobotLimitKind, tuple[np.ndarray, np.ndarray]] = {
        RobotLimitKind.LEAN: (samples.lean_rad[:, None], np.array([limits.lean_rad])),
        RobotLimitKind.TORQUE: (samples.torque_Nm, limits.torque_Nm),
        RobotLimitKind.WHEEL_SPEED: (samples.wheel_rate_rad_s, limits.wheel_speed_rad_s),
    }
    if limits.base_speed_m_s is not None:
        series[RobotLimitKind.BASE_SPEED] = (
            np.hypot(samples.vx_m_s, samples.vy_m_s)[:, None], np.array([limits.base_speed_m_s]))
    ratio, peak, peak_ratio = {}, {}, {}
    for kind, (vals, lim) in series.items():
        lim = np.asarray(lim, float)
        if not np.all(np.isfinite(lim)) and not np.any(np.isfinite(lim)):
            continue
        bounds = np.stack([_interval_bound(vals[:, i], t) for i in range(vals.shape[1])], axis=1)
        r_int = np.max(bounds / lim[None, :], axis=1)  # (N − 1,), inf limits give 0
        per_seg = np.zeros(n_seg)
        np.maximum.at(per_seg, seg_lo, r_int)
        np.maximum.at(per_seg, seg_hi, r_int)
        ratio[kind] = per_seg / scale
        peak[kind] = float(np.max(np.abs(vals)))
        peak_ratio[kind] = float(np.max(r_int))
    return RobotLimitCheck(h, ratio, peak, peak_ratio)


CHECK_PILOT_POINTS = 4096
"""Grid points of the pilot evaluation that times the flat map, when the check has a deadline
and a longer grid (the machine's load sets the rate: a fixed constant misjudged it 2×)."""

CHECK_COST_MARGIN = 2.0
"""The check starts only if its predicted time × this fits before the deadline (a pilot runs
faster per point than a 10⁵-point grid, and the load varies)."""


def check_trajectory(trajectory, model, limits: RobotLimits, deadline: float | None = None,
                     checks_after: float = 0.0, or_before: float | None = None
                     ) -> tuple[RobotLimitCheck, ModelSamples]:
    """The full flat map of ``trajectory`` on the check grid, checked: (check, ModelSamples).

    ``deadline`` (``time.perf_counter()``): DeadlineError instead of a check that would end
    past it, predicted from a pilot evaluation's rate (the full map solves the lean along the
    whole grid at once, so it cannot stop midway), with room left for ``checks_after`` more
    checks of its size; or, with ``or_before``, one that would end by then (no room kept)."""
    t = check_grid(trajectory.duration, np.unique(np.concatenate([ax.breaks for ax in trajectory.axes])))
    if deadline is not None:
        t0 = time.perf_counter()
        if len(t) > CHECK_PILOT_POINTS:
            tp = t[:: max(len(t) // CHECK_PILOT_POINTS, 1)]
            model.evaluate(trajectory.derivatives(tp, 5), t_s=tp)
            now = time.perf_counter()
            predicted = (now - t0) / len(tp) * len(t) * CHECK_COST_MARGIN
        else:
            now, predicted = t0, 0.0
        fits = now + predicted * (1.0 + checks_after) <= deadline
        if not fits and not (or_before is not None and now + predicted <= or_before):
            raise DeadlineError(f"the robot-limit check of this {trajectory.duration:.4g} s plan "
                                f"({len(t)} grid points) would end past the deadline")
    ms = model.evaluate(trajectory.derivatives(t, 5), t_s=t)
    return evaluate_limits(ms, t, np.asarray(trajectory.waypoint_times), limits), ms


def boundary_violations(flat_start: np.ndarray, flat_end: np.ndarray, model, limits: RobotLimits
                        ) -> list[tuple[str, RobotLimitKind, float, float]]:
    """Limits the boundary states alone break (no duration can fix them): (side, kind,
    value, limit) from the first-order flat map at each end (derivatives (5, 3) each)."""
    out = []
    # both ends in one evaluation (the first-order map is pointwise)
    ms = model.evaluate(np.stack([np.asarray(flat_start, float), np.asarray(flat_end, float)], axis=1))
    for j, side in enumerate(("start", "end")):
        checks = [
            (RobotLimitKind.LEAN, abs(float(ms.lean_rad[j])), limits.lean_rad),
            (RobotLimitKind.TORQUE, *max(((abs(float(ms.torque_Nm[j, i])), float(limits.torque_Nm[i]))
                                          for i in range(4)), key=lambda p: p[0] / p[1])),
            (RobotLimitKind.WHEEL_SPEED, *max(((abs(float(ms.wheel_rate_rad_s[j, i])), float(limits.wheel_speed_rad_s[i]))
                                               for i in range(4)), key=lambda p: p[0] / p[1])),
        ]
        if limits.base_speed_m_s is not None:
            checks.append((RobotLimitKind.BASE_SPEED, float(np.hypot(ms.vx_m_s[j], ms.vy_m_s[j])), limits.base_speed_m_s))
        for kind, value, lim in checks:
            if value > lim * (1.0 - CHECK_MARGIN):
                out.append((side, kind, value, lim))
    return out


LIMIT_POINTER = {
    RobotLimitKind.LEAN: "/limits/lean",
    RobotLimitKind.TORQUE: "/limits/accel",  # no request field sets a motor's torque: the knob that lowers it
    RobotLimitKind.WHEEL_SPEED: "/limits/speed",
    RobotLimitKind.BASE_SPEED: "/limits/base_speed",
}
"""The request field each robot limit's error points at."""

_WHAT = {
    RobotLimitKind.LEAN: "lean limit",
    RobotLimitKind.TORQUE: "motor torque limit",
    RobotLimitKind.WHEEL_SPEED: "wheel speed limit (URDF joint velocity)",
    RobotLimitKind.BASE_SPEED: "base speed limit",
}


def broken_limit_errors(check: RobotLimitCheck, extra_pointer: str | None = None) -> list[FieldError]:
    """Field errors naming every robot limit ``check`` finds broken (and, with fixed
    durations, ``extra_pointer``)."""
    out = []
    for kind, r in check.offending().items():
        segs = [int(j) for j in np.nonzero(r > 1.0)[0]]
        out.append(FieldError(LIMIT_POINTER[kind], f"the {_WHAT[kind]} is broken (peak {check.peak[kind]:.4g}, "
                                                  f"{float(np.max(r)):.3f}× the checked limit) on segment(s) {segs}"))
    if extra_pointer:
        out.append(FieldError(extra_pointer, "these fixed durations break a robot limit"))
    return out


def boundary_errors(violations, start_state_given: bool) -> list[FieldError]:
    """Field errors for limits the boundary states break (``boundary_violations``): the
    boundary field and the limit, each by name."""
    out = []
    for side, kind, value, lim in violations:
        if side == "start" and start_state_given:
            field = {RobotLimitKind.LEAN: "/start/state/lean", RobotLimitKind.TORQUE: "/start/state/lean",
                     RobotLimitKind.WHEEL_SPEED: "/start/state/vx", RobotLimitKind.BASE_SPEED: "/start/state/vx"}[kind]
        else:
            field = f"/{side}/acceleration" if kind in (RobotLimitKind.LEAN, RobotLimitKind.TORQUE) else f"/{side}/velocity"
        msg = f"the {side} state alone needs {value:.4g} against the {_WHAT[kind]} {lim:.4g}"
        out.append(FieldError(field, msg))
        out.append(FieldError(LIMIT_POINTER[kind], msg))
    return out
