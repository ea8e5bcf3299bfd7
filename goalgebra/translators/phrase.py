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

from dataclasses import dataclass

import torch
from torch import nn

from goalgebra.core.algebra import (
    ANY_OBJECT,
    COLORS,
    PRIMITIVES,
    TYPES,
    Not,
    Prim,
    conjunction,
    disjunction,
    goal_mask,
    mission_words,
)
from goalgebra.options import setting, validate
from goalgebra.translators.decoding import (
    INITS,
    MIN_CONFIDENCE,
    AlgebraDecoder,
    TranslatorError,
    check_mission,
    entropy_of,
)

ROLES: tuple[str, ...] = PRIMITIVES + ("not", "break", "skip")
NOT, BREAK, SKIP = (ROLES.index(r) for r in ("not", "break", "skip"))
ROLE_WORDS = {"not": "not", "break": "a"}  # where the operator roles' word vectors start
SCORE_SCALE = 20.0  # s: a word's own primitive leads skip by 14 logits, "violet"'s by 1.4
LEXICON_GAIN = 50.0  # G: Adam moves a weight ~lr a step; 0.15 logits a step at lr 3e-3
KEPT_STATES = 4096  # missions whose contextual states are kept (``PhraseNet.states``)
UNTRAINED_DOUBT = 0.01  # set with the free-wording set in view; its calibration: RESULTS.md
AND_WORDS = frozenset(("and", "&"))  # between two noun phrases: both objects, not either


@dataclass(frozen=True)
class PhraseConfig:
    """The phrase translator (this module's docstring)."""

    design: str = setting("phrase", "translator design", choices=("phrase",))
    init: str = setting("pretrained", "pretrained weights or the same architecture at "
                                      "random", choices=INITS)
    primitive_threshold: float = setting(0.3, "phrase: cosine to a primitive's word past which "
                                              "a word may read as that primitive")
    not_threshold: float = setting(0.3, "phrase: cosine to 'not' past which a word leans to "
                                        "not")
    break_threshold: float = setting(0.6, "phrase: cosine to 'a' past which a word leans to "
                                          "starting a phrase")
    min_confidence: float = setting(MIN_CONFIDENCE, "phrase: refuse a mission when fewer "
                                    "sampled readings agree with the likeliest", minimum=0)
    not_cost: float = setting(0.02, "phrase: reward fine-tuning takes off a reading for each "
                                    "word it reads as not: of readings of the same goal set, "
                                    "the one that negates with the fewest words is learned",
                              minimum=0)
    context_gain: float = setting(0.0, "phrase: weight of a learned linear read of the "
                                       "encoder's contextual state of each word (unit length) "
                                       "added to its role scores; 0: each word's role from the "
                                       "word alone", minimum=0)
    untrained_doubt: float = setting(UNTRAINED_DOUBT, "phrase: refuse a mission when a word "
                                     "of it that no training mission held has at least this "
                                     "probability of a role that changes the goal set read",
                                     minimum=0)

    def __post_init__(self):
        validate(self)

    @property
    def grammar(self) -> str:
        return "phrases"  # reads every goal set, as the extended grammar does


class PhraseNet(nn.Module):
    """Role scores for every word of a mission; see the module docstring."""

    def __init__(self, encoder: nn.Module, primitive_ids: list[list[int]],
                 role_word_ids: list[int], config: PhraseConfig,
                 ends: tuple[int, int] | None = None):
        super().__init__()
        self.encoder = encoder  # for its word embeddings (and so that it saves whole)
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
        grad = any(p.requires_grad for p in self.encoder.parameters())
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


def read_roles(roles: list[int]) -> str:
    """The expression of a sequence of word roles: phrases separated by ``break``; in each, the
    colours and types named (all when none is), less those named after ``not``. A ``break``
    right after ``not`` does not end the phrase ("that is not a box"). A mission that names
    nothing reads as any object (every sequence of roles is a well-formed expression). A
    colour after a type outside an exclusion also starts a phrase when a type follows it ("a
    red box or any blue ball": in English the colour comes before the noun it qualifies); one
    that no type follows qualifies the noun before it ("a key that is yellow"). An exclusion
    holds one kind of word: a type after excluded colours, or a colour after an excluded type,
    ends it ("a non-red box" excludes red, not boxes); and a break inside one goes on
    excluding when all the words up to the next break name that kind ("not a key or a box",
    but "not red or a blue key" starts a phrase). A phrase that a break opens and that names
    colours alone takes the types of the next phrase when that one names a colour and a type:
    English leaves the noun out of the first ("a grey or a red key"), though "a grey thing or a
    red key", whose "thing" has no role, then reads as grey or red keys too."""
    phrases, phrase, excluding, due = [], ([], [], [], [], []), False, False
    excluded_colours: bool | None = None  # the kind the current exclusion holds, once named
    noun = False  # the current exclusion opened with a break: "but a red key", "not a box"
    added: list[str] = []  # the colours the current exclusion added to the phrase's
    kinds_at: int | None = None  # where it excludes colours and types together, when it does
    opened: list[bool] = []  # of each phrase closed: whether a break opened it
    opened_by_break = False

    def close():
        if any(phrase):
            phrases.append(phrase)
            opened.append(opened_by_break)

    def kinds_up_to_break(start: int) -> list[bool]:
        """Whether each primitive word from ``start`` to the next break or not is a colour."""
        words = []
        for r in roles[start:]:
            if r in (BREAK, NOT):
                break
            if r < len(PRIMITIVES):
                words.append(PRIMITIVES[r].removeprefix("pickup_") in COLORS)
        return words

    def lists_excluded_kind(start: int) -> bool:
        words = kinds_up_to_break(start)
        return bool(words) and all(c == excluded_colours for c in words)
    for i, r in enumerate(roles):
        if r == BREAK and excluding and excluded_colours is not None and \
                lists_excluded_kind(i + 1):
            continue
        if r == BREAK and not due:
            close()
            phrase, excluding, opened_by_break = ([], [], [], [], []), False, True
        elif r == NOT:
            excluding = due = True
            excluded_colours, noun, added, kinds_at = None, False, [], None
        elif r == BREAK:  # right after not: what follows is a noun phrase, excluded whole
            noun = True
        elif r < len(PRIMITIVES):
            word = PRIMITIVES[r].removeprefix("pickup_")
            colour = word in COLORS
            if excluding and excluded_colours is not None and colour != excluded_colours:
                if noun and excluded_colours and kinds_at is None:  # "but a red key"
                    for w in added:
                        phrase[2].remove(w)
                    kinds_at = len(phrase[4])
                    phrase[4].append((list(added), []))
                else:
                    excluding = False
            if colour and phrase[1] and not excluding and \
                    not all(kinds_up_to_break(i + 1)):
                close()
                phrase, opened_by_break = ([], [], [], [], []), False
            slot = (2 if colour else 3) if excluding else (0 if colour else 1)
            group = phrase[4][kinds_at][1] if excluding and kinds_at is not None \
                else phrase[slot]
            if word not in group:
                group.append(word)
                if slot == 2:
                    added.append(word)
            if excluding:
                excluded_colours = colour
            due = False
    close()
    for k in range(len(phrases) - 1):
        colours_alone = phrases[k][0] and not any(phrases[k][1:])
        if opened[k] and colours_alone and phrases[k + 1][0] and phrases[k + 1][1]:
            phrases[k] = (phrases[k][0], list(phrases[k + 1][1]), [], [], [])
    exprs = [_phrase_expr(*p) for p in phrases]
    return str(disjunction(*exprs)) if exprs else str(_phrase_expr([], [], [], [], []))


def _phrase_expr(colors: list[str], types: list[str], not_colors: list[str],
                 not_types: list[str], not_kinds: list[tuple[list[str], list[str]]]):
    def union(words: list[str]):
        return disjunction(*(Prim(f"pickup_{w}") for w in words))
    parts = [union(group) for group in (colors, types) if group]
    parts += [Not(union(group)) for group in (not_colors, not_types) if group]
    parts += [Not(conjunction(union(cs), union(ts))) for cs, ts in not_kinds]
    if not parts:
        return disjunction(*(Prim(f"pickup_{t}") for t in TYPES))
    return conjunction(*parts)


class PhraseTranslator(AlgebraDecoder):
    """Missions to expressions through ``PhraseNet``: a "sequence" is the role of each word of
    the mission (its non-special subwords, in order), and ``to_text`` reads it
    (``read_roles``). Same interface as the other designs for decoding and fine-tuning."""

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

    def note_trained(self, mission: str) -> None:
        if self.trained_words is not None:
            self.trained_words.update(self.context(mission).tolist())

    def untrained_positions(self, mission: str) -> list[int]:
        """The subword positions of the mission that no training mission held (none when the
        words trained on are not kept)."""
        if self.trained_words is None:
            return []
        return [t for t, i in enumerate(self.context(mission).tolist())
                if i not in self.trained_words]

    def context(self, mission: str) -> torch.Tensor:
        """The mission's subword ids, special tokens left out ``[T]``."""
        ids = self.tokenizer(check_mission(mission), add_special_tokens=False)["input_ids"]
        if not ids:
            raise TranslatorError(f"no words to read in {mission[:40]!r}")
        return torch.tensor(ids, device=self.device)

    def role_log_probs(self, mission: str, temperature: float = 1.0) -> torch.Tensor:
        """``[T, len(ROLES)]`` log-probabilities of each word's role (with grad)."""
        return torch.log_softmax(self.model(self.context(mission)) / temperature, -1)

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

    def to_text(self, seq: list[int]) -> str:
        return read_roles(seq)

    def reading_cost(self, seq: list[int]) -> float:
        # "a ball that is not red" reads the same with "is" as `not` as without: rewarded
        # alike, RL learnt "is" as `not` (p 0.94), and then "a ball that is red" as an exclusion.
        return self.config.not_cost * sum(r == NOT for r in seq)

    @torch.no_grad()
    def doubts(self, mission: str) -> list[float]:
        """For each subword of the mission, the probability of its other roles that, each put
        alone into the likeliest reading, change the goal set read."""
        probs = self.role_log_probs(mission).exp()
        greedy = probs.argmax(-1).tolist()
        target = goal_mask(read_roles(greedy))
        return [sum(float(probs[t, r]) for r in range(len(ROLES))
                    if r != greedy[t] and probs[t, r] > 0
                    and goal_mask(read_roles(greedy[:t] + [r] + greedy[t + 1:])) != target)
                for t in range(len(greedy))]

    def unclear_part(self, mission: str, among: list[int] | None = None) -> str:
        """The word in doubt: the one (of the subword positions ``among``; all when None) whose
        ``doubts`` are largest ("orange" in "pick up the orange ball": yellow, red and purple
        share it); named whole (its subwords joined) and quoted, with the mission."""
        doubts = self.doubts(mission)
        t = max(range(len(doubts)) if among is None else among, key=doubts.__getitem__)
        return f"{self._word_at(mission, t)[:40]!r} in {mission[:40]!r}"

    def _word_at(self, mission: str, t: int) -> str:
        pieces = self.tokenizer.convert_ids_to_tokens(self.context(mission).tolist())
        start = next(i for i in range(t, -1, -1) if not pieces[i].startswith("##"))
        end = next((i for i in range(t + 1, len(pieces)) if not pieces[i].startswith("##")),
                   len(pieces))
        return pieces[start] + "".join(p.removeprefix("##") for p in pieces[start + 1:end])

    def joins_two_objects(self, mission: str, roles: list[int]) -> int | None:
        """The position of an "and" that the reading ``roles`` takes as joining two noun
        phrases ("the red ball and the blue key"), if one does: the grammar reads phrases as a
        union, so without this check the mission would be acted on as either object. Found as
        an "and" such that the whole reading is the union of what the words before it and
        those after it read, and neither holds the union whole ("go and get a key", "a ball
        that is red and not blue" are not: "go" reads as any object)."""
        pieces = self.tokenizer.convert_ids_to_tokens(self.context(mission).tolist())
        whole = goal_mask(read_roles(roles))
        for t, piece in enumerate(pieces):
            if piece not in AND_WORDS:
                continue
            first, second = goal_mask(read_roles(roles[:t])), goal_mask(read_roles(roles[t + 1:]))
            both = first | second
            if whole == both and both not in (first, second):
                return t
        return None

    @torch.no_grad()
    def check_readable(self, mission: str) -> None:
        """``AlgebraDecoder.check_readable``, and a mission whose likeliest reading names no
        colour and no type while none of its words names "any object" is incomplete too
        ("pick up the thing" reads as any object; "pick up" does not), and one that asks for
        two objects with "and" (``joins_two_objects``)."""
        super().check_readable(mission)
        roles = self.sample(mission, greedy=True)[0]
        if all(r >= len(PRIMITIVES) for r in roles) and not ANY_OBJECT & set(
                mission_words(mission)):
            raise TranslatorError(f"{mission[:40]!r} is incomplete: it does not say what to "
                                  "pick up")
        both = self.joins_two_objects(mission, roles)
        if both is not None:
            raise TranslatorError(f"{self._word_at(mission, both)!r} in {mission[:40]!r} asks "
                                  "for two objects, and one mission picks up one: say 'or' "
                                  "for either, or 'then' for both in turn")
        untrained = self.untrained_positions(mission)
        if untrained and max(self.doubts(mission)[t] for t in untrained) >= \
                self.config.untrained_doubt:
            raise TranslatorError(f"cannot read {self.unclear_part(mission, untrained)}: no "
                                  "mission it was trained on held that word, and the reading "
                                  "turns on it")
