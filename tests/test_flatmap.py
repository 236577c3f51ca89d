"""The flat map's chain rule against CasADi's symbolic differentiation of the same
closed-form trajectory (an independent reference: no jets, no finite differences)."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner_core import default_model
from planner_core.robot._flatmap import _cos_sin, _Jet

COMPS = {
    0: [(0.8, 1.1, 0.0), (0.2, 2.3, 0.4)],
    1: [(0.6, 0.7, 1.0), (0.25, 1.9, math.pi / 2)],
    2: [(1.5, 0.8, 0.0)],
}
YAW_DRIFT = 0.8


def _symbolic(t):
    s = [sum(a * ca.sin(w * t + p) for a, w, p in COMPS[i]) for i in range(3)]
    s[2] = s[2] + YAW_DRIFT * t
    return s


def _numeric(tt: np.ndarray) -> np.ndarray:
    f = np.zeros((5, tt.size, 3))
    for i in range(3):
        for a, w, p in COMPS[i]:
            for k in range(5):
                f[k, :, i] += a * w**k * np.sin(w * tt + p + k * math.pi / 2)
    f[0, :, 2] += YAW_DRIFT * tt
    f[1, :, 2] += YAW_DRIFT
    return f


def test_chain_rule_matches_casadi():
    model = default_model()
    c = model.constants
    t = ca.SX.sym("t")
    s1, s2, phi = _symbolic(t)
    d = lambda e: ca.jacobian(e, t)
    n = (ca.cos(phi), ca.sin(phi))
    a_n = n[0] * d(d(s1)) + n[1] * d(d(s2))
    v_perp = -n[1] * d(s1) + n[0] * d(s2)
    theta = (c.a_kg_m * a_n + c.a_wheel_kg_m * d(phi) * v_perp) / (
        c.d_Nm_per_rad - c.e_kg_m2 * d(phi) ** 2)
    x = s1 - c.lambda_m * theta * n[0]
    y = s2 - c.lambda_m * theta * n[1]
    vxb = n[0] * d(x) + n[1] * d(y)
    vyb = -n[1] * d(x) + n[0] * d(y)
    outs = [theta, d(theta), d(d(theta)), x, y, d(x), d(y), vxb, vyb, d(vxb), d(vyb)]
    fun = ca.Function("ref", [t], outs)
    tt = np.linspace(0.0, 8.0, 57)
    ms = model.evaluate(_numeric(tt))
    ref = np.array([[float(v) for v in fun(ti)] for ti in tt])
    got = np.stack([ms.lean_rad, ms.lean_rate_rad_s, ms.lean_accel_rad_s2, ms.x_m, ms.y_m,
                    ms.vx_m_s, ms.vy_m_s, ms.velocity_body[:, 0], ms.velocity_body[:, 1],
                    ms.accel_body[:, 0], ms.accel_body[:, 1]], axis=1)
    np.testing.assert_allclose(got, ref, atol=1e-11, rtol=1e-10)
    # wheel rates follow the Mecanum constraint of docs/conventions.md §2
    r = model.wheel_radius_m
    for i, w in enumerate(model.wheels):
        expect = (ms.velocity_body[:, 0] - w.lateral_offset_m * ms.yaw_rate_rad_s
                  + w.handedness * ms.velocity_body[:, 1]) / r
        np.testing.assert_allclose(ms.wheel_rate_rad_s[:, i], expect, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-3.0, 3.0), min_size=12, max_size=12))
def test_jets_follow_calculus(vals):
    """Jets of products, quotients, cos and sin against derivatives of explicit
    polynomials u(t), w(t) at t = 0 (Taylor coefficients × k!)."""
    u = np.array(vals[0:3])[:, None]
    w = np.array(vals[3:6])[:, None]
    w[0] = 2.0 + abs(w[0])  # keep away from zero
    ju, jw = _Jet(u.copy()), _Jet(w.copy())
    pu = np.polynomial.Polynomial([u[0, 0], u[1, 0], u[2, 0] / 2])
    pw = np.polynomial.Polynomial([w[0, 0], w[1, 0], w[2, 0] / 2])
    prod = pu * pw
    np.testing.assert_allclose((ju * jw).d[:, 0], [prod(0), prod.deriv(1)(0), prod.deriv(2)(0)],
                               atol=1e-9)
    q = (ju / jw).d[:, 0]
    # (q w) must reproduce u
    qw = _Jet(q[:, None]) * jw
    np.testing.assert_allclose(qw.d[:, 0], u[:, 0], atol=1e-9)
    c, s = _cos_sin(ju)
    u0, u1, u2 = u[:, 0]
    np.testing.assert_allclose(c.d[:, 0], [math.cos(u0), -math.sin(u0) * u1,
                                           -math.cos(u0) * u1**2 - math.sin(u0) * u2], atol=1e-9)
    np.testing.assert_allclose(s.d[:, 0], [math.sin(u0), math.cos(u0) * u1,
                                           -math.sin(u0) * u1**2 + math.cos(u0) * u2], atol=1e-9)


def test_closed_form_reduced_model_matches_pinocchio():
    model = default_model()
    rng = np.random.default_rng(7)
    for _ in range(20):
        lean = rng.uniform(-0.8, 0.8)
        zd = rng.normal(size=4) * [1.0, 1.0, 4.0, 2.0]
        m_ref, h_ref = model.pinocchio_reduced(lean, zd)
        np.testing.assert_allclose(model.dynamics.mass_matrix(np.array([lean]))[0], m_ref,
                                   atol=1e-10)
        np.testing.assert_allclose(
            model.dynamics.bias(np.array([lean]), zd[None], friction=False)[0], h_ref,
            atol=1e-9)


def test_full_lean_map_converges_under_grid_refinement():
    """The full map's lean comes from differences of its correction on the sample grid:
    sampled 4× and 16× finer, the same trajectory's lean, lean rate and lean acceleration
    agree at the common instants, with the O(h²) error of three-point differences
    (an independent check that the reported rates are the derivatives of the lean)."""
    model = default_model()
    out = {}
    for k in (1, 4, 16):
        tt = np.linspace(0.0, 8.0, 400 * k + 1)  # 20 ms, 5 ms, 1.25 ms
        ms = model.evaluate(_numeric(tt), t_s=tt)
        assert ms.lean_map == "full" and ms.summary().flatness_residual < 1e-4
        out[k] = np.stack([ms.lean_rad, ms.lean_rate_rad_s, ms.lean_accel_rad_s2])[:, ::k]
    # inside; at the two end samples the differences are one-sided (θ̈p first order in h)
    err_coarse = np.abs(out[1] - out[16])[:, 1:-1].max(axis=1)
    err_mid = np.abs(out[4] - out[16])[:, 1:-1].max(axis=1)
    assert np.abs(out[1] - out[16])[2, [0, -1]].max() < 0.05
    first = model.evaluate(_numeric(np.linspace(0.0, 8.0, 401)))
    corr = np.abs(out[16][0] - first.lean_rad).max()
    print(f"lean correction {corr:.2e} rad; 20 ms vs 1.25 ms: {err_coarse}; 5 ms: {err_mid}")
    assert corr > 1e-3  # the correction is real …
    assert err_coarse[0] < 1e-3 * corr and err_coarse[2] < 0.005  # … and well resolved
    assert np.all(err_mid < err_coarse / 10)  # second order: 16× per 4× refinement


def test_full_lean_map_options_and_fallbacks():
    model = default_model()
    tt = np.linspace(0.0, 4.0, 81)
    flat = _numeric(tt)
    first = model.evaluate(flat)
    assert first.lean_map == "first_order" and first.lean_correction_rad is None
    # too few samples for a difference: the first-order map
    two = model.evaluate(flat[:, :2], t_s=tt[:2])
    assert two.lean_map == "first_order"
    np.testing.assert_array_equal(two.lean_rad, first.lean_rad[:2])
    # a non-uniform grid (a short last interval, as sample_times makes) is fine
    t_odd = np.append(tt[:-1], tt[-2] + 1e-7)
    odd = model.evaluate(_numeric(t_odd), t_s=t_odd)
    assert odd.lean_map == "full" and np.all(np.isfinite(odd.torque_Nm))
    assert odd.summary().flatness_residual < 1e-3
    for bad in (tt[::-1], np.append(tt[:-1], tt[-2]), tt[:-1]):
        with pytest.raises(ValueError, match="t_s"):
            model.evaluate(flat, t_s=bad)
    # past the flatness singularity Newton cannot converge: the first-order map, flagged
    rate = 1.01 * model.singularity_yaw_rate_rad_s
    spin = 0.2 * flat
    spin[0, :, 2], spin[1, :, 2], spin[2:, :, 2] = rate * tt, rate, 0.0
    ms = model.evaluate(spin, t_s=tt)
    assert ms.lean_map == "first_order" and ms.lean_newton_iterations == 0
