"""Composed-policy rollouts with learned values as a user runs them (``rollout.evaluate``: the
18 conjunctions, one task's composed policy each), this tree at several batch sizes side by
side with an older revision's own path.

    .venv/bin/python benchmarks/bench_evaluate.py --run runs/values-d1-s0 \
        [--compare 79ed854:32 601753a:1024] [--episodes 200] [--repeats 5] [--rooms 128 1024]
    .venv/bin/python benchmarks/bench_evaluate.py --run runs/values-d1-s0 --reward --stages

79ed854 is the code of 2026-12-18, the day issue 35 measured rollouts at 1.0-1.4x minigrid:
its rooms were minigrid-built, one task at a time (``REV:ROOMS``: a revision and its batch). An
older revision reads a copy of the run folder whose configs lack the settings added since
(``ADDED_SINCE``); its weights are the same file. Every case runs in its own process on one
core, the cases alternating within each repeat, each over new rooms (seeds differ by repeat);
prints env steps per second (median), the success and the ratios against the first revision.

With ``--reward``, each case times a 50-rollout env reward instead (``feedback.env_reward`` of
the true reading of "pick up the red ball", learned values, a batch of 50 rooms, each reward
over new rooms, as a control step with env feedback scores a reading alone): ms a reward
(median of the repeats, each the mean of ``--rewards`` rewards) and its mean.

With ``--stages`` (this tree alone), where that time goes: timers around the package's stages
(drawing, resetting and stepping rooms, the value functions, their network and its first
layer, composing, the greedy max, the no-op mask), the outermost call of each timed, summed
over the repeats' rewards (or evaluations) and given per reward (or per evaluation).
"""

from __future__ import annotations

import argparse
import collections
import functools
import gc
import glob
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
ADDED_SINCE = ("extra_distractors", "action_gap", "mask_noops")  # settings 79ed854 lacks


TRUTH = "pickup_red and pickup_ball"


STAGES = (  # (module, owner or None for a function, attribute, name), nested as listed
    ("goalgebra.core.rollout", "RoomBatch", "run_jobs", "all of it (RoomBatch.run_jobs)"),
    ("goalgebra.core.rollout", "RoomBatch", "draw_ahead", "drawing rooms"),
    ("goalgebra.core.rollout", "RoomBatch", "reset_room", "resetting rooms"),
    ("goalgebra.core.rollout", "RoomBatch", "step", "stepping rooms"),
    ("goalgebra.values.qnets", "LearnedValues", "__call__", "the value functions"),
    ("goalgebra.values.qnets", "SharedQNetwork", "values_at", "- their network (values_at)"),
    ("goalgebra.values.qnets", "SharedQNetwork", "_first_layer_in_walled_rooms",
     "- - its first layer"),
    ("goalgebra.values.compose", None, "compose", "composing"),
    ("goalgebra.values.compose", None, "greedy_actions", "the greedy max"),
    ("goalgebra.values.compose", None, "noop_actions", "the no-op mask"),
)


def time_stages(totals: collections.Counter) -> None:
    """Wrap each of ``STAGES`` where the package looks it up in a timer adding its seconds to
    ``totals`` (the outermost call only: ``compose`` recurses)."""
    import importlib

    def timer(name: str, f):
        depth = [0]

        @functools.wraps(f)
        def timed_call(*args, **kwargs):
            depth[0] += 1
            start = time.perf_counter()
            try:
                return f(*args, **kwargs)
            finally:
                depth[0] -= 1
                if depth[0] == 0:
                    totals[name] += time.perf_counter() - start
        return timed_call
    for module, owner, attribute, name in STAGES:
        where = importlib.import_module(module)
        where = getattr(where, owner) if owner else where
        setattr(where, attribute, timer(name, getattr(where, attribute)))


def child(run: str, episodes: int, rooms: int, seed: int, rewards: int = 0,
          stages: bool = False) -> None:
    import torch

    torch.set_num_threads(1)
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    try:
        from goalgebra.core.algebra import CONJUNCTIONS
        from goalgebra.core.rollout import evaluate
        from goalgebra.values.compose import ComposedPolicy
        from goalgebra.values.dqn_run import values_of
    except ImportError:  # a revision from before the package's modules moved (2026-12-19)
        from goalgebra.algebra import CONJUNCTIONS
        from goalgebra.dqn_run import values_of
        from goalgebra.rollout import evaluate

        from goalgebra.values import ComposedPolicy
    values = values_of(run)
    totals: collections.Counter = collections.Counter()
    if stages:
        time_stages(totals)
    gc.collect()  # from a settled heap: a full collection after the imports lands anywhere
    if rewards:
        from goalgebra.core.rollout import RoomBatch
        from goalgebra.translators.feedback import env_reward

        rooms = RoomBatch(50)
        env_reward(TRUTH, TRUTH, values, rooms, 50, seed=10**7 + seed)  # warm: tables, caches
        totals.clear()
        start = time.perf_counter()
        scores = [env_reward(TRUTH, TRUTH, values, rooms, 50, seed=seed * rewards + i)
                  for i in range(rewards)]
        ms = (time.perf_counter() - start) / rewards * 1000
        print(json.dumps({"ms": ms, "reward": sum(scores) / rewards,
                          "stages": {k: v / rewards * 1000 for k, v in totals.items()}}))
        return
    start = time.perf_counter()
    report = evaluate(lambda task: ComposedPolicy(values, task), CONJUNCTIONS, episodes,
                      seed=seed, num_envs=rooms)
    seconds = time.perf_counter() - start
    steps = sum(r["mean_steps"] * r["episodes"] for r in report["tasks"].values())
    print(json.dumps({"steps_per_s": steps / seconds, "success": report["mean_success"],
                      "s": seconds, "stages": dict(totals)}))


def old_run_folder(run: str, scratch: str) -> str:
    """A copy of ``run`` whose JSON files lack the settings added since the older revision."""
    copy = os.path.join(scratch, "run")
    if os.path.exists(copy):
        return copy
    shutil.copytree(run, copy)
    for path in glob.glob(os.path.join(copy, "**", "*.json"), recursive=True):
        with open(path) as f:
            data = json.load(f)

        def strip(x):
            if isinstance(x, dict):
                for key in ADDED_SINCE:
                    x.pop(key, None)
                for v in x.values():
                    strip(v)
        strip(data)
        with open(path, "w") as f:
            json.dump(data, f)
    return copy


def timed(tree: str, run: str, episodes: int, rooms: int, seed: int, rewards: int,
          stages: bool = False) -> dict:
    command = [sys.executable, os.path.join(HERE, "bench_evaluate.py"), "--child", "--run", run,
               "--episodes", str(episodes), "--rooms", str(rooms), "--seed", str(seed),
               *(["--reward", "--rewards", str(rewards)] if rewards else []),
               *(["--stages"] if stages else [])]
    env = {**os.environ, "PYTHONPATH": tree, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    out = subprocess.run(command, env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--run", required=True, help="a train-values folder (1 distractor)")
    parser.add_argument("--compare", metavar="REV:ROOMS", nargs="*", default=[],
                        help="older revisions to time beside, each at its batch size; the "
                             "ratios are against the first")
    parser.add_argument("--episodes", type=int, default=200, help="episodes a task")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--rooms", type=int, nargs="+", default=[128, 512, 1024],
                        help="this tree's batch sizes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--reward", action="store_true",
                        help="time a 50-rollout env reward instead of evaluate")
    parser.add_argument("--rewards", type=int, default=20, help="rewards a repeat (--reward)")
    parser.add_argument("--stages", action="store_true",
                        help="this tree alone: the time inside each stage of acting and "
                             "stepping (the first --rooms)")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    rewards = args.rewards if args.reward else 0
    if args.child:
        return child(args.run, args.episodes, args.rooms[0], args.seed, rewards, args.stages)
    if args.stages:
        return print_stages([timed(ROOT, args.run, args.episodes, 50 if rewards else
                                   args.rooms[0], args.seed + repeat, rewards, stages=True)
                             for repeat in range(args.repeats)], bool(rewards))
    cases = {"this tree, a 50-rollout env reward": (ROOT, args.run, 50)} if rewards else \
        {f"this tree, {n} rooms, tasks together": (ROOT, args.run, n) for n in args.rooms}
    with tempfile.TemporaryDirectory() as scratch:
        trees = []
        for k, spec in enumerate(args.compare):
            rev, _, rooms = spec.partition(":")
            trees.append(os.path.join(scratch, f"old-{k}"))
            subprocess.run(["git", "-C", ROOT, "worktree", "add", "--detach", trees[-1], rev],
                           check=True, capture_output=True)
            name = f"{rev}, a 50-rollout env reward" if rewards else f"{rev}, {rooms or 32} rooms"
            cases[name] = (trees[-1], old_run_folder(args.run, scratch), int(rooms or 32))
        try:
            results: dict[str, list[dict]] = {name: [] for name in cases}
            for repeat in range(args.repeats):
                for name, (tree, run, rooms) in cases.items():
                    results[name].append(timed(tree, run, args.episodes, rooms,
                                               args.seed + repeat, rewards))
        finally:
            for tree in trees:
                subprocess.run(["git", "-C", ROOT, "worktree", "remove", "--force", tree],
                               capture_output=True)
    medians = print_table(results, args.repeats, bool(rewards))
    if rewards:
        first, *older = medians
        for name in older:
            print(f"{first} against {name}: {medians[name] / medians[first]:.2f}x faster")
    elif args.compare:
        first = next(name for name in cases if not name.startswith("this tree"))
        for name, rate in medians.items():
            print(f"{name} / {first}: {rate / medians[first]:.2f}x")


def print_table(results: dict[str, list[dict]], repeats: int, rewards: bool) -> dict[str, float]:
    """The Markdown table of each case's median, min and max (env steps/s, or ms a reward)
    and its mean outcome; returns the medians."""
    key, unit, fmt, outcome = ("ms", "ms a reward", ".2f", "reward") if rewards else \
        ("steps_per_s", "env steps/s", ",.0f", "success")
    print(f"| case | {unit}, median of {repeats} | min | max | mean {outcome} |")
    print("|---|---:|---:|---:|---:|")
    medians = {}
    for name, runs in results.items():
        values = [r[key] for r in runs]
        medians[name] = statistics.median(values)
        mean = statistics.mean(r[outcome] for r in runs)
        print(f"| {name} | {medians[name]:{fmt}} | {min(values):{fmt}} | {max(values):{fmt}} | "
              f"{mean:.4f} |")
    return medians


def print_stages(runs: list[dict], rewards: bool) -> None:
    """The Markdown table of each stage's median time (ms a reward, or s an evaluation) and its
    share of the whole, over ``runs``."""
    unit, whole = ("ms a reward", "ms") if rewards else ("s an evaluation", "s")
    total = statistics.median(r[whole] for r in runs)
    print(f"| stage (outermost calls, timers on) | {unit}, median of {len(runs)} | share |")
    print("|---|---:|---:|")
    print(f"| the whole, timed outside | {total:.3f} | 100% |")
    for *_, name in STAGES:
        t = statistics.median(r["stages"].get(name, 0.0) for r in runs)
        print(f"| {name} | {t:.3f} | {t / total:.0%} |")


if __name__ == "__main__":
    main()
