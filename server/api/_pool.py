"""A pool of pre-started solver processes with per-request deadlines.

Each worker process is owned by one dispatcher thread in the server. A dispatcher takes a
job from the bounded queue, sends it to its process and waits for the answer until the
job's deadline. If the deadline passes, the process is killed (SIGKILL) and replaced, and
the job gets a 504. If the process dies, the job gets a 500 ``solver_crashed`` and the
process is replaced. A full queue is refused at once (the HTTP layer answers 503 with
``Retry-After``).
"""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import itertools
import json
import multiprocessing as mp
import os
import queue
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from ._worker import PROBLEM_JSON, _dumps, problem_body, worker_main

KILL_GRACE_S = 0.25
"""Time past the deadline before a silent worker is killed (lets the planner's own
DeadlineError arrive first)."""


class QueueFullError(Exception):
    """Every worker is busy and the queue is full."""


@dataclasses.dataclass
class Job:
    """One solve, from the HTTP thread to a worker and back."""

    kind: str
    """``plan`` or ``simulate``."""
    payload: Any
    """The parsed request body (plain JSON values)."""
    deadline: float
    """``time.monotonic()`` by which the answer must be in, s."""
    timeout_ms: float
    """The budget handed to the planner, ms."""
    fault: str | None = None
    """Test-only fault to inject (None unless enabled at server start)."""
    enqueued: float = dataclasses.field(default_factory=time.monotonic)
    started: float | None = None
    finished: float | None = None
    result: tuple[int, str, bytes, dict] | None = None
    done: threading.Event = dataclasses.field(default_factory=threading.Event)

    def finish(self, status: int, ctype: str, body: bytes, info: dict) -> None:
        self.finished = time.monotonic()
        self.result = (status, ctype, body, info)
        self.done.set()


def _problem(status: int, kind: str, title: str, detail: str, **extra) -> tuple[int, str, bytes, dict]:
    body = problem_body(status, f"urn:cmd-planner:{kind}", title, detail, **extra)
    return status, PROBLEM_JSON, _dumps(body), {"outcome": kind}


class _Slot:
    """One worker process and the thread that feeds it."""

    def __init__(self, pool: WorkerPool, index: int):
        self.pool = pool
        self.index = index
        self.proc: Any = None
        self.conn: Any = None
        self.ready = False
        self.busy = False
        self.info: dict = {}
        self._job_ids = itertools.count()
        self.thread = threading.Thread(target=self._run, name=f"worker-slot-{index}", daemon=True)

    # -- process lifetime ---------------------------------------------------------------
    def _start_process(self) -> bool:
        ctx = self.pool.ctx
        parent, child = ctx.Pipe(duplex=True)
        proc = ctx.Process(target=worker_main, args=(child, self.pool.warm), daemon=True,
                           name=f"cmd-planner-worker-{self.index}")
        proc.start()
        child.close()
        self.proc, self.conn = proc, parent
        deadline = time.monotonic() + self.pool.startup_timeout_s
        while time.monotonic() < deadline and not self.pool.stopping.is_set():
            try:
                if parent.poll(0.2):
                    tag, info = parent.recv()
                    if tag == "ready":
                        self.info = info
                        self.ready = True
                        self.pool._on_ready(self, info)
                        return True
            except (EOFError, OSError):
                break
            if not proc.is_alive():
                break
        self.pool.log({"event": "worker_start_failed", "slot": self.index, "exitcode": proc.exitcode})
        self._kill()
        return False

    def _kill(self) -> None:
        self.ready = False
        proc, conn = self.proc, self.conn
        self.proc = self.conn = None
        if proc is not None:
            with contextlib.suppress(OSError, ValueError):
                proc.kill()
            proc.join(5)
        if conn is not None:
            with contextlib.suppress(OSError):
                conn.close()

    def _replace(self, reason: str) -> None:
        pid = self.proc.pid if self.proc is not None else None
        self._kill()
        self.pool._count_restart(reason)
        self.pool.log({"event": "worker_replaced", "slot": self.index, "pid": pid, "reason": reason})
        if not self.pool.stopping.is_set():
            self._start_process()

    def stop(self) -> None:
        conn = self.conn
        if conn is not None:
            with contextlib.suppress(OSError, ValueError):
                conn.send(None)
        if self.proc is not None:
            self.proc.join(2)
        self._kill()

    # -- dispatch -------------------------------------------------------------------------
    def _run(self) -> None:
        backoff = 0.5
        while not self.pool.stopping.is_set() and not self._start_process():
            time.sleep(backoff)
            backoff = min(backoff * 2, 10)
        while True:
            job = self.pool._queue.get()
            if job is None:
                return
            if self.proc is None and not self._start_process():
                job.finish(*_problem(503, "unavailable", "service unavailable", "no solver worker could be started"))
                continue
            self.busy = True
            try:
                self._serve(job)
            finally:
                self.busy = False

    def _serve(self, job: Job) -> None:
        now = time.monotonic()
        job.started = now
        if now >= job.deadline:
            job.finish(*_problem(504, "deadline", "deadline exceeded",
                                 f"the request waited {1e3 * (now - job.enqueued):.0f} ms in the queue, past its {job.timeout_ms:.0f} ms deadline"))
            return
        remaining_ms = max(1.0, (job.deadline - now) * 1e3)
        job_id = next(self._job_ids)
        try:
            self.conn.send((job_id, job.kind, job.payload, remaining_ms, job.fault))
        except (OSError, ValueError):
            job.finish(*_problem(500, "solver_crashed", "solver crashed", "the solver worker was gone; it has been replaced"))
            self._replace("crash")
            return
        kill_at = job.deadline + KILL_GRACE_S
        while True:
            wait = kill_at - time.monotonic()
            try:
                if wait > 0 and self.conn.poll(min(wait, 1.0)):
                    msg = self.conn.recv()
                    if msg[0] != job_id:
                        continue  # a stale answer from an earlier job; cannot happen, but be safe
                    _, status, ctype, body, info = msg
                    info["worker_slot"] = self.index
                    job.finish(status, ctype, body, info)
                    return
            except (EOFError, OSError):
                exitcode = self.proc.exitcode if self.proc is not None else None
                if self.proc is not None:
                    self.proc.join(1)
                    exitcode = self.proc.exitcode
                job.finish(*_problem(500, "solver_crashed", "solver crashed",
                                     f"the solver worker died (exit code {exitcode}) while planning; it has been replaced"))
                self._replace("crash")
                return
            if time.monotonic() >= kill_at:
                job.finish(*_problem(504, "deadline", "deadline exceeded",
                                     f"the plan did not finish within {job.timeout_ms:.0f} ms; the solver worker was stopped and replaced"))
                self._replace("deadline")
                return


class WorkerPool:
    """Pre-started solver processes behind a bounded queue."""

    def __init__(
        self,
        workers: int,
        queue_size: int,
        *,
        warm: bool = True,
        startup_timeout_s: float = 180.0,
        start_method: str = "forkserver",
        log: Callable[[dict], None] | None = None,
    ):
        if workers < 1:
            raise ValueError("workers must be >= 1")
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, "1")  # one core per worker
        methods = mp.get_all_start_methods()
        self.ctx = mp.get_context(start_method if start_method in methods else "spawn")
        if self.ctx.get_start_method() == "forkserver":
            self.ctx.set_forkserver_preload(["server.api._worker"])
        self.warm = warm
        self.startup_timeout_s = startup_timeout_s
        self.stopping = threading.Event()
        self._queue: queue.Queue[Job | None] = queue.Queue(maxsize=queue_size)
        self.queue_size = queue_size
        self._slots = [_Slot(self, i) for i in range(workers)]
        self._lock = threading.Lock()
        self.restarts: dict[str, int] = {}
        self.capabilities: dict = {}
        self.warmed_once = threading.Event()
        self._log = log or (lambda rec: print(json.dumps(rec), file=sys.stderr, flush=True))

    def log(self, rec: dict) -> None:
        self._log(rec)

    def start(self) -> None:
        # The workers ignore SIGTERM (the pool stops them), and multiprocessing's own exit
        # hook SIGTERMs daemon children and then joins them without a timeout: an exit
        # that skips stop() would hang there. This hook, registered later, runs first.
        atexit.register(self._kill_at_exit)
        for s in self._slots:
            s.thread.start()

    def _kill_at_exit(self) -> None:
        self.stopping.set()
        for s in self._slots:
            s._kill()

    def _on_ready(self, slot: _Slot, info: dict) -> None:
        with self._lock:
            self.capabilities = {
                "has_plan": info.get("has_plan"),
                "has_simulate": info.get("has_simulate"),
                "robot": info.get("robot"),
            }
        self.log({"event": "worker_ready", "slot": slot.index, "pid": info.get("pid"),
                  "warm_ms": round(info.get("warm_ms", 0.0), 1), "warm_ok": info.get("warm_ok")})
        if all(s.ready for s in self._slots):
            self.warmed_once.set()

    def _count_restart(self, reason: str) -> None:
        with self._lock:
            self.restarts[reason] = self.restarts.get(reason, 0) + 1

    @property
    def size(self) -> int:
        return len(self._slots)

    @property
    def ready_count(self) -> int:
        return sum(1 for s in self._slots if s.ready)

    @property
    def busy_count(self) -> int:
        return sum(1 for s in self._slots if s.busy)

    @property
    def queue_depth(self) -> int:
        return self._queue.qsize()

    def submit(self, job: Job) -> Job:
        """Queue a job; raises :class:`QueueFullError` at once when there is no room."""
        if self.stopping.is_set():
            raise QueueFullError("draining")
        try:
            self._queue.put_nowait(job)
        except queue.Full:
            raise QueueFullError("queue full") from None
        return job

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop every worker (jobs still queued get 503)."""
        self.stopping.set()
        while True:
            try:
                job = self._queue.get_nowait()
            except queue.Empty:
                break
            if job is not None:
                job.finish(*_problem(503, "unavailable", "service unavailable", "the server is shutting down"))
        for _ in self._slots:
            with contextlib.suppress(queue.Full):
                self._queue.put(None, timeout=1)
        end = time.monotonic() + timeout_s
        for s in self._slots:
            s.thread.join(max(0.1, end - time.monotonic()))
        for s in self._slots:
            s.stop()
        atexit.unregister(self._kill_at_exit)
