"""The pointer translator: it reads the mission's words through pretrained embeddings."""

import pytest
import torch

from goalgebra.core.algebra import CONJUNCTIONS, PRIMITIVES, mission_of
from goalgebra.translators.decoding import GRAMMARS
from goalgebra.translators.pointer import PointerConfig, PointerTranslator


def make(encoder, **kw):
    torch.manual_seed(0)
    return PointerTranslator(*encoder, PointerConfig(**kw))


@pytest.mark.parametrize("read", ["copy", "mix"])
def test_decoding_emits_well_formed_algebra_and_a_normalised_distribution(encoder, read):
    tr = make(encoder, design=read)
    seqs, logp, _ = tr.sample_scored("pick up the red ball", 32,
                                     generator=torch.Generator().manual_seed(0))
    for seq in seqs:
        words = tr.to_text(seq).split()
        assert all(w in GRAMMARS["conjunctive"] for w in words)
        assert words[0] in PRIMITIVES and (len(words) == 1 or words[1] == "and")
    context = tr.context("pick up the red ball")
    probs = torch.softmax(tr.next_scores(context, [[], [0], [0, 9]]), -1)
    torch.testing.assert_close(probs.sum(-1), torch.ones(3))
    torch.testing.assert_close(logp, tr.log_prob("pick up the red ball", seqs)[0])
    assert sum(p.numel() for p in tr.trainable("encoder")) < 1e6  # the encoder is frozen
    sharper = make(encoder, design=read, query_gain=5.0)  # same seed: only the query is scaled
    torch.testing.assert_close(sharper.model.query.weight, 5 * tr.model.query.weight)
    torch.testing.assert_close(sharper.model.key.weight, tr.model.key.weight)


def test_the_copy_read_prefers_the_missions_words_before_any_training(encoder):
    tr = make(encoder, design="copy")
    for color, type_ in [("green", "key"), ("purple", "ball"), ("yellow", "box")]:
        scores = tr.next_scores(tr.context(f"pick up the {color} {type_}"), [[]])[0]
        ranked = [tr.tokens[i] for i in scores.argsort(descending=True).tolist()
                  if tr.tokens[i] in PRIMITIVES]
        assert set(ranked[:2]) == {f"pickup_{color}", f"pickup_{type_}"}


def test_the_end_prior_reads_each_mission_as_one_primitive_with_the_same_odds_of_and(encoder):
    tr = make(encoder, design="mix", distinct=True, end_prior=0.5)
    and_ = tr.tokens.index("and")
    for task in CONJUNCTIONS:
        mission = mission_of(task)
        text = tr.translate(mission)[0]
        assert " " not in text and text.removeprefix("pickup_") in mission.split()
        first = tr.tokens.index(text)
        after = tr.next_scores(tr.context(mission), [[first]])[0]
        assert (after[tr.end] - after[and_]).item() == pytest.approx(0.5)
    seqs = tr.sample("pick up the red ball", 64, generator=torch.Generator().manual_seed(0))
    for seq in seqs:  # distinct: no operand twice
        operands = [t for t in seq if t < len(PRIMITIVES)]
        assert len(operands) == len(set(operands))


def test_coverage_keeps_the_second_operand_off_the_word_already_read(encoder):
    mission, first = "pick up the red sphere", PRIMITIVES.index("pickup_red")
    for coverage, second in [(0.0, "pickup_blue"), (5.0, "pickup_ball")]:  # before training
        tr = make(encoder, design="mix", distinct=True, end_prior=0.5, coverage=coverage)
        scores = tr.next_scores(tr.context(mission), [[first, tr.tokens.index("and")]])[0]
        assert tr.tokens[int(scores.argmax())] == second


def test_a_frozen_encoder_reads_a_mission_once_until_a_weight_is_written(encoder):
    """The states of a frozen encoder without dropout are kept per mission; written weights
    (a version counter that moves), dropout or a trainable encoder read the mission again."""
    tr = make(encoder)
    tr.trainable("encoder")
    mission = "pick up the red ball"
    first = tr.context(mission)
    assert tr.context(mission)[0] is first[0]
    bias = tr.model.encoder.encoder.layer[0].output.dense.bias
    with torch.no_grad():
        bias.add_(1.0)
    try:
        assert not torch.equal(tr.context(mission)[0], first[0])
    finally:
        with torch.no_grad():
            bias.sub_(1.0)
    again = tr.context(mission)
    assert again[0] is not first[0]
    torch.testing.assert_close(again[0], first[0])
    tr.model.train()
    try:
        assert tr.context(mission)[0] is not tr.context(mission)[0]  # dropout: read afresh
    finally:
        tr.model.eval()
    tr.trainable("none")
    assert tr.context(mission)[0].requires_grad
