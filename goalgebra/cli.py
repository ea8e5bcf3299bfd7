"""The ``goalgebra`` command."""

from __future__ import annotations

import argparse
import json
import os
import sys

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


class UsageError(Exception):
    """Bad input on the command line: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, not argparse's usage block
        raise UsageError(message)


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be at least 1")
    return value


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must not be negative")
    return value


def _tasks(spec: str) -> tuple[str, ...]:
    if spec in TASK_SETS:
        return TASK_SETS[spec]
    return (canonical(satisfiable(spec)),)


def _exact_policy_for(rewards=None):
    from goalgebra.exact import ExactValues
    from goalgebra.values import ComposedPolicy

    values = ExactValues() if rewards is None else ExactValues(rewards)
    return lambda task: ComposedPolicy(values, task)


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

    tasks = _tasks(args.tasks)
    if args.policy != "exact":
        raise UsageError(f"policy {args.policy!r} is not available yet; use --policy exact")
    report = evaluate(_exact_policy_for(), tasks, args.episodes, seed=args.seed,
                      num_envs=args.envs, num_distractors=args.distractors,
                      room_size=args.room_size)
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

    expr = satisfiable(parse_mission(args.mission))
    if args.gif and not os.path.isdir(os.path.dirname(os.path.abspath(args.gif))):
        raise UsageError(f"cannot write {args.gif}: its folder does not exist")
    policy = _exact_policy_for()(expr)
    env = PickUpObjEnv(task=expr, num_distractors=args.distractors, room_size=args.room_size)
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


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="goalgebra", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("parse", help="canonical form, goal set and mission of an expression")
    p.add_argument("expression")
    p.add_argument("--json", action="store_true")
    p.set_defaults(run=cmd_parse)

    p = sub.add_parser("evaluate", help="success of composed policies over a set of tasks")
    p.add_argument("--policy", default="exact", choices=["exact", "learned"])
    p.add_argument("--tasks", default="conjunctions",
                   help=f"{', '.join(TASK_SETS)}, or one expression (default: conjunctions)")
    p.add_argument("--distractors", type=_count, default=1)
    p.add_argument("--episodes", type=_positive, default=200)
    p.add_argument("--seed", type=_count, default=0)
    p.add_argument("--room-size", type=_positive, default=7)
    p.add_argument("--envs", type=_positive, default=32, help="rooms stepped together")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=cmd_evaluate)

    p = sub.add_parser("follow", help="act on a mission with the composed policy")
    p.add_argument("mission")
    p.add_argument("--policy", default="exact", choices=["exact"])
    p.add_argument("--distractors", type=_count, default=1)
    p.add_argument("--room-size", type=_positive, default=7)
    p.add_argument("--seed", type=_count, default=0)
    p.add_argument("--gif", metavar="FILE", help="save the episode as an animated GIF")
    p.set_defaults(run=cmd_follow)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        args.run(args)
    except (UsageError, AlgebraError, ValueError) as error:
        print(f"goalgebra: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("goalgebra: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
