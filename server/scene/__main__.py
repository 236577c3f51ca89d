"""``python -m server.scene``: run the 3D scene alone (``cmd-planner serve`` runs it with
the HTTP API)."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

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
        "--urdf",
        type=Path,
        default=None,
        help="robot URDF (default robot_description/cmd_robot.urdf)",
    )
    args = p.parse_args(argv)
    handle = start_scene(
        args.host,
        args.port,
        autosave_path=None if args.no_autosave else args.autosave,
        urdf_path=args.urdf,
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
