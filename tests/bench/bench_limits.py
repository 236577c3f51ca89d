"""Limits benchmark: what the default (certified) mode returns against the paper's
``accel_limit=allocation`` mode, the acceleration-certified mode of a baseline commit, and
two peers (Ruckig, TOPP-RA) on the same problems and limits.

    python tests/bench/bench_limits.py                  # paper scenarios + 100 seeded sets at 4 and 11 waypoints
    python tests/bench/bench_limits.py --n 20           # quicker
    python tests/bench/bench_limits.py --scenarios-only # the paper scenarios' durations, default vs allocation
    python tests/bench/bench_limits.py --baseline REF   # the commit whose accel_limit=guaranteed is "before"
                                                        # (default 1a77938, the last one with accel / 2.2 + growth)

Columns per problem set (medians, p95 in brackets where it matters):
- duration / allocation mode, duration / the baseline's guaranteed mode;
- peak |S̈| / limit (exact, root finding), peak |lean| (rad), peak |torque| / motor limit,
  peak |wheel speed| / joint velocity limit, on the full flat map at 1 ms;
- compute ms (wall, in process);
- Ruckig (time-optimal per segment, through the waypoints at our plan's own velocities and
  accelerations, the same per-axis velocity and acceleration limits, jerk 10× accel) and
  TOPP-RA (a cubic spline through the waypoints, the same per-axis limits, at its default
  grid points only): their durations / ours.

The peers are optional (``pip install -e .[bench]``); a missing one is reported as such.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import planner_core as pc  # noqa: E402
from tests._scenarios import request as scenario_request  # noqa: E402
from tests._scenarios import scenario  # noqa: E402
from tests.bench.bench_planner import random_request  # noqa: E402

SCENARIOS = ("fig4_three_waypoints", "narrow_gap", "two_turns", "square_twice")
FINE_STEP_S = 1e-3


def with_mode(req: dict, mode: str) -> dict:
    return {**req, "options": {**req.get("options", {}), "accel_limit": mode}}


def robot_peaks(res, model) -> dict:
    """Peaks of the full flat map on a 1 ms grid (10× finer than the planner's check)."""
    t = np.linspace(0.0, res.duration, max(int(np.ceil(res.duration / FINE_STEP_S)), 2) + 1)
    ms = model.evaluate(res.trajectory.derivatives(t, 5), t_s=t)
    wheel_lim = model.wheel_speed_limit_rad_s
    return {
        "lean": float(np.max(np.abs(ms.lean_rad))),
        "torque": float(np.max(np.abs(ms.torque_Nm) / model.torque_limit_Nm)),
        "wheel": float(np.max(np.abs(ms.wheel_rate_rad_s) / wheel_lim)) if np.all(np.isfinite(wheel_lim)) else float("nan"),
        "base_speed": float(np.max(np.hypot(ms.vx_m_s, ms.vy_m_s))),
    }


def ours(req: dict, mode: str, model) -> dict:
    r = with_mode(req, mode)
    pc.plan(r)  # warm: the allocation's NLP is compiled once per segment count
    t0 = time.perf_counter()
    res = pc.plan(r)
    ms = (time.perf_counter() - t0) * 1e3
    lim = pc.PlanRequest.from_dict(r).limits.accel_vector()
    acc = float(np.max(np.array(res.diagnostics.peak_accel) / lim))
    return {"res": res, "duration": res.duration, "ms": ms, "accel": acc, **robot_peaks(res, model)}


def ruckig_duration(req: dict, res) -> float | None:
    """Ruckig segment by segment through the waypoints, at our plan's velocities (and
    accelerations) there; free yaws at our plan's."""
    try:
        from ruckig import InputParameter, Result, Ruckig, Trajectory
    except ImportError:
        return None
    lim = req["limits"]
    vmax = [lim["speed"], lim["speed"], lim["yaw_rate"]]
    amax = [lim["accel"], lim["accel"], lim["yaw_accel"]]
    wt = res.waypoint_times
    pos = res.at_time(wt, 0)
    vel = res.at_time(wt, 1)
    acc = res.at_time(wt, 2)
    otg = Ruckig(3)
    total = 0.0
    for j in range(len(wt) - 1):
        inp = InputParameter(3)
        inp.current_position, inp.current_velocity = pos[j].tolist(), vel[j].tolist()
        inp.current_acceleration = np.clip(acc[j], -np.array(amax), amax).tolist()
        inp.target_position, inp.target_velocity = pos[j + 1].tolist(), vel[j + 1].tolist()
        inp.target_acceleration = np.clip(acc[j + 1], -np.array(amax), amax).tolist()
        inp.max_velocity, inp.max_acceleration = vmax, amax
        inp.max_jerk = [10.0 * a for a in amax]
        traj = Trajectory(3)
        if otg.calculate(inp, traj) not in (Result.Working, Result.Finished):
            return float("nan")
        total += traj.duration
    return total


def toppra_duration(req: dict, res) -> float | None:
    """TOPP-RA on a cubic spline through the waypoints (free yaws at our plan's), path
    parameter by cumulative chord length, per-axis velocity and acceleration limits."""
    try:
        import toppra as ta
        import toppra.algorithm as algo
        import toppra.constraint as constraint
    except ImportError:
        return None
    ta.setup_logging("CRITICAL")
    lim = req["limits"]
    pts = res.at_time(res.waypoint_times, 0)
    chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1) + 1e-6)])
    path = ta.SplineInterpolator(chord / chord[-1], pts, bc_type="clamped")
    v = np.array([lim["speed"], lim["speed"], lim["yaw_rate"]])
    a = np.array([lim["accel"], lim["accel"], lim["yaw_accel"]])
    inst = algo.TOPPRA(
        [constraint.JointVelocityConstraint(np.stack([-v, v], 1)),
         constraint.JointAccelerationConstraint(np.stack([-a, a], 1))],
        path, parametrizer="ParametrizeConstAccel")
    jt = inst.compute_trajectory()
    return float("nan") if jt is None else float(jt.duration)


_BASELINE_CHILD = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
import planner_core as pc
out = []
for r in json.load(sys.stdin):
    r = {**r, "options": {**r.get("options", {}), "accel_limit": "guaranteed"}}
    pc.plan(r)
    t0 = time.perf_counter()
    res = pc.plan(r)
    out.append({"duration": res.duration, "ms": (time.perf_counter() - t0) * 1e3})
print(json.dumps(out))
"""


def baseline(requests: list[dict], ref: str) -> list[dict] | None:
    """Durations of ``accel_limit=guaranteed`` at commit ``ref`` (a temporary worktree)."""
    with tempfile.TemporaryDirectory(prefix="bench_limits_") as tmp:
        wt = pathlib.Path(tmp) / "base"
        if subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(wt), ref],
                          capture_output=True).returncode:
            return None
        try:
            p = subprocess.run([sys.executable, "-c", _BASELINE_CHILD, str(wt)], input=json.dumps(requests),
                               capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(wt)})
            return json.loads(p.stdout) if p.returncode == 0 else None
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt)], capture_output=True)


def med(v) -> float:
    v = [x for x in v if x is not None and np.isfinite(x)]
    return float(np.median(v)) if v else float("nan")


def p95(v) -> float:
    v = [x for x in v if x is not None and np.isfinite(x)]
    return float(np.percentile(v, 95)) if v else float("nan")


def scenario_table(model) -> None:
    """Each paper scenario's duration in the default (certified) mode and in allocation mode,
    with the paper's figure (tests/scenarios/*.json) and the robot's peaks in each."""
    print("| scenario | paper s | allocation s | default s | default ÷ allocation | peak accel/limit alloc → default | "
          "peak lean rad alloc → default | peak torque/limit alloc → default | default ms |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name in SCENARIOS:
        doc = scenario(name)
        a, d = ours(doc["request"], "allocation", model), ours(doc["request"], "guaranteed", model)
        paper = doc.get("paper", {}).get("duration_s")
        print(f"| {name} | {'' if paper is None else f'{paper:g}'} | {a['duration']:.3f} | {d['duration']:.3f} | "
              f"{d['duration'] / a['duration']:.3f} | {a['accel']:.3f} → {d['accel']:.6f} | {a['lean']:.3f} → {d['lean']:.3f} | "
              f"{a['torque']:.3f} → {d['torque']:.3f} | {d['ms']:.1f} |")
    print()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=100, help="seeded sets per waypoint count")
    ap.add_argument("--seed", type=int, default=13)
    ap.add_argument("--baseline", default="1a77938", help="git ref of the 'before' guaranteed mode ('' to skip)")
    ap.add_argument("--scenarios-only", action="store_true", help="only the per-scenario duration table")
    args = ap.parse_args()
    model = pc.default_model()
    scenario_table(model)
    if args.scenarios_only:
        return
    groups: dict[str, list[dict]] = {"paper scenarios": [scenario_request(s) for s in SCENARIOS]}
    rng = np.random.default_rng(args.seed)
    for n in (4, 11):
        groups[f"{n} waypoints"] = [random_request(rng, n) for _ in range(args.n)]
    every = [r for g in groups.values() for r in g]
    base = baseline(every, args.baseline) if args.baseline else None
    rows, k = [], 0
    for name, reqs in groups.items():
        stats: dict[str, list] = {key: [] for key in (
            "vs_alloc", "vs_base", "accel", "lean", "torque", "wheel", "ms", "base_ms", "alloc_vs_base",
            "ruckig", "toppra", "fail")}
        for r in reqs:
            b = base[k] if base else None
            k += 1
            try:
                d = ours(r, "guaranteed", model)
            except pc.PlanError as exc:
                stats["fail"].append(f"{type(exc).__name__}: {exc}")
                continue
            a = ours(r, "allocation", model)
            stats["vs_alloc"].append(d["duration"] / a["duration"])
            if b:
                stats["vs_base"].append(d["duration"] / b["duration"])
                stats["base_ms"].append(b["ms"])
            for key in ("accel", "lean", "torque", "wheel", "ms"):
                stats[key].append(d[key])
            rk, tp = ruckig_duration(r, d["res"]), toppra_duration(r, d["res"])
            stats["ruckig"].append(None if rk is None else rk / d["duration"])
            stats["toppra"].append(None if tp is None else tp / d["duration"])
        rows.append((name, len(reqs), stats))
    print(f"default mode = accel_limit 'guaranteed' (certified); baseline = {args.baseline or 'skipped'}; "
          f"robot peaks on the full flat map at {FINE_STEP_S * 1e3:g} ms; medians [p95]")
    print("| set | n | ÷ allocation | ÷ baseline guaranteed | peak accel/limit | peak lean rad | "
          "peak torque/limit | peak wheel/limit | ms [p95] | baseline ms | Ruckig ÷ ours | TOPP-RA ÷ ours | failures |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, n, s in rows:
        print(f"| {name} | {n} | {med(s['vs_alloc']):.3f} | {med(s['vs_base']):.3f} | {max(s['accel'], default=float('nan')):.6f} (max) | "
              f"{med(s['lean']):.3f} [{max(s['lean'], default=float('nan')):.3f} max] | {med(s['torque']):.3f} [{max(s['torque'], default=float('nan')):.3f} max] | "
              f"{med(s['wheel']):.3f} | {med(s['ms']):.1f} [{p95(s['ms']):.1f}] | {med(s['base_ms']):.1f} | "
              f"{med(s['ruckig']):.3f} | {med(s['toppra']):.3f} | {len(s['fail'])} |")
        for f in s["fail"][:3]:
            print(f"  failure: {f}")


if __name__ == "__main__":
    main()
