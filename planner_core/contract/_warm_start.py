"""The warm start one plan hands the next (JSON ``warm_start`` / ``previous``)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .._errors import FieldError, RequestError
from ._validate import contract_errors

WARM_START_VERSION = 1
"""``version`` of the warm-start object."""


@dataclasses.dataclass(frozen=True)
class WarmStart:
    """What one plan hands the next: JSON ``previous`` in a request, ``warm_start`` in a
    response (send the previous response, or just its ``warm_start``, back as ``previous``).

    A warm start is a hint, never a constraint: one from a plan with another segment count
    or speed-limit kind is ignored (with a warning), and a stale one costs iterations only.
    """

    n_segments: int
    """Waypoint segments of the plan it came from."""
    speed_limit: str
    """``options.speed_limit`` it was allocated with (``per_axis`` or ``isotropic``)."""
    allocation_x: np.ndarray
    """IPOPT's primal solution of the time allocation (layout of ``planner_core.allocation``)."""
    allocation_lam_x: np.ndarray
    """Bound multipliers."""
    allocation_lam_g: np.ndarray
    """Constraint multipliers."""
    pieces_per_axis: tuple[int, int, int]
    """Polynomial pieces per flat axis."""
    certified_sides: tuple[tuple[tuple[int, int], ...], ...]
    """Per flat axis, the (piece, side) pairs that carried a velocity certificate (side +1:
    v ≤ limit, −1: v ≥ −limit): the next plan's first active set."""

    # duck-typed as an Allocation warm start
    @property
    def x(self) -> np.ndarray:
        return self.allocation_x

    @property
    def lam_x(self) -> np.ndarray:
        return self.allocation_lam_x

    @property
    def lam_g(self) -> np.ndarray:
        return self.allocation_lam_g

    def to_json(self) -> dict:
        return {
            "version": WARM_START_VERSION,
            "n_segments": self.n_segments,
            "speed_limit": self.speed_limit,
            "allocation": {
                "x": self.allocation_x.tolist(),
                "lam_x": self.allocation_lam_x.tolist(),
                "lam_g": self.allocation_lam_g.tolist(),
            },
            "pieces_per_axis": list(self.pieces_per_axis),
            "certified_sides": [[list(p) for p in ax] for ax in self.certified_sides],
        }

    @classmethod
    def from_json(cls, data: Any, pointer: str = "/previous") -> WarmStart:
        """Parse a ``warm_start`` object (or a whole response that carries one)."""
        data, pointer = _unwrap_response(data, pointer)
        errors = contract_errors("WarmStart", data, pointer=pointer)
        if errors:
            raise RequestError(_summary(errors), errors)
        return _build_warm_start(data)



def _unwrap_response(data: Any, pointer: str = "/previous") -> tuple[Any, str]:
    """A warm start, or a whole previous response that carries one."""
    if isinstance(data, Mapping) and "warm_start" in data and "allocation" not in data:
        return data["warm_start"], f"{pointer}/warm_start"
    return data, pointer


def _build_warm_start(data: Mapping) -> WarmStart:
    alloc = data["allocation"]
    ppa = data["pieces_per_axis"]
    return WarmStart(
        int(data["n_segments"]), str(data["speed_limit"]),
        np.asarray(alloc["x"], float), np.asarray(alloc["lam_x"], float), np.asarray(alloc["lam_g"], float),
        (int(ppa[0]), int(ppa[1]), int(ppa[2])),
        tuple(tuple((int(q[0]), int(q[1])) for q in ax) for ax in data["certified_sides"]),
    )



def _summary(errors: Sequence[FieldError]) -> str:
    first = errors[0]
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    where = first.pointer or "the request"
    return f"{where} {first.message}{more}"
