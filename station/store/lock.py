"""One station per database: an exclusive ``flock`` on ``<db>.lock``, beside the database.

A second station on the same file would take the first one's live session for abandoned
(``serve`` marks it interrupted at start-up and could resume it: two engines, one session).
So ``station serve`` and ``station simulate`` hold this lock while their store is open, and
a second one is refused with one line naming the holder (PID, since when, URL).

The lock is ``flock`` on a separate, owner-only file, never a lock on the database file
itself (SQLite's own POSIX locks live there, and any extra descriptor of the database file
closed in this process would drop them). The kernel releases a ``flock`` when its holder
dies, ``kill -9`` included, so a lock file left by a dead station never blocks a start:
the file stays (deleting it would race with a station starting), only the lock counts.
The file's text (JSON) only names the holder for the message.
"""

from __future__ import annotations

import fcntl
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

from station.errors import StoreError
from station.store.clock import iso_utc, utc_now
from station.store.private import FILE_MODE


class StationBusyError(StoreError):
    """Another live station holds the database."""


def lock_path(db: Path) -> Path:
    """The lock file of the database ``db``: ``<db>.lock``."""
    return Path(f"{db}.lock")


@dataclass(frozen=True)
class Holder:
    """Who holds a database: what the lock file says."""

    pid: int | None
    since: str | None
    command: str | None
    url: str | None

    def describe(self) -> str:
        pid = "an unknown PID (it is starting)" if self.pid is None else f"PID {self.pid}"
        parts = [f"`station {self.command}`" if self.command else "a station", pid]
        if self.since:
            parts.append(f"since {self.since}")
        if self.url:
            parts.append(self.url)
        return ", ".join(parts)


def _read_holder(fd: int) -> Holder:
    try:
        info = json.loads(os.pread(fd, 4096, 0).decode("utf-8") or "{}")
    except (OSError, ValueError):
        info = {}
    if not isinstance(info, dict):
        info = {}
    pid = info.get("pid")
    return Holder(pid if isinstance(pid, int) else None, info.get("since"),
                  info.get("command"), info.get("url"))


def _busy(db: Path, holder: Holder) -> StationBusyError:
    return StationBusyError(
        f"{db} is in use by another station ({holder.describe()}); one station per "
        "database: stop that one first, or use another --db")


def refuse_if_held(db: Path) -> None:
    """Raise :class:`StationBusyError` if a live station holds ``db`` (creates nothing)."""
    path = lock_path(db)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return  # no lock file (or not readable): acquiring says what is wrong
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            raise _busy(db, _read_holder(fd)) from None
    finally:
        os.close(fd)  # a shared flock of ours, if taken, goes with it


class StationLock:
    """The held lock of one database; :meth:`release` (or process death) frees it."""

    def __init__(self, db: Path, fd: int, holder: Holder):
        self.db = db
        self.path = lock_path(db)
        self._fd: int | None = fd
        self.holder = holder

    @classmethod
    def acquire(cls, db: Path, command: str) -> StationLock:
        """Take the database's lock for ``station <command>``; :class:`StationBusyError`
        (one line naming the holder) if a live station has it."""
        db = Path(db)
        path = lock_path(db)
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, FILE_MODE)
        except OSError as err:
            raise StoreError(f"cannot create the lock file {path}: {err.strerror}") from None
        try:
            os.fchmod(fd, FILE_MODE)
            for attempt in range(20):
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    holder = _read_holder(fd)
                    # no holder named: a station writing its name, or another start's
                    # refuse_if_held peeking (a shared lock for a moment): look again
                    if holder.pid is not None or attempt == 19:
                        raise _busy(db, holder) from None
                    time.sleep(0.05)
        except BaseException:
            os.close(fd)
            raise
        lock = cls(db, fd, Holder(os.getpid(), iso_utc(utc_now())[:19].replace("T", " ")
                                  + " UTC", command, None))
        lock._write()
        return lock

    def set_url(self, url: str) -> None:
        """Name the station's URL in the lock file (known once its server runs)."""
        self.holder = Holder(self.holder.pid, self.holder.since, self.holder.command, url)
        self._write()

    def _write(self) -> None:
        if self._fd is None:
            return
        data = json.dumps({"pid": self.holder.pid, "since": self.holder.since,
                           "command": self.holder.command, "url": self.holder.url}).encode()
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, data, 0)

    def __del__(self) -> None:  # a store dropped without close() frees its lock too
        try:
            self.release()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        """Free the lock (idempotent); the file stays, emptied."""
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        try:
            os.ftruncate(fd, 0)
        except OSError:
            pass
        os.close(fd)  # closing the only descriptor of the open file frees the flock
