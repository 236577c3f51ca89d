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
    assert _wait(lambda: not scene.server.scene.get_handle_by_name("/plan/preview").visible)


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


class _Sent:
    """Every message the scene broadcasts to the tabs, with whether it went out inside an
    atomic batch (viser's buffer holds those back and sends them as one window)."""

    def __init__(self, server):
        self.buffer = server._websock_server.get_message_buffer()
        self.log: list[tuple[str, str, bool]] = []
        push = self.buffer.push

        def spy(message):
            name = str(getattr(message, "name", "") or "")
            if type(message).__name__ == "GuiUpdateMessage":  # a GUI element: uuid:props
                name = f"{message.uuid}:{','.join(sorted(message.updates))}"
            self.log.append((type(message).__name__, name, self.buffer.atomic_counter > 0))
            return push(message)

        self.buffer.push = spy

    def created(self, prefix: str) -> list[str]:
        """Scene nodes created (or re-created) under ``prefix``."""
        return [n for kind, n, _ in self.log
                if n.startswith(prefix) and kind.endswith("Message") and kind not in (
                    "SceneNodeUpdateMessage", "SetPositionMessage", "SetOrientationMessage",
                    "SetSceneNodeVisibilityMessage", "RemoveSceneNodeMessage")]


def test_a_plan_reaches_the_tabs_as_one_batch_of_in_place_updates(scene):
    """Issue 15 (the view's latency): after a drag, the new plan is sent as one atomic
    batch; the path's nodes are updated in place, not re-created; the yaw marks of the
    waypoints that did not turn are not re-sent; the preview is created once per scene,
    not once per preview."""
    s = scene.scene
    sent = _Sent(scene.server)
    drawn = s.plans_drawn
    w = s.waypoints[2]
    s.drag_event(2, A, "start", (w.x_m, w.y_m))
    for k in range(1, 6):
        s.drag_event(2, A, "update", (w.x_m, w.y_m + 0.02 * k))
        time.sleep(0.08)
    released = len(sent.log)
    s.drag_event(2, A, "end", (w.x_m, w.y_m + 0.1))
    assert s.wait_idle(120) and s.plans_drawn == drawn + 1 and s.last_error is None
    time.sleep(0.5)  # long enough for the playback thread to have ticked
    assert s.waypoints[2].y_m == pytest.approx(w.y_m + 0.1)
    # Each chart's data goes out once for the plan, inside its batch (it went twice,
    # the second time from the playback thread, outside it, now and then).
    charts = {f"{h._impl.uuid}:data": name for name, h in s.plots.handles.items()}
    data = [(charts[n], a) for k, n, a in sent.log[released:] if n in charts]
    assert sorted(name for name, _ in data) == sorted(charts.values()), data
    assert all(a for _, a in data), data
    assert sent.created("/plan/") in ([], ["/plan/preview"]), sent.created("/plan/")
    assert sent.created("/waypoints/") == [], "unchanged waypoint nodes were re-sent"
    preview_updates = [k for k, n, _ in sent.log if n == "/plan/preview" and k == "SceneNodeUpdateMessage"]
    assert len(preview_updates) >= 2, "the preview did not follow the drag"
    path = [atomic for k, n, atomic in sent.log if n == "/plan/path"]
    assert path and all(path), "the plan's path went out outside a batch"
    # The status saying the plan is drawn goes out in the same batch as the path.
    last = max(i for i, (_, n, _a) in enumerate(sent.log) if n == "/plan/path")
    after = [a for k, _n, a in sent.log[last:] if k == "GuiUpdateMessage"]
    assert after and all(after)


def test_a_drags_release_is_planned_without_the_debounce(tmp_path):
    """A release is final: its plan starts at once (the debounce is for bursts of edits)."""
    h = start_scene("127.0.0.1", 0, autosave_path=None, debounce_s=5.0)
    try:
        s = h.scene
        assert s.wait_idle(120)
        w = s.waypoints[1]
        drawn = s.plans_drawn
        s.drag_event(1, A, "start", (w.x_m, w.y_m))
        s.drag_event(1, A, "update", (w.x_m, w.y_m + 0.1))
        s.drag_event(1, A, "end", (w.x_m, w.y_m + 0.1))
        assert s.wait_idle(120) and s.last_error is None and s.plans_drawn == drawn + 1
        assert s.waypoints[1].y_m == pytest.approx(w.y_m + 0.1)
        assert s.last_edit_to_drawn_s < 4.0, s.last_edit_to_drawn_s
        # A click still waits for the debounce: a burst of clicks is one replan.
        s.click_ground((2.6, 0.6, 1.0), (0.0, 0.0, -1.0), insert=None, pick_radius_m=0.0)
        assert s.wait_idle(120) and s.plans_drawn == drawn + 2
        assert s.last_edit_to_drawn_s >= 5.0, s.last_edit_to_drawn_s
    finally:
        h.stop()
