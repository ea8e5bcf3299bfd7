"""RL fine-tuning of a translator on one mission: the solved check, the update, learning."""

import pytest
import torch

from goalgebra.core.algebra import truth_of
from goalgebra.core.rollout import Episode
from goalgebra.translators.decoding import TranslatorError, default_precision
from goalgebra.translators.finetune import (
    FinetuneConfig,
    finetune,
    make_optimizer,
    solved,
    train_step,
)
from goalgebra.translators.seq2seq import Seq2SeqConfig, Seq2SeqTranslator
from goalgebra.values.exact import ExactValues
from tests.conftest import MISSION, tiny_bert

TRUTH = truth_of(MISSION)


class FixedRooms:
    """Rooms whose rollouts succeed a given number of times (the solved check's input)."""

    def __init__(self, wins: int):
        self.wins = wins

    def run(self, policy, task, episodes, seed=0):
        return [Episode(i, i < self.wins, 5, 0) for i in range(episodes)]


class Greedy:
    def __init__(self, text):
        self.text = text

    def greedy_text(self, mission):
        return self.text


@pytest.mark.parametrize("wins, expected", [(94, False), (95, True), (100, True), (0, False)])
def test_solved_needs_95_of_100_rollouts(wins, expected):
    config = FinetuneConfig(solved_by="rollouts", check_episodes=100)
    ok, text, successes = solved(Greedy("pickup_red"), MISSION, TRUTH, ExactValues(),
                                 FixedRooms(wins), config, seed=0)
    assert (ok, text, successes) == (expected, "pickup_red", wins)


def test_solved_by_equivalence_asks_for_the_goal_set_whatever_the_rollouts():
    config = FinetuneConfig(solved_by="equivalence", check_episodes=100)
    assert not solved(Greedy("pickup_red"), MISSION, TRUTH, ExactValues(), FixedRooms(100),
                      config, 0)[0]
    assert solved(Greedy("pickup_ball and pickup_red"), MISSION, TRUTH, ExactValues(),
                  FixedRooms(0), config, 0)[0]
    assert not solved(Greedy("pickup_red and"), MISSION, TRUTH, ExactValues(), FixedRooms(100),
                      FinetuneConfig(solved_by="rollouts", check_episodes=100), 0)[0]


def test_a_training_step_makes_the_rewarded_expression_likelier(tokenizer):
    import numpy as np

    from goalgebra.core.rollout import RoomBatch

    tr = Seq2SeqTranslator(tiny_bert(tokenizer), tokenizer, Seq2SeqConfig())
    config = FinetuneConfig(samples=32, lr=1e-2, entropy_bonus=0.0, frozen="none")
    optimizer = make_optimizer(tr, config)
    truth = [tr.tokens.index("pickup_red"), tr.tokens.index("and"),
             tr.tokens.index("pickup_ball")]
    before = tr.log_prob(MISSION, [truth])[0].item()
    made = train_step(tr, optimizer, MISSION, TRUTH, ExactValues(), config,
                      np.random.default_rng(0), torch.Generator().manual_seed(0), RoomBatch(1))
    after = tr.log_prob(MISSION, [truth])[0].item()
    assert made and after > before


def test_finetuning_a_tiny_model_learns_a_first_task(tokenizer):
    solved_seeds = []
    for seed in range(3):  # a 1-layer random model at a high lr: most seeds, not every one
        tr = Seq2SeqTranslator(tiny_bert(tokenizer), tokenizer, Seq2SeqConfig())
        config = FinetuneConfig(lr=3e-3, max_steps=150, check_every=10, seed=seed,
                                frozen="none")
        result = finetune(tr, make_optimizer(tr, config), MISSION, TRUTH, ExactValues(),
                          config, log=lambda _: None)
        assert result["checks"][0]["step"] == 0 and result["samples"] == 8 * result["steps"]
        assert result["env_steps"] == 0  # logic feedback, solved by equivalence: no rollouts
        solved_seeds.append(result["solved"])
    assert sum(solved_seeds) >= 2, solved_seeds


def test_env_feedback_counts_the_env_steps_it_consumes(tokenizer):
    tr = Seq2SeqTranslator(tiny_bert(tokenizer), tokenizer, Seq2SeqConfig())
    config = FinetuneConfig(feedback="env", rollouts=4, max_steps=2, check_every=100,
                            solved_by="rollouts", check_episodes=3, frozen="none")
    result = finetune(tr, make_optimizer(tr, config), MISSION, TRUTH, ExactValues(), config,
                      log=lambda _: None)
    # one check of 3 rollouts, then per step each distinct sampled expression's 4 rollouts:
    # every episode lasts between 1 and 50 steps
    assert result["steps"] in (0, 2)
    if result["steps"] == 2:
        assert 3 + 2 * 4 <= result["env_steps"] <= 50 * (3 + 2 * 8 * 4)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="check_episodes"):
        FinetuneConfig(solved_by="rollouts", check_episodes=0)
    with pytest.raises(ValueError, match="'lr'"):
        FinetuneConfig(lr=-1.0)
    with pytest.raises(ValueError, match="'frozen'"):
        FinetuneConfig(frozen="everything")


# --- the faithful control's settings ------------------------------------------------------


def _all_fail_step(tokenizer, on_equal: str):
    """A step where every sample is wrong (the truth is one no sample can be: a single
    allowed token would be needed), the expression sampled and its log-probability before
    and after."""
    import numpy as np

    from goalgebra.core.rollout import RoomBatch

    tr = Seq2SeqTranslator(tiny_bert(tokenizer), tokenizer, Seq2SeqConfig())
    config = FinetuneConfig(samples=4, lr=1e-2, entropy_bonus=0.0, frozen="none",
                            on_equal=on_equal)
    optimizer = make_optimizer(tr, config)
    gen = torch.Generator().manual_seed(0)
    seqs = tr.sample(MISSION, 4, generator=torch.Generator().manual_seed(0))
    before = tr.log_prob(MISSION, seqs)[0].detach()
    # "pickup_box and pickup_key" holds no object: every sampled reading of it is wrong
    made = train_step(tr, optimizer, MISSION, "pickup_box and pickup_key", ExactValues(),
                      config, np.random.default_rng(0), gen, RoomBatch(1))
    return made, before, tr.log_prob(MISSION, seqs)[0].detach()


def test_push_updates_a_batch_whose_samples_all_failed_and_makes_them_less_likely(tokenizer):
    made, before, after = _all_fail_step(tokenizer, "push")
    assert made and float(after.sum()) < float(before.sum())
    made, before, after = _all_fail_step(tokenizer, "skip")
    assert not made and torch.equal(before, after)


def test_babyai_wording_says_a_as_often_as_a_distractor_shares_the_kind():
    import numpy as np

    from goalgebra.translators.finetune import babyai_wording

    rng = np.random.default_rng(0)
    for distractors in (1, 4):
        config = FinetuneConfig(wording="babyai", num_distractors=distractors)
        said = [babyai_wording(MISSION, config, rng) for _ in range(20000)]
        assert set(said) == {MISSION, "pick up a red ball"}
        # by hand: each distractor is of the target's kind with probability 1/18
        expected = 1 - (17 / 18) ** distractors
        assert abs(said.count("pick up a red ball") / len(said) - expected) < 0.01
    assert babyai_wording(MISSION, FinetuneConfig(), rng) == MISSION


def test_dropout_acts_only_while_learning_and_only_where_asked(tokenizer):
    for dropout in (False, True):
        tr = Seq2SeqTranslator(tiny_bert(tokenizer), tokenizer, Seq2SeqConfig(dropout=dropout))
        with tr.learning():
            assert tr.model.training == dropout
        assert not tr.model.training
        greedy = [tr.translate(MISSION)[0] for _ in range(3)]
        assert len(set(greedy)) == 1  # checks and translation see no dropout


def test_the_words_of_a_mission_read_right_at_once_are_noted(encoder):
    """A mission read right at the first check (0 steps) was still checked by its feedback:
    its words count as trained on (``PhraseTranslator.trained_words``), and no other word."""
    from goalgebra.translators.phrase import PhraseConfig, PhraseTranslator

    tr = PhraseTranslator(*encoder, PhraseConfig())
    config = FinetuneConfig(seed=0)
    result = finetune(tr, make_optimizer(tr, config), "pick up the red ball",
                      "pickup_red and pickup_ball", ExactValues(), config, log=lambda _: None)
    assert result["solved"] and result["steps"] == 0
    assert tr.trained_words == set(tr.tokenizer("pick up the red ball",
                                                add_special_tokens=False)["input_ids"])


def tied_tiny_translator(tokenizer) -> Seq2SeqTranslator:
    from goalgebra.translators.seq2seq import share_embeddings

    model = tiny_bert(tokenizer)
    share_embeddings(model, tokenizer)  # as the MiniLM encoder-decoder is built: T5's tying
    return Seq2SeqTranslator(model, tokenizer, Seq2SeqConfig())


def test_a_step_gives_tied_embeddings_the_gradient_of_the_dense_lookup(tokenizer):
    grads = []
    for sparse_rows in (True, False):
        tr = tied_tiny_translator(tokenizer)
        truth = [[tr.tokens.index(t) for t in ("pickup_red", "and", "pickup_ball")]]
        weight = tr.model.get_input_embeddings().weight
        if sparse_rows:
            with tr.learning():  # the lookups' gradients as rows, summed with the head's
                assert tr.model.get_input_embeddings().sparse
                tr.log_prob(MISSION, truth)[0].sum().backward()
            assert not tr.model.get_input_embeddings().sparse  # restored after the step
        else:  # torch's own dense lookup gradient, outside any training step
            tr.log_prob(MISSION, truth)[0].sum().backward()
        assert weight.grad.layout == torch.strided  # what fused AdamW takes
        grads.append(weight.grad)
    torch.testing.assert_close(grads[0], grads[1], atol=1e-6, rtol=1e-5)
    assert grads[0][tokenizer("red")["input_ids"][1]].abs().sum() > 0


def test_bf16_steps_run_the_matrix_products_in_bfloat16_and_still_learn(tokenizer):
    tr = tied_tiny_translator(tokenizer)
    head = tr.model.get_output_embeddings()
    for precision, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
        with tr.learning(precision):
            assert head(torch.zeros(1, head.in_features)).dtype == dtype
    with pytest.raises(TranslatorError, match="precision must be one of"), tr.learning("fp16"):
        pass
    config = FinetuneConfig(lr=3e-3, max_steps=150, check_every=10, seed=0, frozen="none",
                            precision="bf16")
    result = finetune(tr, make_optimizer(tr, config), MISSION, TRUTH, ExactValues(), config,
                      log=lambda _: None)
    assert result["solved"] and result["steps"] < 150, result["steps"]


@pytest.mark.parametrize("bf16, amx, expected", [(True, False, "bf16"), (False, True, "bf16"),
                                                 (False, False, "fp32")])
def test_the_default_precision_is_bf16_only_where_the_cpu_multiplies_it_natively(
        monkeypatch, bf16, amx, expected):
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: bf16)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: amx)
    assert default_precision() == expected


def test_a_torch_without_the_cpu_probes_defaults_to_fp32(monkeypatch):
    monkeypatch.delattr(torch.cpu, "_is_avx512_bf16_supported")
    assert default_precision() == "fp32"


def test_a_bf16_step_with_env_feedback_rolls_out_learned_values_at_their_own_precision(
        tokenizer):
    """The step's autocast covers the translator's passes, not the value network the env
    reward acts through (a bf16 Q-value written into its fp32 table failed in quick)."""
    import numpy as np

    from goalgebra.core.algebra import VALUE_FUNCTIONS
    from goalgebra.core.rollout import RoomBatch
    from goalgebra.values.dqn import Learner
    from goalgebra.values.qnets import LearnedValues, SharedQNetwork

    torch.manual_seed(0)
    net = SharedQNetwork(11 ** 2, len(VALUE_FUNCTIONS), 16)  # untrained: only its dtype matters
    values = LearnedValues([Learner(list(VALUE_FUNCTIONS), net, net, None)])
    tr = tied_tiny_translator(tokenizer)
    config = FinetuneConfig(feedback="env", rollouts=3, samples=4, frozen="none",
                            on_equal="push", precision="bf16")
    rooms = RoomBatch(config.rollouts * config.samples)
    assert train_step(tr, make_optimizer(tr, config), MISSION, TRUTH, values, config,
                      np.random.default_rng(0), torch.Generator().manual_seed(0), rooms)
    assert rooms.env_steps > 0


def test_a_word_every_sample_reads_alike_keeps_its_role_under_the_extended_preset():
    """In exact arithmetic a word whose role is the same in all of a step's samples gets no
    gradient from REINFORCE (its advantages sum to zero); Adam at its usual epsilon scales the
    rounding left over up to steps of ~lr, and an entropy bonus moves every word's role by
    ~lr a step. The extended preset's settings hold such a word (here "green", read as green
    in every sample) still; the usual epsilon does not (the contrast shows the test can fail)."""
    import dataclasses

    import numpy as np

    from goalgebra.core.rollout import RoomBatch
    from goalgebra.experiments.serial import PRESETS
    from goalgebra.translators.models import build_translator
    from goalgebra.translators.phrase import LEXICON_GAIN, PhraseConfig

    mission, truth = "pick up any ball except a green one", "pickup_ball and not pickup_green"
    preset = PRESETS["extended"].finetune

    def moved(config: FinetuneConfig) -> float:
        torch.manual_seed(0)
        tr = build_translator(PhraseConfig())
        optimizer = make_optimizer(tr, config)
        green = tr.tokenizer.convert_tokens_to_ids("green")
        before = tr.model.lexicon.weight[green].detach().clone()
        rng, gen = np.random.default_rng(0), torch.Generator().manual_seed(0)
        updates = sum(train_step(tr, optimizer, mission, truth, ExactValues(), config, rng, gen,
                                 RoomBatch(1)) for _ in range(20))
        assert updates >= 15  # "except" is in doubt: most steps' rewards differ
        return float((tr.model.lexicon.weight[green].detach() - before).abs().max()) * LEXICON_GAIN

    assert preset.entropy_bonus == 0 and preset.adam_eps == 1e-5
    assert moved(preset) < 0.02  # logits, in 20 updates
    assert moved(dataclasses.replace(preset, adam_eps=1e-8)) > 0.1
    assert moved(dataclasses.replace(preset, entropy_bonus=0.05)) > 1.0
