"""Who is dragging which waypoint: a drag locks its waypoint to one tab until release, so
two tabs can never both move it (viser's gizmos are shared by every tab and cannot be
disabled per tab, so a second tab's drag is refused on the server and snapped back).
Pure: no viser here; the controller calls it under its lock."""

from __future__ import annotations

import dataclasses
import enum


class DragVerdict(enum.Enum):
    """What a drag event may do."""

    HOLDER = "holder"
    """This tab holds the waypoint: its positions count."""
    REFUSED = "refused"
    """Another tab holds it: this tab's positions are ignored and it is told."""
    LOST = "lost"
    """This tab held it, but the waypoint set changed structurally under the drag (a
    waypoint added, deleted, imported, undone): the drag is not applied and it is told."""


@dataclasses.dataclass
class DragLocks:
    """The held waypoints. Not thread-safe by itself."""

    holders: dict[int, int] = dataclasses.field(default_factory=dict)
    """Waypoint index → client id holding it."""
    refused: dict[tuple[int, int], int] = dataclasses.field(default_factory=dict)
    """(client id, waypoint index) → the holder it was refused for, until release."""
    lost: set[tuple[int, int]] = dataclasses.field(default_factory=set)
    """(client id, waypoint index) whose lock a structural edit broke."""
    last_xy: dict[tuple[int, int], tuple[float, float]] = dataclasses.field(default_factory=dict)
    """(client id, waypoint index) → that tab's own latest gizmo position, metres."""

    def start(self, client: int, index: int, xy: tuple[float, float]) -> DragVerdict:
        holder = self.holders.get(index)
        if holder is not None and holder != client:
            self.refused[(client, index)] = holder
            return DragVerdict.REFUSED
        self.holders[index] = client
        self.lost.discard((client, index))
        self.last_xy[(client, index)] = xy
        return DragVerdict.HOLDER

    def update(self, client: int, index: int, xy: tuple[float, float]) -> DragVerdict:
        if (client, index) in self.lost:
            return DragVerdict.LOST
        if self.holders.get(index) == client:
            self.last_xy[(client, index)] = xy
            return DragVerdict.HOLDER
        if index not in self.holders and (client, index) not in self.refused:
            return self.start(client, index, xy)  # an update without a start: take it
        self.refused.setdefault((client, index), self.holders.get(index, -1))
        return DragVerdict.REFUSED

    def end(self, client: int, index: int) -> tuple[DragVerdict, tuple[float, float] | None, int | None]:
        """Release. Returns the verdict, this tab's own last position (holder only) and
        the holder it was refused for (refused only)."""
        if (client, index) in self.lost:
            self.lost.discard((client, index))
            return DragVerdict.LOST, None, None
        if self.holders.get(index) == client:
            del self.holders[index]
            return DragVerdict.HOLDER, self.last_xy.pop((client, index), None), None
        holder = self.refused.pop((client, index), self.holders.get(index))
        return DragVerdict.REFUSED, None, holder

    def holder_xy(self, index: int) -> tuple[float, float] | None:
        holder = self.holders.get(index)
        return None if holder is None else self.last_xy.get((holder, index))

    def break_all(self, except_client: int | None) -> list[tuple[int, int]]:
        """A structural edit by ``except_client``: every other tab's lock is lost.
        Returns the (client, index) broken."""
        broken = [(c, i) for i, c in self.holders.items() if c != except_client]
        for c, i in broken:
            del self.holders[i]
            self.last_xy.pop((c, i), None)
            self.lost.add((c, i))
        return broken

    def release_client(self, client: int) -> None:
        """A tab left: drop its locks."""
        for i in [i for i, c in self.holders.items() if c == client]:
            del self.holders[i]
        for key in [k for k in self.refused if k[0] == client]:
            del self.refused[key]
        self.lost = {k for k in self.lost if k[0] != client}
        self.last_xy = {k: v for k, v in self.last_xy.items() if k[0] != client}
