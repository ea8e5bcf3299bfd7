"""Fig. 3f in numbers, for RESULTS.md: per model (the baseline and the compositional models with
env feedback, one distractor) the mean gradient updates and env steps at task positions 1, 2
and 18, the tasks left unsolved at the cap, the env steps a training step costs, and how the
paper's encoder-decoder compares with the baseline position by position.

    .venv/bin/python benchmarks/fig3f_summary.py benchmarks/results/reproduce-paper

Reads each model's ``results.csv`` (the tidy rows ``serial`` and ``baseline`` write), so it
needs nothing but the records; ``goalgebra plot`` draws the same means as the figure.
"""

from __future__ import annotations

import csv
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

MODELS = {  # row name -> folder under the reproduce output
    "baseline (no algebra)": "baseline",
    "pointer (best), pretrained": "serial/best-pretrained-env-d1",
    "pointer (best), random": "serial/best-random-env-d1",
    "encoder-decoder (paper's), pretrained": "serial/control-pretrained-env-d1",
    "encoder-decoder (paper's), random": "serial/control-random-env-d1",
}
SHOWN = (1, 2, 18)  # the positions the table shows


def load(folder: Path) -> dict[str, dict[int, np.ndarray]]:
    """Column -> position -> the trials' values, from ``folder/results.csv``."""
    by_column: dict[str, dict[int, list[float]]] = defaultdict(lambda: defaultdict(list))
    with open(folder / "results.csv", newline="") as f:
        for row in csv.DictReader(f):
            for column in ("steps", "solved", "updates", "env_steps"):
                by_column[column][int(row["position"])].append(float(row[column]))
    return {c: {p: np.array(v) for p, v in ps.items()} for c, ps in by_column.items()}


def number(x: float) -> str:
    return f"{x:,.0f}" if x >= 100 or x == int(x) else f"{x:.1f}"


def main(out: str) -> None:
    runs = {name: load(Path(out) / folder) for name, folder in MODELS.items()
            if (Path(out) / folder / "results.csv").exists()}
    if "baseline (no algebra)" not in runs:
        sys.exit(f"{out}/baseline/results.csv is missing: Fig. 3f needs the baseline")
    print("| model | " + " | ".join(f"task {p}: updates / env steps" for p in SHOWN)
          + " | tasks at the cap | env steps a training step |")
    print("|---|" + "---:|" * (len(SHOWN) + 2))
    for name, run in runs.items():
        trials = len(run["steps"][1])
        cells = [f"{number(run['updates'][p].mean())} / {number(run['env_steps'][p].mean())}"
                 if p in run["steps"] else "–" for p in SHOWN]
        solved = np.concatenate(list(run["solved"].values()))
        steps = sum(v.sum() for v in run["steps"].values())
        env = sum(v.sum() for v in run["env_steps"].values())
        print(f"| {name}, {trials} trials | " + " | ".join(cells)
              + f" | {int((solved == 0).sum())}/{solved.size} | {env / max(steps, 1):,.0f} |")
    base = runs["baseline (no algebra)"]
    for name, run in runs.items():
        if not name.startswith("encoder-decoder"):
            continue
        positions = sorted(set(run["updates"]) & set(base["updates"]))
        fewer = [base["updates"][p].mean() / run["updates"][p].mean() for p in positions
                 if run["updates"][p].mean() > 0]
        env = [run["env_steps"][p].mean() / base["env_steps"][p].mean() for p in positions]
        print(f"\n{name}: {min(fewer):.0f}–{max(fewer):.0f}× fewer updates than the baseline "
              f"(positions where it made any); {min(env):.2f}–{max(env):.2f}× its env steps "
              f"at the same position")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "benchmarks/results/reproduce-paper")
