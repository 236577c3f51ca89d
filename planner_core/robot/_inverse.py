"""Replanning from the robot's measured state: the inverse of the flat map at one instant.

Given the base pose and rates and the lean and its rate (world frame, docs/conventions.md §1), the flat
outputs and their velocities follow exactly from S = p + λθ n(φ):

    S = p + λθ n,   Ṡ = ṗ + λθ̇ n + λθφ̇ n⊥,   Ṡ3 = φ̇

The lean fixes the acceleration and jerk *along the lean direction*. The time derivative of
the first-order flat relation θ(D − Eφ̇²) = A n·S̈ + A_w φ̇ n⊥·Ṡ gives the jerk, so that the
first-order lean rate θ̇p,0 is the measured one:

    n·S⃛ = (θ̇(D − Eφ̇²) + A_w φ̇² n·Ṡ) / A

The acceleration n·S̈ is the one the *full* model's internal equation needs, as the full flat
map (``RobotModel.evaluate(flat, t_s)``, the plan response's) poses it at its first sample:
with the first-order rates θ̇p,0, θ̈p,0 of the start derivatives,

    wᵀ(M_ζ(θ) ζ̈_b + h_ζ(θ, ζ̇_b)) = 0,   ζ̇_b = [n·ṗ, n⊥·ṗ, φ̇, θ̇]  (the measured body velocities)

It is affine in n·S̈ (θ̈p,0 is too), so it is solved in closed form. The response's first
sample then has exactly the measured pose and lean. Its lean *rate* is θ̇p,0 (the measured
one) plus the one-sided difference of the lean's correction over the first samples, which
depends on the rest of the plan, not on the state: see docs/robot.md ("Replanning from a
measured state"). Without the reduced dynamics, n·S̈ comes from the first-order relation,
n·S̈ = (θ(D − Eφ̇²) − A_w φ̇ n⊥·Ṡ) / A.

A state cannot tell the rest (the lateral acceleration, the yaw acceleration, the snap): they
are taken as zero. So a replanned trajectory starts at the robot's flat outputs and their
velocity, pose and lean (and lean rate and base velocity, but for that difference), and
smoothly from there.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .._errors import FieldError, InfeasibleError
from ..contract._types import BoundaryState, PlanRequest, RobotState, Waypoint
from ._flatmap import evaluate_flat


def flat_from_state(state: RobotState, constants, dynamics=None) -> tuple[np.ndarray, np.ndarray]:
    """(S (3,), derivatives (4, 3)) of the flat outputs at a measured robot state.

    ``dynamics`` (a ``ReducedDynamics``) makes n·S̈ the full model's (the full flat map's
    first sample then has the measured lean); without it, n·S̈ is the first-order one."""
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
    d[2, :2] = jerk_n * n
    if dynamics is not None:
        full = _full_acceleration_along_lean(state, np.array([S[0], S[1], phi]), d, c, dynamics)
        if full is not None:
            acc_n = full
    d[1, :2] = acc_n * n
    return np.array([S[0], S[1], phi]), d


def _full_acceleration_along_lean(state: RobotState, S: np.ndarray, d: np.ndarray, constants,
                                  dynamics) -> float | None:
    """The n·S̈ at which the full internal equation holds at the measured lean, with the
    first-order lean rate and acceleration of the flat derivatives (as the full flat map
    poses its first sample); None if it is degenerate."""
    phi, w, lam = state.yaw, state.yaw_rate, constants.lambda_m
    n = np.array([np.cos(phi), np.sin(phi)])
    nperp = np.array([-np.sin(phi), np.cos(phi)])
    # trial accelerations a = 0 and a = 1 along n: everything below is affine in a
    flat = np.zeros((5, 2, 3))
    flat[0] = S
    flat[1] = d[0]
    flat[2, 1, :2] = n
    flat[3] = d[2]
    first = evaluate_flat(flat, constants, dynamics, np.zeros(4))
    rate, accel = first.lean_rate_rad_s, first.lean_accel_rad_s2  # θ̇p,0 (= measured), θ̈p,0(a)
    v_n, v_perp = float(n @ d[0, :2]), float(nperp @ d[0, :2])
    a = np.array([0.0, 1.0])
    lean = np.full(2, state.lean)
    # the full map's ζ̇_b, ζ̈_b (planner_core.robot._flatmap._body_rates) with n⊥·S̈ = φ̈ = 0
    zeta_dot = np.stack([v_n - lam * rate, v_perp - lam * lean * w, np.full(2, w), rate], axis=1)
    zeta_ddot = np.stack([a + w * v_perp - lam * accel, -w * v_n - lam * rate * w,
                          np.zeros(2), accel], axis=1)
    r = dynamics.internal_jacobian(lean, zeta_dot, zeta_ddot)[0]
    slope = r[1] - r[0]
    if not (np.all(np.isfinite(r)) and abs(slope) > 1e-9 * constants.a_kg_m):
        return None
    return float(-r[0] / slope)


def resolve_start_state(req: PlanRequest, constants, dynamics=None) -> PlanRequest:
    """The request with ``start_state`` turned into the first waypoint and start derivatives.

    ``dynamics``: the reduced dynamics of the robot ``constants`` belong to (None: n·S̈ from
    the first-order relation)."""
    if req.start_state is None:
        return req
    S, d = flat_from_state(req.start_state, constants, dynamics)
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
