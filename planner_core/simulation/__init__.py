"""Closed-loop tracking in simulation (paper §VII): TVLQR on the full reduced model."""

from ._options import SimulationOptions
from ._plant import integrate, kinetic_energy
from ._simulate import STATE_NAMES, SimulationResult, SimulationStatus, simulate
from ._tvlqr import (
    DEFAULT_Q_DIAG,
    PAPER_Q_DIAG,
    PAPER_R_DIAG,
    discretize_zoh,
    linearize,
    riccati_gains,
    tvlqr_gains,
)

__all__ = [
    "DEFAULT_Q_DIAG",
    "PAPER_Q_DIAG",
    "PAPER_R_DIAG",
    "STATE_NAMES",
    "SimulationOptions",
    "SimulationResult",
    "SimulationStatus",
    "discretize_zoh",
    "integrate",
    "kinetic_energy",
    "linearize",
    "riccati_gains",
    "simulate",
    "tvlqr_gains",
]
