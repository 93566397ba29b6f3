"""The store's failure kinds, and the one place that turns sqlite3 errors into them."""

from __future__ import annotations

import contextlib
import sqlite3
from collections.abc import Iterator

from station.errors import StoreError


class NotAStationDatabaseError(StoreError):
    """The file is not SQLite, or is SQLite without the station's tables."""


class NewerSchemaError(StoreError):
    """The file was written by a newer station; this code must not touch it."""


class StoreReadOnlyError(StoreError):
    """The database or its directory cannot be written (or was opened read-only)."""


class StoreFullError(StoreError):
    """The disk (or the database's page limit) is full; the transaction was rolled back."""


class StoreBusyError(StoreError):
    """Another connection held the write lock for longer than the busy timeout."""


class ConstraintError(StoreError):
    """A row breaks a rule of the schema (CHECK, NOT NULL, UNIQUE or FOREIGN KEY)."""


class DuplicateTrialError(ConstraintError):
    """A trial with this (block_id, ordinal) is already stored; nothing was written."""


class DuplicateParticipantError(ConstraintError):
    """A participant with this code already exists."""


class UnknownRowError(StoreError):
    """A referenced row (session, block, fit, ...) does not exist."""


@contextlib.contextmanager
def translate_sqlite_errors(action: str, where: str) -> Iterator[None]:
    """Re-raise any ``sqlite3.Error`` inside the block as the matching :class:`StoreError`.

    ``action`` says what was being done ("writing trial 3 of block 2"), ``where`` names the
    database file, so the message can be shown to the user as it is.
    """
    try:
        yield
    except sqlite3.Error as err:
        raise _translate(err, action, where) from err
    except UnicodeDecodeError as err:
        # sqlite3 decodes SQLite's error messages and text values as UTF-8; a damaged file
        # (e.g. a corrupted schema page quoted in "malformed database schema (...)") makes
        # that decoding fail instead
        raise NotAStationDatabaseError(
            f"{action}: {where} is damaged (it holds text that is not valid UTF-8)"
        ) from err


def _translate(err: sqlite3.Error, action: str, where: str) -> StoreError:
    # SQLite may quote stored text in its message (a damaged row, a schema): one short line
    text = " ".join(str(err).split())
    text = text if len(text) <= 160 else text[:157] + "..."
    low = text.lower()
    if "could not decode to utf-8" in low:
        return NotAStationDatabaseError(
            f"{action}: {where} is damaged (a text value is not valid UTF-8: {text})"
        )
    if isinstance(err, sqlite3.IntegrityError):
        return ConstraintError(f"{action} in {where}: the row breaks a schema rule ({text})")
    if "database or disk is full" in low:
        return StoreFullError(
            f"{action} in {where}: the disk is full; the transaction was rolled back, "
            "free some space and retry"
        )
    if "readonly" in low or "read-only" in low:
        return StoreReadOnlyError(
            f"{action} in {where}: the database is read-only ({text}); "
            "check the file and directory permissions"
        )
    if "locked" in low or "busy" in low:
        return StoreBusyError(
            f"{action} in {where}: the database is locked by another connection ({text})"
        )
    if "not a database" in low or "malformed" in low:
        return NotAStationDatabaseError(f"{action}: {where} is not a usable database ({text})")
    if "unable to open" in low:
        return StoreReadOnlyError(
            f"{action}: cannot open {where} ({text}); check that the directory exists "
            "and is writable"
        )
    return StoreError(f"{action} in {where} failed: {text}")
