"""Batched rollouts: many rooms stepped together, one policy call per step for the batch."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from goalgebra.algebra import NUM_GOALS, Expr, canonical
from goalgebra.env import PickUpObjEnv

Policy = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""(observations [B, ...], goals present [B, G]) -> actions [B]."""


@dataclass(frozen=True)
class Episode:
    seed: int
    success: bool
    steps: int
    goal: int  # the goal picked up; NO_GOAL (-1) when the episode ran out of steps


def episode_seed(seed: int, episode: int) -> int:
    """Episode ``i`` of a run seeded ``seed`` sees the same room whatever the policy."""
    return seed * 1_000_003 + episode


class RoomBatch:
    """A fixed set of PickUpObj rooms reused across tasks (building a room costs more than
    resetting it)."""

    def __init__(self, num_envs: int = 32, **env_kwargs):
        self.envs = [PickUpObjEnv(**env_kwargs) for _ in range(num_envs)]

    def run(self, policy: Policy, task: str | Expr, episodes: int, seed: int = 0) -> list[Episode]:
        """Run ``episodes`` episodes of ``task``; episode i is seeded ``episode_seed(seed, i)``."""
        envs = self.envs[:episodes]
        shape = envs[0].observation_space.shape
        obs = np.zeros((len(envs), *shape), dtype=np.uint8)
        present = np.zeros((len(envs), NUM_GOALS), dtype=bool)
        running: dict[int, int] = {}  # env slot -> episode index
        steps = np.zeros(len(envs), dtype=np.int64)
        results: list[Episode | None] = [None] * episodes
        next_episode = 0

        def start(slot: int) -> None:
            nonlocal next_episode
            if next_episode >= episodes:
                running.pop(slot, None)
                return
            o, info = envs[slot].reset(seed=episode_seed(seed, next_episode),
                                       options={"task": task})
            obs[slot], present[slot], steps[slot] = o, info["goals_present"], 0
            running[slot] = next_episode
            next_episode += 1

        for slot in range(len(envs)):
            start(slot)
        while running:
            slots = np.fromiter(running, dtype=np.int64)
            actions = policy(obs[slots], present[slots])
            for slot, action in zip(slots.tolist(), actions.tolist(), strict=True):
                o, _, terminated, truncated, info = envs[slot].step(action)
                steps[slot] += 1
                if terminated or truncated:
                    results[running[slot]] = Episode(episode_seed(seed, running[slot]),
                                                     info["success"], int(steps[slot]),
                                                     info["goal"])
                    start(slot)
                else:
                    obs[slot] = o
        return results  # type: ignore[return-value]


def summarize(episodes: list[Episode]) -> dict[str, float | int]:
    return {"success": float(np.mean([e.success for e in episodes])),
            "episodes": len(episodes),
            "mean_steps": float(np.mean([e.steps for e in episodes]))}


def evaluate(policy_for: Callable[[str], Policy], tasks: Iterable[str | Expr], episodes: int,
             seed: int = 0, num_envs: int = 32, **env_kwargs) -> dict:
    """Success of each task's policy, as the JSON ``goalgebra evaluate --json`` prints."""
    batch = RoomBatch(min(num_envs, episodes), **env_kwargs)
    report = {}
    for task in tasks:
        report[canonical(task)] = summarize(batch.run(policy_for(task), task, episodes, seed))
    mean = float(np.mean([r["success"] for r in report.values()])) if report else 0.0
    return {"tasks": report, "mean_success": mean}
