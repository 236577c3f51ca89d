"""Robustness sweep over the whole request schema: seeded requests, outcomes counted.

    nice python tests/bench/stress_wide.py --seed 14 --n 10000 [--jobs 2] [--profile wide]
    nice python tests/bench/stress_wide.py --seed 14 --only 123   # replay one request

Request i is drawn from ``numpy.random.default_rng([seed, i])`` (``tests/_requests.py``),
so any request can be replayed alone and the sweep split across processes. Each request
goes the way the service takes it: JSON Schema (400 naming the field), ``planner_core.plan``
in-process with the service's default 10 s deadline, the service's sample cap (400 on
/options/sample_rate), then the response body (``to_json``: flat map, torques). Outcomes:

- ``plan``: a certified plan meeting its waypoints (``mode none``: uncertified by design);
- ``400 <pointer>`` / ``422 <pointer>``: a typed rejection naming the field;
- ``504 deadline``;
- ``FAIL ...``: a solver failure (500 ``solver_failed``, by solver status), an uncertified
  plan, a missed waypoint, or any other exception. The target is none.

Failing requests are written to ``--failures`` (JSON lines) for replay.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the service runs: small BLAS, one thread

import argparse
import collections
import functools
import json
import multiprocessing
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))

import numpy as np

import planner_core as pc
from tests._requests import GENERATORS, ROOT, SHIPPED_ROBOTS

SERVICE_TIMEOUT_MS = 10_000.0
"""The service's default deadline when a request gives none."""

SERVICE_MAX_SAMPLES = 20_000
"""The service's cap on duration × sample_rate + 1."""

WAYPOINT_TOL_M = 1e-6
"""Relative (to the plan's extent) waypoint error above which a plan is wrong."""


def _waypoint_tolerance(res, want) -> float:
    """WAYPOINT_TOL_M relative to the extent, plus what evaluating the physical coefficients
    can lose (1e-12 of Σ|c_k| T^k: huge boundary derivatives in mode none give huge terms)."""
    extent = 1.0 + float(np.nanmax(np.abs(want)))
    terms = 0.0
    for ax in res.trajectory.axes:
        T = np.diff(ax.breaks)[:, None] ** np.arange(ax.coeffs.shape[1])[None, :]
        terms = max(terms, float(np.max(np.sum(np.abs(ax.coeffs) * T, axis=1))))
    return WAYPOINT_TOL_M * extent + 1e-12 * terms


@functools.cache
def shipped_robots() -> pc.robot.RobotCatalog:
    """The robots in robot_description/, as ``cmd-planner serve --robot`` would load them."""
    extra = [ROOT / "robot_description" / name / f"{name}.params.json" for name in SHIPPED_ROBOTS[1:]]
    return pc.robot.load_catalog(extra)


def classify(req: dict, *, evaluate: bool = True) -> tuple[str, float]:
    """(outcome label, seconds) of one request, as the service would answer it."""
    errs = pc.schema_errors("PlanRequest", req)  # the contract's own JSON Schema validation
    if errs:
        return f"400 schema {errs[0].pointer}", 0.0
    req = json.loads(json.dumps(req))
    req.setdefault("options", {})
    if req["options"].get("timeout_ms") is None:
        req["options"]["timeout_ms"] = SERVICE_TIMEOUT_MS
    t0 = time.perf_counter()
    try:
        res = pc.plan(req, model=shipped_robots().get(req.get("robot")))
        dt = time.perf_counter() - t0
        mode = req["options"].get("velocity_constraint", "box")
        if not res.diagnostics.certified and mode != "none":
            return "FAIL uncertified plan", dt
        want = pc.PlanRequest.from_dict(req).positions()
        given = ~np.isnan(want)
        if isinstance(req.get("start"), dict) and "state" in req["start"]:
            given[0] = False  # the first waypoint is the measured state's flat position
        got = res.at_time(res.waypoint_times)
        err = float(np.abs(got[given] - want[given]).max(initial=0.0))
        if not err <= _waypoint_tolerance(res, want):
            return f"FAIL waypoint error {err:.1e}", dt
        rate = float(req["options"].get("sample_rate", 100))
        if res.duration * rate + 1 > SERVICE_MAX_SAMPLES:
            return "400 /options/sample_rate (sample cap)", dt
        if evaluate:
            doc = res.to_json()
            json.dumps(doc, allow_nan=False)
        warn = "+warned" if res.diagnostics.warnings else ""
        return f"plan{warn}" + (" (mode none)" if mode == "none" else ""), time.perf_counter() - t0
    except pc.RequestError as exc:
        return f"400 {exc.errors[0].pointer if exc.errors else '?'}", time.perf_counter() - t0
    except pc.InfeasibleError as exc:
        return f"422 {exc.errors[0].pointer if exc.errors else '?'}", time.perf_counter() - t0
    except pc.DeadlineError:
        return "504 deadline", time.perf_counter() - t0
    except pc.SolverError as exc:
        return f"FAIL solver {exc.solver}:{exc.solver_status} {exc.detail[:60]}", time.perf_counter() - t0
    except Exception as exc:  # any other exception would be a 500
        return f"FAIL crash {type(exc).__name__}: {str(exc)[:80]}", time.perf_counter() - t0


def draw(profile: str, seed: int, i: int, max_waypoints: int = 64) -> dict:
    rng = np.random.default_rng([seed, i])
    return GENERATORS[profile](rng, max_waypoints=max_waypoints) if profile == "wide" else GENERATORS[profile](rng)


def _run_chunk(args) -> list[tuple[int, str, float]]:
    profile, seed, idx, evaluate, max_wp = args
    out = []
    for i in idx:
        label, dt = classify(draw(profile, seed, i, max_wp), evaluate=evaluate)
        out.append((i, label, dt))
    return out


def summarise(results: list[tuple[int, str, float]]) -> tuple[collections.Counter, int]:
    counts = collections.Counter(label for _, label, _ in results)
    return counts, sum(c for k, c in counts.items() if k.startswith("FAIL"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=14)
    ap.add_argument("--n", type=int, default=500)
    ap.add_argument("--start", type=int, default=0, help="first request index")
    ap.add_argument("--only", type=int, nargs="*", help="replay these request indices")
    ap.add_argument("--profile", choices=sorted(GENERATORS), default="wide")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--max-waypoints", type=int, default=64, help="cap the waypoint count (the CI slice uses 8)")
    ap.add_argument("--no-evaluate", action="store_true", help="skip the response body (to_json)")
    ap.add_argument("--failures", type=pathlib.Path, default=None, help="write failing requests here (JSON lines)")
    ap.add_argument("--progress", type=int, default=0, help="print counts every N requests")
    ap.add_argument("--log", type=pathlib.Path, default=None, help="append each outcome here as it comes (JSON lines)")
    ap.add_argument("--count", type=pathlib.Path, nargs="*", help="only count the outcomes in these --log files")
    args = ap.parse_args(argv)
    if args.count:
        rows = {}
        for path in args.count:
            for line in path.read_text().splitlines():
                row = json.loads(line)
                rows[row["index"]] = (row["index"], row["outcome"], row["s"])
        counts, fails = summarise(list(rows.values()))
        for key, count in sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])):
            print(f"{count:6d}  {key}")
        print(f"{len(rows)} requests; {fails} failures")
        return 1 if fails else 0
    idx = list(args.only) if args.only else list(range(args.start, args.start + args.n))
    t0 = time.time()
    chunks = [idx[k : k + 5] for k in range(0, len(idx), 5)]
    work = [(args.profile, args.seed, c, not args.no_evaluate, args.max_waypoints) for c in chunks]
    results: list[tuple[int, str, float]] = []
    log = args.log.open("a") if args.log is not None else None

    def record(part):
        results.extend(part)
        if log is not None:
            for i, label, dt in part:
                log.write(json.dumps({"index": i, "outcome": label, "s": round(dt, 3)}) + "\n")
            log.flush()

    if args.jobs > 1:
        with multiprocessing.get_context("spawn").Pool(args.jobs) as pool:
            for part in pool.imap_unordered(_run_chunk, work):
                record(part)
                if args.progress and len(results) % args.progress < 5:
                    print(f"... {len(results)} done, {summarise(results)[1]} failures, {time.time() - t0:.0f} s", flush=True)
    else:
        for w in work:
            record(_run_chunk(w))
            if args.progress and len(results) % args.progress < 5:
                print(f"... {len(results)} done, {summarise(results)[1]} failures, {time.time() - t0:.0f} s", flush=True)
    results.sort()
    counts, fails = summarise(results)
    for key, count in sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])):
        print(f"{count:6d}  {key}")
    slow = sorted(results, key=lambda r: -r[2])[:3]
    print("slowest: " + ", ".join(f"#{i} {dt:.1f} s ({lab})" for i, lab, dt in slow))
    if args.failures is not None and fails:
        with args.failures.open("w") as fh:
            for i, label, _ in results:
                if label.startswith("FAIL"):
                    fh.write(json.dumps({"seed": args.seed, "index": i, "outcome": label,
                                         "request": draw(args.profile, args.seed, i, args.max_waypoints)}) + "\n")
    print(f"{len(results)} requests ({args.profile}, seed {args.seed}) in {time.time() - t0:.0f} s; "
          f"{fails} failures; failing indices: {[i for i, lab, _ in results if lab.startswith('FAIL')][:40]}")
    return 1 if fails else 0


if __name__ == "__main__":
    sys.exit(main())
