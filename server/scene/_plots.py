"""The plots panel: uPlot charts of the plan on screen against its limits, with a playback
cursor."""

from __future__ import annotations

from typing import Any

import numpy as np
import viser

from ._view import PlanView


class Plots:
    """The four uPlot charts (speed, yaw_rate, lean, torque) in the current GUI folder."""

    def __init__(self, gui: viser.GuiApi) -> None:
        z = np.zeros(2)
        t = np.array([0.0, 1.0])
        cursor = {"label": "now", "stroke": "#000000", "width": 1.5, "dash": [4, 4]}

        def lim(label: str) -> dict:
            return {"label": label, "stroke": "#d62728", "width": 1, "dash": [6, 4]}

        self.handles: dict[str, Any] = {
            "speed": gui.add_uplot(
                (t, z, z, z, z, z),
                (
                    {"label": "t (s)"},
                    {"label": "Ṡ1 (m/s)", "stroke": "#1f77b4", "width": 2},
                    {"label": "Ṡ2 (m/s)", "stroke": "#2ca02c", "width": 2},
                    lim("+speed"),
                    lim("−speed"),
                    cursor,
                ),
                title="Flat speed per axis vs ±limit",
                aspect=1.6,
            ),
            "yaw_rate": gui.add_uplot(
                (t, z, z, z, z),
                (
                    {"label": "t (s)"},
                    {"label": "Ṡ3 (rad/s)", "stroke": "#9467bd", "width": 2},
                    lim("+yaw rate"),
                    lim("−yaw rate"),
                    cursor,
                ),
                title="Yaw rate vs ±limit",
                aspect=1.6,
            ),
            "lean": gui.add_uplot(
                (t, z, z),
                (
                    {"label": "t (s)"},
                    {"label": "lean (deg)", "stroke": "#ff7f0e", "width": 2},
                    cursor,
                ),
                title="Lean θp",
                aspect=1.6,
            ),
            "torque": gui.add_uplot(
                (t, z, z, z, z, z, z, z),
                (
                    {"label": "t (s)"},
                    *(
                        {"label": f"τ{i} (N·m)", "stroke": c, "width": 1.5}
                        for i, c in enumerate(("#1f77b4", "#2ca02c", "#9467bd", "#8c564b"))
                    ),
                    lim("+motor limit"),
                    lim("−motor limit"),
                    cursor,
                ),
                title="Wheel torques vs motor limits",
                aspect=1.6,
            ),
        }
        self._base: dict[str, tuple[np.ndarray, ...]] | None = None

    def data(self, name: str) -> tuple[np.ndarray, ...]:
        """The data currently in plot ``name``."""
        return tuple(np.asarray(a) for a in self.handles[name].data)

    def set_plan(self, view: PlanView, limits: dict, torque_limits_Nm: tuple[float, ...], t_now: float) -> None:
        self._base = view.plot_series(limits, torque_limits_Nm)
        self.set_cursor(t_now)

    def set_cursor(self, t_now: float) -> None:
        base = self._base
        if base is None:
            return
        for name, series in base.items():
            t = series[0]
            k = int(np.searchsorted(t, t_now))
            ys = [np.interp(t_now, t, s) for s in series[1:]]
            finite = np.concatenate([s[np.isfinite(s)] for s in series[1:]] + [np.zeros(1)])
            lo, hi = float(finite.min()), float(finite.max())
            t2 = np.insert(t, [k, k], [t_now, t_now])
            cols = [np.insert(s, [k, k], [y, y]) for s, y in zip(series[1:], ys, strict=True)]
            cursor = np.full(len(t2), np.nan)
            cursor[k], cursor[k + 1] = lo, hi
            self.handles[name].data = (t2, *cols, cursor)
