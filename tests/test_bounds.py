"""What no plan can beat, checked before planning: fixed durations shorter than distance over
speed (a 422 at once), and the duration bound behind the sample-cap refusal.

References are closed forms: |Δx| = |∫ẋ dt| ≤ speed·T on every segment.
"""

from __future__ import annotations

import pytest

import planner_core as pc
from planner_core.pipeline._bounds import MAX_DURATION_ERRORS, refuse_short_durations

TOL = 1e-6
LIMITS = {"speed": 1.0, "yaw_rate": 1.0, "accel": 1.0, "yaw_accel": 1.0}


def _req(waypoints, durations, **options) -> pc.PlanRequest:
    return pc.PlanRequest.from_dict({"waypoints": waypoints, "limits": LIMITS,
                                     "options": {"durations": durations, **options}})


def test_a_duration_shorter_than_distance_over_speed_is_a_422_before_planning():
    req = {"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 2.0, "y": 0.0, "yaw": 0.0}, {"x": 2.0, "y": 0.5}],
           "limits": LIMITS, "options": {"durations": [1.9, 3.0], "timeout_ms": 60000}}
    with pytest.raises(pc.InfeasibleError) as err:
        pc.plan(req)
    assert [e.pointer for e in err.value.errors] == ["/options/durations/0", "/limits/speed"]
    assert "the 2 s limits.speed needs" in err.value.errors[0].message
    req["options"]["durations"] = [2.0, 3.0]  # exactly distance over speed: the bound lets it through
    refuse_short_durations(pc.PlanRequest.from_dict(req), TOL)


def test_a_yaw_turn_faster_than_the_yaw_rate_names_it_and_a_free_yaw_does_not_count():
    wp = [{"x": 0, "y": 0, "yaw": 0}, {"x": 0.1, "y": 0, "yaw": 3.0}, {"x": 0.2, "y": 0}, {"x": 0.3, "y": 0, "yaw": -9.0}]
    with pytest.raises(pc.InfeasibleError) as err:
        refuse_short_durations(_req(wp, [2.5, 1.0, 1.0]), TOL)
    # segment 0 turns 3 rad in 2.5 s; segments 1 and 2 reach a free yaw (no turn to bound)
    assert [e.pointer for e in err.value.errors] == ["/options/durations/0", "/limits/yaw_rate"]
    refuse_short_durations(_req(wp, [3.0, 1.0, 1.0]), TOL)


def test_the_isotropic_limit_bounds_the_planar_distance():
    wp = [{"x": 0, "y": 0, "yaw": 0}, {"x": 1.0, "y": 1.0, "yaw": 0}]
    refuse_short_durations(_req(wp, [1.2]), TOL)  # per axis 1 m in 1.2 s: within the box
    with pytest.raises(pc.InfeasibleError) as err:
        refuse_short_durations(_req(wp, [1.2], speed_limit="isotropic"), TOL)  # √2 m in 1.2 s
    assert [e.pointer for e in err.value.errors] == ["/options/durations/0", "/limits/speed"]
    refuse_short_durations(_req(wp, [1.2], velocity_constraint="none"), TOL)  # speed is no limit there


def test_many_short_durations_name_a_bounded_number_and_count_the_rest():
    n = 20
    wp = [{"x": float(i), "y": 0.0, "yaw": 0.0} for i in range(n + 1)]
    with pytest.raises(pc.InfeasibleError) as err:
        refuse_short_durations(_req(wp, [0.5] * n), TOL)
    pointers = [e.pointer for e in err.value.errors]
    assert pointers == [f"/options/durations/{j}" for j in range(MAX_DURATION_ERRORS)] + ["/limits/speed"]
    assert f"and {n - MAX_DURATION_ERRORS} more" in str(err.value)
