"""Planner results against closed forms, the paper's figures and independent computations."""

from fractions import Fraction

import numpy as np
import pytest

import planner_core as pc
from planner_core.allocation import allocate
from planner_core.sos import (
    BACKENDS,
    AxisProblem,
    ConicBuilder,
    ConicStatus,
    PieceConstraint,
    build_axis,
    extract_axis,
)
from planner_core.trajectory import AxisPieces, PiecewisePolynomial
from tests._scenarios import request, scenario

SMOOTHSTEP9 = [0, 0, 0, 0, 0, 126, -420, 540, -315, 70]


def _crackle_cost_exact(coeffs_tau, T, delta):
    """∫₀ᵀ (d⁵S/dt⁵)² dt for S(t) = delta · s(t/T), exactly in rationals."""
    d5 = [Fraction(c) * Fraction(np.prod(range(k - 4, k + 1))) for k, c in enumerate(coeffs_tau) if k >= 5]
    # (Σ a_j τ^j)² integrated over [0, 1]
    total = Fraction(0)
    for i, ai in enumerate(d5):
        for j, aj in enumerate(d5):
            total += ai * aj / (i + j + 1)
    return float(total) * delta**2 / T**9


def _gauss_crackle(pp: PiecewisePolynomial):
    x, w = np.polynomial.legendre.leggauss(12)
    total = 0.0
    c5 = pp.derivative_coeffs(5)
    for i in range(pp.n_pieces):
        T = pp.breaks[i + 1] - pp.breaks[i]
        t = 0.5 * T * (x + 1)
        total += 0.5 * T * np.sum(w * np.polynomial.polynomial.polyval(t, c5[i]) ** 2)
    return total


@pytest.mark.parametrize("T,delta", [(1.5, 1.0), (3.0, -2.5), (0.7, 0.2)])
def test_single_rest_to_rest_segment_is_the_nonic_smoothstep(T, delta):
    req = {
        "waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": delta, "y": 0, "yaw": 0}],
        "options": {"velocity_constraint": "none", "durations": [T]},
    }
    res = pc.plan(req)
    t = np.linspace(0, T, 101)
    expected = delta * np.polynomial.polynomial.polyval(t / T, SMOOTHSTEP9)
    np.testing.assert_allclose(res.at_time(t)[:, 0], expected, atol=1e-9)
    assert res.at_time(t)[:, 1] == pytest.approx(0.0, abs=1e-12)
    # the crackle cost against its closed form
    got = _gauss_crackle(res.trajectory.axes[0])
    assert got == pytest.approx(_crackle_cost_exact(SMOOTHSTEP9, T, delta), rel=1e-8)
    # the velocity peak of the smoothstep: (630/256) · delta / T at the midpoint
    assert res.trajectory.axes[0].max_abs(1)[0] == pytest.approx(630 / 256 * abs(delta) / T, rel=1e-9)


def _fig4_split_qp(req):
    """The paper's fig. 4 QP: each segment split in two at its centre, |v| ≤ 1 at the splits only."""
    r = pc.PlanRequest.from_dict(req)
    alloc = allocate(r.positions(), r.limits.velocity_vector(), r.limits.accel_vector(), np.zeros(3), np.zeros(3))
    T = alloc.segment_durations_s
    durs = np.repeat(T / 2, 2)
    pcs = AxisPieces(durs, (9,) * len(durs), np.repeat(np.arange(len(T)), 2), np.zeros(len(durs), int))
    prob = AxisProblem(pcs, r.positions()[:, 0], np.zeros(4), np.zeros(4), r.limits.speed)
    b = ConicBuilder()
    av = build_axis(b, prob, PieceConstraint.KNOTS, float(np.median(durs)))
    sol = BACKENDS["clarabel"].solve(b)
    assert sol.status.value == "optimal"
    return PiecewisePolynomial(np.concatenate([[0], np.cumsum(durs)]), extract_axis(sol.x, av, pcs), pcs.degrees)


@pytest.mark.parametrize("mode", ["monotone", "box"])
def test_fig4_split_qp_violates_mid_piece_and_sos_does_not(mode):
    req = request("fig4_three_waypoints")
    qp = _fig4_split_qp(req)
    # the QP respects the limit at every piece boundary …
    v_knots = np.abs(qp.at_time(qp.breaks, 1))
    assert v_knots.max() <= 1 + 1e-6
    # … and violates it in the middle of a piece
    peak, t_peak = qp.max_abs(1)
    assert peak > 1.05
    assert not np.any(np.isclose(t_peak, qp.breaks, atol=1e-3))
    print(f"\nfig4 split QP: peak |v| = {peak:.3f} m/s at t = {t_peak:.3f} s (limit 1)")
    req = {**req, "options": {"velocity_constraint": mode}}
    res = pc.plan(req)
    assert res.diagnostics.certified
    s1 = res.trajectory.axes[0]
    assert s1.max_abs(1)[0] <= 1 + 1e-6
    lo, _, hi, _ = s1.extrema(0)
    # no overshoot beyond the last waypoint (S1 = 1), unlike the QP
    assert hi <= 1 + 1e-6
    print(f"fig4 SOS ({mode}): peak |v| = {s1.max_abs(1)[0]:.7f}, S1 range [{lo:.6f}, {hi:.6f}], T = {res.duration:.3f} s")


@pytest.mark.parametrize(
    "name", ["narrow_gap", "two_turns", "square_twice"]
)
@pytest.mark.parametrize("mode", ["monotone", "box"])
def test_paper_durations_within_five_percent(name, mode):
    sc = scenario(name)
    req = {**sc["request"], "options": {"velocity_constraint": mode, "accel_limit": "allocation"}}
    res = pc.plan(req)
    paper = sc["paper"]["duration_s"]
    print(f"\n{name} ({mode}): {res.duration:.3f} s, paper {paper} s, certified={res.diagnostics.certified}")
    assert res.duration == pytest.approx(paper, rel=0.05)
    assert res.diagnostics.certified


def test_square_passes_intermediate_waypoints_at_max_speed():
    res = pc.plan({**request("square_twice"), "options": {"accel_limit": "allocation"}})
    v = res.at_time(res.waypoint_times[1:-1], 1)
    # the robot sweeps through the corners rather than stopping: at each one its planar
    # speed is above 75 % of the limit (the paper: "passed at the maximal allowed velocity")
    print("\ncorner speeds per axis:", np.round(np.abs(v[:, :2]), 3).tolist())
    assert np.all(np.hypot(v[:, 0], v[:, 1]) > 0.75)


def test_fig3_flat_output_monotone():
    res = pc.plan(request("fig3_translation"))
    t = np.linspace(0, 1.5, 301)
    s1 = res.at_time(t)[:, 0]
    assert np.all(np.diff(s1) >= -1e-12)
    assert res.duration == pytest.approx(1.5)


@pytest.mark.parametrize("kind", [PieceConstraint.BOX, PieceConstraint.SDSOS, PieceConstraint.DSOS],
                         ids=["psd cones", "second-order cones", "linear cones"])
def test_cvxpy_backend_translates_one_assembled_program(kind):
    """One assembled conic program (an axis whose every piece is certified: zero, nonnegative
    and PSD, SOC or linear cones), solved by Clarabel directly and by cvxpy's rebuild of the
    same matrices: the same solution checks the translation (cone order, the √2 scaling of
    the PSD triangle), independently of the planner."""
    pcs = AxisPieces(np.array([1.0, 0.8, 1.2]), (9, 3, 9), np.zeros(3, dtype=int), np.zeros(3, dtype=int))
    prob = AxisProblem(pcs, np.array([0.0, 1.5]), np.zeros(4), np.zeros(4), 0.9)  # unconstrained peak 1.10
    b = ConicBuilder()
    av = build_axis(b, prob, kind, 1.0)
    direct, rebuilt = BACKENDS["clarabel"].solve(b), BACKENDS["cvxpy"].solve(b)
    assert direct.status == rebuilt.status == ConicStatus.OPTIMAL
    breaks = np.concatenate([[0.0], np.cumsum(pcs.durations_s)])
    p_direct, p_rebuilt = (PiecewisePolynomial(breaks, extract_axis(sol.x, av, pcs), pcs.degrees) for sol in (direct, rebuilt))
    t = np.linspace(0.0, breaks[-1], 301)
    for k in (0, 1, 2):  # to the solvers' tolerances (the coefficients of τ⁹ amplify them)
        np.testing.assert_allclose(p_rebuilt.at_time(t, k), p_direct.at_time(t, k), atol=2e-5 * 10**k)
    assert 0.85 < p_direct.max_abs(1)[0] <= 0.9  # the limit is active: the cones matter


def test_the_cvxpy_backend_gives_the_same_fig4_plan():
    req = {**request("fig4_three_waypoints"), "options": {"velocity_constraint": "box"}}
    a = pc.plan(req)
    b = pc.plan({**req, "options": {"velocity_constraint": "box", "solver": "cvxpy"}})
    t = np.linspace(0, a.duration, 200)
    np.testing.assert_allclose(a.at_time(t), b.at_time(t), atol=2e-4)


def test_box_is_never_costlier_than_monotone():
    # box relaxes monotone (monotone ⊂ box feasible set), so its crackle cost is no larger
    req = request("narrow_gap")
    m = pc.plan({**req, "options": {"velocity_constraint": "monotone"}})
    b = pc.plan({**req, "options": {"velocity_constraint": "box"}})
    cm = sum(_gauss_crackle(ax) for ax in m.trajectory.axes)
    cb = sum(_gauss_crackle(ax) for ax in b.trajectory.axes)
    assert cb <= cm * (1 + 1e-4)


def test_exact_extrema_match_dense_sampling():
    res = pc.plan(request("square_twice"))
    t = np.linspace(0, res.duration, 100001)
    v = res.at_time(t, 1)
    for a, ax in enumerate(res.trajectory.axes):
        exact = ax.max_abs(1)[0]
        assert exact >= np.abs(v[:, a]).max() - 1e-12
        assert exact == pytest.approx(np.abs(v[:, a]).max(), rel=1e-6)
    assert res.diagnostics.max_speed_norm == pytest.approx(np.hypot(v[:, 0], v[:, 1]).max(), rel=1e-6)


@pytest.mark.parametrize("distance_m", [30.0, 97.0])
def test_long_straight_moves_cruise_at_the_limit(distance_m):
    """A long segment keeps its accelerating nonics (a single rest-to-rest nonic would peak
    at 35/16·(mean speed) > the limit): the plan takes the trapezoid's time, d/v + v/a."""
    lim = {"speed": 1.0, "yaw_rate": 3.0, "accel": 1.1, "yaw_accel": 5.4}
    req = {"waypoints": [{"x": 0.0, "y": 0.0, "yaw": 0.0}, {"x": distance_m, "y": 0.0}], "limits": lim,
           "options": {"velocity_constraint": "box", "sample_rate": 5, "accel_limit": "allocation"}}
    res = pc.plan(req)
    assert res.diagnostics.certified
    trapezoid = distance_m / lim["speed"] + lim["speed"] / lim["accel"]
    assert res.duration == pytest.approx(trapezoid, rel=0.011)
    assert res.diagnostics.pieces_per_axis[0] == 3
    # the certified acceleration keeps the cruise too: the trapezoid at accel / 2.2 (the
    # smooth accelerating nonics' room), d/v + 2.2 v/a, within its 0.2 % stretch
    certified = pc.plan({**req, "options": {**req["options"], "accel_limit": "guaranteed"}})
    assert certified.duration == pytest.approx(distance_m / lim["speed"] + 2.2 * lim["speed"] / lim["accel"], rel=0.003)
    assert certified.diagnostics.pieces_per_axis[0] == 3


def test_box_is_the_crackle_optimum_on_uneven_piece_durations():
    """Seeded random sets whose piece durations differ tenfold (where the cost's
    normalisation once misfired): the active-set box plan has the crackle of the program
    with every side certified, and no more than sdsos (whose feasible set is smaller)."""
    from tests.bench.bench_planner import crackle, random_request

    rng = np.random.default_rng(2119)
    for _ in range(4):
        req = {**random_request(rng, 11), "options": {"velocity_constraint": "box"}}
        box = pc.plan(req)
        T = np.diff(box.trajectory.axes[0].breaks)
        sdsos = pc.plan({**req, "options": {"velocity_constraint": "sdsos"}})
        every_side = pc.plan(req, settings=pc.PlannerSettings(active_set_rounds=0))  # every side at once
        print(f"\npiece spread {T.max() / T.min():.0f}x: crackle box {crackle(box):.5g}, "
              f"every side {crackle(every_side):.5g}, sdsos {crackle(sdsos):.5g}")
        assert crackle(box) == pytest.approx(crackle(every_side), rel=1e-3)
        assert crackle(box) <= crackle(sdsos) * (1 + 1e-3)


@pytest.mark.parametrize("options", [{"velocity_constraint": "monotone"},
                                     {"velocity_constraint": "box", "accel_limit": "guaranteed"}],
                         ids=["monotone", "box + guaranteed acceleration"])
def test_active_sets_find_the_all_pieces_optimum(options):
    """The monotone certificates and the guaranteed acceleration's enter by active sets
    too: on seeded 11-waypoint sets the plan has the durations and crackle of the program
    with every piece certified at once (``active_set_rounds=0``)."""
    from tests.bench.bench_planner import crackle, random_request

    rng = np.random.default_rng(2230)
    for _ in range(3):
        req = {**random_request(rng, 11), "options": options}
        fast = pc.plan(req)
        every_piece = pc.plan(req, settings=pc.PlannerSettings(active_set_rounds=0))
        print(f"\n{options}: crackle {crackle(fast):.6g} vs every piece {crackle(every_piece):.6g}, "
              f"SDP iterations {sum(fast.diagnostics.sdp_iterations)} vs {sum(every_piece.diagnostics.sdp_iterations)}")
        assert fast.diagnostics.certified and every_piece.diagnostics.certified
        assert fast.duration == pytest.approx(every_piece.duration, rel=1e-9)
        # to the solvers' accuracy (the box test above allows the same 1e-3)
        assert crackle(fast) == pytest.approx(crackle(every_piece), rel=1e-3)
