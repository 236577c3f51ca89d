"""The planning service: routes, validation, dispatch to the solver pool, metrics, logs."""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import hmac
import json
import os
import sys
import threading
import time
from typing import Any, ClassVar, TextIO

import planner_core
from planner_core import RequestError
from planner_core.robot import load_catalog

from ._http import HttpLimits, HttpServer, Request, Response, Route
from ._http_types import route_key
from ._metrics import Metrics
from ._pool import Job, QueueFullError, WorkerPool
from ._problem import PROBLEM_JSON, dumps, problem_bytes
from ._robots import (
    ROBOT_PATH_TEMPLATE,
    ROBOTS_PATH,
    default_robot_body,
    robot_body,
    robot_name_from_path,
    robots_body,
    unknown_robot,
)
from ._schema import WEB_ASSETS, OpenApi
from ._solver_process import CheckedRequest
from ._strict_json import JsonError, JsonShapeError, ShapeLimits, loads_strict

FAULT_ENV = "CMD_PLANNER_FAULT_INJECTION"
"""Set to ``1`` when the server starts to honour the test-only ``X-Fault-Inject`` header."""

TOKEN_ENV = "CMD_PLANNER_API_TOKEN"
"""When set (non-empty) at start, every route but :data:`OPEN_PATHS` needs
``Authorization: Bearer <token>``."""

OPEN_PATHS = frozenset({"/healthz", "/readyz"})
"""Probes stay open when a token is set (they carry no plan data)."""

FAULT_HEADER = "x-fault-inject"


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
    """Jobs that may wait for a solver process; 0 means one per allowed connection (the
    wait is then bounded by the connection caps and each job's deadline). Beyond it: 503."""
    queue_per_client: int = 0
    """Jobs one client (peer address) may have waiting; 0 means no share below ``queue_size``."""
    http: HttpLimits = dataclasses.field(default_factory=HttpLimits)
    """Caps and timeouts of the HTTP layer."""
    default_timeout_ms: float = 10_000.0
    """Deadline of a request without ``options.timeout_ms``, ms (from its first byte)."""
    max_timeout_ms: float = 60_000.0
    """Largest deadline a request may ask for, ms."""
    drain_timeout_s: float = 20.0
    """On SIGTERM, how long in-flight requests may take to finish, s."""
    fault_injection: bool = False
    """Honour ``X-Fault-Inject`` (tests only; from the environment at start)."""
    allow_reference_solver: bool = False
    """Accept ``options.solver: "cvxpy"`` (the slow reference path) over HTTP."""
    api_token: str | None = None
    """Bearer token every route but /healthz and /readyz requires; None: no authentication."""
    warm: bool = True
    """Warm each solver process with one plan before it takes requests."""
    start_method: str = "forkserver"
    """multiprocessing start method of the solver processes."""
    viser_url: str | None = None
    """Where the 3D view is served, for the doc page's link."""
    robots: tuple[str, ...] = ()
    """Params files of the robots served besides the built-in one (docs/robots.md)."""
    default_robot: str | None = None
    """The robot a request without ``robot`` is planned for; None: the built-in one."""

    def resolved_workers(self) -> int:
        return self.workers if self.workers > 0 else max(1, len(os.sched_getaffinity(0)))

    def resolved_queue(self) -> int:
        return self.queue_size if self.queue_size > 0 else self.http.max_connections


def _problem(req: Request, status: int, kind: str, detail: str, errors=(), headers=None, **extra) -> Response:
    body = problem_bytes(status, kind, detail, errors, request_id=req.request_id, **extra)
    return Response(status, body, PROBLEM_JSON, headers=headers or {}, log={"outcome": kind})


def _json(status: int, obj: Any, headers: dict | None = None) -> Response:
    return Response(status, dumps(obj), "application/json", headers={"Cache-Control": "no-store", **(headers or {})})


LARGE_BODY_BYTES = 64 * 1024
"""Bodies this large are parsed and checked one at a time (a typical request is ~1 kB; the
largest valid warm start ~140 kB costs ~3 ms)."""


def _warm_validation() -> None:
    """Compile the contract's validators (both kinds) before the first request needs them."""
    ok = {"waypoints": [{"x": 0.0, "y": 0.0, "yaw": 0.0}, {"x": 1.0, "y": 0.0}]}
    planner_core.PlanRequest.from_dict(ok, accept_scenario=False)
    planner_core.SimulationOptions.from_dict({})
    for bad in ({**ok, "limits": {"speed": "fast"}}, {**ok, "previous": {"version": 0}}):
        with contextlib.suppress(RequestError):
            planner_core.PlanRequest.from_dict(bad, accept_scenario=False)


class ApiServer:
    """The HTTP API: an :class:`HttpServer` in front of a :class:`WorkerPool`."""

    ROUTES: ClassVar[dict[str, Route]] = {
        "/v1/plan": Route(("POST",), needs_json_body=True, handler="_plan"),
        "/v1/simulate": Route(("POST",), needs_json_body=True, handler="_simulate"),
        "/v1/robot": Route(("GET", "HEAD"), handler="_robot"),
        ROBOTS_PATH: Route(("GET", "HEAD"), handler="_robots"),
        ROBOT_PATH_TEMPLATE: Route(("GET", "HEAD"), handler="_robot_named"),
        "/healthz": Route(("GET", "HEAD"), handler="_health"),
        "/readyz": Route(("GET", "HEAD"), handler="_ready"),
        "/metrics": Route(("GET", "HEAD"), handler="_metrics"),
        "/openapi.json": Route(("GET", "HEAD"), handler="_openapi"),
        "/": Route(("GET", "HEAD"), handler="_page"),
        "/index.html": Route(("GET", "HEAD"), handler="_page"),
    }
    """The one route table: path → methods, body framing, and the method that answers."""

    def __init__(self, config: ServerConfig, log_stream: TextIO | None = None):
        self.config = config
        self._log_stream = log_stream or sys.stderr
        self._log_lock = threading.Lock()
        # Checked before anything starts: a robot that fails its check is never served.
        self.robots = load_catalog(config.robots, default=config.default_robot)
        self.openapi = OpenApi()
        self._shape = ShapeLimits.from_schemas(self.openapi.document["components"]["schemas"])
        # one large body is parsed and checked at a time: each holds the GIL for up to ~30 ms,
        # and four at once would starve every other request's handler of it
        self._large_body_gate = threading.Lock()
        self._token = config.api_token.encode() if config.api_token else None
        self.metrics = Metrics()
        self.pool = WorkerPool(
            config.resolved_workers(),
            config.resolved_queue(),
            queue_per_client=config.queue_per_client,
            warm=config.warm,
            start_method=config.start_method,
            robots=config.robots,
            default_robot=self.robots.default_name,
            log=self.log,
        )
        self.http = HttpServer(
            config.host,
            config.port,
            self.handle,
            self.ROUTES,
            config.http,
            access_log=self._access,
            on_connection=self.metrics.connection,
            precheck=self._precheck,
            refuse_repeat=self._refuse_repeat,
            count_request=self._count_request,
        )
        self._index = self._load_index()
        m = self.metrics
        m.gauge("cmd_planner_queue_depth", "Jobs waiting for a solver process.", lambda: self.pool.queue_depth)
        m.gauge("cmd_planner_workers_busy", "Solver processes solving now.", lambda: self.pool.busy_count)
        m.gauge("cmd_planner_workers_ready", "Solver processes warm and alive.", lambda: self.pool.ready_count)
        m.gauge("cmd_planner_workers", "Configured solver processes.", lambda: self.pool.size)
        m.gauge("cmd_planner_connections_active", "Open client connections.", lambda: self.http.active_connections)
        m.gauge("cmd_planner_draining", "1 while shutting down.", lambda: float(self.http.draining))
        m.counter_family("cmd_planner_worker_restarts_total", "Solver processes replaced, by reason.", "reason",
                         lambda: dict(self.pool.restarts))

    # -- lifecycle ------------------------------------------------------------------------
    @property
    def port(self) -> int:
        return self.http.port

    def start(self) -> None:
        self.pool.start()
        _warm_validation()
        # the startup heap (numpy, jsonschema, the schema...) out of the collector's reach: a
        # 1 MB body allocates 100 000 containers, each full collection would walk it all
        gc.collect()
        gc.freeze()
        self.http.start()
        self.log({"event": "listening", "host": self.http.address[0], "port": self.http.port,
                  "workers": self.pool.size, "queue": self.pool.queue_size,
                  "fault_injection": self.config.fault_injection, "auth": self._token is not None,
                  "reference_solver": self.config.allow_reference_solver})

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
        if "status" in rec and "rejected_since_last" not in rec:  # a refusal summary: each was counted
            total = rec.get("timings_ms", {}).get("total", 0.0) / 1e3
            self._count_request(rec.get("path", ""), rec.get("method", "-"), rec["status"], total)
        self.log(rec)

    def _count_request(self, path: str, method: str, status: int, seconds: float) -> None:
        self.metrics.observe_request(route_key(self.ROUTES, path) or "unmatched", method, status, seconds)

    # -- routing ------------------------------------------------------------------------------
    def handle(self, req: Request) -> Response:
        return getattr(self, self.ROUTES[route_key(self.ROUTES, req.path)].handler)(req)

    def _precheck(self, req: Request, route: Route) -> Response | None:
        """Answers from the head alone, before the body is read: 401 without the token, 503
        when the request could not be queued (a microsecond check, no parse)."""
        if self._token is not None and req.path not in OPEN_PATHS:
            scheme, _, cred = req.headers.get("authorization", "").partition(" ")
            if scheme.lower() != "bearer" or not hmac.compare_digest(cred.strip().encode("latin-1"), self._token):
                return _problem(req, 401, "unauthorized", "this server needs 'Authorization: Bearer <token>'",
                                headers={"WWW-Authenticate": 'Bearer realm="cmd-planner"'})
        if route.needs_json_body:
            why = self.pool.refusal(req.client[0], self.config.max_timeout_ms / 1e3)
            if why is not None:
                return self._overloaded(req, why)
        return None

    def _refuse_repeat(self, peer: str, route: Route) -> tuple[str, str] | None:
        """The precheck's 503 for a request that repeats a refused head (the token was checked
        on that head): (kind, detail), or None when it would be queued now."""
        if not route.needs_json_body:
            return None
        why = self.pool.refusal(peer, self.config.max_timeout_ms / 1e3)
        if why is None:
            return None
        self.metrics.outcome("overloaded")
        return "overloaded", self._overload_detail(why)

    def _overload_detail(self, why: str) -> str:
        return {
            "draining": "the server is shutting down",
            "queue full": f"all {self.pool.size} solver processes are busy and {self.pool.queue_size} requests are queued",
            "client share full": "this client already has its share of queued requests",
        }.get(why, why)

    def _overloaded(self, req: Request, why: str) -> Response:
        self.metrics.outcome("overloaded")
        return _problem(req, 503, "overloaded", self._overload_detail(why), headers={"Retry-After": "1"})

    def _health(self, req: Request) -> Response:
        return _json(200, {"status": "alive", "draining": self.http.draining})

    def _metrics(self, req: Request) -> Response:
        return Response(200, self.metrics.render().encode(), "text/plain; version=0.0.4; charset=utf-8")

    def _openapi(self, req: Request) -> Response:
        return Response(200, self.openapi.raw_bytes, "application/json", headers={"Cache-Control": "no-cache"})

    def _page(self, req: Request) -> Response:
        return Response(200, self._index, "text/html; charset=utf-8",
                        headers={"Content-Security-Policy": "default-src 'self'; style-src 'self' 'unsafe-inline'; script-src 'self' 'unsafe-inline'"})

    def _load_index(self) -> bytes:
        path = WEB_ASSETS / "index.html"
        try:
            html = path.read_text(encoding="utf-8")
        except OSError:
            html = "<!doctype html><title>cmd-planner</title><p>See <a href='/openapi.json'>/openapi.json</a>."
        url = self.config.viser_url or ""
        return html.replace("{{VISER_URL}}", url).encode()

    def _ready(self, req: Request) -> Response:
        draining = self.http.draining or self.pool.stopping.is_set()
        ready = self.pool.ready_count
        ok = not draining and self.pool.warmed_once.is_set() and ready > 0
        status = "ready" if ok else ("draining" if draining else "warming")
        body = {"status": status, "workers_ready": ready, "workers": self.pool.size, "draining": draining}
        return _json(200 if ok else 503, body, {} if ok else {"Retry-After": "1"})

    def _robot(self, req: Request) -> Response:
        return _json(200, default_robot_body(self.robots))

    def _robots(self, req: Request) -> Response:
        return _json(200, robots_body(self.robots))

    def _robot_named(self, req: Request) -> Response:
        name = robot_name_from_path(req.path)
        body = robot_body(self.robots, name)
        if body is None:
            known = ", ".join(self.robots.names)
            return _problem(req, 404, "not_found", f"no robot named {name[:100]!r}; this service has: {known}",
                            known_robots=list(self.robots.names))
        return _json(200, body)

    # -- solving ------------------------------------------------------------------------------
    def _plan(self, req: Request) -> Response:
        return self._solve(req, "plan")

    def _simulate(self, req: Request) -> Response:
        return self._solve(req, "simulate")

    def _solve(self, req: Request, kind: str) -> Response:
        t0 = time.perf_counter()
        cpu0 = time.thread_time()
        try:
            if len(req.body) < LARGE_BODY_BYTES:
                verdict = self._verdict(req, kind, t0, cpu0)
            else:
                with self._large_body_gate:
                    verdict = self._verdict(req, kind, t0, cpu0)
            return verdict if isinstance(verdict, Response) else self._dispatch(req, kind, t0, verdict)
        finally:  # the CPU this thread spent parsing and checking (and waiting, which is ~0)
            req.timings["check_cpu"] = (time.thread_time() - cpu0) * 1e3 - req.timings.pop("_wait_cpu", 0.0)
            req.timings.setdefault("verdict_cpu", req.timings["check_cpu"])  # a refusal: all of it

    def _verdict(self, req: Request, kind: str, t0: float, cpu0: float) -> Response | CheckedRequest:
        """The body parsed and checked: the request to solve, or the answer refusing it."""
        try:
            data = loads_strict(req.body, shape=self._shape)
        except JsonShapeError as exc:  # a schema bound, found while parsing (before any walk)
            return _problem(req, 400, "invalid_request", f"{exc.pointer or 'the request'} {exc.message}",
                            [{"pointer": exc.pointer, "message": exc.message}], plan_status="invalid_request")
        except JsonError as exc:
            return _problem(req, 400, "invalid_json", f"the body is not acceptable JSON: {exc.message}",
                            [{"pointer": exc.pointer, "message": exc.message}])
        finally:
            t1 = time.perf_counter()
            req.timings["parse"] = (t1 - t0) * 1e3
        # one validation, planner_core's: its JSON Schema, then its semantic checks
        try:
            if not isinstance(data, dict):
                raise RequestError("the request must be a JSON object", [planner_core.FieldError("", "must be an object")])
            plan_part = data if kind == "plan" else {k: v for k, v in data.items() if k != "simulation"}
            parsed = planner_core.PlanRequest.from_dict(plan_part, accept_scenario=False)
            sim = planner_core.SimulationOptions.from_dict(data.get("simulation")) if kind == "simulate" else None
        except RequestError as err:
            return _problem(req, 400, "invalid_request", err.detail, err.errors, plan_status="invalid_request")
        bad_robot = unknown_robot(self.robots, data.get("robot"))
        if bad_robot is not None:
            return _problem(req, 400, "invalid_request", bad_robot.detail, bad_robot.errors,
                            plan_status="invalid_request", known_robots=list(self.robots.names))
        refused = self._refuse_semantics(req, parsed)
        if refused is not None:
            return refused
        req.timings["validate"] = (time.perf_counter() - t1) * 1e3
        req.timings["verdict_cpu"] = (time.thread_time() - cpu0) * 1e3  # issue 14: accepted within 50 ms
        return CheckedRequest(parsed, sim, data.get("sample_encoding") or "lists")

    def _dispatch(self, req: Request, kind: str, t0: float, checked: CheckedRequest) -> Response:
        parsed = checked.request
        timeout_ms = parsed.options.timeout_ms or self.config.default_timeout_ms
        timeout_ms = min(float(timeout_ms), self.config.max_timeout_ms)
        fault = req.headers.get(FAULT_HEADER) if self.config.fault_injection else None
        deadline = req.t_start_monotonic + timeout_ms / 1e3  # from the request's first byte
        why = self.pool.refusal(req.client[0], deadline - time.monotonic())
        if why is not None:
            return self._overloaded(req, why)
        job = Job(kind, checked, deadline, timeout_ms, fault=fault, client=req.client[0])
        cpu_run = time.thread_time()
        try:
            self.pool.run(job)  # in this thread: queued, then sent to a process and answered
        except QueueFullError as exc:
            return self._overloaded(req, str(exc))
        finally:
            req.timings["_wait_cpu"] = (time.thread_time() - cpu_run) * 1e3
        req.timings["handoff"] = max(0.0, (time.monotonic() - job.finished) * 1e3)
        status, ctype, body, info = job.result
        late_s = time.monotonic() - deadline
        if status == 200 and late_s > 0:  # the answer came back after the deadline: never a late 200
            status, ctype = 504, PROBLEM_JSON
            body = problem_bytes(504, "deadline", f"the plan was ready {late_s * 1e3:.0f} ms after its "
                                 f"{timeout_ms:.0f} ms deadline", title="deadline exceeded", plan_status="deadline")
            info = {**info, "outcome": "deadline"}
        started = job.started or job.finished
        req.timings["queue"] = (started - job.enqueued) * 1e3
        req.timings["worker"] = (job.finished - started) * 1e3
        for k in ("solve_ms", "sample_ms", "json_ms", "to_worker_ms", "from_worker_ms"):
            if k in info:
                req.timings[k[:-3]] = info[k]
        req.timings["dispatch"] = (time.perf_counter() - t0) * 1e3
        outcome = info.get("outcome", "unknown")
        self.metrics.outcome(outcome)
        headers: dict[str, str] = {"Cache-Control": "no-store"}
        if ctype == PROBLEM_JSON:
            obj = json.loads(body)
            obj["request_id"] = req.request_id
            body = dumps(obj)
            if status == 503:
                headers["Retry-After"] = "1"
        log = {"outcome": outcome, "worker_pid": info.get("pid"), "worker_slot": info.get("worker_slot")}
        if "solver_status" in info:
            log["solver_status"] = info["solver_status"]
        return Response(status, body, ctype, headers=headers, log=log)

    def _refuse_semantics(self, req: Request, parsed: planner_core.PlanRequest) -> Response | None:
        """The server's own policies on a valid request: the reference solver, the sample cap."""
        solver = parsed.options.solver
        solver = getattr(solver, "value", solver)
        if solver != "clarabel" and not self.config.allow_reference_solver:
            msg = (f"{solver!r} is the reference solver (many times slower than clarabel); this server "
                   "accepts it only when started with --allow-reference-solver")
            return _problem(req, 400, "invalid_request", f"/options/solver {msg}",
                            [{"pointer": "/options/solver", "message": msg}], plan_status="invalid_request")
        try:  # the catalog answers for a known robot: an unknown one was refused above
            planner_core.refuse_sample_cap(parsed, self.robots.get(parsed.robot))
        except planner_core.RequestError as err:
            return _problem(req, 400, "invalid_request", err.detail, err.errors, plan_status="invalid_request")
        return None

