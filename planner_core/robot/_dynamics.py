"""The reduced 4-DOF model in closed form (docs/conventions.md §2), pure numpy.

:class:`ReducedDynamics` holds ``M_ζ(θp) ζ̈_b + h_ζ(θp, ζ̇_b) = H τ`` as exact trigonometric
polynomials in the lean, whose coefficients :mod:`planner_core.robot._model` extracts from
pinocchio (and verifies against it); :class:`FlatModelConstants` are the linearised
internal equation's constants. ζ̇_b = [v_xb, v_yb, φ̇, θ̇p] is the body-frame velocity.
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
    """Constants of the linearised internal dynamics (docs/conventions.md §2), computed numerically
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
    the coefficients are extracted from pinocchio by ``planner_core.robot._model`` and checked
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
        dbasis = np.zeros_like(basis)  # trig_basis_derivative, its cos θ and sin θ taken from basis
        dbasis[:, 1] = -basis[:, 2]
        dbasis[:, 2] = basis[:, 1]
        dbasis[:, 3] = -2.0 * np.sin(2 * lean)
        dbasis[:, 4] = 2.0 * np.cos(2 * lean)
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
