"""The viser scene, server side: a real viser server on an ephemeral loopback port, the real
planner, the project's URDF. GUI handles are driven by setting ``.value``; waypoint drags
call the same method the gizmo callback calls. References come from closed forms
(rolling kinematics, ray/plane geometry) or from an independent plan of the same request.
(About 850 lines: the server-side scene end to end, i.e. geometry, playback, ghost, plots,
status and autosave, each test on a fresh server; editing and robots have files of their own.)
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
import viser
from hypothesis import given, settings
from hypothesis import strategies as st

import planner_core
from server.scene import (
    EditHistory,
    EditState,
    EditWaypoint,
    load_geometry,
    start_scene,
)
from server.scene import ground_hit as _ground_hit

ROBOT_PARAMS = json.loads(
    (
        Path(__file__).resolve().parents[1] / "robot_description" / "cmd_robot.params.json"
    ).read_text()
)


def _state(wps, mode="monotone", **limits) -> EditState:
    lim = {"speed": 1.0, "yaw_rate": 6.0, "accel": 1.1, "yaw_accel": 5.4, **limits}
    return EditState(tuple(EditWaypoint(*w) for w in wps), tuple((k, lim[k]) for k in lim), mode)


@pytest.fixture
def scene_factory(tmp_path):
    handles = []

    def make(initial_state=None, autosave=True, **kw):
        h = start_scene(
            "127.0.0.1",
            0,
            autosave_path=tmp_path / "autosave.json" if autosave else None,
            initial_state=initial_state,
            **kw,
        )
        handles.append(h)
        assert h.scene.wait_idle(120), "first plan did not finish"
        return h

    yield make
    for h in handles:
        h.stop()


def _quat_axis_angle(wxyz, axis):
    """Signed rotation angle of a quaternion that must be a pure rotation about ``axis``."""
    w, v = float(wxyz[0]), np.asarray(wxyz[1:], dtype=float)
    along = float(np.dot(v, axis))
    assert np.linalg.norm(v - along * np.asarray(axis)) < 1e-9, (
        f"not a rotation about {axis}: {wxyz}"
    )
    return 2.0 * math.atan2(along, w)


def _wait_for(pred, what: str, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.02)


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


# ---------------------------------------------------------------------------------------
# The robot


def test_geometry_reads_the_robot_description():
    g = load_geometry()
    wheels = ROBOT_PARAMS["wheels"]
    assert [w.joint_name for w in g.wheels] == [w["joint"] for w in wheels]
    # The offsets come from the URDF's joint origins; the parameter file states them too.
    np.testing.assert_allclose(
        [w.offset_y_m for w in g.wheels], [w["lateral_offset_m"] for w in wheels], atol=1e-9
    )
    assert [w.handedness for w in g.wheels] == [w["handedness"] for w in wheels]
    assert g.wheel_radius_m == ROBOT_PARAMS["wheel_radius_m"]
    assert g.roller_angle_rad == pytest.approx(math.radians(ROBOT_PARAMS["roller_angle_deg"]))
    assert g.lean_joint == ROBOT_PARAMS["lean_joint"]
    assert g.torque_limits_Nm == (ROBOT_PARAMS["motor_torque_limit_Nm"],) * 4


def test_robot_root_and_lean_joint_follow_the_sampled_plan(scene_factory):
    h = scene_factory()
    s = h.scene
    assert s.view is not None and s.last_error is None
    # An independent plan of the same request is the reference.
    ref = planner_core.plan(s.view.request).to_json()
    t = np.asarray(ref["samples"]["t"])
    state = ref["samples"]["state"]
    body = h.server.scene.get_handle_by_name("/robot/visual/body_link")
    root = h.server.scene.get_handle_by_name("/robot")
    lean_seen = []
    for k in (0, len(t) // 5, len(t) // 3, len(t) // 2, 4 * len(t) // 5, len(t) - 1):
        s.seek(float(t[k]))
        np.testing.assert_allclose(root.position[:2], [state["x"][k], state["y"][k]], atol=1e-9)
        assert root.position[2] == pytest.approx(s.geometry.ground_offset_m)
        yaw = _quat_axis_angle(root.wxyz, (0, 0, 1))
        assert _wrap(yaw - state["yaw"][k]) == pytest.approx(0.0, abs=1e-9)
        lean = _quat_axis_angle(body.wxyz, (0, 1, 0))
        assert lean == pytest.approx(state["lean"][k], abs=1e-9)
        lean_seen.append(lean)
    assert max(abs(x) for x in lean_seen) > 0.01, "the narrow gap must visibly lean"
    # Between samples the pose is interpolated, never outside the neighbouring samples.
    tm = 0.5 * (t[10] + t[11])
    s.seek(tm)
    xs = sorted([state["x"][10], state["x"][11]])
    assert xs[0] - 1e-12 <= root.position[0] <= xs[1] + 1e-12


def test_sideways_move_spins_wheels_against_each_other_body_upright(scene_factory):
    # Pure motion along the axle (world y at yaw 0). Rolling constraint with v_xb = 0,
    # yaw rate 0: psi_i(T) = s_i * cot(gamma) * dy / r.
    dy = 0.5
    h = scene_factory(_state([(0.0, 0.0, 0.0), (0.0, dy, 0.0)]))
    s = h.scene
    g = s.geometry
    s.seek(s.view.duration_s)
    expected = [
        w.handedness * dy / (math.tan(g.roller_angle_rad) * g.wheel_radius_m) for w in g.wheels
    ]
    np.testing.assert_allclose(s.last_pose.wheel_angle_rad, expected, rtol=2e-3, atol=2e-3)
    assert np.sign(s.last_pose.wheel_angle_rad[0]) == -np.sign(s.last_pose.wheel_angle_rad[1])
    assert np.max(np.abs(s.view.lean_rad)) < 1e-6
    # The wheel link frames show those angles (joint axes +y_b, no origin rotation).
    for w, psi in zip(g.wheels, expected, strict=True):
        link = w.joint_name.replace("_joint", "_link")
        bogie = "left_bogie_link" if "left" in link else "right_bogie_link"
        handle = h.server.scene.get_handle_by_name(f"/robot/visual/{bogie}/{link}")
        assert _wrap(_quat_axis_angle(handle.wxyz, (0, 1, 0)) - psi) == pytest.approx(0.0, abs=5e-3)


def test_forward_start_leans_forward_and_first_rolls_back(scene_factory):
    dx = 1.0
    h = scene_factory(_state([(0.0, 0.0, 0.0), (dx, 0.0, 0.0)]))
    s = h.scene
    s.seek(0.15 * s.view.duration_s)
    early = s.last_pose
    assert early.lean_rad > 0.01, "accelerating toward +x_b leans the body toward +x_b"
    assert early.x_m < 0.0, "the base first moves away from the goal (shape acceleration)"
    assert np.all(early.wheel_angle_rad < 0.0), "the wheels first roll backwards"
    s.seek(s.view.duration_s)
    # All wheels turn by dx / r (no yaw, no sideways motion, lean back to 0).
    np.testing.assert_allclose(
        s.last_pose.wheel_angle_rad, dx / s.geometry.wheel_radius_m, rtol=2e-3
    )


# ---------------------------------------------------------------------------------------
# Plan geometry and plots


def test_path_geometry_colours_and_flat_path(scene_factory):
    h = scene_factory()
    s = h.scene
    ref = planner_core.plan(s.view.request).to_json()
    st_ = ref["samples"]["state"]
    path = h.server.scene.get_handle_by_name("/plan/path")
    pts = np.asarray(path.points)
    assert pts.shape == (len(st_["x"]) - 1, 2, 3)
    np.testing.assert_allclose(pts[:, 0, :2], np.column_stack([st_["x"], st_["y"]])[:-1], atol=1e-9)
    np.testing.assert_allclose(pts[:, 1, :2], np.column_stack([st_["x"], st_["y"]])[1:], atol=1e-9)
    cols = np.asarray(path.colors)
    ratio = np.max(np.abs(np.asarray(ref["samples"]["flat"]["velocity"])[:, :2]), axis=1)
    fast, rest = int(np.argmax(ratio[:-1])), 0
    assert ratio[fast] > 0.9
    assert cols[fast, 0, 0] > 200 and cols[fast, 0, 1] < 60, "near the limit is red"
    assert cols[rest, 0, 1] > 150 and cols[rest, 0, 0] < 30, "at rest is green"
    assert not np.any((cols[..., 2] > 200) & (cols[..., 0] > 200)), "no magenta: certified"
    flat = np.asarray(h.server.scene.get_handle_by_name("/plan/flat_path").points)
    np.testing.assert_allclose(
        flat[:, 0, :2], np.asarray(ref["samples"]["flat"]["position"])[:-1, :2], atol=1e-9
    )
    # Yaw arrows point along the heading: the first shaft at t = 0 points along yaw 0 (+x).
    arrows = np.asarray(h.server.scene.get_handle_by_name("/plan/yaw_arrows").points)
    shaft = arrows[0, 1] - arrows[0, 0]
    assert shaft[0] > 0 and abs(shaft[1]) < 1e-9


def test_plots_show_the_plan_against_limits_with_a_cursor(scene_factory):
    h = scene_factory()
    s = h.scene
    result = planner_core.plan(s.view.request)
    T = 1.013  # between samples (50 Hz)
    s.seek(T)
    # D1: every series finite (a NaN blanks a uPlot chart), the x axis is not a date.
    for name in ("speed", "yaw_rate", "lean", "torque", "wheel_speed"):
        data = s.plot_data(name)
        assert all(np.all(np.isfinite(a)) for a in data), name
        assert len({len(a) for a in data}) == 1
        assert s.plots.handles[name].scales["x"]["time"] is False
    t, cursor, v1, v2, over_hi, over_lo, up, lo = s.plot_data("speed")
    assert s.plots.labels("speed")[1] == "now"
    spike = np.flatnonzero(np.abs(t - T) < 1e-12)
    assert len(spike) == 4
    # The cursor spans the chart at t = T and lies on the first curve elsewhere.
    assert cursor[spike].max() >= max(up.max(), v1.max()) and cursor[spike].min() <= lo.min()
    rest = np.setdiff1d(np.arange(len(t)), spike)
    np.testing.assert_array_equal(cursor[rest], v1[rest])
    np.testing.assert_allclose(
        np.column_stack([v1[rest], v2[rest]]), result.trajectory.at_time(t[rest], 1)[:, :2], atol=1e-6
    )
    assert np.all(up == 1.0) and np.all(lo == -1.0)
    # Certified: the over-limit series stay on the limit lines.
    np.testing.assert_allclose(over_hi, 1.0, atol=1e-6)
    np.testing.assert_allclose(over_lo, -1.0, atol=1e-6)
    ty, _, yr, _, _, yup, ylo = s.plot_data("yaw_rate")
    keep = np.abs(ty - T) > 1e-12
    np.testing.assert_allclose(yr[keep], result.trajectory.at_time(ty[keep], 1)[:, 2], atol=1e-6)
    assert np.all(yup == 6.0) and np.all(ylo == -6.0)
    _, _, lean_deg, _, _, lup, _ = s.plot_data("lean")
    assert np.max(np.abs(lean_deg)) == pytest.approx(
        math.degrees(np.max(np.abs(s.view.lean_rad))), rel=0.05
    )
    assert np.all(lup == pytest.approx(math.degrees(ROBOT_PARAMS["lean_limit_fell_rad"])))
    _, _, *tq = s.plot_data("torque")
    torques, tup, tlo = np.column_stack(tq[:4]), tq[6], tq[7]
    assert np.all(tup == 12.0) and np.all(tlo == -12.0)
    assert np.max(np.abs(torques)) > 0.1
    # Wheel speed: the rolling constraint's rates (no limit in the parameter file).
    tw, _, *w = s.plot_data("wheel_speed")
    keep = np.abs(tw - T) > 1e-12
    np.testing.assert_allclose(
        np.column_stack(w)[keep], [s.view.wheel_rate_rad_s[np.searchsorted(s.view.t_s, x)] for x in tw[keep]],
        atol=1e-9,
    )


def _fig4(scene_factory):
    h = scene_factory()
    s = h.scene
    fig4 = json.loads((Path(__file__).parent / "scenarios" / "fig4_three_waypoints.json").read_text())
    # the paper's mode: accel only shapes the allocation, so the plan breaks the robot's limits
    fig4["request"]["options"] = {**fig4["request"].get("options", {}), "accel_limit": "allocation"}
    assert s.import_json(json.dumps(fig4))
    assert s.wait_idle(120)
    assert s.last_error is None
    return h, s


def test_over_torque_plan_is_not_shown_as_certified(scene_factory):
    """D4: the paper's fig. 4 request at accel 2.0 needs more than the 12 N·m motors."""
    h, s = _fig4(scene_factory)
    resp = s.view.response
    samples = np.abs(np.asarray(resp["samples"]["torque"]))
    limit = ROBOT_PARAMS["motor_torque_limit_Nm"]
    assert samples.max() > limit  # the reference: the plan's own torque samples
    status = s.panel.status_md.content
    assert "certified**" not in status
    assert "LIMIT EXCEEDED" in status
    assert f"torque {samples.max():.2f} N·m > {limit:.2f} N·m" in status
    t = np.asarray(resp["samples"]["t"])
    over_t = t[np.any(samples > limit * (1 + 1e-6), axis=1)]
    assert f"at t {over_t[0]:.2f}–{over_t[-1]:.2f} s" in status
    # Marked on the torque plot: the over-limit series leaves the limit where a torque does.
    _, _, *tq = s.plot_data("torque")
    over_hi, over_lo = tq[4], tq[5]
    marked = (over_hi > limit) | (over_lo < -limit)
    assert marked.any() and np.all(np.max(np.abs(np.column_stack(tq[:4])), axis=1)[marked] > limit)
    assert "OVER" in s.plots.title("torque")
    # ... and on the 3D path: a magenta band over exactly those stretches, with a label.
    band = np.asarray(h.server.scene.get_handle_by_name("/plan/violations").points)
    base = np.column_stack([resp["samples"]["state"]["x"], resp["samples"]["state"]["y"]])
    for p in band[:, 0, :2]:
        assert np.min(np.linalg.norm(base - p, axis=1)) < 1e-6
    label = h.server.scene.get_handle_by_name("/plan/violation_label")
    assert "torque" in label.text
    # Back to a plan within every limit: the marks go.
    s.undo()
    assert s.wait_idle(120)
    assert "certified**" in s.panel.status_md.content
    assert h.server.scene.get_handle_by_name("/plan/violations") is None


def test_replanning_indicator_shows_only_while_planning(scene_factory):
    """D9: a visible indicator while a plan is computed, gone once it is drawn."""
    import threading

    gate = threading.Event()

    def slow_plan(req):
        gate.wait(30)
        return planner_core.plan(req)

    h = scene_factory()
    s = h.scene
    assert "⏳" not in s.panel.status_md.content
    s._replanner._plan_fn = slow_plan
    s.move_waypoint(3, 2.1, 0.1)
    time.sleep(0.3)
    assert s.planning and "⏳" in s.panel.status_md.content
    gate.set()
    assert s.wait_idle(120)
    assert not s.planning and "⏳" not in s.panel.status_md.content


# ---------------------------------------------------------------------------------------
# Editing


def test_gizmos_stay_on_the_ground_plane(scene_factory):
    h = scene_factory()
    for i in range(len(h.scene.waypoints)):
        g = h.server.scene.get_handle_by_name(f"/waypoints/wp_{i}")
        assert tuple(g.active_axes) == (True, True, False)
        assert g.disable_rotations is True
        assert g.position[2] == 0.0


def test_handles_are_screen_sized_with_a_yaw_ring_on_the_selection(scene_factory):
    """D10: screen-space gizmos, labels above them (and toggleable), a yaw ring (rotation
    about z only) on the selected waypoint that sets its yaw in one undo step."""
    from server.scene._nodes import GIZMO_PX

    h = scene_factory()
    s = h.scene
    g1 = h.server.scene.get_handle_by_name("/waypoints/wp_1")
    assert g1.fixed is True and g1.scale == GIZMO_PX >= 100
    label = h.server.scene.get_handle_by_name("/waypoints/wp_1/label")
    assert label.position[2] > 0.3  # above the sphere and the gizmo's plane
    assert "t 1." in label.text and "m/s" in label.text  # the hover info, in the label
    s.select(1)
    assert g1.disable_rotations is False and tuple(g1.active_axes) == (True, True, False)
    # The gizmo is turned to the waypoint's yaw (90°).
    assert _wrap(_quat_axis_angle(g1.wxyz, (0, 0, 1)) - math.pi / 2) == pytest.approx(0, abs=1e-9)
    # Turning the ring by +30° (wrapped angle from the gizmo) sets the yaw, unwrapped.
    w = s.waypoints[1]
    s.drag_event(1, 7, "start", (w.x_m, w.y_m), math.pi / 2)
    s.drag_event(1, 7, "update", (w.x_m, w.y_m), math.radians(120))
    s.drag_event(1, 7, "end", (w.x_m, w.y_m), math.radians(120))
    assert s.waypoints[1].yaw_rad == pytest.approx(math.radians(120))
    assert s.undo() and s.waypoints[1].yaw_rad == pytest.approx(math.pi / 2)
    # W3's yaw is π: a ring at −170° (wrapped) is +190°, not −170°.
    s.select(3)
    w3 = s.waypoints[3]
    s.drag_event(3, 7, "start", (w3.x_m, w3.y_m), math.pi)
    s.drag_event(3, 7, "end", (w3.x_m, w3.y_m), math.radians(-170))
    assert s.waypoints[3].yaw_rad == pytest.approx(math.radians(190))
    s.panel.labels_box.value = False
    assert not h.server.scene.get_handle_by_name("/waypoints/wp_0/label").visible


def test_drag_end_replans_through_the_moved_waypoint(scene_factory):
    h = scene_factory()
    s = h.scene
    before = s.plans_drawn
    assert s.move_waypoint(1, 0.7, 0.25)
    assert s.wait_idle(60)
    assert s.plans_drawn == before + 1 and s.last_error is None
    # The flat output passes the moved waypoint at its waypoint time.
    tw = s.view.waypoint_times_s[1]
    k = int(np.argmin(np.abs(s.view.t_s - tw)))
    result = planner_core.plan(s.view.request)
    np.testing.assert_allclose(result.trajectory.at_time(result.waypoint_times[1])[:2], [0.7, 0.25], atol=1e-6)
    # the scene's plan was warm-started: the same optimum to the allocation's tolerance
    assert tw == pytest.approx(result.waypoint_times[1], abs=1e-3)
    assert abs(s.view.t_s[k] - tw) <= 0.011
    assert h.server.scene.get_handle_by_name("/waypoints/wp_1").position[:2] == pytest.approx(
        (0.7, 0.25)
    )


def test_newer_edits_supersede_older_ones(scene_factory):
    h = scene_factory()
    s = h.scene
    for k in range(6):
        s.move_waypoint(1, 0.8, 0.02 * (k + 1))
    assert s.wait_idle(60)
    assert s.last_error is None, s.last_error
    assert s.view.request["waypoints"][1]["y"] == pytest.approx(0.12)
    assert s.view.request == {**s.state.to_request(
            sample_rate_hz=s.view.request["options"]["sample_rate"]
        ), "robot": s.robot_name}


def test_infeasible_edit_notifies_and_keeps_the_last_good_plan(scene_factory):
    h = scene_factory()
    s = h.scene
    good = s.view
    s.move_waypoint(2, 0.8, 0.0)  # onto W1 (same yaw): the planner refuses, naming W2
    assert s.wait_idle(60)
    assert s.view is good, "the last good plan stays on screen"
    assert s.last_error is not None and "/waypoints/2" in s.last_error
    assert 2 in s.failed_waypoints
    notice = s.notices[-1]
    assert notice.kind == "error" and "last good plan" in notice.body
    assert "rejected" in s.panel.status_md.content
    # The error stays in the status (not only in a notification) until a plan replaces it.
    time.sleep(0.5)
    assert "rejected" in s.panel.status_md.content
    # Undo brings the waypoint back and a fresh plan clears the error.
    assert s.undo()
    assert s.wait_idle(60)
    assert s.last_error is None and s.view is not good
    assert "rejected" not in s.panel.status_md.content


def test_limit_out_of_the_planners_range_is_refused_reverted_and_explained(scene_factory):
    """D5: the yaw-rate box's range is the robot's cap (from its singularity); 0, −1 and a
    value above the cap are refused, the box reverts, the tab is told why."""
    h = scene_factory()
    s = h.scene
    cap = planner_core.robot_singularity_rad_s()[1]
    assert s.limit_bounds("yaw_rate")[1] == pytest.approx(cap)
    box = s.panel.limit_numbers["yaw_rate"]
    drawn = s.plans_drawn
    for bad in (cap + 0.1, 0.0, -1.0):
        box.value = bad
        assert s.state.limits_dict["yaw_rate"] == 6.0
        assert box.value == 6.0, "the box reverts"
        assert s.notices[-1].title == "yaw rate refused"
    assert "yaw-rate cap" in s.notices[-3].body and f"{cap:.2f}" in s.notices[-3].body
    assert s.wait_idle(60) and s.plans_drawn == drawn, "a refused value is not planned"
    # A value the planner itself refuses (no trajectory that slow) is reverted after its reply.
    s.panel.limit_numbers["speed"].value = 1e-6  # segments past the 1e4 s cap: 422 /limits/speed
    assert s.wait_idle(60)
    assert s.state.limits_dict["speed"] == pytest.approx(1.0)
    assert s.panel.limit_numbers["speed"].value == pytest.approx(1.0)
    assert "/limits" in s.last_error and "reverted" in s.last_error
    assert "limits went back" in s.notices[-1].body


def test_one_control_change_run_is_one_undo_step_and_one_replan(scene_factory):
    """D8: a stepper held down (or a slider dragged) sends many values: one undo step,
    one replan."""
    h = scene_factory()
    s = h.scene
    drawn = s.plans_drawn
    box = s.panel.limit_numbers["speed"]
    for v in np.linspace(1.0, 0.6, 19)[1:]:
        box.value = float(v)
        time.sleep(0.02)
    assert s.wait_idle(60)
    assert s.plans_drawn == drawn + 1
    assert s.view.request["limits"]["speed"] == pytest.approx(0.6)
    assert s.undo()
    assert s.state.limits_dict["speed"] == 1.0, "one undo reverts the whole run"


def test_import_is_validated_before_it_touches_the_scene(scene_factory):
    """D7: 200 waypoints are refused with the field named; the scene keeps its set."""
    h = scene_factory()
    s = h.scene
    before, n_handles = s.state, len(h.scene.nodes.wp_handles)
    big = {"waypoints": [{"x": 0.1 * i, "y": 0.0, "yaw": 0.0} for i in range(200)]}
    assert not s.import_json(json.dumps(big))
    assert s.state == before and len(h.scene.nodes.wp_handles) == n_handles
    assert s.notices[-1].title == "Import refused" and "/waypoints" in s.notices[-1].body
    assert "64" in s.notices[-1].body and not [n for n in s.notices if n.title == "Imported"]


def test_a_click_next_to_a_waypoint_selects_it(scene_factory):
    """D15: within the pick radius a click selects the waypoint instead of adding one."""
    h = scene_factory()
    s = h.scene
    n = len(s.waypoints)
    w = s.waypoints[2]
    origin = (w.x_m + 0.03, w.y_m, 2.0)
    assert s.click_ground(origin, (0.0, 0.0, -1.0), pick_radius_m=0.05) is None
    assert s.selected == 2 and len(s.waypoints) == n
    assert s.click_ground(origin, (0.0, 0.0, -1.0), pick_radius_m=0.01) is not None
    assert len(s.waypoints) == n + 1


def test_click_on_ground_adds_and_inserts(scene_factory):
    h = scene_factory()
    s = h.scene
    n = len(s.waypoints)
    origin = (1.0, -3.0, 2.0)
    target = np.array([2.6, 0.7, 0.0])
    i = s.click_ground(origin, tuple(target - np.array(origin)))
    assert i == n and len(s.waypoints) == n + 1
    assert (s.waypoints[-1].x_m, s.waypoints[-1].y_m) == pytest.approx((2.6, 0.7))
    assert s.waypoints[-1].yaw_rad is None and s.selected == n
    # A ray pointing at the sky adds nothing.
    assert s.click_ground(origin, (0.0, 0.1, 1.0)) is None
    # With the insert toggle, a click near the segment W1-W2 inserts between them.
    s.panel.insert_box.value = True
    j = s.click_ground((1.0, -0.4, 3.0), (0.0, 0.45, -3.0))
    assert j == 2 and (s.waypoints[2].x_m, s.waypoints[2].y_m) == pytest.approx((1.0, 0.05))
    assert s.wait_idle(60)
    assert len(s.view.request["waypoints"]) == n + 2


def test_the_yaw_box_refuses_what_is_not_a_yaw_and_says_why(scene_factory):
    """D6: "1e9" (the number box showed it as 19°) and other non-yaws are refused: the
    yaw stays, the box shows it again, the tab is told why. Keys in a burst are one edit."""
    h = scene_factory()
    s = h.scene
    s.panel.sel_dropdown.value = "W1"
    box = s.panel.yaw_text
    assert box.value == "90"
    for typed, why in (("1e9", "beyond ±3600°"), ("-3700", "beyond ±3600°"), ("abc", "not a number"),
                       ("nan", "not a finite number"), ("", "empty")):
        n = len(s.notices)
        box.value = typed
        _wait_for(lambda n=n: any(x.title == "Yaw refused" for x in s.notices[n:]), f"the refusal of {typed!r}")
        refusal = next(x for x in s.notices[n:] if x.title == "Yaw refused")
        assert why in refusal.body and "stays 90°" in refusal.body, refusal
        assert s.waypoints[1].yaw_rad == pytest.approx(math.pi / 2)
        _wait_for(lambda: box.value == "90", "the box to show the yaw again")
    # A burst of keys ("1", "1e", "1e2") is one edit of what was typed last: 100°.
    undo_before = s._history.undo_label
    for typed in ("1", "1e", "1e2"):
        box.value = typed
        time.sleep(0.05)
    _wait_for(lambda: s.waypoints[1].yaw_rad == pytest.approx(math.radians(100.0)), "yaw 100°")
    assert s._history.undo_label != undo_before
    assert s.undo() and s.waypoints[1].yaw_rad == pytest.approx(math.pi / 2), "one undo step"


def test_yaw_field_free_yaw_checkbox_delete_and_mode(scene_factory):
    h = scene_factory()
    s = h.scene
    s.panel.sel_dropdown.value = "W1"
    assert s.selected == 1 and s.panel.yaw_text.value == "90"
    s.panel.yaw_text.value = "45"
    _wait_for(lambda: s.waypoints[1].yaw_rad == pytest.approx(math.pi / 4), "the typed yaw")
    s.panel.free_yaw_box.value = True
    assert s.waypoints[1].yaw_rad is None
    assert h.server.scene.get_handle_by_name("/waypoints/wp_1/label").text.startswith("W1 · free yaw")
    # The first waypoint's yaw cannot be freed.
    s.panel.sel_dropdown.value = "W0"
    assert s.panel.free_yaw_box.disabled
    assert not s.set_yaw(0, None) and s.waypoints[0].yaw_rad == 0.0
    s.panel.mode_dropdown.value = "box"
    assert s.state.mode == "box"
    s.panel.sel_dropdown.value = "W2"
    s.panel.delete_button.value = True  # clicks it
    assert len(s.waypoints) == 3
    assert s.wait_idle(60)
    assert s.last_error is None
    assert s.view.request["options"]["velocity_constraint"] == "box"
    assert len(s.view.request["waypoints"]) == 3
    assert s.view.response["diagnostics"]["certified"] is True
    assert [w.get("yaw") for w in s.view.request["waypoints"]] == [0.0, None, math.pi]


def test_undo_redo_restores_states_and_plans(scene_factory):
    h = scene_factory()
    s = h.scene
    original = s.state
    s.move_waypoint(2, 1.3, -0.2)
    moved = s.state
    s.undo()
    assert s.state == original
    assert h.server.scene.get_handle_by_name("/waypoints/wp_2").position[:2] == pytest.approx(
        (1.2, 0.0)
    )
    s.redo()
    assert s.state == moved
    s.panel.undo_redo.value = "Undo"  # the button group
    assert s.state == original
    assert s.wait_idle(60)
    assert s.view.request["waypoints"] == original.to_request()["waypoints"]


def test_limit_sliders_and_replan_button(scene_factory):
    h = scene_factory()
    s = h.scene
    d0 = s.view.duration_s
    s.panel.limit_numbers["speed"].value = 0.5
    assert s.wait_idle(60)
    assert s.view.request["limits"]["speed"] == 0.5
    assert s.view.duration_s > d0
    assert s.view.response["diagnostics"]["max_speed_ratio"] <= 1 + 1e-6
    drawn = s.plans_drawn
    s.panel.replan_button.value = True
    assert s.wait_idle(60)
    assert s.last_error is None, s.last_error
    assert s.plans_drawn == drawn + 1
    assert "Duration" in s.panel.status_md.content and "certified" in s.panel.status_md.content
    assert "Solve " in s.panel.status_md.content


# ---------------------------------------------------------------------------------------
# Playback


def test_play_pause_scrub_speed(scene_factory):
    h = scene_factory()
    s = h.scene
    s.panel.loop_box.value = False
    s.panel.speed_slider.value = 2.0
    t0 = time.perf_counter()
    s.panel.play_button.value = True  # Play
    assert s.playing and s.panel.play_button.label == "Pause"
    time.sleep(0.5)
    s.panel.play_button.value = True  # Pause
    elapsed = time.perf_counter() - t0
    assert not s.playing and s.panel.play_button.label == "Play"
    t_paused = s.t_s
    # Never ahead of 2 × the wall time played (how far behind depends on the machine's
    # load; the rate itself is checked on PlaybackClock below, not on wall-clock frames).
    # (The first tick after Play may count up to one tick period from before it.)
    assert 0.0 < t_paused <= 2 * (elapsed + 1.5 / s.anim_rate_hz), (t_paused, elapsed)
    time.sleep(0.3)
    assert s.t_s == t_paused, "pausing stops the clock"
    assert s.last_pose.t_s == pytest.approx(t_paused)
    # Scrubbing moves the robot while paused, and leaves it there.
    s.panel.time_slider.value = 0.75
    assert s.t_s == pytest.approx(0.75) and s.last_pose.t_s == pytest.approx(0.75)
    time.sleep(0.2)
    assert s.last_pose.t_s == pytest.approx(0.75)
    # Without loop, playback stops at the end.
    s.seek(s.view.duration_s - 0.05)
    s.play()
    deadline = time.monotonic() + 10.0  # 25 ms of playback; generous for a loaded machine
    while s.playing and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not s.playing and s.t_s == pytest.approx(s.view.duration_s)


def test_playback_clock_advances_at_the_speed_factor_and_loops_or_stops():
    from server.scene import PlaybackClock

    c = PlaybackClock(speed_factor=2.0, loop=False)
    assert not c.advance(0.5, 3.0) and c.t_s == 0.0, "paused: no motion"
    c.play(3.0)
    assert not c.advance(0.5, 3.0) and c.t_s == pytest.approx(1.0)
    assert c.advance(1.5, 3.0) and c.t_s == 3.0 and not c.playing, "stops at the end"
    c.play(3.0)
    assert c.t_s == 0.0, "play at the end restarts"
    c.loop = True
    c.advance(1.75, 3.0)
    assert c.t_s == pytest.approx(0.5) and c.playing, "loops"
    c.set_speed_factor(100.0)
    assert c.speed_factor == 10.0


def test_animation_runs_near_30_hz_not_faster(scene_factory):
    h = scene_factory()
    s = h.scene
    poses = []
    orig = s._apply_pose_now

    def counting(**kw):
        poses.append(time.perf_counter())
        return orig(**kw)

    s._apply_pose_now = counting
    s.play()
    time.sleep(1.0)
    s.pause()
    n = len(poses)
    assert n <= 35, f"{n} frames in 1 s: faster than 30 Hz"
    assert n >= 10, f"{n} frames in 1 s: the animation thread starves"


# ---------------------------------------------------------------------------------------
# Import, export, autosave


def test_export_import_round_trip_in_the_contract_format(scene_factory):
    h = scene_factory()
    s = h.scene
    exported = s.export_plan()
    assert exported["status"] == "ok"
    planner_core.PlanRequest.from_dict(exported["request"])  # a valid contract request
    assert exported["duration"] == pytest.approx(s.view.duration_s)
    wp = s.export_waypoints()
    planner_core.PlanRequest.from_dict(wp)
    s.move_waypoint(1, 0.5, 0.5)
    assert s.import_json(json.dumps(wp))
    assert s.export_waypoints() == wp
    # A scenario file and an exported plan import too.
    assert s.import_json(json.dumps(exported))
    assert s.export_waypoints()["waypoints"] == exported["request"]["waypoints"]
    # Garbage is refused with a notification naming the field.
    n = len(s.notices)
    assert not s.import_json('{"waypoints": [{"x": 0, "y": 0}, {"x": "a", "y": 1}]}')
    assert len(s.notices) == n + 1 and "/waypoints/0/yaw" in s.notices[-1].body
    assert not s.import_json("not json")


def test_autosave_survives_a_restart(scene_factory, tmp_path):
    h = scene_factory()
    s = h.scene
    s.move_waypoint(1, 0.75, 0.3)
    s.add_waypoint(2.5, 0.5)
    s.set_limit("speed", 0.8)
    s.set_mode("box")
    saved = s.state
    assert s.wait_idle(60)
    path = tmp_path / "autosave.json"
    on_disk = json.loads(path.read_text())
    planner_core.PlanRequest.from_dict({k: v for k, v in on_disk.items() if k != "saved_by"})
    assert [p.name for p in tmp_path.iterdir()] == ["autosave.json"], "no temporary files left"
    h.stop()
    h2 = scene_factory()  # same autosave path: a restart
    assert h2.scene.restored_from_autosave
    assert h2.scene.state == saved
    assert h2.scene.view.request["waypoints"] == saved.to_request()["waypoints"]
    assert len(h2.scene.nodes.wp_handles) == 5


def test_binds_loopback_by_default(scene_factory):
    h = scene_factory(autosave=False)
    assert h.host == "127.0.0.1" and h.url.startswith("http://127.0.0.1:")
    import urllib.request

    with urllib.request.urlopen(h.url, timeout=10) as resp:
        assert resp.status == 200
        assert b"<html" in resp.read(2000).lower()


# ---------------------------------------------------------------------------------------
# Properties of the pure parts


@given(
    st.floats(-5, 5),
    st.floats(-5, 5),
    st.floats(0.2, 5),
    st.floats(-4, 4),
    st.floats(-4, 4),
)
def test_ground_hit_is_on_the_ray_and_the_ground(ox, oy, oz, gx, gy):
    origin = (ox, oy, oz)
    d = (gx - ox, gy - oy, -oz)
    hit = _ground_hit(origin, d)
    assert hit == pytest.approx((gx, gy), abs=1e-9)
    assert _ground_hit(origin, (d[0], d[1], oz)) is None  # pointing up


@settings(max_examples=60)
@given(st.lists(st.sampled_from(["edit", "undo", "redo"]), max_size=30))
def test_undo_redo_matches_a_list_model(ops):
    start = _state([(0, 0, 0.0), (1, 0, None)])
    hist = EditHistory(start)
    past, future, cur = [], [], start
    for k, op in enumerate(ops):
        if op == "edit":
            new = cur.replace(waypoints=(*cur.waypoints[:1], EditWaypoint(10.0 + k, 0.0, None)))
            assert hist.push(new)
            past.append(cur)
            future.clear()
            cur = new
        elif op == "undo" and past:
            assert hist.undo()
            future.append(cur)
            cur = past.pop()
        elif op == "redo" and future:
            assert hist.redo()
            past.append(cur)
            cur = future.pop()
        else:
            assert not (hist.undo() if op == "undo" else hist.redo())
        assert hist.current == cur


def test_ghost_shows_the_simulated_tvlqr_robot_beside_the_planned_one(scene_factory):
    h = scene_factory()
    s = h.scene
    ghost_root = h.server.scene.get_handle_by_name("/ghost")
    assert not ghost_root.visible
    # D17: the ghost's meshes are not in the first render; they come when it is shown.
    assert h.server.scene.get_handle_by_name("/ghost/visual/body_link") is None
    s.panel.ghost_box.value = True
    s.set_show_ghost(True, wait=True)
    assert s.ghost is not None and s.ghost.plan is s.view
    assert ghost_root.visible
    from server.scene._ghost import GHOST_DISTURBED

    # D16: by default the ghost runs with model mismatch, noise and a start offset.
    sim = planner_core.simulate(planner_core.plan(s.view.request), GHOST_DISTURBED)
    tk = float(sim.t_s[len(sim.t_s) // 3])
    s.seek(tk)
    k = len(sim.t_s) // 3
    np.testing.assert_allclose(ghost_root.position[:2], sim.state[k, :2], atol=1e-6)
    assert _wrap(_quat_axis_angle(ghost_root.wxyz, (0, 0, 1)) - sim.state[k, 2]) == pytest.approx(
        0, abs=1e-6
    )
    # Tracking works: the ghost stays within a few centimetres of the planned robot.
    assert (
        np.hypot(ghost_root.position[0] - s.last_pose.x_m, ghost_root.position[1] - s.last_pose.y_m)
        < 0.05
    )
    assert "RMS position error" in s.panel.ghost_md.content
    # Visibly apart: a centimetre-scale error, not the nominal sub-millimetre one.
    assert s.ghost.rms_position_error_m > 0.005
    assert f"{1e3 * sim.rms_position_error_m:.1f} mm" in s.panel.ghost_md.content
    trail = np.asarray(h.server.scene.get_handle_by_name("/ghost_trail").points)
    assert np.min(np.linalg.norm(trail[:, 0, :2] - sim.state[0, :2], axis=1)) < 1e-6
    s.panel.ghost_box.value = False
    assert not ghost_root.visible
    assert h.server.scene.get_handle_by_name("/ghost_trail") is None


def test_scene_does_not_import_the_http_api():
    import subprocess
    import sys

    code = "import sys, server.scene; print('server.api' in sys.modules, 'server.scene' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert out.stdout.split() == ["False", "True"]


def test_autosave_unreadable_is_kept_aside_and_the_start_says_so(tmp_path):
    """D2: a corrupt autosave is never overwritten silently; the start says what happened."""
    path = tmp_path / "autosave.json"
    path.write_text("{ not json")
    h = start_scene("127.0.0.1", 0, autosave_path=path)
    try:
        assert h.scene.wait_idle(120)
        kept = list(tmp_path.glob("autosave.json.unreadable-*"))
        assert len(kept) == 1 and kept[0].read_text() == "{ not json"
        status = h.scene.panel.status_md.content
        assert "could not be read" in status and kept[0].name in status
    finally:
        h.stop()


def test_serve_cli_autosave_flags(tmp_path, monkeypatch):
    """D2: `cmd-planner serve` autosaves by default to the documented per-user place."""
    from server.__main__ import build_parser
    from server.scene import default_autosave_path

    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path))
    assert default_autosave_path() == tmp_path / "cmd-planner" / "scene_autosave.json"
    args = build_parser().parse_args(["serve"])
    assert args.autosave is None and not args.no_autosave  # None: the default path
    args = build_parser().parse_args(["serve", "--autosave", "x.json", "--no-autosave"])
    assert args.autosave == "x.json" and args.no_autosave


def test_the_default_lights_cast_no_shadows_unless_asked(tmp_path):
    """Issue 15 (the view's latency): shadow maps are rendered every frame, in software in
    a browser without a GPU; the scene's lights cast none by default, and do on request."""
    from viser import _messages

    def lights(h):
        buf = h.server._websock_server.get_message_buffer()
        return [m for m in list(buf.message_from_id.values())
                if isinstance(m, _messages.EnableLightsMessage)]

    h = start_scene("127.0.0.1", 0, autosave_path=None)
    try:
        sent = lights(h)
        assert sent and sent[-1].enabled and not sent[-1].cast_shadow
    finally:
        h.stop()
    h = start_scene("127.0.0.1", 0, autosave_path=None, shadows=True)
    try:
        sent = lights(h)
        assert sent and sent[-1].enabled and sent[-1].cast_shadow
    finally:
        h.stop()


def test_the_ground_grid_is_a_few_screen_pixel_lines_not_a_shader_plane(scene_factory):
    """Issue 15 (the view's frame rate): viser's grid runs a fragment shader on every pixel
    its plane covers, the dearest element of a frame in software WebGL (~40 of 115 ms at
    1280×720, tests/bench/bench_scene_frames.py); the ground is 1 m lines in screen
    pixels instead, across the same 12 m square (docs/scene.md)."""
    h = scene_factory(autosave=False)
    ground = h.server.scene.get_handle_by_name("/ground")
    assert isinstance(ground, viser.LineSegmentsHandle), type(ground)
    from server.scene._nodes import GROUND_LINE_SPACING_M, GROUND_SIZE_M

    assert ground.thickness_units == "screen" and ground.thickness <= 1.5, ground.thickness
    pts = np.asarray(ground.points)
    assert np.allclose(pts[:, :, 2], 0.0)  # on the ground
    assert pts[:, :, :2].min() == -GROUND_SIZE_M / 2 and pts[:, :, :2].max() == GROUND_SIZE_M / 2
    n_per_axis = round(GROUND_SIZE_M / GROUND_LINE_SPACING_M) + 1
    assert len(pts) == 2 * n_per_axis  # every line spans the square: no 0.25 m cells
    assert not any(isinstance(hd, viser.GridHandle)
                   for hd in h.server.scene._handle_from_node_name.values())


def test_every_line_is_drawn_in_screen_pixels(scene_factory):
    """Issue 15 (the view's latency): viser draws a world-unit line twice (a core and an
    alpha-blended fringe); in software WebGL that made a frame about a quarter dearer, so
    the path, flat path, arrows, yaw marks, preview, violation band and trail are all
    screen-unit lines (docs/scene.md, bench_scene_browser.py)."""
    h = scene_factory()
    s = h.scene
    w = s.waypoints[2]
    s.drag_event(2, 7, "start", (w.x_m, w.y_m))
    s.drag_event(2, 7, "update", (w.x_m, w.y_m + 0.05))  # the preview is drawn
    _wait_for(lambda: h.server.scene.get_handle_by_name("/plan/preview") is not None, "a preview")
    s.drag_event(2, 7, "end", (w.x_m, w.y_m + 0.05))
    assert s.wait_idle(120)
    names = ["/plan/path", "/plan/flat_path", "/plan/yaw_arrows", "/plan/preview"]
    names += [f"/waypoints/wp_{i}/yaw" for i in range(len(s.waypoints))]
    for name in names:
        line = h.server.scene.get_handle_by_name(name)
        assert isinstance(line, viser.LineSegmentsHandle), name
        assert line.thickness_units == "screen" and 1.0 <= line.thickness <= 20.0, (
            name, line.thickness_units, line.thickness)
