"""Decoding over the algebra's tokens, shared by every translator design.

A translator scores the next algebra token (``pickup_red``, ``and``, the end token, ...)
after a prefix of them; this module draws expressions from those scores (temperature
sampling, greedy), optionally restricted to prefixes of well-formed expressions, and gives
their log-probabilities and entropies for reinforcement learning. The designs are
``seq2seq.py`` (an encoder-decoder scoring each token through its subwords) and ``pointer.py``
(a frozen encoder whose words are pointed at); ``translator.py`` builds, saves and loads them.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch

from goalgebra.core.algebra import (
    BEYOND_CONJUNCTIONS,
    PRIMITIVES,
    AlgebraError,
    goal_mask,
    mission_words,
)
from goalgebra.translators.missions import (
    CONFIDENCE_SAMPLES,
    TranslatorError,
    check_words,
    unconfident,
)

END = "<end>"
GRAMMARS: dict[str, tuple[str, ...]] = {
    "conjunctive": PRIMITIVES + ("and", END),
    "extended": PRIMITIVES + ("and", "or", "not", "(", ")", END),
}
MAX_TOKENS = {"conjunctive": 3, "extended": 9}
FROZEN = ("none", "embeddings", "encoder", "lower")
PRECISIONS = ("fp32", "bf16")  # of a training step's matrix products (``learning``)


def native_bf16() -> bool:
    """Whether this machine's CPU multiplies bfloat16 matrices in hardware (AVX512-BF16 or
    AMX). Without it oneDNN emulates them: on an AVX2-only EPYC a bf16 control step took
    3.4-4.5x an fp32 one and a pretraining step 21x; on the machine of 2026-12-22's first
    measurements (its CPU not recorded) 0.8x and 0.5x (benchmarks/RESULTS.md)."""
    cpu = getattr(torch, "cpu", None)
    try:
        return bool(cpu._is_avx512_bf16_supported() or cpu._is_amx_tile_supported())
    except AttributeError:  # a torch without these probes: assume none
        return False


def default_precision() -> str:
    """The faster precision of a training step on this machine's CPU: bf16 where it is native,
    else fp32 (a study records the one it ran, and resumes only at it)."""
    return "bf16" if native_bf16() else "fp32"


def well_formed_next(tokens: tuple[str, ...], prefix: list[int], max_tokens: int,
                     distinct: bool = False) -> list[bool]:
    """Which algebra tokens may follow ``prefix`` so that the expression can still be completed
    within ``max_tokens`` tokens: operands where an operand is due, operators, ``)`` or the end
    where one is complete. ``distinct``: no operand twice (for the conjunctive grammar, where
    x and x = x, so no goal set is lost)."""
    depth, operand_due = 0, True
    for t in prefix:
        word = tokens[t]
        if word == "(":
            depth += 1
        elif word == ")":
            depth -= 1
        elif word in ("and", "or"):
            operand_due = True
        elif word != "not":
            operand_due = False
    left = max_tokens - len(prefix) - 1  # tokens left after the next one

    def completable(due: bool, open_: int) -> bool:
        return (1 if due else 0) + open_ <= left

    allowed = []
    for word in tokens:
        if operand_due:
            if word in ("not", "("):
                ok = completable(True, depth + (word == "("))
            else:
                ok = word not in ("and", "or", ")", END) and completable(False, depth) \
                    and not (distinct and tokens.index(word) in prefix)
        elif word in ("and", "or"):
            ok = completable(True, depth)
        elif word == ")":
            ok = depth > 0 and completable(False, depth - 1)
        else:
            ok = word == END and depth == 0
        allowed.append(ok)
    return allowed


def entropy_of(logp: torch.Tensor) -> torch.Tensor:
    """Entropy of each row of log-probabilities; masked tokens (-inf) count 0, not nan."""
    return -(logp.exp() * logp.clamp(min=-1e9)).sum(-1)


def _tied_embeddings(model) -> torch.nn.Embedding | None:
    """The model's input word embeddings where the output head shares their weight (so that
    every step's gradient of it is dense), else None."""
    get_output = getattr(model, "get_output_embeddings", None)
    head = get_output() if get_output else None
    embeddings = model.get_input_embeddings() if head is not None else None
    if isinstance(embeddings, torch.nn.Embedding) and head.weight is embeddings.weight:
        return embeddings
    return None


def _decoder_layers(model) -> list:
    """The decoder's stack of layers (BERT decoders of an EncoderDecoderModel, T5)."""
    decoder = model.get_decoder()
    for path in ("bert.encoder.layer", "block", "layers"):
        layers = decoder
        for name in path.split("."):
            layers = getattr(layers, name, None)
        if layers is not None:
            return list(layers)
    raise TranslatorError("frozen=lower: cannot find this decoder's layers")


class AlgebraDecoder:
    """Decoding over the algebra's tokens, temperature sampling and greedy, for any model that
    scores the next algebra token after a prefix; with ``well_formed`` also constrained to
    prefixes of well-formed expressions (the paper decodes over all algebra tokens and gives
    an invalid expression reward -1) and, with ``distinct``, to expressions without a
    repeated operand. Subclasses give
    ``context(mission)`` (the model's reading of the mission) and
    ``prefix_scores(context, prefixes)`` (``[N, C]`` scores, with grad)."""

    default_frozen = "none"  # what fine-tuning leaves as initialised unless told otherwise
    dropout = False  # whether the model's dropout acts while it learns (``learning``)

    def __init__(self, model, grammar: str = "conjunctive", well_formed: bool = False,
                 distinct: bool = False):
        if grammar not in GRAMMARS:
            raise TranslatorError(f"grammar must be one of {', '.join(GRAMMARS)}")
        # Dropout off but while learning, and only where asked (``learning``).
        self.model = model.eval()
        self.grammar, self.tokens = grammar, GRAMMARS[grammar]
        self.end = self.tokens.index(END)
        self.max_tokens = MAX_TOKENS[grammar]
        self.well_formed = well_formed
        # No operand twice (x and x = x): only where well-formed decoding can forbid it, and
        # only in the conjunctive grammar, where it loses no goal set.
        self.distinct = distinct and well_formed and grammar == "conjunctive"

    @property
    def device(self) -> torch.device:
        return next(self.model.parameters()).device

    def context(self, mission: str):
        raise NotImplementedError

    def prefix_scores(self, context, prefixes: list[list[int]],
                      allowed: list[list[bool]] | None = None) -> torch.Tensor:
        """Scores ``[N, C]``; a model may leave the tokens not ``allowed`` unscored."""
        raise NotImplementedError

    def next_scores(self, context, prefixes: list[list[int]]) -> torch.Tensor:
        """The constrained scores of the next algebra token after each prefix ``[N, C]``."""
        if not self.well_formed:
            return self.prefix_scores(context, prefixes)
        allowed = [well_formed_next(self.tokens, p, self.max_tokens, self.distinct)
                   for p in prefixes]
        scores = self.prefix_scores(context, prefixes, allowed)
        return scores.masked_fill(~torch.tensor(allowed, device=scores.device), float("-inf"))

    def trainable(self, frozen: str) -> list[torch.nn.Parameter]:
        """The parameters fine-tuning updates. ``embeddings``: all but the word embeddings
        (shared with the LM head); ``encoder``: all but those and the encoder; ``lower``: the
        decoder's top 2 layers and its head only; ``none``: all."""
        if frozen not in FROZEN:
            raise TranslatorError(f"frozen must be one of {', '.join(FROZEN)}, not {frozen!r}")
        for p in self.model.parameters():
            p.requires_grad_(True)
        if frozen in ("embeddings", "encoder"):
            self.model.get_input_embeddings().weight.requires_grad_(False)
        if frozen in ("encoder", "lower"):
            for p in self.model.get_encoder().parameters():
                p.requires_grad_(False)
        if frozen == "lower":  # and all but the decoder's top 2 layers (its position embeddings
            # and their LayerNorm still train, so backward still runs through every layer)
            for layer in _decoder_layers(self.model)[:-2]:
                for p in layer.parameters():
                    p.requires_grad_(False)
            for p in self.model.get_decoder().get_input_embeddings().parameters():
                p.requires_grad_(False)
        return [p for p in self.model.parameters() if p.requires_grad]

    @contextlib.contextmanager
    def learning(self, precision: str = "fp32") -> Iterator[None]:
        """A training step's context: the model's dropout on where ``dropout`` (as in the
        paper's fine-tuning of T5), else off (the distribution sampled from is then the one
        updated); off again afterwards, for greedy checks and translation. ``bf16``: the
        step's matrix products in bfloat16 (autocast; the weights and their update stay
        float32).

        Word embeddings tied to the LM head get their lookups' gradient as sparse rows: the
        head's gradient is dense over the vocabulary anyway, and each lookup (three a step in
        the encoder-decoder) made its own zero-filled [vocab, d] tensor (2-5% of an fp32 step,
        bench_control_step.py). The sum is the same; AdamW still sees one dense gradient."""
        if precision not in PRECISIONS:
            raise TranslatorError(f"precision must be one of {', '.join(PRECISIONS)}, not "
                                  f"{precision!r}")
        embeddings = _tied_embeddings(self.model)
        self.model.train(self.dropout)
        if embeddings is not None:
            embeddings.sparse = True
        try:
            with torch.autocast(self.device.type, dtype=torch.bfloat16,
                                enabled=precision == "bf16"):
                yield
        finally:
            self.model.eval()
            if embeddings is not None:
                embeddings.sparse = False

    @torch.no_grad()
    def sample(self, mission: str, n: int = 1, temperature: float = 1.0, greedy: bool = False,
               generator: torch.Generator | None = None) -> list[list[int]]:
        """``n`` sequences of algebra token indices (the end token included when drawn)."""
        return self.sample_scored(mission, n, temperature, greedy, generator)[0]

    @torch.no_grad()
    def read_greedy(self, missions: list[str]) -> list[list[int]]:
        """The greedy sequence of each mission (the encoder-decoder decodes them together)."""
        return [self.sample(m, greedy=True)[0] for m in missions]

    def sample_scored(self, mission: str, n: int = 1, temperature: float = 1.0,
                      greedy: bool = False, generator: torch.Generator | None = None
                      ) -> tuple[list[list[int]], torch.Tensor, torch.Tensor]:
        """``sample`` that keeps the graph: the sequences, the log-probability of each ``[n]``
        and the mean entropy of its steps' distributions ``[n]`` (with grad), from the passes
        that drew them, so that a training step needs no second forward."""
        context = self.context(mission)
        done = [False] * n
        seqs: list[list[int]] = [[] for _ in range(n)]
        logp_total = torch.zeros(n, device=self.device)
        entropy_total = torch.zeros(n, device=self.device)
        for _ in range(self.max_tokens):
            live = [i for i in range(n) if not done[i]]
            if not live:
                break
            logp = torch.log_softmax(
                self.next_scores(context, [seqs[i] for i in live]) / temperature, -1)
            if greedy:
                picks = logp.argmax(-1)
            else:
                picks = torch.multinomial(logp.detach().exp(), 1, generator=generator)[:, 0]
            rows = torch.tensor(live, device=self.device)
            logp_total = logp_total.index_add(0, rows, logp.gather(1, picks[:, None])[:, 0])
            entropy_total = entropy_total.index_add(0, rows, entropy_of(logp))
            for i, t in zip(live, picks.tolist(), strict=True):
                seqs[i].append(t)
                done[i] = t == self.end
        lengths = torch.tensor([len(q) for q in seqs], device=self.device).clamp(min=1)
        return seqs, logp_total, entropy_total / lengths

    def log_prob(self, mission: str, seqs: list[list[int]],
                 temperature: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
        """Log-probability of each sequence under the algebra-token distribution ``[S]``, and
        the mean entropy of that distribution over the steps taken ``[S]`` (with grad)."""
        s = self.next_scores(self.context(mission),
                             [seq[:t] for seq in seqs for t in range(len(seq))])
        logp = torch.log_softmax(s / temperature, dim=-1)
        chosen = torch.tensor([seq[t] for seq in seqs for t in range(len(seq))],
                              device=self.device)
        step_logp = logp.gather(1, chosen[:, None]).squeeze(1)
        step_entropy = entropy_of(logp)
        owner = torch.tensor([k for k, seq in enumerate(seqs) for _ in seq], device=self.device)
        total = torch.zeros(len(seqs), device=self.device).index_add(0, owner, step_logp)
        lengths = torch.tensor([len(seq) for seq in seqs], device=self.device).clamp(min=1)
        entropy = torch.zeros(len(seqs), device=self.device).index_add(0, owner, step_entropy)
        return total, entropy / lengths

    def to_text(self, seq: list[int]) -> str:
        """The expression text of a sequence (the end token dropped)."""
        return " ".join(self.tokens[t] for t in seq if t != self.end)

    def note_trained(self, mission: str) -> None:
        """Remember that fine-tuning met ``mission``'s words (the phrase translator trusts
        its embeddings alone for the others only where the reading does not turn on them);
        nothing here."""

    def reading_cost(self, seq: list[int]) -> float:
        """What fine-tuning takes off a sequence's reward for how it reads, beside what it
        reads (the phrase translator's parsimony); none here."""
        return 0.0

    @torch.no_grad()
    def confidence(self, mission: str, samples: int = CONFIDENCE_SAMPLES) -> float:
        """The share of expressions sampled at temperature 1 (a fixed seed) whose goal set is
        the greedy expression's: the probability of what would be acted on, summed over the
        many sequences that read the same (for the phrase translator, "is" read as ``not`` in
        "that is not red" changes nothing)."""
        def mask(seq: list[int]) -> int:
            try:
                return goal_mask(self.to_text(seq))
            except AlgebraError:
                return -1
        greedy = mask(self.sample(mission, greedy=True)[0])
        seqs = self.sample(mission, samples, generator=torch.Generator().manual_seed(0))
        return sum(mask(q) == greedy for q in seqs) / samples

    # The pointer and the encoder-decoder are trained until their greedy reading is right, not
    # their sampled ones (after the 18 tasks of `serial`, 64% of the pointer's samples of "pick
    # up the red ball" agree with its right greedy reading): no confidence is asked of them.
    min_confidence = 0.0

    @torch.no_grad()
    def check_readable(self, mission: str) -> None:
        """TranslatorError, in one line naming what is unclear, when the translator should
        not be trusted with ``mission``: a word it does not know, a mission that stops before
        naming what to pick up, a word its grammar cannot express (a conjunction holds no
        "or", "not" or "any"), or a reading that fewer than ``min_confidence`` of sampled
        readings share (for designs that set it)."""
        check_words(self.tokenizer, mission)
        if self.grammar == "conjunctive":
            beyond = next((w for w in mission_words(mission) if w in BEYOND_CONJUNCTIONS), None)
            if beyond is not None:
                raise TranslatorError(f"cannot read {beyond!r}: this translator reads one "
                                      "colour and one type (a conjunction); use one of the "
                                      "whole language (goalgebra finetune --preset extended)")
        share = self.confidence(mission) if self.min_confidence > 0 else 1.0
        if share < self.min_confidence:
            raise unconfident(share, self.min_confidence, self.unclear_part(mission))

    def unclear_part(self, mission: str) -> str:
        """How a refusal for want of confidence names what is unclear: the mission itself
        here; a design that reads word by word names the word in doubt."""
        return repr(mission[:40])

    @torch.no_grad()
    def greedy_text(self, mission: str) -> str:
        """The greedy expression alone: ``translate`` without the second pass that scores it
        (a solved check needs only the text; 0.07 against 0.12 s for the encoder-decoder)."""
        return self.to_text(self.sample(mission, greedy=True)[0])

    @torch.no_grad()
    def translate(self, mission: str) -> tuple[str, float]:
        """The greedy expression and its probability under the algebra-token distribution."""
        seq = self.sample(mission, greedy=True)[0]
        return self.to_text(seq), float(self.log_prob(mission, [seq])[0].exp()[0])
