"""Decoding over the algebra's tokens: well-formedness and the missions a translator reads."""

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from goalgebra.core.algebra import AlgebraError, goal_mask, parse
from goalgebra.translators.decoding import (
    END,
    GRAMMARS,
    MAX_TOKENS,
    AlgebraDecoder,
    well_formed_next,
)
from goalgebra.translators.missions import TranslatorError, check_mission


@pytest.mark.parametrize("distinct", [False, True])
def test_well_formed_prefixes_give_exactly_the_conjunctions(distinct):
    tokens, complete = GRAMMARS["conjunctive"], []

    def walk(prefix):
        if len(prefix) == 3 or (prefix and tokens[prefix[-1]] == END):
            complete.append(" ".join(tokens[t] for t in prefix if tokens[t] != END))
            return
        for t, ok in enumerate(well_formed_next(tokens, prefix, 3, distinct)):
            if ok:
                walk(prefix + [t])

    walk([])
    # 9 primitives and 9 x 9 pairs (x and y), 9 x 8 without a repeat: 90 or 81
    assert len(complete) == (81 if distinct else 90) == len(set(complete))
    masks = {goal_mask(parse(text)) for text in complete}
    assert len(masks) == 9 + 18 + 1  # primitives, the 18 kinds, the empty set: none lost
    assert 0 in masks


class RandomScores(AlgebraDecoder):
    """A decoder whose scores are random: whatever a model scores, decoding must stay
    well-formed."""

    def __init__(self, grammar, seed):
        super().__init__(torch.nn.Linear(1, 1), grammar, well_formed=True)
        self.gen = torch.Generator().manual_seed(seed)

    def context(self, mission):
        return None

    def prefix_scores(self, context, prefixes, allowed=None):
        return torch.randn(len(prefixes), len(self.tokens), generator=self.gen) * 5


@given(st.sampled_from(list(GRAMMARS)), st.integers(0, 10_000))
def test_well_formed_decoding_never_emits_an_ill_formed_expression(grammar, seed):
    decoder = RandomScores(grammar, seed)
    for seq in decoder.sample("pick up the red ball", n=8, generator=decoder.gen):
        assert len(seq) <= MAX_TOKENS[grammar]
        text = decoder.to_text(seq)
        try:
            parse(text)
        except AlgebraError as error:
            raise AssertionError(f"{text!r} is ill-formed: {error}") from None


@pytest.mark.parametrize("mission, message", [
    ("", "empty mission"),
    ("   ", "empty mission"),
    ("\udcff\udcfe", "not valid UTF-8"),  # the bytes ff fe, as argv delivers them
    ("pick up the red ball " * 200, "mission too long"),
    ("x" * 600, "mission too long"),
])
def test_missions_a_translator_cannot_read_are_refused_in_one_short_line(mission, message):
    with pytest.raises(TranslatorError, match=message) as error:
        check_mission(mission)
    assert len(str(error.value)) < 200 and "\n" not in str(error.value)


def test_a_mission_within_the_limits_is_returned_as_it_is():
    assert check_mission("pick up the red ball") == "pick up the red ball"
