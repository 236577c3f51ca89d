"""The wide sweep as an A/B of two commits in one run: each request by both, interleaved.

    python tests/bench/ab_sweep.py --base 81bc9d0 --n 300 --log ab.jsonl   # HEAD's tree against 81bc9d0
    python tests/bench/ab_sweep.py --count ab.jsonl

A machine shared with other work changes how many requests reach the 10 s deadline (504),
so two sweeps run at different times do not compare. Here two worker processes, one per
tree (``git archive`` of each commit into a temporary directory; ``--tree-a``/``--tree-b``
take directories instead), answer request i one after the other, the order alternating
with i, each as ``stress_wide.classify`` does (the service's deadline, schema, sample cap
and response body). ``--count`` prints the outcome table of both and every request whose
outcome changed.
"""

from __future__ import annotations

import argparse
import collections
import json
import pathlib
import subprocess
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parents[2]

WORKER = r"""
import json, sys
sys.path[:0] = [".", "tests/bench"]
from stress_wide import classify, draw
for line in sys.stdin:
    seed, i, evaluate = json.loads(line)
    label, s = classify(draw("wide", seed, i), evaluate=evaluate)
    print(json.dumps({"outcome": label, "s": round(s, 3)}), flush=True)
"""


def _tree(commit: str, into: pathlib.Path) -> pathlib.Path:
    into.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into


def _kind(outcome: str) -> str:
    return outcome.split(" ")[0] if not outcome.startswith("FAIL") else "FAIL"


def count(paths: list[pathlib.Path]) -> int:
    rows = {}
    for path in paths:
        for line in path.read_text().splitlines():
            row = json.loads(line)
            rows[row["index"]] = row
    ca = collections.Counter(_kind(r["A"]) for r in rows.values())
    cb = collections.Counter(_kind(r["B"]) for r in rows.values())
    first = next(iter(rows.values()))
    print(f"{len(rows)} requests; A = {first.get('tree_a', '?')}, B = {first.get('tree_b', '?')}")
    print("| outcome | A | B |\n|---|---|---|")
    for k in sorted(set(ca) | set(cb)):
        print(f"| {k} | {ca[k]} | {cb[k]} |")
    for i in sorted(rows):
        r = rows[i]
        if r["A"] != r["B"]:
            print(f"#{i}: {r['A']} ({r['sA']} s) -> {r['B']} ({r['sB']} s)")
    return 1 if cb["FAIL"] else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", help="commit A (B is --head)")
    ap.add_argument("--head", default="HEAD", help="commit B")
    ap.add_argument("--tree-a", type=pathlib.Path, help="a directory holding tree A (instead of --base)")
    ap.add_argument("--tree-b", type=pathlib.Path, help="a directory holding tree B (instead of --head)")
    ap.add_argument("--seed", type=int, default=14)
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--no-evaluate", action="store_true", help="skip the response body (to_json)")
    ap.add_argument("--log", type=pathlib.Path, help="append each request's pair of outcomes here (JSON lines)")
    ap.add_argument("--count", type=pathlib.Path, nargs="*", help="only count the outcomes in these --log files")
    args = ap.parse_args(argv)
    if args.count:
        return count(args.count)
    if args.log is None or (args.base is None and args.tree_a is None):
        ap.error("--log and one of --base/--tree-a are required")
    with tempfile.TemporaryDirectory() as tmp:
        a = args.tree_a or _tree(args.base, pathlib.Path(tmp) / "a")
        b = args.tree_b or _tree(args.head, pathlib.Path(tmp) / "b")
        names = {"A": args.base or str(a), "B": args.head if args.tree_b is None else str(b)}
        procs = {k: subprocess.Popen([sys.executable, "-c", WORKER], cwd=d, stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True) for k, d in (("A", a), ("B", b))}
        try:
            with args.log.open("a") as log:
                for i in range(args.start, args.start + args.n):
                    out = {}
                    for k in ("A", "B") if i % 2 == 0 else ("B", "A"):
                        procs[k].stdin.write(json.dumps([args.seed, i, not args.no_evaluate]) + "\n")
                        procs[k].stdin.flush()
                        out[k] = json.loads(procs[k].stdout.readline())
                    log.write(json.dumps({"index": i, "A": out["A"]["outcome"], "sA": out["A"]["s"],
                                          "B": out["B"]["outcome"], "sB": out["B"]["s"],
                                          "tree_a": names["A"], "tree_b": names["B"]}) + "\n")
                    log.flush()
        finally:
            for p in procs.values():
                p.stdin.close()
                p.wait()
    return count([args.log])


if __name__ == "__main__":
    raise SystemExit(main())
