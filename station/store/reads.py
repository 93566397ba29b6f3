"""The store's reads: every query the station makes, each returning typed rows.

:class:`StoreReads` is the read half of :class:`~station.store.db.Store` (which adds the
writes, :mod:`station.store.writes`, and the life cycle): it holds no state of its own and
reads through the connection the store owns, under the store's lock. Rows come back as
the frozen dataclasses of :mod:`station.store.rows`; JSON columns (``block_order``,
``params``, ``detail``) are decoded, 0/1 flags stay integers.
"""

from __future__ import annotations

import contextlib
import json
import sqlite3
import threading
from collections.abc import Iterable, Iterator, Sequence
from typing import Any, NamedTuple

from station.errors import StoreError
from station.store.clock import Clock, iso_utc
from station.store.errors import UnknownRowError, translate_sqlite_errors
from station.store.rows import (
    Block,
    ClockReading,
    ColumnMismatch,
    Consent,
    Event,
    Fit,
    Participant,
    R,
    Session,
    SessionListing,
    SessionOverview,
    SessionPurposeRow,
    SessionTrial,
    SyntheticTruth,
    Tlx,
    TlxPair,
    Trial,
    rows_from,
)
from station.store.schema import TABLES
from station.store.values import require_in
from station.store.watchdog import FileWatch, StorageLost, StorageLostError
from station.vocabulary import (
    SAMPLE_COLUMNS,
    SAMPLE_PHASES,
    SESSION_STATUSES,
    UNFINISHED_SESSION_STATUSES,
    SessionStatus,
)

_JSON_COLUMNS = ("block_order", "params", "detail")
_SELECT_SAMPLES = f"SELECT {', '.join(SAMPLE_COLUMNS)} FROM samples WHERE trial_id = ? ORDER BY rowid"
#: The events that exclude a session from results and take an exclusion back.
EXCLUDED_EVENT = "session_excluded"
EXCLUSION_REVOKED_EVENT = "session_exclusion_revoked"
_CHUNK = 500  # ids per ``IN (...)`` query, well below SQLite's bound-variable limit


class AnalysisRows(NamedTuple):
    """Every row the analysis reads from one file (samples excepted), as stored."""

    station_id: str | None  #: ``meta.station_id`` (``None`` if the file has none)
    participants: list[Participant]
    sessions: list[Session]
    blocks: list[Block]  #: ordered by session, ordinal
    trials: list[SessionTrial]  #: each with its block's ``session_id``
    tlx: list[Tlx]
    tlx_pairs: list[TlxPair]
    fits: list[Fit]
    interruptions: dict[int, int]  #: session id -> number of ``session_interrupted`` events
    exclusions: dict[int, str]  #: session id -> reason, of the sessions excluded now


class StoreReads:
    """The read methods of :class:`~station.store.db.Store` (its state is set there)."""

    # the store's state (station.store.db.Store.__init__ sets it)
    _conn: sqlite3.Connection
    _where: str
    _clock: Clock
    _lock: threading.RLock
    _watch: FileWatch | None

    def now(self) -> str:
        """The store clock's current time, formatted as stored (ISO-8601 UTC, ms)."""
        return iso_utc(self._clock())

    def check_storage(self) -> StorageLost | None:
        """The watchdog (:mod:`station.store.watchdog`): None while the database file and its
        log are the ones this connection opened; else what happened (sticky until
        :meth:`reopen`). Two ``stat`` calls; every write also checks before and after it."""
        with self._lock:
            if self._watch is None or self._conn is None:
                return None
            return self._watch.check()

    def _require_sound(self, action: str) -> None:
        lost = self.check_storage()
        if lost is not None:
            raise StorageLostError(f"{action}: {lost.describe()}")

    def _require_open(self, action: str) -> sqlite3.Connection:
        if self._conn is None and self._watch is not None and self._watch.lost is not None:
            raise StorageLostError(f"{action}: {self._watch.lost.describe()}; reopening "
                                   f"{self._where} failed (retried)")
        if self._conn is None:
            raise StoreError(f"{action}: the store {self._where} is closed")
        return self._conn

    # -- reads ---------------------------------------------------------------------------

    def _records(self, sql: str, params: Sequence[Any]
                 ) -> tuple[list[str], Sequence[Sequence[Any]]]:
        """The column names and the records of a query, JSON columns decoded."""
        with self._lock, translate_sqlite_errors("reading", self._where):
            cursor = self._require_open("reading").execute(sql, tuple(params))
            names = [d[0] for d in cursor.description]
            records: list[tuple[Any, ...]] = cursor.fetchall()
        json_at = [(i, n) for i, n in enumerate(names) if n in _JSON_COLUMNS]
        if not json_at:
            return names, records
        decoded = [list(r) for r in records]
        for record in decoded:
            for i, column in json_at:
                if isinstance(record[i], str):
                    try:
                        record[i] = json.loads(record[i])
                    except ValueError:  # only a damaged file holds invalid JSON there
                        raise StoreError(f"reading {self._where}: the {column} of a row "
                                         "is not valid JSON (the file is damaged)") from None
        return names, decoded

    def _rows(self, sql: str, params: Sequence[Any] = ()) -> list[dict[str, Any]]:
        names, records = self._records(sql, params)
        return [dict(zip(names, values)) for values in records]

    def _typed(self, cls: type[R], sql: str, params: Sequence[Any] = ()) -> list[R]:
        names, records = self._records(sql, params)
        try:
            return rows_from(cls, names, records)
        except ColumnMismatch as err:  # the station's schema has the row's columns
            raise StoreError(f"reading {self._where}: the columns are not the station's "
                             f"({err}); the file is damaged") from None

    def _first(self, cls: type[R], sql: str, params: Sequence[Any] = ()) -> R | None:
        rows = self._typed(cls, sql, params)
        return rows[0] if rows else None

    def _one(self, cls: type[R], table: str, row_id: int, what: str) -> R:
        row = self._first(cls, f"SELECT * FROM {table} WHERE id = ?", (row_id,))
        if row is None:
            raise UnknownRowError(f"there is no {what} with id {row_id} in {self._where}")
        return row

    def meta(self) -> dict[str, str]:
        """The ``meta`` table as a dict (``station_id``, ``created_at``, ``created_by``)."""
        return {r["key"]: r["value"] for r in self._rows("SELECT key, value FROM meta")}

    @property
    def station_id(self) -> str:
        """The random UUID made when this database was created."""
        return self.meta()["station_id"]

    def get_participant(self, participant_id: int) -> Participant:
        """The participant row; :class:`UnknownRowError` if absent."""
        return self._one(Participant, "participants", participant_id, "participant")

    def participant_by_code(self, code: str) -> Participant | None:
        """The participant with this pseudonymous code, or ``None``."""
        return self._first(Participant, "SELECT * FROM participants WHERE code = ?", (code,))

    def get_session(self, session_id: int) -> Session:
        """The session row (``block_order`` decoded to a list); UnknownRowError if absent."""
        return self._one(Session, "sessions", session_id, "session")

    def get_block(self, block_id: int) -> Block:
        """The block row; :class:`UnknownRowError` if absent."""
        return self._one(Block, "blocks", block_id, "block")

    def get_fit(self, fit_id: int) -> Fit:
        """The fit row (``params`` and ``detail`` decoded); UnknownRowError if absent."""
        return self._one(Fit, "fits", fit_id, "fit")

    def blocks_of(self, session_id: int) -> list[Block]:
        """Blocks of a session in ordinal order."""
        return self._typed(Block, "SELECT * FROM blocks WHERE session_id = ? ORDER BY ordinal", (session_id,))

    def trials_of(self, block_id: int) -> list[Trial]:
        """Stored (finished) trials of a block in ordinal order."""
        return self._typed(Trial, "SELECT * FROM trials WHERE block_id = ? ORDER BY ordinal", (block_id,))

    def finished_trial_ordinals(self, block_id: int) -> set[int]:
        """Ordinals of the trials of a block already stored: a resumed block skips these."""
        rows = self._rows("SELECT ordinal FROM trials WHERE block_id = ?", (block_id,))
        return {r["ordinal"] for r in rows}

    def finished_trials_per_block(self, session_id: int) -> tuple[int, ...]:
        """Number of stored trials of each block of a session, in block order."""
        rows = self._rows(
            "SELECT b.ordinal, count(t.id) AS n FROM blocks b LEFT JOIN trials t ON t.block_id = b.id "
            "WHERE b.session_id = ? GROUP BY b.id ORDER BY b.ordinal", (session_id,))
        return tuple(r["n"] for r in rows)

    def outcome_counts(self, block_id: int) -> dict[str, int]:
        """Stored trials of a block by outcome (only outcomes that occur)."""
        rows = self._rows("SELECT outcome, count(*) AS n FROM trials WHERE block_id = ? "
                          "GROUP BY outcome ORDER BY outcome", (block_id,))
        return {r["outcome"]: r["n"] for r in rows}

    def samples_of(self, trial_id: int) -> list[tuple[Any, ...]]:
        """The samples of a trial in time order, as tuples in ``SAMPLE_COLUMNS`` order."""
        with self._lock, translate_sqlite_errors("reading samples", self._where):
            return self._require_open("reading samples").execute(
                _SELECT_SAMPLES, (trial_id,)).fetchall()

    def sample_clocks_of(self, trial_id: int) -> list[float | None]:
        """The station clock at the step of each sample of a trial, in time order (None
        for samples recorded without stamps)."""
        with self._lock, translate_sqlite_errors("reading samples", self._where):
            rows = self._require_open("reading samples").execute(
                "SELECT clock_s FROM samples WHERE trial_id = ? ORDER BY rowid",
                (trial_id,)).fetchall()
        return [r[0] for r in rows]

    def sample_positions(
        self, trial_ids: Iterable[int], phases: Iterable[str]
    ) -> list[tuple[int, float, float, float]]:
        """``(trial_id, t, x, y)`` of every sample of ``trial_ids`` in one of ``phases``
        (e.g. the reach and dwell of the report's path figures); unordered."""
        ids, wanted = list(trial_ids), tuple(phases)
        for phase in wanted:
            require_in(phase, SAMPLE_PHASES, "sample phase")
        phase_marks = ", ".join("?" for _ in wanted)
        out: list[tuple[int, float, float, float]] = []
        with self._lock, translate_sqlite_errors("reading samples", self._where):
            conn = self._require_open("reading samples")
            for i in range(0, len(ids), _CHUNK):
                chunk = ids[i:i + _CHUNK]
                marks = ", ".join("?" for _ in chunk)
                out += conn.execute(
                    f"SELECT trial_id, t, x, y FROM samples WHERE trial_id IN ({marks}) "
                    f"AND phase IN ({phase_marks})", (*chunk, *wanted)).fetchall()
        return out

    def unfinished_sessions(self) -> list[Session]:
        """Sessions that can be resumed (status consented/running/paused/break/fitting/interrupted)."""
        marks = ", ".join("?" for _ in UNFINISHED_SESSION_STATUSES)
        return self._typed(
            Session, f"SELECT * FROM sessions WHERE status IN ({marks}) ORDER BY id",
            tuple(UNFINISHED_SESSION_STATUSES),
        )

    def sessions_with_status(self, *statuses: str) -> list[SessionListing]:
        """Sessions in any of ``statuses`` with their participant's code, oldest first:
        ``id``, ``code``, ``codes`` (``"A + B"`` for two participants), ``protocol_name``,
        ``status``, ``started_at``, ``input_source``, ``synthetic``."""
        if not statuses:
            raise StoreError("sessions_with_status needs at least one status")
        for status in statuses:
            require_in(status, SESSION_STATUSES, "session status")
        marks = ", ".join("?" for _ in statuses)
        return self._typed(
            SessionListing,
            "SELECT s.id, p.code, p.code || COALESCE(' + ' || q.code, '') AS codes, "
            "s.protocol_name, s.status, s.started_at, s.input_source, "
            "s.synthetic FROM sessions s JOIN participants p ON p.id = s.participant_id "
            "LEFT JOIN participants q ON q.id = s.second_participant_id "
            f"WHERE s.status IN ({marks}) ORDER BY s.id", tuple(str(s) for s in statuses))

    def session_overview(self) -> list[SessionOverview]:
        """One line per session, oldest first: ``id``, ``codes`` (``"A"``, or ``"A + B"``
        for two participants), ``status``, ``block_order`` and ``n_trials`` stored."""
        return self._typed(
            SessionOverview,
            "SELECT s.id, p.code || COALESCE(' + ' || q.code, '') AS codes, s.status, "
            "s.block_order, (SELECT COUNT(*) FROM trials t JOIN blocks b ON t.block_id = b.id "
            "WHERE b.session_id = s.id) AS n_trials "
            "FROM sessions s JOIN participants p ON p.id = s.participant_id "
            "LEFT JOIN participants q ON q.id = s.second_participant_id ORDER BY s.id")

    def agreed_participant_ids(self, session_id: int) -> set[int]:
        """The participants who agreed to the consent form of a session."""
        rows = self._rows("SELECT DISTINCT participant_id FROM consents "
                          "WHERE session_id = ? AND agreed = 1", (session_id,))
        return {r["participant_id"] for r in rows}

    def consents_of(self, session_id: int) -> list[Consent]:
        """The consent answers of a session (who, version, text hash, agreed), in the order
        they were given."""
        return self._typed(Consent, "SELECT * FROM consents WHERE session_id = ? ORDER BY id",
                          (session_id,))

    def completed_block_orders(
        self, protocol_name: str, *, synthetic: bool | None = None
    ) -> list[tuple[str, ...]]:
        """Block orders of the completed sessions of a protocol, oldest first.

        ``synthetic`` filters on the session's synthetic flag (``None``: all sessions).
        Counterbalancing chooses the next order from these.
        """
        sql = "SELECT block_order FROM sessions WHERE status = ? AND protocol_name = ?"
        params: tuple[Any, ...] = (SessionStatus.COMPLETED.value, protocol_name)
        if synthetic is not None:
            sql += " AND synthetic = ?"
            params += (int(synthetic),)
        return [tuple(r["block_order"]) for r in self._rows(sql + " ORDER BY id", params)]

    def synthetic_truth(self, participant_id: int) -> SyntheticTruth | None:
        """The simulated participant's true generator parameters (``params`` decoded), or
        None (a real participant, or a file older than schema 4)."""
        if not self._rows("SELECT 1 AS present FROM sqlite_master WHERE type = 'table' "
                          "AND name = 'synthetic_truth'"):
            return None
        return self._first(SyntheticTruth,
                           "SELECT * FROM synthetic_truth WHERE participant_id = ?",
                           (participant_id,))

    def latest_fit(self, session_id: int, *, accepted_only: bool = False) -> Fit | None:
        """The most recent fit of a session (optionally only an accepted one), or ``None``."""
        sql = "SELECT * FROM fits WHERE session_id = ?"
        if accepted_only:
            sql += " AND accepted = 1"
        return self._first(Fit, sql + " ORDER BY id DESC LIMIT 1", (session_id,))

    def tlx_of(self, session_id: int) -> list[Tlx]:
        """TLX ratings of a session, in submission order."""
        return self._typed(Tlx, "SELECT * FROM tlx WHERE session_id = ? ORDER BY id", (session_id,))

    def tlx_pairs_of(self, session_id: int) -> list[TlxPair]:
        """TLX pairwise choices of a session, in presentation order."""
        return self._typed(
            TlxPair,
            "SELECT * FROM tlx_pairs WHERE session_id = ? ORDER BY participant_id, presented_index, id",
            (session_id,),
        )

    def events_of(self, session_id: int | None) -> list[Event]:
        """The audit trail of a session (``None``: station-level events), oldest first."""
        if session_id is None:
            return self._typed(Event, "SELECT * FROM events WHERE session_id IS NULL ORDER BY id")
        return self._typed(Event, "SELECT * FROM events WHERE session_id = ? ORDER BY id", (session_id,))

    def clock_readings_of(self, session_id: int) -> list[ClockReading]:
        """The clock readings of a session (station / LSL / Unix clock side by side), oldest
        first."""
        return self._typed(ClockReading, "SELECT * FROM clock_readings WHERE session_id = ? ORDER BY id",
                          (session_id,))

    def count(self, table: str) -> int:
        """Number of rows of one of the schema's tables."""
        if table not in TABLES:
            raise StoreError(f"unknown table {table!r}; tables: {', '.join(TABLES)}")
        return int(self._rows(f"SELECT count(*) AS n FROM {table}")[0]["n"])

    def analysis_rows(self, session_id: int | None = None) -> AnalysisRows:
        """Every row the analysis uses (all sessions, or one session's), read in one read
        transaction so the tables agree with each other. A file of an older schema gives
        the columns it has."""
        one = session_id is not None
        args = (session_id,) if one else ()
        by_session = "WHERE session_id = ?" if one else ""
        with self._lock, self._read_snapshot("reading the analysis data"):
            meta = self.meta()
            return AnalysisRows(
                station_id=meta.get("station_id"),
                participants=self._typed(Participant, "SELECT * FROM participants"),
                sessions=self._typed(
                    Session, f"SELECT * FROM sessions {'WHERE id = ?' if one else ''} ORDER BY id", args),
                blocks=self._typed(
                    Block, f"SELECT * FROM blocks {by_session} ORDER BY session_id, ordinal", args),
                trials=self._typed(
                    SessionTrial, "SELECT t.*, b.session_id FROM trials t JOIN blocks b ON b.id = t.block_id "
                    f"{'WHERE b.session_id = ?' if one else ''} "
                    "ORDER BY b.session_id, b.ordinal, t.ordinal", args),
                tlx=self._typed(Tlx, f"SELECT * FROM tlx {by_session} ORDER BY id", args),
                tlx_pairs=self._typed(TlxPair, f"SELECT * FROM tlx_pairs {by_session} ORDER BY id",
                                      args),
                fits=self._typed(Fit, f"SELECT * FROM fits {by_session} ORDER BY id", args),
                interruptions={r["session_id"]: r["n"] for r in self._rows(
                    "SELECT session_id, count(*) AS n FROM events "
                    "WHERE kind = 'session_interrupted' AND session_id IS NOT NULL "
                    "GROUP BY session_id")},
                exclusions=self.exclusions(),
            )

    @contextlib.contextmanager
    def _read_snapshot(self, action: str) -> Iterator[sqlite3.Connection]:
        """Hold one read transaction: every SELECT inside sees the same committed state
        (the export reads every table in one)."""
        with self._lock:
            conn = self._require_open(action)
            if conn.in_transaction:  # inside a caller's transaction: that one is the snapshot
                yield conn
                return
            with translate_sqlite_errors(action, self._where):
                conn.execute("BEGIN")
                conn.execute("SELECT count(*) FROM sqlite_master").fetchone()  # starts it
            try:
                yield conn
            finally:
                if conn.in_transaction:
                    # ending a read transaction: a failure here (a damaged file) must not
                    # hide the error already raised, nor leave the transaction open
                    try:
                        conn.execute("COMMIT")
                    except sqlite3.Error:
                        with contextlib.suppress(sqlite3.Error):
                            conn.execute("ROLLBACK")

    def exclusions(self) -> dict[int, str]:
        """Session id -> reason of every session excluded now (its latest exclusion event is
        an exclusion, not a revocation)."""
        rows = self._rows(
            "SELECT session_id, kind, detail FROM events WHERE kind IN (?, ?) "
            "AND session_id IS NOT NULL ORDER BY id", (EXCLUDED_EVENT, EXCLUSION_REVOKED_EVENT))
        state: dict[int, str | None] = {}
        for r in rows:
            state[r["session_id"]] = (r["detail"].get("reason") or "no reason given"
                                      if r["kind"] == EXCLUDED_EVENT else None)
        return {sid: reason for sid, reason in state.items() if reason is not None}

    def session_purposes(self) -> list[SessionPurposeRow]:
        """Every session, oldest first: ``id``, ``code`` (the first participant's),
        ``codes`` (``"A + B"`` for two participants), ``purpose``, ``status`` (what the
        console's Data folder lists)."""
        return self._typed(SessionPurposeRow,
                           "SELECT s.id, p.code, p.code || COALESCE(' + ' || q.code, '') AS "
                          "codes, s.purpose, s.status FROM sessions s "
                          "JOIN participants p ON p.id = s.participant_id "
                          "LEFT JOIN participants q ON q.id = s.second_participant_id "
                          "ORDER BY s.id")

