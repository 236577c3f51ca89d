"""Concurrent editing in the scene, server side: two tabs (client ids) dragging, undoing and
restructuring the same shared waypoint set, against a real viser server and the real
planner. The gizmo callback calls ``drag_event`` with the tab's own position; these tests
call it the same way."""

from __future__ import annotations

import time

import numpy as np
import pytest

from server.scene import EditHistory, EditState, EditWaypoint, start_scene

A, B = 101, 202  # two tabs


@pytest.fixture
def scene(tmp_path):
    h = start_scene("127.0.0.1", 0, autosave_path=tmp_path / "autosave.json")
    assert h.scene.wait_idle(120)
    yield h
    h.stop()


def _notices(s, client_id, title):
    return [n for n in s.notices if n.client_id == client_id and n.title == title]


def _wait(pred, timeout_s=30.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)
    return False


def test_a_drag_locks_its_waypoint_and_the_other_tab_is_refused(scene):
    """D3: A's release saves A's own position, never B's unfinished one; B is told."""
    s = scene.scene
    w1 = s.waypoints[1]
    s.drag_event(1, A, "start", (w1.x_m, w1.y_m))
    s.drag_event(1, B, "start", (w1.x_m, w1.y_m))
    s.drag_event(1, A, "update", (0.9, 0.2))
    s.drag_event(1, B, "update", (0.5, -0.4))  # B's unfinished position
    # Everyone sees who holds it: the label, the colour and the status.
    label = scene.server.scene.get_handle_by_name("/waypoints/wp_1/label")
    assert f"held by tab {A}" in label.text
    assert f"W1 is held by tab {A}" in s.panel.status_md.content
    # B's update put the shared gizmo back where A has it.
    gizmo = scene.server.scene.get_handle_by_name("/waypoints/wp_1")
    np.testing.assert_allclose(gizmo.position[:2], (0.9, 0.2))
    s.drag_event(1, A, "end", (0.5, -0.4))  # the handle may hold B's position by now
    assert (s.waypoints[1].x_m, s.waypoints[1].y_m) == (0.9, 0.2)
    s.drag_event(1, B, "end", (0.5, -0.4))
    assert (s.waypoints[1].x_m, s.waypoints[1].y_m) == (0.9, 0.2)
    refused = _notices(s, B, "Drag refused")
    assert len(refused) == 1 and f"held by tab {A}" in refused[0].body
    assert not _notices(s, A, "Drag refused")
    np.testing.assert_allclose(gizmo.position[:2], (0.9, 0.2))
    assert s.wait_idle(120) and s.last_error is None
    assert s.view.request["waypoints"][1]["x"] == 0.9
    # Released: B can take it now.
    s.drag_event(1, B, "start", (0.9, 0.2))
    s.drag_event(1, B, "update", (1.0, 0.1))
    s.drag_event(1, B, "end", (1.0, 0.1))
    assert (s.waypoints[1].x_m, s.waypoints[1].y_m) == (1.0, 0.1)
    assert "held by" not in s.panel.status_md.content


def test_shared_undo_names_the_author_and_tells_everyone(scene):
    """D12: the history is shared, each step shows its author; undoing another tab's edit
    is announced to every tab."""
    s = scene.scene
    with s.acting_as(A):
        s.move_waypoint(2, 1.3, 0.2)
    assert f"undo move W2 (tab {A})" in s.panel.status_md.content
    with s.acting_as(B):
        assert s.undo()
    told = [n for n in s.notices if n.client_id is None and "undid" in n.title]
    assert told and f"“move W2” by tab {A}" in told[-1].body and f"tab {B}" in told[-1].body
    assert f"redo move W2 (tab {A})" in s.panel.status_md.content
    # Undoing one's own edit is not announced.
    n_before = len(s.notices)
    with s.acting_as(B):
        s.set_limit("speed", 0.9)
        s.undo()
    assert not [n for n in s.notices[n_before:] if "undid" in n.title]


def test_a_structural_edit_during_a_drag_interrupts_it_visibly(scene):
    """No silent loss: B adds a waypoint while A drags W3; A's drag is not applied to a
    renumbered set, and A is told."""
    s = scene.scene
    s.drag_event(3, A, "start", (2.0, 0.0))
    s.drag_event(3, A, "update", (2.2, 0.3))
    # B cannot delete the held waypoint...
    with s.acting_as(B):
        assert not s.delete_waypoint(3)
    assert _notices(s, B, "Cannot delete")
    # ... but inserting renumbers the set: A's lock breaks and A is told.
    with s.acting_as(B):
        s.add_waypoint(0.4, 0.3, insert=True)
    assert _notices(s, A, "Drag interrupted")
    before = s.waypoints
    s.drag_event(3, A, "end", (2.2, 0.3))
    assert s.waypoints == before


def test_the_path_previews_a_drag_and_the_certified_plan_replaces_it(scene):
    """D11: during a drag the closed-form plan at the current durations is drawn through
    the gizmo; after release the certified plan replaces it."""
    s = scene.scene
    s.drag_event(1, A, "start", (0.8, 0.0))
    target = (0.85, 0.35)
    s.drag_event(1, A, "update", target)
    assert _wait(lambda: scene.server.scene.get_handle_by_name("/plan/preview") is not None)
    pts = np.asarray(scene.server.scene.get_handle_by_name("/plan/preview").points)
    # The closed-form plan interpolates its waypoints: it passes through the gizmo.
    d = np.min(np.linalg.norm(pts[:, 0, :2] - np.asarray(target), axis=1))
    assert d < 0.03, d
    s.drag_event(1, A, "end", target)
    assert s.wait_idle(120) and s.last_error is None
    assert _wait(lambda: scene.server.scene.get_handle_by_name("/plan/preview") is None)


def test_history_labels_follow_undo_and_redo():
    st = EditState((EditWaypoint(0, 0, 0), EditWaypoint(1, 0, None)), (("speed", 1.0),))
    h = EditHistory(st)
    from server.scene._edits import EditLabel

    h.push(st.replace(mode="none"), EditLabel("mode none", "tab 1"))
    assert str(h.undo_label) == "mode none (tab 1)" and h.redo_label is None
    h.undo()
    assert h.undo_label is None and str(h.redo_label) == "mode none (tab 1)"
    h.redo()
    assert str(h.undo_label) == "mode none (tab 1)"
