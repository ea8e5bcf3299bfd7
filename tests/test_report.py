"""The report's numbers: transfer reductions, their intervals, and translation difficulty."""

import numpy as np
import pytest

from goalgebra.core.algebra import CONJUNCTIONS, kind_of
from goalgebra.experiments.report import (
    difficulty_by_type,
    difficulty_verdict,
    reduction,
    reduction_interval,
)


def test_reduction_and_its_interval_by_hand():
    first, later = np.array([10.0, 30.0]), np.array([5.0, 5.0])
    assert reduction(first, later) == pytest.approx(1 - 5 / 20)  # 75% fewer steps
    assert np.isnan(reduction(np.zeros(2), later))  # a free first task: undefined
    assert reduction_interval(np.array([8.0, 8.0]), np.array([2.0, 2.0])) == (0.75, 0.75)
    low, high = reduction_interval(np.array([10.0, 30.0, 20.0]), np.array([0.0, 10.0, 5.0]))
    assert low <= reduction(np.array([10.0, 30.0, 20.0]), np.array([0.0, 10.0, 5.0])) <= high


def test_the_interval_survives_resamples_with_a_free_first_task():
    """One trial of four solved task 1 at iteration 0: about 1 resample in 250 holds only it
    and has no reduction. The interval is over the others, quietly. By hand: every other
    resample's later/first ratio lies in [1, 3] (the pairs are 100->300 and 100->100, the
    free trial adds 0 to both), so its reduction lies in [-2, 0]."""
    import warnings

    first, later = np.array([0.0, 100.0, 100.0, 100.0]), np.array([0.0, 300.0, 100.0, 300.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        low, high = reduction_interval(first, later)
    assert -2.0 <= low <= reduction(first, later) <= high <= 0.0
    assert low < high


def runs(steps_of_type: dict[str, list[int]]) -> list[dict]:
    """Difficulty records: each task of a type learned alone once per listed step count."""
    out = []
    for task in CONJUNCTIONS:
        for trial, steps in enumerate(steps_of_type[kind_of(task)[1]]):
            out.append({"design": "paper", "task": task, "trial": trial, "max_steps": 300,
                        "first_right": None if steps is None else steps})
    return out


def test_difficulty_names_the_hardest_type_only_where_the_intervals_part():
    clear = difficulty_by_type(runs({"ball": [4, 6], "box": [20, None], "key": [5, 7]}))
    mean, low, high = clear["paper"]["box"]
    assert mean == pytest.approx((20 + 300) / 2)  # an unsolved run counts as the cap
    assert low < mean < high and clear["paper"]["ball"][0] == pytest.approx(5.0)
    assert difficulty_verdict(clear["paper"]) == "box tasks are the hardest, as the paper found"
    keys = difficulty_by_type(runs({"ball": [4, 6], "box": [5, 6], "key": [40, 50]}))
    assert difficulty_verdict(keys["paper"]).startswith("key tasks are the hardest, where")
    close = difficulty_by_type(runs({"ball": [4, 12], "box": [5, 13], "key": [3, 11]}))
    assert difficulty_verdict(close["paper"]).startswith("no type is clearly the hardest")


def test_difficulty_of_a_run_in_pieces_leaves_out_the_types_without_runs():
    import warnings

    partial = runs({"ball": [4, 6], "box": [], "key": [40, 50]})
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no mean of nothing
        types = difficulty_by_type(partial)["paper"]
    assert sorted(types) == ["ball", "key"]
    assert difficulty_verdict(types) == "no verdict yet: not every type has a run"
