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


def test_the_refusal_threshold_is_calibrated_on_one_half_and_reported_on_the_other():
    """Ten readings worked by hand: on the calibration half (even wordings) the wrong readings
    have agreement 0.9 and 0.6, so the lowest threshold with none acted on is the next
    agreement of that half above 0.9, 0.95; on the test half, at 0.95, one right reading of
    five is acted on and the wrong one at 0.97 is too."""
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from free_wording_study import calibration

    def rec(agreement, right):
        return {"reading": "pickup_red", "agreement": agreement, "reading_right": right}
    records = [rec(0.99, True), rec(0.9, False), rec(0.95, True), rec(0.6, False),
               rec(0.5, True),  # calibration half: wordings 0, 2, 4, 6, 8
               rec(0.97, False), rec(0.99, True), rec(0.8, True), rec(0.3, True),
               rec(0.94, True)]  # test half: wordings 1, 3, 5, 7, 9
    wordings = [0, 2, 4, 6, 8, 1, 3, 5, 7, 9]
    threshold, split, bins = calibration(records, wordings)
    assert threshold == 0.95
    assert split == [{"half": "calibrate", "threshold": 0.95, "missions": 5, "right": 0.4,
                      "wrong_acted_on": 0.0},
                     {"half": "test", "threshold": 0.95, "missions": 5, "right": 0.2,
                      "wrong_acted_on": 0.2}]
    assert [b["readings"] for b in bins] == [0, 1, 1, 1, 7]  # 0.3 | 0.5 | 0.6 | 0.8 and up
    assert bins[4]["share_right"] == round(5 / 7, 4)  # 0.9 and 0.97 wrong
