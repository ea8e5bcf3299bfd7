"""Pointer translator: a frozen pretrained encoder reads the mission and a small decoder points
at its words; each primitive is scored by how much the pointed-at words are the primitive's own
word in the encoder's (pretrained) word-embedding space.

    "pick up the red ball" --MiniLM--> states h_t, word embeddings e_t
    step k:  a = softmax_t(q_k . W h_t - c * sum_{w used} cos+(e_t, e(w)))
                                            q_k = step query + last token (a primitive read
                                                  through its word's embedding)
      read="copy": score(pickup_w) = s * sum_t a_t cos(e_t, e(w)) - r * [w already used]
      read="mix":  score(pickup_w) = s * cos(sum_t a_t e_t, e(w)) - r * [w already used]
             score(and, end, or, not, ...) = linear(sum_t a_t h_t + q_k)     (learned)

"copy" favours, before any training, the primitives whose words occur in the mission, and
``repeat_prior`` (the initial r) says that a conjunction does not repeat an operand
(x and x = x); learning a task then only teaches where to look and when to stop. "mix" (the
probe the transfer issue describes) has to learn to focus before its output means anything.
The encoder and the word embeddings stay as initialised (``frozen="encoder"``): ~0.45M
parameters are trained.

``end_prior`` starts the operator head at zero weights with END ``end_prior`` above the other
operators, so that before any training every mission reads as its likeliest primitive alone,
with the same odds for "and" everywhere: what the first task teaches about "and" then holds for
every mission, where a random head's per-mission odds made it hold for some (and made the
first task solved before training in about half the trials, by chance). ``distinct`` forbids
a repeated operand in decoding (x and x = x) instead of learning the repeat penalty.
``coverage`` (c, fixed) keeps the attention off the words already read out as operands, so
that "pick up the red sphere" after ``pickup_red`` attends to "sphere" rather than to a mix
still holding "red" (whose nearest unused primitive is ``pickup_blue``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from goalgebra.core.algebra import PRIMITIVES
from goalgebra.options import setting, validate
from goalgebra.translators.decoding import (
    GRAMMARS,
    MAX_TOKENS,
    AlgebraDecoder,
)
from goalgebra.translators.missions import INITS, TranslatorError, check_mission

READS = ("mix", "copy")
SCORE_SCALE = 20.0  # the initial scale of cosine matches as primitive scores (learned after)


@dataclass(frozen=True)
class PointerConfig:
    """The pointer translator; the defaults are the best setting measured (RESULTS.md)."""

    design: str = setting("mix", "translator design: mix or copy read the mission's words "
                                 "(pointer.py), seq2seq is the encoder-decoder",
                          choices=READS)
    init: str = setting("pretrained", "pretrained weights or the same architecture at "
                                      "random", choices=INITS)
    grammar: str = setting("conjunctive", "algebra tokens decoded", choices=tuple(GRAMMARS))
    distinct: bool = setting(True, "decoding forbids a repeated operand (x and x)")
    repeat_prior: float = setting(0.0, "pointer: initial learned penalty on a repeated operand")
    query_gain: float = setting(1.0, "pointer: initial scale of the attention query's weights")
    end_prior: float | None = setting(0.5, "pointer: start the operator head at zero with END "
                                           "this many logits ahead (none: a random head)")
    coverage: float = setting(5.0, "pointer: lower the attention on words already read out as "
                                   "operands by this times their match (0: off)", minimum=0)

    def __post_init__(self):
        validate(self)


class PointerNet(nn.Module):
    """The trainable decoder around a (frozen) encoder; see the module docstring."""

    def __init__(self, encoder: nn.Module, n_tokens: int, max_tokens: int,
                 primitive_ids: list[list[int]], config: PointerConfig):
        super().__init__()
        self.read, self.coverage = config.design, float(config.coverage)
        d = encoder.config.hidden_size
        self.encoder = encoder
        self.encoder_parameters = list(encoder.parameters())  # listed once: read every mission
        self.step = nn.Parameter(torch.randn(max_tokens, d) * 0.02)
        self.previous = nn.Embedding(n_tokens + 1, d)  # the last token, or "none yet"
        nn.init.normal_(self.previous.weight, std=0.02)
        self.previous_word = nn.Linear(d, d)  # a primitive last token, read through its word
        nn.init.normal_(self.previous_word.weight, std=0.02)
        self.query = nn.Linear(d, d)
        with torch.no_grad():  # > 1: attention logits that spread from the start, so that
            self.query.weight.mul_(config.query_gain)  # the first updates move where it looks
        self.key = nn.Linear(d, d)
        self.operators = nn.Linear(d, n_tokens)  # used for the non-primitive tokens only
        self.log_scale = nn.Parameter(torch.tensor(SCORE_SCALE).log())
        self.repeat_penalty = nn.Parameter(torch.tensor(float(config.repeat_prior)))
        # Subword ids of each primitive's word, padded with -1 ("grey" may be one or two).
        width = max(len(i) for i in primitive_ids)
        self.register_buffer("primitive_ids", torch.tensor(
            [i + [-1] * (width - len(i)) for i in primitive_ids]), persistent=False)

    def get_input_embeddings(self) -> nn.Embedding:
        return self.encoder.get_input_embeddings()

    def get_encoder(self) -> nn.Module:
        return self.encoder

    def primitive_embeddings(self) -> torch.Tensor:
        """Each primitive's word as the mean pretrained embedding of its subwords ``[9, d]``."""
        ids = self.primitive_ids
        table = self.get_input_embeddings()(ids.clamp(min=0))
        keep = (ids >= 0).unsqueeze(-1).float()
        return (table * keep).sum(1) / keep.sum(1)

    def forward(self, states: torch.Tensor, words: torch.Tensor, mask: torch.Tensor,
                step: torch.Tensor, previous: torch.Tensor, used: torch.Tensor) -> torch.Tensor:
        """Scores ``[N, C]`` for N prefixes of one mission: ``states``/``words`` ``[T, d]``
        (contextual states, input embeddings), ``mask`` ``[T]`` (words that may be pointed
        at), ``step``/``previous`` ``[N]`` (the prefix's length and last token, C if none),
        ``used`` ``[N, 9]`` (which primitives the prefix holds). Tokens 0-8 are the
        primitives, in PRIMITIVES' order (as in every grammar)."""
        prims = self.primitive_embeddings()
        n_prims = len(prims)
        is_prim = previous < n_prims
        last = torch.zeros(len(previous), prims.shape[1], device=prims.device)
        last[is_prim] = prims[previous[is_prim]]
        q = self.step[step] + self.previous(previous) + self.previous_word(last)  # [N, d]
        logits = self.query(q) @ self.key(states).T / states.shape[-1] ** 0.5  # [N, T]
        unit = nn.functional.normalize(prims, dim=-1)
        word_match = nn.functional.normalize(words, dim=-1) @ unit.T  # [T, 9]
        if self.coverage:  # words already read out as operands draw less attention
            logits = logits - self.coverage * (used @ word_match.clamp(min=0).T)
        attention = torch.softmax(logits.masked_fill(~mask, float("-inf")), -1)
        if self.read == "copy":  # how strongly the attended words are each primitive's word
            match = attention @ word_match  # [N, 9]
        else:  # "mix": how close the mix of the attended words is to each primitive's word
            match = nn.functional.normalize(attention @ words, dim=-1) @ unit.T
        out = self.operators(attention @ states + q)
        out[:, :n_prims] = self.log_scale.exp() * match - self.repeat_penalty * used
        return out


KEPT_CONTEXTS = 4096  # missions whose encoder states a pointer translator keeps


class PointerTranslator(AlgebraDecoder):
    """Missions to expressions through ``PointerNet``; same decoding and fine-tuning as the
    seq2seq ``Translator`` (``sample``, ``sample_scored``, ``log_prob``, ``translate``)."""

    default_frozen = "encoder"

    def __init__(self, encoder: nn.Module, tokenizer, config: PointerConfig = PointerConfig()):
        tokens = GRAMMARS[config.grammar]
        if tokens[:len(PRIMITIVES)] != PRIMITIVES:
            raise TranslatorError("the grammar must start with the primitives, in order")
        words = [p.removeprefix("pickup_") for p in PRIMITIVES]
        ids = [tokenizer(w, add_special_tokens=False)["input_ids"] for w in words]
        net = PointerNet(encoder, len(tokens), MAX_TOKENS[config.grammar], ids, config)
        super().__init__(net, config.grammar, well_formed=True, distinct=config.distinct)
        self.config, self.tokenizer = config, tokenizer
        self._kept: dict[str, tuple] = {}  # mission -> context, while the encoder is fixed
        self._kept_versions: tuple | None = None
        if config.end_prior is not None:  # the same odds for every mission: one primitive,
            operators = self.model.operators  # then END
            with torch.no_grad():
                operators.weight.zero_()
                operators.bias.zero_()
                operators.bias[self.end] = config.end_prior

    def context(self, mission: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        encoder, parameters = self.model.encoder, self.model.encoder_parameters
        grad = any(p.requires_grad for p in parameters)
        # a frozen encoder without dropout reads a mission the same way every time: kept per
        # mission (a serial trial reads its 86 missions after every task: 80% of its time),
        # until a weight is written (its version counter moves)
        fixed = not grad and not encoder.training
        versions = tuple(p._version for p in parameters) if fixed else None
        if versions != self._kept_versions:
            self._kept, self._kept_versions = {}, versions
        if fixed and mission in self._kept:
            return self._kept[mission]
        batch = self.tokenizer([check_mission(mission)], return_tensors="pt")
        ids = batch["input_ids"].to(self.device)
        with torch.set_grad_enabled(grad and torch.is_grad_enabled()):
            states = encoder(input_ids=ids).last_hidden_state[0]
        words = self.model.get_input_embeddings()(ids[0])
        special = torch.tensor(self.tokenizer.get_special_tokens_mask(
            ids[0].tolist(), already_has_special_tokens=True), dtype=torch.bool)
        context = states, words, ~special.to(self.device)
        if fixed and len(self._kept) < KEPT_CONTEXTS:
            self._kept[mission] = context
        return context

    def prefix_scores(self, context, prefixes: list[list[int]],
                      allowed: list[list[bool]] | None = None) -> torch.Tensor:
        states, words, mask = context
        step = torch.tensor([len(p) for p in prefixes], device=self.device)
        none_yet = len(self.tokens)
        previous = torch.tensor([p[-1] if p else none_yet for p in prefixes], device=self.device)
        used = torch.zeros(len(prefixes), len(PRIMITIVES), device=self.device)
        for row, p in enumerate(prefixes):
            for t in p:
                if t < len(PRIMITIVES):
                    used[row, t] = 1.0
        return self.model(states, words, mask, step, previous, used)
