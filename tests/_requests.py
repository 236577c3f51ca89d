"""Seeded generators of plan requests over the JSON contract's whole range.

One module for every test and benchmark that needs random requests (import it as
``from tests._requests import wide_request``). Ranges are read from the request schema
itself, so a narrowed schema narrows the generator too:

- limits log-uniform from the schema minimum to its maximum (an exclusive minimum of 0 has
  no log-uniform floor: ``OPEN_FLOOR`` stands in for it);
- waypoint steps log-uniform from 1 mm to 100 m in a random direction, 2–64 waypoints,
  yaws given (log-uniform turns), free, or unchanged;
- start and end states: rest, random derivatives up to the limits, or a measured robot state;
- the robot limits limits.lean and limits.base_speed, and the robot among the shipped ones;
- every option: each velocity constraint, speed and accel limit, continuity order, fixed
  durations, weights, isotropic directions, sample rate, and (rarely) the cvxpy backend.

``typical_request`` draws the issue-14 hostile test's ranges (speed 0.05–3 m/s, accel
0.1–20 m/s², yaw_accel 0.1–30 rad/s²), where the near-default behaviour lives.
"""

from __future__ import annotations

import functools
import json
import math
import pathlib

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]

OPEN_FLOOR = 1e-3
"""Floor used for a schema range whose minimum is exclusive 0 (log-uniform needs one)."""

STEP_RANGE_M = (1e-3, 100.0)
"""Waypoint step lengths, m (log-uniform)."""

YAW_STEP_RANGE_RAD = (1e-3, 30.0)
"""Yaw turns between given yaws, rad (log-uniform, random sign)."""


@functools.cache
def request_schema() -> dict:
    """The ``components/schemas`` of the contract (wherever this checkout keeps it)."""
    for path in (*sorted((ROOT / "planner_core").rglob("*.json")), ROOT / "web_assets" / "openapi.json"):
        try:
            doc = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        schemas = doc.get("components", {}).get("schemas", doc.get("$defs", {}))
        if "PlanRequest" in schemas and "Limits" in schemas:
            return schemas
    raise FileNotFoundError("no JSON schema with PlanRequest and Limits found")


def schema_range(component: str, field: str) -> tuple[float, float]:
    """(low, high) of a numeric field of a schema component (exclusive 0 → ``OPEN_FLOOR``)."""
    spec = request_schema()[component]["properties"][field]
    if "minimum" in spec:
        lo = float(spec["minimum"])
    else:
        ex = float(spec.get("exclusiveMinimum", 0.0))
        lo = OPEN_FLOOR if ex == 0 else ex
    return lo, float(spec["maximum"])


def log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def _r(v: float, digits: int = 6) -> float:
    """Round to ``digits`` significant digits (requests as a client would write them)."""
    return float(f"{v:.{digits}g}")


def _waypoints(rng, n: int, step_range=STEP_RANGE_M, yaw_range=YAW_STEP_RANGE_RAD) -> list[dict]:
    wps = [{"x": 0.0, "y": 0.0, "yaw": 0.0}]
    x = y = yaw = 0.0
    scale = log_uniform(rng, *step_range)  # one length scale per request, steps around it
    for _ in range(n - 1):
        step = float(np.clip(scale * math.exp(rng.normal(0, 0.7)), *step_range))
        ang = rng.uniform(-math.pi, math.pi)
        x, y = x + step * math.cos(ang), y + step * math.sin(ang)
        wp = {"x": _r(x), "y": _r(y)}
        u = rng.random()
        if u < 0.45:
            yaw += float(rng.choice([-1, 1])) * log_uniform(rng, *yaw_range)
            wp["yaw"] = _r(yaw)
        elif u < 0.55:
            wp["yaw"] = _r(yaw)  # given, unchanged
        elif u < 0.6:
            wp["yaw"] = None  # explicit null: free
        wps.append(wp)
    return wps


def _derivative_state(rng, limits: dict, keys=("velocity", "acceleration", "jerk", "snap")) -> dict:
    """Random boundary derivatives: velocity within the limits, higher ones moderate."""
    out = {}
    v = limits["speed"] * rng.uniform(0, 0.95)
    ang = rng.uniform(-math.pi, math.pi)
    out["velocity"] = [_r(v * math.cos(ang)), _r(v * math.sin(ang)), _r(limits["yaw_rate"] * rng.uniform(-0.95, 0.95))]
    if "acceleration" in keys and rng.random() < 0.6:
        a = limits["accel"] * rng.uniform(0, 0.9)
        ang = rng.uniform(-math.pi, math.pi)
        out["acceleration"] = [_r(a * math.cos(ang)), _r(a * math.sin(ang)), _r(limits["yaw_accel"] * rng.uniform(-0.9, 0.9))]
    for name in ("jerk", "snap"):
        if name in keys and rng.random() < 0.25:
            mag = min(1000.0, limits["accel"] * log_uniform(rng, 0.01, 10.0))
            out[name] = [_r(mag * rng.uniform(-1, 1)) for _ in range(3)]
    return {k: [float(np.clip(c, -1000, 1000)) for c in v] for k, v in out.items()}


def _robot_state(rng, limits: dict) -> dict:
    return {
        "state": {
            "x": 0.0,
            "y": 0.0,
            "yaw": 0.0,
            "lean": _r(rng.uniform(-0.3, 0.3)),
            "vx": _r(limits["speed"] * rng.uniform(-0.6, 0.6)),
            "vy": _r(limits["speed"] * rng.uniform(-0.6, 0.6)),
            "yaw_rate": _r(limits["yaw_rate"] * rng.uniform(-0.6, 0.6)),
            "lean_rate": _r(rng.uniform(-0.5, 0.5)),
        }
    }


def _options(rng, n_wp: int) -> dict:
    opts: dict = {}
    opts["velocity_constraint"] = str(rng.choice(["box", "box", "monotone", "sdsos", "dsos", "none"]))
    if rng.random() < 0.3:
        opts["speed_limit"] = "isotropic"
        if rng.random() < 0.5:
            opts["isotropic_directions"] = int(rng.integers(4, 65))
    if rng.random() < 0.3:
        opts["accel_limit"] = "allocation"  # the paper's mode (the default certifies accel)
    if rng.random() < 0.2:
        opts["continuity_order"] = int(rng.integers(1, 5))
    if rng.random() < 0.7:
        opts["sample_rate"] = _r(log_uniform(rng, *schema_range("PlanOptions", "sample_rate")))
    if rng.random() < 0.15:
        opts["accel_weight"] = _r(log_uniform(rng, 1e-6, 1e6))
    if rng.random() < 0.1:
        opts["time_weight"] = _r(log_uniform(rng, 1e-6, 1e6))
    if rng.random() < 0.08:
        lo, hi = 1e-3, 1e4
        opts["durations"] = [_r(log_uniform(rng, lo, hi) ** 0.5) for _ in range(n_wp - 1)]
    if rng.random() < 0.005:
        opts["solver"] = "cvxpy"
    return opts


def wide_request(rng: np.random.Generator, *, max_waypoints: int = 64, robot_limits: bool = True) -> dict:
    """A schema-valid request drawn over the contract's whole range (most are; a few may
    fall outside a cross-field rule the schema cannot state, which the planner rejects).
    ``max_waypoints`` caps the log-uniform waypoint count (the draws stay the same);
    ``robot_limits`` also draws limits.lean, limits.base_speed and the robot."""
    n = min(round(log_uniform(rng, 2, 64)), max_waypoints)
    limits = {
        k: _r(log_uniform(rng, *schema_range("Limits", k)), 4) for k in ("speed", "yaw_rate", "accel", "yaw_accel")
    }
    if rng.random() < 0.5:  # the yaw-rate limit must stay below the robot's singularity (~8 rad/s)
        limits["yaw_rate"] = _r(log_uniform(rng, schema_range("Limits", "yaw_rate")[0], 7.0), 4)
    req: dict = {"waypoints": _waypoints(rng, n), "limits": limits, "options": _options(rng, n)}
    u = rng.random()
    if u < 0.35:
        req["start"] = _derivative_state(rng, limits)
    elif u < 0.45:
        req["start"] = _robot_state(rng, limits)
    if rng.random() < 0.15:
        req["end"] = _derivative_state(rng, limits, keys=("velocity", "acceleration"))
    if robot_limits:
        _robot_limits_and_robot(np.random.default_rng([*_seed_of(rng), ROBOT_STREAM]), req)
    return req


ROBOT_STREAM = 7
"""Sub-stream of a request's seed for the robot-limit and robot draws: a stream of its own,
so adding them left every earlier draw of every request as it was."""

SHIPPED_ROBOTS = ("cmd_robot", "mini_cmd")
"""The robots in robot_description/ (the default first)."""


def _seed_of(rng: np.random.Generator) -> tuple[int, ...]:
    """The entropy a request's generator was seeded with (``default_rng([seed, i])``)."""
    ent = rng.bit_generator.seed_seq.entropy
    return tuple(int(e) for e in ent) if isinstance(ent, (list, tuple)) else (int(ent),)


def _robot_limits_and_robot(rng: np.random.Generator, req: dict) -> None:
    """limits.lean and limits.base_speed log-uniform over the schema's range (each on about
    a third of the requests), and the robot drawn among the shipped ones."""
    if rng.random() < 0.35:
        req["limits"]["lean"] = _r(log_uniform(rng, *schema_range("Limits", "lean")), 4)
    if rng.random() < 0.3:
        req["limits"]["base_speed"] = _r(log_uniform(rng, *schema_range("Limits", "base_speed")), 4)
    if rng.random() < 0.3:
        req["robot"] = str(rng.choice(SHIPPED_ROBOTS))


def typical_request(rng: np.random.Generator) -> dict:
    """The hostile test's ranges: speed 0.05–3, accel 0.1–20, yaw_accel 0.1–30, steps ±2 m."""
    n = int(rng.integers(2, 13))
    limits = {
        "speed": _r(rng.uniform(0.05, 3.0), 4),
        "yaw_rate": _r(rng.uniform(0.5, 6.0), 4),
        "accel": _r(rng.uniform(0.1, 20.0), 4),
        "yaw_accel": _r(rng.uniform(0.1, 30.0), 4),
    }
    req: dict = {"waypoints": _waypoints(rng, n, (0.05, 3.0), (0.05, 3.0)), "limits": limits}
    opts: dict = {"velocity_constraint": str(rng.choice(["box", "monotone", "sdsos", "dsos"]))}
    if rng.random() < 0.15:
        opts["speed_limit"] = "isotropic"
    if rng.random() < 0.2:
        opts["accel_limit"] = "allocation"
    opts["sample_rate"] = 20
    req["options"] = opts
    if rng.random() < 0.4:
        req["start"] = {"velocity": _derivative_state(rng, limits, keys=())["velocity"]}
    return req


def largest_warm_start() -> dict:
    """A valid warm start with every array at its schema bound."""
    ws = request_schema()["WarmStart"]["properties"]
    n, m = ws["allocation"]["properties"]["x"]["maxItems"], ws["certified_sides"]["items"]["maxItems"]
    rng = np.random.default_rng(3)
    return {"version": 1, "n_segments": 63, "speed_limit": "per_axis",
            "allocation": {k: rng.normal(size=n).tolist() for k in ("x", "lam_x", "lam_g")},
            "pieces_per_axis": [189, 189, 189],
            "certified_sides": [[[i // 2, 1 - 2 * (i % 2)] for i in range(m)] for _ in range(3)]}


GENERATORS = {"wide": wide_request, "typical": typical_request}
