"""Worker scaling: the same `goalgebra serial` study on 1 and on 2 worker processes (a core
each), medians of N, alternating so that a change in the machine's load falls on both.

    .venv/bin/python benchmarks/bench_workers.py --preset best --trials 4 --repeats 3

Each run is a fresh folder; the trials' results must be the same on 1 and 2 workers (they
are seeded per trial), which the script checks before it prints the table.
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run(preset: str, trials: int, workers: int, out: str, tasks: str | None) -> float:
    argv = [sys.executable, "-m", "goalgebra.cli", "serial", "--preset", preset, "--trials",
            str(trials), "--workers", str(workers), "--quiet", "--out", out]
    argv += ["--tasks", tasks] if tasks else []
    env = {**os.environ, "PYTHONPATH": ROOT, "HF_HUB_OFFLINE": "1"}
    start = time.perf_counter()
    subprocess.run(argv, cwd=ROOT, env=env, check=True, capture_output=True)
    return time.perf_counter() - start


def steps(out: str) -> list[tuple[str, str, str]]:
    with open(os.path.join(out, "results.csv"), newline="") as f:
        return sorted((r["trial"], r["position"], r["steps"]) for r in csv.DictReader(f))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="best")
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--tasks", help="passed to serial --tasks")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    times: dict[int, list[float]] = {1: [], 2: []}
    with tempfile.TemporaryDirectory() as scratch:
        for k in range(args.repeats):
            for w in (1, 2):
                out = os.path.join(scratch, f"w{w}-{k}")
                times[w].append(run(args.preset, args.trials, w, out, args.tasks))
        if steps(os.path.join(scratch, "w1-0")) != steps(os.path.join(scratch, "w2-0")):
            raise SystemExit("the trials differ between 1 and 2 workers")
    one, two = (statistics.median(times[w]) for w in (1, 2))
    print(f"| serial --preset {args.preset}, {args.trials} trials | 1 worker, s | 2 workers, s "
          f"| speed-up |\n|---|---:|---:|---:|\n| median of {args.repeats} | {one:.1f} | "
          f"{two:.1f} | {one / two:.2f}x |")


if __name__ == "__main__":
    main()
