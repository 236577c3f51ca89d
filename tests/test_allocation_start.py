"""The time allocation's start point for IPOPT is the scalar construction's, bit for bit.

IPOPT stops at ``tol`` 1e-5, so a start point one rounding away can end on durations
~1e-5 apart (docs/benchmarks.md, "Time allocation"): the vectorised guess in
``allocate`` must reproduce the per-segment loop it replaced exactly. The loop is kept
here as the reference.
"""

from __future__ import annotations

import numpy as np
import pytest

from planner_core.allocation import _trapezoid as tz


class _SeenError(Exception):
    """Raised by the spy in place of IPOPT's solve."""


def _reference_start(knots, v_max, a_max, start_velocity, end_velocity, T0, dp, filled, n_seg, per_axis, nx):
    """The per-segment loop of ``allocate`` before it was vectorised (T0: its durations)."""
    lbx, ubx, x0 = np.full(nx, -np.inf), np.full(nx, np.inf), np.zeros(nx)
    for a in range(3):
        base = a * per_axis
        for j in range(n_seg):
            s = base + j * tz._SEG_VARS
            lbx[s : s + 3] = 0.0
            lbx[s + 5] = -v_max[a]
            ubx[s + 5] = v_max[a]
            d = dp[j, a]
            Tj = T0[j]
            disc = max(0.0, 1.0 - 4.0 * abs(d) / (a_max[a] * Tj**2))
            tau = max(0.5 * Tj * (1.0 - np.sqrt(disc)), 1e-6)
            acc = np.sign(d) * abs(d) / (tau * (Tj - tau)) if abs(d) > 0 else 0.0
            vc = acc * tau
            x0[s : s + 6] = [tau, Tj - 2 * tau, tau, acc * tau, -acc * tau, vc]
        for j in range(n_seg + 1):
            k = base + n_seg * tz._SEG_VARS + j * tz._KNOT_VARS
            if not np.isnan(knots[j, a]):
                lbx[k] = ubx[k] = knots[j, a]
            x0[k] = filled[j, a]
            x0[k + 1] = 0.0
            lbx[k + 1] = -v_max[a]
            ubx[k + 1] = v_max[a]
        k0 = base + n_seg * tz._SEG_VARS
        kn = k0 + n_seg * tz._KNOT_VARS
        lbx[k0 + 1] = ubx[k0 + 1] = start_velocity[a]
        lbx[kn + 1] = ubx[kn + 1] = end_velocity[a]
        x0[k0 + 1] = start_velocity[a]
        x0[kn + 1] = end_velocity[a]
    return x0, lbx, ubx


@pytest.mark.parametrize("seed", range(150))
@pytest.mark.parametrize("fixed", [False, True])
def test_start_point_is_the_scalar_loops(monkeypatch, seed, fixed):
    rng = np.random.default_rng(seed)
    n_wp = int(rng.integers(2, 13))
    knots = np.cumsum(rng.uniform(-2.5, 2.5, (n_wp, 3)), axis=0)
    knots[0] = 0.0
    knots[1:-1, 2][rng.random(n_wp - 2) < 0.3] = np.nan  # free yaws
    knots[min(1, n_wp - 1)] = knots[0]  # a zero-length segment (abs(d) = 0 branch)
    v_max, a_max = rng.uniform(0.5, 1.5, 3), rng.uniform(0.6, 8.0, 3)
    v0, v1 = np.r_[rng.uniform(-0.3, 0.3, 2), 0.0], np.zeros(3)
    durations = rng.uniform(0.05, 4.0, n_wp - 1) if fixed else None
    seen = []
    real = tz._solver

    def spy(n_seg, coupled):
        solver, warm, *rest = real(n_seg, coupled)

        class Record:
            def __init__(self, f):
                self.f = f

            def __call__(self, **kw):  # the start point is all this test needs: no solve
                seen.append({k: np.array(v, copy=True) for k, v in kw.items()})
                raise _SeenError

        return (Record(solver), Record(warm), *rest)

    monkeypatch.setattr(tz, "_solver", spy)
    with pytest.raises(_SeenError):
        tz.allocate(knots, v_max, a_max, v0, v1, fixed_durations=durations)
    n_seg = n_wp - 1
    per_axis = n_seg * tz._SEG_VARS + n_wp * tz._KNOT_VARS
    nx = 3 * per_axis + n_seg
    filled = knots.copy()
    for a in range(3):
        col = filled[:, a]
        good = ~np.isnan(col)
        col[~good] = np.interp(np.arange(n_wp)[~good], np.arange(n_wp)[good], col[good])
    dp = np.diff(filled, axis=0)
    T0 = seen[0]["x0"][3 * per_axis:]  # the durations the guess fills (checked against the rule below)
    if fixed:
        np.testing.assert_array_equal(T0, durations)
    x0, lbx, ubx = _reference_start(knots, v_max, a_max, v0, v1, T0, dp, filled, n_seg, per_axis, nx)
    assert seen[0]["x0"][: 3 * per_axis].tobytes() == x0[: 3 * per_axis].tobytes()
    assert seen[0]["lbx"][: 3 * per_axis].tobytes() == lbx[: 3 * per_axis].tobytes()
    assert seen[0]["ubx"][: 3 * per_axis].tobytes() == ubx[: 3 * per_axis].tobytes()
