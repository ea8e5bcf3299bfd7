import numpy as np
import pytest
from hypothesis import given, settings

from goalgebra.core.algebra import CONJUNCTIONS, EXTENDED, PRIMITIVES, goal_mask, to_text
from goalgebra.core.rollout import RoomBatch, evaluate
from goalgebra.values.compose import ComposedPolicy
from goalgebra.values.exact import ExactValues
from tests.conftest import expressions

EXACT = ExactValues()


def exact_policy(task):
    return ComposedPolicy(EXACT, task)


@pytest.mark.parametrize("num_distractors", [1, 4])
def test_exact_composition_solves_all_18_conjunctions(num_distractors):
    report = evaluate(exact_policy, CONJUNCTIONS, episodes=200, seed=0,
                      num_distractors=num_distractors)
    assert len(report["tasks"]) == 18
    for task, result in report["tasks"].items():
        assert result["episodes"] == 200
        assert result["success"] == 1.0, task
        assert 1 <= result["mean_steps"] < 10
    assert report["mean_success"] == 1.0


def test_exact_composition_solves_primitives_and_extended_tasks():
    report = evaluate(exact_policy, PRIMITIVES + EXTENDED, episodes=100, seed=1, num_distractors=4)
    assert all(r["success"] == 1.0 for r in report["tasks"].values()), report


BATCH = RoomBatch(16, num_distractors=4)


@settings(max_examples=40)
@given(expressions)
def test_exact_composition_solves_any_satisfiable_expression(expr):
    if goal_mask(expr) == 0:
        return
    episodes = BATCH.run(exact_policy(expr), expr, episodes=16, seed=7)
    assert all(e.success for e in episodes), to_text(expr)


def test_rollouts_are_reproducible_and_policy_independent_in_layout():
    a = RoomBatch(8).run(exact_policy("pickup_ball"), "pickup_ball", episodes=20, seed=3)
    b = RoomBatch(5).run(exact_policy("pickup_ball"), "pickup_ball", episodes=20, seed=3)
    assert a == b  # the number of rooms stepped together does not change the episodes

    def turn_left(obs, present):
        return np.zeros(len(obs), dtype=np.int64)

    c = RoomBatch(8).run(turn_left, "pickup_ball", episodes=20, seed=3)
    assert [e.seed for e in c] == [e.seed for e in a]
    assert all(not e.success and e.steps == 50 and e.goal == -1 for e in c)
