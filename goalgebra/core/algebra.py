"""Boolean task algebra over the 18 PickUpObj goals.

An expression is built from the 9 primitives (``pickup_<type>``, ``pickup_<colour>``) with
``and``, ``or``, ``not`` and parentheses. Its meaning is the set of goals (object kinds) it
accepts; two expressions are equivalent when they accept the same goals, which is the
paper's "perfect feedback". This module also words any task as a mission in BabyAI's style
and reads such missions back. ``then``, of lowest precedence, joins expressions into a
sequence of stages (``parse_sequence``; missions in time are ``goalgebra.core.sequences``).
"""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass
from functools import lru_cache

import lark

# The paper's attribute order. One source of truth for goals, primitives and value functions.
TYPES: tuple[str, ...] = ("box", "ball", "key")
COLORS: tuple[str, ...] = ("red", "blue", "green", "grey", "purple", "yellow")
GOALS: tuple[tuple[str, str], ...] = tuple((c, t) for c in COLORS for t in TYPES)
"""The 18 goals: goal ``g`` is picking up an object of kind ``GOALS[g] = (colour, type)``."""
NUM_GOALS = len(GOALS)
PRIMITIVES: tuple[str, ...] = tuple(f"pickup_{word}" for word in TYPES + COLORS)
VALUE_FUNCTIONS: tuple[str, ...] = PRIMITIVES + ("MAX", "MIN")
"""The 11 learned value functions: 9 primitives plus the MAX and MIN tasks negation needs."""
ALL_GOALS_MASK = (1 << NUM_GOALS) - 1


def goal_attributes() -> tuple[tuple[int, ...], ...]:
    """Each goal's colour and type as one-hot features ``[goals][colours + types]``."""
    return tuple(tuple(int(word == c) for word in COLORS) + tuple(int(word == t) for word in TYPES)
                 for c, t in GOALS)


def goal_index(color: str, type_: str) -> int:
    return GOALS.index((color, type_))


def goal_name(g: int) -> str:
    return " ".join(GOALS[g])


class AlgebraError(ValueError):
    """Malformed expression or mission; the message says where."""


def _quoted(text: str, limit: int = 40) -> str:
    """A text for an error message: itself when short, else its first words and a count."""
    return repr(text) if len(text) <= limit else f"{text[:limit]!r}... ({len(text):,} characters)"


class UnsatisfiableTask(AlgebraError):
    """An expression that no object satisfies (for example ``pickup_red and pickup_blue``)."""


# --- expressions -------------------------------------------------------------------------


class _Node:
    def __str__(self) -> str:
        return to_text(self)


@dataclass(frozen=True)
class Prim(_Node):
    name: str


@dataclass(frozen=True)
class Not(_Node):
    arg: Expr


@dataclass(frozen=True)
class And(_Node):
    left: Expr
    right: Expr


@dataclass(frozen=True)
class Or(_Node):
    left: Expr
    right: Expr


Expr = Prim | Not | And | Or

_EXPRESSION_GRAMMAR = r"""
start: disj (THEN disj)*
?disj: disj _OR conj -> or_
     | conj
?conj: conj _AND neg -> and_
     | neg
?neg: _NOT neg -> not_
    | atom
?atom: NAME -> prim
     | "(" disj ")"
_OR.2: /or\b/i
_AND.2: /and\b/i
_NOT.2: /not\b/i
THEN.2: /then\b/i
NAME: /(?!(and|or|not|then)\b)[A-Za-z_][A-Za-z0-9_]*/i
%ignore /\s+/
"""

_READABLE = {"NAME": "a primitive", "_NOT": "'not'", "LPAR": "'('", "RPAR": "')'",
             "_AND": "'and'", "_OR": "'or'", "THEN": "'then'", "$END": "end of text"}


class _ToExpr(lark.Transformer):
    def prim(self, items):
        name = items[0].lower()
        if name not in PRIMITIVES:
            raise AlgebraError(f"unknown primitive {str(items[0])!r} at column {items[0].column}; "
                               f"known: {', '.join(PRIMITIVES)}")
        return Prim(name)

    def not_(self, items):
        return Not(items[0])

    def and_(self, items):
        return And(items[0], items[1])

    def or_(self, items):
        return Or(items[0], items[1])

    def start(self, items):  # the stages, and each 'then' between them (for its column)
        return items


_expression_parser = lark.Lark(_EXPRESSION_GRAMMAR, parser="lalr")


def _expected(error: lark.exceptions.UnexpectedInput) -> str:
    names = sorted({_READABLE.get(name, name) for name in getattr(error, "expected", ()) or ()})
    return f"; expected {' or '.join(names)}" if names else ""


MAX_EXPRESSION_TOKENS = 200
"""Longer expressions are refused: the parse tree is walked recursively (there are only 2^18
goal sets; every one has an expression of a few dozen tokens, ``normal_form``)."""
_TOKEN = re.compile(r"\(|\)|[A-Za-z0-9_]+|\S")


@lru_cache(maxsize=4096)
def parse(text: str) -> Expr:
    """Parse an expression such as ``pickup_red and not pickup_ball``.

    Raises AlgebraError with the column of the problem.
    """
    stages, thens = _parse_stages(text)
    if thens:
        raise AlgebraError(f"'then' at column {thens[0].column}: a sequence of stages, not one "
                           "expression")
    return stages[0]


@lru_cache(maxsize=4096)
def parse_sequence(text: str) -> tuple[Expr, ...]:
    """Parse stages joined by ``then`` (lowest precedence), such as ``pickup_red and
    pickup_ball then pickup_key and not pickup_blue``; one expression is a sequence of one."""
    return tuple(_parse_stages(text)[0])


def _parse_stages(text: str) -> tuple[list[Expr], list[lark.Token]]:
    if not isinstance(text, str):
        raise AlgebraError(f"expression must be text, not {type(text).__name__}")
    if not text.strip():
        raise AlgebraError("empty expression")
    count = len(_TOKEN.findall(text))
    if count > MAX_EXPRESSION_TOKENS:
        raise AlgebraError(f"expression too long ({count:,} tokens; at most "
                           f"{MAX_EXPRESSION_TOKENS}): {_quoted(text)}")
    try:
        items = _ToExpr().transform(_expression_parser.parse(text))
    except lark.exceptions.VisitError as error:
        raise error.orig_exc from None
    except lark.exceptions.UnexpectedCharacters as error:
        raise AlgebraError(f"unexpected character {text[error.pos_in_stream]!r} at column "
                           f"{error.column}{_expected(error)}") from None
    except lark.exceptions.UnexpectedEOF as error:
        raise AlgebraError(f"expression ends too early{_expected(error)}") from None
    except lark.exceptions.UnexpectedToken as error:
        if error.token.type == "$END":
            raise AlgebraError(f"expression ends too early{_expected(error)}") from None
        raise AlgebraError(f"unexpected {str(error.token)!r} at column {error.column}"
                           f"{_expected(error)}") from None
    return ([i for i in items if not isinstance(i, lark.Token)],
            [i for i in items if isinstance(i, lark.Token)])


def as_expr(task: str | Expr) -> Expr:
    return parse(task) if isinstance(task, str) else task


def to_text(expr: Expr) -> str:
    """Canonical text: single spaces, fewest parentheses, and/or chains flattened."""
    match expr:
        case Prim(name):
            return name
        case Not(arg):
            inner = to_text(arg)
            return f"not ({inner})" if isinstance(arg, (And, Or)) else f"not {inner}"
        case And(left, right):
            return " and ".join(f"({to_text(e)})" if isinstance(e, Or) else to_text(e)
                                for e in (left, right))
        case Or(left, right):
            return f"{to_text(left)} or {to_text(right)}"
    raise TypeError(f"not an expression: {expr!r}")


@lru_cache(maxsize=4096)
def canonical(task: str | Expr) -> str:
    return to_text(as_expr(task))


def conjunction(*exprs: Expr) -> Expr:
    return _fold(And, exprs)


def disjunction(*exprs: Expr) -> Expr:
    return _fold(Or, exprs)


def _fold(op, exprs):
    result = exprs[0]
    for e in exprs[1:]:
        result = op(result, e)
    return result


# --- semantics: sets of goals as 18-bit masks --------------------------------------------


def _attribute_mask(word: str) -> int:
    return sum(1 << g for g, kind in enumerate(GOALS) if word in kind)


PRIMITIVE_MASKS: dict[str, int] = {f"pickup_{w}": _attribute_mask(w) for w in TYPES + COLORS}
ACCEPTS: tuple[tuple[bool, ...], ...] = tuple(
    tuple(bool(PRIMITIVE_MASKS[v] >> g & 1) if v in PRIMITIVE_MASKS else v == "MAX"
          for g in range(NUM_GOALS)) for v in VALUE_FUNCTIONS)
"""``ACCEPTS[v][g]``: whether the task of value function ``v`` (a primitive; MAX: every goal;
MIN: none) accepts goal ``g``, i.e. pays r_MAX rather than r_MIN for reaching it."""


@lru_cache(maxsize=8192)
def goal_mask(task: str | Expr) -> int:
    """The goals an expression accepts, as a bit mask (bit g for goal g)."""
    match as_expr(task):
        case Prim(name):
            return PRIMITIVE_MASKS[name]
        case Not(arg):
            return ALL_GOALS_MASK & ~goal_mask(arg)
        case And(left, right):
            return goal_mask(left) & goal_mask(right)
        case Or(left, right):
            return goal_mask(left) | goal_mask(right)
    raise TypeError(f"not an expression: {task!r}")


def satisfiable(task: str | Expr) -> Expr:
    """The parsed task, or UnsatisfiableTask when no object satisfies it."""
    expr = as_expr(task)
    if goal_mask(expr) == 0:
        raise UnsatisfiableTask(f"{to_text(expr)!r} accepts no object")
    return expr


def goal_indices(task: str | Expr) -> tuple[int, ...]:
    mask = goal_mask(task)
    return tuple(g for g in range(NUM_GOALS) if mask >> g & 1)


def equivalent(a: str | Expr, b: str | Expr) -> bool:
    """Equal goal sets: every object has exactly one colour and one type, so this is coarser
    than propositional equivalence (``pickup_red and not pickup_ball and not pickup_key`` is
    ``pickup_red and pickup_box``)."""
    return goal_mask(a) == goal_mask(b)


# --- task sets ---------------------------------------------------------------------------

CONJUNCTIONS: tuple[str, ...] = tuple(f"pickup_{c} and pickup_{t}" for c in COLORS for t in TYPES)
"""The paper's 18 tasks, one per goal, in GOALS order."""
EXTENDED: tuple[str, ...] = (
    "pickup_ball and not pickup_red",
    "pickup_key and (pickup_red or pickup_blue)",
    "pickup_box and not (pickup_grey or pickup_yellow)",
    "pickup_purple and not pickup_key",
    "not pickup_box",
    "not (pickup_red or pickup_key)",
    "pickup_green or pickup_yellow",
    "pickup_yellow or pickup_ball",
    "pickup_red and pickup_ball or pickup_blue and pickup_key",
    "(pickup_grey or pickup_purple) and not pickup_ball",
)
"""Tasks beyond the paper's conjunctive language: disjunction and negation."""
TASK_SETS: dict[str, tuple[str, ...]] = {
    "primitives": PRIMITIVES,
    "conjunctions": CONJUNCTIONS,
    "extended": EXTENDED,
    "all": PRIMITIVES + CONJUNCTIONS + EXTENDED,
}


# --- missions ----------------------------------------------------------------------------
# A goal set is worded as a union of noun phrases, each a product "colours x types" (a
# rectangle in the 6 x 3 table of kinds): "a red or blue key", "a ball that is not red".


@dataclass(frozen=True)
class Phrase:
    colors: tuple[str, ...]
    types: tuple[str, ...]

    def mask(self) -> int:
        return sum(1 << goal_index(c, t) for c in self.colors for t in self.types)

    def expr(self) -> Expr:
        parts = []
        if len(self.colors) < len(COLORS):
            if len(self.colors) >= 4:  # worded by exclusion, so expressed by exclusion
                missing = [c for c in COLORS if c not in self.colors]
                parts.append(Not(disjunction(*(Prim(f"pickup_{c}") for c in missing))))
            else:
                parts.append(disjunction(*(Prim(f"pickup_{c}") for c in self.colors)))
        if len(self.types) < len(TYPES):
            parts.append(disjunction(*(Prim(f"pickup_{t}") for t in self.types)))
        if not parts:  # every kind
            return disjunction(*(Prim(f"pickup_{t}") for t in TYPES))
        # "a ball that is not red" reads as "ball and not red": type first when negated
        return conjunction(*(parts[::-1] if len(self.colors) >= 4 else parts))

    def colour_words(self) -> tuple[str, str]:
        """The colours as adjectives ("red or blue ") or, when four or more are accepted, as a
        negation (" that is not red"); the other of the two is empty."""
        if 4 <= len(self.colors) < len(COLORS):
            missing = [c for c in COLORS if c not in self.colors]
            return "", (f" that is not {missing[0]}" if len(missing) == 1
                        else f" that is neither {missing[0]} nor {missing[1]}")
        if len(self.colors) < 4:
            *head, last = self.colors
            return (f"{', '.join(head)} or {last} " if head else f"{last} "), ""
        return "", ""

    def words(self, article: str) -> str:
        nouns = " or ".join(self.types) if len(self.types) < len(TYPES) else "object"
        adjectives, negation = self.colour_words()
        if article == "a" and not adjectives and nouns.startswith("object"):
            article = "an"
        return f"{article} {adjectives}{nouns}{negation}"


def phrases(task: str | Expr) -> tuple[Phrase, ...]:
    """Fewest noun phrases whose union is the task's goal set."""
    return _cover(goal_mask(task))


@lru_cache(maxsize=4096)
def _cover(mask: int) -> tuple[Phrase, ...]:
    if mask == 0:
        raise UnsatisfiableTask("the task accepts no object")
    # The maximal rectangles: for each set of types, every colour that has all of them.
    candidates = []
    for r in range(len(TYPES), 0, -1):
        for types in itertools.combinations(TYPES, r):
            colors = tuple(c for c in COLORS if all(mask >> goal_index(c, t) & 1 for t in types))
            if colors:
                candidates.append(Phrase(colors, types))
    for size in range(1, len(candidates) + 1):
        for chosen in itertools.combinations(candidates, size):
            union = 0
            for p in chosen:
                union |= p.mask()
            if union == mask:
                return chosen
    raise AssertionError("unreachable: the maximal rectangles cover the set")


def normal_form(task: str | Expr) -> Expr:
    """The simplest expression equivalent to the task: a disjunction of its phrases."""
    return disjunction(*(p.expr() for p in phrases(task)))


def describe(task: str | Expr, room_goals: list[int] | tuple[int, ...] | None = None) -> str:
    """Word a task as a mission. With the goals of the room's objects, the article is chosen as
    BabyAI does: "the" when exactly one object in the room fits the phrase, else "a"."""
    words = []
    for p in phrases(task):
        article = "a"
        if room_goals is not None:
            m = p.mask()
            article = "the" if sum(m >> g & 1 for g in room_goals) == 1 else "a"
        words.append(p.words(article))
    return "pick up " + " or ".join(words)


_MISSION_GRAMMAR = rf"""
start: "pick" "up" phrase ("or" phrase)*
phrase: ARTICLE colors? nouns negation?
colors: COLOR ("," COLOR)* "or" COLOR | COLOR
nouns: TYPE ("or" TYPE)* | "object"
negation: "that" "is" "not" COLOR | "that" "is" "neither" COLOR "nor" COLOR
ARTICLE: "a" | "an" | "the"
COLOR: {" | ".join(f'"{c}"' for c in COLORS)}
TYPE: {" | ".join(f'"{t}"' for t in TYPES)}
%ignore /\s+/
"""
_mission_parser = lark.Lark(_MISSION_GRAMMAR, parser="earley")
_MISSION_WORDS = frozenset(("pick", "up", "or", ",", "a", "an", "the", "object", "that", "is",
                            "not", "neither", "nor") + COLORS + TYPES)


MAX_MISSION_WORDS = 100  # the longest mission describe() words has 23

# Nouns for "any object" ("pick up anything"): a mission may name no colour and no type only
# with one of them.
ANY_OBJECT = frozenset(("object", "objects", "thing", "things", "item", "items", "anything",
                        "something", "everything"))
# Words that take a mission beyond one conjunction (a colour and a type): disjunction,
# negation and "any object", in goalgebra's wordings and the usual English ones. A translator
# of conjunctions cannot express a mission that holds one, and must refuse it.
BEYOND_CONJUNCTIONS = ANY_OBJECT | frozenset((
    "or", "either", "not", "neither", "nor", "no", "non", "isn", "aren", "except", "but",
    "other", "apart", "besides", "any"))
# Words after which a noun phrase cannot end: a mission that ends on one is incomplete
# ("pick up the", "pick up a ball that is not").
DANGLING = frozenset(("a", "an", "the", "and", "or", "not", "nor", "neither", "either", "that",
                      "which", "is", "isn", "but", "except", "than", "any", "of", "non"))


def mission_words(text: str) -> list[str]:
    """The lower-cased words of a mission, punctuation dropped ("isn't" -> "isn", "t")."""
    return re.findall(r"[a-z]+", text.lower())


def incomplete(text: str) -> bool:
    """Whether a mission stops before it says what to pick up: no word at all, or a last word
    after which a noun phrase cannot end."""
    words = mission_words(text)
    return not words or words[-1] in DANGLING


def parse_mission(text: str) -> Expr:
    """Read a mission worded as ``describe`` words them back into an expression."""
    if not isinstance(text, str) or not text.strip():
        raise AlgebraError("empty mission")
    lowered = text.lower().replace(",", " , ")
    unknown = [w for w in lowered.split() if w not in _MISSION_WORDS]
    if unknown:
        raise AlgebraError(f"unknown word {unknown[0][:40]!r} in mission {_quoted(text)}")
    if len(lowered.split()) > MAX_MISSION_WORDS:
        raise AlgebraError(f"mission too long ({len(lowered.split()):,} words; at most "
                           f"{MAX_MISSION_WORDS}): {_quoted(text)}")
    try:
        tree = _mission_parser.parse(lowered)
    except lark.exceptions.UnexpectedEOF:
        raise AlgebraError(f"mission {_quoted(text)} ends too early") from None
    except lark.exceptions.UnexpectedInput as error:
        column = getattr(error, "column", -1)
        where = f" near column {column}" if isinstance(column, int) and column > 0 else \
            " (it ends too early)"
        raise AlgebraError(f"cannot read mission {_quoted(text)}{where}") from None
    result = []
    for phrase in tree.children:
        colors, types, excluded = list(COLORS), list(TYPES), []
        for part in phrase.children:
            if isinstance(part, lark.Token):
                continue
            words = [str(tok) for tok in part.children]
            if part.data == "colors":
                colors = words
            elif part.data == "nouns":
                types = words or list(TYPES)
            elif part.data == "negation":
                excluded = words
        colors = [c for c in colors if c not in excluded]
        if not colors:
            raise UnsatisfiableTask(f"mission {_quoted(text)} excludes every colour it names")
        result.append(Phrase(tuple(c for c in COLORS if c in colors),
                             tuple(t for t in TYPES if t in types)).expr())
    return disjunction(*result)


def truth_of(mission: str) -> str:
    """The ground-truth expression of a mission worded in the mission grammar, canonical."""
    return canonical(satisfiable(parse_mission(mission)))


# --- the missions of the transfer experiment ----------------------------------------------


def kind_of(task: str) -> tuple[str, str]:
    """The (colour, type) of one of the 18 conjunctions."""
    return GOALS[CONJUNCTIONS.index(task)]


def mission_of(task: str) -> str:
    """BabyAI's wording of a conjunction with one object of that kind in the room."""
    color, type_ = kind_of(task)
    return f"pick up the {color} {type_}"


OTHER_WORDINGS = ("grab the {color} {type}", "fetch a {color} {type}",
                  "bring me the {color} {type}")
"""Missions worded unlike BabyAI, for zero-shot reading only."""

SYNONYMS = {"grey": "gray", "purple": "violet", "ball": "sphere", "box": "container"}
"""Goal words replaced by a common synonym in BabyAI's template ("pick up the violet sphere"),
for zero-shot reading only: a pointer matching the mission's words to the primitives' own words
reads these only through what its word embeddings know. Chosen after looking at MiniLM's input
embeddings, so they measure reading through embeddings that know the word: "crimson" and
"scarlet" lie nearer purple and yellow than red there, and key has no synonym, so red, green,
blue, yellow and key keep their own words."""


def reading_sets() -> dict[str, tuple[list[str], list[str]]]:
    """The missions read after each task of a series, as (missions, truths): the 18 in
    BabyAI's wording, the 54 in ``OTHER_WORDINGS`` and the 14 with a ``SYNONYMS`` word."""
    kinds = [kind_of(t) for t in CONJUNCTIONS]
    renamed = [(c, t) for c, t in kinds if c in SYNONYMS or t in SYNONYMS]
    return {
        "zero_shot": ([mission_of(t) for t in CONJUNCTIONS], list(CONJUNCTIONS)),
        "other_wordings": ([w.format(color=c, type=t) for w in OTHER_WORDINGS for c, t in kinds],
                           [t for _ in OTHER_WORDINGS for t in CONJUNCTIONS]),
        "synonyms": ([f"pick up the {SYNONYMS.get(c, c)} {SYNONYMS.get(t, t)}"
                      for c, t in renamed], [CONJUNCTIONS[GOALS.index(k)] for k in renamed]),
    }


# --- the extended language: missions with or, not, "object", "any", several phrases ------------

EXTENDED_TRAINING: tuple[tuple[str, str], ...] = (
    ("pickup_ball and not pickup_red", "describe"),
    ("pickup_key and (pickup_red or pickup_blue)", "describe"),
    ("pickup_green and pickup_ball or pickup_yellow and pickup_box", "describe"),
    ("pickup_purple", "describe"),
    ("pickup_box and not (pickup_grey or pickup_yellow)", "describe"),
    ("pickup_red and pickup_ball or pickup_blue and pickup_key", "any"),
)
"""The extended tasks a series may learn after the conjunctions, as (task, wording): one or
two of each form; ``extended_evaluation`` holds out every goal set they use."""

PARAPHRASE_TRAINING: tuple[tuple[str, str], ...] = (
    # the words of exclusion, relative clauses and "any object" most used in English
    ("pick up any ball except a green one", "pickup_ball and not pickup_green"),
    ("pick up anything except a box", "not pickup_box"),
    ("pick up a key that is green or purple", "pickup_key and (pickup_green or pickup_purple)"),
    ("pick up something that is a ball or a key", "pickup_ball or pickup_key"),
    ("pick up anything grey except a box", "pickup_grey and not pickup_box"),
    ("pick up either the red box or the green key",
     "pickup_red and pickup_box or pickup_green and pickup_key"),
    ("pick up a box that is blue", "pickup_blue and pickup_box"),
    # more exclusion words, the colour after the noun, politeness and filler
    ("pick up a key other than a red one", "pickup_key and not pickup_red"),
    ("pick up anything but a ball", "not pickup_ball"),
    ("pick up a blue thing apart from a key", "pickup_blue and not pickup_key"),
    ("pick up a non-purple box", "pickup_box and not pickup_purple"),
    ("pick up the ball which is grey", "pickup_grey and pickup_ball"),
    ("please pick up a purple key, thanks", "pickup_purple and pickup_key"),
    ("could you get me a yellow ball?", "pickup_yellow and pickup_ball"),
    ("pick up an item that isn't a ball", "not pickup_ball"),
    ("pick up a key of any colour but blue", "pickup_key and not pickup_blue"),
    ("pick up whatever is purple", "pickup_purple"),
    ("go and grab a box in red", "pickup_red and pickup_box"),
)
"""Missions in other people's wording, as (mission, task), that a series may learn after the
extended tasks (``SerialConfig.paraphrase_tasks``): the first 7 teach the commonest words of
exclusion ("except"), relative clauses and "any object", the rest other exclusion words
("other than", "but", "apart from", "non-"), "which", politeness and filler. Written after the
public free-wording set (benchmarks/data/free_wording.csv) and knowing its forms, so that set
measures new goal sets and new combinations of these words, not new words; none of their goal
sets is one of ``extended_evaluation``'s."""

EXTENDED_FORMS = ("negated colour", "negated type", "colour disjunction", "type disjunction",
                  "object / any", "two phrases")
EXTENDED_WORDINGS = ("describe", "grab", "any")
"""``describe``: BabyAI's style (``describe``); ``grab``: the same phrases after "grab";
``any``: "any ...", "anything that is not a box", types excluded with "that is not a"."""


def _any_words(p: Phrase) -> str:
    """A phrase in the ``any`` wording: "any red or blue key", "any ball that is not red",
    "any red object that is not a box", "anything that is not a key", "anything"."""
    adjectives, negation = p.colour_words()
    noun = p.types[0] if len(p.types) == 1 else "object"
    if len(p.types) == 2:
        if negation:  # not worded in this style: the noun phrase of ``describe``
            return "any " + p.words("a").split(" ", 1)[1]
        negation = f" that is not a {next(t for t in TYPES if t not in p.types)}"
    start = "anything" if not adjectives and noun == "object" else f"any {adjectives}{noun}"
    return start + negation


def reword(task: str | Expr, wording: str) -> str:
    """A task worded in one of ``EXTENDED_WORDINGS``."""
    if wording == "describe":
        return describe(task)
    if wording == "grab":
        return "grab " + describe(task).removeprefix("pick up ")
    if wording == "any":
        return "pick up " + " or ".join(_any_words(p) for p in phrases(task))
    raise AlgebraError(f"wording must be one of {', '.join(EXTENDED_WORDINGS)}, not {wording!r}")


def _spread(items: list, n: int) -> list:
    """``n`` items spread evenly over ``items`` (all when there are fewer)."""
    if len(items) <= n:
        return items
    return [items[round(k * (len(items) - 1) / (n - 1))] for k in range(n)]


def extended_evaluation() -> list[tuple[str, str, str, str]]:
    """The held-out evaluation set of the extended language, as (form, wording, mission,
    truth): 48 goal sets, none used by ``EXTENDED_TRAINING`` or the 18 conjunctions, each in
    the 3 ``EXTENDED_WORDINGS``. Deterministic (no randomness: spread over each form's
    candidates in a fixed order)."""
    every = tuple(COLORS)
    candidates = {
        "negated colour": [Phrase(tuple(c for c in every if c not in out), (t,))
                           for t in TYPES for out in itertools.combinations(COLORS, 1)]
        + [Phrase(tuple(c for c in every if c not in out), (t,))
           for t in TYPES for out in itertools.combinations(COLORS, 2)],
        "negated type": [Phrase((c,), ts) for c in COLORS
                         for ts in itertools.combinations(TYPES, 2)],
        "colour disjunction": [Phrase(cs, (t,)) for t in TYPES
                               for cs in itertools.combinations(COLORS, 2)],
        "type disjunction": [Phrase(every, ts) for ts in itertools.combinations(TYPES, 2)]
        + [Phrase(cs, ts) for cs in itertools.combinations(COLORS, 2)
           for ts in itertools.combinations(TYPES, 2)],
        "object / any": [Phrase((c,), TYPES) for c in COLORS] + [Phrase(every, (t,))
                                                                  for t in TYPES],
        "two phrases": [(Phrase((c1,), (t1,)), Phrase((c2,), (t2,)))
                        for (c1, c2) in itertools.combinations(COLORS, 2)
                        for t1 in TYPES for t2 in TYPES if t1 != t2],
    }
    trained = {goal_mask(t) for t in [t for t, _ in EXTENDED_TRAINING] + list(CONJUNCTIONS)}
    out = []
    for form, options in candidates.items():
        exprs = [disjunction(*(p.expr() for p in (o if isinstance(o, tuple) else (o,))))
                 for o in options]
        fresh = list(dict.fromkeys(canonical(e) for e in exprs if goal_mask(e) not in trained))
        for truth in _spread(fresh, 8):
            out += [(form, wording, reword(truth, wording), truth)
                    for wording in EXTENDED_WORDINGS]
    return out
