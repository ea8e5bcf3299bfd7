"""What a series' wrong readings are: after task k, each of the 18 missions not trained yet
sorted by what its greedy expression got right, and the mission of task k itself, just solved
(from the ``readings`` a trial's record keeps).

    .venv/bin/python benchmarks/wrong_readings.py runs/control/denoise-reinforce-logic \
        [--after 1] [--trained] [--solved] [--pooled]

Classes, first match: ``right`` (the goal set is the mission's); ``as the last task`` (the
expression the task trained last is read as now: every mission read as that one); ``colour
alone`` / ``type alone`` (the mission's colour or type and nothing else, which the solved check's
rollouts can pass: another object of that colour or type is rare in the room); ``one word``
(one kind of object, of the mission's colour or type but not both); ``invalid``; ``other``. The
split tells a model that copies words of the mission from one that maps every mission to what
it was last rewarded for. ``--trained``: only the trials whose task k took steps (one read at
step 0 trained nothing, so its readings after it are the ones before it). ``--solved``: a task's
own reading only where the task was solved; ``--pooled``: one row of each kind over every
``--after`` given (e.g. ``--after $(seq 1 18) --solved --pooled``: how every solved task was read).
"""

from __future__ import annotations

import argparse
import collections
import json
import os

from goalgebra.core.algebra import CONJUNCTIONS, AlgebraError, goal_indices, kind_of, parse

CLASSES = ("right", "as the last task", "colour alone", "type alone", "one word", "invalid",
           "other")


def classify(text: str, truth: str, last: str | None) -> str:
    """``text``'s class as a reading of ``truth`` (a conjunction), ``last``: the reading of the
    task trained last."""
    goals = _goal_set(text)
    if goals is None:
        return "invalid"
    if goals == set(goal_indices(truth)):
        return "right"
    if last is not None and goals == _goal_set(last):
        return "as the last task"
    colour, type_ = kind_of(truth)
    if goals == set(goal_indices(f"pickup_{colour}")):
        return "colour alone"
    if goals == set(goal_indices(f"pickup_{type_}")):
        return "type alone"
    if len(goals) == 1:
        read = kind_of(CONJUNCTIONS[next(iter(goals))])
        if (read[0] == colour) != (read[1] == type_):
            return "one word"
    return "other"


def _goal_set(text: str) -> set[int] | None:
    try:
        return set(goal_indices(parse(text)))
    except AlgebraError:
        return None


def counts(records: list[dict], after: int, own: bool = False, solved: bool = False
           ) -> collections.Counter:
    """Classes of the untrained missions' readings after task ``after`` (0: before any), or
    (``own``) of the mission of task ``after`` itself (``solved``: only where it was solved)."""
    out: collections.Counter = collections.Counter()
    for record in records:
        if len(record.get("readings", [])) <= after or (own and not after):
            continue
        if own and solved and not record["solved"][after - 1]:
            continue
        trained = set(record["order"][:after])
        texts = record["readings"][after]
        last = texts[CONJUNCTIONS.index(record["order"][after - 1])] if after else None
        for text, truth in zip(texts, CONJUNCTIONS, strict=True):
            if own and truth == record["order"][after - 1]:
                out[classify(text, truth, None)] += 1
            elif not own and truth not in trained:
                out[classify(text, truth, last)] += 1
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", help="serial or control arm folders")
    parser.add_argument("--after", type=int, nargs="+", default=[0, 1, 2],
                        help="tasks trained before the reading")
    parser.add_argument("--trained", action="store_true",
                        help="only trials whose task k took steps (was trained on)")
    parser.add_argument("--solved", action="store_true",
                        help="a task's own reading only where the task was solved")
    parser.add_argument("--pooled", action="store_true",
                        help="one row of each kind over all the --after values")
    args = parser.parse_args()
    for folder in args.folders:
        if not os.path.isfile(os.path.join(folder, "trials.jsonl")):
            parser.error(f"{folder} holds no trials.jsonl: name an arm's folder "
                         "(e.g. runs/control/denoise-reinforce-logic)")
    print("| folder | after task | missions | trials | " + " | ".join(CLASSES) + " |")
    print("|---|---:|---|---:|" + "---:|" * len(CLASSES))
    for folder in args.folders:
        with open(os.path.join(folder, "trials.jsonl")) as f:
            records = [json.loads(line) for line in f if line.strip()]
        groups = [args.after] if args.pooled else [[after] for after in args.after]
        for afters in groups:
            for own in (False, True):
                c: collections.Counter = collections.Counter()
                trials = 0  # the most trials any one of these readings had
                for after in afters:
                    kept = [r for r in records if not (args.trained and after and
                                                       r["steps"][after - 1] == 0)]
                    c += counts(kept, after, own, args.solved)
                    trials = max(trials, sum(len(r.get("readings", [])) > after for r in kept))
                total = sum(c.values())
                if not total:
                    continue
                label = f"{min(afters)}-{max(afters)}" if len(afters) > 1 else afters[0]
                shares = " | ".join(f"{c[k] / total:.0%}" for k in CLASSES)
                print(f"| {os.path.basename(folder.rstrip('/'))} | {label} | "
                      f"{'its own' if own else 'untrained'} | {trials} | {shares} |")


if __name__ == "__main__":
    main()
