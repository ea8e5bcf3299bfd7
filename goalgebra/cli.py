"""The ``goalgebra`` command."""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import asdict

from goalgebra.algebra import (
    TASK_SETS,
    AlgebraError,
    canonical,
    describe,
    goal_indices,
    goal_name,
    normal_form,
    parse,
    parse_mission,
    satisfiable,
)
from goalgebra.dqn import CheckpointError  # noqa: E402  (cheap: no model is built)
from goalgebra.experiments import DESIGNS  # noqa: E402  (the same: tens of ms)
from goalgebra.translator import FROZEN  # noqa: E402


class UsageError(Exception):
    """Bad input on the command line: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, not argparse's usage block
        raise UsageError(message)


def _at_least(minimum: int):
    """An argparse type: a whole number no smaller than ``minimum``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{text!r} must be at least {minimum}")
        return value
    return parse


_positive, _count = _at_least(1), _at_least(0)


def _tasks(spec: str) -> tuple[str, ...]:
    if spec in TASK_SETS:
        return TASK_SETS[spec]
    return (canonical(satisfiable(spec)),)


def _values(args):
    """The value functions named by --policy (and --run), and the observation they read."""
    if args.policy == "exact":
        from goalgebra.exact import ExactValues

        return ExactValues(), {}
    if not getattr(args, "run", None):
        raise UsageError("--policy learned needs --run DIR")
    from goalgebra.dqn import LearnedValues, load_run

    config, learners, _, _ = load_run(args.run)
    return LearnedValues(learners, config.device), {"obs_type": config.obs_type,
                                                    "room_size": config.room_size}


def cmd_parse(args) -> None:
    expr = parse(args.expression)
    goals = goal_indices(expr)
    report = {"canonical": canonical(expr), "normal_form": str(normal_form(expr)),
              "goals": [goal_name(g) for g in goals], "mission": describe(expr)}
    if args.json:
        print(json.dumps(report))
        return
    print(f"canonical:   {report['canonical']}")
    print(f"normal form: {report['normal_form']}")
    print(f"mission:     {report['mission']}")
    print(f"goals ({len(goals)}): {', '.join(report['goals'])}")


def cmd_evaluate(args) -> None:
    from goalgebra.rollout import evaluate
    from goalgebra.values import ComposedPolicy

    tasks = _tasks(args.tasks)
    values, room = _values(args)
    report = evaluate(lambda task: ComposedPolicy(values, task), tasks, args.episodes,
                      seed=args.seed, num_envs=args.envs, num_distractors=args.distractors,
                      **{"room_size": args.room_size, **room})
    if args.json:
        print(json.dumps(report))
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{args.policy} policy, {args.distractors} distractor(s), "
                        f"{args.episodes} episodes per task, seed {args.seed}")
    table.add_column("task")
    table.add_column("success", justify="right")
    table.add_column("mean steps", justify="right")
    for task, r in report["tasks"].items():
        table.add_row(task, f"{r['success']:.3f}", f"{r['mean_steps']:.2f}")
    table.add_row("[bold]mean[/bold]", f"[bold]{report['mean_success']:.3f}[/bold]", "")
    Console().print(table)


def cmd_follow(args) -> None:
    import imageio.v2 as imageio
    import numpy as np

    from goalgebra.env import PickUpObjEnv

    if args.model:
        translator, _ = _translator(args.model)
        text, prob = translator.translate(args.mission)
        print(f"translated: {text} (probability {prob:.3f})")
        expr = satisfiable(parse(text))
    else:
        expr = satisfiable(parse_mission(args.mission))
    if args.gif and not os.path.isdir(os.path.dirname(os.path.abspath(args.gif))):
        raise UsageError(f"cannot write {args.gif}: its folder does not exist")
    from goalgebra.values import ComposedPolicy

    values, room = _values(args)
    policy = ComposedPolicy(values, expr)
    env = PickUpObjEnv(task=expr, num_distractors=args.distractors,
                       **{"room_size": args.room_size, **room})
    obs, info = env.reset(seed=args.seed)
    print(f"mission:    {args.mission}")
    print(f"expression: {canonical(expr)}")
    print(f"room:       {info['mission']}")
    frames = [env.get_frame(highlight=False, tile_size=32)] if args.gif else []
    steps, done = 0, False
    while not done:
        action = int(policy(obs[None], info["goals_present"][None])[0])
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
        done = terminated or truncated
        if args.gif:
            frames.append(env.get_frame(highlight=False, tile_size=32))
    picked = "nothing" if info["goal"] < 0 else goal_name(info["goal"])
    print(f"result:     {'success' if info['success'] else 'failure'} in {steps} steps "
          f"(picked up {picked})")
    if args.gif:
        try:
            imageio.mimsave(args.gif, [np.asarray(f) for f in frames], duration=0.3, loop=0)
        except OSError as error:
            raise UsageError(f"cannot write {args.gif}: {error.strerror or error}") from None
        print(f"gif:        {args.gif}")


def cmd_train_values(args) -> None:
    from goalgebra.dqn import make_config, train

    overrides = {"num_distractors": args.distractors, "seed": args.seed, "device": args.device}
    if args.max_steps is not None:
        overrides["max_steps"] = args.max_steps
    for item in args.set or []:
        key, sep, value = item.partition("=")
        if not sep:
            raise UsageError(f"--set takes KEY=VALUE, not {item!r}")
        overrides[key] = _setting(key, value)
    if args.device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise UsageError("--device cuda: no CUDA device is available here")
    config = make_config(args.preset, **overrides)
    train(config, args.run, resume=args.resume, progress=not args.quiet,
          log=(lambda _: None) if args.quiet else print)
    print(f"run saved in {args.run}")


def _setting(key: str, value: str):
    import dataclasses

    from goalgebra.dqn import DQNConfig

    kinds = {f.name: f.type for f in dataclasses.fields(DQNConfig)}
    if key not in kinds:
        raise UsageError(f"unknown setting {key!r}")
    kind = kinds[key]
    try:
        if kind in ("int", int):
            return int(value)
        if kind in ("float", float):
            return float(value)
        if kind in ("bool", bool):
            if value.lower() not in ("true", "false", "1", "0"):
                raise ValueError
            return value.lower() in ("true", "1")
        if kind.startswith("list"):
            return value.split(",")
    except ValueError:
        raise UsageError(f"setting {key!r} cannot be {value!r}") from None
    return value


def cmd_table(args) -> None:
    import csv
    import statistics

    from goalgebra.algebra import PRIMITIVES
    from goalgebra.dqn import LearnedValues, load_run
    from goalgebra.paper import APPENDIX_A
    from goalgebra.rollout import evaluate
    from goalgebra.values import ComposedPolicy

    per_task: dict[str, list[float]] = {p: [] for p in PRIMITIVES}
    for run in args.runs:
        config, learners, _, _ = load_run(run)
        values = LearnedValues(learners, config.device)
        report = evaluate(lambda task, v=values: ComposedPolicy(v, task), PRIMITIVES,
                          args.episodes, seed=args.seed, **config.room())
        for task, result in report["tasks"].items():
            per_task[task].append(result["success"])
    rows = []
    for task, values_ in per_task.items():
        std = statistics.stdev(values_) if len(values_) > 1 else 0.0
        rows.append((task, statistics.mean(values_), std, *APPENDIX_A[task]))
    print(f"| task primitive | success ({len(args.runs)} runs, {args.episodes} episodes) "
          "| paper (10 runs) |")
    print("|---|---:|---:|")
    for task, mean, std, paper_mean, paper_std in rows:
        print(f"| {task} | {mean:.3f} ± {std:.3f} | {paper_mean:.3f} ± {paper_std:.3f} |")
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["task", "success_mean", "success_std", "runs", "episodes",
                             "paper_mean", "paper_std"])
            for task, mean, std, paper_mean, paper_std in rows:
                writer.writerow([task, f"{mean:.4f}", f"{std:.4f}", len(args.runs),
                                 args.episodes, paper_mean, paper_std])


def _translator(model: str):
    from goalgebra.finetune import load_translator
    from goalgebra.translator import Translator, load_seq2seq

    if model == "minilm":
        return Translator(*load_seq2seq("minilm"), well_formed=True), {"model": "minilm"}
    return load_translator(model)


def cmd_finetune(args) -> None:
    import torch

    from goalgebra.finetune import (
        FinetuneConfig,
        finetune,
        load_translator,
        make_optimizer,
        save_translator,
        truth_of,
    )
    from goalgebra.translator import Translator, load_seq2seq

    truth = truth_of(args.mission)
    if os.path.exists(os.path.join(args.out, "translator.json")) and args.out != args.from_:
        raise UsageError(f"{args.out} already holds a translator; choose another --out")
    config = FinetuneConfig(feedback=args.feedback, update=args.update, seed=args.seed,
                            max_steps=args.max_steps, check_every=args.check_every,
                            solved_by=args.solved_by, num_distractors=args.distractors,
                            frozen=args.frozen)
    torch.manual_seed(args.seed)
    if args.design != "seq2seq" and (args.update == "paper" or args.model != "minilm"):
        raise UsageError(f"--design {args.design} is the pointer translator: it takes neither "
                         "--update paper nor --model")
    if args.from_:
        translator, source = load_translator(args.from_)
    elif args.design == "seq2seq":
        model, tokenizer = load_seq2seq(args.model, args.init)
        translator = Translator(model, tokenizer, args.grammar,
                                well_formed=args.update == "default")
        source = {"model": args.model, "init": args.init, "history": []}
    else:
        from goalgebra.experiments import make_translator

        translator = make_translator(args.design, args.init, args.grammar)
        source = {"init": args.init, "history": []}
    values, _ = _values(args)
    result = finetune(translator, make_optimizer(translator, config), args.mission, truth,
                      values, config, log=(lambda _: None) if args.quiet else print)
    state = "solved" if result["solved"] else "not solved"
    print(f"{state} in {result['steps']} steps ({result['samples']} samples): "
          f"'{result['checks'][-1]['greedy']}' for '{args.mission}'")
    source.setdefault("history", []).append({"mission": args.mission, "truth": truth,
                                             **{k: result[k] for k in ("solved", "steps",
                                                                       "samples")}})
    save_translator(translator, args.out, source)
    print(f"translator saved in {args.out}")


def cmd_serial(args) -> None:
    import torch

    from goalgebra.experiments import SerialConfig, load_trials, run_serial, summarize
    from goalgebra.finetune import FinetuneConfig

    if args.design == "seq2seq" and (args.distinct or args.end_prior is not None
                                     or args.query_gain != 1.0 or args.coverage):
        raise UsageError("--distinct, --end-prior, --coverage and --query-gain are options of "
                         "the pointer designs (copy, mix), not of seq2seq")
    torch.set_num_threads(args.threads)
    tune = FinetuneConfig(feedback=args.feedback, solved_by=args.solved_by,
                          check_episodes=0 if args.solved_by == "equivalence" else 100,
                          check_every=args.check_every, max_steps=args.max_steps,
                          on_equal=args.on_equal, lr=args.lr, entropy_bonus=args.entropy_bonus,
                          num_distractors=args.distractors, frozen=args.frozen)
    config = SerialConfig(design=args.design, init=args.init, trials=args.trials,
                          tasks=args.tasks, grammar=args.grammar,
                          extended_tasks=args.extended_tasks, rehearsal=args.rehearsal,
                          seed=args.seed,
                          repeat_prior=args.repeat_prior, query_gain=args.query_gain,
                          distinct=args.distinct, end_prior=args.end_prior,
                          coverage=args.coverage, finetune=tune)
    old = os.path.join(args.out, "config.json")
    if os.path.exists(old) and load_trials(args.out):
        with open(old) as f:
            if json.load(f) != json.loads(json.dumps(asdict(config))):
                raise UsageError(f"{args.out} holds trials of another configuration; "
                                 "choose another --out")
    values, _ = _values(args)
    records = run_serial(config, args.out, values, log=(lambda _: None) if args.quiet else print,
                         save_models=args.save_models)
    summary = summarize(records)
    with open(os.path.join(args.out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2)
    print(json.dumps({k: summary[k] for k in ("trials", "mean_steps_per_task", "task2_reduction",
                                              "last_reduction", "solved_at_zero_after_third",
                                              "zero_shot_final", "unsolved")}))
    print(f"trials, summary and config in {args.out}")


def cmd_plot(args) -> None:
    from goalgebra.plots import plot_serial

    plot_serial(args.runs, args.out)
    print(f"figure in {args.out}, its numbers in {os.path.splitext(args.out)[0]}.csv")


def cmd_translate(args) -> None:
    translator, _ = _translator(args.model)
    text, prob = translator.translate(args.mission)
    print(f"{text}\t{prob:.4f}")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="goalgebra", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("serial", help="the 18 tasks learned in series: steps and zero-shot")
    p.add_argument("--design", default="copy", choices=DESIGNS)
    p.add_argument("--init", default="pretrained", choices=["pretrained", "random"])
    p.add_argument("--feedback", default="logic", choices=["logic", "env"])
    p.add_argument("--policy", default="exact", choices=["exact", "learned"])
    p.add_argument("--run", metavar="DIR", help="the value functions of --policy learned")
    p.add_argument("--trials", type=_positive, default=5)
    p.add_argument("--tasks", type=_count, default=18, help="conjunctions in the series")
    p.add_argument("--grammar", default="conjunctive", choices=["conjunctive", "extended"],
                   help="extended: then learn --extended-tasks of the extended missions and "
                        "read the others zero-shot")
    p.add_argument("--extended-tasks", type=_count, default=5)
    p.add_argument("--rehearsal", action="store_true",
                   help="each step also trains on one earlier task of the series")
    p.add_argument("--seed", type=_count, default=0)
    p.add_argument("--max-steps", type=_positive, default=200, help="per task")
    p.add_argument("--check-every", type=_positive, default=1)
    p.add_argument("--solved-by", default="equivalence", choices=["rollouts", "equivalence"])
    p.add_argument("--on-equal", default="entropy", choices=["skip", "entropy"])
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--entropy-bonus", type=float, default=0.05)
    p.add_argument("--repeat-prior", type=float, default=10.0)
    p.add_argument("--frozen", default=None, choices=FROZEN,
                   help="parameters kept as initialised (default: the design's; encoder)")
    p.add_argument("--query-gain", type=float, default=1.0,
                   help="pointer designs: initial scale of the attention query's weights")
    p.add_argument("--distinct", action="store_true",
                   help="pointer designs: decoding forbids a repeated operand (x and x)")
    p.add_argument("--end-prior", type=float, default=None, metavar="LOGIT",
                   help="pointer designs: start the operator head at zero with END this many "
                        "logits ahead (default: random head)")
    p.add_argument("--coverage", type=float, default=0.0, metavar="C",
                   help="pointer designs: lower the attention on words already read out as "
                        "operands by C times their match (default 0: off)")
    p.add_argument("--distractors", type=_count, default=1)
    p.add_argument("--threads", type=_positive, default=1)
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--save-models", action="store_true",
                   help="keep each trial's final translator in OUT/trial-K")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(command_fn=cmd_serial)

    p = sub.add_parser("plot", help="figures of serial runs: zero-shot and steps per task")
    p.add_argument("runs", nargs="+", metavar="RUN_DIR")
    p.add_argument("--out", default="serial.png", metavar="FILE")
    p.set_defaults(command_fn=cmd_plot)

    p = sub.add_parser("parse", help="canonical form, goal set and mission of an expression")
    p.add_argument("expression")
    p.add_argument("--json", action="store_true")
    p.set_defaults(command_fn=cmd_parse)

    p = sub.add_parser("evaluate", help="success of composed policies over a set of tasks")
    p.add_argument("--policy", default="exact", choices=["exact", "learned"])
    p.add_argument("--run", metavar="DIR", help="the run of --policy learned")
    p.add_argument("--tasks", default="conjunctions",
                   help=f"{', '.join(TASK_SETS)}, or one expression (default: conjunctions)")
    p.add_argument("--distractors", type=_count, default=1)
    p.add_argument("--episodes", type=_positive, default=200)
    p.add_argument("--seed", type=_count, default=0)
    p.add_argument("--room-size", type=_positive, default=7)
    p.add_argument("--envs", type=_positive, default=32, help="rooms stepped together")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(command_fn=cmd_evaluate)

    p = sub.add_parser("follow", help="act on a mission with the composed policy")
    p.add_argument("mission")
    p.add_argument("--policy", default="exact", choices=["exact", "learned"])
    p.add_argument("--run", metavar="DIR", help="the run of --policy learned")
    p.add_argument("--distractors", type=_count, default=1)
    p.add_argument("--room-size", type=_positive, default=7)
    p.add_argument("--seed", type=_count, default=0)
    p.add_argument("--gif", metavar="FILE", help="save the episode as an animated GIF")
    p.add_argument("--model", metavar="DIR", help="a fine-tuned translator (default: read the "
                   "mission with the mission grammar)")
    p.set_defaults(command_fn=cmd_follow)

    p = sub.add_parser("finetune", help="fine-tune the translator on a mission with RL")
    p.add_argument("--mission", required=True)
    p.add_argument("--feedback", default="logic", choices=["logic", "env"])
    p.add_argument("--update", default="default", choices=["default", "paper"])
    p.add_argument("--init", default="pretrained", choices=["pretrained", "random"])
    p.add_argument("--design", default="seq2seq", choices=DESIGNS,
                   help="the encoder-decoder, or the pointer translator's read (pointer.py)")
    p.add_argument("--model", default="minilm", help="minilm, or a Hugging Face name or folder")
    p.add_argument("--grammar", default="conjunctive", choices=["conjunctive", "extended"])
    p.add_argument("--policy", default="exact", choices=["exact", "learned"])
    p.add_argument("--run", metavar="DIR", help="the value functions of --policy learned")
    p.add_argument("--from", dest="from_", metavar="MODEL_DIR",
                   help="continue from an earlier fine-tuned translator (tasks in series)")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--seed", type=_count, default=0)
    p.add_argument("--max-steps", type=_positive, default=1000)
    p.add_argument("--check-every", type=_positive, default=10,
                   help="steps between solved checks (the paper: 100)")
    p.add_argument("--solved-by", default="rollouts", choices=["rollouts", "equivalence"])
    p.add_argument("--distractors", type=_count, default=1)
    p.add_argument("--frozen", default=None, choices=FROZEN,
                   help="parameters kept as initialised (default: encoder; with "
                        "--update paper: none)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(command_fn=cmd_finetune)

    p = sub.add_parser("translate", help="the greedy expression of a mission and its probability")
    p.add_argument("mission")
    p.add_argument("--model", required=True, metavar="DIR", help="a fine-tuned translator, or "
                   "minilm for the untrained one")
    p.set_defaults(command_fn=cmd_translate)

    p = sub.add_parser("train-values", help="learn the 11 value functions with deep Q-learning")
    p.add_argument("--run", metavar="DIR", required=True, help="folder for checkpoints, metrics")
    p.add_argument("--preset", default="default", choices=["default", "paper"])
    p.add_argument("--distractors", type=_count, default=1)
    p.add_argument("--seed", type=_count, default=0)
    p.add_argument("--max-steps", type=_positive, help="env steps, all value functions together")
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    p.add_argument("--resume", action="store_true", help="continue DIR from its last checkpoint")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a setting of the preset (see goalgebra.dqn.DQNConfig)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(command_fn=cmd_train_values)

    p = sub.add_parser("table", help="the paper's tables from runs")
    p.add_argument("which", choices=["primitives"])
    p.add_argument("--runs", nargs="+", required=True, metavar="DIR")
    p.add_argument("--episodes", type=_positive, default=100)
    p.add_argument("--seed", type=_count, default=0)
    p.add_argument("--csv", metavar="FILE", help="also write the table as CSV")
    p.set_defaults(command_fn=cmd_table)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        args.command_fn(args)
    except (UsageError, AlgebraError, ValueError, CheckpointError, OSError) as error:
        print(f"goalgebra: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("goalgebra: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
