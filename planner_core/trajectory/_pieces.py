"""The piece structure of each flat output: per waypoint segment, nonic–cubic–nonic pieces
from the time allocation's trapezoid phases (paper §VI), tiny ones merged away."""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class AxisPieces:
    """The piece structure of one flat output."""

    durations_s: np.ndarray
    """(n,) piece durations, seconds."""
    degrees: tuple[int, ...]
    """Polynomial degree per piece (9: nonic, 3: cubic)."""
    segment: np.ndarray
    """(n,) index of the waypoint segment each piece belongs to."""
    accel_sign: np.ndarray
    """(n,) sign of the time allocation's acceleration on each piece (0: none/unknown)."""

    @property
    def n(self) -> int:
        return len(self.degrees)




def axis_pieces(alloc, a: int, stretch: float, a_max: float, settings) -> AxisPieces:
    """Axis ``a``'s pieces from an :class:`~planner_core.allocation.Allocation` whose segment
    durations are multiplied by ``stretch`` (``a_max``: the allocation's acceleration, for the
    monotone signs; ``settings``: a :class:`~planner_core.PlannerSettings`)."""
    durs, degs, segs, signs = [], [], [], []
    n_seg = len(alloc.segment_durations_s)
    for j in range(n_seg):
        T = alloc.segment_durations_s[j] * stretch
        ph = np.maximum(alloc.phase_durations_s[a, j], 0.0)
        ph = ph / ph.sum() * T if ph.sum() > 0 else np.array([0.5 * T, 0.0, 0.5 * T])
        acc = alloc.phase_accel[a, j]
        sgn = [int(np.sign(x)) if abs(x) > settings.sign_threshold * a_max else 0 for x in acc]
        pieces = [[ph[0], 9, sgn[0]], [ph[1], 3, 0], [ph[2], 9, sgn[1]]]
        first_overall, last_overall = j == 0, j == n_seg - 1
        tiny = min(settings.min_piece_fraction * T, settings.min_piece_cap_s)
        # the cruise piece goes first if short
        if pieces[1][0] < tiny:
            share = pieces[1][0] / 2
            pieces[0][0] += share
            pieces[2][0] += share
            pieces[1][0] = 0.0
        for k in (0, 2):
            if pieces[k][0] >= tiny or pieces[k][0] == 0.0:
                continue
            at_boundary = (k == 0 and first_overall) or (k == 2 and last_overall)
            if pieces[1][0] > 0 and not at_boundary:
                pieces[1][0] += pieces[k][0]  # the cruise absorbs it
                pieces[k][0] = 0.0
            else:
                other = 2 - k
                if pieces[1][0] > 0:  # a boundary nonic must stay: it absorbs the cruise
                    pieces[k][0] += pieces[1][0]
                    pieces[1][0] = 0.0
                    pieces[k][2] = 0
                elif pieces[other][0] > 0:
                    pieces[other][0] += pieces[k][0]
                    pieces[other][2] = 0
                    pieces[k][0] = 0.0
        kept = [p for p in pieces if p[0] > 0]
        if (kept and kept[0][1] == 3 and first_overall) or (kept and kept[-1][1] == 3 and last_overall):
            kept = [[T, 9, 0]]
        for d, deg, s in kept:
            durs.append(d)
            degs.append(deg)
            segs.append(j)
            signs.append(s)
    return AxisPieces(np.array(durs), tuple(degs), np.array(segs), np.array(signs))


def single_nonic_pieces(T: np.ndarray) -> AxisPieces:
    """One nonic per segment of durations T (the unconstrained mode)."""
    n = len(T)
    return AxisPieces(np.asarray(T, float), (9,) * n, np.arange(n), np.zeros(n, dtype=int))


def breaks(pieces: AxisPieces) -> np.ndarray:
    """(n + 1,) piece boundaries from t = 0, s."""
    return np.concatenate([[0.0], np.cumsum(pieces.durations_s)])
