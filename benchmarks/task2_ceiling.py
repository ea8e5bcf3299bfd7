"""How far the paper's task-2 number can go for a series whose task 1 is sometimes read at step
0: such a trial trains nothing on task 1, so it meets task 2 with the model it started with.

    .venv/bin/python benchmarks/task2_ceiling.py runs/cpp-denoise/denoise-reinforce-logic [...]

The paper's number is 1 - mean(task 2 steps) / mean(task 1 steps) over trials. The ceiling keeps
the trials whose task 1 was read at step 0 as they were and sets every other trial's task 2 to 0
steps: the most transfer could give, since it acts only where task 1 trained something.
"""

from __future__ import annotations

import argparse
import os
import sys

from goalgebra.experiments.records import load_trials
from goalgebra.storage import CheckpointError


def ceiling(steps: list[list[int]]) -> dict:
    """From each trial's steps per task: trials, task 1 read at step 0, those trials' task-2
    steps, the paper's reduction, its ceiling and the reduction within the trials whose task 1
    took steps (None where task 1's steps sum to 0)."""
    first = sum(s[0] for s in steps)
    untrained = [s[1] for s in steps if s[0] == 0]
    trained = [s for s in steps if s[0] > 0]

    def reduction(second: float, first: float) -> float | None:
        return 1 - second / first if first > 0 else None
    return {"trials": len(steps), "untrained": len(untrained), "their_task2": untrained,
            "paper": reduction(sum(s[1] for s in steps), first),
            "ceiling": reduction(sum(untrained), first),
            "trained": reduction(sum(s[1] for s in trained), sum(s[0] for s in trained))}


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.0%}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", help="serial run folders (with trials.jsonl)")
    args = parser.parse_args()
    rows = []
    for folder in args.folders:
        try:
            records = load_trials(folder, required=True)
        except (ValueError, CheckpointError) as e:
            sys.exit(f"task2_ceiling: {e}")
        if len(records[0]["steps"]) < 2:
            sys.exit(f"task2_ceiling: {folder} holds trials of one task")
        c = ceiling([r["steps"] for r in records])
        name = os.path.join(*os.path.normpath(os.path.abspath(folder)).split(os.sep)[-2:])
        rows.append(f"| {name} | {c['trials']} | {c['untrained']} | "
                    f"{', '.join(map(str, c['their_task2'])) or '-'} | {_pct(c['paper'])} | "
                    f"{_pct(c['ceiling'])} | {_pct(c['trained'])} |")
    print("| folder | trials | task 1 read at step 0 | their task-2 steps | task 2 fewer steps "
          "(paper's metric) | ceiling | within the trials whose task 1 took steps |")
    print("|---|---:|---:|---|---:|---:|---:|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
