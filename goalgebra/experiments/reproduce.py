"""The paper's experiments end to end: ``goalgebra reproduce``.

    value functions (train-values, or a finished run found in OUT/values)
    the control's pretraining (BART's denoising on docstrings, or a finished one found in
      OUT/pretrained/denoise)
    the grid: translator {pretrained, random} x feedback {env, logic} x distractors {1, 4},
      for the best design and the paper-faithful control, tasks learned in series
    translation difficulty (each task learned alone, Fig. 4)
    the non-compositional baseline (Fig. 3f), when the preset runs it
      -> figures, the headline table, OUT/REPORT.md

Every trial is an independent job (``executor``: both cores by default) appended to its
setting's folder as it finishes, so an interrupted run resumes where it stopped and never
counts a trial twice. The value functions and the pretraining are jobs too, run beside the
jobs that read neither; a job that reads one waits until it is made. Two presets: ``quick``
(the README's first command: every piece at a small scale, about 10 minutes on the 2-core
CPU) and ``paper`` (everything, 10 trials, hours).
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass

import numpy as np

from goalgebra import storage
from goalgebra.core.algebra import CONJUNCTIONS, mission_of
from goalgebra.core.rollout import RoomBatch
from goalgebra.experiments.baseline import BaselineConfig, todo
from goalgebra.experiments.baseline import trial_job as baseline_trial
from goalgebra.experiments.control import ControlConfig
from goalgebra.experiments.control import arm as control_arm
from goalgebra.experiments.executor import run_jobs
from goalgebra.experiments.plots import write_figures
from goalgebra.experiments.records import SETTING_FILE, add_trial, load_trials
from goalgebra.experiments.report import write_report
from goalgebra.experiments.serial import PRESETS as SERIAL
from goalgebra.experiments.serial import SerialConfig, check_config, trial_job
from goalgebra.options import from_dict, setting, validate
from goalgebra.translators import DEFAULT_TRANSLATOR, pretrain
from goalgebra.translators.finetune import FinetuneConfig, make_optimizer, solved, train_step
from goalgebra.translators.models import (
    TranslatorConfig,
    build_translator,
    load_translator,
    minilm_encoder_decoder,
    save_translator,
)
from goalgebra.values.dqn import make_config
from goalgebra.values.dqn_run import load_run, train
from goalgebra.values.exact import ExactValues


@dataclass(frozen=True)
class ReproduceConfig:
    preset: str = setting("quick", "settings preset", choices=("quick", "paper"))
    trials: int = setting(3, "trials per setting of the best design", minimum=1)
    control_trials: int = setting(1, "trials per setting of the paper-faithful control",
                                  minimum=0)
    inits: tuple = setting(("pretrained", "random"), "translator initialisations")
    feedbacks: tuple = setting(("logic", "env"), "feedbacks")
    # quick: the control's env-feedback trials cost 1.4x its logic ones and learned nothing
    # more in quick (RESULTS); the best design runs both feedbacks
    control_feedbacks: tuple = setting(("logic",), "feedbacks of the paper-faithful control")
    distractors: tuple = setting((1,), "distractors per room (4 needs its own value functions)")
    # quick: 3 tasks, capped at 100 steps, checked every 10 (at 5 x 60 checked every 20, the
    # faithful control at lr 1e-5 hit the cap in 70-90% of its tasks: nothing to compare)
    control_tasks: int = setting(3, "tasks in series for the control (18: all)", minimum=2)
    control_max_steps: int = setting(100, "the control's step cap per task", minimum=1)
    control_check_every: int = setting(10, "the control's steps between checks", minimum=1)
    # quick: 40 steps, ~4 minutes of one core beside other jobs (what a few hundred steps
    # read before fine-tuning moves with the starting weights alone: 0-8 of the 18 missions,
    # RESULTS; 100 steps read 1 of 18 in quick, so quick's control shows the path, not the
    # effect)
    pretrain_steps: int = setting(40, "the control's pretraining (denoising): optimizer steps",
                                  minimum=1)
    # paper: 3e-6, where the copying the denoising teaches survives the steps the paper's
    # protocol trains past a solved task (at 1e-5: 22% of untrained missions read right after
    # task 1, at 3e-6: 85%; benchmarks/RESULTS.md, "The faithful control")
    control_lr: float = setting(1e-5, "the control's AdamW learning rate", above=0)
    # paper: free, the paper's decoding: the denoised model then reads no mission before
    # fine-tuning (every reading invalid), so no task 1 is free and task 2 can show the
    # transfer (82% fewer steps, well-formed 0%; RESULTS); quick: well-formed (free decoding
    # from its 40-step checkpoint hit the cap on every task)
    control_well_formed: bool = setting(True, "the control decodes only well-formed "
                                              "expressions; --no-control-well-formed: freely, "
                                              "as the paper (invalid: -1)")
    pretrain_sentences: int = setting(50_000, "the control's pretraining: corpus sentences at "
                                              "most", minimum=1)
    values: str = setting("learned", "env feedback on learned value functions (as the paper) "
                                     "or exact ones", choices=("learned", "exact"))
    value_steps: int = setting(300_000, "train-values env steps at most", minimum=1)
    difficulty_trials: int = setting(1, "Fig. 4: trials per task learned alone", minimum=0)
    difficulty_tasks: int = setting(6, "Fig. 4: tasks learned alone: the first N of the 18 "
                                       "conjunctions, which go colour by colour through the "
                                       "three types", minimum=1)
    difficulty_max_steps: int = setting(60, "Fig. 4: steps per task at most", minimum=1)
    baseline_trials: int = setting(1, "Fig. 3f: trials of the non-compositional baseline",
                                   minimum=0)
    baseline_tasks: int = setting(2, "Fig. 3f: tasks in series for the baseline", minimum=1)
    baseline_max_steps: int = setting(2_000, "Fig. 3f: the baseline's step cap per task (the "
                                             "paper's: 20,000)", minimum=1)
    extended_trials: int = setting(1, "trials of the phrase translator on the whole language "
                                      "(18 conjunctions, then 6 extended missions; logic "
                                      "feedback)", minimum=0)
    seed: int = setting(0, "random seed", minimum=0)

    def __post_init__(self):
        validate(self)
        if self.difficulty_tasks > len(CONJUNCTIONS):
            raise ValueError(f"difficulty_tasks is at most {len(CONJUNCTIONS)}, not "
                             f"{self.difficulty_tasks}")


# paper: 500 pretraining steps, after which ~10 RL steps on one mission leave 98% of the 17
# others read right (300 steps: 26%; benchmarks/RESULTS.md, "The faithful control"); lr 3e-6
# and free decoding, measured best on the paper's protocol
PRESETS: dict[str, ReproduceConfig] = {
    "quick": ReproduceConfig(),
    "paper": ReproduceConfig(preset="paper", trials=10, control_trials=10, pretrain_steps=500,
                             control_lr=3e-6, control_well_formed=False,
                             distractors=(1, 4), control_feedbacks=("logic", "env"),
                             control_tasks=18, control_max_steps=300,
                             control_check_every=100, difficulty_tasks=18, difficulty_trials=10,
                             difficulty_max_steps=300, baseline_trials=10, baseline_tasks=18,
                             baseline_max_steps=20_000, extended_trials=5),
}


@dataclass(frozen=True)
class Setting:
    """One cell of the grid: its folder name, what its trials run, with which values."""

    name: str
    design: str  # "best", "control" or "extended"; saved in the folder's setting.json
    config: SerialConfig
    values: str  # "exact", or "d{N}": the learned values of N distractors


# The control's pretraining: of the faithful control study's arms, only denoising made the
# decoder read the mission (benchmarks/RESULTS.md, "The faithful control").
CONTROL_PRETRAINING = "denoise"


def pretraining_folder(out: str) -> str:
    """Where a reproduce folder keeps its control's pretrained encoder-decoder."""
    return os.path.join(out, "pretrained", CONTROL_PRETRAINING)


def control_config(config: ReproduceConfig, init: str, feedback: str, distractors: int,
                   out: str) -> SerialConfig:
    """The paper-faithful control of one cell (``control.arm``: the whole encoder-decoder
    fine-tuned with REINFORCE at ``config.control_lr``, dropout, BabyAI's wording, decoding
    well-formed or free by ``config.control_well_formed``; pretrained: from
    ``pretraining_folder(out)``), on this preset's protocol."""
    study = ControlConfig(tasks=config.control_tasks, trials=max(config.control_trials, 1),
                          check_every=config.control_check_every, lr=config.control_lr,
                          well_formed=config.control_well_formed,
                          max_steps=config.control_max_steps, num_distractors=distractors,
                          pretrained=os.path.dirname(pretraining_folder(out)), seed=config.seed)
    pretraining = CONTROL_PRETRAINING if init == "pretrained" else "random"
    return control_arm(study, pretraining, "reinforce", feedback)


def grid(config: ReproduceConfig, out: str) -> list[Setting]:
    """The grid's settings: the best design and (shortened in ``quick``) the paper's control,
    for every initialisation, feedback and number of distractors, in the folder ``out``."""
    settings = []
    for design, trials in (("best", config.trials), ("control", config.control_trials)):
        if trials == 0:
            continue
        for d in config.distractors:
            for feedback in config.feedbacks if design == "best" else config.control_feedbacks:
                for init in config.inits:
                    if design == "control":
                        serial = control_config(config, init, feedback, d, out)
                    else:
                        base = SERIAL["best"]
                        serial = dataclasses.replace(
                            base, trials=trials, seed=config.seed,
                            translator=dataclasses.replace(base.translator, init=init),
                            finetune=dataclasses.replace(base.finetune, feedback=feedback,
                                                         num_distractors=d))
                    values = "exact" if feedback == "logic" or config.values == "exact" \
                        else f"d{d}"
                    settings.append(Setting(f"{design}-{init}-{feedback}-d{d}", design, serial,
                                            values))
    if config.extended_trials:
        settings.append(Setting("extended-pretrained-logic-d1", "extended", dataclasses.replace(
            SERIAL["extended"], trials=config.extended_trials, seed=config.seed), "exact"))
    return settings


# --- value functions ---------------------------------------------------------------------------


def values_needed(settings: list[Setting], out: str) -> list[str]:
    """The learned values ("d1", "d4") that some setting's unfinished trials read: a run
    whose env-feedback trials are all done (one resumed on a fresh machine from its records)
    need not train them again."""
    def left(s: Setting) -> bool:  # the same test as _grid_jobs': an index not yet done
        done = {r["trial"] for r in load_trials(os.path.join(out, "serial", s.name))}
        return not done.issuperset(range(s.config.trials))
    return sorted({s.values for s in settings if s.values != "exact" and left(s)})


def values_folder(out: str, distractors: int, seed: int) -> str:
    """Where a reproduce folder keeps its learned values for ``distractors``."""
    return os.path.join(out, "values", f"d{distractors}-s{seed}")


def ensure_values(out: str, distractors: int, config: ReproduceConfig,
                  log: Callable[[str], None]) -> str:
    """Make sure ``out`` holds a finished train-values run for ``distractors``: reused if
    finished, resumed if started, else trained (default preset, seed ``config.seed``).
    Returns a line saying which."""

    folder = values_folder(out, distractors, config.seed)
    if (line := made_already(f"d{distractors}", out, config)) is not None:
        return line
    log(f"values: training {distractors}-distractor value functions in {folder}")
    start = time.perf_counter()
    train(make_config(num_distractors=distractors, seed=config.seed,
                      max_steps=config.value_steps), folder,
          resume=storage.has_version(folder), progress=False, log=log)
    return f"values: {distractors}-distractor value functions done in " \
           f"{time.perf_counter() - start:.0f} s"


# --- the control's pretraining -------------------------------------------------------------------


def pretraining_needed(settings: list[Setting], config: ReproduceConfig) -> bool:
    """Whether some setting or the translation difficulty fine-tunes the pretrained control."""
    return bool(config.difficulty_trials) or any(
        s.config.translator.pretraining for s in settings if s.design == "control")


def pretraining_steps_done(out: str, config: ReproduceConfig) -> int:
    """The steps the control's pretraining in ``out`` has taken (0: none); a folder pretrained
    longer than ``config.pretrain_steps`` is refused, not relabelled."""
    folder = pretraining_folder(out)
    if not storage.has_version(folder):
        return 0
    step = pretrain.read(folder)[1]["step"]
    if step > config.pretrain_steps:
        raise ValueError(f"{folder} is pretrained for {step:,} steps, more than the "
                         f"{config.pretrain_steps:,} asked; choose another --out")
    return step


def ensure_pretraining(out: str, config: ReproduceConfig, log: Callable[[str], None]) -> str:
    """Make sure ``out`` holds the control's finished pretraining: reused if finished, resumed
    if started, else made (``goalgebra pretrain``'s denoise preset, ``config.pretrain_steps``).
    Returns a line saying which."""
    folder = pretraining_folder(out)
    # saved (and a line logged) every 25 steps: a few minutes of one core each
    wanted = pretrain.make_config(CONTROL_PRETRAINING, steps=config.pretrain_steps,
                                  sentences=config.pretrain_sentences, checkpoint_every=25)
    if (line := made_already("pretraining", out, config)) is not None:
        return line
    log(f"pretraining: {CONTROL_PRETRAINING}, {wanted.steps:,} steps, in {folder}")
    model, tokenizer = minilm_encoder_decoder(pretrained=True, seed=wanted.seed)
    meta = pretrain.pretrain(wanted, folder, model, tokenizer, log=log)
    return f"pretraining: {CONTROL_PRETRAINING} done in {meta['seconds']:.0f} s"


def made_already(what: str, out: str, config: ReproduceConfig) -> str | None:
    """A line saying that ``out`` holds ``what`` (``"pretraining"``, ``"d{N}"``) finished, or
    None."""
    if what == "pretraining":
        if pretraining_steps_done(out, config) == config.pretrain_steps:
            return f"pretraining: reusing the finished {CONTROL_PRETRAINING} run in " \
                   f"{pretraining_folder(out)}"
        return None
    folder = values_folder(out, int(what[1:]), config.seed)
    if storage.has_version(folder) and load_run(folder).meta["finished"]:
        return f"values: reusing the finished run in {folder}"
    return None


def making_job(what: str, out: str, config: ReproduceConfig, verbose: bool) -> str:
    """What the grid's jobs read, made as a job of its own: ``"pretraining"`` or the learned
    values ``"d{N}"``; with ``verbose``, their progress is printed from the process that
    makes them."""
    def log(line: str) -> None:
        if verbose:
            print(line, flush=True)
    if what == "pretraining":
        return ensure_pretraining(out, config, log)
    return ensure_values(out, int(what[1:]), config, log)


# --- translation difficulty (Fig. 4) -------------------------------------------------------------


def difficulty_job(translator: TranslatorConfig, tune: FinetuneConfig, task: str, trial: int,
                   check_every: int, seed: int) -> dict:
    """A fresh translator learns one task alone (logic feedback). Records the first step at
    which its greedy translation is right (checked every step: a unit that discriminates) and
    the step at which the protocol would call it solved (greedy right at a check, every
    ``check_every`` steps)."""
    import torch


    k = CONJUNCTIONS.index(task)
    torch.manual_seed(seed * 100_000 + k * 100 + trial)
    tr = build_translator(translator)
    optimizer = make_optimizer(tr, tune)
    rng = np.random.default_rng(seed * 100_000 + k * 100 + trial)
    gen = torch.Generator().manual_seed(int(rng.integers(2**31)))
    mission, values, rooms = mission_of(task), ExactValues(), RoomBatch(1)
    first_right = protocol = None
    for step in range(tune.max_steps + 1):
        right = solved(tr, mission, task, values, rooms, tune, seed=step)[0]
        if right and first_right is None:
            first_right = step
        if right and step % check_every == 0:
            protocol = step
            break
        if step < tune.max_steps:
            train_step(tr, optimizer, mission, task, values, tune, rng, gen, rooms)
    return {"task": task, "trial": trial, "first_right": first_right, "protocol": protocol,
            "translator": _as_record(translator),
            "max_steps": tune.max_steps, "check_every": check_every, "seed": seed}


def difficulty_jobs(config: ReproduceConfig, out: str) -> list[tuple[str, tuple]]:
    """(design, job arguments) of every task learned alone, for both designs ("paper": the
    pretrained control)."""
    jobs = []
    for design in ("best", "paper"):
        base = SERIAL["best"] if design == "best" else \
            control_config(config, "pretrained", "logic", 1, out)
        check = base.finetune.check_every if design == "best" else config.control_check_every
        tune = dataclasses.replace(base.finetune, feedback="logic", solved_by="equivalence",
                                   check_episodes=0, max_steps=config.difficulty_max_steps)
        for task in CONJUNCTIONS[:config.difficulty_tasks]:
            for t in range(config.difficulty_trials):
                jobs.append((design, (base.translator, tune, task, t, check, config.seed)))
    return jobs


def _as_record(config: TranslatorConfig) -> dict:
    """A translator's settings as a JSON record holds them (tuples as lists)."""
    return json.loads(json.dumps(dataclasses.asdict(config)))


# --- the run ------------------------------------------------------------------------------------


def metadata(config: ReproduceConfig) -> dict:
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                                cwd=os.path.dirname(__file__), timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return {"preset": dataclasses.asdict(config), **storage.provenance(),
            "git_commit": commit or None, "started": time.strftime("%Y-%m-%d %H:%M:%S")}


# Rough seconds a job takes on one core of the 2-core CPU, measured (RESULTS): a baseline
# training step (the paper preset's trials); a step of the faithful control, checks included
# (quick's trials of 2026-12-21, every task at its cap: the whole 37M-parameter model under
# AdamW, so feedback and initialisation move it little); a task of the best design. They order
# the jobs (the longest first) and weigh the time-left estimate, whose jobs differ in length
# by 10,000 times.
BASELINE_STEP_S = 0.017
CONTROL_STEP_S = {("env", "pretrained"): 0.5, ("env", "random"): 0.58,
                  ("logic", "pretrained"): 0.5, ("logic", "random"): 0.56}
BEST_TASK_S = {"env": 0.1, "logic": 0.05}
# A step of the control's pretraining on one core (2026-12-22, fp32: 4.0 s a step), and a
# default train-values run (60k-90k env steps, one core: 70-220 s in RESULTS).
PRETRAIN_STEP_S = 4.0
VALUES_S = 150.0
# Under a time limit a job starts only while 1.75x its estimated cost fits in the time left:
# the same setting's control trials vary by up to 1.8x in wall time.
COST_MARGIN = 1.75


def fits(elapsed: float, cost: float, time_limit: float | None) -> bool:
    """Whether a job of estimated ``cost`` seconds, started ``elapsed`` seconds into the run,
    should end before ``time_limit`` (None: no limit)."""
    return time_limit is None or elapsed + COST_MARGIN * cost <= time_limit


def control_trial_cost(tasks: int, max_steps: int, feedback: str, init: str) -> float:
    """Estimated seconds of one trial of the paper's control at its step cap on every task:
    the worst case (common at random init; a pretrained trial that transfers takes less)."""
    return tasks * max_steps * CONTROL_STEP_S[feedback, init]


class Progress:
    """One line per finished job, with what is left and the time it needs: the time so far
    per second of the finished jobs' estimated cost (high while long jobs are still running,
    since their part done is not counted)."""

    def __init__(self, costs: list[float], log: Callable[[str], None]):
        self.costs, self.total, self.done, self.done_cost = costs, sum(costs), 0, 0.0
        self.log, self.start = log, time.perf_counter()

    def __call__(self, k: int, what: str) -> None:
        self.done += 1
        self.done_cost += self.costs[k]
        elapsed = time.perf_counter() - self.start
        left = elapsed * (self.total - self.done_cost) / max(self.done_cost, 1e-9)
        self.log(f"[{self.done}/{len(self.costs)}] {what}; about {spoken(left)} left")


def spoken(seconds: float) -> str:
    """``"42 min"``, or hours from 100 minutes on."""
    return f"{seconds / 60:.0f} min" if seconds < 6000 else f"{seconds / 3600:.1f} h"


def reproduce(config: ReproduceConfig, out: str, executor: str = "process", workers: int = 2,
              address: str | None = None, log: Callable[[str], None] = print,
              translator_home: str | None = None, time_limit: float | None = None) -> str:
    """Run (or resume) everything in ``out``; returns the path of the report. The best
    pretrained translator is left in ``translator_home`` (default: where ``follow`` looks).
    ``time_limit`` (seconds from the start, values training included): no job starts that
    would not end before it (by its estimated cost), so that a run under a wall-clock limit
    (a cluster's, a lent machine's) stops with nothing half done; the figures and the report
    are then drawn from what is finished, and the same call goes on."""
    start = time.perf_counter()
    with storage.locked(out), ExitStack() as locks:
        meta = metadata(config)  # once: its "started" is this run's start
        storage.write_json(os.path.join(out, "metadata.json"), meta)
        settings = grid(config, out)
        # the values and the pretraining are jobs too, made beside the jobs that need
        # neither; a job that reads one waits until it is made
        reads = values_needed(settings, out)
        values = {"exact": "exact", **{name: values_folder(out, int(name[1:]), config.seed)
                                       for name in reads}}
        reads += ["pretraining"] if pretraining_needed(settings, config) else []
        made = {"exact"}
        for what in reads:
            if (line := made_already(what, out, config)) is not None:
                log(line)
                made.add(what)
        jobs = _making_jobs([w for w in reads if w not in made], out, config, settings, made,
                            log is print) \
            + _grid_jobs(settings, values, out, locks, log is print, "pretraining" in made) \
            + _difficulty_jobs(config, out) + _baseline_jobs(config, out, locks, log is print)
        # what others read first, then the longest first: no idle tail
        jobs.sort(key=lambda job: (job.makes is None, -job.cost))
        log(f"{len(jobs)} jobs to run: " + ", ".join(
            f"{sum(j.kind == k for j in jobs)} {k}" for k in ("making", "serial", "baseline",
                                                            "difficulty")))
        progress = Progress([j.cost for j in jobs], log)
        finished: set[int] = set()

        def admit(k: int) -> bool:
            return fits(time.perf_counter() - start, jobs[k].cost, time_limit)
        for k, result in run_jobs(run_job, [(j.kind, j.args) for j in jobs], executor,
                                  workers, address, admit,
                                  ready=lambda k: jobs[k].needs <= made):
            finished.add(k)
            progress(k, jobs[k].done(result))
        left_out = [j for k, j in enumerate(jobs) if k not in finished]
        if left_out:
            log(f"time limit: {len(left_out)} jobs not started (about "
                f"{spoken(sum(j.cost for j in left_out))} of one core's work); the same "
                "command goes on with them")
        _leave_translator(out, translator_home)
        now = time.strftime("%Y-%m-%d %H:%M:%S")
        storage.write_json(os.path.join(out, "metadata.json"),
                           {**meta, **({"stopped": now, "jobs_left": len(left_out)} if left_out
                                       else {"finished": now})})
        return write_outputs(out)


def write_outputs(out: str) -> str:
    """The figures, the headline table and REPORT.md of a reproduce folder, drawn from its
    files alone (``reproduce`` at its end; ``goalgebra plot`` after a change to how they are
    drawn, leaving the run's metadata as it was). Returns the report's path."""

    path = os.path.join(out, "metadata.json")
    preset = storage.read_json(path).get("preset")
    if isinstance(preset, dict):  # settings added since: as the runs before them behaved
        preset = {"control_feedbacks": preset.get("feedbacks", ReproduceConfig.feedbacks),
                  "difficulty_tasks": len(CONJUNCTIONS), **preset}
    config = from_dict(ReproduceConfig, preset, f"{path}'s preset")
    return write_report(out, grid(config, out), write_figures(out), config)


@dataclass
class Job:
    """One independent job of the run, and how to file its result."""

    kind: str  # making | serial | difficulty | baseline
    args: tuple
    cost: float  # rough seconds on one core (above), to start the longest first
    done: Callable[[dict], str]  # files the result, returns a progress line
    needs: frozenset = frozenset()  # what it reads that other jobs make ("d1", "pretraining")
    makes: str | None = None  # what it makes for others


def run_job(kind: str, args: tuple) -> dict:
    """The job function every executor runs (it must be importable by worker processes)."""
    if kind == "serial":
        return trial_job(*args)
    if kind == "difficulty":
        return difficulty_job(*args)
    if kind == "making":
        return making_job(*args)

    return baseline_trial(*args)


def _making_jobs(makes: list[str], out: str, config: ReproduceConfig,
                 settings: list[Setting], made: set[str], verbose: bool) -> list[Job]:
    """A job for each of the values and the pretraining the grid reads; once one is made its
    name joins ``made`` (so the jobs that read it may start), and once the pretraining is, the
    settings that fine-tune it are checked against their folders."""
    def filed(line: str, what: str) -> str:
        if what == "pretraining":
            for s in settings:
                if s.design == "control" and s.config.translator.pretraining:
                    check_config(s.config, os.path.join(out, "serial", s.name))
        made.add(what)
        return line
    jobs = []
    for what in makes:
        cost = VALUES_S if what != "pretraining" else \
            PRETRAIN_STEP_S * (config.pretrain_steps - pretraining_steps_done(out, config))
        jobs.append(Job("making", (what, out, config, verbose), cost,
                        lambda line, what=what: filed(line, what), makes=what))
    return jobs


def _grid_jobs(settings: list[Setting], values: dict, out: str, locks: ExitStack,
               verbose: bool, pretrained: bool) -> list[Job]:
    """The trials left of every setting; a setting that fine-tunes the control's pretraining
    is checked against its folder only once that pretraining is made (``pretrained``)."""
    jobs = []
    for s in settings:
        folder = os.path.join(out, "serial", s.name)
        locks.enter_context(storage.locked(folder))
        uses_pretraining = s.design == "control" and bool(s.config.translator.pretraining)
        if pretrained or not uses_pretraining:
            check_config(s.config, folder)
        storage.write_json(os.path.join(folder, SETTING_FILE), {"design": s.design})
        done = {r["trial"] for r in load_trials(folder)}
        save_first = s.name.startswith(("best-pretrained-logic", "extended"))  # for follow
        tune = s.config.finetune
        cost = (control_trial_cost(s.config.tasks, tune.max_steps, tune.feedback,
                                   s.config.translator.init)
                if s.design == "control" else s.config.tasks * BEST_TASK_S[tune.feedback])
        for i in range(s.config.trials):
            if i in done:
                continue
            save = os.path.join(folder, f"trial-{i}") if save_first and i == 0 else None

            def filed(record, folder=folder, name=s.name, i=i):
                add_trial(folder, record)
                return f"{name} trial {i}: steps {record['steps']}"
            args = (s.config, i, values[s.values], save, s.name if verbose else None)
            needs = {s.values} | ({"pretraining"} if uses_pretraining else set())
            jobs.append(Job("serial", args, cost, filed, frozenset(needs)))
    return jobs


def _difficulty_jobs(config: ReproduceConfig, out: str) -> list[Job]:
    if not config.difficulty_trials:
        return []
    path = os.path.join(out, "difficulty.jsonl")
    wanted = {(design, args[2], args[3]): (args[1].max_steps, args[4], args[5],
                                           _as_record(args[0]))
              for design, args in difficulty_jobs(config, out)}
    done = set()
    for r in storage.read_jsonl(path):  # refuse to mix runs of other settings (as serial's)
        key = (r["design"], r["task"], r["trial"])
        # a record without its translator is of a run before the control was made faithful
        if key in wanted and (r["max_steps"], r["check_every"], r.get("seed", config.seed),
                              r.get("translator")) != wanted[key]:
            raise ValueError(f"{path} holds translation-difficulty runs of other settings "
                             f"(at most {r['max_steps']} steps, checked every "
                             f"{r['check_every']}, or another translator); choose another "
                             "--out")
        done.add(key)
    jobs = []
    for design, args in difficulty_jobs(config, out):
        if (design, args[2], args[3]) in done:
            continue

        def filed(result, design=design):
            storage.append_jsonl(path, {"design": design, **result})
            return (f"difficulty {design} '{mission_of(result['task'])}' trial "
                    f"{result['trial']}: right at step {result['first_right']}")
        # the control learns a task alone in tens of steps (quick: right at step 0-60)
        cost = args[1].max_steps * CONTROL_STEP_S["logic", args[0].init] if design == "paper" \
            else BEST_TASK_S["logic"]
        needs = {"pretraining"} if getattr(args[0], "pretraining", None) else set()
        jobs.append(Job("difficulty", args, cost, filed, frozenset(needs)))
    return jobs


def _baseline_jobs(config: ReproduceConfig, out: str, locks: ExitStack,
                   verbose: bool) -> list[Job]:
    if not config.baseline_trials:
        return []

    baseline = BaselineConfig(trials=config.baseline_trials, tasks=config.baseline_tasks,
                              max_steps=config.baseline_max_steps, seed=config.seed)
    folder = os.path.join(out, "baseline")
    locks.enter_context(storage.locked(folder))

    def filed(record):
        add_trial(folder, record)
        return f"baseline trial {record['trial']}: steps {record['steps']}"
    return [Job("baseline", (baseline, i, folder, verbose),
                baseline.tasks * baseline.max_steps * BASELINE_STEP_S, filed)
            for i in todo(baseline, folder)]


def _leave_translator(out: str, home: str | None) -> None:
    """Put the translator of the whole language (trial 0 of the phrase translator after its
    24 tasks) or, without it, the best pretrained one (trial 0 after the 18 conjunctions)
    where ``follow`` looks by default, unless one is there already."""

    home = home or DEFAULT_TRANSLATOR
    sources = [os.path.join(out, "serial", name, "trial-0")
               for name in ("extended-pretrained-logic-d1", "best-pretrained-logic-d1")]
    source = next((s for s in sources if storage.has_version(s)), None)
    if source and not storage.has_version(home):
        translator, meta = load_translator(source)
        save_translator(translator, home, meta.get("history", []))
