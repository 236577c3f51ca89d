"""The flat map of docs/conventions.md §2, vectorised over samples: flat-output derivatives to the
full state ζ, ζ̇, ζ̈, the wheel torques and the unactuated residual.

Pure numpy and scipy (no pinocchio): :class:`ReducedDynamics` holds the reduced model as
exact trigonometric polynomials in the lean, whose coefficients ``planner_core.robot._model``
extracts from pinocchio (and verifies against it). The first-order lean and its
derivatives come from forward-mode jets (truncated Taylor arithmetic): exact chain rule, no
finite differences.

Two maps (see :func:`evaluate_flat`):

- **first order** (pointwise, docs/conventions.md §2): θp = (A n·S̈ + A_w φ̇ n⊥·Ṡ) / (D − E φ̇²). Exact
  for the linearised internal equation; the full model's internal equation is left with a
  residual that grows with the lean (mostly the θp² θ̈p term, whose coefficient
  wᵀM_ζ(θp)·[−λ, 0, 0, 1] = (1 − cos θp)·m l (λ − r) vanishes only at upright).
- **full** (given the sample times): the lean solves the full model's internal equation
  wᵀ(M_ζ(θp) ζ̈_b + h_ζ(θp, ζ̇_b)) = 0 along the samples, with S1, S2, S3 unchanged. It is
  a second-order ODE in θp (ζ̇_b and ζ̈_b depend on θp, θ̇p, θ̈p through p = S − λθp n),
  solved for the correction δ = θp − θp,first-order by Newton's method on the
  finite-difference discretisation (a tridiagonal system per iteration).

Conventions (docs/conventions.md §1): ζ = [x, y, φ, θp]; the *body-frame* velocity vector is
ζ̇_b = [v_xb, v_yb, φ̇, θ̇p] and ζ̈_b = [v̇_xb, v̇_yb, φ̈, θ̈p] its time derivative (of the
body-frame components, as pinocchio's planar joint uses). The reduced dynamics read
M_ζ(θp) ζ̈_b + h_ζ(θp, ζ̇_b) = H τ.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import scipy.linalg

from ._dynamics import FlatModelConstants, ReducedDynamics
from ._samples import ModelSamples


class _Jet:
    """Truncated Taylor jet: ``d[k]`` is the k-th time derivative, shape (K+1, N)."""

    __slots__ = ("d",)

    def __init__(self, d: np.ndarray):
        self.d = d

    @property
    def order(self) -> int:
        return self.d.shape[0] - 1

    def __add__(self, other: _Jet) -> _Jet:
        return _Jet(self.d + other.d)

    def __sub__(self, other: _Jet) -> _Jet:
        return _Jet(self.d - other.d)

    def scale(self, c: float) -> _Jet:
        return _Jet(c * self.d)

    def __mul__(self, other: _Jet) -> _Jet:
        a, b = self.d, other.d
        out = np.empty_like(a)
        for k in range(a.shape[0]):
            acc = a[0] * b[k]
            for j in range(1, k + 1):
                acc = acc + math.comb(k, j) * a[j] * b[k - j]
            out[k] = acc
        return _Jet(out)

    def __truediv__(self, other: _Jet) -> _Jet:
        u, w = self.d, other.d
        q = np.empty_like(u)
        for k in range(u.shape[0]):
            acc = u[k].copy()
            for j in range(k):
                acc -= math.comb(k, j) * q[j] * w[k - j]
            q[k] = acc / w[0]
        return _Jet(q)


def _cos_sin(phi: _Jet) -> tuple[_Jet, _Jet]:
    """Jets of cos φ and sin φ (c' = −s φ', s' = c φ', Leibniz for higher orders)."""
    p = phi.d
    c = np.empty_like(p)
    s = np.empty_like(p)
    c[0], s[0] = np.cos(p[0]), np.sin(p[0])
    for k in range(1, p.shape[0]):
        ck = np.zeros_like(p[0])
        sk = np.zeros_like(p[0])
        for j in range(k):
            coef = math.comb(k - 1, j)
            ck -= coef * s[j] * p[k - j]
            sk += coef * c[j] * p[k - j]
        c[k], s[k] = ck, sk
    return _Jet(c), _Jet(s)



LEAN_NEWTON_TOL_RAD = 1e-9
"""The full lean solve stops when no Newton step exceeds this (rad). The Jacobian is
exact, so convergence is quadratic: the error left is of the order of its square."""
LEAN_NEWTON_MAX_ITERATIONS = 30
"""... and gives up (falling back to the first-order map) after this many steps."""


@dataclasses.dataclass(frozen=True, eq=False)
class _FlatFrame:
    """The flat outputs' derivatives in the lean direction n(φ) and across it n⊥(φ)."""

    s1_m: np.ndarray
    s2_m: np.ndarray
    yaw_rad: np.ndarray
    yaw_rate_rad_s: np.ndarray
    yaw_accel_rad_s2: np.ndarray
    vel_n_m_s: np.ndarray
    """n·Ṡ."""
    vel_perp_m_s: np.ndarray
    """n⊥·Ṡ."""
    acc_n_m_s2: np.ndarray
    """n·S̈."""
    acc_perp_m_s2: np.ndarray
    """n⊥·S̈."""
    world_vel_m_s: np.ndarray
    """(N, 2) Ṡ1, Ṡ2."""


def _body_rates(fr: _FlatFrame, lam: float, lean: np.ndarray, lean_rate: np.ndarray,
                lean_accel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ζ̇_b and ζ̈_b (N, 4) from the flat outputs and a lean trajectory (θp, θ̇p, θ̈p),
    with p = S − λθp n:
    v_xb = n·Ṡ − λθ̇p,  v_yb = n⊥·Ṡ − λθp φ̇,
    v̇_xb = n·S̈ + φ̇ n⊥·Ṡ − λθ̈p,  v̇_yb = n⊥·S̈ − φ̇ n·Ṡ − λθ̇p φ̇ − λθp φ̈."""
    om, al = fr.yaw_rate_rad_s, fr.yaw_accel_rad_s2
    zeta_dot = np.stack([fr.vel_n_m_s - lam * lean_rate, fr.vel_perp_m_s - lam * lean * om,
                         om, lean_rate], axis=1)
    zeta_ddot = np.stack([fr.acc_n_m_s2 + om * fr.vel_perp_m_s - lam * lean_accel,
                          fr.acc_perp_m_s2 - om * fr.vel_n_m_s - lam * (lean_rate * om + lean * al),
                          al, lean_accel], axis=1)
    return zeta_dot, zeta_ddot


def _difference_stencils(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Three-point first- and second-derivative weights on a (non-uniform) grid, (N, 3)
    each: row i weighs samples c_i − 1, c_i, c_i + 1 with c_i = clip(i, 1, N − 2) (central
    inside, one-sided at the two ends)."""
    h = np.diff(t)
    h1, h2 = h[:-1], h[1:]
    s = h1 + h2
    d1 = np.empty((t.size, 3))
    d2 = np.empty((t.size, 3))
    d1[1:-1] = np.stack([-h2 / (h1 * s), (h2 - h1) / (h1 * h2), h1 / (h2 * s)], axis=1)
    d2[1:-1] = np.stack([2.0 / (h1 * s), -2.0 / (h1 * h2), 2.0 / (h2 * s)], axis=1)
    a, b = h1[0], h2[0]
    d1[0] = [-(2 * a + b) / (a * (a + b)), (a + b) / (a * b), -a / (b * (a + b))]
    a, b = h1[-1], h2[-1]
    d1[-1] = [b / (a * (a + b)), -(a + b) / (a * b), (a + 2 * b) / (b * (a + b))]
    d2[0], d2[-1] = d2[1], d2[-2]
    return d1, d2


def _solve_full_lean(dynamics: ReducedDynamics, fr: _FlatFrame, lam: float, t: np.ndarray, max_iterations: int,
                     lean0: np.ndarray, rate0: np.ndarray, accel0: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int] | None:
    """The lean trajectory that satisfies the full internal equation at the inner samples.

    Unknown: δ = θp − θp,0 at every sample (θp,0 the first-order lean, whose derivatives
    are exact). Inside, θ̇p = θ̇p,0 + D₁δ and θ̈p = θ̈p,0 + D₂δ with central three-point
    differences, and the row is the full equation r(θp, θ̇p, θ̈p) = 0. At the first and
    last sample (where a difference cannot be centred) the row is the same equation with
    the first-order θ̇p,0, θ̈p,0: the pointwise second-order correction, exactly 0 at rest.
    Newton's method; the Jacobian is tridiagonal. Returns (θp, θ̇p, θ̈p, iterations), the
    derivatives by the same differences (one-sided at the ends), or None if Newton fails."""
    n = t.size
    d1, d2 = _difference_stencils(t)
    inner = np.zeros(n, dtype=bool)
    inner[1:-1] = True
    lam_u = np.array([-lam, 0.0, 0.0, 1.0])  # ∂ζ̇_b/∂θ̇p = ∂ζ̈_b/∂θ̈p
    # the stencils applied to v: row i weighs v[c_i − 1], v[c_i], v[c_i + 1] with
    # c_i = clip(i, 1, N − 2); gathers and weight columns set up once for every iteration
    c = np.clip(np.arange(n), 1, n - 2)
    c_lo, c_hi = c - 1, c + 1
    w1 = [np.ascontiguousarray(d1[:, k]) for k in range(3)]
    w2 = [np.ascontiguousarray(d2[:, k]) for k in range(3)]

    def stencil(w, v):
        return w[0] * v[c_lo] + w[1] * v[c] + w[2] * v[c_hi]

    delta = np.zeros(n)
    for it in range(1, max_iterations + 1):
        rate = rate0 + np.where(inner, stencil(w1, delta), 0.0)
        accel = accel0 + np.where(inner, stencil(w2, delta), 0.0)
        lean = lean0 + delta
        zd, zdd = _body_rates(fr, lam, lean, rate, accel)
        r, dr_dlean, dr_dzd, dr_dzdd = dynamics.internal_jacobian(lean, zd, zdd)
        # chain rule through ζ̇_b(θp, θ̇p) and ζ̈_b(θp, θ̇p, θ̈p): only v_yb, v̇_yb hold θp
        om, al = fr.yaw_rate_rad_s, fr.yaw_accel_rad_s2
        g_lean = dr_dlean - lam * (om * dr_dzd[:, 1] + al * dr_dzdd[:, 1])
        g_rate = dr_dzd @ lam_u - lam * om * dr_dzdd[:, 1]
        g_accel = dr_dzdd @ lam_u
        band = np.zeros((3, n))  # scipy banded layout: band[1 + i - j, j] = J[i, j]
        band[1] = g_lean
        gi, ga = g_rate[1:-1], g_accel[1:-1]
        band[1, 1:-1] += gi * d1[1:-1, 1] + ga * d2[1:-1, 1]
        band[2, :-2] = gi * d1[1:-1, 0] + ga * d2[1:-1, 0]  # J[i, i − 1]
        band[0, 2:] = gi * d1[1:-1, 2] + ga * d2[1:-1, 2]  # J[i, i + 1]
        try:
            step = scipy.linalg.solve_banded((1, 1), band, -r, check_finite=False)
        except (np.linalg.LinAlgError, ValueError):
            return None
        if not np.all(np.isfinite(step)):
            return None
        delta = delta + step
        if np.max(np.abs(step)) <= LEAN_NEWTON_TOL_RAD:
            lean = lean0 + delta
            rate = rate0 + stencil(w1, delta)
            accel = accel0 + stencil(w2, delta)
            return lean, rate, accel, it
    return None


def evaluate_flat(flat: np.ndarray, constants: FlatModelConstants, dynamics: ReducedDynamics,
                  torque_limit_Nm: np.ndarray, t_s: np.ndarray | None = None,
                  lean_newton_max_iterations: int | None = None) -> ModelSamples:
    """The flat map at N samples.

    ``flat`` has shape (K, N, 3) with K ≥ 5: derivative orders 0..4 (more are ignored) of
    [S1, S2, S3] in the world frame (m, rad, per s^k). A single sample may be (K, 3).

    Without ``t_s`` the lean is the first-order map of docs/conventions.md §2, pointwise. With ``t_s``,
    the (N,) strictly increasing sample times (s), and N ≥ 3, the lean solves the full
    model's internal equation along the samples (``lean_map="full"``): the flat outputs
    stay the plan, and the states, rates and torques are those the full nonlinear model
    needs to follow them (see :func:`_solve_full_lean`). The rates and accelerations of the
    lean's correction come from three-point differences, so their error is O(h²) in the
    sample spacing h (for the paper's scenarios at 100 Hz, a few mrad/s² in θ̈p).
    ``lean_newton_max_iterations`` (default ``LEAN_NEWTON_MAX_ITERATIONS``) caps that solve;
    when it does not converge the lean is the first-order map's.
    """
    max_iter = LEAN_NEWTON_MAX_ITERATIONS if lean_newton_max_iterations is None else lean_newton_max_iterations
    flat = np.asarray(flat, dtype=float)
    if flat.ndim == 2:
        flat = flat[:, None, :]
    if flat.ndim != 3 or flat.shape[0] < 5 or flat.shape[2] != 3:
        raise ValueError(f"flat must have shape (>=5, N, 3), got {flat.shape}")
    n = flat.shape[1]
    if t_s is not None:
        t_s = np.asarray(t_s, dtype=float).reshape(-1)
        if t_s.size != n:
            raise ValueError(f"t_s has {t_s.size} sample times for {n} samples")
        if n > 1 and not (np.all(np.isfinite(t_s)) and np.all(np.diff(t_s) > 0)):
            raise ValueError("t_s must be finite and strictly increasing")
    c = constants
    lam = c.lambda_m
    phi = _Jet(flat[0:3, :, 2])
    omega = _Jet(flat[1:4, :, 2])
    cos_p, sin_p = _cos_sin(phi)
    s1d, s2d = _Jet(flat[1:4, :, 0]), _Jet(flat[1:4, :, 1])
    s1dd, s2dd = _Jet(flat[2:5, :, 0]), _Jet(flat[2:5, :, 1])
    a_n = cos_p * s1dd + sin_p * s2dd  # n·S̈
    v_perp = cos_p * s2d - sin_p * s1d  # n⊥·Ṡ
    num = a_n.scale(c.a_kg_m) + (omega * v_perp).scale(c.a_wheel_kg_m)
    den = (omega * omega).scale(-c.e_kg_m2)
    den.d[0] += c.d_Nm_per_rad
    theta = num / den
    cp, sp = cos_p.d[0], sin_p.d[0]
    fr = _FlatFrame(
        s1_m=flat[0, :, 0], s2_m=flat[0, :, 1], yaw_rad=flat[0, :, 2],
        yaw_rate_rad_s=flat[1, :, 2], yaw_accel_rad_s2=flat[2, :, 2],
        vel_n_m_s=cp * flat[1, :, 0] + sp * flat[1, :, 1], vel_perp_m_s=v_perp.d[0],
        acc_n_m_s2=a_n.d[0], acc_perp_m_s2=-sp * flat[2, :, 0] + cp * flat[2, :, 1],
        world_vel_m_s=flat[1, :, 0:2])
    lean, lean_rate, lean_accel = theta.d[0], theta.d[1], theta.d[2]
    lean_map, correction, iterations = "first_order", None, 0
    if t_s is not None and n >= 3:
        solved = _solve_full_lean(dynamics, fr, lam, t_s, max_iter, lean, lean_rate, lean_accel)
        if solved is not None:
            correction = solved[0] - lean
            lean, lean_rate, lean_accel, iterations = solved
            lean_map = "full"
    zeta_dot, zeta_ddot = _body_rates(fr, lam, lean, lean_rate, lean_accel)
    # p = S − λθp n,  ṗ = Ṡ − λθ̇p n − λθp φ̇ n⊥
    x = fr.s1_m - lam * lean * cp
    y = fr.s2_m - lam * lean * sp
    vx = fr.world_vel_m_s[:, 0] - lam * (lean_rate * cp - lean * fr.yaw_rate_rad_s * sp)
    vy = fr.world_vel_m_s[:, 1] - lam * (lean_rate * sp + lean * fr.yaw_rate_rad_s * cp)
    gen = dynamics.generalized_force(lean, zeta_dot, zeta_ddot)
    torque = gen @ dynamics.input_pinv.T
    w = dynamics.internal_row
    residual = gen @ w
    # Floor the scale at 1e-6 of the gravity stiffness (N m per rad) so that a robot at
    # rest (all forces ~1e-16) reports a relative residual of ~0, not 0/0.
    scale = float(np.max(np.abs(gen) @ np.abs(w))) if gen.shape[0] else 0.0
    scale = max(scale, 1e-6 * c.d_Nm_per_rad)
    rel = np.abs(residual) / scale
    return ModelSamples(
        x_m=x, y_m=y, yaw_rad=fr.yaw_rad.copy(), lean_rad=lean,
        vx_m_s=vx, vy_m_s=vy, yaw_rate_rad_s=fr.yaw_rate_rad_s.copy(),
        lean_rate_rad_s=lean_rate, lean_accel_rad_s2=lean_accel,
        velocity_body=zeta_dot, accel_body=zeta_ddot, torque_Nm=torque,
        wheel_rate_rad_s=zeta_dot @ dynamics.wheel_rate_map.T,
        residual_Nm=residual, residual_rel=rel, residual_scale_Nm=scale,
        torque_limit_Nm=np.asarray(torque_limit_Nm, dtype=float),
        singularity_yaw_rate_rad_s=c.singularity_yaw_rate_rad_s,
        lean_map=lean_map, lean_correction_rad=correction, lean_newton_iterations=iterations)
