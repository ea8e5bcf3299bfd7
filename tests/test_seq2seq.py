"""The encoder-decoder translator with tiny random models (and the real MiniLM path once)."""

import numpy as np
import pytest
import torch

from goalgebra.translators.decoding import GRAMMARS, TranslatorError, well_formed_next
from goalgebra.translators.models import build_translator, minilm_encoder_decoder
from goalgebra.translators.seq2seq import Seq2SeqConfig, Seq2SeqTranslator
from tests.conftest import MISSION, tiny_bert

RAW = Seq2SeqConfig(well_formed=False)  # every algebra token scored, as the paper decodes


@pytest.fixture(scope="module", params=["bert", "t5"])
def translator(request, tokenizer, tiny_t5_dir):
    if request.param == "bert":
        return Seq2SeqTranslator(tiny_bert(tokenizer), tokenizer, RAW)
    return build_translator(Seq2SeqConfig(model=tiny_t5_dir, well_formed=False))

def naive_scores(tr: Seq2SeqTranslator, mission: str, prefix: list[int]) -> torch.Tensor:
    """Each candidate teacher-forced on its own: mean log-probability of its subwords."""
    hidden, mask = tr.encode([mission])
    out = []
    for sub in tr.vocab.subwords:
        ids = [tr.start] + [i for t in prefix for i in tr.vocab.subwords[t]] + list(sub)
        logits = tr.model(encoder_outputs=(hidden,), attention_mask=mask,
                          decoder_input_ids=torch.tensor([ids[:-1]])).logits[0]
        logp = torch.log_softmax(logits, -1)
        k = len(ids) - 1 - len(sub)
        out.append(torch.stack([logp[k + j, s] for j, s in enumerate(sub)]).mean())
    return torch.stack(out)


@torch.no_grad()
def test_batched_scores_equal_each_candidate_scored_alone(translator):
    for prefix in ([], [3], [3, GRAMMARS["conjunctive"].index("and")]):
        batched = translator.scores(translator.context(MISSION), [prefix])[0]
        torch.testing.assert_close(batched, naive_scores(translator, MISSION, prefix),
                                   atol=1e-5, rtol=1e-4)


@torch.no_grad()
def test_distribution_over_algebra_tokens_sums_to_one(translator):
    probs = torch.softmax(translator.scores(translator.context(MISSION), [[], [0]]), -1)
    assert probs.shape == (2, len(GRAMMARS["conjunctive"]))
    torch.testing.assert_close(probs.sum(-1), torch.ones(2))


def test_decoding_emits_only_algebra_tokens(translator):
    gen = torch.Generator().manual_seed(0)
    seqs = translator.sample(MISSION, n=64, generator=gen)
    end = translator.vocab.end
    for seq in seqs:
        assert 1 <= len(seq) <= translator.max_tokens
        assert all(0 <= t < len(translator.vocab.tokens) for t in seq)
        assert end not in seq[:-1]  # decoding stops at the end token
        text = translator.to_text(seq)
        assert all(word in GRAMMARS["conjunctive"] for word in text.split())
    assert len({tuple(s) for s in seqs}) > 1  # temperature 1 explores


def test_greedy_is_deterministic(translator):
    a = translator.translate(MISSION)
    b = translator.translate(MISSION)
    assert a == b and 0 < a[1] <= 1


@pytest.mark.parametrize("advantage", [1.0, -1.0])
def test_one_update_moves_the_sampled_expression_the_way_of_its_advantage(translator, advantage):
    import copy

    tr = copy.deepcopy(translator)
    seq = tr.sample(MISSION, n=1, generator=torch.Generator().manual_seed(1))[0]
    before = tr.log_prob(MISSION, [seq])[0][0].item()
    optimizer = torch.optim.SGD(tr.model.parameters(), lr=0.05)
    loss = -(advantage * tr.log_prob(MISSION, [seq])[0]).sum()
    loss.backward()
    optimizer.step()
    after = tr.log_prob(MISSION, [seq])[0][0].item()
    assert (after > before) if advantage > 0 else (after < before)


def test_sampling_with_the_graph_gives_the_log_probs_of_a_second_pass(translator):
    gen = torch.Generator().manual_seed(3)
    seqs, logp, entropy = translator.sample_scored(MISSION, 16, generator=gen)
    again, again_entropy = translator.log_prob(MISSION, seqs)
    torch.testing.assert_close(logp, again, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(entropy, again_entropy, rtol=1e-4, atol=1e-5)
    assert logp.requires_grad


def test_frozen_lower_trains_only_the_decoders_top_two_layers_and_head(tokenizer):
    from transformers import BertConfig, EncoderDecoderConfig, EncoderDecoderModel

    kw = dict(vocab_size=tokenizer.vocab_size, hidden_size=32, num_hidden_layers=3,
              num_attention_heads=2, intermediate_size=64)
    model = EncoderDecoderModel(config=EncoderDecoderConfig.from_encoder_decoder_configs(
        BertConfig(**kw), BertConfig(**kw, is_decoder=True, add_cross_attention=True)))
    model.config.decoder_start_token_id = tokenizer.cls_token_id
    tr = Seq2SeqTranslator(model, tokenizer, Seq2SeqConfig())
    trained = {id(p) for p in tr.trainable("lower")}
    layers = model.decoder.bert.encoder.layer
    assert all(id(p) in trained for layer in layers[1:] for p in layer.parameters())
    assert not any(id(p) in trained for p in layers[0].parameters())
    assert not any(id(p) in trained for p in model.encoder.parameters())
    assert len(trained) < len(list(model.parameters()))
    assert len(tr.trainable("none")) == len(list(model.parameters()))  # and back again


@pytest.mark.parametrize("grammar", ["conjunctive", "extended"])
def test_well_formed_decoding_matches_candidates_scored_alone(translator, grammar):
    """Well-formed decoding scores only the allowed tokens, looks one operator ahead and runs
    only new subwords over the previous pass's key-value cache; the log-probabilities it
    gives must still be those of each candidate teacher-forced on its own."""
    tr = Seq2SeqTranslator(translator.model, translator.tokenizer,
                           Seq2SeqConfig(grammar=grammar))
    gen = torch.Generator().manual_seed(1)
    seqs, logp, _ = tr.sample_scored(MISSION, 6, generator=gen)
    with torch.no_grad():
        for seq, got in zip(seqs, logp, strict=True):
            want = 0.0
            for t in range(len(seq)):
                allowed = torch.tensor(well_formed_next(tr.tokens, seq[:t], tr.max_tokens,
                                                        tr.distinct))
                s = naive_scores(tr, MISSION, seq[:t]).masked_fill(~allowed, float("-inf"))
                want += torch.log_softmax(s, -1)[seq[t]].item()
            assert got.item() == pytest.approx(want, rel=1e-4, abs=1e-4)


@torch.no_grad()
def test_a_pass_that_extends_the_last_runs_on_its_cache(translator):
    """Rows that extend the previous pass's rows (in another order) reuse its key-value
    cache; the scores equal those of a fresh pass."""
    tr = Seq2SeqTranslator(translator.model, translator.tokenizer, Seq2SeqConfig())
    if tr._cache_arg is None:
        pytest.skip("this transformers version takes no key-value cache")
    and_ = tr.tokens.index("and")
    first, second = [[3], [5]], [[5, and_], [3, and_]]
    allowed = [[well_formed_next(tr.tokens, p, tr.max_tokens, tr.distinct) for p in ps]
               for ps in (first, second)]
    context = tr.context(MISSION)
    tr.scores(context, first, allowed=allowed[0])
    held = context.cached_rows
    cached = tr.scores(context, second, allowed=allowed[1])
    assert held is not None and len(context.cached_rows[0]) > len(held[0])  # it extended
    fresh = tr.scores(tr.context(MISSION), second, allowed=allowed[1])
    # tight: the tiny random BERT's rows differ by only ~1e-4, a mixed-up cache row as little
    torch.testing.assert_close(cached, fresh, rtol=0, atol=2e-6)
    assert torch.isinf(cached[~torch.tensor(allowed[1])]).all()


def test_empty_mission_and_a_model_not_at_hand_are_clear_errors(translator):
    with pytest.raises(TranslatorError, match="empty mission"):
        translator.translate("  ")
    with pytest.raises(TranslatorError, match="cannot load model '/no/such/model'"):
        build_translator(Seq2SeqConfig(model="/no/such/model"))
    assert "not" in GRAMMARS["extended"]


def test_the_minilm_path_runs():
    tr = build_translator(Seq2SeqConfig(well_formed=False))
    model = tr.model
    params = sum(p.numel() for p in model.parameters())
    assert 35e6 < params < 40e6  # ~49M with separate embeddings, ~37M shared
    assert model.decoder.bert.embeddings.word_embeddings is model.encoder.embeddings.word_embeddings
    assert tr.vocab.paths == ((15373, 1035),)  # every primitive is "pickup _ WORD"
    text, prob = tr.translate(MISSION)
    assert 0 < prob <= 1 and all(w in GRAMMARS["conjunctive"] for w in text.split())
    np.testing.assert_allclose(
        torch.softmax(tr.scores(tr.context(MISSION), [[]]), -1).sum().item(), 1.0, rtol=1e-5)


def test_the_pretraining_model_starts_from_the_same_weights_for_the_same_seed():
    """Its cross-attention and LM-head transform start random: unseeded, every `goalgebra
    pretrain` started elsewhere (found 2026-12-22: two runs of one command differed at step 2)."""
    state = torch.random.get_rng_state()
    first, _ = minilm_encoder_decoder(seed=0)
    assert torch.equal(torch.random.get_rng_state(), state)  # torch's own state left alone
    again, _ = minilm_encoder_decoder(seed=0)
    other, _ = minilm_encoder_decoder(seed=1)
    random_parts = [k for k in first.state_dict() if "crossattention" in k]
    assert random_parts
    for k in random_parts:
        assert torch.equal(first.state_dict()[k], again.state_dict()[k]), k
    assert not all(torch.equal(first.state_dict()[k], other.state_dict()[k])
                   for k in random_parts)
    name = "encoder.encoder.layer.0.attention.self.query.weight"  # MiniLM's, for any seed
    assert torch.equal(first.state_dict()[name], other.state_dict()[name])


@torch.no_grad()
@pytest.mark.parametrize("grammar", ["conjunctive", "extended"])
def test_missions_read_together_score_and_read_as_each_alone(translator, grammar):
    """A batch of missions of different lengths (the encoder's padding) scored in one pass:
    every prefix's scores equal those of its mission's own context; and the greedy readings
    of the 86 missions of ``reading_sets``, decoded together, are those decoded one by one."""
    from goalgebra.core.algebra import reading_sets
    from goalgebra.translators.seq2seq import MissionContext

    tr = Seq2SeqTranslator(translator.model, translator.tokenizer,
                           Seq2SeqConfig(grammar=grammar))
    missions = [MISSION, "grab the yellow key", "bring me the purple box please"]
    prefixes = [[], [tr.tokens.index("pickup_red")], [tr.tokens.index("pickup_key")]]
    together = tr.scores(MissionContext(*tr.encode(missions)), prefixes, owners=[0, 1, 2])
    for k, (mission, prefix) in enumerate(zip(missions, prefixes, strict=True)):
        alone = tr.scores(tr.context(mission), [prefix])[0]
        assert torch.allclose(together[k], alone, atol=1e-5)
    every = [m for ms, _ in reading_sets().values() for m in ms]
    assert tr.read_greedy(every) == [tr.sample(m, greedy=True)[0] for m in every]
    assert tr.read_greedy([]) == []
    assert tr.greedy_text(MISSION) == tr.translate(MISSION)[0] == tr.to_text(
        tr.read_greedy([MISSION])[0])
