"""Open a station database file: refuse what is not ours, configure, migrate.

Everything that can go wrong when a path is handed to the store is decided here, before a
``Store`` exists, and reported as one :class:`~station.errors.StoreError` subclass.
"""

from __future__ import annotations

import os
import sqlite3
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import station
from station.errors import StoreError
from station.store.errors import (
    NewerSchemaError,
    NotAStationDatabaseError,
    StoreReadOnlyError,
    translate_sqlite_errors,
)
from station.store.private import create_private_file
from station.store.schema import APPLICATION_ID, MIGRATIONS, SCHEMA_VERSION

_SMALLEST_DATABASE_BYTES = 512
"""A non-empty SQLite database file holds at least one page (the smallest page: 512 bytes)."""


def connect(
    path: Path, *, create: bool, readonly: bool, busy_timeout_s: float, now: Callable[[], str]
) -> sqlite3.Connection:
    """Return a configured connection to the station database at ``path``.

    The connection is in autocommit mode (``isolation_level=None``): transactions are
    opened explicitly by ``Store.atomic``. Raises a ``StoreError`` subclass with a message
    that names the file and the rule for every way the path can be unusable.
    """
    exists = _check_path(path, create=create, readonly=readonly)
    if not exists:
        # owner-only before SQLite writes a byte (its -wal and -shm files take this mode)
        with translate_sqlite_errors("creating the database", str(path)):
            try:
                create_private_file(path)
            except OSError as err:
                raise StoreReadOnlyError(f"cannot create {path}: {err.strerror}") from err
    with translate_sqlite_errors("opening the database", str(path)):
        conn = _raw_connect(path, readonly=readonly, busy_timeout_s=busy_timeout_s)
    try:
        with translate_sqlite_errors("opening the database", str(path)):
            _check_header(conn, path)
        with translate_sqlite_errors("opening the database", str(path)):
            version = _check_identity(conn, path, may_initialize=create and not readonly)
            conn.execute("PRAGMA foreign_keys = ON")
            if not readonly:
                _use_wal(conn, path)
                conn.execute("PRAGMA synchronous = NORMAL")
            if version < SCHEMA_VERSION:
                if not readonly:
                    migrate(conn, now)
                elif version < 1:
                    raise StoreReadOnlyError(
                        f"{path} has schema {version} < {SCHEMA_VERSION} and needs an upgrade; "
                        "open it once without read-only to migrate it"
                    )
                # else read-only: an older station schema is read as it is (later migrations
                # add columns, which readers take as the file has them, and guards; 3 also
                # rewrites a stored input_source "mouse", which a read-only reader sees as is)
    except BaseException:
        conn.close()
        if not exists and path.exists() and path.stat().st_size == 0:
            path.unlink()
        raise
    return conn


def _check_path(path: Path, *, create: bool, readonly: bool) -> bool:
    try:
        path.stat()
    except FileNotFoundError:
        pass
    except OSError as err:  # a name too long, a loop of links: one line, not a traceback
        shown = str(path) if len(str(path)) <= 80 else str(path)[:77] + "..."
        raise StoreError(f"{shown}: not a usable database path "
                         f"({err.strerror or err})") from None
    if path.is_dir():
        raise NotAStationDatabaseError(f"{path} is a directory, not a station database")
    if not path.exists():
        if readonly or not create:
            raise StoreError(f"{path} does not exist (no station database there)")
        if not path.parent.is_dir():
            raise StoreReadOnlyError(
                f"cannot create {path}: the directory {path.parent} does not exist"
            )
        if not os.access(path.parent, os.W_OK):
            raise StoreReadOnlyError(f"cannot create {path}: {path.parent} is not writable")
        return False
    if not os.access(path, os.R_OK):
        raise StoreReadOnlyError(f"cannot read {path}: Permission denied")
    if 0 < path.stat().st_size < _SMALLEST_DATABASE_BYTES:
        # SQLite takes a file of a few bytes for an empty database (and would write to it)
        raise NotAStationDatabaseError(f"{path} is not a station database (not SQLite)")
    if not readonly and not (os.access(path, os.W_OK) and os.access(path.parent, os.W_OK)):
        raise StoreReadOnlyError(
            f"{path} is not writable (the file and its directory must be writable for WAL); "
            "fix the permissions or open it read-only"
        )
    return True


def _check_header(conn: sqlite3.Connection, path: Path) -> None:
    """Refuse a file that is not SQLite, asking SQLite itself (it reads the header).

    Never with a plain ``open()``: closing any descriptor of the database file drops every
    POSIX lock this process holds on it, so a read-only open next to the station's writing
    connection would leave that connection unlocked (another program could then delete the
    log it writes into). SQLite shares one descriptor per file among a process's connections.
    """
    try:
        conn.execute("PRAGMA schema_version").fetchone()
    except sqlite3.DatabaseError as err:
        if "not a database" in str(err).lower():
            raise NotAStationDatabaseError(
                f"{path} is not a station database (not SQLite, or its header is damaged)"
            ) from err
        raise


def _raw_connect(path: Path, *, readonly: bool, busy_timeout_s: float) -> sqlite3.Connection:
    target = path.resolve().as_uri() + "?mode=ro" if readonly else str(path)
    return sqlite3.connect(
        target,
        uri=readonly,
        timeout=busy_timeout_s,
        isolation_level=None,
        check_same_thread=False,
    )


def _check_identity(conn: sqlite3.Connection, path: Path, *, may_initialize: bool) -> int:
    """Return the file's schema version; raise unless it is (or may become) ours."""
    app_id = conn.execute("PRAGMA application_id").fetchone()[0]
    version = int(conn.execute("PRAGMA user_version").fetchone()[0])
    n_objects = conn.execute("SELECT count(*) FROM sqlite_master").fetchone()[0]
    if app_id != APPLICATION_ID:
        if n_objects:
            raise NotAStationDatabaseError(
                f"{path} is an SQLite database of another application, not a station "
                "database (it has no station tables)"
            )
        if not may_initialize:
            raise NotAStationDatabaseError(
                f"{path} is an empty SQLite file without station tables; "
                "open it with create=True to initialize it"
            )
        return 0
    if version > SCHEMA_VERSION:
        raise NewerSchemaError(
            f"{path} was written by a newer station (schema {version} > {SCHEMA_VERSION}); "
            "upgrade station"
        )
    return version


def _use_wal(conn: sqlite3.Connection, path: Path) -> None:
    mode = conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
    if str(mode).lower() != "wal":
        raise StoreError(
            f"{path}: cannot switch to WAL journal mode (got {mode!r}); "
            "put the database on a local file system"
        )


def migrate(conn: sqlite3.Connection, now: Callable[[], str]) -> list[int]:
    """Apply every pending migration in order, each in one transaction; return their versions.

    Safe against a concurrent opener: the version is re-read under the write lock.
    """
    applied = []
    for migration in MIGRATIONS:
        conn.execute("BEGIN IMMEDIATE")
        try:
            current = conn.execute("PRAGMA user_version").fetchone()[0]
            if migration.version <= current:
                conn.execute("ROLLBACK")
                continue
            for statement in split_sql(migration.sql):
                conn.execute(statement)
            if migration.version == 1:
                _init_meta(conn, now())
            conn.execute(
                "INSERT INTO migrations (version, name, applied_at) VALUES (?, ?, ?)",
                (migration.version, migration.name, now()),
            )
            conn.execute(f"PRAGMA application_id = {APPLICATION_ID}")
            conn.execute(f"PRAGMA user_version = {migration.version}")
            conn.execute("COMMIT")
        except BaseException:
            if conn.in_transaction:
                conn.execute("ROLLBACK")
            raise
        applied.append(migration.version)
    return applied


def _init_meta(conn: sqlite3.Connection, created_at: str) -> None:
    conn.executemany(
        "INSERT INTO meta (key, value) VALUES (?, ?)",
        [
            ("station_id", str(uuid.uuid4())),
            ("created_at", created_at),
            ("created_by", f"station {station.__version__}"),
        ],
    )


def split_sql(script: str) -> Iterator[str]:
    """Yield the complete statements of ``script`` (``executescript`` would commit)."""
    pending = ""
    for line in script.splitlines(keepends=True):
        pending += line
        if sqlite3.complete_statement(pending):
            statement = pending.strip()
            if statement:
                yield statement
            pending = ""
    if pending.strip():
        raise StoreError(f"incomplete SQL statement in a migration: {pending.strip()[:60]!r}")
