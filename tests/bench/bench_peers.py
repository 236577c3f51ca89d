"""Peers benchmark: our default (certified) mode against TOPP-RA and Drake's
KinematicTrajectoryOptimization on the same problems, interleaved in one process.

    nice python tests/bench/bench_peers.py                 # narrow gap, 10 seeded sets of 6 and of 11 waypoints
    nice python tests/bench/bench_peers.py --sets 4 --repeats 5

The peers are a benchmark extra only (``pip install -e .[bench]``: ``toppra``, ``drake``); a
missing one is reported as such. Per problem, each planner is run once to warm up (our
CasADi NLP, Drake's program), then ``--repeats`` times in turn (ours, TOPP-RA, Drake, in a
rotating order), wall time in process. Prints per set the median and p95 ms of each, the
ratio of the medians to ours (measured, not quoted), and each plan's duration / ours.

What each one solves (the same waypoints, the same per-axis speed and acceleration limits,
rest to rest; free yaws at our plan's values, so all three pass the same points):
- ours: ``accel_limit=guaranteed`` — minimum crackle at searched durations, C⁴, speed and
  acceleration certified in continuous time, robot limits held on the full flat map;
- TOPP-RA: time-optimal along a clamped cubic spline through the waypoints (path parameter
  by chord length), limits at its grid points only, C¹ in time (piecewise-constant
  acceleration);
- Drake KTO: a B-spline of order 6 (C⁴) with ``n_wp + 6`` control points, waypoints pinned
  at chord-length path parameters, minimum duration, velocity and acceleration bounds on
  the control points' hull (sufficient, conservative), solved by Drake's default NLP solver
  from a straight-line guess.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import pathlib
import statistics
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import planner_core as pc  # noqa: E402
from tests._scenarios import request as scenario_request  # noqa: E402
from tests.bench.bench_planner import random_request  # noqa: E402


def _limits(req: dict) -> tuple[np.ndarray, np.ndarray]:
    lim = req["limits"]
    return (np.array([lim["speed"], lim["speed"], lim["yaw_rate"]]),
            np.array([lim["accel"], lim["accel"], lim["yaw_accel"]]))


def _chord(pts: np.ndarray) -> np.ndarray:
    """Path parameters in [0, 1] by cumulative chord length (a small floor keeps them increasing)."""
    c = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1) + 1e-6)])
    return c / c[-1]


def ours(req: dict) -> float:
    return pc.plan(req).duration


def make_toppra(req: dict, pts: np.ndarray):
    """A closure running TOPP-RA on the problem (None if toppra is not installed)."""
    try:
        import toppra as ta
        import toppra.algorithm as algo
        import toppra.constraint as constraint
    except ImportError:
        return None
    ta.setup_logging("CRITICAL")
    v, a = _limits(req)
    s = _chord(pts)

    def run() -> float:
        path = ta.SplineInterpolator(s, pts, bc_type="clamped")
        inst = algo.TOPPRA([constraint.JointVelocityConstraint(np.stack([-v, v], 1)),
                            constraint.JointAccelerationConstraint(np.stack([-a, a], 1))],
                           path, parametrizer="ParametrizeConstAccel")
        jt = inst.compute_trajectory()
        return float("nan") if jt is None else float(jt.duration)

    return run


def make_drake(req: dict, pts: np.ndarray):
    """A closure building and solving Drake's KinematicTrajectoryOptimization (None without drake)."""
    try:
        from pydrake.math import BsplineBasis
        from pydrake.planning import KinematicTrajectoryOptimization
        from pydrake.solvers import Solve
        from pydrake.trajectories import BsplineTrajectory
    except ImportError:
        return None
    v, a = _limits(req)
    s = _chord(pts)
    n_wp = len(pts)
    n_ctrl = n_wp + 6
    order = 6
    T_guess = float(np.sum(np.max(np.abs(np.diff(pts, axis=0)) / v, axis=1))) * 2.0 + 1.0
    # straight-line initial guess: control points along the polyline at the Greville abscissae
    basis = BsplineBasis(order, n_ctrl)
    knots = np.asarray(basis.knots())
    greville = np.array([np.mean(knots[i + 1:i + order]) for i in range(n_ctrl)])
    guess_ctrl = np.stack([np.interp(greville, s, pts[:, k]) for k in range(3)])
    guess = BsplineTrajectory(basis, [guess_ctrl[:, [i]] for i in range(n_ctrl)])

    def run() -> float:
        trajopt = KinematicTrajectoryOptimization(3, n_ctrl, order, T_guess)
        prog = trajopt.get_mutable_prog()
        trajopt.AddDurationCost(1.0)
        trajopt.AddVelocityBounds(-v, v)
        trajopt.AddAccelerationBounds(-a, a)
        trajopt.AddDurationConstraint(0.1, 100.0)
        for k in range(n_wp):
            trajopt.AddPathPositionConstraint(pts[k], pts[k], float(s[k]))
        zero = np.zeros(3)
        trajopt.AddPathVelocityConstraint(zero, zero, 0.0)
        trajopt.AddPathVelocityConstraint(zero, zero, 1.0)
        trajopt.SetInitialGuess(guess)
        result = Solve(prog)
        SOLVER_USED.add(result.get_solver_id().name())
        if not result.is_success():
            return float("nan")
        return float(result.GetSolution(trajopt.duration()))

    return run


SOLVER_USED: set[str] = set()
"""The NLP solvers Drake's default ``Solve`` picked (printed with the table)."""


def problems(n_sets: int) -> dict[str, list[dict]]:
    rng = np.random.default_rng(2019)
    out = {"narrow gap": [scenario_request("narrow_gap")]}
    for n in (6, 11):
        out[f"{n} waypoints"] = [random_request(rng, n) for _ in range(n_sets)]
    return out


def q95(v) -> float:
    return float(np.percentile(v, 95)) if v else float("nan")


def _cell(med: dict, ms: dict, k: str) -> str:
    return f"{med[k]:.1f} [{q95(ms[k]):.1f}]" if ms[k] else "not installed"


def _dcell(dur: dict, k: str) -> str:
    return f"{statistics.median(dur[k]):.3f}" if dur[k] else "–"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", type=int, default=10, help="seeded sets per waypoint count")
    ap.add_argument("--repeats", type=int, default=7, help="timed runs per planner and problem")
    args = ap.parse_args(argv)
    names = ("ours", "TOPP-RA", "Drake KTO")
    print(f"peers: ours (accel_limit=guaranteed), TOPP-RA, Drake KTO; {args.repeats} interleaved runs per problem, "
          "warm, wall ms in process; medians [p95] over every run of the set")
    print("| problem | n | ours ms | TOPP-RA ms | Drake KTO ms | TOPP-RA ÷ ours (ms) | Drake ÷ ours (ms) | "
          "TOPP-RA duration ÷ ours | Drake duration ÷ ours | Drake failures |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    missing = set()
    for label, reqs in problems(args.sets).items():
        ms = {k: [] for k in names}
        dur = {k: [] for k in names[1:]}
        fails = 0
        for req in reqs:
            res = pc.plan(req)  # warm-up; its waypoint values (free yaws included) feed the peers
            pts = res.at_time(res.waypoint_times, 0)
            runs = {"ours": lambda req=req: ours(req), "TOPP-RA": make_toppra(req, pts), "Drake KTO": make_drake(req, pts)}
            for k in names:
                if runs[k] is None:
                    missing.add(k)
                    continue
                d = runs[k]()  # warm-up
                if k != "ours":
                    if np.isfinite(d):
                        dur[k].append(d / res.duration)
                    elif k == "Drake KTO":
                        fails += 1
            order = [k for k in names if runs[k] is not None]
            for r in range(args.repeats):
                for k in order[r % len(order):] + order[: r % len(order)]:
                    t0 = time.perf_counter()
                    runs[k]()
                    ms[k].append((time.perf_counter() - t0) * 1e3)
        med = {k: statistics.median(v) if v else float("nan") for k, v in ms.items()}

        print(f"| {label} | {len(reqs)} | {_cell(med, ms, 'ours')} | {_cell(med, ms, 'TOPP-RA')} | {_cell(med, ms, 'Drake KTO')} | "
              f"{med['TOPP-RA'] / med['ours']:.2f} | {med['Drake KTO'] / med['ours']:.2f} | "
              f"{_dcell(dur, 'TOPP-RA')} | {_dcell(dur, 'Drake KTO')} | {fails} |")
    if SOLVER_USED:
        print(f"Drake KTO solved by: {', '.join(sorted(SOLVER_USED))}")
    for k in sorted(missing):
        print(f"{k}: not installed (pip install -e .[bench])")
    return 0


if __name__ == "__main__":
    sys.exit(main())
