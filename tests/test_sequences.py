"""Missions in time: the ``then`` algebra, its wording and reading, the sequential room, the
exact planner (against a breadth-first search over the env itself) and the lookahead."""

import copy
import itertools
import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from goalgebra.core.algebra import (
    COLORS,
    CONJUNCTIONS,
    EXTENDED,
    GOALS,
    TYPES,
    AlgebraError,
    And,
    Not,
    Or,
    Prim,
    UnsatisfiableTask,
    goal_mask,
    parse,
    parse_sequence,
)
from goalgebra.core.env import OBJECT_CLASSES, PAPER_REWARDS, PickUpSeqEnv
from goalgebra.core.sequences import (
    SEQUENCE_WORDINGS,
    canonical_sequence,
    describe_sequence,
    equivalent_sequences,
    parse_sequence_mission,
    sequence_evaluation,
    sequence_masks,
    split_stages,
)
from goalgebra.values.exact import ExactValues
from goalgebra.values.stages import SequencePolicy, fewest_steps, run_sequences
from tests.conftest import DoneIsBest, cli, expressions, one_line_error

LEFT, RIGHT, FORWARD, PICKUP = 0, 1, 2, 3


def accepts(expr, color: str, type_: str) -> bool:
    """An expression's truth for one object, by hand: a primitive holds when it names the
    object's colour or type."""
    match expr:
        case Prim(name):
            return name.removeprefix("pickup_") in (color, type_)
        case Not(arg):
            return not accepts(arg, color, type_)
        case And(a, b):
            return accepts(a, color, type_) and accepts(b, color, type_)
        case Or(a, b):
            return accepts(a, color, type_) or accepts(b, color, type_)


def kinds(expr) -> set[str]:
    return {f"{c} {t}" for c, t in GOALS if accepts(expr, c, t)}


# --- the algebra ------------------------------------------------------------------------------


def test_then_joins_stages_at_the_lowest_precedence():
    stages = parse_sequence("pickup_red and pickup_ball then pickup_key and not pickup_blue")
    assert [kinds(s) for s in stages] == [
        {"red ball"}, {f"{c} key" for c in COLORS if c != "blue"}]
    assert parse_sequence("pickup_red or pickup_box then pickup_key") == (
        Or(Prim("pickup_red"), Prim("pickup_box")), Prim("pickup_key"))
    assert len(parse_sequence("pickup_red THEN pickup_ball then pickup_key")) == 3
    assert parse_sequence("pickup_red") == (Prim("pickup_red"),)


@pytest.mark.parametrize("text, message", [
    ("pickup_red then pickup_ball", "'then' at column 12: a sequence"),  # parse: one expression
])
def test_parse_refuses_a_sequence(text, message):
    with pytest.raises(AlgebraError, match=message):
        parse(text)


@pytest.mark.parametrize("text, message", [
    ("then pickup_red", "unexpected 'then' at column 1"),
    ("pickup_red then", "ends too early"),
    ("pickup_red then then pickup_key", "unexpected 'then' at column 17"),
    ("(pickup_red then pickup_key)", "unexpected 'then' at column 13"),
    ("pickup_red and then pickup_key", "unexpected 'then' at column 16"),
    ("pickup_then", "unknown primitive 'pickup_then'"),
])
def test_malformed_sequences_are_refused_with_the_column(text, message):
    with pytest.raises(AlgebraError, match=message):
        parse_sequence(text)


@given(st.lists(expressions, min_size=1, max_size=3))
def test_canonical_sequences_read_back_to_the_same_goal_sets(stages):
    stages = tuple(stages)
    if any(not kinds(s) for s in stages):
        with pytest.raises(UnsatisfiableTask):
            canonical_sequence(stages)
        return
    text = canonical_sequence(stages)
    again = parse_sequence(text)
    assert [kinds(s) for s in again] == [kinds(s) for s in stages]
    assert canonical_sequence(text) == text
    assert sequence_masks(text) == tuple(goal_mask(s) for s in stages)


@given(st.lists(st.sampled_from(["(", ")", "then", "and", "or", "not", "pickup_red", "pickup_key",
                                 "x", "_"]), max_size=12).map(" ".join))
def test_fuzzed_sequences_parse_or_fail_with_an_algebra_error(text):
    try:
        stages = parse_sequence(text)
    except AlgebraError:
        return
    assert len(stages) >= 1 and text.lower().count("then") == len(stages) - 1


# --- wording and reading back ------------------------------------------------------------------

STAGE_POOL = list(CONJUNCTIONS) + list(EXTENDED) + ["pickup_purple", "not pickup_box"]


@given(st.lists(st.sampled_from(STAGE_POOL), min_size=2, max_size=3),
       st.sampled_from(SEQUENCE_WORDINGS), st.sampled_from([None, "a", "the"]))
def test_every_wording_reads_back_to_its_stages_in_order(stages, wording, article):
    stages = tuple(parse(s) for s in stages)
    mission = describe_sequence(stages, wording=wording, article=article)
    assert [kinds(s) for s in parse_sequence_mission(mission)] == [kinds(s) for s in stages]


HAND_READ = [  # missions in people's words, read by hand into each stage's kinds
    ("pick up the red ball, then a key that is not blue",
     [{"red ball"}, {f"{c} key" for c in COLORS if c != "blue"}]),
    ("first pick up a box, then pick up the green key", [{f"{c} box" for c in COLORS},
                                                          {"green key"}]),
    ("pick up a ball after you have picked up the green key",
     [{"green key"}, {f"{c} ball" for c in COLORS}]),
    ("Pick up a yellow box before you pick up a grey key.", [{"yellow box"}, {"grey key"}]),
    ("before you pick up the blue key, pick up a red ball, then a green box",
     [{"red ball"}, {"green box"}, {"blue key"}]),
    ("after you pick up a purple object, pick up a box or key and then the red ball",
     [{f"purple {t}" for t in TYPES}, {f"{c} {t}" for c in COLORS for t in ("box", "key")},
      {"red ball"}]),
]


@pytest.mark.parametrize("mission, truth", HAND_READ)
def test_missions_in_time_read_as_worked_out_by_hand(mission, truth):
    assert [kinds(s) for s in parse_sequence_mission(mission)] == truth


@pytest.mark.parametrize("mission, message", [
    ("pick up the red ball, then", "'then' is left over"),
    ("then pick up a key", "'then' is left over"),
    ("pick up a box, then a key, then a ball, then a box", "4 stages; at most 3"),
    ("pick up a red ball, then , then a key", "a stage with nothing to pick up"),
    ("pick up a red ball, then a pink key", "unknown word 'pink'"),
    ("pick up a ball, then a red blue key", "cannot read"),
])
def test_unreadable_missions_in_time_are_refused(mission, message):
    with pytest.raises(AlgebraError, match=message):
        parse_sequence_mission(mission)


def test_a_mission_not_in_time_is_one_stage_left_as_written():
    assert split_stages("Pick up THE red ball!") == ["Pick up THE red ball!"]
    assert split_stages("grab a key, then the box") == ["grab a key", "pick up the box"]


def test_the_evaluation_set_covers_every_wording_both_lengths_and_the_extended_forms():
    missions = sequence_evaluation()
    assert len(missions) >= 60 and len({m for _, m, _ in missions}) == len(missions)
    assert {(w, len(parse_sequence(t))) for w, _, t in missions} == {
        (w, n) for w in SEQUENCE_WORDINGS for n in (2, 3)}
    stages = [parse_sequence(t) for *_, t in missions]
    assert all(len({goal_mask(s) for s in ss}) == len(ss) for ss in stages)  # none alike
    conjunctions = {goal_mask(c) for c in CONJUNCTIONS}
    assert sum(goal_mask(s) not in conjunctions for ss in stages for s in ss) >= 60
    for _, mission, truth in missions:  # the read-back of the algebra agrees with the truth
        assert equivalent_sequences(parse_sequence_mission(mission), truth), mission
    assert sequence_evaluation() == missions  # fixed


def test_a_sample_of_the_evaluation_set_matches_truths_written_by_hand():
    missions = {m: t for _, m, t in sequence_evaluation()}
    by_hand = {  # four missions of the set, their stages read by hand from the text
        "pick up the red ball and then the green box": [{"red ball"}, {"green box"}],
        "first pick up the box that is neither grey nor yellow, then the blue box": [
            {f"{c} box" for c in COLORS if c not in ("grey", "yellow")}, {"blue box"}],
        "pick up a yellow key before you pick up a red box or a blue ball": [
            {"yellow key"}, {"red box", "blue ball"}],
        "after you pick up a key, pick up a ball or key, then a box or ball that is not red": [
            {f"{c} key" for c in COLORS}, {f"{c} {t}" for c in COLORS for t in ("ball", "key")},
            {f"{c} {t}" for c in COLORS if c != "red" for t in ("box", "ball")}],
    }
    for mission, truth in by_hand.items():
        assert [kinds(s) for s in parse_sequence(missions[mission])] == truth, mission


# --- the sequential room ----------------------------------------------------------------------


def set_layout(env: PickUpSeqEnv, objects: dict, agent: tuple, direction: int) -> np.ndarray:
    """Replace the room's objects by ``objects`` ({(x, y): (colour, type)}) and put the agent
    at ``agent`` facing ``direction``; the new observation."""
    room = env.room_grid[0][0]
    for obj in room.objs:
        if obj.cur_pos is not None and obj.cur_pos[0] >= 0:  # not picked up
            env.grid.set(*obj.cur_pos, None)
    room.objs = []
    for (x, y), (color, type_) in objects.items():
        obj = OBJECT_CLASSES[type_](color)
        env.grid.set(x, y, obj)
        obj.init_pos = obj.cur_pos = (x, y)
        room.objs.append(obj)
    env.agent_pos, env.agent_dir = agent, direction
    env._static = env._encode_room()
    env._present[:] = False
    for color, type_ in objects.values():
        env._present[GOALS.index((color, type_))] = True
    return env.gen_obs()


TRAP = "pickup_ball then pickup_red and pickup_ball"
# the red ball right in front of the agent, the blue ball in the far corner: the first stage
# (a ball) must take the blue one, or the second (the red ball) cannot be met
TRAP_LAYOUT = ({(2, 2): ("red", "ball"), (5, 5): ("blue", "ball")}, (2, 3), 3)
# by hand: right, forward x3 to (5, 3), right, forward to (5, 4), pickup the blue ball (7); right
# (facing left), forward x3 to (2, 4), right (up), forward to (2, 3), pickup the red ball (7)
TRAP_PATH = [RIGHT, FORWARD, FORWARD, FORWARD, RIGHT, FORWARD, PICKUP,
             RIGHT, FORWARD, FORWARD, FORWARD, RIGHT, FORWARD, PICKUP]


def trap_env() -> tuple[PickUpSeqEnv, np.ndarray, dict]:
    env = PickUpSeqEnv(TRAP)
    _, info = env.reset(seed=0)
    return env, set_layout(env, *TRAP_LAYOUT), info


def test_the_sequential_room_on_a_layout_worked_by_hand():
    env, obs, _ = trap_env()
    rewards = []
    for k, action in enumerate(TRAP_PATH):
        obs, reward, terminated, truncated, info = env.step(action)
        rewards.append(reward)
        assert info["stage"] == (0 if k < 6 else 1 if k < 13 else 2)
        assert terminated == (k == 13) and not truncated
    assert rewards == [PAPER_REWARDS.step] * 13 + [PAPER_REWARDS.success]
    assert info["success"] and info["goal"] == GOALS.index(("red", "ball"))
    assert obs[5, 5, 0] == obs[2, 2, 0] == 1  # both balls gone: empty cells


def test_a_wrong_pickup_fails_and_each_stage_has_its_own_step_limit():
    env, *_ = trap_env()
    _, reward, terminated, _, info = env.step(PICKUP)  # the red ball: a ball, stage 1 met
    assert (reward, terminated, info["stage"]) == (PAPER_REWARDS.step, False, 1)
    assert not info["goals_present"][GOALS.index(("red", "ball"))]
    for k in range(50):  # the second stage cannot be met now; its 50 steps run out
        _, _, terminated, truncated, info = env.step(LEFT)
        assert truncated == (k == 49) and not terminated
    env, *_ = trap_env()
    for action in TRAP_PATH[:7]:  # the blue ball
        _, _, _, _, info = env.step(action)
    assert info["stage"] == 1
    set_layout(env, {(2, 2): ("red", "key")}, (2, 3), 3)  # a red key in front: not a ball
    _, reward, terminated, _, info = env.step(PICKUP)
    assert (reward, terminated, info["success"]) == (PAPER_REWARDS.failure, True, False)


def test_every_stage_has_an_object_and_every_object_can_be_reached():
    for stages, distractors in (("pickup_red then pickup_ball then pickup_red", 4),
                                ("pickup_key and not pickup_blue then pickup_key", 1)):
        env = PickUpSeqEnv(stages, num_distractors=distractors)
        masks = sequence_masks(stages)
        for seed in range(100):
            _, info = env.reset(seed=seed)
            goals = env.room_goals
            assert len(goals) == len(masks) + distractors
            assert all(mask >> g & 1 for mask, g in zip(masks, goals, strict=False))
            assert fewest_steps(env.gen_obs(), stages) < np.inf
    again = PickUpSeqEnv(stages, num_distractors=distractors)
    assert np.array_equal(again.reset(seed=7)[0], env.reset(seed=7)[0])


def test_registered_sequential_ids_and_the_checker():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    for env_id, shape in [("goalgebra/PickUpSeq-v0", (7, 7, 3)),
                          ("goalgebra/PickUpSeq-4Dist-v0", (7, 7, 3)),
                          ("goalgebra/PickUpSeqRGB-v0", (84, 84, 3))]:
        obs, info = gym.make(env_id).reset(seed=0)
        assert obs.shape == shape and len(info["task"].split(" then ")) == 2
        assert " then " in info["mission"]
    check_env(PickUpSeqEnv(), skip_render_check=True)
    with pytest.raises(UnsatisfiableTask):
        PickUpSeqEnv("pickup_red then pickup_red and pickup_blue")
    with pytest.raises(ValueError, match="num_stages"):
        PickUpSeqEnv(num_stages=4)
    with pytest.raises(ValueError, match="3 stages and 1 distractors do not fit a room of size 5"):
        PickUpSeqEnv("pickup_red then pickup_ball then pickup_key", room_size=5)


# --- the exact planner against a breadth-first search over the env itself --------------------


def search_fewest_steps(env: PickUpSeqEnv) -> float:
    """Breadth-first over copies of the env stepped by its own ``step``: the fewest steps to
    success (inf when none within 30)."""
    frontier, seen = [env], set()
    for depth in range(1, 31):
        following = []
        for state in frontier:
            for action in (LEFT, RIGHT, FORWARD, PICKUP):
                child = copy.deepcopy(state)
                obs, _, terminated, truncated, info = child.step(action)
                if info["success"]:
                    return depth
                key = (obs.tobytes(), info["stage"])
                if not terminated and key not in seen:
                    seen.add(key)
                    following.append(child)
        frontier = following
    return np.inf


@pytest.mark.parametrize("stages", ["pickup_ball then pickup_red", "pickup_red or pickup_key "
                                    "then pickup_ball then not pickup_red",
                                    "pickup_box then pickup_box"])
def test_the_planner_agrees_with_search_in_small_rooms(stages):
    env = PickUpSeqEnv(stages, room_size=5 if " then " not in stages[12:] else 6,
                       num_distractors=1)
    for seed in range(6):
        obs, _ = env.reset(seed=seed)
        assert fewest_steps(obs, stages) == search_fewest_steps(env), seed


def test_the_planner_on_the_trap_worked_by_hand():
    _, obs, _ = trap_env()
    assert fewest_steps(obs, TRAP) == len(TRAP_PATH) == 14
    assert fewest_steps(obs, "pickup_red and pickup_ball then pickup_ball") == 1 + 7  # pickup
    assert fewest_steps(obs, "pickup_red and pickup_ball then pickup_key") == np.inf


# --- acting -------------------------------------------------------------------------------------


def act(env, obs, info, policy) -> tuple[bool, int]:
    for steps in itertools.count(1):
        action = policy(obs[None], info["goals_present"][None], np.array([info["stage"]]))
        obs, _, terminated, truncated, info = env.step(int(action[0]))
        if terminated or truncated:
            return info["success"], steps


def test_the_lookahead_spares_the_object_a_later_stage_needs_greedy_stages_do_not():
    values = ExactValues()
    env, obs, info = trap_env()
    assert act(env, obs, info, SequencePolicy(values, TRAP)) == (True, 14)
    env, obs, info = trap_env()
    assert act(env, obs, info, SequencePolicy(values, TRAP, lookahead=False))[0] is False


def test_exact_values_with_the_lookahead_succeed_near_the_planners_steps():
    values = ExactValues()
    for _, _, truth in sequence_evaluation()[::8]:
        episodes = run_sequences(SequencePolicy(values, truth), 12, seed=3, num_distractors=4)
        assert all(e.success for e in episodes), truth
        assert all(e.steps >= e.planner_steps for e in episodes)  # the planner is a bound
        assert np.mean([e.steps for e in episodes]) <= 1.1 * np.mean(
            [e.planner_steps for e in episodes]), truth


# --- the command line ---------------------------------------------------------------------------


def test_follow_evaluate_and_parse_missions_in_time(tmp_path):
    gif = str(tmp_path / "seq.gif")
    result = cli("follow", "pick up a key after you pick up the red ball", "--grammar-parser",
                 "--gif", gif)
    assert result.returncode == 0, result.stderr
    assert "expression: pickup_red and pickup_ball then pickup_key" in result.stdout
    assert "stages:     2 of 2 done" in result.stdout
    import imageio.v2 as imageio

    frames = imageio.mimread(gif)
    assert frames[0].shape == (224 + 28, 224, 3)
    result = cli("evaluate", "--tasks", TRAP, "--episodes", "20", "--json")
    report = json.loads(result.stdout)["tasks"][canonical_sequence(TRAP)]
    assert report["success"] == 1.0 and report["steps_over_planner"] < 1.05
    result = cli("parse", "pickup_red then not pickup_box", "--json")
    assert json.loads(result.stdout)["mission"] == ("pick up a red object, then pick up a ball "
                                                     "or key")
    one_line_error(cli("follow", "pick up the red ball, then", "--grammar-parser"),
                   "'then' is left over")
    one_line_error(cli("evaluate", "--tasks", "pickup_red then pickup_red and pickup_blue"),
                   "accepts no object")
    one_line_error(cli("parse", "pickup_red then"), "ends too early")


def test_learned_values_in_rooms_more_crowded_than_their_own_get_a_note(small_run):
    run, *_ = small_run  # 5 x 5 rooms, one distractor: two objects
    result = cli("evaluate", "--policy", "learned", "--run", run, "--room-size", "5", "--tasks",
                 "pickup_red then pickup_ball", "--episodes", "2", "--json")
    assert result.returncode == 0, result.stderr
    assert "rooms hold up to 3 objects; the values were learned in rooms of at most 2" in \
        result.stderr
    assert json.loads(result.stdout)["mean_success"] >= 0
    result = cli("evaluate", "--policy", "learned", "--run", run, "--room-size", "5",
                 "--tasks", "pickup_red", "--episodes", "2", "--json")
    assert result.returncode == 0 and "note" not in result.stderr


@pytest.mark.parametrize("lookahead", [True, False])
def test_the_sequence_policy_acts_among_the_actions_that_change_the_room(lookahead):
    env = PickUpSeqEnv(task=("pickup_red", "pickup_ball"), num_distractors=1)
    obs, info = env.reset(seed=4)
    move = 2 if env.grid.get(*env.front_pos) is None else 0  # forward if it moves, else left
    args = obs[None], info["goals_present"][None], np.array([0])
    for obs_type, action in (("symbolic", move), ("rgb", 6)):  # done (a no-op) rated best
        policy = SequencePolicy(DoneIsBest(obs_type), ("pickup_red", "pickup_ball"), lookahead)
        assert policy(*args).tolist() == [action]
