"""Markdown table of `goalgebra serial` runs (their trials.jsonl), for RESULTS.md.

    .venv/bin/python benchmarks/serial_table.py runs/serial/*
"""

from __future__ import annotations

import os
import sys

from goalgebra.experiments.records import load_trials, summarize


def main(runs: list[str]) -> None:
    print("| run | trials | steps task 1 / 2 / last (mean) | task 2 / last reduction | "
          "solved at 0 after the 3rd | zero-shot before / after 1 / after all | dips | "
          "other wordings before / after all | synonyms before / after all | unsolved |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for run in runs:
        records = load_trials(run)
        if not records:
            continue
        s = summarize(records)
        steps, zero, other = (s["mean_steps_per_task"], s["zero_shot_mean"],
                              s["other_wordings_mean"])
        print(f"| {os.path.basename(os.path.normpath(run))} | {s['trials']} | "
              f"{steps[0]:.1f} / {steps[1] if len(steps) > 1 else float('nan'):.1f} / "
              f"{steps[-1]:.1f} | "
              f"{_pct(s['task2_reduction'])} / {_pct(s['last_reduction'])} | "
              f"{_pct(s['solved_at_zero_after_third'])} | "
              f"{zero[0]:.2f} / {zero[1]:.2f} / {zero[-1]:.2f} | "
              f"{sum(s['zero_shot_dips_per_trial'])} | {other[0]:.2f} / {other[-1]:.2f} | "
              f"{_ends(s['synonyms_mean'])} | {s['unsolved']} |")


def _ends(accuracies: list[float] | None) -> str:
    return "n/a" if not accuracies else f"{accuracies[0]:.2f} / {accuracies[-1]:.2f}"


def _pct(x: float | None) -> str:
    return "n/a" if x is None or x != x else f"{x:.0%}"


if __name__ == "__main__":
    main(sys.argv[1:])
