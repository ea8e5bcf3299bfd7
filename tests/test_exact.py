"""Exact values against value iteration on the real environment's transitions, and the laws of
the Boolean task algebra on them."""

import copy

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from goalgebra.core.algebra import GOALS, NUM_GOALS, VALUE_FUNCTIONS, And, Not, Or, Prim, goal_mask
from goalgebra.core.env import NUM_ACTIONS, PAPER_REWARDS, PickUpObjEnv, Rewards
from goalgebra.values.compose import ComposedPolicy, compose, greedy_actions
from goalgebra.values.exact import ExactValues
from tests.conftest import DoneIsBest, expressions


def value_iteration(env: PickUpObjEnv, task_rewards: np.ndarray, rewards: Rewards):
    """Qbar[x, y, dir, g, a] by value iteration over transitions observed by stepping copies of
    the environment itself."""
    w, h = env.width, env.height
    start = (tuple(env.agent_pos), env.agent_dir)
    free = [(x, y) for x in range(w) for y in range(h) if env.grid.get(x, y) is None]
    states = [(x, y, d) for x, y in free for d in range(4)]
    index = {s: i for i, s in enumerate(states)}
    nxt = np.zeros((len(states), NUM_ACTIONS), dtype=int)
    picked = np.full((len(states), NUM_ACTIONS), -1)
    for i, (x, y, d) in enumerate(states):
        for a in range(NUM_ACTIONS):
            e = copy.deepcopy(env)
            e.agent_pos, e.agent_dir = (x, y), d
            _, _, terminated, _, info = e.step(a)
            if terminated:
                picked[i, a] = info["goal"]
            else:
                nxt[i, a] = index[(*e.agent_pos, e.agent_dir)]
    env.agent_pos, env.agent_dir = start
    v = np.full((NUM_GOALS, len(states)), -1e4)
    g = np.arange(NUM_GOALS)[:, None, None]
    terminal = np.where(picked[None] == g, task_rewards[:, None, None], rewards.rbar_min)
    for _ in range(500):
        q = np.where(picked[None] >= 0, terminal, rewards.step + rewards.gamma * v[:, nxt])
        new = q.max(axis=2)
        if np.allclose(new, v, atol=1e-12, rtol=0):
            break
        v = new
    out = np.full((w, h, 4, NUM_GOALS, NUM_ACTIONS), np.nan)
    for i, (x, y, d) in enumerate(states):
        out[x, y, d] = q[:, i]
    return out


@pytest.mark.parametrize("rewards", [PAPER_REWARDS, Rewards(rbar_min=-2.0),
                                     Rewards(gamma=0.95), Rewards(gamma=0.9, rbar_min=-5.0)])
@pytest.mark.parametrize("num_distractors, seed", [(1, 0), (4, 1), (4, 2)])
def test_exact_values_match_value_iteration(rewards, num_distractors, seed):
    env = PickUpObjEnv(num_distractors=num_distractors, rewards=rewards)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    task_rewards = np.where(rng.random(NUM_GOALS) < 0.4, rewards.success, rewards.failure)
    reference = value_iteration(env, task_rewards, rewards)
    exact = ExactValues(rewards)
    checked = 0
    for x in range(env.width):
        for y in range(env.height):
            for d in range(4):
                if np.isnan(reference[x, y, d]).any():
                    continue
                env.agent_pos, env.agent_dir = (x, y), d
                q = exact.goal_values(env.gen_obs()[None], task_rewards)[0].double().numpy()
                np.testing.assert_allclose(q, reference[x, y, d], atol=1e-5)
                checked += 1
    assert checked >= 4 * 20  # every free cell of the 5 x 5 interior, all directions


def test_primitives_are_max_where_accepted_and_min_elsewhere(states):
    obs, _ = states
    exact = ExactValues()
    q = exact(obs)
    for name in VALUE_FUNCTIONS[:-2]:
        mask = goal_mask(name)
        direct = exact.goal_values(obs, np.array([2.0 if mask >> g & 1 else -0.1
                                                  for g in range(NUM_GOALS)]))
        torch.testing.assert_close(q[name], direct)
    assert (q["MAX"] >= q["MIN"]).all()


def _close(a, b):
    torch.testing.assert_close(a, b, atol=1e-5, rtol=0)


MAX, MIN = Prim("MAX"), Prim("MIN")


@given(expressions, expressions)
def test_composition_laws(states, a, b):
    q = ExactValues()(states[0])
    c = lambda e: compose(e, q)  # noqa: E731
    _close(c(Not(And(a, b))), c(Or(Not(a), Not(b))))   # De Morgan
    _close(c(Not(Or(a, b))), c(And(Not(a), Not(b))))
    _close(c(Not(Not(a))), c(a))                        # double negation
    _close(c(Or(a, And(a, b))), c(a))                   # absorption
    _close(c(And(a, Or(a, b))), c(a))
    _close(c(And(a, MAX)), c(a))                        # identities
    _close(c(Or(a, MIN)), c(a))
    _close(c(Or(a, MAX)), q["MAX"])
    _close(c(And(a, MIN)), q["MIN"])
    _close(c(Or(a, Not(a))), q["MAX"])                  # complement
    _close(c(And(a, Not(a))), q["MIN"])


@given(expressions)
def test_composed_value_equals_exact_value_of_the_task(states, expr):
    obs, _ = states
    exact = ExactValues()
    mask = goal_mask(expr)
    task_rewards = np.array([2.0 if mask >> g & 1 else -0.1 for g in range(NUM_GOALS)])
    _close(compose(expr, exact(obs)), exact.goal_values(obs, task_rewards))


def test_policy_masks_goals_absent_from_the_room():
    q = torch.zeros(1, NUM_GOALS, NUM_ACTIONS)
    q[0, 0, 2] = 5.0  # an absent goal would pull the agent forward
    q[0, 1, 1] = 1.0
    present = torch.zeros(1, NUM_GOALS, dtype=torch.bool)
    present[0, 1] = True
    assert greedy_actions(q, present).item() == 1
    assert greedy_actions(q, torch.ones_like(present)).item() == 2
    both = torch.cat([q, q])  # one action per room of a batch, from a numpy mask too
    mask = np.stack([present[0].numpy(), np.ones(NUM_GOALS, dtype=bool)])
    assert greedy_actions(both, mask).tolist() == [1, 2]


@pytest.mark.parametrize("shape", [(2, 84, 84, 3, 1), (2, 7, 7, 4), (7, 7, 3)])
def test_exact_values_reject_pixels(shape):
    with pytest.raises(ValueError, match="symbolic"):
        ExactValues()(np.zeros(shape, dtype=np.uint8))


def test_a_batch_and_a_small_cache_give_each_room_its_own_values():
    env = PickUpObjEnv(num_distractors=4)
    rooms = [env.reset(seed=s)[0] for s in range(5)]
    alone = [ExactValues()(room[None]) for room in rooms]  # one room a call, a fresh cache
    small = ExactValues(cache_size=2)  # fewer layouts than a batch holds: it must evict
    for order in (range(5), range(4, -1, -1)):
        values = small(np.stack([rooms[i] for i in order]))
        for row, i in enumerate(order):
            for name in VALUE_FUNCTIONS:
                torch.testing.assert_close(values[name][row], alone[i][name][0])
    small(np.stack([env.reset(seed=s)[0] for s in range(5, 10)]))  # 5 new layouts
    assert len(small._cache) <= 5  # the cache is bounded: a full one is cleared, not grown


@given(st.integers(0, 10_000))
def test_greedy_exact_policy_is_optimal_from_the_start(seed):
    """Following the greedy exact policy of a conjunction takes exactly the optimal number of
    steps that its value promises."""
    env = PickUpObjEnv(task="pickup_green and pickup_key", num_distractors=4)
    obs, info = env.reset(seed=seed)
    exact = ExactValues()
    g = GOALS.index(("green", "key"))
    q = compose(And(Prim("pickup_green"), Prim("pickup_key")), exact(obs[None]))
    promised = q[0, g].max().item()
    steps = 0
    while True:
        q = compose(And(Prim("pickup_green"), Prim("pickup_key")), exact(obs[None]))
        action = greedy_actions(q, info["goals_present"][None]).item()
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
        if terminated or truncated:
            break
    assert info["success"]
    assert promised == pytest.approx(2.0 - 0.1 * (steps - 1), abs=1e-5)


def test_the_policy_acts_among_the_actions_that_change_the_room():
    env = PickUpObjEnv(num_distractors=1)
    obs, info = env.reset(seed=3)
    x, y = env.front_pos
    ahead_empty = env.grid.get(x, y) is None
    present = info["goals_present"][None]
    masked = ComposedPolicy(DoneIsBest("symbolic"), "pickup_red")
    assert masked(obs[None], present).item() == (2 if ahead_empty else 0)
    assert ComposedPolicy(DoneIsBest("symbolic"), "pickup_red", mask_noops=False)(
        obs[None], present).item() == 6
    assert ComposedPolicy(DoneIsBest("rgb"), "pickup_red")(obs[None], present).item() == 6
    # two policies acting as one on a batch mask each row as they would alone
    act = ComposedPolicy.join([masked, ComposedPolicy(DoneIsBest("symbolic"), "pickup_blue",
                                                      mask_noops=False)])
    assert act(np.stack([obs, obs]), np.concatenate([present, present]),
               np.array([1, 0])).tolist() == [6, masked(obs[None], present).item()]


def test_masking_no_ops_leaves_the_exact_policy_as_it_is():
    env, exact, rng = PickUpObjEnv(num_distractors=4), ExactValues(), np.random.default_rng(1)
    seen, present = [], []
    for seed in range(20):
        obs, info = env.reset(seed=seed)
        for _ in range(10):
            seen.append(obs)
            present.append(info["goals_present"])
            obs, _, terminated, truncated, info = env.step(int(rng.integers(3)))
            if terminated or truncated:
                break
    obs, present = np.stack(seen), np.stack(present)
    for task in ("pickup_red and pickup_ball", "not pickup_key", "pickup_box or pickup_green"):
        assert (ComposedPolicy(exact, task)(obs, present) ==
                ComposedPolicy(exact, task, mask_noops=False)(obs, present)).all()
