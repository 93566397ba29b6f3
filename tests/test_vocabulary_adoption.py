"""The rooms below the session take their names from :mod:`station.vocabulary` (one
definition each), and the names they re-export for their importers are those objects."""

from __future__ import annotations

import typing

from station import tlx, vocabulary
from station.analysis import metrics
from station.model import trial
from station.protocol import models
from station.session import engine
from station.store import schema
from station.store.dictionary import columns_of


def test_the_protocols_block_kind_literal_is_the_vocabulary():
    assert typing.get_args(models.BlockKindName) == vocabulary.BLOCK_KINDS
    assert models.BlockKind is vocabulary.BlockKind
    assert set(models.DEFAULT_LEADER_COEFFICIENTS) == set(vocabulary.BLOCK_KINDS)
    assert {k for k, c in models.DEFAULT_LEADER_COEFFICIENTS.items() if c > 0} == \
        set(vocabulary.ROBOT_KINDS)


def test_re_exported_names_are_the_vocabularys_objects():
    for name in ("BLOCK_KINDS", "BLOCK_STATUSES", "SESSION_STATUSES", "TRIAL_OUTCOMES",
                 "SAMPLE_PHASES", "TLX_SCALES", "SAMPLE_COLUMNS", "UNFINISHED_SESSION_STATUSES",
                 "INPUT_SOURCES"):
        assert getattr(schema, name) is getattr(vocabulary, name), name
    assert tlx.SCALES is vocabulary.TLX_SCALES
    assert metrics.COUNTED_OUTCOMES is vocabulary.COUNTED_OUTCOMES
    assert engine.ROBOT_KINDS is models.ROBOT_KINDS is vocabulary.ROBOT_KINDS


def test_trial_phases_and_outcomes_are_the_plain_vocabulary_strings():
    # the loop compares phases with ``is``: the constants must be the very objects
    assert trial.REACH is vocabulary.Phase.REACH.value and type(trial.REACH) is str
    assert trial.DWELL is vocabulary.Phase.DWELL.value
    assert trial.RETURN is vocabulary.Phase.RETURN.value
    assert trial.DONE is vocabulary.Phase.DONE.value
    assert (trial.SUCCESS, trial.COLLISION, trial.TIMEOUT, trial.ABORTED) == \
        vocabulary.TRIAL_OUTCOMES
    assert all(type(o) is str for o in (trial.SUCCESS, trial.COLLISION, trial.TIMEOUT,
                                        trial.ABORTED))


def test_the_data_dictionary_describes_every_input_source():
    meaning = next(c.meaning for c in columns_of("sessions") if c.name == "input_source")
    assert "mouse" not in meaning
    for source in vocabulary.InputSource:
        assert f"{source.value} ({source.description})" in meaning
