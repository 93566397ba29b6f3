"""What the station shows, as frozen dataclasses built by one pure function.

The controller's worker gathers the facts (its own state plus a few store reads) and calls
:func:`build_view`; the result replaces ``StationController.view`` in one assignment, so
the UI thread always reads a whole, consistent :class:`StationView` and never touches the
store or the engine. :class:`Screen` is what the participant's browser shows; the
controller decides it (:func:`participant_screen`) and ``station.ui.app`` draws it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, cast

import numpy as np

from station.protocol.robot_model import RobotModel
from station.store.rows import Block
from station.vocabulary import ROBOT_KINDS, ENDED_SESSION_STATUSES, InputSource, SessionStatus


class Screen(StrEnum):
    """What the participant's browser shows."""

    WAITING = "waiting"
    CONSENT = "consent"
    TASK = "task"
    BREAK = "break"
    TLX = "tlx"
    PAIRS = "pairs"
    THANKS = "thanks"
    ENDED = "ended"
    """A session that ended early (declined, aborted): no "the session is complete"."""


@dataclass(frozen=True)
class StorageView:
    """Whether finished trials are being stored (``ok``) or kept in memory."""

    ok: bool = True
    unsaved_trials: int = 0
    error: str | None = None
    #: the store's watchdog found the database's log deleted or replaced (error says so)
    lost: bool = False


@dataclass(frozen=True)
class DeviceView:
    """The UDP device link as the loop process reports it."""

    port: int
    stale: bool
    packet_rate_hz: float
    last_packet_age_s: float | None
    malformed: int
    received: int
    out_of_order: int = 0
    kind: str | None = None
    last_seq: int | None = None

    @classmethod
    def from_status(cls, status: Mapping[str, Any]) -> DeviceView:
        """From ``DeviceProxy.status()`` (the loop process's dict)."""
        return cls(**{k: status[k] for k in cls.__dataclass_fields__ if k in status})


@dataclass(frozen=True)
class InterruptedSessionView:
    """A session that can be resumed, with its finished trials per block."""

    session_id: int
    code: str
    """Its participant's code, or both codes (``"A + B"``) of a two-participant session."""
    protocol: str
    started_at: str | None
    finished_trials: tuple[int, ...]


@dataclass(frozen=True)
class BlockView:
    ordinal: int
    kind: str
    status: str
    planned: int


@dataclass(frozen=True)
class CurrentBlockView:
    """The first block that is not completed, with the outcomes stored so far."""

    ordinal: int
    kind: str
    n_total: int
    n_done: int
    outcomes: Mapping[str, int]
    show_partner_plan: bool


@dataclass(frozen=True)
class TrialView:
    """The condition of the armed trial."""

    ordinal: int
    distance_m: float
    width_m: float
    index_of_difficulty: float


@dataclass(frozen=True)
class LastTrialView:
    ordinal: int
    outcome: str
    movement_time_s: float | None
    missed_deadlines: int


@dataclass(frozen=True)
class FitView:
    """The fit waiting for the operator's decision, with its overlay figure."""

    fit_id: int
    rmse_m: float
    n_trials: int
    params: Mapping[str, float]
    fit_seconds: float
    image: np.ndarray = field(compare=False, repr=False)
    """Measured vs fitted paths (``station.analysis.fit_figure``), RGB uint8 (H, W, 3)."""
    accepted: bool | None = None
    """None while the operator has not decided; True once accepted."""
    rmse_guide: str = ""
    """Plain words on the RMSE (``station.analysis.fit_figure.rmse_guide``)."""
    estimates: tuple[tuple[str, float, float, bool], ...] = ()
    """Each fitted quantity (``station.model.fit.quantities``) as (name, value, standard
    error, pinned down), from the stored fit's ``detail.estimates``."""


@dataclass(frozen=True)
class RobotModelView:
    """Which OA model drives the robot in the current robot block: the protocol's
    ``robot_model`` file (``from_file``) or the participant's own accepted fit."""

    from_file: bool
    source: str
    """The file as the protocol names it, or ``fit <id>`` for the participant's fit."""
    unit: str
    """Whom the model describes: a participant code, or ``A+B`` for a pair."""
    sentence: str
    """The line the console shows, e.g. "The robot uses the model in typical_pair.json
    (pair SIM-1-001+SIM-1-002, 76 trials, RMSE 2.19 mm), not P07's own fit (fit 3; stored)." """


def robot_model_view(block: Block | None, model: RobotModel | None,
                     participant_code: str, accepted_fit_id: int | None = None,
                     ) -> RobotModelView | None:
    """The :class:`RobotModelView` of a block row (None unless it is a robot block);
    ``model``: ``SessionEngine.robot_model_for(block)``; ``accepted_fit_id``: the session's
    accepted fit, if any (a block not started yet names no fit of its own)."""
    if block is None or block.kind not in ROBOT_KINDS:
        return None
    fit_id = block.fit_id or accepted_fit_id
    fit = f"fit {fit_id}" if fit_id else None
    if model is not None:
        side = (f", mirrored to {participant_code}'s preferred side"
                if model.side_mode == "participant" else ", on the side in the file")
        own = f"({fit}; stored)" if fit else "(fitted after the individual block and stored)"
        return RobotModelView(True, model.source, model.unit,
                              f"The robot uses the model in {model.describe()}{side}, not "
                              f"{participant_code}'s own fit {own}.")
    if fit is None:  # no fit is accepted yet: nothing drives the robot so far
        return RobotModelView(False, "no fit yet", participant_code,
                              f"The robot will use {participant_code}'s own fit once one is "
                              "accepted (none yet).")
    return RobotModelView(False, fit, participant_code,
                          f"The robot uses {participant_code}'s own fit ({fit}).")


@dataclass(frozen=True)
class FitProgress:
    """What the fit needs and has: successful usable trials of the individual block(s)."""

    have: int
    need: int
    short: bool
    """True when the individual block is done and gave too few: repeat it or abort."""


@dataclass(frozen=True)
class GetReadyView:
    """The get-ready before a block's first trial: the task is shown, no target yet."""

    seconds: float
    """The protocol's ``timing.get_ready_s``."""
    left_s: float | None
    """Seconds until the first trial arms; None while the participant's page has not
    drawn the task yet (the count starts then)."""
    waiting_for: tuple[str, ...] = ()
    """Two participants: the letters whose page has not drawn the task yet."""
    not_rendered: tuple[str, ...] = ()
    """Two participants: the letters whose page did not answer that it rendered the task
    (the count started when it was sent)."""


SLOT_LETTERS = ("A", "B")
"""The names of the participant slots of a two-participant session, as the screens say them."""


@dataclass(frozen=True)
class SlotView:
    """One participant of a two-participant session (slot 0 = A, slot 1 = B): who, with
    which input, on which page, and what that page shows."""

    slot: int
    letter: str
    code: str
    input_source: str
    page: int | None
    """The viser client id of the participant page assigned to this slot (None: none)."""
    consent: bool | None
    """This participant's answer to the consent form (None: not answered yet)."""
    lane: int | None
    """The loop lane (point) this participant moves in the running block; None when the
    participant is not in it (in turn: the other one's block) or no block runs."""
    setup: Any
    """The armed (or last) trial of that lane, what the page draws."""
    n_done: int
    n_total: int
    """Trials stored and planned in this participant's block of the running group (for the
    coupled block: the block both drive)."""
    screen: Screen
    waiting_text: str = ""
    """What the page says on a waiting screen (e.g. the other participant's turn)."""
    tlx_due: bool = False
    """This participant's NASA-TLX of the last block is still due."""
    pairs: tuple[tuple[str, str], ...] | None = None
    """This participant's order of the 15 pairwise comparisons, while they are due."""
    ratings: tuple[tuple[str, int], ...] | None = None
    """This participant's ratings the station holds while their pairs are due."""
    tlx_draft: tuple[tuple[str, int], ...] = ()
    """The ratings this participant gave on the TLX form but did not submit yet (kept by
    the station, so a reloaded page shows them again; not in the results)."""
    block_ordinal: int | None = None
    """The ordinal of the block this participant is in now (None: in no running block)."""
    outcomes: Mapping[str, int] = field(default_factory=dict)
    """The outcomes stored so far in that block."""
    last_trial: LastTrialView | None = None
    """The last finished trial this participant took part in (this session)."""

    @property
    def needs_page(self) -> bool:
        """A person reads this slot's consent and task on a page (not a simulated one)."""
        return self.input_source != InputSource.SIMULATED


@dataclass(frozen=True)
class SessionView:
    id: int
    code: str
    protocol: str
    status: str
    block_order: tuple[str, ...]
    consent_text: str
    blocks: tuple[BlockView, ...]
    current_block: CurrentBlockView | None
    trial: TrialView | None
    setup: Any  # the armed trial's TrialSetup (what the loop runs), None between trials
    plan_path: tuple[tuple[float, float], ...] | None
    tlx_due: bool
    pairs: tuple[tuple[str, str], ...] | None
    ratings_given: bool
    break_left_s: float | None
    fit: FitView | None
    last_trial: LastTrialView | None
    paused: bool
    pause_reason: str | None = None
    fit_progress: FitProgress | None = None
    get_ready: GetReadyView | None = None
    tlx_enabled: bool = True
    ratings: tuple[tuple[str, int], ...] | None = None
    """The TLX ratings the station holds while the pairwise comparisons are due (shown back)."""
    robot_model: RobotModelView | None = None
    """Which model drives the robot in the current block (None outside robot blocks)."""
    purpose: str = "study"
    """The session's purpose (study, pilot, test, demo): the results use study sessions only."""
    slots: tuple[SlotView, ...] = ()
    """The two participants of a two-participant session; empty with one participant."""
    robot_blocks: bool = True
    """The session's protocol has robot blocks (so the OA model is fitted during it)."""
    tlx_draft: tuple[tuple[str, int], ...] = ()
    """The TLX ratings given but not submitted yet (a reloaded page shows them again)."""
    page: int | None = None
    """The participant page (client id) bound to a one-participant session: its consent,
    task and NASA-TLX show there only (None: none yet, or a two-participant session)."""
    paused_for: str | None = None
    """The participant (letter) whose page or device paused the block, if one did."""

    @property
    def is_open(self) -> bool:
        """The session has not ended (completed, declined, aborted): it is the station's
        until it does (an interrupted one is resumed)."""
        return self.status not in ENDED_SESSION_STATUSES


@dataclass(frozen=True)
class StationView:
    """Everything the UI shows, replaced as a whole after every command."""

    version: int = 0
    message: str = ""
    note_step: str = ""
    """The console step the message concerns (session, block, break, fit; "" for the top)."""
    storage: StorageView = StorageView()
    device: DeviceView | None = None
    interrupted: tuple[InterruptedSessionView, ...] = ()
    input_source: str = InputSource.BROWSER
    loop_scheduling: str | None = None
    screen: Screen = Screen.WAITING
    session: SessionView | None = None


@dataclass(frozen=True)
class SessionFacts:
    """What the controller read for the view: the session's stored state and its own."""

    session_id: int
    code: str
    protocol_name: str
    status: str
    block_order: Sequence[str]
    consent_text: str
    blocks: Sequence[Block]  # the session's blocks
    current_block: Block | None  # the first block not completed
    current_n_total: int
    current_outcomes: Mapping[str, int]
    setup: Any
    plan_path: Sequence[tuple[float, float]] | None
    tlx_due: bool
    pair_order: Sequence[tuple[str, str]] | None
    ratings_given: bool
    break_ends_at: float | None
    fit: FitView | None
    last_trial: LastTrialView | None
    paused: bool
    pause_reason: str | None = None
    fit_progress: FitProgress | None = None
    get_ready_s: float | None = None  # the get-ready's length while one is due
    get_ready_ends_at: float | None = None  # the controller clock's end of it, once counting
    get_ready_pages: tuple[tuple[str, ...], tuple[str, ...]] = ((), ())  # (letters not drawn yet, letters drawn unrendered)
    tlx_enabled: bool = True
    ratings: Mapping[str, int] | None = None
    robot_model: RobotModelView | None = None  # robot_model_view(current block, ...)
    purpose: str = "study"
    slots: Sequence[SlotView] = ()  # a two-participant session's participants (slot_views)
    robot_blocks: bool = True  # the protocol has robot blocks (a fit during the session)
    tlx_draft: Mapping[str, int] | None = None  # ratings given, not submitted (the form)
    page: int | None = None  # a one-participant session's bound participant page
    paused_for: str | None = None  # the participant letter whose page paused the block


def participant_screen(status: str | None, *, tlx_due: bool, ratings_given: bool,
                       break_running: bool) -> Screen:
    """What the participant's browser shows for a session in ``status`` (None: no session)."""
    if status is None:
        return Screen.WAITING
    if status == SessionStatus.REGISTERED:
        return Screen.CONSENT
    if status == SessionStatus.COMPLETED:
        return Screen.THANKS
    if status in ENDED_SESSION_STATUSES:
        return Screen.ENDED
    if status == SessionStatus.RUNNING:
        return Screen.TASK
    if status in (SessionStatus.BREAK, SessionStatus.FITTING):
        if tlx_due:
            return Screen.PAIRS if ratings_given else Screen.TLX
        return Screen.BREAK if break_running else Screen.WAITING
    return Screen.WAITING


def slot_screen(status: str | None, *, consent: bool | None, in_block: bool,
                shared: Screen) -> Screen:
    """What the page of one participant of a two-participant session shows: the consent
    form until this participant answered, the task only while their block runs (in turn,
    the other one waits), else what both see (``shared``, :func:`participant_screen`)."""
    if status == SessionStatus.REGISTERED:
        return Screen.CONSENT if consent is None else Screen.WAITING
    if status == SessionStatus.RUNNING:
        return Screen.TASK if in_block else Screen.WAITING
    return shared


def slot_waiting_text(status: str | None, letter: str, other: str, *, consent: bool | None,
                      in_block: bool, other_in_block: bool, other_tlx_due: bool = False,
                      other_page_lost: bool = False) -> str:
    """The waiting screen's words for participant ``letter`` (``other``: the partner):
    what the partner is doing when the wait is theirs (reading the consent, their turn,
    rating their workload, their screen to come back)."""
    if status == SessionStatus.REGISTERED and consent is not None:
        return (f"## Thank you\nPlease wait: participant {other} is reading the consent "
                "form.")
    if status == SessionStatus.RUNNING and not in_block and other_in_block:
        return (f"## Participant {other}'s turn\nPlease wait: participant {other} does "
                "this set alone.")
    if status == SessionStatus.PAUSED and other_page_lost:
        return (f"## Please wait\nParticipant {other}'s screen has to reconnect; the block "
                "goes on once it is back.")
    if status in (SessionStatus.BREAK, SessionStatus.FITTING) and other_tlx_due:
        return (f"## Thank you\nPlease wait: participant {other} is rating their workload "
                "(NASA-TLX).")
    return "## Please wait\nThe operator is preparing the next step."


def build_view(*, version: int, message: str, now: float, note_step: str = "", input_source: str,
               loop_scheduling: str | None, storage: StorageView, storage_message: str,
               device_status: Mapping[str, Any] | None,
               interrupted: Sequence[InterruptedSessionView],
               session: SessionFacts | None) -> StationView:
    """The station's view from the facts (pure: no store, no engine, no clock of its own).

    ``storage_message`` (non-empty while trials are unsaved) goes before ``message``;
    ``now`` is the controller's clock, for the break countdown.
    """
    if storage_message:
        message = storage_message + (f" | {message}" if message else "")
    device = DeviceView.from_status(device_status) if device_status is not None else None
    if session is None:
        return StationView(version=version, message=message, storage=storage, device=device,
                           interrupted=tuple(interrupted), input_source=input_source,
                           loop_scheduling=loop_scheduling, screen=Screen.WAITING,
                           note_step=note_step)
    s = session
    cur = s.current_block
    current = None if cur is None else CurrentBlockView(
        ordinal=cur.ordinal, kind=cur.kind, n_total=s.current_n_total,
        n_done=sum(s.current_outcomes.values()), outcomes=dict(s.current_outcomes),
        show_partner_plan=bool(cur.show_partner_plan))
    planned = s.setup.tag if s.setup is not None else None
    trial = None if planned is None else TrialView(
        ordinal=planned.ordinal, distance_m=planned.condition.distance_m,
        width_m=planned.condition.width_m,
        index_of_difficulty=planned.condition.index_of_difficulty)
    view = SessionView(
        id=s.session_id, code=s.code, protocol=s.protocol_name, status=s.status,
        block_order=tuple(s.block_order), consent_text=s.consent_text,
        blocks=tuple(BlockView(b.ordinal, b.kind, b.status, b.n_trials_planned)
                     for b in s.blocks),
        current_block=current, trial=trial, setup=s.setup,
        plan_path=None if s.plan_path is None else tuple(
            cast("tuple[float, float]", tuple(p)) for p in s.plan_path),
        tlx_due=s.tlx_due,
        pairs=None if s.pair_order is None else tuple(
            cast("tuple[str, str]", tuple(p)) for p in s.pair_order),
        ratings_given=s.ratings_given,
        # a break is over once the session ended (its last form came in before the count)
        break_left_s=None if s.break_ends_at is None or s.status not in (
            SessionStatus.BREAK, SessionStatus.FITTING) else max(0.0, s.break_ends_at - now),
        fit=s.fit, last_trial=s.last_trial, paused=s.paused, pause_reason=s.pause_reason,
        fit_progress=s.fit_progress, tlx_enabled=s.tlx_enabled,
        get_ready=None if s.get_ready_s is None else GetReadyView(
            seconds=s.get_ready_s, left_s=None if s.get_ready_ends_at is None
            else max(0.0, s.get_ready_ends_at - now), waiting_for=tuple(s.get_ready_pages[0]),
            not_rendered=tuple(s.get_ready_pages[1])),
        ratings=None if s.ratings is None else tuple((k, int(v)) for k, v in s.ratings.items()),
        robot_model=s.robot_model,
        purpose=s.purpose, slots=tuple(s.slots), robot_blocks=s.robot_blocks,
        tlx_draft=tuple((k, int(v)) for k, v in (s.tlx_draft or {}).items()), page=s.page,
        paused_for=s.paused_for)
    screen = participant_screen(s.status, tlx_due=s.tlx_due, ratings_given=s.ratings_given,
                                break_running=view.break_left_s is not None)
    return StationView(version=version, message=message, storage=storage, device=device,
                       interrupted=tuple(interrupted), input_source=input_source,
                       loop_scheduling=loop_scheduling, screen=screen, session=view,
                       note_step=note_step)
