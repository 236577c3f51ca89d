"""A job, and the fair queue that holds jobs until a solver process is free: one FIFO per
client (peer address); the client that has used the solver processes least lately goes next."""

from __future__ import annotations

import collections
import dataclasses
import itertools
import threading
import time
from typing import Any


class QueueFullError(Exception):
    """No room for the job (``str(exc)`` says why: ``draining``, ``queue full``, ...)."""


@dataclasses.dataclass(eq=False)  # identity: two equal requests are two jobs
class Job:
    """One solve, from the HTTP thread to a solver process and back."""

    kind: str
    """``plan`` or ``simulate``."""
    payload: Any
    """The parsed request body (plain JSON values)."""
    deadline: float
    """``time.monotonic()`` by which the answer must be in, s."""
    timeout_ms: float
    """The request's whole budget, ms (for messages)."""
    fault: str | None = None
    """Test-only fault to inject (None unless enabled at server start)."""
    client: str = ""
    """Peer address: the key of the fair queue."""
    enqueued: float = dataclasses.field(default_factory=time.monotonic)
    started: float | None = None
    finished: float | None = None
    seq: int = 0
    """Arrival order in the queue (ties between clients go to the older job)."""
    retried: bool = False
    """Already handed back once after its process was found dead."""
    result: tuple[int, str, bytes, dict] | None = None
    done: threading.Event = dataclasses.field(default_factory=threading.Event)
    granted: threading.Event = dataclasses.field(default_factory=threading.Event)
    """Set when the queue gives the job a solver process (``slot``) or the pool stopped."""
    slot: Any = None
    """The solver process granted to the job (the pool's ``_Slot``), until it takes it."""

    def finish(self, status: int, ctype: str, body: bytes, info: dict) -> None:
        self.finished = time.monotonic()
        self.result = (status, ctype, body, info)
        self.done.set()


class FairQueue:
    """Waiting jobs per client; the next job goes to the client that has used the solver
    processes least lately (least attained service).

    Round-robin alone let a client with a backlog put one of its jobs in front of every
    newcomer, and on a loaded host one narrow-gap job is most of a second: a normal client
    behind an attacker's pipelined jobs missed 1 s on most tries. Here the key is (jobs
    this client has running now, its solver time decayed with :attr:`half_life_s`), so a
    client that has not been served lately waits only for a running job to end. Ties go
    to the client whose oldest job came first; a job handed back after its process was
    found dead (``front``) goes before all of them.
    """

    def __init__(self, capacity: int, per_client: int, half_life_s: float = 10.0):
        self.capacity = capacity
        self.per_client = per_client
        self.half_life_s = half_life_s
        self._cv = threading.Condition()
        self._jobs: dict[str, collections.deque[Job]] = {}
        self._front: collections.deque[Job] = collections.deque()
        self._running: dict[str, int] = {}
        self._usage: dict[str, tuple[float, float]] = {}  # client -> (solver s, as of monotonic t)
        self._seq = itertools.count()
        self._n = 0
        self._closed = False

    def __len__(self) -> int:
        return self._n

    def refusal(self, client: str) -> str | None:
        """Why a job from ``client`` would be refused now, or None (a cheap, lock-free peek)."""
        if self._closed:
            return "draining"
        if self._n >= self.capacity:
            return "queue full"
        q = self._jobs.get(client)
        if q is not None and len(q) >= self.per_client:
            return "client share full"
        return None

    def usage_s(self, client: str, now: float | None = None) -> float:
        """``client``'s solver time, decayed by half every :attr:`half_life_s`, s."""
        used, at = self._usage.get(client, (0.0, 0.0))
        if not used:
            return 0.0
        now = time.monotonic() if now is None else now
        return used * 0.5 ** ((now - at) / self.half_life_s)

    def ahead(self, client: str) -> int:
        """Waiting jobs that a new job from ``client`` would wait for: those of clients
        that go first (a lower or equal key) and its own."""
        with self._cv:
            now = time.monotonic()
            mine = (self._running.get(client, 0), self.usage_s(client, now))
            n = len(self._front)
            for c, q in self._jobs.items():
                if c == client or (self._running.get(c, 0), self.usage_s(c, now)) <= mine:
                    n += len(q)
            return n

    def put(self, job: Job, *, front: bool = False) -> None:
        with self._cv:
            if front:
                self._front.append(job)
            else:
                why = self.refusal(job.client)
                if why is not None:
                    raise QueueFullError(why)
                job.seq = next(self._seq)
                self._jobs.setdefault(job.client, collections.deque()).append(job)
            self._n += 1

    def take(self) -> Job | None:
        """The next job (None when empty). The caller reports its end with :meth:`release`."""
        with self._cv:
            if self._n == 0:
                return None
            if self._front:
                job = self._front.popleft()
            else:
                now = time.monotonic()
                client = min(self._jobs, key=lambda c: (self._running.get(c, 0), self.usage_s(c, now),
                                                        self._jobs[c][0].seq))
                q = self._jobs[client]
                job = q.popleft()
                if not q:
                    del self._jobs[client]
            self._n -= 1
            self._running[job.client] = self._running.get(job.client, 0) + 1
            return job

    def remove(self, job: Job) -> bool:
        """Withdraw a waiting job (its deadline passed); False if it was not waiting."""
        with self._cv:
            if job in self._front:
                self._front.remove(job)
            else:
                q = self._jobs.get(job.client)
                if q is None or job not in q:
                    return False
                q.remove(job)
                if not q:
                    del self._jobs[job.client]
            self._n -= 1
            return True

    def release(self, job: Job, used_s: float) -> None:
        """``job`` (from :meth:`get`) left its process after ``used_s`` s of it (0: it was
        handed back or never ran)."""
        with self._cv:
            n = self._running.get(job.client, 1) - 1
            if n > 0:
                self._running[job.client] = n
            else:
                self._running.pop(job.client, None)
            if used_s > 0:
                now = time.monotonic()
                self._usage[job.client] = (self.usage_s(job.client, now) + used_s, now)
                if len(self._usage) > 4096:  # forget clients whose use has decayed away
                    self._usage = {c: u for c, u in self._usage.items() if self.usage_s(c, now) > 1e-3}

    def close(self) -> list[Job]:
        """Refuse new jobs and return the jobs still waiting."""
        with self._cv:
            self._closed = True
            left = list(self._front) + [j for q in self._jobs.values() for j in q]
            self._jobs.clear()
            self._front.clear()
            self._n = 0
            return left
