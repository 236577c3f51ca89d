"""Closed-loop simulation: the full nonlinear reduced model, the planned torques as
feed-forward and TVLQR feedback, on the paper's scenarios planned by the real planner."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import planner_core as pc
from planner_core.simulation import (
    SimulationOptions,
    SimulationStatus,
    integrate,
    kinetic_energy,
    simulate,
)
from tests._scenarios import request
from tests.test_model import sines, wander

SCENARIOS = ("narrow_gap", "two_turns", "square_twice")


class Analytic:
    """A closed-form flat trajectory (the ``wander`` path flown ``s`` times slower)."""

    def __init__(self, s: float = 1.0, duration: float = 8.0, fn=wander):
        self.s, self.duration, self.fn = s, duration * s, fn

    def at_time(self, t, derivative: int = 0):
        return self.fn(np.atleast_1d(np.asarray(t, float)), self.s)[derivative]


@pytest.fixture(scope="module")
def plans():
    return {name: pc.plan(request(name)) for name in SCENARIOS}


def _mm(v):
    return tuple(round(x * 1e3, 2) for x in v)


def test_nominal_tracking_of_paper_scenarios(plans):
    for name, res in plans.items():
        sim = simulate(res)
        print(f"{name}: {sim.status.value}, RMS x/y {sim.rms_error_m[0] * 1e3:.3f} / "
              f"{sim.rms_error_m[1] * 1e3:.3f} mm, max {sim.max_position_error_m * 1e3:.3f} mm, "
              f"peak torque {sim.peak_torque_Nm:.2f} N m, flatness residual "
              f"{sim.planned.flatness_residual:.1e}, {sim.timings_ms['total']:.0f} ms")
        assert sim.status is SimulationStatus.TRACKED
        # Issue 4: below 5 mm RMS on every paper scenario. The reference and feed-forward
        # come from the full flat map (the lean solves the full internal equation), so
        # nothing is left unbalanced about the lean axis. With the first-order map the
        # narrow gap's fast lean onset (0 → 17° in 0.3 s) left 4.4 N m unbalanced and
        # 12.6 mm RMS; now every scenario tracks to well under a millimetre.
        assert sim.planned.flatness_residual < 1e-9, name
        assert max(sim.rms_error_m) < 0.005, (name, sim.rms_error_m)
        assert max(sim.rms_error_m) < 0.001, (name, sim.rms_error_m)
        assert sim.rms_yaw_error_rad < 0.03


def test_tracking_error_vanishes_with_the_flatness_residual():
    """Slower flights of the same path: the nominal closed loop follows it ever more
    closely (an independent check of the simulator, the feed-forward torques and the flat
    map together). With the first-order map the error went with its flatness residual
    (2.3 mm, 0.03 mm, 0.0004 mm); the full map leaves no residual, so the error is at the
    level of the discretisation (zero-order-held torques, RK4, differences of the lean's
    correction) at every speed: some µm at full speed."""
    errs = []
    for s in (1.0, 2.0, 4.0):
        sim = simulate(Analytic(s))
        errs.append(max(sim.rms_error_m))
        print(f"slowdown {s:g}: residual {sim.planned.flatness_residual:.1e}, "
              f"RMS error {errs[-1] * 1e3:.4f} mm")
        assert sim.planned.flatness_residual < 1e-4
    assert errs[0] < 5e-5 and errs[2] < 1e-6 and errs[0] > errs[1] > errs[2]


def test_planned_accelerations_follow_from_planned_torques(plans):
    """At every sample, the full model under the planned torques accelerates as planned,
    up to the part the flat map reports as residual: ζ̈_sim − ζ̈_plan = −M⁻¹ w r / |w|²."""
    model = pc.default_model()
    dyn = model.dynamics
    w = dyn.internal_row
    for name, res in plans.items():
        ms = model.evaluate(res.sample(100.0).derivatives[:5])
        acc = dyn.forward(ms.lean_rad, ms.velocity_body, ms.torque_Nm)
        minv_w = np.linalg.solve(dyn.mass_matrix(ms.lean_rad), np.tile(w, (ms.n, 1))[:, :, None])
        bound = np.linalg.norm(minv_w[:, :, 0], axis=1) * np.abs(ms.residual_Nm) / (w @ w)
        gap = np.linalg.norm(acc - ms.accel_body, axis=1)
        assert np.all(gap <= bound * (1 + 1e-6) + 1e-9), name
        # The full map (given the sample times) leaves no residual: the planned torques
        # produce the planned accelerations exactly.
        samples = res.sample(100.0)
        full = model.evaluate(samples.derivatives[:5], t_s=samples.t)
        acc_full = dyn.forward(full.lean_rad, full.velocity_body, full.torque_Nm)
        gap_full = np.linalg.norm(acc_full - full.accel_body, axis=1)
        assert gap_full.max() < 1e-9, name
        print(f"{name}: max |Δζ̈| {gap.max():.3f}, max residual {np.abs(ms.residual_Nm).max():.2f} "
              f"N m (first order); full map: max |Δζ̈| {gap_full.max():.1e}")


def test_feedforward_alone_diverges_slowly_at_first(plans):
    res = plans["narrow_gap"]
    sim = simulate(res, SimulationOptions(feedback=False))
    err = np.linalg.norm(sim.state[:, 0:2] - sim.reference[:, 0:2], axis=1)
    k03 = round(0.3 * 100)
    # The plant is open-loop unstable, so the feed-forward alone drifts off eventually;
    # the first-order map was 0.25 mm off at 0.3 s and 65 mm at 1.0 s (4.4 N m left
    # unbalanced); the full map's torques and states agree to a fraction of a millimetre.
    assert err[: k03 + 1].max() < 0.001
    assert err[: round(1.0 * 100) + 1].max() < 0.01
    marks = {t: float(err[min(len(err) - 1, round(t * 100))]) for t in (0.3, 0.6, 1.0)}
    print(f"feed-forward only: error {marks} m, status {sim.status.value} "
          f"(fell at {sim.fell_time_s})")


def test_mismatch_and_noise_stay_upright(plans):
    for scale in (1.1, 0.9):
        opts = SimulationOptions.realistic(body_mass_scale=scale, com_height_scale=scale)
        for name, res in plans.items():
            sim = simulate(res, opts)
            print(f"{name} (x{scale} mass and COM height, noise): {sim.status.value}, RMS x/y "
                  f"{_mm(sim.rms_error_m)} mm, max lean {math.degrees(sim.max_lean_rad):.1f} "
                  f"deg, saturated {sim.saturated_fraction:.1%}")
            assert sim.status is SimulationStatus.TRACKED and not sim.fell
            if name == "square_twice":
                assert max(sim.rms_error_m) <= 0.03
            json.dumps(sim.to_json(), allow_nan=False)


def test_push_recovery_and_fall():
    traj = Analytic(2.0)
    small = simulate(traj, SimulationOptions(push_time_s=4.0, push_impulse_N_s=(8.0, 0.0)))
    assert small.status is SimulationStatus.TRACKED
    err = np.linalg.norm(small.state[:, :2] - small.reference[:, :2], axis=1)
    k = int(4.0 * 100)
    assert err[k + 30] > 10 * err[k - 5] and err[-1] < err[k + 30]
    big = simulate(traj, SimulationOptions(push_time_s=4.0, push_impulse_N_s=(0.0, 0.0),
                                           initial_offset=(0, 0, 0, 0.45, 0, 0, 0, 3.0)))
    assert big.status is SimulationStatus.FELL and big.fell_time_s is not None
    assert big.state.shape[0] < small.state.shape[0]
    print(f"8 N s push: peak error {err.max() * 1e3:.1f} mm; tipped start fell at "
          f"{big.fell_time_s:.2f} s")


def test_energy_is_conserved_without_torque_friction_gravity():
    dyn = pc.default_model().dynamics
    x0 = np.array([0.0, 0.0, 0.0, 0.2, 0.5, -0.3, 1.5, 0.8])
    steps = 5000
    states = integrate(dyn, x0, np.zeros((steps, 4)), 1e-3, 1, gravity=False, friction=False)
    e = kinetic_energy(dyn, states)
    drift = np.max(np.abs(e - e[0])) / e[0]
    print(f"energy drift over 5 s at 1 kHz: {drift:.2e}")
    assert drift < 1e-9
    # and friction dissipates it
    states_f = integrate(dyn, x0, np.zeros((steps, 4)), 1e-3, 1, gravity=False, friction=True)
    ef = kinetic_energy(dyn, states_f)
    assert np.all(np.diff(ef) <= 1e-12) and ef[-1] < 0.99 * ef[0]


def test_near_singularity_is_not_simulated():
    model = pc.default_model()
    rate = 0.95 * model.singularity_yaw_rate_rad_s

    def spin(t, s):
        f = wander(t, 4.0) * 0.2
        f[0, :, 2] = rate * t
        f[1, :, 2] = rate
        f[2:, :, 2] = 0.0
        return f

    sim = simulate(Analytic(1.0, 2.0, spin))
    assert sim.status is SimulationStatus.NOT_SIMULATED
    assert "singularity" in sim.detail and sim.state.shape[0] == 0
    js = sim.to_json()
    assert js["status"] == "not_simulated" and js["fell"] is False
    assert js["rms_error"]["x"] is None
    json.dumps(js, allow_nan=False)  # strict JSON


def test_lean_and_torque_beyond_limits_are_reported():
    fast = simulate(Analytic(0.5, 4.0))  # 2× faster: leans beyond the fall limit
    assert fast.status is SimulationStatus.NOT_SIMULATED and "lean" in fast.detail
    def shake(t, s):  # 3 mm at 20 rad/s: modest lean, large lean acceleration
        f = np.zeros((5, t.size, 3))
        f[:, :, 0] = sines(t, [(0.003, 20.0, 0.0)])
        return f

    brisk = simulate(Analytic(1.0, 1.0, shake))
    assert brisk.planned.max_lean_rad < 0.5
    assert brisk.planned.torque_limit_exceeded is True
    assert any("exceeds the motor limit" in w for w in brisk.warnings)
    assert brisk.peak_torque_Nm <= 12.0 + 1e-9  # saturation at the motor limit
    print(f"brisk: planned max torque {brisk.planned.max_torque_Nm:.1f} N m, simulated "
          f"{brisk.status.value}, saturated {brisk.saturated_fraction:.1%}")


@pytest.mark.parametrize("data, pointer", [
    ({"sim_rate_hz": 100}, "/simulation/sim_rate_hz"),
    ({"control_rate_hz": 300}, "/simulation/control_rate_hz"),
    ({"q_diag": [1, 2]}, "/simulation/q_diag"),
    ({"bogus": 1}, "/simulation/bogus"),
    ({"feedback": "yes"}, "/simulation/feedback"),
    ({"body_mass_scale": 7}, "/simulation/body_mass_scale"),
    ({"preset": "wild"}, "/simulation/preset"),
])
def test_bad_options_name_the_field(data, pointer):
    with pytest.raises(pc.RequestError) as info:
        SimulationOptions.from_dict(data)
    assert pointer in [e.pointer for e in info.value.errors]


def test_options_from_dict_round_trip():
    opts = SimulationOptions.from_dict({"preset": "realistic", "seed": 3, "paper_gains": True})
    assert opts.body_mass_scale == 1.1 and opts.seed == 3 and opts.q_diag[0] == 3.0
    assert SimulationOptions.from_dict(opts.to_json()) == opts
