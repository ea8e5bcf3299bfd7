"""Fine-tuning the translator on a mission with reinforcement learning.

One training step = one update from ``samples`` expressions sampled (temperature 1.0) for the
mission. Two updates:

- ``paper``: the paper's loss, one sample per step, its subword cross-entropy weighted by its
  reward, -r * sum log p(subwords), AdamW 1e-4.
- ``default``: REINFORCE over the algebra-token distribution with a batch-mean baseline:
  8 samples per step, advantage = r - mean(r), no update when all rewards are equal (nothing
  to learn from), an entropy bonus so that a solved task does not collapse the policy.

A task is solved when the composed policy of the greedy expression succeeds in >= 95 of 100
rollouts, checked at step 0 and every ``check_every`` steps (the paper checks every 100). With
one distractor that check is weak: a colour-only expression ("pickup_red" for "pick up the
red ball") fails only when the distractor is another red kind (2 of 18) and the agent reaches
it first, so it passes ~half the time; ``solved_by="equivalence"`` asks for the true goal set.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from goalgebra.algebra import AlgebraError, Expr, canonical, equivalent, parse
from goalgebra.feedback import env_reward, logic_reward
from goalgebra.rollout import RoomBatch
from goalgebra.translator import Translator, TranslatorError, load_seq2seq
from goalgebra.values import ComposedPolicy, ValueFunctions


@dataclass
class FinetuneConfig:
    feedback: str = "logic"  # logic | env
    update: str = "default"  # default | paper
    samples: int = 8  # expressions per training step (the paper: 1)
    lr: float = 1e-4
    entropy_bonus: float = 0.01
    temperature: float = 1.0
    max_steps: int = 1_000
    check_every: int = 10
    check_episodes: int = 100
    solved_successes: int = 95
    rollouts: int = 50  # per env reward
    solved_by: str = "rollouts"  # rollouts (the paper's check) | equivalence (stricter)
    num_distractors: int = 1
    seed: int = 0

    def __post_init__(self):
        if self.feedback not in ("logic", "env"):
            raise ValueError(f"feedback must be logic or env, not {self.feedback!r}")
        if self.update not in ("default", "paper"):
            raise ValueError(f"update must be default or paper, not {self.update!r}")
        if self.update == "paper":
            self.samples = 1


def solved(translator: Translator, mission: str, truth: str | Expr, values: ValueFunctions,
           rooms: RoomBatch, config: FinetuneConfig, seed: int) -> tuple[bool, str, int]:
    """(solved, greedy expression, successes in ``check_episodes`` rollouts)."""
    text, _ = translator.translate(mission)
    try:
        expr = parse(text)
    except AlgebraError:
        return False, text, 0
    episodes = rooms.run(ComposedPolicy(values, expr), truth, config.check_episodes, seed)
    wins = sum(e.success for e in episodes)
    if config.solved_by == "equivalence":
        return equivalent(expr, truth), text, wins
    needed = config.solved_successes * config.check_episodes / 100
    return wins >= needed, text, wins


def train_step(translator: Translator, optimizer: torch.optim.Optimizer, mission: str,
               truth: str | Expr, values: ValueFunctions, config: FinetuneConfig,
               rng: np.random.Generator, gen: torch.Generator, reward_rooms: RoomBatch) -> bool:
    """Sample, reward, update; returns whether an update was made."""
    seqs = translator.sample(mission, config.samples, config.temperature, generator=gen)
    texts = [translator.to_text(s) for s in seqs]
    if config.feedback == "logic":
        rewards = [logic_reward(t, truth) for t in texts]
    else:
        rewards = [env_reward(t, truth, values, reward_rooms, config.rollouts,
                              seed=int(rng.integers(2**31))) for t in texts]
    r = torch.tensor(rewards)
    if config.update == "paper":
        loss = -(r * translator.subword_log_prob(mission, seqs)).sum()
    else:
        if torch.all(r == r[0]):
            return False  # no advantage: nothing to learn from this batch
        unique = sorted({tuple(s) for s in seqs})  # identical samples share one pass
        advantage = dict.fromkeys(unique, 0.0)
        for s, a in zip(seqs, (r - r.mean()).tolist(), strict=True):
            advantage[tuple(s)] += a / len(seqs)
        logp, entropy = translator.log_prob(mission, [list(u) for u in unique],
                                            config.temperature)
        adv = torch.tensor([advantage[u] for u in unique])
        loss = -(adv * logp).sum() - config.entropy_bonus * entropy.mean()
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
    return True


def finetune(translator: Translator, optimizer: torch.optim.Optimizer, mission: str,
             truth: str | Expr, values: ValueFunctions, config: FinetuneConfig,
             log: Callable[[str], None] = print) -> dict:
    """Train until solved or ``max_steps``; returns the steps taken and the checks made."""
    rng = np.random.default_rng(config.seed)
    gen = torch.Generator().manual_seed(config.seed)
    rooms = RoomBatch(min(32, config.check_episodes), num_distractors=config.num_distractors)
    reward_rooms = RoomBatch(min(50, config.rollouts), num_distractors=config.num_distractors)
    checks = []
    for step in range(config.max_steps + 1):
        if step % config.check_every == 0:
            ok, text, wins = solved(translator, mission, truth, values, rooms, config,
                                    seed=int(rng.integers(2**31)))
            checks.append({"step": step, "greedy": text, "successes": wins})
            log(f"step {step}: greedy '{text}' succeeds in {wins}/{config.check_episodes}")
            if ok:
                return {"solved": True, "steps": step, "samples": step * config.samples,
                        "checks": checks}
        if step == config.max_steps:
            break
        train_step(translator, optimizer, mission, truth, values, config, rng, gen,
                   reward_rooms)
    return {"solved": False, "steps": config.max_steps,
            "samples": config.max_steps * config.samples, "checks": checks}


def make_optimizer(translator: Translator, lr: float) -> torch.optim.Optimizer:
    params = [p for p in translator.model.parameters() if p.requires_grad]
    try:  # the fused kernel is ~6x faster than the per-tensor loop on 37M parameters
        return torch.optim.AdamW(params, lr=lr, fused=True)
    except (RuntimeError, ValueError):
        return torch.optim.AdamW(params, lr=lr)


# --- saving and loading a fine-tuned translator -------------------------------------------

def save_translator(translator: Translator, out: str, source: dict) -> None:
    from safetensors.torch import save_model

    os.makedirs(out, exist_ok=True)
    save_model(translator.model, os.path.join(out, "model.safetensors"))
    translator.model.config.save_pretrained(out)
    translator.tokenizer.save_pretrained(out)
    with open(os.path.join(out, "translator.json"), "w") as f:
        json.dump({"grammar": translator.grammar, "max_tokens": translator.max_tokens,
                   "well_formed": translator.well_formed, **source}, f, indent=2)


def load_translator(folder: str) -> tuple[Translator, dict]:
    """A translator saved by ``save_translator``; TranslatorError if the folder is broken."""
    from safetensors import SafetensorError
    from safetensors.torch import load_model

    meta_path = os.path.join(folder, "translator.json")
    try:
        with open(meta_path) as f:
            meta = json.load(f)
    except FileNotFoundError:
        raise TranslatorError(f"{folder} is not a saved translator (no translator.json)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise TranslatorError(f"{meta_path} is corrupt: {error}") from None
    if meta.get("model") == "minilm":  # the architecture from the package, weights from here
        model, tokenizer = load_seq2seq("minilm", init="random")
    else:
        model, tokenizer = _from_folder(folder)
    try:
        load_model(model, os.path.join(folder, "model.safetensors"), strict=True)
    except (SafetensorError, RuntimeError, OSError) as error:
        first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise TranslatorError(f"{folder}/model.safetensors does not load: {first}") from None
    return Translator(model, tokenizer, meta["grammar"], meta["max_tokens"],
                      meta.get("well_formed", False)), meta


def _from_folder(folder: str):
    from transformers import AutoConfig, AutoModelForSeq2SeqLM, AutoTokenizer

    try:
        config = AutoConfig.from_pretrained(folder)
        return AutoModelForSeq2SeqLM.from_config(config), AutoTokenizer.from_pretrained(folder)
    except (OSError, ValueError) as error:
        raise TranslatorError(f"cannot rebuild the model in {folder}: {error}") from None


def truth_of(mission: str) -> str:
    """The ground-truth expression of a mission worded in the mission grammar."""
    from goalgebra.algebra import parse_mission, satisfiable

    return canonical(satisfiable(parse_mission(mission)))
