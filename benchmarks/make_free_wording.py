"""Write the public evaluation set of free wordings (issue 36): benchmarks/data/free_wording.csv.

Missions as people write them, from templates written without looking at ``algebra.describe``
or any translator's grammar: exclusion words (except, but, other than, apart from, non-, not
... one), relative clauses (that is, which is, that isn't), "either ... or", "neither ...
nor", nouns for any object (thing, object, item, something, anything), the colour after the
noun, politeness and filler, casing and punctuation. Each template states its meaning as
colours x types (less excluded ones); the truth is that set of kinds, computed here, not read
back by any parser. Fixed: one generator seeded 36. Never used for training.

    .venv/bin/python benchmarks/make_free_wording.py
"""

from __future__ import annotations

import argparse
import csv
import io
import os

import numpy as np

COLORS = ("red", "blue", "green", "grey", "purple", "yellow")
TYPES = ("box", "ball", "key")
OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "free_wording.csv")


def kinds(colors=COLORS, types=TYPES, not_colors=(), not_types=()) -> set[str]:
    return {f"{c} {t}" for c in colors for t in types
            if c not in not_colors and t not in not_types}


# form -> (slots, templates, meaning): slots c/x/y colours, t/u types (distinct within a mission)
FORMS = {
    "colour and type": ("ct", [
        "pick up the {c} {t}", "grab a {t} that is {c}", "get the {t} which is {c}",
        "please pick up the {c} {t}", "Could you fetch me a {c} {t}?",
        "I want the {t}, the {c} one", "PICK UP THE {C} {T}!", "pick up a {t} in {c}",
        "go and get the {c} {t}, thanks", "pick up one {c} {t}"],
        lambda s: kinds((s["c"],), (s["t"],))),
    "colour only": ("c", [
        "pick up anything {c}", "pick up something {c}", "pick up any {c} item",
        "pick up an object that is {c}", "grab a {c} thing", "fetch whatever is {c}",
        "Pick up a {c} object, please."],
        lambda s: kinds((s["c"],))),
    "type only": ("t", [
        "pick up a {t}", "pick up any {t}", "get me a {t} of any colour",
        "pick up a {t}, any colour will do", "Grab a {t}!"],
        lambda s: kinds(types=(s["t"],))),
    "type but not a colour": ("tx", [
        "pick up a {t} that is not {x}", "pick up any {t} except a {x} one",
        "pick up a {t} but not a {x} one", "pick up a {t} other than the {x} one",
        "pick up a non-{x} {t}", "pick up a {t} which isn't {x}",
        "pick up a {t} apart from a {x} one", "pick up a {t}, just not a {x} one",
        "Please grab any {t} that isn't {x}.", "pick up a {t} that is any colour but {x}"],
        lambda s: kinds(types=(s["t"],), not_colors=(s["x"],))),
    "type but not two colours": ("txy", [
        "pick up a {t} that is neither {x} nor {y}", "pick up any {t} except {x} or {y} ones",
        "pick up a {t} that is not {x} or {y}", "pick up a {t} other than a {x} or {y} one"],
        lambda s: kinds(types=(s["t"],), not_colors=(s["x"], s["y"]))),
    "colour but not a type": ("cu", [
        "pick up a {c} object that is not a {u}", "pick up anything {c} except a {u}",
        "pick up a {c} thing but not a {u}", "pick up a {c} item other than a {u}",
        "pick up something {c} that isn't a {u}", "pick up a {c} non-{u} object"],
        lambda s: kinds((s["c"],), not_types=(s["u"],))),
    "anything but a type": ("u", [
        "pick up anything except a {u}", "pick up something that is not a {u}",
        "pick up any object other than a {u}", "pick up a non-{u} object",
        "pick up anything but a {u}", "pick up an item that isn't a {u}"],
        lambda s: kinds(not_types=(s["u"],))),
    "either of two kinds": ("ctxu", [
        "pick up either the {c} {t} or the {x} {u}", "pick up the {c} {t} or the {x} {u}",
        "get a {c} {t} or a {x} {u}, please", "pick up a {t} that is {c} or a {u} that is {x}"],
        lambda s: kinds((s["c"],), (s["t"],)) | kinds((s["x"],), (s["u"],))),
    "a type in either colour": ("txy", [
        "pick up a {t} that is {x} or {y}", "pick up either a {x} or a {y} {t}",
        "pick up a {x} or {y} {t}", "pick up a {t} which is either {x} or {y}"],
        lambda s: kinds((s["x"], s["y"]), (s["t"],))),
    "either type": ("tu", [
        "pick up a {t} or a {u}", "pick up either a {t} or a {u}",
        "grab any {t} or {u}", "pick up something that is a {t} or a {u}"],
        lambda s: kinds(types=(s["t"], s["u"]))),
    "neither type": ("tu", [
        "pick up something that is neither a {t} nor a {u}",
        "pick up an object that is not a {t} or a {u}",
        "pick up anything except a {t} or a {u}"],
        lambda s: kinds(not_types=(s["t"], s["u"]))),
}


def draw_slots(rng, slots: str) -> dict:
    colours = list(rng.permutation(COLORS))
    types = list(rng.permutation(TYPES))
    out = {}
    for name in slots:
        out[name] = colours.pop() if name in "cxy" else types.pop()
    return out


def missions() -> list[tuple[str, str, str]]:
    """(form, mission, truth) rows; truth: the kinds, sorted, joined by '; '."""
    rng = np.random.default_rng(36)
    rows, seen = [], set()
    for form, (slots, templates, meaning) in FORMS.items():
        for template in templates:
            for _ in range(7):  # each template up to 7 times, on drawn colours and types
                s = draw_slots(rng, slots)
                mission = template.format(**s, **{k.upper(): v.upper() for k, v in s.items()})
                if mission not in seen:  # a form of few slots has few missions
                    seen.add(mission)
                    rows.append((form, mission, "; ".join(sorted(meaning(s)))))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=OUT, help=f"the CSV file (default: {OUT})")
    out = ap.parse_args().out
    rows = missions()
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["form", "mission", "truth"])
    writer.writerows(rows)
    tmp = out + ".tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(buffer.getvalue())
    os.replace(tmp, out)
    print(f"{len(rows)} missions, {len({t for *_, t in rows})} goal sets -> {out}")


if __name__ == "__main__":
    main()
