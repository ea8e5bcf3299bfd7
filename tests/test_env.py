import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from minigrid.envs.babyai.core.verifier import ObjDesc, PickupInstr

import goalgebra  # noqa: F401  (registers the environments)
from goalgebra.core.algebra import (
    COLORS,
    CONJUNCTIONS,
    EXTENDED,
    GOALS,
    PRIMITIVES,
    as_expr,
    goal_mask,
)
from goalgebra.core.env import PAPER_REWARDS, PickUpObjEnv, PickUpSeqEnv, SealedBox, noop_actions

PICKUP, TOGGLE = 3, 5


def objects_of(env: PickUpObjEnv):
    return [o for o in (env.grid.get(x, y) for x in range(env.width) for y in range(env.height))
            if o is not None and o.type != "wall"]


def face(env: PickUpObjEnv, obj) -> None:
    """Put the agent next to ``obj``, facing it."""
    x, y = obj.cur_pos
    for d, (dx, dy) in enumerate([(1, 0), (0, 1), (-1, 0), (0, -1)]):
        if env.grid.get(x - dx, y - dy) is None:
            env.agent_pos, env.agent_dir = (x - dx, y - dy), d
            return
    raise AssertionError("the object cannot be faced")


def reachable_cells(env):
    seen, stack = set(), [tuple(env.agent_pos)]
    while stack:
        x, y = stack.pop()
        if (x, y) in seen:
            continue
        seen.add((x, y))
        if env.grid.get(x, y) is None:
            stack += [(x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)]
    return seen


def test_registered_ids_and_checker():
    for env_id, shape in [("goalgebra/PickUpObj-v0", (7, 7, 3)),
                          ("goalgebra/PickUpObj-4Dist-v0", (7, 7, 3)),
                          ("goalgebra/PickUpObjRGB-v0", (84, 84, 3)),
                          ("goalgebra/PickUpObjRGB-4Dist-v0", (84, 84, 3))]:
        env = gym.make(env_id)
        obs, info = env.reset(seed=0)
        assert obs.shape == shape and obs.dtype == np.uint8
        assert env.observation_space.contains(obs)
        assert env.action_space.n == 7
    check_env(PickUpObjEnv())


@pytest.mark.parametrize("imports", ["import goalgebra; import gymnasium as gym",
                                     "import gymnasium as gym; import goalgebra",
                                     "import goalgebra; from gymnasium import spaces; "
                                     "import gymnasium as gym"])
def test_the_ids_are_registered_whichever_is_imported_first(imports):
    """``import goalgebra`` does not import gymnasium, yet its ids are there once it is."""
    import subprocess
    import sys

    script = (f"import sys\n{imports}\n"
              "print(sorted(k for k in gym.registry if k.startswith('goalgebra/')))\n"
              "print(gym.make('goalgebra/PickUpObj-4Dist-v0').reset(seed=0)[0].shape)")
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split("\n")[:2] == [
        "['goalgebra/PickUpObj-4Dist-v0', 'goalgebra/PickUpObj-v0', "
        "'goalgebra/PickUpObjRGB-4Dist-v0', 'goalgebra/PickUpObjRGB-v0', "
        "'goalgebra/PickUpSeq-4Dist-v0', 'goalgebra/PickUpSeq-v0', 'goalgebra/PickUpSeqRGB-v0']",
        "(7, 7, 3)"]


def test_seeded_resets_are_reproducible():
    a, b = PickUpObjEnv(num_distractors=4), PickUpObjEnv(num_distractors=4)
    for seed in range(20):
        oa, ia = a.reset(seed=seed)
        ob, ib = b.reset(seed=seed)
        assert np.array_equal(oa, ob) and ia["mission"] == ib["mission"]
        for action in [0, 2, 2, 1, 2, 3]:
            ra, rb = a.step(action), b.step(action)
            assert np.array_equal(ra[0], rb[0]) and ra[1:4] == rb[1:4]


def test_room_contents_and_reachability():
    counts = np.zeros(len(GOALS))
    for num in (1, 4):
        env = PickUpObjEnv(num_distractors=num)
        for seed in range(300):
            obs, info = env.reset(seed=seed)
            objects = objects_of(env)
            assert len(objects) == num + 1
            assert env.room_goals[0] in np.flatnonzero(goal_mask(env.task) >> np.arange(18) & 1)
            reach = reachable_cells(env)
            for o in objects:  # every object borders a cell the agent can reach
                x, y = o.cur_pos
                assert {(x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)} & reach
            for g in env.room_goals[1:]:
                counts[g] += 1
    # distractors are drawn uniformly from the 18 kinds (1500 draws, ~83 each)
    assert counts.min() > 40 and counts.max() < 135


def test_the_target_is_drawn_from_every_kind_the_task_accepts():
    env = PickUpObjEnv(task="pickup_ball")
    targets = set()
    for seed in range(60):
        env.reset(seed=seed)
        targets.add(GOALS[env.room_goals[0]])
    assert targets == {(c, "ball") for c in COLORS}  # 6 kinds, 60 draws


def test_missions_word_exactly_as_babyai():
    # BabyAI counts the grey walls as "grey objects", so it always says "a grey object"; the
    # article here counts objects only. Every other wording is BabyAI's own.
    for task in CONJUNCTIONS + tuple(p for p in PRIMITIVES if p != "pickup_grey"):
        env = PickUpObjEnv(task=task, num_distractors=4)
        for seed in range(15):
            env.reset(seed=seed)
            color, type_ = None, None
            for word in task.replace("pickup_", "").split(" and "):
                color, type_ = (word, type_) if word in COLORS else (color, word)
            assert env.mission == PickupInstr(ObjDesc(type_, color)).surface(env)


@pytest.mark.parametrize("color, type_", [("red", "ball"), ("grey", "key")])  # goal 1, goal 17
def test_pickup_ends_the_episode_and_names_the_goal(color, type_):
    env = PickUpObjEnv(task=f"pickup_{color} and pickup_{type_}", num_distractors=4)
    outcomes = set()
    for seed in range(40):
        env.reset(seed=seed)
        obj = objects_of(env)[seed % 5]
        face(env, obj)
        x, y = obj.cur_pos
        obs, reward, terminated, truncated, info = env.step(PICKUP)
        assert terminated and not truncated
        assert GOALS[info["goal"]] == (obj.color, obj.type)
        assert info["success"] == (obj.color == color and obj.type == type_)
        assert reward == (PAPER_REWARDS.success if info["success"] else PAPER_REWARDS.failure)
        assert env.carrying is obj and env.grid.get(x, y) is None
        assert tuple(obs[x, y]) == (1, 0, 0)  # the last observation: the cell emptied, as
        # minigrid encodes an empty cell
        outcomes.add(info["success"])
    assert outcomes == {True, False}


def test_toggling_a_box_does_nothing():
    env = PickUpObjEnv(task="pickup_box")
    for seed in range(10):
        env.reset(seed=seed)
        box = next(o for o in objects_of(env) if o.type == "box")  # the target is one
        assert isinstance(box, SealedBox)
        face(env, box)
        before = env.grid.encode()
        assert box.toggle(env, box.cur_pos) is False  # minigrid: the toggle did nothing
        obs, reward, terminated, truncated, info = env.step(TOGGLE)
        assert np.array_equal(env.grid.encode(), before)
        assert not terminated and reward == PAPER_REWARDS.step and info["goal"] == -1


def test_a_room_without_a_task_draws_each_of_the_18_conjunctions():
    env = PickUpObjEnv()
    drawn = set()
    for seed in range(200):
        env.reset(seed=seed)
        drawn.add(env.task)
    assert drawn == {as_expr(c) for c in CONJUNCTIONS}


def test_step_limit_is_50():
    env = PickUpObjEnv()
    env.reset(seed=3)
    for t in range(1, 51):
        _, reward, terminated, truncated, _ = env.step(0)  # turning never ends an episode
        assert not terminated and reward == PAPER_REWARDS.step
        assert truncated == (t == 50)


def test_room_generated_for_extended_tasks():
    for task in EXTENDED:
        env = PickUpObjEnv(task=task, num_distractors=4)
        for seed in range(10):
            _, info = env.reset(seed=seed)
            assert goal_mask(task) >> env.room_goals[0] & 1
            assert info["task"] == task


def test_task_can_change_per_episode_and_bad_tasks_fail_early():
    env = PickUpObjEnv()
    _, info = env.reset(seed=0, options={"task": "pickup_key"})
    assert info["task"] == "pickup_key" and env.room_goals[0] % 3 == 2
    with pytest.raises(ValueError, match="accepts no object"):
        PickUpObjEnv(task="pickup_red and pickup_blue")
    with pytest.raises(ValueError, match="obs_type"):
        PickUpObjEnv(obs_type="depth")
    with pytest.raises(ValueError, match="do not fit"):
        PickUpObjEnv(num_distractors=30)


def test_rgb_observation_is_the_whole_room():
    env = PickUpObjEnv(obs_type="rgb")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (84, 84, 3)
    assert np.array_equal(obs, env.get_frame(highlight=False, tile_size=12))


def test_room_encoding_is_minigrids():
    env = PickUpObjEnv(num_distractors=4)
    for seed in range(30):
        obs, _ = env.reset(seed=seed)
        expected = env.grid.encode()
        x, y = env.agent_pos
        expected[x, y] = (10, 0, env.agent_dir)
        assert np.array_equal(obs, expected)


def test_reachability_check_agrees_with_babyai():
    """On rooms with objects moved to random cells (many walled in), the fast check says what
    BabyAI's check_objs_reachable says."""
    rng = np.random.default_rng(0)
    env = PickUpObjEnv(num_distractors=6)
    verdicts = set()
    for seed in range(300):
        env.reset(seed=seed)
        for obj in objects_of(env):
            x, y = obj.cur_pos
            nx, ny = (int(v) for v in rng.integers(1, 6, size=2))
            if env.grid.get(nx, ny) is None and (nx, ny) != tuple(env.agent_pos):
                env.grid.set(x, y, None)
                env.grid.set(nx, ny, obj)
                obj.cur_pos = (nx, ny)
        env._static = env._encode_room()
        verdict = env.objects_reachable()
        assert verdict == env.check_objs_reachable(raise_exc=False)
        verdicts.add(verdict)
    assert verdicts == {True, False}


@pytest.mark.parametrize("env", [PickUpObjEnv(num_distractors=4),
                                 PickUpSeqEnv(num_distractors=2, num_stages=2)])
def test_the_no_op_mask_agrees_with_minigrid(env):
    """An action noop_actions marks leaves the observation as it was and picks up nothing; any
    other changes the observation or ends the episode. The oracle is minigrid's own step on a
    copy of the env; the marks are read for a batch of rooms at once."""
    import copy

    rng, seen, marks = np.random.default_rng(0), [], []
    for episode in range(30):
        obs, _ = env.reset(seed=20_000 + episode)
        for _ in range(12):
            seen.append(obs)
            marks.append([])
            for action in range(env.action_space.n):
                twin = copy.deepcopy(env)
                after, _, terminated, _, info = twin.step(action)
                marks[-1].append(np.array_equal(after, obs) and not terminated
                                 and info["goal"] == -1)
            obs, _, terminated, truncated, _ = env.step(int(rng.integers(3)))
            if terminated or truncated:
                break
    assert len(seen) > 200
    np.testing.assert_array_equal(noop_actions(np.stack(seen)), np.array(marks))
