"""A training step of the control's translator with environment feedback, this tree side by
side with an older revision (its own rooms and reward path).

    .venv/bin/python benchmarks/bench_control_step.py [--steps 20] [--repeats 3] \
        [--compare d53d8fb cac9763:batch]
    .venv/bin/python benchmarks/bench_control_step.py --profile --steps 5   # where a step goes

The control's model class (the MiniLM encoder-decoder, whole model fine-tuned, REINFORCE, lr
1e-5) takes steps on "pick up the red ball" with env rewards: 8 samples, each distinct reading
scored by 50 rollouts of its composed policy on exact values. Cases: this tree's reward rooms
(a ``RoomBatch`` with room for every sample of a step: ``finetune`` builds it so), and
minigrid-built rooms x50 (the batch as it was before the engine), each at fp32 and the
RoomBatch case at bf16 too (``precision``) and with glibc's default allocator (the command
keeps freed blocks up to 256 MB: ``cli.keep_freed_memory``); with ``--compare REV[:ROOMS]``,
each older revision's package (in a temporary worktree) at fp32 with its reward rooms
(``minigrid``, the default, or ``batch``). Each case runs in its own process, the cases
alternating within each repeat; prints the median step time of each and the ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np
import torch

from goalgebra.core.algebra import truth_of
from goalgebra.core.rollout import RoomBatch
from goalgebra.translators.finetune import FinetuneConfig, make_optimizer, train_step
from goalgebra.translators.models import build_translator
from goalgebra.translators.seq2seq import Seq2SeqConfig
from goalgebra.values.exact import ExactValues

MISSION = "pick up the red ball"
HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def step_times(rooms, steps: int, seed: int, precision: str = "fp32") -> list[float]:
    torch.manual_seed(seed)
    tr = build_translator(Seq2SeqConfig(dropout=True))
    older = {} if precision == "fp32" else {"precision": precision}  # older trees: fp32 only
    config = FinetuneConfig(feedback="env", update="default", frozen="none", lr=1e-5,
                            on_equal="push", seed=seed, **older)
    optimizer = make_optimizer(tr, config)
    rng, gen = np.random.default_rng(seed), torch.Generator().manual_seed(seed)
    values, truth, times = ExactValues(), truth_of(MISSION), []
    for _ in range(steps):
        start = time.perf_counter()
        train_step(tr, optimizer, MISSION, truth, values, config, rng, gen, rooms)
        times.append(time.perf_counter() - start)
    return times


def child(rooms: str, steps: int, seed: int, threads: int, precision: str,
          allocator: str) -> None:
    if allocator == "kept":  # as the goalgebra command runs
        from goalgebra.cli import keep_freed_memory
        keep_freed_memory()
    torch.set_num_threads(threads)
    if rooms == "minigrid":  # the tree's own reference rooms
        sys.path.insert(0, os.path.join(os.environ["PYTHONPATH"].split(os.pathsep)[0],
                                        "benchmarks"))
        from bench_env import MinigridRooms
        batch = MinigridRooms(50)
    else:  # room for every sample of a step, as finetune builds it (older trees use 50)
        config = FinetuneConfig()
        batch = RoomBatch(config.rollouts * config.samples_per_step)
    print(json.dumps(step_times(batch, steps, seed, precision)))


def profile(steps: int, seed: int, threads: int, precision: str) -> None:
    from torch.profiler import profile as torch_profile

    from goalgebra.cli import keep_freed_memory
    keep_freed_memory()
    torch.set_num_threads(threads)
    config = FinetuneConfig()
    rooms = RoomBatch(config.rollouts * config.samples_per_step)
    step_times(rooms, 3, seed, precision)  # warm up
    with torch_profile() as prof:
        step_times(rooms, steps, seed, precision)
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=15))


def timed(tree: str, rooms: str, precision: str, allocator: str, args) -> list[float]:
    command = [sys.executable, os.path.join(HERE, "bench_control_step.py"), "--child", rooms,
               "--steps", str(args.steps), "--seed", str(args.seed), "--threads",
               str(args.threads), "--precision", precision, "--allocator", allocator]
    env = {**os.environ, "PYTHONPATH": f"{tree}{os.pathsep}{HERE}", "HF_HUB_OFFLINE": "1"}
    out = subprocess.run(command, env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--compare", metavar="REV[:ROOMS]", nargs="*", default=[],
                        help="older revisions to time beside, each with its reward rooms: "
                             "minigrid (the default) or batch")
    parser.add_argument("--precision", choices=["fp32", "bf16"], default="fp32",
                        help="with --profile: the step's precision")
    parser.add_argument("--profile", action="store_true",
                        help="profile this tree's steps instead: torch ops by self CPU time")
    parser.add_argument("--child", choices=["minigrid", "batch"], help=argparse.SUPPRESS)
    parser.add_argument("--allocator", choices=["kept", "default"], default="kept",
                        help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        return child(args.child, args.steps, args.seed, args.threads, args.precision,
                     args.allocator)
    if args.profile:
        return profile(args.steps, args.seed, args.threads, args.precision)
    base = "this tree, RoomBatch (every sample's rollouts together), fp32"
    cases = {base: (ROOT, "batch", "fp32", "kept"),
             "this tree, RoomBatch, bf16": (ROOT, "batch", "bf16", "kept"),
             "this tree, RoomBatch, fp32, glibc's default allocator": (ROOT, "batch", "fp32",
                                                                       "default"),
             "this tree, minigrid rooms x50, fp32": (ROOT, "minigrid", "fp32", "kept")}
    olds = []
    with tempfile.TemporaryDirectory() as scratch:
        try:
            for k, spec in enumerate(args.compare):
                rev, _, rooms = spec.partition(":")
                old = os.path.join(scratch, f"old{k}")
                subprocess.run(["git", "-C", ROOT, "worktree", "add", "--detach", old, rev],
                               check=True, capture_output=True)
                olds.append(old)
                cases[f"{rev}, {rooms or 'minigrid'} rooms, fp32"] = (old, rooms or "minigrid",
                                                                      "fp32", "default")
            times: dict[str, list[float]] = {name: [] for name in cases}
            for repeat in range(args.repeats):
                for name, (tree, rooms, precision, allocator) in cases.items():
                    args.seed = repeat
                    times[name] += timed(tree, rooms, precision, allocator, args)
        finally:
            for old in olds:
                subprocess.run(["git", "-C", ROOT, "worktree", "remove", "--force", old],
                               capture_output=True)
    medians = {k: statistics.median(v) for k, v in times.items()}
    oldest = list(medians)[-1]  # the last revision compared (this tree's fp32 without any)
    print(f"| case | median step (s), {args.repeats} x {args.steps} steps | speed-up over "
          f"{oldest.split(',')[0]} |")
    print("|---|---:|---:|")
    for name, median in medians.items():
        print(f"| {name} | {median:.3f} | {medians[oldest] / median:.2f}x |")
    for name, median in medians.items():
        print(f"{name} / this tree's RoomBatch fp32: {median / medians[base]:.2f}x")

if __name__ == "__main__":
    main()
