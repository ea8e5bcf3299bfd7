"""The baseline's serial run in numbers, for RESULTS.md: per task position the trials' steps
(× where the task ended at the cap unsolved), the mean steps, env steps and zero-shot success,
then the figures the issue asks for (share of tasks at the cap, mean steps on the tasks it
learned, cost and wall time per trial).

    .venv/bin/python benchmarks/baseline_summary.py runs/reproduce-paper/baseline
"""

from __future__ import annotations

import sys

import numpy as np

from goalgebra.experiments.records import load_trials


def main(folder: str) -> None:
    records = sorted(load_trials(folder), key=lambda r: r["trial"])
    if not records:
        sys.exit(f"{folder} holds no finished trials")
    steps = np.array([r["steps"] for r in records])
    solved = np.array([r["solved"] for r in records])
    positions = steps.shape[1]
    print("| task position | " + " | ".join(str(k + 1) for k in range(positions)) + " |")
    print("|---|" + "---:|" * positions)
    for r in records:
        cells = [f"{s:,}" if ok else "×" for s, ok in zip(r["steps"], r["solved"], strict=True)]
        print(f"| trial {r['trial']}: training steps (× unsolved at the cap) | "
              + " | ".join(cells) + " |")

    def row(name: str, values: np.ndarray, fmt: str) -> None:
        print(f"| {name} | " + " | ".join(format(v, fmt) for v in values) + " |")
    row("mean steps", steps.mean(0), ",.0f")
    row("env steps consumed, mean", np.array([r["env_steps"] for r in records]).mean(0), ",.0f")
    zero = np.array([[np.mean(z) for z in r["zero_shot_success"][1:]] for r in records])
    row("zero-shot success on the 18 missions after the task", zero.mean(0), ".3f")
    late = solved[:, 4:]
    print(f"\ntrials {len(records)}; tasks at the cap unsolved {int((~solved).sum())} of "
          f"{solved.size} ({(~solved).mean():.0%}); from task 5 on {int((~late).sum())} of "
          f"{late.size}")
    print(f"mean steps on the {int(solved.sum())} solved tasks: {steps[solved].mean():,.0f}")
    for r in records:
        last = max((k + 1 for k, ok in enumerate(r["solved"]) if ok), default=0)
        print(f"trial {r['trial']}: last solved task {last}; {sum(r['updates']):,} updates, "
              f"{sum(r['env_steps']):,} env steps, {sum(r['wall_s']) / 3600:.2f} wall hours; "
              f"zero-shot after all {np.mean(r['zero_shot_success'][-1]):.3f}")


if __name__ == "__main__":
    main(sys.argv[1])
