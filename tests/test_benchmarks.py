"""Every script under benchmarks/ runs, on a tiny budget, against today's code: a benchmark
that no longer runs would leave RESULTS.md's commands unrepeatable."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
QUICK = "tests/data/reproduce-quick"


def script(name: str, *args: str, timeout: int = 600) -> str:
    result = subprocess.run([sys.executable, f"benchmarks/{name}", *args], cwd=ROOT,
                            capture_output=True, text=True, timeout=timeout)
    assert result.returncode == 0, (name, result.stderr[-2000:])
    return result.stdout


@pytest.fixture(scope="module")
def tiny_values(tmp_path_factory):
    """A train-values run in the default room, as bench_values.py makes it."""
    out = tmp_path_factory.mktemp("bench")
    text = script("bench_values.py", "--max-steps", "2000", "--episodes", "2", "--out", str(out))
    assert "conjunctions" in text
    return str(out / "d1-s0")


def test_the_record_readers_run_on_a_reproduce_folder():
    assert "trial" in script("baseline_summary.py", f"{QUICK}/baseline")
    assert "baseline" in script("fig3f_summary.py", "benchmarks/results/reproduce-paper")
    assert "steps" in script("serial_table.py", f"{QUICK}/serial/best-pretrained-logic-d1")


def test_the_hand_made_mutants_still_apply():
    assert "all 145 mutants apply" in script("mutate_by_hand.py", "--check")


@pytest.mark.slow
def test_the_speed_benchmarks_run(tiny_values, tmp_path):
    assert "env steps/s" in script("bench_env.py", "--repeats", "1", "--steps", "300",
                                   "--batch", "16", "--run", tiny_values)
    assert "| this tree, 8 rooms, tasks together |" in script(
        "bench_evaluate.py", "--run", tiny_values, "--episodes", "2", "--repeats", "1",
        "--rooms", "8")
    assert "| this tree, a 50-rollout env reward |" in script(
        "bench_evaluate.py", "--run", tiny_values, "--reward", "--rewards", "2", "--repeats", "1")
    assert "| - - its first layer |" in script(
        "bench_evaluate.py", "--run", tiny_values, "--reward", "--stages", "--rewards", "2",
        "--repeats", "1")
    assert "the same rates: True" in script("bench_baseline.py", "--max-steps", "1100",
                                            "--repeats", "1", "--read-episodes", "1")
    assert '"same_readings": true' in script("bench_readings.py", "--repeats", "1", "--limit",
                                             "4")
    assert "greedy_translation_s" in script("bench_translator.py", "--seeds", "0", "--settings",
                                            "--out", str(tmp_path / "t.json"))
    assert "MB" in script("translator_checkpoint_size.py")
    assert "| follow, learned values |" in script("bench_startup.py", "--repeats", "1", "--run",
                                                 tiny_values)
    assert "| best |" in script("bench_serial_trial.py", "--tasks", "1", "--repeats", "1")
    assert "minigrid rooms x50, fp32 / this tree's RoomBatch fp32" in script("bench_control_step.py", "--steps", "1",
                                                  "--repeats", "1")
    assert "speed-up" in script("bench_workers.py", "--trials", "2", "--tasks", "1",
                                "--repeats", "1")


@pytest.mark.slow
def test_the_study_scripts_run(tiny_values, tmp_path):
    from goalgebra.translators.models import build_translator, save_translator
    from goalgebra.translators.phrase import PhraseConfig

    model = str(tmp_path / "phrase")
    save_translator(build_translator(PhraseConfig()), model, [])
    script("extended_end_to_end.py", "--model", model, "--run", tiny_values, "--episodes", "1",
           "--out", str(tmp_path / "e2e.json"))
    assert (tmp_path / "e2e.json").exists()
    script("sweep_baseline.py", "--tasks", "1", "--eps-steps", "100", "--lr", "1e-3",
           "--max-steps", "50", "--workers", "1", "--out", str(tmp_path / "sweep"))
    script("sequences_study.py", "--episodes", "1", "--read-episodes", "1", "--limit", "3",
           "--learned", f"{tiny_values}:1", "--translators", model, "--out", str(tmp_path / "seq"))
    assert "| learned (d1-s0) | lookahead | 1 |" in (tmp_path / "seq" / "SEQUENCES.md").read_text()
    failed = json.loads(script("values_failures.py", tiny_values, "--episodes", "2",
                               "--mask-noops"))
    ends = failed["failures, net, rooms 0"]  # the failed episodes of evaluate's 36 rooms
    assert sum(ends.values()) == round(36 * (1 - failed["net, rooms 0"]))
    script("free_wording_study.py", model, "--limit", "20", "--out", str(tmp_path / "free"))
    assert (tmp_path / "free" / "by_form.csv").exists()
    with open(tmp_path / "free" / "other_sets.csv") as f:
        sets = {r["set"]: r for r in csv.DictReader(f)}
    assert set(sets) == {"zero_shot", "other_wordings", "synonyms", "extended_held_out",
                         "in_time"}
    assert sets["zero_shot"]["missions"] == "18" and sets["in_time"]["missions"] == "20"
    assert all(sum(int(r[k]) for k in ("right", "refused", "wrong")) == int(r["missions"])
               for r in sets.values())


def test_the_free_wording_set_is_what_its_script_writes(tmp_path):
    script("make_free_wording.py", "--out", str(tmp_path / "f.csv"))
    assert (tmp_path / "f.csv").read_text() == (ROOT / "benchmarks" / "data" /
                                                 "free_wording.csv").read_text()


@pytest.mark.slow
def test_the_pretrained_reading_runs(tmp_path):
    from goalgebra.cli import main

    folder = str(tmp_path / "denoise")
    assert main(["pretrain", "--objective", "denoise", "--steps", "1", "--batch-size", "2",
                 "--packages", "rich", "--sentences", "20", "--quiet", "--out", folder]) == 0
    text = script("pretrained_reading.py", folder)
    assert "| MiniLM alone | well-formed |" in text and "| denoise | free |" in text


def test_every_script_is_run_here():
    source = Path(__file__).read_text()
    scripts = {p.name for p in (ROOT / "benchmarks").glob("*.py")}
    assert {s for s in scripts if f'"{s}"' not in source} == set()


def test_wrong_readings_sorts_each_untrained_mission_by_what_it_got_right(tmp_path):
    """A hand-made record: task 1 (the red box) is read as the red key after it; of the 17
    untrained missions the red ball is read right, the red key as the grey key (one word: the
    type), the blue box as "pickup_blue" (colour alone), the blue ball as "pickup_ball" (type
    alone), the blue key as the red key (as the last task), the green box invalidly and the
    other 11 as an expression no object satisfies (other)."""
    from goalgebra.core.algebra import CONJUNCTIONS

    after = ["pickup_box and pickup_key"] * 18
    after[:7] = ["pickup_red and pickup_key", "pickup_red and pickup_ball",
                 "pickup_grey and pickup_key", "pickup_blue", "pickup_ball and pickup_ball",
                 "pickup_red and pickup_key", "and pickup_key"]
    assert CONJUNCTIONS[5] == "pickup_blue and pickup_key" and CONJUNCTIONS[6].startswith(
        "pickup_green")
    record = {"order": [CONJUNCTIONS[0], CONJUNCTIONS[8]], "steps": [30, 0],
              "readings": [list(CONJUNCTIONS), after]}
    (tmp_path / "trials.jsonl").write_text(json.dumps(record) + "\n")
    out = script("wrong_readings.py", str(tmp_path), "--after", "0", "1")
    rows = [line.split(" | ") for line in out.splitlines() if line.startswith(f"| {tmp_path.name}")]
    assert rows[0][4:] == ["100%", "0%", "0%", "0%", "0%", "0%", "0% |"]  # before: all 18 right
    assert rows[1][2] == "untrained" and [round(float(x.strip(" |%")) * 17 / 100)
                                          for x in rows[1][4:]] == [1, 1, 1, 1, 1, 1, 11]
    assert rows[2][2] == "its own" and rows[2][4:] == ["0%", "0%", "0%", "0%", "100%", "0%",
                                                       "0% |"]  # the red box read as the red key
    # a trial whose task 1 was read at step 0 (trained nothing): left out by --trained
    untrained = {**record, "steps": [0, 10], "readings": [list(CONJUNCTIONS)] * 2}
    (tmp_path / "trials.jsonl").write_text(json.dumps(record) + "\n" + json.dumps(untrained)
                                           + "\n")
    both = script("wrong_readings.py", str(tmp_path), "--after", "1")
    assert " | untrained | 2 | " in both and " | untrained | 1 | " not in both
    trained = script("wrong_readings.py", str(tmp_path), "--after", "1", "--trained")
    assert [line.split(" | ") for line in trained.splitlines()
            if line.startswith(f"| {tmp_path.name}")] == rows[1:]
    refused = subprocess.run([sys.executable, "benchmarks/wrong_readings.py", str(tmp_path.parent)],
                             cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert refused.returncode == 2 and "holds no trials.jsonl" in refused.stderr
    assert "Traceback" not in refused.stderr


def test_wrong_readings_pools_the_solved_tasks_own_readings(tmp_path):
    """Two tasks: task 1 (the red box) solved and read as "pickup_red" after it (colour
    alone), task 2 (the red ball) unsolved and read right. --solved keeps task 1's reading
    only; --pooled over tasks 1-2 without --solved counts both: half right, half colour alone."""
    from goalgebra.core.algebra import CONJUNCTIONS

    after1, after2 = list(CONJUNCTIONS), list(CONJUNCTIONS)
    after1[0] = "pickup_red"
    assert list(CONJUNCTIONS[:2]) == ["pickup_red and pickup_box", "pickup_red and pickup_ball"]
    record = {"order": list(CONJUNCTIONS[:2]), "steps": [100, 300], "solved": [True, False],
              "readings": [list(CONJUNCTIONS), after1, after2]}
    (tmp_path / "trials.jsonl").write_text(json.dumps(record) + "\n")

    def own_row(*flags: str) -> list[str]:
        out = script("wrong_readings.py", str(tmp_path), "--after", "1", "2", "--pooled", *flags)
        rows = [line.split(" | ") for line in out.splitlines() if " | its own | " in line]
        assert len(rows) == 1 and rows[0][1] == "1-2"
        return rows[0][4:7]  # right, as the last task, colour alone

    assert own_row("--solved") == ["0%", "0%", "100%"]
    assert own_row() == ["50%", "0%", "50%"]


def test_the_task2_ceiling_keeps_the_trials_whose_task1_trained_nothing(tmp_path):
    """Hand computation: task 1 steps 100, 0, 100, 0 (mean 50); task 2 steps 0, 100, 100, 0
    (mean 50): the paper's number 0%; the ceiling sets the trained trials' task 2 to 0, leaving
    100 / 4 = 25 against 50: 50%; within the two trials whose task 1 took steps, 100 of 200:
    50%."""
    steps = [[100, 0, 0], [0, 100, 0], [100, 100, 0], [0, 0, 0]]
    (tmp_path / "trials.jsonl").write_text(
        "".join(json.dumps({"trial": k, "steps": s}) + "\n" for k, s in enumerate(steps)))
    out = script("task2_ceiling.py", str(tmp_path))
    assert out.splitlines()[-1].endswith("| 4 | 2 | 100, 0 | 0% | 50% | 50% |")
    refused = subprocess.run([sys.executable, "benchmarks/task2_ceiling.py", str(tmp_path.parent)],
                             cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert refused.returncode == 1 and "holds no finished trial" in refused.stderr
    assert refused.stdout == "" and "Traceback" not in refused.stderr
    (tmp_path / "trials.jsonl").write_text('{"steps": [1, 2]}\n')  # no trial index
    corrupt = subprocess.run([sys.executable, "benchmarks/task2_ceiling.py", str(tmp_path)],
                             cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert corrupt.returncode == 1 and "not a trial" in corrupt.stderr
