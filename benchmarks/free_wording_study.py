"""Free wording (issue 36): each translator on the public set ``benchmarks/data/free_wording.csv``
(321 missions, 128 goal sets): read to the right goal set, refused, or read wrongly (and so
acted on), overall and by form.

    .venv/bin/python benchmarks/free_wording_study.py DIR... [--out benchmarks/results/free_wording]

Writes reading.csv (a row per translator) and by_form.csv under --out; prints the wrong readings.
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
    from goalgebra.translators.decoding import TranslatorError

    try:
        translator.check_readable(mission)
        text, _ = translator.translate(mission)
        kinds = {goal_name(g) for g in goal_indices(parse(text))}
    except (TranslatorError, AlgebraError) as error:
        return "refused", str(error)
    if not kinds:
        return "refused", f"unsatisfiable reading {text!r}"
    return ("right" if kinds == truth else "wrong"), text


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("translators", nargs="+", metavar="DIR")
    ap.add_argument("--out", default=os.path.join("benchmarks", "results", "free_wording"))
    ap.add_argument("--limit", type=int, help="only the first LIMIT missions (a smoke test)")
    args = ap.parse_args()
    from goalgebra.translators.models import load_translator

    rows, by_form = [], []
    missions = load_set()[:args.limit]
    for folder in args.translators:
        translator, meta = load_translator(folder, for_reading=True)
        counts, forms = collections.Counter(), collections.defaultdict(collections.Counter)
        for m in missions:
            result, text = outcome(translator, m["mission"], set(m["truth"].split("; ")))
            counts[result] += 1
            forms[m["form"]][result] += 1
            if result == "wrong":
                print(f"  wrong ({folder}): {m['mission']!r} -> {text}")
        n = len(missions)
        rows.append({"translator": folder, "design": meta.get("config", {}).get("design", "?"),
                     "missions": n, **{k: round(counts[k] / n, 4)
                                       for k in ("right", "refused", "wrong")}})
        print(rows[-1])
        by_form += [{"translator": folder, "form": f, "missions": sum(c.values()),
                     **{k: c[k] for k in ("right", "refused", "wrong")}}
                    for f, c in forms.items()]
    os.makedirs(args.out, exist_ok=True)
    for name, table in (("reading.csv", rows), ("by_form.csv", by_form)):
        storage.write_with(os.path.join(args.out, name), lambda tmp, t=table: _csv(tmp, t))


def _csv(tmp: str, rows: list[dict]) -> None:
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


if __name__ == "__main__":
    main()
