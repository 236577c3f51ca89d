"""Typed, frozen request objects, and their strict parsing from the JSON contract.

Frames and units (docs/conventions.md §1): SI throughout; the world frame is z up with yaw
counter-clockwise about +z and *unwrapped* (4π is two full turns). The flat outputs are
S1, S2 (metres, world frame: the base position shifted by λ·lean along the lean direction)
and S3 (yaw, radians).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .._errors import FieldError, RequestError

AXES = ("S1", "S2", "S3")
"""Names of the three flat outputs, in array order."""

MAX_WAYPOINTS = 64
"""Largest accepted waypoint count (the planner is tuned and benchmarked up to this)."""


class VelocityConstraint(str, enum.Enum):
    """How velocity limits are enforced (``options.velocity_constraint``)."""

    MONOTONE = "monotone"
    """The paper's method (§V): each nonic's acceleration is sign-definite (SOS), so its
    velocity is monotone and bounding the piece-end velocities bounds the whole piece."""
    BOX = "box"
    """Beyond the paper: ``v_max ∓ v(t) ≥ 0`` certified directly on every piece by SOS."""
    SDSOS = "sdsos"
    """Like ``box``, with scaled-diagonally-dominant Gram matrices (second-order cones
    instead of PSD cones): conservative, faster, still certified afterwards."""
    DSOS = "dsos"
    """Like ``box``, with diagonally-dominant Gram matrices (linear inequalities only)."""
    NONE = "none"
    """The unconstrained minimum-crackle QP (paper §III), one nonic per segment, in
    closed form; durations from eq. (13). Limits are reported, not enforced."""


class SpeedLimit(str, enum.Enum):
    """Which norm ``limits.speed`` bounds (``options.speed_limit``)."""

    PER_AXIS = "per_axis"
    """|Ṡ1| ≤ speed and |Ṡ2| ≤ speed separately (the paper)."""
    ISOTROPIC = "isotropic"
    """‖(Ṡ1, Ṡ2)‖ ≤ speed, certified through an inscribed polygon of K directions."""


class AccelLimit(str, enum.Enum):
    """What ``limits.accel`` means (``options.accel_limit``)."""

    ALLOCATION = "allocation"
    """Only a time-allocation knob (the paper): the smooth plan's true peak exceeds it, and
    the robot's limits (lean, torque, wheel and base speed) are reported, not held."""
    GUARANTEED = "guaranteed"
    """The default: |S̈| ≤ accel (and yaw_accel) certified in continuous time, and the
    robot's limits held on the full flat map; the durations are searched to meet both."""


@dataclasses.dataclass(frozen=True)
class Waypoint:
    """A pose the flat outputs pass through, at the start of its segment."""

    x: float
    """S1 at the waypoint, world frame, metres."""
    y: float
    """S2 at the waypoint, world frame, metres."""
    yaw: float | None = None
    """S3 (yaw) at the waypoint, radians, unwrapped; ``None`` leaves it free."""


@dataclasses.dataclass(frozen=True)
class Limits:
    """Kinematic limits of the flat outputs."""

    speed: float = 1.0
    """Speed limit of S1 and S2, m/s (per axis, or the norm with ``speed_limit=isotropic``)."""
    yaw_rate: float = 6.0
    """Limit on |Ṡ3|, rad/s. Must stay below the robot's flatness singularity."""
    accel: float = 1.1
    """Limit on |S̈1| and |S̈2|, m/s², certified (with ``accel_limit=allocation``, the default
    until 2026-12-16, only the time allocation's knob)."""
    yaw_accel: float = 5.4
    """Limit on |S̈3|, rad/s², certified like ``accel``."""
    lean: float | None = None
    """Limit on the robot's |lean|, rad (None: the robot's fall limit less 0.05 rad),
    held on the full flat map unless ``accel_limit=allocation``."""
    base_speed: float | None = None
    """Limit on the base's (axle centre's) planar speed, world frame, m/s (None: none),
    held on the full flat map unless ``accel_limit=allocation``."""

    def velocity_vector(self) -> np.ndarray:
        """Per-axis velocity limits [speed, speed, yaw_rate]."""
        return np.array([self.speed, self.speed, self.yaw_rate])

    def accel_vector(self) -> np.ndarray:
        """Per-axis acceleration limits [accel, accel, yaw_accel]."""
        return np.array([self.accel, self.accel, self.yaw_accel])


@dataclasses.dataclass(frozen=True)
class BoundaryState:
    """World-frame derivatives 1 to 4 of the flat outputs at the start or end of a plan."""

    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """[Ṡ1, Ṡ2, Ṡ3]: m/s, m/s, rad/s."""
    acceleration: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """[S̈1, S̈2, S̈3]: m/s², m/s², rad/s²."""
    jerk: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Third derivatives: m/s³, m/s³, rad/s³."""
    snap: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Fourth derivatives: m/s⁴, m/s⁴, rad/s⁴."""

    FIELDS = ("velocity", "acceleration", "jerk", "snap")

    def derivatives(self) -> np.ndarray:
        """A (4, 3) array: row k-1 is the k-th derivative of [S1, S2, S3]."""
        return np.array([self.velocity, self.acceleration, self.jerk, self.snap], dtype=float)

    @property
    def is_rest(self) -> bool:
        return not np.any(self.derivatives())


@dataclasses.dataclass(frozen=True)
class RobotState:
    """The robot's measured state, to replan from its current motion (``start.state``)."""

    x: float
    """Base position, world frame, m."""
    y: float
    """Base position, world frame, m."""
    yaw: float
    """Yaw φ, rad (unwrapped)."""
    lean: float
    """Lean θp about the wheel axis y_b, rad; positive tips the body toward +x_b."""
    vx: float = 0.0
    """Base velocity, world frame, m/s."""
    vy: float = 0.0
    """Base velocity, world frame, m/s."""
    yaw_rate: float = 0.0
    """φ̇, rad/s."""
    lean_rate: float = 0.0
    """θ̇p, rad/s."""

    FIELDS = ("x", "y", "yaw", "lean", "vx", "vy", "yaw_rate", "lean_rate")


@dataclasses.dataclass(frozen=True)
class PlanOptions:
    """How to plan."""

    velocity_constraint: VelocityConstraint = VelocityConstraint.BOX
    """Velocity-constraint method; see :class:`VelocityConstraint`. The default, ``box``,
    never costs more crackle than the paper's ``monotone`` (its feasible set contains
    monotone's), needs no a-priori acceleration signs, and is the faster of the two."""
    sample_rate: float = 100.0
    """Rate of ``samples`` in the response, Hz."""
    durations: tuple[float, ...] | None = None
    """Fixed duration per waypoint segment, s; skips the time allocation."""
    time_weight: float | None = None
    """K_t of eq. (13) for ``velocity_constraint=none``, per second of duration. ``None``
    picks the K_t whose plan just meets the velocity limits (uniform time scaling)."""
    accel_weight: float = 1e-2
    """K_a of eq. (15): the small acceleration regulariser of the time allocation."""
    continuity_order: int = 4
    """Derivatives 0..order are continuous at junctions and fixed at both ends (docs/conventions.md §3)."""
    speed_limit: SpeedLimit = SpeedLimit.PER_AXIS
    """Which norm ``limits.speed`` bounds."""
    isotropic_directions: int = 8
    """K: directions over a half-turn, each bounded both ways (a regular 2K-gon inscribed in
    the speed circle) for an isotropic speed limit."""
    accel_limit: AccelLimit = AccelLimit.GUARANTEED
    """Whether ``limits.accel`` is a certified bound and the robot's limits hold (the
    default), or only a time-allocation knob as in the paper."""
    solver: str = "clarabel"
    """SDP backend: ``clarabel`` (direct conic assembly, fast) or ``cvxpy`` (reference)."""
    timeout_ms: float | None = None
    """Time budget of the whole plan, ms (``None``: no budget)."""


WARM_START_VERSION = 1
MAX_WARM_START_VALUES = 20_000
"""Longest array a ``previous`` warm start may carry (the allocation for 64 waypoints has
about 1 600 unknowns)."""


@dataclasses.dataclass(frozen=True)
class WarmStart:
    """What one plan hands the next: JSON ``previous`` in a request, ``warm_start`` in a
    response (send the previous response, or just its ``warm_start``, back as ``previous``).

    A warm start is a hint, never a constraint: one from a plan with another segment count
    or speed-limit kind is ignored (with a warning), and a stale one costs iterations only.
    """

    n_segments: int
    """Waypoint segments of the plan it came from."""
    speed_limit: str
    """``options.speed_limit`` it was allocated with (``per_axis`` or ``isotropic``)."""
    allocation_x: np.ndarray
    """IPOPT's primal solution of the time allocation (layout of ``planner_core.allocation``)."""
    allocation_lam_x: np.ndarray
    """Bound multipliers."""
    allocation_lam_g: np.ndarray
    """Constraint multipliers."""
    pieces_per_axis: tuple[int, int, int]
    """Polynomial pieces per flat axis."""
    certified_sides: tuple[tuple[tuple[int, int], ...], ...]
    """Per flat axis, the (piece, side) pairs that carried a velocity certificate (side +1:
    v ≤ limit, −1: v ≥ −limit): the next plan's first active set."""

    # duck-typed as an Allocation warm start
    @property
    def x(self) -> np.ndarray:
        return self.allocation_x

    @property
    def lam_x(self) -> np.ndarray:
        return self.allocation_lam_x

    @property
    def lam_g(self) -> np.ndarray:
        return self.allocation_lam_g

    def to_json(self) -> dict:
        return {
            "version": WARM_START_VERSION,
            "n_segments": self.n_segments,
            "speed_limit": self.speed_limit,
            "allocation": {
                "x": self.allocation_x.tolist(),
                "lam_x": self.allocation_lam_x.tolist(),
                "lam_g": self.allocation_lam_g.tolist(),
            },
            "pieces_per_axis": list(self.pieces_per_axis),
            "certified_sides": [[list(p) for p in ax] for ax in self.certified_sides],
        }

    @classmethod
    def from_json(cls, data: Any, pointer: str = "/previous") -> WarmStart:
        """Parse a ``warm_start`` object (or a whole response that carries one)."""
        c = _Collector()
        out = _parse_warm_start(c, data, pointer)
        if c.errors or out is None:
            raise RequestError(_summary(c.errors), c.errors)
        return out


@dataclasses.dataclass(frozen=True)
class PlanRequest:
    """Everything :func:`planner_core.plan` needs. Build it directly or with :meth:`from_dict`."""

    waypoints: tuple[Waypoint, ...]
    """At least two; the first is the start pose and must give a yaw."""
    limits: Limits = Limits()
    """Kinematic limits."""
    start: BoundaryState = BoundaryState()
    """Flat-output derivatives at the start; default rest."""
    end: BoundaryState = BoundaryState()
    """Flat-output derivatives at the end; default rest."""
    options: PlanOptions = PlanOptions()
    """How to plan."""
    start_state: RobotState | None = None
    """The robot's measured state (``start.state``): replaces the first waypoint and the
    start derivatives through the inverse flat map (see :mod:`planner_core.robot._inverse`)."""
    previous: WarmStart | None = dataclasses.field(default=None, compare=False, repr=False)
    """A warm start from the last plan (JSON ``previous``): its time allocation seeds IPOPT
    and its certified sides seed the active set."""
    robot: str | None = None
    """The robot to plan for, by name (JSON ``robot``); None: the model :func:`plan` is given
    (the default robot). A name the model does not have is a request error at ``/robot``."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "waypoints", tuple(self.waypoints))
        _check_request(self)

    @property
    def n_segments(self) -> int:
        return len(self.waypoints) - 1

    def positions(self) -> np.ndarray:
        """(n_waypoints, 3) waypoint flat positions, NaN where the yaw is free."""
        return np.array(
            [[w.x, w.y, np.nan if w.yaw is None else w.yaw] for w in self.waypoints], dtype=float
        )

    @classmethod
    def from_dict(cls, data: Any) -> PlanRequest:
        """Parse the JSON contract (docs/conventions.md §9). Accepts a scenario file's ``request``.

        Raises :class:`RequestError` listing every bad field by JSON pointer.
        """
        return _parse_request(data)

    def to_dict(self) -> dict:
        """This request in the JSON contract's form."""

        def bs(b: BoundaryState) -> dict:
            return {f: list(getattr(b, f)) for f in BoundaryState.FIELDS}

        opts = dataclasses.asdict(self.options)
        for k, v in list(opts.items()):
            if isinstance(v, enum.Enum):
                opts[k] = v.value
            elif isinstance(v, tuple):
                opts[k] = list(v)
        return {
            "waypoints": [
                {"x": w.x, "y": w.y, **({"yaw": w.yaw} if w.yaw is not None else {})}
                for w in self.waypoints
            ],
            "limits": {k: v for k, v in dataclasses.asdict(self.limits).items() if v is not None},
            "start": bs(self.start),
            "end": bs(self.end),
            "options": {k: v for k, v in opts.items() if v is not None},
            **({"robot": self.robot} if self.robot is not None else {}),
        }


# ---------------------------------------------------------------------------------------
# Parsing and checking


class _Collector:
    def __init__(self) -> None:
        self.errors: list[FieldError] = []

    def add(self, pointer: str, message: str) -> None:
        self.errors.append(FieldError(pointer, message))

    def number(
        self,
        obj: Mapping,
        key: str,
        ptr: str,
        *,
        default: Any = dataclasses.MISSING,
        positive: bool = False,
        nullable: bool = False,
    ) -> Any:
        p = f"{ptr}/{key}"
        if key not in obj or (obj[key] is None and not nullable and default is not dataclasses.MISSING):
            if default is dataclasses.MISSING:
                self.add(p, "is required")
                return None
            return default
        v = obj[key]
        if v is None:
            if nullable:
                return None
            self.add(p, "must be a number, not null")
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.add(p, f"must be a number, got {type(v).__name__}")
            return None
        fv = float(v)
        if not math.isfinite(fv):
            self.add(p, "must be finite")
            return None
        if positive and fv <= 0:
            self.add(p, f"must be positive, got {fv:g}")
            return None
        return fv

    def vector3(self, obj: Mapping, key: str, ptr: str) -> tuple[float, float, float] | None:
        p = f"{ptr}/{key}"
        if key not in obj or obj[key] is None:
            return (0.0, 0.0, 0.0)
        v = obj[key]
        if not isinstance(v, (list, tuple)) or len(v) != 3:
            self.add(p, "must be an array of 3 numbers [S1, S2, S3]")
            return None
        out = []
        for i, x in enumerate(v):
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                self.add(f"{p}/{i}", f"must be a number, got {type(x).__name__}")
                return None
            if not math.isfinite(float(x)):
                self.add(f"{p}/{i}", "must be finite")
                return None
            out.append(float(x))
        return (out[0], out[1], out[2])

    def unknown(self, obj: Mapping, allowed: set[str], ptr: str) -> None:
        for k in obj:
            if k not in allowed:
                self.add(f"{ptr}/{k}", f"unknown field (expected one of {sorted(allowed)})")


def _enum(c: _Collector, obj: Mapping, key: str, ptr: str, enum_cls: type[enum.Enum], default):
    if key not in obj or obj[key] is None:
        return default
    v = obj[key]
    try:
        return enum_cls(v)
    except ValueError:
        c.add(f"{ptr}/{key}", f"must be one of {[e.value for e in enum_cls]}, got {v!r}")
        return default


def _parse_boundary(c: _Collector, data: Any, ptr: str) -> BoundaryState:
    if data is None:
        return BoundaryState()
    if not isinstance(data, Mapping):
        c.add(ptr, "must be an object or null")
        return BoundaryState()
    c.unknown(data, set(BoundaryState.FIELDS), ptr)
    vals = {f: c.vector3(data, f, ptr) for f in BoundaryState.FIELDS}
    if any(v is None for v in vals.values()):
        return BoundaryState()
    return BoundaryState(**vals)


def _parse_request(data: Any) -> PlanRequest:
    c = _Collector()
    if isinstance(data, Mapping) and "request" in data and "waypoints" not in data:
        data = data["request"]  # a scenario file
    if not isinstance(data, Mapping):
        raise RequestError("the request must be a JSON object", [FieldError("", "must be an object")])
    c.unknown(data, {"waypoints", "limits", "start", "end", "options", "previous", "timeout_ms", "robot"}, "")
    robot = data.get("robot")
    if robot is not None and not (isinstance(robot, str) and 0 < len(robot) <= 128):
        c.add("/robot", "must be a robot's name (a string of 1 to 128 characters)")
        robot = None

    # waypoints
    wps: list[Waypoint] = []
    raw = data.get("waypoints")
    if not isinstance(raw, list):
        c.add("/waypoints", "is required: an array of at least 2 waypoints")
    elif len(raw) < 2:
        c.add("/waypoints", f"needs at least 2 waypoints, got {len(raw)}")
    elif len(raw) > MAX_WAYPOINTS:
        c.add("/waypoints", f"accepts at most {MAX_WAYPOINTS} waypoints, got {len(raw)}")
    else:
        for i, w in enumerate(raw):
            p = f"/waypoints/{i}"
            if not isinstance(w, Mapping):
                c.add(p, "must be an object {x, y, yaw?}")
                continue
            c.unknown(w, {"x", "y", "yaw"}, p)
            x = c.number(w, "x", p)
            y = c.number(w, "y", p)
            yaw = c.number(w, "yaw", p, nullable=True, default=None)
            if i == 0 and yaw is None and "yaw" not in c_fields(c, p):
                c.add(f"{p}/yaw", "is required at the first waypoint (the start pose)")
            if x is not None and y is not None:
                wps.append(Waypoint(x, y, yaw))

    # limits
    limits = Limits()
    lraw = data.get("limits")
    if lraw is not None:
        if not isinstance(lraw, Mapping):
            c.add("/limits", "must be an object")
        else:
            optional = {"lean", "base_speed"}
            c.unknown(lraw, {f.name for f in dataclasses.fields(Limits)}, "/limits")
            d = Limits()
            vals = {
                f.name: c.number(lraw, f.name, "/limits", default=getattr(d, f.name), positive=True,
                                 nullable=f.name in optional)
                for f in dataclasses.fields(Limits)
            }
            if all(v is not None for k, v in vals.items() if k not in optional) and not any(
                    e.pointer.startswith("/limits") for e in c.errors):
                limits = Limits(**vals)

    start_state = None
    sraw = data.get("start")
    if isinstance(sraw, Mapping) and "state" in sraw:
        st = sraw.get("state")
        others = [k for k in sraw if k != "state"]
        if others:
            c.add(f"/start/{others[0]}", "cannot be combined with /start/state")
        if not isinstance(st, Mapping):
            c.add("/start/state", "must be an object {x, y, yaw, lean, vx, vy, yaw_rate, lean_rate}")
        else:
            c.unknown(st, set(RobotState.FIELDS), "/start/state")
            vals = {
                k: c.number(st, k, "/start/state", **({} if k in ("x", "y", "yaw", "lean") else {"default": 0.0}))
                for k in RobotState.FIELDS
            }
            if all(v is not None for v in vals.values()):
                start_state = RobotState(**vals)
        sraw = None
    start = _parse_boundary(c, sraw, "/start")
    end = _parse_boundary(c, data.get("end"), "/end")

    # options
    options = PlanOptions()
    oraw = data.get("options")
    if oraw is not None:
        if not isinstance(oraw, Mapping):
            c.add("/options", "must be an object")
        else:
            allowed = {f.name for f in dataclasses.fields(PlanOptions)}
            c.unknown(oraw, allowed, "/options")
            d = PlanOptions()
            kw: dict[str, Any] = {}
            kw["velocity_constraint"] = _enum(
                c, oraw, "velocity_constraint", "/options", VelocityConstraint, d.velocity_constraint
            )
            kw["speed_limit"] = _enum(c, oraw, "speed_limit", "/options", SpeedLimit, d.speed_limit)
            kw["accel_limit"] = _enum(c, oraw, "accel_limit", "/options", AccelLimit, d.accel_limit)
            kw["sample_rate"] = c.number(oraw, "sample_rate", "/options", default=d.sample_rate, positive=True)
            kw["time_weight"] = c.number(oraw, "time_weight", "/options", default=None, positive=True, nullable=True)
            kw["accel_weight"] = c.number(oraw, "accel_weight", "/options", default=d.accel_weight, positive=True)
            kw["timeout_ms"] = c.number(oraw, "timeout_ms", "/options", default=None, positive=True, nullable=True)
            for key in ("continuity_order", "isotropic_directions"):
                v = oraw.get(key, getattr(d, key))
                if isinstance(v, bool) or not isinstance(v, int):
                    c.add(f"/options/{key}", "must be an integer")
                    v = getattr(d, key)
                kw[key] = v
            solver = oraw.get("solver", d.solver)
            if solver not in ("clarabel", "cvxpy"):
                c.add("/options/solver", f"must be 'clarabel' or 'cvxpy', got {solver!r}")
                solver = d.solver
            kw["solver"] = solver
            dur = oraw.get("durations")
            if dur is not None:
                if not isinstance(dur, list):
                    c.add("/options/durations", "must be an array of segment durations (s)")
                else:
                    ok = []
                    for i, v in enumerate(dur):
                        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                            c.add(f"/options/durations/{i}", "must be a positive finite number of seconds")
                        else:
                            ok.append(float(v))
                    if len(ok) == len(dur):
                        kw["durations"] = tuple(ok)
            if any(v is None for k, v in kw.items() if k in ("sample_rate", "accel_weight")):
                kw = {k: v for k, v in kw.items() if v is not None}
            options = PlanOptions(**kw)
    previous = None
    if data.get("previous") is not None:
        previous = _parse_warm_start(c, data["previous"], "/previous")
    if c.errors:
        raise RequestError(_summary(c.errors), c.errors)
    return PlanRequest(tuple(wps), limits, start, end, options, start_state, previous, robot)


def _parse_warm_start(c: _Collector, data: Any, ptr: str) -> WarmStart | None:
    if isinstance(data, Mapping) and "warm_start" in data and "allocation" not in data:
        data, ptr = data["warm_start"], f"{ptr}/warm_start"  # a whole previous response
    if not isinstance(data, Mapping):
        c.add(ptr, "must be an object: a previous response's warm_start (or the response)")
        return None
    c.unknown(data, {"version", "n_segments", "speed_limit", "allocation", "pieces_per_axis", "certified_sides"}, ptr)
    n0 = len(c.errors)
    if data.get("version") != WARM_START_VERSION:
        c.add(f"{ptr}/version", f"must be {WARM_START_VERSION}")
    n_seg = data.get("n_segments")
    if isinstance(n_seg, bool) or not isinstance(n_seg, int) or not 1 <= n_seg < MAX_WAYPOINTS:
        c.add(f"{ptr}/n_segments", f"must be an integer from 1 to {MAX_WAYPOINTS - 1}")
    sl = data.get("speed_limit")
    if sl not in [m.value for m in SpeedLimit]:
        c.add(f"{ptr}/speed_limit", "must be one of " + ", ".join(repr(m.value) for m in SpeedLimit))
    arrays = {}
    alloc = data.get("allocation")
    if not isinstance(alloc, Mapping):
        c.add(f"{ptr}/allocation", "must be an object {x, lam_x, lam_g}")
    else:
        c.unknown(alloc, {"x", "lam_x", "lam_g"}, f"{ptr}/allocation")
        for key in ("x", "lam_x", "lam_g"):
            p = f"{ptr}/allocation/{key}"
            v = alloc.get(key)
            if not isinstance(v, list) or len(v) > MAX_WARM_START_VALUES:
                c.add(p, f"must be an array of at most {MAX_WARM_START_VALUES} numbers")
                continue
            if any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v):
                c.add(p, "must hold numbers only")
                continue
            arr = np.asarray(v, float)
            if not np.all(np.isfinite(arr)):
                c.add(p, "must be finite")
                continue
            arrays[key] = arr
    ppa = data.get("pieces_per_axis")
    if (not isinstance(ppa, list) or len(ppa) != 3
            or any(isinstance(k, bool) or not isinstance(k, int) or k < 0 or k > 10_000 for k in ppa)):
        c.add(f"{ptr}/pieces_per_axis", "must be 3 non-negative integers")
    sides = data.get("certified_sides")
    parsed_sides: list[tuple[tuple[int, int], ...]] = []
    if not isinstance(sides, list) or len(sides) != 3:
        c.add(f"{ptr}/certified_sides", "must be 3 arrays (one per flat axis) of [piece, side] pairs")
    else:
        for a, ax in enumerate(sides):
            p = f"{ptr}/certified_sides/{a}"
            ok = isinstance(ax, list) and len(ax) <= 20_000 and all(
                isinstance(q, list) and len(q) == 2
                and all(isinstance(k, int) and not isinstance(k, bool) for k in q)
                and q[0] >= 0 and q[1] in (1, -1)
                for q in ax
            )
            if not ok:
                c.add(p, "must be an array of [piece ≥ 0, side ±1] pairs")
                continue
            parsed_sides.append(tuple((int(q[0]), int(q[1])) for q in ax))
    if len(c.errors) > n0:
        return None
    return WarmStart(
        int(n_seg), str(sl), arrays["x"], arrays["lam_x"], arrays["lam_g"],
        (int(ppa[0]), int(ppa[1]), int(ppa[2])), tuple(parsed_sides),
    )


def c_fields(c: _Collector, prefix: str) -> set[str]:
    """Keys already reported under ``prefix`` (so one field gets one message)."""
    return {e.pointer[len(prefix) + 1 :] for e in c.errors if e.pointer.startswith(prefix + "/")}


def _summary(errors: Sequence[FieldError]) -> str:
    first = errors[0]
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    where = first.pointer or "the request"
    return f"{where} {first.message}{more}"


def _check_request(r: PlanRequest) -> None:
    """Semantic checks that do not need a solver. Raises RequestError naming the field."""
    errs: list[FieldError] = []
    wps = r.waypoints
    if len(wps) < 2:
        errs.append(FieldError("/waypoints", f"needs at least 2 waypoints, got {len(wps)}"))
    elif len(wps) > MAX_WAYPOINTS:
        errs.append(FieldError("/waypoints", f"accepts at most {MAX_WAYPOINTS} waypoints, got {len(wps)}"))
    for i, w in enumerate(wps):
        for name in ("x", "y", "yaw"):
            v = getattr(w, name)
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                errs.append(FieldError(f"/waypoints/{i}/{name}", "must be a finite number"))
            elif abs(v) > 1e4:
                errs.append(FieldError(f"/waypoints/{i}/{name}", "must be within ±10000"))
    if wps and wps[0].yaw is None:
        errs.append(FieldError("/waypoints/0/yaw", "is required at the first waypoint (the start pose)"))
    for i in range(1, len(wps)):
        a, b = wps[i - 1], wps[i]
        same_xy = abs(a.x - b.x) < 1e-9 and abs(a.y - b.y) < 1e-9
        same_yaw = b.yaw is None or (a.yaw is not None and abs(a.yaw - b.yaw) < 1e-9)
        if same_xy and same_yaw:
            errs.append(
                FieldError(f"/waypoints/{i}", f"duplicates waypoint {i - 1}: consecutive waypoints must differ")
            )
    for f in dataclasses.fields(Limits):
        v = getattr(r.limits, f.name)
        if v is None and f.name in ("lean", "base_speed"):
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            errs.append(FieldError(f"/limits/{f.name}", "must be a positive finite number"))
    for side, b in (("start", r.start), ("end", r.end)):
        d = b.derivatives()
        if d.shape != (4, 3) or not np.all(np.isfinite(d)):
            errs.append(FieldError(f"/{side}", "derivatives must be finite arrays of 3 numbers"))
    o = r.options
    if not (0 < o.sample_rate <= 1000):
        errs.append(FieldError("/options/sample_rate", "must be in (0, 1000] Hz"))
    if o.durations is not None:
        if len(o.durations) != len(wps) - 1:
            errs.append(
                FieldError(
                    "/options/durations",
                    f"needs one duration per segment ({len(wps) - 1}), got {len(o.durations)}",
                )
            )
        for i, d in enumerate(o.durations):
            if not (math.isfinite(d) and 1e-3 <= d <= 1e4):
                errs.append(FieldError(f"/options/durations/{i}", "must be between 0.001 and 10000 s"))
    if not (1 <= o.continuity_order <= 4):
        errs.append(FieldError("/options/continuity_order", "must be 1, 2, 3 or 4"))
    if not (4 <= o.isotropic_directions <= 64):
        errs.append(FieldError("/options/isotropic_directions", "must be between 4 and 64"))
    if o.time_weight is not None and not (o.time_weight > 0 and math.isfinite(o.time_weight)):
        errs.append(FieldError("/options/time_weight", "must be positive"))
    if not (o.accel_weight > 0 and math.isfinite(o.accel_weight)):
        errs.append(FieldError("/options/accel_weight", "must be positive"))
    if o.timeout_ms is not None and not (0 < o.timeout_ms <= 600_000):
        errs.append(FieldError("/options/timeout_ms", "must be in (0, 600000] ms"))
    if errs:
        raise RequestError(_summary(errs), errs)
