"""A training step of the control's translator with environment feedback, on minigrid-built
rooms and on the batched room engine, side by side.

    .venv/bin/python benchmarks/bench_control_step.py [--steps 20] [--repeats 3]

The control's model class (the MiniLM encoder-decoder, whole model fine-tuned, REINFORCE, lr
1e-5) takes steps on "pick up the red ball" with env rewards: 8 samples, each distinct reading
scored by 50 rollouts of its composed policy on exact values. The two room kinds alternate
within each repeat; prints the median step time of each and their ratio.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch
from bench_env import MinigridRooms

from goalgebra.core.algebra import truth_of
from goalgebra.core.rollout import RoomBatch
from goalgebra.translators.finetune import FinetuneConfig, make_optimizer, train_step
from goalgebra.translators.models import build_translator
from goalgebra.translators.seq2seq import Seq2SeqConfig
from goalgebra.values.exact import ExactValues

MISSION = "pick up the red ball"


def step_times(rooms, steps: int, seed: int) -> list[float]:
    torch.manual_seed(seed)
    tr = build_translator(Seq2SeqConfig(dropout=True))
    config = FinetuneConfig(feedback="env", update="default", frozen="none", lr=1e-5,
                            on_equal="push", seed=seed)
    optimizer = make_optimizer(tr, config)
    rng, gen = np.random.default_rng(seed), torch.Generator().manual_seed(seed)
    values, truth, times = ExactValues(), truth_of(MISSION), []
    for _ in range(steps):
        start = time.perf_counter()
        train_step(tr, optimizer, MISSION, truth, values, config, rng, gen, rooms)
        times.append(time.perf_counter() - start)
    return times


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    times: dict[str, list[float]] = {"minigrid rooms x50": [], "RoomBatch x50": []}
    for repeat in range(args.repeats):
        times["minigrid rooms x50"] += step_times(MinigridRooms(50), args.steps, repeat)
        times["RoomBatch x50"] += step_times(RoomBatch(50), args.steps, repeat)
    print(f"| reward rooms | median step (s), {args.repeats} x {args.steps} steps |")
    print("|---|---:|")
    medians = {k: statistics.median(v) for k, v in times.items()}
    for name, median in medians.items():
        print(f"| {name} | {median:.3f} |")
    print(f"\nminigrid rooms / RoomBatch: "
          f"{medians['minigrid rooms x50'] / medians['RoomBatch x50']:.2f}x")


if __name__ == "__main__":
    main()
