"""``cmd-planner serve``: the HTTP API and (when available) the viser 3D view, one process.

SIGTERM or SIGINT: stop accepting, let in-flight requests finish within
``--drain-timeout``, stop the solver processes and the scene, exit 0.

``$CMD_PLANNER_API_TOKEN`` (when set) is the bearer token of the HTTP API; the 3D view's
port has no authentication (``--viser-port 0`` turns it off).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import os
import signal
import sys
import threading
import time

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one core per solver worker; set before numpy loads


def _positive_float(s: str) -> float:
    v = float(s)
    if not v > 0:
        raise argparse.ArgumentTypeError("must be > 0")
    return v


def _nonneg_int(s: str) -> int:
    v = int(s)
    if v < 0:
        raise argparse.ArgumentTypeError("must be >= 0")
    return v


def _env_port() -> int:
    """Default HTTP port: ``$CMD_PLANNER_PORT`` (the container's HEALTHCHECK reads it too)."""
    raw = os.environ.get("CMD_PLANNER_PORT", "8000")
    return int(raw) if raw.isdigit() and int(raw) < 65536 else 8000


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cmd-planner", description="CMD trajectory planning service")
    sub = parser.add_subparsers(dest="command", required=True)
    s = sub.add_parser("serve", help="run the HTTP API (and the 3D view)")
    s.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    s.add_argument("--port", type=_nonneg_int, default=_env_port(),
                   help="HTTP port (0: any free port; default $CMD_PLANNER_PORT or 8000)")
    s.add_argument("--workers", type=_nonneg_int, default=0, help="solver processes (default: one per core)")
    s.add_argument("--viser-port", type=_nonneg_int, default=8080, help="3D view port (0: no 3D view)")
    s.add_argument("--queue", type=_nonneg_int, default=0, help="queued jobs beyond busy workers (default 4 per worker)")
    s.add_argument("--queue-per-client", type=_nonneg_int, default=0,
                   help="queued jobs one client (peer address) may have (default: no share below --queue)")
    s.add_argument("--max-connections", type=_nonneg_int, default=256, help="open connections in all")
    s.add_argument("--max-connections-per-client", type=_nonneg_int, default=16,
                   help="open connections from one peer address")
    s.add_argument("--header-timeout", type=_positive_float, default=3.0,
                   help="time for a request line and headers (and a new connection's first byte), s")
    s.add_argument("--min-body-rate", type=_positive_float, default=8192.0,
                   help="slowest accepted body upload after the header-timeout grace, bytes/s")
    s.add_argument("--write-stall", type=_positive_float, default=2.0,
                   help="drop a connection whose response makes no progress for this long, s")
    s.add_argument("--request-timeout", type=_positive_float, default=10.0,
                   help="total time for a request's headers and body, s")
    s.add_argument("--idle-timeout", type=_positive_float, default=5.0, help="keep-alive idle limit, s")
    s.add_argument("--max-body-bytes", type=_nonneg_int, default=1 << 20)
    s.add_argument("--default-timeout-ms", type=_positive_float, default=10_000.0,
                   help="solve deadline when a request gives none, ms")
    s.add_argument("--max-timeout-ms", type=_positive_float, default=60_000.0)
    s.add_argument("--drain-timeout", type=_positive_float, default=20.0,
                   help="on SIGTERM, time allowed for in-flight requests, s")
    s.add_argument("--no-warm", action="store_true", help="skip the warm-up plan in each solver process")
    s.add_argument("--allow-reference-solver", action="store_true",
                   help="accept options.solver='cvxpy' (the slow reference path; off by default)")
    s.add_argument("--autosave", default=None, metavar="PATH",
                   help="3D view autosave file (default $XDG_STATE_HOME/cmd-planner/scene_autosave.json)")
    s.add_argument("--no-autosave", action="store_true", help="3D view: neither autosave nor restore")
    s.add_argument("--robot", action="append", default=[], metavar="PARAMS.json",
                   help="serve this robot too (repeatable; $CMD_PLANNER_ROBOTS adds more, ':'-separated); "
                        "each is checked at start (docs/robots.md)")
    s.add_argument("--default-robot", metavar="NAME",
                   help="the robot a request without 'robot' is planned for (default: the built-in one)")
    r = sub.add_parser("robot", help="robot descriptions").add_subparsers(dest="robot_command", required=True)
    c = r.add_parser("check", help="lint a robot description; print what the planner derives (docs/robots.md)")
    c.add_argument("params", nargs="+", metavar="PARAMS.json", help="robot params file(s)")
    c.add_argument("--json", action="store_true", help="print the reports as JSON")
    return parser


def _start_scene(host: str, port: int, autosave: str | None = None, no_autosave: bool = False,
                 robots=None):
    """Start ``server.scene`` if it exists; a missing or failing scene never stops the API."""
    if port == 0:
        return None
    try:
        if importlib.util.find_spec("server.scene") is None:
            return None
        scene = importlib.import_module("server.scene")
        start = getattr(scene, "start_scene", None)
        if start is None:
            return None
        path = None if no_autosave else (autosave or scene.default_autosave_path())
        return start(host, port, autosave_path=path, robots=robots)  # the robots the API checked
    except Exception as exc:
        print(json.dumps({"ts": round(time.time(), 3), "event": "scene_failed", "error": repr(exc)[:300]}),
              file=sys.stderr, flush=True)
        return None


def serve(args: argparse.Namespace) -> int:
    from planner_core.robot import RobotCatalogError, robot_paths_from_env
    from server.api import FAULT_ENV, TOKEN_ENV, ApiServer, HttpLimits, ServerConfig

    viser_url = None
    if args.viser_port:
        shown = "127.0.0.1" if args.host in ("0.0.0.0", "::") else args.host
        viser_url = f"http://{shown}:{args.viser_port}/"
    config = ServerConfig(
        host=args.host,
        port=args.port,
        workers=args.workers,
        queue_size=args.queue,
        queue_per_client=args.queue_per_client,
        http=HttpLimits(
            max_connections=max(1, args.max_connections),
            max_connections_per_client=max(1, args.max_connections_per_client),
            header_timeout_s=args.header_timeout,
            min_body_rate_bytes_s=args.min_body_rate,
            write_stall_s=args.write_stall,
            request_timeout_s=args.request_timeout,
            idle_timeout_s=args.idle_timeout,
            max_body_bytes=args.max_body_bytes,
        ),
        default_timeout_ms=args.default_timeout_ms,
        max_timeout_ms=args.max_timeout_ms,
        drain_timeout_s=args.drain_timeout,
        fault_injection=os.environ.get(FAULT_ENV) == "1",
        allow_reference_solver=args.allow_reference_solver,
        api_token=os.environ.get(TOKEN_ENV) or None,
        warm=not args.no_warm,
        viser_url=viser_url,
        robots=(*robot_paths_from_env(), *args.robot),
        default_robot=args.default_robot,
    )
    stop = threading.Event()

    def on_signal(signum, frame):
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        api = ApiServer(config)
    except OSError as exc:
        print(json.dumps({"event": "bind_failed", "host": args.host, "port": args.port, "error": str(exc)}),
              file=sys.stderr, flush=True)
        return 2
    except RobotCatalogError as exc:  # never serve a robot that failed its check
        print(json.dumps({"event": "robot_check_failed", "error": str(exc),
                          "robots": [r.params_path for r in exc.reports]}), file=sys.stderr, flush=True)
        for report in exc.reports:
            print(report.format(), file=sys.stderr, flush=True)
        return 2
    api.start()
    scene = _start_scene(args.host, args.viser_port, args.autosave, args.no_autosave, api.robots)
    if scene is not None:
        api.log({"event": "scene_started", "port": args.viser_port})
    while not stop.wait(0.5):
        pass
    api.shutdown()
    if scene is not None:
        try:
            scene.stop()
        except Exception as exc:
            api.log({"event": "scene_stop_failed", "error": repr(exc)[:300]})
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "serve":
        return serve(args)
    if args.command == "robot":
        from planner_core.robot import check_main

        return check_main([*args.params, *(["--json"] if args.json else [])])
    return 2


if __name__ == "__main__":
    sys.exit(main())
