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

import numpy as np
import torch
from minigrid.core.constants import COLOR_TO_IDX, OBJECT_TO_IDX

from goalgebra.algebra import NUM_GOALS, PRIMITIVE_MASKS, TYPES, VALUE_FUNCTIONS, goal_index
from goalgebra.env import AGENT_CODE, PAPER_REWARDS, Rewards

NUM_ACTIONS = 7
LEFT, RIGHT, FORWARD, PICKUP = 0, 1, 2, 3
_FREE = (OBJECT_TO_IDX["empty"], AGENT_CODE)
_OBJECT_CODES = {OBJECT_TO_IDX[t]: t for t in TYPES}
_COLOR_CODES = {i: c for c, i in COLOR_TO_IDX.items()}
_DIRS = np.array([(1, 0), (0, 1), (-1, 0), (0, -1)])  # minigrid's DIR_TO_VEC


def layout_steps(grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shortest paths of one layout (a symbolic observation, ``[W, H, 3]``).

    Returns ``steps [W, H, 4, A, O]``: the number of steps, the final pickup included, of the
    best path that starts with action A in state (x, y, dir) and picks up object O (inf where
    none does), and ``kinds [O]``: the goal index of each object.
    """
    codes = grid[..., 0]
    w, h = codes.shape
    free = np.isin(codes, _FREE)
    objects = [(x, y) for x in range(w) for y in range(h) if codes[x, y] in _OBJECT_CODES]
    kinds = np.array([goal_index(_COLOR_CODES[grid[x, y, 1]], _OBJECT_CODES[codes[x, y]])
                      for x, y in objects], dtype=np.int64)
    # Cells in front of every state, clipped to the grid (the border is wall).
    xs, ys, ds = np.meshgrid(np.arange(w), np.arange(h), np.arange(4), indexing="ij")
    fx = np.clip(xs + _DIRS[ds, 0], 0, w - 1)
    fy = np.clip(ys + _DIRS[ds, 1], 0, h - 1)
    fwd_free = free[fx, fy]
    nx, ny = np.where(fwd_free, fx, xs), np.where(fwd_free, fy, ys)
    inf = np.inf
    dist = np.full((len(objects), w, h, 4), inf)  # moves before facing object o
    for o, (ox, oy) in enumerate(objects):
        dist[o][free[..., None] & (fx == ox) & (fy == oy)] = 0
    while True:  # Bellman-Ford over the three moves; converges in the room's diameter
        turns = np.minimum(np.roll(dist, 1, axis=-1), np.roll(dist, -1, axis=-1))
        best = np.minimum(turns, dist[:, nx, ny, ds])
        new = np.minimum(dist, 1 + best)
        new[:, ~free] = inf
        if np.array_equal(new, dist):
            break
        dist = new
    d = np.moveaxis(dist, 0, -1)  # [W, H, 4, O]
    steps = np.empty((w, h, 4, NUM_ACTIONS, len(objects)))
    steps[..., :, :] = (d + 2)[..., None, :]  # an action that stays: 1 + moves + pickup
    steps[..., LEFT, :] = np.roll(d, 1, axis=2) + 2
    steps[..., RIGHT, :] = np.roll(d, -1, axis=2) + 2
    steps[..., FORWARD, :] = d[nx, ny, ds] + 2
    facing = np.full((w, h, 4), -1)
    for o, (ox, oy) in enumerate(objects):
        facing[(fx == ox) & (fy == oy)] = o
    pick = steps[..., PICKUP, :]
    pick[facing >= 0] = inf  # picking up ends the episode at the object in front
    ix = np.nonzero(facing >= 0)
    pick[ix + (facing[ix],)] = 1
    return steps, kinds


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

    def __init__(self, rewards: Rewards = PAPER_REWARDS, cache_size: int = 4096):
        self.rewards = rewards
        self.cache_size = cache_size
        self._cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
        masks = np.array([[m >> g & 1 for g in range(NUM_GOALS)]
                          for m in PRIMITIVE_MASKS.values()], dtype=bool)
        self._primitive_masks = torch.from_numpy(masks)[None, :, :, None]  # [1, 9, G, 1]

    def _layout(self, grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = grid.tobytes()
        found = self._cache.get(key)
        if found is None:
            if len(self._cache) >= self.cache_size:
                self._cache.clear()
            found = self._cache[key] = layout_steps(grid)
        return found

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
        layouts = [self._layout(blank[i]) for i in range(b)]
        num_objects = max(len(k) for _, k in layouts)
        steps = np.full((b, NUM_ACTIONS, num_objects), np.inf)
        kinds = np.zeros((b, num_objects), dtype=np.int64)
        for i, (s, k) in enumerate(layouts):
            steps[i, :, :len(k)] = s[ax[i], ay[i], adir[i]]
            kinds[i, :len(k)] = k
        return steps, kinds

    def goal_values(self, obs: np.ndarray, task_rewards: np.ndarray) -> torch.Tensor:
        """Qbar [B, G, A] of the task whose reward for reaching goal g is ``task_rewards[g]``."""
        steps, kinds = self.state_steps(obs)
        return self._goal_values(steps, kinds, np.asarray(task_rewards, dtype=np.float64))

    def _goal_values(self, steps, kinds, task_rewards) -> torch.Tensor:
        g = np.arange(NUM_GOALS)
        own = kinds[:, None, :] == g[None, :, None]  # [B, G, O]
        terminal = np.where(own, task_rewards[g][None, :, None], self.rewards.rbar_min)
        q = returns(steps[:, None, :, :], terminal[:, :, None, :], self.rewards).max(axis=-1)
        if self.rewards.gamma < 1.0:  # never ending the episode may beat a bad ending
            endless = self.rewards.step / (1 - self.rewards.gamma)
            ends_now = (steps == 1).any(axis=-1)[:, None, :]  # a pickup in front of an object
            q = np.where(ends_now, q, np.maximum(q, endless))
        return torch.from_numpy(q.astype(np.float32))

    def __call__(self, obs: np.ndarray) -> dict[str, torch.Tensor]:
        steps, kinds = self.state_steps(obs)
        r = self.rewards
        q_max = self._goal_values(steps, kinds, np.full(NUM_GOALS, r.success))
        q_min = self._goal_values(steps, kinds, np.full(NUM_GOALS, r.failure))
        prims = torch.where(self._primitive_masks, q_max[:, None], q_min[:, None])
        values = {name: prims[:, i] for i, name in enumerate(VALUE_FUNCTIONS[:-2])}
        values["MAX"], values["MIN"] = q_max, q_min
        return values
