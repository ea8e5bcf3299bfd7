"""Figures from the serial-learning results (``goalgebra serial``): zero-shot accuracy on the
18 missions, on the missions in other wordings and on the synonym missions against tasks
learned, and training steps per task position."""

from __future__ import annotations

import os

import numpy as np

from goalgebra.serial import load_trials


def plot_serial(runs: list[str], out: str) -> None:
    """One figure with two panels, one line per run folder (mean over its trials), saved as
    ``out`` (PNG or PDF); the numbers behind it go to ``out`` with ``.csv``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (zero_ax, other_ax, synonym_ax, steps_ax) = plt.subplots(1, 4, figsize=(18, 3.8))
    rows = ["run,tasks_learned,zero_shot_mean,other_wordings_mean,synonyms_mean,steps_mean"]
    for run in runs:
        records = load_trials(run)
        if not records:
            raise ValueError(f"{run} holds no finished trial (no trials.jsonl)")
        zero = np.array([[np.mean(z) for z in r["zero_shot"]] for r in records]).mean(0)
        other = np.array([[np.mean(z) for z in r["other_wordings"]] for r in records]).mean(0)
        synonyms = (np.array([[np.mean(z) for z in r["synonyms"]] for r in records]).mean(0)
                    if records[0].get("synonyms") else None)  # not read by older runs
        steps = np.array([r["steps"] for r in records], dtype=float).mean(0)
        name = os.path.basename(os.path.normpath(run))
        zero_ax.plot(range(len(zero)), zero, marker="o", ms=3, label=name)
        other_ax.plot(range(len(other)), other, marker="o", ms=3, label=name)
        if synonyms is not None:
            synonym_ax.plot(range(len(synonyms)), synonyms, marker="o", ms=3, label=name)
        steps_ax.plot(range(1, len(steps) + 1), steps, marker="o", ms=3, label=name)
        for k in range(len(zero)):
            step = f"{steps[k - 1]:.2f}" if k else ""
            synonym = f"{synonyms[k]:.4f}" if synonyms is not None else ""
            rows.append(f"{name},{k},{zero[k]:.4f},{other[k]:.4f},{synonym},{step}")
    zero_ax.set(xlabel="tasks learned", ylabel="zero-shot accuracy on the 18 missions",
                ylim=(-0.02, 1.02))
    other_ax.set(xlabel="tasks learned", ylabel="zero-shot, 54 missions in other wordings",
                 ylim=(-0.02, 1.02))
    synonym_ax.set(xlabel="tasks learned", ylabel="zero-shot, 14 missions with synonyms",
                   ylim=(-0.02, 1.02))
    steps_ax.set(xlabel="task position in the series", ylabel="training steps to solve (mean)")
    steps_ax.set_yscale("symlog", linthresh=1)
    zero_ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    with open(os.path.splitext(out)[0] + ".csv", "w") as f:
        f.write("\n".join(rows) + "\n")
