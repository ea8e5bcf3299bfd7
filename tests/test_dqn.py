"""Deep Q-learning: the TD target against a hand computation, and a short run that learns."""

import numpy as np
import pytest
import torch

from goalgebra.core.algebra import CONJUNCTIONS, NUM_GOALS, VALUE_FUNCTIONS
from goalgebra.core.env import NUM_ACTIONS, PickUpObjEnv
from goalgebra.core.rollout import evaluate
from goalgebra.values.compose import ComposedPolicy
from goalgebra.values.dqn import (
    DQNConfig,
    Learner,
    Replay,
    epsilon,
    make_config,
    td_loss,
    td_targets,
)
from goalgebra.values.qnets import LearnedValues

QUIET = {"progress": False, "log": lambda _: None}


class ConstantQ(torch.nn.Module):
    """Q(s, g, a) = value[a] for every state and goal (the TD target's input, known)."""

    num_heads = len(VALUE_FUNCTIONS)

    def __init__(self, values):
        super().__init__()
        self.values = torch.nn.Parameter(torch.tensor(values, dtype=torch.float32))

    @staticmethod
    def view(obs):
        return obs

    def forward(self, obs, rows, goals):
        return self.values.expand(len(rows), self.num_heads, NUM_ACTIONS)


def hand_batch():
    obs = np.stack([PickUpObjEnv().reset(seed=s)[0] for s in range(3)])
    present = np.zeros((3, NUM_GOALS), dtype=bool)
    red_ball, blue_key = 1, 5  # GOALS: (red, box), (red, ball), (red, key), (blue, box), ...
    present[:, [red_ball, blue_key]] = True
    # transition 0: a step, nothing picked; 1: picks the red ball; 2: picks the blue key
    return {"obs": obs, "next_obs": obs, "action": np.array([2, 3, 3]),
            "reached": np.array([-1, red_ball, blue_key]), "present": present}


Q_ONLINE = [0.0, 1.0, 0.5, 4.0, 0.0, 0.0, 0.0]  # argmax: action 3
Q_TARGET = [0.0, 1.0, 3.0, 0.5, 0.0, 0.0, 0.0]  # argmax: action 2


def hand_learner():
    return Learner(list(VALUE_FUNCTIONS), ConstantQ(Q_ONLINE), ConstantQ(Q_TARGET), None)


@pytest.mark.parametrize("double", [False, True])
def test_td_targets_are_the_hand_computed_ones(double):
    """gamma 0.9, step -0.1, success 2, failure (r_MIN) -0.1, rbar_MIN -0.5: each row
    (transition, goal) gets r + gamma * Q'(s', a*) when not terminal, else r alone, where a*
    is the target's argmax (3.0 at action 2) or, with double DQN, the online net's (action
    3, where the target has 0.5)."""
    config = DQNConfig(gamma=0.9, rbar_min=-0.5, double_dqn=double, mask_noops=False)
    rows, goals, target = td_targets(hand_learner(), hand_batch(), config)
    assert rows.tolist() == [0, 0, 1, 1, 2, 2] and goals.tolist() == [1, 5, 1, 5, 1, 5]
    want = []
    for t, goal in zip(rows.tolist(), goals.tolist(), strict=True):
        row = []
        for name in VALUE_FUNCTIONS:
            accepts = {"pickup_red": goal == 1, "pickup_ball": goal == 1,
                       "pickup_blue": goal == 5, "pickup_key": goal == 5,
                       "MAX": True}.get(name, False)
            if t == 0:
                r = -0.1 + 0.9 * (0.5 if double else 3.0)
            elif (t, goal) in ((1, 1), (2, 5)):  # reached the goal aimed at
                r = 2.0 if accepts else -0.1
            else:  # ended at another goal
                r = -0.5
            row.append(r)
        want.append(row)
    torch.testing.assert_close(target, torch.tensor(want))
    # the loss: smooth L1 of Q(s, g, a taken) (= Q_ONLINE[action]) against those targets
    loss, _ = td_loss(hand_learner(), hand_batch(), config)
    taken = torch.tensor([Q_ONLINE[a] for a in (2, 2, 3, 3, 3, 3)])[:, None].expand(6, 11)
    torch.testing.assert_close(loss, torch.nn.functional.smooth_l1_loss(taken,
                                                                        torch.tensor(want)))


def test_advantage_learning_lowers_each_target_by_alpha_times_the_actions_advantage():
    """With action_gap alpha the loss's targets are the TD targets less alpha x (max_a Q'(s, a)
    - Q'(s, a taken)) under the target network: actions 2, 2, 3, 3, 3, 3 taken, where Q' is
    3.0 (its max) and 0.5, so rows 0-1 keep their targets and rows 2-5 lose 0.4 x 2.5."""
    config = DQNConfig(gamma=0.9, rbar_min=-0.5, action_gap=0.4, mask_noops=False)
    plain = td_targets(hand_learner(), hand_batch(), config)[2]
    lowered = plain - torch.tensor([0.0, 0.0, 1.0, 1.0, 1.0, 1.0])[:, None]
    loss, _ = td_loss(hand_learner(), hand_batch(), config)
    taken = torch.tensor([Q_ONLINE[a] for a in (2, 2, 3, 3, 3, 3)])[:, None].expand(6, 11)
    torch.testing.assert_close(loss, torch.nn.functional.smooth_l1_loss(taken, lowered))


@pytest.mark.parametrize("double", [False, True])
def test_masking_no_ops_bootstraps_from_the_best_action_that_changes_the_room(double):
    """mask_noops: the step's target reads the best action that changes the next room, which
    minigrid's own room says (forward where the cell ahead is empty, turns always): double DQN
    picks the online net's best such action (pickup, its argmax, changes nothing with no
    object ahead: right, 1.0, whose target value is 1.0), plain DQN the target's (forward, 3.0,
    if it moves)."""
    env = PickUpObjEnv()
    env.reset(seed=0)  # transition 0's next room
    ahead = env.grid.get(*env.front_pos)
    assert ahead is None or ahead.type == "wall"  # nothing to pick up: pickup is a no-op
    config = DQNConfig(gamma=0.9, rbar_min=-0.5, double_dqn=double, mask_noops=True)
    target = td_targets(hand_learner(), hand_batch(), config)[2]
    want = 1.0 if double else (3.0 if ahead is None else 1.0)
    torch.testing.assert_close(target[:2], torch.full((2, 11), -0.1 + 0.9 * want))
    plain = td_targets(hand_learner(), hand_batch(), DQNConfig(
        gamma=0.9, rbar_min=-0.5, double_dqn=double, mask_noops=False))[2]
    torch.testing.assert_close(target[2:], plain[2:])  # terminal rows: r alone, as before


@pytest.mark.parametrize("mask", [False, True])
def test_masking_no_ops_explores_among_the_actions_that_change_the_room(tmp_path, monkeypatch,
                                                                        mask):
    """Every action taken, random or greedy, changes the room under mask_noops; without it
    random actions repeat no-ops (the oracle of which is tested against minigrid, test_env)."""
    from goalgebra.core.env import noop_actions
    from goalgebra.values import dqn
    from goalgebra.values.dqn_run import train

    taken = []
    step = dqn.Experience.step

    def recording(self, actions, replay):
        taken.append(noop_actions(self.rooms.obs)[np.arange(len(actions)), actions])
        return step(self, actions, replay)

    monkeypatch.setattr(dqn.Experience, "step", recording)
    config = make_config(max_steps=800, learning_starts=400, eval_every=10_000,
                         checkpoint_every=10_000, num_envs=8, mask_noops=mask)
    train(config, str(tmp_path / "run"), progress=False, log=lambda _: None)
    noops = np.concatenate(taken)
    assert len(noops) == 800 and (noops.any() != mask)


def test_td_targets_relabel_with_the_goal_buffer_when_given_one():
    config = DQNConfig(gamma=0.9, rbar_min=-0.5, double_dqn=False, mask_noops=False)
    only_blue_key = np.zeros(NUM_GOALS, dtype=bool)
    only_blue_key[5] = True  # the buffer's goals replace those in the rooms (1 and 5)
    rows, goals, target = td_targets(hand_learner(), hand_batch(), config, only_blue_key)
    assert rows.tolist() == [0, 1, 2] and goals.tolist() == [5, 5, 5]
    first = {k: v[:1] for k, v in hand_batch().items()}  # one transition, one goal: one row
    rows, goals, target = td_targets(hand_learner(), first, config, only_blue_key)
    assert rows.tolist() == [0] and target.tolist() == [[pytest.approx(-0.1 + 0.9 * 3.0)] * 11]
    nothing = np.zeros(NUM_GOALS, dtype=bool)  # an empty buffer: nothing to learn yet
    assert td_targets(hand_learner(), hand_batch(), config, nothing) is None
    assert td_loss(hand_learner(), hand_batch(), config, nothing) is None


def test_epsilon_anneals_linearly_then_stays():
    config = DQNConfig(eps_start=1.0, eps_end=0.05, eps_steps=100)
    got = [epsilon(config, n) for n in (0, 50, 100, 1000)]
    assert got == pytest.approx([1.0, 0.525, 0.05, 0.05])


def test_replay_keeps_the_last_capacity_transitions():
    replay = Replay(4, (2, 2, 3))
    for k in range(6):
        replay.add(obs=np.full((1, 2, 2, 3), k), next_obs=np.zeros((1, 2, 2, 3)),
                   action=np.array([k]), reached=np.array([-1]),
                   present=np.zeros((1, NUM_GOALS), dtype=bool))
    assert replay.size == 4 and sorted(replay.action.tolist()) == [2, 3, 4, 5]


def rooms_replay(capacity: int, steps: int) -> Replay:
    """A replay with views of 8 rooms stepped by random actions ``steps`` times."""
    from goalgebra.core.rollout import RoomBatch

    rooms, rng = RoomBatch(8, num_distractors=2), np.random.default_rng(3)
    for i in range(8):
        rooms.reset_room(i, seed=40 + i)
    replay = Replay(capacity, rooms.obs.shape[1:], views=True)
    for _ in range(steps):
        obs, present = rooms.obs.copy(), rooms.present.copy()
        actions = rng.integers(NUM_ACTIONS, size=8)
        next_obs, reached, ended, _ = rooms.step(np.arange(8), actions)
        replay.add(obs=obs, action=actions, next_obs=next_obs, reached=reached, present=present)
        for i in np.flatnonzero(ended):
            rooms.reset_room(i, seed=int(rng.integers(1000)))
    return replay


def test_the_replay_keeps_each_rooms_views_and_no_ops_and_derives_them_again_on_load():
    """The views kept beside each transition are qnets.egocentric's of its obs and next_obs,
    and its no-op actions env.noop_actions' of next_obs (both tested against the room and
    minigrid), slot by slot after the buffer wrapped, and again in a replay loaded from the
    checkpoint's fields alone."""
    from goalgebra.core.env import noop_actions
    from goalgebra.values.dqn import REPLAY_FIELDS
    from goalgebra.values.qnets import egocentric

    replay = rooms_replay(capacity=20, steps=7)  # 56 transitions through 20 slots
    loaded = Replay(20, replay.obs.shape[1:], views=True)
    loaded.load({**{k: getattr(replay, k) for k in REPLAY_FIELDS}, "pos": np.array([16])})
    for r in (replay, loaded):
        assert r.size == 20 and r.next_noops.any() and not r.next_noops.all()
        for j, rooms in enumerate((r.obs, r.next_obs)):
            wall, kind = egocentric(torch.as_tensor(rooms))
            assert np.array_equal(r.wall[:, j], wall.numpy())
            assert np.array_equal(r.kind[:, j], kind.numpy())
        assert np.array_equal(r.next_noops, noop_actions(r.next_obs))


@pytest.mark.parametrize("mask", [False, True])
def test_td_targets_from_the_kept_views_are_those_from_the_rooms(mask):
    """A batch sampled with its views and no-ops gives the TD targets and loss of the same
    batch with only its rooms (the path the hand-computed tests check), to the last bit."""
    from goalgebra.values.dqn import adam
    from goalgebra.values.qnets import SharedQNetwork

    replay = rooms_replay(capacity=64, steps=8)
    torch.manual_seed(0)
    net, target = (SharedQNetwork(11 ** 2, len(VALUE_FUNCTIONS), 32) for _ in range(2))
    learner = Learner(list(VALUE_FUNCTIONS), net, target, adam(net.parameters(), 1e-3))
    config = DQNConfig(num_distractors=2, mask_noops=mask)
    batch = replay.sample(32, np.random.default_rng(0))
    rooms_only = {k: v for k, v in batch.items() if k in ("obs", "action", "next_obs",
                                                          "reached", "present")}
    assert set(batch) - set(rooms_only) == {"obs_view", "next_obs_view", "next_noops"}
    kept, computed = td_targets(learner, batch, config), td_targets(learner, rooms_only, config)
    for a, b in zip(kept, computed, strict=True):
        assert torch.equal(a, b)
    assert torch.equal(td_loss(learner, batch, config)[0], td_loss(learner, rooms_only, config)[0])


@pytest.mark.slow
def test_short_training_run_learns_the_small_room(small_run):
    run, config, learners = small_run
    values = LearnedValues(learners)
    report = evaluate(lambda t: ComposedPolicy(values, t), CONJUNCTIONS, episodes=30, seed=0,
                      **config.room())
    assert report["mean_success"] >= 0.9, report["mean_success"]


def test_bad_settings_are_refused_in_one_line():
    for bad, message in [({"num_envs": 0}, "'num_envs' must be at least 1"),
                         ({"hidden": "abc"}, "'hidden' cannot be 'abc'"),
                         ({"device": "/etc/passwd"}, "'device' cannot be '/etc/passwd'"),
                         ({"gamma": 1.5}, "at most 1"),
                         ({"value_functions": ["pickup_pink"]}, "'value_functions'")]:
        with pytest.raises(ValueError, match=message):
            make_config(**bad)
    with pytest.raises(ValueError, match="--no-mask-noops"):  # the mask reads symbolic rooms
        make_config("paper", mask_noops=True)
    assert not make_config("paper").mask_noops and make_config().mask_noops


def test_each_stop_rule_check_sees_rooms_of_its_own():
    """A fixed handful of rooms let one hard room hold a good learner back for 200k steps;
    every check draws new ones (and a resumed run's repeat of a check, the same)."""
    from goalgebra.core.rollout import episode_seed
    from goalgebra.values.dqn_run import check_seed

    rooms = [{episode_seed(check_seed(s), i) for i in range(100)} for s in (20_000, 40_000)]
    assert len(rooms[0]) == 100 and not rooms[0] & rooms[1]
    assert check_seed(20_000) == check_seed(20_000)
    assert DQNConfig().eval_episodes >= 100 and make_config("paper").eval_episodes >= 100
