"""Command-line entry points: ``cmd-plan REQUEST.json`` and ``cmd-simulate REQUEST.json``.

Both print the JSON contract's response (docs/conventions.md §9) on stdout. A request file may be a
bare request or a scenario file with a ``request`` member; ``-`` reads standard input.
Errors are printed as an RFC 9457 problem document on stderr, exit status 2 (bad request),
3 (infeasible) or 4 (solver failure / deadline).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

from ._errors import PlanError, PlanStatus
from .contract import AccelLimit, SpeedLimit, VelocityConstraint
from .pipeline import respond
from .robot import RobotModel, check_and_load, default_model

_EXIT = {
    PlanStatus.INVALID_REQUEST: 2,
    PlanStatus.INFEASIBLE: 3,
    PlanStatus.SOLVER_FAILED: 4,
    PlanStatus.DEADLINE: 4,
}


def _load(path: str):
    try:
        text = sys.stdin.read() if path == "-" else pathlib.Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise SystemExit(f"cmd-plan: cannot read {path}: {exc.strerror}") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise SystemExit(f"cmd-plan: {path} is not valid JSON: {exc}") from None


def _fail(exc: PlanError) -> int:
    body = exc.to_json()
    print(json.dumps(body, indent=2), file=sys.stderr)
    return _EXIT.get(exc.status, 4)


def _with_overrides(data, args):
    """The request with the command line's option overrides applied."""
    over = {
        "velocity_constraint": args.mode,
        "speed_limit": args.speed_limit,
        "accel_limit": args.accel_limit,
        "sample_rate": args.sample_rate,
    }
    over = {k: v for k, v in over.items() if v is not None}
    previous = getattr(args, "previous", None)
    if (not over and previous is None) or not isinstance(data, dict):
        return data
    req = data.get("request", data) if "waypoints" not in data else data
    req = dict(req)
    if over:
        req["options"] = {**(req.get("options") or {}), **over}
    if previous is not None:  # a previous response (or its warm_start member)
        req["previous"] = _load(previous)
    return req


def _values(enum_cls) -> list[str]:
    return [m.value for m in enum_cls]


def _robot(params: str | None) -> RobotModel | None:
    """The robot of ``--robot PARAMS.json`` after its check (the built-in one without it);
    None after printing the check's report if it fails."""
    if not params:
        return default_model()
    report, model = check_and_load(params)
    if not report.ok or model is None:
        print(report.format(), file=sys.stderr)
        return None
    return model


def plan_main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cmd-plan", description="Plan a CMD trajectory; print the response JSON.")
    ap.add_argument("request", nargs="?", help="request or scenario JSON file ('-' for stdin)")
    ap.add_argument("--robot", nargs="?", const="", metavar="PARAMS.json",
                    help="plan for this robot (checked first; docs/robots.md); without a request, print "
                         "its parameters (λ, singularity, limits); alone, the built-in robot's")
    ap.add_argument("--no-samples", action="store_true", help="omit samples (flat pieces and diagnostics only)")
    ap.add_argument("--indent", type=int, default=None, help="pretty-print with this indent")
    ap.add_argument("--mode", choices=_values(VelocityConstraint), help="override options.velocity_constraint")
    ap.add_argument("--speed-limit", choices=_values(SpeedLimit), help="override options.speed_limit")
    ap.add_argument("--accel-limit", choices=_values(AccelLimit), help="override options.accel_limit")
    ap.add_argument("--sample-rate", type=float, help="override options.sample_rate (Hz)")
    ap.add_argument("--previous", metavar="RESPONSE.json",
                    help="warm-start from a previous response (or its warm_start member)")
    args = ap.parse_args(argv)
    model = _robot(args.robot)
    if model is None:
        return 2
    if args.robot is not None and not args.request:
        print(json.dumps(model.describe(), indent=args.indent))
        return 0
    if not args.request:
        ap.error("a request file is required (or --robot)")
    data = _with_overrides(_load(args.request), args)
    try:
        out = respond(data, include_samples=not args.no_samples, model=model)
    except PlanError as exc:
        return _fail(exc)
    print(json.dumps(out, indent=args.indent))
    return 0


def simulate_main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cmd-simulate", description="Plan, then simulate closed-loop tracking (TVLQR).")
    ap.add_argument("request", help="request or scenario JSON file ('-' for stdin)")
    ap.add_argument("--indent", type=int, default=None)
    ap.add_argument("--robot", metavar="PARAMS.json", help="plan and simulate for this robot (checked first)")
    args = ap.parse_args(argv)
    model = _robot(args.robot)
    if model is None:
        return 2
    try:
        out = respond(_load(args.request), simulate_plan=True, model=model)
    except PlanError as exc:
        return _fail(exc)
    print(json.dumps(out, indent=args.indent))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(plan_main())
