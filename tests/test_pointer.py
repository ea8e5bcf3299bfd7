"""The pointer translator and tasks learned in series."""

import json
import subprocess
import sys

import pytest
import torch

from goalgebra.algebra import CONJUNCTIONS, PRIMITIVES
from goalgebra.exact import ExactValues
from goalgebra.translator import GRAMMARS


@pytest.fixture(scope="module")
def encoder():
    from goalgebra.pointer import load_encoder

    return load_encoder("pretrained")


def make(encoder, **kw):
    from goalgebra.pointer import PointerTranslator

    torch.manual_seed(0)
    return PointerTranslator(*encoder, **kw)


@pytest.mark.parametrize("read", ["copy", "mix"])
def test_decoding_emits_well_formed_algebra_and_a_normalised_distribution(encoder, read):
    tr = make(encoder, read=read)
    seqs, logp, _ = tr.sample_scored("pick up the red ball", 32,
                                     generator=torch.Generator().manual_seed(0))
    for seq in seqs:
        words = tr.to_text(seq).split()
        assert all(w in GRAMMARS["conjunctive"] for w in words)
        assert words[0] in PRIMITIVES and (len(words) == 1 or words[1] == "and")
    context = tr.context("pick up the red ball")
    probs = torch.softmax(tr.next_scores(context, [[], [0], [0, 9]]), -1)
    torch.testing.assert_close(probs.sum(-1), torch.ones(3))
    torch.testing.assert_close(logp, tr.log_prob("pick up the red ball", seqs)[0])
    assert sum(p.numel() for p in tr.trainable("encoder")) < 1e6  # the encoder is frozen
    sharper = make(encoder, read=read, query_gain=5.0)  # same seed: only the query is scaled
    torch.testing.assert_close(sharper.model.query.weight, 5 * tr.model.query.weight)
    torch.testing.assert_close(sharper.model.key.weight, tr.model.key.weight)


def test_the_copy_read_prefers_the_missions_words_before_any_training(encoder):
    tr = make(encoder, read="copy")
    for color, type_ in [("green", "key"), ("purple", "ball"), ("yellow", "box")]:
        scores = tr.next_scores(tr.context(f"pick up the {color} {type_}"), [[]])[0]
        ranked = [tr.tokens[i] for i in scores.argsort(descending=True).tolist()
                  if tr.tokens[i] in PRIMITIVES]
        assert set(ranked[:2]) == {f"pickup_{color}", f"pickup_{type_}"}


def test_tasks_in_series_transfer_and_an_interrupted_run_keeps_its_trials(encoder, tmp_path):
    from goalgebra.experiments import SerialConfig, load_trials, run_serial, summarize
    from goalgebra.finetune import FinetuneConfig

    tune = FinetuneConfig(solved_by="equivalence", check_episodes=0, check_every=1,
                          max_steps=60, on_equal="entropy", lr=3e-3, entropy_bonus=0.05)
    config = SerialConfig(design="copy", trials=1, tasks=4, finetune=tune)
    records = run_serial(config, str(tmp_path), ExactValues(), log=lambda _: None)
    assert len(records) == 1 and all(records[0]["solved"])
    assert sum(records[0]["zero_shot"][-1]) >= 16  # 4 tasks trained, 18 missions read
    config.trials = 2  # a second call adds a trial and keeps the first
    again = run_serial(config, str(tmp_path), ExactValues(), log=lambda _: None)
    assert again[0] == records[0] and len(load_trials(str(tmp_path))) == 2
    summary = summarize(again)
    assert summary["trials"] == 2 and len(summary["zero_shot_mean"]) == 5


def test_serial_and_plot_refuse_bad_folders_in_one_line(tmp_path):
    (tmp_path / "trials.jsonl").write_text(json.dumps({"steps": [1]}) + "\n")
    (tmp_path / "config.json").write_text("{}")
    run = [sys.executable, "-m", "goalgebra.cli"]
    result = subprocess.run(run + ["serial", "--out", str(tmp_path)], capture_output=True,
                            text=True)
    assert result.returncode == 2 and "another configuration" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    result = subprocess.run(run + ["plot", str(tmp_path / "nothing")], capture_output=True,
                            text=True)
    assert result.returncode == 2 and "no finished trial" in result.stderr
    result = subprocess.run(run + ["serial", "--design", "seq2seq", "--end-prior", "1",
                                   "--out", str(tmp_path / "new")], capture_output=True, text=True)
    assert result.returncode == 2 and "pointer designs" in result.stderr


def test_missions_in_series_are_babyai_wordings():
    from goalgebra.algebra import equivalent, parse_mission, satisfiable
    from goalgebra.experiments import mission_of
    for task in CONJUNCTIONS:
        assert equivalent(satisfiable(parse_mission(mission_of(task))), task)


def test_a_pointer_translator_is_fine_tuned_saved_and_read_back_by_the_cli(encoder, tmp_path):
    from goalgebra.finetune import load_translator, save_translator

    tr = make(encoder, read="mix", repeat_prior=0.0, coverage=5.0)
    with torch.no_grad():
        tr.model.step.add_(torch.randn_like(tr.model.step))  # weights unlike a fresh one's
    save_translator(tr, str(tmp_path / "saved"), {"init": "pretrained"})
    back, meta = load_translator(str(tmp_path / "saved"))
    assert meta["design"] == "mix" and type(back) is type(tr) and back.model.coverage == 5.0
    for mission in ("pick up the red ball", "grab the grey key", "pick up the red sphere"):
        assert back.translate(mission) == pytest.approx(tr.translate(mission))
    from goalgebra.translator import TranslatorError

    meta_path = tmp_path / "saved" / "translator.json"
    meta_path.write_text(json.dumps({**json.loads(meta_path.read_text()), "coverage": "lots"}))
    with pytest.raises(TranslatorError, match="corrupt"):
        load_translator(str(tmp_path / "saved"))

    run = [sys.executable, "-m", "goalgebra.cli"]
    out = str(tmp_path / "cli")
    result = subprocess.run(run + ["finetune", "--design", "copy", "--mission",
                                   "pick up the green key", "--solved-by", "equivalence",
                                   "--check-every", "1", "--max-steps", "30", "--quiet",
                                   "--out", out], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert "solved in" in result.stdout and "not solved" not in result.stdout
    result = subprocess.run(run + ["translate", "--model", out, "pick up the green key"],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    text = result.stdout.split("\t")[0]
    assert set(text.split(" and ")) == {"pickup_green", "pickup_key"}
    result = subprocess.run(run + ["finetune", "--design", "copy", "--update", "paper",
                                   "--mission", "pick up the red ball", "--out", out + "2"],
                            capture_output=True, text=True)
    assert result.returncode == 2 and "pointer translator" in result.stderr


def test_a_series_of_one_task_summarises_without_ratios(encoder, tmp_path):
    from goalgebra.experiments import SerialConfig, run_serial, summarize

    config = SerialConfig(design="copy", trials=1, tasks=1)
    summary = summarize(run_serial(config, str(tmp_path), ExactValues(), log=lambda _: None))
    assert summary["task2_reduction"] is None and summary["solved_at_zero_after_third"] is None
    assert len(summary["zero_shot_mean"]) == 2


def test_the_end_prior_reads_each_mission_as_one_primitive_with_the_same_odds_of_and(encoder):
    from goalgebra.experiments import mission_of

    tr = make(encoder, read="mix", distinct=True, end_prior=0.5)
    and_ = tr.tokens.index("and")
    for task in CONJUNCTIONS:
        mission = mission_of(task)
        text = tr.translate(mission)[0]
        assert " " not in text and text.removeprefix("pickup_") in mission.split()
        first = tr.tokens.index(text)
        after = tr.next_scores(tr.context(mission), [[first]])[0]
        assert (after[tr.end] - after[and_]).item() == pytest.approx(0.5)
    seqs = tr.sample("pick up the red ball", 64, generator=torch.Generator().manual_seed(0))
    for seq in seqs:  # distinct: no operand twice
        operands = [t for t in seq if t < len(PRIMITIVES)]
        assert len(operands) == len(set(operands))


def test_coverage_keeps_the_second_operand_off_the_word_already_read(encoder):
    mission, first = "pick up the red sphere", PRIMITIVES.index("pickup_red")
    for coverage, second in [(0.0, "pickup_blue"), (5.0, "pickup_ball")]:  # before training
        tr = make(encoder, read="mix", distinct=True, end_prior=0.5, coverage=coverage)
        scores = tr.next_scores(tr.context(mission), [[first, tr.tokens.index("and")]])[0]
        assert tr.tokens[int(scores.argmax())] == second


def test_one_task_learned_with_the_end_prior_reads_every_mission(encoder, tmp_path):
    """The transfer experiment's headline in miniature: after the first task (5 steps, the
    check interval) the 18 missions, the other wordings and the synonym missions are all read
    right, so the second task costs 0 steps."""
    from goalgebra.experiments import SerialConfig, run_serial
    from goalgebra.finetune import load_translator

    config = SerialConfig(design="mix", repeat_prior=0.0, distinct=True, end_prior=0.5,
                          coverage=5.0, trials=1, tasks=2)
    config.finetune.lr, config.finetune.entropy_bonus, config.finetune.check_every = \
        3e-3, 0.05, 5
    record = run_serial(config, str(tmp_path), ExactValues(), log=lambda _: None,
                        save_models=True)[0]
    assert sum(record["zero_shot"][0]) == 0 and record["steps"] == [5, 0]
    assert all(record["zero_shot"][1]) and all(record["other_wordings"][1])
    assert all(record["synonyms"][1])  # "pick up the violet sphere", ...
    back, meta = load_translator(str(tmp_path / "trial-0"))
    assert back.distinct and meta["distinct"]
    from goalgebra.plots import plot_serial

    plot_serial([str(tmp_path)], str(tmp_path / "figure.png"))
    rows = [r.split(",") for r in (tmp_path / "figure.csv").read_text().splitlines()]
    assert rows[0][4] == "synonyms_mean" and len(rows) == 1 + 3  # before, after 1, after 2
    assert float(rows[2][2]) == 1.0 and rows[2][5] == "5.00"
