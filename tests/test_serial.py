"""Tasks learned in series: the harness, its folder, its summary, and the presets."""

import dataclasses
import json

import pytest

from goalgebra.core.algebra import CONJUNCTIONS, goal_indices, parse
from goalgebra.experiments.records import CSV_COLUMNS, load_trials, summarize
from goalgebra.experiments.serial import PRESETS, SerialConfig, run_serial
from goalgebra.translators.finetune import FinetuneConfig
from goalgebra.translators.pointer import PointerConfig
from goalgebra.translators.seq2seq import Seq2SeqConfig
from goalgebra.values.exact import ExactValues
from tests.conftest import cli, one_line_error

QUIET = {"log": lambda _: None}


def test_presets_hold_the_documented_settings():
    best, paper = PRESETS["best"], PRESETS["paper"]
    assert best == SerialConfig()  # the default everywhere
    assert best.translator == PointerConfig(design="mix", init="pretrained", distinct=True,
                                            repeat_prior=0.0, end_prior=0.5, coverage=5.0,
                                            query_gain=1.0)
    assert (best.finetune.check_every, best.finetune.solved_by, best.finetune.lr,
            best.finetune.entropy_bonus, best.finetune.max_steps) == \
        (5, "equivalence", 3e-3, 0.05, 200)
    assert best.trials == 10 and best.tasks == 18
    assert isinstance(paper.translator, Seq2SeqConfig) and paper.translator.model == "minilm"
    f = paper.finetune
    assert (f.check_every, f.solved_by, f.check_episodes, f.solved_successes, f.lr) == \
        (100, "rollouts", 100, 95, 1e-4)
    extended = PRESETS["extended"]
    assert (extended.paraphrase_tasks, extended.rehearsal, extended.finetune.entropy_bonus,
            extended.finetune.adam_eps, extended.finetune.solved_confidence,
            extended.translator.context_gain) == (18, True, 0.0, 1e-5, 0.9, 1.0)


@pytest.mark.slow
def test_tasks_in_series_transfer_and_an_interrupted_run_keeps_its_trials(tmp_path):
    tune = FinetuneConfig(check_every=1, max_steps=60)
    config = SerialConfig(translator=PointerConfig(design="copy", distinct=False,
                                                   repeat_prior=10.0, end_prior=None,
                                                   coverage=0.0),
                          finetune=tune, trials=1, tasks=4)
    records = run_serial(config, str(tmp_path), ExactValues(), **QUIET)
    assert len(records) == 1 and all(records[0]["solved"])
    assert sum(records[0]["zero_shot"][-1]) >= 16  # 4 tasks trained, 18 missions read
    more = dataclasses.replace(config, trials=2)  # a second call adds a trial, keeps the first
    again = run_serial(more, str(tmp_path), ExactValues(), **QUIET)
    assert again[0] == records[0] and len(load_trials(str(tmp_path))) == 2
    summary = summarize(again)
    assert summary["trials"] == 2 and len(summary["zero_shot_mean"]) == 5
    rows = (tmp_path / "results.csv").read_text().splitlines()
    assert rows[0] == ",".join(CSV_COLUMNS) and len(rows) == 1 + 2 * 4
    assert [r.split(",")[:2] for r in rows[1:3]] == [["0", "1"], ["0", "2"]]


@pytest.mark.slow
def test_one_task_learned_with_the_best_preset_reads_every_mission(tmp_path):
    """The transfer experiment's headline in miniature: after the first task (5 steps, the
    check interval) the 18 missions, the other wordings and the synonym missions are all read
    right, so the second task costs 0 steps."""
    from goalgebra.translators.models import load_translator

    config = dataclasses.replace(PRESETS["best"], trials=1, tasks=2)
    record = run_serial(config, str(tmp_path), ExactValues(), save_models=True, **QUIET)[0]
    assert sum(record["zero_shot"][0]) == 0 and record["steps"] == [5, 0]
    assert all(record["zero_shot"][1]) and all(record["other_wordings"][1])
    assert all(record["synonyms"][1])  # "pick up the violet sphere", ...
    assert record["env_steps"] == [0, 0] and record["updates"][1] == 0
    # the expressions read are kept beside their marks: right where the goal set is the truth's
    assert [len(texts) for texts in record["readings"]] == [18, 18, 18]
    for texts, marks in zip(record["readings"], record["zero_shot"], strict=True):
        assert marks == [goal_indices(parse(text)) == goal_indices(truth)
                         for text, truth in zip(texts, CONJUNCTIONS, strict=True)]
    back, meta = load_translator(str(tmp_path / "trial-0"))
    assert back.distinct and meta["config"]["coverage"] == 5.0


def test_a_series_of_the_whole_language_learns_the_paraphrases_after_the_extended_tasks(
        tmp_path):
    from goalgebra.core.algebra import EXTENDED_TRAINING, PARAPHRASE_TRAINING

    config = dataclasses.replace(PRESETS["extended"], trials=1, tasks=1, extended_tasks=1,
                                 paraphrase_tasks=2, read_extended=False)
    record = run_serial(config, str(tmp_path), ExactValues(), **QUIET)[0]
    assert record["order"][1:] == [EXTENDED_TRAINING[0][0]] + \
        [task for _, task in PARAPHRASE_TRAINING[:2]]
    assert all(record["solved"]) and len(record["steps"]) == 4
    with pytest.raises(ValueError, match="at most 18"):
        SerialConfig(paraphrase_tasks=19)


@pytest.mark.slow
def test_a_series_of_one_task_summarises_without_ratios(tmp_path):
    config = dataclasses.replace(PRESETS["best"], trials=1, tasks=1)
    summary = summarize(run_serial(config, str(tmp_path), ExactValues(), **QUIET))
    assert summary["task2_reduction"] is None and summary["solved_at_zero_after_third"] is None
    assert len(summary["zero_shot_mean"]) == 2


@pytest.mark.slow
def test_serial_refuses_a_folder_of_another_configuration_and_bad_options(tmp_path):
    (tmp_path / "trials.jsonl").write_text(json.dumps({"trial": 0, "steps": [1]}) + "\n")
    (tmp_path / "config.json").write_text("{}")
    one_line_error(cli("serial", "--out", str(tmp_path)), "another configuration")
    one_line_error(cli("plot", str(tmp_path / "nothing")), "no finished trial")
    one_line_error(cli("serial", "--design", "seq2seq", "--end-prior", "1", "--out",
                       str(tmp_path / "new")), "not an option of --design seq2seq")
    one_line_error(cli("serial", "--tasks", "0", "--out", str(tmp_path / "new")),
                   "at least 1")
    one_line_error(cli("serial", "--tasks", "19", "--out", str(tmp_path / "new")),
                   "at most 18")


@pytest.mark.slow
def test_a_killed_serial_run_keeps_its_finished_trials_and_reruns_the_interrupted_one(
        tmp_path):
    import signal
    import subprocess
    import sys

    out = str(tmp_path / "run")
    args = [sys.executable, "-u", "-m", "goalgebra.cli", "serial", "--trials", "2", "--tasks",
            "2", "--executor", "inline", "--out", out]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, text=True)
    for line in proc.stdout:
        if line.startswith("trial 1 task  1"):  # trial 0 is saved, trial 1 half done
            proc.send_signal(signal.SIGKILL)
            break
    proc.wait(timeout=300)
    assert proc.returncode == -9
    first = (tmp_path / "run" / "trials.jsonl").read_text()
    assert len(first.splitlines()) == 1
    result = cli("serial", "--trials", "2", "--tasks", "2", "--executor", "inline", "--out", out)
    assert result.returncode == 0, result.stderr
    assert "trial 0 task" not in result.stdout and "trial 1 task  1" in result.stdout
    lines = (tmp_path / "run" / "trials.jsonl").read_text().splitlines()
    assert lines[0] == first.strip() and len(lines) == 2


def test_a_folder_refuses_trials_from_other_pretrained_weights(tmp_path):
    """A `pretrain` folder made again holds other weights where the corpus (the installed
    packages' docstrings) moved: trials started from each must not be averaged as one arm.
    The same weights written again are accepted, though safetensors orders the file's header
    differently in each process; so is a folder that recorded the file's checksum."""
    import os

    import torch
    from safetensors.torch import save_file

    from goalgebra import storage
    from goalgebra.experiments.serial import PRETRAINED_KEY, check_config
    from goalgebra.translators.seq2seq import Seq2SeqConfig

    weights = str(tmp_path / "pretrained")

    def make_weights(value: float, metadata: dict) -> None:
        with storage.new_version(weights, {"kind": "pretrained"}) as tmp:
            save_file({"b": torch.full((2,), value), "a": torch.zeros(3)},
                      os.path.join(tmp, "model.safetensors"), metadata=metadata)
    make_weights(1.0, {"x": "a", "y": "b"})
    config = dataclasses.replace(PRESETS["paper"], translator=Seq2SeqConfig(pretraining=weights))
    out = str(tmp_path / "arm")
    os.makedirs(out)
    check_config(config, out)
    storage.append_jsonl(os.path.join(out, "trials.jsonl"), {"trial": 0, "steps": [1]})
    check_config(config, out)  # the same weights: resumes
    make_weights(1.0, {"y": "b", "x": "a", "z": "c"})  # the same tensors, another header
    check_config(config, out)
    make_weights(2.0, {"x": "a", "y": "b"})
    with pytest.raises(ValueError, match="fine-tuned from other pretrained weights"):
        check_config(config, out)
    path = os.path.join(out, "config.json")  # a folder from before: the file's checksum
    file_sha = storage.read_version(weights)[1]["files"]["model.safetensors"]
    storage.write_json(path, {**storage.read_json(path), PRETRAINED_KEY: file_sha})
    check_config(config, out)
    assert storage.read_json(path)[PRETRAINED_KEY] == file_sha  # as its trials recorded it
