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

import json
import os
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from goalgebra.algebra import AlgebraError, Expr, canonical, equivalent, parse
from goalgebra.feedback import env_reward, logic_reward
from goalgebra.pointer import READS, PointerTranslator
from goalgebra.rollout import RoomBatch
from goalgebra.translator import FROZEN, AlgebraDecoder, Translator, TranslatorError, load_seq2seq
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
    on_equal: str = "skip"  # all rewards equal: skip | entropy (failed alike: entropy step)
    frozen: str | None = None  # none | embeddings | encoder | lower; None: see make_optimizer
    seed: int = 0

    def __post_init__(self):
        if self.on_equal not in ("skip", "entropy"):
            raise ValueError(f"on_equal must be skip or entropy, not {self.on_equal!r}")
        if self.frozen not in (None,) + FROZEN:
            raise ValueError(f"frozen must be one of {', '.join(FROZEN)}, not {self.frozen!r}")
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
    if config.solved_by == "equivalence" and config.check_episodes == 0:
        return equivalent(expr, truth), text, 0  # no rollouts wanted: the goal set decides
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
    if config.update == "paper":
        seqs = translator.sample(mission, 1, config.temperature, generator=gen)
    else:  # the passes that draw the samples also give their log-probabilities
        seqs, logp, entropy = translator.sample_scored(mission, config.samples,
                                                       config.temperature, generator=gen)
    rewards = step_rewards([translator.to_text(q) for q in seqs], truth, values, config,
                           reward_rooms, seed=int(rng.integers(2**31)))
    r = torch.tensor(rewards)
    if config.update == "paper":
        loss = -(r * translator.subword_log_prob(mission, seqs)).sum()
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
    cache = {t: env_reward(t, truth, values, reward_rooms, config.rollouts, seed=seed)
             for t in dict.fromkeys(texts)}
    return [cache[t] for t in texts]


def finetune(translator: AlgebraDecoder, optimizer: torch.optim.Optimizer, mission: str,
             truth: str | Expr, values: ValueFunctions, config: FinetuneConfig,
             log: Callable[[str], None] = print,
             rehearse: list[tuple[str, str]] | None = None) -> dict:
    """Train until solved or ``max_steps``; returns the steps taken and the checks made.
    ``rehearse``: earlier (mission, truth) pairs; each step then also trains on one of them,
    drawn at random (its samples are counted in ``samples``)."""
    rng = np.random.default_rng(config.seed)
    gen = torch.Generator().manual_seed(config.seed)
    distractors = config.num_distractors
    rooms = RoomBatch(max(1, min(32, config.check_episodes)), num_distractors=distractors)
    reward_rooms = RoomBatch(min(50, config.rollouts), num_distractors=distractors)
    checks, per_step = [], 2 if rehearse else 1
    for step in range(config.max_steps + 1):
        if step % config.check_every == 0:
            ok, text, wins = solved(translator, mission, truth, values, rooms, config,
                                    seed=int(rng.integers(2**31)))
            checks.append({"step": step, "greedy": text, "successes": wins})
            log(f"step {step}: greedy '{text}' succeeds in {wins}/{config.check_episodes}")
            if ok:
                return {"solved": True, "steps": step,
                        "samples": step * config.samples * per_step, "checks": checks}
        if step == config.max_steps:
            break
        train_step(translator, optimizer, mission, truth, values, config, rng, gen,
                   reward_rooms)
        if rehearse:
            old_mission, old_truth = rehearse[int(rng.integers(len(rehearse)))]
            train_step(translator, optimizer, old_mission, old_truth, values, config, rng, gen,
                       reward_rooms)
    return {"solved": False, "steps": config.max_steps,
            "samples": config.max_steps * config.samples * per_step, "checks": checks}


def make_optimizer(translator: AlgebraDecoder, config: FinetuneConfig) -> torch.optim.Optimizer:
    """AdamW over what ``config.frozen`` leaves trainable (None: the translator's default,
    everything for the paper's update). Freezing the seq2seq model's word embeddings, a third
    of its parameters, cut a step's time by a third (their dense gradient and update); the
    encoder's too (the default), by a further ~15%."""
    frozen = config.frozen or ("none" if config.update == "paper" else translator.default_frozen)
    params = translator.trainable(frozen)
    try:  # the fused kernel is ~6x faster than the per-tensor loop on 37M parameters
        return torch.optim.AdamW(params, lr=config.lr, fused=True)
    except (RuntimeError, ValueError):
        return torch.optim.AdamW(params, lr=config.lr)


# --- saving and loading a fine-tuned translator -------------------------------------------

def save_translator(translator: AlgebraDecoder, out: str, source: dict) -> None:
    """Weights (safetensors), the model's and tokenizer's configs and ``translator.json``
    (how to decode, the design, what it was trained on) in ``out``."""
    from safetensors.torch import save_model

    os.makedirs(out, exist_ok=True)
    save_model(translator.model, os.path.join(out, "model.safetensors"))
    meta = {"grammar": translator.grammar, "max_tokens": translator.max_tokens,
            "well_formed": translator.well_formed, "distinct": translator.distinct}
    if isinstance(translator, PointerTranslator):
        translator.model.encoder.config.save_pretrained(out)
        meta["design"] = translator.model.read
        meta["coverage"] = translator.model.coverage
    else:
        translator.model.config.save_pretrained(out)
        meta["design"] = "seq2seq"
    translator.tokenizer.save_pretrained(out)
    with open(os.path.join(out, "translator.json"), "w") as f:
        json.dump({**meta, **source}, f, indent=2)


def load_translator(folder: str) -> tuple[AlgebraDecoder, dict]:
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
    if not isinstance(meta, dict) or not {"grammar", "max_tokens"} <= meta.keys():
        raise TranslatorError(f"{meta_path} is corrupt: no grammar or max_tokens")
    design = meta.get("design", "seq2seq")
    if design in READS:  # a pointer translator: encoder architecture and tokenizer from here
        from transformers import AutoTokenizer, BertConfig, BertModel

        try:
            encoder = BertModel(BertConfig.from_pretrained(folder), add_pooling_layer=False)
            tokenizer = AutoTokenizer.from_pretrained(folder)
        except (OSError, ValueError) as error:
            raise TranslatorError(f"cannot rebuild the encoder in {folder}: {error}") from None
        try:
            translator = PointerTranslator(encoder, tokenizer, meta["grammar"],
                                           meta["max_tokens"], meta.get("well_formed", True),
                                           read=design, distinct=meta.get("distinct", False),
                                           coverage=meta.get("coverage", 0.0))
        except (TypeError, ValueError) as error:  # e.g. a coverage that is not a number
            raise TranslatorError(f"{meta_path} is corrupt: {error}") from None
    elif design == "seq2seq":  # minilm: the architecture from the package, weights from here
        model_and_tokenizer = (load_seq2seq("minilm", init="random")
                               if meta.get("model") == "minilm" else _from_folder(folder))
        translator = Translator(*model_and_tokenizer, meta["grammar"], meta["max_tokens"],
                                meta.get("well_formed", False), meta.get("distinct", False))
    else:
        raise TranslatorError(f"{meta_path}: unknown design {design!r}")
    try:
        load_model(translator.model, os.path.join(folder, "model.safetensors"), strict=True)
    except (SafetensorError, RuntimeError, OSError) as error:
        first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise TranslatorError(f"{folder}/model.safetensors does not load: {first}") from None
    return translator, meta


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
