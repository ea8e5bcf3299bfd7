"""Phrase translator: every word of the mission is given a role, and the roles are read as a
union of noun phrases, the normal form in which missions word a goal set (``algebra.describe``).

    "pick up a     ball that is   not red or   blue"
     skip skip break ball skip skip not red skip blue     <- one role per word
     one phrase: types {ball}, colours all but {red, blue}
     expression: pickup_ball and not (pickup_red or pickup_blue)

The roles are the 9 primitives, ``not`` (what follows in the phrase is excluded), ``break``
(a new phrase starts: "a", "an", "the") and ``skip``. A word's score for a role is how close
its pretrained input embedding is to the role's word, past a threshold, plus what has been
learned about that word:

    score(word w, role r) = s * (cos(e_w, e(word of r)) - tau_r) + G * L[w, r]
    score(word w, skip)   =                                         G * L[w, skip]

The word of a primitive is its own ("red", "ball"); of ``not`` and ``break``, "not" and "a".
``L``, one row of role logits per vocabulary word (zero at first), is all that fine-tuning
changes: what a mission teaches about a word stays with that word, so learning "neither"
cannot unlearn "red". A word may be read as a primitive only where its cosine passes the
threshold (the other primitives are masked): learning chooses between reading a word and
skipping it, and for the operator words which operator, but never lets "nor" stand in for
"yellow". The grammar carries the structure (``or`` within a phrase, ``and``
between a colour and a type, negation by exclusion) and the embeddings carry what a word
never trained on means: "violet" reads as purple and "sphere" as ball before any training.
Each word's role is drawn independently, so an expression's log-probability is the sum over
the words; ``AlgebraDecoder``'s fine-tuning (``finetune.py``) trains it, less a small reward
for each word read as ``not`` (``not_cost``), so that of readings with the same goal set the
one that negates with the fewest words is learned.

With ``context_gain`` > 0 a word's scores also read its context: plus ``gain * W h_t``, with
``h_t`` the frozen encoder's last state of the word (unit length) and ``W`` learned from zero,
so that "," can learn to open a phrase in one mission and not in another. What it costs and
gains on free wording, side by side with the lexicon alone: RESULTS.md.

A mission is refused (``check_readable``) when a word is unknown to the pretrained tokenizer
(split into pieces, or its unknown token: "chartreuse") or when fewer than ``min_confidence`` of the
readings sampled from the role distributions have the goal set of the likeliest one ("pick
up the orange ball": orange is about as near yellow as red and purple): a reading that rests
on a guess is not acted on. A word that no training mission held (in a series of the
``extended`` preset, "except" was one until ``algebra.PARAPHRASE_TRAINING``) has only its
embedding to give it a role, and that prior is confident where it is wrong ("except" skipped,
p 0.97): a mission is refused too when such a word has at least ``untrained_doubt``
probability of a role that changes the goal set read. The
words trained on are kept with the translator (``trained_words``, token ids; ``None`` for a
translator saved before they were: then this check is off).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from goalgebra.core.algebra import PRIMITIVES
from goalgebra.translators.decoding import AlgebraDecoder, TranslatorError, entropy_of
from goalgebra.translators.reading import (
    LEXICON_GAIN,
    NOT,
    ROLE_WORDS,
    ROLES,
    SCORE_SCALE,
    PhraseConfig,
    RoleReading,
)

KEPT_STATES = 4096  # missions whose contextual states are kept (``PhraseNet.states``)


class PhraseNet(nn.Module):
    """Role scores for every word of a mission; see the module docstring."""

    def __init__(self, encoder: nn.Module, primitive_ids: list[list[int]],
                 role_word_ids: list[int], config: PhraseConfig,
                 ends: tuple[int, int] | None = None):
        super().__init__()
        self.encoder = encoder  # for its word embeddings (and so that it saves whole)
        # listed once: walking the module tree for them took 30% of a series' readings
        self.encoder_parameters = list(encoder.parameters())
        width = max(len(i) for i in primitive_ids)  # subwords of each primitive's word
        self.register_buffer("primitive_ids", torch.tensor(
            [i + [-1] * (width - len(i)) for i in primitive_ids]), persistent=False)
        self.register_buffer("role_word_ids", torch.tensor(role_word_ids), persistent=False)
        self.register_buffer("threshold", torch.tensor(
            [config.primitive_threshold] * len(PRIMITIVES)
            + [config.not_threshold, config.break_threshold]), persistent=False)
        self.lexicon = nn.Embedding(encoder.config.vocab_size, len(ROLES))
        nn.init.zeros_(self.lexicon.weight)
        self.context_gain, self.ends = config.context_gain, ends  # ends: [CLS], [SEP]
        self.kept_states: dict[tuple[int, ...], torch.Tensor] = {}
        if self.context_gain:  # zero at first: the same roles as without it until trained
            self.context_head = nn.Linear(encoder.config.hidden_size, len(ROLES), bias=False)
            nn.init.zeros_(self.context_head.weight)

    def get_input_embeddings(self) -> nn.Embedding:
        return self.encoder.get_input_embeddings()

    def get_encoder(self) -> nn.Module:
        return self.encoder

    def states(self, ids: torch.Tensor) -> torch.Tensor:
        """The encoder's last states of the words ``ids`` ``[T]``, read between [CLS] and
        [SEP] as in its pretraining, at unit length ``[T, d]``. Kept per mission while the
        encoder is frozen and without dropout: a series reads each evaluation mission after
        every task, and the encoder pass is ~90% of a reading's time."""
        grad = any(p.requires_grad for p in self.encoder_parameters)
        fixed = not grad and not self.encoder.training
        key = tuple(ids.tolist())
        if fixed and key in self.kept_states:
            return self.kept_states[key]
        cls, sep = (torch.tensor([i], device=ids.device) for i in self.ends)
        with torch.set_grad_enabled(grad and torch.is_grad_enabled()):
            hidden = self.encoder(input_ids=torch.cat([cls, ids, sep])[None]).last_hidden_state
        states = nn.functional.normalize(hidden[0, 1:-1], dim=-1)
        if fixed:
            if len(self.kept_states) >= KEPT_STATES:
                self.kept_states.clear()
            self.kept_states[key] = states
        return states

    def load_state_dict(self, *args, **kwargs):
        self.kept_states.clear()  # they were read with other weights
        return super().load_state_dict(*args, **kwargs)

    def role_vectors(self) -> torch.Tensor:
        """The roles' words ``[11, d]``: each primitive's (the mean of its subwords'
        embeddings), then "not" and "a"."""
        ids = self.primitive_ids
        table = self.get_input_embeddings()(ids.clamp(min=0))
        keep = (ids >= 0).unsqueeze(-1).float()
        operators = self.get_input_embeddings()(self.role_word_ids)
        return torch.cat([(table * keep).sum(1) / keep.sum(1), operators])

    def forward(self, ids: torch.Tensor) -> torch.Tensor:
        """Scores ``[T, len(ROLES)]`` of the words ``ids`` ``[T]``."""
        words = self.get_input_embeddings()(ids)
        unit = nn.functional.normalize(self.role_vectors(), dim=-1)
        match = nn.functional.normalize(words, dim=-1) @ unit.T  # [T, 11]
        prior = nn.functional.pad(SCORE_SCALE * (match - self.threshold), (0, 1))
        scores = prior + LEXICON_GAIN * self.lexicon(ids)
        if self.context_gain:
            scores = scores + self.context_gain * self.context_head(self.states(ids))
        # A word reads as a primitive only if its embedding is near that primitive's word:
        # otherwise two words could swap their readings ("nor" as yellow, "yellow" skipped,
        # the same goal set) and the swap would unlearn every other mission with "yellow".
        far = nn.functional.pad(match[:, :len(PRIMITIVES)] < self.threshold[:len(PRIMITIVES)],
                                (0, len(ROLES) - len(PRIMITIVES)))
        return scores.masked_fill(far, float("-inf"))


class PhraseTranslator(RoleReading, AlgebraDecoder):
    """Missions to expressions through ``PhraseNet``: a "sequence" is the role of each word of
    the mission (its non-special subwords, in order), and ``to_text`` reads it
    (``read_roles``). Same interface as the other designs for decoding and fine-tuning; it
    reads, doubts and refuses as ``reading.RoleReading`` does from its role probabilities."""

    default_frozen = "encoder"

    def __init__(self, encoder: nn.Module, tokenizer, config: PhraseConfig = PhraseConfig()):
        ids = [tokenizer(p.removeprefix("pickup_"), add_special_tokens=False)["input_ids"]
               for p in PRIMITIVES]
        anchors = [tokenizer.convert_tokens_to_ids(ROLE_WORDS[r]) for r in ("not", "break")]
        ends = (tokenizer.cls_token_id, tokenizer.sep_token_id) if config.context_gain else None
        super().__init__(PhraseNet(encoder, ids, anchors, config, ends), "extended")
        self.tokens, self.end = ROLES, -1  # no end token: one role per word
        self.config, self.tokenizer = config, tokenizer
        self.min_confidence = config.min_confidence
        self.trained_words: set[int] | None = set()

    def context(self, mission: str) -> torch.Tensor:
        """The mission's subword ids, special tokens left out ``[T]``."""
        return torch.tensor(self.subword_ids(mission), device=self.device)

    def role_log_probs(self, mission: str, temperature: float = 1.0) -> torch.Tensor:
        """``[T, len(ROLES)]`` log-probabilities of each word's role (with grad)."""
        return torch.log_softmax(self.model(self.context(mission)) / temperature, -1)

    @torch.no_grad()
    def role_probs(self, mission: str) -> np.ndarray:
        return self.role_log_probs(mission).exp().double().cpu().numpy()

    def sampled_roles(self, mission: str, n: int, seed: int = 0) -> list[list[int]]:
        """Drawn by torch, as before the numpy reader: the fine-tuning's solved check reads
        the agreement, and with numpy's stream there one series of 10 (extended preset,
        trial 8) learnt "a" as skip and acted on 7 free-wording missions wrongly."""
        return self.sample(mission, n, generator=torch.Generator().manual_seed(seed))

    def sample_scored(self, mission: str, n: int = 1, temperature: float = 1.0,
                      greedy: bool = False, generator: torch.Generator | None = None
                      ) -> tuple[list[list[int]], torch.Tensor, torch.Tensor]:
        logp = self.role_log_probs(mission, temperature)  # [T, R]
        if greedy:
            picks = logp.argmax(-1).expand(n, -1)
        else:
            picks = torch.multinomial(logp.detach().exp(), n, replacement=True,
                                      generator=generator).T  # [n, T]
        chosen = logp.gather(1, picks.T).T  # [n, T]
        entropy = entropy_of(logp).mean().expand(n)
        return picks.tolist(), chosen.sum(1), entropy

    def log_prob(self, mission: str, seqs: list[list[int]],
                 temperature: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
        logp = self.role_log_probs(mission, temperature)
        picks = torch.tensor(seqs, device=self.device)
        if picks.shape[1:] != (logp.shape[0],):
            raise TranslatorError("a role sequence must give one role per word of the mission")
        chosen = logp.gather(1, picks.T).T
        return chosen.sum(1), entropy_of(logp).mean().expand(len(seqs))

    def reading_cost(self, seq: list[int]) -> float:
        # "a ball that is not red" reads the same with "is" as `not` as without: rewarded
        # alike, RL learnt "is" as `not` (p 0.94), and then "a ball that is red" as an exclusion.
        return self.config.not_cost * sum(r == NOT for r in seq)
