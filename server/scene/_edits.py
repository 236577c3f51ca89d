"""The operator's work: the waypoint set, limits and constraint mode, with undo/redo, JSON
import/export in the contract's request form, and an atomic autosave.

No viser here. The scene holds one :class:`EditHistory` behind its lock.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

MODES = ("box", "monotone", "sdsos", "dsos", "none")
"""Velocity-constraint modes offered in the GUI (``options.velocity_constraint``)."""

OPTION_CHOICES = {
    "speed_limit": ("per_axis", "isotropic"),
    "accel_limit": ("guaranteed", "allocation"),
}
"""Other options the GUI sets, with their choices (the first is the default)."""

LIMIT_NAMES = ("speed", "yaw_rate", "accel", "yaw_accel")
"""The four limits of the contract, in GUI order."""


@dataclasses.dataclass(frozen=True)
class EditWaypoint:
    """A waypoint as the operator edits it."""

    x_m: float
    """S1, world frame, metres."""
    y_m: float
    """S2, world frame, metres."""
    yaw_rad: float | None
    """S3, radians, unwrapped; None = free yaw."""

    def to_json(self) -> dict:
        d: dict[str, Any] = {"x": self.x_m, "y": self.y_m}
        if self.yaw_rad is not None:
            d["yaw"] = self.yaw_rad
        return d


@dataclasses.dataclass(frozen=True)
class EditState:
    """One immutable snapshot of everything the operator can edit."""

    waypoints: tuple[EditWaypoint, ...]
    """The waypoint set, in order. The first one's yaw is always fixed."""
    limits: tuple[tuple[str, float], ...]
    """(name, value) for speed (m/s), yaw_rate (rad/s), accel (m/s²), yaw_accel (rad/s²)."""
    mode: str = "box"
    """The velocity-constraint mode, one of :data:`MODES`."""
    extra_options: tuple[tuple[str, Any], ...] = ()
    """Other ``options`` of an imported request, passed through unchanged (JSON values)."""
    robot: str | None = None
    """The robot the work is planned for and shown as, by name (None: the default robot)."""

    @property
    def limits_dict(self) -> dict[str, float]:
        return dict(self.limits)

    def to_request(self, *, sample_rate_hz: float | None = None) -> dict:
        """This state as a request in the JSON contract (docs/conventions.md §9)."""
        options: dict[str, Any] = dict(self.extra_options)
        options["velocity_constraint"] = self.mode
        if sample_rate_hz is not None:
            options["sample_rate"] = sample_rate_hz
        out: dict[str, Any] = {
            "waypoints": [w.to_json() for w in self.waypoints],
            "limits": self.limits_dict,
            "options": options,
        }
        if self.robot is not None:
            out["robot"] = self.robot
        return out

    @classmethod
    def from_json(cls, data: Any) -> EditState:
        """Parse a request, a scenario file (``{"request": ...}``), an exported plan
        (``{"request": ..., "status": ...}``) or an autosave. Raises ValueError naming
        the field (JSON pointer) for bad input; the planner does the deeper checks."""
        if (
            isinstance(data, Mapping)
            and "waypoints" not in data
            and isinstance(data.get("request"), Mapping)
        ):
            data = data["request"]
        if not isinstance(data, Mapping):
            raise ValueError("/: must be a JSON object with 'waypoints'")
        raw = data.get("waypoints")
        if not isinstance(raw, list) or len(raw) < 2:
            raise ValueError("/waypoints: needs an array of at least 2 waypoints")
        wps = []
        for i, w in enumerate(raw):
            if not isinstance(w, Mapping):
                raise ValueError(f"/waypoints/{i}: must be an object {{x, y, yaw?}}")
            vals = []
            for k in ("x", "y", "yaw"):
                v = w.get(k)
                if v is None and k == "yaw":
                    vals.append(None)
                    continue
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise ValueError(f"/waypoints/{i}/{k}: must be a finite number")
                vals.append(float(v))
            if i == 0 and vals[2] is None:
                raise ValueError(
                    "/waypoints/0/yaw: is required at the first waypoint (the start pose)"
                )
            wps.append(EditWaypoint(vals[0], vals[1], vals[2]))
        limits = dict(DEFAULT_LIMITS)
        lraw = data.get("limits") or {}
        if not isinstance(lraw, Mapping):
            raise ValueError("/limits: must be an object")
        for k in LIMIT_NAMES:
            if k in lraw and lraw[k] is not None:
                v = lraw[k]
                if (
                    isinstance(v, bool)
                    or not isinstance(v, (int, float))
                    or not math.isfinite(v)
                    or v <= 0
                ):
                    raise ValueError(f"/limits/{k}: must be a positive finite number")
                limits[k] = float(v)
        oraw = data.get("options") or {}
        if not isinstance(oraw, Mapping):
            raise ValueError("/options: must be an object")
        mode = oraw.get("velocity_constraint", "box")
        if mode not in MODES:
            mode = str(mode) if isinstance(mode, str) else "box"
        extra = tuple(
            sorted(
                (k, v) for k, v in oraw.items() if k not in ("velocity_constraint", "sample_rate")
            )
        )
        robot = data.get("robot")
        if robot is not None and not (isinstance(robot, str) and 0 < len(robot) <= 128):
            raise ValueError("/robot: must be a robot's name (a string of 1 to 128 characters)")
        return cls(tuple(wps), tuple((k, limits[k]) for k in LIMIT_NAMES), mode, extra, robot)

    def replace(self, **kw: Any) -> EditState:
        return dataclasses.replace(self, **kw)

    def option(self, name: str, default: Any = None) -> Any:
        """A pass-through option's value (e.g. ``speed_limit``)."""
        return dict(self.extra_options).get(name, default)

    def with_option(self, name: str, value: Any) -> EditState:
        opts = dict(self.extra_options)
        opts[name] = value
        return self.replace(extra_options=tuple(sorted(opts.items())))


DEFAULT_LIMITS = {"speed": 1.0, "yaw_rate": 6.0, "accel": 1.1, "yaw_accel": 5.4}
"""The paper's limits (docs/conventions.md §7)."""


@dataclasses.dataclass(frozen=True)
class EditLabel:
    """Who made an edit and what it was, for the shared undo history."""

    what: str
    """E.g. "move W2", "speed limit 0.8"."""
    author: str
    """The tab that made it, e.g. "tab 3" (or "server")."""

    def __str__(self) -> str:
        return f"{self.what} ({self.author})"


UNLABELLED = EditLabel("edit", "server")


class EditHistory:
    """The current :class:`EditState` with undo and redo stacks, each step labelled with
    its author (the history is shared by every tab). Not thread-safe by itself: the scene
    calls it under its lock."""

    def __init__(self, initial: EditState, max_depth: int = 200) -> None:
        self.current = initial
        self._undo: list[tuple[EditState, EditLabel]] = []
        self._redo: list[tuple[EditState, EditLabel]] = []
        self._max = max_depth

    def push(self, new: EditState, label: EditLabel = UNLABELLED) -> bool:
        """Make ``new`` current (undoable). Returns False if nothing changed."""
        if new == self.current:
            return False
        self._undo.append((self.current, label))
        del self._undo[: -self._max]
        self._redo.clear()
        self.current = new
        return True

    def amend(self, new: EditState) -> bool:
        """Replace the current state without a new undo step (the same control moved
        again: one slider drag is one step)."""
        if new == self.current:
            return False
        if not self._undo:
            return self.push(new)
        self._redo.clear()
        self.current = new
        return True

    def relabel(self, label: EditLabel) -> None:
        """Rename the newest undo step (an amended control change)."""
        if self._undo:
            self._undo[-1] = (self._undo[-1][0], label)

    def undo(self) -> bool:
        if not self._undo:
            return False
        prev, label = self._undo.pop()
        self._redo.append((self.current, label))
        self.current = prev
        return True

    def redo(self) -> bool:
        if not self._redo:
            return False
        nxt, label = self._redo.pop()
        self._undo.append((self.current, label))
        self.current = nxt
        return True

    @property
    def can_undo(self) -> bool:
        return bool(self._undo)

    @property
    def can_redo(self) -> bool:
        return bool(self._redo)

    @property
    def undo_label(self) -> EditLabel | None:
        """The edit an undo would revert."""
        return self._undo[-1][1] if self._undo else None

    @property
    def redo_label(self) -> EditLabel | None:
        """The edit a redo would reapply."""
        return self._redo[-1][1] if self._redo else None


def atomic_write_json(path: Path, data: Any) -> None:
    """Write ``data`` as JSON to ``path`` atomically: a temporary file in the same
    directory, flushed and fsynced, then renamed over the target (and the directory
    fsynced), so a crash leaves either the old file or the new one, never a torn one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(data, f, indent=1)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    with contextlib.suppress(OSError):
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


def default_autosave_path() -> Path:
    """Where ``cmd-planner serve`` and ``python -m server.scene`` autosave by default:
    ``$XDG_STATE_HOME/cmd-planner/scene_autosave.json`` (``~/.local/state`` without it)."""
    base = os.environ.get("XDG_STATE_HOME") or os.path.join(
        os.path.expanduser("~"), ".local", "state"
    )
    return Path(base) / "cmd-planner" / "scene_autosave.json"


@dataclasses.dataclass(frozen=True)
class AutosaveRead:
    """What reading the autosave file found."""

    state: EditState | None
    """The saved work (None: no file, or it could not be read)."""
    saved_at: float | None
    """The file's modification time, ``time.time()`` seconds (None without a file)."""
    problem: str | None
    """Why an existing file could not be used (it is then moved aside, never overwritten)."""
    moved_to: Path | None
    """Where an unreadable file was moved."""


def read_autosave(path: Path | None) -> AutosaveRead:
    """Read the autosave. An existing but unreadable file is renamed to
    ``<name>.unreadable-<time>`` so that the next autosave cannot destroy it."""
    if path is None or not Path(path).exists():
        return AutosaveRead(None, None, None, None)
    path = Path(path)
    try:
        saved_at = path.stat().st_mtime
        state = EditState.from_json(json.loads(path.read_text(encoding="utf-8")))
        return AutosaveRead(state, saved_at, None, None)
    except (OSError, ValueError) as exc:
        moved = path.with_name(f"{path.name}.unreadable-{int(time.time())}")
        try:
            os.replace(path, moved)
        except OSError:
            moved = None
        return AutosaveRead(None, None, str(exc), moved)


def load_autosave(path: Path | None) -> EditState | None:
    """The autosaved state, or None if there is none or it is unreadable."""
    if path is None:
        return None
    try:
        return EditState.from_json(json.loads(Path(path).read_text(encoding="utf-8")))
    except (OSError, ValueError):
        return None
