"""Time-varying LQR for tracking a planned trajectory (paper §VII).

The plant state is X = [x, y, φ, θp, v_xb, v_yb, φ̇, θ̇p]: world position and yaw, lean,
then the body-frame velocities ζ̇_b. The continuous dynamics are the reduced model
``M_ζ(θp) ζ̈_b = H τ − h_ζ`` plus the kinematics ṗ = R(φ) [v_xb, v_yb].

As in the paper, the model is linearised about the stationary upright robot at the
planned, time-varying yaw (``linearization="upright"``), or, beyond the paper, about the
planned state and torque (``"trajectory"``). It is discretised exactly for a zero-order
hold at the controller rate, and the finite-horizon discrete Riccati recursion runs
backwards from the infinite-horizon solution at the final state.
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np
import scipy.linalg

from ..robot._dynamics import _PAIRS, N_FEATURES, N_TRIG, ReducedDynamics

PAPER_Q_DIAG = (3.0, 3.0, 1.0, 1.0, 0.1, 0.1, 0.01, 0.0)
"""The paper's Q (§VII), on [x, y, φ, θp, v_xb, v_yb, φ̇, θ̇p] (SI units)."""
PAPER_R_DIAG = (0.5, 0.5, 0.5, 0.5)
"""The paper's R = 0.5 I₄, on the four wheel torques (N m)."""
DEFAULT_Q_DIAG = (3.0e4, 3.0e4, 300.0, 10.0, 10.0, 10.0, 1.0, 0.1)
"""Our default Q: the paper's structure with much larger position weights. With the
paper's Q our robot tracks the nominal square to 1 mm but drifts to 0.7 m with the
"realistic" mismatch and noise; a mismatched plant needs stiffer position feedback
(docs/simulation.md)."""


def casadi_dynamics(dyn: ReducedDynamics, *, gravity: bool = True, friction: bool = True
                    ) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    """Symbolic continuous dynamics: returns (X, U, Ẋ, M_ζ) as CasADi SX, built from the
    closed-form reduced model (structural zeros kept, so the 4×4 solve stays small)."""
    x = ca.SX.sym("X", 8)
    u = ca.SX.sym("U", 4)
    th = x[3]
    zd = [x[4 + i] for i in range(4)]
    basis = [1.0, ca.cos(th), ca.sin(th), ca.cos(2 * th), ca.sin(2 * th)]
    mc = dyn.mass_coeffs
    tol_m = 1e-12 * max(1.0, float(np.max(np.abs(mc))))
    m = ca.SX.zeros(4, 4)
    for i in range(4):
        for j in range(4):
            terms = [float(mc[b, i, j]) * basis[b] for b in range(N_TRIG)
                     if abs(mc[b, i, j]) > tol_m]
            if terms:
                m[i, j] = sum(terms[1:], terms[0])
    feats = [1.0 if gravity else 0.0] + [zd[j] * zd[k] for j, k in _PAIRS]
    bc = dyn.bias_coeffs
    tol_h = 1e-12 * max(1.0, float(np.max(np.abs(bc))))
    h = []
    for i in range(4):
        acc = 0.0
        for b in range(N_TRIG):
            for f in range(N_FEATURES):
                if abs(bc[b, f, i]) > tol_h and not (f == 0 and not gravity):
                    acc = acc + float(bc[b, f, i]) * basis[b] * feats[f]
        if friction:
            for j in range(4):
                fm = dyn.friction_matrix[i, j]
                if abs(fm) > 1e-15:
                    acc = acc + float(fm) * zd[j]
        h.append(acc)
    rhs = ca.mtimes(ca.DM(dyn.input_matrix), u) - ca.vertcat(*h)
    zdd = ca.solve(m, rhs)
    c, s = ca.cos(x[2]), ca.sin(x[2])
    xdot = ca.vertcat(c * zd[0] - s * zd[1], s * zd[0] + c * zd[1], zd[2], zd[3], zdd)
    return x, u, xdot, m


@functools.lru_cache(maxsize=8)
def _jacobian_function(dyn: ReducedDynamics) -> ca.Function:
    x, u, xdot, _ = casadi_dynamics(dyn)
    return ca.Function("lin", [x, u], [ca.jacobian(xdot, x), ca.jacobian(xdot, u)])


def linearize(dyn: ReducedDynamics, x_lin: np.ndarray, u_lin: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time Jacobians A (N, 8, 8) and B (N, 8, 4) at N points."""
    n = x_lin.shape[0]
    fun = _jacobian_function(dyn).map(n)
    a, b = fun(x_lin.T, u_lin.T)
    a = np.asarray(a).reshape(8, n, 8).transpose(1, 0, 2)
    b = np.asarray(b).reshape(8, n, 4).transpose(1, 0, 2)
    return a, b


def discretize_zoh(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation, batched over N: exp([[A, B], [0, 0]] dt) = [[A_d, B_d], [0, I]]
    by scipy's Padé expm (A (N, 8, 8), B (N, 8, 4))."""
    n, nx, nu = b.shape
    m = np.zeros((n, nx + nu, nx + nu))
    m[:, :nx, :nx] = a * dt
    m[:, :nx, nx:] = b * dt
    e = scipy.linalg.expm(m)
    return e[:, :nx, :nx], e[:, :nx, nx:]


def riccati_gains(ad: np.ndarray, bd: np.ndarray, q: np.ndarray, r: np.ndarray
                  ) -> np.ndarray:
    """Finite-horizon discrete LQR gains K_k (N, 4, 8) for u = −K_k e_k, with the
    terminal cost the infinite-horizon solution at the last linearisation."""
    n = ad.shape[0]
    try:
        p = scipy.linalg.solve_discrete_are(ad[-1], bd[-1], q, r)
    except (np.linalg.LinAlgError, ValueError):
        p = q.copy()
    gains = np.empty((n, 4, 8))
    for k in range(n - 1, -1, -1):
        a_k, b_k = ad[k], bd[k]
        bt_p = b_k.T @ p
        k_gain = np.linalg.solve(r + bt_p @ b_k, bt_p @ a_k)
        gains[k] = k_gain
        p = q + a_k.T @ p @ (a_k - b_k @ k_gain)
        p = 0.5 * (p + p.T)
    return gains


def tvlqr_gains(dyn: ReducedDynamics, x_ref: np.ndarray, u_ref: np.ndarray, dt: float,
                q_diag, r_diag, linearization: str = "upright") -> np.ndarray:
    """TVLQR gains along a reference sampled at the controller instants.

    ``x_ref`` (N, 8), ``u_ref`` (N, 4). ``linearization``: ``"upright"`` (the paper: the
    stationary upright robot at the planned yaw) or ``"trajectory"`` (the planned state
    and torque)."""
    if linearization == "upright":
        x_lin = np.zeros_like(x_ref)
        x_lin[:, 0:3] = x_ref[:, 0:3]
        u_lin = np.zeros_like(u_ref)
    elif linearization == "trajectory":
        x_lin, u_lin = x_ref, u_ref
    else:
        raise ValueError(f"unknown linearization {linearization!r}")
    a, b = linearize(dyn, x_lin, u_lin)
    ad, bd = discretize_zoh(a, b, dt)
    return riccati_gains(ad, bd, np.diag(np.asarray(q_diag, float)),
                         np.diag(np.asarray(r_diag, float)))
