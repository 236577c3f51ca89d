"""Reproduce the paper's three experiments (figs. 7-9) in simulation, and write figures
and a table to docs/.

    python tests/bench/paper_figures.py [--out docs]

For each of narrow gap, two turns and the square (``tests/scenarios``) it:
1. plans with ``planner_core.plan``;
2. tracks the plan with TVLQR on the full nonlinear model, nominal and with a mismatched,
   noisy plant (+10 % body mass, +10 % COM height, sensor noise);
3. draws the planned vs simulated path with the robot's footprint at intervals
   (``docs/figures/<name>_path.png``), and speed, yaw rate, lean and torques against their
   limits (``docs/figures/<name>_signals.png``).

It writes ``docs/paper_figures.md``: duration (paper vs ours), solve time, and RMS
tracking errors (the paper's hardware vs our simulation).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the service runs: small BLAS, one thread

import argparse
import json
import math
import pathlib
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "tests" / "scenarios"
PAPER = {  # docs/conventions.md §6-7
    "narrow_gap": {"title": "Narrow gap (fig. 7)", "duration": 2.9, "solve_ms": 190.0,
                   "rms": None},
    "two_turns": {"title": "Two turns (fig. 8)", "duration": 3.2, "solve_ms": None, "rms": None},
    "square_twice": {"title": "Square twice (fig. 9)", "duration": 10.0, "solve_ms": None,
                     "rms": (0.010, 0.031)},
}
BODY_DEPTH_M, BODY_WIDTH_M = 0.72, 0.46  # footprint of packs (x_b) and axle (y_b)


def footprint(ax, x, y, yaw, color, alpha):
    c, s = math.cos(yaw), math.sin(yaw)
    hx, hy = BODY_DEPTH_M / 2, BODY_WIDTH_M / 2
    corners = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy], [hx, hy]])
    pts = corners @ np.array([[c, s], [-s, c]]) + [x, y]
    ax.plot(pts[:, 0], pts[:, 1], color=color, lw=0.8, alpha=alpha)
    ax.plot([x, x + hx * c], [y, y + hx * s], color=color, lw=0.8, alpha=alpha)


def plot_path(name, res, nominal, real, out):
    fig, ax = plt.subplots(figsize=(7, 5.5))
    ref = nominal.reference
    s = res.sample(100.0)
    ax.plot(s.derivatives[0, :, 0], s.derivatives[0, :, 1], ":", color="0.5",
            label="flat output S1, S2")
    ax.plot(ref[:, 0], ref[:, 1], "-", color="tab:blue", lw=2, label="planned base x, y")
    ax.plot(nominal.state[:, 0], nominal.state[:, 1], "--", color="tab:green", lw=1.2,
            label="simulated, nominal")
    ax.plot(real.state[:, 0], real.state[:, 1], "-", color="tab:red", lw=1.0,
            label="simulated, +10 % mass/COM, noise")
    step = max(1, round(0.25 * 100))
    for k in range(0, ref.shape[0], step):
        footprint(ax, ref[k, 0], ref[k, 1], ref[k, 2], "tab:blue", 0.35)
    wp = res.request.waypoints
    ax.plot([w.x for w in wp], [w.y for w in wp], "ko", ms=4, label="waypoints")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{PAPER[name]['title']}: planned vs simulated, footprint every 0.25 s")
    ax.legend(fontsize=8, loc="best")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def plot_signals(name, res, model, nominal, real, out):
    lim = res.request.limits
    s = res.sample(100.0)
    t = s.t
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    ax = axes[0]
    ax.plot(t, s.derivatives[1, :, 0], label="dS1/dt")
    ax.plot(t, s.derivatives[1, :, 1], label="dS2/dt")
    for v in (lim.speed, -lim.speed):
        ax.axhline(v, color="k", ls="--", lw=0.8)
    ax.set_ylabel("speed (m/s)")
    ax.legend(fontsize=8, loc="upper right")
    ax = axes[1]
    ax.plot(t, s.derivatives[1, :, 2], label="yaw rate")
    for v, lab in ((lim.yaw_rate, "limit"), (-lim.yaw_rate, None)):
        ax.axhline(v, color="k", ls="--", lw=0.8, label=lab)
    sing = model.singularity_yaw_rate_rad_s
    for v, lab in ((sing, "flatness singularity"), (-sing, None)):
        ax.axhline(v, color="tab:red", ls=":", lw=0.8, label=lab)
    ax.set_ylabel("yaw rate (rad/s)")
    ax.legend(fontsize=8, loc="upper right")
    ax = axes[2]
    ax.plot(nominal.t_s, np.degrees(nominal.reference[:, 3]), label="planned")
    ax.plot(nominal.t_s, np.degrees(nominal.state[:, 3]), "--", label="simulated nominal")
    ax.plot(real.t_s, np.degrees(real.state[:, 3]), lw=0.8, label="simulated mismatch+noise")
    for v in (model.lean_limit_fell_rad, -model.lean_limit_fell_rad):
        ax.axhline(math.degrees(v), color="k", ls="--", lw=0.8)
    ax.set_ylabel("lean (deg)")
    ax.legend(fontsize=8, loc="upper right")
    ax = axes[3]
    for i, wname in enumerate(model.wheel_names):
        ax.plot(nominal.t_s[:-1], nominal.torque_Nm[:, i], lw=1, label=wname)
    for v in model.torque_limit_Nm[:1]:
        ax.axhline(v, color="k", ls="--", lw=0.8)
        ax.axhline(-v, color="k", ls="--", lw=0.8)
    ax.set_ylabel("torque, nominal (N m)")
    ax.set_xlabel("t (s)")
    ax.legend(fontsize=8, ncol=4, loc="upper right")
    for a in axes:
        a.grid(alpha=0.3)
    fig.suptitle(f"{PAPER[name]['title']}: signals against limits")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "docs"))
    args = parser.parse_args()
    out = pathlib.Path(args.out)
    (out / "figures").mkdir(parents=True, exist_ok=True)

    import planner_core
    from planner_core import SimulationOptions, default_model, simulate

    model = default_model()
    rows = []
    for name in PAPER:
        req = json.loads((SCENARIOS / f"{name}.json").read_text())["request"]
        planner_core.plan(req)  # warm
        solve = []
        for _ in range(3):
            t0 = time.perf_counter()
            res = planner_core.plan(req)
            solve.append((time.perf_counter() - t0) * 1e3)
        nominal = simulate(res, SimulationOptions())
        real = simulate(res, SimulationOptions.realistic())
        samples = res.sample(100.0)
        summ = model.evaluate(samples.derivatives[:5], t_s=samples.t).summary()
        summ["first_order_residual"] = model.evaluate(
            samples.derivatives[:5]).summary().flatness_residual
        plot_path(name, res, nominal, real, out / "figures" / f"{name}_path.png")
        plot_signals(name, res, model, nominal, real, out / "figures" / f"{name}_signals.png")
        rows.append((name, res.duration, min(solve), nominal, real, summ))
        print(f"{name}: {res.duration:.2f} s, solve {min(solve):.0f} ms, nominal RMS "
              f"{nominal.rms_error_m}, realistic RMS {real.rms_error_m} ({real.status.value})")

    def mm(v):
        return f"{v * 1e3:.1f}"

    def mm3(v):
        return f"{v * 1e3:.3f}"

    lines = [
        "# The paper's experiments, reproduced in simulation",
        "",
        "Generated by `tests/bench/paper_figures.py` (do not edit by hand).",
        "",
        "**The runs.**",
        "- Each scenario is planned with `planner_core.plan`.",
        "- It is tracked on the full nonlinear reduced model from the URDF: RK4 at 1 kHz, "
        "TVLQR at 100 Hz, the planned torques as feed-forward and saturation at the motor "
        "limits.",
        "- The planned states and torques come from the full flat map: the lean solves the "
        "full model's internal equation along the plan (docs/simulation.md). The flatness "
        "residual column gives the first-order map's residual, then the full map's.",
        "- Nominal: the planner's own robot. Mismatch: the plant's body is 10 % heavier with "
        "its COM 10 % higher, and white sensor noise is added (`SimulationOptions.realistic()`).",
        "",
        "**The gains.** Q = diag(" + ", ".join(f"{v:g}" for v in SimulationOptions().q_diag)
        + "), R = 0.5·I₄, with the TVLQR linearised about upright at the planned yaw. "
        "docs/simulation.md explains why Q is stiffer than the paper's.",
        "",
        "| scenario | duration paper (s) | ours (s) | solve paper (ms) | ours (ms) | max lean (deg) "
        "| max torque (N m) | flatness residual: first order, full | RMS x / y, paper hardware (mm) "
        "| RMS x / y, sim nominal (mm) | RMS x / y, sim mismatch + noise (mm) | outcome |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, dur, solve, nom, real, summ in rows:
        p = PAPER[name]
        paper_rms = (f"{mm(p['rms'][0])} / {mm(p['rms'][1])}" if p["rms"] else "not reported")
        lines.append(
            f"| {p['title']} | {p['duration']:.1f} | {dur:.2f} | "
            f"{p['solve_ms']:.0f} |" if p["solve_ms"] else
            f"| {p['title']} | {p['duration']:.1f} | {dur:.2f} | not reported |")
        lines[-1] += (
            f" {solve:.0f} | {math.degrees(summ['max_lean']):.1f} | {summ['max_torque']:.2f} | "
            f"{summ['first_order_residual']:.3f}, {summ['flatness_residual']:.0e} | {paper_rms} | "
            f"{mm3(nom.rms_error_m[0])} / {mm3(nom.rms_error_m[1])} | "
            f"{mm(real.rms_error_m[0])} / {mm(real.rms_error_m[1])} | "
            f"{real.status.value} |")
    lines += ["", "**Figures** (in `docs/figures/`):", ""]
    for name in PAPER:
        lines.append(f"- {PAPER[name]['title']}: [path]({'figures/' + name + '_path.png'}), "
                     f"[signals]({'figures/' + name + '_signals.png'})")
    (out / "paper_figures.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'paper_figures.md'} and {len(rows) * 2} figures")


if __name__ == "__main__":
    main()
