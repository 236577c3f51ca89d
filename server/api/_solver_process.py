"""The solver process: planner and robot model preloaded, one job at a time.

(Named apart from the 3D view's replan thread, ``server/scene``: this is a separate OS
process that the HTTP server's pool owns.)

Protocol over a :func:`multiprocessing.Pipe`:

- child → parent, once after warm-up: ``("ready", info)`` with ``info`` a dict
  (``pid``, ``warm_ms``, ``warm_ok``, ``robot``).
- parent → child: one frame per job with ``send_bytes`` (:func:`encode_job`): the
  :class:`JobMessage` as msgpack, the typed request included (msgspec builds the frozen
  dataclasses back: about 40 µs against 130 µs for pickle); an empty frame asks the child
  to exit.
- child → parent: one frame per answer (:func:`send_answer`, :func:`recv_answer`), framed
  as ``send_bytes`` frames are (a 4-byte signed big-endian length): the length of a
  msgpack header ``[job_id, http_status, content_type, info]``, the header, then the
  response body as it goes on the wire (never pickled). It is written with one
  ``sendmsg`` (no copy to join the parts) and read with ``MSG_WAITALL`` (the reader
  sleeps in the kernel until the whole frame is in, instead of waking for each 32 KiB
  piece the socket queues: 231 → 114 µs median for a 167 KB round trip, 465 → 248 µs for
  600 KB, measured in isolation).

Nothing here imports HTTP code; a solver process never sees a client's socket (only its
end of the pipe, a socketpair).
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import json
import math
import os
import pickle
import signal
import socket
import sys
import time
import traceback
from typing import Any, NamedTuple

import msgspec
import numpy as np

import planner_core as pc
from planner_core.robot import RobotCatalog, load_catalog

from ._problem import PROBLEM_JSON, dumps, problem_body

MAX_SAMPLES = pc.MAX_SAMPLES
"""Largest number of samples (duration × sample_rate + 1) a response may carry."""

LATE_SLACK_S = 0.002
"""A result finished this long after its deadline is still sent (the clock check itself
and the pipe take about this); anything later is a 504, never a late 200."""

WARMUP_REQUEST = {
    "waypoints": [
        {"x": 0.0, "y": 0.0, "yaw": 0.0},
        {"x": 0.8, "y": 0.0, "yaw": math.pi / 2},
        {"x": 1.2, "y": 0.0, "yaw": math.pi / 2},
        {"x": 2.0, "y": 0.0, "yaw": math.pi},
    ],
    "limits": {"speed": 1.0, "yaw_rate": 6.0, "accel": 1.1, "yaw_accel": 5.4},
}
"""The narrow-gap scenario: each process plans it (in :data:`WARMUP_MODES`) and encodes
the result before it reports ready, so first requests are warm."""

WARMUP_MODES = ("box", "none")
"""The default mode, and the unconstrained one (its first plan in a process takes about
0.65 s cold against 0.05 s warm)."""


@dataclasses.dataclass(frozen=True)
class CheckedRequest:
    """A request the HTTP process has already validated: the worker plans it without parsing
    or validating it again (pickled, it costs less than the JSON values it came from)."""

    request: pc.PlanRequest
    """The typed plan request."""
    simulation: pc.SimulationOptions | None = None
    """Simulation options of ``/v1/simulate`` (None for ``/v1/plan``)."""
    sample_encoding: str = "lists"
    """The request's ``sample_encoding``: how the response writes ``samples``."""


class JobMessage(NamedTuple):
    """One job, parent → child."""

    job_id: int
    """Echoed in the answer (a stale answer is recognised by it)."""
    kind: str
    """``plan`` or ``simulate``."""
    payload: Any
    """A :class:`CheckedRequest` (validated once, in the HTTP process), or a request body of
    plain JSON values (validated here)."""
    deadline: float
    """``time.monotonic()`` (one clock for every process on the host) by which the whole
    answer, samples and encoding included, must be ready, s."""
    fault: str | None
    """Test-only fault; None unless fault injection was enabled at server start."""


_HEAD_ENCODER = msgspec.msgpack.Encoder(enc_hook=str)  # an odd value in ``info`` must not kill the process


class _JobFrame(msgspec.Struct, array_like=True):
    """:class:`JobMessage` on the wire (msgpack array) when its payload is a CheckedRequest."""

    job_id: int
    kind: str
    payload: CheckedRequest
    deadline: float
    fault: str | None


def _enc_array(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):  # the warm start's multipliers
        return obj.tolist()
    raise NotImplementedError(type(obj).__name__)


def _dec_array(tp: Any, obj: Any) -> Any:
    if tp is np.ndarray:
        return np.asarray(obj, dtype=float)
    raise NotImplementedError(tp)


_JOB_ENCODER = msgspec.msgpack.Encoder(enc_hook=_enc_array)
_JOB_DECODER = msgspec.msgpack.Decoder(_JobFrame, dec_hook=_dec_array)
_MSGPACK, _PICKLE = b"M", b"P"


def encode_job(msg: JobMessage) -> bytes:
    """One job frame: ``M`` + msgpack of ``msg`` for a CheckedRequest payload, else ``P`` + pickle."""
    if isinstance(msg.payload, CheckedRequest):
        with contextlib.suppress(TypeError, NotImplementedError, msgspec.EncodeError):
            return _MSGPACK + _JOB_ENCODER.encode(_JobFrame(*msg))
    return _PICKLE + pickle.dumps(tuple(msg), protocol=pickle.HIGHEST_PROTOCOL)


def decode_job(frame: bytes) -> JobMessage:
    """:func:`encode_job` undone."""
    if frame[:1] == _MSGPACK:
        f = _JOB_DECODER.decode(memoryview(frame)[1:])
        return JobMessage(f.job_id, f.kind, f.payload, f.deadline, f.fault)
    return JobMessage(*pickle.loads(memoryview(frame)[1:]))


_FRAME_MAX = 0x7FFFFFFF
"""Largest frame with a 4-byte length (``send_bytes``' own framing; an answer is at most a
few MB: :data:`MAX_SAMPLES` bounds it)."""


def send_answer(sock: socket.socket, job_id: int, status: int, ctype: str, info: dict, body: bytes) -> None:
    """One answer frame on ``sock`` (the child's end of the pipe) with one ``sendmsg``:
    the frame length, the msgpack header's length, the header, the body."""
    head = _HEAD_ENCODER.encode([job_id, status, ctype, info])
    size = 4 + len(head) + len(body)
    if size > _FRAME_MAX:  # cannot happen within MAX_SAMPLES; never a broken frame
        status, ctype, body, outcome = _problem(500, "internal_error", f"the answer ({size} bytes) is too large to send")
        head = _HEAD_ENCODER.encode([job_id, status, ctype, {**info, "outcome": outcome}])
        size = 4 + len(head) + len(body)
    parts = [size.to_bytes(4, "big"), len(head).to_bytes(4, "big"), head, body]
    sent = sock.sendmsg(parts)
    if sent < size + 4:  # a partial write (a signal): the rest, the plain way
        sock.sendall(b"".join(parts)[sent:])


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    data = sock.recv(n, socket.MSG_WAITALL)  # the body lands in its bytes object: no copy
    if len(data) == n:
        return data
    parts = [data]
    got = len(data)
    while got < n:  # interrupted: keep reading
        if not data:
            raise EOFError("the solver process closed the pipe mid-frame")
        data = sock.recv(n - got, socket.MSG_WAITALL)
        parts.append(data)
        got += len(data)
    return b"".join(parts)


def recv_answer(sock: socket.socket) -> tuple[int, int, str, dict, bytes]:
    """One :func:`send_answer` frame from ``sock`` (the parent's end): (job_id, status,
    content_type, info, body). EOFError if the process closed the pipe."""
    size = int.from_bytes(_recv_exact(sock, 4), "big", signed=True)
    if not 4 <= size <= _FRAME_MAX:
        raise EOFError(f"a frame of {size} bytes is not an answer")
    n = int.from_bytes(_recv_exact(sock, 4), "big")
    job_id, status, ctype, info = msgspec.msgpack.decode(_recv_exact(sock, n))
    return job_id, status, ctype, info, _recv_exact(sock, size - 4 - n)


def _robot_description() -> Any:
    try:
        desc = pc.default_model().describe()
    except Exception as exc:  # a broken model must not stop the process
        print(json.dumps({"event": "robot_model_error", "error": repr(exc)[:300]}), file=sys.stderr)
        return None
    return json.loads(dumps(desc))


def error_status(err: pc.PlanError) -> int:
    """HTTP status of an expected planning failure."""
    if isinstance(err, pc.RequestError):
        return 400
    if isinstance(err, pc.InfeasibleError):
        return 422
    if isinstance(err, pc.DeadlineError):
        return 504
    return 500


def _plan_error(err: pc.PlanError) -> tuple[int, str, bytes, str]:
    status = error_status(err)
    body = err.to_json()
    body["status"] = status
    if isinstance(err, pc.SolverError):
        body["detail"] = (
            f"{err.detail} (solver {err.solver or '?'} status {err.solver_status or '?'}; "
            "a solver failure on a valid request is reported as 500)"
        )
    return status, PROBLEM_JSON, dumps(body), err.status.value


def _problem(status: int, kind: str, detail: str, errors=(), **extra) -> tuple[int, str, bytes, str]:
    return status, PROBLEM_JSON, dumps(problem_body(status, kind, detail, errors, **extra)), kind


def _inject(fault: str | None, stage: str) -> None:
    """Test-only misbehaviour: ``hang``, ``crash``, ``raise``, ``sleep:<ms>`` before the
    plan; ``slow_samples:<ms>`` after the plan, before the samples are evaluated."""
    if not fault:
        return
    name, _, arg = fault.partition(":")
    if stage == "before":
        if name == "hang":
            while True:
                time.sleep(3600)
        if name == "crash":
            os.kill(os.getpid(), signal.SIGKILL)
        if name == "sleep":
            time.sleep(min(float(arg), 60_000.0) / 1000.0)
        if name == "raise":
            raise RuntimeError("injected bug")
    elif stage == "after_plan" and name == "slow_samples":
        time.sleep(min(float(arg), 60_000.0) / 1000.0)


def run_job(kind: str, payload: Any, deadline: float, fault: str | None = None,
            robots: RobotCatalog | None = None, keep: list | None = None):
    """Plan (or simulate) one request for the robot it names in ``robots`` (None: the
    built-in robot only). Returns (status, content_type, body, info). ``keep``, when
    given, receives the plan and its JSON document, so that the caller frees them after
    the answer is sent (freeing a narrow-gap document alone takes about 0.15 ms)."""
    t0 = time.perf_counter()
    info: dict[str, Any] = {"pid": os.getpid()}
    try:
        _inject(fault, "before")
        if isinstance(payload, CheckedRequest):
            request, sim_options, encoding = payload.request, payload.simulation, payload.sample_encoding
        else:
            sim_options = None
            encoding = payload.get("sample_encoding") or "lists"
            if kind == "simulate":
                sim_options = payload.get("simulation")
                payload = {k: v for k, v in payload.items() if k != "simulation"}
            request = pc.PlanRequest.from_dict(payload)
        model = robots.get(request.robot) if robots is not None else None
        remaining_ms = (deadline - time.monotonic()) * 1e3
        if remaining_ms <= 0:
            raise pc.DeadlineError("the deadline passed before the plan started")
        budget_ms = max(1.0, remaining_ms)  # the contract's smallest timeout_ms
        request = dataclasses.replace(request, options=dataclasses.replace(request.options, timeout_ms=budget_ms))
        result = pc.plan(request, model=model)
        t1 = time.perf_counter()
        rate = request.options.sample_rate
        if result.duration * rate + 1 > MAX_SAMPLES:
            n = int(result.duration * rate) + 1
            best = (MAX_SAMPLES - 1) / max(result.duration, 1e-9)
            st, ct, b, outcome = _problem(
                400, "invalid_request",
                f"the plan lasts {result.duration:.3f} s, so {rate:g} Hz gives {n} samples; at most {MAX_SAMPLES} are returned",
                [{"pointer": "/options/sample_rate", "message": f"must be <= {best:.3g} Hz for this plan"}],
                plan_status="invalid_request")
            return st, ct, b, {**info, "outcome": outcome, "solve_ms": (t1 - t0) * 1e3}
        _inject(fault, "after_plan")
        if kind == "simulate":
            sim = pc.simulate(result, sim_options, model=result.model)
            t1 = time.perf_counter()
            doc = {**result.to_json(sample_encoding=encoding), "simulation": sim.to_json()}
        else:
            doc = result.to_json(sample_encoding=encoding)  # evaluates the samples (flat map, torques)
        t2 = time.perf_counter()
        body = dumps(doc)
        t3 = time.perf_counter()
        if keep is not None:
            keep += (result, doc)
        info.update(solve_ms=(t1 - t0) * 1e3, sample_ms=(t2 - t1) * 1e3, json_ms=(t3 - t2) * 1e3)
        late_s = time.monotonic() - deadline
        if late_s > LATE_SLACK_S:  # sampling and simulation count against timeout_ms too
            st, ct, b, outcome = _problem(
                504, "deadline",
                f"the plan was ready but its samples took it {late_s * 1e3:.0f} ms past the deadline",
                title="deadline exceeded", plan_status="deadline")
            return st, ct, b, {**info, "outcome": outcome}
        info["outcome"] = "ok"
        return 200, "application/json", body, info
    except pc.PlanError as err:
        st, ct, b, outcome = _plan_error(err)
        info.update(outcome=outcome, solve_ms=(time.perf_counter() - t0) * 1e3)
        if isinstance(err, pc.SolverError):
            info.update(solver=err.solver, solver_status=err.solver_status)
        return st, ct, b, info
    except Exception as exc:  # a bug: log it here, never send the traceback to a client
        print(
            json.dumps({"event": "worker_exception", "pid": os.getpid(), "error": repr(exc)[:500],
                        "traceback": traceback.format_exc()[-4000:]}),
            file=sys.stderr,
            flush=True,
        )
        st, ct, b, outcome = _problem(500, "internal_error", "the planner hit an unexpected error; it has been logged")
        return st, ct, b, {**info, "outcome": outcome}


def solver_process_main(conn, warm: bool = True, robots: tuple[str, ...] = (),
                        default_robot: str | None = None) -> None:
    """Entry point of a solver process. ``robots``: params files of the robots served
    besides the built-in one (the parent has checked them)."""
    # The parent decides when we stop (a sentinel on the pipe, then SIGKILL): a stop signal
    # sent to the whole process group (Ctrl-C, ``kill -- -PGID``, systemd's default
    # KillMode) must not kill a solve the parent is draining.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    t0 = time.perf_counter()
    catalog = load_catalog(robots, default=default_robot, check=False)
    robot = _robot_description()
    warm_ok = None
    if warm:
        try:
            for mode in WARMUP_MODES:
                dumps(pc.plan({**WARMUP_REQUEST, "options": {"velocity_constraint": mode}}).to_json())
            warm_ok = True
        except Exception as exc:
            warm_ok = False
            print(json.dumps({"event": "warmup_failed", "pid": os.getpid(), "error": repr(exc)[:300]}),
                  file=sys.stderr, flush=True)
    # The imported planner and its warm caches (about 56 000 objects) leave the collector:
    # a full collection of them took 63 ms, inside whichever plan triggered it.
    gc.collect()
    gc.freeze()
    conn.send(("ready", {"pid": os.getpid(), "warm_ms": (time.perf_counter() - t0) * 1e3,
                         "warm_ok": warm_ok, "robot": robot}))
    keep: list = []
    sock = socket.socket(fileno=os.dup(conn.fileno()))  # the same pipe, for sendmsg
    while True:
        try:
            frame = conn.recv_bytes()
        except (EOFError, OSError):
            return
        if not frame:
            return
        received_at = time.monotonic()
        job = decode_job(frame)
        status, ctype, body, info = run_job(job.kind, job.payload, job.deadline, job.fault, catalog, keep)
        # monotonic is one clock for every process on the host: the parent splits the pipe's
        # time into the way there and the way back with these
        info["received_at"] = received_at
        info["sent_at"] = time.monotonic()
        try:
            send_answer(sock, job.job_id, status, ctype, info, body)
        except (BrokenPipeError, OSError):
            return
        del body
        keep.clear()  # while the parent writes the response
