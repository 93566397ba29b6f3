"""Fuzzing NASA-TLX submissions: no crash, a clear TlxError/StationError, nothing stored.

Generated forms cover out-of-range, missing, extra, unanswered (None), non-numeric and
wrongly typed ratings, containers that are not mappings at all, and pairwise comparisons
that are incomplete, duplicated, self-compared, wrongly chosen or of the wrong shape. Each
case is checked against an independent oracle of the TLX rules (``_valid_ratings``,
``_valid_pairs``):

* ``station.tlx.parse_ratings`` / ``check_choices`` / ``weights`` return for valid input
  and raise only TlxError otherwise; the pydantic forms raise only ValidationError;
* ``SessionEngine.submit_tlx`` on a session whose TLX is due raises a StationError for
  every invalid case and leaves the database exactly as it was (tlx, tlx_pairs, events,
  sessions); valid cases are run inside a transaction that is rolled back;
* the live controller's ``tlx_ratings`` / ``tlx_pairs`` commands answer garbage with a
  message that is not an internal error, and store nothing.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from station.errors import StationError
from station.protocol.load import load_protocol
from station.session.engine import SessionEngine
from station.session.commands import Resume, TlxPairs, TlxRatings
from station.session.controller import StationController
from station.store.db import Store
from store_fixtures import make_samples, make_trial_row, raw_connection
from station.tlx import (ALL_PAIRS, SCALES, TlxError, TlxPairsForm, TlxRatingsForm,
                         check_choices, parse_ratings, weights)

SETTINGS = dict(deadline=None, database=None, suppress_health_check=list(HealthCheck))

_junk = (st.none() | st.booleans() | st.text(max_size=6) | st.binary(max_size=4)
         | st.floats(allow_nan=True, allow_infinity=True) | st.lists(st.integers(), max_size=2)
         | st.dictionaries(st.text(max_size=3), st.integers(), max_size=2)
         | st.integers(-10**20, 10**20))
RATING = (st.sampled_from(range(0, 101, 5)) | st.integers(-20, 120) | _junk
          | st.sampled_from([50.0, 47.5, -0.0, math.nan, "50", True, None]))
KEYS = st.sampled_from(SCALES) | st.text(max_size=8) | st.sampled_from(["Mental", " mental"])
RATINGS = (st.fixed_dictionaries({s: RATING for s in SCALES})
           | st.dictionaries(KEYS, RATING, max_size=8)
           | st.fixed_dictionaries({s: st.sampled_from(range(0, 101, 5)) for s in SCALES})
           | _junk | st.lists(st.tuples(st.sampled_from(SCALES), st.integers()), max_size=6))


def _valid_ratings(r) -> bool:
    """The rules: exactly the six scales, each an int (not bool) in 0..100 in steps of 5."""
    return (isinstance(r, Mapping) and set(r) == set(SCALES) and all(
        type(r[s]) is int and 0 <= r[s] <= 100 and r[s] % 5 == 0 for s in SCALES))


@st.composite
def pair_sets(draw):
    """Mostly a complete answered set with a few edits; sometimes junk."""
    if draw(st.integers(0, 9)) == 0:
        return draw(_junk)
    items: list = []
    for a, b in draw(st.permutations(ALL_PAIRS)):
        if draw(st.booleans()):
            a, b = b, a
        items.append([a, b, draw(st.sampled_from([a, b]))])
    for _ in range(draw(st.integers(0, 3))):
        op = draw(st.integers(0, 7))
        lists = [i for i, item in enumerate(items) if isinstance(item, list) and len(item) == 3]
        if not lists:
            break
        k = draw(st.sampled_from(lists))
        if op == 0:
            del items[k]
        elif op == 1:
            items.append(list(items[k]))
        elif op == 2:
            items[k][2] = draw(st.sampled_from(SCALES) | st.text(max_size=5))
        elif op == 3:
            items[k][draw(st.integers(0, 1))] = draw(st.sampled_from(SCALES) | _junk)
        elif op == 4:
            items[k] = draw(_junk)
        elif op == 5:
            items[k] = items[k][: draw(st.integers(0, 2))]
        elif op == 6:
            items[k] = items[k] + [draw(st.sampled_from(SCALES))]
        else:
            items[k][0] = items[k][1]
    shape = draw(st.sampled_from(["list", "tuple", "dict"]))
    if shape == "tuple":
        return [tuple(i) if isinstance(i, list) else i for i in items]
    if shape == "dict":
        return [dict(zip(("scale_a", "scale_b", "chosen"), i)) if isinstance(i, list)
                and len(i) == 3 else i for i in items]
    return items


def _items(pairs):
    """The (a, b, chosen) items of a pair set as the oracle sees them, or None."""
    if isinstance(pairs, (str, bytes, Mapping)) or not isinstance(pairs, (list, tuple)):
        return None
    out = []
    for item in pairs:
        if isinstance(item, Mapping):
            if set(item) != {"scale_a", "scale_b", "chosen"}:
                return None
            item = (item["scale_a"], item["scale_b"], item["chosen"])
        if not isinstance(item, (list, tuple)) or len(item) != 3:
            return None
        out.append(tuple(item))
    return out


def _valid_pairs(pairs) -> bool:
    """The rules: the 15 unordered pairs once each, two different scales, chosen one of them."""
    items = _items(pairs)
    if items is None or len(items) != 15:
        return False
    seen = set()
    for a, b, c in items:
        if not all(isinstance(v, str) for v in (a, b, c)):
            return False
        if a not in SCALES or b not in SCALES or a == b or c not in (a, b):
            return False
        seen.add(frozenset((a, b)))
    return len(seen) == 15


@pytest.mark.slow
@settings(max_examples=4000, **SETTINGS)
@given(ratings=RATINGS)
def test_parse_ratings_raises_only_tlx_errors(ratings):
    try:
        clean = parse_ratings(ratings)
    except TlxError as err:
        assert not _valid_ratings(ratings), err
        assert str(err).startswith("TLX ratings:") and "\n" not in str(err)
        return
    assert _valid_ratings(ratings)
    assert clean == {s: ratings[s] for s in SCALES}


@settings(max_examples=1500, **SETTINGS)
@given(ratings=RATINGS)
@pytest.mark.slow
def test_the_ratings_form_raises_only_validation_errors(ratings):
    try:
        TlxRatingsForm.model_validate(ratings)
    except ValidationError:
        assert not _valid_ratings(ratings)
        return
    assert _valid_ratings(ratings)


@pytest.mark.slow
@settings(max_examples=4000, **SETTINGS)
@given(pairs=pair_sets())
def test_pair_choices_raise_only_tlx_errors(pairs):
    try:
        w = weights(pairs)
    except TlxError as err:
        assert not _valid_pairs(pairs), err
        return
    assert _valid_pairs(pairs)
    assert sum(w.values()) == 15 and all(0 <= v <= 5 for v in w.values())
    assert len(check_choices(pairs)) == 15


@pytest.mark.slow
@settings(max_examples=1500, **SETTINGS)
@given(pairs=pair_sets())
def test_the_pairs_form_raises_only_validation_errors(pairs):
    try:
        TlxPairsForm.model_validate({"choices": pairs})
    except ValidationError:
        return
    assert _valid_pairs(pairs)


# -- through the session engine: nothing recorded changes ------------------------------------
class _Rollback(Exception):
    """Raised to undo a valid submission (so every case starts from the same database)."""


def _session_with_tlx_due(tmp_path):
    loaded = load_protocol("demo")
    store = Store.open(tmp_path / "tlx.db")
    engine = SessionEngine.create(store, loaded, "TLX-FUZZ", 9, input_source="simulated",
                                  synthetic=True)
    engine.consent(True)
    block = engine.start_block()
    for planned in engine.pending_trials(block):
        store.write_trial(make_trial_row(block.id, planned.ordinal), make_samples(20))
    engine.finish_block()
    assert engine.status == "break" and engine.tlx_missing() is not None
    assert engine.pairs_needed()
    return store, engine


def _fingerprint(store) -> tuple:
    conn = raw_connection(store)
    return tuple(conn.execute(q).fetchall() for q in (
        "SELECT * FROM tlx", "SELECT * FROM tlx_pairs", "SELECT * FROM events",
        "SELECT id, status, ended_at FROM sessions", "SELECT id, status FROM blocks"))


@pytest.fixture(scope="module")
def due(tmp_path_factory):
    store, engine = _session_with_tlx_due(tmp_path_factory.mktemp("tlx"))
    yield store, engine
    store.close()


@settings(max_examples=2500, **SETTINGS)
@given(ratings=RATINGS | st.fixed_dictionaries({s: st.sampled_from(range(0, 101, 5))
                                                for s in SCALES}),
       pairs=pair_sets() | st.none())
@pytest.mark.slow
def test_submit_tlx_with_bad_input_changes_nothing(due, ratings, pairs):
    store, engine = due
    before = _fingerprint(store)
    items = _items(pairs)
    # the engine takes (a, b, chosen) sequences and mappings with those keys alike
    valid = _valid_ratings(ratings) and _valid_pairs(pairs) and items is not None
    if valid:
        with pytest.raises(_Rollback), store.atomic():
            result = engine.submit_tlx(ratings, pairs)
            assert result["weighted_score"] is not None
            raise _Rollback
    else:
        with pytest.raises(StationError):
            engine.submit_tlx(ratings, pairs)
    assert _fingerprint(store) == before
    assert engine.status == "break"


# -- through the live controller's commands -------------------------------------------------
def test_controller_answers_garbage_tlx_commands_with_clear_messages(tmp_path):
    """Garbage posted as the participant's TLX never becomes an internal error or a row."""
    store, engine = _session_with_tlx_due(tmp_path)
    engine.mark_interrupted("test")
    loaded = load_protocol("demo")
    c = StationController(store, loaded, protocols={"demo": loaded}, udp_port=0)
    c.start()
    try:
        c.post(Resume(session_id=engine.session_id, input_source="browser"))
        c.wait_idle()
        assert c.view.session.tlx_due and c.view.session.pairs is not None
        before = _fingerprint(store)[:2]
        cases = [None, 5, "x", [], [1, 2], {"mental": 50}, {s: 50 for s in SCALES[:5]},
                 {s: "50" for s in SCALES}, {s: 101 for s in SCALES}, {s: None for s in SCALES},
                 {s: 47 for s in SCALES}, {s: 50.0 for s in SCALES}, {**{s: 50 for s in SCALES},
                                                                      "extra": 1}]
        for ratings in cases:
            c.post(TlxRatings(ratings=ratings))
            c.wait_idle()
            assert c.view.message and not c.view.message.startswith("internal error"), \
                (ratings, c.view.message)
            assert c.view.session.ratings_given is False
        pair_cases = [None, 5, "abc", [1, 2, 3], [None] * 15, [[1, 2, 3]] * 15, [{"a": 1}],
                      [("mental", "mental", "mental")] * 15, [["mental", "physical"]] * 15,
                      [("mental", "physical", "effort")] + [tuple(p) + (p[0],)
                                                            for p in ALL_PAIRS[1:]]]
        c.post(TlxRatings(ratings={s: 50 for s in SCALES}))
        c.wait_idle()
        assert c.view.session.ratings_given is True
        # the ratings are committed on submit (weighted score once the pairs are in)
        rated = _fingerprint(store)[:2]
        assert rated[1] == before[1] and len(rated[0]) == len(before[0]) + 1
        for choices in pair_cases:
            c.post(TlxPairs(choices=choices))
            c.wait_idle()
            assert c.view.message and not c.view.message.startswith("internal error"), \
                (choices, c.view.message)
        assert _fingerprint(store)[:2] == rated
        # and the real answer is still accepted afterwards
        c.post(TlxPairs(choices=[(a, b, a) for a, b in c.view.session.pairs]))
        c.wait_idle(60)
        assert not c.view.session.tlx_due, c.view.message
    finally:
        c.stop()
        if c.loop is not None:
            c.loop.stop()
        store.close()
