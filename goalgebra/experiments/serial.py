"""Tasks learned in series: the paper's transfer experiment.

One trial: a fresh translator learns the 18 conjunction tasks ("pick up the red ball", ...) one
after another in a shuffled order, the same model (and optimizer) carried from task to task.
Each task is trained until solved (checked at step 0, so a task the model already translates
costs 0 steps) or ``max_steps``. After each task every one of the 18 missions is translated
greedily (zero-shot for the ones not yet trained) and counted correct when the expression's
goal set is the true one; the same for the missions in other wordings and with synonyms
(``algebra.reading_sets``), which are never trained on. The record keeps the 18 missions'
expressions too (``readings``), before the first task and after each.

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
from goalgebra.core.algebra import (
    CONJUNCTIONS,
    EXTENDED_TRAINING,
    PARAPHRASE_TRAINING,
    equivalent,
    extended_evaluation,
    mission_of,
    parse,
    reading_sets,
    reword,
)
from goalgebra.experiments.executor import run_jobs
from goalgebra.experiments.records import add_trial, check_setting, load_trials, summarize
from goalgebra.options import setting, validate
from goalgebra.translators.decoding import AlgebraDecoder
from goalgebra.translators.finetune import CHECK_EPISODES, FinetuneConfig, finetune, make_optimizer
from goalgebra.translators.models import TranslatorConfig, build_translator, save_translator
from goalgebra.translators.phrase import PhraseConfig
from goalgebra.translators.pointer import PointerConfig
from goalgebra.translators.seq2seq import Seq2SeqConfig
from goalgebra.values.compose import ValueFunctions
from goalgebra.values.dqn_run import values_of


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
    paraphrase_tasks: int = setting(0, "with a translator of the whole language: missions in "
                                    "other people's wording learned after the extended ones "
                                    "(algebra.PARAPHRASE_TRAINING)", minimum=0)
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
        if self.paraphrase_tasks > len(PARAPHRASE_TRAINING):
            raise ValueError("setting 'paraphrase_tasks' must be at most "
                             f"{len(PARAPHRASE_TRAINING)}")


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
    # The whole language: the phrase translator, the 18 conjunctions, 6 extended missions,
    # then 18 in other people's wording. Solved needs the reading to be sure (90% of sampled
    # readings agree), which teaches the words that only structure a mission ("pick", "the",
    # "that is") to be skipped. No entropy bonus, each step rehearses an earlier task, and
    # Adam's epsilon sits above float noise: with Adam, the entropy bonus and the rounding of
    # zero-mean advantages both moved the roles of words read right in every sample by ~lr a
    # step ("yellow" read as green or blue after 42 tasks), measured in benchmarks/RESULTS.md.
    # Each word's role also reads its context (gain 1): at 3 and 10 it learned "of any colour"
    # as an exclusion in some trials, at 1 it read right in every trial (RESULTS.md).
    "extended": SerialConfig(translator=PhraseConfig(context_gain=1.0), read_extended=True,
                             paraphrase_tasks=len(PARAPHRASE_TRAINING), rehearsal=True,
                             finetune=FinetuneConfig(solved_confidence=0.9, entropy_bonus=0.0,
                                                     adam_eps=1e-5)),
}


def readings(translator: AlgebraDecoder, missions: list[str]) -> list[str]:
    """The greedy expression of each mission."""
    return [translator.to_text(seq) for seq in translator.read_greedy(missions)]


def accuracy(translator: AlgebraDecoder, missions: list[str], truths: list[str],
             texts: list[str] | None = None) -> list[bool]:
    """Whether the greedy expression of each mission (``texts``, when already read) has the
    true goal set."""
    out = []
    for text, truth in zip(texts or readings(translator, missions), truths, strict=True):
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
        series += list(PARAPHRASE_TRAINING[:config.paraphrase_tasks])
    if config.read_extended:
        held_out = extended_evaluation()
        reads["extended_held_out"] = ([m for _, _, m, _ in held_out], [t for *_, t in held_out])
    record = {"trial": index, "seed": seed, "order": [t for _, t in series], "steps": [],
              "solved": [], "updates": [], "env_steps": [], "wall_s": [],
              **{name: [] for name in reads}}

    record["distinct_readings"] = []  # of the 18 missions: 1 means one output for them all
    record["readings"] = []  # the 18 missions' greedy expressions, before and after each task

    def read_all() -> None:
        for name, (missions, truths) in reads.items():
            texts = readings(translator, missions)
            record[name].append(accuracy(translator, missions, truths, texts))
            if name == "zero_shot":
                record["distinct_readings"].append(len(set(texts)))
                record["readings"].append(texts)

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


PRETRAINED_KEY = "pretrained_sha256"  # in a folder's config.json: the weights trials start from


def pretrained_identities(config: SerialConfig) -> tuple[str, str] | None:
    """The SHA-256s of the pretrained weights a configuration fine-tunes from (None: none):
    of the tensors (``storage.tensors_sha256``), the identity, and of the file, which folders
    made before 2026-12-22 recorded. A `pretrain` folder made again holds the same weights
    only on the same corpus: the docstrings of the packages installed, which change with
    their versions."""
    folder = getattr(config.translator, "pretraining", "") or ""
    if not folder:
        return None
    version = storage.read_version(folder, "pretrained model")
    return (storage.tensors_sha256(storage.verified(version, "model.safetensors")),
            version[1]["files"]["model.safetensors"])


def check_config(config: SerialConfig, out: str) -> None:
    """Refuse a folder that holds trials of another configuration (``records.check_setting``)
    or fine-tuned from other pretrained weights; then write the folder's config.json."""
    path = os.path.join(out, "config.json")
    identities = pretrained_identities(config)
    identity = identities[0] if identities else None
    if os.path.exists(path):
        saved = storage.read_json(path)
        check_setting(out, {k: v for k, v in saved.items() if k != PRETRAINED_KEY},
                      dataclasses.asdict(config))
        theirs = saved.get(PRETRAINED_KEY, identity)  # a folder from before the key: unknown
        if load_trials(out):
            if theirs not in (identities or (None,)):
                raise ValueError(f"{out} holds trials fine-tuned from other pretrained "
                                 f"weights (sha256 {str(theirs)[:12]}, now {str(identity)[:12]})"
                                 "; choose another --out")
            identity = theirs  # as its trials recorded it
    storage.write_json(path, {**dataclasses.asdict(config), PRETRAINED_KEY: identity})


def trial_job(config: SerialConfig, index: int, values: str, save: str | None,
              label: str | None = None) -> dict:
    """One trial as an independent job (``executor``): ``values`` is ``exact`` or
    the folder of a train-values run, loaded where the job runs. With ``label``, each task's
    line is printed as it finishes (from whichever process runs the job)."""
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
    with storage.locked(out):
        check_config(config, out)
        done = {r["trial"] for r in load_trials(out)}
        todo = [i for i in range(config.trials) if i not in done]
        saves = {i: os.path.join(out, f"trial-{i}") if save_models else None for i in todo}
        if executor == "inline":
            values = values_of(values) if isinstance(values, str) else values
            for i in todo:
                add_trial(out, trial(config, i, values, log, saves[i]))
        else:
            if not isinstance(values, str):
                raise ValueError("jobs in other processes load their own value functions: "
                                 "pass 'exact' or a train-values run folder")
            label = None if log is not print else os.path.basename(os.path.normpath(out))
            jobs = [(config, i, values, saves[i], label) for i in todo]
            for k, record in run_jobs(trial_job, jobs, executor, workers, address):
                add_trial(out, record)
                log(f"trial {todo[k]} done: steps {record['steps']}")
        records = load_trials(out)
        storage.write_json(os.path.join(out, "summary.json"), summarize(records))
        return records
