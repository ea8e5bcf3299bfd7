"""The non-compositional baseline: it learns an easy task, reads any mission, resumes."""

import dataclasses
import os
import signal
import subprocess
import sys

import numpy as np
import pytest
import torch

from goalgebra.core.env import PickUpObjEnv
from goalgebra.experiments.baseline import (
    BaselineConfig,
    Learner,
    batch_tokens,
    run_baseline,
    tokens,
)
from tests.conftest import refused_here


def test_the_tokeniser_takes_a_200_word_mission_and_unknown_words():
    mission = " ".join(["pick up the red ball"] * 40)  # 200 words
    assert len(tokens(mission)) == 200
    assert tokens("grab the violet sphere")[0] == tokens("xyzzy")[0]  # unknown words: one id
    ids, lengths = batch_tokens([mission, "pick up the red ball"], "cpu")
    assert ids.shape == (2, 200) and lengths.tolist() == [200, 5]
    learner = Learner(BaselineConfig(), PickUpObjEnv().observation_space.shape)
    long, short = learner.net.encode(ids, lengths)  # padding does not reach the short one
    alone = learner.net.encode(*batch_tokens(["pick up the red ball"], "cpu"))[0]
    torch.testing.assert_close(short, alone)
    assert long.shape == short.shape


def test_reading_all_missions_in_one_batch_acts_on_each_rows_own_mission():
    """``Learner.successes`` runs every mission as a job of one batch: each row must act as
    the single-mission policy (``act``) of its own job's mission does. The oracle is ``act``,
    one mission at a time, on the same observation; a random net acts differently for some
    missions, so a row that read another row's mission would show."""
    from goalgebra.core.algebra import reading_sets
    from goalgebra.core.rollout import RoomBatch

    torch.manual_seed(0)
    learner = Learner(BaselineConfig(), PickUpObjEnv().observation_space.shape)
    missions, truths = (list(x) for x in reading_sets()["zero_shot"])
    rooms, policies = RoomBatch(8), []
    run_jobs = rooms.run_jobs
    rooms.run_jobs = lambda act, *a: policies.append(act) or run_jobs(act, *a)
    learner.successes(rooms, missions, truths, 1, seed=1)
    obs = np.repeat(rooms.obs[:1], len(missions), axis=0)
    job = np.arange(len(missions))[::-1].copy()  # rows in another order than the jobs
    want = [int(learner.act(obs[:1], learner.missions.index(missions[j]))[0]) for j in job]
    assert len(set(want)) > 1  # the missions' policies differ on this room
    assert policies[0](obs, np.repeat(rooms.present[:1], len(job), axis=0), job).tolist() == want


EASY = BaselineConfig(trials=1, tasks=1, num_distractors=0, room_size=5, max_steps=8_000,
                      check_every=1_000, check_episodes=20, read_episodes=1, learning_starts=500)


@pytest.mark.slow
def test_the_baseline_learns_an_easy_task(tmp_path):
    """One object in a small room (3 x 3 inside): reach it and pick it up."""
    torch.set_num_threads(1)
    record = run_baseline(EASY, str(tmp_path), log=lambda _: None)[0]
    assert record["solved"] == [True], record["steps"]
    assert record["steps"][0] < EASY.max_steps and record["updates"][0] > 0
    assert record["env_steps"][0] >= record["steps"][0]  # the checks' episodes count too


@pytest.mark.slow
def test_a_killed_trial_resumes_without_losing_finished_tasks(tmp_path):
    config = dataclasses.replace(EASY, tasks=2, max_steps=600, check_every=300)
    out = str(tmp_path / "run")
    script = ("import sys, torch\ntorch.set_num_threads(1)\n"
              "from goalgebra.experiments.baseline import BaselineConfig, run_baseline\n"
              f"run_baseline(BaselineConfig(**{dataclasses.asdict(config)!r}), {out!r})\n")
    proc = subprocess.Popen([sys.executable, "-u", "-c", script], stdout=subprocess.PIPE,
                            text=True)
    for line in proc.stdout:  # kill it once its first task is saved
        if "task  1" in line:
            proc.send_signal(signal.SIGKILL)
            break
    proc.wait(timeout=300)
    saved = os.path.join(out, "trial-0")
    assert proc.returncode == -9 and os.listdir(saved)
    lines = []  # asked for one more trial now: the count of trials is not a trial's setting
    records = run_baseline(dataclasses.replace(config, trials=2), out, log=lines.append)
    assert [len(r["steps"]) for r in records] == [2, 2]
    assert not any("trial 0 task  1" in line for line in lines)
    assert any("trial 0 task  2" in line for line in lines)
    assert any("trial 1 task  1" in line for line in lines)


@pytest.mark.slow
def test_the_paper_preset_runs_on_a_tiny_budget(tmp_path):
    config = BaselineConfig(preset="paper", obs_type="rgb", hidden=512, trials=1, tasks=1,
                            max_steps=40, check_every=40, check_episodes=2, read_episodes=1,
                            learning_starts=16, batch_size=4, buffer_size=100, num_envs=2)
    record = run_baseline(config, str(tmp_path), log=lambda _: None)[0]
    assert record["steps"] == [40] and record["updates"][0] > 0


@pytest.mark.parametrize("args, message", [
    (["baseline", "--trials", "0", "--out", "x"], "must be at least 1"),
    (["baseline", "--lr", "-1", "--out", "x"], "'lr' must be above 0"),
])
def test_bad_baseline_options_get_one_line(args, message, capsys):
    refused_here(capsys, args, message)
