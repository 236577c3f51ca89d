"""The planning service: routes, validation, dispatch to the worker pool, metrics, logs."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import threading
import time
from typing import Any, ClassVar, TextIO

import planner_core
from planner_core import Limits, RequestError

from ._http import HttpLimits, HttpServer, Request, Response, Route
from ._metrics import Metrics
from ._pool import Job, QueueFullError, WorkerPool
from ._schema import WEB_ASSETS, OpenApi
from ._strict_json import JsonError, loads_strict
from ._worker import MAX_SAMPLES

FAULT_ENV = "CMD_PLANNER_FAULT_INJECTION"
"""Set to ``1`` when the server starts to honour the test-only ``X-Fault-Inject`` header."""

FAULT_HEADER = "x-fault-inject"
PROBLEM_JSON = "application/problem+json"


@dataclasses.dataclass(frozen=True)
class ServerConfig:
    """Everything ``cmd-planner serve`` can tune."""

    host: str = "127.0.0.1"
    """Address to bind; 127.0.0.1 unless the deployment asks for 0.0.0.0."""
    port: int = 8000
    """TCP port (0 picks a free one)."""
    workers: int = 0
    """Solver processes; 0 means one per core."""
    queue_size: int = 0
    """Jobs that may wait for a worker; 0 means 4 per worker. Beyond it: 503."""
    http: HttpLimits = dataclasses.field(default_factory=HttpLimits)
    """Caps and timeouts of the HTTP layer."""
    default_timeout_ms: float = 10_000.0
    """Deadline of a solve when the request gives no ``options.timeout_ms``, ms."""
    max_timeout_ms: float = 60_000.0
    """Largest deadline a request may ask for, ms."""
    drain_timeout_s: float = 20.0
    """On SIGTERM, how long in-flight requests may take to finish, s."""
    fault_injection: bool = False
    """Honour ``X-Fault-Inject`` (tests only; from the environment at start)."""
    warm: bool = True
    """Warm each worker with one plan before it takes requests."""
    start_method: str = "forkserver"
    """multiprocessing start method of the workers."""
    viser_url: str | None = None
    """Where the 3D view is served, for the doc page's link."""

    def resolved_workers(self) -> int:
        return self.workers if self.workers > 0 else max(1, len(os.sched_getaffinity(0)))

    def resolved_queue(self) -> int:
        return self.queue_size if self.queue_size > 0 else 4 * self.resolved_workers()


def _problem_bytes(status: int, kind: str, detail: str, extra: dict) -> bytes:
    body = {
        "type": f"urn:cmd-planner:{kind}",
        "title": kind.replace("_", " "),
        "status": status,
        "detail": detail,
        "errors": extra.pop("errors", []),
        **extra,
    }
    return json.dumps(body, separators=(",", ":")).encode()


def _problem(req: Request, status: int, kind: str, detail: str, errors=(), headers=None, **extra) -> Response:
    body = _problem_bytes(status, kind, detail,
                          {"errors": [e.to_json() if hasattr(e, "to_json") else e for e in errors],
                           "request_id": req.request_id, **extra})
    return Response(status, body, PROBLEM_JSON, headers=headers or {}, log={"outcome": kind})


class ApiServer:
    """The HTTP API: an :class:`HttpServer` in front of a :class:`WorkerPool`."""

    ROUTES: ClassVar[dict[str, Route]] = {
        "/v1/plan": Route(("POST",), needs_json_body=True),
        "/v1/simulate": Route(("POST",), needs_json_body=True),
        "/v1/robot": Route(("GET", "HEAD")),
        "/healthz": Route(("GET", "HEAD")),
        "/readyz": Route(("GET", "HEAD")),
        "/metrics": Route(("GET", "HEAD")),
        "/openapi.json": Route(("GET", "HEAD")),
        "/": Route(("GET", "HEAD")),
        "/index.html": Route(("GET", "HEAD")),
    }

    def __init__(self, config: ServerConfig, log_stream: TextIO | None = None):
        self.config = config
        self._log_stream = log_stream or sys.stderr
        self._log_lock = threading.Lock()
        self.openapi = OpenApi()
        self.metrics = Metrics()
        self.pool = WorkerPool(
            config.resolved_workers(),
            config.resolved_queue(),
            warm=config.warm,
            start_method=config.start_method,
            log=self.log,
        )
        self.http = HttpServer(
            config.host,
            config.port,
            self.handle,
            self.ROUTES,
            _problem_bytes,
            config.http,
            access_log=self._access,
            on_connection=self.metrics.connection,
        )
        self._index = self._load_index()
        m = self.metrics
        m.gauge("cmd_planner_queue_depth", "Jobs waiting for a worker.", lambda: self.pool.queue_depth)
        m.gauge("cmd_planner_workers_busy", "Workers solving now.", lambda: self.pool.busy_count)
        m.gauge("cmd_planner_workers_ready", "Workers warm and alive.", lambda: self.pool.ready_count)
        m.gauge("cmd_planner_workers", "Configured workers.", lambda: self.pool.size)
        m.gauge("cmd_planner_connections_active", "Open client connections.", lambda: self.http.active_connections)
        m.gauge("cmd_planner_draining", "1 while shutting down.", lambda: float(self.http.draining))
        m.counter_family("cmd_planner_worker_restarts_total", "Workers replaced, by reason.", "reason",
                         lambda: dict(self.pool.restarts))

    # -- lifecycle ------------------------------------------------------------------------
    @property
    def port(self) -> int:
        return self.http.port

    def start(self) -> None:
        self.pool.start()
        self.http.start()
        self.log({"event": "listening", "host": self.http.address[0], "port": self.http.port,
                  "workers": self.pool.size, "queue": self.pool.queue_size,
                  "fault_injection": self.config.fault_injection})

    def shutdown(self) -> bool:
        t0 = time.monotonic()
        self.log({"event": "draining", "drain_timeout_s": self.config.drain_timeout_s})
        drained = self.http.shutdown(self.config.drain_timeout_s)
        self.pool.stop()
        self.log({"event": "stopped", "drained": drained, "shutdown_s": round(time.monotonic() - t0, 3)})
        return drained

    # -- logging ----------------------------------------------------------------------------
    def log(self, rec: dict) -> None:
        rec = {"ts": round(time.time(), 3), **rec}
        line = json.dumps(rec, default=str, separators=(",", ":"))
        with self._log_lock:
            try:
                self._log_stream.write(line + "\n")
                self._log_stream.flush()
            except (OSError, ValueError):
                pass

    def _access(self, rec: dict) -> None:
        route = rec.get("path", "")
        route = route.split("?")[0] if route.split("?")[0] in self.ROUTES else "unmatched"
        total = rec.get("timings_ms", {}).get("total", 0.0) / 1e3
        if "status" in rec:
            self.metrics.observe_request(route, rec.get("method", "-"), rec["status"], total)
        self.log(rec)

    # -- routing ------------------------------------------------------------------------------
    def handle(self, req: Request) -> Response:
        p = req.path
        if p in ("/v1/plan", "/v1/simulate"):
            return self._solve(req, "plan" if p == "/v1/plan" else "simulate")
        if p == "/healthz":
            return self._json(200, {"status": "alive", "draining": self.http.draining})
        if p == "/readyz":
            return self._ready()
        if p == "/metrics":
            return Response(200, self.metrics.render().encode(), "text/plain; version=0.0.4; charset=utf-8")
        if p == "/openapi.json":
            return Response(200, self.openapi.raw_bytes, "application/json", headers={"Cache-Control": "no-cache"})
        if p in ("/", "/index.html"):
            return Response(200, self._index, "text/html; charset=utf-8",
                            headers={"Content-Security-Policy": "default-src 'self'; style-src 'self' 'unsafe-inline'; script-src 'self' 'unsafe-inline'"})
        if p == "/v1/robot":
            return self._robot(req)
        return _problem(req, 404, "not_found", f"no resource at {p[:200]}")  # unreachable: routed above

    @staticmethod
    def _json(status: int, obj: Any, headers: dict | None = None) -> Response:
        return Response(status, json.dumps(obj, separators=(",", ":")).encode(), "application/json",
                        headers={"Cache-Control": "no-store", **(headers or {})})

    def _load_index(self) -> bytes:
        path = WEB_ASSETS / "index.html"
        try:
            html = path.read_text(encoding="utf-8")
        except OSError:
            html = "<!doctype html><title>cmd-planner</title><p>See <a href='/openapi.json'>/openapi.json</a>."
        url = self.config.viser_url or ""
        return html.replace("{{VISER_URL}}", url).encode()

    def _ready(self) -> Response:
        draining = self.http.draining or self.pool.stopping.is_set()
        ready = self.pool.ready_count
        ok = not draining and self.pool.warmed_once.is_set() and ready > 0
        status = "ready" if ok else ("draining" if draining else "warming")
        body = {"status": status, "workers_ready": ready, "workers": self.pool.size, "draining": draining}
        return self._json(200 if ok else 503, body, {} if ok else {"Retry-After": "1"})

    def _robot(self, req: Request) -> Response:
        caps = self.pool.capabilities
        if not caps:
            return _problem(req, 503, "unavailable", "no solver worker has started yet; retry shortly",
                            headers={"Retry-After": "1"})
        robot = caps.get("robot")
        body = {
            "available": robot is not None,
            "model": robot,
            "default_limits": dataclasses.asdict(Limits()),
            "axes": list(planner_core.AXES),
        }
        return self._json(200, body)

    # -- solving ------------------------------------------------------------------------------
    def _solve(self, req: Request, kind: str) -> Response:
        t0 = time.perf_counter()
        try:
            data = loads_strict(req.body)
        except JsonError as exc:
            return _problem(req, 400, "invalid_json", f"the body is not acceptable JSON: {exc.message}",
                            [{"pointer": exc.pointer, "message": exc.message}])
        t1 = time.perf_counter()
        req.timings["parse"] = (t1 - t0) * 1e3
        schema = "PlanRequest" if kind == "plan" else "SimulateRequest"
        errors = self.openapi.errors(schema, data)
        if errors:
            return _problem(req, 400, "invalid_request", _summary(errors), errors, plan_status="invalid_request")
        plan_part = data if kind == "plan" else {k: v for k, v in data.items() if k != "simulation"}
        try:
            parsed = planner_core.PlanRequest.from_dict(plan_part)
        except RequestError as err:
            return _problem(req, 400, "invalid_request", err.detail, err.errors, plan_status="invalid_request")
        if kind == "simulate":
            sim_options = getattr(planner_core, "SimulationOptions", None)
            if sim_options is not None and hasattr(sim_options, "from_dict"):
                try:
                    sim_options.from_dict(data.get("simulation"))
                except RequestError as err:
                    return _problem(req, 400, "invalid_request", err.detail, err.errors, plan_status="invalid_request")
        bound = _duration_lower_bound(parsed)
        rate = parsed.options.sample_rate
        if bound * rate + 1 > MAX_SAMPLES:
            return _problem(
                req, 400, "invalid_request",
                f"the plan lasts at least {bound:.3f} s, so {rate:g} Hz gives more than {MAX_SAMPLES} samples",
                [{"pointer": "/options/sample_rate",
                  "message": f"must be <= {(MAX_SAMPLES - 1) / max(bound, 1e-9):.3g} Hz for this request"}],
                plan_status="invalid_request")
        req.timings["validate"] = (time.perf_counter() - t1) * 1e3
        caps = self.pool.capabilities
        if kind == "simulate" and caps and not caps.get("has_simulate"):
            return _problem(req, 501, "not_implemented", "closed-loop simulation is not available in this build yet")
        timeout_ms = parsed.options.timeout_ms or self.config.default_timeout_ms
        timeout_ms = min(float(timeout_ms), self.config.max_timeout_ms)
        fault = req.headers.get(FAULT_HEADER) if self.config.fault_injection else None
        job = Job(kind, data, time.monotonic() + timeout_ms / 1e3, timeout_ms, fault=fault)
        try:
            self.pool.submit(job)
        except QueueFullError as exc:
            self.metrics.outcome("overloaded")
            why = "the server is shutting down" if str(exc) == "draining" else (
                f"all {self.pool.size} solver workers are busy and {self.pool.queue_size} requests are queued")
            return _problem(req, 503, "overloaded", why, headers={"Retry-After": "1"})
        if not job.done.wait(timeout_ms / 1e3 + 30.0):
            self.metrics.outcome("deadline")
            return _problem(req, 504, "deadline", f"no answer within {timeout_ms:.0f} ms")
        t_end = time.perf_counter()
        req.timings["handoff"] = max(0.0, (time.monotonic() - job.finished) * 1e3)
        status, ctype, body, info = job.result
        started = job.started or job.finished
        req.timings["queue"] = (started - job.enqueued) * 1e3
        req.timings["worker"] = (job.finished - started) * 1e3
        for k in ("solve_ms", "sample_ms", "json_ms"):
            if k in info:
                req.timings[k[:-3]] = info[k]
        req.timings["dispatch"] = (t_end - t0) * 1e3
        outcome = info.get("outcome", "unknown")
        self.metrics.outcome(outcome)
        headers: dict[str, str] = {"Cache-Control": "no-store"}
        if ctype == PROBLEM_JSON:
            obj = json.loads(body)
            obj["request_id"] = req.request_id
            body = json.dumps(obj, separators=(",", ":")).encode()
            if status == 503:
                headers["Retry-After"] = "1"
        log = {"outcome": outcome, "worker_pid": info.get("pid"), "worker_slot": info.get("worker_slot")}
        if "solver_status" in info:
            log["solver_status"] = info["solver_status"]
        return Response(status, body, ctype, headers=headers, log=log)


def _summary(errors) -> str:
    first = errors[0]
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    return f"{first.pointer or 'the request'} {first.message}{more}"


def _duration_lower_bound(r: planner_core.PlanRequest) -> float:
    """A duration no plan can beat: fixed durations, or distance over speed per segment."""
    if r.options.durations is not None:
        return float(sum(r.options.durations))
    total = 0.0
    lim = r.limits
    for a, b in zip(r.waypoints, r.waypoints[1:], strict=False):
        t = max(abs(b.x - a.x) / lim.speed, abs(b.y - a.y) / lim.speed)
        if a.yaw is not None and b.yaw is not None:
            t = max(t, abs(b.yaw - a.yaw) / lim.yaw_rate)
        total += t
    return total if math.isfinite(total) else 0.0
