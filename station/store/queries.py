"""Read helpers of :class:`~station.store.db.Store`: what the session engine asks the store.

Rows come back as plain dicts keyed by column name. JSON columns (``block_order``,
``params``, ``detail``) are decoded; 0/1 flags stay integers.
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path
from typing import Any

from station.errors import StoreError
from station.store.core import StoreCore
from station.store.errors import UnknownRowError, translate_sqlite_errors
from station.store.schema import TABLES, UNFINISHED_SESSION_STATUSES

_JSON_COLUMNS = ("block_order", "params", "detail")


class StoreQueries(StoreCore):
    """The read side of the store; see :class:`station.store.db.Store`."""

    def _rows(self, sql: str, params: tuple = ()) -> list[dict[str, Any]]:
        with self._lock, translate_sqlite_errors("reading", self._where):
            cursor = self._require_open("reading").execute(sql, params)
            names = [d[0] for d in cursor.description]
            rows = [dict(zip(names, values)) for values in cursor.fetchall()]
        for row in rows:
            for column in _JSON_COLUMNS:
                if isinstance(row.get(column), str):
                    try:
                        row[column] = json.loads(row[column])
                    except ValueError:  # only a damaged file holds invalid JSON there
                        raise StoreError(f"reading {self._where}: the {column} of a row is "
                                         "not valid JSON (the file is damaged)") from None
        return rows

    def _one(self, table: str, row_id: int, what: str) -> dict[str, Any]:
        rows = self._rows(f"SELECT * FROM {table} WHERE id = ?", (row_id,))
        if not rows:
            raise UnknownRowError(f"there is no {what} with id {row_id} in {self._where}")
        return rows[0]

    def meta(self) -> dict[str, str]:
        """The ``meta`` table as a dict (``station_id``, ``created_at``, ``created_by``)."""
        return {r["key"]: r["value"] for r in self._rows("SELECT key, value FROM meta")}

    @property
    def station_id(self) -> str:
        """The random UUID made when this database was created."""
        return self.meta()["station_id"]

    def get_participant(self, participant_id: int) -> dict[str, Any]:
        """The participant row; :class:`UnknownRowError` if absent."""
        return self._one("participants", participant_id, "participant")

    def participant_by_code(self, code: str) -> dict[str, Any] | None:
        """The participant with this pseudonymous code, or ``None``."""
        rows = self._rows("SELECT * FROM participants WHERE code = ?", (code,))
        return rows[0] if rows else None

    def get_session(self, session_id: int) -> dict[str, Any]:
        """The session row (``block_order`` decoded to a list); UnknownRowError if absent."""
        return self._one("sessions", session_id, "session")

    def get_block(self, block_id: int) -> dict[str, Any]:
        """The block row; :class:`UnknownRowError` if absent."""
        return self._one("blocks", block_id, "block")

    def get_fit(self, fit_id: int) -> dict[str, Any]:
        """The fit row (``params`` and ``detail`` decoded); UnknownRowError if absent."""
        return self._one("fits", fit_id, "fit")

    def synthetic_truth(self, participant_id: int) -> dict[str, Any] | None:
        """The simulated participant's true generator parameters (``params`` decoded), or
        None (a real participant, or a file older than schema 4)."""
        if not self.connection.execute(
                "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'synthetic_truth'"
        ).fetchone():
            return None
        rows = self._rows("SELECT * FROM synthetic_truth WHERE participant_id = ?",
                          (participant_id,))
        return rows[0] if rows else None

    def blocks_of(self, session_id: int) -> list[dict[str, Any]]:
        """Blocks of a session in ordinal order."""
        return self._rows("SELECT * FROM blocks WHERE session_id = ? ORDER BY ordinal", (session_id,))

    def trials_of(self, block_id: int) -> list[dict[str, Any]]:
        """Stored (finished) trials of a block in ordinal order."""
        return self._rows("SELECT * FROM trials WHERE block_id = ? ORDER BY ordinal", (block_id,))

    def finished_trial_ordinals(self, block_id: int) -> set[int]:
        """Ordinals of the trials of a block already stored: a resumed block skips these."""
        rows = self._rows("SELECT ordinal FROM trials WHERE block_id = ?", (block_id,))
        return {r["ordinal"] for r in rows}

    def samples_of(self, trial_id: int) -> list[tuple]:
        """The samples of a trial in time order, as tuples in ``SAMPLE_COLUMNS`` order."""
        with self._lock, translate_sqlite_errors("reading samples", self._where):
            return self._require_open("reading samples").execute(
                "SELECT t, phase, x, y, vx, vy, fhx, fhy, frx, fry, ref_x, ref_y, fh2x, fh2y "
                "FROM samples WHERE trial_id = ? ORDER BY rowid",
                (trial_id,),
            ).fetchall()

    def unfinished_sessions(self) -> list[dict[str, Any]]:
        """Sessions that can be resumed (status consented/running/paused/break/fitting/interrupted)."""
        marks = ", ".join("?" for _ in UNFINISHED_SESSION_STATUSES)
        return self._rows(
            f"SELECT * FROM sessions WHERE status IN ({marks}) ORDER BY id",
            tuple(UNFINISHED_SESSION_STATUSES),
        )

    def completed_block_orders(
        self, protocol_name: str, *, synthetic: bool | None = None
    ) -> list[tuple[str, ...]]:
        """Block orders of the completed sessions of a protocol, oldest first.

        ``synthetic`` filters on the session's synthetic flag (``None``: all sessions).
        Counterbalancing chooses the next order from these.
        """
        sql = "SELECT block_order FROM sessions WHERE status = 'completed' AND protocol_name = ?"
        params: tuple = (protocol_name,)
        if synthetic is not None:
            sql += " AND synthetic = ?"
            params += (int(synthetic),)
        return [tuple(r["block_order"]) for r in self._rows(sql + " ORDER BY id", params)]

    def latest_fit(self, session_id: int, *, accepted_only: bool = False) -> dict[str, Any] | None:
        """The most recent fit of a session (optionally only an accepted one), or ``None``."""
        sql = "SELECT * FROM fits WHERE session_id = ?"
        if accepted_only:
            sql += " AND accepted = 1"
        rows = self._rows(sql + " ORDER BY id DESC LIMIT 1", (session_id,))
        return rows[0] if rows else None

    def tlx_of(self, session_id: int) -> list[dict[str, Any]]:
        """TLX ratings of a session, in submission order."""
        return self._rows("SELECT * FROM tlx WHERE session_id = ? ORDER BY id", (session_id,))

    def tlx_pairs_of(self, session_id: int) -> list[dict[str, Any]]:
        """TLX pairwise choices of a session, in presentation order."""
        return self._rows(
            "SELECT * FROM tlx_pairs WHERE session_id = ? ORDER BY participant_id, presented_index, id",
            (session_id,),
        )

    def events_of(self, session_id: int | None) -> list[dict[str, Any]]:
        """The audit trail of a session (``None``: station-level events), oldest first."""
        if session_id is None:
            return self._rows("SELECT * FROM events WHERE session_id IS NULL ORDER BY id")
        return self._rows("SELECT * FROM events WHERE session_id = ? ORDER BY id", (session_id,))

    def count(self, table: str) -> int:
        """Number of rows of one of the schema's tables."""
        if table not in TABLES:
            raise StoreError(f"unknown table {table!r}; tables: {', '.join(TABLES)}")
        return self._rows(f"SELECT count(*) AS n FROM {table}")[0]["n"]

    def sessions_with_status(self, *statuses: str) -> list[dict[str, Any]]:
        """Sessions in any of ``statuses`` with their participant's code, oldest first:
        ``id``, ``code``, ``protocol_name``, ``status``, ``started_at``, ``input_source``."""
        if not statuses:
            raise StoreError("sessions_with_status needs at least one status")
        marks = ", ".join("?" for _ in statuses)
        return self._rows(
            "SELECT s.id, p.code, s.protocol_name, s.status, s.started_at, s.input_source "
            "FROM sessions s JOIN participants p ON p.id = s.participant_id "
            f"WHERE s.status IN ({marks}) ORDER BY s.id", tuple(str(s) for s in statuses))

    def backup_to(self, destination: str | Path) -> Path:
        """Write a consistent copy of the whole database to ``destination`` (SQLite's online
        backup API, through a read-only connection of its own, so any thread may call it
        while the station records). Returns the destination path."""
        destination = Path(destination)
        with translate_sqlite_errors("copying the database", str(self.path)):
            src = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True)
            try:
                dst = sqlite3.connect(destination)
                try:
                    src.backup(dst)
                finally:
                    dst.close()
            finally:
                src.close()
        return destination
