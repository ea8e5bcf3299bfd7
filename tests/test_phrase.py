"""The phrase translator: word roles read as a union of noun phrases (the whole language)."""

import collections

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from goalgebra.core.algebra import (
    CONJUNCTIONS,
    EXTENDED_FORMS,
    EXTENDED_TRAINING,
    EXTENDED_WORDINGS,
    PARAPHRASE_TRAINING,
    PRIMITIVES,
    equivalent,
    extended_evaluation,
    goal_mask,
    mission_words,
    parse,
    parse_mission,
    reading_sets,
)
from goalgebra.experiments.serial import accuracy
from goalgebra.translators.missions import TranslatorError
from goalgebra.translators.phrase import PhraseConfig, PhraseTranslator
from goalgebra.translators.reading import BREAK, NOT, ROLES, SKIP, load_reader, read_roles

R = {name.removeprefix("pickup_"): i for i, name in enumerate(ROLES)}


@pytest.mark.parametrize("roles, truth", [
    # "pick up the red ball"
    ([SKIP, SKIP, BREAK, R["red"], R["ball"]], "pickup_red and pickup_ball"),
    # "pick up a ball that is not red": the type, then an excluded colour
    ([BREAK, R["ball"], SKIP, SKIP, NOT, R["red"]], "pickup_ball and not pickup_red"),
    # "... neither red nor blue": everything after not is excluded
    ([BREAK, R["key"], NOT, R["red"], NOT, R["blue"]],
     "pickup_key and not pickup_red and not pickup_blue"),
    # "a red or blue key": colours listed in one phrase are a disjunction
    ([BREAK, R["red"], SKIP, R["blue"], R["key"]], "(pickup_red or pickup_blue) and pickup_key"),
    # "a green ball or a yellow box": a break starts a second phrase
    ([BREAK, R["green"], R["ball"], SKIP, BREAK, R["yellow"], R["box"]],
     "pickup_green and pickup_ball or pickup_yellow and pickup_box"),
    # "any green ball or any yellow box" with "any" skipped: a colour after a type
    ([SKIP, R["green"], R["ball"], SKIP, SKIP, R["yellow"], R["box"]],
     "pickup_green and pickup_ball or pickup_yellow and pickup_box"),
    # "anything that is not a box": a break right after not does not end the phrase
    ([SKIP, SKIP, SKIP, NOT, BREAK, R["box"]], "pickup_ball or pickup_key"),
    # "a red ball or a key": the second phrase names only a type
    ([BREAK, R["red"], R["ball"], SKIP, BREAK, R["key"]],
     "pickup_red and pickup_ball or pickup_key"),
    # "a ball that is not red or a blue key": a break after an exclusion ends it
    ([BREAK, R["ball"], SKIP, SKIP, NOT, R["red"], SKIP, BREAK, R["blue"], R["key"]],
     "pickup_ball and not pickup_red or pickup_blue and pickup_key"),
    # "a non-red box": an exclusion holds one kind, the type after it is named, not excluded
    ([BREAK, NOT, SKIP, R["red"], R["box"]], "pickup_box and not pickup_red"),
    # "an object that is not a key or a box": the break lists more of the excluded kind
    ([BREAK, SKIP, SKIP, SKIP, NOT, BREAK, R["key"], SKIP, BREAK, R["box"]], "pickup_ball"),
    # "grab a key that is yellow": a colour no type follows qualifies the noun before it
    ([SKIP, BREAK, R["key"], SKIP, SKIP, R["yellow"]], "pickup_yellow and pickup_key"),
    # "either a grey or a red key": a phrase of colours alone takes the next one's noun
    ([SKIP, BREAK, R["grey"], SKIP, BREAK, R["red"], R["key"]],
     "(pickup_grey or pickup_red) and pickup_key"),
    # ... only when a break opened it: "something red or a blue key"
    ([SKIP, SKIP, SKIP, R["red"], SKIP, BREAK, R["blue"], R["key"]],
     "pickup_red or pickup_blue and pickup_key"),
    # ... and when the next phrase names a colour too: "a red or a key"
    ([BREAK, R["red"], SKIP, BREAK, R["key"]], "pickup_red or pickup_key"),
    # "anything but a red key": a noun phrase after not is excluded whole
    ([SKIP, NOT, BREAK, R["red"], R["key"]], "not (pickup_red and pickup_key)"),
    # "a ball or box that is not a red or blue one": ... colours alone, as before
    ([BREAK, R["ball"], SKIP, R["box"], SKIP, SKIP, NOT, BREAK, R["red"], SKIP, R["blue"], SKIP],
     "(pickup_ball or pickup_box) and not (pickup_red or pickup_blue)"),
    # "not red, a key": without a break after not, a type still ends the exclusion
    ([SKIP, NOT, R["red"], SKIP, R["key"]], "pickup_key and not pickup_red"),
    # "a purple object", and a mission naming nothing (any object)
    ([BREAK, R["purple"], SKIP], "pickup_purple"),
    ([SKIP, SKIP], "pickup_box or pickup_ball or pickup_key"),
])
def test_roles_read_as_a_union_of_phrases(roles, truth):
    """Expected goal sets written by hand from the English."""
    assert equivalent(parse(read_roles(roles)), truth)


@given(st.lists(st.integers(0, len(ROLES) - 1), max_size=60))
@settings(max_examples=300, deadline=None)
def test_every_sequence_of_roles_is_a_well_formed_expression(roles):
    parse(read_roles(roles))


def test_the_extended_evaluation_set_is_fixed_held_out_and_covers_every_form():
    first, again = extended_evaluation(), extended_evaluation()
    assert first == again
    truths = {t for _, _, _, t in first}
    assert len(truths) >= 40
    assert collections.Counter(f for f, _, _, _ in first).keys() == set(EXTENDED_FORMS)
    trained = {goal_mask(t) for t in [t for t, _ in EXTENDED_TRAINING] + list(CONJUNCTIONS)}
    assert not {goal_mask(t) for t in truths} & trained
    for truth in truths:  # each goal set in every wording
        assert {w for _, w, _, t in first if t == truth} == set(EXTENDED_WORDINGS)
    for _, wording, mission, truth in first:  # the mission grammar, an independent reader
        if wording != "any":
            text = mission.replace("grab ", "pick up ", 1)
            assert equivalent(parse_mission(text), truth), mission
    assert ("object / any", "any", "pick up any key", "pickup_key") in first
    assert any(m == "pick up anything that is not a key" for _, _, m, _ in first)


@pytest.fixture(scope="module")
def tiny(tokenizer):
    """A phrase translator on a tiny random BERT with MiniLM's vocabulary."""
    from transformers import BertConfig, BertModel

    torch.manual_seed(0)
    bert = BertModel(BertConfig(vocab_size=tokenizer.vocab_size, hidden_size=32,
                                num_hidden_layers=1, num_attention_heads=2,
                                intermediate_size=64), add_pooling_layer=False)
    return PhraseTranslator(bert, tokenizer, PhraseConfig(init="random"))


def test_the_context_head_adds_a_linear_read_of_each_words_contextual_state(tiny, tokenizer,
                                                                             tmp_path):
    """``context_gain``: role scores plus gain x W (the word's last encoder state between [CLS]
    and [SEP], at unit length), W zero at first, trained with the lexicon while the encoder
    stays frozen; the expected scores are computed here from the BERT directly, and the
    translator loaded for reading (numpy: ``reading.MiniLMStates``) reads alike."""
    from goalgebra.translators.models import save_translator

    bert = tiny.model.encoder
    tr = PhraseTranslator(bert, tokenizer, PhraseConfig(init="random", context_gain=2.0))
    mission = "pick up a key, just not a red one"
    torch.testing.assert_close(tr.role_log_probs(mission), tiny.role_log_probs(mission))
    torch.manual_seed(1)
    with torch.no_grad():
        tr.model.context_head.weight.normal_()
    ids = tokenizer(mission, add_special_tokens=False)["input_ids"]
    with torch.no_grad():
        states = bert(input_ids=torch.tensor([[tokenizer.cls_token_id, *ids,
                                               tokenizer.sep_token_id]])).last_hidden_state
        unit = states[0, 1:-1] / states[0, 1:-1].norm(dim=-1, keepdim=True)
        expected = tiny.model(torch.tensor(ids)) + 2.0 * unit @ tr.model.context_head.weight.T
        torch.testing.assert_close(tr.model(torch.tensor(ids)), expected)
    comma = tokenizer.convert_tokens_to_ids(",")
    elsewhere = "please, pick up a key"
    at = [tr.context(m).tolist().index(comma) for m in (mission, elsewhere)]
    rows = [tr.role_log_probs(m)[t, NOT:] for m, t in zip((mission, elsewhere), at, strict=True)]
    assert (rows[0] - rows[1]).abs().max() > 0.5  # one word, two contexts, two readings
    trainable = tr.trainable("encoder")
    assert any(p is tr.model.context_head.weight for p in trainable)
    assert not any(p is q for p in trainable for q in bert.parameters())
    kept = tr.model.states(torch.tensor(ids))  # frozen now: kept per mission
    assert tr.model.states(torch.tensor(ids)) is kept
    before = {k: v.clone() for k, v in tr.model.state_dict().items()}
    tr.model.load_state_dict({k: v + 0.1 if k.startswith("encoder.") else v
                              for k, v in before.items()})
    assert not torch.allclose(tr.model.states(torch.tensor(ids)), kept)
    tr.model.load_state_dict(before)  # the fixture's BERT, as it was
    torch.testing.assert_close(tr.model.states(torch.tensor(ids)), kept)
    folder = str(tmp_path / "context")
    save_translator(tr, folder, history=[])
    reader = load_reader(folder)
    np.testing.assert_allclose(reader.role_probs(mission), tr.role_probs(mission), atol=1e-6)
    assert reader.role_probs(mission) is reader.role_probs(mission)  # kept per mission
    reader.states.layers -= 1  # one layer short: the states, and so the roles, move
    reader.read.clear()
    assert np.abs(reader.role_probs(mission) - tr.role_probs(mission)).max() > 1e-3


@given(st.lists(st.sampled_from(["pick", "up", "a", "the", "red", "ball", "not", "or", "any",
                                 "neither", "nor", "key", "object", "that", "is", "grey",
                                 "violet", ","]), min_size=1, max_size=20))
@settings(max_examples=40, deadline=None)
def test_a_tiny_translator_never_emits_an_ill_formed_expression(tiny, words):
    mission = " ".join(words)
    seqs, logp, _ = tiny.sample_scored(mission, 4, generator=torch.Generator().manual_seed(0))
    for seq in seqs:
        parse(tiny.to_text(seq))
    torch.testing.assert_close(logp, tiny.log_prob(mission, seqs)[0])


@pytest.mark.parametrize("mission, message", [
    ("pick up the chartreuse ball", "unknown word 'chartreuse'"),
    ("", "empty mission"),
    ("pick up the red ball " * 2500, "mission too long"),
    ("pick up the \udcff ball", "not valid UTF-8"),
])
def test_missions_it_cannot_read_are_refused_in_one_line(tiny, mission, message):
    with pytest.raises(TranslatorError, match=message) as error:
        tiny.check_readable(mission)
    assert "\n" not in str(error.value) and len(str(error.value)) < 300


def test_a_mission_read_without_confidence_is_refused(encoder):
    """Pretrained, untrained: "orange" lies about as near yellow as purple and red, so fewer
    than half the sampled readings agree; "green" is its own word."""
    tr = PhraseTranslator(*encoder, PhraseConfig(min_confidence=0.5))
    tr.trained_words = None  # the agreement rule alone (untrained words: the next test)
    assert tr.confidence("pick up the orange ball") < 0.5
    with pytest.raises(TranslatorError, match="read 'orange' in 'pick up the orange ball' "
                       "confidently"):
        tr.check_readable("pick up the orange ball")
    assert tr.confidence("pick up the green box") > 0.8
    tr.check_readable("pick up the green box")
    assert tr.translate("pick up the violet ball")[0] == "pickup_purple and pickup_ball"


def test_a_word_no_training_mission_held_is_trusted_only_where_the_reading_cannot_turn_on_it(
        encoder):
    """Words trained on are kept (``note_trained``); a mission is refused when a word outside
    them has a role that would change the goal set read, with at least ``untrained_doubt`` of
    probability. By hand, from the grammar of ``read_roles``: a word after the last noun
    ("please" at the end) changes nothing in any role (``not`` excludes nothing after it, a
    ``break`` opens an empty phrase), so its doubt is 0 and the mission is read; the same
    word first can be ``not`` and exclude the red ball, so it is refused, naming it."""
    tr = PhraseTranslator(*encoder, PhraseConfig(untrained_doubt=1e-3))
    assert tr.trained_words == set()
    for mission in ("pick up the red ball", "pick up a ball that is not red"):
        tr.note_trained(mission)
    assert tr.trained_words == set(tr.context("pick up the red ball a that is not").tolist())
    tr.check_readable("pick up the red ball")
    tr.check_readable("pick up a blue ball that is not red")  # blue: its own word, p ~ 1
    assert tr.doubts("pick up the red ball please")[-1] == 0
    tr.check_readable("pick up the red ball please")
    assert tr.doubts("please pick up the red ball")[0] > 1e-3
    with pytest.raises(TranslatorError, match="cannot read 'please' in 'please pick up the "
                       "red ball': no mission it was trained on held that word"):
        tr.check_readable("please pick up the red ball")
    tr.trained_words = None  # a translator saved before words were kept: the check is off
    tr.check_readable("please pick up the red ball")


@pytest.mark.parametrize("mission, refused", [
    ("pick up the red ball and the blue key", "'and' in 'pick up the red ball and the blue"),
    ("pick up a red ball and a key", "'and'"),
    ("get the green box & a ball", "'&'"),
    ("go and get the blue ball", None),  # "and" between verbs
    ("pick up a ball that is red and not blue", None),  # within one phrase
    ("pick up a red and blue ball", None),  # "and" between colours of one noun
    ("pick up a key and a key", None),  # one object asked for twice
])
def test_and_between_two_noun_phrases_is_refused_not_read_as_or(encoder, mission, refused):
    """One mission picks up one object, so "A and B" of two objects has no reading; the union
    of phrases would act on either (found by hand: "the red ball and the blue key" acted on at
    p 0.34 as red ball or blue key). Which missions ask for two objects: by hand."""
    tr = PhraseTranslator(*encoder, PhraseConfig(min_confidence=0))
    tr.trained_words = None
    if refused is None:
        tr.check_readable(mission)
        return
    with pytest.raises(TranslatorError, match="asks for two objects") as error:
        tr.check_readable(mission)
    assert refused in str(error.value) and "\n" not in str(error.value)


def test_solved_can_ask_for_a_confident_reading(encoder):
    """With ``solved_confidence`` a task already read right is trained until 90% of sampled
    readings agree; the words it learns to skip carry to the next mission (0 steps)."""
    from goalgebra.translators.finetune import FinetuneConfig, finetune, make_optimizer
    from goalgebra.values.exact import ExactValues

    torch.manual_seed(0)
    tr = PhraseTranslator(*encoder, PhraseConfig())
    mission, truth = "pick up any ball that is not red", "pickup_ball and not pickup_red"
    assert equivalent(parse(tr.translate(mission)[0]), truth)
    assert tr.confidence(mission) < 0.9
    config = FinetuneConfig(solved_confidence=0.9, seed=0)
    optimizer = make_optimizer(tr, config)
    result = finetune(tr, optimizer, mission, truth, ExactValues(), config, log=lambda _: None)
    assert result["solved"] and result["steps"] > 0 and tr.confidence(mission) >= 0.9
    result = finetune(tr, optimizer, "pick up any key that is not blue",
                      "pickup_key and not pickup_blue", ExactValues(), config,
                      log=lambda _: None)
    assert result["solved"] and result["steps"] == 0


def test_fine_tuning_teaches_a_word_it_misread(encoder):
    """"except" starts closer to nothing than to "not": fine-tuning on one mission with logic
    feedback teaches it, and the lesson carries to a mission not trained on."""
    from goalgebra.translators.finetune import FinetuneConfig, finetune, make_optimizer
    from goalgebra.values.exact import ExactValues

    torch.manual_seed(0)
    tr = PhraseTranslator(*encoder, PhraseConfig())
    mission, truth = "pick up a ball except red", "pickup_ball and not pickup_red"
    other, other_truth = "pick up a key except blue", "pickup_key and not pickup_blue"
    assert not equivalent(parse(tr.translate(mission)[0]), truth)
    assert not equivalent(parse(tr.translate(other)[0]), other_truth)
    config = FinetuneConfig(max_steps=150, seed=0)
    result = finetune(tr, make_optimizer(tr, config), mission, truth, ExactValues(), config,
                      log=lambda _: None)
    assert result["solved"] and result["steps"] > 0
    assert equivalent(parse(tr.translate(other)[0]), other_truth)
    missions, truths = reading_sets()["zero_shot"]  # and nothing else was unlearned
    assert all(accuracy(tr, missions, truths))


@pytest.mark.slow
def test_follow_reads_the_whole_language_and_refuses_what_it_cannot_read(encoder, tmp_path):
    from goalgebra.translators.models import load_translator, save_translator
    from tests.conftest import cli, one_line_error

    folder = str(tmp_path / "phrase")
    tr = PhraseTranslator(*encoder, PhraseConfig(min_confidence=0.5))
    tr.note_trained("pick up any ball that is not red")
    save_translator(tr, folder, history=[])
    assert load_translator(folder)[0].trained_words == tr.trained_words
    assert load_translator(folder)[0].translate("pick up a red or blue key")[0] == \
        "(pickup_red or pickup_blue) and pickup_key"
    result = cli("follow", "pick up any ball that is not red", "--model", folder,
                 "--distractors", "4", "--seed", "3")
    assert result.returncode == 0, result.stderr
    assert "expression: pickup_ball and not pickup_red" in result.stdout
    assert "result:     success" in result.stdout
    for mission, message in [("pick up the chartreuse ball", "unknown word 'chartreuse'"),
                             ("pick up the orange ball", "read 'orange' in"),  # < 50% agree
                             ("pick up the red ball " * 2500, "mission too long"),
                             ("", "empty mission")]:
        one_line_error(cli("follow", mission, "--model", folder), message)


def test_a_word_reads_only_as_the_primitives_its_embedding_is_near(encoder):
    """"nor" cannot stand in for "yellow" (a swap that reads the same goal set in "neither grey
    nor yellow" and would unlearn "yellow" everywhere else); "violet" can be purple."""
    tr = PhraseTranslator(*encoder, PhraseConfig())
    words = tr.tokenizer.tokenize("pick up a box that is neither grey nor yellow violet")
    logp = tr.role_log_probs("pick up a box that is neither grey nor yellow violet")
    yellow, purple = ROLES.index("pickup_yellow"), ROLES.index("pickup_purple")
    assert logp[words.index("nor"), yellow] == float("-inf")
    assert logp[words.index("yellow"), yellow] > -1
    assert logp[words.index("violet"), purple] > float("-inf")
    assert torch.isfinite(logp[:, SKIP]).all() and torch.isfinite(logp[:, NOT]).all()


def test_fine_tuning_learns_the_reading_that_negates_with_fewest_words(encoder):
    """"a ball that is not red" reads the same with "is" as ``not`` as without, so logic
    feedback alone rewards both; the reward taken off each word read as ``not`` (``not_cost``)
    makes the reading that negates with "not" alone the one learned, and "a ball that is red"
    then is not read as an exclusion. Four seeds, with and without the cost."""
    from goalgebra.translators.finetune import FinetuneConfig, finetune, make_optimizer
    from goalgebra.translators.phrase import NOT
    from goalgebra.values.exact import ExactValues

    tasks = [("pick up a ball that is not red", "pickup_ball and not pickup_red"),
             ("pick up a box that is neither grey nor yellow",
              "pickup_box and not (pickup_grey or pickup_yellow)")]
    p_is_not = {}
    for cost in (0.0, 0.02):
        for seed in range(4):
            torch.manual_seed(seed)
            tr = PhraseTranslator(*encoder, PhraseConfig(not_cost=cost))
            assert tr.reading_cost([NOT, 0, NOT, NOT]) == pytest.approx(3 * cost)
            config = FinetuneConfig(solved_confidence=0.9, seed=seed)
            optimizer = make_optimizer(tr, config)
            for mission, truth in tasks:
                assert finetune(tr, optimizer, mission, truth, ExactValues(), config,
                                log=lambda _: None)["solved"]
            is_word = tr.tokenizer.tokenize("pick up a ball that is red").index("is")
            with torch.no_grad():
                p_is_not[cost, seed] = float(tr.role_log_probs("pick up a ball that is red")
                                             [is_word, NOT].exp())
    with_cost = [p_is_not[0.02, s] for s in range(4)]
    without = [p_is_not[0.0, s] for s in range(4)]
    assert max(with_cost) < 0.3 and sum(with_cost) < sum(without) - 0.6, p_is_not


def test_the_paraphrases_trained_on_are_held_out_of_the_evaluation_and_readable():
    """Their goal sets are none of ``extended_evaluation``'s; each names exactly the colours
    and types of its task (written by hand); and some reading of its words' roles gives its
    task: articles break or are skipped, other words not named for a primitive read as not or
    are skipped (all such readings tried)."""
    import itertools

    held_out = {goal_mask(t) for *_, t in extended_evaluation()}
    primitive = {p.removeprefix("pickup_"): ROLES.index(p) for p in PRIMITIVES}
    assert len(PARAPHRASE_TRAINING) == 18
    for mission, task in PARAPHRASE_TRAINING:
        assert goal_mask(task) not in held_out, mission
        words = mission_words(mission)
        assert {w for w in words if w in primitive} == \
            {w.removeprefix("pickup_") for w in task.replace("(", " ").replace(")", " ").split()
             if w.startswith("pickup_")}, mission
        options = [[primitive[w]] if w in primitive else [BREAK, SKIP]
                   if w in ("a", "an", "the") else [NOT, SKIP] for w in words]
        assert any(goal_mask(read_roles(list(r))) == goal_mask(task)
                   for r in itertools.product(*options)), mission
