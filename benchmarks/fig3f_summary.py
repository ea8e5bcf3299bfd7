"""Fig. 3f in numbers, for RESULTS.md: per model (the baseline and the compositional models with
env feedback, one distractor) the mean gradient updates and env steps at task positions 1, 2
and 18, the tasks left unsolved at the cap, the env steps a training step costs, and how the
paper's encoder-decoder compares with the baseline position by position.

    .venv/bin/python benchmarks/fig3f_summary.py benchmarks/results/reproduce-paper

Reads each model's finished trials (``trials.jsonl``, as ``serial`` and ``baseline`` write
them), so it needs nothing but the records; ``goalgebra plot`` draws the same means as the figure.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from goalgebra.experiments.records import load_trials

MODELS = {  # row name -> folder under the reproduce output
    "baseline (no algebra)": "baseline",
    "pointer (best), pretrained": "serial/best-pretrained-env-d1",
    "pointer (best), random": "serial/best-random-env-d1",
    "encoder-decoder (paper's), pretrained": "serial/control-pretrained-env-d1",
    "encoder-decoder (paper's), random": "serial/control-random-env-d1",
}
SHOWN = (1, 2, 18)  # the positions the table shows


def load(folder: Path) -> dict[str, np.ndarray]:
    """Field -> [trial, task position] array, from the folder's finished trials."""
    records = load_trials(str(folder))
    return {field: np.array([r[field] for r in records], dtype=float)
            for field in ("steps", "solved", "updates", "env_steps")}


def number(x: float) -> str:
    return f"{x:,.0f}" if x >= 100 or x == int(x) else f"{x:.1f}"


def main(out: str) -> None:
    runs = {name: load(Path(out) / folder) for name, folder in MODELS.items()
            if (Path(out) / folder / "trials.jsonl").exists()}
    if "baseline (no algebra)" not in runs:
        sys.exit(f"{out}/baseline holds no trials: Fig. 3f needs the baseline")
    print("| model | " + " | ".join(f"task {p}: updates / env steps" for p in SHOWN)
          + " | tasks at the cap | env steps a training step |")
    print("|---|" + "---:|" * (len(SHOWN) + 2))
    for name, run in runs.items():
        updates, env = run["updates"].mean(0), run["env_steps"].mean(0)
        cells = [f"{number(updates[p - 1])} / {number(env[p - 1])}" for p in SHOWN]
        solved = run["solved"]
        print(f"| {name}, {len(solved)} trials | " + " | ".join(cells)
              + f" | {int((solved == 0).sum())}/{solved.size} | "
              f"{run['env_steps'].sum() / max(run['steps'].sum(), 1):,.0f} |")
    base = runs["baseline (no algebra)"]
    for name, run in runs.items():
        if not name.startswith("encoder-decoder"):
            continue
        updates = run["updates"].mean(0)
        fewer = base["updates"].mean(0)[updates > 0] / updates[updates > 0]
        env = run["env_steps"].mean(0) / base["env_steps"].mean(0)
        print(f"\n{name}: {fewer.min():.0f}–{fewer.max():.0f}× fewer updates than the baseline "
              f"(positions where it made any); {env.min():.2f}–{env.max():.2f}× its env steps "
              f"at the same position")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "benchmarks/results/reproduce-paper")
