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
from collections.abc import Mapping
from typing import Any

import numpy as np

from .._errors import FieldError, RequestError
from ._validate import contract_errors, contract_limits
from ._warm_start import WarmStart, _build_warm_start, _summary, _unwrap_response

AXES = ("S1", "S2", "S3")
"""Names of the three flat outputs, in array order."""

MAX_WAYPOINTS: int = contract_limits()["max_waypoints"]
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
    def from_dict(cls, data: Any, *, accept_scenario: bool = True) -> PlanRequest:
        """Parse the JSON contract (docs/conventions.md §9): validated against the contract's
        JSON Schema (``PlanRequest``), then checked semantically. With ``accept_scenario``, a
        scenario file (``{"request": {...}, ...}``) gives its request. Raises
        :class:`RequestError` naming every bad field by JSON pointer.
        """
        return _parse_request(_unwrap_scenario(data) if accept_scenario else data)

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
        out = {
            "waypoints": [
                {"x": w.x, "y": w.y, **({"yaw": w.yaw} if w.yaw is not None else {})}
                for w in self.waypoints
            ],
            "limits": {k: v for k, v in dataclasses.asdict(self.limits).items() if v is not None},
            "start": {"state": dataclasses.asdict(self.start_state)} if self.start_state is not None else bs(self.start),
            "end": bs(self.end),
            "options": {k: v for k, v in opts.items() if v is not None},
            **({"robot": self.robot} if self.robot is not None else {}),
        }
        if self.previous is not None:
            out["previous"] = self.previous.to_json()
        return out


# ---------------------------------------------------------------------------------------
# Building the request from the validated contract

_ENUM_OPTIONS = {"velocity_constraint": VelocityConstraint, "speed_limit": SpeedLimit, "accel_limit": AccelLimit}


def _unwrap_scenario(data: Any) -> Any:
    if isinstance(data, Mapping) and "request" in data and "waypoints" not in data:
        return data["request"]  # a scenario file
    return data


def _vector3(v: Any) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def _boundary(data: Mapping | None) -> BoundaryState:
    if data is None:
        return BoundaryState()
    return BoundaryState(**{f: _vector3(data[f]) for f in BoundaryState.FIELDS if data.get(f) is not None})


def _options(data: Mapping | None) -> PlanOptions:
    if data is None:
        return PlanOptions()
    kw: dict[str, Any] = {}
    for key, value in data.items():
        if value is None:
            continue  # null: the default
        if key in _ENUM_OPTIONS:
            kw[key] = _ENUM_OPTIONS[key](value)
        elif key == "durations":
            kw[key] = tuple(float(v) for v in value)
        elif key in ("continuity_order", "isotropic_directions"):
            kw[key] = int(value)
        elif key == "solver":
            kw[key] = str(value)
        else:
            kw[key] = float(value)
    return PlanOptions(**kw)


def _parse_request(data: Any) -> PlanRequest:
    if not isinstance(data, Mapping):
        raise RequestError("the request must be a JSON object", [FieldError("", "must be an object")])
    start = data.get("start")
    if isinstance(start, Mapping) and "state" in start and len(start) > 1:
        other = next(k for k in start if k != "state")
        raise RequestError("start.state cannot be combined with start derivatives",
                           [FieldError(f"/start/{other}", "cannot be combined with /start/state")])
    errors = contract_errors("PlanRequest", data)
    if errors:
        raise RequestError(_summary(errors), errors)
    wps = tuple(
        Waypoint(float(w["x"]), float(w["y"]), None if w.get("yaw") is None else float(w["yaw"]))
        for w in data["waypoints"]
    )
    limits = Limits(**{k: None if v is None else float(v) for k, v in (data.get("limits") or {}).items()})
    start, start_state = data.get("start"), None
    if isinstance(start, Mapping) and "state" in start:
        start_state = RobotState(**{k: float(v) for k, v in start["state"].items()})
        start = None
    previous = None
    if data.get("previous") is not None:
        previous = _build_warm_start(_unwrap_response(data["previous"])[0])
    return PlanRequest(wps, limits, _boundary(start), _boundary(data.get("end")), _options(data.get("options")),
                       start_state, previous, data.get("robot"))


_LIMIT_NAMES = tuple(f.name for f in dataclasses.fields(Limits))
_OPTIONAL_LIMITS = frozenset({"lean", "base_speed"})  # None: the robot's own bound / none


def _finite_triples(b: BoundaryState) -> bool:
    try:
        rows = [tuple(getattr(b, f)) for f in BoundaryState.FIELDS]
        return all(len(row) == 3 and all(map(math.isfinite, row)) for row in rows)
    except (TypeError, ValueError, OverflowError):
        return False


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
    for name in _LIMIT_NAMES:
        v = getattr(r.limits, name)
        if v is None and name in _OPTIONAL_LIMITS:
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            errs.append(FieldError(f"/limits/{name}", "must be a positive finite number"))
    for side, b in (("start", r.start), ("end", r.end)):
        if not _finite_triples(b):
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
