"""Speed against an earlier commit: scripts/bench.py of REV and of this checkout, in turns, in
the same run, and the ratio of every figure (this / REV), so a refactor's cost is measured
beside its reference on the same machine in the same minutes (their timings wander 10-40%).

    python scripts/bench_against.py REV [--section env] [--rounds 3] [--seconds 1.5]

REV's tree is checked out (git worktree, detached) in a temporary folder and run with its own
code (its numba cache builds there on the first round). Each round runs REV's bench, then
this one's, alternating the order every round; a figure's ratio is the median over rounds of
this / REV. Figures are every number in the benches' markdown tables (steps/s, ratios), keyed
by table heading, row and column header; rows the two benches do not share are left out.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NUMBER = re.compile(r"^-?[\d,]*\.?\d+(?:e[-+]?\d+)?$")
NUMBER_IN_TEXT = re.compile(r"\d[\d,.]*")


def run_bench(tree: Path, args: list[str]) -> str:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    done = subprocess.run(
        [sys.executable, str(tree / "scripts" / "bench.py"), *args],
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return done.stdout


def figures(output: str) -> dict[tuple[str, str, str], float]:
    """{(table heading, row label, column header): value} for every numeric cell of the tables."""
    out: dict[tuple[str, str, str], float] = {}
    heading, header = "", []
    for line in output.splitlines():
        if not line.startswith("|"):
            if line.strip():
                # the text above a table names it, its figures masked: a sentence that
                # quotes a reference's figure changes from run to run and would unkey it
                heading, header = NUMBER_IN_TEXT.sub("#", line.strip())[:60], []
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if not header:
            header = cells
            continue
        if set(cells[0]) <= {"-"}:
            continue
        for column, cell in zip(header[1:], cells[1:]):
            value = cell.replace(",", "").rstrip("x%").strip()
            if NUMBER.match(value):
                out[(heading, cells[0], column)] = float(value)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("rev", help="the commit to compare against, e.g. HEAD~3 or a hash")
    parser.add_argument("--section", default="env", help="bench.py's --section (default env)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=1.5)
    args = parser.parse_args(argv)
    if args.rounds < 1:
        parser.error(f"--rounds must be >= 1, got {args.rounds}")
    bench_args = ["--section", args.section, "--seconds", str(args.seconds), "--repeats", "1"]
    with tempfile.TemporaryDirectory(prefix="bench-against-") as tmp:
        old = Path(tmp) / "rev"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(old), args.rev], check=True)
        try:
            runs: dict[str, list[dict]] = {"rev": [], "this": []}
            for k in range(args.rounds):
                order = (("rev", old), ("this", ROOT)) if k % 2 == 0 else (("this", ROOT), ("rev", old))
                for name, tree in order:
                    runs[name].append(figures(run_bench(tree, bench_args)))
                print(f"round {k + 1}/{args.rounds} done", file=sys.stderr, flush=True)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(old)], check=False)
    report(runs, args.rev)
    return 0


def report(runs: dict[str, list[dict]], rev: str) -> None:
    keys = [key for key in runs["this"][0] if all(key in r for r in runs["rev"] + runs["this"])]
    print(f"| table | row | column | {rev} (median) | this (median) | this / {rev} (median of rounds) |")
    print("|---|---|---|---|---|---|")
    for key in keys:
        old = [r[key] for r in runs["rev"]]
        new = [r[key] for r in runs["this"]]
        ratios = [n / o for n, o in zip(new, old) if o]
        ratio = f"{statistics.median(ratios):.3f}" if ratios else "-"
        heading, row, column = key
        print(
            f"| {heading} | {row} | {column} | {statistics.median(old):,.4g} | {statistics.median(new):,.4g} | "
            f"{ratio} |"
        )


if __name__ == "__main__":
    sys.exit(main())
