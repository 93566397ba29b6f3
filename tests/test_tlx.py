"""NASA-TLX: scales and anchors, pairwise weights, scores, form validation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from station import tlx
from station.errors import StationError
from station.tlx import (
    ALL_PAIRS,
    SCALE_INFO,
    SCALES,
    TlxError,
    TlxPairsForm,
    TlxRatingsForm,
    parse_ratings,
    presentation_order,
    raw_score,
    weighted_score,
    weights,
)


def test_six_scales_with_official_titles_and_anchors() -> None:
    assert SCALES == ("mental", "physical", "temporal", "performance", "effort", "frustration")
    assert [SCALE_INFO[s].title for s in SCALES] == [
        "Mental Demand", "Physical Demand", "Temporal Demand", "Performance", "Effort", "Frustration"]
    for s in SCALES:
        assert SCALE_INFO[s].question.endswith("?") and SCALE_INFO[s].definition
    assert all(SCALE_INFO[s].anchors == ("Very Low", "Very High") for s in SCALES if s != "performance")


def test_performance_is_good_at_zero_and_not_reversed() -> None:
    info = SCALE_INFO["performance"]
    assert info.anchors == ("Perfect", "Failure")
    assert info.endpoints == ("Good", "Poor")
    ratings = {s: 0 for s in SCALES} | {"performance": 100}
    assert raw_score(ratings) == pytest.approx(100 / 6)  # 100 counts as high workload, as given


def test_fifteen_unordered_pairs() -> None:
    assert len(ALL_PAIRS) == 15
    assert len({frozenset(p) for p in ALL_PAIRS}) == 15
    assert all(a != b for a, b in ALL_PAIRS)


def test_presentation_order_is_random_complete_and_seeded() -> None:
    a = presentation_order(np.random.default_rng(3))
    b = presentation_order(np.random.default_rng(3))
    c = presentation_order(np.random.default_rng(4))
    assert a == b and a != c
    assert {frozenset(p) for p in a} == {frozenset(p) for p in ALL_PAIRS}
    flipped = sum(p not in ALL_PAIRS for p in a)
    assert 0 < flipped < 15  # both left/right orders occur


def test_weighted_score_by_hand() -> None:
    ratings = {"mental": 70, "physical": 40, "temporal": 55, "performance": 20, "effort": 65, "frustration": 30}
    # mental beats everyone (5), effort beats all but mental (4), temporal 3, physical 2,
    # frustration 1, performance 0
    rank = ["mental", "effort", "temporal", "physical", "frustration", "performance"]
    choices = [(a, b, min(a, b, key=rank.index)) for b, a in ALL_PAIRS]  # shown right-to-left
    w = weights(choices)
    assert w == {"mental": 5, "physical": 2, "temporal": 3, "performance": 0, "effort": 4, "frustration": 1}
    expected = (5 * 70 + 2 * 40 + 3 * 55 + 0 * 20 + 4 * 65 + 1 * 30) / 15
    assert weighted_score(ratings, w) == pytest.approx(expected) == pytest.approx(59.0)
    assert raw_score(ratings) == pytest.approx(280 / 6)
    result = tlx.score(ratings, w)
    assert result.weighted_score == pytest.approx(59.0) and result.raw_score == pytest.approx(280 / 6)
    assert tlx.score(ratings).weighted_score is None


@settings(max_examples=200, deadline=None)
@given(picks=st.lists(st.booleans(), min_size=15, max_size=15),
       flips=st.lists(st.booleans(), min_size=15, max_size=15),
       order=st.permutations(list(range(15))),
       ratings=st.lists(st.integers(0, 20).map(lambda k: 5 * k), min_size=6, max_size=6))
def test_weights_property(picks, flips, order, ratings) -> None:
    choices = []
    for i in order:
        a, b = ALL_PAIRS[i]
        shown = (b, a) if flips[i] else (a, b)
        choices.append((*shown, a if picks[i] else b))
    w = weights(choices)
    assert sum(w.values()) == 15
    assert all(0 <= v <= 5 for v in w.values())
    for s in SCALES:  # a scale's weight is the pairs it won
        assert w[s] == sum(1 for i, (a, b) in enumerate(ALL_PAIRS) if (a if picks[i] else b) == s)
    r = dict(zip(SCALES, ratings))
    ws = weighted_score(r, w)
    assert min(ratings) - 1e-9 <= ws <= max(ratings) + 1e-9
    assert ws == pytest.approx(sum(w[s] * r[s] for s in SCALES) / 15)


def _complete_choices() -> list[tuple[str, str, str]]:
    return [(a, b, a) for a, b in ALL_PAIRS]


@pytest.mark.parametrize("mutate,match", [
    (lambda c: c[:-1], "1 of the 15 pairs not answered: effort/frustration"),
    (lambda c: c + [c[0]], "already answered"),
    (lambda c: c[:-1] + [("frustration", "effort", "effort")] + [("effort", "frustration", "effort")],
     "already answered"),
    (lambda c: [("mental", "physical", "effort")] + c[1:], "chosen 'effort' is not one of 'mental' and 'physical'"),
    (lambda c: [("mental", "mental", "mental")] + c[1:], "compares 'mental' with itself"),
    (lambda c: [("mental", "boredom", "mental")] + c[1:], "unknown scale 'boredom'"),
    (lambda c: [("mental", "physical")] + c[1:], "must be \\(scale_a, scale_b, chosen\\)"),
])
def test_bad_pair_choices_are_rejected(mutate, match) -> None:
    with pytest.raises(TlxError, match=match):
        weights(mutate(_complete_choices()))


def test_tlx_error_is_a_station_error() -> None:
    assert issubclass(TlxError, StationError)


def test_pairs_form_keeps_every_choice_and_gives_weights() -> None:
    rows = [{"scale_a": b, "scale_b": a, "chosen": b} for a, b in ALL_PAIRS]
    form = TlxPairsForm.model_validate({"choices": rows})
    assert len(form.pair_choices()) == 15
    assert form.pair_choices()[0] == ("physical", "mental", "physical")
    assert form.weights() == {"mental": 0, "physical": 1, "temporal": 2, "performance": 3, "effort": 4,
                              "frustration": 5}
    with pytest.raises(ValueError, match="not answered"):
        TlxPairsForm.model_validate({"choices": rows[:14]})


def test_ratings_form_accepts_a_complete_form() -> None:
    data = {"mental": 0, "physical": 5, "temporal": 50, "performance": 100, "effort": 95, "frustration": 45}
    assert parse_ratings(data) == data
    assert list(TlxRatingsForm.model_validate(data).ratings()) == list(SCALES)


def test_unmoved_sliders_are_unanswered_and_named() -> None:
    data = {"mental": 50, "physical": None, "temporal": 50, "performance": 50, "effort": None, "frustration": 50}
    with pytest.raises(TlxError, match="not answered yet: physical, effort"):
        parse_ratings(data)
    with pytest.raises(TlxError, match="not answered yet: mental, physical, temporal, performance, effort, frustration"):
        parse_ratings({})


@pytest.mark.parametrize("field,value,match", [
    ("mental", 52, "mental: must be a multiple of 5"),
    ("effort", 105, "effort: must be in 0..100 \\(got 105\\)"),
    ("effort", -5, "effort: must be in 0..100 \\(got -5\\)"),
    ("temporal", 50.0, "temporal: must be an integer"),
    ("temporal", "50", "temporal: must be an integer"),
    ("physical", True, "physical: must be an integer"),
])
def test_bad_ratings_are_rejected(field, value, match) -> None:
    data = {s: 50 for s in SCALES} | {field: value}
    with pytest.raises(TlxError, match=match):
        parse_ratings(data)


def test_rating_step_follows_the_protocol() -> None:
    data = {s: 50 for s in SCALES} | {"mental": 55}
    with pytest.raises(TlxError, match="multiple of 10"):
        parse_ratings(data, step=10)
    assert parse_ratings(data, step=5)["mental"] == 55


def test_unknown_form_field_is_rejected() -> None:
    with pytest.raises(TlxError, match="boredom: unknown field"):
        parse_ratings({s: 50 for s in SCALES} | {"boredom": 10})


def test_scores_validate_their_inputs() -> None:
    full = {s: 50 for s in SCALES}
    with pytest.raises(TlxError, match="missing ratings: frustration"):
        raw_score({s: 50 for s in SCALES[:5]})
    with pytest.raises(TlxError, match="must be in 0..100"):
        raw_score(full | {"mental": 101})
    with pytest.raises(TlxError, match="sum to 15"):
        weighted_score(full, {s: 2 for s in SCALES})
    with pytest.raises(TlxError, match="integer 0..5"):
        weighted_score(full, {s: 0 for s in SCALES} | {"mental": 6, "effort": 9})
