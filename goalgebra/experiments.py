"""Tasks learned in series (the paper's transfer experiment).

One trial: a fresh translator learns the 18 conjunction tasks ("pick up the red ball", ...) one
after another in a shuffled order, the same model (and optimizer) carried from task to task.
Each task is trained until solved (checked at step 0, so a task the model already translates
costs 0 steps) or ``max_steps``. After each task, every one of the 18 missions is translated
greedily (zero-shot for the ones not yet trained) and counted correct when the expression's
goal set is the true one; the same for the missions in other wordings (``OTHER_WORDINGS``),
which are never trained on.

Results go to ``out/trials.jsonl``, one line per finished trial, so an interrupted run keeps
every trial it finished; ``summarize`` turns them into the numbers the README reports.
"""

from __future__ import annotations

import json
import os
import statistics
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from goalgebra.algebra import CONJUNCTIONS, EXTENDED, GOALS, describe, equivalent, parse
from goalgebra.finetune import FinetuneConfig, finetune, make_optimizer, save_translator
from goalgebra.translator import AlgebraDecoder, Translator, load_seq2seq
from goalgebra.values import ValueFunctions

OTHER_WORDINGS = ("grab the {color} {type}", "fetch a {color} {type}",
                  "bring me the {color} {type}")
"""Missions worded unlike BabyAI, for zero-shot reading only."""

SYNONYMS = {"grey": "gray", "purple": "violet", "ball": "sphere", "box": "container"}
"""Goal words replaced by a common synonym in BabyAI's template ("pick up the violet sphere"),
for zero-shot reading only: a pointer matching the mission's words to the primitives' own words
reads these only through what its word embeddings know. Chosen after looking at MiniLM's input
embeddings, so they measure reading through embeddings that know the word: "crimson" and
"scarlet" lie nearer purple and yellow than red there, and key has no synonym, so red, green,
blue, yellow and key keep their own words."""


def mission_of(task: str) -> str:
    """BabyAI's wording of a conjunction with one object of that kind in the room."""
    color, type_ = _kind(task)
    return f"pick up the {color} {type_}"


def _kind(task: str) -> tuple[str, str]:
    return GOALS[CONJUNCTIONS.index(task)]


@dataclass
class SerialConfig:
    design: str = "copy"  # copy | mix (pointer reads, see pointer.py) | seq2seq (encoder-decoder)
    init: str = "pretrained"  # pretrained | random
    repeat_prior: float = 10.0  # pointer designs: the initial penalty on a repeated operand
    query_gain: float = 1.0  # pointer designs: the initial scale of the attention query
    distinct: bool = False  # pointer designs: decoding forbids a repeated operand
    end_prior: float | None = None  # pointer designs: zero operator head, END this far ahead
    coverage: float = 0.0  # pointer designs: attention kept off words read out as operands
    trials: int = 5
    tasks: int = len(CONJUNCTIONS)  # how many of the shuffled order to learn (18: all)
    grammar: str = "conjunctive"  # extended: then also learn EXTENDED[:extended_tasks] ...
    extended_tasks: int = 5  # ... and read the rest of EXTENDED zero-shot after each task
    rehearsal: bool = False  # each step also trains on one earlier task of the series
    seed: int = 0
    finetune: FinetuneConfig = field(default_factory=lambda: FinetuneConfig(
        solved_by="equivalence", check_episodes=0, check_every=1, max_steps=200,
        on_equal="entropy"))


DESIGNS = ("copy", "mix", "seq2seq")


def make_translator(design: str, init: str, grammar: str = "conjunctive",
                    repeat_prior: float = 10.0, query_gain: float = 1.0, distinct: bool = False,
                    end_prior: float | None = None, coverage: float = 0.0) -> AlgebraDecoder:
    if design in ("copy", "mix"):
        from goalgebra.pointer import PointerTranslator, load_encoder

        return PointerTranslator(*load_encoder(init), grammar, read=design,
                                 repeat_prior=repeat_prior, query_gain=query_gain,
                                 distinct=distinct, end_prior=end_prior, coverage=coverage)
    if design == "seq2seq":
        # distinct=False: as the control was measured (runs of 2026-12-13)
        return Translator(*load_seq2seq("minilm", init), grammar, well_formed=True,
                          distinct=False)
    raise ValueError(f"design must be one of {', '.join(DESIGNS)}, not {design!r}")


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
    """One trial of the 18 tasks in series; returns its record (see the module docstring).
    ``save``: a folder for the translator as it ends the series."""
    seed = config.seed * 1000 + index
    order = [CONJUNCTIONS[i] for i in np.random.default_rng(seed).permutation(len(CONJUNCTIONS))]
    torch.manual_seed(seed)
    translator = make_translator(config.design, config.init, config.grammar,
                                 config.repeat_prior, config.query_gain, config.distinct,
                                 config.end_prior, config.coverage)
    tune = config.finetune
    optimizer = make_optimizer(translator, tune)
    missions = [mission_of(t) for t in CONJUNCTIONS]
    others = [w.format(color=c, type=t) for w in OTHER_WORDINGS
              for c, t in map(_kind, CONJUNCTIONS)]
    other_truths = [t for _ in OTHER_WORDINGS for t in CONJUNCTIONS]
    renamed = [(c, t) for c, t in map(_kind, CONJUNCTIONS) if c in SYNONYMS or t in SYNONYMS]
    synonyms = [f"pick up the {SYNONYMS.get(c, c)} {SYNONYMS.get(t, t)}" for c, t in renamed]
    synonym_truths = [CONJUNCTIONS[GOALS.index(kind)] for kind in renamed]
    series = [(mission_of(t), t) for t in order[:config.tasks]]
    held_out: list[str] = []
    if config.grammar == "extended":
        series += [(describe(t), t) for t in EXTENDED[:config.extended_tasks]]
        held_out = list(EXTENDED[config.extended_tasks:])

    def read_all() -> None:
        record["zero_shot"].append(accuracy(translator, missions, list(CONJUNCTIONS)))
        record["other_wordings"].append(accuracy(translator, others, other_truths))
        record["synonyms"].append(accuracy(translator, synonyms, synonym_truths))
        if held_out:
            record["extended_held_out"].append(
                accuracy(translator, [describe(t) for t in held_out], held_out))

    record = {"trial": index, "seed": seed, "order": [t for _, t in series], "steps": [],
              "solved": [], "zero_shot": [], "other_wordings": [], "synonyms": [],
              "extended_held_out": []}
    read_all()
    for k, (mission, task) in enumerate(series):
        run = FinetuneConfig(**{**asdict(tune), "seed": seed * 100 + k})
        result = finetune(translator, optimizer, mission, task, values, run, log=lambda _: None,
                          rehearse=series[:k] if config.rehearsal else None)
        record["steps"].append(result["steps"])
        record["solved"].append(result["solved"])
        read_all()
        log(f"trial {index} task {k + 1:2d} '{mission}': "
            f"{'solved' if result['solved'] else 'NOT solved'} in {result['steps']} steps; "
            f"zero-shot {sum(record['zero_shot'][-1])}/18, "
            f"other wordings {sum(record['other_wordings'][-1])}/{len(others)}, "
            f"synonyms {sum(record['synonyms'][-1])}/{len(synonyms)}"
            + (f", held-out extended {sum(record['extended_held_out'][-1])}/{len(held_out)}"
               if held_out else ""))
    if save:
        source = {"design": config.design, "init": config.init,
                  "history": [{"serial_trial": index, "order": record["order"]}]}
        if config.design == "seq2seq":
            source["model"] = "minilm"  # how load_translator rebuilds it (shared embeddings)
        save_translator(translator, save, source)
    return record


def run_serial(config: SerialConfig, out: str, values: ValueFunctions,
               log: Callable[[str], None] = print, save_models: bool = False) -> list[dict]:
    """All trials, appended to ``out/trials.jsonl`` as each finishes; trials already in the file
    (an interrupted run) are kept and not run again. ``save_models``: each trial's translator
    at the end of its series in ``out/trial-K``."""
    os.makedirs(out, exist_ok=True)
    path = os.path.join(out, "trials.jsonl")
    done = load_trials(out)
    with open(os.path.join(out, "config.json"), "w") as f:
        json.dump(asdict(config), f, indent=2)
    for index in range(len(done), config.trials):
        record = trial(config, index, values, log,
                       os.path.join(out, f"trial-{index}") if save_models else None)
        with open(path, "a") as f:
            f.write(json.dumps(record) + "\n")
        done.append(record)
    return done


def load_trials(out: str) -> list[dict]:
    path = os.path.join(out, "trials.jsonl")
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def summarize(records: list[dict]) -> dict:
    """Mean steps per task position, the reductions the paper reports, tasks solved at
    iteration 0, and zero-shot accuracy after each task (mean over trials)."""
    steps = np.array([r["steps"] for r in records], dtype=float)  # [trials, 18]
    mean = steps.mean(0)
    first = mean[0] if mean[0] > 0 else float("nan")
    zero = np.array([[sum(z) / len(z) for z in r["zero_shot"]] for r in records])
    other = np.array([[sum(z) / len(z) for z in r["other_wordings"]] for r in records])
    dips = [int(np.sum(np.diff(z) < 0)) for z in zero]
    return {
        "trials": len(records),
        "mean_steps_per_task": mean.round(1).tolist(),
        "total_steps_median": statistics.median(steps.sum(1).tolist()),
        "task2_reduction": float(1 - mean[1] / first) if len(mean) > 1 else None,
        "last_reduction": float(1 - mean[-1] / first),
        "unsolved": int(sum(not s for r in records for s in r["solved"])),
        "solved_at_zero_after_third": float((steps[:, 3:] == 0).mean())
        if steps.shape[1] > 3 else None,
        "zero_shot_mean": zero.mean(0).round(3).tolist(),
        "zero_shot_final": zero[:, -1].round(3).tolist(),
        "zero_shot_dips_per_trial": dips,
        "other_wordings_mean": other.mean(0).round(3).tolist(),
        "synonyms_mean": _mean_accuracy(records, "synonyms"),
        "extended_held_out_mean": _mean_accuracy(records, "extended_held_out"),
    }


def _mean_accuracy(records: list[dict], key: str) -> list[float] | None:
    """Mean over trials of the accuracy after each task on ``key``'s missions; None where the
    records do not hold them (runs made before they were read)."""
    if not records[0].get(key):
        return None
    return np.array([[sum(z) / len(z) for z in r[key]] for r in records]).mean(0).round(3).tolist()
