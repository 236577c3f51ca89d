"""A job, and the fair queue that holds jobs until a solver process is free: one FIFO per
client (peer address), served round-robin across clients."""

from __future__ import annotations

import collections
import dataclasses
import threading
import time
from typing import Any


class QueueFullError(Exception):
    """No room for the job (``str(exc)`` says why: ``draining``, ``queue full``, ...)."""


@dataclasses.dataclass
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
    retried: bool = False
    """Already handed back once after its process was found dead."""
    result: tuple[int, str, bytes, dict] | None = None
    done: threading.Event = dataclasses.field(default_factory=threading.Event)

    def finish(self, status: int, ctype: str, body: bytes, info: dict) -> None:
        self.finished = time.monotonic()
        self.result = (status, ctype, body, info)
        self.done.set()


class FairQueue:
    """Waiting jobs per client, handed out round-robin across clients."""

    def __init__(self, capacity: int, per_client: int):
        self.capacity = capacity
        self.per_client = per_client
        self._cv = threading.Condition()
        self._jobs: dict[str, collections.deque[Job]] = {}
        self._turn: collections.deque[str] = collections.deque()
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

    def put(self, job: Job, *, front: bool = False) -> None:
        with self._cv:
            if not front:
                why = self.refusal(job.client)
                if why is not None:
                    raise QueueFullError(why)
            q = self._jobs.get(job.client)
            if q is None:
                q = self._jobs[job.client] = collections.deque()
                if front:
                    self._turn.appendleft(job.client)
                else:
                    self._turn.append(job.client)
            if front:
                q.appendleft(job)
            else:
                q.append(job)
            self._n += 1
            self._cv.notify()

    def get(self, timeout: float) -> Job | None:
        """The next job, None after ``timeout`` s; raises EOFError once closed and empty."""
        with self._cv:
            end = time.monotonic() + timeout
            while self._n == 0:
                if self._closed:
                    raise EOFError
                left = end - time.monotonic()
                if left <= 0:
                    return None
                self._cv.wait(left)
            client = self._turn.popleft()
            q = self._jobs[client]
            job = q.popleft()
            if q:
                self._turn.append(client)
            else:
                del self._jobs[client]
            self._n -= 1
            return job

    def close(self) -> list[Job]:
        """Refuse new jobs, wake every dispatcher, and return the jobs still waiting."""
        with self._cv:
            self._closed = True
            left = [j for q in self._jobs.values() for j in q]
            self._jobs.clear()
            self._turn.clear()
            self._n = 0
            self._cv.notify_all()
            return left


