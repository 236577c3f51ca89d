"""The flat map of NOTES.md §2, vectorised over samples: flat-output derivatives to the
full state ζ, ζ̇, ζ̈, the wheel torques and the unactuated residual.

Pure numpy (no pinocchio): :class:`ReducedDynamics` holds the reduced model as exact
trigonometric polynomials in the lean, whose coefficients ``planner_core._model`` extracts
from pinocchio (and verifies against it). The lean and its derivatives come from
forward-mode jets (truncated Taylor arithmetic): exact chain rule, no finite differences.

Conventions (NOTES.md §1): ζ = [x, y, φ, θp]; the *body-frame* velocity vector is
ζ̇_b = [v_xb, v_yb, φ̇, θ̇p] and ζ̈_b = [v̇_xb, v̇_yb, φ̈, θ̈p] its time derivative (of the
body-frame components, as pinocchio's planar joint uses). The reduced dynamics read
M_ζ(θp) ζ̈_b + h_ζ(θp, ζ̇_b) = H τ.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

N_TRIG = 5
"""Size of the trigonometric basis [1, cos θ, sin θ, cos 2θ, sin 2θ]."""

_PAIRS = tuple((j, k) for j in range(4) for k in range(j, 4))
N_FEATURES = 1 + len(_PAIRS)
"""Velocity features of the bias: [1, ζ̇_j ζ̇_k for j ≤ k] (11)."""


def trig_basis(lean: np.ndarray) -> np.ndarray:
    """The basis [1, cos θ, sin θ, cos 2θ, sin 2θ] per sample, shape (N, 5)."""
    lean = np.asarray(lean, dtype=float).reshape(-1)
    out = np.empty((lean.size, N_TRIG))
    c, s = np.cos(lean), np.sin(lean)
    out[:, 0] = 1.0
    out[:, 1] = c
    out[:, 2] = s
    out[:, 3] = c * c - s * s
    out[:, 4] = 2.0 * s * c
    return out


def trig_basis_derivative(lean: np.ndarray) -> np.ndarray:
    """d/dθ of :func:`trig_basis`, shape (N, 5)."""
    lean = np.asarray(lean, dtype=float).reshape(-1)
    out = np.zeros((lean.size, N_TRIG))
    out[:, 1] = -np.sin(lean)
    out[:, 2] = np.cos(lean)
    out[:, 3] = -2.0 * np.sin(2 * lean)
    out[:, 4] = 2.0 * np.cos(2 * lean)
    return out


def velocity_features(zeta_dot: np.ndarray) -> np.ndarray:
    """[1, ζ̇_j ζ̇_k (j ≤ k)] per sample, shape (N, 11), from ζ̇_b of shape (N, 4)."""
    zd = np.asarray(zeta_dot, dtype=float).reshape(-1, 4)
    out = np.empty((zd.shape[0], N_FEATURES))
    out[:, 0] = 1.0
    for f, (j, k) in enumerate(_PAIRS, start=1):
        out[:, f] = zd[:, j] * zd[:, k]
    return out


@dataclasses.dataclass(frozen=True)
class FlatModelConstants:
    """Constants of the linearised internal dynamics (NOTES.md §2), computed numerically
    from the reduced model. The internal equation (r × the x_b row plus the lean row) reads
    ``A v̇_xb − A' φ̇ v_yb + B θ̈p − (D + K φ̇²) θp = 0``."""

    a_kg_m: float
    """A: coefficient of v̇_xb in the internal equation (kg m)."""
    a_prime_kg_m: float
    """A': coefficient of −φ̇ v_yb (kg m)."""
    a_wheel_kg_m: float
    """A_w = A − A': the wheels' spin-inertia part of A (kg m)."""
    b_kg_m2: float
    """B: coefficient of θ̈p (kg m²)."""
    d_Nm_per_rad: float
    """D: gravity stiffness of the lean, ≈ m_body g l (N m / rad)."""
    k_kg_m2: float
    """K: centrifugal stiffness, the coefficient of −φ̇² θp (kg m² = N m s² / rad)."""
    e_kg_m2: float
    """E = B − K − A_w λ, the yaw-rate softening of D in eq. (8) (kg m²)."""
    lambda_m: float
    """λ = B / A: the lever of the flat output S = p + λ θp n (m)."""
    singularity_yaw_rate_rad_s: float
    """sqrt(D / E): the yaw rate at which eq. (8) is singular (rad/s); inf if E ≤ 0."""

    def to_json(self) -> dict:
        return {
            "A_kg_m": self.a_kg_m,
            "A_prime_kg_m": self.a_prime_kg_m,
            "A_w_kg_m": self.a_wheel_kg_m,
            "B_kg_m2": self.b_kg_m2,
            "D_Nm_per_rad": self.d_Nm_per_rad,
            "K_kg_m2": self.k_kg_m2,
            "E_kg_m2": self.e_kg_m2,
            "lambda_m": self.lambda_m,
            "singularity_yaw_rate_rad_s": (
                self.singularity_yaw_rate_rad_s
                if math.isfinite(self.singularity_yaw_rate_rad_s) else None),
        }


@dataclasses.dataclass(frozen=True, eq=False)
class ReducedDynamics:
    """The reduced 4-DOF model ``M_ζ(θp) ζ̈_b + h_ζ(θp, ζ̇_b) = H τ`` in closed form.

    Every entry of M_ζ and of the quadratic-in-velocity bias is exactly a combination of
    [1, cos θp, sin θp, cos 2θp, sin 2θp] (the body's rotation enters twice at most);
    the coefficients are extracted from pinocchio by ``planner_core._model`` and checked
    there against pinocchio's CRBA and RNEA."""

    mass_coeffs: np.ndarray
    """(5, 4, 4): M_ζ = Σ_b basis_b(θp) mass_coeffs[b] (kg, kg m, kg m² blocks)."""
    bias_coeffs: np.ndarray
    """(5, 11, 4): h_ζ (without friction) = Σ_b Σ_f basis_b(θp) feature_f(ζ̇_b) bias_coeffs[b, f];
    feature 0 is the constant (gravity), the rest are the products ζ̇_j ζ̇_k, j ≤ k."""
    input_matrix: np.ndarray
    """(4, 4) H: generalised force on ζ (rows x_b, y_b, φ, θp) per unit wheel torque
    (columns in wheel order). Rank 3."""
    internal_row: np.ndarray
    """(4,) w with wᵀH = 0, scaled so that its lean component is 1 (so wᵀ(…) is N m)."""
    wheel_rate_map: np.ndarray
    """(4, 4): wheel joint rates (rad/s, wheel order) = wheel_rate_map @ ζ̇_b."""
    friction_Nm_s_per_rad: np.ndarray
    """(4,) viscous friction of each motor on its rate relative to the body."""
    gravity_on: bool = True
    """Whether :meth:`bias` includes gravity by default (False only for checks)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "_mass_flat", self.mass_coeffs.reshape(N_TRIG, 16))
        object.__setattr__(self, "_bias_flat", self.bias_coeffs.reshape(N_TRIG * N_FEATURES, 4))
        object.__setattr__(self, "_input_pinv", np.linalg.pinv(self.input_matrix))
        # Friction generalised force: H diag(b) Hᵀ ζ̇ (motor rates relative to the body).
        object.__setattr__(
            self, "_friction_matrix",
            self.input_matrix @ np.diag(self.friction_Nm_s_per_rad) @ self.input_matrix.T)

    @property
    def input_pinv(self) -> np.ndarray:
        """(4, 4) H⁺, the minimum-norm inverse of the input matrix."""
        return self._input_pinv  # type: ignore[attr-defined]

    @property
    def friction_matrix(self) -> np.ndarray:
        """(4, 4) viscous friction in ζ coordinates: h_friction = friction_matrix @ ζ̇_b."""
        return self._friction_matrix  # type: ignore[attr-defined]

    def mass_matrix(self, lean_rad: np.ndarray) -> np.ndarray:
        """M_ζ per sample, (N, 4, 4)."""
        basis = trig_basis(lean_rad)
        return (basis @ self._mass_flat).reshape(-1, 4, 4)  # type: ignore[attr-defined]

    def bias(self, lean_rad: np.ndarray, zeta_dot: np.ndarray, *, gravity: bool = True,
             friction: bool = True) -> np.ndarray:
        """h_ζ per sample, (N, 4): Coriolis/centrifugal, gravity, viscous friction."""
        basis = trig_basis(lean_rad)
        feats = velocity_features(zeta_dot)
        if not gravity:
            feats[:, 0] = 0.0
        prod = (basis[:, :, None] * feats[:, None, :]).reshape(basis.shape[0], -1)
        h = prod @ self._bias_flat  # type: ignore[attr-defined]
        if friction:
            h = h + np.asarray(zeta_dot, dtype=float).reshape(-1, 4) @ self.friction_matrix.T
        return h

    def generalized_force(self, lean_rad: np.ndarray, zeta_dot: np.ndarray,
                          zeta_ddot: np.ndarray) -> np.ndarray:
        """M_ζ ζ̈_b + h_ζ per sample, (N, 4): what H τ must supply."""
        m = self.mass_matrix(lean_rad)
        zdd = np.asarray(zeta_ddot, dtype=float).reshape(-1, 4)
        return np.einsum("nij,nj->ni", m, zdd) + self.bias(lean_rad, zeta_dot)

    def forward(self, lean_rad: np.ndarray, zeta_dot: np.ndarray, torque_Nm: np.ndarray, *,
                gravity: bool = True, friction: bool = True) -> np.ndarray:
        """ζ̈_b = M_ζ⁻¹ (H τ − h_ζ) per sample, (N, 4)."""
        m = self.mass_matrix(lean_rad)
        rhs = (np.asarray(torque_Nm, dtype=float).reshape(-1, 4) @ self.input_matrix.T
               - self.bias(lean_rad, zeta_dot, gravity=gravity, friction=friction))
        return np.linalg.solve(m, rhs[:, :, None])[:, :, 0]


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


@dataclasses.dataclass(frozen=True, eq=False)
class ModelSamples:
    """Robot states, wheel torques and the flat map's residual at N samples."""

    x_m: np.ndarray
    """(N,) base (axle centre) x, world frame (m)."""
    y_m: np.ndarray
    """(N,) base y, world frame (m)."""
    yaw_rad: np.ndarray
    """(N,) yaw φ = S3, unwrapped (rad)."""
    lean_rad: np.ndarray
    """(N,) lean θp about y_b, positive toward +x_b (rad)."""
    vx_m_s: np.ndarray
    """(N,) base velocity along world x (m/s)."""
    vy_m_s: np.ndarray
    """(N,) base velocity along world y (m/s)."""
    yaw_rate_rad_s: np.ndarray
    """(N,) φ̇ (rad/s)."""
    lean_rate_rad_s: np.ndarray
    """(N,) θ̇p (rad/s)."""
    lean_accel_rad_s2: np.ndarray
    """(N,) θ̈p (rad/s²)."""
    velocity_body: np.ndarray
    """(N, 4) ζ̇_b = [v_xb (m/s), v_yb (m/s), φ̇ (rad/s), θ̇p (rad/s)], body frame."""
    accel_body: np.ndarray
    """(N, 4) ζ̈_b = [v̇_xb (m/s²), v̇_yb (m/s²), φ̈, θ̈p (rad/s²)], derivatives of the
    body-frame components."""
    torque_Nm: np.ndarray
    """(N, 4) wheel motor torques τ = H⁺(M_ζ ζ̈ + h_ζ), in the documented wheel order (N m)."""
    wheel_rate_rad_s: np.ndarray
    """(N, 4) wheel joint rates ψ̇ (relative to the axle link), wheel order (rad/s)."""
    residual_Nm: np.ndarray
    """(N,) unactuated residual wᵀ(M_ζ ζ̈ + h_ζ): the torque about the lean axis the
    flat map leaves unbalanced (N m, signed)."""
    residual_rel: np.ndarray
    """(N,) |residual_Nm| / residual_scale_Nm (dimensionless)."""
    residual_scale_Nm: float
    """The generalised-force scale: the largest Σ_j |w_j (M_ζ ζ̈ + h_ζ)_j| along the
    trajectory, i.e. the size of the torques the internal equation balances (N m);
    at least 1e-6 × D × 1 rad."""
    torque_limit_Nm: np.ndarray
    """(4,) motor torque limits, wheel order (N m)."""
    singularity_yaw_rate_rad_s: float
    """The model's flatness singularity sqrt(D/E) (rad/s)."""

    @property
    def n(self) -> int:
        return int(self.x_m.shape[0])

    def state_json(self) -> dict:
        """``samples.state`` of the JSON contract (NOTES.md §9): lists of floats."""
        return {
            "x": self.x_m.tolist(),
            "y": self.y_m.tolist(),
            "yaw": self.yaw_rad.tolist(),
            "lean": self.lean_rad.tolist(),
            "vx": self.vx_m_s.tolist(),
            "vy": self.vy_m_s.tolist(),
            "yaw_rate": self.yaw_rate_rad_s.tolist(),
            "lean_rate": self.lean_rate_rad_s.tolist(),
        }

    def torque_json(self) -> list[list[float]]:
        """``samples.torque``: N × 4 in wheel order."""
        return self.torque_Nm.tolist()

    def summary(self) -> dict:
        """Diagnostics: max |lean| (rad), max |torque| (N m) and whether a motor limit is
        exceeded, the flatness residual (max relative, and max N m), max |φ̇| as a
        fraction of the singularity, and the base's peak planar speed over the samples (m/s)."""
        if self.n == 0:
            return {"max_lean": 0.0, "max_torque": 0.0, "torque_limit_exceeded": False,
                    "flatness_residual": 0.0, "flatness_residual_Nm": 0.0,
                    "max_yaw_rate_singularity_ratio": 0.0, "max_base_speed": 0.0}
        max_abs_torque = np.max(np.abs(self.torque_Nm), axis=0)
        return {
            "max_lean": float(np.max(np.abs(self.lean_rad))),
            "max_torque": float(np.max(max_abs_torque)),
            "torque_limit_exceeded": bool(np.any(max_abs_torque > self.torque_limit_Nm)),
            "flatness_residual": float(np.max(self.residual_rel)),
            "flatness_residual_Nm": float(np.max(np.abs(self.residual_Nm))),
            "max_yaw_rate_singularity_ratio": float(
                np.max(np.abs(self.yaw_rate_rad_s)) / self.singularity_yaw_rate_rad_s),
            # the base, not the flat output: it swings ahead of S while the body leans
            "max_base_speed": float(np.max(np.hypot(self.vx_m_s, self.vy_m_s))),
        }


def evaluate_flat(flat: np.ndarray, constants: FlatModelConstants, dynamics: ReducedDynamics,
                  torque_limit_Nm: np.ndarray) -> ModelSamples:
    """The flat map at N samples.

    ``flat`` has shape (K, N, 3) with K ≥ 5: derivative orders 0..4 (more are ignored) of
    [S1, S2, S3] in the world frame (m, rad, per s^k). A single sample may be (K, 3).
    """
    flat = np.asarray(flat, dtype=float)
    if flat.ndim == 2:
        flat = flat[:, None, :]
    if flat.ndim != 3 or flat.shape[0] < 5 or flat.shape[2] != 3:
        raise ValueError(f"flat must have shape (>=5, N, 3), got {flat.shape}")
    c = constants
    phi = _Jet(flat[0:3, :, 2])
    omega = _Jet(flat[1:4, :, 2])
    cos_p, sin_p = _cos_sin(phi)
    s1, s2 = _Jet(flat[0:3, :, 0]), _Jet(flat[0:3, :, 1])
    s1d, s2d = _Jet(flat[1:4, :, 0]), _Jet(flat[1:4, :, 1])
    s1dd, s2dd = _Jet(flat[2:5, :, 0]), _Jet(flat[2:5, :, 1])
    a_n = cos_p * s1dd + sin_p * s2dd  # n·S̈
    v_perp = cos_p * s2d - sin_p * s1d  # n⊥·Ṡ
    num = a_n.scale(c.a_kg_m) + (omega * v_perp).scale(c.a_wheel_kg_m)
    den = (omega * omega).scale(-c.e_kg_m2)
    den.d[0] += c.d_Nm_per_rad
    theta = num / den
    lam_theta = theta.scale(c.lambda_m)
    px = s1 - lam_theta * cos_p
    py = s2 - lam_theta * sin_p
    cp, sp = cos_p.d[0], sin_p.d[0]
    yaw_rate = flat[1, :, 2]
    vxb = cp * px.d[1] + sp * py.d[1]
    vyb = -sp * px.d[1] + cp * py.d[1]
    axb = cp * px.d[2] + sp * py.d[2] + yaw_rate * vyb
    ayb = -sp * px.d[2] + cp * py.d[2] - yaw_rate * vxb
    zeta_dot = np.stack([vxb, vyb, yaw_rate, theta.d[1]], axis=1)
    zeta_ddot = np.stack([axb, ayb, flat[2, :, 2], theta.d[2]], axis=1)
    lean = theta.d[0]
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
        x_m=px.d[0], y_m=py.d[0], yaw_rad=flat[0, :, 2].copy(), lean_rad=lean,
        vx_m_s=px.d[1], vy_m_s=py.d[1], yaw_rate_rad_s=yaw_rate.copy(),
        lean_rate_rad_s=theta.d[1], lean_accel_rad_s2=theta.d[2],
        velocity_body=zeta_dot, accel_body=zeta_ddot, torque_Nm=torque,
        wheel_rate_rad_s=zeta_dot @ dynamics.wheel_rate_map.T,
        residual_Nm=residual, residual_rel=rel, residual_scale_Nm=scale,
        torque_limit_Nm=np.asarray(torque_limit_Nm, dtype=float),
        singularity_yaw_rate_rad_s=c.singularity_yaw_rate_rad_s)
