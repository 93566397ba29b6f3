"""The writing store's watchdog: is the log this connection writes into still on disk?

In WAL mode every commit goes into ``<db>-wal`` first. If another program deletes that file
(SQLite itself does, in a program that believes it is the database's last user: the bug
class of a process whose POSIX locks on the file were dropped), the station's connection
goes on committing into a file that no longer has a name: nothing since is on disk, and a
``kill -9`` loses it. The watchdog compares what is at the paths now with what the
connection opened (``os.stat``: device and inode, never an ``open()``, which would drop
this process's SQLite locks): the ``-wal`` (or ``-shm``) missing or another inode, or the
database file itself gone or replaced, is a :class:`StorageLost`, sticky until the store
reopens the database (:meth:`station.store.db.Store.reopen`).

A lost connection is closed without its usual checkpoint and log deletion (which would
write old pages over the file and delete the *new* log of whoever writes it now):
:func:`close_without_checkpoint`.
"""

from __future__ import annotations

import ctypes
import os
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path

from station.errors import StoreError


class StorageLostError(StoreError):
    """The database's log (or the file) was deleted or replaced under the open connection:
    nothing written since the last good check is on disk; writes are refused until the
    store reopens the database."""


@dataclass(frozen=True)
class StorageLost:
    """What the watchdog found, and since when nothing is known to be on disk."""

    cause: str  #: e.g. "the database's log file was deleted by another program"
    since_unix_s: float  #: the last check that found the files as opened (wall clock)
    since_monotonic_s: float  #: the same moment on ``time.monotonic``

    def describe(self) -> str:
        """The cause and since when (station's local time) nothing is on disk."""
        since = time.strftime("%H:%M:%S", time.localtime(self.since_unix_s))
        return f"{self.cause}; nothing since {since} is on disk yet"

    def message(self) -> str:
        """One line for the operator while the station keeps the data (console, stderr)."""
        return f"{self.describe()}; it is kept in memory and retried"


def _identity(path: str) -> tuple[int, int] | None:
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    return st.st_dev, st.st_ino


_NAMES = {"": "the database file", "-wal": "the database's log file",
          "-shm": "the database's shared-memory index file (-shm)"}


class FileWatch:
    """The identities of ``<db>``, ``<db>-wal`` and ``<db>-shm`` as the connection opened
    them, and :meth:`check` against the paths now. Not thread-safe (the store's lock)."""

    def __init__(self, path: Path):
        self._path = str(path)
        self._ids: dict[str, tuple[int, int] | None] = {}
        self.lost: StorageLost | None = None
        self.ok_unix_s = time.time()
        self.ok_monotonic_s = time.monotonic()

    def arm(self) -> None:
        """Record the files as they are now (right after the connection opened them)."""
        self._ids = {suffix: _identity(self._path + suffix) for suffix in _NAMES}
        self.lost = None
        self.ok_unix_s, self.ok_monotonic_s = time.time(), time.monotonic()

    def check(self) -> StorageLost | None:
        """The files compared with those opened; the first problem found is kept."""
        if self.lost is not None:
            return self.lost
        for suffix, name in _NAMES.items():
            was, now = self._ids.get(suffix), _identity(self._path + suffix)
            if was is None:
                if now is not None and suffix:
                    self._ids[suffix] = now  # SQLite made it after we looked: ours
                continue
            if now == was:
                continue
            what = "deleted" if now is None else "replaced"
            self.lost = StorageLost(f"{name} was {what} by another program",
                                    self.ok_unix_s, self.ok_monotonic_s)
            return self.lost
        self.ok_unix_s, self.ok_monotonic_s = time.time(), time.monotonic()
        return None


def _handle(conn: sqlite3.Connection) -> int | None:
    """The ``sqlite3 *`` of a CPython sqlite3 connection (its first field), checked by
    asking SQLite for the connection's file name; None when that does not work."""
    try:
        import _sqlite3

        lib = ctypes.CDLL(_sqlite3.__file__)
        ptr = ctypes.c_void_p.from_address(id(conn) + object.__basicsize__).value
        lib.sqlite3_db_filename.restype = ctypes.c_char_p
        lib.sqlite3_db_filename.argtypes = [ctypes.c_void_p, ctypes.c_char_p]
        name = lib.sqlite3_db_filename(ptr, b"main")
        (path,) = [row[2] for row in conn.execute("PRAGMA database_list") if row[1] == "main"]
        if not name or os.fsdecode(name) != path:
            return None
        return ptr
    except Exception:  # noqa: BLE001 - another Python or SQLite build: use the fallback
        return None


_SQLITE_DBCONFIG_NO_CKPT_ON_CLOSE = 1006
_kept_open: list[sqlite3.Connection] = []


def close_without_checkpoint(conn: sqlite3.Connection) -> None:
    """Close a connection whose log is gone without checkpointing or deleting ``-wal``.

    SQLite's close checkpoints and deletes the log when it finds itself the last user;
    here that would copy the orphaned log's pages into the file and delete a *new* log at
    the path. ``SQLITE_DBCONFIG_NO_CKPT_ON_CLOSE`` skips both; where it cannot be set (no
    ``sqlite3 *`` handle reachable), the connection is kept open, unused, instead.
    """
    with_lock = conn.in_transaction
    if with_lock:
        try:
            conn.execute("ROLLBACK")
        except sqlite3.Error:
            pass
    ptr = _handle(conn)
    if ptr is None:
        _kept_open.append(conn)
        return
    try:
        import _sqlite3

        lib = ctypes.CDLL(_sqlite3.__file__)
        lib.sqlite3_db_config.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_int,
                                          ctypes.POINTER(ctypes.c_int)]
        lib.sqlite3_db_config.restype = ctypes.c_int
        done = ctypes.c_int(-1)
        rc = lib.sqlite3_db_config(ptr, _SQLITE_DBCONFIG_NO_CKPT_ON_CLOSE, 1,
                                   ctypes.byref(done))
    except Exception:  # noqa: BLE001
        rc, done = 1, ctypes.c_int(0)
    if rc != 0 or done.value != 1:
        _kept_open.append(conn)
        return
    conn.close()
