"""A pool of pre-started solver processes behind a fair, bounded queue.

A job runs in the thread of the request that brought it: :meth:`WorkerPool.run` queues it,
waits until the queue grants it a free process, sends it, waits for the answer until the
job's deadline, and hands the process back. (Earlier, one dispatcher thread per process
relayed each job: two more thread wake-ups per request, most of the pool's share of the
HTTP overhead.) If the deadline passes, the process is killed (SIGKILL) and replaced, and
the job gets a 504. If the process dies while solving, the job gets a 500
``solver_crashed`` and the process is replaced. Replacements run in a thread of their own,
so the answer goes out at once. A monitor thread checks idle processes every
:data:`HEALTH_CHECK_S`, and a job checks its process again just before sending; a job
whose process is found dead goes back to the front of the queue once, for a healthy one
(nothing has been sent to it or back).

The queue grants a free process first to the client (peer address) that has used the
processes least lately (:class:`FairQueue`), so one client's backlog cannot delay another
client's job by more than the jobs already running. A full queue, a full per-client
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
import socket
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from ._fair_queue import FairQueue, Job, QueueFullError
from ._problem import PROBLEM_JSON, problem_bytes
from ._solver_process import JobMessage, encode_job, recv_answer, solver_process_main

KILL_GRACE_S = 0.25
"""Time past the deadline before a silent process is killed (lets the planner's own
DeadlineError arrive first)."""

HEALTH_CHECK_S = 0.5
"""How often the monitor checks that each idle process is still alive, s."""


PIPE_BUFFER_BYTES = 4 << 20
"""Socket buffers of the parent-process pipe: a whole answer (600 KiB for 11 waypoints)
moves in one write instead of a ping-pong of 200 KiB chunks (capped by net.core.wmem_max)."""


def _widen(end: Any) -> None:
    """Give one end of a :func:`multiprocessing.Pipe` (a socketpair) :data:`PIPE_BUFFER_BYTES`."""
    with contextlib.suppress(OSError, ValueError):
        s = socket.socket(fileno=os.dup(end.fileno()))
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, PIPE_BUFFER_BYTES)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, PIPE_BUFFER_BYTES)
        finally:
            s.close()


def _problem(status: int, kind: str, detail: str, **extra) -> tuple[int, str, bytes, dict]:
    return status, PROBLEM_JSON, problem_bytes(status, kind, detail, **extra), {"outcome": kind}


class _Slot:
    """One solver process; held by one job (or one restart) at a time."""

    def __init__(self, pool: WorkerPool, index: int):
        self.pool = pool
        self.index = index
        self.proc: Any = None
        self.conn: Any = None
        self.sock: socket.socket | None = None
        """``conn``'s socket, duplicated: answers are read from it (:func:`recv_answer`)."""
        self.ready = False
        self.held = False
        """A job or a (re)start has it (guarded by the pool's lock)."""
        self.solving = False
        self.info: dict = {}
        self._job_ids = itertools.count()

    # -- process lifetime ---------------------------------------------------------------
    def _start_process(self) -> bool:
        ctx = self.pool.ctx
        parent, child = ctx.Pipe(duplex=True)
        for end in (parent, child):
            _widen(end)
        proc = ctx.Process(target=solver_process_main, daemon=True,
                           args=(child, self.pool.warm, self.pool.robots, self.pool.default_robot),
                           name=f"cmd-planner-solver-{self.index}")
        proc.start()
        child.close()
        self.proc, self.conn = proc, parent
        self.sock = socket.socket(fileno=os.dup(parent.fileno()))  # the same pipe, for MSG_WAITALL reads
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

    def start_until_ready(self) -> None:
        """Start the process, retrying with a backoff until it is ready or the pool stops."""
        backoff = 0.5
        while not self.pool.stopping.is_set() and not self._start_process():
            time.sleep(backoff)
            backoff = min(backoff * 2, 10)

    def _alive(self) -> bool:
        return self.proc is not None and self.proc.is_alive()

    def _kill(self) -> None:
        self.ready = False
        proc, conn, sock = self.proc, self.conn, self.sock
        self.proc = self.conn = self.sock = None
        if proc is not None:
            with contextlib.suppress(OSError, ValueError):
                proc.kill()
            proc.join(5)
        if conn is not None:
            with contextlib.suppress(OSError):
                conn.close()
        if sock is not None:
            sock.close()

    def replace(self, reason: str) -> None:
        pid = self.proc.pid if self.proc is not None else None
        self._kill()
        self.pool._count_restart(reason)
        self.pool.log({"event": "worker_replaced", "slot": self.index, "pid": pid, "reason": reason})
        if not self.pool.stopping.is_set():
            self.start_until_ready()

    def stop(self) -> None:
        conn = self.conn
        if conn is not None:
            with contextlib.suppress(OSError, ValueError):
                conn.send_bytes(b"")  # the stop frame
        if self.proc is not None:
            self.proc.join(2)
        self._kill()

    # -- one job ------------------------------------------------------------------------------
    def serve(self, job: Job) -> str | None:
        """Run ``job`` on this process, in the caller's thread. Returns why the process must
        be replaced (``crash``, ``deadline``), or None; ``job`` is finished either way,
        unless it was handed back to the queue."""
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
            return None
        job_id = next(self._job_ids)
        try:
            self.conn.send_bytes(encode_job(JobMessage(job_id, job.kind, job.payload, job.deadline, job.fault)))
        except (OSError, ValueError, AttributeError):
            if not job.retried and self.pool.size > 1:
                job.retried = True
                job.started = None
                self.pool._queue.put(job, front=True)
            else:
                job.finish(*_problem(500, "solver_crashed", "the solver process was gone; it has been replaced",
                                     title="solver crashed"))
            return "crash"
        kill_at = job.deadline + KILL_GRACE_S
        while True:
            wait = kill_at - time.monotonic()
            try:
                if wait > 0 and self.conn.poll(min(wait, 1.0)):
                    answer_id, status, ctype, info, body = recv_answer(self.sock)
                    if answer_id != job_id:
                        continue  # a stale answer from an earlier job; cannot happen, but be safe
                    info["worker_slot"] = self.index
                    with contextlib.suppress(KeyError, TypeError):  # the pipe's two ways, ms
                        info["to_worker_ms"] = (info.pop("received_at") - now) * 1e3
                        info["from_worker_ms"] = (time.monotonic() - info.pop("sent_at")) * 1e3
                    job.finish(status, ctype, body, info)
                    return None
            except (EOFError, OSError):
                exitcode = None
                if self.proc is not None:
                    self.proc.join(1)
                    exitcode = self.proc.exitcode
                job.finish(*_problem(500, "solver_crashed",
                                     f"the solver process died (exit code {exitcode}) while planning; it has been replaced",
                                     title="solver crashed"))
                return "crash"
            if time.monotonic() >= kill_at:
                job.finish(*_problem(504, "deadline",
                                     f"the plan did not finish within {job.timeout_ms:.0f} ms; the solver process was stopped and replaced",
                                     title="deadline exceeded"))
                return "deadline"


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
        for s in self._slots:
            s.held = True  # until its process is ready
        self._idle: list[_Slot] = []
        self._grant_lock = threading.Condition()
        self._threads: list[threading.Thread] = []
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
            self._in_background(s, None)
        t = threading.Thread(target=self._monitor, name="solver-monitor", daemon=True)
        t.start()
        self._threads.append(t)

    def _in_background(self, slot: _Slot, reason: str | None) -> None:
        """(Re)start ``slot``'s process in a thread of its own, then hand the slot out."""
        def run() -> None:
            try:
                if reason is None:
                    slot.start_until_ready()
                else:
                    slot.replace(reason)
            finally:
                self._free(slot)

        t = threading.Thread(target=run, name=f"solver-start-{slot.index}", daemon=True)
        t.start()
        self._threads = [x for x in self._threads if x.is_alive()] + [t]

    def _monitor(self) -> None:
        while not self.stopping.wait(HEALTH_CHECK_S):
            with self._grant_lock:
                dead = [s for s in self._idle if s.proc is not None and not s._alive()]
                for s in dead:
                    self._idle.remove(s)
                    s.held = True
            for s in dead:
                self._in_background(s, "died_idle")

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

    # -- granting processes to jobs -------------------------------------------------------------
    def _grant_locked(self) -> None:
        while self._idle and len(self._queue):
            job = self._queue.take()
            slot = self._idle.pop()
            slot.held = True
            job.slot = slot
            job.granted.set()

    def _free(self, slot: _Slot) -> None:
        with self._grant_lock:
            slot.held = False
            if slot.ready and not self.stopping.is_set():
                self._idle.append(slot)
                self._grant_locked()
            self._grant_lock.notify_all()

    def run(self, job: Job) -> None:
        """Queue ``job``, wait for a process, run it there from this thread and hand the
        process back; ``job.result`` is set on return. Raises :class:`QueueFullError` at
        once when there is no room."""
        if self.stopping.is_set():
            raise QueueFullError("draining")
        with self._grant_lock:
            self._queue.put(job)
            self._grant_locked()
        while True:
            if not job.granted.wait(max(0.0, job.deadline - time.monotonic())):
                with self._grant_lock:
                    if not job.granted.is_set():  # still queued at its deadline: withdraw it
                        self._queue.remove(job)
                        now = time.monotonic()
                        job.started = now
                        job.finish(*_problem(504, "deadline",
                                             f"the request waited {1e3 * (now - job.enqueued):.0f} ms in the queue "
                                             f"and its {job.timeout_ms:.0f} ms deadline passed",
                                             title="deadline exceeded"))
                        return
            if job.result is not None:  # answered while waiting (the pool stopped)
                return
            slot, job.slot = job.slot, None
            job.granted.clear()
            reason = self._on_slot(slot, job)
            self._queue.release(job, (job.finished - job.started) if job.finished and job.started else 0.0)
            if reason is not None:
                self._in_background(slot, reason)
            else:
                self._free(slot)
            if job.result is not None:
                self._observe(job)
                return
            # handed back (its process was found dead): wait for another one

    def _on_slot(self, slot: _Slot, job: Job) -> str | None:
        if not slot._alive():
            if not job.retried and self.size > 1:
                job.retried = True  # nothing was sent: a healthy process takes it
                self._queue.put(job, front=True)
                return "died_idle"
            if slot.proc is not None:
                slot.replace("died_idle")
            elif not self.stopping.is_set():
                slot.start_until_ready()
            if not slot._alive():
                job.finish(*_problem(503, "unavailable", "no solver process could be started",
                                     title="service unavailable"))
                return None
        slot.solving = True
        try:
            return slot.serve(job)
        finally:
            slot.solving = False

    # -- state ------------------------------------------------------------------------------
    @property
    def size(self) -> int:
        return len(self._slots)

    @property
    def ready_count(self) -> int:
        return sum(1 for s in self._slots if s.ready)

    @property
    def busy_count(self) -> int:
        return sum(1 for s in self._slots if s.solving)

    @property
    def queue_depth(self) -> int:
        return len(self._queue)

    def expected_wait_s(self, client: str) -> float:
        """Rough wait of a job from ``client`` queued now: the jobs that would go before it
        (:meth:`FairQueue.ahead`) × mean service time / processes, s."""
        return self._queue.ahead(client) * self._service_s / self.size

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
            wait = self.expected_wait_s(client)
            if wait + self._service_s > budget_s:  # it must also have time to be solved
                why = f"the expected wait, {wait * 1e3:.0f} ms, leaves no time before the deadline"
        return why

    def _observe(self, job: Job) -> None:
        if job.started is not None and job.finished is not None:
            self._service_s += 0.1 * ((job.finished - job.started) - self._service_s)

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop every process (jobs still queued get 503; running ones may finish within
        ``timeout_s``)."""
        self.stopping.set()
        with self._grant_lock:
            for job in self._queue.close():
                job.finish(*_problem(503, "unavailable", "the server is shutting down", title="service unavailable"))
                job.granted.set()
            end = time.monotonic() + timeout_s
            while any(s.solving for s in self._slots) and time.monotonic() < end:
                self._grant_lock.wait(0.05)
            self._idle.clear()
        for t in list(self._threads):
            t.join(max(0.1, end - time.monotonic()))
        for s in self._slots:
            s.stop()
        atexit.unregister(self._kill_at_exit)
