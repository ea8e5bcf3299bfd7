"""Q-networks of the goal-oriented value functions, and the value-function interface over
trained ones.

- ``SharedQNetwork`` (default preset): one network for every goal and value function; the
  room seen from the agent (``egocentric``) and the goal's colour and type in, Q(s, g, .)
  of every value function out.
- ``PerGoalQNetwork`` (paper preset, Appendix B): a Nature-CNN DQN (Mnih et al., 2015) per
  goal, 84 x 84 RGB in, one value function's 7 Q-values out.
"""

from __future__ import annotations

from collections.abc import Collection
from functools import lru_cache

import numpy as np
import torch
from minigrid.core.constants import DIR_TO_VEC, OBJECT_TO_IDX
from torch import nn

from goalgebra.core.algebra import NUM_GOALS, goal_attributes
from goalgebra.core.env import AGENT_CODE, GOAL_OF_CELL, IS_OBJECT_CODE, NUM_ACTIONS

_KIND_OF_CELL = torch.from_numpy(GOAL_OF_CELL)  # [object code, colour code] -> goal, or -1
GOAL_ATTRIBUTES = torch.tensor(goal_attributes(), dtype=torch.float32)  # [goals, colours + types]


@lru_cache(maxsize=8)
def _view_cells(w: int, h: int) -> torch.Tensor:
    """For each agent state (x * h + y) * 4 + direction of a w x h room: the room cell
    (x * h + y) at each cell of its egocentric view, ``[w * h * 4, K * K]``; ``w * h`` (a
    cell outside the room) where the view looks past the room's edge."""
    reach = w - 2
    ahead = torch.arange(reach, -reach - 1, -1)[:, None]  # rows: distance ahead
    side = torch.arange(-reach, reach + 1)[None, :]  # columns: to the right
    xs, ys, ds = (a.reshape(-1, 1, 1) for a in torch.meshgrid(
        torch.arange(w), torch.arange(h), torch.arange(4), indexing="ij"))
    dirs = torch.as_tensor(np.stack(DIR_TO_VEC))
    fx, fy = dirs[ds, 0], dirs[ds, 1]
    x, y = xs + ahead * fx - side * fy, ys + ahead * fy + side * fx
    inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
    return torch.where(inside, x * h + y, w * h).flatten(1)


def egocentric(obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The whole room seen from the agent: ``[B, K, K]`` wall and goal-index grids, K = 2W - 3,
    the agent at the centre facing up (row 0 is farthest ahead), outside the room a wall.
    Moving and turning act the same everywhere in this frame, so what is learned in one place
    holds in all of them. One gather through ``_view_cells``."""
    b, w, h, _ = obs.shape
    dev = obs.device
    flat = obs.reshape(b, w * h, 3).long()
    agent = torch.argmax((flat[..., 0] == AGENT_CODE).int(), dim=1)
    direction = flat[torch.arange(b, device=dev), agent, 2]
    cells = _view_cells(w, h).to(dev)[agent * 4 + direction]  # [B, K * K]
    outside = torch.tensor([[OBJECT_TO_IDX["wall"], 0]], device=dev).expand(b, 2)
    codes = torch.cat([flat[..., 0], outside[:, :1]], dim=1).gather(1, cells)
    colors = torch.cat([flat[..., 1], outside[:, 1:]], dim=1).gather(1, cells)
    k = 2 * w - 3
    wall = (codes == OBJECT_TO_IDX["wall"]).view(b, k, k)
    return wall, _KIND_OF_CELL.to(dev)[codes, colors].view(b, k, k)


class SharedQNetwork(nn.Module):
    """Q(s, g, .) for every value function, the goal an input: the egocentric room (walls,
    objects, objects of the goal's kind) and the goal's colour and type -> ``[heads, A]``."""

    def __init__(self, view_cells: int, num_heads: int, hidden: int):
        super().__init__()
        self.num_heads = num_heads
        self._tables: tuple = (None,)  # values_at's, with the weights they hold (_acting_tables)
        self.body = nn.Sequential(
            nn.Linear(3 * view_cells + GOAL_ATTRIBUTES.shape[1], hidden), nn.ReLU(),
            nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, num_heads * NUM_ACTIONS))

    @staticmethod
    def view(obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return egocentric(obs)

    def forward(self, obs, rows: torch.Tensor, goals: torch.Tensor) -> torch.Tensor:
        """obs ``[B, W, H, 3]`` (or its ``view``, computed once for several passes); rows,
        goals ``[R]``: each row's observation and goal. Returns ``[R, heads, actions]``."""
        wall, kind = obs if isinstance(obs, tuple) else egocentric(obs)
        kind = kind[rows]
        x = torch.cat([wall[rows].flatten(1), (kind >= 0).flatten(1),
                       (kind == goals[:, None, None]).flatten(1)], dim=1).float()
        x = torch.cat([x, GOAL_ATTRIBUTES.to(x.device)[goals]], dim=1)
        return self.body(x).view(len(rows), self.num_heads, NUM_ACTIONS)

    @torch.no_grad()
    def values_at(self, obs, rows: torch.Tensor, goals: torch.Tensor, heads: list[int]
                  ) -> torch.Tensor:
        """``forward(obs, rows, goals)[:, heads]``, for acting: the first layer by parts and
        the last for ``heads`` alone. On the CPU, in a room walled only at its border
        (PickUpObj's), the wall term depends on the agent's cell and direction alone and is read
        from a table, and the object and goal-kind terms are sums over the few cells that hold
        an object; other rooms, their ``view`` and other devices take the same sums over the
        egocentric view (a few large operations, not many small ones)."""
        first, *middle, last = self.body  # unpacked: a slice of a Sequential builds a new one
        h = None
        if not isinstance(obs, tuple) and obs.device.type == "cpu" and \
                not obs.is_floating_point():
            h = self._first_layer_in_walled_rooms(obs.numpy(), rows.numpy(), goals.numpy())
        if h is None:
            wall, kind = obs if isinstance(obs, tuple) else egocentric(obs)
            cells = wall[0].numel()
            w_wall, w_object, w_kind, w_goal = first.weight.split(
                [cells, cells, cells, GOAL_ATTRIBUTES.shape[1]], dim=1)
            kind = kind.flatten(1)
            room = torch.addmm(first.bias, wall.flatten(1).float(), w_wall.T)
            r, c = torch.nonzero(kind >= 0, as_tuple=True)
            room.index_add_(0, r, w_object.T[c])
            h = room[rows] + (GOAL_ATTRIBUTES.to(room.device) @ w_goal.T)[goals]
            r, c = torch.nonzero(kind[rows] == goals[:, None], as_tuple=True)
            h.index_add_(0, r, w_kind.T[c])
        for layer in middle:
            h = layer(h)
        hidden = last.weight.shape[1]
        weight = last.weight.view(self.num_heads, NUM_ACTIONS, hidden)[heads].flatten(0, 1)
        bias = last.bias.view(self.num_heads, NUM_ACTIONS)[heads].flatten()
        return torch.addmm(bias, h, weight.T).view(len(rows), len(heads), NUM_ACTIONS)

    def _first_layer_in_walled_rooms(self, obs: np.ndarray, rows: np.ndarray, goals: np.ndarray
                                     ) -> torch.Tensor | None:
        """The first layer's pre-activations ``[R, hidden]`` (on the CPU) from the agent's
        state and the cells that hold objects, or None when a room has walls other than its
        border (or an object outside the view). The indexing in numpy, the sums by torch's
        index_add_ (the same order of additions as the view's): 2x faster than all in torch
        at 50 rooms (125 vs 250 us, one core, 2026-12-24), whose indexing costs ~10 us an op."""
        b, w, h, _ = obs.shape
        flat = obs.reshape(b, w * h, 3)
        codes = flat[..., 0]
        if ((codes == OBJECT_TO_IDX["wall"]) != _border(w, h)).any():
            return None
        agent = np.argmax(codes == AGENT_CODE, axis=1)
        state = agent * 4 + flat[np.arange(b), agent, 2]
        r, c = np.nonzero(IS_OBJECT_CODE[codes])  # each room's objects, room by room
        at = _view_position(w, h)[state[r], c]  # where in its room's view
        if (at < 0).any():
            return None
        wall_term, w_object, w_kind, goal_term = self._acting_tables(w, h)
        room = torch.from_numpy(wall_term.take(state, axis=0))
        room.index_add_(0, torch.from_numpy(r), torch.from_numpy(w_object.take(at, axis=0)))
        first = room.numpy().take(rows, axis=0) + goal_term.take(goals, axis=0)
        row_of = np.full((b, NUM_GOALS), -1)  # (room, goal) -> its row, -1 if not asked
        row_of[rows, goals] = np.arange(len(rows))
        if (row_of >= 0).sum() < len(rows):  # a (room, goal) asked twice
            return None
        row = row_of[r, GOAL_OF_CELL[codes[r, c], flat[r, c, 1]]]  # each object's own goal
        mine = row >= 0
        kind_terms = torch.from_numpy(w_kind.take(at[mine], axis=0))
        return torch.from_numpy(first).index_add_(0, torch.from_numpy(row[mine]), kind_terms)

    def _acting_tables(self, w: int, h: int) -> tuple[np.ndarray, ...]:
        """The first layer split for ``values_at``, as numpy arrays: bias plus wall term for
        each agent state of a border-walled w x h room, the object and goal-kind weights by
        view cell (rows), the goal term by goal. Kept while the weights equal those they were
        made from: compared whole while they learn (a fused optimizer step changes weights
        without moving their version counter); frozen ones (``requires_grad`` off, as a run
        loaded for acting has them) change only in place, which moves the counter: the
        parameters and their counters are compared (0.06 ms less a call at 50 rooms)."""
        first = self.body[0]
        weight, bias = first.weight.detach(), first.bias.detach()
        frozen = not (first.weight.requires_grad or first.bias.requires_grad)
        # the parameters held, so that their storage is not reused while the tables live
        mark = (first.weight, first.bias, first.weight._version, first.bias._version)
        held = self._tables
        if held[0] == (w, h):
            old = held[-1]
            if frozen and old[0] is mark[0] and old[1] is mark[1] and old[2:] == mark[2:]:
                return held[3:7]
            if not frozen and torch.equal(held[1], weight) and torch.equal(held[2], bias):
                return held[3:7]
        cells = (2 * w - 3) ** 2
        w_wall, w_object, w_kind, w_goal = weight.split(
            [cells, cells, cells, GOAL_ATTRIBUTES.shape[1]], dim=1)
        walls = np.append(_border(w, h), True)[_view_cells(w, h).numpy()]
        wall_term = torch.addmm(bias, torch.from_numpy(walls).float(), w_wall.T)
        self._tables = ((w, h), weight.clone(), bias.clone(), wall_term.numpy(),
                        w_object.T.contiguous().numpy(), w_kind.T.contiguous().numpy(),
                        (GOAL_ATTRIBUTES @ w_goal.T).numpy(), mark)
        return self._tables[3:7]


@lru_cache(maxsize=8)
def _border(w: int, h: int) -> np.ndarray:
    """Whether each cell (x * h + y) of a w x h room lies on its border, ``bool [w * h]``."""
    x, y = np.meshgrid(np.arange(w), np.arange(h), indexing="ij")
    return ((x == 0) | (x == w - 1) | (y == 0) | (y == h - 1)).flatten()


@lru_cache(maxsize=8)
def _view_position(w: int, h: int) -> np.ndarray:
    """For each agent state (as ``_view_cells``) and room cell: the cell's place in the
    egocentric view, -1 where the view does not hold it, ``[w * h * 4, w * h]``."""
    cells = _view_cells(w, h).numpy()
    position = np.full((len(cells), w * h + 1), -1)
    np.put_along_axis(position, cells, np.arange(cells.shape[1])[None], axis=1)
    return position[:, :w * h]


def build_network(network: str, obs_type: str, obs_shape: tuple[int, ...], num_heads: int,
                  hidden: int) -> nn.Module:
    """``shared-mlp`` on symbolic observations, ``per-goal-nature-cnn`` on 84 x 84 RGB."""
    if network == "per-goal-nature-cnn":
        if obs_type != "rgb" or tuple(obs_shape) != (84, 84, 3):
            raise ValueError("the per-goal Nature CNN reads 84 x 84 RGB observations")
        return PerGoalQNetwork()
    if obs_type != "symbolic":
        raise ValueError("the shared-mlp network reads symbolic observations")
    return SharedQNetwork((2 * obs_shape[0] - 3) ** 2, num_heads, hidden)


def goal_q(net: nn.Module, obs: torch.Tensor, present: torch.Tensor | None = None,
           heads: list[int] | None = None) -> torch.Tensor:
    """``[B, goals, heads, actions]``: for every goal, or, given ``present [B, goals]``, for
    the goals present only (zeros elsewhere): a room holds 2 of the 18 goals with one
    distractor, and the greedy policy looks at those alone. ``heads``: these heads only."""
    b = len(obs)
    if present is None:
        rows = torch.arange(b, device=obs.device).repeat_interleave(NUM_GOALS)
        goals = torch.arange(NUM_GOALS, device=obs.device).repeat(b)
        q = net(obs, rows, goals).view(b, NUM_GOALS, net.num_heads, NUM_ACTIONS)
        return q if heads is None else q[:, :, heads]
    heads = list(range(net.num_heads)) if heads is None else heads
    def at(rows: torch.Tensor, goals: torch.Tensor) -> torch.Tensor:
        return net.values_at(obs, rows, goals, heads) if hasattr(net, "values_at") \
            else net(obs, rows, goals)[:, heads]
    if present.device.type == "cpu":  # numpy's indexing: a few us an op, torch's ~10
        rows, goals = np.nonzero(present.numpy())
        q = np.zeros((b, NUM_GOALS, len(heads), NUM_ACTIONS), dtype=np.float32)
        q[rows, goals] = at(torch.from_numpy(rows), torch.from_numpy(goals)).detach().numpy()
        return torch.from_numpy(q)
    rows, goals = torch.nonzero(present, as_tuple=True)
    q = torch.zeros(b, NUM_GOALS, len(heads), NUM_ACTIONS, device=obs.device)
    q[rows, goals] = at(rows, goals)
    return q


class LearnedValues:
    """The value-function interface (``goalgebra.values.compose``) over trained networks: each
    learner (``dqn.Learner``) gives the value functions of its heads, ``learner.names``."""

    def __init__(self, learners: list, device: str = "cpu"):
        self.learners, self.device = learners, device
        self.obs_type = "rgb" if any(isinstance(x.net, PerGoalQNetwork) for x in learners) \
            else "symbolic"

    @torch.no_grad()
    def __call__(self, obs: np.ndarray, present: np.ndarray | None = None,
                 names: Collection[str] | None = None) -> dict[str, torch.Tensor]:
        x = torch.as_tensor(np.asarray(obs), device=self.device)
        mask = None if present is None else torch.as_tensor(np.asarray(present), dtype=torch.bool,
                                                            device=self.device)
        values = {}
        for learner in self.learners:
            heads = [i for i, name in enumerate(learner.names) if names is None or name in names]
            if heads:
                q = goal_q(learner.net, x, mask, heads).cpu()
                values.update({learner.names[i]: q[:, :, k] for k, i in enumerate(heads)})
        return values


class NatureCNN(nn.Module):
    """The paper's Appendix B: 84 x 84 x 3 -> 7 Q-values."""

    def __init__(self, outputs: int = NUM_ACTIONS):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(3, 32, 8, stride=4), nn.ReLU(),
            nn.Conv2d(32, 64, 4, stride=2), nn.ReLU(),
            nn.Conv2d(64, 64, 3, stride=1), nn.ReLU(), nn.Flatten(),
            nn.Linear(3136, 512), nn.ReLU(), nn.Linear(512, outputs))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.net(images.permute(0, 3, 1, 2).float() / 255.0)


class PerGoalQNetwork(nn.Module):
    """One Nature-CNN DQN per goal, for one value function (the paper's)."""

    num_heads = 1

    def __init__(self):
        super().__init__()
        self.goals = nn.ModuleList(NatureCNN() for _ in range(NUM_GOALS))

    @staticmethod
    def view(obs: torch.Tensor) -> torch.Tensor:
        return obs

    def forward(self, obs: torch.Tensor, rows: torch.Tensor, goals: torch.Tensor) -> torch.Tensor:
        out = torch.empty(len(rows), 1, NUM_ACTIONS, device=obs.device)
        for g in torch.unique(goals).tolist():
            sel = goals == g
            out[sel, 0] = self.goals[g](obs[rows[sel]])
        return out
