"""The faithful control study: its arms' settings, retention by hand, the table, refusals."""

import dataclasses
import os

import pytest

from goalgebra import storage
from goalgebra.core.algebra import CONJUNCTIONS
from goalgebra.experiments.control import ControlConfig, arms, retention, run_control, write_table
from goalgebra.experiments.records import add_trial


def test_every_arm_is_the_paper_made_faithful():
    config = ControlConfig(feedbacks=["logic", "env"])
    grid = arms(config)
    assert len(grid) == 4 * 2 * 2
    for name, serial in grid.items():
        pretraining, update, feedback = name.split("-")
        t, f = serial.translator, serial.finetune
        assert t.design == "seq2seq" and t.dropout and t.well_formed
        assert (t.init == "random") == (pretraining == "random")
        assert t.pretraining == (os.path.join("runs", "pretrained", pretraining)
                                 if pretraining in ("span", "denoise") else "")
        assert f.frozen == "none" and f.on_equal == "push" and f.wording == "babyai"
        assert f.update == ("paper" if update == "paper" else "default")
        assert f.feedback == feedback and f.lr == 1e-5
        assert (f.solved_by, f.check_episodes, f.solved_successes) == ("rollouts", 100, 95)
        assert f.check_every == 10 and f.max_steps == 300
    for precision in ("fp32", "bf16"):  # the study's precision is each arm's step's
        grid = arms(ControlConfig(precision=precision))
        assert {s.finetune.precision for s in grid.values()} == {precision}


def test_free_decoding_arms_have_their_own_names():
    grid = arms(ControlConfig(pretrainings=["minilm"], updates=["paper"], well_formed=False))
    assert list(grid) == ["minilm-paper-logic-free"]
    assert not grid["minilm-paper-logic-free"].translator.well_formed


def test_bad_arms_are_refused():
    with pytest.raises(ValueError, match="'pretrainings'.*'t5'"):
        ControlConfig(pretrainings=["t5"])
    with pytest.raises(ValueError, match="'updates'"):
        ControlConfig(updates=[])


def fake_trial(index: int, steps: list[int], reads_after: list[set[str]]) -> dict:
    """A trial of tasks CONJUNCTIONS[0], [1], [2] with the missions read right after each."""
    order = list(CONJUNCTIONS[:3])
    reads = [[t in right for t in CONJUNCTIONS] for right in [set()] + reads_after]
    return {"trial": index, "seed": index, "order": order, "steps": steps,
            "distinct_readings": [1, 1 + index, 2, 18],
            "solved": [s < 300 for s in steps], "updates": steps, "env_steps": [0, 0, 0],
            "wall_s": [0, 0, 0], "zero_shot": reads, "other_wordings": [], "synonyms": []}


def test_retention_by_hand():
    a, b, c = CONJUNCTIONS[:3]
    records = [fake_trial(0, [100, 50, 10], [{a}, {b}, {b, c}]),  # a forgotten, b kept
               fake_trial(1, [300, 20, 0], [set(), {a, b}, {a, b, c}])]  # task 1 unsolved
    # solved tasks before the last: trial 0's a (read after b? no), b (after c? yes);
    # trial 1's b (after c? yes): 2 of 3
    assert retention(records) == pytest.approx(2 / 3)


def test_the_table_holds_every_arm_with_trials(tmp_path):
    config = ControlConfig(pretrainings=["random", "minilm"], updates=["reinforce"])
    grid = arms(config)
    a = CONJUNCTIONS[0]
    for name, steps in (("random-reinforce-logic", [100, 100, 100]),
                        ("minilm-reinforce-logic", [100, 20, 0])):
        folder = str(tmp_path / name)
        os.makedirs(folder)
        storage.write_json(os.path.join(folder, "config.json"),
                           dataclasses.asdict(grid[name]))
        for i in range(2):
            add_trial(folder, fake_trial(i, steps, [{a}, {a}, {a}]))
    write_table(config, str(tmp_path))
    rows = (tmp_path / "control.csv").read_text().splitlines()
    assert rows[0].startswith("arm,trials,task1_steps,task2_reduction")
    by_arm = {r.split(",")[0]: r.split(",") for r in rows[1:]}
    assert by_arm["random-reinforce-logic"][3] == "0"  # no fewer steps
    assert float(by_arm["minilm-reinforce-logic"][3]) == pytest.approx(0.8)  # 1 - 20/100
    assert float(by_arm["minilm-reinforce-logic"][6]) == pytest.approx(1.0)  # 1 - 0/100
    table = (tmp_path / "CONTROL.md").read_text()
    assert "| minilm-reinforce-logic | 2 | 100 | 80%" in table
    # distinct readings: trials' 1 and 2 after task 1; read right: 0 at step 0, 1 at the end
    assert table.rstrip().endswith("| 1.5, 18.0 | 0.0, 1.0 |")


def test_an_arm_needs_its_pretraining_finished(tmp_path):
    config = ControlConfig(pretrainings=["span"], pretrained=str(tmp_path / "none"))
    with pytest.raises(ValueError, match="goalgebra pretrain --objective span"):
        run_control(config, str(tmp_path / "out"))


def test_an_arm_refuses_a_pretraining_still_under_way(tokenizer, tmp_path):
    from goalgebra.translators.pretrain import make_config, pretrain
    from tests.conftest import tiny_bert
    from tests.test_pretrain import TOY

    def stop(line: str) -> None:
        raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        pretrain(make_config("span", steps=4, checkpoint_every=2, batch_size=2),
                 str(tmp_path / "span"), tiny_bert(tokenizer), tokenizer,
                 (TOY, {"sha256": "toy"}), log=stop)
    config = ControlConfig(pretrainings=["span"], pretrained=str(tmp_path))
    with pytest.raises(ValueError, match=r"still pretraining \(step 2 of 4\)"):
        run_control(config, str(tmp_path / "out"))
