"""The scene's replan thread (not the HTTP solver processes): latest edit wins.

Edits submit a request with an increasing generation number. One worker thread waits a
short debounce for the edits to settle, plans the newest request, and hands the outcome to
a callback only if no newer request arrived meanwhile (a superseded plan is discarded).
The GUI never waits for a plan.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable
from typing import Any


@dataclasses.dataclass(frozen=True)
class PlanOutcome:
    """What one planning job produced."""

    generation: int
    """The edit generation the request came from."""
    request: dict
    """The request, in the contract's form."""
    result: Any
    """The ``PlanResult`` on success, else None (then ``error`` is set)."""
    error: Exception | None
    """The ``PlanError`` (or unexpected exception) on failure."""
    submitted_at: float
    """``time.perf_counter()`` when the request was submitted."""
    finished_at: float
    """``time.perf_counter()`` when planning finished."""

    @property
    def ok(self) -> bool:
        return self.error is None


class Replanner:
    """Runs ``plan_fn(request)`` in one background thread, newest request first."""

    def __init__(
        self,
        plan_fn: Callable[[dict], Any],
        on_outcome: Callable[[PlanOutcome], None],
        *,
        debounce_s: float = 0.05,
    ) -> None:
        self._plan_fn = plan_fn
        self._on_outcome = on_outcome
        self._debounce_s = debounce_s
        self._cv = threading.Condition()
        self._pending: tuple[int, dict, float, float] | None = (
            None  # gen, request, submitted, debounce
        )
        self._latest_gen = 0
        self._busy = False
        self._stopped = False
        self.superseded = 0
        """Plans finished but discarded because a newer edit arrived."""
        self._thread = threading.Thread(target=self._run, name="scene-replan", daemon=True)
        self._thread.start()

    def submit(
        self, generation: int, request: dict, *, debounce: bool = True, debounce_s: float | None = None
    ) -> None:
        """Queue ``request``; it replaces any queued, not yet started one. ``debounce_s``
        overrides the default quiet time."""
        with self._cv:
            self._latest_gen = max(self._latest_gen, generation)
            self._pending = (
                generation,
                request,
                time.perf_counter(),
                (self._debounce_s if debounce_s is None else debounce_s) if debounce else 0.0,
            )
            self._cv.notify_all()

    def is_latest(self, generation: int) -> bool:
        with self._cv:
            return generation >= self._latest_gen

    def wait_idle(self, timeout: float = 30.0) -> bool:
        """Block until nothing is queued or running (for tests and benchmarks)."""
        deadline = time.monotonic() + timeout
        with self._cv:
            while self._pending is not None or self._busy:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(left)
        return True

    def stop(self) -> None:
        with self._cv:
            self._stopped = True
            self._cv.notify_all()
        self._thread.join(timeout=5.0)

    def _run(self) -> None:
        while True:
            with self._cv:
                while self._pending is None and not self._stopped:
                    self._cv.wait()
                if self._stopped:
                    return
                # Debounce: wait until the newest request has been quiet for debounce_s.
                while self._pending is not None and not self._stopped:
                    gen, req, t_sub, bounce = self._pending
                    left = t_sub + bounce - time.perf_counter()
                    if left <= 0:
                        break
                    self._cv.wait(left)
                if self._stopped:
                    return
                if self._pending is None:
                    continue
                gen, req, t_sub, _ = self._pending
                self._pending = None
                self._busy = True
            try:
                try:
                    result, error = self._plan_fn(req), None
                except Exception as exc:  # a PlanError, or a bug: reported, never raised into viser
                    result, error = None, exc
                outcome = PlanOutcome(gen, req, result, error, t_sub, time.perf_counter())
                if self.is_latest(gen):
                    try:
                        self._on_outcome(outcome)
                    except Exception:  # keep the worker alive whatever the drawing does
                        import traceback

                        traceback.print_exc()
                else:
                    self.superseded += 1
            finally:
                with self._cv:
                    self._busy = False
                    self._cv.notify_all()
