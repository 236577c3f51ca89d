"""The plots panel: uPlot charts of the plan on screen against the limits, with a time axis
in seconds, a playback cursor and the over-limit stretch in magenta.

Every series is finite: viser 1.1.1's uPlot blanks a whole chart if any series holds a NaN
(its range computation propagates it). So the cursor is not a NaN-padded series: it runs
under the first curve (drawn first, so hidden) and leaves it only for a vertical spike at
the playback time; the over-limit series run under the ±limit lines (drawn last, wider)
and leave them only where a curve is over the limit.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import viser

from ._limits import PlotSeries

PLOT_NAMES = ("speed", "yaw_rate", "lean", "torque", "wheel_speed")
"""The charts, in panel order."""

COLOUR_LIMIT = "#d62728"
COLOUR_OVER = "#ff00ff"
COLOUR_CURSOR = "#000000"


def _series_specs(ps: PlotSeries) -> tuple[dict, ...]:
    specs: list[dict] = [
        {"label": "t (s)"},
        {"label": "now", "stroke": COLOUR_CURSOR, "width": 1.5},
    ]
    specs += [{"label": f"{lab} ({ps.unit})", "stroke": c, "width": 2} for lab, c, _ in ps.curves]
    if ps.limit is not None:
        specs += [
            {"label": "over limit", "stroke": COLOUR_OVER, "width": 4},
            {"label": "over limit (−)", "stroke": COLOUR_OVER, "width": 4},
            {"label": "+limit", "stroke": COLOUR_LIMIT, "width": 5},
            {"label": "−limit", "stroke": COLOUR_LIMIT, "width": 5},
        ]
    return tuple(specs)


def chart_data(ps: PlotSeries, t_now: float) -> tuple[np.ndarray, ...]:
    """The uPlot data of one chart at playback time ``t_now``: (t, cursor, curves...,
    [over+, over−, +limit, −limit]), all finite and of equal length."""
    t = ps.t_s
    curves = [y for _, _, y in ps.curves]
    cols = list(curves)
    if ps.limit is not None:
        e = ps.extreme
        cols += [
            np.where(e > ps.limit, e, ps.limit),
            np.where(e < -ps.limit, e, -ps.limit),
            np.full(len(t), ps.limit),
            np.full(len(t), -ps.limit),
        ]
    allv = np.concatenate(cols)
    lo, hi = float(allv.min()), float(allv.max())
    t_now = float(min(max(t_now, t[0]), t[-1]))
    k = int(np.searchsorted(t, t_now))
    t2 = np.insert(t, [k] * 4, [t_now] * 4)
    out = [np.insert(c, [k] * 4, [float(np.interp(t_now, t, c))] * 4) for c in cols]
    y0 = out[0][k]
    cursor = out[0].copy()
    cursor[k : k + 4] = (y0, hi, lo, y0)
    return (t2, cursor, *out)


class Plots:
    """The uPlot charts in the current GUI folder."""

    def __init__(self, gui: viser.GuiApi, empty: dict[str, PlotSeries]) -> None:
        self._gui = gui
        self.handles: dict[str, Any] = {}
        self._series: dict[str, PlotSeries] = {}
        self._specs: dict[str, tuple[dict, ...]] = {}
        for name in PLOT_NAMES:
            self._add(name, empty[name], 0.0)

    def _add(self, name: str, ps: PlotSeries, t_now: float) -> None:
        specs = _series_specs(ps)
        self.handles[name] = self._gui.add_uplot(
            chart_data(ps, t_now),
            specs,
            title=ps.title,
            scales={"x": {"time": False}},
            aspect=1.8,
        )
        self._specs[name] = specs
        self._series[name] = ps

    def data(self, name: str) -> tuple[np.ndarray, ...]:
        """The data currently in plot ``name``."""
        return tuple(np.asarray(a) for a in self.handles[name].data)

    def labels(self, name: str) -> tuple[str, ...]:
        """The series labels of plot ``name`` (the x axis first)."""
        return tuple(s["label"] for s in self._specs[name])

    def title(self, name: str) -> str:
        return str(self.handles[name].title)

    def set_plan(self, series: dict[str, PlotSeries], t_now: float) -> None:
        for name in PLOT_NAMES:
            ps = series[name]
            h = self.handles[name]
            self._series[name] = ps
            h.data = chart_data(ps, t_now)
            if h.title != ps.title:
                h.title = ps.title

    def set_cursor(self, t_now: float) -> None:
        for name, ps in self._series.items():
            self.handles[name].data = chart_data(ps, t_now)
