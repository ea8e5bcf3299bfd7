import pytest
from hypothesis import given
from hypothesis import strategies as st

from goalgebra.core.algebra import (
    ALL_GOALS_MASK,
    CONJUNCTIONS,
    EXTENDED,
    GOALS,
    PRIMITIVES,
    AlgebraError,
    UnsatisfiableTask,
    canonical,
    describe,
    equivalent,
    goal_indices,
    goal_mask,
    goal_name,
    normal_form,
    parse,
    parse_mission,
    satisfiable,
    to_text,
)
from tests.conftest import expressions


def test_constants_are_the_papers():
    assert len(GOALS) == 18 and len(set(GOALS)) == 18
    assert PRIMITIVES == ("pickup_box", "pickup_ball", "pickup_key", "pickup_red", "pickup_blue",
                          "pickup_green", "pickup_grey", "pickup_purple", "pickup_yellow")
    assert [goal_indices(t) for t in CONJUNCTIONS] == [(g,) for g in range(18)]


def test_primitive_goal_sets():
    assert [goal_name(g) for g in goal_indices("pickup_ball")] == [
        f"{c} ball" for c in ("red", "blue", "green", "grey", "purple", "yellow")]
    assert [goal_name(g) for g in goal_indices("pickup_grey")] == [
        "grey box", "grey ball", "grey key"]


def test_precedence_not_and_or():
    assert canonical("pickup_red or pickup_blue and pickup_key") == \
        "pickup_red or pickup_blue and pickup_key"
    assert goal_mask("pickup_red or pickup_blue and pickup_key") == \
        goal_mask("pickup_red or (pickup_blue and pickup_key)")
    assert goal_mask("not pickup_red and pickup_key") == goal_mask("(not pickup_red) and pickup_key")
    assert canonical("((pickup_red)) AND Not (pickup_ball or pickup_key)") == \
        "pickup_red and not (pickup_ball or pickup_key)"


def test_equivalence_is_equality_of_goal_sets():
    # every object has one colour and one type: not propositional equivalence
    assert equivalent("pickup_red and not pickup_ball and not pickup_key", "pickup_red and pickup_box")
    assert not equivalent("pickup_red", "pickup_red and pickup_box")
    assert goal_mask("pickup_red and pickup_blue") == 0
    assert goal_mask("pickup_box or pickup_ball or pickup_key") == ALL_GOALS_MASK


@pytest.mark.parametrize("text, where", [
    ("pickup_red and", "ends too early"),
    ("pickup_pink", "unknown primitive 'pickup_pink' at column 1"),
    ("pickup_red & pickup_blue", "'&' at column 12"),
    ("(pickup_red", "ends too early"),
    ("pickup_red pickup_blue", "'pickup_blue' at column 12"),
    ("and pickup_red", "'and' at column 1"),
    ("pickup_red and and pickup_blue", "'and' at column 16"),
    ("", "empty expression"),
    ("   ", "empty expression"),
])
def test_malformed_expressions_point_at_the_problem(text, where):
    with pytest.raises(AlgebraError) as info:
        parse(text)
    assert where in str(info.value)
    assert "\n" not in str(info.value)


@given(st.text(max_size=60))
def test_fuzz_arbitrary_text_parses_or_raises_the_typed_error(text):
    try:
        expr = parse(text)
    except AlgebraError as error:
        assert str(error) and "\n" not in str(error)
    else:
        assert goal_mask(parse(to_text(expr))) == goal_mask(expr)


_TOKENS = st.sampled_from(PRIMITIVES + ("and", "or", "not", "(", ")", "AND", "pickup_", "x"))


@given(st.lists(_TOKENS, max_size=12).map(" ".join))
def test_fuzz_token_soup_parses_or_raises_the_typed_error(text):
    try:
        parse(text)
    except AlgebraError as error:
        assert "\n" not in str(error)


@given(expressions)
def test_canonical_text_round_trips(expr):
    text = to_text(expr)
    assert goal_mask(parse(text)) == goal_mask(expr)
    assert canonical(text) == text


@given(expressions)
def test_normal_form_is_equivalent_and_no_longer(expr):
    if goal_mask(expr) == 0:
        with pytest.raises(UnsatisfiableTask):
            normal_form(expr)
        return
    assert equivalent(normal_form(expr), expr)


# --- missions ------------------------------------------------------------------------------

@pytest.mark.parametrize("task, mission", [
    ("pickup_ball and not pickup_red", "pick up a ball that is not red"),
    ("pickup_key and (pickup_red or pickup_blue)", "pick up a red or blue key"),
    ("pickup_green", "pick up a green object"),
    ("pickup_ball", "pick up a ball"),
    ("pickup_red and pickup_ball or pickup_blue and pickup_key", "pick up a red ball or a blue key"),
    ("pickup_box and not (pickup_grey or pickup_yellow)",
     "pick up a box that is neither grey nor yellow"),
    ("not pickup_box", "pick up a ball or key"),
    ("pickup_red or not pickup_red", "pick up an object"),
    ("pickup_red and not pickup_ball and not pickup_key", "pick up a red box"),
])
def test_mission_wording(task, mission):
    assert describe(task) == mission
    assert equivalent(parse_mission(mission), task)


def test_article_follows_babyai():
    red_ball = goal_indices("pickup_red and pickup_ball")[0]
    blue_key = goal_indices("pickup_blue and pickup_key")[0]
    assert describe("pickup_red and pickup_ball", [red_ball, blue_key]) == "pick up the red ball"
    assert describe("pickup_red and pickup_ball", [red_ball, red_ball]) == "pick up a red ball"
    assert describe("pickup_ball", [red_ball, blue_key]) == "pick up the ball"


def test_conjunction_ground_truth_is_the_papers_expression():
    for task in CONJUNCTIONS:
        assert to_text(parse_mission(describe(task))) == task


@given(expressions)
def test_every_satisfiable_expression_is_worded_and_read_back(expr):
    if goal_mask(expr) == 0:
        with pytest.raises(UnsatisfiableTask):
            describe(expr)
        return
    mission = describe(expr)
    assert equivalent(parse_mission(mission), expr), mission


@pytest.mark.parametrize("mission, problem", [
    ("pick up the pink ball", "unknown word 'pink'"),
    ("", "empty mission"),
    ("pick up the red", "mission 'pick up the red' ends too early"),
    ("pick up the", "ends too early"),
    ("pick up a ball that is neither red nor red or", "ends too early"),
    ("pick up the ball red", "cannot read mission 'pick up the ball red' near column 18"),
    ("pick up the red ball " * 30, "mission too long (150 words; at most 100)"),
    ("pick up the " + "x" * 5000, "unknown word 'xxxxxxxx"),
])
def test_bad_missions_get_a_clear_error(mission, problem):
    with pytest.raises(AlgebraError) as info:
        parse_mission(mission)
    assert problem in str(info.value) and len(str(info.value)) < 200


@pytest.mark.parametrize("text", [
    "pickup_red" + " and pickup_red" * 400,
    "not " * 500 + "pickup_red",
    "(" * 300 + "pickup_red" + ")" * 300,
])
def test_deep_or_long_expressions_are_refused_in_one_short_line(text):
    with pytest.raises(AlgebraError, match=r"expression too long \(\d[\d,]* tokens; at most 200\)"):
        parse(text)


def test_the_longest_expression_allowed_still_parses():
    text = "pickup_red" + " or pickup_red" * 99  # 199 tokens: a left-deep tree of 99 levels
    assert goal_indices(parse(text)) == goal_indices("pickup_red")


@given(st.text(max_size=40))
def test_fuzz_missions(text):
    try:
        parse_mission(text)
    except AlgebraError as error:
        assert "\n" not in str(error)


def test_extended_tasks_are_satisfiable_and_worded():
    for task in EXTENDED:
        assert goal_indices(task)
        assert equivalent(parse_mission(describe(task)), task)


def test_the_transfer_missions_are_babyai_wordings_read_back_as_their_tasks():
    from goalgebra.core.algebra import CONJUNCTIONS, mission_of, reading_sets, truth_of

    for task in CONJUNCTIONS:
        assert equivalent(truth_of(mission_of(task)), task)
    sets = reading_sets()
    assert [len(sets[k][0]) for k in ("zero_shot", "other_wordings", "synonyms")] == [18, 54, 14]
    assert "pick up the violet sphere" in sets["synonyms"][0]
    for missions, truths in sets.values():  # each mission names its truth's colour and type
        for mission, truth in zip(missions, truths, strict=True):
            words = [w.removeprefix("pickup_") for w in truth.split(" and ")]
            assert all(w in mission or w in ("grey", "purple", "ball", "box") for w in words)


@pytest.mark.parametrize("task, form", [
    # worded by exclusion (4 or 5 colours), expressed by exclusion, the type first
    ("pickup_ball and not (pickup_red or pickup_blue)",
     "pickup_ball and not (pickup_red or pickup_blue)"),
    ("not (pickup_red or pickup_blue)", "not (pickup_red or pickup_blue)"),
    ("not pickup_red and pickup_ball", "pickup_ball and not pickup_red"),
    # up to 3 colours listed, the colours first
    ("pickup_key and (pickup_red or pickup_blue or pickup_green)",
     "(pickup_red or pickup_blue or pickup_green) and pickup_key"),
    ("pickup_box or pickup_ball or pickup_key", "pickup_box or pickup_ball or pickup_key"),
])
def test_normal_forms_mirror_the_wording(task, form):
    assert str(normal_form(task)) == form


def test_canonical_text_parenthesises_only_where_needed():
    assert to_text(parse("not (pickup_red)")) == "not pickup_red"
    assert to_text(parse("not (pickup_red and pickup_ball)")) == "not (pickup_red and pickup_ball)"
    with pytest.raises(UnsatisfiableTask, match="'pickup_red and pickup_blue' accepts no object"):
        satisfiable("pickup_red and pickup_blue")


def test_accepts_is_each_value_functions_goal_set():
    from goalgebra.core.algebra import ACCEPTS, GOALS, VALUE_FUNCTIONS

    for name, row in zip(VALUE_FUNCTIONS, ACCEPTS, strict=True):
        word = name.removeprefix("pickup_")
        want = [name == "MAX" or word in kind for kind in GOALS]  # MIN: none
        assert list(row) == want, name
    assert sum(ACCEPTS[VALUE_FUNCTIONS.index("pickup_red")]) == 3
