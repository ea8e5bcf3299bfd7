"""The non-compositional baseline: a DQN that learns Q(s, mission, a) directly, without the
algebra, on the tasks in series (the paper's Fig. 3f).

Read top to bottom: settings, the tokeniser, the network, the learner, one task, one trial,
the serial run. "A simplified version of the baseline used by BabyAI": a CNN over the room, a
GRU over the mission's words, their features concatenated, two fully connected layers to the
Q-values. It learns from the environment's rewards (+2 for the target, -0.1 for another
object and per step). Each task of the series is trained on its mission until its greedy
policy succeeds in >= 95 of 100 episodes (checked at step 0 and every ``check_every`` steps)
or ``max_steps`` (20,000, the paper's cap); the same network, optimizer and replay are carried
from task to task, and exploration starts afresh for each task. A training step is one env
step; a gradient update comes every ``train_every`` of them (both are recorded).

Presets: ``default`` reads the room as the default value preset does (egocentric, every cell's
wall, colour and type), so that the comparison is like for like on a CPU; ``paper`` reads the
84 x 84 RGB image with the Nature-CNN trunk of Appendix B, for a GPU.
"""

from __future__ import annotations

import dataclasses
import os
import re
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from goalgebra import storage
from goalgebra.core.algebra import COLORS, CONJUNCTIONS, TYPES, mission_of, reading_sets
from goalgebra.core.env import (
    DISTRACTORS,
    NUM_ACTIONS,
    OBS_TYPES,
    ROOM_SIZE,
    PickUpObjEnv,
)
from goalgebra.core.rollout import ROOMS, RoomBatch
from goalgebra.experiments.executor import run_jobs
from goalgebra.experiments.records import add_trial, check_setting, load_trials, same_setting
from goalgebra.options import from_dict, setting, validate
from goalgebra.translators.finetune import CHECK_EPISODES, SOLVED_SUCCESSES
from goalgebra.values.dqn import adam
from goalgebra.values.qnets import GOAL_ATTRIBUTES, egocentric

# --- settings ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BaselineConfig:
    preset: str = setting("default", "settings preset", choices=("default", "paper"))
    obs_type: str = setting("symbolic", "observation", choices=OBS_TYPES)
    num_distractors: int = setting(DISTRACTORS, "distractors in each room", minimum=0,
                                   flag="distractors")
    room_size: int = setting(ROOM_SIZE, "room width and height, walls included", minimum=4)
    trials: int = setting(10, "trials, each a shuffled order of the 18 tasks", minimum=1)
    tasks: int = setting(len(CONJUNCTIONS), "tasks of the order to learn", minimum=1)
    max_steps: int = setting(20_000, "training steps per task at most (the paper's cap)",
                             minimum=1)
    check_every: int = setting(1_000, "training steps between solved checks", minimum=1)
    check_episodes: int = setting(CHECK_EPISODES, "episodes of a solved check", minimum=1)
    solved_successes: int = setting(SOLVED_SUCCESSES, "successes per 100 a solved check needs",
                                    minimum=0)
    read_episodes: int = setting(10, "episodes per mission when reading all missions after a "
                                     "task (5 for the other wordings and synonyms)", minimum=1)
    num_envs: int = setting(8, "rooms stepped together", minimum=1)
    lr: float = setting(5e-4, "Adam learning rate", above=0)
    gamma: float = setting(0.95, "discount", above=0)
    batch_size: int = setting(32, "transitions per update", minimum=1)
    buffer_size: int = setting(100_000, "replay capacity, kept across tasks", minimum=1)
    learning_starts: int = setting(1_000, "random steps before the first update", minimum=0)
    train_every: int = setting(1, "training steps per gradient update", minimum=1)
    target_every: int = setting(1_000, "updates between hard target copies", minimum=1)
    grad_clip: float = setting(10.0, "gradient norm clip", above=0)
    eps_start: float = setting(1.0, "exploration rate at the start of each task", minimum=0)
    eps_end: float = setting(0.05, "exploration rate after eps_steps", minimum=0)
    eps_steps: int = setting(5_000, "training steps over which epsilon anneals, per task",
                             minimum=1)
    word_dim: int = setting(32, "word embedding size", minimum=1)
    text_dim: int = setting(128, "GRU state size", minimum=1)
    hidden: int = setting(256, "hidden units of the first fully connected layer", minimum=1)
    seed: int = setting(0, "random seed (the orders match serial's for the same seed)",
                        minimum=0)
    device: str = setting("cpu", "torch device", choices=("cpu", "cuda"))

    def __post_init__(self):
        validate(self)
        if not self.eps_end <= self.eps_start <= 1 or self.gamma > 1:
            raise ValueError("0 <= eps_end <= eps_start <= 1 and gamma <= 1 are needed")


PRESETS: dict[str, BaselineConfig] = {
    "default": BaselineConfig(),
    "paper": BaselineConfig(preset="paper", obs_type="rgb", hidden=512),
}

# --- the tokeniser ------------------------------------------------------------------------------

PAD, UNKNOWN = 0, 1
VOCABULARY = {w: i + 2 for i, w in enumerate(("pick", "up", "the", "a", "an") + COLORS + TYPES)}
"""The words of the training missions (BabyAI's); any other word ("grab", "violet") is
UNKNOWN, as a vocabulary built from training data would have it."""


def tokens(mission: str) -> list[int]:
    """The mission's words as ids (unknown words share one id); any length."""
    return [VOCABULARY.get(w, UNKNOWN) for w in re.findall(r"[a-z]+", mission.lower())] \
        or [UNKNOWN]


def batch_tokens(missions: list[str], device: str) -> tuple[torch.Tensor, torch.Tensor]:
    """Padded ids ``[B, T]`` and lengths ``[B]``; no cap on T."""
    ids = [tokens(m) for m in missions]
    lengths = torch.tensor([len(i) for i in ids])
    padded = torch.full((len(ids), int(lengths.max())), PAD, dtype=torch.long)
    for k, i in enumerate(ids):
        padded[k, :len(i)] = torch.tensor(i)
    return padded.to(device), lengths


# --- the network ----------------------------------------------------------------------------------


def room_planes(obs: torch.Tensor) -> torch.Tensor:
    """``[B, 10, K, K]``: the room seen from the agent (as the default value preset sees it),
    each cell's wall, colour (6) and type (3)."""
    wall, kind = egocentric(obs)
    attributes = GOAL_ATTRIBUTES.to(obs.device)[kind.clamp(min=0)] * (kind >= 0)[..., None]
    return torch.cat([wall[..., None].float(), attributes], dim=-1).permute(0, 3, 1, 2)


class MissionQNetwork(nn.Module):
    """CNN(room) ++ GRU(mission words) -> fc -> ReLU -> fc -> Q-values."""

    def __init__(self, config: BaselineConfig, obs_shape: tuple[int, ...]):
        super().__init__()
        self.rgb = config.obs_type == "rgb"
        if self.rgb:  # the Nature-CNN trunk of Appendix B: 84 x 84 x 3 -> 3136
            self.trunk = nn.Sequential(nn.Conv2d(3, 32, 8, stride=4), nn.ReLU(),
                                       nn.Conv2d(32, 64, 4, stride=2), nn.ReLU(),
                                       nn.Conv2d(64, 64, 3, stride=1), nn.ReLU(), nn.Flatten())
            features = 3136
        else:
            k = 2 * obs_shape[0] - 3
            self.trunk = nn.Sequential(nn.Conv2d(10, 32, 3, padding=1), nn.ReLU(),
                                       nn.Conv2d(32, 64, 3, stride=2), nn.ReLU(), nn.Flatten())
            features = 64 * ((k - 3) // 2 + 1) ** 2
        self.words = nn.Embedding(len(VOCABULARY) + 2, config.word_dim, padding_idx=PAD)
        self.gru = nn.GRU(config.word_dim, config.text_dim, batch_first=True)
        self.head = nn.Sequential(nn.Linear(features + config.text_dim, config.hidden),
                                  nn.ReLU(), nn.Linear(config.hidden, NUM_ACTIONS))

    def encode(self, ids: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        packed = nn.utils.rnn.pack_padded_sequence(self.words(ids), lengths.cpu(),
                                                   batch_first=True, enforce_sorted=False)
        return self.gru(packed)[1][0]  # the last state of each mission [B, text_dim]

    def forward(self, obs: torch.Tensor, text: torch.Tensor) -> torch.Tensor:
        """obs ``[B, ...]`` uint8; text ``[B, text_dim]`` (``encode``'s) -> ``[B, A]``."""
        x = obs.permute(0, 3, 1, 2).float() / 255.0 if self.rgb else room_planes(obs)
        return self.head(torch.cat([self.trunk(x), text], dim=1))


# --- the learner ----------------------------------------------------------------------------------


class Learner:
    """The network, its target, optimizer and replay (transitions tagged with their mission),
    carried from task to task."""

    FIELDS = ("obs", "action", "reward", "next_obs", "done", "mission")

    def __init__(self, config: BaselineConfig, obs_shape: tuple[int, ...]):
        missions = list(dict.fromkeys(m for ms, _ in reading_sets().values() for m in ms))
        self.config, self.missions = config, missions  # training and reading missions
        self.net = MissionQNetwork(config, obs_shape).to(config.device)
        self.target = MissionQNetwork(config, obs_shape).to(config.device)
        self.target.load_state_dict(self.net.state_dict())
        self.optimizer = adam(self.net.parameters(), config.lr)  # fused: a task ~10% faster
        n = config.buffer_size
        self.replay = {"obs": np.zeros((n, *obs_shape), np.uint8), "action": np.zeros(n, np.int64),
                       "reward": np.zeros(n, np.float32),
                       "next_obs": np.zeros((n, *obs_shape), np.uint8),
                       "done": np.zeros(n, bool), "mission": np.zeros(n, np.int64)}
        self.size = self.pos = self.updates = 0
        self.ids, self.lengths = batch_tokens(missions, config.device)
        self._read: dict[int, torch.Tensor] = {}  # missions encoded since the last update

    def text(self, net: nn.Module, mission: np.ndarray) -> torch.Tensor:
        unique, inverse = np.unique(mission, return_inverse=True)  # each mission encoded once
        idx = torch.as_tensor(unique, device=self.ids.device)
        return net.encode(self.ids[idx], self.lengths[idx])[torch.as_tensor(inverse)]

    @torch.no_grad()
    def act(self, obs: np.ndarray, mission: int) -> np.ndarray:
        x = torch.as_tensor(obs, device=self.config.device)
        if mission not in self._read:
            self._read[mission] = self.text(self.net, np.array([mission]))
        return self.net(x, self._read[mission].expand(len(obs), -1)).argmax(-1).cpu().numpy()

    def store(self, **batch: np.ndarray) -> None:
        idx = (self.pos + np.arange(len(batch["action"]))) % self.config.buffer_size
        for k in self.FIELDS:
            self.replay[k][idx] = batch[k]
        self.pos = int((self.pos + len(idx)) % self.config.buffer_size)
        self.size = int(min(self.size + len(idx), self.config.buffer_size))

    def update(self, rng: np.random.Generator) -> float:
        """One DQN update on a uniform minibatch: Huber loss, hard target copies."""
        c, dev = self.config, self.config.device
        idx = rng.integers(self.size, size=c.batch_size)  # one index for all fields
        b = {k: v[idx] for k, v in self.replay.items()}
        obs, next_obs = torch.as_tensor(b["obs"], device=dev), torch.as_tensor(b["next_obs"],
                                                                              device=dev)
        with torch.no_grad():
            v_next = self.target(next_obs, self.text(self.target, b["mission"])).amax(-1)
            done = torch.as_tensor(b["done"], device=dev)
            target = torch.as_tensor(b["reward"], device=dev) + c.gamma * v_next * ~done
        q = self.net(obs, self.text(self.net, b["mission"]))
        q_taken = q.gather(1, torch.as_tensor(b["action"], device=dev)[:, None])[:, 0]
        loss = F.smooth_l1_loss(q_taken, target)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(self.net.parameters(), c.grad_clip)
        self.optimizer.step()
        self._read.clear()
        self.updates += 1
        if self.updates % c.target_every == 0:
            self.target.load_state_dict(self.net.state_dict())
        return float(loss.detach())

    def success(self, rooms: RoomBatch, mission: str, task: str, episodes: int,
                seed: int) -> float:
        """The greedy policy's success on ``episodes`` rooms of ``task`` read as ``mission``."""
        return self.successes(rooms, [mission], [task], episodes, seed)[0]

    @torch.no_grad()
    def successes(self, rooms: RoomBatch, missions: list[str], tasks: list[str], episodes: int,
                  seed: int) -> list[float]:
        """``success`` of each mission on its task, every mission's episodes in one batch
        (``RoomBatch.run_jobs``: episode i of each seeded as ``success`` seeds it), each
        mission encoded once."""
        text = self.text(self.net, np.array([self.missions.index(m) for m in missions]))

        def act(obs: np.ndarray, present: np.ndarray, job: np.ndarray) -> np.ndarray:
            x = torch.as_tensor(obs, device=self.config.device)
            rows = torch.as_tensor(job, device=text.device)
            return self.net(x, text.index_select(0, rows)).argmax(-1).cpu().numpy()
        runs = rooms.run_jobs(act, tasks, episodes, seed)
        return [float(np.mean([e.success for e in results])) for results in runs]


# --- one task, one trial -------------------------------------------------------------------


def learn_task(learner: Learner, task: str, config: BaselineConfig, rng: np.random.Generator,
               rooms: RoomBatch, check_rooms: RoomBatch, seed: int) -> dict:
    """Train on one task's mission until solved or ``max_steps``; the steps, updates and
    env steps it took (the solved checks' episodes included)."""
    mission = mission_of(task)
    m, n = learner.missions.index(mission), config.num_envs
    start_updates, start_env = learner.updates, rooms.env_steps + check_rooms.env_steps
    needed = config.solved_successes * config.check_episodes / 100
    episode = 0

    def solved(check: int) -> bool:
        wins = learner.success(check_rooms, mission, task, config.check_episodes,
                               seed=seed * 1000 + check) * config.check_episodes
        return wins >= needed

    def reset(i: int) -> None:
        nonlocal episode
        rooms.reset_room(i, seed=seed * 1_000_003 + episode, task=task)
        episode += 1

    ok, steps, check = solved(0), 0, 1
    for i in range(n):
        reset(i)
    while not ok and steps < config.max_steps:
        eps = config.eps_start + min(1.0, steps / config.eps_steps) * (config.eps_end
                                                                       - config.eps_start)
        actions = rng.integers(NUM_ACTIONS, size=n)
        if learner.size >= config.learning_starts:
            greedy = learner.act(rooms.obs, m)
            actions = np.where(rng.random(n) < eps, actions, greedy)
        obs, slots = rooms.obs.copy(), np.arange(n)
        next_obs, reached, ended, success = rooms.step(slots, actions)
        reward = rooms.reward(reached, success)
        learner.store(obs=obs, action=actions, reward=reward, next_obs=next_obs,
                      done=reached >= 0, mission=np.full(n, m))
        for i in np.flatnonzero(ended).tolist():
            reset(i)
        for _ in range(n):
            steps += 1
            if learner.size >= config.learning_starts and steps % config.train_every == 0:
                learner.update(rng)
            if steps % config.check_every == 0 or steps == config.max_steps:
                ok = solved(check)
                check += 1
                if ok:
                    break
    return {"steps": steps, "solved": ok, "updates": learner.updates - start_updates,
            "env_steps": rooms.env_steps + check_rooms.env_steps - start_env}


def read_all(learner: Learner, rooms: RoomBatch, config: BaselineConfig, seed: int) -> dict:
    """Zero-shot success on the missions the translator is read on: per mission, whether
    its greedy policy succeeds in >= 95% of episodes, and the success rate itself."""
    out = {}
    for name, (missions, truths) in reading_sets().items():
        episodes = config.read_episodes if name == "zero_shot" else max(1, config.read_episodes
                                                                         // 2)
        rates = learner.successes(rooms, list(missions), list(truths), episodes, seed)
        out[name] = [r >= config.solved_successes / 100 for r in rates]
        out[f"{name}_success"] = [round(r, 3) for r in rates]
    return out


def trial(config: BaselineConfig, index: int, folder: str,
          log: Callable[[str], None] = print) -> dict:
    """One trial of the tasks in series (the translator's orders for the same seed), resumed
    from ``folder/trial-K`` where an interrupted run left it: the learner and the record are
    saved after every task, so a kill loses at most the task it was in."""
    seed = config.seed * 1000 + index
    order = [CONJUNCTIONS[i] for i in np.random.default_rng(seed).permutation(len(CONJUNCTIONS))]
    room = {"num_distractors": config.num_distractors, "obs_type": config.obs_type,
            "room_size": config.room_size}
    obs_shape = PickUpObjEnv(**room).observation_space.shape
    torch.manual_seed(seed)
    learner, rng = Learner(config, obs_shape), np.random.default_rng(seed)
    rooms = RoomBatch(config.num_envs, **room)
    check_rooms = RoomBatch(min(ROOMS, max(config.check_episodes, config.read_episodes)), **room)
    saved = os.path.join(folder, f"trial-{index}")
    if storage.has_version(saved):
        record = restore(learner, rng, saved)
    else:
        record = {"trial": index, "seed": seed, "order": order[:config.tasks], "steps": [],
                  "solved": [], "updates": [], "env_steps": [], "wall_s": []}
        for key, value in read_all(learner, check_rooms, config, seed).items():
            record[key] = [value]  # before any task
    for k in range(len(record["steps"]), config.tasks):
        start = time.perf_counter()
        result = learn_task(learner, order[k], config, rng, rooms, check_rooms, seed * 100 + k)
        for key, value in result.items():
            record[key].append(value)
        record["wall_s"].append(round(time.perf_counter() - start, 3))
        for key, value in read_all(learner, check_rooms, config, seed * 100 + k).items():
            record[key].append(value)
        save(learner, rng, record, saved)
        log(f"baseline trial {index} task {k + 1:2d} '{mission_of(order[k])}': "
            f"{'solved' if result['solved'] else 'NOT solved'} in {result['steps']:,} steps; "
            f"zero-shot {sum(record['zero_shot'][-1])}/18")
    return record


def save(learner: Learner, rng: np.random.Generator, record: dict, folder: str) -> None:
    """The learner (weights, optimizer, replay) and the trial's record as one version."""
    from safetensors.numpy import save_file as save_numpy
    from safetensors.torch import save_file

    meta = {"config": dataclasses.asdict(learner.config), "record": record,
            "rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state().tolist(),
            "size": learner.size, "pos": learner.pos, "updates": learner.updates}
    with storage.new_version(folder, meta) as tmp:
        save_file({**storage.module_tensors(learner.net, "net"),
                   **storage.module_tensors(learner.target, "target"),
                   **storage.optimizer_tensors(learner.optimizer, "optimizer")},
                  os.path.join(tmp, "model.safetensors"))
        save_numpy({k: v[:learner.size] for k, v in learner.replay.items()},
                   os.path.join(tmp, "replay.safetensors"))


def restore(learner: Learner, rng: np.random.Generator, folder: str) -> dict:
    """Load what ``save`` wrote into ``learner`` and ``rng``; returns the trial's record.
    CheckpointError (one line) for a folder that does not fit."""
    from safetensors import SafetensorError
    from safetensors.numpy import load_file as load_numpy
    from safetensors.torch import load_file

    version = storage.read_version(folder, "baseline trial")
    meta = version[1]["meta"]
    try:
        saved = from_dict(BaselineConfig, meta["config"], "its config")
        if not same_setting(dataclasses.asdict(saved), dataclasses.asdict(learner.config)):
            raise ValueError("it was made with other settings")
        weights = load_file(storage.verified(version, "model.safetensors"))
        storage.load_module(learner.net, weights, "net")
        storage.load_module(learner.target, weights, "target")
        storage.load_optimizer(learner.optimizer, weights, "optimizer")
        replay = load_numpy(storage.verified(version, "replay.safetensors"))
        for k, v in replay.items():
            learner.replay[k][:len(v)] = v
        learner.size, learner.pos, learner.updates = meta["size"], meta["pos"], meta["updates"]
        rng.bit_generator.state = meta["rng"]
        torch.set_rng_state(torch.tensor(meta["torch_rng"], dtype=torch.uint8))
        return meta["record"]
    except storage.CheckpointError as error:
        raise storage.CheckpointError(f"{folder}: {error}") from None
    except (SafetensorError, RuntimeError, KeyError, ValueError, TypeError) as error:
        raise storage.CheckpointError(f"{folder} holds a baseline checkpoint that does not "
                                      f"load: {storage.first_line(error)}") from None


# --- the serial run -------------------------------------------------------------------------


def trial_job(config: BaselineConfig, index: int, folder: str, verbose: bool = False) -> dict:
    """One trial as an independent job; ``verbose``: a line as each task finishes."""
    def log(line: str) -> None:
        if verbose:
            print(line, flush=True)
    return trial(config, index, folder, log=log)


def todo(config: BaselineConfig, out: str) -> list[int]:
    """The trials of ``out`` still to run; refuses a folder of another configuration. The
    caller holds ``out``'s lock."""
    path = os.path.join(out, "config.json")
    if os.path.exists(path):
        check_setting(out, storage.read_json(path).get("baseline", {}), dataclasses.asdict(config))
    storage.write_json(path, {"baseline": dataclasses.asdict(config)})
    done = {r["trial"] for r in load_trials(out)}
    return [i for i in range(config.trials) if i not in done]


def run_baseline(config: BaselineConfig, out: str, log: Callable[[str], None] = print,
                 executor: str = "inline", workers: int = 1,
                 address: str | None = None) -> list[dict]:
    """All trials into ``out`` (``trials.jsonl`` and ``results.csv``, as ``goalgebra serial``
    writes them, so that ``plot`` and ``table serial`` read both); resumable."""
    with storage.locked(out):
        indices = todo(config, out)
        if executor == "inline":
            for i in indices:
                add_trial(out, trial(config, i, out, log))
        else:
            jobs = [(config, i, out, log is print) for i in indices]
            for k, record in run_jobs(trial_job, jobs, executor, workers, address):
                add_trial(out, record)
                log(f"baseline trial {indices[k]} done: steps {record['steps']}")
        return load_trials(out)
