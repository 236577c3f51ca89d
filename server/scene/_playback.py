"""Playback: the plan time shown, play/pause/loop/speed, and the thread that advances it.

No viser here: :class:`PlaybackClock` is plain state the controller keeps under its lock;
:class:`PlaybackLoop` calls back at a fixed rate and never faster than
:data:`MAX_ANIM_RATE_HZ` (an unthrottled loop starves viser's network thread).
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
import traceback
from collections.abc import Callable

import numpy as np

from ._view import RobotPose

MAX_ANIM_RATE_HZ = 50.0
"""Never animate faster than this (viser's delivery tops out near 60 batches/s)."""


def slider_max(duration_s: float) -> float:
    """The scrub slider's end: the duration rounded up to 0.01 s (a readable label)."""
    return max(math.ceil(duration_s * 100 - 1e-9) / 100, 0.01)


@dataclasses.dataclass
class PlaybackClock:
    """Where playback is. Not thread-safe by itself: the controller holds its lock."""

    t_s: float = 0.0
    """Plan time shown, seconds from the plan start."""
    playing: bool = False
    """Whether the clock advances."""
    speed_factor: float = 1.0
    """Plan seconds per wall-clock second (0.05 to 10)."""
    loop: bool = True
    """Restart at the end instead of stopping."""

    def advance(self, dt_s: float, duration_s: float) -> bool:
        """Advance by ``dt_s`` wall-clock seconds. Returns True if playback stopped at
        the end (no loop)."""
        if not self.playing:
            return False
        t = self.t_s + dt_s * self.speed_factor
        stopped = False
        if t > duration_s:
            if self.loop and duration_s > 0:
                t = t % duration_s
            else:
                t, self.playing, stopped = duration_s, False, True
        self.t_s = t
        return stopped

    def seek(self, t_s: float, duration_s: float) -> None:
        self.t_s = float(min(max(t_s, 0.0), duration_s))

    def play(self, duration_s: float | None) -> None:
        if duration_s is not None and self.t_s >= duration_s - 1e-9:
            self.t_s = 0.0
        self.playing = True

    def set_speed_factor(self, factor: float) -> None:
        self.speed_factor = float(min(max(factor, 0.05), 10.0))


class PlaybackLoop:
    """A daemon thread calling ``tick(dt_s, tick_index)`` at ``rate_hz``."""

    def __init__(self, rate_hz: float, tick: Callable[[float, int], None]) -> None:
        self.rate_hz = float(min(max(rate_hz, 1.0), MAX_ANIM_RATE_HZ))
        self._tick = tick
        self._stop = threading.Event()
        self.cpu_s = 0.0
        """CPU time used by the thread, seconds."""
        self._thread = threading.Thread(target=self._run, name="scene-playback", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)

    @property
    def stopped(self) -> bool:
        return self._stop.is_set()

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        last = time.perf_counter()
        next_tick = last
        k = 0
        while not self._stop.is_set():
            now = time.perf_counter()
            try:
                self._tick(now - last, k)
            except Exception:
                if self._stop.is_set():
                    return
                traceback.print_exc()
            last = now
            k += 1
            self.cpu_s = time.thread_time()
            next_tick += period
            sleep = next_tick - time.perf_counter()
            if sleep < 0:  # fell behind: do not try to catch up with a burst
                next_tick = time.perf_counter()
                sleep = 0.0
            self._stop.wait(sleep)


class PlaybackMixin:
    """Play, pause, seek and the pose at the current time (a mixin of ``SceneController``)."""

    def play(self) -> None:
        with self._lock:
            self.clock.play(self.view.duration_s if self.view is not None else None)
        self._render_playing()

    def pause(self) -> None:
        with self._lock:
            self.clock.playing = False
            self._pose_dirty = True
        self._render_playing()
        self._apply_pose_now()

    def toggle_play(self) -> None:
        if self.playing:
            self.pause()
        else:
            self.play()

    def seek(self, t_s: float) -> None:
        """Put the robot at plan time ``t_s`` (clamped to the plan)."""
        with self._lock:
            self.clock.seek(t_s, self.view.duration_s if self.view is not None else 0.0)
            self._pose_dirty = True
        self._apply_pose_now()

    def set_speed_factor(self, factor: float) -> None:
        with self._lock:
            self.clock.set_speed_factor(factor)

    def set_loop(self, loop: bool) -> None:
        with self._lock:
            self.clock.loop = bool(loop)

    def _advance(self, dt_s: float) -> None:
        with self._lock:
            if not self.clock.playing or self.view is None:
                return
            stopped = self.clock.advance(dt_s, self.view.duration_s)
            self._pose_dirty = True
        if stopped:
            self._render_playing()

    def _apply_pose_now(self, *, update_slider: bool = True, update_cursor: bool = True) -> None:
        """Draw the robot at the current playback time."""
        with self._lock:
            view, t = self.view, self.clock.t_s
            self._pose_dirty = False
            ghost, show_ghost = self.ghost, self.show_ghost
            geometry, names = self.geometry, self.joint_names  # one robot's, even mid-switch
        if view is None:
            w0 = self.state.waypoints[0]
            pose = RobotPose(0.0, w0.x_m, w0.y_m, w0.yaw_rad or 0.0, 0.0, np.zeros(4))
        else:
            pose = view.pose_at(t)
        cfg = geometry.joint_config(pose.lean_rad, pose.wheel_angle_rad, names)
        ghost_pose = (
            ghost.pose_at(t) if ghost is not None and show_ghost and ghost.plan is view else None
        )
        self._render_pose(
            pose, cfg, ghost_pose, update_slider=update_slider, update_cursor=update_cursor,
            joint_names=names,
        )
        self.last_pose, self.last_cfg = pose, cfg
