"""Deep Q-learning of the 11 goal-oriented value functions (9 primitives, MAX, MIN).

Two presets, one training loop (read top to bottom: config, observations, networks, replay,
update, loop):

- ``default``: one network shared across goals and value functions. Its input is the room
  seen from the agent (walls, objects, and the objects of the goal's kind, on an egocentric
  grid) with the goal's colour and type; its output is Q(s, g, .) for all 11 value functions
  at once. Every sampled transition is relabelled for
  every goal present in its room and for all 11 tasks: the goal-oriented reward depends only
  on which goal was reached, so this is exact off-policy learning. Double DQN, Polyak-averaged
  target, gamma 0.95, rooms stepped together, the symbolic observation. Each head is learned
  from its own rewards; the identity Q_task = Q_MAX / Q_MIN is not used.
- ``paper``: Appendix B of the paper. 84 x 84 RGB input; each value function is learned on
  its own, by a separate Nature-CNN DQN per goal; Adam 1e-3, batch 256, hard target copy every
  1,000 steps, epsilon 1.0 -> 0.1 over 1,000,000 steps, 1,000 random steps first, a goal drawn
  from the goal buffer (goals reached so far) for each episode; each value function trains
  until its task succeeds in >= 98% of evaluation episodes.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from minigrid.core.constants import OBJECT_TO_IDX
from safetensors import SafetensorError
from safetensors.numpy import load_file as load_numpy
from safetensors.numpy import save_file as save_numpy
from safetensors.torch import load_file, save_file
from torch import nn

from goalgebra.algebra import (
    COLORS,
    NUM_GOALS,
    PRIMITIVE_MASKS,
    PRIMITIVES,
    TYPES,
    VALUE_FUNCTIONS,
)
from goalgebra.env import AGENT_CODE, GOAL_OF_CELL, NO_GOAL, PickUpObjEnv, Rewards
from goalgebra.exact import NUM_ACTIONS

# --- configuration -------------------------------------------------------------------------


@dataclass
class DQNConfig:
    preset: str = "default"
    num_distractors: int = 1
    room_size: int = 7
    seed: int = 0
    max_steps: int = 300_000  # env steps, all value functions together
    obs_type: str = "symbolic"
    network: str = "shared-mlp"  # shared-mlp | per-goal-nature-cnn
    num_envs: int = 16
    gamma: float = 0.95
    lr: float = 5e-4
    batch_size: int = 256
    buffer_size: int = 100_000
    learning_starts: int = 1_000  # random steps that fill the replay and goal buffers
    updates_per_step: int = 2  # gradient updates per vector step (of num_envs env steps)
    double_dqn: bool = True
    tau: float = 0.005  # Polyak averaging of the target network; 0 means hard copies
    target_every: int = 1_000  # updates between hard copies (tau = 0)
    eps_start: float = 1.0
    eps_end: float = 0.05
    eps_steps: int = 60_000  # env steps over which epsilon anneals
    rbar_min: float = -0.1
    hidden: int = 256
    eval_every: int = 20_000  # env steps
    eval_episodes: int = 30  # per task, on seeds kept apart from the reported evaluation
    target_success: float = 0.98
    checkpoint_every: int = 20_000
    device: str = "cpu"
    value_functions: list[str] = field(default_factory=lambda: list(VALUE_FUNCTIONS))

    @property
    def rewards(self) -> Rewards:
        return Rewards(rbar_min=self.rbar_min, gamma=self.gamma)

    def room(self) -> dict:
        """The PickUpObjEnv settings of the rooms trained and evaluated on."""
        return {"num_distractors": self.num_distractors, "room_size": self.room_size,
                "obs_type": self.obs_type}

    def obs_shape(self) -> tuple[int, ...]:
        return PickUpObjEnv(**self.room()).observation_space.shape


PRESETS: dict[str, dict] = {
    "default": {},
    "paper": {"obs_type": "rgb", "network": "per-goal-nature-cnn", "num_envs": 1, "gamma": 0.99,
              "lr": 1e-3, "batch_size": 256, "tau": 0.0, "target_every": 1_000,
              "eps_start": 1.0, "eps_end": 0.1, "eps_steps": 1_000_000, "max_steps": 11_000_000,
              "buffer_size": 100_000, "learning_starts": 1_000, "double_dqn": False,
              "eval_every": 10_000, "checkpoint_every": 10_000, "eval_episodes": 50},
}


def make_config(preset: str = "default", **overrides) -> DQNConfig:
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    fields = {f.name for f in dataclasses.fields(DQNConfig)}
    unknown = set(overrides) - fields
    if unknown:
        raise ValueError(f"unknown setting {sorted(unknown)[0]!r}")
    return DQNConfig(preset=preset, **{**PRESETS[preset], **overrides})


# The reward of reaching goal g' when aiming at g, for each of the 11 tasks:
# r_task(g) when g' == g (2 if the task accepts g, else -0.1), else rbar_MIN.
TASK_ACCEPTS = torch.tensor([[bool(PRIMITIVE_MASKS[v] >> g & 1) if v in PRIMITIVE_MASKS
                              else v == "MAX" for g in range(NUM_GOALS)] for v in VALUE_FUNCTIONS])


# --- observations --------------------------------------------------------------------------

_KIND_OF_CELL = torch.from_numpy(GOAL_OF_CELL)  # [object code, colour code] -> goal, or -1
GOAL_ATTRIBUTES = torch.zeros(NUM_GOALS, len(COLORS) + len(TYPES))  # colour and type one-hot
for _g in range(NUM_GOALS):
    GOAL_ATTRIBUTES[_g, _g // len(TYPES)] = 1
    GOAL_ATTRIBUTES[_g, len(COLORS) + _g % len(TYPES)] = 1
_DIR = torch.tensor([(1, 0), (0, 1), (-1, 0), (0, -1)])  # minigrid's DIR_TO_VEC


def egocentric(obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The whole room seen from the agent: ``[B, K, K]`` wall and goal-index grids, K = 2W - 3,
    the agent at the centre facing up (row 0 is farthest ahead). Moving and turning act the
    same everywhere in this frame, so what is learned in one place holds in all of them."""
    b, w, h, _ = obs.shape
    dev = obs.device
    codes, colors = obs[..., 0].long(), obs[..., 1].long()
    agent = torch.argmax((codes == AGENT_CODE).view(b, -1).int(), dim=1)
    ax, ay = agent // h, agent % h
    d = obs.reshape(b, -1, 3)[torch.arange(b, device=dev), agent, 2].long()
    reach = w - 2
    ahead = torch.arange(reach, -reach - 1, -1, device=dev)[:, None]  # rows: distance ahead
    side = torch.arange(-reach, reach + 1, device=dev)[None, :]  # columns: to the right
    dirs = _DIR.to(dev)
    fx, fy = dirs[d, 0][:, None, None], dirs[d, 1][:, None, None]
    x = ax[:, None, None] + ahead * fx - side * fy
    y = ay[:, None, None] + ahead * fy + side * fx
    inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
    xi, yi = x.clamp(0, w - 1), y.clamp(0, h - 1)
    rows = torch.arange(b, device=dev)[:, None, None]
    cell_codes, cell_colors = codes[rows, xi, yi], colors[rows, xi, yi]
    wall = ~inside | (cell_codes == OBJECT_TO_IDX["wall"])
    kind = torch.where(inside, _KIND_OF_CELL.to(dev)[cell_codes, cell_colors], -1)
    return wall, kind


# --- networks ------------------------------------------------------------------------------


class SharedQNetwork(nn.Module):
    """Q(s, g, .) for every value function, the goal given as input (default preset).

    Input: the room seen from the agent (walls, objects, objects of the goal's kind) and the
    goal's colour and type; output: ``[heads, actions]``."""

    def __init__(self, view_cells: int, num_heads: int, hidden: int = 256):
        super().__init__()
        self.num_heads = num_heads
        self.body = nn.Sequential(
            nn.Linear(3 * view_cells + GOAL_ATTRIBUTES.shape[1], hidden), nn.ReLU(),
            nn.Linear(hidden, hidden), nn.ReLU(),
            nn.Linear(hidden, num_heads * NUM_ACTIONS),
        )

    @staticmethod
    def view(obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return egocentric(obs)

    def forward(self, obs, rows: torch.Tensor, goals: torch.Tensor) -> torch.Tensor:
        """obs ``[B, W, H, 3]`` uint8 (or its ``view``, computed once for several passes);
        rows, goals ``[R]``: the observation and goal of each row. Returns
        ``[R, heads, actions]``."""
        wall, kind = obs if isinstance(obs, tuple) else egocentric(obs)
        kind = kind[rows]
        x = torch.cat([wall[rows].flatten(1), (kind >= 0).flatten(1),
                       (kind == goals[:, None, None]).flatten(1)], dim=1).float()
        x = torch.cat([x, GOAL_ATTRIBUTES.to(x.device)[goals]], dim=1)
        return self.body(x).view(len(rows), self.num_heads, NUM_ACTIONS)


class NatureCNN(nn.Module):
    """Mnih et al. (2015), as in the paper's Appendix B: 84 x 84 x 3 -> 7 Q-values."""

    def __init__(self, outputs: int = NUM_ACTIONS):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(3, 32, 8, stride=4), nn.ReLU(),
            nn.Conv2d(32, 64, 4, stride=2), nn.ReLU(),
            nn.Conv2d(64, 64, 3, stride=1), nn.ReLU(), nn.Flatten(),
            nn.Linear(3136, 512), nn.ReLU(),
            nn.Linear(512, outputs),
        )

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.net(images.permute(0, 3, 1, 2).float() / 255.0)


class PerGoalQNetwork(nn.Module):
    """One Nature-CNN DQN per goal, for one value function (paper preset)."""

    num_heads = 1

    @staticmethod
    def view(obs: torch.Tensor) -> torch.Tensor:
        return obs

    def __init__(self):
        super().__init__()
        self.goals = nn.ModuleList(NatureCNN() for _ in range(NUM_GOALS))

    def forward(self, obs: torch.Tensor, rows: torch.Tensor, goals: torch.Tensor) -> torch.Tensor:
        out = torch.empty(len(rows), 1, NUM_ACTIONS, device=obs.device)
        for g in torch.unique(goals).tolist():
            sel = goals == g
            out[sel, 0] = self.goals[g](obs[rows[sel]])
        return out


def build_network(config: DQNConfig, obs_shape: tuple[int, ...], num_heads: int) -> nn.Module:
    if config.network == "shared-mlp":
        if config.obs_type != "symbolic":
            raise ValueError("the shared-mlp network reads symbolic observations")
        return SharedQNetwork((2 * obs_shape[0] - 3) ** 2, num_heads, config.hidden)
    if config.network == "per-goal-nature-cnn":
        if config.obs_type != "rgb" or obs_shape[:2] != (84, 84):
            raise ValueError("the per-goal Nature CNN reads 84 x 84 RGB observations")
        return PerGoalQNetwork()
    raise ValueError(f"unknown network {config.network!r}")


def all_goal_q(net: nn.Module, obs: torch.Tensor) -> torch.Tensor:
    """``[B, goals, heads, actions]`` for every goal."""
    b = len(obs)
    rows = torch.arange(b, device=obs.device).repeat_interleave(NUM_GOALS)
    goals = torch.arange(NUM_GOALS, device=obs.device).repeat(b)
    return net(obs, rows, goals).view(b, NUM_GOALS, net.num_heads, NUM_ACTIONS)


# --- a learner: the value functions one network learns ---------------------------------------


@dataclass
class Learner:
    names: list[str]  # the value functions of the network's heads
    net: nn.Module
    target: nn.Module
    optimizer: torch.optim.Optimizer
    env_steps: int = 0
    updates: int = 0
    episodes: int = 0
    finished: bool = False


class LearnedValues:
    """The value-function interface (``goalgebra.values``) over trained learners."""

    def __init__(self, learners: list[Learner], device: str = "cpu"):
        self.learners = learners
        self.device = device

    @torch.no_grad()
    def __call__(self, obs: np.ndarray) -> dict[str, torch.Tensor]:
        x = torch.as_tensor(np.asarray(obs), device=self.device)
        values = {}
        for learner in self.learners:
            q = all_goal_q(learner.net, x)
            for i, name in enumerate(learner.names):
                values[name] = q[:, :, i].cpu()
        return values


# --- replay --------------------------------------------------------------------------------


class Replay:
    """Uniform replay of transitions with the goal reached (-1: none) and the goals present."""

    def __init__(self, capacity: int, obs_shape: tuple[int, ...]):
        self.capacity, self.size, self.pos = capacity, 0, 0
        self.obs = np.zeros((capacity, *obs_shape), dtype=np.uint8)
        self.next_obs = np.zeros((capacity, *obs_shape), dtype=np.uint8)
        self.action = np.zeros(capacity, dtype=np.int64)
        self.reached = np.full(capacity, NO_GOAL, dtype=np.int64)
        self.present = np.zeros((capacity, NUM_GOALS), dtype=bool)

    def add(self, obs, action, next_obs, reached, present) -> None:
        n = len(obs)
        idx = (self.pos + np.arange(n)) % self.capacity
        self.obs[idx], self.action[idx], self.next_obs[idx] = obs, action, next_obs
        self.reached[idx], self.present[idx] = reached, present
        self.pos = (self.pos + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        idx = rng.integers(self.size, size=batch)
        return {k: getattr(self, k)[idx] for k in ("obs", "action", "next_obs", "reached",
                                                     "present")}

    def arrays(self) -> dict[str, np.ndarray]:
        arrays = {k: getattr(self, k)[:self.size] for k in ("obs", "action", "next_obs",
                                                             "reached", "present")}
        arrays["pos"] = np.array([self.pos])
        return arrays

    def load(self, arrays: dict[str, np.ndarray]) -> None:
        n = len(arrays["action"])
        for k in ("obs", "action", "next_obs", "reached", "present"):
            getattr(self, k)[:n] = arrays[k]
        self.size, self.pos = n, int(arrays["pos"][0])


# --- the update ----------------------------------------------------------------------------


def td_loss(learner: Learner, batch: dict[str, np.ndarray], config: DQNConfig,
            goals_from: np.ndarray | None = None) -> tuple[torch.Tensor, float] | None:
    """Goal-relabelled TD loss: each transition is paired with every goal present in its room
    (or in ``goals_from``, the goal buffer), for each of the learner's value functions."""
    dev = config.device
    present = batch["present"] if goals_from is None else \
        np.broadcast_to(goals_from, batch["present"].shape)
    rows_np, goals_np = np.nonzero(present)
    if len(rows_np) == 0:  # no goal to learn about yet (an empty goal buffer)
        return None
    rows, goals = torch.as_tensor(rows_np, device=dev), torch.as_tensor(goals_np, device=dev)
    obs = torch.as_tensor(batch["obs"], device=dev)
    next_obs = torch.as_tensor(batch["next_obs"], device=dev)
    actions = torch.as_tensor(batch["action"], device=dev)[rows]
    reached = torch.as_tensor(batch["reached"], device=dev)[rows]
    heads = torch.tensor([VALUE_FUNCTIONS.index(n) for n in learner.names], device=dev)
    r = config.rewards
    accepts = TASK_ACCEPTS.to(dev)[heads][:, goals].T  # [R, heads]
    goal_reward = torch.where(accepts, r.success, r.failure)
    terminal = (reached != NO_GOAL)[:, None]
    reward = torch.where(reached[:, None] == goals[:, None], goal_reward,
                         torch.full_like(goal_reward, r.rbar_min))
    reward = torch.where(terminal, reward, torch.full_like(reward, r.step))
    with torch.no_grad():
        next_view = learner.net.view(next_obs)
        q_next = learner.target(next_view, rows, goals)  # [R, heads, A]
        if config.double_dqn:
            best = learner.net(next_view, rows, goals).argmax(-1, keepdim=True)
            v_next = q_next.gather(-1, best).squeeze(-1)
        else:
            v_next = q_next.amax(-1)
        target = torch.where(terminal, reward, reward + config.gamma * v_next)
    q = learner.net(obs, rows, goals)
    q_taken = q.gather(-1, actions[:, None, None].expand(-1, q.shape[1], 1)).squeeze(-1)
    loss = F.smooth_l1_loss(q_taken, target)
    return loss, float(q_taken.detach().mean())


def update_target(learner: Learner, config: DQNConfig) -> None:
    if config.tau > 0:
        with torch.no_grad():
            for p, tp in zip(learner.net.parameters(), learner.target.parameters(), strict=True):
                tp.lerp_(p, config.tau)
    elif learner.updates % config.target_every == 0:
        learner.target.load_state_dict(learner.net.state_dict())


# --- checkpoints ---------------------------------------------------------------------------


class CheckpointError(RuntimeError):
    """A run folder that is missing, truncated, tampered with, or not a goalgebra run."""


def _sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _atomic(path: str, write: Callable[[str], None]) -> None:
    tmp = path + ".tmp"
    write(tmp)
    os.replace(tmp, path)


def _optimizer_tensors(prefix: str, optimizer: torch.optim.Optimizer) -> dict[str, torch.Tensor]:
    out = {}
    for i, state in optimizer.state_dict()["state"].items():
        for k, v in state.items():
            out[f"{prefix}.{i}.{k}"] = torch.as_tensor(v).clone()
    return out


def _load_optimizer(prefix: str, optimizer: torch.optim.Optimizer, tensors) -> None:
    sd = optimizer.state_dict()
    state: dict[int, dict] = {}
    for key, value in tensors.items():
        if key.startswith(prefix + "."):
            i, k = key[len(prefix) + 1:].split(".", 1)
            state.setdefault(int(i), {})[k] = value
    sd["state"] = state
    optimizer.load_state_dict(sd)


def save_run(run_dir: str, config: DQNConfig, learners: list[Learner], replay: Replay | None,
             extra: dict) -> None:
    os.makedirs(run_dir, exist_ok=True)
    weights, optim = {}, {}
    for j, learner in enumerate(learners):
        for k, v in learner.net.state_dict().items():
            weights[f"{j}.net.{k}"] = v.detach().cpu().contiguous()
        for k, v in learner.target.state_dict().items():
            weights[f"{j}.target.{k}"] = v.detach().cpu().contiguous()
        optim.update(_optimizer_tensors(f"{j}", learner.optimizer))
    files = {"model.safetensors": lambda p: save_file(weights, p),
             "optimizer.safetensors": lambda p: save_file(optim, p)}
    if replay is not None:
        files["replay.safetensors"] = lambda p: save_numpy(replay.arrays(), p)
    elif os.path.exists(os.path.join(run_dir, "replay.safetensors")):
        os.remove(os.path.join(run_dir, "replay.safetensors"))  # a finished run needs none
    digests = {}
    for name, write in files.items():
        path = os.path.join(run_dir, name)
        _atomic(path, write)
        digests[name] = _sha256(path)
    state = {"learners": [{"names": x.names, "env_steps": x.env_steps, "updates": x.updates,
                           "episodes": x.episodes, "finished": x.finished} for x in learners],
             "sha256": digests, **extra}
    _atomic(os.path.join(run_dir, "config.json"),
            lambda p: _write_json(p, dataclasses.asdict(config)))
    _atomic(os.path.join(run_dir, "state.json"), lambda p: _write_json(p, state))


def _write_json(path: str, data: dict) -> None:
    with open(path, "w") as f:
        json.dump(data, f, indent=2)


def _read_json(path: str) -> dict:
    try:
        with open(path) as f:
            return json.load(f)
    except FileNotFoundError:
        raise CheckpointError(f"{path} is missing: not a goalgebra run folder") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise CheckpointError(f"{path} is corrupt: {error}") from None


def _verified(run_dir: str, name: str, state: dict) -> str:
    path = os.path.join(run_dir, name)
    if not os.path.exists(path):
        raise CheckpointError(f"{path} is missing")
    if state.get("sha256", {}).get(name) != _sha256(path):
        raise CheckpointError(f"{path} does not match its recorded checksum (truncated or "
                              "modified)")
    return path


def new_learners(config: DQNConfig, obs_shape: tuple[int, ...]) -> list[Learner]:
    if config.network == "per-goal-nature-cnn":
        groups = [[name] for name in config.value_functions]  # the paper: one at a time
    else:
        groups = [list(config.value_functions)]
    learners = []
    for names in groups:
        net = build_network(config, obs_shape, len(names)).to(config.device)
        target = build_network(config, obs_shape, len(names)).to(config.device)
        target.load_state_dict(net.state_dict())
        target.requires_grad_(False)
        optimizer = torch.optim.Adam(net.parameters(), lr=config.lr)
        learners.append(Learner(names, net, target, optimizer))
    return learners


def load_run(run_dir: str, with_training_state: bool = False):
    """Config, learners (and replay and state) of a run folder; CheckpointError if broken."""
    if not os.path.isdir(run_dir):
        raise CheckpointError(f"run folder {run_dir} does not exist")
    raw = _read_json(os.path.join(run_dir, "config.json"))
    state = _read_json(os.path.join(run_dir, "state.json"))
    try:
        config = DQNConfig(**raw)
    except TypeError as error:
        raise CheckpointError(f"{run_dir}/config.json is not a goalgebra config: {error}") from None
    obs_shape = config.obs_shape()
    learners = new_learners(config, obs_shape)
    try:
        weights = load_file(_verified(run_dir, "model.safetensors", state))
        for j, learner in enumerate(learners):
            learner.net.load_state_dict({k[len(f"{j}.net."):]: v for k, v in weights.items()
                                         if k.startswith(f"{j}.net.")})
            learner.target.load_state_dict({k[len(f"{j}.target."):]: v for k, v
                                            in weights.items() if k.startswith(f"{j}.target.")})
            info = state["learners"][j]
            learner.env_steps, learner.updates = info["env_steps"], info["updates"]
            learner.episodes, learner.finished = info["episodes"], info["finished"]
        replay = None
        if with_training_state:
            optim = load_file(_verified(run_dir, "optimizer.safetensors", state))
            for j, learner in enumerate(learners):
                _load_optimizer(f"{j}", learner.optimizer, optim)
            if "replay.safetensors" in state["sha256"]:
                replay = Replay(config.buffer_size, obs_shape)
                replay.load(load_numpy(_verified(run_dir, "replay.safetensors", state)))
    except (SafetensorError, RuntimeError, KeyError, ValueError, IndexError) as error:
        if isinstance(error, CheckpointError):
            raise
        first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise CheckpointError(f"{run_dir} holds a checkpoint that does not load: {first}") from None
    for learner in learners:
        learner.net.to(config.device)
        learner.target.to(config.device)
    return config, learners, replay, state


# --- evaluation during training ------------------------------------------------------------

EVAL_SEED = 10_007  # training-time evaluation rooms; reported results use other seeds
ANY_OBJECT = "pickup_box or pickup_ball or pickup_key"


# --- the loop ------------------------------------------------------------------------------


def train(config: DQNConfig, run_dir: str, resume: bool = False, progress: bool = True,
          log: Callable[[str], None] = print) -> list[Learner]:
    """Train (or resume) the value functions of ``config`` into ``run_dir``. Each learner (one
    network) gets an equal share of ``max_steps`` and stops early once its tasks succeed."""
    obs_shape = config.obs_shape()
    state_path = os.path.join(run_dir, "state.json")
    replay = None
    if resume:
        config, learners, replay, state = load_run(run_dir, with_training_state=True)
        if state.get("finished"):
            raise CheckpointError(f"{run_dir} holds a finished run: nothing to resume")
        rng = np.random.default_rng()
        rng.bit_generator.state = state["rng"]
        torch.set_rng_state(torch.tensor(state["torch_rng"], dtype=torch.uint8))
        wall_offset = state.get("wall_s", 0.0)
    else:
        if os.path.exists(state_path):
            finished = _read_json(state_path).get("finished", False)
            raise CheckpointError(
                f"{run_dir} already holds a {'finished' if finished else 'started'} run; "
                + ("choose another --run" if finished else "pass --resume to continue it"))
        torch.manual_seed(config.seed)
        learners = new_learners(config, obs_shape)
        rng, wall_offset = np.random.default_rng(config.seed), 0.0
    os.makedirs(run_dir, exist_ok=True)
    writer = _tensorboard(run_dir)
    start = time.perf_counter()

    def training_state(finished: bool) -> dict:
        return {"rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state().tolist(),
                "wall_s": wall_offset + time.perf_counter() - start, "finished": finished}

    share = config.max_steps // len(learners)
    for learner in learners:
        if learner.finished or learner.env_steps >= share:
            continue
        if replay is None:
            replay = Replay(config.buffer_size, obs_shape)
        _train_learner(learner, replay, config, rng, share, progress, log,
                       lambda r=replay: save_run(run_dir, config, learners, r,
                                                 training_state(False)),
                       lambda row: _append_metrics(run_dir, row, writer),
                       lambda: wall_offset + time.perf_counter() - start)
        replay = None  # the paper's value functions each learn from their own experience
    save_run(run_dir, config, learners, None, training_state(True))
    if writer is not None:
        writer.close()
    return learners


def _tensorboard(run_dir: str):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(run_dir)


METRICS = ["value_functions", "env_steps", "episodes", "updates", "epsilon", "td_loss",
           "q_mean", "train_success", "eval_success_conjunctions", "eval_success_min_task",
           "eval_min_task",
           "steps_per_s", "wall_s"]


class Rooms:
    """The rooms one learner collects experience in, each episode aiming at one goal: a goal
    present in the room (default), or one from the goal buffer of goals reached so far (the
    paper's)."""

    def __init__(self, config: DQNConfig, rng: np.random.Generator, goal_buffer: np.ndarray):
        self.envs = [PickUpObjEnv(**config.room(), rewards=config.rewards)
                     for _ in range(config.num_envs)]
        n = len(self.envs)
        self.obs = np.zeros((n, *config.obs_shape()), dtype=np.uint8)
        self.present = np.zeros((n, NUM_GOALS), dtype=bool)
        self.aim = np.zeros(n, dtype=np.int64)
        self.rng, self.goal_buffer = rng, goal_buffer
        self.from_buffer = config.network == "per-goal-nature-cnn"
        self.seed_base, self.episodes = int(rng.integers(2**31)), 0
        self.outcomes: list[bool] = []  # whether each finished episode reached its aim
        for i in range(n):
            self._start(i)

    def _start(self, i: int) -> None:
        o, info = self.envs[i].reset(seed=self.seed_base + self.episodes)
        self.episodes += 1
        self.obs[i], self.present[i] = o, info["goals_present"]
        pool = self.goal_buffer if self.from_buffer and self.goal_buffer.any() else self.present[i]
        self.aim[i] = self.rng.choice(np.flatnonzero(pool))

    def step(self, actions: np.ndarray, replay: Replay) -> int:
        """Step every room, store the transitions; returns the number of episodes ended."""
        n = len(self.envs)
        next_obs = np.empty_like(self.obs)
        reached = np.full(n, NO_GOAL, dtype=np.int64)
        ended = []
        for i, env in enumerate(self.envs):
            next_obs[i], _, terminated, truncated, info = env.step(int(actions[i]))
            reached[i] = info["goal"]
            if terminated:
                self.goal_buffer[info["goal"]] = True
            if terminated or truncated:
                ended.append(i)
                self.outcomes.append(bool(info["goal"] == self.aim[i]))
        replay.add(self.obs, actions, next_obs, reached, self.present)
        self.obs[:] = next_obs
        for i in ended:
            self._start(i)
        return len(ended)


def _gradient_step(learner: Learner, replay: Replay, config: DQNConfig,
                   rng: np.random.Generator, goal_buffer: np.ndarray) -> tuple[float, float] | None:
    goals_from = goal_buffer if config.network == "per-goal-nature-cnn" else None
    result = td_loss(learner, replay.sample(config.batch_size, rng), config, goals_from)
    if result is None:
        return None
    loss, q_mean = result
    learner.optimizer.zero_grad(set_to_none=True)
    loss.backward()
    nn.utils.clip_grad_norm_(learner.net.parameters(), 10.0)
    learner.optimizer.step()
    learner.updates += 1
    update_target(learner, config)
    return float(loss.detach()), q_mean


def _train_learner(learner: Learner, replay: Replay, config: DQNConfig,
                   rng: np.random.Generator, steps_goal: int, progress: bool, log, checkpoint,
                   record, wall) -> None:
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    goal_buffer = np.zeros(NUM_GOALS, dtype=bool)  # goals reached so far
    goal_buffer[replay.reached[:replay.size][replay.reached[:replay.size] >= 0]] = True
    rooms = Rooms(config, rng, goal_buffer)
    n = len(rooms.envs)
    # behaviour: epsilon-greedy on Q(s, aim, .) of MAX (default) or of the one value function
    head = learner.names.index("MAX") if "MAX" in learner.names else 0
    loss_v = q_v = float("nan")
    last_eval = last_ckpt = learner.env_steps
    t0, s0 = time.perf_counter(), learner.env_steps
    label = ",".join(learner.names) if len(learner.names) < 3 \
        else f"{len(learner.names)} value functions"
    columns = [TextColumn(f"[bold]{label}"), BarColumn(),
               TextColumn("{task.completed:,}/{task.total:,} env steps"),
               TextColumn("{task.fields[stats]}"), TimeElapsedColumn()]
    with Progress(*columns, disable=not progress) as bar:
        bar_task = bar.add_task("train", total=steps_goal, completed=learner.env_steps, stats="")
        try:
            while learner.env_steps < steps_goal and not learner.finished:
                frac = min(1.0, learner.env_steps / max(1, config.eps_steps))
                eps = config.eps_start + frac * (config.eps_end - config.eps_start)
                actions = rng.integers(NUM_ACTIONS, size=n)
                if learner.env_steps >= config.learning_starts:
                    with torch.no_grad():
                        x = torch.as_tensor(rooms.obs, device=config.device)
                        q = learner.net(x, torch.arange(n, device=config.device),
                                        torch.as_tensor(rooms.aim, device=config.device))
                    greedy = q[:, head].argmax(-1).cpu().numpy()
                    actions = np.where(rng.random(n) < eps, actions, greedy)
                learner.episodes += rooms.step(actions, replay)
                learner.env_steps += n
                if learner.env_steps >= config.learning_starts:
                    for _ in range(config.updates_per_step):
                        stats = _gradient_step(learner, replay, config, rng, goal_buffer)
                        if stats is None:
                            break
                        loss_v, q_v = stats
                rate = (learner.env_steps - s0) / max(1e-9, time.perf_counter() - t0)
                recent = rooms.outcomes[-200:]
                train_success = float(np.mean(recent)) if recent else float("nan")
                bar.update(bar_task, completed=learner.env_steps,
                           stats=f"episodes {learner.episodes:,}  success {train_success:.2f}  "
                                 f"{rate:,.0f} steps/s")
                done = learner.env_steps >= steps_goal
                if learner.env_steps - last_eval >= config.eval_every or done:
                    last_eval = learner.env_steps
                    conj, worst, worst_name = _evaluate_learner(learner, config)
                    learner.finished = worst >= config.target_success and \
                        (conj is None or conj >= 0.99)
                    record({"value_functions": ";".join(learner.names),
                            "env_steps": learner.env_steps, "episodes": learner.episodes,
                            "updates": learner.updates, "epsilon": round(eps, 4),
                            "td_loss": loss_v, "q_mean": q_v, "train_success": train_success,
                            "eval_success_conjunctions": "" if conj is None else conj,
                            "eval_success_min_task": worst, "eval_min_task": worst_name,
                            "steps_per_s": round(rate, 1),
                            "wall_s": round(wall(), 1)})
                    log(f"{label}: {learner.env_steps:,} env steps, {learner.updates:,} updates,"
                        f" worst task success {worst:.3f} ({worst_name})"
                        + ("" if conj is None else f", conjunctions {conj:.3f}"))
                if learner.env_steps - last_ckpt >= config.checkpoint_every or learner.finished:
                    last_ckpt = learner.env_steps
                    checkpoint()
        except KeyboardInterrupt:  # keep everything up to this step, then stop
            checkpoint()
            raise


def _evaluate_learner(learner: Learner, config: DQNConfig) -> tuple[float | None, float, str]:
    """Success of the tasks that decide when a learner is done: each primitive's (acting on
    that value function alone) and MAX's ("any object"); and, when the learner holds all 11
    value functions, the means over the 18 conjunctions and over the extended tasks, whose
    negations are where MIN is used. MIN alone ("go to the nearest object") has action gaps
    too small to be a fair test of its own and is not required.

    Returns (conjunction mean or None, worst of the required tasks, its name)."""
    from goalgebra.algebra import CONJUNCTIONS, EXTENDED
    from goalgebra.rollout import RoomBatch, evaluate, summarize
    from goalgebra.values import ComposedPolicy, greedy_actions

    values = LearnedValues([learner], config.device)
    batch = RoomBatch(min(32, config.eval_episodes), **config.room())
    scores: dict[str, float] = {}
    for name in learner.names:
        if name == "MIN" and len(learner.names) > 1:
            continue

        def policy(obs, present, name=name):
            return greedy_actions(values(obs)[name], present).numpy()

        task = name if name in PRIMITIVES else ANY_OBJECT
        scores[name] = summarize(batch.run(policy, task, config.eval_episodes,
                                           seed=EVAL_SEED))["success"]
    conj = None
    if set(learner.names) == set(VALUE_FUNCTIONS):
        def composed(tasks):
            return evaluate(lambda t: ComposedPolicy(values, t), tasks, config.eval_episodes,
                            seed=EVAL_SEED, num_envs=min(32, config.eval_episodes),
                            **config.room())["mean_success"]
        conj = composed(CONJUNCTIONS)
        scores["extended tasks (mean)"] = composed(EXTENDED)
    worst_name = min(scores, key=scores.get)
    return conj, scores[worst_name], worst_name


def _append_metrics(run_dir: str, row: dict, writer) -> None:
    path = os.path.join(run_dir, "metrics.csv")
    new = not os.path.exists(path)
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=METRICS)
        if new:
            w.writeheader()
        w.writerow(row)
    if writer is not None:
        for k, v in row.items():
            if isinstance(v, (int, float)) and k != "env_steps":
                writer.add_scalar(f"{row['value_functions']}/{k}", v, row["env_steps"])
