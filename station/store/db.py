"""The ``Store``: one owner of one SQLite connection, with every write the station makes.

Every write method runs in its own transaction, or in the caller's when called inside
:meth:`Store.atomic` (nested blocks use savepoints). A trial and all of its samples are
written in one transaction, so a process killed at any moment leaves either the whole
trial or nothing; WAL journaling keeps the file consistent across such kills, and
``UNIQUE(block_id, ordinal)`` keeps every finished trial there exactly once on resume.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from operator import itemgetter
from typing import Any

from station.store.errors import ConstraintError, DuplicateTrialError
from station.store.schema import SAMPLE_COLUMNS, SAMPLE_PHASES, TRIAL_OUTCOMES
from station.store.values import plain, require_in
from station.store.writes import StoreWrites

_INSERT_SAMPLES = (
    f"INSERT INTO samples (trial_id, {', '.join(SAMPLE_COLUMNS)}) "
    f"VALUES ({', '.join('?' for _ in range(len(SAMPLE_COLUMNS) + 1))})"
)
_PHASES = frozenset(SAMPLE_PHASES)


class Store(StoreWrites):
    """The station database. Create with :meth:`Store.open`; use as a context manager.

    ``clock`` (a callable returning a datetime, default real UTC now) stamps every stored
    time, so tests and simulations control time. A store may be shared by threads: its
    methods serialize on an internal lock. Lifecycle and :meth:`atomic` come from
    :class:`~station.store.core.StoreCore`, reads from
    :class:`~station.store.queries.StoreQueries`, record writes from
    :class:`~station.store.writes.StoreWrites`; trials are written here.
    """

    def write_trial(self, trial: Mapping[str, Any], samples: Sequence[Sequence[Any]]) -> int:
        """Store one finished trial and all its samples in one transaction; return its id.

        ``trial`` maps ``trials`` column names to values (``n_samples`` is set from
        ``samples``; ``ended_at`` defaults to now). Each sample is a tuple in
        :data:`~station.store.schema.SAMPLE_COLUMNS` order. If the block already has a
        trial with this ordinal, :class:`DuplicateTrialError` is raised and nothing is
        written.
        """
        row = self._trial_row(trial, samples)
        block_id, ordinal = row["block_id"], row["ordinal"]
        columns = sorted(row)
        sql = (f"INSERT INTO trials ({', '.join(columns)}) "
               f"VALUES ({', '.join('?' for _ in columns)})")
        with self._tx(f"writing trial {ordinal} of block {block_id}") as conn:
            self._require_row("blocks", block_id, "block")
            if conn.execute("SELECT 1 FROM trials WHERE block_id = ? AND ordinal = ?",
                            (block_id, ordinal)).fetchone():
                raise DuplicateTrialError(
                    f"trial {ordinal} of block {block_id} is already stored in {self._where}; "
                    "nothing was written"
                )
            trial_id = conn.execute(sql, [row[c] for c in columns]).lastrowid
            conn.executemany(_INSERT_SAMPLES, [(trial_id, *s) for s in samples])
        return int(trial_id)

    @functools.cached_property
    def _trial_fields(self) -> tuple[frozenset[str], frozenset[str]]:
        """Columns a trial dict may have, and those it must have (from the schema)."""
        with self._lock:
            info = self._conn.execute("PRAGMA table_info(trials)").fetchall()
        columns = frozenset(r[1] for r in info if r[1] != "id")
        required = frozenset(r[1] for r in info if r[3] and r[4] is None and not r[5])
        return columns, required - {"n_samples", "ended_at"}

    def _trial_row(self, trial: Mapping[str, Any], samples: Sequence[Sequence[Any]]) -> dict:
        columns, required = self._trial_fields
        unknown = set(trial) - columns
        if unknown:
            raise ConstraintError(f"unknown trial fields: {', '.join(sorted(unknown))}")
        missing = required - set(trial)
        if missing:
            raise ConstraintError(f"trial is missing fields: {', '.join(sorted(missing))}")
        require_in(trial["outcome"], TRIAL_OUTCOMES, "trial outcome")
        row = {k: plain(v) for k, v in trial.items()}
        given = row.get("n_samples")
        if given is not None and given != len(samples):
            raise ConstraintError(f"trial n_samples is {given} but {len(samples)} samples were given")
        row["n_samples"] = len(samples)
        row["ended_at"] = row.get("ended_at") or self.now()
        _check_samples(samples)
        return row


def _check_samples(samples: Sequence[Sequence[Any]]) -> None:
    width = len(SAMPLE_COLUMNS)
    if set(map(len, samples)) - {width}:
        i, n = next((i, len(s)) for i, s in enumerate(samples) if len(s) != width)
        raise ConstraintError(
            f"sample {i} has {n} values; expected {width} ({', '.join(SAMPLE_COLUMNS)})"
        )
    phases = set(map(itemgetter(1), samples))
    if not phases <= _PHASES:
        bad = sorted(map(repr, phases - _PHASES))
        raise ConstraintError(f"sample phase {', '.join(bad)} is not one of {', '.join(SAMPLE_PHASES)}")

