"""The per-axis SOS program (paper §V): a conic builder and its backends, nonnegativity
certificates, the axis program, the active-set driver and the isotropic planar program."""

from ._active_set import AxisSolution, is_stationary, raise_for, solve_axis, solve_optimal
from ._axis_program import (
    ALL_PIECES,
    MARGIN,
    RELAXATION_SAMPLES,
    AllPieces,
    AxisVariables,
    PieceSet,
    Sides,
    build_axis,
    extract_axis,
    monotone_piece,
    polish_equalities,
)
from ._certificates import (
    PieceConstraint,
    add_nonneg_poly,
    certificate_matrices,
    nonneg_certificate,
)
from ._conic import (
    BACKENDS,
    ClarabelBackend,
    ConicBackend,
    ConicBuilder,
    ConicSolution,
    ConicStatus,
    CvxpyBackend,
    map_clarabel_status,
)
from ._layout import (
    AxisPrep,
    AxisProblem,
    axis_scale,
    prepare_axis,
    reweighted,
    unconstrained_coeffs,
)
from ._planar import PlanarSolution, solve_planar

__all__ = [
    "ALL_PIECES",
    "BACKENDS",
    "MARGIN",
    "RELAXATION_SAMPLES",
    "AllPieces",
    "AxisPrep",
    "AxisProblem",
    "AxisSolution",
    "AxisVariables",
    "ClarabelBackend",
    "ConicBackend",
    "ConicBuilder",
    "ConicSolution",
    "ConicStatus",
    "CvxpyBackend",
    "PieceConstraint",
    "PieceSet",
    "PlanarSolution",
    "Sides",
    "add_nonneg_poly",
    "axis_scale",
    "build_axis",
    "certificate_matrices",
    "extract_axis",
    "is_stationary",
    "map_clarabel_status",
    "monotone_piece",
    "nonneg_certificate",
    "polish_equalities",
    "prepare_axis",
    "raise_for",
    "reweighted",
    "solve_axis",
    "solve_optimal",
    "solve_planar",
    "unconstrained_coeffs",
]
