"""The ``Store``: the one owner of the station's SQLite connection.

One class, in this file: its life cycle, transactions, every read and every write the
station makes. Nothing outside :mod:`station.store` touches the connection; a room that
needs something from the database asks for it by a method named for what it wants.

Every write method runs in its own transaction, or in the caller's when called inside
:meth:`Store.atomic` (the outermost block is one ``BEGIN IMMEDIATE ... COMMIT``, nested
blocks are savepoints). A trial and all of its samples are written in one transaction, so
a process killed at any moment leaves either the whole trial or nothing; WAL journaling
keeps the file consistent across such kills, and ``UNIQUE(block_id, ordinal)`` keeps every
finished trial there exactly once on resume. sqlite3 errors come out as ``StoreError``
subclasses. Rows come back as plain dicts keyed by column name; JSON columns
(``block_order``, ``params``, ``detail``) are decoded, 0/1 flags stay integers.
"""

from __future__ import annotations

import contextlib
import functools
import json
import sqlite3
import threading
from collections.abc import Iterable, Iterator, Mapping, Sequence
from operator import itemgetter
from pathlib import Path
from typing import Any, NamedTuple, Self

import sqlite_utils

from station.errors import StoreError
from station.store.clock import Clock, iso_utc, utc_now
from station.store.errors import (
    ConstraintError,
    DuplicateParticipantError,
    DuplicateTrialError,
    StoreReadOnlyError,
    UnknownRowError,
    translate_sqlite_errors,
)
from station.store import erasure
from station.store.lock import StationLock
from station.store.watchdog import FileWatch, StorageLost, StorageLostError, \
    close_without_checkpoint
from station.store.opening import connect
from station.store.private import create_private_file
from station.store.schema import TABLES
from station.store.values import INT64_RANGE, plain, require_in, require_text, sha256_hex, to_json
from station.vocabulary import (
    BLOCK_KINDS,
    BLOCK_STATUSES,
    CLOCK_READING_REASONS,
    CONSENT_METHODS,
    INPUT_SOURCES,
    SAMPLE_COLUMNS,
    SAMPLE_PHASES,
    SESSION_PURPOSES,
    SESSION_STATUSES,
    TLX_SCALES,
    TRIAL_OUTCOMES,
    UNFINISHED_SESSION_STATUSES,
    BlockStatus,
    ConsentMethod,
    InputSource,
    SessionPurpose,
    SessionStatus,
)

_JSON_COLUMNS = ("block_order", "params", "detail")
_INSERT_SAMPLES = (
    f"INSERT INTO samples (trial_id, {', '.join(SAMPLE_COLUMNS)}) "
    f"VALUES ({', '.join('?' for _ in range(len(SAMPLE_COLUMNS) + 1))})"
)
_INSERT_STAMPED_SAMPLES = (
    f"INSERT INTO samples (trial_id, {', '.join(SAMPLE_COLUMNS)}, clock_s) "
    f"VALUES ({', '.join('?' for _ in range(len(SAMPLE_COLUMNS) + 2))})"
)
_INSERT_DEVICE_SAMPLES = (
    f"INSERT INTO samples (trial_id, {', '.join(SAMPLE_COLUMNS)}, clock_s, device_seq, "
    f"device2_seq) VALUES ({', '.join('?' for _ in range(len(SAMPLE_COLUMNS) + 4))})"
)
_SELECT_SAMPLES = f"SELECT {', '.join(SAMPLE_COLUMNS)} FROM samples WHERE trial_id = ? ORDER BY rowid"
_PHASES = frozenset(SAMPLE_PHASES)
#: The events that exclude a session from results and take an exclusion back.
EXCLUDED_EVENT = "session_excluded"
EXCLUSION_REVOKED_EVENT = "session_exclusion_revoked"
#: Statuses in which a session is still going on (its data may not be deleted).
_OPEN_STATUSES = (SessionStatus.CONSENTED, SessionStatus.RUNNING, SessionStatus.PAUSED,
                  SessionStatus.BREAK, SessionStatus.FITTING)
_CHUNK = 500  # ids per ``IN (...)`` query, well below SQLite's bound-variable limit


def default_input_source(synthetic: bool) -> InputSource:
    """The input source of a session registered without one: a synthetic session is
    simulated, any other was driven from the browser (the station's default source).
    Schema migration 3 applies the same rule to the ``"mouse"`` older stores wrote."""
    return InputSource.SIMULATED if synthetic else InputSource.BROWSER


class AnalysisRows(NamedTuple):
    """Every row the analysis reads from one file (samples excepted), as stored."""

    station_id: str | None  #: ``meta.station_id`` (``None`` if the file has none)
    participants: list[dict[str, Any]]
    sessions: list[dict[str, Any]]
    blocks: list[dict[str, Any]]  #: ordered by session, ordinal
    trials: list[dict[str, Any]]  #: each with its block's ``session_id``
    tlx: list[dict[str, Any]]
    tlx_pairs: list[dict[str, Any]]
    fits: list[dict[str, Any]]
    interruptions: dict[int, int]  #: session id -> number of ``session_interrupted`` events
    exclusions: dict[int, str]  #: session id -> reason, of the sessions excluded now


class Store:
    """The station database. Create with :meth:`Store.open`; use as a context manager.

    ``clock`` (a callable returning a datetime, default real UTC now) stamps every stored
    time, so tests and simulations control time. A store may be shared by threads: its
    methods serialize on an internal lock.
    """

    def __init__(
        self, conn: sqlite3.Connection, path: Path, *, readonly: bool, clock: Clock | None = None
    ) -> None:
        self._conn = conn
        self._path = path
        self._where = str(path)
        self._readonly = readonly
        self._clock = clock or utc_now
        self._lock = threading.RLock()
        self._depth = 0
        self._db = sqlite_utils.Database(conn, recursive_triggers=False, execute_plugins=False)
        #: the one-station lock this store holds (``Store.open(hold_as=...)``), or None
        self.station_lock: StationLock | None = None
        self._busy_timeout_s = 5.0
        #: the writing store's watchdog on its files (station.store.watchdog)
        self._watch = None if readonly else FileWatch(path)
        if self._watch is not None:
            self._watch.arm()

    @classmethod
    def open(
        cls,
        path: str | Path,
        *,
        create: bool = True,
        readonly: bool = False,
        clock: Clock | None = None,
        busy_timeout_s: float = 5.0,
        hold_as: str | None = None,
    ) -> Self:
        """Open (and with ``create``, create or migrate) the station database at ``path``.

        ``hold_as`` (a station command, "serve" or "simulate"): first take the database's
        one-station lock (:mod:`station.store.lock`) for as long as the store is open;
        :class:`~station.store.lock.StationBusyError` names the live station holding it.

        Raises :class:`NotAStationDatabaseError` for a file that is not SQLite or has no
        station tables, :class:`NewerSchemaError` for a newer schema,
        :class:`StoreReadOnlyError` for an unwritable location, all ``StoreError``.
        """
        path = Path(path)
        tick = clock or utc_now

        def now() -> str:
            return iso_utc(tick())

        # (a path that cannot be a database gets the opening's own message, and no lock file)
        lock = StationLock.acquire(path, hold_as) if hold_as is not None and \
            path.parent.is_dir() and not path.is_dir() else None
        try:
            conn = connect(
                path, create=create, readonly=readonly, busy_timeout_s=busy_timeout_s, now=now
            )
        except BaseException:
            if lock is not None:
                lock.release()
            raise
        store = cls(conn, path, readonly=readonly, clock=tick)
        store.station_lock = lock
        store._busy_timeout_s = busy_timeout_s
        return store

    # -- life cycle ----------------------------------------------------------------------

    @property
    def path(self) -> Path:
        """The database file."""
        return self._path

    @property
    def readonly(self) -> bool:
        """True when opened read-only: every write raises :class:`StoreReadOnlyError`."""
        return self._readonly

    def now(self) -> str:
        """The store clock's current time, formatted as stored (ISO-8601 UTC, ms)."""
        return iso_utc(self._clock())

    def close(self) -> None:
        """Close the connection (idempotent). An open transaction is rolled back."""
        with self._lock:
            if self._conn is not None:
                if self._watch is not None and self._watch.check() is not None:
                    # its log is gone: no checkpoint of the orphan, no deleting a new log
                    close_without_checkpoint(self._conn)
                else:
                    self._conn.close()
                self._conn = None  # type: ignore[assignment]
            if self.station_lock is not None:
                self.station_lock.release()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self._where!r}, readonly={self._readonly})"

    def checkpoint(self) -> None:
        """Copy the write-ahead log into the database file and truncate it
        (``PRAGMA wal_checkpoint(TRUNCATE)``), e.g. before measuring the file's size."""
        with self._lock, translate_sqlite_errors("checkpointing the log", self._where):
            self._require_open("checkpointing the log").execute("PRAGMA wal_checkpoint(TRUNCATE)")

    def check_storage(self) -> StorageLost | None:
        """The watchdog (:mod:`station.store.watchdog`): None while the database file and its
        log are the ones this connection opened; else what happened (sticky until
        :meth:`reopen`). Two ``stat`` calls; every write also checks before and after it."""
        with self._lock:
            if self._watch is None or self._conn is None:
                return None
            return self._watch.check()

    def sync_to_file(self) -> bool:
        """Copy the log into the database file as far as readers allow (``PRAGMA
        wal_checkpoint(PASSIVE)``, never waits); True when all of it is in the file now.
        The live station calls it after each stored trial, so a log deleted by another
        program holds as little as possible (the watchdog keeps the rest)."""
        with self._lock:
            self._require_sound("copying the log into the file")
            with translate_sqlite_errors("copying the log into the file", self._where):
                busy, log, done = self._require_open("copying the log into the file").execute(
                    "PRAGMA wal_checkpoint(PASSIVE)").fetchone()
            self._require_sound("copying the log into the file")
            return not busy and log == done

    def _require_sound(self, action: str) -> None:
        lost = self.check_storage()
        if lost is not None:
            raise StorageLostError(f"{action}: {lost.describe()}")

    def reopen(self) -> None:
        """After :meth:`check_storage` found the files lost: close the connection (without
        its checkpoint, which would write the orphaned log over the file) and open the
        database at the path again. Raises ``StoreError`` (still lost) when the file there
        cannot be opened or is another station's database."""
        with self._lock:
            if self._watch is None or self._watch.lost is None:
                return
            if self._depth:
                raise StoreError("reopening the database cannot run inside a transaction")
            old_id = self._station_id_seen
            if self._conn is not None:
                # first: a new connection in this process would share the orphaned -shm
                close_without_checkpoint(self._conn)
                self._conn = None  # type: ignore[assignment]
            conn = connect(self._path, create=False, readonly=False,
                           busy_timeout_s=self._busy_timeout_s, now=self.now)
            try:
                with translate_sqlite_errors("reopening the database", self._where):
                    row = conn.execute("SELECT value FROM meta WHERE key = 'station_id'"
                                       ).fetchone()
                if old_id is not None and (row is None or row[0] != old_id):
                    raise StoreError(f"{self._where} is now another station's database "
                                     "(a different station_id): not writing into it")
            except BaseException:
                conn.close()
                raise
            self._conn = conn
            self._db = sqlite_utils.Database(conn, recursive_triggers=False,
                                             execute_plugins=False)
            self._watch.arm()

    @functools.cached_property
    def _station_id_seen(self) -> str | None:
        """The file's station_id as first read through this store (reopen compares)."""
        with self._lock, translate_sqlite_errors("reading", self._where):
            row = self._require_open("reading").execute(
                "SELECT value FROM meta WHERE key = 'station_id'").fetchone()
        return None if row is None else row[0]

    def backup_to(self, destination: str | Path) -> Path:
        """Write a consistent copy of the whole database to ``destination`` (SQLite's online
        backup API, through a read-only connection of its own, so any thread may call it
        while the station records). Returns the destination path."""
        destination = Path(destination)
        try:
            create_private_file(destination)  # the copy holds the same private data
        except OSError as err:
            raise StoreError(f"cannot create {destination}: {err.strerror}") from err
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

    # -- transactions --------------------------------------------------------------------

    @contextlib.contextmanager
    def atomic(self) -> Iterator[Self]:
        """Run the block in one transaction; nested blocks use savepoints.

        Any exception rolls back the innermost block and propagates. The outermost block
        takes the write lock at once (``BEGIN IMMEDIATE``), so it never fails halfway
        for lock upgrades.
        """
        with self._lock:
            self._require_writable("starting a transaction")
            if self._depth == 0:
                yield from self._outer_transaction()
            else:
                yield from self._savepoint()

    @property
    def in_transaction(self) -> bool:
        """True while a transaction is open on the connection (inside :meth:`atomic`)."""
        return self._conn is not None and self._conn.in_transaction

    def _outer_transaction(self) -> Iterator[Self]:
        self._require_sound("starting a transaction")  # never commit into a lost log
        with translate_sqlite_errors("starting a transaction", self._where):
            self._conn.execute("BEGIN IMMEDIATE")
        self._depth = 1
        try:
            yield self
            with translate_sqlite_errors("committing", self._where):
                self._conn.execute("COMMIT")
            # committed into a log that was deleted meanwhile is not on disk: a failure
            self._require_sound("committing")
        except BaseException:
            if self._conn.in_transaction:
                self._conn.execute("ROLLBACK")
            raise
        finally:
            self._depth = 0

    def _savepoint(self) -> Iterator[Self]:
        name = f"station_sp_{self._depth}"
        self._conn.execute(f"SAVEPOINT {name}")
        self._depth += 1
        try:
            yield self
        except BaseException:
            if self._conn.in_transaction:
                self._conn.execute(f"ROLLBACK TO {name}")
                self._conn.execute(f"RELEASE {name}")
            raise
        else:
            self._conn.execute(f"RELEASE {name}")
        finally:
            self._depth -= 1

    @contextlib.contextmanager
    def _tx(self, action: str) -> Iterator[sqlite3.Connection]:
        self._require_writable(action)
        with translate_sqlite_errors(action, self._where), self.atomic():
            yield self._conn

    def _require_open(self, action: str) -> sqlite3.Connection:
        if self._conn is None and self._watch is not None and self._watch.lost is not None:
            raise StorageLostError(f"{action}: {self._watch.lost.describe()}; reopening "
                                   f"{self._where} failed (retried)")
        if self._conn is None:
            raise StoreError(f"{action}: the store {self._where} is closed")
        return self._conn

    def _require_writable(self, action: str) -> None:
        self._require_open(action)
        if self._readonly:
            raise StoreReadOnlyError(f"{action}: {self._where} was opened read-only")

    def _require_row(self, table: str, row_id: Any, what: str) -> None:
        if self._conn.execute(f"SELECT 1 FROM {table} WHERE id = ?", (row_id,)).fetchone() is None:
            raise UnknownRowError(f"there is no {what} with id {row_id} in {self._where}")

    def _insert(self, table: str, row: dict[str, Any]) -> int:
        return int(self._db[table].insert(row).last_pk)  # type: ignore[union-attr]

    def _update(self, table: str, row_id: int, what: str, sql_set: str, params: tuple) -> None:
        cur = self._conn.execute(f"UPDATE {table} SET {sql_set} WHERE id = ?", (*params, row_id))
        if cur.rowcount == 0:
            raise UnknownRowError(f"there is no {what} with id {row_id} in {self._where}")

    # -- reads ---------------------------------------------------------------------------

    def _rows(self, sql: str, params: Sequence[Any] = ()) -> list[dict[str, Any]]:
        with self._lock, translate_sqlite_errors("reading", self._where):
            cursor = self._require_open("reading").execute(sql, tuple(params))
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

    def samples_of(self, trial_id: int) -> list[tuple]:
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

    def unfinished_sessions(self) -> list[dict[str, Any]]:
        """Sessions that can be resumed (status consented/running/paused/break/fitting/interrupted)."""
        marks = ", ".join("?" for _ in UNFINISHED_SESSION_STATUSES)
        return self._rows(
            f"SELECT * FROM sessions WHERE status IN ({marks}) ORDER BY id",
            tuple(UNFINISHED_SESSION_STATUSES),
        )

    def sessions_with_status(self, *statuses: str) -> list[dict[str, Any]]:
        """Sessions in any of ``statuses`` with their participant's code, oldest first:
        ``id``, ``code``, ``codes`` (``"A + B"`` for two participants), ``protocol_name``,
        ``status``, ``started_at``, ``input_source``, ``synthetic``."""
        if not statuses:
            raise StoreError("sessions_with_status needs at least one status")
        for status in statuses:
            require_in(status, SESSION_STATUSES, "session status")
        marks = ", ".join("?" for _ in statuses)
        return self._rows(
            "SELECT s.id, p.code, p.code || COALESCE(' + ' || q.code, '') AS codes, "
            "s.protocol_name, s.status, s.started_at, s.input_source, "
            "s.synthetic FROM sessions s JOIN participants p ON p.id = s.participant_id "
            "LEFT JOIN participants q ON q.id = s.second_participant_id "
            f"WHERE s.status IN ({marks}) ORDER BY s.id", tuple(str(s) for s in statuses))

    def session_overview(self) -> list[dict[str, Any]]:
        """One line per session, oldest first: ``id``, ``codes`` (``"A"``, or ``"A + B"``
        for two participants), ``status``, ``block_order`` and ``n_trials`` stored."""
        return self._rows(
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

    def consents_of(self, session_id: int) -> list[dict[str, Any]]:
        """The consent answers of a session (who, version, text hash, agreed), in the order
        they were given."""
        return self._rows("SELECT * FROM consents WHERE session_id = ? ORDER BY id",
                          (session_id,))

    def completed_block_orders(
        self, protocol_name: str, *, synthetic: bool | None = None
    ) -> list[tuple[str, ...]]:
        """Block orders of the completed sessions of a protocol, oldest first.

        ``synthetic`` filters on the session's synthetic flag (``None``: all sessions).
        Counterbalancing chooses the next order from these.
        """
        sql = "SELECT block_order FROM sessions WHERE status = ? AND protocol_name = ?"
        params: tuple = (SessionStatus.COMPLETED.value, protocol_name)
        if synthetic is not None:
            sql += " AND synthetic = ?"
            params += (int(synthetic),)
        return [tuple(r["block_order"]) for r in self._rows(sql + " ORDER BY id", params)]

    def synthetic_truth(self, participant_id: int) -> dict[str, Any] | None:
        """The simulated participant's true generator parameters (``params`` decoded), or
        None (a real participant, or a file older than schema 4)."""
        if not self._rows("SELECT 1 AS present FROM sqlite_master WHERE type = 'table' "
                          "AND name = 'synthetic_truth'"):
            return None
        rows = self._rows("SELECT * FROM synthetic_truth WHERE participant_id = ?",
                          (participant_id,))
        return rows[0] if rows else None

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

    def clock_readings_of(self, session_id: int) -> list[dict[str, Any]]:
        """The clock readings of a session (station / LSL / Unix clock side by side), oldest
        first."""
        return self._rows("SELECT * FROM clock_readings WHERE session_id = ? ORDER BY id",
                          (session_id,))

    def count(self, table: str) -> int:
        """Number of rows of one of the schema's tables."""
        if table not in TABLES:
            raise StoreError(f"unknown table {table!r}; tables: {', '.join(TABLES)}")
        return self._rows(f"SELECT count(*) AS n FROM {table}")[0]["n"]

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
                participants=self._rows("SELECT id, code, synthetic FROM participants"),
                sessions=self._rows(
                    f"SELECT * FROM sessions {'WHERE id = ?' if one else ''} ORDER BY id", args),
                blocks=self._rows(
                    f"SELECT * FROM blocks {by_session} ORDER BY session_id, ordinal", args),
                trials=self._rows(
                    "SELECT t.*, b.session_id FROM trials t JOIN blocks b ON b.id = t.block_id "
                    f"{'WHERE b.session_id = ?' if one else ''} "
                    "ORDER BY b.session_id, b.ordinal, t.ordinal", args),
                tlx=self._rows(f"SELECT * FROM tlx {by_session} ORDER BY id", args),
                tlx_pairs=self._rows(f"SELECT * FROM tlx_pairs {by_session} ORDER BY id", args),
                fits=self._rows(f"SELECT * FROM fits {by_session} ORDER BY id", args),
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

    # -- writes: participants, sessions, consent -----------------------------------------

    def create_participant(self, code: str, *, synthetic: bool = False) -> int:
        """Register a participant by pseudonymous ``code`` (unique); return its id."""
        require_text(code, "participant code")
        with self._tx(f"registering participant {code!r}"):
            if self.participant_by_code(code) is not None:
                raise DuplicateParticipantError(
                    f"participant code {code!r} is already used in {self._where}; codes are unique"
                )
            return self._insert(
                "participants", {"code": code, "synthetic": int(synthetic), "created_at": self.now()}
            )

    def create_session(
        self,
        participant_id: int,
        protocol_name: str,
        protocol_text: str,
        block_order: Sequence[str],
        seed: int,
        *,
        protocol_sha256: str | None = None,
        input_source: str | None = None,
        synthetic: bool = False,
        second_participant_id: int | None = None,
        status: str = SessionStatus.REGISTERED,
        purpose: str = SessionPurpose.STUDY,
    ) -> int:
        """Register a session; return its id. ``started_at`` is now (registration time).

        ``protocol_sha256`` defaults to the SHA-256 of ``protocol_text`` (UTF-8);
        ``block_order`` is the list of block kinds in presentation order; ``input_source``
        is one of :data:`~station.vocabulary.INPUT_SOURCES` (default:
        :func:`default_input_source` of ``synthetic``); ``purpose`` is one of
        :data:`~station.vocabulary.SESSION_PURPOSES` (study, pilot, test, demo).
        """
        require_in(status, SESSION_STATUSES, "session status")
        require_in(purpose, SESSION_PURPOSES, "session purpose")
        if input_source is None:
            input_source = default_input_source(synthetic)
        require_in(input_source, INPUT_SOURCES, "session input source")
        for kind in block_order:
            require_in(kind, BLOCK_KINDS, "block kind in block_order")
        seed = plain(seed)
        if not isinstance(seed, int) or not INT64_RANGE[0] <= seed <= INT64_RANGE[1]:
            raise ConstraintError(f"session seed must be a 64-bit signed integer, got {seed!r}")
        require_text(protocol_text, "protocol text")
        row = {
            "participant_id": participant_id,
            "second_participant_id": second_participant_id,
            "protocol_name": protocol_name,
            "protocol_sha256": protocol_sha256 or sha256_hex(protocol_text),
            "protocol_text": protocol_text,
            "block_order": to_json(list(block_order), "block_order"),
            "seed": seed,
            "status": str(status),
            "input_source": str(input_source),
            "synthetic": int(synthetic),
            "started_at": self.now(),
        }
        if purpose != SessionPurpose.STUDY:  # study is the column's default
            row["purpose"] = str(purpose)
        with self._tx(f"registering a session of protocol {protocol_name!r}"):
            self._require_row("participants", participant_id, "participant")
            if second_participant_id is not None:
                self._require_row("participants", second_participant_id, "participant")
            return self._insert("sessions", row)

    def set_session_status(self, session_id: int, status: str, ended: bool = False) -> None:
        """Set a session's status; with ``ended`` also stamp ``ended_at`` = now."""
        require_in(status, SESSION_STATUSES, "session status")
        with self._tx(f"setting session {session_id} to {status!r}"):
            if ended:
                self._update("sessions", session_id, "session", "status = ?, ended_at = ?",
                             (status, self.now()))
            else:
                self._update("sessions", session_id, "session", "status = ?", (status,))

    def record_consent(
        self, session_id: int, participant_id: int, consent_version: str, consent_text: str,
        agreed: bool, *, method: str = ConsentMethod.SCREEN, confirmed_by: str | None = None,
    ) -> int:
        """Store the consent form shown (full text and its SHA-256) and the answer; return id.

        ``method``: how it was given (:class:`~station.vocabulary.ConsentMethod`); a paper
        form names who recorded it (``confirmed_by``), an answer on screen names nobody."""
        require_text(consent_text, "consent text")
        if method not in CONSENT_METHODS:
            raise ConstraintError(f"consent method {method!r} is not one of "
                                  f"{', '.join(CONSENT_METHODS)}")
        if (method == ConsentMethod.PAPER) != bool(confirmed_by and str(confirmed_by).strip()):
            raise ConstraintError("a paper consent names who recorded it (confirmed_by); "
                                  "an answer on screen does not")
        row = {
            "session_id": session_id,
            "participant_id": participant_id,
            "consent_version": consent_version,
            "consent_text": consent_text,
            "text_sha256": sha256_hex(consent_text),
            "agreed": int(bool(agreed)),
            "at": self.now(),
        }
        if method != ConsentMethod.SCREEN:  # the column's default: files before version 8
            row.update(method=str(method), confirmed_by=str(confirmed_by).strip())
        with self._tx(f"recording consent of session {session_id}"):
            self._require_row("sessions", session_id, "session")
            self._require_row("participants", participant_id, "participant")
            return self._insert("consents", row)

    # -- blocks ------------------------------------------------------------------------------

    def create_block(
        self,
        session_id: int,
        ordinal: int,
        kind: str,
        n_trials_planned: int,
        *,
        leader_coefficient: float | None = None,
        obstacles: bool = True,
        show_partner_plan: bool = False,
        fit_id: int | None = None,
        participant_id: int | None = None,
    ) -> int:
        """Add a (pending) block to a session; return its id. (session, ordinal) is unique.

        ``participant_id``: who does the block alone in a two-participant session."""
        require_in(kind, BLOCK_KINDS, "block kind")
        row = {
            "session_id": session_id,
            "ordinal": plain(ordinal),
            "kind": kind,
            "leader_coefficient": plain(leader_coefficient),
            "n_trials_planned": plain(n_trials_planned),
            "obstacles": int(bool(obstacles)),
            "show_partner_plan": int(bool(show_partner_plan)),
            "fit_id": fit_id,
            "status": BlockStatus.PENDING.value,
            "participant_id": participant_id,
        }
        with self._tx(f"creating block {ordinal} of session {session_id}"):
            self._require_row("sessions", session_id, "session")
            if fit_id is not None:
                self._require_row("fits", fit_id, "fit")
            if participant_id is not None:
                self._require_row("participants", participant_id, "participant")
            return self._insert("blocks", row)

    def make_room_for_block(self, session_id: int, ordinal: int) -> None:
        """Move the session's blocks at ``ordinal`` and later one place back, so a block can
        be created at ``ordinal`` (a repeated individual block runs right after the one it
        repeats; ordinals stay the run order)."""
        with self._tx(f"making room for block {ordinal} of session {session_id}"):
            # two steps: UNIQUE (session_id, ordinal) is checked row by row
            self._conn.execute("UPDATE blocks SET ordinal = ordinal + 1000000 "
                               "WHERE session_id = ? AND ordinal >= ?", (session_id, ordinal))
            self._conn.execute("UPDATE blocks SET ordinal = ordinal - 999999 "
                               "WHERE session_id = ? AND ordinal >= 1000000", (session_id,))

    def set_block_status(self, block_id: int, status: str) -> None:
        """Set a block's status; ``running`` stamps ``started_at`` once, an end state ``ended_at``."""
        require_in(status, BLOCK_STATUSES, "block status")
        now = self.now()
        with self._tx(f"setting block {block_id} to {status!r}"):
            if status == BlockStatus.RUNNING:
                self._update("blocks", block_id, "block",
                             "status = ?, started_at = COALESCE(started_at, ?)", (status, now))
            elif status in (BlockStatus.COMPLETED, BlockStatus.ABORTED):
                self._update("blocks", block_id, "block", "status = ?, ended_at = ?", (status, now))
            else:
                self._update("blocks", block_id, "block", "status = ?", (status,))

    def set_block_fit(self, block_id: int, fit_id: int | None) -> None:
        """Record which fit's parameters drive the partner in this block."""
        with self._tx(f"setting the fit of block {block_id}"):
            if fit_id is not None:
                self._require_row("fits", fit_id, "fit")
            self._update("blocks", block_id, "block", "fit_id = ?", (fit_id,))

    # -- trials ------------------------------------------------------------------------------

    def write_trial(self, trial: Mapping[str, Any], samples: Sequence[Sequence[Any]],
                    clock_s: Sequence[float] | None = None,
                    device_seq: Sequence[tuple[int | None, int | None]] | None = None) -> int:
        """Store one finished trial and all its samples in one transaction; return its id.

        ``trial`` maps ``trials`` column names to values (``n_samples`` is set from
        ``samples``; ``ended_at`` defaults to now). Each sample is a tuple in
        :data:`~station.vocabulary.SAMPLE_COLUMNS` order. If the block already has a
        trial with this ordinal, :class:`DuplicateTrialError` is raised and nothing is
        written. ``clock_s``: the station clock at each sample's step (``samples.clock_s``);
        ``device_seq``: per sample, the sequence numbers of the device packets behind its
        fhx/fhy and fh2x/fh2y (``samples.device_seq``, ``device2_seq``; None: no packet).
        """
        row = self._trial_row(trial, samples)
        if clock_s is not None and len(clock_s) != len(samples):
            raise ConstraintError(f"{len(clock_s)} sample clock times for {len(samples)} samples")
        if device_seq is not None and len(device_seq) != len(samples):
            raise ConstraintError(f"{len(device_seq)} device sequence numbers for "
                                  f"{len(samples)} samples")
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
            if device_seq is not None:
                stamps = clock_s if clock_s is not None else [None] * len(samples)
                conn.executemany(_INSERT_DEVICE_SAMPLES,
                                 [(trial_id, *s, c, *q)
                                  for s, c, q in zip(samples, stamps, device_seq)])
            elif clock_s is None:
                conn.executemany(_INSERT_SAMPLES, [(trial_id, *s) for s in samples])
            else:
                conn.executemany(_INSERT_STAMPED_SAMPLES,
                                 [(trial_id, *s, c) for s, c in zip(samples, clock_s)])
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

    # -- workload, fits, events ----------------------------------------------------------------

    def record_tlx(
        self,
        session_id: int,
        block_id: int,
        participant_id: int,
        ratings: Mapping[str, int],
        raw_score: float,
        weighted_score: float | None = None,
    ) -> int:
        """Store one NASA-TLX form (six ratings 0..100 in steps of 5, scores); return its id."""
        if set(ratings) != set(TLX_SCALES):
            raise ConstraintError(
                f"TLX ratings must have exactly the scales {', '.join(TLX_SCALES)}; "
                f"got {', '.join(sorted(ratings))}"
            )
        row = {s: plain(ratings[s]) for s in TLX_SCALES}
        row.update(session_id=session_id, block_id=block_id, participant_id=participant_id,
                   raw_score=plain(raw_score), weighted_score=plain(weighted_score),
                   submitted_at=self.now())
        with self._tx(f"recording the TLX of block {block_id}"):
            self._require_row("sessions", session_id, "session")
            self._require_row("blocks", block_id, "block")
            self._require_row("participants", participant_id, "participant")
            return self._insert("tlx", row)

    def set_tlx_weighted_score(self, tlx_id: int, weighted_score: float | None) -> None:
        """Set a stored TLX form's weighted score (its pairwise comparisons came after it)."""
        with self._tx(f"setting the weighted score of TLX {tlx_id}"):
            self._update("tlx", tlx_id, "TLX form", "weighted_score = ?",
                         (plain(weighted_score),))

    def record_tlx_pairs(
        self,
        session_id: int,
        participant_id: int,
        pairs: Iterable[tuple[str, str, str, int]],
        *,
        block_id: int | None = None,
    ) -> list[int]:
        """Store the TLX pairwise choices ``(scale_a, scale_b, chosen, presented_index)``."""
        now = self.now()
        rows = []
        for scale_a, scale_b, chosen, index in pairs:
            for scale in (scale_a, scale_b):
                require_in(scale, TLX_SCALES, "TLX scale")
            if chosen not in (scale_a, scale_b):
                raise ConstraintError(f"TLX pair choice {chosen!r} is neither {scale_a!r} nor {scale_b!r}")
            rows.append({"session_id": session_id, "participant_id": participant_id,
                         "block_id": block_id, "scale_a": scale_a, "scale_b": scale_b,
                         "chosen": chosen, "presented_index": plain(index), "at": now})
        with self._tx(f"recording the TLX pair choices of session {session_id}"):
            self._require_row("sessions", session_id, "session")
            self._require_row("participants", participant_id, "participant")
            if block_id is not None:
                self._require_row("blocks", block_id, "block")
            return [self._insert("tlx_pairs", r) for r in rows]

    def record_fit(
        self,
        session_id: int,
        source_block_id: int,
        params: Mapping[str, Any],
        rmse_m: float | None,
        *,
        n_trials: int,
        fit_seconds: float | None = None,
        detail: Mapping[str, Any] | None = None,
        accepted: bool | None = None,
    ) -> int:
        """Store fitted OA parameters (a JSON object) with their fit error; return the fit id."""
        row = {
            "session_id": session_id,
            "source_block_id": source_block_id,
            "params": to_json(dict(params), "fit params"),
            "rmse_m": plain(rmse_m),
            "n_trials": plain(n_trials),
            "fit_seconds": plain(fit_seconds),
            "accepted": None if accepted is None else int(bool(accepted)),
            "detail": to_json(dict(detail or {}), "fit detail"),
            "created_at": self.now(),
        }
        with self._tx(f"recording a fit of session {session_id}"):
            self._require_row("sessions", session_id, "session")
            self._require_row("blocks", source_block_id, "block")
            return self._insert("fits", row)

    def set_fit_accepted(self, fit_id: int, accepted: bool | None) -> None:
        """Record the operator's decision on a fit (``None``: undecided)."""
        value = None if accepted is None else int(bool(accepted))
        with self._tx(f"setting fit {fit_id} accepted"):
            self._update("fits", fit_id, "fit", "accepted = ?", (value,))

    def record_clock_reading(
        self, session_id: int, reason: str, *, station_clock_s: float,
        lsl_clock_s: float | None, unix_s: float, uncertainty_s: float,
        block_id: int | None = None,
    ) -> int:
        """Store one reading of the three clocks side by side (see ``clock_readings``);
        ``reason`` is a :class:`~station.vocabulary.ClockReadingReason`."""
        require_in(reason, CLOCK_READING_REASONS, "clock reading reason")
        row = {"session_id": session_id, "block_id": block_id, "reason": str(reason),
               "station_clock_s": float(station_clock_s),
               "lsl_clock_s": None if lsl_clock_s is None else float(lsl_clock_s),
               "unix_s": float(unix_s), "uncertainty_s": float(uncertainty_s),
               "at": self.now()}
        with self._tx(f"recording a clock reading ({reason})"):
            self._require_row("sessions", session_id, "session")
            if block_id is not None:
                self._require_row("blocks", block_id, "block")
            return self._insert("clock_readings", row)
    def record_synthetic_truth(self, participant_id: int, generator: str,
                               params: Mapping[str, Any]) -> None:
        """Store a simulated participant's true generator parameters (once per participant)."""
        require_text(generator, "generator")
        row = {"participant_id": participant_id, "generator": generator,
               "params": to_json(dict(params), "synthetic truth params"), "created_at": self.now()}
        with self._tx(f"recording the synthetic truth of participant {participant_id}"):
            self._require_row("participants", participant_id, "participant")
            self._insert("synthetic_truth", row)

    def log_event(
        self, session_id: int | None, kind: str, detail: Mapping[str, Any] | None = None
    ) -> int:
        """Append to the audit trail (``session_id`` ``None`` for station-level events)."""
        require_text(kind, "event kind")
        row = {"session_id": session_id, "at": self.now(), "kind": kind,
               "detail": to_json(dict(detail or {}), "event detail")}
        with self._tx(f"logging event {kind!r}"):
            if session_id is not None:
                self._require_row("sessions", session_id, "session")
            return self._insert("events", row)


    # -- study hygiene: exclusion from results, deletion on request --------------------------

    def exclude_session(self, session_id: int, reason: str) -> int:
        """Exclude a session from the study's results with ``reason`` (an event; nothing is
        deleted or changed); return the event id. Refused if it is already excluded."""
        reason = _reason(reason, "an exclusion")
        with self._tx(f"excluding session {session_id}"):
            self._require_row("sessions", session_id, "session")
            current = self.exclusions().get(session_id)
            if current is not None:
                raise ConstraintError(f"session {session_id} is already excluded "
                                      f"(reason: {current}); revoke that first to change it")
            return self.log_event(session_id, EXCLUDED_EVENT, {"reason": reason})

    def revoke_exclusion(self, session_id: int, reason: str) -> int:
        """Take a session's exclusion back (a later event; the exclusion stays in the audit
        trail); return the event id. Refused if the session is not excluded."""
        reason = _reason(reason, "revoking an exclusion")
        with self._tx(f"revoking the exclusion of session {session_id}"):
            self._require_row("sessions", session_id, "session")
            if session_id not in self.exclusions():
                raise ConstraintError(f"session {session_id} is not excluded")
            return self.log_event(session_id, EXCLUSION_REVOKED_EVENT, {"reason": reason})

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

    def session_purposes(self) -> list[dict[str, Any]]:
        """Every session, oldest first: ``id``, ``code`` (the first participant's),
        ``codes`` (``"A + B"`` for two participants), ``purpose``, ``status`` (what the
        console's Data folder lists)."""
        return self._rows("SELECT s.id, p.code, p.code || COALESCE(' + ' || q.code, '') AS "
                          "codes, s.purpose, s.status FROM sessions s "
                          "JOIN participants p ON p.id = s.participant_id "
                          "LEFT JOIN participants q ON q.id = s.second_participant_id "
                          "ORDER BY s.id")

    def participant_deletion_plan(self, code: str) -> erasure.ParticipantDeletion:
        """What :meth:`delete_participant` would remove for this code (rows per table and
        the sessions); :class:`UnknownRowError` for an unknown code."""
        with self._lock, self._read_snapshot("planning a deletion") as conn:
            return erasure.plan(conn, self._participant_id(code))

    def delete_participant(self, code: str) -> erasure.ParticipantDeletion:
        """Delete every row of the participant with this code and their bytes from the file
        and its log (:mod:`station.store.erasure`); leave one ``participant_deleted`` event
        with the time and the rows removed per table. Refused (nothing changes) while one
        of their sessions is open (consented, running, paused, break, fitting).
        """
        with self._lock:
            conn = self._require_open("deleting a participant")
            self._require_writable("deleting a participant")
            if self._depth:
                raise StoreError("deleting a participant cannot run inside a transaction "
                                 "(the file is rebuilt afterwards)")
            pid = self._participant_id(code)
            previous = conn.execute("PRAGMA secure_delete").fetchone()[0]
            conn.execute("PRAGMA secure_delete = ON")
            try:
                with self._tx("deleting a participant"):
                    open_ = self._rows(
                        "SELECT id, status FROM sessions WHERE (participant_id = ? OR "
                        f"second_participant_id = ?) AND status IN ({', '.join('?' * 5)})",
                        (pid, pid, *map(str, _OPEN_STATUSES)))
                    if open_:
                        s = open_[0]
                        raise ConstraintError(
                            f"session {s['id']} of this participant is {s['status']}: abort it "
                            "first (or, if no station runs it, start `station serve` once: it "
                            "marks it interrupted); nothing was deleted")
                    removed = erasure.delete_rows(conn, pid)
                    sessions = removed.get("sessions", 0)
                    redacted = erasure.redact_events(conn, code)
                    self.log_event(None, erasure.DELETED_EVENT, {
                        "reason": "deleted on the participant's request",
                        "sessions": sessions, "rows_removed": removed,
                        "other_events_redacted": redacted})
                with translate_sqlite_errors("cleaning the file after a deletion", self._where):
                    clean = erasure.scrub_file(conn)
            finally:
                conn.execute(f"PRAGMA secure_delete = {int(previous)}")
        return erasure.ParticipantDeletion((), removed, redacted, clean)

    def _participant_id(self, code: str) -> int:
        row = self.participant_by_code(code)
        if row is None:
            raise UnknownRowError(f"there is no participant with code {code!r} in {self._where}")
        return int(row["id"])


def _reason(reason: str, what: str) -> str:
    text = reason.strip() if isinstance(reason, str) else ""
    if not text:
        raise ConstraintError(f"{what} needs a reason (a short text saying why)")
    return text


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

