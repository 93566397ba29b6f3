"""The store's writes: transactions and every change the station makes to its database.

:class:`StoreWrites` is the write half of :class:`~station.store.db.Store` (on top of the
reads, :mod:`station.store.reads`). Every write method runs in its own transaction, or in
the caller's when called inside :meth:`StoreWrites.atomic` (the outermost block is one
``BEGIN IMMEDIATE ... COMMIT``, nested blocks are savepoints). A trial and all of its
samples are written in one transaction, so a process killed at any moment leaves either
the whole trial or nothing; ``UNIQUE(block_id, ordinal)`` keeps every finished trial there
exactly once on resume.
"""

from __future__ import annotations

import contextlib
import functools
import sqlite3
from collections.abc import Iterable, Iterator, Mapping, Sequence
from operator import itemgetter
from typing import Any, Self

import sqlite_utils

from station.errors import StoreError
from station.store import erasure
from station.store.errors import (
    ConstraintError,
    DuplicateParticipantError,
    DuplicateTrialError,
    StoreReadOnlyError,
    UnknownRowError,
    translate_sqlite_errors,
)
from station.store.reads import EXCLUDED_EVENT, EXCLUSION_REVOKED_EVENT, StoreReads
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
    BlockStatus,
    ConsentMethod,
    InputSource,
    SessionPurpose,
    SessionStatus,
)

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
_PHASES = frozenset(SAMPLE_PHASES)
#: Statuses in which a session is still going on (its data may not be deleted).
_OPEN_STATUSES = (SessionStatus.CONSENTED, SessionStatus.RUNNING, SessionStatus.PAUSED,
                  SessionStatus.BREAK, SessionStatus.FITTING)


def default_input_source(synthetic: bool) -> InputSource:
    """The input source of a session registered without one: a synthetic session is
    simulated, any other was driven from the browser (the station's default source).
    Schema migration 3 applies the same rule to the ``"mouse"`` older stores wrote."""
    return InputSource.SIMULATED if synthetic else InputSource.BROWSER


class StoreWrites(StoreReads):
    """The transactions and write methods of :class:`~station.store.db.Store`."""

    # the store's state (station.store.db.Store.__init__ sets it)
    _readonly: bool
    _depth: int
    _db: sqlite_utils.Database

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

    def _require_writable(self, action: str) -> None:
        self._require_open(action)
        if self._readonly:
            raise StoreReadOnlyError(f"{action}: {self._where} was opened read-only")

    def _require_row(self, table: str, row_id: Any, what: str) -> None:
        if self._conn.execute(f"SELECT 1 FROM {table} WHERE id = ?", (row_id,)).fetchone() is None:
            raise UnknownRowError(f"there is no {what} with id {row_id} in {self._where}")

    def _insert(self, table: str, row: dict[str, Any]) -> int:
        last_pk = self._db.table(table).insert(row).last_pk
        assert last_pk is not None  # set by every insert into a table with an id
        return int(last_pk)

    def _update(self, table: str, row_id: int, what: str, sql_set: str, params: tuple[Any, ...]) -> None:
        cur = self._conn.execute(f"UPDATE {table} SET {sql_set} WHERE id = ?", (*params, row_id))
        if cur.rowcount == 0:
            raise UnknownRowError(f"there is no {what} with id {row_id} in {self._where}")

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
        assert trial_id is not None  # an INSERT that returned sets lastrowid
        return int(trial_id)

    @functools.cached_property
    def _trial_fields(self) -> tuple[frozenset[str], frozenset[str]]:
        """Columns a trial dict may have, and those it must have (from the schema)."""
        with self._lock:
            info = self._conn.execute("PRAGMA table_info(trials)").fetchall()
        columns = frozenset(r[1] for r in info if r[1] != "id")
        required = frozenset(r[1] for r in info if r[3] and r[4] is None and not r[5])
        return columns, required - {"n_samples", "ended_at"}

    def _trial_row(self, trial: Mapping[str, Any], samples: Sequence[Sequence[Any]]) -> dict[str, Any]:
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
        return int(row.id)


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


