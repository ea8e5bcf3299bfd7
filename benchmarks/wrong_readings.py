"""What a series' wrong readings are: after task k, each of the 18 missions not trained yet
sorted by what its greedy expression got right (from the ``readings`` a trial's record keeps).

    .venv/bin/python benchmarks/wrong_readings.py runs/control/denoise-reinforce-logic [--after 1]

Classes, first match: ``right`` (the goal set is the mission's); ``last task's`` (the
expression of the task trained last: the new mission read as the old one); ``colour right``
/ ``type right`` (a conjunction of one colour and one type, one of the two the mission's);
``invalid`` (no expression); ``other``. The colour/type split tells a model that copies one
word of the mission from one that maps every mission to what it was last rewarded for.
"""

from __future__ import annotations

import argparse
import collections
import json
import os

from goalgebra.core.algebra import (
    CONJUNCTIONS,
    AlgebraError,
    equivalent,
    goal_indices,
    kind_of,
    parse,
)

CLASSES = ("right", "last task's", "colour right", "type right", "invalid", "other")


def kind_read(text: str) -> tuple[str, str] | None:
    """(colour, type) of an expression that accepts exactly one kind of object, else None."""
    try:
        goals = goal_indices(parse(text))
    except AlgebraError:
        return None
    return kind_of(CONJUNCTIONS[goals[0]]) if len(goals) == 1 else None


def classify(text: str, truth: str, last: str | None) -> str:
    try:
        expr = parse(text)
    except AlgebraError:
        return "invalid"
    if equivalent(expr, truth):
        return "right"
    if last is not None and equivalent(expr, last):
        return "last task's"
    read, (colour, type_) = kind_read(text), kind_of(truth)
    if read is not None and read[0] == colour:
        return "colour right"
    if read is not None and read[1] == type_:
        return "type right"
    return "other"


def counts(records: list[dict], after: int) -> collections.Counter:
    """Classes of the untrained missions' readings after task ``after`` (0: before any)."""
    out: collections.Counter = collections.Counter()
    for record in records:
        if len(record.get("readings", [])) <= after:
            continue
        trained = set(record["order"][:after])
        last = record["order"][after - 1] if after else None
        for text, truth in zip(record["readings"][after], CONJUNCTIONS, strict=True):
            if truth not in trained:
                out[classify(text, truth, last)] += 1
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", help="serial or control arm folders")
    parser.add_argument("--after", type=int, nargs="+", default=[0, 1, 2],
                        help="tasks trained before the reading")
    args = parser.parse_args()
    print("| folder | after task | trials | " + " | ".join(CLASSES) + " |")
    print("|---|---:|---:|" + "---:|" * len(CLASSES))
    for folder in args.folders:
        with open(os.path.join(folder, "trials.jsonl")) as f:
            records = [json.loads(line) for line in f if line.strip()]
        for after in args.after:
            c = counts(records, after)
            total = sum(c.values())
            if not total:
                continue
            trials = sum(len(r.get("readings", [])) > after for r in records)
            print(f"| {os.path.basename(folder.rstrip('/'))} | {after} | {trials} | "
                  + " | ".join(f"{c[k] / total:.0%}" for k in CLASSES) + " |")


if __name__ == "__main__":
    main()
