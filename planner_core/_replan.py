"""Replanning from the robot's measured state: the inverse of the flat map at one instant.

Given the base pose and rates and the lean and its rate (world frame, NOTES.md §1), the flat
outputs follow exactly up to first order:

    S = p + λθ n(φ),   Ṡ = ṗ + λθ̇ n + λθφ̇ n⊥,   Ṡ3 = φ̇

and the lean fixes the acceleration and jerk *along the lean direction* through the flat
relation θ(D − Eφ̇²) = A n·S̈ + A_w φ̇ n⊥·Ṡ and its time derivative:

    n·S̈ = (θ(D − Eφ̇²) − A_w φ̇ n⊥·Ṡ) / A
    n·S⃛ = (θ̇(D − Eφ̇²) + A_w φ̇² n·Ṡ) / A

A state cannot tell the rest (the lateral acceleration, the yaw acceleration, the snap): they
are taken as zero, so a replanned trajectory starts exactly at the robot's pose, velocity,
lean and lean rate, and smoothly from there.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ._errors import FieldError, InfeasibleError
from ._types import BoundaryState, PlanRequest, RobotState, Waypoint


def flat_from_state(state: RobotState, constants) -> tuple[np.ndarray, np.ndarray]:
    """(S (3,), derivatives (4, 3)) of the flat outputs at a measured robot state."""
    c = constants
    phi, w = state.yaw, state.yaw_rate
    n = np.array([np.cos(phi), np.sin(phi)])
    nperp = np.array([-np.sin(phi), np.cos(phi)])
    lam = c.lambda_m
    p = np.array([state.x, state.y])
    v = np.array([state.vx, state.vy])
    S = p + lam * state.lean * n
    Sd = v + lam * state.lean_rate * n + lam * state.lean * w * nperp
    denom = c.d_Nm_per_rad - c.e_kg_m2 * w**2
    acc_n = (state.lean * denom - c.a_wheel_kg_m * w * float(nperp @ Sd)) / c.a_kg_m
    jerk_n = (state.lean_rate * denom + c.a_wheel_kg_m * w**2 * float(n @ Sd)) / c.a_kg_m
    d = np.zeros((4, 3))
    d[0, :2], d[0, 2] = Sd, w
    d[1, :2] = acc_n * n
    d[2, :2] = jerk_n * n
    return np.array([S[0], S[1], phi]), d


def resolve_start_state(req: PlanRequest, constants) -> PlanRequest:
    """The request with ``start_state`` turned into the first waypoint and start derivatives."""
    if req.start_state is None:
        return req
    S, d = flat_from_state(req.start_state, constants)
    vmax = req.limits.velocity_vector()
    bad = [a for a in range(3) if abs(d[0, a]) > vmax[a] * (1 - 1e-9)]
    if bad:
        names = ("vx/vy/lean_rate (flat S1)", "vx/vy/lean_rate (flat S2)", "yaw_rate")
        raise InfeasibleError(
            "the robot's current motion already exceeds the velocity limits",
            [FieldError("/start/state", f"{names[a]}: flat velocity {d[0, a]:.4g} over its limit") for a in bad],
        )
    wps = (Waypoint(float(S[0]), float(S[1]), float(S[2])), *req.waypoints[1:])
    start = BoundaryState(*(tuple(float(x) for x in d[k]) for k in range(4)))
    return dataclasses.replace(req, waypoints=wps, start=start, start_state=None)
