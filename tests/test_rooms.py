"""The batched room engine (``rollout.RoomBatch``) against minigrid's env, its oracle.

Both are built from the same seed; then both are driven with the same random actions, and
every observation, reward, termination, goal reached and mission must be identical."""

import numpy as np
import pytest

from goalgebra.core import rollout
from goalgebra.core.algebra import EXTENDED, PRIMITIVES, describe
from goalgebra.core.env import NO_GOAL, ROOM_SIZE, PickUpObjEnv
from goalgebra.core.rollout import MinigridDraws, RoomBatch

TASKS = (None, "pickup_ball", "pickup_red and pickup_key") + PRIMITIVES[3:6] + EXTENDED[:3]


def test_draws_are_numpys_integers():
    rng = np.random.default_rng(1)
    for seed in range(100):
        numpy_ints, draws = np.random.Generator(np.random.PCG64(seed)), MinigridDraws(seed)
        for _ in range(50):
            low = int(rng.integers(0, 5))
            high = low + int(rng.choice([1, 2, 3, 4, 7, 18, 1000, 2**31 + 3]))
            assert draws.integers(low, high) == numpy_ints.integers(low, high)


def test_lockstep_draws_are_numpys_integers():
    """Many rooms' draws at once (``seeded_rooms``' way), each room its own numpy generator:
    2**31 + 3 rejects about half its words, so Lemire's rejection runs room by room."""
    seeds = np.arange(40, dtype=np.uint64) * 7919
    numpy_ints = [np.random.Generator(np.random.PCG64(int(s))) for s in seeds]
    draws, rng = rollout._LockstepDraws(seeds), np.random.default_rng(2)
    rows = np.arange(len(seeds))
    while not draws.ran_out.any():
        high = int(rng.choice([1, 2, 4, 7, 18, 2**31 + 3]))
        some = rows[rng.random(len(rows)) < 0.7]
        expected = [numpy_ints[r].integers(0, high) for r in some]
        got = draws.integers(some, high)
        assert got[~draws.ran_out[some]].tolist() == \
            [e for e, out in zip(expected, draws.ran_out[some], strict=True) if not out]


@pytest.mark.parametrize(("num_distractors", "words", "count"),
                         [(1, 128, 1500), (4, 128, 1500), (4, 12, 1500), (4, 128, 60)])
def test_rooms_drawn_together_are_the_envs(num_distractors, words, count, monkeypatch):
    """``seeded_rooms`` against minigrid's own reset, seed by seed; 4 distractors reject some
    layouts as unreachable (~8%: drawn again in lockstep), and 12 words a room run out: those
    rooms are drawn alone, as are all of a batch under ``TOGETHER`` (their seeds hashed
    together)."""
    alone, one_at_a_time = [], rollout.draw_layout
    monkeypatch.setattr(rollout, "draw_layout", lambda *a: alone.append(a) or one_at_a_time(*a))
    monkeypatch.setattr(rollout, "_WORDS", words)
    rollout.forget_rooms()
    seeds = list(range(count))
    tasks = [TASKS[s % len(TASKS)] for s in seeds]
    rooms = rollout.seeded_rooms(seeds + seeds[:20], tasks + tasks[:20], num_distractors,
                                 ROOM_SIZE)
    assert all(a is b for a, b in zip(rooms[:20], rooms[-20:], strict=True))  # drawn once
    rooms = rooms[:len(seeds)]
    envs = {task: PickUpObjEnv(num_distractors=num_distractors) for task in TASKS}
    for seed, task, room in zip(seeds, tasks, rooms, strict=True):
        obs, info = envs[task].reset(seed=seed, options=None if task is None else {"task": task})
        assert np.array_equal(room.obs, obs), f"room of seed {seed}"
        assert np.array_equal(room.present, info["goals_present"])
        assert describe(room.layout.task, room.layout.goals) == info["mission"]
    assert len(alone) > 100 if words == 12 else len(alone) == count if count < 100 else \
        len(alone) < 5
    rollout.forget_rooms()


def drive_side_by_side(num_distractors: int, obs_type: str, rooms: int, episodes: int) -> int:
    """Run ``episodes`` episodes in ``rooms`` minigrid envs and one RoomBatch of as many rooms,
    stepped together with the same random actions (a quarter of them pickups, so episodes
    end both ways); returns the number of steps compared."""
    envs = [PickUpObjEnv(num_distractors=num_distractors, obs_type=obs_type)
            for _ in range(rooms)]
    batch = RoomBatch(rooms, num_distractors=num_distractors, obs_type=obs_type)
    rng = np.random.default_rng(num_distractors)
    started, compared = 0, 0

    def start(i: int) -> None:
        nonlocal started
        task = TASKS[started % len(TASKS)]
        obs, info = envs[i].reset(seed=started, options=None if task is None else {"task": task})
        batch.reset_room(i, started, task)
        assert np.array_equal(batch.obs[i], obs), f"room of seed {started}"
        assert batch.mission(i) == info["mission"]
        assert np.array_equal(batch.present[i], info["goals_present"])
        started += 1

    for i in range(rooms):
        start(i)
    slots = np.arange(rooms)
    while started < episodes:
        actions = np.where(rng.random(rooms) < 0.25, 3, rng.integers(7, size=rooms))
        next_obs, reached, ended, success = batch.step(slots, actions)
        rewards = batch.reward(reached, success)
        for i, env in enumerate(envs):
            obs, reward, terminated, truncated, info = env.step(int(actions[i]))
            assert np.array_equal(next_obs[i], obs) and np.array_equal(batch.obs[i], obs)
            assert (reward, terminated or truncated) == (rewards[i], ended[i])
            assert (info["goal"], info["success"]) == (reached[i], success[i])
            compared += 1
            if ended[i]:
                start(i)
    return compared


@pytest.mark.parametrize("num_distractors", [1, 4])
def test_symbolic_rooms_step_as_minigrid(num_distractors):
    assert drive_side_by_side(num_distractors, "symbolic", rooms=64, episodes=2000) > 20_000


def test_rgb_rooms_step_as_minigrid():
    assert drive_side_by_side(4, "rgb", rooms=16, episodes=150) > 1_000


def test_rooms_keep_their_task_and_refuse_bad_ones():
    batch = RoomBatch(2)
    batch.reset_room(0, 5, "pickup_key")
    batch.reset_room(0, 6)  # the task stays, as the env keeps options["task"]
    assert batch.mission(0).endswith("key")
    batch.reset_room(1, None)  # no seed: minigrid draws from entropy, a conjunction a room
    # the target and one distractor, which shares its kind in 1 room of 18 (so not always 2)
    assert 1 <= batch.present[1].sum() <= 2 and batch.present[1] @ batch.accepted[1] >= 1
    with pytest.raises(ValueError, match="accepts no object"):
        batch.reset_room(0, 1, "pickup_red and pickup_blue")
    assert batch.mission(0).endswith("key")  # a refused task changes nothing
    with pytest.raises(ValueError, match="distractors do not fit"):
        RoomBatch(2, num_distractors=30)
    with pytest.raises(ValueError, match="at least one room"):
        RoomBatch(0)


def test_an_ended_room_keeps_its_last_observation_until_reset():
    batch = RoomBatch(1, max_steps=3)
    batch.reset_room(0, 0, "pickup_ball")
    for _ in range(3):
        _, reached, ended, _ = batch.step(np.array([0]), np.array([0]))
    assert ended[0] and reached[0] == NO_GOAL and batch.steps[0] == 3


def test_a_reset_without_a_seed_goes_on_with_the_rooms_random_numbers():
    env, batch = PickUpObjEnv(num_distractors=2), RoomBatch(1, num_distractors=2)
    for seed in (3, None, None, 8, 8, None):
        obs, _ = env.reset(seed=seed)
        batch.reset_room(0, seed)
        assert np.array_equal(batch.obs[0], obs)


def test_extra_distractors_vary_the_rooms_size_slot_by_slot_as_the_env_draws_it():
    batch = RoomBatch(8, num_distractors=1, extra_distractors=3)
    for slot in range(8):
        batch.reset_room(slot, 100 + slot)
        obs, info = PickUpObjEnv(num_distractors=1 + slot % 4).reset(seed=100 + slot)
        assert np.array_equal(batch.obs[slot], obs)
        assert batch.present[slot].tolist() == info["goals_present"].tolist()
    with pytest.raises(ValueError, match="do not fit"):
        RoomBatch(4, num_distractors=4, extra_distractors=3, room_size=5)
