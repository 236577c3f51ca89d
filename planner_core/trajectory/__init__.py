"""Polynomial trajectories: bases on [0, 1], derivative and Hermite rows, piecewise
polynomials with exact extrema (one root finder), the piece structure, and the
unconstrained closed form (paper §III)."""

from ._basis import (
    BASES,
    Basis,
    BernsteinBasis,
    ChebyshevBasis,
    MonomialBasis,
    gram_to_monomial,
    triu_colmajor,
)
from ._hermite import crackle_gram, deriv_coeff_matrix, deriv_rows, hermite_inverse, sample_rows
from ._pieces import AxisPieces, axis_pieces, breaks, single_nonic_pieces
from ._polynomial import (
    MAX_DERIVATIVE,
    PiecewisePolynomial,
    Trajectory,
    batch_abs_max,
    batch_extrema,
    batch_extrema_at,
    max_planar_norm,
    taylor_shift,
)

__all__ = [
    "BASES",
    "MAX_DERIVATIVE",
    "AxisPieces",
    "Basis",
    "BernsteinBasis",
    "ChebyshevBasis",
    "MonomialBasis",
    "PiecewisePolynomial",
    "Trajectory",
    "axis_pieces",
    "batch_abs_max",
    "batch_extrema",
    "batch_extrema_at",
    "breaks",
    "crackle_gram",
    "deriv_coeff_matrix",
    "deriv_rows",
    "gram_to_monomial",
    "hermite_inverse",
    "max_planar_norm",
    "sample_rows",
    "single_nonic_pieces",
    "taylor_shift",
    "triu_colmajor",
]
