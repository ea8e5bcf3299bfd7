"""goalgebra reproduce: its presets, its grid, and the whole path on a tiny budget."""

import dataclasses
import json
import os
import time
from pathlib import Path

import pytest

from goalgebra.experiments import reproduce as experiments
from goalgebra.experiments.records import load_trials
from goalgebra.experiments.reproduce import PRESETS, Progress, ReproduceConfig, grid, reproduce


def test_the_presets_hold_the_documented_settings():
    quick, paper = PRESETS["quick"], PRESETS["paper"]
    assert quick == ReproduceConfig()
    assert (paper.trials, paper.control_trials, paper.distractors) == (10, 10, (1, 4))
    assert (paper.control_tasks, paper.control_check_every) == (18, 100)
    assert (paper.baseline_trials, paper.baseline_tasks, paper.baseline_max_steps) == \
        (10, 18, 20_000)
    settings = grid(paper, "out")
    assert len(settings) == 2 * 2 * 2 * 2 + 1  # design x init x feedback x distractors, and
    by_name = {s.name: s for s in settings}  # the whole language's phrase translator
    extended = by_name["extended-pretrained-logic-d1"].config
    assert extended.translator.design == "phrase" and extended.trials == 5
    assert extended.extended_tasks == 6 and extended.read_extended
    assert extended.paraphrase_tasks == 18 and extended.rehearsal
    assert by_name["best-pretrained-env-d4"].values == "d4"  # env feedback: learned values
    assert by_name["control-random-logic-d1"].values == "exact"  # logic needs none
    control = by_name["control-pretrained-env-d1"].config
    assert control.translator.design == "seq2seq" and control.finetune.check_every == 100
    assert control.finetune.check_episodes == 100 and control.finetune.solved_successes == 95
    # the faithful control (issue 34): the whole model fine-tuned from the denoising
    # pretraining kept in the folder, dropout, BabyAI's wording, no batch skipped
    assert control.translator.pretraining == os.path.join("out", "pretrained", "denoise")
    assert control.translator.dropout and control.finetune.frozen == "none"
    assert (control.finetune.on_equal, control.finetune.wording) == ("push", "babyai")
    # the setting measured best on the paper's protocol: lr 3e-6 from 500 denoising steps,
    # decoding free as the paper's
    assert (control.finetune.lr, control.finetune.update) == (3e-6, "default")
    assert not control.translator.well_formed and quick.control_well_formed
    assert paper.pretrain_steps == 500
    random = by_name["control-random-logic-d4"].config
    assert random.translator.init == "random" and not random.translator.pretraining
    assert random.finetune.num_distractors == 4 and random.trials == 10
    assert by_name["best-random-logic-d4"].config.finetune.num_distractors == 4


@pytest.mark.slow
def test_reproduce_on_a_tiny_budget_writes_the_report_and_resumes(tmp_path):
    config = ReproduceConfig(trials=1, control_trials=1, control_tasks=2, control_max_steps=2,
                             control_check_every=1, inits=("pretrained",),
                             feedbacks=("logic",), values="exact", difficulty_trials=1,
                             difficulty_tasks=3, difficulty_max_steps=2, baseline_trials=1,
                             baseline_tasks=1,
                             baseline_max_steps=40, extended_trials=0, pretrain_steps=1,
                             pretrain_sentences=64)
    config = dataclasses.replace(config, trials=1)
    out = str(tmp_path / "out")
    lines = []
    home = str(tmp_path / "translator")  # where follow would look
    stopped = reproduce(config, out, executor="inline", log=lines.append,
                        translator_home=home, time_limit=0)  # no job fits: none starts
    # the pretraining, then what reads it: the control's trial and 3 tasks learned alone
    assert lines[-1].startswith("time limit: 10 jobs not started (about 0 min of one core")
    assert "**Not finished**: stopped at its time limit" in Path(stopped).read_text()
    assert json.loads(Path(out, "metadata.json").read_text())["jobs_left"] == 10
    assert not load_trials(os.path.join(out, "serial", "best-pretrained-logic-d1"))
    lines.clear()
    report = reproduce(config, out, executor="inline", log=lines.append, translator_home=home)
    meta = json.loads(Path(out, "metadata.json").read_text())
    took = time.mktime(time.strptime(meta["finished"], "%Y-%m-%d %H:%M:%S")) - \
        time.mktime(time.strptime(meta["started"], "%Y-%m-%d %H:%M:%S"))
    assert took >= 5 and meta["preset"]["baseline_tasks"] == 1  # the run's own span
    text = Path(report).read_text()
    assert "| best, pretrained, logic, 1 dist. | 1 | 5.0 | 100% | 86% |" in text
    assert "baseline (no algebra)" in text and "fig3.png" in text and "fig4.png" in text
    assert "`control` the paper's encoder-decoder made faithful (pretrained by BART's" in text
    for name in ("fig3.png", "fig3.pdf", "fig3.csv", "fig4.png", "fig3f.png"):
        assert os.path.getsize(os.path.join(out, "figures", name)) > 0
    assert len(load_trials(os.path.join(out, "serial", "best-pretrained-logic-d1"))) == 1
    from goalgebra.translators.models import load_translator

    assert load_translator(home)[0].translate("pick up the red ball")[0] in (
        "pickup_red and pickup_ball", "pickup_ball and pickup_red")
    again = []
    reproduce(config, out, executor="inline", log=again.append, translator_home=home)
    assert "0 jobs to run: 0 making, 0 serial, 0 baseline, 0 difficulty" in again
    assert f"pretraining: reusing the finished denoise run in {out}/pretrained/denoise" in again


def test_learned_values_are_trained_only_for_settings_with_trials_left(tmp_path):
    from goalgebra import storage

    config = ReproduceConfig(trials=2, control_trials=0, feedbacks=("env", "logic"),
                             inits=("pretrained",), distractors=(1, 4), difficulty_trials=0,
                             baseline_trials=0, extended_trials=0)
    settings, out = grid(config, str(tmp_path)), str(tmp_path)
    assert experiments.values_needed(settings, out) == ["d1", "d4"]
    folder = os.path.join(out, "serial", "best-pretrained-env-d1")
    os.makedirs(folder)
    storage.append_jsonl(os.path.join(folder, "trials.jsonl"), {"trial": 0, "steps": [5]})
    assert experiments.values_needed(settings, out) == ["d1", "d4"]  # trial 1 still reads d1
    storage.append_jsonl(os.path.join(folder, "trials.jsonl"), {"trial": 1, "steps": [5]})
    assert experiments.values_needed(settings, out) == ["d4"]
    exact = dataclasses.replace(config, values="exact")
    assert experiments.values_needed(grid(exact, str(tmp_path)), str(tmp_path / "none")) == []


@pytest.mark.slow
def test_difficulty_runs_of_other_settings_are_refused_not_mixed(tmp_path):
    """A Fig. 4 record checked every step is not one of a run that checks every 100 (its
    protocol step differs), so a folder holding it is refused; a record that fits is kept."""
    config = dataclasses.replace(PRESETS["paper"], difficulty_trials=1)
    path = tmp_path / "difficulty.jsonl"
    control = experiments.control_config(config, "pretrained", "logic", 1, str(tmp_path))
    translator = json.loads(json.dumps(dataclasses.asdict(control.translator)))
    row = {"design": "paper", "task": "pickup_red and pickup_box", "trial": 0, "first_right": 9,
           "protocol": 100, "max_steps": 300, "check_every": 100, "translator": translator}
    path.write_text(json.dumps(row) + "\n")
    assert len(experiments._difficulty_jobs(config, str(tmp_path))) == 2 * 18 - 1
    # checked every step; of the control before it was faithful (no translator recorded); of
    # a control warm-started from MiniLM alone
    for other in ({**row, "check_every": 1, "protocol": 9},
                  {k: v for k, v in row.items() if k != "translator"},
                  {**row, "translator": {**translator, "pretraining": ""}}):
        path.write_text(json.dumps(other) + "\n")
        with pytest.raises(ValueError, match="holds translation-difficulty runs of other"):
            experiments._difficulty_jobs(config, str(tmp_path))


def test_time_left_weighs_the_jobs_by_their_estimated_cost(monkeypatch):
    """A long job done in 3,000 s, two jobs a tenth as long left: 600 s, not the 6,000 s that
    counting jobs would say; hours once it is long."""
    clock = iter([0.0, 3000.0, 3300.0])
    monkeypatch.setattr(experiments.time, "perf_counter", lambda: next(clock))
    lines = []
    progress = Progress([6000.0, 600.0, 600.0], lines.append)
    progress(0, "baseline trial 4")
    progress(2, "control trial 1")
    assert lines == ["[1/3] baseline trial 4; about 10 min left",
                     "[2/3] control trial 1; about 5 min left"]
    clock = iter([0.0, 1.0])
    lines.clear()
    Progress([1.0, 10_000.0], lines.append)(0, "best trial 0")
    assert lines == ["[1/2] best trial 0; about 2.8 h left"]


def test_a_job_starts_under_a_time_limit_only_if_its_cost_with_margin_fits():
    assert experiments.fits(0.0, 100.0, None) and experiments.fits(0.0, 100.0, 175.0)
    assert not experiments.fits(0.5, 100.0, 175.0)  # 0.5 + 1.75 x 100 > 175
    assert not experiments.fits(0.0, 100.0, 160.0)  # the cost alone fits, not its margin


def test_the_cost_estimates_are_within_2x_of_the_measured_trials():
    """Calibration against RESULTS' runs on this CPU (one trial a core): a baseline trial of
    18 tasks took 5,528 and 6,056 s. The faithful control, quick's trials of 2026-12-21 (5
    tasks capped at 60, nearly every task at the cap): env 137-157 s pretrained, 171-175 s at
    random init; logic 113-157 s pretrained (240-280 steps), 161-173 s at random init. On the
    paper's protocol (18 tasks, cap 300) the estimate is a bound: logic trials took 277-1,492 s
    pretrained (7 trials, few tasks at the cap) and 2,237 s at random init."""
    paper = PRESETS["paper"]
    baseline = paper.baseline_tasks * paper.baseline_max_steps * experiments.BASELINE_STEP_S
    assert 6056 / 2 < baseline < 5528 * 2

    def control(tasks, steps, feedback, init):
        return experiments.control_trial_cost(tasks, steps, feedback, init)
    for feedback, init, fastest, slowest in (("env", "pretrained", 137, 157),
                                             ("env", "random", 171, 175),
                                             ("logic", "pretrained", 113, 157),
                                             ("logic", "random", 161, 173)):
        assert slowest / 2 < control(5, 60, feedback, init) < fastest * 2, (feedback, init)
    assert control(18, 300, "logic", "pretrained") >= 1492
    assert control(18, 300, "logic", "random") >= 2237


def test_the_cost_margin_covers_the_slowest_measured_control_trials():
    """The slowest control trial of each measured kind on this CPU (2026-12-17, the control
    before it was made faithful; the faithful one not yet run so: env feedback with 4
    distractors, pretrained 2,331 s, at random init 4,208 s) must fit in its estimate with
    margin, or a piece under --time-limit overruns."""
    paper = PRESETS["paper"]
    for init, slowest in (("pretrained", 2331), ("random", 4208)):
        cost = experiments.control_trial_cost(paper.control_tasks, paper.control_max_steps,
                                              "env", init)
        assert experiments.COST_MARGIN * cost >= slowest, init


def test_the_control_is_pretrained_only_when_some_job_fine_tunes_it(tmp_path):
    none = ReproduceConfig(control_trials=0, difficulty_trials=0)
    assert not experiments.pretraining_needed(grid(none, str(tmp_path)), none)
    random_only = dataclasses.replace(none, control_trials=1, inits=("random",))
    assert not experiments.pretraining_needed(grid(random_only, str(tmp_path)), random_only)
    for needs in (dataclasses.replace(none, control_trials=1),
                  dataclasses.replace(none, difficulty_trials=1)):
        assert experiments.pretraining_needed(grid(needs, str(tmp_path)), needs)


def test_a_pretraining_longer_than_asked_is_refused_not_relabelled(tmp_path, monkeypatch):
    from goalgebra import storage
    from goalgebra.translators import pretrain

    monkeypatch.setattr(storage, "has_version", lambda folder: True)
    monkeypatch.setattr(pretrain, "read", lambda folder: (folder, {"step": 300}))
    with pytest.raises(ValueError, match="pretrained for 300 steps, more than the 100 asked"):
        experiments.ensure_pretraining(str(tmp_path), ReproduceConfig(pretrain_steps=100),
                                       lambda line: None)


def test_the_values_and_the_pretraining_are_jobs_that_their_readers_wait_for(tmp_path,
                                                                              monkeypatch):
    """Made beside the jobs that need neither (both cores busy from the start): at the start
    only the jobs that read no learned values and no pretraining are ready."""
    config = ReproduceConfig(trials=1, control_trials=1, difficulty_tasks=3,
                             baseline_tasks=1, extended_trials=0)
    seen = {}

    def run_nothing(fn, jobs, executor, workers, address, admit, ready):
        seen["jobs"], seen["ready"] = jobs, [ready(k) for k in range(len(jobs))]
        return iter(())
    monkeypatch.setattr(experiments, "run_jobs", run_nothing)
    reproduce(config, str(tmp_path / "out"), executor="inline", log=print,
              translator_home=str(tmp_path / "home"))

    def name(kind, args):
        if kind == "making":
            return args[0]
        if kind == "serial":
            return args[4]
        if kind == "difficulty":
            return f"difficulty-{args[0].design}-{args[2]}"
        return kind
    ready = {name(*job): r for job, r in zip(seen["jobs"], seen["ready"], strict=True)}
    assert [name(*job) for job in seen["jobs"][:2]] in (["pretraining", "d1"],
                                                        ["d1", "pretraining"])
    waiting = sorted(k for k, r in ready.items() if not r)
    assert waiting == ["best-pretrained-env-d1", "best-random-env-d1",
                       "control-pretrained-logic-d1",
                       "difficulty-seq2seq-pickup_red and pickup_ball",
                       "difficulty-seq2seq-pickup_red and pickup_box",
                       "difficulty-seq2seq-pickup_red and pickup_key"]
    assert ready["control-random-logic-d1"] and ready["baseline"] and ready["d1"]
    assert len(ready) == 2 + 4 + 2 + 1 + 2 * 3
