"""Missions in time: stages joined by ``then``, their wording and their reading back.

A sequence is a tuple of Boolean expressions, one per stage: pick up an object the first
accepts, then one the second accepts, and so on (``algebra.parse_sequence`` reads the text form
``pickup_red and pickup_ball then pickup_key and not pickup_blue``). Its meaning is the sequence
of goal sets. Missions word it in BabyAI's style: its ``BeforeInstr`` ("pick up the red ball,
then pick up a key") and ``AfterInstr`` ("pick up a key after you pick up the red ball", the
stated order reversed), and the usual English forms ("first ... then", "and then", "before").
"""

from __future__ import annotations

import re

from goalgebra.core.algebra import (
    CONJUNCTIONS,
    EXTENDED,
    AlgebraError,
    Expr,
    as_expr,
    canonical,
    describe,
    extended_evaluation,
    goal_mask,
    mission_words,
    parse_mission,
    parse_sequence,
    satisfiable,
)

Stages = tuple[Expr, ...]
MAX_STAGES = 3  # the room holds an object for every stage beside its distractors
SEQUENCE_WORDINGS = ("then", "and then", "first", "after", "before")
"""``then``: BabyAI's "pick up A, then pick up B"; ``and then``: "pick up A and then B";
``first``: "first pick up A, then B"; ``after``: BabyAI's "pick up B after you pick up A" (two
stages), "after you pick up A, pick up B, then C" (three); ``before``: "pick up A before you
pick up B", "before you pick up C, pick up A, then B" (order reversed)."""


def as_stages(sequence: str | Expr | Stages) -> Stages:
    """A sequence from its text (``... then ...``), one expression, or a tuple of them; every
    stage satisfiable (UnsatisfiableTask otherwise)."""
    if isinstance(sequence, str):
        stages = parse_sequence(sequence)
    elif isinstance(sequence, tuple):
        stages = tuple(as_expr(s) for s in sequence)
    else:
        stages = (sequence,)
    if not stages:
        raise AlgebraError("a sequence needs at least one stage")
    return tuple(satisfiable(s) for s in stages)


def canonical_sequence(sequence: str | Expr | Stages) -> str:
    """Each stage's canonical text, joined by `` then ``."""
    return " then ".join(canonical(s) for s in as_stages(sequence))


def sequence_masks(sequence: str | Expr | Stages) -> tuple[int, ...]:
    """The meaning of a sequence: each stage's goal set as a bit mask."""
    return tuple(goal_mask(s) for s in as_stages(sequence))


def equivalent_sequences(a: str | Expr | Stages, b: str | Expr | Stages) -> bool:
    return sequence_masks(a) == sequence_masks(b)


def _objects(stages: Stages, room_goals, article: str | None) -> list[str]:
    """Each stage's noun phrases ("the red ball", "a key that is not blue")."""
    phrases = [describe(s, room_goals).removeprefix("pick up ") for s in stages]
    if article is not None:  # one article for every phrase, whatever the room
        phrases = [re.sub(r"\b(a|an|the) ", f"{article} ", p) for p in phrases]
        if article == "a":
            phrases = [re.sub(r"\ba (object|anything)", r"an \1", p) for p in phrases]
    return phrases


def describe_sequence(sequence: str | Expr | Stages, room_goals=None, wording: str = "then",
                      article: str | None = None) -> str:
    """Word a sequence as a mission (see ``SEQUENCE_WORDINGS``). With the room's goals each
    phrase takes BabyAI's article ("the" when one object in the room fits it); ``article``
    forces one."""
    stages = as_stages(sequence)
    if len(stages) == 1:
        return describe(stages[0], room_goals)
    if wording not in SEQUENCE_WORDINGS:
        raise AlgebraError(f"wording must be one of {', '.join(SEQUENCE_WORDINGS)}, not "
                           f"{wording!r}")
    o = _objects(stages, room_goals, article)
    if wording == "then":
        return ", then ".join(f"pick up {p}" for p in o)
    if wording == "and then":
        return f"pick up {', then '.join(o[:-1])} and then {o[-1]}"
    if wording == "first":
        return f"first pick up {', then '.join(o)}"
    if wording == "after":
        if len(o) == 2:
            return f"pick up {o[1]} after you pick up {o[0]}"
        return f"after you pick up {o[0]}, pick up {', then '.join(o[1:])}"
    if len(o) == 2:  # before
        return f"pick up {o[0]} before you pick up {o[1]}"
    return f"before you pick up {o[-1]}, pick up {', then '.join(o[:-1])}"


# --- reading missions in time back ------------------------------------------------------------

_PICK = r"(?:pick up|have picked up|picked up|pick)"
_FRONT_AFTER = re.compile(rf"^after you {_PICK} (?P<first>.+?) , (?P<rest>.+)$")
_FRONT_BEFORE = re.compile(rf"^before you {_PICK} (?P<last>.+?) , (?P<rest>.+)$")
_AFTER = re.compile(rf"^(?P<rest>.+?) after you {_PICK} (?P<first>.+)$")
_BEFORE = re.compile(rf"^(?P<rest>.+?) before you {_PICK} (?P<last>.+)$")
_THEN = re.compile(r" (?:, )?(?:and )?then ")


def _chain(text: str) -> list[str]:
    """The clauses of "pick up A, then B and then pick up C" (``first`` allowed)."""
    return _THEN.split(text.removeprefix("first "))


TEMPORAL_WORDS = frozenset(("then", "after", "before", "first"))
"""Words that make a mission one in time (``split_stages``)."""


def split_stages(text: str) -> list[str]:
    """A mission in time cut into one mission per stage, in the order they must be done:
    "pick up a key after you pick up the red ball" -> ["pick up the red ball", "pick up a key"].
    A clause without its verb ("..., then a key") gets "pick up"; a mission without a temporal
    word is one stage, left as written. The stages are read by the mission grammar
    (``parse_sequence_mission``) or a translator."""
    if not isinstance(text, str) or not text.strip():
        raise AlgebraError("empty mission")
    if not TEMPORAL_WORDS.intersection(mission_words(text)):
        return [text]  # not in time: left as written, for whatever reads it
    lowered = " ".join(text.lower().replace(",", " , ").rstrip(" .!").split())
    for pattern, order in ((_FRONT_AFTER, "first"), (_FRONT_BEFORE, "last"), (_AFTER, "first"),
                           (_BEFORE, "last")):
        if match := pattern.match(lowered):
            rest = _chain(match["rest"])
            clauses = [match["first"], *rest] if order == "first" else [*rest, match["last"]]
            break
    else:
        clauses = _chain(lowered)
    clauses = [c.strip(" ,") for c in clauses]
    if len(clauses) > MAX_STAGES:
        raise AlgebraError(f"mission {text[:60]!r} has {len(clauses)} stages; at most "
                           f"{MAX_STAGES}")
    if not all(clauses):
        raise AlgebraError(f"mission {text[:60]!r} has a stage with nothing to pick up")
    for clause in clauses:
        if left := TEMPORAL_WORDS.intersection(clause.split()):
            raise AlgebraError(f"cannot tell the order of the stages of {text[:60]!r}: "
                               f"{sorted(left)[0]!r} is left over")
    verbs = ("pick up ", "pick ", "grab ", "get ", "fetch ", "take ", "collect ", "bring ")
    return [c if c.startswith(verbs) else f"pick up {c}" for c in clauses]


def parse_sequence_mission(text: str) -> Stages:
    """Read a mission in one of ``SEQUENCE_WORDINGS`` (or a mission of one stage, as
    ``parse_mission``) into its stages, in the order they must be done."""
    return tuple(satisfiable(parse_mission(stage)) for stage in split_stages(text))


# --- the public evaluation set of missions in time --------------------------------------------


def sequence_evaluation() -> list[tuple[str, str, str]]:
    """The held-out missions in time, as (wording, mission, truth): 80 missions, 2 and 3 stages,
    each of ``SEQUENCE_WORDINGS`` 16 times (8 of 2 stages, 8 of 3); stages are conjunctions,
    the extended tasks and the held-out extended goal sets, never two alike in a mission; the
    articles "a" and "the" alternate. Fixed: drawn from a generator seeded 37."""
    import numpy as np  # here: parsing a mission needs no numpy

    rng = np.random.default_rng(37)
    pool = list(CONJUNCTIONS) + list(EXTENDED) + list(dict.fromkeys(
        truth for *_, truth in extended_evaluation()))
    out = []
    for wording in SEQUENCE_WORDINGS:
        for count in (2, 3):
            for k in range(8):
                while True:
                    picks = rng.choice(len(pool), size=count, replace=False)
                    stages = tuple(as_stages(pool[i])[0] for i in picks)
                    if len({goal_mask(s) for s in stages}) == count:
                        break
                mission = describe_sequence(stages, wording=wording,
                                            article="the" if k % 2 else "a")
                out.append((wording, mission, canonical_sequence(stages)))
    return out
