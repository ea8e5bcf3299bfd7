"""Exact goal-oriented value functions, computed from the layout in the symbolic observation.

The room is deterministic and static during an episode (boxes are sealed), so for every
state s = (x, y, direction) and object o the fewest steps to pick o up is a shortest path.
With k the number of steps of the best path that starts with action a and ends by picking o,
the goal-oriented value of aiming at goal g is

    Qbar(s, g, a) = max_o  step * (1 - gamma^(k-1)) / (1 - gamma) + gamma^(k-1) * R(g, o)

with R(g, o) = r_task(g) when o is of kind g, else rbar_MIN (gamma = 1: step * (k - 1) + R);
with gamma < 1, an action that does not end the episode is also worth at least the return of
never ending it, step / (1 - gamma).
These are the upper bound that learned value functions are measured against, and the oracle
of the tests.
"""

from __future__ import annotations

from collections.abc import Collection
from functools import lru_cache

import numpy as np
import torch
from minigrid.core.constants import DIR_TO_VEC, OBJECT_TO_IDX

from goalgebra.core.algebra import ACCEPTS, NUM_GOALS, PRIMITIVE_MASKS, VALUE_FUNCTIONS
from goalgebra.core.env import (
    AGENT_CODE,
    FORWARD,
    GOAL_OF_CELL,
    LEFT,
    NO_GOAL,
    NUM_ACTIONS,
    PAPER_REWARDS,
    PICKUP,
    RIGHT,
    Rewards,
)

_DIRS = np.stack(DIR_TO_VEC)  # minigrid's direction vectors: right, down, left, up


@lru_cache(maxsize=16)
def _moves(w: int, h: int) -> tuple[np.ndarray, ...]:
    """For states s = (x * h + y) * 4 + dir of a w x h grid: the cell each state stands on, the
    cell in front of it (clipped to the grid, whose border is wall), and the states after
    turning left, turning right and stepping forward into the front cell."""
    xs, ys, ds = (a.ravel() for a in np.meshgrid(np.arange(w), np.arange(h), np.arange(4),
                                                  indexing="ij"))
    fx = np.clip(xs + _DIRS[ds, 0], 0, w - 1)
    fy = np.clip(ys + _DIRS[ds, 1], 0, h - 1)
    cell, front = xs * h + ys, fx * h + fy
    left = cell * 4 + (ds - 1) % 4
    right = cell * 4 + (ds + 1) % 4
    ahead = front * 4 + ds
    return cell, front, left, right, ahead


def layout_steps(grids: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Shortest paths of layouts (symbolic observations ``[N, W, H, 3]``, agent removed),
    computed together.

    For each layout: ``steps [S, A, O]`` for states s = (x * H + y) * 4 + dir, the number of
    steps, the final pickup included, of the best path that starts with action A in state s
    and picks up object O (inf where none does); and ``kinds [O]``, each object's goal index.
    """
    n, w, h = grids.shape[:3]
    cell, front, left, right, ahead = _moves(w, h)
    codes = grids[..., 0].reshape(n, -1)
    colors = grids[..., 1].reshape(n, -1)
    free = (codes == OBJECT_TO_IDX["empty"]) | (codes == AGENT_CODE)
    goals = GOAL_OF_CELL[codes, colors]
    is_object = goals != NO_GOAL
    counts = is_object.sum(axis=1)
    objects = np.full((n, counts.max()), -1)  # object cells, padded with -1 (faced by none)
    kinds = []
    for i in range(n):
        cells = np.flatnonzero(is_object[i])
        objects[i, :len(cells)] = cells
        kinds.append(goals[i, cells])
    standing = free[:, cell][:, None, :]  # [N, 1, S]
    forward = np.where(free[:, front], ahead, np.arange(len(cell)))  # [N, S]
    num_states, num_objects = len(cell), objects.shape[1]
    rows = np.arange(n * num_objects).reshape(n, num_objects, 1) * num_states
    forward_flat = rows + forward[:, None, :]  # indices into dist.ravel(), [N, O, S]
    facing = front[None, None, :] == objects[:, :, None]  # [N, O, S]
    dist = np.where(facing & standing, 0.0, np.inf)  # moves before facing object o
    while True:  # Bellman-Ford over the three moves; converges within the room's diameter
        best = np.minimum(np.minimum(dist[..., left], dist[..., right]),
                          dist.ravel()[forward_flat])
        new = np.where(standing, np.minimum(dist, 1 + best), np.inf)
        if not (new < dist).any():
            break
        dist = new
    d = dist.transpose(0, 2, 1)  # [N, S, O]
    steps = np.repeat((d + 2)[:, :, None, :], NUM_ACTIONS, axis=2)  # staying: 1+moves+pickup
    steps[:, :, LEFT] = d[:, left] + 2
    steps[:, :, RIGHT] = d[:, right] + 2
    steps[:, :, FORWARD] = np.take_along_axis(d, forward[:, :, None], axis=1) + 2
    face = facing.transpose(0, 2, 1)  # [N, S, O]
    in_front = face.any(axis=2, keepdims=True)  # picking up ends the episode at the object
    steps[:, :, PICKUP] = np.where(in_front, np.where(face, 1.0, np.inf), steps[:, :, PICKUP])
    return [(steps[i, ..., :counts[i]].copy(), kinds[i]) for i in range(n)]


def returns(steps: np.ndarray, terminal_reward: np.ndarray, rewards: Rewards) -> np.ndarray:
    """Return of a path of ``steps`` steps ending in ``terminal_reward`` (broadcasting); -inf
    where no such path exists (inf steps)."""
    if rewards.gamma == 1.0:
        return rewards.step * (steps - 1) + terminal_reward
    disc = rewards.gamma ** (steps - 1)
    ret = rewards.step * (1 - disc) / (1 - rewards.gamma) + disc * terminal_reward
    return np.where(np.isinf(steps), -np.inf, ret)


class ExactValues:
    """The 11 value functions (9 primitives, MAX, MIN) exactly, for symbolic observations.

    ``values(obs)`` maps each name in VALUE_FUNCTIONS to a tensor ``[batch, goals, actions]``.
    MAX and MIN are computed from the layout; a primitive's value is MAX's at the goals it
    accepts and MIN's elsewhere, which is exact: for a fixed goal g the goal-oriented task
    depends only on r_task(g).
    """

    obs_type = "symbolic"

    def __init__(self, rewards: Rewards = PAPER_REWARDS, cache_size: int = 4096):
        self.rewards = rewards
        self.cache_size = cache_size
        self._cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
        # [9, G]: 1 where primitive i accepts goal g (its value is MAX's there), else 0 (MIN's)
        self._primitive_source = np.array(ACCEPTS[:len(PRIMITIVE_MASKS)], dtype=np.int64)

    def state_steps(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per observation, ``steps [B, A, O]`` from the agent's state and ``kinds [B, O]``,
        objects padded with inf steps where rooms hold fewer."""
        obs = np.asarray(obs)
        if obs.ndim != 4 or obs.shape[-1] != 3:
            raise ValueError(f"exact values need symbolic observations [B, W, H, 3], "
                             f"not {obs.shape}")
        b, w, h, _ = obs.shape
        flat = obs[..., 0].reshape(b, -1)
        agent = np.argmax(flat == AGENT_CODE, axis=1)
        ax, ay = np.divmod(agent, h)
        adir = obs[np.arange(b), ax, ay, 2]
        blank = obs.copy()
        blank[np.arange(b), ax, ay] = (OBJECT_TO_IDX["empty"], 0, 0)
        keys = [blank[i].tobytes() for i in range(b)]
        missing = {key: i for i, key in enumerate(keys) if key not in self._cache}
        if len(self._cache) + len(missing) > self.cache_size:
            self._cache.clear()
            missing = {key: i for i, key in enumerate(keys)}
        if missing:
            new = layout_steps(blank[list(missing.values())])
            self._cache.update(zip(missing, new, strict=True))
        layouts = [self._cache[key] for key in keys]
        num_objects = max(len(k) for _, k in layouts)
        steps = np.full((b, NUM_ACTIONS, num_objects), np.inf)
        kinds = np.zeros((b, num_objects), dtype=np.int64)
        state = (ax * h + ay) * 4 + adir
        for i, (s, k) in enumerate(layouts):
            steps[i, :, :len(k)] = s[state[i]]
            kinds[i, :len(k)] = k
        return steps, kinds

    def goal_values(self, obs: np.ndarray, task_rewards: np.ndarray) -> torch.Tensor:
        """Qbar [B, G, A] of the task whose reward for reaching goal g is ``task_rewards[g]``."""
        steps, kinds = self.state_steps(obs)
        return torch.from_numpy(
            self._goal_values(steps, kinds, np.asarray(task_rewards, dtype=np.float64)))

    def _goal_values(self, steps, kinds, task_rewards) -> np.ndarray:
        # objects first: the max over a room's few objects is then elementwise, not strided
        steps = np.moveaxis(steps, -1, 0)  # [O, B, A]
        own = kinds.T[:, :, None] == np.arange(NUM_GOALS)  # [O, B, G]
        terminal = np.where(own, task_rewards, self.rewards.rbar_min)
        q = returns(steps[:, :, None, :], terminal[..., None], self.rewards).max(axis=0)
        if self.rewards.gamma < 1.0:  # never ending the episode may beat a bad ending
            endless = self.rewards.step / (1 - self.rewards.gamma)
            ends_now = (steps == 1).any(axis=0)[:, None, :]  # a pickup in front of an object
            q = np.where(ends_now, q, np.maximum(q, endless))
        return q.astype(np.float32)

    def __call__(self, obs: np.ndarray, present: np.ndarray | None = None,
                 names: Collection[str] | None = None) -> dict[str, torch.Tensor]:
        """Every goal's values of every value function (``present`` and ``names`` are not
        needed: a layout's values are cached)."""
        steps, kinds = self.state_steps(obs)
        r = self.rewards
        q_max = self._goal_values(steps, kinds, np.full(NUM_GOALS, r.success))
        q_min = self._goal_values(steps, kinds, np.full(NUM_GOALS, r.failure))
        # numpy, not torch, for arrays this small: torch's thread pool costs more than the op
        # when the other core is busy (2.8 ms a call measured so)
        goals = np.arange(NUM_GOALS)
        prims = torch.from_numpy(np.stack([q_min, q_max], 1)[:, self._primitive_source, goals])
        values = {name: prims[:, i] for i, name in enumerate(VALUE_FUNCTIONS[:-2])}
        values["MAX"], values["MIN"] = torch.from_numpy(q_max), torch.from_numpy(q_min)
        return values
