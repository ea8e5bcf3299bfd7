"""Every subcommand with every documented preset, on a tiny budget, as a user types it; and the
refusals a first-time user meets, each in one line with exit status 2."""

import os
import re

import pytest

from goalgebra.cli import COMMANDS, main

pytestmark = pytest.mark.slow

TINY_VALUES = ["--max-steps", "2000", "--eval-every", "2000", "--eval-episodes", "2",
               "--checkpoint-every", "2000", "--room-size", "5"]
TINY_PAPER_VALUES = ["--max-steps", "160", "--learning-starts", "60", "--batch-size", "4",
                     "--buffer-size", "200", "--eval-every", "160", "--checkpoint-every", "160",
                     "--eval-episodes", "2", "--value-functions", "pickup_key"]
TINY_SERIAL = {"best": ["--max-steps", "2"],
               "paper": ["--max-steps", "1", "--check-every", "1", "--check-episodes", "2"],
               "extended": ["--max-steps", "2", "--extended-tasks", "0"]}
TINY_BASELINE = ["--trials", "1", "--tasks", "1", "--max-steps", "40", "--check-every", "40",
                 "--check-episodes", "2", "--read-episodes", "1", "--learning-starts", "16",
                 "--batch-size", "4", "--buffer-size", "100", "--num-envs", "2"]
MISSION = "pick up the red ball"


def goalgebra(capsys, *args: str) -> str:
    """Run one command in this process (no start-up per command); exit 0 expected."""
    code = main(list(args))
    out, err = capsys.readouterr()
    assert code == 0, (args, err)
    return out


def refused(capsys, *args: str) -> str:
    code = main(list(args))
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, (args, err)
    return err[0]


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    folder = tmp_path_factory.mktemp("smoke")
    cwd = os.getcwd()
    os.chdir(folder)
    yield folder
    os.chdir(cwd)


def test_values_commands_with_every_preset(capsys, work):
    out = goalgebra(capsys, "train-values", "--preset", "default", "--run", "v-default",
                    *TINY_VALUES)
    assert "11 value functions: 2,000 env steps" in out  # the run's name, not a cut list
    goalgebra(capsys, "train-values", "--preset", "paper", "--run", "v-paper", *TINY_PAPER_VALUES,
              "--quiet")
    for run, tasks in (("v-default", "primitives"), ("v-paper", "pickup_key")):
        goalgebra(capsys, "evaluate", "--policy", "learned", "--run", run, "--tasks", tasks,
                  "--episodes", "2", "--room-size", "5" if run == "v-default" else "7")
    goalgebra(capsys, "evaluate", "--tasks", "all", "--episodes", "2", "--json")
    assert "pickup_red" in goalgebra(capsys, "table", "primitives", "--runs", "v-default",
                                     "--episodes", "2")
    goalgebra(capsys, "parse", "pickup_red and not pickup_ball", "--json")


@pytest.mark.parametrize("preset", ["best", "paper", "extended"])
def test_translator_commands_with_every_preset(capsys, work, preset):
    model = f"ft-{preset}"
    goalgebra(capsys, "finetune", "--mission", MISSION, "--preset", preset, "--out", model,
              "--quiet", *TINY_SERIAL[preset][:2])
    assert goalgebra(capsys, "translate", "--model", model, MISSION).startswith("pickup_")
    goalgebra(capsys, "serial", "--preset", preset, "--trials", "1", "--tasks", "1",
              "--executor", "inline", "--out", f"s-{preset}", "--quiet", *TINY_SERIAL[preset])
    assert "steps" in goalgebra(capsys, "table", "serial", "--runs", f"s-{preset}")
    goalgebra(capsys, "plot", f"s-{preset}", "--out", f"s-{preset}.png")


def test_follow_with_a_translator_and_with_the_grammar(capsys, work):
    goalgebra(capsys, "finetune", "--mission", MISSION, "--out", "ft-follow", "--quiet",
              "--max-steps", "2")
    assert "success" in goalgebra(capsys, "follow", MISSION, "--model", "ft-follow")
    assert "success" in goalgebra(capsys, "follow", "pick up a key that is not red",
                                  "--grammar-parser", "--gif", "episode.gif")


@pytest.mark.parametrize("preset", ["default", "paper"])
def test_baseline_with_every_preset(capsys, work, preset):
    goalgebra(capsys, "baseline", "--preset", preset, "--executor", "inline", "--out",
              f"b-{preset}", "--quiet", *TINY_BASELINE)


@pytest.mark.parametrize("preset", ["quick", "paper"])
def test_reproduce_with_every_preset_plans_and_reports(capsys, work, preset):
    """Under a time limit of 0 no job starts, the control's pretraining (minutes) among them:
    the preset's grid is planned, the report written, and ``plot`` redraws the folder."""
    out = f"r-{preset}"
    said = goalgebra(capsys, "reproduce", "--preset", preset, "--values", "exact",
                     "--time-limit", "0", "--executor", "inline", "--out", out)
    assert re.search(r"time limit: \d+ jobs not started", said)
    assert os.path.exists(os.path.join(out, "REPORT.md"))
    assert not os.path.exists(os.path.join(out, "pretrained"))
    goalgebra(capsys, "plot", out)


def test_pretrain_and_the_control_study(capsys, work):
    out = goalgebra(capsys, "pretrain", "--steps", "2", "--batch-size", "2", "--packages",
                    "rich", "--sentences", "40", "--checkpoint-every", "1", "--out", "pre")
    assert "pretrained (denoise) for 2 steps" in out and "40 sentences" in out
    assert refused(capsys, "pretrain", "--noise", "1.5", "--out", "x").endswith("below 1")
    out = goalgebra(capsys, "control", "--pretrainings", "random", "--updates", "reinforce",
                    "--tasks", "2", "--trials", "1", "--max-steps", "1", "--check-every", "1",
                    "--executor", "inline", "--quiet", "--out", "ctl")
    assert "| random-reinforce-logic | 1 |" in out
    assert "'pretrainings'" in refused(capsys, "control", "--pretrainings", "t5")


def test_every_subcommand_is_smoke_tested():
    tested = {"train-values", "evaluate", "table", "parse", "finetune", "translate", "serial",
              "plot", "follow", "baseline", "reproduce", "pretrain", "control"}
    assert set(COMMANDS) == tested


# --- refusals ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def pointer_model(tmp_path_factory):
    """A pointer translator (the design of serial's default), pretrained, saved as serial
    saves it."""
    from goalgebra.translators.models import build_translator, save_translator
    from goalgebra.translators.pointer import PointerConfig

    folder = str(tmp_path_factory.mktemp("pointer") / "model")
    save_translator(build_translator(PointerConfig()), folder, [])
    return folder


@pytest.fixture(scope="module")
def phrase_model(tmp_path_factory):
    from goalgebra.translators.models import build_translator, save_translator
    from goalgebra.translators.phrase import PhraseConfig

    folder = str(tmp_path_factory.mktemp("phrase") / "model")
    save_translator(build_translator(PhraseConfig()), folder, [])
    return folder


@pytest.mark.parametrize("mission, message", [
    ("pick up the chartreuse ball", "unknown word 'chartreuse'"),
    ("pick up the red ball or the blue key", "cannot read 'or'"),
    ("pick up a ball that is not red", "cannot read 'not'"),
    ("pick up any red object", "cannot read 'any'"),
    ("pick up the ball that isn't red", "cannot read 'isn'"),
    ("pick up the", "is incomplete"),
])
def test_the_pointer_translator_refuses_what_its_grammar_cannot_say(capsys, pointer_model,
                                                                    mission, message):
    assert message in refused(capsys, "translate", "--model", pointer_model, mission)
    assert message in refused(capsys, "follow", mission, "--model", pointer_model)


def test_the_pointer_translator_still_reads_conjunctions(capsys, pointer_model):
    assert goalgebra(capsys, "translate", "--model", pointer_model, "grab the gray key")


@pytest.mark.parametrize("mission", ["pick up the", "pick up", "pick up a ball that is not"])
def test_the_phrase_translator_refuses_an_incomplete_mission(capsys, phrase_model, mission):
    assert "is incomplete" in refused(capsys, "follow", mission, "--model", phrase_model)


def test_the_phrase_translator_reads_any_object_when_it_is_said(capsys, phrase_model):
    out = goalgebra(capsys, "translate", "--model", phrase_model, "pick up anything")
    assert out.split("\t")[0] == "pickup_box or pickup_ball or pickup_key"


def test_serial_refuses_an_unreachable_ray_cluster(capsys, tmp_path):
    pytest.importorskip("ray")
    line = refused(capsys, "serial", "--executor", "ray", "--address", "127.0.0.1:1",
                   "--trials", "1", "--tasks", "1", "--out", str(tmp_path / "s"))
    assert "--address 127.0.0.1:1: no Ray cluster answers there" in line


def test_train_values_refuses_an_unknown_preset(capsys, tmp_path):
    assert "invalid choice: 'fast'" in refused(capsys, "train-values", "--preset", "fast",
                                               "--run", str(tmp_path / "v"))
