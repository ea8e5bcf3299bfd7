"""The public free-wording set (issue 36): its ground truth against oracles independent of
the script that wrote it."""

import csv
from pathlib import Path

from goalgebra.core.algebra import AlgebraError, goal_indices, goal_name, parse_mission

ROOT = Path(__file__).resolve().parents[1]
SET = ROOT / "benchmarks" / "data" / "free_wording.csv"


def rows() -> list[dict]:
    with open(SET, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def test_the_set_is_large_and_varied():
    missions = rows()
    assert len(missions) >= 300 and len({r["truth"] for r in missions}) >= 60
    assert len({r["mission"] for r in missions}) == len(missions)
    words = " ".join(r["mission"].lower() for r in missions)
    for marker in ("except", " but ", "other than", "apart from", "non-", "not a", "that is",
                   "which is", "isn't", "either", "neither", "thing", "object", "item",
                   "something", "anything", "please", "!", "?"):
        assert marker in words, marker
    # (that the file is what benchmarks/make_free_wording.py writes: test_benchmarks)


BY_HAND = {  # missions of the set, their goal sets worked out by reading them
    "pick up anything except a box": {f"{c} {t}" for c in
                                      ("red", "blue", "green", "grey", "purple", "yellow")
                                      for t in ("ball", "key")},
    "I want the ball, the yellow one": {"yellow ball"},
    "pick up a green non-key object": {"green ball", "green box"},
    "pick up something red that isn't a key": {"red ball", "red box"},
}


def test_a_sample_matches_goal_sets_worked_out_by_hand():
    truth = {r["mission"]: set(r["truth"].split("; ")) for r in rows()}
    for mission, kinds in BY_HAND.items():
        assert truth[mission] == kinds, mission
    either = [r for r in rows() if r["mission"].startswith("pick up either the ")]
    assert either  # "either the red ball or the blue key": two kinds
    for r in either:
        words = r["mission"].split()
        assert set(r["truth"].split("; ")) == {f"{words[4]} {words[5]}",
                                               f"{words[8]} {words[9]}"}


def test_what_the_mission_grammar_reads_agrees_with_the_truth():
    read = 0
    for r in rows():
        try:
            expr = parse_mission(r["mission"])
        except AlgebraError:
            continue
        read += 1
        assert {goal_name(g) for g in goal_indices(expr)} == set(r["truth"].split("; ")), r
    assert read >= 20
