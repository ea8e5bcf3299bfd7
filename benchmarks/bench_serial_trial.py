"""One trial of ``serial`` (the tasks in series and the 86 readings after each), this tree side
by side with an older revision: wall time on one core, medians of N, and whether both trees
give the same record.

    .venv/bin/python benchmarks/bench_serial_trial.py --presets best extended --repeats 3 \
        --compare 05b19b5

Each trial runs as its own process with the tree's package first on the path (the older
revision checked out in a temporary worktree), trees alternating, so that a change in the
machine's load falls on both. The time includes building the translator (MiniLM's weights).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

from bench_startup import trees_to_compare  # the scripts run with benchmarks/ on the path

TRIAL = """
import dataclasses, json, sys, time
import torch
torch.set_num_threads(1)
from goalgebra.experiments.serial import PRESETS, trial_job
config = dataclasses.replace(PRESETS[sys.argv[1]], trials=1, tasks=int(sys.argv[2]))
start = time.perf_counter()
record = trial_job(config, 0, "exact", None)
wall = time.perf_counter() - start
record.pop("wall_s")
print(json.dumps({"wall_s": wall, "record": record}))
"""


def timed(tree: str, preset: str, tasks: int) -> tuple[float, dict]:
    env = {**os.environ, "PYTHONPATH": tree, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", TRIAL, preset, str(tasks)], cwd=tree, env=env,
                         capture_output=True, text=True, timeout=1800, check=True).stdout
    result = json.loads(out.strip().splitlines()[-1])
    return result["wall_s"], result["record"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["best"])
    parser.add_argument("--tasks", type=int, default=18, help="tasks of the series")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--compare", metavar="REV", help="an older revision to time beside")
    args = parser.parse_args()
    with trees_to_compare(args.compare) as trees:
        times = {(p, t): [] for p in args.presets for t in trees}
        records = {}
        for _ in range(args.repeats):
            for p in args.presets:
                for t, tree in trees.items():
                    wall, records[p, t] = timed(tree, p, args.tasks)
                    times[p, t].append(wall)
    names = list(trees)
    print(f"| preset ({args.tasks} tasks) | "
          + " | ".join(f"{t}, s (median of {args.repeats})" for t in names)
          + (" | ratio | same record |" if len(names) > 1 else " |"))
    print("|---" * (len(names) + 1 + 2 * (len(names) > 1)) + "|")
    for p in args.presets:
        medians = [statistics.median(times[p, t]) for t in names]
        extra = ""
        if len(names) > 1:
            same = records[p, names[0]] == records[p, names[1]]
            extra = f" {medians[1] / medians[0]:.1f}x | {same} |"
        print(f"| {p} | {' | '.join(f'{m:.1f}' for m in medians)} |{extra}")


if __name__ == "__main__":
    main()
