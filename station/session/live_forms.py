"""The forms of a live session: consent (on the screen, on paper, a simulated partner's)
and the NASA-TLX of its breaks (:class:`TlxForms`).

Part of :class:`station.session.live.LiveSession` (one per session, made with it): which
answers are held while the pairwise comparisons are due, each participant's order of the
15 pairs, the ratings clicked but not submitted (a reloaded page shows them again), and the
forms a simulated partner fills in by themself.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from station.errors import StationError
from station.model.participant import draw_population
from station.session.commands import Consent, PaperConsent, TlxDraft, TlxPairs, TlxRatings
from station.session.view import SLOT_LETTERS
from station.vocabulary import InputSource, SessionStatus, TrialOutcome

if TYPE_CHECKING:
    from station.session.live import LiveSession


def simulated_consent(live: LiveSession) -> None:
    """A simulated participant of a two-participant session (a demo partner) reads no
    form: their agreement is recorded as soon as the session is open."""
    e = live.engine
    if not live.dyad or e.status != SessionStatus.REGISTERED:
        return
    answers = e.consent_answers()
    for slot, source in enumerate(live.slot_inputs):
        pid = e.participant_ids[slot]
        if source == InputSource.SIMULATED and pid not in answers:
            e.consent_of(pid, True)
            live._event("simulated_consent", {"slot": slot, "participant_id": pid})


def paper_consent(live: LiveSession, command: PaperConsent) -> None:
    """The operator records a signed paper consent form (never a click of the
    participant's): a ``paper`` consents row naming who recorded it, and an event."""
    e = live.engine
    who = (command.confirmed_by or "").strip()
    if not who:
        raise StationError("a paper consent names who recorded it")
    if command.slot not in (0, 1) or (command.slot == 1 and not live.dyad):
        raise StationError(f"participant slot must be 0 (A) or 1 (B) of a two-participant "
                           f"session, not {command.slot!r}")
    letter = SLOT_LETTERS[command.slot]
    pid = e.participant_ids[command.slot]
    e.consent_of(pid, True, method="paper", confirmed_by=who)
    live._event("consent_on_paper", {"slot": command.slot, "participant_id": pid,
                                     "confirmed_by": who})
    whose = f"participant {letter}'s" if live.dyad else "the participant's"
    live.note.set(f"{whose} signed paper consent form is recorded (confirmed by {who})"
                  + ("; start the first block when ready"
                     if e.status == SessionStatus.CONSENTED else ""), "block")


def consent(live: LiveSession, command: Consent) -> None:
    e = live.engine
    live.screens.refuse_foreign(command.client_id, "consent")
    if not live.dyad:
        e.consent(bool(command.agreed))
        return
    if command.slot not in (0, 1):
        raise StationError(f"participant slot must be 0 (A) or 1 (B), not {command.slot!r}")
    e.consent_of(e.participant_ids[command.slot], bool(command.agreed))


class TlxForms:
    """The break's forms of one live session (its worker thread only)."""

    def __init__(self, live: LiveSession):
        self.live = live
        self.ratings: dict[str, int] | None = None
        """The ratings stored while the pairwise comparisons are due (one participant)."""
        self.pair_order: list[Any] | None = None
        #: a two-participant session: the TLX ratings held per slot while that participant's
        #: pairwise comparisons are due, and each slot's order of the 15 pairs
        self.slot_ratings: dict[int, dict[str, int]] = {}
        self.slot_pair_orders: dict[int, list[Any]] = {}
        #: TLX ratings clicked but not submitted, by (participant id, block id): a page
        #: reloaded mid-form shows them again; they are no result until submitted
        self.drafts: dict[tuple[int, int], dict[str, int]] = {}

    def open_break(self) -> None:
        """The break began: the forms due now, their pair orders, the ratings stored before
        a restart; a simulated partner answers at once."""
        from station.tlx import presentation_order

        e = self.live.engine
        self.ratings = None
        self.pair_order = None
        self.slot_ratings, self.slot_pair_orders = {}, {}
        if e.tlx_missing() is not None and e.pairs_needed():
            self.pair_order = presentation_order(np.random.default_rng([e.seed, 15]))
        self.ratings = e.ratings_awaiting_pairs()  # stored before a restart
        if not self.live.dyad:
            return
        due = {pid for _, pid in e.tlx_due()}
        for slot, pid in enumerate(e.participant_ids):
            if pid in due and e.pairs_needed(pid):  # slot 0: the session's order
                self.slot_pair_orders[slot] = presentation_order(
                    np.random.default_rng([e.seed, 15] + ([slot] if slot else [])))
            held = e.ratings_awaiting_pairs(pid)
            if held is not None:
                self.slot_ratings[slot] = held
        self._simulated_tlx()

    def _simulated_tlx(self) -> None:
        """A simulated participant of a two-participant session fills in their NASA-TLX
        (and pairs) themselves, as in `station simulate` (they have no screen)."""
        from station.model.participant import SimulatedParticipant

        live = self.live
        e = live.engine
        for block, pid in e.tlx_due():
            slot = e.participant_ids.index(pid)
            if live.slot_inputs[slot] != InputSource.SIMULATED:
                continue
            traits = draw_population(len(e.participant_ids), e.seed)[slot]
            sp = SimulatedParticipant(traits, seed=e.seed * 7 + block.ordinal + 1_009 * slot)
            trials = live.store.trials_of(block.id)
            collisions = sum(t.outcome == TrialOutcome.COLLISION for t in trials)
            ratings = sp.tlx_ratings(float(block.leader_coefficient or 0.0), collisions,
                                     len(trials))
            order = self.slot_pair_orders.get(slot)
            pairs = [(a, b, sp.choose_pair(a, b)) for a, b in order] if order else None
            e.submit_tlx(ratings, pairs, participant_id=pid)
            live.timeline.tlx_submitted(block.ordinal)
            live._event("simulated_tlx", {"slot": slot, "block_ordinal": block.ordinal})

    def _due_from(self, slot: int) -> int:
        """A two-participant session: the participant id of ``slot`` whose TLX is due."""
        e = self.live.engine
        if slot not in (0, 1):
            raise StationError(f"participant slot must be 0 (A) or 1 (B), not {slot!r}")
        pid = e.participant_ids[slot]
        if pid not in {p for _, p in e.tlx_due()}:
            raise StationError(f"no NASA-TLX is due from participant {SLOT_LETTERS[slot]}")
        return pid

    def submit_ratings(self, command: TlxRatings) -> None:
        live = self.live
        e = live.engine
        live.screens.refuse_foreign(command.client_id, "NASA-TLX")
        from station.tlx import parse_ratings

        # committed on submit; the pairwise comparisons (if due) follow in their own commit
        if live.dyad:
            pid = self._due_from(command.slot)
            clean = parse_ratings(command.ratings, step=e.protocol.tlx.step)
            block = next(b for b, who in e.tlx_due() if who == pid)
            e.submit_tlx_ratings(clean, participant_id=pid)
            self.drafts.pop((pid, block.id), None)
            live.timeline.tlx_submitted(block.ordinal)
            if e.pairs_needed(pid):
                self.slot_ratings[command.slot] = clean  # stored; the pairs come next
                return
            live.maybe_fit()
            return
        found = e.tlx_missing()
        if found is None:
            raise StationError("no NASA-TLX is due")
        clean = parse_ratings(command.ratings, step=e.protocol.tlx.step)
        e.submit_tlx_ratings(clean)
        self.drafts.pop((e.participant_id, found.id), None)
        live.timeline.tlx_submitted(found.ordinal)
        if e.pairs_needed():
            self.ratings = clean  # stored; the pairwise comparisons come next
            return
        live.maybe_fit()

    def keep_draft(self, command: TlxDraft) -> None:
        """Keep a rating clicked on the form (not submitted) for this participant and the
        block whose form is due; a reloaded page restores it."""
        live = self.live
        e = live.engine
        if e.status != SessionStatus.BREAK:
            return  # a late click: no form is due
        pid = self._due_from(command.slot) if live.dyad else e.participant_id
        block = next((b for b, who in e.tlx_due() if who == pid), None)
        if block is None or e.ratings_awaiting_pairs(pid) is not None:
            return  # submitted already
        from station.tlx import RATING_MAX, RATING_MIN, SCALES

        step = e.protocol.tlx.step
        value = command.value
        if command.scale not in SCALES or isinstance(value, bool) or \
                not isinstance(value, int) or value not in range(RATING_MIN, RATING_MAX + 1, step):
            raise StationError(f"a NASA-TLX answer is one of the scales {', '.join(SCALES)} "
                               f"and a value {RATING_MIN}..{RATING_MAX} in steps of {step} "
                               f"(got {command.scale!r}, {value!r})")
        self.drafts.setdefault((pid, block.id), {})[command.scale] = value

    def draft_of(self, pid: int) -> dict[str, int] | None:
        """The ratings ``pid`` gave on the form now due and did not submit (None: none)."""
        e = self.live.engine
        block = next((b for b, who in e.tlx_due() if who == pid), None) \
            if e.status == SessionStatus.BREAK else None
        return None if block is None else self.drafts.get((pid, block.id))

    def submit_pairs(self, command: TlxPairs) -> None:
        live = self.live
        e = live.engine
        live.screens.refuse_foreign(command.client_id, "NASA-TLX")
        held = self.slot_ratings.get(command.slot) if live.dyad else self.ratings
        if held is None:
            raise StationError("the ratings come before the pairwise comparisons")
        try:  # the browser sends lists; the engine stores (scale_a, scale_b, chosen) tuples
            items = [tuple(c) for c in command.choices]
        except TypeError:
            raise StationError("the pairwise comparisons must be a list of (scale_a, scale_b, "
                               "chosen)") from None
        if live.dyad:
            e.submit_tlx_pairs(items, participant_id=self._due_from(command.slot))
            del self.slot_ratings[command.slot]
            live.maybe_fit()
            return
        e.submit_tlx_pairs(items)
        self.ratings = None
        live.maybe_fit()
