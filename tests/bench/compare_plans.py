"""Same plans before and after a change: run a git commit's planner and the current tree's on
the paper's scenarios and seeded random requests, compare durations and every flat piece.

    .venv/bin/python tests/bench/compare_plans.py                 # against 1a77938
    .venv/bin/python tests/bench/compare_plans.py --commit HEAD~3 --sets 20
    .venv/bin/python tests/bench/compare_plans.py --tree /path/to/other/checkout

The commit is checked out with ``git worktree add --detach`` into a temporary folder and run
by the same interpreter with ``PYTHONPATH`` pointing at it; this script (and so the request
generator) is the current tree's for both sides. It prints the largest relative difference
of the durations and of the coefficients (per piece, relative to that piece's largest
coefficient) and exits 1 when it is above ``--tol`` (default 1e-9) or an outcome differs.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import random
import shutil
import subprocess
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parents[2]
SCENARIO_DIR = ROOT / "tests" / "scenarios"

MODES = ("monotone", "box", "sdsos", "dsos", "none")


def random_request(seed: int) -> dict:
    """A seeded request: 2–12 waypoints, some free yaws, every mode and option in turn."""
    rng = random.Random(seed)
    n = rng.randint(2, 12)
    wps = [{"x": 0.0, "y": 0.0, "yaw": 0.0}]
    x = y = yaw = 0.0
    for _ in range(n - 1):
        x += rng.uniform(-2.5, 2.5)
        y += rng.uniform(-2.5, 2.5)
        yaw += rng.uniform(-2.0, 2.0)
        wp = {"x": round(x, 4), "y": round(y, 4)}
        if rng.random() > 0.2:
            wp["yaw"] = round(yaw, 4)
        wps.append(wp)
    options: dict = {"velocity_constraint": MODES[seed % len(MODES)], "sample_rate": 20}
    if seed % 7 == 3 and options["velocity_constraint"] != "none":
        options["speed_limit"] = "isotropic"
    if seed % 4 == 1 and options["velocity_constraint"] != "none":
        options["accel_limit"] = "guaranteed"
    limits = {
        "speed": round(rng.uniform(0.5, 1.5), 3),
        "yaw_rate": round(rng.uniform(2.0, 5.0), 3),
        "accel": round(rng.uniform(0.6, 2.0), 3),
        "yaw_accel": round(rng.uniform(2.0, 8.0), 3),
    }
    req = {"waypoints": wps, "limits": limits, "options": options}
    if seed % 5 == 2:
        req["start"] = {"velocity": [round(rng.uniform(-0.3, 0.3), 3), round(rng.uniform(-0.3, 0.3), 3), 0.0]}
    return req


def cases(n_sets: int) -> list[tuple[str, dict]]:
    out = []
    for path in sorted(SCENARIO_DIR.glob("*.json")):
        data = json.loads(path.read_text())
        out.append((path.stem, data.get("request", data)))
    out += [(f"seed{s}", random_request(s)) for s in range(n_sets)]
    return out


def dump(n_sets: int, out_path: str) -> None:
    """Plan every case with the importable planner_core; write the outcomes as JSON."""
    import planner_core as pc

    result = {"planner_core": str(pathlib.Path(pc.__file__).resolve().parent), "cases": {}}
    for name, req in cases(n_sets):
        try:
            res = pc.plan(req)
        except pc.PlanError as exc:
            result["cases"][name] = {"error": type(exc).__name__, "detail": exc.detail}
            continue
        traj = res.trajectory
        result["cases"][name] = {
            "duration": float(res.duration),
            "waypoint_times": [float(t) for t in traj.waypoint_times],
            "axes": [{"breaks": ax.breaks.tolist(), "coeffs": ax.coeffs.tolist(), "degrees": list(ax.degrees)}
                     for ax in traj.axes],
        }
    pathlib.Path(out_path).write_text(json.dumps(result))


def _rel(a: float, b: float, scale: float) -> float:
    return abs(a - b) / max(scale, 1e-300)


def compare(old: dict, new: dict) -> tuple[float, float, list[str]]:
    """(max relative duration difference, max relative coefficient difference, mismatches)."""
    worst_t = worst_c = 0.0
    bad = []
    for name, a in old["cases"].items():
        b = new["cases"].get(name)
        if b is None:
            bad.append(f"{name}: missing in the new run")
            continue
        if "error" in a or "error" in b:
            if a.get("error") != b.get("error"):
                bad.append(f"{name}: outcome {a.get('error', 'plan')} -> {b.get('error', 'plan')}")
            continue
        for ta, tb in zip(a["waypoint_times"] + [a["duration"]], b["waypoint_times"] + [b["duration"]], strict=True):
            worst_t = max(worst_t, _rel(ta, tb, max(abs(ta), abs(tb), 1e-12)))
        for k, (xa, xb) in enumerate(zip(a["axes"], b["axes"], strict=True)):
            if xa["degrees"] != xb["degrees"]:
                bad.append(f"{name}: axis {k} pieces {xa['degrees']} -> {xb['degrees']}")
                continue
            for ba, bb in zip(xa["breaks"], xb["breaks"], strict=True):
                worst_t = max(worst_t, _rel(ba, bb, max(abs(ba), abs(bb), 1e-12)))
            for ca, cb in zip(xa["coeffs"], xb["coeffs"], strict=True):
                scale = max(max(abs(v) for v in ca), max(abs(v) for v in cb), 1e-12)
                worst_c = max(worst_c, max(_rel(u, v, scale) for u, v in zip(ca, cb, strict=True)))
    return worst_t, worst_c, bad


def run_tree(tree: pathlib.Path, n_sets: int, out: pathlib.Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    subprocess.run([sys.executable, str(pathlib.Path(__file__).resolve()), "--dump", str(out), "--sets", str(n_sets)],
                   check=True, env=env, cwd=tempfile.gettempdir())
    data = json.loads(out.read_text())
    if pathlib.Path(data["planner_core"]) != (tree / "planner_core").resolve():
        raise SystemExit(f"ran {data['planner_core']}, not {tree / 'planner_core'}: PYTHONPATH did not win")
    return data


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--commit", default="1a77938", help="the commit to compare against (default 1a77938)")
    ap.add_argument("--sets", type=int, default=100, help="seeded random requests besides the scenarios")
    ap.add_argument("--tol", type=float, default=1e-9, help="largest accepted relative difference")
    ap.add_argument("--tree", help="an existing checkout to compare against (instead of --commit)")
    ap.add_argument("--dump", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.dump:
        dump(args.sets, args.dump)
        return 0
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="compare_plans_"))
    old_tree = pathlib.Path(args.tree).resolve() if args.tree else tmp / "old"
    try:
        if not args.tree:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(old_tree), args.commit],
                           check=True, capture_output=True)
        old = run_tree(old_tree, args.sets, tmp / "old.json")
        new = run_tree(ROOT, args.sets, tmp / "new.json")
    finally:
        if not args.tree:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(old_tree)],
                           capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)
    if args.tree:
        args.commit = str(old_tree)
    worst_t, worst_c, bad = compare(old, new)
    n = len(old["cases"])
    errors = sum("error" in c for c in old["cases"].values())
    print(f"{n} cases ({errors} end in an error on {args.commit}); commit {args.commit} vs the working tree")
    for name, c in old["cases"].items():
        if "error" in c:
            print(f"  {name}: {c['error']} on both sides" if new["cases"].get(name, {}).get("error") == c["error"]
                  else f"  {name}: {c['error']} on {args.commit}")
    print(f"max relative difference: durations/breaks {worst_t:.3e}, coefficients {worst_c:.3e} (tol {args.tol:g})")
    for line in bad:
        print("MISMATCH", line)
    ok = not bad and worst_t <= args.tol and worst_c <= args.tol and math.isfinite(worst_c)
    print("SAME PLANS" if ok else "DIFFERENT PLANS")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
