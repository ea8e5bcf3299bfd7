"""Batched rooms and rollouts: every PickUpObj room of a batch held as arrays and stepped
together, one policy call per step for the batch.

A room of ``RoomBatch`` seeded ``s`` is the room ``PickUpObjEnv.reset(seed=s)`` builds (the same
random numbers drawn in the same order, the same rejections) and steps as minigrid steps it;
``tests/test_rooms.py`` checks observations, rewards and terminations against the gymnasium
env over thousands of random action sequences. The gymnasium env stays minigrid's, for users.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from minigrid.core.constants import COLOR_TO_IDX, OBJECT_TO_IDX
from minigrid.core.grid import Grid
from minigrid.core.world_object import WorldObj
from numpy.random.bit_generator import ISeedSequence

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

    def __init__(self, seed: int | None, state: np.ndarray | None = None):
        """``state``: the seed's SeedSequence state when already computed (``_seed_states``)."""
        bits = np.random.PCG64(seed if state is None else _GivenState(state))
        self.next_word = self._words(bits).__next__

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


@dataclass(frozen=True, slots=True)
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


@dataclass(frozen=True, slots=True)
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


KEPT_ROOMS = 8192  # seeded rooms kept: evaluations and env rewards draw the same seeds again
_kept: OrderedDict[tuple, Drawn] = OrderedDict()


def _keep(key: tuple, room: Drawn) -> Drawn:
    _kept[key] = room
    if len(_kept) > KEPT_ROOMS:
        _kept.popitem(last=False)
    return room


def seeded_room(seed: int, task: str | Expr | None, num_distractors: int, size: int) -> Drawn:
    """The room ``PickUpObjEnv.reset(seed=seed)`` draws, kept (the samples of one translator
    step share their rooms)."""
    key = (seed, task, num_distractors, size)
    if key in _kept:
        _kept.move_to_end(key)
        return _kept[key]
    return _keep(key, _drawn_alone(seed, task, num_distractors, size))


def _drawn_alone(seed: int, task: str | Expr | None, num_distractors: int, size: int,
                 state: np.ndarray | None = None) -> Drawn:
    """The room of ``seed`` drawn on its own (``state``: its seed sequence's, if computed)."""
    return drawn(draw_layout(MinigridDraws(seed, state), task, num_distractors, size), size)


def forget_rooms() -> None:
    """Drop the kept rooms (benchmarks time fresh draws)."""
    _kept.clear()


# --- many rooms drawn at once ----------------------------------------------------------------
# The same draws as ``draw_layout``, for a batch of seeds: numpy's SeedSequence hashing as array
# operations (its constants: numpy/random/bit_generator.pyx), each room's PCG64 words read in one
# block, then minigrid's program run in lockstep, every rejection loop over the rooms still
# drawing; rooms that fail the reachability check are drawn again from the words that follow,
# as minigrid redraws them. A room whose words run out is drawn one at a time instead.

_MASK32 = 0xFFFFFFFF
_INIT_A, _MULT_A, _INIT_B, _MULT_B = 0x43B0D7E5, 0x931E8875, 0x8B51F9DD, 0x58F38DED
_MIX_L, _MIX_R = 0xCA01F9DD, 0x4973F715
TOGETHER = 100  # fewer new rooms than this are drawn one at a time (the lockstep gains nothing)
_WORDS = 128  # 32-bit words read per room; one with 4 distractors draws 38 (median), 66 (99%)


def _seed_states(seeds: np.ndarray) -> np.ndarray:
    """``SeedSequence(seed).generate_state(4, np.uint64)`` of each seed (``uint64 [n]``, each
    under 2**64: its entropy is at most 2 words, so the pool of 4 takes it whole)."""
    h = [_INIT_A]

    def hashmix(value: np.ndarray) -> np.ndarray:
        value = value ^ h[0]
        h[0] = h[0] * _MULT_A & _MASK32
        value = value * h[0] & _MASK32
        return value ^ value >> 16

    def mix(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        result = (x * _MIX_L - y * _MIX_R) & _MASK32
        return result ^ result >> 16

    zero = np.zeros_like(seeds)
    pool = [hashmix(w) for w in (seeds & _MASK32, seeds >> 32, zero, zero)]
    for src in range(4):
        for dst in range(4):
            if src != dst:
                pool[dst] = mix(pool[dst], hashmix(pool[src]))
    out, hb = [], _INIT_B
    for i in range(8):
        value = pool[i % 4] ^ hb
        hb = hb * _MULT_B & _MASK32
        value = value * hb & _MASK32
        out.append(value ^ value >> 16)
    return np.stack([out[2 * k] | out[2 * k + 1] << 32 for k in range(4)], axis=1)


class _GivenState(ISeedSequence):
    """A seed sequence whose state is already computed (``_seed_states``)."""

    def __init__(self, state: np.ndarray):
        self.state = state

    def generate_state(self, n_words: int, dtype=np.uint32) -> np.ndarray:
        return self.state


class _LockstepDraws:
    """``MinigridDraws.integers`` for many rooms at once, each room reading its own words."""

    def __init__(self, seeds: np.ndarray):
        # one generator a distinct seed: the jobs of an evaluation share their rooms' seeds
        distinct, of_room = np.unique(seeds, return_inverse=True)
        raw = np.empty((len(distinct), _WORDS // 2), dtype=np.uint64)
        for i, state in enumerate(_seed_states(distinct)):
            raw[i] = np.random.PCG64(_GivenState(state)).random_raw(_WORDS // 2)
        raw = raw[of_room]
        self.words = np.stack([raw & _MASK32, raw >> 32], axis=2).reshape(len(seeds), _WORDS)
        self.next = np.zeros(len(seeds), dtype=np.int64)
        self.ran_out = np.zeros(len(seeds), dtype=bool)

    def still(self, rooms: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """The rows of ``rows`` (into ``rooms``) whose room's words have not run out (those
        rooms are drawn alone)."""
        return rows[~self.ran_out[rooms[rows]]]

    def integers(self, rows: np.ndarray, high: int | np.ndarray) -> np.ndarray:
        """A draw in ``[0, high)`` for each room of ``rows`` (``high`` per row or for all)."""
        if not np.isscalar(high):  # a range per room: those of one value draw nothing
            high = np.asarray(high, dtype=np.uint64)
            out, at = np.zeros(len(rows), dtype=np.int64), np.flatnonzero(high > 1)
            for value in np.unique(high[at]).tolist():
                some = at[high[at] == value]
                out[some] = self.integers(rows[some], value)
            return out
        if high == 1 or not len(rows):
            return np.zeros(len(rows), dtype=np.int64)
        k = self.next[rows]
        self.next[rows] = k + 1
        out = k >= _WORDS
        if out.any():
            self.ran_out[rows[out]] = True
            k = np.minimum(k, _WORDS - 1)
        m = self.words[rows, k] * np.uint64(high)
        again = ((m & _MASK32) < (2**32 - high) % high) & ~out  # Lemire's rejection
        result = (m >> 32).astype(np.int64)
        if again.any():
            result[again] = self.integers(rows[again], high)
        return result


def _cells_of(bits: np.ndarray, size: int) -> np.ndarray:
    return np.stack([bits // size, bits % size], axis=-1)


def seeded_rooms(seeds: Sequence[int], tasks: Sequence[str | Expr | None], num_distractors: int,
                 size: int) -> list[Drawn]:
    """``seeded_room`` of each (seed, task), drawn together (and kept)."""
    keys = [(s, t, num_distractors, size) for s, t in zip(seeds, tasks, strict=True)]
    new = list(dict.fromkeys(key for key in keys if key not in _kept))
    if len(new) > 1 and all(0 <= key[0] < 2**64 for key in new):
        seeds_of_new = [key[0] for key in new]
        if len(new) >= TOGETHER and size * size <= 64:
            rooms = _draw_together(seeds_of_new, [key[1] for key in new], num_distractors, size)
        else:  # one at a time, the seeds hashed together
            states = _seed_states(np.array(seeds_of_new, dtype=np.uint64))
            rooms = [_drawn_alone(seed, key[1], num_distractors, size, state)
                     for seed, key, state in zip(seeds_of_new, new, states, strict=True)]
        for key, room in zip(new, rooms, strict=True):
            _keep(key, room)
    return [seeded_room(*key) for key in keys]


def _draw_together(seeds: list[int], tasks: list[str | Expr | None], num_distractors: int,
                   size: int) -> list[Drawn]:
    n, centre, k = len(seeds), size // 2, num_distractors + 1
    x, y = np.divmod(np.arange(size * size), size)
    off_centre = np.abs(x - centre) + np.abs(y - centre) > 1  # where an object may lie
    wall, floor = _walls(size)
    draws = _LockstepDraws(np.array(seeds, dtype=np.uint64))
    # every task as an index into one table: the 18 conjunctions (drawn for a room without a
    # task), then the distinct tasks given
    given = list(dict.fromkeys(t for t in tasks if t is not None))
    parsed = [_task(t) for t in [*CONJUNCTIONS, *given]]
    index_of = {t: len(CONJUNCTIONS) + i for i, t in enumerate(given)}
    of_room = np.array([-1 if t is None else index_of[t] for t in tasks], dtype=np.int64)
    accepts = np.zeros((len(parsed), NUM_GOALS), dtype=np.int64)
    for i, (_, goals_of_task, _) in enumerate(parsed):
        accepts[i, :len(goals_of_task)] = goals_of_task
    accepts_count = np.array([len(p[1]) for p in parsed])
    goals, cells = np.zeros((n, k), dtype=np.int64), np.zeros((n, k), dtype=np.int64)
    agent, direction = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
    chosen = np.zeros(n, dtype=np.int64)  # each room's task, a row of ``parsed``
    todo = np.arange(n)  # rooms still to draw (again, after a reachability rejection)
    while len(todo):
        m, every = len(todo), np.arange(len(todo))
        given_task = of_room[todo]
        conj = draws.integers(todo, np.where(given_task < 0, len(CONJUNCTIONS), 1))
        chosen[todo] = task_of = np.where(given_task < 0, conj, given_task)
        goals[todo, 0] = accepts[task_of, draws.integers(todo, accepts_count[task_of])]
        for j in range(1, k):
            goals[todo, j] = draws.integers(todo, NUM_GOALS)
        taken = np.repeat(np.array(wall)[None], m, axis=0)
        is_object = np.zeros((m, size * size), dtype=bool)
        for j in range(k):
            rows = every
            while len(rows):
                x, y = draws.integers(todo[rows], size), draws.integers(todo[rows], size)
                ok = ~taken[rows, x * size + y] & off_centre[x * size + y]
                cells[todo[rows[ok]], j] = cell = x[ok] * size + y[ok]
                taken[rows[ok], cell] = is_object[rows[ok], cell] = True
                rows = draws.still(todo, rows[~ok])
        rows = every
        while len(rows):
            free = rows
            while len(free):
                x, y = draws.integers(todo[free], size), draws.integers(todo[free], size)
                ok = ~taken[free, x * size + y]
                agent[todo[free[ok]]] = x[ok] * size + y[ok]
                free = draws.still(todo, free[~ok])
            turn = draws.integers(todo[rows], 4)
            front = agent[todo[rows]] + DIR_VEC[turn, 0] * size + DIR_VEC[turn, 1]
            direction[todo[rows]] = turn
            rows = draws.still(todo, rows[is_object[rows, front]])
        todo = todo[~_reachable(floor, cells[todo], agent[todo], size) & ~draws.ran_out[todo]]
    xy, agent_xy = _cells_of(cells, size).tolist(), _cells_of(agent, size).tolist()
    rooms = np.repeat(empty_room(size, size)[None], n, axis=0)
    kinds = np.array([(OBJECT_TO_IDX[t], COLOR_TO_IDX[c], 0) for c, t in GOALS], dtype=np.uint8)
    every = np.arange(n)
    rooms[every[:, None], cells // size, cells % size] = kinds[goals]
    obs = rooms.copy()
    obs[every, agent // size, agent % size] = np.stack(
        [np.full(n, AGENT_CODE), np.full(n, AGENT_COLOUR), direction], axis=1)
    present = np.zeros((n, NUM_GOALS), dtype=bool)
    present[every[:, None], goals] = True
    out = []
    for i, (task, g, c, a, d) in enumerate(zip(chosen.tolist(), goals.tolist(), xy, agent_xy,
                                                direction.tolist(), strict=True)):
        if draws.ran_out[i]:  # drawn alone, from the start
            out.append(_drawn_alone(seeds[i], tasks[i], num_distractors, size))
            continue
        expr, _, mask = parsed[task]
        layout = Layout(expr, tuple(g), tuple(map(tuple, c)), tuple(a), d)
        out.append(Drawn(layout, rooms[i], obs[i], present[i], mask))
    return out


def _reachable(floor: int, cells: np.ndarray, agent: np.ndarray, size: int) -> np.ndarray:
    """``env.objects_reachable`` of many rooms (``cells [n, objects]``, ``agent [n]``) on
    64-bit boards."""
    one, step = np.uint64(1), np.uint64(size)
    walkable = np.uint64(floor) & ~np.bitwise_or.reduce(one << cells.astype(np.uint64), axis=1)

    def around(c: np.ndarray) -> np.ndarray:
        return c << one | c >> one | c << step | c >> step

    reached = (one << agent.astype(np.uint64)) & walkable
    while True:
        grown = (reached | around(reached)) & walkable
        if (grown == reached).all():
            break
        reached = grown
    return np.all(around(one << cells.astype(np.uint64)) & reached[:, None] != 0, axis=1)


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

    def draw_ahead(self, seeds: Sequence[int], tasks: Sequence[str | Expr | None]) -> None:
        """Draw the rooms that ``reset_room`` will be asked for (each seed with its task) in
        one batch, where every room holds the same number of distractors."""
        if (self.distractors == self.num_distractors).all():
            seeded_rooms(seeds, tasks, self.num_distractors, self.size)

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

        self.draw_ahead([episode_seed(seed, i) for i in range(episodes) for _ in tasks],
                        [task for _ in range(episodes) for task in tasks])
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
