"""Typed outcomes of a plan: a status enum and the exceptions that carry it.

Expected outcomes (a bad request, an infeasible request, a solver that gives up) are
never ``None`` and never a bare traceback: each is a :class:`PlanError` subclass with a
:class:`PlanStatus`, a human-readable ``detail`` and a list of :class:`FieldError` that
point (RFC 6901 JSON pointers) at the request fields responsible.
"""

from __future__ import annotations

import dataclasses
import enum


class PlanStatus(str, enum.Enum):
    """Shared outcome codes. Every solver backend maps its own status codes onto these."""

    OK = "ok"
    """A plan was produced (and, for a constrained mode, certified)."""
    INVALID_REQUEST = "invalid_request"
    """The request is malformed or out of range; nothing was solved."""
    INFEASIBLE = "infeasible"
    """The request is well formed but no plan meets its limits."""
    SOLVER_FAILED = "solver_failed"
    """A solver stopped without an optimal answer (iteration limit, numerical trouble,
    an inaccurate solution, or a result that failed certification)."""
    DEADLINE = "deadline"
    """The plan did not finish within its time budget."""


@dataclasses.dataclass(frozen=True)
class FieldError:
    """One problem with one request field."""

    pointer: str
    """RFC 6901 JSON pointer into the request, e.g. ``/waypoints/2/x``."""
    message: str
    """What is wrong with the value, for a person."""

    def to_json(self) -> dict:
        return {"pointer": self.pointer, "message": self.message}


class PlanError(Exception):
    """Base class of every expected planning failure."""

    status: PlanStatus = PlanStatus.SOLVER_FAILED
    title: str = "planning failed"

    def __init__(self, detail: str, errors: list[FieldError] | tuple[FieldError, ...] = ()):
        super().__init__(detail)
        self.detail = detail
        self.errors: tuple[FieldError, ...] = tuple(errors)

    def to_json(self) -> dict:
        """The error as the body of an RFC 9457 problem document (without ``status``)."""
        return {
            "type": f"urn:cmd-planner:{self.status.value}",
            "title": self.title,
            "detail": self.detail,
            "errors": [e.to_json() for e in self.errors],
            "plan_status": self.status.value,
        }

    def __str__(self) -> str:
        if not self.errors:
            return self.detail
        fields = "; ".join(f"{e.pointer}: {e.message}" for e in self.errors)
        return f"{self.detail} ({fields})"


class RequestError(PlanError):
    """The request is malformed: a field is missing, of the wrong type, or out of range."""

    status = PlanStatus.INVALID_REQUEST
    title = "invalid request"


class InfeasibleError(PlanError):
    """No trajectory meets the request's limits; ``errors`` name the limit or waypoint."""

    status = PlanStatus.INFEASIBLE
    title = "infeasible request"


class SolverError(PlanError):
    """A numerical solver did not return an optimal, certified answer."""

    status = PlanStatus.SOLVER_FAILED
    title = "solver failed"

    def __init__(
        self,
        detail: str,
        errors: list[FieldError] | tuple[FieldError, ...] = (),
        *,
        solver: str = "",
        solver_status: str = "",
    ):
        super().__init__(detail, errors)
        self.solver = solver
        self.solver_status = solver_status

    def to_json(self) -> dict:
        out = super().to_json()
        out["solver"] = self.solver
        out["solver_status"] = self.solver_status
        return out


class DeadlineError(PlanError):
    """The plan did not finish within its time budget."""

    status = PlanStatus.DEADLINE
    title = "deadline exceeded"
