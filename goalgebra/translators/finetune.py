"""Fine-tuning the translator on a mission with reinforcement learning.

One training step = one update from ``samples`` expressions sampled (temperature 1.0) for the
mission. Two updates:

- ``paper``: the paper's loss, one sample per step, its subword cross-entropy weighted by its
  reward, -r * sum log p(subwords), AdamW 1e-4.
- ``default``: REINFORCE over the algebra-token distribution with a batch baseline:
  8 samples per step, advantage = (r - mean(r)) / std(r), no update when all rewards are
  equal (nothing to learn from), an entropy bonus so that a solved task does not collapse the
  policy; with env feedback all samples of a step are rolled out in the same rooms.

A task is solved when the composed policy of the greedy expression succeeds in >= 95 of 100
rollouts, checked at step 0 and every ``check_every`` steps (the paper checks every 100). With
one distractor that check is weak: a colour-only expression ("pickup_red" for "pick up the
red ball") fails only when the distractor is another red kind (2 of 18) and the agent reaches
it first, so it passes ~half the time; ``solved_by="equivalence"`` asks for the true goal set.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from goalgebra import storage
from goalgebra.core.algebra import NUM_GOALS, AlgebraError, Expr, equivalent, parse, truth_of
from goalgebra.core.env import DISTRACTORS
from goalgebra.core.rollout import ROOMS, RoomBatch
from goalgebra.options import setting, validate
from goalgebra.translators.decoding import FROZEN, PRECISIONS, AlgebraDecoder
from goalgebra.translators.feedback import env_rewards, logic_reward
from goalgebra.translators.models import (
    TranslatorConfig,
    build_translator,
    load_translator,
    save_translator,
)
from goalgebra.values.compose import ComposedPolicy, ValueFunctions

CHECK_EPISODES, SOLVED_SUCCESSES = 100, 95  # the paper's solved check: >= 95 of 100 episodes


@dataclass(frozen=True)
class FinetuneConfig:
    """How a translator learns a mission. The defaults are the best setting measured with the
    pointer translator (``serial``'s ``best`` preset); ``paper`` holds the paper's."""

    feedback: str = setting("logic", "reward: logic (equivalence with the truth) or env "
                                     "(rollouts of the composed policy)", choices=("logic", "env"))
    update: str = setting("default", "default: REINFORCE with a batch baseline; paper: the "
                                     "paper's reward-weighted cross-entropy, one sample a step",
                          choices=("default", "paper"))
    samples: int = setting(8, "expressions sampled per training step", minimum=1)
    lr: float = setting(3e-3, "AdamW learning rate", above=0)
    adam_eps: float = setting(1e-8, "AdamW's epsilon: past the float noise of gradients that "
                                    "are zero in exact arithmetic, which Adam would otherwise "
                                    "scale up to full steps", above=0)
    entropy_bonus: float = setting(0.05, "weight of the entropy bonus", minimum=0)
    temperature: float = setting(1.0, "sampling temperature", above=0)
    max_steps: int = setting(200, "training steps per task at most", minimum=1)
    check_every: int = setting(5, "steps between solved checks (the paper: 100)", minimum=1)
    solved_by: str = setting("equivalence", "solved when the greedy expression has the true "
                                            "goal set, or when it passes the rollouts",
                             choices=("equivalence", "rollouts"))
    check_episodes: int = setting(0, "rollouts of a solved check (0 with equivalence: the goal "
                                     "set alone decides)", minimum=0)
    solved_successes: int = setting(SOLVED_SUCCESSES, "successes per 100 rollouts a check needs",
                                    minimum=0)
    solved_confidence: float = setting(0.0, "a check also needs this share of sampled "
                                            "expressions to agree with the greedy one "
                                            "(0: off)", minimum=0)
    rollouts: int = setting(50, "rollouts per env reward", minimum=1)
    num_distractors: int = setting(DISTRACTORS, "distractors in each room", minimum=0,
                                   flag="distractors")
    on_equal: str = setting("entropy", "all rewards of a step equal: skip it, (all failed) an "
                                       "entropy step, or push: the paper's reward-weighted "
                                       "log-likelihood (no batch skipped)",
                            choices=("skip", "entropy", "push"))
    wording: str = setting("the", "missions trained on: the (one fitting object), or babyai "
                                  "('a' in the share of rooms where a distractor fits too)",
                           choices=("the", "babyai"))
    frozen: str = setting("default", "parameters kept as initialised (default: the design's "
                                     "choice, the encoder; for the paper's update none)",
                          choices=("default",) + FROZEN)
    precision: str = setting("fp32", "a training step's matrix products: fp32, or bf16 "
                                     "(autocast; weights and updates stay fp32)",
                             choices=PRECISIONS)
    seed: int = setting(0, "random seed", minimum=0)

    def __post_init__(self):
        validate(self)
        if self.solved_by == "rollouts" and self.check_episodes == 0:
            raise ValueError("solved checks by rollouts need check_episodes of at least 1")

    @property
    def samples_per_step(self) -> int:
        return 1 if self.update == "paper" else self.samples


def solved(translator: AlgebraDecoder, mission: str, truth: str | Expr, values: ValueFunctions,
           rooms: RoomBatch, config: FinetuneConfig, seed: int) -> tuple[bool, str, int]:
    """(solved, greedy expression, successes in ``check_episodes`` rollouts)."""
    text = translator.greedy_text(mission)
    try:
        expr = parse(text)
    except AlgebraError:
        return False, text, 0
    if config.solved_confidence and translator.confidence(mission) < config.solved_confidence:
        return False, text, 0  # right or not, a reading that rests on a guess is not done
    if config.solved_by == "equivalence" and config.check_episodes == 0:
        return equivalent(expr, truth), text, 0  # no rollouts wanted: the goal set decides
    episodes = rooms.run(ComposedPolicy(values, expr), truth, config.check_episodes, seed)
    wins = sum(e.success for e in episodes)
    if config.solved_by == "equivalence":
        return equivalent(expr, truth), text, wins
    needed = config.solved_successes * config.check_episodes / 100
    return wins >= needed, text, wins


def babyai_wording(mission: str, config: FinetuneConfig, rng: np.random.Generator) -> str:
    """The mission of one training room: with ``wording="babyai"``, "a" for "the" with the
    probability that one of the room's distractors (each drawn from the 18 kinds) is of the
    target's kind, as BabyAI words it then."""
    if config.wording == "the" or not mission.startswith("pick up the "):
        return mission
    shared = 1 - (1 - 1 / NUM_GOALS) ** config.num_distractors
    return "pick up a " + mission.removeprefix("pick up the ") if rng.random() < shared \
        else mission


def train_step(translator: AlgebraDecoder, optimizer: torch.optim.Optimizer, mission: str,
               truth: str | Expr, values: ValueFunctions, config: FinetuneConfig,
               rng: np.random.Generator, gen: torch.Generator, reward_rooms: RoomBatch) -> bool:
    """Sample, reward, update; returns whether an update was made."""
    mission = babyai_wording(mission, config, rng)
    translator.note_trained(mission)
    with translator.learning(config.precision):
        return _update(translator, optimizer, mission, truth, values, config, rng, gen,
                       reward_rooms)


def _update(translator: AlgebraDecoder, optimizer: torch.optim.Optimizer, mission: str,
            truth: str | Expr, values: ValueFunctions, config: FinetuneConfig,
            rng: np.random.Generator, gen: torch.Generator, reward_rooms: RoomBatch) -> bool:
    if config.update == "paper":
        seqs = translator.sample(mission, 1, config.temperature, generator=gen)
    else:  # the passes that draw the samples also give their log-probabilities
        seqs, logp, entropy = translator.sample_scored(mission, config.samples_per_step,
                                                       config.temperature, generator=gen)
    # the rollouts act through the value functions at their own precision, not the step's
    with torch.autocast(translator.device.type, enabled=False):
        rewards = step_rewards([translator.to_text(q) for q in seqs], truth, values, config,
                               reward_rooms, seed=int(rng.integers(2**31)))
    r = torch.tensor([reward - translator.reading_cost(q) for reward, q in zip(rewards, seqs,
                                                                              strict=True)])
    if config.update == "paper":
        loss = -(r * translator.subword_log_prob(mission, seqs)).sum()
    elif torch.all(r == r[0]) and config.on_equal == "push":  # the paper's loss, batched
        loss = -(r * logp).mean() - config.entropy_bonus * entropy.mean()
    elif torch.all(r == r[0]):  # no advantage: nothing to learn from this batch ...
        if config.on_equal == "skip" or r[0] > 0:
            return False
        # ... except, when every sample failed alike, that the policy should widen
        loss = -config.entropy_bonus * entropy.mean()
    else:
        advantage = (r - r.mean()) / (r.std(unbiased=False) + 1e-6)
        loss = -(advantage * logp).mean() - config.entropy_bonus * entropy.mean()
    if not loss.requires_grad:  # e.g. a single allowed expression: nothing depends on weights
        return False
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
    return True


def step_rewards(texts: list[str], truth: str | Expr, values: ValueFunctions,
                 config: FinetuneConfig, reward_rooms: RoomBatch, seed: int) -> list[float]:
    """The reward of each sampled expression. Env feedback rolls every distinct expression out
    in the same ``rollouts`` rooms (common random numbers): the true expression then never
    scores below a partial one such as the colour alone, which in independent rooms it does
    often, since the two differ only in the few rooms where a distractor shares the colour."""
    if config.feedback == "logic":
        return [logic_reward(t, truth) for t in texts]
    return env_rewards(texts, truth, values, reward_rooms, config.rollouts, seed=seed)


def finetune(translator: AlgebraDecoder, optimizer: torch.optim.Optimizer, mission: str,
             truth: str | Expr, values: ValueFunctions, config: FinetuneConfig,
             log: Callable[[str], None] = print,
             rehearse: list[tuple[str, str]] | None = None) -> dict:
    """Train until solved or ``max_steps``. Returns whether it was solved, the training steps
    and gradient updates taken, the expressions sampled, the environment steps the rewards and
    checks consumed, and the checks made. ``rehearse``: earlier (mission, truth) pairs; each
    step then also trains on one of them, drawn at random (counted in samples and updates)."""
    rng = np.random.default_rng(config.seed)
    gen = torch.Generator().manual_seed(config.seed)
    distractors = config.num_distractors
    rooms = RoomBatch(max(1, min(ROOMS, config.check_episodes)), num_distractors=distractors)
    # every distinct sample of a step rolls out together: room for all of them
    reward_rooms = RoomBatch(config.rollouts * config.samples_per_step, num_distractors=distractors)
    checks, updates, ok, step = [], 0, False, 0
    translator.note_trained(mission)  # read right at the first check, or trained on
    for step in range(config.max_steps + 1):
        if step % config.check_every == 0:
            ok, text, wins = solved(translator, mission, truth, values, rooms, config,
                                    seed=int(rng.integers(2**31)))
            checks.append({"step": step, "greedy": text, "successes": wins})
            log(f"step {step}: greedy '{text}' succeeds in {wins}/{config.check_episodes}")
            if ok:
                break
        if step == config.max_steps:
            break
        updates += train_step(translator, optimizer, mission, truth, values, config, rng, gen,
                              reward_rooms)
        if rehearse:
            old_mission, old_truth = rehearse[int(rng.integers(len(rehearse)))]
            updates += train_step(translator, optimizer, old_mission, old_truth, values, config,
                                  rng, gen, reward_rooms)
    per_step = config.samples_per_step * (2 if rehearse else 1)
    return {"solved": ok, "steps": step, "updates": updates, "samples": step * per_step,
            "env_steps": rooms.env_steps + reward_rooms.env_steps, "checks": checks}


def make_optimizer(translator: AlgebraDecoder, config: FinetuneConfig) -> torch.optim.Optimizer:
    """AdamW over what ``config.frozen`` leaves trainable ("default": the translator's own,
    everything for the paper's update). Freezing the seq2seq model's word embeddings, a third
    of its parameters, cut a step's time by a third (their dense gradient and update); the
    encoder's too (the default), by a further ~15%."""
    frozen = config.frozen if config.frozen != "default" else \
        "none" if config.update == "paper" else translator.default_frozen
    params = translator.trainable(frozen)
    try:  # the fused kernel is ~6x faster than the per-tensor loop on 37M parameters
        return torch.optim.AdamW(params, lr=config.lr, eps=config.adam_eps, fused=True)
    except (RuntimeError, ValueError):
        return torch.optim.AdamW(params, lr=config.lr, eps=config.adam_eps)


def finetune_and_save(translator_config: TranslatorConfig, config: FinetuneConfig, mission: str,
                      values: ValueFunctions, out: str, start_from: str | None = None,
                      log: Callable[[str], None] = print) -> dict:
    """Fine-tune a translator on one mission (worded in the mission grammar, which gives its
    truth) and save it in ``out`` with its history of missions: a fresh translator of
    ``translator_config``, or the one saved in ``start_from`` (tasks in series). A folder that
    already holds another translator is refused, never overwritten."""
    if storage.has_version(out) and out != start_from:
        raise ValueError(f"{out} already holds a translator; choose another --out (or --from "
                         "it to train it further)")
    if config.update == "paper" and translator_config.design != "seq2seq":
        raise ValueError("--update paper is the encoder-decoder's loss: use --design seq2seq")
    truth = truth_of(mission)
    torch.manual_seed(config.seed)
    history: list[dict] = []
    if start_from:
        translator, meta = load_translator(start_from)
        history = meta.get("history", [])
    else:
        translator = build_translator(translator_config)
    result = finetune(translator, make_optimizer(translator, config), mission, truth, values,
                      config, log=log)
    history.append({"mission": mission, "truth": truth,
                    **{k: result[k] for k in ("solved", "steps", "samples")}})
    save_translator(translator, out, history)
    return result
