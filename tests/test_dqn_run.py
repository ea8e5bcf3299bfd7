"""A train-values run folder: checkpoints round-trip, resume exactly after an interruption or a
SIGKILL at any point of a save, broken runs fail with one line; the paper preset's path."""

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from goalgebra.core.algebra import VALUE_FUNCTIONS
from goalgebra.core.env import PickUpObjEnv
from goalgebra.storage import CheckpointError
from goalgebra.values.dqn import make_config
from goalgebra.values.dqn_run import load_run, train
from goalgebra.values.qnets import LearnedValues, NatureCNN, PerGoalQNetwork
from tests.conftest import cli, one_line_error
from tests.test_dqn import QUIET

pytestmark = pytest.mark.slow  # learning runs, kills and resumes, worker pools


def version(run) -> Path:
    return sorted(Path(run).glob("ckpt-*"))[-1]


def test_checkpoint_round_trip(small_run):
    run, config, learners = small_run
    loaded = load_run(run)
    assert loaded.config == config and loaded.meta["finished"]
    obs = np.stack([PickUpObjEnv(room_size=5).reset(seed=s)[0] for s in range(8)])
    a, b = LearnedValues(learners)(obs), LearnedValues(loaded.learners)(obs)
    assert set(a) == set(VALUE_FUNCTIONS)
    for name in VALUE_FUNCTIONS:
        torch.testing.assert_close(a[name], b[name], rtol=0, atol=0)
    rows = Path(run, "metrics.csv").read_text().splitlines()
    assert rows[0].startswith("value_functions,env_steps") and len(rows) >= 2
    assert len(list(Path(run).glob("ckpt-*"))) == 1  # older versions removed


def test_a_finished_run_is_not_overwritten(small_run):
    run, config, _ = small_run
    with pytest.raises(CheckpointError, match="finished run; choose another --run"):
        train(config, run, **QUIET)
    with pytest.raises(CheckpointError, match="nothing to resume"):
        train(config, run, resume=True, **QUIET)


def small_config(**kw):
    base = dict(room_size=5, max_steps=3_200, eval_every=1_600, checkpoint_every=10**9,
                eval_episodes=2, learning_starts=400, target_success=1.1, buffer_size=4_000)
    return make_config(**{**base, **kw})


def test_interrupted_run_resumes_without_losing_progress(tmp_path):
    run = str(tmp_path / "interrupted")
    config = small_config()

    def interrupt(line):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(config, run, progress=False, log=interrupt)
    state = load_run(run, with_training_state=True)
    steps, updates = state.learners[0].env_steps, state.learners[0].updates
    assert steps == 1_600 and updates > 0 and state.replay.size == 1_600
    assert not state.meta["finished"]
    with pytest.raises(CheckpointError, match="pass --resume"):
        train(config, run, **QUIET)
    resumed = train(config, run, resume=True, **QUIET)
    assert resumed[0].env_steps == 3_200 and resumed[0].updates > updates
    rows = Path(run, "metrics.csv").read_text().splitlines()[1:]
    assert [int(r.split(",")[1]) for r in rows] == [1_600, 3_200]


# A training run in a subprocess that kills itself (SIGKILL) at one point of its saves:
# fault injection from outside the code under test, by wrapping the calls a save makes.
HARNESS = """
import os, shutil, signal, sys
import safetensors.torch
import torch
torch.set_num_threads(1)
from goalgebra import storage
from goalgebra.values.dqn import make_config
from goalgebra.values.dqn_run import train
point, n, run = sys.argv[1], int(sys.argv[2]), sys.argv[3]
calls = {"n": 0}
def after(fn, when):
    def wrapped(*a, **k):
        if when == "before":
            calls["n"] += 1
            if calls["n"] == n:
                os.kill(os.getpid(), signal.SIGKILL)
        out = fn(*a, **k)
        if when == "after":
            calls["n"] += 1
            if calls["n"] == n:
                os.kill(os.getpid(), signal.SIGKILL)
        return out
    return wrapped
if point == "mid-save":  # the k-th weights file written, the version not complete
    safetensors.torch.save_file = after(safetensors.torch.save_file, "after")
elif point == "before-rename":
    storage.os.rename = after(os.rename, "before")
elif point == "before-cleanup":  # the new version in place, the old one not yet removed
    storage.shutil.rmtree = after(shutil.rmtree, "before")
config = make_config(room_size=5, max_steps=2_400, eval_every=800, checkpoint_every=400,
                     eval_episodes=2, learning_starts=400, target_success=1.1,
                     buffer_size=4_000, seed=3)
train(config, run, resume=os.path.exists(run), progress=False, log=lambda _: None)
"""


def final_weights(run):
    from safetensors.torch import load_file

    return load_file(str(version(run) / "model.safetensors"))


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    run = str(tmp_path_factory.mktemp("kill") / "whole")
    result = subprocess.run([sys.executable, "-c", HARNESS, "none", "0", run],
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    return run


@pytest.mark.parametrize("point, n", [("mid-save", 3), ("mid-save", 6), ("before-rename", 2),
                                      ("before-cleanup", 3)])
def test_a_run_killed_during_a_save_resumes_to_the_uninterrupted_result(point, n, uninterrupted,
                                                                        tmp_path):
    run = str(tmp_path / "killed")
    killed = subprocess.run([sys.executable, "-c", HARNESS, point, str(n), run],
                            capture_output=True, text=True, timeout=600)
    assert killed.returncode == -9, killed.stderr  # it did die where it was told to
    resumed = subprocess.run([sys.executable, "-c", HARNESS, "none", "0", run],
                             capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr
    whole, again = final_weights(uninterrupted), final_weights(run)
    assert whole.keys() == again.keys()
    for k in whole:
        assert torch.equal(whole[k], again[k]), k
    assert not [n for n in os.listdir(run) if n.startswith(".partial-")]


def _corrupt(run, tmp_path, how):
    broken = tmp_path / how
    shutil.copytree(run, broken)
    v = version(broken)
    model = v / "model.safetensors"
    manifest = json.loads((v / "manifest.json").read_text())

    def forge():  # rewrite the manifest's checksum, so that only the contents tell
        manifest["files"]["model.safetensors"] = hashlib.sha256(model.read_bytes()).hexdigest()
        (v / "manifest.json").write_text(json.dumps(manifest))

    if how == "truncated":
        model.write_bytes(model.read_bytes()[:1000])
    elif how == "tampered":
        data = bytearray(model.read_bytes())
        data[-5] ^= 0xFF
        model.write_bytes(bytes(data))
    elif how == "missing":
        model.unlink()
    elif how == "manifest":
        (v / "manifest.json").write_text("{not json")
    elif how == "no version":
        shutil.rmtree(v)
    elif how == "forged":  # weights replaced, checksum updated: shapes no longer fit
        from safetensors.torch import save_file
        save_file({"0.net.body.0.weight": torch.zeros(3, 3)}, str(model))
        forge()
    elif how == "nan":
        from safetensors.torch import load_file, save_file
        weights = load_file(str(model))
        weights["0.net.body.0.weight"][0, 0] = float("nan")
        save_file(weights, str(model))
        forge()
    elif how in ("config", "state"):
        if how == "config":
            manifest["meta"]["config"]["hidden"] = "abc"
        else:
            manifest["meta"]["learners"] = [1, 2, 3]
        (v / "manifest.json").write_text(json.dumps(manifest))
    return str(broken)


@pytest.mark.parametrize("how, message", [
    ("truncated", "does not match its recorded checksum"),
    ("tampered", "does not match its recorded checksum"),
    ("missing", "is missing"),
    ("manifest", "is corrupt"),
    ("no version", "holds no saved run"),
    ("forged", "does not load"),
    ("nan", "non-finite weights"),
    ("config", "'hidden' cannot be 'abc'"),
    ("state", "does not load"),
])
def test_broken_checkpoints_give_one_line(small_run, tmp_path, how, message):
    broken = _corrupt(small_run[0], tmp_path, how)
    with pytest.raises(CheckpointError, match=message):
        load_run(broken)
    one_line_error(cli("evaluate", "--policy", "learned", "--run", broken, "--episodes", "2"),
                   message)


def test_learned_policy_cli_evaluate_json(small_run):
    result = cli("evaluate", "--policy", "learned", "--run", small_run[0], "--tasks",
                 "pickup_red and pickup_ball", "--episodes", "10", "--room-size", "5", "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["tasks"]["pickup_red and pickup_ball"]["episodes"] == 10
    one_line_error(cli("evaluate", "--policy", "learned", "--episodes", "2"), "needs --run")
    one_line_error(cli("evaluate", "--policy", "learned", "--run", small_run[0]),
                   "learned in rooms of size 5")


def test_table_primitives(small_run, tmp_path):
    out = tmp_path / "table.csv"
    result = cli("table", "primitives", "--runs", small_run[0], small_run[0], "--episodes", "10",
                 "--csv", str(out))
    assert result.returncode == 0, result.stderr
    assert "| pickup_red |" in result.stdout and "0.996 ± 0.005" in result.stdout
    lines = out.read_text().splitlines()
    assert lines[0].startswith("task,success_mean,success_std") and len(lines) == 10


def test_two_runs_in_one_folder_are_refused(tmp_path):
    from goalgebra.storage import locked

    run = str(tmp_path / "busy")
    with locked(run):
        one_line_error(cli("train-values", "--run", run, "--max-steps", "2000", "--quiet"),
                       "is in use by goalgebra pid")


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
