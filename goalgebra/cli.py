"""The ``goalgebra`` command: follow language instructions by composing value functions.

Settings come from named presets (dataclasses); an option given on the command line replaces
one field of the preset, so a plain command runs the preset (``best`` for translators, as
measured in benchmarks/RESULTS.md). Bad input gets one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys

from goalgebra import storage
from goalgebra.core.algebra import (
    TASK_SETS,
    AlgebraError,
    canonical,
    goal_indices,
    goal_name,
    normal_form,
    parse,
    parse_mission,
    parse_sequence,
    satisfiable,
    truth_of,
)
from goalgebra.storage import CheckpointError
from goalgebra.translators import DEFAULT_TRANSLATOR  # a constant: imports no torch


class UsageError(Exception):
    """Bad input on the command line: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, not argparse's usage block
        raise UsageError(message)


def _at_least(minimum: int):
    """An argparse type: a whole number no smaller than ``minimum``."""
    def parse_int(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{text!r} must be at least {minimum}")
        return value
    return parse_int


_positive, _count = _at_least(1), _at_least(0)


def duration(text: str) -> float:
    """An argparse type: seconds, from ``5400``, ``90m``, ``2.5h`` or ``30s``."""
    match = re.fullmatch(r"\s*(\d+(?:\.\d*)?)\s*([smh]?)\s*", text)
    if not match:
        raise argparse.ArgumentTypeError(f"{text!r} is not a duration (such as 5400, 90m, 2.5h)")
    return float(match[1]) * {"": 1, "s": 1, "m": 60, "h": 3600}[match[2]]


# --- options shared by several commands -------------------------------------------------------


def _value_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--policy", default="exact", choices=["exact", "learned"],
                   help="value functions: exact (computed from the layout, the upper bound) or "
                        "learned by train-values (default: exact)")
    p.add_argument("--run", metavar="DIR", help="the train-values run of --policy learned")


def _room_options(p: argparse.ArgumentParser, episodes: int | None = None) -> None:
    from goalgebra.core.env import DISTRACTORS, ROOM_SIZE

    p.add_argument("--distractors", type=_count, default=DISTRACTORS,
                   help=f"distractors in each room (default: {DISTRACTORS})")
    p.add_argument("--room-size", type=_positive, default=ROOM_SIZE,
                   help=f"room width and height, walls included (default: {ROOM_SIZE})")
    p.add_argument("--seed", type=_count, default=0, help="random seed (default: 0)")
    if episodes is not None:
        p.add_argument("--episodes", type=_positive, default=episodes,
                       help=f"episodes per task (default: {episodes})")


def _values_spec(args) -> str:
    """``exact`` or the train-values run folder of --policy learned (each job loads its own)."""
    if args.policy == "exact":
        return "exact"
    if not getattr(args, "run", None):
        raise UsageError("--policy learned needs --run DIR")
    return args.run


def _executor_options(p: argparse.ArgumentParser) -> None:
    from goalgebra.experiments.executor import EXECUTORS

    p.add_argument("--executor", default="process", choices=EXECUTORS,
                   help="where trials run: a local process pool, a Ray cluster (pip install "
                        "'goalgebra[ray]'), or this process (default: process)")
    p.add_argument("--workers", type=_positive, default=2,
                   help="trials run at once, one core each (default: 2)")
    p.add_argument("--address", metavar="ADDR",
                   help="with --executor ray: an existing cluster (default: start a local one)")


def _on_device(config):
    """``config``, or a one-line refusal when it asks for a CUDA device that is not here."""
    if config.device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise UsageError("--device cuda: no CUDA device is available here")
    return config


def _values(args):
    """The value functions named by --policy (and --run), and the room settings they read."""
    if _values_spec(args) == "exact":
        from goalgebra.values.exact import ExactValues

        return ExactValues(), {}
    from goalgebra.values.dqn_run import load_run
    from goalgebra.values.qnets import LearnedValues

    run = load_run(args.run)
    room = run.config.room()
    if getattr(args, "room_size", room["room_size"]) != room["room_size"]:
        raise UsageError(f"--room-size {args.room_size}: the values of {args.run} were learned "
                         f"in rooms of size {room['room_size']}")
    values = LearnedValues(run.learners, run.config.device)
    values.most_objects = 1 + run.config.num_distractors + run.config.extra_distractors
    return values, {"obs_type": room["obs_type"]}


def _warn_if_crowded(values, objects: int) -> None:
    """Learned values meet rooms of more objects than they were learned in poorly (benchmarks/
    RESULTS.md): say so on stderr, and go on."""
    most = getattr(values, "most_objects", None)
    if most is not None and objects > most:
        print(f"goalgebra: note: these rooms hold up to {objects} objects; the values were "
              f"learned in rooms of at most {most} (train-values --extra-distractors)",
              file=sys.stderr)


def _translator_options(p: argparse.ArgumentParser, preset) -> None:
    """The translator's options: those of every design, each shown with the preset's value
    (an option two designs share is declared once)."""
    from goalgebra.options import add_options
    from goalgebra.translators.models import DESIGNS

    shown = preset.translator
    p.add_argument("--design", choices=list(DESIGNS), default=argparse.SUPPRESS,
                   help="translator: mix or copy (the pointer translator, pointer.py), phrase "
                        "(the whole language, phrase.py) or seq2seq (the paper's "
                        f"encoder-decoder) (default: {shown.design})")
    declared = {"design"}
    for cls in sorted(set(DESIGNS.values()), key=lambda c: not isinstance(shown, c)):
        add_options(p, cls, shown if isinstance(shown, cls) else None, skip=tuple(declared),
                    only=("model", "well_formed", "pretraining", "dropout")
                    if cls.__name__ == "Seq2SeqConfig" else None)
        declared |= set(cls.__dataclass_fields__)


def _translator_config(args, preset):
    """The preset's translator config with the options given; an option of another design
    is refused."""
    from goalgebra.options import overrides
    from goalgebra.translators.models import DESIGNS

    design = getattr(args, "design", preset.translator.design)
    cls = DESIGNS[design]
    given = {k: v for c in set(DESIGNS.values()) for k, v in overrides(args, c).items()}
    wrong = sorted(set(given) - {f for f in cls.__dataclass_fields__})
    if wrong:
        raise UsageError(f"--{wrong[0].replace('_', '-')} is not an option of --design "
                         f"{design}")
    base = preset.translator if isinstance(preset.translator, cls) else cls()
    fields = {**{k: getattr(base, k) for k in cls.__dataclass_fields__}, **given,
              "design": design}
    return cls(**fields)


def _preset(args):
    from goalgebra.experiments.serial import PRESETS

    return PRESETS[args.preset]


def _serial_config(args):
    """The SerialConfig of --preset with every option given."""
    import dataclasses

    from goalgebra.experiments.serial import SerialConfig
    from goalgebra.options import overrides
    from goalgebra.translators.finetune import FinetuneConfig

    preset = _preset(args)
    tune = dataclasses.replace(preset.finetune, **overrides(args, FinetuneConfig))
    return dataclasses.replace(preset, translator=_translator_config(args, preset),
                               finetune=tune, **overrides(args, SerialConfig))


def _preset_option(p: argparse.ArgumentParser, default: str = "best") -> None:
    p.add_argument("--preset", default=default, choices=["best", "paper", "extended"],
                   help="best: the pointer translator as measured best on the paper's "
                        "experiment; paper: the paper's encoder-decoder and protocol (checks "
                        "every 100 steps over 100 rollouts); extended: the phrase translator, "
                        f"which reads or, not and several phrases (default: {default})")


def _quiet(args):
    return (lambda _: None) if getattr(args, "quiet", False) else print


# --- commands --------------------------------------------------------------------------------


def cmd_parse(args) -> None:
    from goalgebra.core.sequences import canonical_sequence, describe_sequence

    stages = parse_sequence(args.expression)  # one, unless joined by 'then'
    goals = [[goal_name(g) for g in goal_indices(s)] for s in stages]
    report = {"canonical": canonical_sequence(stages),
              "normal_form": " then ".join(str(normal_form(s)) for s in stages),
              "mission": describe_sequence(stages)}
    report.update({"goals": goals[0]} if len(stages) == 1 else {"stages": goals})
    if args.json:
        print(json.dumps(report))
        return
    print(f"canonical:   {report['canonical']}")
    print(f"normal form: {report['normal_form']}")
    print(f"mission:     {report['mission']}")
    for k, names in enumerate(goals, 1):
        print(f"{f'stage {k} goals' if len(goals) > 1 else 'goals'} ({len(names)}): "
              f"{', '.join(names)}")


def _tasks(spec: str) -> tuple[str, ...]:
    if spec in TASK_SETS:
        return TASK_SETS[spec]
    return (canonical(satisfiable(spec)),)


def cmd_evaluate(args) -> None:
    from goalgebra.core.rollout import evaluate
    from goalgebra.values.compose import ComposedPolicy

    values, room = _values(args)
    if args.tasks == "sequences" or " then " in f" {args.tasks.lower()} ":
        return _evaluate_sequences(args, values, room)
    _warn_if_crowded(values, args.distractors + 1)
    report = evaluate(lambda task: ComposedPolicy(values, task), _tasks(args.tasks),
                      args.episodes, seed=args.seed, num_envs=args.envs,
                      num_distractors=args.distractors, room_size=args.room_size, **room)
    if args.json:
        print(json.dumps(report))
        return
    _print_table(f"{args.policy} policy, {args.distractors} distractor(s), {args.episodes} "
                 f"episodes per task, seed {args.seed}", report)


def _evaluate_sequences(args, values, room) -> None:
    """``evaluate --tasks sequences`` (the public set of missions in time) or one sequence."""
    from goalgebra.core.sequences import canonical_sequence, sequence_evaluation
    from goalgebra.values.stages import SequencePolicy, evaluate_sequences

    if args.tasks == "sequences":
        sequences = list(dict.fromkeys(truth for *_, truth in sequence_evaluation()))
    else:
        sequences = [canonical_sequence(args.tasks)]
    if room.get("obs_type", "symbolic") != "symbolic" and not args.greedy_stages:
        raise UsageError("the lookahead needs symbolic observations: pass --greedy-stages")
    _warn_if_crowded(values, args.distractors + max(len(parse_sequence(t)) for t in sequences))
    report = evaluate_sequences(
        lambda stages: SequencePolicy(values, stages, lookahead=not args.greedy_stages),
        sequences, args.episodes, seed=args.seed, num_envs=args.envs,
        num_distractors=args.distractors, room_size=args.room_size, **room)
    if args.json:
        print(json.dumps(report))
        return
    acting = "greedy stages" if args.greedy_stages else "lookahead"
    _print_table(f"{args.policy} policy, {acting}, {args.distractors} distractor(s), "
                 f"{args.episodes} episodes per sequence, seed {args.seed}", report,
                 planner=True)
    print(f"steps over the exact planner's (solved episodes): "
          f"{report['mean_steps_over_planner']:.3f}")


def _print_table(title: str, report: dict, planner: bool = False) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    columns = [("task", "left"), ("success", "right"), ("mean steps", "right")]
    for column, justify in columns + [("planner steps", "right")] * planner:
        table.add_column(column, justify=justify)
    for task, r in report["tasks"].items():
        table.add_row(task, f"{r['success']:.3f}", f"{r['mean_steps']:.2f}",
                      *([f"{r['planner_steps']:.2f}"] if planner else []))
    table.add_row("[bold]mean[/bold]", f"[bold]{report['mean_success']:.3f}[/bold]", "")
    Console().print(table)


def _load_translator(model: str):
    """A saved translator to read with: a phrase translator in numpy (no torch to import),
    any other design as it trains (its files checked once)."""
    from goalgebra.translators.reading import open_saved, reader_from

    opened = open_saved(model)
    reader = reader_from(*opened)
    if reader is not None:
        return reader
    from goalgebra.translators.models import translator_from

    return translator_from(*opened)[0]


def cmd_follow(args) -> None:
    if args.gif and not os.path.isdir(os.path.dirname(os.path.abspath(args.gif))):
        raise UsageError(f"cannot write {args.gif}: its folder does not exist")
    stages = _read_mission(args)
    values, room = _values(args)
    if len(stages) > 1:
        from goalgebra.core.env import PickUpSeqEnv
        from goalgebra.core.sequences import canonical_sequence
        from goalgebra.values.stages import SequencePolicy, act_out_sequence

        _warn_if_crowded(values, args.distractors + len(stages))
        env = PickUpSeqEnv(stages, num_distractors=args.distractors,
                           room_size=args.room_size, **room)
        policy = SequencePolicy(values, stages, lookahead=room.get("obs_type") != "rgb")
        episode = act_out_sequence(policy, env, args.seed, frames=bool(args.gif))
        expression = canonical_sequence(stages)
    else:
        from goalgebra.core.env import PickUpObjEnv
        from goalgebra.values.compose import ComposedPolicy, act_out

        _warn_if_crowded(values, args.distractors + 1)
        env = PickUpObjEnv(task=stages[0], num_distractors=args.distractors,
                           room_size=args.room_size, **room)
        episode = act_out(ComposedPolicy(values, stages[0]), env, args.seed,
                          frames=bool(args.gif))
        expression = canonical(stages[0])
    picked = "nothing" if episode["goal"] < 0 else goal_name(episode["goal"])
    print(f"mission:    {args.mission}\nexpression: {expression}\n"
          f"room:       {episode['mission']}\nresult:     "
          f"{'success' if episode['success'] else 'failure'} in {episode['steps']} steps "
          f"(picked up {picked}{' last' if len(stages) > 1 else ''})")
    if len(stages) > 1:
        plan = episode["planner_steps"]
        print(f"stages:     {episode['stages_done']} of {len(stages)} done"
              + (f"; the exact planner needs {plan:.0f} steps" if plan is not None else ""))
    if args.gif:
        storage.write_gif(args.gif, episode["frames"])
        print(f"gif:        {args.gif}")


def _read_mission(args) -> tuple:
    """The stages follow acts on (one for a mission not in time): each read by the mission
    grammar, or by the translator (refusing what it cannot read)."""
    from goalgebra.core.sequences import split_stages

    missions = split_stages(args.mission)
    if args.grammar_parser:
        return tuple(satisfiable(parse_mission(m)) for m in missions)
    model = args.model or DEFAULT_TRANSLATOR
    if not os.path.exists(model):
        raise UsageError(f"no translator in {model}: make one with `goalgebra reproduce` "
                         "or `goalgebra finetune`, or pass --model DIR or --grammar-parser")
    translator = _load_translator(model)
    stages = []
    for mission in missions:
        translator.check_readable(mission)
        text, prob = translator.translate(mission)
        where = f" ({mission})" if len(missions) > 1 else ""
        print(f"translated: {text} (probability {prob:.3f}){where}")
        stages.append(satisfiable(parse(text)))
    return tuple(stages)


def cmd_train_values(args) -> None:
    from goalgebra.options import overrides
    from goalgebra.values.dqn import DQNConfig, make_config
    from goalgebra.values.dqn_run import train

    given = overrides(args, DQNConfig)
    config = _on_device(make_config(given.pop("preset", "default"), **given))
    train(config, args.run, resume=args.resume, progress=not args.quiet, log=_quiet(args))
    print(f"run saved in {args.run}")


def cmd_table(args) -> None:
    if args.which == "serial":
        from goalgebra.experiments.report import headline_table

        print(headline_table(args.runs, csv_path=args.csv))
        return
    from goalgebra.experiments.report import primitives_table

    print(primitives_table(args.runs, args.episodes, args.seed, csv_path=args.csv))


def cmd_finetune(args) -> None:
    from goalgebra.translators.finetune import finetune_and_save

    config = _serial_config(args)
    truth_of(args.mission)  # a mission the grammar cannot read is refused before any loading
    result = finetune_and_save(config.translator, config.finetune, args.mission,
                               _values(args)[0], args.out, args.from_, log=_quiet(args))
    state = "solved" if result["solved"] else "not solved"
    print(f"{state} in {result['steps']} steps ({result['samples']} samples): "
          f"'{result['checks'][-1]['greedy']}' for '{args.mission}'")
    print(f"translator saved in {args.out}")


def cmd_serial(args) -> None:
    from goalgebra.experiments.serial import run_serial

    records = run_serial(_serial_config(args), args.out, _values_spec(args), log=_quiet(args),
                         save_models=args.save_models, executor=args.executor,
                         workers=args.workers if args.executor != "inline" else 1,
                         address=args.address)
    summary = storage.read_json(os.path.join(args.out, "summary.json"))
    keys = ("trials", "mean_steps_per_task", "task2_reduction", "last_reduction",
            "solved_at_zero_after_third", "zero_shot_final", "unsolved")
    print(json.dumps({k: summary[k] for k in keys}))
    print(f"{len(records)} trials, results.csv, summary and config in {args.out}")


def cmd_reproduce(args) -> None:
    from goalgebra.experiments.reproduce import PRESETS, reproduce
    from goalgebra.options import with_overrides

    config = with_overrides(PRESETS[args.preset], args)
    report = reproduce(config, args.out, executor=args.executor, workers=args.workers,
                       address=args.address, log=_quiet(args), time_limit=args.time_limit)
    print(f"report in {report}; figures in {os.path.join(args.out, 'figures')}")


def cmd_pretrain(args) -> None:
    from goalgebra.options import overrides
    from goalgebra.translators.models import minilm_encoder_decoder
    from goalgebra.translators.pretrain import make_config, pretrain

    given = overrides(args, type(make_config()))
    given.pop("objective", None)  # the preset named by --objective holds it
    config = make_config(args.objective, **given)
    model, tokenizer = minilm_encoder_decoder(pretrained=True, seed=config.seed)
    meta = pretrain(config, args.out, model, tokenizer, log=_quiet(args))
    corpus = meta["corpus"]
    print(f"pretrained ({config.objective}) for {meta['step']:,} steps in "
          f"{meta['seconds'] / 60:.1f} min on {corpus['sentences']:,} sentences "
          f"({corpus['words']:,} words); saved in {args.out}")


def cmd_control(args) -> None:
    from goalgebra.experiments.control import ControlConfig, run_control
    from goalgebra.options import overrides

    config = ControlConfig(**overrides(args, ControlConfig))
    path = run_control(config, args.out, _values_spec(args), executor=args.executor,
                       workers=args.workers if args.executor != "inline" else 1,
                       log=_quiet(args))
    with open(path, encoding="utf-8") as table:
        print(table.read().rstrip())
    print(f"table in {path}; arms' trials in {args.out}")


def cmd_baseline(args) -> None:
    from goalgebra.experiments.baseline import PRESETS, BaselineConfig, run_baseline
    from goalgebra.experiments.records import summarize
    from goalgebra.options import from_preset, overrides

    config = _on_device(from_preset(PRESETS, args.preset, **overrides(args, BaselineConfig)))
    records = run_baseline(config, args.out, _quiet(args), args.executor,
                           args.workers if args.executor != "inline" else 1, args.address)
    summary = summarize(records)
    print(json.dumps({k: summary[k] for k in ("trials", "mean_steps_per_task", "unsolved",
                                              "zero_shot_final")}))
    print(f"trials, results.csv and config in {args.out}")


def cmd_plot(args) -> None:
    from goalgebra.experiments.plots import is_reproduce_folder, plot_serial
    from goalgebra.experiments.reproduce import write_outputs

    if len(args.runs) == 1 and is_reproduce_folder(args.runs[0]):
        report = write_outputs(args.runs[0])
        print(f"figures in {os.path.join(args.runs[0], 'figures')} (PNG, PDF and the numbers "
              f"behind each as CSV), the table and {report} redrawn from the run's files")
        return
    plot_serial(args.runs, args.out)
    print(f"figure in {args.out}, its numbers in {os.path.splitext(args.out)[0]}.csv")


def cmd_translate(args) -> None:
    from goalgebra.core.sequences import split_stages

    missions = split_stages(args.mission)  # one, unless the mission is in time
    translator = _load_translator(args.model)
    texts, prob = [], 1.0
    for mission in missions:
        translator.check_readable(mission)
        text, p = translator.translate(mission)
        texts.append(text if len(missions) == 1 else canonical(text))
        prob *= p
    print(f"{' then '.join(texts)}\t{prob:.4f}")


# --- the parser ------------------------------------------------------------------------------


def _serial_options(p: argparse.ArgumentParser) -> None:
    from goalgebra.experiments.serial import PRESETS, SerialConfig
    from goalgebra.options import add_options
    from goalgebra.translators.finetune import FinetuneConfig

    p.description = ("The paper's transfer experiment: a fresh translator per trial learns the "
                     "18 missions in a shuffled order.")
    _preset_option(p)
    _translator_options(p, PRESETS["best"])
    add_options(p, FinetuneConfig, PRESETS["best"].finetune, skip=("seed",))
    add_options(p, SerialConfig, PRESETS["best"])
    _value_options(p)
    _executor_options(p)
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the trials")
    p.add_argument("--save-models", action="store_true",
                   help="keep each trial's final translator in OUT/trial-K")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(command_fn=cmd_serial)


def _reproduce_options(p: argparse.ArgumentParser) -> None:
    from goalgebra.experiments.reproduce import PRESETS, ReproduceConfig
    from goalgebra.options import add_options

    p.description = ("quick (the default): the paper's effects with fewer trials, about 10 "
                     "minutes on 2 cores; paper: everything, 10 trials a setting, hours. "
                     "Resumes where it stopped.")
    p.add_argument("--preset", default="quick", choices=list(PRESETS),
                   help="quick or paper (default: quick)")
    add_options(p, ReproduceConfig, PRESETS["quick"],
                skip=("preset", "inits", "feedbacks", "control_feedbacks", "distractors"))
    _executor_options(p)
    p.add_argument("--out", default=os.path.join("runs", "reproduce"), metavar="DIR",
                   help="folder for everything (default: runs/reproduce)")
    p.add_argument("--time-limit", type=duration, metavar="T",
                   help="wall time of this run (5400, 90m, 2.5h): no job starts that its "
                        "estimated cost says would end after it; the report then holds what "
                        "is finished, and the same command goes on (default: none)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(command_fn=cmd_reproduce)


def _pretrain_options(p: argparse.ArgumentParser) -> None:
    from goalgebra.options import add_options
    from goalgebra.translators.pretrain import OBJECTIVES, PretrainConfig

    p.description = ("Pretrain the encoder-decoder (MiniLM in both halves) on English "
                     "docstrings of installed packages, as T5 or BART, for seq2seq's "
                     "--pretraining. Resumes where it stopped.")
    p.add_argument("--objective", default="denoise", choices=OBJECTIVES,
                   help="denoise: BART's text infilling, the whole sentence back (measured "
                        "best); span: T5's span corruption (default: denoise; each has its "
                        "preset)")
    add_options(p, PretrainConfig, skip=("objective",))
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the checkpoint")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(command_fn=cmd_pretrain)


def _control_options(p: argparse.ArgumentParser) -> None:
    from goalgebra.experiments.control import ControlConfig
    from goalgebra.options import add_options

    p.description = ("The faithful control study: the paper's encoder-decoder, fine-tuned as "
                     "the paper does, in arms of pretraining x update x feedback. Resumes "
                     "where it stopped.")
    add_options(p, ControlConfig)
    _value_options(p)
    _executor_options(p)
    p.add_argument("--out", default=os.path.join("runs", "control"), metavar="DIR",
                   help="folder for the arms (default: runs/control)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(command_fn=cmd_control)


def _baseline_options(p: argparse.ArgumentParser) -> None:
    from goalgebra.experiments.baseline import BaselineConfig
    from goalgebra.options import add_options

    p.add_argument("--preset", default="default", choices=["default", "paper"],
                   help="default: the symbolic room on a CPU; paper: 84 x 84 RGB and the "
                        "Nature-CNN trunk, for a GPU (default: default)")
    add_options(p, BaselineConfig, skip=("preset",))
    _executor_options(p)
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the trials")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(command_fn=cmd_baseline)


def _finetune_options(p: argparse.ArgumentParser) -> None:
    from goalgebra.experiments.serial import PRESETS
    from goalgebra.options import add_options
    from goalgebra.translators.finetune import FinetuneConfig

    p.add_argument("--mission", required=True, help="a mission in BabyAI's words")
    _preset_option(p, default="extended")  # a translator for follow: the whole language
    _translator_options(p, PRESETS["extended"])
    add_options(p, FinetuneConfig, PRESETS["extended"].finetune)
    _value_options(p)
    p.add_argument("--from", dest="from_", metavar="MODEL_DIR",
                   help="continue from an earlier fine-tuned translator (tasks in series)")
    p.add_argument("--out", default=DEFAULT_TRANSLATOR, metavar="DIR",
                   help=f"folder for the translator (default: {DEFAULT_TRANSLATOR}, which "
                        "follow uses)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(command_fn=cmd_finetune)


def _train_values_options(p: argparse.ArgumentParser) -> None:
    from goalgebra.options import add_options
    from goalgebra.values.dqn import DQNConfig

    p.add_argument("--run", metavar="DIR", required=True, help="folder for checkpoints, metrics")
    add_options(p, DQNConfig)
    p.add_argument("--resume", action="store_true", help="continue DIR from its last checkpoint")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(command_fn=cmd_train_values)


def _evaluate_options(p: argparse.ArgumentParser) -> None:
    _value_options(p)
    p.add_argument("--tasks", default="conjunctions",
                   help=f"{', '.join(TASK_SETS)}, sequences (the missions in time), or one "
                        "expression or sequence ('... then ...') (default: conjunctions)")
    p.add_argument("--greedy-stages", action="store_true",
                   help="sequences: act greedily on each stage, no lookahead")
    _room_options(p, episodes=200)
    from goalgebra.core.rollout import ROOMS

    p.add_argument("--envs", type=_positive, default=ROOMS,
                   help=f"rooms stepped together (default: {ROOMS})")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(command_fn=cmd_evaluate)


def _table_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("which", choices=["primitives", "serial"],
                   help="primitives: Appendix A from train-values runs; serial: the headline "
                        "transfer table from serial run folders")
    p.add_argument("--runs", nargs="+", required=True, metavar="DIR", help="run folders")
    p.add_argument("--episodes", type=_positive, default=100,
                   help="primitives: episodes per task (default: 100)")
    p.add_argument("--seed", type=_count, default=0, help="random seed (default: 0)")
    p.add_argument("--csv", metavar="FILE", help="also write the table as CSV")
    p.set_defaults(command_fn=cmd_table)


def _parse_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("expression", help="e.g. 'pickup_ball and not pickup_red', or stages "
                                      "joined by 'then'")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(command_fn=cmd_parse)


def _follow_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("mission", help="e.g. 'pick up the red ball'")
    p.add_argument("--model", metavar="DIR", help="a fine-tuned translator (default: "
                   f"{DEFAULT_TRANSLATOR})")
    p.add_argument("--grammar-parser", action="store_true",
                   help="read the mission with the mission grammar instead of a translator")
    _value_options(p)
    _room_options(p)
    p.add_argument("--gif", metavar="FILE", help="save the episode as an animated GIF")
    p.set_defaults(command_fn=cmd_follow)


def _translate_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("mission", help="e.g. 'pick up the red ball'")
    p.add_argument("--model", default=DEFAULT_TRANSLATOR, metavar="DIR",
                   help=f"a fine-tuned translator (default: {DEFAULT_TRANSLATOR})")
    p.set_defaults(command_fn=cmd_translate)


def _plot_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("runs", nargs="+", metavar="RUN_DIR",
                   help="serial run folders, or one reproduce folder (its figures, table and "
                        "REPORT.md redrawn)")
    p.add_argument("--out", default="serial.png", metavar="FILE",
                   help="the figure, PNG or PDF (default: serial.png)")
    p.set_defaults(command_fn=cmd_plot)


COMMANDS = {
    "reproduce": ("the paper's experiments end to end: values, the grid of tasks in series, "
                  "figures, table, REPORT.md", _reproduce_options),
    "parse": ("canonical form, goal set and mission of an expression", _parse_options),
    "follow": ("read a mission and act on it with the composed policy", _follow_options),
    "translate": ("the greedy expression of a mission and its probability", _translate_options),
    "finetune": ("fine-tune a translator on a mission with RL", _finetune_options),
    "serial": ("the 18 tasks learned in series: steps and zero-shot", _serial_options),
    "baseline": ("the non-compositional baseline (a mission-conditioned DQN) learning the 18 "
                 "tasks in series", _baseline_options),
    "plot": ("figures of serial runs (zero-shot, steps per task), or a reproduce folder's "
             "figures, table and REPORT.md redrawn from its files", _plot_options),
    "control": ("the faithful control study: does pretraining carry transfer in the paper's "
                "model class", _control_options),
    "pretrain": ("pretrain the encoder-decoder on English text (T5's or BART's objective)",
                 _pretrain_options),
    "train-values": ("learn the 11 value functions with deep Q-learning", _train_values_options),
    "evaluate": ("success of composed policies over a set of tasks", _evaluate_options),
    "table": ("the paper's tables from runs", _table_options),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The command line; with ``command``, only that command's options are built ("": none),
    so that ``parse`` or ``follow`` does not import the training code other commands' options
    come from."""
    parser = _Parser(prog="goalgebra", description=__doc__,
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, (text, add) in COMMANDS.items():
        p = sub.add_parser(name, help=text)
        if command in (None, name):
            add(p)
    return parser


# glibc returns a freed block of over 32 MB (its largest dynamic mmap threshold) to the
# system at once, so the next one is zero-filled page by page: a [30522, 384] gradient of the
# encoder-decoder's word embeddings is 47 MB, and those page faults were a third of a control
# step (bench_control_step.py). Blocks up to 256 MB are kept for reuse instead.
KEPT_BLOCK_BYTES, KEPT_TOP_BYTES = 256 << 20, 512 << 20


def keep_freed_memory() -> None:
    """Have glibc keep freed blocks up to ``KEPT_BLOCK_BYTES`` for reuse, in this process
    (mallopt) and in the processes it starts (their environment); glibc's own variables,
    where set, are kept. Nothing where the C library is not glibc."""
    settings = {"MALLOC_MMAP_THRESHOLD_": (-3, KEPT_BLOCK_BYTES),  # mallopt's M_MMAP_THRESHOLD
                "MALLOC_TRIM_THRESHOLD_": (-1, KEPT_TOP_BYTES)}  # and M_TRIM_THRESHOLD
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        for name, (option, default) in settings.items():
            value = int(os.environ.setdefault(name, str(default)))
            libc.mallopt(option, value)
    except (OSError, AttributeError, ValueError):  # not glibc, or a value it would not read
        pass


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    keep_freed_memory()
    try:
        # only the command given has its options built ("": none, for the top-level help)
        args = build_parser(argv[0] if argv and argv[0] in COMMANDS else "").parse_args(argv)
        args.command_fn(args)
    except (UsageError, AlgebraError, ValueError, CheckpointError,
            OSError) as error:
        message = str(error).splitlines()[0] if str(error).strip() else type(error).__name__
        print(f"goalgebra: error: {message[:300]}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("goalgebra: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
