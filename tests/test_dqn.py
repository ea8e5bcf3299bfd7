"""Deep Q-learning: a short run learns, checkpoints round-trip and resume, broken runs fail
with one line, and the paper preset's full path runs on a tiny budget."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from goalgebra.algebra import CONJUNCTIONS, VALUE_FUNCTIONS
from goalgebra.dqn import (
    CheckpointError,
    LearnedValues,
    NatureCNN,
    PerGoalQNetwork,
    load_run,
    make_config,
    train,
)
from goalgebra.env import PickUpObjEnv
from goalgebra.rollout import evaluate
from goalgebra.values import ComposedPolicy

QUIET = {"progress": False, "log": lambda _: None}


def cli(*args):
    return subprocess.run([sys.executable, "-m", "goalgebra.cli", *args], capture_output=True,
                          text=True, timeout=600)


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """A short default-preset run in a small room (5 x 5, 3 x 3 inside)."""
    run = str(tmp_path_factory.mktemp("runs") / "small")
    torch.manual_seed(0)
    config = make_config(room_size=5, max_steps=12_000, eps_steps=6_000, eval_every=6_000,
                         checkpoint_every=6_000, eval_episodes=10, updates_per_step=2, seed=0)
    learners = train(config, run, **QUIET)
    return run, config, learners


def test_short_training_run_learns_the_small_room(small_run):
    run, config, learners = small_run
    values = LearnedValues(learners)
    report = evaluate(lambda t: ComposedPolicy(values, t), CONJUNCTIONS, episodes=30, seed=0,
                      **config.room())
    assert report["mean_success"] >= 0.9, report["mean_success"]
    rows = Path(run, "metrics.csv").read_text().splitlines()
    assert rows[0].startswith("value_functions,env_steps")
    assert len(rows) >= 2


def test_checkpoint_round_trip(small_run):
    run, config, learners = small_run
    loaded_config, loaded, _, state = load_run(run)
    assert loaded_config == config and state["finished"]
    obs = np.stack([PickUpObjEnv(room_size=5).reset(seed=s)[0] for s in range(8)])
    a, b = LearnedValues(learners)(obs), LearnedValues(loaded)(obs)
    assert set(a) == set(VALUE_FUNCTIONS)
    for name in VALUE_FUNCTIONS:
        torch.testing.assert_close(a[name], b[name], rtol=0, atol=0)


def test_a_finished_run_is_not_overwritten(small_run):
    run, config, _ = small_run
    with pytest.raises(CheckpointError, match="finished run; choose another --run"):
        train(config, run, **QUIET)
    with pytest.raises(CheckpointError, match="nothing to resume"):
        train(config, run, resume=True, **QUIET)


def test_interrupted_run_resumes_without_losing_progress(tmp_path):
    run = str(tmp_path / "interrupted")
    config = make_config(room_size=5, max_steps=3_200, eval_every=1_600, checkpoint_every=10**9,
                         eval_episodes=2, learning_starts=400, target_success=1.1)
    seen = []

    def interrupt(line):
        seen.append(line)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(config, run, progress=False, log=interrupt)
    _, learners, replay, state = load_run(run, with_training_state=True)
    steps, updates = learners[0].env_steps, learners[0].updates
    assert steps == 1_600 and updates > 0 and replay.size == 1_600 and not state["finished"]
    with pytest.raises(CheckpointError, match="pass --resume"):
        train(config, run, **QUIET)
    resumed = train(config, run, resume=True, **QUIET)
    assert resumed[0].env_steps == 3_200 and resumed[0].updates > updates
    rows = Path(run, "metrics.csv").read_text().splitlines()[1:]
    assert [int(r.split(",")[1]) for r in rows] == [1_600, 3_200]


def _corrupt(run, tmp_path, how):
    broken = tmp_path / how
    broken.mkdir()
    for name in os.listdir(run):
        (broken / name).write_bytes(Path(run, name).read_bytes())
    model = broken / "model.safetensors"
    if how == "truncated":
        model.write_bytes(model.read_bytes()[:1000])
    elif how == "tampered":
        data = bytearray(model.read_bytes())
        data[-5] ^= 0xFF
        model.write_bytes(bytes(data))
    elif how == "missing":
        model.unlink()
    elif how == "config":
        (broken / "config.json").write_text("{not json")
    elif how == "forged":  # weights replaced, checksum updated: shapes no longer fit
        from safetensors.torch import save_file
        save_file({"0.net.body.0.weight": torch.zeros(3, 3)}, str(model))
        state = json.loads((broken / "state.json").read_text())
        import hashlib
        state["sha256"]["model.safetensors"] = hashlib.sha256(model.read_bytes()).hexdigest()
        (broken / "state.json").write_text(json.dumps(state))
    return str(broken)


@pytest.mark.parametrize("how, message", [
    ("truncated", "does not match its recorded checksum"),
    ("tampered", "does not match its recorded checksum"),
    ("missing", "is missing"),
    ("config", "is corrupt"),
    ("forged", "does not load"),
])
def test_broken_checkpoints_give_one_line(small_run, tmp_path, how, message):
    broken = _corrupt(small_run[0], tmp_path, how)
    with pytest.raises(CheckpointError, match=message):
        load_run(broken)
    result = cli("evaluate", "--policy", "learned", "--run", broken, "--episodes", "2")
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and message in result.stderr


def test_learned_policy_cli_evaluate_json(small_run):
    result = cli("evaluate", "--policy", "learned", "--run", small_run[0], "--tasks",
                 "pickup_red and pickup_ball", "--episodes", "10", "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["tasks"]["pickup_red and pickup_ball"]["episodes"] == 10
    missing = cli("evaluate", "--policy", "learned", "--episodes", "2")
    assert missing.returncode == 2 and "needs --run" in missing.stderr


def test_table_primitives(small_run, tmp_path):
    out = tmp_path / "table.csv"
    result = cli("table", "primitives", "--runs", small_run[0], small_run[0], "--episodes", "10",
                 "--csv", str(out))
    assert result.returncode == 0, result.stderr
    assert "| pickup_red |" in result.stdout and "0.996 ± 0.005" in result.stdout
    lines = out.read_text().splitlines()
    assert lines[0].startswith("task,success_mean,success_std") and len(lines) == 10


def test_paper_preset_full_path_on_a_tiny_budget(tmp_path):
    """Pixels in, a Nature-CNN DQN per goal for each value function, trained one value function
    at a time, checkpointed, and evaluated through the CLI."""
    run = str(tmp_path / "paper")
    config = make_config("paper", max_steps=160, learning_starts=60, batch_size=4,
                         buffer_size=200, eval_every=160, checkpoint_every=160, eval_episodes=2,
                         value_functions=["pickup_key"], seed=1)
    assert config.obs_type == "rgb" and config.lr == 1e-3 and config.eps_steps == 1_000_000
    learners = train(config, run, **QUIET)
    assert [x.names for x in learners] == [["pickup_key"]]
    for learner in learners:
        assert isinstance(learner.net, PerGoalQNetwork) and len(learner.net.goals) == 18
        assert isinstance(learner.net.goals[0], NatureCNN)
        assert learner.env_steps == 160
    assert learners[0].updates > 0
    result = cli("evaluate", "--policy", "learned", "--run", run, "--tasks", "pickup_key",
                 "--episodes", "2", "--json")
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["tasks"]["pickup_key"]["episodes"] == 2


def test_egocentric_view_turns_with_the_agent():
    """An object one cell ahead of the agent is straight above the centre whichever way the
    agent faces; one cell to its right is right of the centre."""
    from goalgebra.dqn import egocentric

    env = PickUpObjEnv(num_distractors=0)
    env.reset(seed=0)
    target = next(o for o in (env.grid.get(x, y) for x in range(7) for y in range(7))
                  if o is not None and o.type != "wall")
    env.grid.set(*target.cur_pos, None)
    env.room_grid[0][0].objs = [target]
    center = 5  # 2 * 7 - 3 = 11 cells across

    def view_with_object_at(x, y):
        target.cur_pos = (x, y)
        env._static = env._encode_room()  # the room encoding is built from its objects
        return egocentric(torch.as_tensor(env.gen_obs()[None]))

    for d, (dx, dy) in enumerate([(1, 0), (0, 1), (-1, 0), (0, -1)]):
        env.agent_pos, env.agent_dir = (3, 3), d
        wall, kind = view_with_object_at(3 + dx, 3 + dy)
        assert kind[0, center - 1, center] >= 0 and (kind[0] >= 0).sum() == 1
        assert not wall[0, center - 1, center] and wall[0, 0].all()
        right = (-dy, dx)  # minigrid's y axis points down
        _, kind = view_with_object_at(3 + right[0], 3 + right[1])
        assert kind[0, center, center + 1] >= 0
