"""Trial records: the summary of a folder's trials, and the check that keeps unlike trials
apart."""

import json

import pytest

from goalgebra.core.algebra import EXTENDED_FORMS, EXTENDED_WORDINGS, extended_evaluation
from goalgebra.experiments.records import (
    SETTING_FILE,
    add_trial,
    check_setting,
    design_of,
    load_trials,
    summarize,
)


def record(trial, steps):
    n = len(steps)
    return {"trial": trial, "order": ["pickup_red and pickup_ball"] * n, "steps": steps,
            "solved": [s < 200 for s in steps], "zero_shot": [[False] * 18] + [[True] * 18] * n}


def test_summary_of_synthetic_trials_is_computed_from_the_right_positions():
    records = [record(0, [10, 2, 0, 0, 0]), record(1, [30, 0, 0, 0, 3])]
    records[1]["zero_shot"][-1] = [True] * 17 + [False]  # trial 1 forgets one at the end
    s = summarize(records)
    assert s["trials"] == 2 and s["mean_steps_per_task"] == [20.0, 1.0, 0.0, 0.0, 1.5]
    assert s["total_steps_median"] == (12 + 33) / 2
    assert s["task2_reduction"] == pytest.approx(1 - 1 / 20)
    assert s["last_reduction"] == pytest.approx(1 - 1.5 / 20)
    assert s["solved_at_zero_after_third"] == pytest.approx(3 / 4)  # positions 4 and 5
    assert s["unsolved"] == 0 and s["zero_shot_dips_per_trial"] == [0, 1]
    assert s["zero_shot_final"] == [1.0, round(17 / 18, 3)]
    assert s["zero_shot_mean"] == [0.0, 1.0, 1.0, 1.0, 1.0, round((1 + 17 / 18) / 2, 3)]


def test_reductions_are_undefined_when_the_first_task_takes_no_step():
    s = summarize([record(0, [0, 0, 0, 0]), record(1, [0, 2, 0, 0])])
    assert s["task2_reduction"] is None and s["last_reduction"] is None  # JSON has no NaN
    json.dumps(s, allow_nan=False)
    assert s["solved_at_zero_after_third"] == 1.0  # position 4 only, both trials
    assert s["other_wordings_mean"] is None and s["extended_final_by_form"] is None


def test_summary_averages_the_other_missions_and_splits_the_extended_set():
    rows = extended_evaluation()
    read = [form != "two phrases" for form, *_ in rows]  # every form right but one
    records = [record(t, [steps, 0]) for t, steps in enumerate([5, 5, 6, 5])]
    for r in records:
        r["synonyms"] = [[False] * 14, [True] * 14, [True] * 7 + [False] * 7]
        r["other_wordings"] = [[False] * 54, [True] * 54, [True] * 54]
        r["extended_held_out"] = [[False] * 144, read, read]
    s = summarize(records)
    assert s["mean_steps_per_task"] == [5.2, 0.0]  # 5.25, to one decimal
    assert s["synonyms_mean"] == [0.0, 1.0, 0.5] and s["other_wordings_mean"] == [0.0, 1.0, 1.0]
    assert s["extended_held_out_mean"] == [0.0, round(120 / 144, 3), round(120 / 144, 3)]
    assert s["extended_final_by_form"] == {f: float(f != "two phrases") for f in EXTENDED_FORMS}
    assert s["extended_final_by_wording"] == {w: round(40 / 48, 3) for w in EXTENDED_WORDINGS}


def test_a_folder_of_other_trials_is_refused_and_only_the_trial_count_may_grow(tmp_path):
    out = str(tmp_path)
    check_setting(out, {"lr": 1}, {"lr": 2})  # no trials yet: nothing to mix with
    add_trial(out, record(0, [3, 0]))
    check_setting(out, {"lr": 1, "trials": 2}, {"lr": 1, "trials": 5})
    with pytest.raises(ValueError, match=r"holds trials of another configuration \(lr: 1 "
                                         r"there, 2 now\)"):
        check_setting(out, {"lr": 1, "trials": 2}, {"lr": 2, "trials": 2})
    assert [r["trial"] for r in load_trials(out)] == [0]


def test_a_folder_saved_before_a_setting_was_added_resumes_only_at_its_old_value(tmp_path):
    out = str(tmp_path)
    add_trial(out, record(0, [3, 0]))
    saved = {"finetune": {"lr": 1}, "trials": 2}  # from before "precision" existed: fp32
    check_setting(out, saved, {"finetune": {"lr": 1, "precision": "fp32"}, "trials": 3})
    with pytest.raises(ValueError, match="holds trials of another configuration"):
        check_setting(out, saved, {"finetune": {"lr": 1, "precision": "bf16"}, "trials": 3})
    with pytest.raises(ValueError, match=r"\(finetune.precision: 'bf16' there, 'fp32' now\)"):
        check_setting(out, {"finetune": {"lr": 1, "precision": "bf16"}},
                      {"finetune": {"lr": 1, "precision": "fp32"}})


def test_a_settings_design_is_read_from_its_file_and_from_old_folder_names(tmp_path):
    grid = tmp_path / "control-random-env-d1"
    grid.mkdir()
    assert design_of(str(grid), "seq2seq") == "control"  # a folder from before setting.json
    (grid / SETTING_FILE).write_text('{"design": "best"}')
    assert design_of(str(grid), "seq2seq") == "best"  # the file says, not the name
    assert design_of(str(tmp_path), "mix") == "mix"  # outside a grid: the translator's own
