"""BabyAI's PickUpObj room, for any task of the Boolean algebra."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import gymnasium as gym
import numpy as np
from minigrid.core.constants import COLOR_TO_IDX, DIR_TO_VEC, OBJECT_TO_IDX
from minigrid.core.world_object import Ball, Box, Key
from minigrid.envs.babyai.core.roomgrid_level import RejectSampling, RoomGridLevel

from goalgebra.core.algebra import (
    CONJUNCTIONS,
    GOALS,
    NUM_GOALS,
    Expr,
    as_expr,
    canonical,
    describe,
    goal_indices,
    goal_mask,
    satisfiable,
)
from goalgebra.core.sequences import (
    MAX_STAGES,
    SEQUENCE_WORDINGS,
    as_stages,
    canonical_sequence,
    describe_sequence,
)


@dataclass(frozen=True)
class Rewards:
    """The paper's rewards (one source of truth). ``success`` for picking up an object the
    task accepts, ``failure`` for any other object (r_MIN), ``step`` for every other step.
    ``rbar_min`` is the goal-oriented penalty for ending at a goal other than the one aimed at;
    the paper uses -0.1, theory asks for at most (r_MIN - r_MAX) x diameter."""

    success: float = 2.0
    failure: float = -0.1
    step: float = -0.1
    rbar_min: float = -0.1
    gamma: float = 1.0


PAPER_REWARDS = Rewards()
MAX_STEPS = 50
DISTRACTORS = 1  # the paper's main setting (it also runs 4)
ROOM_SIZE = 7  # BabyAI's PickupDist; walls included
NUM_ACTIONS = 7  # minigrid's actions; the DQN's last layer has one output each
LEFT, RIGHT, FORWARD, PICKUP = 0, 1, 2, 3
NO_GOAL = -1  # info["goal"] while nothing has been picked up
OBS_TYPES = ("symbolic", "rgb")
RGB_TILE = 12  # 7 cells x 12 px = the paper's 84 x 84 image for the default room
AGENT_CODE = OBJECT_TO_IDX["agent"]
DIR_VEC = np.array(DIR_TO_VEC, dtype=np.int64)  # direction -> (dx, dy): right, down, left, up


class SealedBox(Box):
    """A box that stays closed: toggling it does nothing.

    minigrid replaces a toggled box by its contents (here: nothing), which would let the agent
    delete goals, including the target. Layouts are drawn so that every object is reachable
    without moving another (as BabyAI's levels check), so removing boxes is never needed, and
    with sealed boxes the room is static until the episode ends."""

    def __init__(self, color: str):
        super().__init__(color)

    def toggle(self, env, pos) -> bool:
        return False


OBJECT_CLASSES = {"box": SealedBox, "ball": Ball, "key": Key}
OBJECT_CODES = [OBJECT_TO_IDX[kind] for kind in OBJECT_CLASSES]
IS_OBJECT_CODE = np.isin(np.arange(256), OBJECT_CODES)  # by cell code: a lookup, not np.isin


@lru_cache(maxsize=16)
def empty_room(width: int, height: int) -> np.ndarray:
    """The encoding of a room with walls only, ``uint8 [width, height, 3]`` (cached: copy it)."""
    room = np.zeros((width, height, 3), dtype=np.uint8)
    room[..., 0] = OBJECT_TO_IDX["empty"]
    room[[0, -1], :] = room[:, [0, -1]] = (OBJECT_TO_IDX["wall"], COLOR_TO_IDX["grey"], 0)
    return room


def goal_of_object(obj) -> int:
    return GOALS.index((obj.color, obj.type))


def _goal_of_cell() -> np.ndarray:
    table = np.full((256, 256), NO_GOAL, dtype=np.int64)
    for g, (color, type_) in enumerate(GOALS):
        table[OBJECT_TO_IDX[type_], COLOR_TO_IDX[color]] = g
    return table


GOAL_OF_CELL = _goal_of_cell()
"""Goal index of a cell of the symbolic encoding, ``GOAL_OF_CELL[object code, colour code]``;
NO_GOAL where the cell holds no object (empty, wall, agent)."""


def noop_actions(obs: np.ndarray) -> np.ndarray:
    """Which actions change nothing, ``bool [B, actions]``, in rooms seen whole (symbolic
    observations ``[B, W, H, 3]`` of PickUpObj or PickUpSeq): forward unless the cell ahead is
    empty, pickup unless it holds an object, and drop, toggle and done always (nothing is
    carried after a pickup, boxes are sealed: ``SealedBox``). A no-op's value is
    r_step + gamma V(s) < V(s), so the optimal policy never takes one."""
    obs = np.asarray(obs)
    b, w, h = obs.shape[:3]
    flat = np.argmax(obs[..., 0].reshape(b, -1) == AGENT_CODE, axis=1)
    x, y = flat // h, flat % h
    dx, dy = DIR_VEC[obs[np.arange(b), x, y, 2].astype(np.int64)].T
    ahead = obs[np.arange(b), x + dx, y + dy, 0]
    noops = np.ones((b, NUM_ACTIONS), dtype=bool)
    noops[:, [LEFT, RIGHT]] = False
    noops[:, FORWARD] = ahead != OBJECT_TO_IDX["empty"]
    noops[:, PICKUP] = ~IS_OBJECT_CODE[ahead]
    return noops


def check_room(num_distractors: int, room_size: int, obs_type: str) -> None:
    """Refuse room settings PickUpObj cannot draw (ValueError naming the setting)."""
    if obs_type not in OBS_TYPES:
        raise ValueError(f"obs_type must be one of {OBS_TYPES}, not {obs_type!r}")
    if room_size < 4:
        raise ValueError(f"room_size must be at least 4, not {room_size}")
    if not 0 <= num_distractors < (room_size - 2) ** 2 // 3:
        raise ValueError(f"{num_distractors} distractors do not fit a room of size {room_size}")


def objects_reachable(walkable: int, objects: list[int], start: int, height: int) -> bool:
    """BabyAI's ``check_objs_reachable``: every object borders a cell that the agent can walk
    to from ``start`` without moving anything. Cells are the bits of one integer (cell x, y is
    bit x * height + y): ``walkable`` the empty cells, ``objects`` and ``start`` bit indices. A
    flood fill by shifts; the room's walls border it, so a shift never wraps onto a walkable
    cell."""

    def around(cells: int) -> int:
        return cells << 1 | cells >> 1 | cells << height | cells >> height

    reached = (1 << start) & walkable
    while True:
        grown = (reached | around(reached)) & walkable
        if grown == reached:
            break
        reached = grown
    return all(around(1 << i) & reached for i in objects)


class PickUpObjEnv(RoomGridLevel):
    """
    ## Description

    BabyAI's PickUpObj room: one room with a target and ``num_distractors`` other objects, each
    of the 18 kinds (3 types x 6 colours) drawn uniformly. The target is drawn from the kinds
    the task accepts, so the room can be generated for any Boolean task, e.g.
    ``pickup_ball and not pickup_red``. Layouts in which an object cannot be reached without
    moving another are rejected and redrawn, as BabyAI does (``check_objs_reachable``).

    ## Mission Space

    BabyAI's wording, e.g. "pick up the red ball" ("a red ball" when another object in the room
    matches), and for extended tasks "pick up a ball that is not red", "pick up a red or blue
    key". The task's expression is ``env.task``; ``info["task"]`` has its canonical text.

    ## Action Space

    minigrid's 7 actions: 0 left, 1 right, 2 forward, 3 pickup, 4 drop, 5 toggle, 6 done.
    Drop, done, and toggle do nothing here (boxes are sealed: see ``SealedBox``).

    ## Observation

    ``obs_type="symbolic"`` (default): the whole room as minigrid's grid encoding,
    ``uint8 [width, height, 3]`` of (object, colour, state), with the agent's cell written as
    (10, 0, direction) as ``FullyObsWrapper`` does. ``obs_type="rgb"``: the whole room rendered
    at 12 px per cell, ``uint8 [84, 84, 3]`` for the default 7 x 7 room (the paper's input).

    ## Rewards

    The paper's: +2 for picking up an object the task accepts, -0.1 for any other pickup and for
    every other step (``Rewards``).

    ## Termination

    Any pickup ends the episode; ``info["goal"]`` is the goal index of the object picked
    (``GOALS[goal]`` is its (colour, type); -1 before any pickup) and ``info["success"]``
    whether the task accepts it.
    Truncated after ``max_steps`` (50) steps.

    ## Registered Configurations

    - ``goalgebra/PickUpObj-v0``: 1 distractor, symbolic observation
    - ``goalgebra/PickUpObj-4Dist-v0``: 4 distractors, symbolic observation
    - ``goalgebra/PickUpObjRGB-v0``: 1 distractor, 84 x 84 RGB observation
    - ``goalgebra/PickUpObjRGB-4Dist-v0``: 4 distractors, 84 x 84 RGB observation

    Without a task, each episode's task is one of the paper's 18 conjunctions, drawn uniformly;
    ``reset(options={"task": ...})`` sets the task from that episode on.
    """

    def __init__(
        self,
        task: str | Expr | None = None,
        num_distractors: int = DISTRACTORS,
        room_size: int = ROOM_SIZE,
        max_steps: int = MAX_STEPS,
        obs_type: str = "symbolic",
        rewards: Rewards = PAPER_REWARDS,
        render_mode: str | None = None,
    ):
        check_room(num_distractors, room_size, obs_type)
        self._fixed_task = None if task is None else satisfiable(task)
        self.task: Expr | None = self._fixed_task
        self.num_distractors = num_distractors
        self.obs_type = obs_type
        self.rewards = rewards
        super().__init__(num_rows=1, num_cols=1, room_size=room_size, max_steps=max_steps,
                         render_mode=render_mode, highlight=False, tile_size=32)
        if obs_type == "symbolic":
            shape = (self.width, self.height, 3)
        else:
            shape = (self.height * RGB_TILE, self.width * RGB_TILE, 3)
        self.observation_space = gym.spaces.Box(0, 255, shape, dtype=np.uint8)

    # --- generation -----------------------------------------------------------------------

    def _gen_grid(self, width: int, height: int) -> None:
        # RoomGridLevel's loop prints every rejection; this one redraws quietly.
        while True:
            try:
                super(RoomGridLevel, self)._gen_grid(width, height)
                self.gen_mission()
                break
            except RejectSampling:
                continue

    def gen_mission(self) -> None:
        self.task = self._fixed_task
        if self.task is None:
            self.task = as_expr(CONJUNCTIONS[self._rand_int(0, len(CONJUNCTIONS))])
        accepted = goal_indices(self.task)
        self.room_goals = self._place([accepted[self._rand_int(0, len(accepted))]])
        self.mission = describe(self.task, self.room_goals)
        self._accepted = goal_mask(self.task)
        self._task_text = canonical(self.task)

    def _place(self, targets: list[int]) -> tuple[int, ...]:
        """Draw the distractors' kinds after the targets', then place the objects and the agent
        as BabyAI's PickupDist does: objects first (not next to the room's centre), then the
        agent, never right in front of an object. Every kind, the targets first."""
        kinds = targets + [self._rand_int(0, NUM_GOALS) for _ in range(self.num_distractors)]
        for k in kinds:
            color, type_ = GOALS[k]
            self.place_in_room(0, 0, OBJECT_CLASSES[type_](color))
        self.place_agent(0, 0)
        self._static = self._encode_room()  # the room is static: encode it once
        if not self.objects_reachable():
            raise RejectSampling("an object cannot be reached without moving another")
        self._present = np.zeros(NUM_GOALS, dtype=bool)
        self._present[kinds] = True
        return tuple(int(k) for k in kinds)

    def _encode_room(self) -> np.ndarray:
        """``grid.encode()`` of the room, from its few objects rather than cell by cell."""
        room = empty_room(self.width, self.height).copy()
        for obj in self.room_grid[0][0].objs:
            room[obj.cur_pos[0], obj.cur_pos[1]] = obj.encode()
        return room

    def objects_reachable(self) -> bool:
        codes = self._static[..., 0]
        walkable = np.packbits((codes == OBJECT_TO_IDX["empty"]).ravel(), bitorder="little")
        objects = np.flatnonzero(GOAL_OF_CELL[codes, self._static[..., 1]] != NO_GOAL)
        x, y = self.agent_pos
        return objects_reachable(int.from_bytes(walkable.tobytes(), "little"), objects.tolist(),
                                 int(x) * self.height + int(y), self.height)

    # --- gymnasium API --------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if options and "task" in options:
            self._fix_task(options["task"])
        obs, _ = super(RoomGridLevel, self).reset(seed=seed)
        return obs, self._info(NO_GOAL)

    def _fix_task(self, task) -> None:
        self._fixed_task = satisfiable(task)

    def _picked_by(self, action: int):
        """The object ``action`` picks up (None: none), its cell emptied in the static room
        (the room is static but for the cell picked from)."""
        fwd = self.grid.get(*self.front_pos)
        if action != self.actions.pickup or fwd is None or not fwd.can_pickup():
            return None
        x, y = self.front_pos
        self._static[x, y] = (OBJECT_TO_IDX["empty"], 0, 0)
        return fwd

    def step(self, action: int):
        picked = self._picked_by(action)
        obs, _, _, truncated, _ = super(RoomGridLevel, self).step(action)
        goal = NO_GOAL if picked is None else goal_of_object(picked)
        if goal == NO_GOAL:
            reward = self.rewards.step
        elif self._accepted >> goal & 1:
            reward = self.rewards.success
        else:
            reward = self.rewards.failure
        terminated = goal != NO_GOAL
        return obs, reward, terminated, truncated and not terminated, self._info(goal)

    def _info(self, goal: int) -> dict[str, Any]:
        return {"mission": self.mission, "task": self._task_text, "goal": goal,
                "success": goal != NO_GOAL and bool(self._accepted >> goal & 1),
                "goals_present": self._present.copy()}

    def gen_obs(self) -> np.ndarray:
        if self.obs_type == "rgb":
            return self.get_frame(highlight=False, tile_size=RGB_TILE)
        obs = self._static.copy()
        x, y = self.agent_pos
        obs[x, y] = (AGENT_CODE, COLOR_TO_IDX["red"], self.agent_dir)
        return obs


class PickUpSeqEnv(PickUpObjEnv):
    """
    ## Description

    The PickUpObj room with a mission in time: a sequence of 2 or 3 stages, each a Boolean
    task, e.g. ``pickup_red and pickup_ball then pickup_key and not pickup_blue``. Picking up an
    object the current stage accepts removes it and moves on to the next stage; picking up any
    other object fails the episode. The room holds one object drawn for each stage (from the
    kinds that stage accepts) and ``num_distractors`` others; as BabyAI, layouts in which an
    object cannot be reached without moving another are redrawn, so every stage can still be
    met after the earlier ones (removing an object only frees cells, and each stage keeps its
    own object when each earlier stage takes its own).

    ## Mission Space

    BabyAI's wording of sequences: "pick up the red ball, then pick up a key that is not blue"
    (``wording="then"``), or "after" ("pick up a key ... after you pick up the red ball"),
    "before", "first", "and then" (``sequences.SEQUENCE_WORDINGS``). ``env.stages`` holds the
    stages; ``info["task"]`` the canonical text, ``info["stage"]`` the current stage's index.

    ## Action Space

    minigrid's 7 actions, as ``PickUpObjEnv``.

    ## Observation

    As ``PickUpObjEnv`` (symbolic or 84 x 84 RGB); objects picked up are gone from it.

    ## Rewards

    +2 for the pickup that completes the last stage; -0.1 for a wrong pickup and for every other
    step, the pickups that complete earlier stages included (``Rewards``).

    ## Termination

    Success when the last stage is done, failure on a pickup the current stage does not accept.
    Truncated when a stage has taken ``max_steps`` (50) steps.

    ## Registered Configurations

    - ``goalgebra/PickUpSeq-v0``: 1 distractor, symbolic observation
    - ``goalgebra/PickUpSeq-4Dist-v0``: 4 distractors, symbolic observation
    - ``goalgebra/PickUpSeqRGB-v0``: 1 distractor, 84 x 84 RGB observation

    Without a sequence, each episode's is ``num_stages`` distinct conjunctions, drawn uniformly;
    ``reset(options={"task": ...})`` sets it from that episode on.
    """

    def __init__(self, task=None, num_distractors: int = DISTRACTORS,
                 room_size: int = ROOM_SIZE, max_steps: int = MAX_STEPS,
                 obs_type: str = "symbolic", rewards: Rewards = PAPER_REWARDS,
                 render_mode: str | None = None, num_stages: int = 2,
                 wording: str = "then"):
        if not 1 <= num_stages <= MAX_STAGES:
            raise ValueError(f"num_stages must be 1 to {MAX_STAGES}, not {num_stages}")
        if wording not in SEQUENCE_WORDINGS:
            raise ValueError(f"wording must be one of {SEQUENCE_WORDINGS}, not {wording!r}")
        self._fixed_stages = None if task is None else as_stages(task)
        stages = len(self._fixed_stages) if self._fixed_stages else num_stages
        check_room(0, room_size, obs_type)
        if not 0 <= num_distractors < (room_size - 2) ** 2 // 3 + 1 - stages:
            raise ValueError(f"{stages} stages and {num_distractors} distractors do not fit a "
                             f"room of size {room_size}")
        self.num_stages, self.wording = num_stages, wording
        self.stages = self._fixed_stages
        self.stage = 0
        super().__init__(None, num_distractors, room_size, max_steps, obs_type, rewards,
                         render_mode)
        self.stage_limit, self.max_steps = max_steps, 10**9  # truncation is per stage

    def gen_mission(self) -> None:
        stages = self._fixed_stages
        if stages is None:  # distinct conjunctions
            picks: list[int] = []
            while len(picks) < self.num_stages:
                k = self._rand_int(0, len(CONJUNCTIONS))
                if k not in picks:
                    picks.append(k)
            stages = as_stages(tuple(CONJUNCTIONS[k] for k in picks))
        targets = []
        for stage in stages:
            accepted = goal_indices(stage)
            targets.append(accepted[self._rand_int(0, len(accepted))])
        self.room_goals = self._place(targets)  # each stage's object, then the distractors
        self.stages, self.stage, self.stage_steps = stages, 0, 0
        self.mission = describe_sequence(stages, self.room_goals, self.wording)
        self._masks = [goal_mask(s) for s in stages]
        self._task_text = canonical_sequence(stages)
        self.task = stages[0]

    def _fix_task(self, task) -> None:
        self._fixed_stages = as_stages(task)

    def step(self, action: int):
        picked = self._picked_by(action)
        obs, _, _, _, _ = super(RoomGridLevel, self).step(action)
        self.carrying = None  # an object picked up is gone: the next stage picks again
        self.stage_steps += 1
        goal = NO_GOAL if picked is None else goal_of_object(picked)
        reward, terminated = self.rewards.step, False
        if goal != NO_GOAL:
            left = GOAL_OF_CELL[self._static[..., 0], self._static[..., 1]]
            self._present[goal] = bool((left == goal).any())  # another of its kind may stay
            if self._masks[self.stage] >> goal & 1:
                self.stage, self.stage_steps = self.stage + 1, 0
                if self.stage == len(self.stages):
                    reward, terminated = self.rewards.success, True
                else:
                    self.task = self.stages[self.stage]
            else:
                reward, terminated = self.rewards.failure, True
        truncated = not terminated and self.stage_steps >= self.stage_limit
        return obs, reward, terminated, truncated, self._info(goal)

    def _info(self, goal: int) -> dict[str, Any]:
        done = self.stage == len(self.stages) if self.stages else False
        return {"mission": self.mission, "task": self._task_text, "goal": goal,
                "stage": self.stage, "success": done,
                "goals_present": self._present.copy()}
