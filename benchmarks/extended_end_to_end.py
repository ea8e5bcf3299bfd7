"""The held-out extended missions end to end: a saved translator reads each mission of
``algebra.extended_evaluation``, and the composed policy of what it read acts in rooms of the
true task, once with learned value functions and once with exact ones (the upper bound); also
the true expression with both, so that reading and acting are told apart.

    .venv/bin/python benchmarks/extended_end_to_end.py --model runs/ext/trial-0 \
        --run runs/values/d1-s0 --episodes 50 --out runs/extended_end_to_end.json
"""

from __future__ import annotations

import argparse
import collections
import json

from goalgebra import storage
from goalgebra.core.algebra import AlgebraError, equivalent, extended_evaluation, parse
from goalgebra.core.rollout import RoomBatch
from goalgebra.translators.missions import TranslatorError
from goalgebra.translators.models import load_translator
from goalgebra.values.compose import ComposedPolicy
from goalgebra.values.dqn_run import values_of


def success(values, rooms: RoomBatch, text: str, truth: str, episodes: int, seed: int) -> float:
    try:
        expr = parse(text)
    except AlgebraError:
        return 0.0
    return sum(e.success for e in rooms.run(ComposedPolicy(values, expr), truth, episodes,
                                            seed)) / episodes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", required=True, help="a saved translator")
    ap.add_argument("--run", required=True, help="a train-values run (learned values)")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--distractors", type=int, default=1)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    translator, _ = load_translator(args.model)
    policies = {"learned": values_of(args.run), "exact": values_of("exact")}
    rooms = RoomBatch(num_distractors=args.distractors)
    rows = []
    for k, (form, wording, mission, truth) in enumerate(extended_evaluation()):
        text, _ = translator.translate(mission)
        row = {"form": form, "wording": wording, "mission": mission, "truth": truth,
               "read": text, "right": equivalent(parse(text), truth),
               "confidence": translator.confidence(mission)}
        try:  # what follow would do: act, or refuse
            translator.check_readable(mission)
            row["followed"] = True
        except TranslatorError:
            row["followed"] = False
        for name, values in policies.items():  # the same rooms (seed) for all four
            row[f"{name}_read"] = success(values, rooms, text, truth, args.episodes, k)
            row[f"{name}_truth"] = success(values, rooms, truth, truth, args.episodes, k)
        rows.append(row)
    by = collections.defaultdict(list)
    for r in rows:
        by[r["form"]].append(r)
        by["all"].append(r)
    summary = {form: {key: round(sum(r[key] for r in rs) / len(rs), 4)
                      for key in ("right", "followed", "learned_read", "exact_read",
                                  "learned_truth", "exact_truth")}
               for form, rs in by.items()}
    for s in summary.values():
        s["learned_over_exact"] = round(s["learned_read"] / s["exact_read"], 4)
    storage.write_atomic(args.out, json.dumps({"args": vars(args), "summary": summary,
                                               "missions": rows}, indent=1) + "\n")
    for form, s in summary.items():
        print(f"{form:20s} read right {s['right']:.3f}  followed {s['followed']:.3f}  "
              f"learned {s['learned_read']:.3f}  exact {s['exact_read']:.3f}  "
              f"ratio {s['learned_over_exact']:.3f}  (true expression: learned "
              f"{s['learned_truth']:.3f}, exact {s['exact_truth']:.3f})")


if __name__ == "__main__":
    main()
