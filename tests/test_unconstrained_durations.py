"""The unconstrained mode's duration scaling with a moving start state (non-monotone peak)."""

import numpy as np

import planner_core as pc

LIMITS = {"speed": 1.0, "yaw_rate": 3.0, "accel": 1.1, "yaw_accel": 5.4}

# Found by hypothesis: these took 277-1191 s (the bisection's upper end was infeasible too).
MOVING_STARTS = [
    ([{"x": 0.0, "y": 0.0, "yaw": 0.0}, {"x": 0.0, "y": -1.9}],
     {"velocity": [0.4089, 0.2002, 0.5302], "acceleration": [0.1767, 0.4552, 0.0]}),
    ([{"x": 0.0, "y": 0.0, "yaw": 0.0}, {"x": -0.157, "y": -1.089}, {"x": 0.143, "y": -1.089}],
     {"velocity": [0.0, 0.0, 0.6], "acceleration": [0.0, -0.4986, 0.0]}),
    ([{"x": 0.0, "y": 0.0, "yaw": 0.0}, {"x": 0.0, "y": -0.177, "yaw": -2.412}, {"x": 0.0, "y": 0.682, "yaw": -1.553}],
     {"velocity": [-0.4889, -0.4370, 0.0], "acceleration": [0.2996, 0.4942, 0.0]}),
]


def _ratio(req, durations):
    res = pc.plan({**req, "options": {"velocity_constraint": "none", "durations": list(durations)}})
    v = res.at_time(np.linspace(0.0, res.duration, 20001), 1)
    return max(np.abs(v[:, :2]).max() / LIMITS["speed"], np.abs(v[:, 2]).max() / LIMITS["yaw_rate"])


def test_unconstrained_moving_start_takes_the_first_feasible_or_least_violating_scale():
    for wps, start in MOVING_STARTS:
        req = {"waypoints": wps, "limits": LIMITS, "start": start, "options": {"velocity_constraint": "none"}}
        res = pc.plan(req)
        T = np.diff(res.waypoint_times)
        r0 = _ratio(req, T)  # an independent dense check of the returned plan
        assert res.duration < 30.0, res.duration
        if r0 <= 1 + 1e-6:  # feasible: 2 % shorter breaks the limit
            assert _ratio(req, T * 0.98) > 1.0, (res.duration, r0)
        else:  # no scale meets the limits: neighbouring scales violate them more
            assert _ratio(req, T * 1.26) >= r0 - 1e-6 and _ratio(req, T / 1.26) >= r0 - 1e-6, (res.duration, r0)
