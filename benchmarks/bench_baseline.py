"""The baseline's training speed: one task of ``--max-steps`` steps (an unsolved task runs to
the cap, as most of the series' do), with Adam's fused kernel against its per-tensor loop,
alternated in one run so that both see the same machine load.

    .venv/bin/python benchmarks/bench_baseline.py --max-steps 3000 --repeats 3

Each repeat starts a fresh learner from the same seed on the same task; the rows are the
medians over repeats of wall seconds for the task, milliseconds per gradient update (the
whole task's time over its updates, so checks and acting are included), and the task's
outcome (steps, updates), which both kernels must reach alike.

Then reading every mission zero-shot as a trial does after each task (``read_all``'s missions,
``--read-episodes`` episodes each, a fresh learner): all of them in one batch
(``Learner.successes``) against one mission at a time, alternated, with the rates of both.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from goalgebra.core.algebra import CONJUNCTIONS, reading_sets
from goalgebra.core.env import PickUpObjEnv
from goalgebra.core.rollout import ROOMS, RoomBatch
from goalgebra.experiments.baseline import BaselineConfig, Learner, learn_task


def one_task(config: BaselineConfig, fused: bool, task: str) -> tuple[float, dict]:
    room = {"num_distractors": config.num_distractors, "obs_type": config.obs_type,
            "room_size": config.room_size}
    torch.manual_seed(0)
    learner = Learner(config, PickUpObjEnv(**room).observation_space.shape)
    if not fused:
        learner.optimizer = torch.optim.Adam(learner.net.parameters(), lr=config.lr,
                                             foreach=True)
    rooms, check_rooms = RoomBatch(config.num_envs, **room), RoomBatch(ROOMS, **room)
    start = time.perf_counter()
    result = learn_task(learner, task, config, np.random.default_rng(0), rooms, check_rooms, 7)
    return time.perf_counter() - start, result


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--max-steps", type=int, default=3000,
                        help="training steps of the task (it is not solved so early)")
    parser.add_argument("--repeats", type=int, default=3,
                        help="alternated repeats of each kernel")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (a worker's)")
    parser.add_argument("--read-episodes", type=int, default=BaselineConfig().read_episodes,
                        help="episodes a mission when reading them all")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    config = BaselineConfig(max_steps=args.max_steps)
    times: dict[str, list[float]] = {"fused": [], "foreach": []}
    results: dict[str, dict] = {}
    for _ in range(args.repeats):
        for name in times:
            wall, results[name] = one_task(config, name == "fused", CONJUNCTIONS[3])
            times[name].append(wall)
    print(f"one task of {args.max_steps:,} steps ('{CONJUNCTIONS[3]}'), {args.threads} thread(s), "
          f"medians of {args.repeats}\n")
    print("| Adam | wall s | ms per update | steps | updates |\n|---|---|---|---|---|")
    for name, walls in times.items():
        wall, r = statistics.median(walls), results[name]
        print(f"| {name} | {wall:.1f} | {1e3 * wall / max(r['updates'], 1):.2f} | "
              f"{r['steps']:,} | {r['updates']:,} |")
    ratio = statistics.median(f / g for f, g in zip(times["foreach"], times["fused"],
                                                    strict=True))
    print(f"\nforeach / fused wall time (median of per-repeat ratios): {ratio:.2f}")
    reading(config, args.read_episodes, args.repeats)


def reading(config: BaselineConfig, episodes: int, repeats: int) -> None:
    """Every reading mission on its truth: in one batch, and one mission at a time."""
    torch.manual_seed(0)
    learner = Learner(config, PickUpObjEnv().observation_space.shape)
    missions = [m for ms, _ in reading_sets().values() for m in ms]
    truths = [t for _, ts in reading_sets().values() for t in ts]
    rooms = RoomBatch(min(ROOMS, max(config.check_episodes, episodes)))
    cases = {"one batch (Learner.successes)":
             lambda: learner.successes(rooms, missions, truths, episodes, 0),
             "one mission at a time": lambda: [learner.success(rooms, m, t, episodes, 0)
                                               for m, t in zip(missions, truths, strict=True)]}
    times: dict[str, list[float]] = {name: [] for name in cases}
    rates = {}
    for _ in range(repeats):
        for name, case in cases.items():
            start = time.perf_counter()
            rates[name] = case()
            times[name].append(time.perf_counter() - start)
    print(f"\nreading {len(missions)} missions, {episodes} episodes each, {len(rooms)} "
          f"rooms, medians of {repeats}\n")
    print("| reading | wall s | mean success |\n|---|---|---|")
    for name, walls in times.items():
        print(f"| {name} | {statistics.median(walls):.2f} | {np.mean(rates[name]):.3f} |")
    same = rates["one batch (Learner.successes)"] == rates["one mission at a time"]
    first, second = (statistics.median(w) for w in times.values())
    print(f"\none at a time / one batch: {second / first:.1f}x; the same rates: {same}")


if __name__ == "__main__":
    main()
