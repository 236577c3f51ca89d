"""Piecewise polynomials in time, and the three-axis flat-output trajectory.

Coefficients are ascending powers of ``(t − t0)`` with ``t`` in seconds (the JSON
contract's ``flat.pieces``). Extrema are found exactly, from the real roots of the
derivative on each piece, not by sampling.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

MAX_DERIVATIVE = 5
"""Highest derivative order :meth:`PiecewisePolynomial.at_time` serves (crackle)."""


@dataclasses.dataclass(frozen=True)
class PiecewisePolynomial:
    """One flat output as polynomial pieces covering ``[breaks[0], breaks[-1]]`` without gaps."""

    breaks: np.ndarray
    """(n + 1,) piece boundaries, seconds, strictly increasing, ``breaks[0] = 0``."""
    coeffs: np.ndarray
    """(n, d + 1) coefficients per piece, ascending powers of ``(t − breaks[i])`` in seconds,
    padded with zeros to the highest degree d."""
    degrees: tuple[int, ...]
    """The true degree of each piece (9 for a nonic, 3 for a cubic)."""
    _abs_peaks: dict = dataclasses.field(default_factory=dict, init=False, repr=False, compare=False)
    """Memo of :func:`piece_abs_peaks`: derivative order → (n,) exact max |p^(k)| per piece."""

    @property
    def duration(self) -> float:
        return float(self.breaks[-1] - self.breaks[0])

    @property
    def n_pieces(self) -> int:
        return len(self.degrees)

    def derivative_coeffs(self, k: int) -> np.ndarray:
        """(n, d + 1) coefficients of the k-th derivative (padded)."""
        c = self.coeffs
        d = c.shape[1]
        if k == 0:
            return c
        out = np.zeros_like(c)
        if k >= d:
            return out
        powers = np.arange(k, d)
        fall = np.ones(d - k)
        for j in range(k):
            fall = fall * (powers - j)
        out[:, : d - k] = c[:, k:] * fall
        return out

    def piece_index(self, t: np.ndarray) -> np.ndarray:
        idx = np.searchsorted(self.breaks, t, side="right") - 1
        return np.clip(idx, 0, self.n_pieces - 1)

    def at_time(self, t, derivative: int = 0) -> np.ndarray | float:
        """Value (or a derivative up to 5) at time(s) t; t is clamped to the duration."""
        if not 0 <= derivative <= MAX_DERIVATIVE:
            raise ValueError(f"derivative must be 0..{MAX_DERIVATIVE}")
        scalar = np.ndim(t) == 0
        tt = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), self.breaks[0], self.breaks[-1])
        idx = self.piece_index(tt)
        c = self.derivative_coeffs(derivative)[idx]
        dt = tt - self.breaks[idx]
        out = c[:, -1].copy()
        for j in range(c.shape[1] - 2, -1, -1):
            out = out * dt + c[:, j]
        return float(out[0]) if scalar else out

    def derivatives_at(self, t, orders: int) -> np.ndarray:
        """(orders, N): derivatives 0..orders−1 at times t (clamped), the same Horner steps as
        :meth:`at_time` on all orders at once (one piece lookup, one pass)."""
        if not 1 <= orders <= MAX_DERIVATIVE + 1:
            raise ValueError(f"orders must be 1..{MAX_DERIVATIVE + 1}")
        tt = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), self.breaks[0], self.breaks[-1])
        idx = self.piece_index(tt)
        # (d + 1, orders, N): the power index first, so each Horner step reads a contiguous slab
        c = np.ascontiguousarray(np.stack([self.derivative_coeffs(k) for k in range(orders)]).transpose(2, 0, 1))
        c = c[:, :, idx]
        dt = tt - self.breaks[idx]
        out = c[-1].copy()
        for j in range(c.shape[0] - 2, -1, -1):
            out = out * dt + c[j]
        return out

    def extrema(self, derivative: int = 0) -> tuple[float, float, float, float]:
        """Exact (min, t_min, max, t_max) of the given derivative over the whole duration (the
        root finder certification uses, :func:`batch_extrema_at`)."""
        lo, t_lo, hi, t_hi = batch_extrema_at(self.derivative_coeffs(derivative), np.diff(self.breaks))
        i_min, i_max = int(np.argmin(lo)), int(np.argmax(hi))
        return (float(lo[i_min]), float(self.breaks[i_min] + t_lo[i_min]),
                float(hi[i_max]), float(self.breaks[i_max] + t_hi[i_max]))

    def max_abs(self, derivative: int = 1) -> tuple[float, float]:
        """Exact (max |p^(k)|, time) over the whole duration."""
        lo, tlo, hi, thi = self.extrema(derivative)
        return (hi, thi) if abs(hi) >= abs(lo) else (-lo, tlo)

    def to_json(self) -> list[dict]:
        return [
            {
                "t0": float(self.breaks[i]),
                "duration": float(self.breaks[i + 1] - self.breaks[i]),
                "coeffs": [float(v) for v in self.coeffs[i, : self.degrees[i] + 1]],
            }
            for i in range(self.n_pieces)
        ]


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """The planned flat outputs [S1, S2, S3] over time (ruckig's ``Trajectory``)."""

    axes: tuple[PiecewisePolynomial, PiecewisePolynomial, PiecewisePolynomial]
    """S1 (m), S2 (m), S3 (rad) as piecewise polynomials; their piece breaks may differ."""
    waypoint_times: np.ndarray
    """(n_waypoints,) time at which each waypoint is passed, s (first 0, last = duration)."""

    @property
    def duration(self) -> float:
        return float(self.waypoint_times[-1])

    def at_time(self, t, derivative: int = 0) -> np.ndarray:
        """[S1, S2, S3] (or their derivative) at t: shape (3,) for scalar t, else (N, 3)."""
        cols = [ax.at_time(t, derivative) for ax in self.axes]
        return np.array(cols) if np.ndim(t) == 0 else np.stack(cols, axis=-1)

    def get_position_extrema(self) -> list[tuple[float, float, float, float]]:
        """Per axis: exact (min, t_min, max, t_max) of the position."""
        return [ax.extrema(0) for ax in self.axes]

    def get_velocity_extrema(self) -> list[tuple[float, float, float, float]]:
        """Per axis: exact (min, t_min, max, t_max) of the velocity."""
        return [ax.extrema(1) for ax in self.axes]

    def sample_times(self, rate: float) -> np.ndarray:
        n = max(2, math.floor(self.duration * rate + 1e-9) + 1)
        t = np.arange(n) / rate
        if t[-1] < self.duration - 1e-9:
            t = np.append(t, self.duration)
        return np.minimum(t, self.duration)

    def derivatives(self, t: np.ndarray, orders: int = MAX_DERIVATIVE + 1) -> np.ndarray:
        """(orders, N, 3): derivatives 0..orders−1 of [S1, S2, S3] at times t."""
        return np.stack([ax.derivatives_at(t, orders) for ax in self.axes], axis=-1)

    def to_json(self) -> dict:
        return {"axes": ["S1", "S2", "S3"], "pieces": [ax.to_json() for ax in self.axes]}


def batch_extrema(coeffs: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact (min, max) of p(t) on [0, T_k] for a batch of polynomials (K, d+1) (ascending powers)."""
    lo, _, hi, _ = batch_extrema_at(coeffs, T)
    return lo, hi


def batch_extrema_at(coeffs: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Exact (min, t_min, max, t_max) of p(t) on [0, T_k] for a batch of polynomials (K, d+1)
    (ascending powers; times from each piece's start): the one root finder of the package.

    Interior candidates are the real roots of p' from one batched companion-matrix
    eigenvalue call per effective degree; endpoints are always candidates.
    """
    coeffs = np.atleast_2d(np.asarray(coeffs, float))
    T = np.asarray(T, float)
    _, n = coeffs.shape
    end_vals = np.polynomial.polynomial.polyval(T, coeffs.T, tensor=False)
    lo = np.minimum(coeffs[:, 0], end_vals)
    hi = np.maximum(coeffs[:, 0], end_vals)
    t_lo = np.where(end_vals < coeffs[:, 0], T, 0.0)
    t_hi = np.where(end_vals > coeffs[:, 0], T, 0.0)
    dc = coeffs[:, 1:] * np.arange(1, n)
    nz = np.abs(dc) > 0
    eff = np.where(nz.any(axis=1), n - 2 - np.argmax(nz[:, ::-1], axis=1), -1)  # degree of p'
    for deg in np.unique(eff):
        if deg < 1:
            continue
        rows = np.nonzero(eff == deg)[0]
        c = dc[rows, : deg + 1]
        comp = np.zeros((len(rows), deg, deg))
        comp[:, 1:, :-1] = np.eye(deg - 1)
        comp[:, :, -1] = -c[:, :deg] / c[:, deg : deg + 1]
        roots = np.linalg.eigvals(comp)
        Tr = T[rows][:, None]
        ok = (np.abs(roots.imag) <= 1e-8 * np.maximum(1.0, Tr)) & (roots.real > 0) & (roots.real < Tr)
        rr = np.where(ok, roots.real, 0.0)
        vals = np.polynomial.polynomial.polyval(rr.T, coeffs[rows].T, tensor=False).T
        v_lo, v_hi = np.where(ok, vals, np.inf), np.where(ok, vals, -np.inf)
        k_lo, k_hi = np.argmin(v_lo, axis=1), np.argmax(v_hi, axis=1)
        idx = np.arange(len(rows))
        m_lo, m_hi = v_lo[idx, k_lo], v_hi[idx, k_hi]
        t_lo[rows] = np.where(m_lo < lo[rows], rr[idx, k_lo], t_lo[rows])
        t_hi[rows] = np.where(m_hi > hi[rows], rr[idx, k_hi], t_hi[rows])
        lo[rows] = np.minimum(lo[rows], m_lo)
        hi[rows] = np.maximum(hi[rows], m_hi)
    return lo, t_lo, hi, t_hi


def batch_abs_max(coeffs: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Exact max |p(t)| on [0, T_k] for a batch of polynomials (K, d+1) (ascending powers)."""
    lo, hi = batch_extrema(coeffs, T)
    return np.maximum(np.abs(lo), np.abs(hi))


def piece_abs_peaks(axes, k: int) -> list[np.ndarray]:
    """Per axis, the (n,) exact max |p^(k)| of each piece: one batched root finding for every
    piece of every axis not yet memoised (certification and the segment report share it;
    per piece the numbers do not depend on the batch)."""
    todo = [ax for ax in axes if k not in ax._abs_peaks]
    if todo:
        peaks = batch_abs_max(np.vstack([ax.derivative_coeffs(k) for ax in todo]),
                              np.concatenate([np.diff(ax.breaks) for ax in todo]))
        start = 0
        for ax in todo:
            ax._abs_peaks[k] = peaks[start:start + ax.n_pieces]
            start += ax.n_pieces
    return [ax._abs_peaks[k] for ax in axes]


def taylor_shift(coeffs: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Coefficients of p(t + s) for a batch (K, n) of polynomials and shifts (K,)."""
    coeffs = np.atleast_2d(coeffs)
    _, n = coeffs.shape
    out = np.zeros_like(coeffs)
    binom, exponents, upper = _shift_tables(n)
    # every power s^e once (the same pow calls as per column), then gathered per column
    table = s[:, None] ** np.arange(n)
    for j in range(n):
        out[:, j] = np.sum(coeffs * binom[j][None, :] * table[:, exponents[j]] * upper[j], axis=1)
    return out


@functools.cache
def _shift_tables(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(binomials C(k, j) as rows j, exponents max(k − j, 0), masks k ≥ j) for
    :func:`taylor_shift` of n coefficients, built once per n."""
    binom = np.array([[math.comb(k, j) for k in range(n)] for j in range(n)], float)
    exponents = np.array([np.clip(np.arange(n) - j, 0, None) for j in range(n)])
    upper = np.array([np.arange(n) >= j for j in range(n)])
    for a in (binom, exponents, upper):
        a.setflags(write=False)
    return binom, exponents, upper


def _self_convolve(c: np.ndarray) -> np.ndarray:
    """(K, 2n − 1) coefficients of p² for a batch (K, n): ``np.convolve(r, r)`` per row, in
    n vector steps instead of K calls (the same products, summed in the same order)."""
    k, n = c.shape
    out = np.zeros((k, 2 * n - 1))
    for i in range(n):
        out[:, i:i + n] += c[:, i:i + 1] * c
    return out


def max_planar_norm(ax1: PiecewisePolynomial, ax2: PiecewisePolynomial) -> float:
    """Exact max over t of ‖(ṗ1, ṗ2)‖ on merged breakpoints (batched root finding)."""
    br = np.union1d(ax1.breaks, ax2.breaks)
    lo, hi = br[:-1], br[1:]
    keep = hi - lo > 0
    lo, hi = lo[keep], hi[keep]
    mid = 0.5 * (lo + hi)
    sq = None
    for ax in (ax1, ax2):
        i = ax.piece_index(mid)
        dc = ax.derivative_coeffs(1)[i]
        sh = taylor_shift(dc, lo - ax.breaks[i])
        p2 = _self_convolve(sh)
        sq = p2 if sq is None else sq + p2
    return float(np.sqrt(np.max(batch_abs_max(sq, hi - lo))))
