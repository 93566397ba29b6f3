"""The store's typed rows agree with the data dictionary (the one home of the columns)."""

from __future__ import annotations

import dataclasses
import types
import typing

import pytest

from station.store import Store
from station.store.dictionary import columns_of
from station.store.rows import TABLE_ROWS, Row, SessionTrial, Trial, row_from, rows_from
from store_fixtures import populate

#: The Python type of each dictionary type (JSON columns come decoded).
_PYTHON = {"INTEGER": int, "REAL": float, "TEXT": str}
_JSON = {"block_order": list, "params": dict, "detail": dict}


def _plain(annotation: object) -> tuple[type, bool]:
    """``(type, nullable)`` of a field's annotation (``X | None`` -> ``(X, True)``)."""
    args = typing.get_args(annotation)
    if isinstance(annotation, types.UnionType):
        rest = [a for a in args if a is not type(None)]
        assert len(rest) == 1, annotation
        return _plain(rest[0])[0], True
    return (typing.get_origin(annotation) or annotation), False  # type: ignore[return-value]


@pytest.mark.parametrize("table", sorted(TABLE_ROWS))
def test_row_fields_are_the_dictionary_columns(table: str) -> None:
    cls = TABLE_ROWS[table]
    hints = typing.get_type_hints(cls)
    fields = [f.name for f in dataclasses.fields(cls)]
    assert fields == [c.name for c in columns_of(table)], table
    for column in columns_of(table):
        kind, _ = _plain(hints[column.name])
        expected = _JSON.get(column.name) if column.unit == "JSON" else _PYTHON[column.type]
        assert kind is expected, (table, column.name, hints[column.name])


def test_rows_are_frozen_and_read_by_field(tmp_path) -> None:
    with Store.open(tmp_path / "s.db") as store:
        ids = populate(store, trials_per_block=2, samples_per_trial=10)
        sid = ids["sessions"][0]
        session = store.get_session(sid)
        assert session.block_order == ["individual", "robot_follower", "robot_equal",
                                       "robot_leader"]
        with pytest.raises(dataclasses.FrozenInstanceError):
            session.status = "running"  # type: ignore[misc]
        blocks = store.blocks_of(sid)
        trials = store.trials_of(blocks[0].id)
        assert [t.ordinal for t in trials] == [0, 1]
        assert all(type(t) is Trial for t in trials)
        fit = store.latest_fit(sid)
        assert fit is not None and fit.params == {"lam": 0.02, "beta": 2.5}
        rows = store.analysis_rows(sid)
        assert all(isinstance(t, SessionTrial) and t.session_id == sid for t in rows.trials)
        assert rows.trials[0].as_dict()["outcome"] == "success"
        for t in store.tlx_of(sid):
            assert t.rating("mental") == 50


def test_a_row_of_an_older_schema_takes_the_migration_defaults() -> None:
    """A read-only file of schema 1 has no ``purpose`` (migration 6): the row says study."""
    from station.store.rows import Session

    values = dict(id=1, participant_id=1, second_participant_id=None, protocol_name="p",
                  protocol_sha256="0" * 64, protocol_text="x", block_order=[], seed=1,
                  status="completed", input_source="browser", synthetic=0,
                  started_at="2026-01-01T00:00:00.000Z", ended_at=None)
    assert row_from(Session, values).purpose == "study"
    with pytest.raises(TypeError):
        row_from(Session, {**values, "no_such_column": 1})
    # the store's fast path makes the same row, and refuses the same columns
    names = list(values)
    fast = rows_from(Session, names, [list(values.values())])
    assert fast == [row_from(Session, values)] and fast[0].purpose == "study"
    with pytest.raises(TypeError, match="no_such_column"):
        rows_from(Session, [*names, "no_such_column"], [[*values.values(), 1]])
    with pytest.raises(TypeError, match="seed"):
        rows_from(Session, [n for n in names if n != "seed"], [])
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast[0].seed = 2  # type: ignore[misc]


def test_every_row_class_derives_from_row() -> None:
    assert all(issubclass(cls, Row) for cls in TABLE_ROWS.values())
