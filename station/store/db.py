"""The ``Store``: the one owner of the station's SQLite connection.

One public class: its life cycle here, its reads in :mod:`station.store.reads`, its
transactions and writes in :mod:`station.store.writes` (the two halves it is made of).
Nothing outside :mod:`station.store` touches the connection; a room that needs something
from the database asks for it by a method named for what it wants.

Every write method runs in its own transaction, or in the caller's when called inside
:meth:`Store.atomic` (the outermost block is one ``BEGIN IMMEDIATE ... COMMIT``, nested
blocks are savepoints). A trial and all of its samples are written in one transaction, so
a process killed at any moment leaves either the whole trial or nothing; WAL journaling
keeps the file consistent across such kills, and ``UNIQUE(block_id, ordinal)`` keeps every
finished trial there exactly once on resume. sqlite3 errors come out as ``StoreError``
subclasses. Rows come back as the frozen dataclasses of :mod:`station.store.rows` (fields
named as the columns); JSON columns (``block_order``, ``params``, ``detail``) are decoded,
0/1 flags stay integers.
"""

from __future__ import annotations

import functools
import sqlite3
import threading
from pathlib import Path
from typing import Self

import sqlite_utils

from station.errors import StoreError
from station.store.clock import Clock, iso_utc, utc_now
from station.store.errors import translate_sqlite_errors
from station.store.lock import StationLock
from station.store.opening import connect
from station.store.private import create_private_file
from station.store.reads import EXCLUDED_EVENT, EXCLUSION_REVOKED_EVENT, AnalysisRows
from station.store.watchdog import FileWatch, close_without_checkpoint
from station.store.writes import StoreWrites, default_input_source

__all__ = ["EXCLUDED_EVENT", "EXCLUSION_REVOKED_EVENT", "AnalysisRows", "Store",
           "default_input_source"]


class Store(StoreWrites):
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
