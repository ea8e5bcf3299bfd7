"""The baseline's exploration horizon and learning rate: a short sweep, so that the schedule
the baseline runs with is the best of those tried under the 20,000-step cap.

    .venv/bin/python benchmarks/sweep_baseline.py --tasks 3 --out runs/sweep-baseline

For each (eps_steps, lr): one trial (seed 0, the serial order) of the first ``--tasks`` tasks,
each until its greedy policy succeeds in >= 95/100 episodes or 20,000 steps. Prints a Markdown
table (steps per task, tasks solved) and writes one folder per setting.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import os

from goalgebra.experiments.baseline import BaselineConfig, run_baseline
from goalgebra.experiments.executor import run_jobs


def one(config: BaselineConfig, out: str) -> dict:
    return run_baseline(config, out, log=lambda _: None)[0]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--tasks", type=int, default=3)
    parser.add_argument("--eps-steps", type=int, nargs="+", default=[2_000, 5_000, 10_000])
    parser.add_argument("--lr", type=float, nargs="+", default=[1e-4, 5e-4, 1e-3])
    parser.add_argument("--max-steps", type=int, default=BaselineConfig().max_steps,
                        help="training steps per task at most")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="runs/sweep-baseline")
    args = parser.parse_args()
    grid = list(itertools.product(args.eps_steps, args.lr))
    jobs = [(dataclasses.replace(BaselineConfig(), trials=1, tasks=args.tasks, eps_steps=e,
                                 lr=lr, max_steps=args.max_steps),
             os.path.join(args.out, f"eps{e}-lr{lr:g}"))
            for e, lr in grid]
    print("| eps_steps | lr | steps per task | solved |")
    print("|---:|---:|---|---:|")
    results = dict(run_jobs(one, jobs, "process", args.workers))
    for k, (e, lr) in enumerate(grid):
        r = results[k]
        print(f"| {e:,} | {lr:g} | {', '.join(f'{s:,}' for s in r['steps'])} | "
              f"{sum(r['solved'])}/{len(r['solved'])} |")


if __name__ == "__main__":
    main()
