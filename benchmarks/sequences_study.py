"""Missions in time (issue 37) on the public set ``sequences.sequence_evaluation()``: acting
(exact or learned values, the lookahead and greedy stages, 1 and 4 distractors, each beside the
exact planner) and reading (translators: the stages read right, refused, read wrongly; then the
end-to-end success of acting on what was read, in rooms of the mission's truth).

    .venv/bin/python benchmarks/sequences_study.py [--episodes 50] \\
        [--learned runs/values-d1:1 runs/values-d4:4] [--translators runs/ext5/trial-*] \\
        [--out benchmarks/results/sequences]

Writes acting.csv, reading.csv and SEQUENCES.md (the tables) under --out.
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
os.environ.setdefault("HF_HUB_OFFLINE", "1")

from goalgebra import storage  # noqa: E402
from goalgebra.core.algebra import AlgebraError, goal_mask, parse  # noqa: E402
from goalgebra.core.sequences import (  # noqa: E402
    sequence_evaluation,
    sequence_masks,
    split_stages,
)
from goalgebra.values.exact import ExactValues  # noqa: E402
from goalgebra.values.stages import (  # noqa: E402
    SequencePolicy,
    run_sequences,
    summarize_sequences,
)


def missions(limit: int | None) -> list[tuple[str, str, str]]:
    """The public set, or its first ``limit`` missions (a smoke test)."""
    return sequence_evaluation()[:limit]


def acting_rows(name: str, values, distractors: int, episodes: int, log,
                limit: int | None = None) -> list[dict]:
    truths = list(dict.fromkeys(t for *_, t in missions(limit)))
    rows = []
    for lookahead in (True, False):
        start = time.perf_counter()
        per = [summarize_sequences(run_sequences(SequencePolicy(values, t, lookahead), episodes,
                                                 seed=0, num_distractors=distractors))
               for t in truths]
        row = {"values": name, "acting": "lookahead" if lookahead else "greedy stages",
               "distractors": distractors, "sequences": len(truths), "episodes": episodes,
               "success": round(float(np.mean([r["success"] for r in per])), 4),
               "worst_success": round(min(r["success"] for r in per), 3),
               "mean_steps": round(float(np.mean([r["mean_steps"] for r in per])), 2),
               "planner_steps": round(float(np.mean([r["planner_steps"] for r in per])), 2),
               "steps_over_planner": round(float(np.nanmean([r["steps_over_planner"]
                                                              for r in per])), 4),
               "wall_s": round(time.perf_counter() - start, 1)}
        log(f"acting {row}")
        rows.append(row)
    return rows


def read(translator, mission: str):
    """The stages a translator reads, or the reason it refuses."""
    from goalgebra.translators.missions import TranslatorError

    try:
        stages = []
        for stage in split_stages(mission):
            translator.check_readable(stage)
            text, _ = translator.translate(stage)
            expr = parse(text)
            if goal_mask(expr) == 0:
                return f"unsatisfiable reading {text!r}"
            stages.append(expr)
        return tuple(stages)
    except (TranslatorError, AlgebraError) as error:
        return str(error)


def reading_row(folder: str, episodes: int, log, limit: int | None = None) -> dict:
    from goalgebra.translators.models import translator_from
    from goalgebra.translators.reading import open_saved, reader_from

    opened = open_saved(folder)
    translator = reader_from(*opened) or translator_from(*opened)[0]
    values = ExactValues()
    right = refused = wrong = 0
    success = []
    for _, mission, truth in missions(limit):
        reading = read(translator, mission)
        if isinstance(reading, str):
            refused += 1
            success.append(0.0)
            continue
        if tuple(goal_mask(s) for s in reading) == sequence_masks(truth):
            right += 1
        else:
            wrong += 1
            log(f"  wrong: {mission!r} -> {' then '.join(map(str, reading))}")
        episodes_ = run_sequences(SequencePolicy(values, reading), episodes, seed=0, task=truth)
        success.append(float(np.mean([e.success for e in episodes_])))
    n = right + refused + wrong
    row = {"translator": folder, "missions": n, "read_right": round(right / n, 4),
           "refused": round(refused / n, 4), "read_wrongly": round(wrong / n, 4),
           "follow_success": round(float(np.mean(success)), 4)}
    log(f"reading {row}")
    return row


def write_csv(path: str, rows: list[dict]) -> None:
    if rows:
        storage.write_with(path, lambda tmp: _csv(tmp, rows))


def _csv(tmp: str, rows: list[dict]) -> None:
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def markdown(rows: list[dict]) -> str:
    if not rows:
        return ""
    keys = list(rows[0])
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(str(r[k]) for k in keys) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=50, help="episodes a sequence (acting)")
    ap.add_argument("--read-episodes", type=int, default=10,
                    help="episodes a mission (end-to-end, exact values)")
    ap.add_argument("--learned", nargs="*", default=[], metavar="RUN:D",
                    help="a train-values run and the distractors of the rooms to act in")
    ap.add_argument("--translators", nargs="*", default=[], metavar="DIR")
    ap.add_argument("--no-exact", action="store_true", help="leave out the exact values' rows")
    ap.add_argument("--limit", type=int, help="only the first LIMIT missions (a smoke test)")
    ap.add_argument("--out", default=os.path.join("benchmarks", "results", "sequences"))
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    acting = []
    for d in () if args.no_exact else (1, 4):
        acting += acting_rows("exact", ExactValues(), d, args.episodes, print, args.limit)
    for spec in args.learned:
        from goalgebra.values.dqn_run import load_run
        from goalgebra.values.qnets import LearnedValues

        run_dir, distractors = spec.rsplit(":", 1)
        run = load_run(run_dir)
        values = LearnedValues(run.learners, run.config.device)
        acting += acting_rows(f"learned ({os.path.basename(run_dir)})", values,
                              int(distractors), args.episodes, print, args.limit)
    reading = [reading_row(folder, args.read_episodes, print, args.limit)
               for folder in args.translators]
    write_csv(os.path.join(args.out, "acting.csv"), acting)
    write_csv(os.path.join(args.out, "reading.csv"), reading)
    storage.write_atomic(os.path.join(args.out, "SEQUENCES.md"),
                         "# Missions in time: the public set (sequences.sequence_evaluation)"
                         "\n\n## Acting\n\n"
                         + markdown(acting) + "\n## Reading\n\n" + markdown(reading))
    print(f"tables in {args.out}")


if __name__ == "__main__":
    main()
