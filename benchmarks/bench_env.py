"""Room stepping and composed-policy rollout throughput on one core, the batched room engine
(``RoomBatch``) side by side with minigrid-built rooms.

    .venv/bin/python benchmarks/bench_env.py [--repeats 5] [--steps 100000] [--run DIR] \
        [--batch 256]

Prints a Markdown table of median env steps per second (episode resets included: with a
composed policy episodes last ~5 steps, so drawing rooms counts) and of the time of a
50-rollout env reward, every room drawn anew. "minigrid rooms" is the batch as it was before
the engine: one ``PickUpObjEnv`` per room, reset and stepped by minigrid. With ``--run`` (a
train-values folder) also the learned composed policy. Ratios are of medians from this run.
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
from goalgebra.core.rollout import RoomBatch, forget_rooms, joint
from goalgebra.translators.feedback import env_reward, env_rewards
from goalgebra.values.compose import ComposedPolicy
from goalgebra.values.dqn_run import values_of
from goalgebra.values.exact import ExactValues


class MinigridRooms(RoomBatch):
    """The reference: the same batch interface over minigrid-built ``PickUpObjEnv`` rooms."""

    def __init__(self, num_envs: int, **room):
        super().__init__(num_envs, **room)
        self.envs = [PickUpObjEnv(**room) for _ in range(num_envs)]

    def reset_room(self, slot, seed, task=None):
        obs, info = self.envs[slot].reset(seed=seed, options=None if task is None
                                          else {"task": task})
        self.obs[slot], self.present[slot], self.steps[slot] = obs, info["goals_present"], 0

    def step(self, slots, actions):
        n = len(slots)
        next_obs = np.empty((n, *self.obs.shape[1:]), dtype=np.uint8)
        reached, ended, success = np.full(n, -1), np.zeros(n, bool), np.zeros(n, bool)
        for k, (slot, action) in enumerate(zip(slots.tolist(), actions.tolist(), strict=True)):
            o, _, terminated, truncated, info = self.envs[slot].step(action)
            next_obs[k], reached[k], success[k] = o, info["goal"], info["success"]
            ended[k] = terminated or truncated
        self.obs[slots] = next_obs
        self.steps[slots] += 1
        return next_obs, reached, ended, success


def single_env(env, steps: int) -> float:
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(int(rng.integers(7)))
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def random_actions(rooms: RoomBatch, steps: int) -> float:
    rng, n = np.random.default_rng(0), len(rooms)
    for i in range(n):
        rooms.reset_room(i, i)
    slots, seed, done = np.arange(n), n, 0
    start = time.perf_counter()
    while done < steps:
        _, _, ended, _ = rooms.step(slots, rng.integers(7, size=n))
        done += n
        for i in np.flatnonzero(ended).tolist():
            rooms.reset_room(i, seed)
            seed += 1
    return done / (time.perf_counter() - start)


def rollouts(rooms: RoomBatch, values, steps: int, together: bool = False) -> float:
    """The 18 conjunctions' composed policies, ``len(rooms)`` episodes each: one task after
    another (the batch empties at the end of each), or ``together`` (``run_jobs``)."""
    start, total = time.perf_counter(), 0
    while total < steps:
        if together:
            act = joint([ComposedPolicy(values, task) for task in CONJUNCTIONS])
            runs = rooms.run_jobs(act, CONJUNCTIONS, len(rooms), seed=total)
            total += sum(e.steps for episodes in runs for e in episodes)
            continue
        for task in CONJUNCTIONS:
            total += sum(e.steps for e in rooms.run(ComposedPolicy(values, task), task,
                                                    len(rooms), seed=total))
    return total / (time.perf_counter() - start)


TRUTH = "pickup_red and pickup_ball"
SAMPLES = [TRUTH, "pickup_red", "pickup_ball", "pickup_red and pickup_key", "pickup_box",
           "pickup_blue and pickup_ball", "pickup_red or pickup_ball", "not pickup_key"]
"""Eight distinct readings, as a step of the control samples them for "pick up the red ball"."""


def reward_ms(rooms: RoomBatch, values, repeats: int = 20, together: bool = False) -> float:
    """ms per 50-rollout env reward: of the truth alone, or (``together``) per reading when
    a step's eight distinct readings are rolled out in one batch (``env_rewards``)."""
    start = time.perf_counter()
    for seed in range(repeats):
        if together:
            env_rewards(SAMPLES, TRUTH, values, rooms, episodes=50, seed=seed)
        else:
            env_reward(TRUTH, TRUTH, values, rooms, episodes=50, seed=seed)
    return (time.perf_counter() - start) / repeats * 1000 / (len(SAMPLES) if together else 1)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--run", help="a train-values folder: add its learned composed policy")
    parser.add_argument("--batch", type=int, default=256, help="the large batch's rooms")
    args = parser.parse_args()
    big = args.batch
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core
    torch.set_num_threads(1)
    few = max(1, args.steps // 10)  # for what runs at minigrid's speed
    cases = {
        "minigrid BabyAI-PickupDist-v0, 1 env, random actions (reference)":
            lambda: single_env(gym.make("BabyAI-PickupDist-v0").unwrapped, few),
        "PickUpObjEnv symbolic, 1 env, random actions": lambda: single_env(PickUpObjEnv(), few),
        "PickUpObjEnv 84x84 RGB, 1 env, random actions":
            lambda: single_env(PickUpObjEnv(obs_type="rgb"), few // 4),
    }
    for n in (1, 32, big):
        cases[f"RoomBatch x{n} symbolic, random actions"] = \
            lambda n=n: random_actions(RoomBatch(n), args.steps if n > 1 else few)
    cases[f"RoomBatch x{big} 84x84 RGB, random actions"] = \
        lambda: random_actions(RoomBatch(big, obs_type="rgb"), args.steps // 4)
    values = {"exact": ExactValues()}
    if args.run:
        values["learned"] = values_of(args.run)
    for name, v in values.items():
        for d in (1, 4):
            cases[f"{name} composed policy, minigrid rooms x32, {d} distractor(s)"] = \
                lambda v=v, d=d: rollouts(MinigridRooms(32, num_distractors=d), v, few)
            for n in (32, big):
                cases[f"{name} composed policy, RoomBatch x{n}, {d} distractor(s)"] = \
                    lambda v=v, d=d, n=n: rollouts(RoomBatch(n, num_distractors=d), v, args.steps)
            cases[f"{name} composed policy, RoomBatch x{big} tasks together, {d} distractor(s)"] = \
                lambda v=v, d=d: rollouts(RoomBatch(big, num_distractors=d), v, args.steps, True)
    timed = {}
    for name, v in values.items():
        timed[f"50-rollout env reward, {name} values, minigrid rooms x50 (ms)"] = \
            lambda v=v: reward_ms(MinigridRooms(50), v)
        timed[f"50-rollout env reward, {name} values, RoomBatch x50 (ms)"] = \
            lambda v=v: reward_ms(RoomBatch(50), v)
        timed[f"50-rollout env reward, {name} values, 8 readings together, RoomBatch x400 "
              "(ms a reading)"] = lambda v=v: reward_ms(RoomBatch(400), v, together=True)
    print(f"| case | median of {args.repeats} | min | max |")
    print("|---|---:|---:|---:|")
    medians = {}
    def fresh(case):  # every room drawn anew: RoomBatch keeps seeded rooms it has drawn
        forget_rooms()
        return case()
    for name, case in {**cases, **timed}.items():
        runs = [fresh(case) for _ in range(args.repeats)]
        medians[name] = statistics.median(runs)
        unit = "ms" if name in timed else "env steps/s"
        fmt = ".1f" if name in timed else ",.0f"
        print(f"| {name} ({unit}) | {medians[name]:{fmt}} | {min(runs):{fmt}} | "
              f"{max(runs):{fmt}} |", flush=True)
    reference = medians["minigrid BabyAI-PickupDist-v0, 1 env, random actions (reference)"]
    print(f"\nRoomBatch x{big} / minigrid BabyAI: "
          f"{medians[f'RoomBatch x{big} symbolic, random actions'] / reference:.1f}x")
    for name in values:
        for d in (1, 4):
            old = medians[f"{name} composed policy, minigrid rooms x32, {d} distractor(s)"]
            for n in ("32", f"{big}", f"{big} tasks together"):
                new = medians[f"{name} composed policy, RoomBatch x{n}, {d} distractor(s)"]
                print(f"{name} composed, {d} distractor(s), RoomBatch x{n} / minigrid rooms x32: "
                      f"{new / old:.1f}x")
        old = medians[f"50-rollout env reward, {name} values, minigrid rooms x50 (ms)"]
        new = medians[f"50-rollout env reward, {name} values, RoomBatch x50 (ms)"]
        print(f"50-rollout env reward, {name}: minigrid rooms / RoomBatch {old / new:.1f}x")
        new = medians[f"50-rollout env reward, {name} values, 8 readings together, RoomBatch "
                      "x400 (ms a reading)"]
        print(f"50-rollout env reward, {name}: minigrid rooms / 8 readings together "
              f"{old / new:.1f}x")


if __name__ == "__main__":
    main()
