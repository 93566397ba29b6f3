"""Finished trials that could not be stored yet, kept in memory and retried.

When storing a finished trial fails (disk full, database read-only, I/O error) the station
stops recording instead of running on silently: the controller pauses the block and hands
the trial to :class:`UnsavedTrials`, which keeps it (and every later one, in order) and is
due for a retry every :data:`STORAGE_RETRY_S` seconds. The operator can retry at once
(``RetryStorage``). Continue is refused while any trial is kept here. When the store's
watchdog found its log deleted or replaced (:attr:`UnsavedTrials.lost`), the trials
committed but not yet in the database file are kept here too, and the retry reopens the
database first.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from station.errors import StoreError
from station.store.db import Store
from station.store.errors import DuplicateTrialError
from station.store.watchdog import StorageLost, StorageLostError

STORAGE_RETRY_S = 5.0
"""How often the worker retries storing trials kept in memory after a storage failure [s]."""


@dataclass(frozen=True)
class UnsavedTrial:
    """One finished trial as :meth:`SessionEngine.record_trial` takes it."""

    planned: Any
    done: Any
    started_at: str


class UnsavedTrials:
    """The finished trials of the current session that are not in the store yet, in order.

    Owned by the controller's worker thread (never used from another thread).
    """

    def __init__(self, clock: Callable[[], float]):
        self._clock = clock
        self._trials: list[UnsavedTrial] = []
        self.error: str | None = None
        """The last storage error while trials are kept (None once all are stored)."""
        self._retry_at: float | None = None

        self.lost: StorageLost | None = None
        """What the store's watchdog found (the log deleted or replaced), until the
        database is reopened; the kept trials wait for that."""

    def __len__(self) -> int:
        return len(self._trials)

    def __bool__(self) -> bool:
        """True while recording is stopped: trials are kept or the files are lost."""
        return bool(self._trials) or self.lost is not None

    def __getitem__(self, index: int) -> UnsavedTrial:
        return self._trials[index]

    def keep(self, trial: UnsavedTrial, err: Exception | str) -> None:
        """Keep ``trial`` after storing it failed with ``err``; the retry clock starts."""
        self._trials.append(trial)
        self._failed(err)

    def mark_lost(self, lost: StorageLost, committed: list[UnsavedTrial]) -> None:
        """The store's files were lost: keep ``committed`` (trials committed but not known
        to be in the database file) before those kept already; the retry clock starts."""
        have = {(t.planned.block_id, t.planned.ordinal) for t in self._trials}
        self._trials[:0] = [t for t in committed
                            if (t.planned.block_id, t.planned.ordinal) not in have]
        self.lost = lost
        self._failed(lost.message())

    def failed(self, err: Exception | str) -> None:
        """A retry failed with ``err``; the next is due in :data:`STORAGE_RETRY_S`."""
        self._failed(err)

    def append(self, trial: UnsavedTrial) -> None:
        """Keep ``trial`` behind those already kept (storage is known to be failing)."""
        self._trials.append(trial)

    def retry_due(self) -> bool:
        return bool(self) and self._retry_at is not None and \
            self._clock() >= self._retry_at

    def store_all(self, record: Callable[[Any, Any, str], object]) -> bool:
        """Store the kept trials in order with ``record(planned, done, started_at)``; True
        when none is left. On a failure the rest stay kept and the next retry is due in
        :data:`STORAGE_RETRY_S` seconds."""
        while self._trials:
            t = self._trials[0]
            try:
                record(t.planned, t.done, t.started_at)
            except DuplicateTrialError:
                pass  # an earlier attempt did commit (the error came after COMMIT)
            except StoreError as err:
                self._failed(err)
                return False
            self._trials.pop(0)
        self.error = None
        self._retry_at = None
        return True

    def message(self) -> str:
        """What the operator reads while trials are kept (empty when none is)."""
        n = len(self._trials)
        if self.lost is not None:
            return (f"RECORDING STOPPED: {self.lost.message()}. {n} finished "
                    f"trial{'s are' if n != 1 else ' is'} kept in memory and the block is "
                    f"paused; the station reopens the database and stores them every "
                    f"{STORAGE_RETRY_S:.0f} s; do not shut the station down.")
        if not n:
            return ""
        return (f"RECORDING STOPPED: {n} finished trial{'s' if n != 1 else ''} could not be "
                f"stored ({self.error}). The block is paused and the data are kept in "
                f"memory; fix the disk or the database (free space, permissions), the station "
                f"retries every {STORAGE_RETRY_S:.0f} s; do not shut the station down.")

    def _failed(self, err: Exception | str) -> None:
        self.error = str(err)
        self._retry_at = self._clock() + STORAGE_RETRY_S


STORAGE_CHECK_S = 0.25
"""How often the worker asks the store's watchdog whether its files are still on disk [s]."""


class StorageWatch:
    """The store's watchdog (:mod:`station.store.watchdog`) as the station's worker runs it,
    for the station's lifetime (the files can be lost with no session open).

    After each stored trial and at least every :data:`STORAGE_CHECK_S` it copies the log
    into the database file (then the trials committed since are safe) or finds the log
    deleted or replaced; the trials not known to be in the file then join
    :attr:`unsaved`, and the retry reopens the database before storing them.
    """

    def __init__(self, store: Store, clock: Callable[[], float]):
        self.store = store
        self._clock = clock
        self.unsaved = UnsavedTrials(clock)
        #: trials committed but not yet known to be in the database file itself (the log
        #: not yet copied into it): kept until it is, so a deleted log loses none of them
        self.unsynced: list[UnsavedTrial] = []
        self.next_check = 0.0

    def committed(self, trial: UnsavedTrial) -> None:
        """``trial`` was committed (it is in the log, maybe not yet in the file)."""
        self.unsynced.append(trial)

    def check(self) -> StorageLost | None:
        """Copy the log into the file, or find it lost: then the loss (newly found; its
        trials are in :attr:`unsaved`), else None (sound, busy, or known lost)."""
        self.next_check = self._clock() + STORAGE_CHECK_S
        if self.unsaved.lost is not None:
            return None
        try:
            if self.unsynced and self.store.sync_to_file():
                self.unsynced.clear()
            lost = self.store.check_storage()
        except StorageLostError:
            lost = self.store.check_storage()
        except StoreError:
            return None  # e.g. busy: the next check copies the log
        if lost is not None:
            self._mark_lost(lost)
        return lost

    @property
    def sound(self) -> bool:
        """The files are not known to be lost."""
        return self.unsaved.lost is None

    def keep(self, trial: UnsavedTrial, err: Exception) -> str:
        """Storing ``trial`` failed with ``err``: keep it (after the committed ones, if the
        files are lost); the error the operator is told."""
        why: Exception | str = err
        lost = self.store.check_storage()
        if lost is not None and self.unsaved.lost is None:
            self._mark_lost(lost)
            why = lost.message()
        self.unsaved.keep(trial, why)
        return str(why)

    def reopen_if_lost(self, event: Callable[[str, dict[str, Any]], None]) -> bool:
        """When the files were lost, reopen the database as it is on disk now (``event``
        logs it); False while that fails."""
        lost = self.unsaved.lost
        if lost is None:
            return True
        try:
            self.store.reopen()
        except StoreError as err:
            self.unsaved.failed(f"{lost.message()} (reopening: {err})")
            return False
        self.unsaved.lost = None
        event("storage_reopened", {"cause": lost.cause, "kept_trials": len(self.unsaved)})
        return True

    def _mark_lost(self, lost: StorageLost) -> None:
        self.unsaved.mark_lost(lost, self.unsynced)
        self.unsynced = []
