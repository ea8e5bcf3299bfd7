"""Batched rollouts: many rooms stepped together, one policy call per step for the batch."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from goalgebra.core.algebra import NUM_GOALS, Expr, canonical
from goalgebra.core.env import NO_GOAL, PickUpObjEnv

ROOMS = 32  # rooms stepped together when evaluating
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
    """A fixed set of PickUpObj rooms stepped together, reused across tasks (building a room
    costs more than resetting it). ``obs``/``present`` hold each room's current observation
    and the goals present in it; evaluation (``run``) and the DQN's experience collection
    both step rooms through ``reset_room`` and ``step``."""

    def __init__(self, num_envs: int = ROOMS, **env_kwargs):
        if num_envs < 1:
            raise ValueError(f"a batch needs at least one room, not {num_envs}")
        self.envs = [PickUpObjEnv(**env_kwargs) for _ in range(num_envs)]
        self.obs = np.zeros((num_envs, *self.envs[0].observation_space.shape), dtype=np.uint8)
        self.present = np.zeros((num_envs, NUM_GOALS), dtype=bool)
        self.env_steps = 0  # every step taken in these rooms, for the cost of what used them

    def reset_room(self, slot: int, seed: int, task: str | Expr | None = None) -> None:
        o, info = self.envs[slot].reset(seed=seed, options=None if task is None
                                        else {"task": task})
        self.obs[slot], self.present[slot] = o, info["goals_present"]

    def step(self, slots: np.ndarray, actions: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Step the rooms ``slots``: (next observations, goal reached or NO_GOAL, episode
        ended, task succeeded), each ``[len(slots)]``. ``obs`` moves on to the next
        observation; an ended room keeps its last one until it is reset."""
        next_obs = np.empty((len(slots), *self.obs.shape[1:]), dtype=np.uint8)
        reached = np.full(len(slots), NO_GOAL, dtype=np.int64)
        ended = np.zeros(len(slots), dtype=bool)
        success = np.zeros(len(slots), dtype=bool)
        for k, (slot, action) in enumerate(zip(slots.tolist(), actions.tolist(), strict=True)):
            o, _, terminated, truncated, info = self.envs[slot].step(action)
            next_obs[k], reached[k] = o, info["goal"]
            ended[k], success[k] = terminated or truncated, info["success"]
        self.obs[slots] = next_obs
        self.env_steps += len(slots)
        return next_obs, reached, ended, success

    def run(self, policy: Policy, task: str | Expr, episodes: int, seed: int = 0) -> list[Episode]:
        """Run ``episodes`` episodes of ``task``; episode i is seeded ``episode_seed(seed, i)``."""
        running: dict[int, int] = {}  # room slot -> episode index
        steps = np.zeros(len(self.envs), dtype=np.int64)
        results: list[Episode | None] = [None] * episodes
        next_episode = 0

        def start(slot: int) -> None:
            nonlocal next_episode
            if next_episode >= episodes:
                running.pop(slot, None)
                return
            self.reset_room(slot, episode_seed(seed, next_episode), task)
            steps[slot] = 0
            running[slot] = next_episode
            next_episode += 1

        for slot in range(min(len(self.envs), episodes)):
            start(slot)
        while running:
            slots = np.fromiter(running, dtype=np.int64)
            actions = policy(self.obs[slots], self.present[slots])
            _, reached, ended, success = self.step(slots, np.asarray(actions))
            steps[slots] += 1
            for k in np.flatnonzero(ended).tolist():
                slot = int(slots[k])
                i = running[slot]
                results[i] = Episode(episode_seed(seed, i), bool(success[k]), int(steps[slot]),
                                     int(reached[k]))
                start(slot)
        return results  # type: ignore[return-value]


def summarize(episodes: list[Episode]) -> dict[str, float | int]:
    return {"success": float(np.mean([e.success for e in episodes])),
            "episodes": len(episodes),
            "mean_steps": float(np.mean([e.steps for e in episodes]))}


def evaluate(policy_for: Callable[[str], Policy], tasks: Iterable[str | Expr], episodes: int,
             seed: int = 0, num_envs: int = ROOMS, **env_kwargs) -> dict:
    """Success of each task's policy, as the JSON ``goalgebra evaluate --json`` prints."""
    batch = RoomBatch(min(num_envs, episodes), **env_kwargs)
    report = {}
    for task in tasks:
        report[canonical(task)] = summarize(batch.run(policy_for(task), task, episodes, seed))
    mean = float(np.mean([r["success"] for r in report.values()])) if report else 0.0
    return {"tasks": report, "mean_success": mean}
