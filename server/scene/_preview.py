"""The live preview while a waypoint is dragged: the closed-form plan (mode "none", the
unconstrained QP) at the durations of the plan on screen, drawn as a provisional path.
It costs a few milliseconds, so it follows the gizmo at the drag's own rate (capped at
:data:`PREVIEW_RATE_HZ`); the certified plan replaces it after release. No viser here."""

from __future__ import annotations

import threading
import time
import traceback
from collections.abc import Callable

import numpy as np

import planner_core as pc

PREVIEW_RATE_HZ = 30.0
"""At most this many previews a second (above the 20 Hz a drag needs to look live)."""


class Previewer:
    """One thread; the newest request wins. ``on_path(xy)`` gets the flat path (K, 2)."""

    def __init__(
        self, on_path: Callable[[np.ndarray], None], plan_fn: Callable[[dict], object] = pc.plan
    ) -> None:
        self._on_path = on_path
        self._plan = plan_fn
        self._cv = threading.Condition()
        self._pending: dict | None = None
        self._stopped = False
        self.previews = 0
        """Previews drawn."""
        self.last_preview_s: float | None = None
        """Seconds the last preview took to plan and draw."""
        self._thread = threading.Thread(target=self._run, name="scene-preview", daemon=True)
        self._thread.start()

    def submit(self, request: dict) -> None:
        with self._cv:
            self._pending = request
            self._cv.notify_all()

    def cancel(self) -> None:
        with self._cv:
            self._pending = None

    def stop(self) -> None:
        with self._cv:
            self._stopped = True
            self._cv.notify_all()
        self._thread.join(timeout=5.0)

    def _run(self) -> None:
        period = 1.0 / PREVIEW_RATE_HZ
        while True:
            with self._cv:
                while self._pending is None and not self._stopped:
                    self._cv.wait()
                if self._stopped:
                    return
                req, self._pending = self._pending, None
            t0 = time.perf_counter()
            try:
                result = self._plan(req)
                ts = np.linspace(0.0, float(result.duration), 200)
                xy = np.asarray(result.trajectory.at_time(ts, 0))[:, :2]
                self._on_path(xy)
                self.previews += 1
            except pc.PlanError:
                pass  # a preview that cannot be planned is simply not drawn
            except Exception:
                traceback.print_exc()
            self.last_preview_s = time.perf_counter() - t0
            time.sleep(max(0.0, period - self.last_preview_s))


def preview_request(request: dict, durations_s: np.ndarray | None) -> dict:
    """The closed-form variant of ``request``: mode "none" at fixed durations (the plan on
    screen's, when the waypoint count is unchanged)."""
    opts = {
        k: v
        for k, v in (request.get("options") or {}).items()
        if k not in ("velocity_constraint", "durations", "sample_rate")
    }
    opts["velocity_constraint"] = "none"
    n = len(request["waypoints"])
    if durations_s is not None and len(durations_s) == n - 1 and np.all(durations_s > 0):
        opts["durations"] = [float(d) for d in durations_s]
    return {**request, "options": opts}
