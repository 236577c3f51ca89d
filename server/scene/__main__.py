"""``python -m server.scene``: run the 3D scene alone (``cmd-planner serve`` runs it with
the HTTP API)."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

from planner_core.robot import load_catalog

from . import default_autosave_path, start_scene


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m server.scene", description=__doc__)
    p.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8080, help="port (default 8080; 0 picks a free one)")
    p.add_argument(
        "--autosave",
        type=Path,
        default=default_autosave_path(),
        help="autosave file of the waypoint set (default %(default)s)",
    )
    p.add_argument("--no-autosave", action="store_true", help="do not autosave or restore")
    p.add_argument(
        "--robot",
        action="append",
        default=[],
        metavar="PARAMS.json",
        help="offer this robot too (repeatable; the built-in one is always offered)",
    )
    p.add_argument("--default-robot", metavar="NAME", help="the robot shown first")
    args = p.parse_args(argv)
    handle = start_scene(
        args.host,
        args.port,
        autosave_path=None if args.no_autosave else args.autosave,
        robots=load_catalog(args.robot, default=args.default_robot),
    )
    print(f"scene: {handle.url}", flush=True)
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    done.wait()
    handle.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
