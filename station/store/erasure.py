"""Deleting a participant's data on their request, bytes included.

What goes: the participant's row, every session they took part in (as the first or the
second participant), and every row of any table that refers to one of those rows, found by
following the schema's foreign keys (and any ``session_id`` / ``participant_id`` column),
so a table added later is covered without a change here. Event details elsewhere in the
audit trail that name the participant's code (an operator error about that code) have the
code replaced by :data:`REDACTED`. A dyad partner keeps their participant row; the shared
session goes, as it is the deleted participant's data too.

How the bytes go: the delete runs with ``PRAGMA secure_delete = ON`` (freed cells and pages
are overwritten with zeros), then the write-ahead log is checkpointed and truncated, the
file is rebuilt (``VACUUM``) and the log truncated again. The only trace left is one
``participant_deleted`` event with the time and the number of rows removed per table: no
code, no session id.
"""

from __future__ import annotations

import json
import re
import sqlite3
from collections.abc import Iterator
from typing import Any, NamedTuple

#: The text that replaces a deleted participant's code in the details of other events.
REDACTED = "[deleted participant]"
#: The ``events.kind`` of the tombstone.
DELETED_EVENT = "participant_deleted"

_CHUNK = 500
#: Columns that name a parent row even where the schema has no REFERENCES clause.
_IMPLIED_REFERENCES = (("session_id", "sessions"), ("participant_id", "participants"),
                       ("second_participant_id", "participants"))


class ParticipantDeletion(NamedTuple):
    """What deleting one participant removes (a plan) or removed (the result)."""

    sessions: tuple[int, ...]  #: ids of the sessions that go (not kept in the tombstone)
    rows: dict[str, int]  #: rows per table, only tables with at least one row
    redacted_events: int = 0  #: events of other sessions whose detail named the code
    file_clean: bool = True  #: False: another connection kept the log from being truncated

    @property
    def total_rows(self) -> int:
        return sum(self.rows.values())


def _tables(conn: sqlite3.Connection) -> list[str]:
    return [r[0] for r in conn.execute(
        "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%' "
        "ORDER BY name")]


def references(conn: sqlite3.Connection) -> dict[str, list[tuple[str, str]]]:
    """Table -> its ``(column, parent table)`` references: the foreign keys of the schema
    plus the implied ``session_id`` / ``participant_id`` columns."""
    out: dict[str, list[tuple[str, str]]] = {}
    for table in _tables(conn):
        columns = {r[1] for r in conn.execute(f"PRAGMA table_info({table})")}
        refs = {(r[3], r[2]) for r in conn.execute(f"PRAGMA foreign_key_list({table})")}
        refs |= {(c, p) for c, p in _IMPLIED_REFERENCES if c in columns and p != table}
        out[table] = sorted(refs)
    return out


def _chunks(ids: list[int]) -> Iterator[list[int]]:
    for i in range(0, len(ids), _CHUNK):
        yield ids[i:i + _CHUNK]


def _doomed_parents(conn: sqlite3.Connection, participant_id: int,
                    refs: dict[str, list[tuple[str, str]]]) -> dict[str, set[int]]:
    """Rowids to delete of every table that is some table's parent (a fixpoint over the
    references, starting from the participant's row)."""
    parents = {p for rs in refs.values() for _, p in rs}
    doomed: dict[str, set[int]] = {"participants": {participant_id}}
    changed = True
    while changed:
        changed = False
        for table, rs in refs.items():
            if table not in parents or table == "participants":
                continue  # leaves are deleted by condition; other participants stay
            found = doomed.setdefault(table, set())
            before = len(found)
            for column, parent in rs:
                for chunk in _chunks(sorted(doomed.get(parent, ()))):
                    marks = ", ".join("?" for _ in chunk)
                    found.update(r[0] for r in conn.execute(
                        f"SELECT rowid FROM {table} WHERE {column} IN ({marks})", chunk))
            changed |= len(found) != before
    return doomed


def _conditions(table: str, refs: dict[str, list[tuple[str, str]]],
                doomed: dict[str, set[int]]) -> Iterator[tuple[str, list[int]]]:
    """``(where clause, params)`` pieces that together select the table's doomed rows."""
    if table in doomed and table != "participants":
        # a parent table: its doomed rowids are known
        for chunk in _chunks(sorted(doomed[table])):
            yield f"rowid IN ({', '.join('?' for _ in chunk)})", chunk
        return
    if table == "participants":
        yield "rowid = ?", sorted(doomed["participants"])
        return
    for column, parent in refs[table]:
        for chunk in _chunks(sorted(doomed.get(parent, ()))):
            yield f"{column} IN ({', '.join('?' for _ in chunk)})", chunk


def plan(conn: sqlite3.Connection, participant_id: int) -> ParticipantDeletion:
    """What deleting the participant would remove (reads only; call inside a snapshot)."""
    refs = references(conn)
    doomed = _doomed_parents(conn, participant_id, refs)
    rows: dict[str, int] = {}
    for table in refs:
        if table in doomed:  # a parent table: its doomed rows are known
            n = len(doomed[table])
        elif len(refs[table]) == 1:  # one condition (samples): a plain count
            n = sum(conn.execute(f"SELECT count(*) FROM {table} WHERE {where}", params)
                    .fetchone()[0] for where, params in _conditions(table, refs, doomed))
        else:  # a row may match several conditions: count it once
            n = len({r[0] for where, params in _conditions(table, refs, doomed)
                     for r in conn.execute(f"SELECT rowid FROM {table} WHERE {where}", params)})
        if n:
            rows[table] = n
    return ParticipantDeletion(tuple(sorted(doomed.get("sessions", ()))), rows)


def delete_rows(conn: sqlite3.Connection, participant_id: int) -> dict[str, int]:
    """Delete the participant's rows (inside the caller's transaction, with foreign keys
    deferred to its commit: ``blocks`` and ``fits`` refer to each other); rows per table."""
    refs = references(conn)
    doomed = _doomed_parents(conn, participant_id, refs)
    conn.execute("PRAGMA defer_foreign_keys = ON")
    removed: dict[str, int] = {}
    for table in refs:
        n = 0
        for where, params in _conditions(table, refs, doomed):
            n += conn.execute(f"DELETE FROM {table} WHERE {where}", params).rowcount
        if n:
            removed[table] = n
    return removed


def _code_pattern(code: str) -> re.Pattern[str]:
    # the code as a token of its own, not inside a longer word or code
    return re.compile(rf"(?<![\w-]){re.escape(code)}(?![\w-])")


def _redact(value: Any, pattern: re.Pattern[str]) -> Any:
    if isinstance(value, str):
        return pattern.sub(REDACTED, value)
    if isinstance(value, list):
        return [_redact(v, pattern) for v in value]
    if isinstance(value, dict):
        return {_redact(k, pattern): _redact(v, pattern) for k, v in value.items()}
    return value


def redact_events(conn: sqlite3.Connection, code: str) -> int:
    """Replace the code in the details of the remaining events that name it; how many."""
    pattern = _code_pattern(code)
    n = 0
    for event_id, detail in conn.execute(
            "SELECT id, detail FROM events WHERE instr(detail, ?) > 0", (code,)).fetchall():
        clean = json.dumps(_redact(json.loads(detail), pattern), ensure_ascii=False,
                           sort_keys=True)
        if clean != detail:
            conn.execute("UPDATE events SET detail = ? WHERE id = ?", (clean, event_id))
            n += 1
    return n


def scrub_file(conn: sqlite3.Connection) -> bool:
    """Rebuild the file without the freed pages and empty the write-ahead log; True when the
    log could be truncated (False: another connection still reads an older state)."""
    first = conn.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchone()
    conn.execute("VACUUM")
    last = conn.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchone()
    return not first[0] and not last[0]
