"""The flat map of NOTES.md §2, vectorised over samples: flat-output derivatives to the
full state ζ, ζ̇, ζ̈, the wheel torques and the unactuated residual.

Pure numpy and scipy (no pinocchio): :class:`ReducedDynamics` holds the reduced model as
exact trigonometric polynomials in the lean, whose coefficients ``planner_core._model``
extracts from pinocchio (and verifies against it). The first-order lean and its
derivatives come from forward-mode jets (truncated Taylor arithmetic): exact chain rule, no
finite differences.

Two maps (see :func:`evaluate_flat`):

- **first order** (pointwise, NOTES §2): θp = (A n·S̈ + A_w φ̇ n⊥·Ṡ) / (D − E φ̇²). Exact
  for the linearised internal equation; the full model's internal equation is left with a
  residual that grows with the lean (mostly the θp² θ̈p term, whose coefficient
  wᵀM_ζ(θp)·[−λ, 0, 0, 1] = (1 − cos θp)·m l (λ − r) vanishes only at upright).
- **full** (given the sample times): the lean solves the full model's internal equation
  wᵀ(M_ζ(θp) ζ̈_b + h_ζ(θp, ζ̇_b)) = 0 along the samples, with S1, S2, S3 unchanged. It is
  a second-order ODE in θp (ζ̇_b and ζ̈_b depend on θp, θ̇p, θ̈p through p = S − λθp n),
  solved for the correction δ = θp − θp,first-order by Newton's method on the
  finite-difference discretisation (a tridiagonal system per iteration).

Conventions (NOTES.md §1): ζ = [x, y, φ, θp]; the *body-frame* velocity vector is
ζ̇_b = [v_xb, v_yb, φ̇, θ̇p] and ζ̈_b = [v̇_xb, v̇_yb, φ̈, θ̈p] its time derivative (of the
body-frame components, as pinocchio's planar joint uses). The reduced dynamics read
M_ζ(θp) ζ̈_b + h_ζ(θp, ζ̇_b) = H τ.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import scipy.linalg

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
        # The internal row w projected onto the model: wᵀM_ζ = Σ_b basis_b m_b, and
        # wᵀh_ζ = Σ_b basis_b (g_b + ζ̇ᵀ Q_b ζ̇) (+ wᵀ F ζ̇, zero since wᵀH = 0).
        w = self.internal_row
        quad = np.zeros((N_TRIG, 4, 4))
        w_bias = self.bias_coeffs @ w  # (5, 11)
        for f, (j, k) in enumerate(_PAIRS, start=1):
            quad[:, j, k] += 0.5 * w_bias[:, f]
            quad[:, k, j] += 0.5 * w_bias[:, f]
        object.__setattr__(self, "_w_mass", np.einsum("i,bij->bj", w, self.mass_coeffs))
        object.__setattr__(self, "_w_gravity", w_bias[:, 0].copy())
        object.__setattr__(self, "_w_quad_flat", np.ascontiguousarray(  # a slow matmul otherwise
            quad.transpose(2, 0, 1).reshape(4, N_TRIG * 4)))
        object.__setattr__(self, "_w_friction", w @ self._friction_matrix)  # type: ignore[attr-defined]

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

    def internal_jacobian(self, lean_rad: np.ndarray, zeta_dot: np.ndarray,
                          zeta_ddot: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The internal (unactuated) equation r = wᵀ(M_ζ ζ̈_b + h_ζ) per sample (N m) and
        its partial derivatives: ∂r/∂θp at fixed ζ̇_b, ζ̈_b (N,), ∂r/∂ζ̇_b (N, 4) and
        ∂r/∂ζ̈_b (N, 4) (= wᵀM_ζ). Exact: r is trigonometric in θp, quadratic in ζ̇_b and
        linear in ζ̈_b."""
        lean = np.asarray(lean_rad, dtype=float).reshape(-1)
        zd = np.asarray(zeta_dot, dtype=float).reshape(-1, 4)
        zdd = np.asarray(zeta_ddot, dtype=float).reshape(-1, 4)
        basis = trig_basis(lean)
        dbasis = trig_basis_derivative(lean)
        qz = (zd @ self._w_quad_flat).reshape(-1, N_TRIG, 4)  # Q_b ζ̇  # type: ignore[attr-defined]
        per_basis = (zdd @ self._w_mass.T + self._w_gravity  # type: ignore[attr-defined]
                     + np.einsum("nbj,nj->nb", qz, zd))
        r = np.einsum("nb,nb->n", basis, per_basis) + zd @ self._w_friction  # type: ignore[attr-defined]
        dr_dlean = np.einsum("nb,nb->n", dbasis, per_basis)
        dr_dzd = 2.0 * np.einsum("nb,nbj->nj", basis, qz) + self._w_friction  # type: ignore[attr-defined]
        dr_dzdd = basis @ self._w_mass  # type: ignore[attr-defined]
        return r, dr_dlean, dr_dzd, dr_dzdd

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
    lean_map: str = "first_order"
    """How the lean was obtained: ``"first_order"`` (the pointwise map of NOTES §2) or
    ``"full"`` (the full model's internal equation solved along the sample times)."""
    lean_correction_rad: np.ndarray | None = None
    """(N,) θp minus the first-order lean (rad); None for the first-order map."""
    lean_newton_iterations: int = 0
    """Newton iterations of the full lean solve (0 for the first-order map)."""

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
        fraction of the singularity, the base's peak planar speed over the samples (m/s),
        which lean map made them (``lean_map``) and the full map's largest lean
        correction (rad; None for the first-order map)."""
        correction = (None if self.lean_correction_rad is None or self.n == 0
                      else float(np.max(np.abs(self.lean_correction_rad))))
        if self.n == 0:
            return {"max_lean": 0.0, "max_torque": 0.0, "torque_limit_exceeded": False,
                    "flatness_residual": 0.0, "flatness_residual_Nm": 0.0,
                    "max_yaw_rate_singularity_ratio": 0.0, "max_base_speed": 0.0,
                    "lean_map": self.lean_map, "max_lean_correction": correction}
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
            "lean_map": self.lean_map,
            "max_lean_correction": correction,
        }


    def limit_warnings(self, lean_limit_rad: float) -> list[str]:
        """What the robot cannot do of this plan, in words: a lean at or past the fall
        limit, a torque above a motor's limit (the flat outputs' limits do not bound either)."""
        out = []
        if self.n == 0:
            return out
        lean = float(np.max(np.abs(self.lean_rad)))
        if lean >= lean_limit_rad:
            out.append(
                f"the plan leans {lean:.3f} rad ({np.degrees(lean):.1f}°), at or beyond the fall limit "
                f"{lean_limit_rad:.3f} rad: the robot cannot follow it; lower limits.accel (the lean "
                "follows the acceleration) or set options.accel_limit = \"guaranteed\"")
        peak = np.max(np.abs(self.torque_Nm), axis=0)
        over = np.nonzero(peak > self.torque_limit_Nm)[0]
        if len(over):
            w = int(over[np.argmax(peak[over] / self.torque_limit_Nm[over])])
            out.append(
                f"the plan needs {peak[w]:.2f} N m on wheel {w}, above its motor limit "
                f"{self.torque_limit_Nm[w]:.2f} N m ({len(over)} of 4 wheels over): lower limits.accel "
                "or limits.speed, or set options.accel_limit = \"guaranteed\"")
        return out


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


def _apply_stencil(weights: np.ndarray, v: np.ndarray) -> np.ndarray:
    c = np.clip(np.arange(v.size), 1, v.size - 2)
    return weights[:, 0] * v[c - 1] + weights[:, 1] * v[c] + weights[:, 2] * v[c + 1]


def _solve_full_lean(dynamics: ReducedDynamics, fr: _FlatFrame, lam: float, t: np.ndarray,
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
    delta = np.zeros(n)
    for it in range(1, LEAN_NEWTON_MAX_ITERATIONS + 1):
        rate = rate0 + np.where(inner, _apply_stencil(d1, delta), 0.0)
        accel = accel0 + np.where(inner, _apply_stencil(d2, delta), 0.0)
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
            rate = rate0 + _apply_stencil(d1, delta)
            accel = accel0 + _apply_stencil(d2, delta)
            return lean, rate, accel, it
    return None


def evaluate_flat(flat: np.ndarray, constants: FlatModelConstants, dynamics: ReducedDynamics,
                  torque_limit_Nm: np.ndarray, t_s: np.ndarray | None = None) -> ModelSamples:
    """The flat map at N samples.

    ``flat`` has shape (K, N, 3) with K ≥ 5: derivative orders 0..4 (more are ignored) of
    [S1, S2, S3] in the world frame (m, rad, per s^k). A single sample may be (K, 3).

    Without ``t_s`` the lean is the first-order map of NOTES §2, pointwise. With ``t_s``,
    the (N,) strictly increasing sample times (s), and N ≥ 3, the lean solves the full
    model's internal equation along the samples (``lean_map="full"``): the flat outputs
    stay the plan, and the states, rates and torques are those the full nonlinear model
    needs to follow them (see :func:`_solve_full_lean`). The rates and accelerations of the
    lean's correction come from three-point differences, so their error is O(h²) in the
    sample spacing h (for the paper's scenarios at 100 Hz, a few mrad/s² in θ̈p).
    """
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
        solved = _solve_full_lean(dynamics, fr, lam, t_s, lean, lean_rate, lean_accel)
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
