"""The 3D scene's nodes: the ground, the robot and its ghost from the URDF, the waypoint
spheres/labels/gizmos, and the plan's path, flat path and heading arrows."""

from __future__ import annotations

import asyncio
import concurrent.futures
import math
import threading
import time
import warnings
from typing import TYPE_CHECKING, Any

import numpy as np
import viser
from viser.extras import ViserUrdf

from ._edits import DEFAULT_LIMITS, EditWaypoint
from ._limits import LimitCheck
from ._robot import RobotGeometry, load_urdf
from ._view import PlanView, RobotPose

if TYPE_CHECKING:
    from ._controller import SceneController

from ._editing import ground_hit

COLOUR_FIXED_YAW = (40, 90, 220)
COLOUR_FREE_YAW = (240, 150, 30)
COLOUR_SELECTED = (250, 215, 0)
COLOUR_FAILED = (220, 30, 30)
COLOUR_HELD = (150, 60, 200)
COLOUR_PREVIEW = (0, 170, 220)
COLOUR_GHOST_TRAIL = (40, 170, 60)
GIZMO_PX = 110.0
"""The waypoint gizmos' size in screen pixels (``fixed``: the same at any zoom)."""
COLOUR_FLAT_PATH = (170, 170, 205)
COLOUR_YAW_ARROW = (60, 60, 60)
COLOUR_VIOLATION = (255, 0, 255)
LINE_UNITS = "screen"
"""Every line's thickness is in screen pixels. viser draws a world-unit line twice (an
opaque core and an alpha-blended antialiasing fringe), and in a browser without a GPU
(software WebGL) that made each rendered frame about a quarter dearer (docs/scene.md)."""
PATH_PX = 4.0
FLAT_PATH_PX = 1.8
YAW_ARROW_PX = 2.2
PREVIEW_PX = 3.3
VIOLATION_PX = 16.0
YAW_MARK_PX = 2.6
GHOST_TRAIL_PX = 2.6
"""Line thicknesses, pixels: at the initial camera's depth (about 3.5 m) the widths the
lines had in metres (0.02 m path, 0.008 m flat path, 0.01 m arrows, 0.015 m preview,
0.012 m yaw marks and trail; the violation band a little under its 0.1 m)."""
GROUND_SIZE_M = 12.0
"""The ground grid's side, metres (centred on the origin, as the old shader grid was)."""
GROUND_LINE_SPACING_M = 1.0
"""The ground grid's line spacing, metres: the old grid's 1 m section lines. Its 0.25 m
cell lines are gone: viser's grid is a fragment shader run on every pixel the 12 m plane
covers, and in a browser without a GPU (software WebGL) that was the dearest element of a
frame (about 40 of 115 ms at 1280×720; 26 one-pixel lines cost about 12; docs/scene.md)."""
GROUND_PX = 1.0
"""The ground lines' thickness, pixels."""
COLOUR_GROUND = (140, 140, 140)
"""viser's grid section colour."""


def wxyz_z(yaw: float) -> tuple[float, float, float, float]:
    """A rotation by ``yaw`` about +z as a quaternion (w, x, y, z)."""
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def ground_segments(
    size_m: float = GROUND_SIZE_M, spacing_m: float = GROUND_LINE_SPACING_M
) -> np.ndarray:
    """The ground grid as (N, 2, 3) line segments on z = 0: lines along x and along y every
    ``spacing_m``, across a square of side ``size_m`` centred on the origin."""
    h = size_m / 2
    k = np.arange(-h, h + 1e-9, spacing_m)
    along_y = np.stack([np.column_stack([k, -np.full_like(k, h), np.zeros_like(k)]),
                        np.column_stack([k, np.full_like(k, h), np.zeros_like(k)])], axis=1)
    along_x = along_y[:, :, [1, 0, 2]]
    return np.concatenate([along_y, along_x])


def yaw_mark(w: EditWaypoint) -> tuple[np.ndarray, np.ndarray]:
    """A fixed yaw: an arrow along x_b. A free yaw: a dashed ring."""
    if w.yaw_rad is None:
        angles = np.linspace(0, 2 * math.pi, 25)
        pts = np.column_stack([0.13 * np.cos(angles), 0.13 * np.sin(angles), np.full(25, 0.01)])
        segs = np.stack([pts[0:-1:2], pts[1::2]], axis=1)
        return segs, np.array(COLOUR_FREE_YAW, dtype=np.uint8)
    d = np.array([math.cos(w.yaw_rad), math.sin(w.yaw_rad), 0.0])
    side = np.array([-d[1], d[0], 0.0])
    z = np.array([0.0, 0.0, 0.01])
    tip = z + 0.25 * d
    segs = np.array(
        [[z, tip], [tip, tip - 0.07 * d + 0.05 * side], [tip, tip - 0.07 * d - 0.05 * side]]
    )
    return segs, np.array(COLOUR_FIXED_YAW, dtype=np.uint8)


class SceneNodes:
    """Builds and updates every node under ``server.scene`` (shared by all tabs)."""

    def __init__(
        self, server: viser.ViserServer, geometry: RobotGeometry, controller: SceneController
    ) -> None:
        self.server = server
        self.controller = controller
        self._draw_lock = threading.Lock()
        self._robot_lock = threading.Lock()
        """Held while the robot's nodes are built or posed (a leaf lock: nothing else is
        taken inside it)."""
        self._node_click_at: dict[int, float] = {}
        self.pick_radius_m = lambda client, hit: 0.0
        """(client, ground point) → the pick radius in metres (set by the scene)."""
        self._drag_executor = concurrent.futures.ThreadPoolExecutor(1, "scene-drag")
        self.wp_handles: list[dict[str, Any]] = []
        s = server.scene
        s.set_up_direction("+z")
        s.add_line_segments(
            "/ground", ground_segments(), np.array(COLOUR_GROUND, dtype=np.uint8),
            thickness=GROUND_PX, thickness_units=LINE_UNITS,
        )
        self.robot_root = s.add_frame("/robot", show_axes=False)
        # The simulated (TVLQR) robot: a translucent copy, hidden until asked for.
        self.ghost_root = s.add_frame("/ghost", show_axes=False, visible=False)
        self._urdf: ViserUrdf | None = None
        self._ghost_urdf: ViserUrdf | None = None
        self.set_robot(geometry)
        server.initial_camera.position = (0.9, -3.3, 2.5)
        server.initial_camera.look_at = (1.6, 0.2, 0.4)

        @s.on_click()
        async def _(event: viser.SceneClickEvent) -> None:
            await self._on_scene_click(event, insert=None)

        @s.on_click(modifier="shift")
        async def _(event: viser.SceneClickEvent) -> None:
            await self._on_scene_click(event, insert=True)

    def set_robot(self, geometry: RobotGeometry) -> None:
        """Draw ``geometry``'s robot from its own URDF (mesh visuals included), replacing
        the one drawn; the ghost follows when next shown."""
        with self._robot_lock:
            self.geometry = geometry
            self.robot_urdf = load_urdf(geometry.urdf_path)
            """The drawn robot's URDF, meshes loaded (``package://``/relative URIs resolved)."""
            for old in (self._urdf, self._ghost_urdf):
                if old is not None:
                    with warnings.catch_warnings():  # it removes children its parents took along
                        warnings.simplefilter("ignore")
                        old.remove()
            self._urdf = ViserUrdf(self.server, self.robot_urdf, root_node_name="/robot")
            # The ghost's meshes are sent when first shown: half the first render's payload.
            self._ghost_urdf = None
            self._ghost_lean: Any = None
            self._lean_mj = next(mj for mj in geometry.moving_joints if mj.name == geometry.lean_joint)
            self.joint_names = tuple(self._urdf.get_actuated_joint_names())
            # Pose the lean and wheel frames directly (5 rotations) instead of running the
            # URDF's forward kinematics every frame; fixed joints never move.
            frames: list[tuple[int, Any, Any]] | None = []
            for mj in geometry.moving_joints:
                handle = self.server.scene.get_handle_by_name(f"/robot/visual/{mj.child_path}")
                if handle is None:
                    frames = None
                    break
                frames.append((self.joint_names.index(mj.name), mj, handle))
            self._joint_frames = frames

    async def _on_scene_click(self, event: viser.SceneClickEvent, *, insert: bool | None) -> None:
        # Async so that it runs in order after a waypoint sphere's click (also async):
        # a click that selected a waypoint must not also add one.
        if time.monotonic() - self._node_click_at.get(event.client_id, -1.0) < 0.5:
            return
        loop = asyncio.get_running_loop()
        ctl = self.controller
        hit = ground_hit(event.ray_origin, event.ray_direction)
        radius = 0.0 if hit is None else self.pick_radius_m(event.client, hit)

        def click() -> None:
            with ctl.acting_as(event.client_id):
                ctl.click_ground(
                    event.ray_origin, event.ray_direction, insert=insert, pick_radius_m=radius
                )

        await loop.run_in_executor(None, click)

    # ---- waypoints

    def sync_waypoints(
        self,
        wps: tuple[EditWaypoint, ...],
        selected: int | None,
        failed: frozenset[int],
        held: dict[int, int] | None = None,
        show_labels: bool = True,
        passing: dict[int, tuple[float, float]] | None = None,
    ) -> None:
        """Create, update or remove the waypoint spheres, labels, yaw marks and gizmos."""
        with self._draw_lock:
            s = self.server.scene
            while len(self.wp_handles) > len(wps):
                h = self.wp_handles.pop()
                h["gizmo"].remove()
            for i, w in enumerate(wps):
                if i >= len(self.wp_handles):
                    self.wp_handles.append(self._make_waypoint_nodes(i))
                h = self.wp_handles[i]
                free = w.yaw_rad is None
                holder = (held or {}).get(i)
                info = (passing or {}).get(i)
                key = (w, i == selected, i in failed, holder, show_labels, info)
                if h.get("key") == key:
                    continue
                h["key"] = key
                g = h["gizmo"]
                g.position = (w.x_m, w.y_m, 0.0)
                g.wxyz = wxyz_z(w.yaw_rad or 0.0)
                # The yaw ring (rotation about z only: x and y are the active axes) on the
                # selected waypoint.
                self._set_changed(h, g, "disable_rotations", i != selected)
                colour = (
                    COLOUR_HELD
                    if holder is not None
                    else COLOUR_FAILED
                    if i in failed
                    else COLOUR_SELECTED
                    if i == selected
                    else (COLOUR_FREE_YAW if free else COLOUR_FIXED_YAW)
                )
                self._set_changed(h, h["sphere"], "color", colour)
                yaw_txt = "free yaw" if free else f"{math.degrees(w.yaw_rad):.0f}°"
                # Hover is not reported by viser: the label carries the hover info.
                when = f" · t {info[0]:.2f} s · {info[1]:.2f} m/s" if info is not None else ""
                text = f"W{i} · {yaw_txt}{when}" + (
                    f" · held by tab {holder}" if holder is not None else ""
                )
                self._set_changed(h, h["label"], "text", text)
                self._set_changed(h, h["label"], "visible", show_labels)
                # The yaw mark moves with its gizmo: re-sent only when the yaw itself
                # changes, not for every plan (each re-sent node is rebuilt in the browser).
                if h.get("yaw_of") != w.yaw_rad or "yaw" not in h:
                    h["yaw_of"] = w.yaw_rad
                    h["yaw"] = s.add_line_segments(
                        f"/waypoints/wp_{i}/yaw", *yaw_mark(w), thickness=YAW_MARK_PX,
                        thickness_units=LINE_UNITS,
                    )

    @staticmethod
    def _set_changed(h: dict[str, Any], node: Any, prop: str, value: Any) -> None:
        """Set ``node.prop`` only if it differs from what was last sent (viser re-sends
        equal values of some properties)."""
        key = (id(node), prop)
        sent = h.setdefault("sent", {})
        if sent.get(key, object()) != value:
            sent[key] = value
            setattr(node, prop, value)

    def _make_waypoint_nodes(self, i: int) -> dict[str, Any]:
        s = self.server.scene
        gizmo = s.add_transform_controls(
            f"/waypoints/wp_{i}",
            scale=GIZMO_PX,
            fixed=True,  # screen-space: the same size at any zoom
            line_width=4.0,
            active_axes=(True, True, False),
            disable_rotations=True,
            depth_test=False,
        )
        sphere = s.add_icosphere(
            f"/waypoints/wp_{i}/sphere",
            radius=0.05,
            color=COLOUR_FIXED_YAW,
            subdivisions=2,
            position=(0.0, 0.0, 0.05),
        )
        # Above the gizmo and sphere, never on them.
        label = s.add_label(
            f"/waypoints/wp_{i}/label", f"W{i}", position=(0.0, 0.0, 0.32), font_screen_scale=0.8
        )
        ctl = self.controller

        @gizmo.on_update
        async def _(event: viser.TransformControlsEvent) -> None:
            # Async: the handle holds this tab's position only now (another tab's update
            # may overwrite it before a pool thread would read it). One ordered thread
            # handles the drag, so an "end" never overtakes its last "update".
            pos, q = event.target.position, event.target.wxyz
            xy = (float(pos[0]), float(pos[1]))
            yaw = 2.0 * math.atan2(float(q[3]), float(q[0]))
            cid = event.client_id if event.client_id is not None else -1
            self._drag_executor.submit(ctl.drag_event, i, cid, event.phase, xy, yaw)

        @sphere.on_click
        async def _(event: Any) -> None:
            self._node_click_at[event.client_id] = time.monotonic()
            loop = asyncio.get_running_loop()
            await loop.run_in_executor(None, lambda: ctl.select(i))

        # The context menu: viser reports no plain right-click on a node, but a
        # Ctrl/Cmd+click and a right-button drag.
        async def menu(event: Any) -> None:
            self._node_click_at[event.client_id] = time.monotonic()
            if getattr(event, "phase", "start") != "start":
                return
            loop = asyncio.get_running_loop()
            await loop.run_in_executor(None, lambda: ctl.open_waypoint_menu(event.client, i))

        sphere.on_click(modifier="cmd/ctrl")(menu)
        sphere.on_drag("right")(menu)
        return {"gizmo": gizmo, "sphere": sphere, "label": label}

    def set_gizmo(self, index: int, xy: tuple[float, float]) -> None:
        """Put a gizmo back (a refused drag): the shared handle, so every tab sees it."""
        if index < len(self.wp_handles):
            g = self.wp_handles[index]["gizmo"]
            # Nudge first: the setter skips a value equal to the stored one, and the stored
            # one may be the refused tab's.
            g.position = (xy[0], xy[1], 0.0)

    def _lines(self, name: str, points: np.ndarray, colours: np.ndarray, thickness_px: float) -> None:
        """Line segments ``name``: an existing node gets new points and colours in place
        (the browser keeps its object and material), a missing one is created."""
        h = self.server.scene.get_handle_by_name(name)
        if h is None or not isinstance(h, viser.LineSegmentsHandle):
            self.server.scene.add_line_segments(
                name, points, colours, thickness=thickness_px, thickness_units=LINE_UNITS
            )
            return
        with self.server.atomic():  # points and colours of a new length arrive together
            h.points = points
            h.colors = colours

    def draw_preview(self, xy: np.ndarray | None) -> None:
        """The provisional path during a drag (the closed-form plan), or hide it."""
        h = self.server.scene.get_handle_by_name("/plan/preview")
        if xy is None:
            if h is not None and h.visible:
                h.visible = False  # hidden, not removed: the next drag reuses it
            return
        p = np.column_stack([xy, np.full(len(xy), 0.012)])
        with self.server.atomic():
            self._lines(
                "/plan/preview",
                np.stack([p[:-1], p[1:]], axis=1),
                np.array(COLOUR_PREVIEW, dtype=np.uint8),
                PREVIEW_PX,
            )
            h = self.server.scene.get_handle_by_name("/plan/preview")
            if not h.visible:
                h.visible = True

    def show_ghost(self, visible: bool) -> None:
        """Show or hide the ghost robot, loading its meshes the first time."""
        with self._robot_lock:
            if visible and self._ghost_urdf is None:
                self._ghost_urdf = ViserUrdf(
                    self.server,
                    self.robot_urdf,
                    root_node_name="/ghost",
                    mesh_color_override=(0.55, 0.85, 0.55, 0.35),
                )
                self._ghost_lean = self.server.scene.get_handle_by_name(
                    f"/ghost/visual/{self._lean_mj.child_path}"
                )
            self.ghost_root.visible = visible

    def draw_ghost_trail(self, xy: np.ndarray | None) -> None:
        """The simulated base path, or remove it."""
        s = self.server.scene
        if xy is None or len(xy) < 2:
            h = s.get_handle_by_name("/ghost_trail")
            if h is not None:
                h.remove()
            return
        step = max(1, len(xy) // 400)
        xy = xy[::step]
        p = np.column_stack([xy, np.full(len(xy), 0.02)])
        s.add_line_segments(
            "/ghost_trail", np.stack([p[:-1], p[1:]], axis=1),
            np.array(COLOUR_GHOST_TRAIL, dtype=np.uint8), thickness=GHOST_TRAIL_PX,
            thickness_units=LINE_UNITS,
        )

    def stop(self) -> None:
        self._drag_executor.shutdown(wait=False, cancel_futures=True)

    # ---- the plan

    def draw_plan(self, view: PlanView, checks: tuple[LimitCheck, ...] = ()) -> None:
        limits = view.request.get("limits", {})
        speed = float(limits.get("speed", DEFAULT_LIMITS["speed"]))
        seg, cols = view.path_segments(speed)
        with self._draw_lock, self.server.atomic():
            self._lines("/plan/path", seg, cols, PATH_PX)
            self._lines(
                "/plan/flat_path", view.flat_segments(), np.array(COLOUR_FLAT_PATH, dtype=np.uint8),
                FLAT_PATH_PX,
            )
            self._lines(
                "/plan/yaw_arrows", view.yaw_arrows(), np.array(COLOUR_YAW_ARROW, dtype=np.uint8),
                YAW_ARROW_PX,
            )
            self._draw_violations(view, checks)

    def _draw_violations(self, view: PlanView, checks: tuple[LimitCheck, ...]) -> None:
        """The stretch of path where any limit is broken: a thick magenta band raised
        above the path, and a label at its start naming the limits and by how much."""
        s = self.server.scene
        broken = [c for c in checks if not c.ok]
        over = np.zeros(len(view.t_s), dtype=bool)
        for c in broken:
            over |= c.over_mask
        seg_over = over[:-1] | over[1:]
        if not broken or not seg_over.any():
            for name in ("/plan/violations", "/plan/violation_label"):
                h = s.get_handle_by_name(name)
                if h is not None:
                    h.remove()
            return
        p = np.column_stack([view.base_xy_m, np.full(len(view.t_s), 0.03)])
        seg = np.stack([p[:-1], p[1:]], axis=1)[seg_over]
        self._lines("/plan/violations", seg, np.array(COLOUR_VIOLATION, dtype=np.uint8), VIOLATION_PX)
        k = int(np.flatnonzero(over)[0])
        text = "⚠ " + "; ".join(c.describe() for c in broken)
        label = s.get_handle_by_name("/plan/violation_label")
        if label is None:
            s.add_label("/plan/violation_label", text, position=(p[k, 0], p[k, 1], 0.35))
        else:
            label.text = text
            label.position = (p[k, 0], p[k, 1], 0.35)

    # ---- the robot

    def set_pose(
        self, pose: RobotPose, cfg: np.ndarray, ghost_pose: np.ndarray | None,
        joint_names: tuple[str, ...] | None = None,
    ) -> None:
        """The robot (and the ghost, if given) at one instant, in one atomic batch. A pose
        computed for another robot's ``joint_names`` (a switch in between) is dropped."""
        with self._robot_lock, self.server.atomic():
            if joint_names is not None and tuple(joint_names) != self.joint_names:
                return
            self.robot_root.position = (pose.x_m, pose.y_m, self.geometry.ground_offset_m)
            self.robot_root.wxyz = pose.wxyz()
            if self._joint_frames is not None:
                for k, mj, handle in self._joint_frames:
                    handle.wxyz = mj.child_wxyz(float(cfg[k]))
            else:
                self._urdf.update_cfg(cfg)
            if ghost_pose is not None:
                g = ghost_pose
                self.ghost_root.position = (g[0], g[1], self.geometry.ground_offset_m)
                self.ghost_root.wxyz = wxyz_z(g[2])
                if self._ghost_lean is not None:
                    self._ghost_lean.wxyz = self._lean_mj.child_wxyz(
                        self.geometry.lean_axis_sign * g[3]
                    )
