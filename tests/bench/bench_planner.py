"""Planner benchmark: the paper's scenarios and seeded random waypoint sets (paper fig. 6).

    python tests/bench/bench_planner.py            # full run (100 random sets per count)
    python tests/bench/bench_planner.py --n 20     # quicker
    python tests/bench/bench_planner.py --write    # also the tables of docs/benchmarks.md and the plot
    python tests/bench/bench_planner.py --ab 1a77938 --n 15   # A/B: that commit vs this tree

Prints medians and p95 per stage (time allocation, SDP build, SDP solve, certification,
total) for each mode, the cold (first call in the process for that problem size: CasADi
builds its NLP) and warm figures, and the trajectory duration against a baseline: the
unconstrained minimum-crackle plan uniformly time-scaled until its exact peak speed meets
the same limits (``velocity_constraint = none``).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the service runs: small BLAS, one thread

import argparse
import json
import pathlib
import platform
import statistics
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import planner_core as pc  # noqa: E402
from tests._scenarios import SCENARIOS  # noqa: E402

STAGES = ("time_allocation", "sdp_build", "sdp_solve", "certification", "total")
LIMITS = {"speed": 1.0, "yaw_rate": 6.0, "accel": 1.1, "yaw_accel": 5.4}


def random_request(rng: np.random.Generator, n: int) -> dict:
    """n waypoints, each 0.2–2 m from the last in a random direction, half with a yaw."""
    wps = [{"x": 0.0, "y": 0.0, "yaw": 0.0}]
    x = y = yaw = 0.0
    for _ in range(n - 1):
        d, ang = rng.uniform(0.2, 2.0), rng.uniform(-np.pi, np.pi)
        x, y = x + d * np.cos(ang), y + d * np.sin(ang)
        wp = {"x": round(x, 4), "y": round(y, 4)}
        if rng.random() < 0.5:
            yaw += rng.uniform(-2.0, 2.0)
            wp["yaw"] = round(yaw, 4)
        wps.append(wp)
    return {"waypoints": wps, "limits": LIMITS}


def q(values, p):
    return float(np.percentile(values, p)) if values else float("nan")


def run_plan(req: dict, mode: str):
    req = {**req, "options": {**req.get("options", {}), "velocity_constraint": mode}}
    t0 = time.perf_counter()
    res = pc.plan(req)
    wall = (time.perf_counter() - t0) * 1e3
    t = dict(res.diagnostics.timings_ms)
    t["total"] = wall
    return res, t


def scenarios_table(modes, repeats):
    rows = []
    for name in ("fig4_three_waypoints", "narrow_gap", "two_turns", "square_twice"):
        sc = json.loads((SCENARIOS / f"{name}.json").read_text())
        for mode in modes:
            res, cold = run_plan(sc["request"], mode)
            warm = [run_plan(sc["request"], mode)[1] for _ in range(repeats)]
            base, _ = run_plan(sc["request"], "none")
            rows.append(
                {
                    "scenario": name,
                    "mode": mode,
                    "duration_s": res.duration,
                    "paper_s": sc["paper"].get("duration_s"),
                    "paper_ms": sc["paper"].get("solve_ms"),
                    "baseline_s": base.duration,
                    "cold_ms": cold["total"],
                    **{f"warm_{k}": statistics.median(w[k] for w in warm) for k in STAGES},
                    "warm_p95": q([w["total"] for w in warm], 95),
                    "certified": res.diagnostics.certified,
                }
            )
    return rows


def random_table(modes, n_sets, counts, seed):
    rows = []
    for mode in modes:
        for n in counts:
            rng = np.random.default_rng(seed + n)
            times = {k: [] for k in STAGES}
            ratios, failures, first = [], 0, None
            for i in range(n_sets):
                req = random_request(rng, n)
                try:
                    res, t = run_plan(req, mode)
                except pc.PlanError:
                    failures += 1
                    continue
                if i == 0:
                    first = t["total"]
                    continue  # the first of a size builds its NLP: reported as cold
                for k in STAGES:
                    times[k].append(t.get(k, 0.0))
                if mode != "none":
                    base, _ = run_plan(req, "none")
                    ratios.append(res.duration / base.duration)
            rows.append(
                {
                    "mode": mode,
                    "waypoints": n,
                    "sets": n_sets,
                    "failures": failures,
                    "cold_ms": first,
                    **{f"median_{k}": q(times[k], 50) for k in STAGES},
                    "p95_total": q(times["total"], 95),
                    "duration_vs_baseline": q(ratios, 50) if ratios else float("nan"),
                }
            )
            print(
                f"  {mode:8s} n={n:2d}: median {rows[-1]['median_total']:7.1f} ms  p95 {rows[-1]['p95_total']:7.1f} ms"
                f"  duration/baseline {rows[-1]['duration_vs_baseline']:.3f}  failures {failures}",
                flush=True,
            )
    return rows


def unconstrained_qp_timing(n_wp=11, repeats=200, seed=3):
    """The closed-form QP alone (paper §III): three axes, fixed durations, no certification."""
    from planner_core.trajectory._unconstrained import closed_form_axes

    rng = np.random.default_rng(seed)
    req = pc.PlanRequest.from_dict({**random_request(rng, n_wp), "options": {"velocity_constraint": "none"}})
    T = np.ones(n_wp - 1)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        closed_form_axes(req, T)
        ts.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(ts), q(ts, 95)


def crackle(res) -> float:
    """Σ over axes of ∫ (d⁵S/dt⁵)² dt, by Gauss–Legendre on every piece (exact for these degrees)."""
    x, w = np.polynomial.legendre.leggauss(8)
    total = 0.0
    for ax in res.trajectory.axes:
        c5 = ax.derivative_coeffs(5)
        for i in range(ax.n_pieces):
            T = ax.breaks[i + 1] - ax.breaks[i]
            t = 0.5 * T * (x + 1)
            total += 0.5 * T * float(np.sum(w * np.polynomial.polynomial.polyval(t, c5[i]) ** 2))
    return total


def options_table(n_sets, seed, n_wp=11):
    """Each option against box on the same random 11-waypoint sets: time, duration, crackle."""
    variants = [
        ("box", {"velocity_constraint": "box"}),
        ("monotone", {"velocity_constraint": "monotone"}),
        ("sdsos", {"velocity_constraint": "sdsos"}),
        ("dsos", {"velocity_constraint": "dsos"}),
        ("isotropic (K=8)", {"velocity_constraint": "box", "speed_limit": "isotropic"}),
        ("accel guaranteed", {"velocity_constraint": "box", "accel_limit": "guaranteed"}),
        ("dsos + accel guaranteed", {"velocity_constraint": "dsos", "accel_limit": "guaranteed"}),
    ]
    rng = np.random.default_rng(seed)
    reqs = [random_request(rng, n_wp) for _ in range(n_sets)]
    base = {}
    rows = []
    for name, opts in variants:
        times, dur, crk, fails, norms, accs = [], [], [], 0, [], []
        for i, r in enumerate(reqs):
            req = {**r, "options": opts}
            try:
                t0 = time.perf_counter()
                res = pc.plan(req)
                times.append((time.perf_counter() - t0) * 1e3)
            except pc.PlanError:
                fails += 1
                continue
            c = crackle(res)
            if name == "box":
                base[i] = (res.duration, c)
            if i in base:
                dur.append(res.duration / base[i][0])
                crk.append(c / base[i][1] if base[i][1] > 0 else 1.0)
            norms.append(res.diagnostics.max_speed_norm)
            accs.append(max(res.diagnostics.peak_accel[:2]))
        rows.append({"variant": name, "median_ms": q(times, 50), "p95_ms": q(times, 95), "duration_vs_box": q(dur, 50),
                     "crackle_vs_box": q(crk, 50), "max_speed_norm": max(norms) if norms else float("nan"),
                     "max_peak_accel": max(accs) if accs else float("nan"), "failures": fails})
        print(f"  {name:18s} {rows[-1]['median_ms']:7.1f} ms  duration/box {rows[-1]['duration_vs_box']:.3f}  "
              f"crackle/box {rows[-1]['crackle_vs_box']:.3f}  failures {fails}", flush=True)
    # warm vs cold replanning: the same sets with one waypoint moved by 1 cm
    cold_t, warm_t = [], []
    for r in reqs:
        first = pc.plan({**r, "options": {"velocity_constraint": "box"}})
        moved = {**r, "waypoints": [dict(w) for w in r["waypoints"]], "options": {"velocity_constraint": "box"}}
        moved["waypoints"][n_wp // 2]["x"] += 0.01
        t0 = time.perf_counter()
        pc.plan(moved)
        cold_t.append((time.perf_counter() - t0) * 1e3)
        previous = json.loads(json.dumps(first.warm_start.to_json()))  # as a client sends it back
        t0 = time.perf_counter()
        pc.plan({**moved, "previous": previous})
        warm_t.append((time.perf_counter() - t0) * 1e3)
    rows.append({"variant": "replan, 1 cm moved: cold", "median_ms": q(cold_t, 50), "p95_ms": q(cold_t, 95)})
    rows.append({"variant": "replan, 1 cm moved: warm (previous)", "median_ms": q(warm_t, 50), "p95_ms": q(warm_t, 95)})
    print(f"  replan cold {q(cold_t, 50):.1f} ms, warm {q(warm_t, 50):.1f} ms", flush=True)
    return rows


def markdown(sc_rows, rnd_rows, qp, opt_rows=()):
    out = []
    out.append(f"Machine: {platform.processor() or platform.machine()}, {platform.python_version()}, "
               f"numpy {np.__version__}. Times in ms; warm = median of repeated in-process calls.\n")
    out.append("### Paper scenarios\n")
    out.append("| scenario | mode | duration s (paper) | baseline s | cold ms | warm total ms (p95) | alloc | SDP build | SDP solve | certify | paper ms |")
    out.append("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in sc_rows:
        paper = f" ({r['paper_s']})" if r["paper_s"] else ""
        out.append(
            f"| {r['scenario']} | {r['mode']} | {r['duration_s']:.3f}{paper} | {r['baseline_s']:.3f} | {r['cold_ms']:.1f} | "
            f"{r['warm_total']:.1f} ({r['warm_p95']:.1f}) | {r['warm_time_allocation']:.1f} | {r['warm_sdp_build']:.1f} | "
            f"{r['warm_sdp_solve']:.1f} | {r['warm_certification']:.1f} | {r['paper_ms'] or ''} |"
        )
    out.append("\n### Random waypoint sets (paper fig. 6)\n")
    out.append("| mode | waypoints | sets | failures | median total ms | p95 ms | alloc | SDP build | SDP solve | certify | duration / baseline |")
    out.append("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rnd_rows:
        out.append(
            f"| {r['mode']} | {r['waypoints']} | {r['sets']} | {r['failures']} | {r['median_total']:.1f} | {r['p95_total']:.1f} | "
            f"{r['median_time_allocation']:.1f} | {r['median_sdp_build']:.1f} | {r['median_sdp_solve']:.1f} | "
            f"{r['median_certification']:.1f} | {r['duration_vs_baseline']:.3f} |"
        )
    out.append(f"\nUnconstrained closed-form QP alone (three axes, 11 waypoints, fixed durations): median {qp[0]:.3f} ms (p95 {qp[1]:.3f} ms).\n")
    if opt_rows:
        out.append("### Options on random 11-waypoint sets (against box on the same sets)\n")
        out.append("| variant | median ms | p95 ms | duration / box | crackle / box | max ‖v‖ m/s | max peak accel m/s² | failures |")
        out.append("|---|---|---|---|---|---|---|---|")
        for r in opt_rows:
            out.append(
                f"| {r['variant']} | {r['median_ms']:.1f} | {r['p95_ms']:.1f} | {r.get('duration_vs_box', float('nan')):.3f} | "
                f"{r.get('crackle_vs_box', float('nan')):.3f} | {r.get('max_speed_norm', float('nan')):.3f} | "
                f"{r.get('max_peak_accel', float('nan')):.3f} | {r.get('failures', '')} |"
            )
    return "\n".join(out)


def plot(rnd_rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for mode in sorted({r["mode"] for r in rnd_rows}):
        rows = [r for r in rnd_rows if r["mode"] == mode]
        n = [r["waypoints"] for r in rows]
        ax.plot(n, [r["median_total"] for r in rows], "o-", label=f"{mode}: median total")
        ax.plot(n, [r["median_time_allocation"] for r in rows], "x--", label=f"{mode}: time allocation", alpha=0.7)
        ax.plot(n, [r["median_sdp_solve"] for r in rows], "s:", label=f"{mode}: SDP solve", alpha=0.7)
    ax.set_xlabel("waypoints")
    ax.set_ylabel("ms (warm, in process)")
    ax.set_title("Solve time vs waypoint count (cf. paper fig. 6)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


BEGIN, END = "<!-- bench_planner.py --write: begin -->", "<!-- bench_planner.py --write: end -->"


def write_section(path, md):
    """Replace the generated part of ``path`` (between BEGIN and END); the prose around stays."""
    text = path.read_text() if path.exists() else f"{BEGIN}\n{END}\n"
    head, _, rest = text.partition(BEGIN)
    _, _, tail = rest.partition(END)
    path.write_text(f"{head}{BEGIN}\n\n{md.strip()}\n\n{END}{tail}")


_AB_WORKER = """
import json, sys, time
import planner_core as pc
print(json.dumps({"planner_core": pc.__file__}), flush=True)
for line in sys.stdin:
    req = json.loads(line)
    t0 = time.perf_counter()
    res = pc.plan(req)
    print(json.dumps({"ms": (time.perf_counter() - t0) * 1e3, "duration": res.duration}), flush=True)
"""


def ab_cases(seed: int) -> list[tuple[str, dict]]:
    """A few scenarios and modes, and seeded 6- and 11-waypoint sets."""
    out = []
    for name, mode in (("narrow_gap", "box"), ("square_twice", "box"), ("two_turns", "monotone"),
                       ("narrow_gap", "sdsos")):
        req = json.loads((SCENARIOS / f"{name}.json").read_text())["request"]
        out.append((f"{name} {mode}", {**req, "options": {**req.get("options", {}), "velocity_constraint": mode}}))
    for n in (6, 11):
        rng = np.random.default_rng(seed + n)
        for i in range(2):
            out.append((f"random {n} wp #{i} box", random_request(rng, n)))
    req = random_request(np.random.default_rng(seed), 6)
    out.append(("random 6 wp isotropic", {**req, "options": {"speed_limit": "isotropic"}}))
    out.append(("random 6 wp guaranteed", {**req, "options": {"accel_limit": "guaranteed"}}))
    return out


def ab_benchmark(commit: str, n: int, seed: int) -> str:
    """Plan wall time of ``commit`` and of this tree, interleaved in one run (each side in its
    own warm process; the order alternates per round)."""
    import subprocess
    import tempfile

    tmp = pathlib.Path(tempfile.mkdtemp(prefix="bench_ab_"))
    old = tmp / "old"
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(old), commit], check=True,
                   capture_output=True)
    procs = {}
    try:
        for side, tree in (("old", old), ("new", ROOT)):
            env = {**os.environ, "PYTHONPATH": str(tree), "OPENBLAS_NUM_THREADS": "1"}
            p = subprocess.Popen([sys.executable, "-c", _AB_WORKER], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                 text=True, env=env, cwd=tmp)
            where = json.loads(p.stdout.readline())["planner_core"]
            assert where.startswith(str(tree)), (side, where)
            procs[side] = p

        def call(side, req):
            procs[side].stdin.write(json.dumps(req) + "\n")
            procs[side].stdin.flush()
            return json.loads(procs[side].stdout.readline())

        cases = ab_cases(seed)
        times = {name: {"old": [], "new": []} for name, _ in cases}
        for name, req in cases:  # warm-up: the NLP of each size is built once per process
            a, b = call("old", req), call("new", req)
            assert abs(a["duration"] - b["duration"]) <= 1e-9 * a["duration"], (name, a, b)
        for rnd in range(n):
            for name, req in cases:
                for side in (("old", "new") if rnd % 2 == 0 else ("new", "old")):
                    times[name][side].append(call(side, req)["ms"])
    finally:
        for p in procs.values():
            p.stdin.close()
            p.wait(timeout=60)
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(old)], capture_output=True)
    lines = [f"A/B, {n} interleaved rounds: median plan wall time, ms ({commit} vs this tree)", "",
             "| case | old | new | new/old |", "|---|---:|---:|---:|"]
    ratios = []
    for name, t in times.items():
        mo, mn = statistics.median(t["old"]), statistics.median(t["new"])
        ratios.append(mn / mo)
        lines.append(f"| {name} | {mo:.1f} | {mn:.1f} | {mn / mo:.3f} |")
    lines.append(f"| geometric mean | | | {float(np.exp(np.mean(np.log(ratios)))):.3f} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=100, help="random sets per waypoint count")
    ap.add_argument("--counts", default="2,3,4,5,6,7,8,9,10,11,12")
    ap.add_argument("--modes", default="monotone,box,none")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--seed", type=int, default=2019)
    ap.add_argument("--no-options", action="store_true", help="skip the options table")
    ap.add_argument("--write", action="store_true", help="write docs/benchmarks.md and docs/bench_waypoints.png")
    ap.add_argument("--ab", metavar="COMMIT", help="only an A/B of plan times: COMMIT against this tree")
    args = ap.parse_args(argv)
    if args.ab:
        print(ab_benchmark(args.ab, args.n, args.seed))
        return 0
    modes = args.modes.split(",")
    counts = [int(c) for c in args.counts.split(",")]
    print("paper scenarios …", flush=True)
    sc = scenarios_table([m for m in modes if m != "none"], args.repeats)
    for r in sc:
        print(f"  {r['scenario']:22s} {r['mode']:8s} T={r['duration_s']:.3f}s cold {r['cold_ms']:.1f} ms warm {r['warm_total']:.1f} ms")
    print("random sets …", flush=True)
    rnd = random_table(modes, args.n, counts, args.seed)
    qp = unconstrained_qp_timing()
    print("options …", flush=True)
    opt = options_table(max(5, args.n // 2), args.seed + 100) if not args.no_options else []
    md = markdown(sc, rnd, qp, opt)
    print()
    print(md)
    if args.write:
        (ROOT / "docs").mkdir(exist_ok=True)
        write_section(ROOT / "docs" / "benchmarks.md", md)
        plot(rnd, ROOT / "docs" / "bench_waypoints.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
