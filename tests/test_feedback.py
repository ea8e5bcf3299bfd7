"""Rewards for translations; the values are the paper's, written here, not read from the code."""

import pytest

from goalgebra.core.rollout import Episode, RoomBatch
from goalgebra.translators.feedback import env_reward, logic_reward
from goalgebra.translators.finetune import FinetuneConfig, step_rewards
from goalgebra.values.compose import ComposedPolicy
from goalgebra.values.exact import ExactValues

TRUTH = "pickup_red and pickup_ball"


def test_logic_reward_is_plus_one_for_the_goal_set_and_minus_one_otherwise():
    assert logic_reward("pickup_ball and pickup_red", TRUTH) == 1.0
    assert logic_reward("pickup_red and not pickup_box and not pickup_key", TRUTH) == 1.0
    assert logic_reward("pickup_red", TRUTH) == -1.0  # a strict superset is wrong
    assert logic_reward("pickup_red and", TRUTH) == -1.0  # invalid
    assert logic_reward("", TRUTH) == -1.0


class FixedRooms:
    """Rollouts of which exactly ``wins`` succeed."""

    def __init__(self, wins):
        self.wins = wins

    def run_jobs(self, act, tasks, episodes, seed=0):
        return [[Episode(i, i < self.wins, 5, 0) for i in range(episodes)] for _ in tasks]


@pytest.mark.parametrize("wins, expected", [(10, 1.0), (0, -2.0), (7, (7 - 2 * 3) / 10)])
def test_env_reward_is_the_mean_of_plus_one_per_success_and_minus_two_per_failure(wins,
                                                                                  expected):
    assert env_reward("pickup_red", TRUTH, ExactValues(), FixedRooms(wins), 10) == \
        pytest.approx(expected)
    assert env_reward("and and", TRUTH, ExactValues(), FixedRooms(wins), 10) == -1.0


def test_env_reward_rolls_the_expression_out_in_rooms_of_the_true_task():
    rooms, exact = RoomBatch(10), ExactValues()
    assert env_reward(TRUTH, TRUTH, exact, rooms, 10) == 1.0  # the exact policy: every time
    episodes = rooms.run(ComposedPolicy(exact, "pickup_red"), TRUTH, 10, seed=0)
    wins = sum(e.success for e in episodes)
    assert env_reward("pickup_red", TRUTH, exact, rooms, 10, seed=0) == \
        pytest.approx((wins - 2 * (10 - wins)) / 10)


def test_env_rewards_share_their_rooms_within_a_step():
    config = FinetuneConfig(feedback="env", rollouts=20)
    texts = [TRUTH, "pickup_red", "pickup_red", "pickup_ball"]
    rewards = step_rewards(texts, TRUTH, ExactValues(), config, RoomBatch(20), seed=5)
    assert rewards[0] == 1.0 and rewards[1] == rewards[2]  # same rooms: same reward
    assert all(r <= rewards[0] for r in rewards)  # partial expressions never beat the truth


def test_env_rewards_of_a_step_rolled_out_together_are_each_texts_own_rollouts():
    """All the samples of a step in one batch (``env_rewards``) score as each would alone in
    minigrid's own env, episode by episode in the same seeded rooms (the oracle: ``act_out``
    on ``PickUpObjEnv``, one room at a time)."""
    from goalgebra.core.env import PickUpObjEnv
    from goalgebra.core.rollout import episode_seed
    from goalgebra.translators.feedback import env_rewards
    from goalgebra.values.compose import act_out

    exact, episodes, seed = ExactValues(), 12, 3
    texts = ["pickup_red", TRUTH, "and", "pickup_key or pickup_red", "not pickup_ball",
             "pickup_red"]
    together = env_rewards(texts, TRUTH, exact, RoomBatch(30), episodes, seed)
    env = PickUpObjEnv(task=TRUTH)
    for text, reward in zip(texts, together, strict=True):
        if text == "and":
            assert reward == -1.0
            continue
        policy = ComposedPolicy(exact, text)
        wins = sum(act_out(policy, env, episode_seed(seed, i))["success"]
                   for i in range(episodes))
        assert reward == pytest.approx((wins - 2 * (episodes - wins)) / episodes), text
    assert len(set(together)) >= 3  # the texts differ in what they score
