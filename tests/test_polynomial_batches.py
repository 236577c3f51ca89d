"""The batched evaluations the planner's hot paths use agree with the one-at-a-time ones."""

import numpy as np
import pytest

from planner_core.trajectory import PiecewisePolynomial, Trajectory
from planner_core.trajectory._polynomial import _self_convolve


def _random_axis(rng, n_pieces: int, width: int = 10) -> PiecewisePolynomial:
    breaks = np.concatenate([[0.0], np.cumsum(rng.uniform(0.05, 2.0, n_pieces))])
    coeffs = rng.normal(size=(n_pieces, width)) * 10.0 ** rng.uniform(-3, 3, size=(n_pieces, 1))
    degrees = tuple(int(d) for d in rng.choice([3, 9], n_pieces))
    for i, d in enumerate(degrees):
        coeffs[i, d + 1:] = 0.0
    return PiecewisePolynomial(breaks, coeffs, degrees)


@pytest.mark.parametrize("seed", range(5))
def test_stacked_derivatives_equal_each_derivative_at_time(seed):
    rng = np.random.default_rng(seed)
    axes = tuple(_random_axis(rng, int(rng.integers(1, 12))) for _ in range(3))
    duration = min(ax.duration for ax in axes)
    traj = Trajectory(axes, np.array([0.0, duration]))
    t = np.concatenate([rng.uniform(-0.5, duration + 0.5, 300), [0.0, duration]])  # clamped ends too
    one_by_one = np.stack([traj.at_time(t, k) for k in range(6)])
    assert np.array_equal(traj.derivatives(t, 6), one_by_one)
    assert np.array_equal(traj.derivatives(t, 2), one_by_one[:2])


@pytest.mark.parametrize("n", [1, 4, 9, 10])
def test_self_convolution_equals_numpy_convolve(n):
    rng = np.random.default_rng(n)
    c = rng.normal(size=(200, n)) * 10.0 ** rng.uniform(-6, 6, size=(200, 1))
    expected = np.array([np.convolve(r, r) for r in c])
    assert np.array_equal(_self_convolve(c), expected)


def test_active_set_peaks_handed_to_certification_are_its_own(monkeypatch):
    """The active set's last root finding seeds the axes' peak memo; certification must get
    exactly the numbers it would compute itself (real planner, default mode, a few plans)."""
    import planner_core as pc
    import planner_core.pipeline._stretch as stretch
    from planner_core.trajectory._polynomial import piece_abs_peaks
    from tests.bench.bench_planner import random_request

    seeded = []
    certify = stretch.certify

    def checking_certify(axes, limits, speed_limit):
        for ax in axes:
            for k, handed in list(ax._abs_peaks.items()):
                fresh = piece_abs_peaks([PiecewisePolynomial(ax.breaks, ax.coeffs, ax.degrees)], k)[0]
                assert fresh.tobytes() == handed.tobytes(), f"derivative {k}: handed-off peaks differ"
                seeded.append(k)
        return certify(axes, limits, speed_limit)

    monkeypatch.setattr(stretch, "certify", checking_certify)
    rng = np.random.default_rng(5)
    for n in (3, 6):
        pc.plan(random_request(rng, n))
    assert 1 in seeded and 2 in seeded, "no plan handed its velocity and acceleration peaks over"
