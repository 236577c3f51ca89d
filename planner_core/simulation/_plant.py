"""The simulated robot: the full nonlinear reduced model, RK4 steps, the controller's zero-order
hold, pushes and sensor noise, as one CasADi function mapped over the control steps."""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from ..robot._dynamics import ReducedDynamics
from ._tvlqr import casadi_dynamics


@functools.lru_cache(maxsize=16)
def closed_loop_step(dyn: ReducedDynamics, substeps: int, dt: float, gravity: bool = True,
                      friction: bool = True) -> ca.Function:
    """One controller period: measure, control, push, then ``substeps`` RK4 steps."""
    x, u, xdot, m = casadi_dynamics(dyn, gravity=gravity, friction=friction)
    f = ca.Function("f", [x, u], [xdot])
    mfun = ca.Function("m", [x], [m])
    xs = ca.SX.sym("X", 8)
    kg = ca.SX.sym("K", 4, 8)
    xref = ca.SX.sym("Xref", 8)
    uff = ca.SX.sym("uff", 4)
    noise = ca.SX.sym("noise", 8)
    push = ca.SX.sym("push", 3)  # world impulse x, y (N s), height (m)
    umax = ca.SX.sym("umax", 4)
    err = xref - (xs + noise)
    uu = uff + ca.mtimes(kg, err)
    uu = ca.fmin(ca.fmax(uu, -umax), umax)
    # Push: Δζ̇ = M⁻¹ Jᵀ P_b for a horizontal impulse at height hp on the body.
    c, s = ca.cos(xs[2]), ca.sin(xs[2])
    pb = ca.vertcat(c * push[0] + s * push[1], -s * push[0] + c * push[1])
    th, hp = xs[3], push[2]
    jac = ca.SX.zeros(2, 4)
    jac[0, 0] = 1.0
    jac[0, 3] = hp * ca.cos(th)
    jac[1, 1] = 1.0
    jac[1, 2] = hp * ca.sin(th)
    dz = ca.solve(mfun(xs), ca.mtimes(jac.T, pb))
    xk = xs + ca.vertcat(ca.SX.zeros(4), dz)
    h = dt / substeps
    for _ in range(substeps):
        k1 = f(xk, uu)
        k2 = f(xk + 0.5 * h * k1, uu)
        k3 = f(xk + 0.5 * h * k2, uu)
        k4 = f(xk + h * k3, uu)
        xk = xk + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("step", [xs, kg, xref, uff, noise, push, umax], [xk, uu])


@functools.lru_cache(maxsize=16)
def rollout(dyn: ReducedDynamics, substeps: int, dt: float, n: int, gravity: bool,
             friction: bool) -> ca.Function:
    return closed_loop_step(dyn, substeps, dt, gravity, friction).mapaccum("roll", n)


def integrate(dyn: ReducedDynamics, x0: np.ndarray, torque_Nm: np.ndarray, dt: float,
              substeps: int, *, gravity: bool = True, friction: bool = True) -> np.ndarray:
    """Open-loop plant: hold ``torque_Nm[k]`` (N, 4) over step k of length dt, with
    ``substeps`` RK4 steps each. Returns the states (N + 1, 8)."""
    n = torque_Nm.shape[0]
    roll = rollout(dyn, substeps, float(dt), n, gravity, friction)
    zeros8 = np.zeros((8, n))
    xs, _ = roll(np.asarray(x0, float), np.zeros((4, 8 * n)), zeros8, torque_Nm.T, zeros8,
                 np.zeros((3, n)), np.full((4, n), np.inf))
    return np.vstack([np.asarray(x0, float)[None], np.asarray(xs).T])


def kinetic_energy(dyn: ReducedDynamics, states: np.ndarray) -> np.ndarray:
    """½ ζ̇ᵀ M_ζ(θp) ζ̇ per state row (J), for integrator checks."""
    m = dyn.mass_matrix(states[:, 3])
    zd = states[:, 4:8]
    return 0.5 * np.einsum("ni,nij,nj->n", zd, m, zd)
