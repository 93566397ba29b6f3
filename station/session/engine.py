"""The session state machine: one session of a protocol, UI-independent.

A session has one participant, or two in a human dyad protocol
(``participants_per_session = 2``). Each of the two answers the consent form
(:meth:`SessionEngine.consent_of`, in any order; the session is ``consented`` once both
agreed and ``declined`` at the first decline). Every individual block of the protocol
becomes two block rows, slot 0 for the first participant and slot 1 for the second
(``blocks.participant_id``, :func:`~station.protocol.plan.session_blocks`), each with a
trial order of its own; then both move one point together in the dyad block.

What runs together (:meth:`SessionEngine.block_group`): with ``individual_mode =
"simultaneous"`` (the default) the two rows of one individual block are one group: both
participants do their block at the same time, each on a point and screen of their own;
``start_block`` starts the whole group and ``finish_block`` completes it only when neither
block has trials left. With ``"in_turn"`` (and in every other case) a group is one block,
so the second participant's block follows the first's after a break.

States (``sessions.status``)::

    registered --consent (all agreed)--> consented --start_block--> running
    running --finish_block (whole group)--> break
    break --end_break--> running (next group) | fitting (after the individual block) | completed
    fitting --accept_fit--> break (then the first robot block) | --reject--> fitting (refit)
    break/fitting --repeat_individual_block--> break (a new individual block is next)
    registered --a decline--> declined        any --abort--> aborted
    running/break/fitting --crash or operator--> interrupted --resume--> where it stopped

``registered`` stays while only one of two participants has agreed; a resumed session
keeps that answer and asks only the other participant. The session leaves a break only
when every NASA-TLX form due is in (:meth:`SessionEngine.tlx_due`: each participant rates
each block of the last group they took part in).

Everything the engine knows is in the database: an engine can be rebuilt from it at any
moment (:meth:`SessionEngine.load`), which is how resume after a crash works. Each finished
trial is written in one transaction (trial row + samples, ``Store.write_trial``); an audit
event is logged for every state change.

Trial queue of a block: the protocol's shuffled plan (``plan_block_trials`` with the session
seed), then one repeat for every trial that ended ``aborted``, appended in the order they
happened (ordinal = plan length + index of the aborted trial). The next trial is the first
queued ordinal without a stored row, so a resumed session continues exactly there.

The fit needs ``fit.min_successful_trials`` usable successes (:func:`fit_usable`) of the
individual block. When the block gave fewer, the session stays in the break and the operator
repeats the individual block (:meth:`SessionEngine.repeat_individual_block`): a new block
row of the same kind right after the last one (later blocks move one ordinal back), with a
shuffle of its own; the fit then pools the successes of the individual block and its
repeats. Which rows are repeats is in the ``individual_block_repeated`` events, so a
resumed engine maps every row to its protocol block.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from station.errors import SessionError
from station.loop.core import FinishedTrial, TrialSetup
from station.model.fit import BOOTSTRAP_REPLICATES, FitBounds, FitResult, fit_oa_params
# (the one converter of stored trials to fit input; controller.py imports them from here)
from station.model.fit_input import fit_usable, observed_trials
from station.model.geometry import TrialGeometry
from station.model.oa import OAParams
from station.model.trial import TrialRules
from station.protocol.load import LoadedProtocol, parse_protocol
from station.protocol.models import Protocol
from station.protocol.robot_model import ROBOT_MODEL_EVENT, RobotModel
from station.protocol.plan import (Condition, ScheduledBlock, next_block_order,
                                   plan_block_trials, session_blocks)
from station import tlx as tlx_scoring
from station.store.db import Store, default_input_source
from station.store.rows import Block, Tlx, TlxPair
from station.session.trial_row import trial_row
from station.vocabulary import (
    ROBOT_KINDS,
    BlockKind,
    BlockStatus,
    IndividualMode,
    SessionPurpose,
    SessionStatus,
    TrialOutcome,
)


REPEAT_EVENT = "individual_block_repeated"
"""The event that records a repeated individual block (which row repeats which block)."""
REGISTERED_EVENT = "session_registered"
"""The event that records a new session (codes, block order, seed, individual_mode)."""
REPEAT_SEED_STRIDE = 1_000_003
"""Seed offset of the k-th repeat's shuffle (session seed + k x stride)."""


@dataclass(frozen=True)
class PlannedTrial:
    """One entry of a block's trial queue."""

    block_id: int
    block_ordinal: int
    ordinal: int
    condition: Condition
    obstacles: bool
    repeat_of_ordinal: int | None = None


class SessionEngine:
    """Drives one session through the store. Construct with :meth:`create` or :meth:`load`."""

    def __init__(self, store: Store, protocol: Protocol, protocol_name: str, session_id: int):
        self.store = store
        self.protocol = protocol
        self.protocol_name = protocol_name
        self.session_id = session_id
        row = store.get_session(session_id)
        self.seed = int(row.seed)
        self.participant_id = int(row.participant_id)
        second = row.second_participant_id
        self.second_participant_id: int | None = None if second is None else int(second)
        self.order = tuple(row.block_order)
        self.schedule: list[ScheduledBlock] = session_blocks(protocol, self.order)
        # block id of each repeated individual block -> the schedule ordinal it repeats
        events = store.events_of(session_id)
        registered = next((ev for ev in events if ev.kind == REGISTERED_EVENT), None)
        self.individual_mode = IndividualMode(protocol.individual_mode)
        if (registered is not None and self.second_participant_id is not None
                and "individual_mode" not in registered.detail):
            # a dyad session registered before individual_mode existed ran them in turn (its
            # stored protocol text lacks the key, which would parse as the new default)
            self.individual_mode = IndividualMode.IN_TURN
        self._repeat_of: dict[int, int] = {
            int(ev.detail["block_id"]): int(ev.detail["schedule_ordinal"])
            for ev in events if ev.kind == REPEAT_EVENT}
        # block id -> the protocol's robot_model that drives it, as stored at creation
        self._robot_models: dict[int, RobotModel] = {
            int(ev.detail["block_id"]): RobotModel.from_event(ev.detail)
            for ev in events if ev.kind == ROBOT_MODEL_EVENT}

    # -- construction -------------------------------------------------------------------
    @classmethod
    def create(cls, store: Store, loaded: LoadedProtocol, participant_code: str, seed: int, *,
               input_source: str | None = None, synthetic: bool = False,
               second_participant_code: str | None = None,
               purpose: str = SessionPurpose.STUDY) -> "SessionEngine":
        """Register the participant(s) and a session with a counterbalanced block order.

        ``purpose``: why the session is run (study, pilot, test, demo; stored with it).
        A two-participant protocol needs ``second_participant_code``; a one-participant
        protocol refuses it. A two-participant session records its ``individual_mode`` in
        the ``session_registered`` event.
        """
        protocol = loaded.protocol
        if input_source is None:
            input_source = default_input_source(synthetic)
        n = protocol.participants_per_session
        if n == 2 and second_participant_code is None:
            raise SessionError(f"protocol {loaded.name!r} is for two participants: give the "
                               "second participant's code too")
        if n == 1 and second_participant_code is not None:
            raise SessionError(f"protocol {loaded.name!r} is for one participant; a second "
                               "participant code was given")
        if second_participant_code == participant_code:
            raise SessionError(f"the two participants need different codes (both "
                               f"{participant_code!r})")
        with store.atomic():
            order = next_block_order(protocol, store.completed_block_orders(loaded.name))
            pid = store.create_participant(participant_code, synthetic=synthetic)
            pid2 = None if second_participant_code is None else store.create_participant(
                second_participant_code, synthetic=synthetic)
            sid = store.create_session(pid, loaded.name, loaded.text, list(order), seed,
                                       protocol_sha256=loaded.sha256, input_source=input_source,
                                       synthetic=synthetic, second_participant_id=pid2,
                                       purpose=purpose)
            engine = cls(store, protocol, loaded.name, sid)
            models = {}
            for sb in engine.schedule:
                block_id = store.create_block(
                    sid, sb.ordinal, sb.block.kind, protocol.block_trial_count(sb.protocol_index),
                    leader_coefficient=sb.block.leader_coefficient or None,
                    obstacles=sb.block.obstacles, show_partner_plan=sb.block.show_partner_plan,
                    participant_id=engine.participant_ids[sb.slot] if sb.slot is not None
                    else None)
                model = loaded.robot_models.get(sb.protocol_index)
                if model is not None:
                    # the model is stored with the session: resume never reads the file again
                    store.log_event(sid, ROBOT_MODEL_EVENT,
                                    {"block_id": int(block_id), **model.to_event(sb.ordinal)})
                    models[int(block_id)] = model
            engine._robot_models = models
            detail = {"participant_code": participant_code, "block_order": list(order),
                      "seed": seed, "protocol_sha256": loaded.sha256,
                      "input_source": input_source, "synthetic": synthetic,
                      "purpose": str(purpose)}
            if second_participant_code is not None:
                detail["second_participant_code"] = second_participant_code
                detail["individual_mode"] = str(engine.individual_mode)
            store.log_event(sid, REGISTERED_EVENT, detail)
        return engine

    @classmethod
    def load(cls, store: Store, session_id: int) -> "SessionEngine":
        """Rebuild the engine of a stored session from the protocol text stored with it."""
        row = store.get_session(session_id)
        protocol = parse_protocol(tomllib.loads(row.protocol_text),
                                  source=f"session {session_id}'s protocol")
        return cls(store, protocol, row.protocol_name, session_id)

    # -- derived state ------------------------------------------------------------------
    @property
    def participant_ids(self) -> tuple[int, ...]:
        """The session's participants: (first,) or (first, second) in a dyad session."""
        if self.second_participant_id is None:
            return (self.participant_id,)
        return (self.participant_id, self.second_participant_id)

    def drivers(self, block: Block) -> tuple[int, ...]:
        """Whose force moves the point in ``block``: the participant of a block done alone
        (``blocks.participant_id``), else every participant of the session (both in a
        dyad block, F_h = F_h1 + F_h2), in session order."""
        if block.participant_id is not None:
            return (int(block.participant_id),)
        return self.participant_ids

    def slot_of(self, block: Block) -> int | None:
        """0 or 1 for a block done alone by the session's first or second participant
        (``blocks.participant_id``), None for a block that names no participant: the dyad
        block both drive, and every block of a one-participant session."""
        pid = block.participant_id
        return None if pid is None else self.participant_ids.index(int(pid))

    def block_group(self, block: Block | None = None) -> list[Block]:
        """The blocks that run together with ``block`` (default: the current block), in
        ordinal order: under ``individual_mode = "simultaneous"`` the two rows of one
        protocol individual block (slot 0 and slot 1, each participant on a point of their
        own), else ``[block]``. A repeated individual block (one-participant robot
        protocols only) is a group of one. ``[]`` when no block is left."""
        if block is None:
            block = self.current_block()
            if block is None:
                return []
        sb = self.scheduled(block)
        if (sb.slot is None or self.individual_mode != IndividualMode.SIMULTANEOUS
                or int(block.id) in self._repeat_of):
            return [block]
        return [b for b in self.blocks() if int(b.id) not in self._repeat_of
                and (o := self.scheduled(b)).protocol_index == sb.protocol_index
                and o.slot is not None]

    @property
    def status(self) -> str:
        return self.store.get_session(self.session_id).status

    def blocks(self) -> list[Block]:
        return self.store.blocks_of(self.session_id)

    def current_block(self) -> Block | None:
        """The first block that is not completed (None when all are)."""
        return next((b for b in self.blocks() if b.status != BlockStatus.COMPLETED), None)

    def last_completed_block(self) -> Block | None:
        done = [b for b in self.blocks() if b.status == BlockStatus.COMPLETED]
        return done[-1] if done else None

    def trial_queue(self, block: Block) -> list[PlannedTrial]:
        """The block's plan followed by one repeat per aborted trial (module docstring)."""
        sb = self.scheduled(block)
        repeat = self.repeat_number(block)
        # a repeat gets a shuffle of its own (new trials, not the same order again)
        seed = self.seed + REPEAT_SEED_STRIDE * repeat
        plan = plan_block_trials(self.protocol, sb.protocol_index, seed, slot=sb.slot)
        queue = [PlannedTrial(block.id, block.ordinal, spec.ordinal, spec.condition,
                              spec.obstacles) for spec in plan]
        stored = {t.ordinal: t for t in self.store.trials_of(block.id)}
        k = 0
        while k < len(queue):
            t = stored.get(queue[k].ordinal)
            if t is not None and t.outcome == TrialOutcome.ABORTED:
                q = queue[k]
                queue.append(PlannedTrial(q.block_id, q.block_ordinal, len(queue), q.condition,
                                          q.obstacles, repeat_of_ordinal=q.ordinal))
            k += 1
        return queue

    def scheduled(self, block: Block) -> ScheduledBlock:
        """The protocol block a stored block row runs (a repeat runs the one it repeats)."""
        source = self._repeat_of.get(int(block.id))
        if source is not None:
            return self.schedule[source]
        repeats_before = sum(1 for b in self.blocks() if int(b.id) in self._repeat_of
                             and b.ordinal < block.ordinal)
        return self.schedule[block.ordinal - repeats_before]

    def repeat_number(self, block: Block) -> int:
        """0 for a block of the plan, k for the k-th repeat of the individual block."""
        if int(block.id) not in self._repeat_of:
            return 0
        return sum(1 for b in self.blocks() if int(b.id) in self._repeat_of
                   and b.ordinal <= block.ordinal)

    def robot_model_for(self, block: Block) -> RobotModel | None:
        """The protocol's robot_model that drives this robot block (stored with the session
        at creation, :mod:`station.protocol.robot_model`), else None: the robot then uses
        the participant's own accepted fit (``blocks.fit_id``)."""
        return self._robot_models.get(int(block.id))

    def fit_source_blocks(self) -> list[Block]:
        """The completed individual blocks the fit pools (the block and its repeats)."""
        return [b for b in self.blocks() if b.kind == BlockKind.INDIVIDUAL
                and b.status == BlockStatus.COMPLETED]

    def fit_successes(self) -> int:
        """Successful trials the fit can use, over :meth:`fit_source_blocks`."""
        return sum(1 for b in self.fit_source_blocks() for t in self.store.trials_of(b.id)
                   if fit_usable(t))

    def fit_shortfall(self) -> tuple[int, int] | None:
        """``(have, need)`` when the robot blocks wait for a fit that lacks successful
        trials (the way on: :meth:`repeat_individual_block` or abort), else None."""
        if not self.needs_fit() or self.status not in (SessionStatus.BREAK,
                                                       SessionStatus.FITTING):
            return None
        have, need = self.fit_successes(), self.protocol.fit.min_successful_trials
        return (have, need) if have < need else None

    def pending_trials(self, block: Block) -> list[PlannedTrial]:
        done = self.store.finished_trial_ordinals(block.id)
        return [p for p in self.trial_queue(block) if p.ordinal not in done]

    def needs_fit(self) -> bool:
        """True when a robot block is next and the session has no accepted fit."""
        nxt = self.current_block()
        return (nxt is not None and nxt.kind in ROBOT_KINDS
                and self.store.latest_fit(self.session_id, accepted_only=True) is None)

    def tlx_due(self) -> list[tuple[Block, int]]:
        """The NASA-TLX forms still missing, ``(block, participant_id)``: every participant
        rates every block they took part in (:meth:`drivers`) of the block group that
        completed last: in a dyad session both rate the dyad block, and after a
        simultaneous individual group each rates their own block."""
        if not (self.protocol.tlx.enabled and self.protocol.break_.tlx):
            return []
        last = self.last_completed_block()
        if last is None:
            return []
        # a form whose ratings are stored counts once its pairwise comparisons (if due
        # with it) are stored too: they follow in a commit of their own
        have = {(r.block_id, r.participant_id) for r in self.store.tlx_of(self.session_id)
                if not self.pairs_needed(r.participant_id)}
        return [(b, pid) for b in self.block_group(last) if b.status == BlockStatus.COMPLETED
                for pid in self.drivers(b) if (b.id, pid) not in have]

    def tlx_missing(self) -> Block | None:
        """The first completed block with a TLX form still due (None if none is)."""
        due = self.tlx_due()
        return due[0][0] if due else None

    def pairs_needed(self, participant_id: int | None = None) -> bool:
        """True when the 15 pairwise comparisons of ``participant_id`` (None: the first or
        only participant) are due with their next TLX (``pairwise = "once_per_session"``,
        none stored for them yet)."""
        pid = self.participant_id if participant_id is None else int(participant_id)
        return (self.protocol.tlx.enabled and self.protocol.tlx.pairwise == "once_per_session"
                and not self._pairs_of(pid))

    def _pairs_of(self, participant_id: int) -> list[TlxPair]:
        return [r for r in self.store.tlx_pairs_of(self.session_id)
                if int(r.participant_id) == participant_id]

    # -- transitions --------------------------------------------------------------------
    def _set_status(self, status: SessionStatus, *, ended: bool = False, **detail: object) -> None:
        with self.store.atomic():
            self.store.set_session_status(self.session_id, status, ended=ended)
            self.store.log_event(self.session_id, f"session_{status}", detail)

    def _member(self, participant_id: object) -> int:
        """``participant_id`` as an int, if it is one of this session's participants."""
        if isinstance(participant_id, bool) or not isinstance(participant_id, (int, np.integer)):
            raise SessionError(f"a participant id is an integer (got {participant_id!r})")
        pid = int(participant_id)
        if pid not in self.participant_ids:
            raise SessionError(f"participant {pid} is not in session {self.session_id} (its "
                               f"participants: {', '.join(map(str, self.participant_ids))})")
        return pid

    def _require(self, *statuses: str) -> str:
        s = self.status
        if s not in statuses:
            raise SessionError(f"session {self.session_id} is {s!r}; this needs {' or '.join(statuses)}")
        return s

    def consent_text(self) -> str:
        """The consent text for this session's input source: the one shown and stored."""
        return self.protocol.consent.text_for(self.store.get_session(self.session_id).input_source)

    def consent_answers(self) -> dict[int, bool]:
        """The consent answers given so far in this session, participant id -> agreed (read
        from the store, so a rebuilt engine knows who has answered)."""
        out: dict[int, bool] = {}
        for r in self.store.consents_of(self.session_id):
            out.setdefault(int(r.participant_id), bool(r.agreed))
        return out

    def consent_of(self, participant_id: int, agreed: bool, *, method: str = "screen",
                   confirmed_by: str | None = None) -> str:
        """Record one participant's answer to the consent form (the text shown is
        :meth:`consent_text`); returns the session status after it.

        Everyone agreed -> ``consented``. A decline -> ``declined`` at once (blocks aborted,
        session ended); the other participant, if not asked yet, is not asked and nothing
        is recorded for them. One agreement of two -> still ``registered``, waiting for the
        other answer. An unknown participant, a second answer of the same participant or a
        session that is not ``registered``: SessionError, nothing recorded. ``method``
        ``paper`` with ``confirmed_by``: a signed paper form the operator recorded
        (station.store's ``record_consent``).
        """
        self._require(SessionStatus.REGISTERED)
        pid = self._member(participant_id)
        if not isinstance(agreed, (bool, np.bool_)):
            raise SessionError(f"a consent answer is true or false (got {agreed!r})")
        answers = self.consent_answers()
        if pid in answers:
            given = "agreed" if answers[pid] else "declined"
            raise SessionError(f"participant {pid} has already answered the consent form of "
                               f"session {self.session_id} ({given})")
        c = self.protocol.consent
        with self.store.atomic():
            self.store.record_consent(self.session_id, pid, c.version, self.consent_text(),
                                      bool(agreed), method=method, confirmed_by=confirmed_by)
            if not agreed:
                for b in self.blocks():
                    self.store.set_block_status(b.id, BlockStatus.ABORTED)
                self._set_status(SessionStatus.DECLINED, ended=True, consent_version=c.version,
                                 participant_id=pid)
            elif {*answers, pid} >= set(self.participant_ids):
                self._set_status(SessionStatus.CONSENTED, consent_version=c.version)
            # else the other participant has not answered yet: no state change, and the
            # consents row (with its time) is the record of this answer
        return self.status

    def consent(self, agreed: bool, second_agreed: bool | None = None) -> None:
        """Record the answer(s) to the consent form: the participant's, and in a dyad session
        the second participant's (``second_agreed``, required there), through
        :meth:`consent_of` in that order (a first decline ends the session before the
        second answer is recorded). Anyone declining ends the session."""
        self._require(SessionStatus.REGISTERED)
        if (second_agreed is None) != (self.second_participant_id is None):
            raise SessionError("this session has two participants: both answers are needed"
                               if second_agreed is None else
                               "this session has one participant: one answer is needed")
        if self.consent_answers():
            raise SessionError(f"session {self.session_id} already has a consent answer: ask "
                               "the participant(s) still to answer one by one (consent_of)")
        with self.store.atomic():
            if (self.consent_of(self.participant_id, agreed) == SessionStatus.REGISTERED
                    and second_agreed is not None and self.second_participant_id is not None):
                self.consent_of(self.second_participant_id, second_agreed)

    def start_block(self) -> Block:
        """Start (or continue) the current block and the blocks that run together with it
        (:meth:`block_group`): every unfinished block of the group is set running, with one
        ``session_running`` change whose ``block_ordinals`` name them. Returns the first."""
        status = self._require(SessionStatus.CONSENTED, SessionStatus.BREAK, SessionStatus.RUNNING,
                               SessionStatus.INTERRUPTED, SessionStatus.PAUSED)
        if status == SessionStatus.BREAK and self.tlx_missing() is not None:
            raise SessionError("the NASA-TLX of the last block is not submitted yet")
        if self.needs_fit():
            raise SessionError("the robot blocks need an accepted fit of the individual block")
        block = self.current_block()
        if block is None:
            raise SessionError("all blocks are completed")
        group = [b for b in self.block_group(block) if b.status != BlockStatus.COMPLETED]
        with self.store.atomic():
            fit = self.store.latest_fit(self.session_id, accepted_only=True)
            for b in group:
                self.store.set_block_status(b.id, BlockStatus.RUNNING)
                if fit and b.kind in ROBOT_KINDS and b.fit_id is None:
                    self.store.set_block_fit(b.id, fit.id)
            self._set_status(SessionStatus.RUNNING, block_ordinal=block.ordinal,
                             kind=block.kind, block_ordinals=[b.ordinal for b in group])
        return self.store.get_block(block.id)

    def trial_setup(self, planned: PlannedTrial) -> TrialSetup:
        """What the loop core needs for this trial (geometry, rules, partner)."""
        p = self.protocol
        block = self.store.get_block(planned.block_id)
        c = planned.condition
        geom = TrialGeometry(
            start_x=c.start_m[0], start_y=c.start_m[1], target_x=c.target_m[0],
            target_y=c.target_m[1], target_width_m=c.width_m,
            obstacle_ax=c.obstacle_a_m[0], obstacle_ay=c.obstacle_a_m[1],
            obstacle_bx=c.obstacle_b_m[0], obstacle_by=c.obstacle_b_m[1],
            has_obstacle=planned.obstacles)
        partner = None
        if block.kind in ROBOT_KINDS:
            fit = self.store.get_fit(block.fit_id) if block.fit_id else None
            if fit is None:
                raise SessionError(f"block {block.ordinal} has no fit for the robot partner")
            model = self.robot_model_for(block)
            # a protocol's robot_model replaces the participant's fit (which is still stored
            # and is the block's fit_id: the fit the session made, not the robot's model);
            # robot_model_side = "participant" mirrors it to that fit's side
            own = OAParams.from_dict(fit.params)
            partner = model.params_for(own.side) if model is not None else own
        return TrialSetup(
            geom=geom, rules=rules_of(p), obstacle=planned.obstacles,
            leader_coefficient=float(block.leader_coefficient or 0.0),
            partner_params=partner, kp_n_per_m=p.partner.kp_n_per_m,
            kd_n_s_per_m=p.partner.kd_n_s_per_m,
            partner_start_delay_s=p.partner.start_delay_s,
            partner_phase_stop_gain_per_m2=p.partner.phase_stop_gain_per_m2,
            hold_at_start_s=p.timing.hold_at_start_s,
            tag=planned)

    def record_trial(self, planned: PlannedTrial, done: FinishedTrial, started_at: str) -> int:
        """Commit a finished trial (row + samples) in one transaction.

        ``started_at``/``ended_at`` come from the trial's wall-clock stamps
        (``done.wall_start_s``/``wall_end_s``, set where the loop runs); ``started_at`` is the
        fallback for a trial without them, ``ended_at`` then the time of storing.
        """
        row = trial_row(planned, done, started_at)
        return self.store.write_trial(row, done.samples, clock_s=done.clock_s,
                                      device_seq=getattr(done, "device_seq", None))

    def finish_block(self) -> None:
        """The current block group (:meth:`block_group`) has no pending trials left: complete
        every block of it and go to the break (or end the session). Refused, naming the
        block, while any block of the group still has trials to run."""
        self._require(SessionStatus.RUNNING)
        group = [b for b in self.block_group() if b.status != BlockStatus.COMPLETED]
        for b in group:
            n = len(self.pending_trials(b))
            if n:
                raise SessionError(f"block {b.ordinal} still has trials to run ({n} pending)")
        with self.store.atomic():
            for b in group:
                self.store.set_block_status(b.id, BlockStatus.COMPLETED)
                self.store.log_event(self.session_id, "block_completed",
                                     {"block_ordinal": b.ordinal, "kind": b.kind})
            if self.current_block() is None and not self.tlx_due():
                self._set_status(SessionStatus.COMPLETED, ended=True)
            else:
                self._set_status(SessionStatus.BREAK, after_block=group[-1].ordinal,
                                 break_s=self.protocol.break_.duration_s)

    def submit_tlx(self, ratings: Mapping[str, object],
                   pair_choices: Sequence[object] | None = None, *,
                   participant_id: int | None = None) -> dict[str, float | None]:
        """Store one participant's TLX of a completed block due from them (:meth:`tlx_due`)
        and, once per session and participant, their pairwise comparisons.

        ``participant_id``: whose form it is (None: the first or only participant).
        ``pair_choices``: ``(scale_a, scale_b, chosen)`` tuples or mappings with those keys, in
        presentation order (checked by :func:`station.tlx.check_choices`); the weighted
        score uses that participant's own comparisons. Returns the scores. The session goes
        on (completed after the last block) only when every due form is in. Raises
        TlxError/SessionError for bad or unexpected input; nothing is stored then.
        """
        self._require(SessionStatus.BREAK)
        pid = self.participant_id if participant_id is None else self._member(participant_id)
        due = [b for b, who in self.tlx_due() if who == pid]
        if not due:
            raise SessionError("no NASA-TLX is due" + (
                f" from participant {pid}" if self.second_participant_id is not None else ""))
        block = due[0]
        if self._tlx_row(block, pid) is not None:  # the ratings are in: only the pairs
            if pair_choices is None:
                raise SessionError("the 15 pairwise comparisons are due with this TLX")
            return self.submit_tlx_pairs(pair_choices, participant_id=participant_id)
        clean = tlx_scoring.parse_ratings(ratings, step=self.protocol.tlx.step)
        checked: list[tlx_scoring.PairChoice] = []
        pairs_due = self.pairs_needed(pid)
        if pairs_due:
            if pair_choices is None:
                raise SessionError("the 15 pairwise comparisons are due with this TLX")
            checked = tlx_scoring.check_choices(pair_choices)  # tuples or mappings
            w: dict[str, int] | None = tlx_scoring.weights(checked)
        else:
            stored = self._pairs_of(pid)
            w = tlx_scoring.weights([(r.scale_a, r.scale_b, r.chosen) for r in stored]) \
                if stored else None
        result = tlx_scoring.score(clean, w)
        with self.store.atomic():
            if pairs_due:
                self.store.record_tlx_pairs(
                    self.session_id, pid,
                    [(c.scale_a, c.scale_b, c.chosen, i) for i, c in enumerate(checked)],
                    block_id=block.id)
            self.store.record_tlx(self.session_id, block.id, pid, clean,
                                  result.raw_score, result.weighted_score)
            detail = {"block_ordinal": block.ordinal, "raw": result.raw_score,
                      "weighted": result.weighted_score}
            if self.second_participant_id is not None:
                detail["participant_id"] = pid
            self.store.log_event(self.session_id, "tlx_submitted", detail)
            if self.current_block() is None and not self.tlx_due():
                self._set_status(SessionStatus.COMPLETED, ended=True)
        return {"raw_score": result.raw_score, "weighted_score": result.weighted_score}

    def _tlx_row(self, block: Block, pid: int) -> Tlx | None:
        return next((r for r in self.store.tlx_of(self.session_id)
                     if r.block_id == block.id and r.participant_id == pid), None)

    def ratings_awaiting_pairs(self, participant_id: int | None = None) -> dict[str, int] | None:
        """The stored ratings ``{scale: value}`` of ``participant_id``'s form whose pairwise
        comparisons are still due (None: no such form)."""
        pid = self.participant_id if participant_id is None else int(participant_id)
        if not self.pairs_needed(pid):
            return None
        for block, who in self.tlx_due():
            row = self._tlx_row(block, who) if who == pid else None
            if row is not None:
                return {k: int(row.rating(k)) for k in tlx_scoring.SCALES}
        return None

    def submit_tlx_ratings(self, ratings: Mapping[str, object], *,
                           participant_id: int | None = None) -> dict[str, float | None]:
        """Commit one participant's six TLX ratings of the block due from them now, on
        submit; their pairwise comparisons, if due with this form, follow in a commit of
        their own (:meth:`submit_tlx_pairs`; the weighted score is set then). Without
        pairs due this is the whole form (:meth:`submit_tlx`). Returns the scores."""
        self._require(SessionStatus.BREAK)
        pid = self.participant_id if participant_id is None else self._member(participant_id)
        if not self.pairs_needed(pid):
            return self.submit_tlx(ratings, None, participant_id=participant_id)
        due = [b for b, who in self.tlx_due() if who == pid]
        if not due:
            raise SessionError("no NASA-TLX is due" + (
                f" from participant {pid}" if self.second_participant_id is not None else ""))
        block = due[0]
        if self._tlx_row(block, pid) is not None:
            raise SessionError("these NASA-TLX ratings are stored already; the pairwise "
                               "comparisons are due")
        clean = tlx_scoring.parse_ratings(ratings, step=self.protocol.tlx.step)
        result = tlx_scoring.score(clean, None)
        with self.store.atomic():
            self.store.record_tlx(self.session_id, block.id, pid, clean,
                                  result.raw_score, None)
            detail = {"block_ordinal": block.ordinal, "raw": result.raw_score,
                      "weighted": None, "pairs_due": True}
            if self.second_participant_id is not None:
                detail["participant_id"] = pid
            self.store.log_event(self.session_id, "tlx_submitted", detail)
        return {"raw_score": result.raw_score, "weighted_score": None}

    def submit_tlx_pairs(self, pair_choices: Sequence[object], *,
                         participant_id: int | None = None) -> dict[str, float | None]:
        """Commit the pairwise comparisons of the form whose ratings are stored
        (:meth:`submit_tlx_ratings`) and set its weighted score; the session completes
        after the last block once every form is in. Returns the scores."""
        self._require(SessionStatus.BREAK)
        pid = self.participant_id if participant_id is None else self._member(participant_id)
        ratings = self.ratings_awaiting_pairs(pid)
        found = next(((b, r) for b, who in self.tlx_due()
                      if who == pid and (r := self._tlx_row(b, pid)) is not None), None)
        if ratings is None or found is None:
            raise SessionError("the ratings come before the pairwise comparisons")
        block, row = found
        checked = tlx_scoring.check_choices(pair_choices)
        result = tlx_scoring.score(ratings, tlx_scoring.weights(checked))
        with self.store.atomic():
            self.store.record_tlx_pairs(
                self.session_id, pid,
                [(c.scale_a, c.scale_b, c.chosen, i) for i, c in enumerate(checked)],
                block_id=block.id)
            self.store.set_tlx_weighted_score(row.id, result.weighted_score)
            detail = {"block_ordinal": block.ordinal, "weighted": result.weighted_score}
            if self.second_participant_id is not None:
                detail["participant_id"] = pid
            self.store.log_event(self.session_id, "tlx_pairs_submitted", detail)
            if self.current_block() is None and not self.tlx_due():
                self._set_status(SessionStatus.COMPLETED, ended=True)
        return {"raw_score": result.raw_score, "weighted_score": result.weighted_score}

    def repeat_individual_block(self) -> Block:
        """Add a new individual block right after the last one (same kind, new trials; the
        earlier block stays stored) and make it the next block. For an individual block
        that gave the fit too few successful trials (or a fit the operator rejected)."""
        self._require(SessionStatus.BREAK, SessionStatus.FITTING)
        if not self.needs_fit():
            raise SessionError("no fit is due: the individual block needs no repeat now")
        if self.tlx_missing() is not None:
            raise SessionError("the NASA-TLX of the last block is not submitted yet")
        sources = self.fit_source_blocks()
        if not sources:
            raise SessionError("the individual block is not completed")
        last = sources[-1]
        sb = self.scheduled(last)
        ordinal = last.ordinal + 1
        with self.store.atomic():
            self.store.make_room_for_block(self.session_id, ordinal)
            block_id = self.store.create_block(
                self.session_id, ordinal, BlockKind.INDIVIDUAL,
                self.protocol.block_trial_count(sb.protocol_index),
                obstacles=sb.block.obstacles, participant_id=last.participant_id)
            self._repeat_of[block_id] = sb.ordinal
            self.store.log_event(self.session_id, REPEAT_EVENT, {
                "block_id": block_id, "block_ordinal": ordinal,
                "schedule_ordinal": sb.ordinal, "repeat_of_block_ordinal": last.ordinal,
                "fit_successes": self.fit_successes(),
                "fit_needs": self.protocol.fit.min_successful_trials})
            if self.status == SessionStatus.FITTING:  # a rejected fit: back to the break
                self._set_status(SessionStatus.BREAK, repeat_block_ordinal=ordinal)
        return self.store.get_block(block_id)

    def fit(self, *, intervals: bool = True) -> tuple[int, FitResult]:
        """Fit the OA model to the successful trials of the individual block (and its
        repeats); store it (undecided). Too few successes: SessionError, status unchanged
        (the operator repeats the individual block or aborts). ``intervals=False`` skips the
        trial bootstrap (same parameters, sandwich standard errors only: ``station power``,
        which reads no interval of a fit)."""
        sources = self.fit_source_blocks()
        if not sources:
            raise SessionError("the individual block is not completed")
        block = sources[-1]
        f = self.protocol.fit
        trials = [t for b in sources for t in observed_trials(self.store, b.id)]
        if len(trials) < f.min_successful_trials:
            raise SessionError(f"the fit needs {f.min_successful_trials} successful trials of "
                               f"the individual block and has {len(trials)}: repeat the "
                               "individual block or abort the session")
        self._set_status(SessionStatus.FITTING, source_block_ordinal=block.ordinal)
        bounds = FitBounds(stiffness_range_s2=f.stiffness_range_s2,
                           damping_range_s=f.damping_range_s,
                           lam_range=f.lam_range, beta_range=f.beta_range)
        res = fit_oa_params(trials, bounds=bounds, max_evaluations=f.max_evaluations,
                            point_radius_m=self.protocol.task.point_radius_m,
                            onset_speed_m_per_s=self.protocol.timing.onset_speed_m_per_s,
                            n_bootstrap=BOOTSTRAP_REPLICATES if intervals else 0)
        with self.store.atomic():
            fit_id = self.store.record_fit(self.session_id, block.id, res.params.to_dict(),
                                           res.rmse_m, n_trials=res.n_trials,
                                           fit_seconds=res.fit_seconds, detail=res.detail)
            self.store.log_event(self.session_id, "fit_computed",
                                 {"fit_id": fit_id, "rmse_m": res.rmse_m,
                                  "n_trials": res.n_trials})
        return fit_id, res

    def accept_fit(self, fit_id: int, accepted: bool = True) -> None:
        """The operator's decision on a fit; accepting it lets the robot blocks start."""
        with self.store.atomic():
            self.store.set_fit_accepted(fit_id, accepted)
            self._set_status(SessionStatus.BREAK if accepted else SessionStatus.FITTING,
                             fit_id=fit_id, accepted=accepted)

    def pause(self, reason: str = "operator", **detail: object) -> None:
        """Pause the running block; ``detail`` goes into the ``session_paused`` event beside
        the reason (e.g. whose page disconnected)."""
        self._require(SessionStatus.RUNNING)
        self._set_status(SessionStatus.PAUSED, ended=False, reason=reason, **detail)

    def unpause(self) -> None:
        self._require(SessionStatus.PAUSED)
        self._set_status(SessionStatus.RUNNING)

    def abort(self, reason: str = "operator") -> None:
        with self.store.atomic():
            for b in self.blocks():
                if b.status in (BlockStatus.PENDING, BlockStatus.RUNNING, BlockStatus.PAUSED):
                    self.store.set_block_status(b.id, BlockStatus.ABORTED)
            self._set_status(SessionStatus.ABORTED, ended=True, reason=reason)

    def mark_interrupted(self, reason: str) -> None:
        """Record that the session stopped unexpectedly (found unfinished at start-up)."""
        self._set_status(SessionStatus.INTERRUPTED, reason=reason, was=self.status)

    def resume(self) -> dict[int, int]:
        """Continue an interrupted session where it stopped; returns finished trials per block.

        The state is derived from the database: not everyone agreed yet -> registered (the
        answers given are kept, :meth:`consent_answers`); no block finished -> consented;
        otherwise break (the TLX, fit or next block follow from there). A block group that
        was running continues with each block's pending trials.
        """
        self._require(SessionStatus.INTERRUPTED)
        finished = {b.ordinal: len(self.store.finished_trial_ordinals(b.id))
                    for b in self.blocks()}
        agreed = self.store.agreed_participant_ids(self.session_id) >= set(self.participant_ids)
        with self.store.atomic():
            self.store.log_event(self.session_id, "session_resumed",
                                 {"finished_trials_per_block": finished})
            if not agreed:
                self._set_status(SessionStatus.REGISTERED)
            elif self.current_block() is None and self.tlx_missing() is None:
                self._set_status(SessionStatus.COMPLETED, ended=True)
            elif self.last_completed_block() is None:
                self._set_status(SessionStatus.CONSENTED)
            else:
                self._set_status(SessionStatus.BREAK)
        return finished


def rules_of(protocol: Protocol) -> TrialRules:
    """TrialRules from a protocol's timing and task."""
    t, k = protocol.timing, protocol.task
    return TrialRules(dwell_s=t.dwell_s, reach_timeout_s=t.reach_timeout_s,
                      return_timeout_s=t.return_timeout_s,
                      onset_speed_m_per_s=t.onset_speed_m_per_s,
                      point_radius_m=k.point_radius_m, start_radius_m=k.start_radius_m)
