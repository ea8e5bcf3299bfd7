"""Environment and composed-policy rollout throughput, on one core.

    .venv/bin/python benchmarks/bench_env.py [--repeats 5] [--steps 20000] [--run DIR]

Prints a Markdown table of median env steps per second (episode resets included: with the
exact policy episodes last ~5 steps, so room generation counts). With ``--run`` (a
train-values folder) also the learned composed policy, evaluating the goals present in each
room (the default) and, for comparison, all 18 goals.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import gymnasium as gym
import numpy as np
import torch

import goalgebra  # noqa: F401  (registers the environments)
from goalgebra.core.algebra import CONJUNCTIONS
from goalgebra.core.env import PickUpObjEnv
from goalgebra.core.rollout import RoomBatch
from goalgebra.values.compose import ComposedPolicy
from goalgebra.values.dqn_run import values_of
from goalgebra.values.exact import ExactValues


def random_steps(env, steps: int, seed: int = 0) -> float:
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(int(rng.integers(7)))
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def vector_steps(num_envs: int, steps: int) -> float:
    envs = gym.vector.SyncVectorEnv([lambda: PickUpObjEnv() for _ in range(num_envs)])
    envs.reset(seed=0)
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    for _ in range(steps // num_envs):
        envs.step(rng.integers(7, size=num_envs))
    return (steps // num_envs) * num_envs / (time.perf_counter() - start)


def rollouts(values, num_distractors: int, episodes_per_task: int, num_envs: int = 32) -> float:
    batch = RoomBatch(num_envs, num_distractors=num_distractors)
    start = time.perf_counter()
    total = 0
    for task in CONJUNCTIONS:
        total += sum(e.steps for e in batch.run(ComposedPolicy(values, task), task,
                                                episodes_per_task, seed=1))
    return total / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--run", help="a train-values folder: add its learned composed policy")
    args = parser.parse_args()
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core
    torch.set_num_threads(1)
    cases = {
        "minigrid BabyAI-PickupDist-v0, random actions (reference)":
            lambda: random_steps(gym.make("BabyAI-PickupDist-v0").unwrapped, args.steps),
        "PickUpObj symbolic, 1 env, random actions":
            lambda: random_steps(PickUpObjEnv(), args.steps),
        "PickUpObj 84x84 RGB, 1 env, random actions":
            lambda: random_steps(PickUpObjEnv(obs_type="rgb"), args.steps // 4),
        "PickUpObj symbolic, SyncVectorEnv x16, random actions":
            lambda: vector_steps(16, args.steps),
        "exact composed policy, RoomBatch x32, 1 distractor":
            lambda: rollouts(ExactValues(), 1, args.steps // 90),
        "exact composed policy, RoomBatch x32, 4 distractors":
            lambda: rollouts(ExactValues(), 4, args.steps // 90),
    }
    if args.run:
        learned = values_of(args.run)

        def every_goal(obs, present=None):
            return learned(obs)
        for d in (1, 4):
            cases[f"learned composed policy, RoomBatch x32, {d} distractor(s), goals present"] = \
                lambda d=d: rollouts(learned, d, args.steps // 90)
            cases[f"learned composed policy, RoomBatch x32, {d} distractor(s), all 18 goals"] = \
                lambda d=d: rollouts(every_goal, d, args.steps // 90)
    print(f"| case | env steps/s (median of {args.repeats}) | min | max |")
    print("|---|---:|---:|---:|")
    for name, case in cases.items():
        runs = [case() for _ in range(args.repeats)]
        print(f"| {name} | {statistics.median(runs):,.0f} | {min(runs):,.0f} | {max(runs):,.0f} |",
              flush=True)


if __name__ == "__main__":
    main()
