"""Record writes of the store: participants, sessions, consent, blocks, TLX, fits, events.

Each method validates its arguments (vocabularies, referenced rows) and runs in its own
transaction, or in the caller's inside ``atomic()``. Trials are in :mod:`station.store.db`.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from station.store.errors import ConstraintError, DuplicateParticipantError
from station.store.queries import StoreQueries
from station.store.schema import (
    BLOCK_KINDS,
    BLOCK_STATUSES,
    SESSION_STATUSES,
    TLX_SCALES,
)
from station.store.values import (
    INT64_RANGE,
    plain,
    require_in,
    require_text,
    sha256_hex,
    to_json,
)


class StoreWrites(StoreQueries):
    """Writes of everything but trials; see :class:`station.store.db.Store`."""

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
        input_source: str = "mouse",
        synthetic: bool = False,
        second_participant_id: int | None = None,
        status: str = "registered",
    ) -> int:
        """Register a session; return its id. ``started_at`` is now (registration time).

        ``protocol_sha256`` defaults to the SHA-256 of ``protocol_text`` (UTF-8);
        ``block_order`` is the list of block kinds in presentation order.
        """
        require_in(status, SESSION_STATUSES, "session status")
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
            "status": status,
            "input_source": input_source,
            "synthetic": int(synthetic),
            "started_at": self.now(),
        }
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
        agreed: bool,
    ) -> int:
        """Store the consent form shown (full text and its SHA-256) and the answer; return id."""
        require_text(consent_text, "consent text")
        row = {
            "session_id": session_id,
            "participant_id": participant_id,
            "consent_version": consent_version,
            "consent_text": consent_text,
            "text_sha256": sha256_hex(consent_text),
            "agreed": int(bool(agreed)),
            "at": self.now(),
        }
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
            "status": "pending",
            "participant_id": participant_id,
        }
        with self._tx(f"creating block {ordinal} of session {session_id}"):
            self._require_row("sessions", session_id, "session")
            if fit_id is not None:
                self._require_row("fits", fit_id, "fit")
            if participant_id is not None:
                self._require_row("participants", participant_id, "participant")
            return self._insert("blocks", row)

    def set_block_status(self, block_id: int, status: str) -> None:
        """Set a block's status; ``running`` stamps ``started_at`` once, an end state ``ended_at``."""
        require_in(status, BLOCK_STATUSES, "block status")
        now = self.now()
        with self._tx(f"setting block {block_id} to {status!r}"):
            if status == "running":
                self._update("blocks", block_id, "block",
                             "status = ?, started_at = COALESCE(started_at, ?)", (status, now))
            elif status in ("completed", "aborted"):
                self._update("blocks", block_id, "block", "status = ?, ended_at = ?", (status, now))
            else:
                self._update("blocks", block_id, "block", "status = ?", (status,))

    def set_block_fit(self, block_id: int, fit_id: int | None) -> None:
        """Record which fit's parameters drive the partner in this block."""
        with self._tx(f"setting the fit of block {block_id}"):
            if fit_id is not None:
                self._require_row("fits", fit_id, "fit")
            self._update("blocks", block_id, "block", "fit_id = ?", (fit_id,))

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

