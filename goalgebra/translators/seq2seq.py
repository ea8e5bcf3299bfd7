"""The encoder-decoder translator (the paper's design): a seq2seq model that maps missions to
Boolean expressions, decoding over the algebra's tokens only.

Each algebra token (``pickup_red``, ``and``, the end token, ...) is a sequence of the model's
subwords. At every step the model scores each algebra token by the mean log-probability of
its subwords (a sum would make a 3-subword primitive ~e^20 less likely than a 1-subword
``and`` under an untrained head) and the next token is drawn from the softmax of those scores
over algebra tokens. All candidates are scored in one batched decoder pass: the candidates'
proper subword prefixes form a small trie, and one decoder row per maximal path of it gives
every candidate's subword log-probabilities (for MiniLM's tokenizer every primitive is
``pickup`` ``_`` WORD, so a single row per prefix does).

Decoding a conjunction takes two decoder passes: only allowed tokens are scored, each pass
also scores the prefixes one operator further (``X and``: that row extends ``X``'s anyway), and
a pass runs only the subwords that are new since the last one over its key-value cache.

``Seq2SeqConfig`` says which model (``minilm``: an encoder-decoder warm-started from
all-MiniLM-L6-v2 for both halves, word embeddings shared as in T5; or any Hugging Face seq2seq
name or folder, ``t5-small`` for the paper's) and how to decode; ``translator.py`` builds it.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field

import torch

from goalgebra.options import setting, validate
from goalgebra.translators.decoding import (
    END,
    GRAMMARS,
    AlgebraDecoder,
    well_formed_next,
)
from goalgebra.translators.missions import INITS, TranslatorError, check_mission


@dataclass(frozen=True)
class Seq2SeqConfig:
    """The encoder-decoder translator: the paper-faithful control."""

    design: str = setting("seq2seq", "translator design", choices=("seq2seq",))
    model: str = setting("minilm", "minilm, or a Hugging Face seq2seq name or folder "
                                   "(t5-small: the paper's)")
    init: str = setting("pretrained", "pretrained weights or the same architecture at "
                                      "random", choices=INITS)
    pretraining: str = setting("", "a folder of `goalgebra pretrain` to start from (its weights "
                                   "replace MiniLM's; empty: MiniLM alone)")
    grammar: str = setting("conjunctive", "algebra tokens decoded", choices=tuple(GRAMMARS))
    well_formed: bool = setting(True, "decode only prefixes of well-formed expressions "
                                      "(the paper: all tokens, invalid ones rewarded -1)")
    distinct: bool = setting(False, "decoding forbids a repeated operand (x and x)")
    dropout: bool = setting(False, "the model's dropout (0.1) acts while it learns, as in the "
                                   "paper's fine-tuning")

    def __post_init__(self):
        validate(self)
        if self.pretraining and (self.model != "minilm" or self.init != "pretrained"):
            raise ValueError("setting 'pretraining' needs model minilm and init pretrained")


def share_embeddings(net, tokenizer) -> None:
    """Tie an encoder-decoder's encoder, decoder and LM-head word embeddings (as T5 does)
    and set its start and pad tokens (MiniLM halves: BERT models)."""
    shared = net.encoder.embeddings.word_embeddings
    net.decoder.bert.embeddings.word_embeddings = shared
    net.decoder.cls.predictions.decoder.weight = shared.weight
    net.config.decoder_start_token_id = tokenizer.cls_token_id
    net.config.pad_token_id = tokenizer.pad_token_id

@dataclass(frozen=True)
class AlgebraVocabulary:
    """The algebra tokens of a grammar as subword ids of one tokenizer, and the trie paths
    whose decoder rows score them all."""

    tokens: tuple[str, ...]
    subwords: tuple[tuple[int, ...], ...]
    paths: tuple[tuple[int, ...], ...]  # maximal proper prefixes of the candidates' subwords
    path_of: tuple[int, ...]  # for each candidate, a path that extends its proper prefixes

    @classmethod
    def build(cls, tokenizer, grammar: str = "conjunctive") -> AlgebraVocabulary:
        if grammar not in GRAMMARS:
            raise TranslatorError(f"grammar must be one of {', '.join(GRAMMARS)}")
        end = tokenizer.sep_token_id if tokenizer.sep_token_id is not None \
            else tokenizer.eos_token_id
        tokens = GRAMMARS[grammar]
        subwords = tuple((end,) if t == END else
                         tuple(tokenizer(t, add_special_tokens=False)["input_ids"])
                         for t in tokens)
        if len(set(subwords)) != len(subwords):
            raise TranslatorError("two algebra tokens share one subword sequence")
        prefixes = {s[:-1] for s in subwords}
        paths = tuple(sorted(p for p in prefixes
                             if not any(q != p and q[:len(p)] == p for q in prefixes)))
        path_of = tuple(next(i for i, p in enumerate(paths) if p[:len(s) - 1] == s[:-1])
                        for s in subwords)
        return cls(tokens, subwords, paths, path_of)

    @property
    def end(self) -> int:
        return self.tokens.index(END)


@dataclass
class MissionContext:
    """One mission's encoding, and the decoder's key-value cache of the last pass over it
    with the rows that cache holds (decoding extends them step by step)."""

    hidden: torch.Tensor  # [1, T, d]
    mask: torch.Tensor  # [1, T]
    cache: object | None = None
    cached_rows: list[tuple[int, ...]] | None = None
    ready: dict[tuple[int, ...], torch.Tensor] = field(default_factory=dict)  # looked ahead


class Seq2SeqTranslator(AlgebraDecoder):
    """A seq2seq model constrained to the algebra's tokens: each algebra token is scored by
    the mean log-probability of its subwords, all candidates in one batched decoder pass."""

    # The encoder (and the word embeddings it shares with the decoder and head) kept as
    # pretrained: env feedback solved a first task in 19/20 seeds this way, 17/20 training the
    # encoder too (frozen="embeddings"), and a step is ~15% cheaper (benchmarks/RESULTS.md).
    default_frozen = "encoder"

    def __init__(self, model, tokenizer, config: Seq2SeqConfig = Seq2SeqConfig()):
        super().__init__(model, config.grammar, well_formed=config.well_formed,
                         distinct=config.distinct)
        self.config, self.tokenizer = config, tokenizer
        self.dropout = config.dropout
        self.vocab = AlgebraVocabulary.build(tokenizer, config.grammar)
        self.start = model.config.decoder_start_token_id
        if self.start is None:
            raise TranslatorError("the model has no decoder_start_token_id")
        # the key-value cache argument's name (renamed in transformers 5), None: no cache
        params = inspect.signature(model.forward).parameters
        self._cache_arg = next((a for a in ("cache", "past_key_values") if a in params), None)

    def encode(self, missions: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """Encoder states ``[B, T, d]`` and attention mask ``[B, T]`` of the missions."""
        for m in missions:
            check_mission(m)
        batch = self.tokenizer(missions, return_tensors="pt", padding=True)
        ids = batch["input_ids"].to(self.device)
        mask = batch["attention_mask"].to(self.device)
        hidden = self.model.get_encoder()(input_ids=ids, attention_mask=mask).last_hidden_state
        return hidden, mask

    def context(self, mission: str) -> MissionContext:
        hidden, mask = self.encode([mission])
        return MissionContext(hidden, mask)

    def next_scores(self, context: MissionContext, prefixes: list[list[int]]) -> torch.Tensor:
        """The constrained scores after each prefix. Each pass also scores the prefixes one
        one-subword operator further (``X and``), whose rows extend those of ``X`` anyway, and
        keeps them for the next step of decoding: conjunctive decoding takes two decoder
        passes, not three."""
        if not self.well_formed:
            return self.prefix_scores(context, prefixes)
        keys = [tuple(p) for p in prefixes]
        if all(k in context.ready for k in keys):
            return torch.stack([context.ready[k] for k in keys])
        def allowed_after(q: tuple[int, ...]) -> list[bool]:
            return well_formed_next(self.tokens, list(q), self.max_tokens, self.distinct)

        allowed = {k: allowed_after(k) for k in keys}  # the queries, in order, and theirs
        for k in list(allowed):
            for a, ok in enumerate(allowed[k]):
                child = k + (a,)
                if ok and a != self.end and len(self.vocab.subwords[a]) == 1 \
                        and child not in allowed:
                    allowed[child] = allowed_after(child)
        queries = list(allowed)
        scores = self.prefix_scores(context, [list(q) for q in queries], list(allowed.values()))
        context.ready = {q: scores[i] for i, q in enumerate(queries)}
        return torch.stack([context.ready[k] for k in keys])

    @torch.no_grad()
    def read_greedy(self, missions: list[str]) -> list[list[int]]:
        """The greedy sequence of each mission, all missions decoded together: one encoder
        pass, then one decoder pass a step over every mission still decoding (no key-value
        cache: the rows are a few subwords long). The per-mission path's readings, up to the
        rounding of a padded batch."""
        if not missions:
            return []
        hidden, mask = self.encode(missions)
        context = MissionContext(hidden, mask)
        seqs: list[list[int]] = [[] for _ in missions]
        live = list(range(len(missions)))
        for _ in range(self.max_tokens):
            if not live:
                break
            allowed = [well_formed_next(self.tokens, seqs[i], self.max_tokens, self.distinct)
                       for i in live] if self.well_formed else None
            picks = self.scores(context, [seqs[i] for i in live], allowed=allowed,
                                owners=live).argmax(-1).tolist()
            for i, t in zip(live, picks, strict=True):
                seqs[i].append(t)
            live = [i for i in live if seqs[i][-1] != self.end]
        return seqs

    def scores(self, context: MissionContext, prefixes: list[list[int]], reduce: str = "mean",
               allowed: list[list[bool]] | None = None, owners: list[int] | None = None
               ) -> torch.Tensor:
        """Mean (or with ``reduce="sum"`` total) subword log-probability of every algebra
        token after each prefix (algebra token indices so far) of one mission, ``[N, C]``.
        With ``allowed``, only those tokens are scored (the rest -inf), so a prefix after
        which only ``and`` or the end may come (one subword each) needs no trie path. When
        this pass's rows extend the rows of the previous pass on ``context`` (as in decoding,
        step after step), only their new subwords are run, attending over the previous pass's
        keys and values. ``owners``: a context of several missions, and the one (its batch
        row) each prefix belongs to; no cache is kept then."""
        v, n_tokens = self.vocab, len(self.vocab.tokens)
        starts, wanted, rows, row_of = self._rows(prefixes, allowed, owners)
        lead = 0 if owners is None else 1  # a row's first entry is then its mission
        cache, past = self._reuse(context, rows, min(starts)) if owners is None else (None, 0)
        width = max(len(r) for r in rows) - lead
        pad = self.model.config.pad_token_id or 0
        dec = torch.full((len(rows), width - past), pad, dtype=torch.long)
        dec_mask = torch.zeros((len(rows), width), dtype=torch.long)
        for i, r in enumerate(rows):
            dec[i, :len(r) - lead - past] = torch.tensor(r[lead + past:])
            dec_mask[i, :len(r) - lead] = 1
        # The distinct (row, position) pairs whose next-subword distribution some candidate
        # needs; the LM head runs on those alone (a few of every row's positions).
        pairs, flat, cand = {}, [], []
        vocab_size = self.model.get_output_embeddings().out_features
        for i, cs in enumerate(wanted):
            for c in cs:
                sub = v.subwords[c]
                row = row_of[i, v.path_of[c] if len(sub) > 1 else None]
                for j, s in enumerate(sub):
                    key = (row, starts[i] + j - past)
                    flat.append(pairs.setdefault(key, len(pairs)) * vocab_size + s)
                    cand.append(i * n_tokens + c)
        dev = self.device
        where = tuple(torch.tensor(x, device=dev) for x in zip(*pairs, strict=True))
        head = self.model.get_output_embeddings().register_forward_pre_hook(
            lambda _, args: (args[0][where],) + args[1:])
        extra = {} if cache is None else {self._cache_arg: cache, "use_cache": True}
        n_rows = len(rows)
        if owners is None:
            hidden = context.hidden.expand(n_rows, -1, -1)
            mask = context.mask.expand(n_rows, -1)
        else:
            mission_of_row = torch.tensor([r[0] for r in rows], device=dev)
            hidden, mask = context.hidden[mission_of_row], context.mask[mission_of_row]
        try:
            logits = self.model(
                encoder_outputs=(hidden,),
                attention_mask=mask,
                decoder_input_ids=dec.to(dev),
                decoder_attention_mask=None if bool(dec_mask.all()) else dec_mask.to(dev),
                **extra).logits
        finally:
            head.remove()
        logp = torch.log_softmax(logits.float(), dim=-1)  # [pairs, vocab]
        picked = logp.flatten()[torch.tensor(flat, device=dev)]
        total = torch.zeros(len(prefixes) * n_tokens, device=dev).index_add(
            0, torch.tensor(cand, device=dev), picked)
        out = total.view(len(prefixes), n_tokens)
        if reduce == "mean":
            out = out / torch.tensor([len(sub) for sub in v.subwords], device=dev)
        if allowed is not None:
            out = out.masked_fill(~torch.tensor(allowed, device=dev), float("-inf"))
        return out

    def _rows(self, prefixes: list[list[int]], allowed: list[list[bool]] | None,
              owners: list[int] | None = None):
        """The decoder rows one pass runs: for each prefix, the position whose output predicts
        its next subword and the tokens wanted; the rows (subword sequences; with ``owners``,
        each led by its prefix's mission) and, for each (prefix, trie path), the row that
        holds it."""
        v, n_tokens = self.vocab, len(self.vocab.tokens)
        starts, wanted, needs = [], [], {}  # needs[i, path]: the subwords prefix i's path needs
        for i, prefix in enumerate(prefixes):
            ids = (self.start,) + tuple(s for t in prefix for s in v.subwords[t])
            starts.append(len(ids) - 1)  # the position whose output predicts the next subword
            if owners is not None:
                ids = (owners[i],) + ids  # rows of different missions are never shared
            wanted.append([c for c in range(n_tokens) if allowed is None or allowed[i][c]])
            paths = sorted({v.path_of[c] for c in wanted[i] if len(v.subwords[c]) > 1})
            for path in paths or [None]:
                seq = ids + v.paths[path] if path is not None else ids
                needs.setdefault((i, None), seq)  # any row of prefix i serves 1-subword tokens
                needs[i, path] = seq
        # A causal decoder's output at a position depends on the subwords up to it alone, so
        # one row serves every sequence it begins with (a sample's prefixes at all its steps).
        rows: list[tuple[int, ...]] = []
        for seq in sorted(dict.fromkeys(needs.values()), key=len, reverse=True):
            if not any(r[:len(seq)] == seq for r in rows):
                rows.append(seq)
        row_of = {key: next(k for k, r in enumerate(rows) if r[:len(seq)] == seq)
                  for key, seq in needs.items()}
        return starts, wanted, rows, row_of

    def _reuse(self, context: MissionContext, rows: list[tuple[int, ...]], first_needed: int
               ) -> tuple[object | None, int]:
        """(key-value cache for this pass, positions it already holds). The previous pass's
        cache is reused when every row extends one of its rows by the same number of
        subwords and no output wanted lies in it; else a fresh one is started (for rows of
        one length; none for ragged rows, which the next pass could not extend)."""
        if self._cache_arg is None:
            return None, 0
        same_length = len({len(r) for r in rows}) == 1
        held = context.cached_rows
        if held and same_length and len(rows[0]) > len(held[0]) \
                and first_needed >= len(held[0]):
            past = len(held[0])
            lookup = {r: k for k, r in enumerate(held)}
            source = [lookup.get(r[:past]) for r in rows]
            if None not in source:
                context.cache.reorder_cache(torch.tensor(source, device=self.device))
                context.cached_rows = rows
                return context.cache, past
        context.cached_rows = rows if same_length else None
        context.cache = self._new_cache() if same_length else None
        return context.cache, 0

    def _new_cache(self):
        from transformers import DynamicCache, EncoderDecoderCache

        return EncoderDecoderCache(DynamicCache(), DynamicCache())

    def prefix_scores(self, context: MissionContext, prefixes: list[list[int]],
                      allowed: list[list[bool]] | None = None,
                      reduce: str = "mean") -> torch.Tensor:
        """``scores`` for each prefix, each distinct prefix scored once (samples share most
        of theirs)."""
        index: dict[tuple[int, ...], int] = {}
        for k, p in enumerate(prefixes):
            index.setdefault(tuple(p), k)
        firsts = list(index.values())  # the first row of each distinct prefix
        s = self.scores(context, [prefixes[k] for k in firsts], reduce,
                        None if allowed is None else [allowed[k] for k in firsts])
        index = {p: i for i, p in enumerate(index)}
        return s[torch.tensor([index[tuple(p)] for p in prefixes], device=s.device)]

    def subword_log_prob(self, mission: str, seqs: list[list[int]]) -> torch.Tensor:
        """Log-probability of each sequence's subwords under the model's own vocabulary, the
        quantity the paper's cross-entropy loss weights by the reward ``[S]`` (with grad)."""
        s = self.prefix_scores(self.context(mission),
                               [seq[:t] for seq in seqs for t in range(len(seq))], reduce="sum")
        chosen = torch.tensor([seq[t] for seq in seqs for t in range(len(seq))],
                              device=self.device)
        owner = torch.tensor([k for k, seq in enumerate(seqs) for _ in seq], device=self.device)
        picked = s.gather(1, chosen[:, None]).squeeze(1)
        return torch.zeros(len(seqs), device=self.device).index_add(0, owner, picked)

