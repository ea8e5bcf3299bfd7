"""Trial records of a run folder, read by every experiment: ``trials.jsonl`` (one line per
finished trial: the order of its tasks, steps per task, zero-shot reads after each), the tidy
``results.csv`` beside it, and the summary of a folder's trials.

``serial`` and ``baseline`` append trials; ``report``, ``plots`` and ``reproduce`` read them.
"""

from __future__ import annotations

import os

import numpy as np

from goalgebra import storage
from goalgebra.core.algebra import extended_evaluation
from goalgebra.options import ADDED_SETTINGS, comparable

SETTING_FILE = "setting.json"  # in a reproduce grid's setting folder: {"design": ...}


def design_of(folder: str, translator_design: str) -> str:
    """The design a grid setting's trials ran ("best", "control", "extended"), as its
    ``setting.json`` says; folders written before that file existed say it in their name
    (``control-random-env-d1``); outside a grid, the translator's own design."""
    path = os.path.join(folder, SETTING_FILE)
    if os.path.exists(path):
        return storage.read_json(path)["design"]
    name = os.path.basename(os.path.normpath(folder)).split("-")[0]
    return name if name in ("best", "control", "extended") else translator_design


def same_setting(saved, config: dict) -> bool:
    """Whether trials of ``saved`` (a configuration as JSON holds it) and of ``config`` are
    alike: equal but for the number of trials, so that a run asked for more resumes the ones
    it holds, and for the settings ``saved`` predates at their old value
    (``options.ADDED_SETTINGS``)."""
    return _compared(saved) == _compared(config)


def _compared(data) -> dict:
    """Settings as trials compare them: ``comparable``, without the number of trials."""
    return {k: v for k, v in comparable(data).items() if k != "trials"} \
        if isinstance(data, dict) else {}


def first_difference(saved, config, path: str = "") -> str:
    """The first setting (``finetune.precision``) whose value differs in two ``comparable``
    configurations, with both values (an added setting left out: its old value)."""
    if isinstance(saved, dict) and isinstance(config, dict):
        for key in sorted(set(saved) | set(config)):
            old = ADDED_SETTINGS.get(key)
            theirs, ours = saved.get(key, old), config.get(key, old)
            if theirs != ours:
                return first_difference(theirs, ours, f"{path}.{key}" if path else key)
        return ""
    return f"{path}: {saved!r} there, {config!r} now"


def check_setting(out: str, saved, config: dict) -> None:
    """Refuse a folder whose trials were run under another configuration, naming the first
    setting that differs: averaging unlike trials would mislead."""
    if load_trials(out) and not same_setting(saved, config):
        differs = first_difference(_compared(saved), _compared(config))
        raise ValueError(f"{out} holds trials of another configuration ({differs}); choose "
                         "another --out, or give that setting its value there")


def add_trial(out: str, record: dict) -> None:
    """Append a finished trial and rewrite the folder's tidy CSV."""
    storage.append_jsonl(os.path.join(out, "trials.jsonl"), record)
    write_csv(out, load_trials(out))


def load_trials(out: str, required: bool = False) -> list[dict]:
    """The finished trials of a folder, by trial index (a repeated index keeps the first);
    with ``required``, a folder without any is an error."""
    records: dict[int, dict] = {}
    for r in storage.read_jsonl(os.path.join(out, "trials.jsonl")):
        if not isinstance(r.get("trial"), int) or not isinstance(r.get("steps"), list):
            raise storage.CheckpointError(f"{out}/trials.jsonl holds a record that is not a "
                                          "trial")
        records.setdefault(r["trial"], r)
    if required and not records:
        raise ValueError(f"{out} holds no finished trial"
                         + ("" if os.path.exists(os.path.join(out, "trials.jsonl"))
                            else " (no trials.jsonl)"))
    return [records[k] for k in sorted(records)]


CSV_COLUMNS = ("trial", "position", "task", "steps", "solved", "updates", "env_steps",
               "wall_s", "zero_shot_after")


def write_csv(out: str, records: list[dict]) -> None:
    """``out/results.csv``: one row per trial and task position (steps to solve, solved,
    gradient updates, env steps consumed, wall time, zero-shot accuracy on the 18 after it)."""
    rows = [",".join(CSV_COLUMNS)]
    for r in records:
        for k, task in enumerate(r["order"]):
            z = r["zero_shot"][k + 1]
            rows.append(",".join(str(x) for x in (
                r["trial"], k + 1, task, r["steps"][k], int(r["solved"][k]),
                r.get("updates", [""] * len(r["order"]))[k],
                r.get("env_steps", [""] * len(r["order"]))[k],
                r.get("wall_s", [""] * len(r["order"]))[k], round(sum(z) / len(z), 4))))
    storage.write_atomic(os.path.join(out, "results.csv"), "\n".join(rows) + "\n")


def summarize(records: list[dict]) -> dict:
    """Mean steps per task position, the reductions the paper reports, tasks solved at
    iteration 0, and zero-shot accuracy after each task (mean over trials)."""
    steps = np.array([r["steps"] for r in records], dtype=float)  # [trials, tasks]
    mean = steps.mean(0)

    def reduction(k: int) -> float | None:  # undefined (not NaN: JSON has none) at task 1 = 0
        return float(1 - mean[k] / mean[0]) if mean[0] > 0 and len(mean) > k else None
    zero = np.array([[sum(z) / len(z) for z in r["zero_shot"]] for r in records])
    dips = [int(np.sum(np.diff(z) < 0)) for z in zero]
    return {
        "trials": len(records),
        "mean_steps_per_task": mean.round(1).tolist(),
        "total_steps_median": float(np.median(steps.sum(1))),
        "task2_reduction": reduction(1) if len(mean) > 1 else None,
        "last_reduction": reduction(len(mean) - 1),
        "unsolved": int(sum(not s for r in records for s in r["solved"])),
        "solved_at_zero_after_third": float((steps[:, 3:] == 0).mean())
        if steps.shape[1] > 3 else None,
        "zero_shot_mean": zero.mean(0).round(3).tolist(),
        "zero_shot_final": zero[:, -1].round(3).tolist(),
        "zero_shot_dips_per_trial": dips,
        **{f"{key}_mean": _mean_accuracy(records, key)
           for key in ("other_wordings", "synonyms", "extended_held_out")},
        "extended_final_by_form": _extended_by(records, 0),
        "extended_final_by_wording": _extended_by(records, 1),
    }


def _extended_by(records: list[dict], field: int) -> dict[str, float] | None:
    """Mean over trials of the final accuracy on the held-out extended missions, per form
    (``field`` 0) or wording (1) of ``extended_evaluation``."""
    if not records[0].get("extended_held_out"):
        return None
    keys = [row[field] for row in extended_evaluation()]
    final = np.array([r["extended_held_out"][-1] for r in records], dtype=float)  # [trials, M]
    return {k: round(float(final[:, [i for i, x in enumerate(keys) if x == k]].mean()), 3)
            for k in dict.fromkeys(keys)}


def _mean_accuracy(records: list[dict], key: str) -> list[float] | None:
    """Mean over trials of the accuracy after each task on ``key``'s missions; None where the
    records do not hold them."""
    if not records[0].get(key):
        return None
    return np.array([[sum(z) / len(z) for z in r[key]] for r in records]).mean(0).round(3).tolist()
