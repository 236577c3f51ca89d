"""The solver worker process: planner and robot model preloaded, one job at a time.

Protocol over a :func:`multiprocessing.Pipe` (pickled tuples):

- worker → parent, once after warm-up: ``("ready", info)`` with ``info`` a dict
  (``pid``, ``warm_ms``, ``has_plan``, ``has_simulate``, ``robot``).
- parent → worker: ``(job_id, kind, payload, timeout_ms, fault)``; ``kind`` is ``"plan"``
  or ``"simulate"``; ``fault`` is ``None`` unless fault injection was enabled at start.
- worker → parent: ``(job_id, http_status, content_type, body_bytes, info)``, where
  ``info`` carries per-stage timings and the solver outcome.
- parent → worker: ``None`` asks the worker to exit.

Nothing here imports HTTP code; a worker never sees a socket.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import time
import traceback
from typing import Any

import planner_core
from planner_core import DeadlineError, InfeasibleError, PlanError, RequestError, SolverError

MAX_SAMPLES = 20_000
"""Largest number of samples (duration × sample_rate + 1) a response may carry."""

WARMUP_REQUEST = {
    "waypoints": [
        {"x": 0.0, "y": 0.0, "yaw": 0.0},
        {"x": 0.8, "y": 0.0, "yaw": math.pi / 2},
        {"x": 1.2, "y": 0.0, "yaw": math.pi / 2},
        {"x": 2.0, "y": 0.0, "yaw": math.pi},
    ],
    "limits": {"speed": 1.0, "yaw_rate": 6.0, "accel": 1.1, "yaw_accel": 5.4},
}
"""The narrow-gap scenario: each worker plans it once so first requests are warm."""

PROBLEM_JSON = "application/problem+json"


def _robot_description() -> Any:
    try:
        desc = planner_core.default_model().describe()
    except Exception as exc:  # a broken model must not stop the worker
        print(json.dumps({"event": "robot_model_error", "error": repr(exc)[:300]}), file=sys.stderr)
        return None
    return json.loads(json.dumps(desc, default=_default))


def _default(o: Any) -> Any:
    tolist = getattr(o, "tolist", None)
    if tolist is not None:
        return tolist()
    to_json = getattr(o, "to_json", None)
    if to_json is not None:
        return to_json()
    if hasattr(o, "value"):
        return o.value
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


try:  # msgspec (a dependency of viser) encodes a plan response about 7x faster than json
    import msgspec as _msgspec

    _ENCODER = _msgspec.json.Encoder(enc_hook=_default)
except ImportError:  # pragma: no cover - the stdlib fallback gives the same JSON
    _ENCODER = None


def _dumps(obj: Any) -> bytes:
    """Compact JSON. Never emits NaN/Infinity tokens (msgspec writes a non-finite float
    as null; the stdlib fallback refuses it, which the worker reports as a 500)."""
    if _ENCODER is not None:
        return _ENCODER.encode(obj)
    return json.dumps(obj, default=_default, allow_nan=False, separators=(",", ":")).encode()


def problem_body(status: int, ptype: str, title: str, detail: str, errors=(), **extra) -> dict:
    """An RFC 9457 body (without ``request_id``, which the HTTP layer adds)."""
    return {
        "type": ptype,
        "title": title,
        "status": status,
        "detail": detail,
        "errors": [e.to_json() if hasattr(e, "to_json") else e for e in errors],
        **extra,
    }


def error_status(err: PlanError) -> int:
    """HTTP status of an expected planning failure."""
    if isinstance(err, RequestError):
        return 400
    if isinstance(err, InfeasibleError):
        return 422
    if isinstance(err, DeadlineError):
        return 504
    if isinstance(err, SolverError):
        return 500
    return 500


def _plan_error(err: PlanError) -> tuple[int, str, bytes, str]:
    status = error_status(err)
    body = err.to_json()
    body["status"] = status
    if isinstance(err, SolverError):
        body["detail"] = (
            f"{err.detail} (solver {err.solver or '?'} status {err.solver_status or '?'}; "
            "a solver failure on a valid request is reported as 500)"
        )
    return status, PROBLEM_JSON, _dumps(body), err.status.value


def _sample_count_error(duration: float, rate: float) -> tuple[int, str, bytes, str]:
    n = int(duration * rate) + 1
    best = max(MAX_SAMPLES - 1, 1) / max(duration, 1e-9)
    body = problem_body(
        400,
        "urn:cmd-planner:invalid_request",
        "invalid request",
        f"the plan lasts {duration:.3f} s, so {rate:g} Hz gives {n} samples; at most {MAX_SAMPLES} are returned",
        [{"pointer": "/options/sample_rate", "message": f"must be <= {best:.3g} Hz for this plan"}],
        plan_status="invalid_request",
    )
    return 400, PROBLEM_JSON, _dumps(body), "invalid_request"


def _inject(fault: str | None) -> None:
    if not fault:
        return
    if fault == "hang":
        while True:
            time.sleep(3600)
    if fault == "crash":
        os.kill(os.getpid(), signal.SIGKILL)
    if fault.startswith("sleep:"):
        time.sleep(min(float(fault[6:]), 60_000.0) / 1000.0)
    if fault == "raise":
        raise RuntimeError("injected bug")


def run_job(kind: str, payload: Any, timeout_ms: float | None, fault: str | None):
    """Plan (or simulate) one request. Returns (status, content_type, body, info)."""
    t0 = time.perf_counter()
    info: dict[str, Any] = {"pid": os.getpid()}
    try:
        _inject(fault)
        simulate = None
        if kind == "simulate":
            simulate = getattr(planner_core, "simulate", None)
            if simulate is None:
                body = problem_body(501, "urn:cmd-planner:not_implemented", "not implemented",
                                    "closed-loop simulation is not available in this build")
                return 501, PROBLEM_JSON, _dumps(body), {**info, "outcome": "not_implemented"}
            sim_options = payload.get("simulation")
            payload = {k: v for k, v in payload.items() if k != "simulation"}
        plan = getattr(planner_core, "plan", None)
        if plan is None:
            body = problem_body(503, "urn:cmd-planner:unavailable", "planner unavailable",
                                "the planner is not available in this build")
            return 503, PROBLEM_JSON, _dumps(body), {**info, "outcome": "unavailable"}
        request = planner_core.PlanRequest.from_dict(payload)
        if timeout_ms is not None:
            import dataclasses

            request = dataclasses.replace(
                request, options=dataclasses.replace(request.options, timeout_ms=float(timeout_ms))
            )
        result = plan(request)
        t1 = time.perf_counter()
        rate = request.options.sample_rate
        if result.duration * rate + 1 > MAX_SAMPLES:
            st, ct, b, outcome = _sample_count_error(float(result.duration), rate)
            return st, ct, b, {**info, "outcome": outcome, "solve_ms": (t1 - t0) * 1e3}
        if simulate is not None:
            sim = simulate(result, sim_options)
            t1 = time.perf_counter()
            doc = {**result.to_json(), "simulation": sim.to_json()}
        else:
            doc = result.to_json()  # evaluates the samples (flat map, torques)
        t2 = time.perf_counter()
        body = _dumps(doc)
        info.update(outcome="ok", solve_ms=(t1 - t0) * 1e3, sample_ms=(t2 - t1) * 1e3,
                    json_ms=(time.perf_counter() - t2) * 1e3)
        return 200, "application/json", body, info
    except PlanError as err:
        st, ct, b, outcome = _plan_error(err)
        info.update(outcome=outcome, solve_ms=(time.perf_counter() - t0) * 1e3)
        if isinstance(err, SolverError):
            info.update(solver=err.solver, solver_status=err.solver_status)
        return st, ct, b, info
    except Exception as exc:  # a bug: log it here, never send the traceback to a client
        print(
            json.dumps({"event": "worker_exception", "pid": os.getpid(), "error": repr(exc)[:500],
                        "traceback": traceback.format_exc()[-4000:]}),
            file=sys.stderr,
            flush=True,
        )
        body = problem_body(500, "urn:cmd-planner:internal_error", "internal error",
                            "the planner hit an unexpected error; it has been logged")
        return 500, PROBLEM_JSON, _dumps(body), {**info, "outcome": "internal_error"}


def worker_main(conn, warm: bool = True) -> None:
    """Entry point of a worker process."""
    # The parent decides when we stop (a sentinel on the pipe, then SIGKILL): a stop signal
    # sent to the whole process group (Ctrl-C, ``kill -- -PGID``, systemd's default
    # KillMode) must not kill a solve the parent is draining.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    t0 = time.perf_counter()
    robot = _robot_description()
    warm_ok = None
    if warm and hasattr(planner_core, "plan"):
        try:
            planner_core.plan(WARMUP_REQUEST)
            warm_ok = True
        except Exception as exc:
            warm_ok = False
            print(json.dumps({"event": "warmup_failed", "pid": os.getpid(), "error": repr(exc)[:300]}),
                  file=sys.stderr, flush=True)
    conn.send(
        (
            "ready",
            {
                "pid": os.getpid(),
                "warm_ms": (time.perf_counter() - t0) * 1e3,
                "warm_ok": warm_ok,
                "has_plan": hasattr(planner_core, "plan"),
                "has_simulate": hasattr(planner_core, "simulate"),
                "robot": robot,
            },
        )
    )
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        job_id, kind, payload, timeout_ms, fault = msg
        status, ctype, body, info = run_job(kind, payload, timeout_ms, fault)
        try:
            conn.send((job_id, status, ctype, body, info))
        except (BrokenPipeError, OSError):
            return
