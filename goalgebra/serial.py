"""Tasks learned in series: the paper's transfer experiment.

One trial: a fresh translator learns the 18 conjunction tasks ("pick up the red ball", ...) one
after another in a shuffled order, the same model (and optimizer) carried from task to task.
Each task is trained until solved (checked at step 0, so a task the model already translates
costs 0 steps) or ``max_steps``. After each task every one of the 18 missions is translated
greedily (zero-shot for the ones not yet trained) and counted correct when the expression's
goal set is the true one; the same for the missions in other wordings and with synonyms
(``algebra.reading_sets``), which are never trained on.

Two presets, one ``SerialConfig`` each: ``best`` (the default everywhere: the pointer
translator with the settings that measured best) and ``paper`` (the paper's protocol: the
encoder-decoder, greedy checks at step 0 and every 100 steps over 100 rollouts, solved at
>= 95/100). Results go to ``out/trials.jsonl``, one line per finished trial (an interrupted
trial is rerun whole), and ``out/results.csv``, one row per trial and task.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from goalgebra import storage
from goalgebra.algebra import (
    CONJUNCTIONS,
    EXTENDED_TRAINING,
    equivalent,
    extended_evaluation,
    mission_of,
    parse,
    reading_sets,
    reword,
)
from goalgebra.decoding import AlgebraDecoder
from goalgebra.env import CHECK_EPISODES
from goalgebra.finetune import FinetuneConfig, finetune, make_optimizer
from goalgebra.options import setting, validate
from goalgebra.phrase import PhraseConfig
from goalgebra.pointer import PointerConfig
from goalgebra.seq2seq import Seq2SeqConfig
from goalgebra.translator import TranslatorConfig, build_translator, save_translator
from goalgebra.values import ValueFunctions


@dataclass(frozen=True)
class SerialConfig:
    translator: TranslatorConfig = setting(help="the translator", factory=PointerConfig)
    finetune: FinetuneConfig = setting(help="how each task is learned", factory=FinetuneConfig)
    trials: int = setting(10, "trials, each a shuffled order of the tasks", minimum=1)
    tasks: int = setting(len(CONJUNCTIONS), "conjunctions of the shuffled order to learn",
                         minimum=1)
    extended_tasks: int = setting(len(EXTENDED_TRAINING), "with a translator of the whole "
                                  "language: extended missions learned after the conjunctions",
                                  minimum=0)
    read_extended: bool = setting(False, "read the 144 held-out extended missions after each "
                                         "task")
    rehearsal: bool = setting(False, "each step also trains on one earlier task")
    seed: int = setting(0, "random seed of the trials' orders and models", minimum=0)

    def __post_init__(self):
        validate(self)
        if self.tasks > len(CONJUNCTIONS):
            raise ValueError(f"setting 'tasks' must be at most {len(CONJUNCTIONS)}")
        if self.extended_tasks > len(EXTENDED_TRAINING):
            raise ValueError("setting 'extended_tasks' must be at most "
                             f"{len(EXTENDED_TRAINING)}")


PRESETS: dict[str, SerialConfig] = {
    "best": SerialConfig(),
    # The paper's protocol. The encoder-decoder is warm-started from MiniLM (T5-small's weights
    # are not at hand here: Seq2SeqConfig(model="t5-small") where they are); steps per task
    # are capped, where the paper trains until solved.
    "paper": SerialConfig(
        translator=Seq2SeqConfig(),
        finetune=FinetuneConfig(lr=1e-4, entropy_bonus=0.01, check_every=100,
                                solved_by="rollouts", check_episodes=CHECK_EPISODES,
                                max_steps=300)),
    # The whole language: the phrase translator, the 18 conjunctions then 6 extended missions.
    # Solved needs the reading to be sure (90% of sampled readings agree), which teaches the
    # words that only structure a mission ("pick", "the", "that is") to be skipped.
    "extended": SerialConfig(translator=PhraseConfig(), read_extended=True,
                             finetune=FinetuneConfig(solved_confidence=0.9)),
}


def accuracy(translator: AlgebraDecoder, missions: list[str], truths: list[str]) -> list[bool]:
    """Whether the greedy expression of each mission has the true goal set."""
    out = []
    for mission, truth in zip(missions, truths, strict=True):
        text = translator.to_text(translator.sample(mission, greedy=True)[0])
        try:
            out.append(equivalent(parse(text), truth))
        except ValueError:
            out.append(False)
    return out


def trial(config: SerialConfig, index: int, values: ValueFunctions,
          log: Callable[[str], None] = print, save: str | None = None) -> dict:
    """One trial of the tasks in series; returns its record (see the module docstring).
    ``save``: a folder for the translator as it ends the series."""
    seed = config.seed * 1000 + index
    order = [CONJUNCTIONS[i] for i in np.random.default_rng(seed).permutation(len(CONJUNCTIONS))]
    torch.manual_seed(seed)
    translator = build_translator(config.translator)
    optimizer = make_optimizer(translator, config.finetune)
    reads = reading_sets()
    series = [(mission_of(t), t) for t in order[:config.tasks]]
    if config.translator.grammar != "conjunctive":
        series += [(reword(t, w), t) for t, w in EXTENDED_TRAINING[:config.extended_tasks]]
    if config.read_extended:
        held_out = extended_evaluation()
        reads["extended_held_out"] = ([m for _, _, m, _ in held_out], [t for *_, t in held_out])
    record = {"trial": index, "seed": seed, "order": [t for _, t in series], "steps": [],
              "solved": [], "updates": [], "env_steps": [], "wall_s": [],
              **{name: [] for name in reads}}

    def read_all() -> None:
        for name, (missions, truths) in reads.items():
            record[name].append(accuracy(translator, missions, truths))

    read_all()
    for k, (mission, task) in enumerate(series):
        start = time.perf_counter()
        tune = dataclasses.replace(config.finetune, seed=seed * 100 + k)
        result = finetune(translator, optimizer, mission, task, values, tune, log=lambda _: None,
                          rehearse=series[:k] if config.rehearsal else None)
        for key in ("steps", "solved", "updates", "env_steps"):
            record[key].append(result[key])
        record["wall_s"].append(round(time.perf_counter() - start, 3))
        read_all()
        log(f"trial {index} task {k + 1:2d} '{mission}': "
            f"{'solved' if result['solved'] else 'NOT solved'} in {result['steps']} steps; "
            + ", ".join(f"{name.replace('_', ' ')} {sum(record[name][-1])}/{len(reads[name][0])}"
                        for name in reads))
    if save:
        save_translator(translator, save, [{"serial_trial": index, "order": record["order"]}])
    return record


# --- a run folder ----------------------------------------------------------------------------


def check_config(config: SerialConfig, out: str) -> None:
    """Refuse a folder that holds trials of another configuration (mixing them would average
    unlike trials); the number of trials may grow."""
    path = os.path.join(out, "config.json")

    def setting(data) -> dict:
        return {k: v for k, v in data.items() if k != "trials"} if isinstance(data, dict) \
            else {}
    if os.path.exists(path) and load_trials(out) and \
            setting(storage.read_json(path)) != setting(dataclasses.asdict(config)):
        raise ValueError(f"{out} holds trials of another configuration; choose another "
                             "--out")


def trial_job(config: SerialConfig, index: int, values: str, save: str | None,
              label: str | None = None) -> dict:
    """One trial as an independent job (``goalgebra.executor``): ``values`` is ``exact`` or
    the folder of a train-values run, loaded where the job runs. With ``label``, each task's
    line is printed as it finishes (from whichever process runs the job)."""
    from goalgebra.dqn_run import values_of

    def log(line: str) -> None:
        print(f"{label}: {line}", flush=True)
    return trial(config, index, values_of(values), log=log if label else lambda _: None,
                 save=save)


def run_serial(config: SerialConfig, out: str, values: ValueFunctions | str,
               log: Callable[[str], None] = print, save_models: bool = False,
               executor: str = "inline", workers: int = 1, address: str | None = None
               ) -> list[dict]:
    """All trials, appended to ``out/trials.jsonl`` as each finishes; trials already there (an
    interrupted run) are kept and not run again, an interrupted one is rerun whole.
    ``values``: value functions, or (for the process pool and Ray, where each job loads its
    own) ``exact`` or a train-values run folder. ``save_models``: each trial's final
    translator in ``out/trial-K``. ``address``: the Ray cluster of ``executor="ray"``."""
    from goalgebra.dqn_run import values_of
    from goalgebra.executor import run_jobs

    with storage.locked(out):
        check_config(config, out)
        storage.write_json(os.path.join(out, "config.json"), dataclasses.asdict(config))
        done = {r["trial"] for r in load_trials(out)}
        todo = [i for i in range(config.trials) if i not in done]
        saves = {i: os.path.join(out, f"trial-{i}") if save_models else None for i in todo}
        if executor == "inline":
            values = values_of(values) if isinstance(values, str) else values
            for i in todo:
                add_trial(out, trial(config, i, values, log, saves[i]))
            return load_trials(out)
        if not isinstance(values, str):
            raise ValueError("jobs in other processes load their own value functions: pass "
                             "'exact' or a train-values run folder")
        label = None if log is not print else os.path.basename(os.path.normpath(out))
        jobs = [(config, i, values, saves[i], label) for i in todo]
        for k, record in run_jobs(trial_job, jobs, executor, workers, address):
            add_trial(out, record)
            log(f"trial {todo[k]} done: steps {record['steps']}")
        return load_trials(out)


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
