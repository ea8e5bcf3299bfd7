"""A run folder of ``goalgebra train-values``: start, resume, checkpoints, the stop rule's
checks and the metrics they log; the learning itself is ``dqn.learn``.

A checkpoint is one version of the folder (``goalgebra.storage``: written whole, then renamed
into place): every network's and target's weights and the optimizer states as safetensors,
the replay as numpy safetensors, and in its manifest the config, counters, random states,
the goal buffer and each room's episode (seed and actions so far), so that a resumed run
continues exactly as the uninterrupted one would have.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np
import torch
from safetensors import SafetensorError

from goalgebra import storage
from goalgebra.core.algebra import (
    CONJUNCTIONS,
    EXTENDED,
    NUM_GOALS,
    PRIMITIVES,
    VALUE_FUNCTIONS,
    Prim,
)
from goalgebra.core.rollout import RoomBatch, evaluate, joint, summarize
from goalgebra.options import from_dict
from goalgebra.storage import CheckpointError
from goalgebra.values.compose import ComposedPolicy
from goalgebra.values.dqn import (
    REPLAY_FIELDS,
    DQNConfig,
    Experience,
    Learner,
    Replay,
    adam,
    learn,
    new_replay,
)
from goalgebra.values.exact import ExactValues
from goalgebra.values.qnets import LearnedValues, build_network


def values_of(spec: str):
    """Value functions by name: ``exact`` (computed from the layout) or the folder of a
    train-values run (its learned values)."""
    if spec == "exact":
        return ExactValues()
    run = load_run(spec)
    return LearnedValues(run.learners, run.config.device)


def train(config: DQNConfig, run_dir: str, resume: bool = False, progress: bool = True,
          log: Callable[[str], None] = print) -> list[Learner]:
    """Train (or resume) the value functions of ``config`` into ``run_dir``, which is locked
    for the duration; each learner gets an equal share of ``max_steps`` and stops early once
    its tasks succeed."""
    with storage.locked(run_dir):
        # a folder without a complete checkpoint (killed during its first save) starts over
        run = Run.resume(run_dir) if resume and storage.has_version(run_dir) \
            else Run.start(config, run_dir)
        learn(run, progress, log)
        run.save(finished=True)
        return run.learners


class Run:
    """A run folder's state: config, learners, the current learner's replay, goal buffer and
    rooms, the random generator. Saved as one checkpoint version (``goalgebra.storage``):
    weights and optimizer states as safetensors, the replay as numpy safetensors, counters,
    random states and the rooms' episodes in the manifest."""

    def __init__(self, config: DQNConfig, run_dir: str, learners: list[Learner],
                 rng: np.random.Generator, wall_s: float = 0.0):
        self.config, self.dir, self.learners, self.rng = config, run_dir, learners, rng
        self.share = config.max_steps // len(learners)
        self.replay: Replay | None = None
        self.goal_buffer = np.zeros(NUM_GOALS, dtype=bool)
        self.experience: Experience | None = None
        self.current: int | None = None  # the learner whose replay and rooms these are
        self._wall0, self._t0 = wall_s, time.perf_counter()

    def wall(self) -> float:
        return self._wall0 + time.perf_counter() - self._t0

    @classmethod
    def start(cls, config: DQNConfig, run_dir: str) -> Run:
        if storage.has_version(run_dir):
            finished = storage.read_version(run_dir)[1]["meta"].get("finished", False)
            raise CheckpointError(
                f"{run_dir} already holds a {'finished' if finished else 'started'} run; "
                + ("choose another --run" if finished else "pass --resume to continue it"))
        torch.manual_seed(config.seed)
        return cls(config, run_dir, new_learners(config), np.random.default_rng(config.seed))

    @classmethod
    def resume(cls, run_dir: str) -> Run:
        run = load_run(run_dir, with_training_state=True)
        if run.meta["finished"]:
            raise CheckpointError(f"{run_dir} holds a finished run: nothing to resume")
        return run

    def check(self, learner: Learner, eps: float, stats: tuple[float, float], rate: float,
              log: Callable[[str], None]) -> None:
        """The stop rule's check: evaluate, mark the learner finished or not, log a metrics
        row."""
        _check_stop_rule(self, learner, eps, stats, rate, log)

    def record(self, row: dict) -> None:
        line = ",".join(str(row[k]) for k in METRICS)
        storage.append_line(f"{self.dir}/metrics.csv", line, header=",".join(METRICS))

    def save(self, finished: bool) -> None:
        weights, optim = {}, {}
        for j, x in enumerate(self.learners):
            weights.update({**storage.module_tensors(x.net, f"{j}.net"),
                            **storage.module_tensors(x.target, f"{j}.target")})
            optim.update(storage.optimizer_tensors(x.optimizer, f"{j}"))
        meta = {"config": dataclasses.asdict(self.config), "finished": finished,
                "learners": [{k: getattr(x, k) for k in LEARNER_COUNTERS} for x in self.learners],
                "rng": self.rng.bit_generator.state, "torch_rng": torch.get_rng_state().tolist(),
                "wall_s": self.wall(), "goal_buffer": self.goal_buffer.tolist(),
                "current": self.current, "provenance": storage.provenance(),
                "experience": None if self.experience is None or finished
                else experience_state(self.experience)}
        from safetensors.numpy import save_file as save_numpy
        from safetensors.torch import save_file

        with storage.new_version(self.dir, meta) as tmp:
            save_file(weights, f"{tmp}/model.safetensors")
            save_file(optim, f"{tmp}/optimizer.safetensors")
            if self.replay is not None and not finished:
                r = self.replay
                arrays = {k: getattr(r, k)[:r.size] for k in REPLAY_FIELDS}
                save_numpy({**arrays, "pos": np.array([r.pos])}, f"{tmp}/replay.safetensors")


LEARNER_COUNTERS = ("names", "env_steps", "updates", "episodes", "finished", "last_eval")


def new_learners(config: DQNConfig, learning: bool = True) -> list[Learner]:
    """The learners of ``config``, freshly initialised; without ``learning`` (for acting) no
    optimizers and the nets frozen: building torch's first optimizer imports torch._dynamo
    (~1.6 s, 116k objects that every full garbage collection walks, ~0.1-0.25 s each)."""
    groups = [[name] for name in config.value_functions] if config.separate_learners \
        else [list(config.value_functions)]
    learners = []
    for names in groups:
        net, target = (build_network(config.network, config.obs_type, config.obs_shape(),
                                     len(names), config.hidden).to(config.device)
                       for _ in range(2))
        target.load_state_dict(net.state_dict())
        target.requires_grad_(False)
        if not learning:
            net.requires_grad_(False)  # values_at then keeps its tables by version (qnets)
        learners.append(Learner(names, net, target,
                                adam(net.parameters(), config.lr) if learning else None))
    return learners


def experience_state(exp: Experience) -> dict:
    """What rebuilds the rooms of a learner's experience: each room's seed and actions."""
    return {"seed_base": exp.seed_base, "started": exp.started, "aim": exp.aim.tolist(),
            "seeds": exp.seeds, "actions": exp.actions, "outcomes": exp.outcomes}


def restore_experience(exp: Experience, state: dict) -> None:
    exp.seed_base, exp.started = state["seed_base"], state["started"]
    exp.aim[:], exp.seeds, exp.outcomes = state["aim"], state["seeds"], state["outcomes"]
    exp.actions = state["actions"]
    for i, (seed, actions) in enumerate(zip(exp.seeds, exp.actions, strict=True)):
        exp.rooms.reset_room(i, seed)
        for a in actions:  # the room is deterministic: replaying its actions rebuilds it
            exp.rooms.step(np.array([i]), np.array([a]))


def load_run(run_dir: str, with_training_state: bool = False) -> Run:
    """A run folder's last checkpoint, every file checked against its manifest and every
    weight for being finite; CheckpointError (one line) if anything does not fit. Without
    ``with_training_state`` the run is for acting: its learners have no optimizers and
    frozen nets (``new_learners``)."""
    version = storage.read_version(run_dir, "run")
    meta = version[1]["meta"]
    try:
        config = from_dict(DQNConfig, meta.get("config"), f"{run_dir}'s config")
        run = Run(config, run_dir, new_learners(config, learning=with_training_state),
                  np.random.default_rng(), float(meta["wall_s"]))
        run.meta = meta
        _load_weights(run, version, with_training_state)
        if with_training_state:
            run.rng.bit_generator.state = meta["rng"]
            torch.set_rng_state(torch.tensor(meta["torch_rng"], dtype=torch.uint8))
            run.goal_buffer[:] = meta["goal_buffer"]
            run.current = meta["current"]
            if meta["experience"] is not None:
                run.experience = Experience(config, np.random.default_rng(0), run.goal_buffer)
                run.experience.rng = run.rng
                restore_experience(run.experience, meta["experience"])
    except CheckpointError:
        raise
    except (SafetensorError, RuntimeError, KeyError, ValueError, IndexError, TypeError,
            OSError) as error:  # what a forged checkpoint makes the loaders raise
        raise CheckpointError(f"{run_dir} holds a checkpoint that does not load: "
                              f"{storage.first_line(error)}") from None
    return run


def _load_weights(run: Run, version, with_training_state: bool) -> None:
    from safetensors.numpy import load_file as load_numpy
    from safetensors.torch import load_file

    weights = load_file(storage.verified(version, "model.safetensors"))
    info = version[1]["meta"]["learners"]
    if len(info) != len(run.learners):
        raise ValueError(f"{len(info)} learners recorded, the config makes {len(run.learners)}")
    for j, x in enumerate(run.learners):
        for part in ("net", "target"):
            try:
                storage.load_module(getattr(x, part), weights, f"{j}.{part}")
            except CheckpointError as error:
                raise CheckpointError(f"{version[0]}/model.safetensors holds {error}") from None
        for k in LEARNER_COUNTERS[1:]:
            setattr(x, k, type(getattr(x, k))(info[j][k]))
    if not with_training_state:
        return
    optim = load_file(storage.verified(version, "optimizer.safetensors"))
    for j, x in enumerate(run.learners):
        storage.load_optimizer(x.optimizer, optim, f"{j}")
    if "replay.safetensors" in version[1]["files"]:
        arrays = load_numpy(storage.verified(version, "replay.safetensors"))
        run.replay = new_replay(run.config)
        run.replay.load(arrays)


# --- the stop rule ----------------------------------------------------------------------------

EVAL_SEED = 10_007  # training-time evaluation rooms; reported results use other seeds
EVAL_ROOMS = 1024  # rooms a stop-rule check steps together, all its tasks at once


def check_seed(env_steps: int) -> int:
    """The rooms of the stop-rule check at ``env_steps``: new rooms at every check (a fixed
    handful let one hard room hold a good learner back for 200k steps), the same ones when a
    resumed run repeats the check."""
    return EVAL_SEED + env_steps  # (episode_seed spreads each seed over its own million rooms)
ANY_OBJECT = "pickup_box or pickup_ball or pickup_key"
METRICS = ["value_functions", "env_steps", "episodes", "updates", "epsilon", "td_loss",
           "q_mean", "train_success", "eval_success_conjunctions", "eval_success_min_task",
           "eval_min_task", "steps_per_s", "wall_s"]


def stop_rule_scores(learner: Learner, config: DQNConfig) -> tuple[float | None, dict]:
    """Success of the tasks that decide when a learner is done: each primitive's (acting on
    that value function alone) and MAX's ("any object"); when the learner holds all 11, the
    means over the 18 conjunctions (returned apart) and over the extended tasks, whose
    negations use MIN. MIN alone ("go to the nearest object") has action gaps too small to
    be a fair test and is not required."""
    values = LearnedValues([learner], config.device)
    # each value function acting alone: its greedy policy is that of the expression naming it
    alone = [name for name in learner.names if name != "MIN" or len(learner.names) == 1]
    policies = [ComposedPolicy(values, Prim(name)) for name in alone]
    tasks = [name if name in PRIMITIVES else ANY_OBJECT for name in alone]
    composed = set(learner.names) == set(VALUE_FUNCTIONS)
    if composed:
        policies += [ComposedPolicy(values, task) for task in CONJUNCTIONS + EXTENDED]
        tasks += CONJUNCTIONS + EXTENDED
    batch = RoomBatch(min(EVAL_ROOMS, config.eval_episodes * len(tasks)),
                      **{**config.room(),  # the largest rooms trained in
                         "num_distractors": config.num_distractors + config.extra_distractors})
    # every task's episodes in one batch; episode i of each task in the same room as before
    results = batch.run_jobs(joint(policies), tasks, config.eval_episodes,
                             seed=check_seed(learner.env_steps))
    success = [summarize(episodes)["success"] for episodes in results]
    scores = dict(zip(alone, success[:len(alone)], strict=True))
    if not composed:
        return None, scores
    conjunctions = success[len(alone):len(alone) + len(CONJUNCTIONS)]
    scores["extended tasks (mean)"] = float(np.mean(success[len(alone) + len(CONJUNCTIONS):]))
    return float(np.mean(conjunctions)), scores


def _check_stop_rule(run: Run, learner: Learner, eps: float, stats: tuple[float, float],
                     rate: float, log) -> None:
    learner.last_eval = learner.env_steps
    conj, scores = stop_rule_scores(learner, run.config)
    worst = min(scores, key=scores.get)
    learner.finished = scores[worst] >= run.config.target_success and \
        (conj is None or conj >= run.config.target_conjunctions)
    outcomes = run.experience.outcomes
    row = {"value_functions": ";".join(learner.names), "env_steps": learner.env_steps,
           "episodes": learner.episodes, "updates": learner.updates, "epsilon": round(eps, 4),
           "td_loss": stats[0], "q_mean": stats[1],
           "train_success": float(np.mean(outcomes)) if outcomes else float("nan"),
           "eval_success_conjunctions": "" if conj is None else conj,
           "eval_success_min_task": scores[worst], "eval_min_task": worst,
           "steps_per_s": round(rate, 1), "wall_s": round(run.wall(), 1)}
    run.record(row)
    log(f"{learner.label}: {learner.env_steps:,} env steps, {learner.updates:,} "
        f"updates, worst task success {scores[worst]:.3f} ({worst})"
        + ("" if conj is None else f", conjunctions {conj:.3f}"))


def primitive_success(folder: str, episodes: int, seed: int) -> dict[str, float]:
    """Success of each primitive's policy over ``episodes`` with the learned values of a run
    (the paper's Appendix A, in rooms of the run's own settings)."""
    run = load_run(folder)
    values = LearnedValues(run.learners, run.config.device)
    report = evaluate(lambda task: ComposedPolicy(values, task), PRIMITIVES, episodes,
                      seed=seed, **run.config.room())
    return {task: result["success"] for task, result in report["tasks"].items()}
