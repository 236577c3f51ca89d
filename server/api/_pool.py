"""A pool of pre-started solver processes behind a fair, bounded queue.

Each solver process is owned by one dispatcher thread in the server. A dispatcher takes a
job from the queue, sends it to its process and waits for the answer until the job's
deadline. If the deadline passes, the process is killed (SIGKILL) and replaced, and the job
gets a 504. If the process dies while solving, the job gets a 500 ``solver_crashed`` and the
process is replaced. An idle process is checked every :data:`HEALTH_CHECK_S` and again just
before a job is sent to it; a job whose process is found dead then goes back to the front of
the queue once, for a healthy process (nothing has been sent to it or back).

The queue serves first the client (peer address) that has used the processes least lately
(:class:`FairQueue`), so one client's backlog cannot delay another client's job by more than
the jobs already running. A full queue, a full per-client
share, or an expected wait beyond the job's deadline is refused at once (the HTTP layer
answers 503 with ``Retry-After``).
"""

from __future__ import annotations

import atexit
import contextlib
import itertools
import json
import multiprocessing as mp
import os
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from ._fair_queue import FairQueue, Job, QueueFullError
from ._problem import PROBLEM_JSON, problem_bytes
from ._solver_process import JobMessage, solver_process_main

KILL_GRACE_S = 0.25
"""Time past the deadline before a silent process is killed (lets the planner's own
DeadlineError arrive first)."""

HEALTH_CHECK_S = 0.5
"""How often an idle dispatcher checks that its process is still alive, s."""


def _problem(status: int, kind: str, detail: str, **extra) -> tuple[int, str, bytes, dict]:
    return status, PROBLEM_JSON, problem_bytes(status, kind, detail, **extra), {"outcome": kind}


class _Slot:
    """One solver process and the dispatcher thread that feeds it."""

    def __init__(self, pool: WorkerPool, index: int):
        self.pool = pool
        self.index = index
        self.proc: Any = None
        self.conn: Any = None
        self.ready = False
        self.busy = False
        self.info: dict = {}
        self._job_ids = itertools.count()
        self.thread = threading.Thread(target=self._run, name=f"solver-dispatch-{index}", daemon=True)

    # -- process lifetime ---------------------------------------------------------------
    def _start_process(self) -> bool:
        ctx = self.pool.ctx
        parent, child = ctx.Pipe(duplex=True)
        proc = ctx.Process(target=solver_process_main, daemon=True,
                           args=(child, self.pool.warm, self.pool.robots, self.pool.default_robot),
                           name=f"cmd-planner-solver-{self.index}")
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

    def _alive(self) -> bool:
        return self.proc is not None and self.proc.is_alive()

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
            try:
                job = self.pool._queue.get(HEALTH_CHECK_S)
            except EOFError:
                return
            if job is None:  # idle: is the process still there?
                if self.proc is not None and not self._alive() and not self.pool.stopping.is_set():
                    self._replace("died_idle")
                continue
            try:
                self._take(job)
            finally:
                used = (job.finished - job.started) if job.started is not None and job.finished is not None else 0.0
                self.pool._queue.release(job, used)

    def _take(self, job: Job) -> None:
        if not self._alive():
            if not job.retried and self.pool.size > 1:
                job.retried = True  # nothing was sent: a healthy process takes it
                self.pool._queue.put(job, front=True)
                self._replace("died_idle")
                return
            if self.proc is not None:
                self._replace("died_idle")
            if self.proc is None and not self._start_process():
                job.finish(*_problem(503, "unavailable", "no solver process could be started",
                                     title="service unavailable"))
                return
        self.busy = True
        try:
            self._serve(job)
        finally:
            self.busy = False
        self.pool._observe(job)

    def _serve(self, job: Job) -> None:
        now = time.monotonic()
        job.started = now
        # Under contention, a job with less than a quarter of a mean solve left would most
        # likely fail at its deadline after using the process: answer it now, keep the time
        # for the jobs waiting behind it.
        margin = 0.25 * self.pool.mean_service_s if self.pool.queue_depth > 0 else 0.0
        if now + margin >= job.deadline:
            job.finish(*_problem(504, "deadline",
                                 f"the request waited {1e3 * (now - job.enqueued):.0f} ms in the queue and had "
                                 f"{max(0.0, 1e3 * (job.deadline - now)):.0f} ms of its {job.timeout_ms:.0f} ms deadline left",
                                 title="deadline exceeded"))
            return
        job_id = next(self._job_ids)
        try:
            self.conn.send(tuple(JobMessage(job_id, job.kind, job.payload, job.deadline, job.fault)))
        except (OSError, ValueError):
            if not job.retried and self.pool.size > 1:
                job.retried = True
                self.pool._queue.put(job, front=True)
            else:
                job.finish(*_problem(500, "solver_crashed", "the solver process was gone; it has been replaced",
                                     title="solver crashed"))
            self._replace("crash")
            return
        kill_at = job.deadline + KILL_GRACE_S
        while True:
            wait = kill_at - time.monotonic()
            try:
                if wait > 0 and self.conn.poll(min(wait, 1.0)):
                    msg = self.conn.recv()
                    body = self.conn.recv_bytes()
                    if msg[0] != job_id:
                        continue  # a stale answer from an earlier job; cannot happen, but be safe
                    _, status, ctype, info = msg
                    info["worker_slot"] = self.index
                    job.finish(status, ctype, body, info)
                    return
            except (EOFError, OSError):
                exitcode = None
                if self.proc is not None:
                    self.proc.join(1)
                    exitcode = self.proc.exitcode
                job.finish(*_problem(500, "solver_crashed",
                                     f"the solver process died (exit code {exitcode}) while planning; it has been replaced",
                                     title="solver crashed"))
                self._replace("crash")
                return
            if time.monotonic() >= kill_at:
                job.finish(*_problem(504, "deadline",
                                     f"the plan did not finish within {job.timeout_ms:.0f} ms; the solver process was stopped and replaced",
                                     title="deadline exceeded"))
                self._replace("deadline")
                return


class WorkerPool:
    """Pre-started solver processes behind a fair, bounded queue."""

    def __init__(
        self,
        workers: int,
        queue_size: int,
        *,
        queue_per_client: int = 0,
        warm: bool = True,
        startup_timeout_s: float = 180.0,
        start_method: str = "forkserver",
        log: Callable[[dict], None] | None = None,
        robots: tuple[str, ...] = (),
        default_robot: str | None = None,
    ):
        if workers < 1:
            raise ValueError("workers must be >= 1")
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, "1")  # one core per solver process
        methods = mp.get_all_start_methods()
        self.ctx = mp.get_context(start_method if start_method in methods else "spawn")
        if self.ctx.get_start_method() == "forkserver":
            self.ctx.set_forkserver_preload(["server.api._solver_process"])
        self.warm = warm
        self.robots = tuple(str(p) for p in robots)  # params files beyond the built-in robot
        self.default_robot = default_robot
        self.startup_timeout_s = startup_timeout_s
        self.stopping = threading.Event()
        self.queue_size = queue_size
        self._queue = FairQueue(queue_size, queue_per_client if queue_per_client > 0 else queue_size)
        self._slots = [_Slot(self, i) for i in range(workers)]
        self._lock = threading.Lock()
        self.restarts: dict[str, int] = {}
        self.robot: Any = None
        """The robot model's description, as the first ready process reported it."""
        self.warmed_once = threading.Event()
        self._service_s = 0.05  # running mean of a job's time in a process, for admission
        self._log = log or (lambda rec: print(json.dumps(rec), file=sys.stderr, flush=True))

    def log(self, rec: dict) -> None:
        self._log(rec)

    def start(self) -> None:
        # The processes ignore SIGTERM (the pool stops them), and multiprocessing's own exit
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
            if self.robot is None:
                self.robot = info.get("robot")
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
        return len(self._queue)

    def expected_wait_s(self) -> float:
        """Rough wait of a job queued now: jobs waiting ahead × mean service time / processes, s."""
        return len(self._queue) * self._service_s / self.size

    @property
    def mean_service_s(self) -> float:
        """Running mean of a job's time in a solver process, s."""
        return self._service_s

    def refusal(self, client: str, budget_s: float | None = None) -> str | None:
        """Why a job from ``client`` would be refused now (None: it would be queued). A
        microsecond check, done before a request body is parsed."""
        if self.stopping.is_set():
            return "draining"
        why = self._queue.refusal(client)
        if why is None and budget_s is not None and len(self._queue) > 0:
            wait = self.expected_wait_s()
            if wait + self._service_s > budget_s:  # it must also have time to be solved
                why = f"the expected wait, {wait * 1e3:.0f} ms, leaves no time before the deadline"
        return why

    def submit(self, job: Job) -> Job:
        """Queue a job; raises :class:`QueueFullError` at once when there is no room."""
        if self.stopping.is_set():
            raise QueueFullError("draining")
        self._queue.put(job)
        return job

    def _observe(self, job: Job) -> None:
        if job.started is not None and job.finished is not None:
            self._service_s += 0.1 * ((job.finished - job.started) - self._service_s)

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop every process (jobs still queued get 503)."""
        self.stopping.set()
        for job in self._queue.close():
            job.finish(*_problem(503, "unavailable", "the server is shutting down", title="service unavailable"))
        end = time.monotonic() + timeout_s
        for s in self._slots:
            s.thread.join(max(0.1, end - time.monotonic()))
        for s in self._slots:
            s.stop()
        atexit.unregister(self._kill_at_exit)
