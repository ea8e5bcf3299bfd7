"""What a mission must be before any translator reads it, without torch: the one-line refusals
(``TranslatorError``) that every design shares, and the constants they use."""

from __future__ import annotations

from goalgebra.core.algebra import MAX_MISSION_WORDS, incomplete

INITS = ("pretrained", "random")
MAX_MISSION_CHARS = 500  # MiniLM reads 512 subwords at most
CONFIDENCE_SAMPLES = 200
MIN_CONFIDENCE = 0.8  # refuse a reading that fewer sampled readings share


class TranslatorError(ValueError):
    """A model that cannot be loaded or a mission the translator cannot read."""


def check_mission(mission: object) -> str:
    """The mission, or TranslatorError naming what is wrong with it (the message quotes a
    short prefix, never the whole of a long mission)."""
    if not isinstance(mission, str) or not mission.strip():
        raise TranslatorError("empty mission")
    try:
        mission.encode("utf-8")
    except UnicodeEncodeError:  # undecodable bytes on the command line arrive as surrogates
        raise TranslatorError("the mission is not valid UTF-8 text") from None
    words = len(mission.split())
    if words > MAX_MISSION_WORDS or len(mission) > MAX_MISSION_CHARS:
        raise TranslatorError(f"mission too long ({words:,} words, {len(mission):,} "
                              f"characters; at most {MAX_MISSION_WORDS} words and "
                              f"{MAX_MISSION_CHARS} characters): {mission[:40]!r}...")
    return mission


def unknown_word(tokenizer, mission: str) -> str | None:
    """The first word of ``mission`` that the tokenizer does not hold whole (split into
    pieces, or its unknown token: "chartreuse"), or None. Needs a fast tokenizer (word ids);
    with another, None."""
    if not getattr(tokenizer, "is_fast", False):
        return None
    batch = tokenizer([mission])
    pieces: dict[int, list[int]] = {}
    for i, w in zip(batch["input_ids"][0], batch.word_ids(0), strict=True):
        if w is not None:
            pieces.setdefault(w, []).append(i)
    for w, ids in pieces.items():
        if len(ids) > 1 or ids[0] == tokenizer.unk_token_id:
            start, end = batch.word_to_chars(0, w)
            return mission[start:end]
    return None


def check_words(tokenizer, mission: str) -> None:
    """TranslatorError, in one line, for a mission no design should read: empty, too long, a
    word the tokenizer does not know, or one that stops before naming what to pick up."""
    check_mission(mission)
    word = unknown_word(tokenizer, mission)
    if word is not None:
        raise TranslatorError(f"unknown word {word[:40]!r}: the translator cannot read "
                              "this mission")
    if incomplete(mission):
        raise TranslatorError(f"{mission[:40]!r} is incomplete: it does not say what to "
                              "pick up")


def unconfident(share: float, needed: float, unclear: str) -> TranslatorError:
    """The refusal of a mission whose likeliest reading only ``share`` of the sampled readings
    agree with, fewer than ``needed``; ``unclear`` names what is in doubt."""
    return TranslatorError(f"cannot read {unclear} confidently: {share:.0%} of sampled "
                           f"readings agree with the likeliest (at least {needed:.0%} needed)")
