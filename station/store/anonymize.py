"""Anonymized exports (``station export --anonymize``): what each column becomes.

An anonymized export must not lead back to a person, nor to the database file it came
from. So, per column (the data dictionary says the same per column, :func:`treatment`):

* **Codes** become ``P001``, ``P002``, ... in a random order drawn for this export and
  stored nowhere (P001 is not the first participant of the database), and every id
  (participants, sessions, blocks, trials, ...) is renumbered in that random session
  order: database ids grow with time, so a booking calendar would map them back. Rows are
  written in the new order too.
* **Times** (every ISO-8601 column, ``clock_readings.unix_s``, time stamps inside JSON)
  become seconds since the start of the row's session: no calendar date or time of day is
  left. The loop's monotonic clocks (``clock_s``, ``station_clock_s``) are seconds since
  the machine booted and are kept. ``keep_dates`` (``--keep-dates``, for a lab's own
  use) keeps the times as stored; the export's README says so.
* **Free text the lab typed** (exclusion reasons, notes, messages in ``events.detail``)
  becomes ``[removed]``; the consent and protocol texts are left out.
* **What links the export to its file and machine** is left out: ``meta`` keeps only the
  station version (``station_id`` and the file's creation time go), sessions lose their
  ``seed``, participants their registration time, migrations their time; host names,
  addresses and file paths are removed from JSON details, and station-level events (logins,
  connections, downloads: no session) are left out.
* ``synthetic_truth`` is left out (it tells simulated from real participants).
"""

from __future__ import annotations

import json
import re
import secrets
import sqlite3
from collections.abc import Callable, Sequence
from enum import Enum, EnumMeta
from typing import Any

from station.store.clock import parse_iso_utc
from station.store.dictionary import TIME, Column, columns_of

#: ``(table, column)`` left out of anonymized exports.
#: (``consents.confirmed_by``: the user name of the operator who recorded a paper form)
DROPPED_COLUMNS = frozenset({
    ("consents", "consent_text"), ("sessions", "protocol_text"), ("sessions", "seed"),
    ("participants", "created_at"), ("migrations", "applied_at"), ("consents", "confirmed_by")})
#: Tables left out of anonymized exports entirely: a simulated person's generator
#: parameters would tell synthetic from real participants and are not study data.
DROPPED_TABLES = frozenset({"synthetic_truth"})
#: ``meta`` keys kept (the others identify the file: station_id, created_at).
KEPT_META = frozenset({"created_by"})
REMOVED_CONSENT = "[consent text removed]"
REMOVED = "[removed]"
REMOVED_TIME = "[time removed]"
REMOVED_PATH = "[path removed]"
UNIT_SESSION_S = "s since session start"

#: JSON keys dropped from details: they name machines, files or the database.
DROPPED_KEYS = frozenset({"address", "host", "hostname", "origin", "url", "path", "paths",
                          "db", "db_path", "database", "file", "filename", "station_id",
                          "seed", "seeds"})
#: JSON keys whose text the lab may have typed: replaced unless it is the station's own
#: vocabulary (a pause reason, an abort reason, ...).
FREE_TEXT_KEYS = frozenset({"reason", "note", "notes", "comment", "comments", "text",
                            "message", "why"})
#: JSON keys that hold an id of another table: renumbered like the column.
ID_KEYS = {"participant_id": "participants", "session_id": "sessions",
           "block_id": "blocks", "trial_id": "trials", "fit_id": "fits"}

#: ``(table, column)`` -> the table whose ids it holds.
ID_COLUMNS: dict[tuple[str, str], str] = {
    ("participants", "id"): "participants",
    ("sessions", "id"): "sessions", ("sessions", "participant_id"): "participants",
    ("sessions", "second_participant_id"): "participants",
    ("consents", "id"): "consents", ("consents", "session_id"): "sessions",
    ("consents", "participant_id"): "participants",
    ("blocks", "id"): "blocks", ("blocks", "session_id"): "sessions",
    ("blocks", "fit_id"): "fits", ("blocks", "participant_id"): "participants",
    ("fits", "id"): "fits", ("fits", "session_id"): "sessions",
    ("fits", "source_block_id"): "blocks",
    ("trials", "id"): "trials", ("trials", "block_id"): "blocks",
    ("samples", "trial_id"): "trials",
    ("tlx", "id"): "tlx", ("tlx", "session_id"): "sessions", ("tlx", "block_id"): "blocks",
    ("tlx", "participant_id"): "participants",
    ("tlx_pairs", "id"): "tlx_pairs", ("tlx_pairs", "session_id"): "sessions",
    ("tlx_pairs", "participant_id"): "participants", ("tlx_pairs", "block_id"): "blocks",
    ("events", "id"): "events", ("events", "session_id"): "sessions",
    ("clock_readings", "id"): "clock_readings", ("clock_readings", "session_id"): "sessions",
    ("clock_readings", "block_id"): "blocks",
}
#: Columns of Unix time (seconds since 1970): calendar time like the ISO columns.
UNIX_TIME_COLUMNS = frozenset({("clock_readings", "unix_s")})

#: How each table's row finds its session (``None``: the row has none): a column of the
#: row, or a column holding another table's id whose session is known.
_SESSION_OF = {"sessions": ("id", "sessions"), "consents": ("session_id", "sessions"),
               "blocks": ("session_id", "sessions"), "fits": ("session_id", "sessions"),
               "tlx": ("session_id", "sessions"), "tlx_pairs": ("session_id", "sessions"),
               "events": ("session_id", "sessions"),
               "clock_readings": ("session_id", "sessions"),
               "trials": ("block_id", "blocks"), "samples": ("trial_id", "trials"),
               "participants": ("id", "participants")}

_ISO = re.compile(r"\d{4}-\d{2}-\d{2}[T ]\d{2}:\d{2}(?::\d{2}(?:\.\d+)?)?(?:Z|[+-]\d{2}:?\d{2})?")
_PATH = re.compile(r"(?<![\w.:/])(?:~|\.{1,2})?/(?:[^\s/'\"]+/)+[^\s/'\"]*|[A-Za-z]:\\\S+")


def treatment(table: str, column: str, unit: str = "", *, keep_dates: bool = False) -> str:
    """What ``--anonymize`` does to ``table.column`` (the data dictionary's words)."""
    if table in DROPPED_TABLES or (table, column) in DROPPED_COLUMNS:
        return "left out"
    if table == "meta":
        return "only the created_by row is kept (station_id and created_at are left out)"
    if table == "participants" and column == "code":
        return "P001, P002, ... in a random order drawn for the export and stored nowhere"
    if (table, column) in ID_COLUMNS:
        return "renumbered in the export's random session order"
    if unit == TIME or (table, column) in UNIX_TIME_COLUMNS:
        return ("kept with --keep-dates" if keep_dates else
                "seconds since the session's start (REAL); kept as is with --keep-dates")
    if table == "events" and column == "detail":
        return ("JSON scrubbed: free text typed by the lab (reasons, notes) -> [removed], codes "
                "-> pseudonyms, host names, addresses, paths, seeds and station_id left out, "
                "ids renumbered, time stamps -> s since session start; station-level events "
                "(no session) are left out")
    if unit == "JSON":
        return "JSON scrubbed: codes -> pseudonyms, consent text removed, ids renumbered"
    return "kept"


def _vocabulary() -> frozenset[str]:
    """The station's own words that may stand under a free-text key (kept)."""
    from station import vocabulary as v

    words: set[str] = set()
    for name in dir(v):
        value = getattr(v, name)
        if isinstance(value, tuple | frozenset | list) and all(isinstance(x, str)
                                                                for x in value):
            words |= {str(x) for x in value}
        elif isinstance(value, EnumMeta):  # a StrEnum's values (only StrEnums have str ones)
            members: list[Enum] = list(value)
            words |= {m.value for m in members if isinstance(m.value, str)}
    return frozenset(words | {"operator", "wrong token", "locked out", "disconnected"})


class Anonymizer:
    """Built from one database snapshot (:meth:`from_connection`); rewrites rows of any
    table and says in which order to write them."""

    def __init__(self, codes: dict[int, str], consent_texts: Sequence[str], *,
                 id_maps: dict[str, dict[int, int]] | None = None,
                 session_of: dict[str, dict[int, int | None]] | None = None,
                 session_start: dict[int, float] | None = None,
                 keep_dates: bool = False) -> None:
        self.keep_dates = keep_dates
        self.id_maps = id_maps if id_maps is not None else {
            "participants": {pid: rank for rank, pid in enumerate(sorted(codes), 1)}}
        participants = self.id_maps.get("participants", {})
        width = max(3, len(str(len(codes))))
        self.pseudonyms = {pid: f"P{participants[pid]:0{width}d}" for pid in codes
                           if pid in participants}
        self.session_of = session_of or {}  # table -> its id -> the (old) session id
        self.session_start = session_start or {}  # old session id -> start, Unix s
        by_code = {codes[pid]: self.pseudonyms[pid] for pid in self.pseudonyms}
        by_text = {text: REMOVED_CONSENT for text in consent_texts}
        self._replacements = {**by_code, **by_text}
        needles = sorted(self._replacements, key=len, reverse=True)
        self._pattern = re.compile("|".join(map(re.escape, needles))) if needles else None
        self._words = _vocabulary()
        #: old session id -> its place in the export (set by from_connection)
        self.session_rank: dict[int, int] = {}

    @classmethod
    def from_connection(cls, conn: sqlite3.Connection, *, keep_dates: bool = False,
                        rng: secrets.SystemRandom | None = None) -> Anonymizer:
        """Collect codes, consent texts and the new numbering (call inside the export's
        read transaction). The sessions are put in a random order (``rng``, by default
        the operating system's randomness); every table's ids follow it."""
        rng = rng or secrets.SystemRandom()
        codes = dict(conn.execute("SELECT id, code FROM participants"))
        texts = [r[0] for r in conn.execute("SELECT DISTINCT consent_text FROM consents")]
        sessions = conn.execute("SELECT id, participant_id, second_participant_id, started_at "
                                "FROM sessions ORDER BY id").fetchall()
        order = [s[0] for s in sessions]
        rng.shuffle(order)
        rank = {sid: i for i, sid in enumerate(order)}
        session_of: dict[str, dict[int, int | None]] = {"sessions": {s: s for s in order}}
        # participants: in the order of their first session (no session: at random, last)
        first: dict[int, int] = {}
        for sid, a, b, _ in sessions:
            for pid in (a, b):
                if pid is not None and (pid not in first or rank[sid] < rank[first[pid]]):
                    first[pid] = sid
        lone = [pid for pid in codes if pid not in first]
        rng.shuffle(lone)
        people = sorted(first, key=lambda pid: rank[first[pid]]) + lone
        id_maps = {"participants": {pid: i for i, pid in enumerate(people, 1)},
                   "sessions": {sid: i for i, sid in enumerate(order, 1)}}
        session_of["participants"] = {pid: first.get(pid) for pid in codes}
        tables = [("blocks", "session_id", "sessions"), ("fits", "session_id", "sessions"),
                  ("consents", "session_id", "sessions"), ("tlx", "session_id", "sessions"),
                  ("tlx_pairs", "session_id", "sessions"), ("events", "session_id", "sessions"),
                  ("clock_readings", "session_id", "sessions"),
                  ("trials", "block_id", "blocks")]
        for table, column, parent in tables:
            rows = conn.execute(f"SELECT id, {column} FROM {table} ORDER BY id").fetchall()
            via = session_of[parent]
            session_of[table] = {rid: via.get(ref) for rid, ref in rows}
            ordered = sorted((rid for rid, _ in rows), key=lambda rid: (
                _rank(rank, session_of[table][rid]), rid))
            id_maps[table] = {rid: i for i, rid in enumerate(ordered, 1)}
        start = {}
        for sid, _, _, started_at in sessions:
            try:
                start[sid] = parse_iso_utc(started_at).timestamp()
            except (TypeError, ValueError):
                continue
        anonymizer = cls(codes, texts, id_maps=id_maps, session_of=session_of,
                         session_start=start, keep_dates=keep_dates)
        anonymizer.session_rank = rank
        return anonymizer

    # -- columns ------------------------------------------------------------------------------
    def export_columns(self, table: str, columns: Sequence[Column]) -> list[Column]:
        """The columns as exported: times become REAL seconds since the session's start."""
        if self.keep_dates:
            return list(columns)
        return [c._replace(type="REAL", unit=UNIT_SESSION_S)
                if c.unit == TIME or (table, c.name) in UNIX_TIME_COLUMNS else c
                for c in columns]

    def row_order(self, table: str, names: Sequence[str]
                  ) -> Callable[[Sequence[Any]], int] | None:
        """Sort key of a row of ``table`` (its new id, or its session's new place), or
        None when the table's rows keep their order (no session: meta, migrations)."""
        if table not in _SESSION_OF:
            return None
        column, parent = _SESSION_OF[table]
        at = names.index(column)
        if table == "samples":  # by the trial's new id (a stable sort keeps time order)
            trials = self.id_maps.get("trials", {})
            return lambda row: trials.get(row[at], 0)
        if "id" in names and table in self.id_maps:
            own = self.id_maps[table]
            i = names.index("id")
            return lambda row: own.get(row[i], 0)
        via = self.session_of.get(parent, {})
        rank = self.session_rank
        return lambda row: _rank(rank, via.get(row[at]))

    def keeps_row(self, table: str, names: Sequence[str]
                  ) -> Callable[[Sequence[Any]], bool] | None:
        """A predicate on rows of ``table`` (None: every row is kept)."""
        if table == "meta":
            k = names.index("key")
            return lambda row: row[k] in KEPT_META
        if table == "events":
            s = names.index("session_id")
            return lambda row: row[s] is not None
        return None

    # -- values -------------------------------------------------------------------------------
    def scrub_text(self, text: str) -> str:
        """Replace every participant code and consent text inside ``text`` (one pass)."""
        if self._pattern is None:
            return text
        return self._pattern.sub(lambda m: self._replacements[m.group(0)], text)

    def scrub_json(self, text: str | None, session: int | None = None) -> str | None:
        """Scrub a JSON document (``session``: the row's old session id, for its times);
        keep it valid JSON."""
        if text is None:
            return None
        return json.dumps(self._walk(json.loads(text), session), sort_keys=True,
                          separators=(",", ":"))

    def _string(self, value: str, session: int | None) -> Any:
        if not self.keep_dates:
            whole = _ISO.fullmatch(value.strip())
            if whole is not None:
                seconds = self.seconds_since_start(value, session)
                return REMOVED_TIME if seconds is None else seconds
            value = _ISO.sub(REMOVED_TIME, value)
        value = _PATH.sub(REMOVED_PATH, value)
        return self.scrub_text(value)

    def _walk(self, value: Any, session: int | None, key: str | None = None) -> Any:
        if isinstance(value, str):
            if key in FREE_TEXT_KEYS and value not in self._words:
                return REMOVED
            return self._string(value, session)
        if isinstance(value, list):
            return [self._walk(v, session, key) for v in value]
        if isinstance(value, dict):
            out = {}
            for k, v in value.items():
                if k in DROPPED_KEYS:
                    continue
                if k in ID_KEYS and isinstance(v, int) and not isinstance(v, bool):
                    out[k] = self.id_maps.get(ID_KEYS[k], {}).get(v)
                    continue
                out[self.scrub_text(k)] = self._walk(v, session, k)
            return out
        return value

    def seconds_since_start(self, stamp: Any, session: int | None) -> float | None:
        """An ISO-8601 stamp (or Unix seconds) as seconds since ``session`` started."""
        start = self.session_start.get(session) if session is not None else None
        if stamp is None or start is None:
            return None
        try:
            t = float(stamp) if isinstance(stamp, int | float) else \
                parse_iso_utc(str(stamp).strip()).timestamp()
        except (TypeError, ValueError):
            return None
        return round(t - start, 3)

    def row_transform(self, table: str, names: Sequence[str], json_names: set[str]
                      ) -> Callable[[tuple[Any, ...]], tuple[Any, ...]]:
        """A function mapping a row tuple of ``table`` (columns ``names``) to its export form."""
        code_at = names.index("code") if table == "participants" else None
        id_at = names.index("id") if table == "participants" else None
        json_at = [i for i, n in enumerate(names) if n in json_names]
        ids = [(i, self.id_maps.get(ID_COLUMNS[(table, n)], {})) for i, n in enumerate(names)
               if (table, n) in ID_COLUMNS]
        units = {c.name: c.unit for c in columns_of(table)}
        times = [] if self.keep_dates else [
            i for i, n in enumerate(names)
            if units.get(n) == TIME or (table, n) in UNIX_TIME_COLUMNS]
        session_column = _SESSION_OF.get(table)
        if session_column is not None:
            s_at = names.index(session_column[0]) if session_column[0] in names else None
            via = self.session_of.get(session_column[1], {})
        else:
            s_at, via = None, {}

        def transform(row: tuple[Any, ...]) -> tuple[Any, ...]:
            out = list(row)
            session = via.get(row[s_at]) if s_at is not None else None
            if code_at is not None and id_at is not None:
                out[code_at] = self.pseudonyms.get(row[id_at])
            for i in json_at:
                out[i] = self.scrub_json(out[i], session)
            for i in times:
                out[i] = self.seconds_since_start(row[i], session)
            for i, mapping in ids:
                out[i] = None if row[i] is None else mapping.get(row[i])
            return tuple(out)

        return transform


def _rank(rank: dict[int, int], session: int | None) -> int:
    return rank.get(session, len(rank)) if session is not None else len(rank)


__all__ = ["Anonymizer", "DROPPED_COLUMNS", "DROPPED_TABLES", "treatment"]
