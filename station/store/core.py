"""The store's core: one connection, its lifecycle, and nested transactions.

Every write runs inside :meth:`StoreCore.atomic`: the outermost block is one
``BEGIN IMMEDIATE ... COMMIT``, nested blocks are savepoints, and any exception rolls the
innermost block back and propagates. sqlite3 errors come out as ``StoreError`` subclasses.
"""

from __future__ import annotations

import contextlib
import sqlite3
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Self

import sqlite_utils

from station.errors import StoreError
from station.store.clock import Clock, iso_utc, utc_now
from station.store.errors import StoreReadOnlyError, UnknownRowError, translate_sqlite_errors
from station.store.opening import connect


class StoreCore:
    """Connection, lifecycle and transactions of the store (the base of :class:`Store`).

    ``clock`` returns the current time (default: real UTC now); every stored timestamp
    comes from it, so tests and simulations control time. A store may be shared by
    threads: its methods serialize on an internal lock.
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
        self.db = sqlite_utils.Database(conn, recursive_triggers=False, execute_plugins=False)

    @classmethod
    def open(
        cls,
        path: str | Path,
        *,
        create: bool = True,
        readonly: bool = False,
        clock: Clock | None = None,
        busy_timeout_s: float = 5.0,
    ) -> Self:
        """Open (and with ``create``, create or migrate) the station database at ``path``.

        Raises :class:`NotAStationDatabaseError` for a file that is not SQLite or has no
        station tables, :class:`NewerSchemaError` for a newer schema,
        :class:`StoreReadOnlyError` for an unwritable location, all ``StoreError``.
        """
        path = Path(path)
        tick = clock or utc_now

        def now() -> str:
            return iso_utc(tick())

        conn = connect(
            path, create=create, readonly=readonly, busy_timeout_s=busy_timeout_s, now=now
        )
        return cls(conn, path, readonly=readonly, clock=tick)

    @property
    def path(self) -> Path:
        """The database file."""
        return self._path

    @property
    def readonly(self) -> bool:
        """True when opened read-only: every write raises :class:`StoreReadOnlyError`."""
        return self._readonly

    @property
    def connection(self) -> sqlite3.Connection:
        """The underlying connection (autocommit mode; prefer the methods of this class)."""
        return self._conn

    def now(self) -> str:
        """The store clock's current time, formatted as stored (ISO-8601 UTC, ms)."""
        return iso_utc(self._clock())

    def close(self) -> None:
        """Close the connection (idempotent). An open transaction is rolled back."""
        with self._lock:
            if self._conn is not None:
                self._conn.close()
                self._conn = None  # type: ignore[assignment]

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self._where!r}, readonly={self._readonly})"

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

    def _outer_transaction(self) -> Iterator[Self]:
        with translate_sqlite_errors("starting a transaction", self._where):
            self._conn.execute("BEGIN IMMEDIATE")
        self._depth = 1
        try:
            yield self
            with translate_sqlite_errors("committing", self._where):
                self._conn.execute("COMMIT")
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
        return int(self.db[table].insert(row).last_pk)  # type: ignore[union-attr]

    def _update(self, table: str, row_id: int, what: str, sql_set: str, params: tuple) -> None:
        cur = self._conn.execute(f"UPDATE {table} SET {sql_set} WHERE id = ?", (*params, row_id))
        if cur.rowcount == 0:
            raise UnknownRowError(f"there is no {what} with id {row_id} in {self._where}")
