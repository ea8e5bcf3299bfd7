"""Deep Q-learning of the 11 goal-oriented value functions (9 primitives, MAX, MIN).

Read top to bottom: settings, learners, replay, the update, experience, the loop. The default
preset learns all 11 value functions with one network shared across goals (``qnets.py``): the
room seen from the agent and the goal's colour and type in, Q(s, g, .) of every value function
out. Every sampled transition is relabelled for every goal in its room and for all 11 tasks:
the goal-oriented reward depends only on which goal was reached, so this is exact off-policy
learning. Double DQN, Polyak-averaged target. Each head learns from its own rewards; the
identity Q_task = Q_MAX / Q_MIN is not used. Exploration, the greedy action and the bootstrap's
max range over the actions that change the room (``mask_noops``; the composed policy acts so
too): a no-op is never optimal, and where the net's error exceeded a no-op's small gap the
greedy policy repeated it until the episode timed out (every failure at 60k env steps).

The ``paper`` preset (Appendix B) is the same loop with the paper's choices: a Nature-CNN DQN
per goal on 84 x 84 RGB, each value function learned on its own with its own replay, episodes
aimed at goals from the buffer of goals reached, hard target copies, no double DQN.

A run folder (start, resume, checkpoints, the stop rule's checks and metrics) is
``dqn_run.py``; ``goalgebra train-values`` calls ``dqn_run.train``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from goalgebra.core.algebra import ACCEPTS, NUM_GOALS, VALUE_FUNCTIONS
from goalgebra.core.env import (
    DISTRACTORS,
    NO_GOAL,
    NUM_ACTIONS,
    OBS_TYPES,
    ROOM_SIZE,
    PickUpObjEnv,
    Rewards,
    noop_actions,
)
from goalgebra.core.rollout import RoomBatch
from goalgebra.options import from_preset, setting, validate
from goalgebra.values.qnets import egocentric

# --- settings ------------------------------------------------------------------------------


@dataclass(frozen=True)
class DQNConfig:
    preset: str = setting("default", "settings preset", choices=("default", "paper"))
    num_distractors: int = setting(DISTRACTORS, "distractors in each room", minimum=0,
                                   flag="distractors")
    extra_distractors: int = setting(0, "training rooms hold up to this many distractors more "
                                        "than --distractors, room by room, so that the values "
                                        "meet rooms of several sizes (the stop rule checks the "
                                        "largest)", minimum=0)
    room_size: int = setting(ROOM_SIZE, "room width and height, walls included", minimum=4)
    seed: int = setting(0, "random seed", minimum=0)
    max_steps: int = setting(300_000, "env steps, all value functions together", minimum=1)
    obs_type: str = setting("symbolic", "observation the network reads", choices=OBS_TYPES)
    network: str = setting("shared-mlp", "Q-network", choices=("shared-mlp",
                                                                "per-goal-nature-cnn"))
    separate_learners: bool = setting(False, "learn each value function on its own, with "
                                             "its own network and replay (the paper)")
    goal_buffer: bool = setting(False, "aim each episode at, and relabel with, the goals "
                                       "reached so far rather than those in the room (the paper)")
    num_envs: int = setting(16, "rooms stepped together", minimum=1)
    gamma: float = setting(0.95, "discount", above=0, minimum=0)
    lr: float = setting(5e-4, "Adam learning rate", above=0)
    batch_size: int = setting(256, "transitions per update", minimum=1)
    buffer_size: int = setting(100_000, "replay capacity (transitions)", minimum=1)
    learning_starts: int = setting(1_000, "random env steps before learning", minimum=0)
    updates_per_step: int = setting(2, "updates per vector step of num_envs env steps",
                                    minimum=1)
    double_dqn: bool = setting(True, "double DQN targets")
    tau: float = setting(0.005, "Polyak factor of the target network; 0: hard copies",
                         minimum=0)
    target_every: int = setting(1_000, "updates between hard target copies (tau 0)",
                                minimum=1)
    grad_clip: float = setting(10.0, "gradient norm clip", above=0)
    action_gap: float = setting(0.0, "advantage learning's alpha (Bellemare et al. 2016): "
                                     "each target lowered by alpha x the action's advantage "
                                     "under the target network, which widens the gaps a "
                                     "greedy policy reads; 0: plain Q-learning", minimum=0)
    mask_noops: bool = setting(True, "explore, act and bootstrap among the actions that "
                                     "change the room only (env.noop_actions), as the composed "
                                     "policy acts; symbolic rooms (the paper: every action)")
    eps_start: float = setting(1.0, "initial exploration rate", minimum=0)
    eps_end: float = setting(0.05, "final exploration rate", minimum=0)
    eps_steps: int = setting(60_000, "env steps over which epsilon anneals", minimum=1)
    rbar_min: float = setting(-0.1, "goal-oriented penalty for ending at another goal")
    hidden: int = setting(256, "hidden units of the shared network", minimum=1)
    eval_every: int = setting(10_000, "env steps between stop-rule checks", minimum=1)
    eval_episodes: int = setting(100, "episodes per task in a stop-rule check, in rooms new "
                                      "at every check", minimum=1)
    target_success: float = setting(0.98, "stop once every required task reaches this",
                                    minimum=0)
    target_conjunctions: float = setting(0.99, "... and the 18 conjunctions this, on average",
                                         minimum=0)
    checkpoint_every: int = setting(20_000, "env steps between checkpoints", minimum=1)
    device: str = setting("cpu", "torch device", choices=("cpu", "cuda"))
    value_functions: list[str] = setting(help="value functions to learn",
                                         choices=VALUE_FUNCTIONS,
                                         factory=lambda: list(VALUE_FUNCTIONS))

    def __post_init__(self):
        validate(self)
        if self.tau > 1 or self.gamma > 1 or not 0 <= self.eps_end <= self.eps_start <= 1:
            raise ValueError("tau and gamma must be at most 1, and 0 <= eps_end <= eps_start <= 1")
        if self.mask_noops and self.obs_type != "symbolic":
            raise ValueError("mask_noops reads the room from symbolic observations: pass "
                             "--no-mask-noops with obs_type rgb")
        if self.learning_starts >= self.max_steps:
            raise ValueError(f"learning_starts ({self.learning_starts}) must be below "
                             f"max_steps ({self.max_steps})")

    @property
    def rewards(self) -> Rewards:
        return Rewards(rbar_min=self.rbar_min, gamma=self.gamma)

    def room(self) -> dict:
        """The PickUpObjEnv settings of the rooms trained and evaluated on."""
        return {"num_distractors": self.num_distractors, "room_size": self.room_size,
                "obs_type": self.obs_type}

    def obs_shape(self) -> tuple[int, ...]:
        return PickUpObjEnv(**self.room()).observation_space.shape


PRESETS: dict[str, DQNConfig] = {
    "default": DQNConfig(),
    "paper": DQNConfig(preset="paper", obs_type="rgb", network="per-goal-nature-cnn",
                       separate_learners=True, goal_buffer=True, mask_noops=False,
                       num_envs=1, gamma=0.99,
                       lr=1e-3, tau=0.0, eps_end=0.1, eps_steps=1_000_000,
                       max_steps=11_000_000, double_dqn=False, eval_every=10_000,
                       checkpoint_every=10_000),
}


def make_config(preset: str = "default", **fields) -> DQNConfig:
    """The settings of ``preset`` with ``fields`` replaced."""
    return from_preset(PRESETS, preset, **fields)


TASK_ACCEPTS = torch.tensor(ACCEPTS)  # [value functions, goals]: r_MAX where True, else r_MIN

# --- learners --------------------------------------------------------------------------------


@dataclass
class Learner:
    """One network, the value functions of its heads, and its counters."""

    names: list[str]
    net: nn.Module
    target: nn.Module
    optimizer: torch.optim.Optimizer | None  # None in a run loaded for acting (load_run)
    env_steps: int = 0
    updates: int = 0
    episodes: int = 0
    finished: bool = False
    last_eval: int = 0  # env steps at the last stop-rule check

    @property
    def label(self) -> str:
        """How progress lines name it: its one value function, or how many it learns."""
        return self.names[0] if len(self.names) == 1 else f"{len(self.names)} value functions"


def adam(parameters, lr: float) -> torch.optim.Adam:
    """Adam with the fused kernel where torch has one for the device (on a CPU from torch 2.4;
    ~1 ms of a 15 ms update here), else the per-tensor loop."""
    parameters = list(parameters)
    try:
        return torch.optim.Adam(parameters, lr=lr, fused=True)
    except (RuntimeError, ValueError):
        return torch.optim.Adam(parameters, lr=lr)


# --- replay ----------------------------------------------------------------------------------

DRAWN_AHEAD = 256  # rooms of the coming episodes drawn in one batch (rollout.seeded_rooms)
REPLAY_FIELDS = ("obs", "action", "next_obs", "reached", "present")  # what a checkpoint keeps


class Replay:
    """Uniform replay of transitions with the goal reached (-1: none) and the goals present.

    With ``views`` (the shared network on symbolic rooms) it also keeps what an update would
    otherwise compute from each sampled room again and again: the egocentric views of obs and
    next_obs (``qnets.egocentric``) and next_obs's no-op actions, computed once when a
    transition is stored (20k-step runs 1.11x faster, 5 of 5 alternating pairs, 2026-12-23)."""

    def __init__(self, capacity: int, obs_shape: tuple[int, ...], views: bool = False):
        self.capacity, self.size, self.pos = capacity, 0, 0
        self.obs = np.zeros((capacity, *obs_shape), dtype=np.uint8)
        self.next_obs = np.zeros((capacity, *obs_shape), dtype=np.uint8)
        self.action = np.zeros(capacity, dtype=np.int64)
        self.reached = np.full(capacity, NO_GOAL, dtype=np.int64)
        self.present = np.zeros((capacity, NUM_GOALS), dtype=bool)
        self.views = views
        if views:
            k = 2 * obs_shape[0] - 3
            self.wall = np.zeros((capacity, 2, k, k), dtype=bool)  # [obs, next_obs]
            self.kind = np.zeros((capacity, 2, k, k), dtype=np.int8)
            self.next_noops = np.zeros((capacity, NUM_ACTIONS), dtype=bool)

    def add(self, **transitions: np.ndarray) -> None:
        idx = (self.pos + np.arange(len(transitions["action"]))) % self.capacity
        for k in REPLAY_FIELDS:
            getattr(self, k)[idx] = transitions[k]
        self._derive(idx)
        self.pos = (self.pos + len(idx)) % self.capacity
        self.size = min(self.size + len(idx), self.capacity)

    def load(self, arrays: dict[str, np.ndarray]) -> None:
        """Fill from a checkpoint's ``REPLAY_FIELDS`` and ``pos``, deriving the views again."""
        n = len(arrays["action"])
        for k in REPLAY_FIELDS:
            getattr(self, k)[:n] = arrays[k]
        self.size, self.pos = n, int(arrays["pos"][0])
        for start in range(0, n, 4096):
            self._derive(np.arange(start, min(n, start + 4096)))

    def _derive(self, idx: np.ndarray) -> None:
        if not self.views:
            return
        wall, kind = egocentric(torch.as_tensor(np.concatenate([self.obs[idx],
                                                                self.next_obs[idx]])))
        self.wall[idx] = wall.view(2, len(idx), *wall.shape[1:]).transpose(0, 1).numpy()
        self.kind[idx] = kind.view(2, len(idx), *kind.shape[1:]).transpose(0, 1).numpy()
        self.next_noops[idx] = noop_actions(self.next_obs[idx])

    def sample(self, batch: int, rng: np.random.Generator) -> dict:
        """``REPLAY_FIELDS`` of ``batch`` transitions drawn uniformly; with ``views`` also
        ``obs_view`` and ``next_obs_view`` (the network's input) and ``next_noops``."""
        idx = rng.integers(self.size, size=batch)
        out = {k: getattr(self, k)[idx] for k in REPLAY_FIELDS}
        if self.views:
            wall, kind = torch.as_tensor(self.wall[idx]), torch.as_tensor(self.kind[idx])
            out["obs_view"], out["next_obs_view"] = (wall[:, 0], kind[:, 0]), \
                (wall[:, 1], kind[:, 1])
            out["next_noops"] = self.next_noops[idx]
        return out


def new_replay(config: DQNConfig) -> Replay:
    """The replay of ``config``'s learners, keeping the views its network reads."""
    return Replay(config.buffer_size, config.obs_shape(), views=config.network == "shared-mlp")


# --- the update ------------------------------------------------------------------------------


def td_targets(learner: Learner, batch: dict[str, np.ndarray], config: DQNConfig,
               goals_from: np.ndarray | None = None
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None:
    """Goal-relabelled TD targets: each transition paired with every goal present in its room
    (or in ``goals_from``, the goal buffer), for each of the learner's value functions.
    (transition rows, goals, targets [rows, heads]), or None when there is no goal yet."""
    dev = config.device
    present = batch["present"] if goals_from is None else \
        np.broadcast_to(goals_from, batch["present"].shape)
    rows_np, goals_np = np.nonzero(present)
    if len(rows_np) == 0:  # no goal to learn about yet (an empty goal buffer)
        return None
    rows, goals = torch.as_tensor(rows_np, device=dev), torch.as_tensor(goals_np, device=dev)
    reached = torch.as_tensor(batch["reached"], device=dev)[rows]
    heads = torch.tensor([VALUE_FUNCTIONS.index(n) for n in learner.names], device=dev)
    r = config.rewards
    goal_reward = torch.where(TASK_ACCEPTS.to(dev)[heads][:, goals].T, r.success, r.failure)
    terminal = (reached != NO_GOAL)[:, None]  # [R, 1]
    reward = torch.where(reached[:, None] == goals[:, None], goal_reward, r.rbar_min)
    reward = torch.where(terminal, reward, r.step)  # [R, heads]
    with torch.no_grad():
        next_view = _view(learner, batch, "next_obs", dev)
        q_next = learner.target(next_view, rows, goals)  # [R, heads, A]
        if config.double_dqn:
            best = _without_noops(learner.net(next_view, rows, goals), batch, "next_obs", rows,
                                  config).argmax(-1, keepdim=True)
            v_next = q_next.gather(-1, best).squeeze(-1)
        else:
            v_next = _without_noops(q_next, batch, "next_obs", rows, config).amax(-1)
        return rows, goals, torch.where(terminal, reward, reward + config.gamma * v_next)


def _view(learner: Learner, batch: dict, key: str, device: str):
    """The network's input for ``batch[key]``: the replay's kept view, or computed."""
    if f"{key}_view" in batch:
        return tuple(torch.as_tensor(a, device=device) for a in batch[f"{key}_view"])
    return learner.net.view(torch.as_tensor(batch[key], device=device))


def _without_noops(q: torch.Tensor, batch: dict, key: str, rows: torch.Tensor,
                   config: DQNConfig) -> torch.Tensor:
    """``q [R, heads, A]`` with -inf at the actions that change nothing in each row's room of
    ``batch[key]`` (``mask_noops``; else as it is), for the max over actions. Next obs's are the
    replay's kept ones where the batch has them."""
    if not config.mask_noops:
        return q
    noops = batch["next_noops"] if key == "next_obs" and "next_noops" in batch \
        else noop_actions(batch[key])
    return q.masked_fill(torch.as_tensor(noops, device=q.device)[rows][:, None, :], -torch.inf)


def td_loss(learner: Learner, batch: dict[str, np.ndarray], config: DQNConfig,
            goals_from: np.ndarray | None = None) -> tuple[torch.Tensor, float] | None:
    """Huber loss of Q(s, g, a taken) against ``td_targets``; (loss, mean Q) or None."""
    if (targets := td_targets(learner, batch, config, goals_from)) is None:
        return None
    rows, goals, target = targets
    actions = torch.as_tensor(batch["action"], device=config.device)[rows]
    view = _view(learner, batch, "obs", config.device)
    q = learner.net(view, rows, goals)
    taken = actions[:, None, None].expand(-1, q.shape[1], 1)
    q_taken = q.gather(-1, taken).squeeze(-1)
    if config.action_gap:  # advantage learning: a suboptimal action's target lowered by
        with torch.no_grad():  # its advantage, the greedy action's left as it is
            q_now = learner.target(view, rows, goals)
            best = _without_noops(q_now, batch, "obs", rows, config).amax(-1)
            target = target - config.action_gap * (best - q_now.gather(-1, taken).squeeze(-1))
    return F.smooth_l1_loss(q_taken, target), float(q_taken.detach().mean())


def gradient_step(learner: Learner, replay: Replay, config: DQNConfig,
                  rng: np.random.Generator, goal_buffer: np.ndarray) -> tuple[float, float] | None:
    """One update and the target's; (TD loss, mean Q) or None when there is nothing to learn."""
    result = td_loss(learner, replay.sample(config.batch_size, rng), config,
                     goal_buffer if config.goal_buffer else None)
    if result is None:
        return None
    loss, q_mean = result
    learner.optimizer.zero_grad(set_to_none=True)
    loss.backward()
    nn.utils.clip_grad_norm_(learner.net.parameters(), config.grad_clip)
    learner.optimizer.step()
    learner.updates += 1
    with torch.no_grad():
        if config.tau > 0:
            for p, tp in zip(learner.net.parameters(), learner.target.parameters(), strict=True):
                tp.lerp_(p, config.tau)
        elif learner.updates % config.target_every == 0:
            learner.target.load_state_dict(learner.net.state_dict())
    return float(loss.detach()), q_mean


# --- experience ------------------------------------------------------------------------------


class Experience:
    """The rooms one learner acts in, each episode aimed at one goal: one present in the room,
    or (``goal_buffer``) one reached before. Each room's episode seed and actions so far are
    kept, so that a checkpoint can rebuild the rooms exactly (``dqn_run``)."""

    def __init__(self, config: DQNConfig, rng: np.random.Generator, goal_buffer: np.ndarray):
        self.rooms = RoomBatch(config.num_envs, **config.room(), rewards=config.rewards,
                               extra_distractors=config.extra_distractors)
        n = config.num_envs
        self.rng, self.goal_buffer, self.from_buffer = rng, goal_buffer, config.goal_buffer
        self.seed_base, self.started = int(rng.integers(2**31)), 0
        self.aim, self.seeds = np.zeros(n, dtype=np.int64), [0] * n
        self.actions: list[list[int]] = [[] for _ in range(n)]
        self.outcomes: list[bool] = []  # whether each finished episode reached its aim
        for i in range(n):
            self._start(i)

    def _start(self, i: int) -> None:
        if self.started % DRAWN_AHEAD == 0:
            seeds = range(self.seed_base + self.started, self.seed_base + self.started +
                          DRAWN_AHEAD)
            self.rooms.draw_ahead(seeds, [None] * DRAWN_AHEAD)
        self.seeds[i], self.actions[i] = self.seed_base + self.started, []
        self.started += 1
        self.rooms.reset_room(i, self.seeds[i])
        pool = self.goal_buffer if self.from_buffer and self.goal_buffer.any() \
            else self.rooms.present[i]
        self.aim[i] = self.rng.choice(np.flatnonzero(pool))

    def step(self, actions: np.ndarray, replay: Replay) -> int:
        """Step every room and store the transitions; returns the number of episodes ended."""
        obs, present = self.rooms.obs.copy(), self.rooms.present.copy()
        slots = np.arange(len(actions))
        next_obs, reached, ended, _ = self.rooms.step(slots, actions)
        replay.add(obs=obs, action=actions, next_obs=next_obs, reached=reached, present=present)
        self.goal_buffer[reached[reached != NO_GOAL]] = True
        for i in slots.tolist():
            self.actions[i].append(int(actions[i]))
            if ended[i]:
                self.outcomes.append(bool(reached[i] == self.aim[i]))
                self._start(i)
        self.outcomes = self.outcomes[-200:]
        return int(ended.sum())


# --- the loop --------------------------------------------------------------------------------


def learn(run, progress: bool = True, log: Callable[[str], None] = print) -> None:
    """Train each learner of ``run`` (a ``dqn_run.Run``: config, learners, random generator,
    checkpoints) until its tasks succeed or it has had its share of ``max_steps``."""
    for j, learner in enumerate(run.learners):
        if learner.finished or learner.env_steps >= run.share:
            continue
        if run.current != j:  # each learner (the paper's: each value function) its own
            run.replay, run.experience, run.current = None, None, j  # experience
        _train_learner(run, learner, progress, log)


def epsilon(config: DQNConfig, env_steps: int) -> float:
    """Linear from eps_start to eps_end over eps_steps env steps, then flat."""
    frac = min(1.0, env_steps / config.eps_steps)
    return config.eps_start + frac * (config.eps_end - config.eps_start)


def _train_learner(run, learner: Learner, progress: bool, log) -> None:
    from rich.progress import Progress

    config, rng = run.config, run.rng
    if run.replay is None:
        run.replay, run.goal_buffer = new_replay(config), \
            np.zeros(NUM_GOALS, dtype=bool)
    if run.experience is None:
        run.experience = Experience(config, rng, run.goal_buffer)
    exp, n = run.experience, config.num_envs
    head = learner.names.index("MAX") if "MAX" in learner.names else 0  # behaviour policy
    stats = (float("nan"), float("nan"))
    last_ckpt, t0, s0 = learner.env_steps, time.perf_counter(), learner.env_steps
    with Progress(disable=not progress) as bar:
        task = bar.add_task(learner.label, total=run.share,
                            completed=learner.env_steps)
        try:
            while learner.env_steps < run.share and not learner.finished:
                eps = epsilon(config, learner.env_steps)
                noops = noop_actions(exp.rooms.obs) if config.mask_noops else None
                if noops is None:
                    actions = rng.integers(NUM_ACTIONS, size=n)
                else:  # uniform over the actions that change the room
                    actions = np.where(noops, -1.0, rng.random((n, NUM_ACTIONS))).argmax(1)
                if learner.env_steps >= config.learning_starts:
                    with torch.no_grad():
                        q = learner.net(torch.as_tensor(exp.rooms.obs, device=config.device),
                                        torch.arange(n, device=config.device),
                                        torch.as_tensor(exp.aim, device=config.device))
                    q = q[:, head]
                    if noops is not None:
                        q = q.masked_fill(torch.as_tensor(noops, device=q.device), -torch.inf)
                    greedy = q.argmax(-1).cpu().numpy()
                    actions = np.where(rng.random(n) < eps, actions, greedy)
                learner.episodes += exp.step(actions, run.replay)
                learner.env_steps += n
                if learner.env_steps >= config.learning_starts:
                    for _ in range(config.updates_per_step):
                        stats = gradient_step(learner, run.replay, config, rng,
                                              run.goal_buffer) or stats
                rate = (learner.env_steps - s0) / max(1e-9, time.perf_counter() - t0)
                bar.update(task, completed=learner.env_steps)
                if learner.env_steps - learner.last_eval >= config.eval_every or \
                        learner.env_steps >= run.share:
                    run.check(learner, eps, stats, rate, log)
                if learner.env_steps - last_ckpt >= config.checkpoint_every or learner.finished:
                    last_ckpt = learner.env_steps
                    run.save(finished=False)
        except KeyboardInterrupt:  # keep everything up to this step, then stop
            run.save(finished=False)
            raise
