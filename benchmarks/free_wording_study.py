"""Free wording (issue 36): each translator on the public set ``benchmarks/data/free_wording.csv``
(321 missions, 128 goal sets): read to the right goal set, refused, or read wrongly (and so
acted on), overall and by form; and whether a threshold on the readings' agreement (the share
of sampled readings with the likeliest one's goal set, the translator's estimate of being
right) could be calibrated to refuse the wrong readings.

    .venv/bin/python benchmarks/free_wording_study.py DIR... [--out benchmarks/results/free_wording]

Writes under --out: reading.csv (a row per translator), by_form.csv, missions.csv (a row per
translator and mission: the reading, its agreement, right or not, refused or not, what the
refusal named), calibration.csv and other_sets.csv (right, refused and wrong as ``follow``
acts, on BabyAI's wording, other wordings, synonyms, the 144 extended held-out missions and
the 80 missions in time). Calibration: the missions split by wording (a mission with its
colour and type words blanked; 87 wordings), even-numbered wordings to calibrate,
odd to test; on the calibration half the lowest agreement threshold at which at most 0.5% of
missions are read wrongly and acted on, then both halves at that threshold, and the
reliability of agreement in five bins (share right of the readings in each). Prints the
wrong readings.
"""

from __future__ import annotations

import argparse
import collections
import csv
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
os.environ.setdefault("HF_HUB_OFFLINE", "1")

from goalgebra import storage  # noqa: E402
from goalgebra.core.algebra import AlgebraError, goal_indices, goal_name, parse  # noqa: E402

SET = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "free_wording.csv")


def load_set(path: str = SET) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def outcome(translator, mission: str, truth: set[str]) -> tuple[str, str]:
    """("right" | "refused" | "wrong", the reading or the refusal)."""
    from goalgebra.translators.missions import TranslatorError

    try:
        translator.check_readable(mission)
        text, _ = translator.translate(mission)
        kinds = {goal_name(g) for g in goal_indices(parse(text))}
    except (TranslatorError, AlgebraError) as error:
        return "refused", str(error)
    if not kinds:
        return "refused", f"unsatisfiable reading {text!r}"
    return ("right" if kinds == truth else "wrong"), text


def reading_record(translator, mission: dict) -> dict:
    """What the translator makes of one mission, refusal or not: its likeliest reading,
    whether that is right, its agreement, and the current rule's outcome."""
    from goalgebra.translators.missions import TranslatorError

    truth = set(mission["truth"].split("; "))
    result, said = outcome(translator, mission["mission"], truth)
    try:
        text, _ = translator.translate(mission["mission"])
        right = {goal_name(g) for g in goal_indices(parse(text))} == truth
        agreement = translator.confidence(mission["mission"])
        doubt = untrained_doubt(translator, mission["mission"])
    except (TranslatorError, AlgebraError):
        text, right, agreement, doubt = "", False, 0.0, 1.0
    return {"form": mission["form"], "mission": mission["mission"], "truth": mission["truth"],
            "reading": text, "reading_right": right, "agreement": round(agreement, 4),
            "untrained_doubt": round(doubt, 6), "outcome": result,
            "refusal": said if result == "refused" else ""}


def other_sets(translator, limit: int | None = None) -> dict[str, collections.Counter]:
    """Outcomes on the sets read before free wording, as ``follow`` would act on them: BabyAI's
    18, the 54 in other wordings, the 14 with synonyms (``algebra.reading_sets``), the 144
    extended held-out (``algebra.extended_evaluation``) and the 80 missions in time
    (``sequences.sequence_evaluation``, each stage read after ``split_stages``)."""
    from goalgebra.core.algebra import NUM_GOALS, extended_evaluation, reading_sets
    from goalgebra.core.sequences import sequence_evaluation, sequence_masks, split_stages

    def kinds(task) -> set[str]:
        return {goal_name(g) for g in goal_indices(task)}
    sets = {name: [(m, [kinds(t)]) for m, t in zip(*pair, strict=True)]
            for name, pair in reading_sets().items()}
    sets["extended_held_out"] = [(m, [kinds(t)]) for *_, m, t in extended_evaluation()]
    sets["in_time"] = [(m, [{goal_name(g) for g in range(NUM_GOALS) if mask >> g & 1}
                            for mask in sequence_masks(t)]) for _, m, t in sequence_evaluation()]
    out = {}
    for name, missions in sets.items():
        counts = collections.Counter()
        for mission, truths in missions[:limit]:
            stages = split_stages(mission) if name == "in_time" else [mission]
            results = [outcome(translator, stage, truth)[0] if len(stages) == len(truths)
                       else "wrong" for stage, truth in zip(stages, truths, strict=False)]
            counts["refused" if "refused" in results else "wrong" if "wrong" in results
                   else "right"] += 1
        out[name] = counts
    return out


def untrained_doubt(translator, mission: str) -> float:
    """The largest ``doubts`` of a word no training mission held (0: none, or a translator that
    does not keep its trained words)."""
    untrained = translator.untrained_positions(mission) \
        if hasattr(translator, "untrained_positions") else []
    if not untrained:
        return 0.0
    doubts = translator.doubts(mission)
    return max(doubts[t] for t in untrained)


def calibrate_untrained(records: list[dict], templates: list[int], min_confidence: float,
                        wrong_cap: float = 0.005) -> tuple[float, list[dict]]:
    """The phrase translator's ``untrained_doubt`` as calibrated: with the agreement rule at
    ``min_confidence``, the largest threshold at which at most ``wrong_cap`` of the calibration
    half is read wrongly and acted on (a mission refused when its untrained doubt is at least
    the threshold); both halves at it."""
    def acted(half: list[dict], d: float) -> dict:
        on = [r for r in half if r["reading"] and r["agreement"] >= min_confidence
              and r["untrained_doubt"] < d]
        return {"missions": len(half),
                "right": round(sum(r["reading_right"] for r in on) / len(half), 4),
                "wrong_acted_on": round(sum(not r["reading_right"] for r in on) / len(half), 4)}
    halves = {"calibrate": [r for r, k in zip(records, templates, strict=True) if k % 2 == 0],
              "test": [r for r, k in zip(records, templates, strict=True) if k % 2 == 1]}
    candidates = sorted({r["untrained_doubt"] for r in halves["calibrate"]} | {1e-6, 1.01},
                        reverse=True)
    threshold = next(d for d in candidates
                     if acted(halves["calibrate"], d)["wrong_acted_on"] <= wrong_cap)
    return threshold, [{"half": h, "threshold": threshold, **acted(rs, threshold)}
                       for h, rs in halves.items()]


def calibration(records: list[dict], templates: list[int], wrong_cap: float = 0.005
                ) -> tuple[float, list[dict], list[dict]]:
    """(threshold, the two halves at it, reliability bins) as the module docstring says."""
    def acted(half: list[dict], t: float) -> dict:
        on = [r for r in half if r["agreement"] >= t and r["reading"]]
        return {"missions": len(half),
                "right": round(sum(r["reading_right"] for r in on) / len(half), 4),
                "wrong_acted_on": round(sum(not r["reading_right"] for r in on) / len(half), 4)}
    halves = {"calibrate": [r for r, k in zip(records, templates, strict=True) if k % 2 == 0],
              "test": [r for r, k in zip(records, templates, strict=True) if k % 2 == 1]}
    candidates = sorted({r["agreement"] for r in halves["calibrate"]} | {1.01})
    threshold = next(t for t in candidates
                     if acted(halves["calibrate"], t)["wrong_acted_on"] <= wrong_cap)
    split = [{"half": h, "threshold": threshold, **acted(rs, threshold)}
             for h, rs in halves.items()]
    bins = []
    for k in range(5):  # [0, 0.2), ..., [0.8, 1]; by index, as 0.4 + 0.2 > 0.6 in floats
        inside = [r for r in records if r["reading"] and min(int(r["agreement"] * 5), 4) == k]
        bins.append({"agreement": f"{k / 5:.1f}-{(k + 1) / 5:.1f}", "readings": len(inside),
                     "share_right": round(sum(r["reading_right"] for r in inside)
                                          / len(inside), 4) if inside else ""})
    return threshold, split, bins


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("translators", nargs="+", metavar="DIR")
    ap.add_argument("--out", default=os.path.join("benchmarks", "results", "free_wording"))
    ap.add_argument("--limit", type=int, help="only the first LIMIT missions (a smoke test)")
    args = ap.parse_args()
    from goalgebra.translators.models import translator_from
    from goalgebra.translators.reading import open_saved, reader_from

    rows, by_form, per_mission, calibrated, others = [], [], [], [], []
    missions = load_set()[:args.limit]
    templates = template_numbers(missions)
    for folder in args.translators:
        opened = open_saved(folder)
        reader = reader_from(*opened)  # a phrase translator read as `translate` reads it
        translator, meta = (reader, reader.meta) if reader else translator_from(*opened)
        counts, forms = collections.Counter(), collections.defaultdict(collections.Counter)
        records = [reading_record(translator, m) for m in missions]
        for r in records:
            counts[r["outcome"]] += 1
            forms[r["form"]][r["outcome"]] += 1
            if r["outcome"] == "wrong":
                print(f"  wrong ({folder}): {r['mission']!r} -> {r['reading']}")
        n = len(missions)
        rows.append({"translator": folder, "design": meta.get("config", {}).get("design", "?"),
                     "missions": n, **{k: round(counts[k] / n, 4)
                                       for k in ("right", "refused", "wrong")}})
        print(rows[-1])
        by_form += [{"translator": folder, "form": f, "missions": sum(c.values()),
                     **{k: c[k] for k in ("right", "refused", "wrong")}}
                    for f, c in forms.items()]
        per_mission += [{"translator": folder, **r} for r in records]
        for name, c in other_sets(translator, args.limit).items():
            others.append({"translator": folder, "set": name, "missions": sum(c.values()),
                           **{k: c[k] for k in ("right", "refused", "wrong")}})
            print(f"  {name}: " + ", ".join(f"{k} {c[k]}" for k in ("right", "refused", "wrong")))
        threshold, split, bins = calibration(records, templates)
        calibrated += [{"translator": folder, "table": "split", **{k: row.get(k, "") for k in (
            "half", "threshold", "missions", "right", "wrong_acted_on")}} for row in split]
        calibrated += [{"translator": folder, "table": "reliability", "half": b["agreement"],
                        "missions": b["readings"], "right": b["share_right"]} for b in bins]
        print(f"  calibrated threshold {threshold:.3f}: " + "; ".join(
            f"{row['half']} right {row['right']:.3f}, wrong acted on {row['wrong_acted_on']:.3f}"
            for row in split))
        if getattr(translator, "trained_words", None) is not None:
            doubt, split = calibrate_untrained(records, templates, translator.min_confidence)
            calibrated += [{"translator": folder, "table": "untrained doubt", **{
                k: row.get(k, "") for k in ("half", "threshold", "missions", "right",
                                            "wrong_acted_on")}} for row in split]
            print(f"  untrained doubt calibrated at {doubt:.4f} (agreement >= "
                  f"{translator.min_confidence}): " + "; ".join(
                      f"{row['half']} right {row['right']:.3f}, wrong acted on "
                      f"{row['wrong_acted_on']:.3f}" for row in split))
    os.makedirs(args.out, exist_ok=True)
    for name, table in (("reading.csv", rows), ("by_form.csv", by_form),
                        ("missions.csv", per_mission), ("calibration.csv", calibrated),
                        ("other_sets.csv", others)):
        storage.write_with(os.path.join(args.out, name), lambda tmp, t=table: _csv(tmp, t))


def template_numbers(missions: list[dict]) -> list[int]:
    """Each mission's wording, numbered in order of first appearance: its form and its words
    with those of ``COLORS`` and ``TYPES`` blanked, so that missions that differ only in the
    colours and types they name fall in one half of the calibration split."""
    from goalgebra.core.algebra import COLORS, TYPES

    blank = set(COLORS) | set(TYPES)
    numbers: dict[tuple[str, str], int] = {}
    out = []
    for m in missions:
        shape = " ".join("_" if w in blank else w for w in m["mission"].lower().split())
        out.append(numbers.setdefault((m["form"], shape), len(numbers)))
    return out


def _csv(tmp: str, rows: list[dict]) -> None:
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(dict.fromkeys(k for r in rows for k in r)))
        writer.writeheader()
        writer.writerows(rows)


if __name__ == "__main__":
    main()
