"""Batched rooms and rollouts: every PickUpObj room of a batch held as arrays and stepped
together, one policy call per step for the batch.

A room of ``RoomBatch`` seeded ``s`` is the room ``PickUpObjEnv.reset(seed=s)`` builds (the same
random numbers drawn in the same order, the same rejections) and steps as minigrid steps it;
``tests/test_rooms.py`` checks observations, rewards and terminations against the gymnasium
env over thousands of random action sequences. The gymnasium env stays minigrid's, for users.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from minigrid.core.constants import COLOR_TO_IDX, OBJECT_TO_IDX
from minigrid.core.grid import Grid
from minigrid.core.world_object import WorldObj

from goalgebra.core.algebra import (
    CONJUNCTIONS,
    GOALS,
    NUM_GOALS,
    Expr,
    canonical,
    describe,
    goal_indices,
    satisfiable,
)
from goalgebra.core.env import (
    AGENT_CODE,
    DIR_VEC,
    DISTRACTORS,
    FORWARD,
    GOAL_OF_CELL,
    LEFT,
    MAX_STEPS,
    NO_GOAL,
    PAPER_REWARDS,
    PICKUP,
    RGB_TILE,
    RIGHT,
    ROOM_SIZE,
    Rewards,
    check_room,
    empty_room,
    objects_reachable,
)

ROOMS = 1024  # rooms stepped together when evaluating (learned values: 1.5x faster than 128)
Policy = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""(observations [B, ...], goals present [B, G]) -> actions [B]."""
JobPolicy = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""(observations [B, ...], goals present [B, G], each row's job [B]) -> actions [B]."""
EMPTY, WALL = OBJECT_TO_IDX["empty"], OBJECT_TO_IDX["wall"]
AGENT_COLOUR = COLOR_TO_IDX["red"]  # what FullyObsWrapper writes in the agent's cell
STEP_OF_DIRECTION = [tuple(vec) for vec in DIR_VEC.tolist()]


@dataclass(frozen=True)
class Episode:
    seed: int
    success: bool
    steps: int
    goal: int  # the goal picked up; NO_GOAL (-1) when the episode ran out of steps


def episode_seed(seed: int, episode: int) -> int:
    """Episode ``i`` of a run seeded ``seed`` sees the same room whatever the policy."""
    return seed * 1_000_003 + episode


# --- drawing a room as minigrid does ---------------------------------------------------------


class MinigridDraws:
    """The integers ``PickUpObjEnv._rand_int(low, high)`` returns after ``reset(seed=seed)``.

    minigrid calls numpy's ``Generator.integers(low, high)`` once per draw (~3 us each). Its
    result is Lemire's multiply-and-reject on 32-bit words, and PCG64 hands out each 64-bit
    output as two words, low half first; reading the outputs in blocks gives the same integers
    at a tenth of the cost. A range of one value draws nothing, as in numpy."""

    BLOCK = 16  # 64-bit outputs read at a time: about what one room draws

    def __init__(self, seed: int | None):
        self.next_word = self._words(np.random.PCG64(seed)).__next__

    @classmethod
    def _words(cls, bits: np.random.PCG64) -> Iterator[int]:
        while True:
            for raw in bits.random_raw(cls.BLOCK).tolist():
                yield raw & 0xFFFFFFFF
                yield raw >> 32

    def integers(self, low: int, high: int) -> int:
        n = high - low
        if n == 1:
            return low
        m = self.next_word() * n
        if m & 0xFFFFFFFF < n:
            threshold = (2**32 - n) % n
            while m & 0xFFFFFFFF < threshold:
                m = self.next_word() * n
        return low + (m >> 32)


@dataclass(frozen=True)
class Layout:
    task: Expr
    goals: tuple[int, ...]  # each object's goal, the target first
    cells: tuple[tuple[int, int], ...]  # each object's (x, y)
    agent: tuple[int, int]
    direction: int


@lru_cache(maxsize=64)
def _task(task: str | Expr) -> tuple[Expr, tuple[int, ...], np.ndarray]:
    """The task parsed, the goals it accepts, and them as a mask ``bool [NUM_GOALS]``."""
    expr = satisfiable(task)
    accepted = goal_indices(expr)
    mask = np.zeros(NUM_GOALS, dtype=bool)
    mask[list(accepted)] = True
    return expr, accepted, mask


@lru_cache(maxsize=16)
def _walls(size: int) -> tuple[tuple[bool, ...], int]:
    """Whether each cell (x * size + y) is a wall, and the floor's cells as bits."""
    wall = tuple(x in (0, size - 1) or y in (0, size - 1) for x in range(size)
                 for y in range(size))
    return wall, sum(1 << i for i, w in enumerate(wall) if not w)


def draw_layout(draws: MinigridDraws, task: str | Expr | None, num_distractors: int,
                size: int) -> Layout:
    """``PickUpObjEnv._gen_grid`` draw for draw: (a conjunction when ``task`` is None,) the
    target's kind among those the task accepts, the distractors' kinds, each object on a free
    cell not next to the centre, the agent on a free cell and direction not facing an object;
    the whole room redrawn until every object can be reached."""
    centre, (wall, floor) = size // 2, _walls(size)
    while True:
        expr, accepted, _ = _task(CONJUNCTIONS[draws.integers(0, len(CONJUNCTIONS))]
                               if task is None else task)
        goals = [accepted[draws.integers(0, len(accepted))]]
        goals += [draws.integers(0, NUM_GOALS) for _ in range(num_distractors)]
        taken, cells = list(wall), []
        for _ in goals:
            while True:
                x, y = draws.integers(0, size), draws.integers(0, size)
                if not taken[x * size + y] and abs(x - centre) + abs(y - centre) >= 2:
                    break
            taken[x * size + y] = True
            cells.append((x, y))
        while True:
            while True:
                x, y = draws.integers(0, size), draws.integers(0, size)
                if not taken[x * size + y]:
                    break
            direction = draws.integers(0, 4)
            dx, dy = STEP_OF_DIRECTION[direction]
            if (x + dx, y + dy) not in cells:
                break
        objects = [cx * size + cy for cx, cy in cells]
        if objects_reachable(floor & ~sum(1 << i for i in objects), objects, x * size + y, size):
            return Layout(expr, tuple(goals), tuple(cells), (x, y), direction)


@dataclass(frozen=True)
class Drawn:
    """A layout and the arrays a batch copies in when a room is reset to it."""

    layout: Layout
    room: np.ndarray  # the encoding without the agent
    obs: np.ndarray  # the symbolic observation
    present: np.ndarray  # bool [NUM_GOALS]
    accepted: np.ndarray  # bool [NUM_GOALS]


def drawn(layout: Layout, size: int) -> Drawn:
    room = encode(layout, size)
    obs = room.copy()
    obs[layout.agent] = (AGENT_CODE, AGENT_COLOUR, layout.direction)
    present = np.zeros(NUM_GOALS, dtype=bool)
    present[list(layout.goals)] = True
    return Drawn(layout, room, obs, present, _task(layout.task)[2])


@lru_cache(maxsize=8192)
def seeded_room(seed: int, task: str | Expr | None, num_distractors: int, size: int) -> Drawn:
    """The room ``PickUpObjEnv.reset(seed=seed)`` draws, kept: evaluations and env rewards
    draw the same seeds again (the samples of one translator step share their rooms)."""
    return drawn(draw_layout(MinigridDraws(seed), task, num_distractors, size), size)


def encode(layout: Layout, size: int) -> np.ndarray:
    """The room's encoding without the agent, as ``Grid.encode`` writes it."""
    room = empty_room(size, size).copy()
    for g, (x, y) in zip(layout.goals, layout.cells, strict=True):
        color, type_ = GOALS[g]
        room[x, y] = (OBJECT_TO_IDX[type_], COLOR_TO_IDX[color], 0)
    return room


# --- the batch -------------------------------------------------------------------------------


def _tile_of_cell() -> np.ndarray:
    table = np.zeros((256, 256), dtype=np.int64)  # empty: tile 0
    table[WALL, COLOR_TO_IDX["grey"]] = 1
    for g, (color, type_) in enumerate(GOALS):
        table[OBJECT_TO_IDX[type_], COLOR_TO_IDX[color]] = 2 + g
    return table


TILE_OF_CELL = _tile_of_cell()
AGENT_TILE = 2 + NUM_GOALS  # + direction


@lru_cache(maxsize=4)
def tiles(tile_size: int) -> np.ndarray:
    """minigrid's own tiles, ``uint8 [tile, tile_size, tile_size, 3]``, in TILE_OF_CELL's order
    (empty, wall, the 18 objects) then the agent facing each of the 4 directions."""
    cells = [None, WorldObj.decode(WALL, COLOR_TO_IDX["grey"], 0)]
    cells += [WorldObj.decode(OBJECT_TO_IDX[t], COLOR_TO_IDX[c], 0) for c, t in GOALS]
    images = [Grid.render_tile(cell, tile_size=tile_size) for cell in cells]
    images += [Grid.render_tile(None, agent_dir=d, tile_size=tile_size) for d in range(4)]
    return np.stack(images).astype(np.uint8)  # render_tile's floats, cut as Grid.render does


class RoomBatch:
    """A fixed number of PickUpObj rooms as arrays, stepped together: ``room`` (each room's
    encoding without the agent), ``agent``/``direction``/``steps``, ``accepted`` and ``present``
    (the goals each room's task accepts and that lie in it), ``obs`` (each room's current
    observation); with ``extra_distractors`` k, room i holds ``num_distractors + i % (k + 1)``
    distractors. Evaluation (``run``), the DQN's experience, env feedback and the baseline
    all step rooms through ``reset_room`` and ``step``. Settings and their checks are
    ``PickUpObjEnv``'s."""

    def __init__(self, num_envs: int = ROOMS, num_distractors: int = DISTRACTORS,
                 room_size: int = ROOM_SIZE, max_steps: int = MAX_STEPS,
                 obs_type: str = "symbolic", rewards: Rewards = PAPER_REWARDS,
                 extra_distractors: int = 0):
        if num_envs < 1:
            raise ValueError(f"a batch needs at least one room, not {num_envs}")
        if extra_distractors < 0:
            raise ValueError(f"extra_distractors must be at least 0, not {extra_distractors}")
        check_room(num_distractors + extra_distractors, room_size, obs_type)
        self.num_distractors, self.size, self.max_steps = num_distractors, room_size, max_steps
        # room i holds num_distractors + i % (extra + 1): values that meet rooms of several sizes
        self.distractors = num_distractors + np.arange(num_envs) % (extra_distractors + 1)
        self.obs_type, self.rewards = obs_type, rewards
        n = num_envs
        self.room = np.repeat(empty_room(room_size, room_size)[None], n, axis=0)
        self.agent = np.ones((n, 2), dtype=np.int64)
        self.direction = np.zeros(n, dtype=np.int64)
        self.steps = np.zeros(n, dtype=np.int64)
        self.accepted = np.zeros((n, NUM_GOALS), dtype=bool)
        self.present = np.zeros((n, NUM_GOALS), dtype=bool)
        self.layouts: list[Layout | None] = [None] * n
        self.tasks: list[str | Expr | None] = [None] * n  # a room keeps its task, as the env
        self.draws: list[MinigridDraws | tuple | None] = [None] * n
        self.obs = self.observe(np.arange(n))
        self.env_steps = 0  # every step taken in these rooms, for the cost of what used them

    def __len__(self) -> int:
        return len(self.room)

    def reset_room(self, slot: int, seed: int | None, task: str | Expr | None = None) -> None:
        """Draw room ``slot`` afresh, as ``PickUpObjEnv.reset(seed=seed, options={"task":
        task})``: ``seed`` None goes on with the room's random numbers, ``task`` None keeps the
        room's task (a conjunction drawn per episode if it never had one)."""
        if task is not None:
            _task(task)  # refuses an unsatisfiable task before anything changes
            self.tasks[slot] = task
        task, d, size = self.tasks[slot], int(self.distractors[slot]), self.size
        if seed is not None:
            room = seeded_room(seed, task, d, size)
            self.draws[slot] = (seed, task)  # its random numbers, rebuilt if a reset goes on
        else:
            draws = self.draws[slot]
            if draws is None:
                draws = MinigridDraws(None)
            elif isinstance(draws, tuple):
                draws = MinigridDraws(draws[0])
                draw_layout(draws, self.draws[slot][1], d, size)
            self.draws[slot] = draws
            room = drawn(draw_layout(draws, task, d, size), size)
        self.layouts[slot] = room.layout
        self.room[slot], self.present[slot], self.accepted[slot] = room.room, room.present, \
            room.accepted
        self.agent[slot], self.direction[slot] = room.layout.agent, room.layout.direction
        self.steps[slot] = 0
        self.obs[slot] = room.obs if self.obs_type == "symbolic" else \
            self.observe(np.array([slot]))[0]

    def mission(self, slot: int) -> str:
        """Room ``slot``'s mission in BabyAI's wording (``info["mission"]`` of the env)."""
        layout = self.layouts[slot]
        if layout is None:
            raise ValueError(f"room {slot} has not been reset")
        return describe(layout.task, layout.goals)

    def observe(self, slots: np.ndarray) -> np.ndarray:
        """The observations of rooms ``slots``, as ``PickUpObjEnv.gen_obs`` makes them."""
        k = np.arange(len(slots))
        x, y = self.agent[slots, 0], self.agent[slots, 1]
        if self.obs_type == "symbolic":
            obs = self.room[slots]
            obs[k, x, y, 0], obs[k, x, y, 1] = AGENT_CODE, AGENT_COLOUR
            obs[k, x, y, 2] = self.direction[slots]
            return obs
        cell = TILE_OF_CELL[self.room[slots, ..., 0], self.room[slots, ..., 1]]
        cell[k, x, y] = AGENT_TILE + self.direction[slots]
        image = tiles(RGB_TILE)[cell]  # [n, width, height, tile, tile, 3]
        n, w, h, t = image.shape[:4]
        return image.transpose(0, 2, 3, 1, 4, 5).reshape(n, h * t, w * t, 3)

    def step(self, slots: np.ndarray, actions: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Step the rooms ``slots``: (next observations, goal reached or NO_GOAL, episode
        ended, task succeeded), each ``[len(slots)]``. ``obs`` moves on to the next
        observation; an ended room keeps its last one until it is reset."""
        slots = np.asarray(slots, dtype=np.int64)
        actions = np.asarray(actions, dtype=np.int64)
        pos, direction = self.agent[slots], self.direction[slots]
        front = pos + DIR_VEC[direction]
        fx, fy = front[:, 0], front[:, 1]
        ahead = self.room[slots, fx, fy]
        goal = GOAL_OF_CELL[ahead[:, 0], ahead[:, 1]]
        picked = (actions == PICKUP) & (goal != NO_GOAL)
        moves = (actions == FORWARD) & (ahead[:, 0] == EMPTY)
        self.agent[slots] = np.where(moves[:, None], front, pos)
        self.direction[slots] = (direction - (actions == LEFT) + (actions == RIGHT)) % 4
        self.room[slots[picked], fx[picked], fy[picked]] = (EMPTY, 0, 0)
        self.steps[slots] += 1
        reached = np.where(picked, goal, NO_GOAL)
        success = picked & self.accepted[slots, np.maximum(goal, 0)]
        ended = picked | (self.steps[slots] >= self.max_steps)
        next_obs = self.observe(slots)
        self.obs[slots] = next_obs
        self.env_steps += len(slots)
        return next_obs, reached, ended, success

    def reward(self, reached: np.ndarray, success: np.ndarray) -> np.ndarray:
        """The env's reward for each step ``step`` returned."""
        r = self.rewards
        return np.where(reached == NO_GOAL, r.step, np.where(success, r.success, r.failure))

    def run(self, policy: Policy, task: str | Expr, episodes: int, seed: int = 0) -> list[Episode]:
        """Run ``episodes`` episodes of ``task``; episode i is seeded ``episode_seed(seed, i)``."""
        return self.run_jobs(lambda obs, present, job: policy(obs, present), [task], episodes,
                             seed)[0]

    def run_jobs(self, act: JobPolicy, tasks: Sequence[str | Expr], episodes: int,
                 seed: int = 0) -> list[list[Episode]]:
        """Run ``episodes`` episodes of each job j, in rooms of task ``tasks[j]``, every job in
        the same batch: a room freed by one job's episode takes the next waiting episode, of
        the same job or the next one, so the batch stays full until the last episodes (and a
        step holds few jobs). Episode i of every job is seeded ``episode_seed(seed, i)``: jobs
        of one task meet the same rooms. ``act`` gets the job of each row."""
        waiting = ((j, i) for j in range(len(tasks)) for i in range(episodes))
        running: dict[int, tuple[int, int]] = {}  # room slot -> (job, episode)
        results: list[list[Episode | None]] = [[None] * episodes for _ in tasks]
        job_of_slot = np.zeros(len(self), dtype=np.int64)

        def start(slot: int) -> None:
            job, i = next(waiting, (None, None))
            if job is None:
                running.pop(slot, None)
                return
            self.reset_room(slot, episode_seed(seed, i), tasks[job])
            running[slot], job_of_slot[slot] = (job, i), job

        for slot in range(min(len(self), episodes * len(tasks))):
            start(slot)
        while running:
            slots = np.fromiter(running, dtype=np.int64)
            actions = act(self.obs[slots], self.present[slots], job_of_slot[slots])
            _, reached, ended, success = self.step(slots, np.asarray(actions))
            for k in np.flatnonzero(ended).tolist():
                slot = int(slots[k])
                job, i = running[slot]
                results[job][i] = Episode(episode_seed(seed, i), bool(success[k]),
                                          int(self.steps[slot]), int(reached[k]))
                start(slot)
        return results  # type: ignore[return-value]


def summarize(episodes: list[Episode]) -> dict[str, float | int]:
    return {"success": float(np.mean([e.success for e in episodes])),
            "episodes": len(episodes),
            "mean_steps": float(np.mean([e.steps for e in episodes]))}


def joint(policies: Sequence[Policy]) -> JobPolicy:
    """One policy for several jobs (``RoomBatch.run_jobs``): the policies' own ``join`` when
    they are of one class that has it (the composed policy passes the value functions once
    for the whole batch), otherwise each policy on its own rows."""
    kind = type(policies[0])
    if hasattr(kind, "join") and all(type(p) is kind for p in policies):
        return kind.join(policies)

    def act(obs: np.ndarray, present: np.ndarray, job: np.ndarray) -> np.ndarray:
        actions = np.zeros(len(obs), dtype=np.int64)
        for j in np.unique(job).tolist():
            rows = job == j
            actions[rows] = policies[j](obs[rows], present[rows])
        return actions
    return act


def evaluate(policy_for: Callable[[str], Policy], tasks: Iterable[str | Expr], episodes: int,
             seed: int = 0, num_envs: int = ROOMS, **env_kwargs) -> dict:
    """Success of each task's policy, as the JSON ``goalgebra evaluate --json`` prints. The
    tasks run together in one batch of ``num_envs`` rooms."""
    tasks = list(tasks)
    report = {}
    if tasks:
        batch = RoomBatch(min(num_envs, episodes * len(tasks)), **env_kwargs)
        results = batch.run_jobs(joint([policy_for(t) for t in tasks]), tasks, episodes, seed)
        report = {canonical(t): summarize(r) for t, r in zip(tasks, results, strict=True)}
    mean = float(np.mean([r["success"] for r in report.values()])) if report else 0.0
    return {"tasks": report, "mean_success": mean}
