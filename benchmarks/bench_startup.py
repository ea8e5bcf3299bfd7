"""Start-up: how long a user waits for the commands that need no training, medians of N,
this tree side by side with an older revision.

    .venv/bin/python benchmarks/bench_startup.py --repeats 5 --compare 7027ddd \
        --model runs/translator --run runs/values-d1-s0

Each command runs as ``python -m goalgebra.cli ...`` with the tree's own package first on the
path (the older revision checked out in a temporary worktree), alternating trees so that a
change in the machine's load falls on both.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@contextlib.contextmanager
def trees_to_compare(compare: str | None) -> Iterator[dict[str, str]]:
    """``{"this tree": ROOT}``, and with ``compare`` that revision checked out in a temporary
    worktree (removed afterwards) under its own name."""
    trees = {"this tree": ROOT}
    with tempfile.TemporaryDirectory() as scratch:
        if not compare:
            yield trees
            return
        old = os.path.join(scratch, "old")
        subprocess.run(["git", "-C", ROOT, "worktree", "add", "--detach", old, compare],
                       check=True, capture_output=True)
        try:
            yield {**trees, compare: old}
        finally:
            subprocess.run(["git", "-C", ROOT, "worktree", "remove", "--force", old],
                           capture_output=True)


def timed(tree: str, args: list[str]) -> float:
    env = {**os.environ, "PYTHONPATH": tree, "HF_HUB_OFFLINE": "1"}
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "goalgebra.cli", *args], cwd=tree, env=env,
                   capture_output=True, timeout=600)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--compare", metavar="REV", help="an older revision to time beside")
    parser.add_argument("--model", help="a saved translator: time translate with it too")
    parser.add_argument("--run", help="a train-values run: time follow acting on its values")
    args = parser.parse_args()
    commands = {"parse pickup_red": ["parse", "pickup_red"], "--help": ["--help"],
                "a refusal (parse 'pickup_red and')": ["parse", "pickup_red and"]}
    if args.model:
        commands["translate"] = ["translate", "--model", os.path.abspath(args.model),
                                 "pick up the red ball"]
    if args.run:
        commands["follow, learned values"] = ["follow", "pick up the red ball", "--grammar-parser",
                                              "--policy", "learned", "--run",
                                              os.path.abspath(args.run)]
    with trees_to_compare(args.compare) as trees:
        times = {(c, t): [] for c in commands for t in trees}
        for _ in range(args.repeats):
            for c, argv in commands.items():
                for t, tree in trees.items():
                    times[c, t].append(timed(tree, argv))
    names = list(trees)
    print(f"| command | {' | '.join(f'{t}, s (median of {args.repeats})' for t in names)} |"
          + (" ratio |" if len(names) > 1 else ""))
    print("|---" * (len(names) + 1 + (len(names) > 1)) + "|")
    for c in commands:
        medians = [statistics.median(times[c, t]) for t in names]
        ratio = f" {medians[1] / medians[0]:.1f}x |" if len(names) > 1 else ""
        print(f"| {c} | {' | '.join(f'{m:.2f}' for m in medians)} |{ratio}")


if __name__ == "__main__":
    main()
