"""The faithful control study: does a pretrained encoder-decoder, fine-tuned as the paper does,
learn a new mission in fewer steps once it has learned one, and what carries that transfer?

Every arm is the paper's model class (an encoder-decoder that generates the algebra tokens; no
pointer, copy head or grammar) made faithful to the paper: the whole model fine-tuned, dropout
on while it learns, BabyAI's "a"/"the" wording, no batch skipped (``on_equal="push"``: a batch
whose samples all failed is pushed down, as the paper's loss does), solved at >= 95 of 100
greedy rollouts; AdamW at 1e-5 (the paper's 1e-4 is ``lr=1e-4``, measured worse). The arms vary

- pretraining: ``random`` (the architecture at random), ``minilm`` (both halves warm-started
  from all-MiniLM-L6-v2, cross-attention random), ``span`` and ``denoise`` (that, then the
  whole model pretrained by ``goalgebra pretrain`` on T5's or BART's objective);
- update: ``paper`` (one sample a step, its cross-entropy weighted by its reward) or
  ``reinforce`` (8 samples, batch-normalised advantage);
- feedback: ``logic`` or ``env``.

Decoding is constrained to well-formed prefixes, or (``well_formed=False``) free over the
algebra tokens as the paper's, an invalid expression rewarded -1. Each arm is a ``serial``
run folder ``OUT/<pretraining>-<update>-<feedback>``; ``CONTROL.md``
and ``control.csv`` hold the table: task-1 steps, the reductions for task 2 and the last task
with 95% bootstrap intervals, later tasks solved at step 0, and retention (a solved mission
read right after the next task).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from goalgebra import storage
from goalgebra.core.algebra import CONJUNCTIONS
from goalgebra.experiments.records import load_trials
from goalgebra.experiments.report import transfer_row
from goalgebra.experiments.serial import SerialConfig, run_serial
from goalgebra.options import setting, validate
from goalgebra.translators.decoding import PRECISIONS, default_precision
from goalgebra.translators.finetune import CHECK_EPISODES, FinetuneConfig
from goalgebra.translators.pretrain import OBJECTIVES, read
from goalgebra.translators.seq2seq import Seq2SeqConfig

PRETRAININGS = ("random", "minilm") + OBJECTIVES
UPDATES = {"paper": "paper", "reinforce": "default"}  # arm name -> FinetuneConfig.update


@dataclass(frozen=True)
class ControlConfig:
    pretrainings: list[str] = setting(help="arms' pretraining: random, minilm, span, denoise",
                                      factory=lambda: list(PRETRAININGS))
    updates: list[str] = setting(help="arms' update: paper, reinforce",
                                 factory=lambda: list(UPDATES))
    feedbacks: list[str] = setting(help="arms' feedback: logic, env",
                                   factory=lambda: ["logic"])
    tasks: int = setting(3, "tasks in series a trial", minimum=2)
    trials: int = setting(3, "trials an arm", minimum=1)
    check_every: int = setting(10, "steps between solved checks (the paper: 100)", minimum=1)
    max_steps: int = setting(300, "steps a task at most", minimum=1)
    num_distractors: int = setting(1, "distractors in each room", minimum=0, flag="distractors")
    # 1e-5, not the paper's 1e-4: at 1e-4 fine-tuning the whole model collapsed the
    # denoise-pretrained reading to one output in 10-30 steps; 1e-5 and not 3e-6 on this
    # default protocol (checks every 10): 3e-6 keeps the copying only where the paper's
    # protocol trains 100 steps a check (benchmarks/RESULTS.md)
    lr: float = setting(1e-5, "AdamW learning rate (the paper's: 1e-4)", above=0)
    well_formed: bool = setting(True, "decode only prefixes of well-formed expressions; "
                                      "--no-well-formed: freely, as the paper (invalid: -1)")
    pretrained: str = setting(os.path.join("runs", "pretrained"), "folder holding the "
                              "`goalgebra pretrain` checkpoints span/ and denoise/")
    # the machine's faster one (bf16 trials step for step like fp32's: benchmarks/RESULTS.md);
    # the studies of issue 34 before this setting ran fp32
    precision: str = setting(default_precision(), "a training step's matrix products: bf16 "
                             "(autocast; weights and updates stay fp32) or fp32; the default "
                             "is this CPU's faster one", choices=PRECISIONS)
    seed: int = setting(0, "random seed", minimum=0)

    def __post_init__(self):
        validate(self)
        for name, given, allowed in (("pretrainings", self.pretrainings, PRETRAININGS),
                                     ("updates", self.updates, tuple(UPDATES)),
                                     ("feedbacks", self.feedbacks, ("logic", "env"))):
            wrong = [x for x in given if x not in allowed]
            if wrong or not given:
                raise ValueError(f"setting '{name}' takes {', '.join(allowed)}, not "
                                 f"{wrong[0] if wrong else 'nothing'!r}")


def arm(config: ControlConfig, pretraining: str, update: str, feedback: str) -> SerialConfig:
    """The serial configuration of one arm."""
    translator = Seq2SeqConfig(
        init="random" if pretraining == "random" else "pretrained", dropout=True,
        well_formed=config.well_formed,
        pretraining=os.path.join(config.pretrained, pretraining)
        if pretraining in OBJECTIVES else "")
    tune = FinetuneConfig(feedback=feedback, update=UPDATES[update], lr=config.lr,
                          entropy_bonus=0.01, check_every=config.check_every,
                          solved_by="rollouts", check_episodes=CHECK_EPISODES,
                          max_steps=config.max_steps, frozen="none", on_equal="push",
                          wording="babyai", num_distractors=config.num_distractors,
                          precision=config.precision)
    return SerialConfig(translator=translator, finetune=tune, trials=config.trials,
                        tasks=config.tasks, seed=config.seed)


def arms(config: ControlConfig) -> dict[str, SerialConfig]:
    """Each arm by name: ``<pretraining>-<update>-<feedback>``, ``-free`` for free decoding."""
    free = "" if config.well_formed else "-free"
    return {f"{p}-{u}-{f}{free}": arm(config, p, u, f) for p in config.pretrainings
            for u in config.updates for f in config.feedbacks}


def retention(records: list[dict]) -> float:
    """Of the tasks solved before the last, the share whose mission is read right (greedy, the
    true goal set) after the next task was learned."""
    kept = [r["zero_shot"][k + 2][CONJUNCTIONS.index(task)]
            for r in records for k, task in enumerate(r["order"][:-1]) if r["solved"][k]]
    return float(np.mean(kept)) if kept else float("nan")


def run_control(config: ControlConfig, out: str, values: str = "exact",
                executor: str = "process", workers: int = 2,
                log: Callable[[str], None] = print) -> str:
    """Every arm's trials (resumed where they stopped), then the table; its path."""
    for name, serial in arms(config).items():
        pretraining = serial.translator.pretraining
        if pretraining and not storage.has_version(pretraining):
            raise ValueError(f"arm {name} needs {pretraining}: goalgebra pretrain --objective "
                             f"{os.path.basename(pretraining)} --out {pretraining}")
        if pretraining:
            meta = read(pretraining)[1]
            if meta["step"] < meta["config"]["steps"]:
                raise ValueError(f"arm {name}: {pretraining} is still pretraining (step "
                                 f"{meta['step']:,} of {meta['config']['steps']:,})")
    for name, serial in arms(config).items():
        log(f"arm {name}")
        run_serial(serial, os.path.join(out, name), values, log=log, executor=executor,
                   workers=workers)
    return write_table(config, out)


COLUMNS = ("arm", "trials", "task1_steps", "task2_reduction", "task2_low", "task2_high",
           "last_reduction", "last_low", "last_high", "solved_at_zero_later", "capped",
           "retention", "distinct_after_task1", "distinct_at_end", "read_at_start",
           "read_at_end")


def read_right(records: list[dict], after: int) -> float:
    """Mean over trials of the 18 missions read right (greedy, the true goal set) after task
    ``after`` (0: before any fine-tuning; -1: the last)."""
    return float(np.mean([sum(r["zero_shot"][after]) for r in records]))


def distinct(records: list[dict], after: int) -> float:
    """Mean over trials of the distinct greedy readings of the 18 missions after task
    ``after`` (-1: the last); 1 is one output for every mission."""
    counts = [r["distinct_readings"][after] for r in records if r.get("distinct_readings")]
    return float(np.mean(counts)) if counts else float("nan")


def write_table(config: ControlConfig, out: str) -> str:
    """``out/control.csv`` and ``out/CONTROL.md`` over the arms that hold trials."""
    rows = []
    for name in arms(config):
        folder = os.path.join(out, name)
        records = load_trials(folder)
        if not records:
            continue
        row = transfer_row(folder)
        rows.append({"arm": name, "trials": row["trials"], "task1_steps": row["task1_steps"],
                     "task2_reduction": row["task2_reduction"], "task2_low": row["task2_ci"][0],
                     "task2_high": row["task2_ci"][1], "last_reduction": row["last_reduction"],
                     "last_low": row["last_ci"][0], "last_high": row["last_ci"][1],
                     "solved_at_zero_later": row["solved_at_zero_later"],
                     "capped": row["capped"], "retention": retention(records),
                     "distinct_after_task1": distinct(records, 1),
                     "distinct_at_end": distinct(records, -1),
                     "read_at_start": read_right(records, 0),
                     "read_at_end": read_right(records, -1)})
    lines = [",".join(COLUMNS)] + [",".join(f"{r[c]:.4g}" if isinstance(r[c], float) else
                                            str(r[c]) for c in COLUMNS) for r in rows]
    storage.write_atomic(os.path.join(out, "control.csv"), "\n".join(lines) + "\n")

    def share(x: float) -> str:
        return "n/a" if x != x else f"{x:.0%}"

    def pct(x: float, low: float, high: float) -> str:
        return "n/a" if x != x else f"{x:.0%} [{share(low)}, {share(high)}]"
    md = [f"# Faithful control: {config.tasks} tasks in series, checks every "
          f"{config.check_every} steps, cap {config.max_steps}, {config.num_distractors} "
          "distractor(s)", "",
          "| arm | trials | task-1 steps | task 2 fewer steps [95% CI] | last task [95% CI] | "
          "later solved at 0 | capped | retention | distinct readings of the 18: after task 1, "
          "at the end | read right of 18: at step 0, at the end |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['arm']} | {r['trials']} | {r['task1_steps']:.0f} | "
                  f"{pct(r['task2_reduction'], r['task2_low'], r['task2_high'])} | "
                  f"{pct(r['last_reduction'], r['last_low'], r['last_high'])} | "
                  f"{share(r['solved_at_zero_later'])} | {share(r['capped'])} | "
                  f"{share(r['retention'])} | {r['distinct_after_task1']:.1f}, "
                  f"{r['distinct_at_end']:.1f} | {r['read_at_start']:.1f}, "
                  f"{r['read_at_end']:.1f} |")
    path = os.path.join(out, "CONTROL.md")
    storage.write_atomic(path, "\n".join(md) + "\n")
    return path
