"""The live station controller: one session engine, the live loop, and a worker thread.

UI-independent: the browser app (``station.ui.app``) posts commands
(:mod:`station.session.commands`) and reads :attr:`StationController.view`
(:class:`station.session.view.StationView`); tests drive it the same way without a browser.

Threads: UI callbacks call :meth:`StationController.post`, which only queues. One worker
thread runs every command in order (:attr:`StationController._handlers`, one table from
command type to method) and is the only user of the session engine and the store; finished
trials come from the loop into the same queue (``TrialDone``), so storage never happens on
the loop's hot path and the engine is never used from two threads. :attr:`view` is a frozen
dataclass replaced atomically after every command (readers never see a half-made view).

Storage failures (disk full, database read-only, I/O error): when a finished trial cannot
be stored, the station stops recording instead of running on silently. The block is paused
(no next trial is armed; the running trial has already ended), the finished trial is kept
in memory (:class:`station.session.recovery.UnsavedTrials`) and ``view.message`` says what
failed and what to do; ``view.storage`` has the details. The worker retries the unsaved
trials every :data:`~station.session.recovery.STORAGE_RETRY_S` seconds (and on
``RetryStorage``); once they are stored the message says so and the operator continues the
block with Continue. Continue is refused while trials are unsaved. Events that cannot be
written to the store go to stderr. Any failure inside the worker's own bookkeeping (timers,
the view) is caught, so the worker thread never dies with the station still looking alive.

The store's watchdog (:mod:`station.store.watchdog`): after each stored trial the worker
copies the log into the database file (``Store.sync_to_file``) and keeps the trials stored
since the last complete copy; at least every :data:`STORAGE_CHECK_S` it asks whether the
log is still the one on disk. When another program deleted or replaced it, recording stops
the same way (the message names the cause and since when nothing is on disk), the kept
trials join the unsaved ones, and the retry reopens the database before storing them (each
exactly once: a trial already in the file is a ``DuplicateTrialError``, skipped).
"""

from __future__ import annotations

import dataclasses
import queue
import secrets
import sys
import threading
import time
import traceback
from collections.abc import Callable

import numpy as np

from station.errors import StationError, StoreError
from station.loop.commands import LoopCommand
from station.loop.drag import BrowserDragInput
from station.loop.process import DeviceSpec, LoopProcess
from station.model.oa import rollout
from station.model.participant import draw_population
from station.session.commands import (
    Abort, AcceptFit, AssignPage, ClientDisconnected, Command, Consent, Create, ExtendBreak,
    Log, Mark, PaperConsent,
    Pause, RepeatIndividualBlock, Resume, RetryStorage, Shutdown, SkipBreak, StartBlock,
    TaskShown, TlxDraft, TlxPairs, TlxRatings, TrialDone, Unpause)
from station.session.commands import DeleteParticipant, ExcludeSession
from station.session.engine import SessionEngine, fit_usable, observed_trials
from station.session.lanes import Lane, lane_of_slot, loop_lanes, plan_lanes
from station.session.recovery import UnsavedTrial, UnsavedTrials
from station.session.timeline import SessionTimeline
from station.session.view import (
    SLOT_LETTERS, FitProgress, FitView, InterruptedSessionView, LastTrialView, SessionFacts,
    SlotView, StationView, StorageView, build_view, participant_screen, robot_model_view,
    slot_screen, slot_waiting_text)
from station.store.errors import translate_sqlite_errors
from station.store.watchdog import StorageLostError
from station.vocabulary import (
    ENDED_SESSION_STATUSES, INPUT_SOURCES, ROBOT_KINDS, SESSION_PURPOSES, BlockKind, BlockStatus,
    InputSource, PauseReason, SessionPurpose, SessionStatus, TrialAbortReason, TrialOutcome)

_PSEUDONYM_ALPHABET = "ABCDEFGHJKLMNPQRSTUVWXYZ23456789"
PLAN_PATH_ROLLOUT_S = 2.5
"""How long the robot's planned path is simulated for the participant's screen [s]."""
PLAN_PATH_EVERY = 20
STORAGE_CHECK_S = 0.25
"""How often the worker asks the store's watchdog whether its files are still on disk [s]."""
"""Every how many rollout steps the planned path keeps a point (enough for a smooth line)."""
#: Commands that are not the operator's (or the participant's) steps: they leave the note.
_BACKGROUND_COMMANDS = (TrialDone, ClientDisconnected, Log, Mark, TaskShown, TlxDraft)
#: Which console step a command belongs to (the note goes next to it).
NOTE_STEP = {Create: "session", Resume: "session", Consent: "block", PaperConsent: "block",
             StartBlock: "block",
             Pause: "block", Unpause: "block", Abort: "block", ExtendBreak: "break",
             SkipBreak: "break", AcceptFit: "fit", RepeatIndividualBlock: "fit",
             RetryStorage: "block", ClientDisconnected: "block", TlxRatings: "break",
             TlxPairs: "break"}
#: Session statuses the station marks interrupted when it shuts down with them open.
_OPEN_STATUSES = (SessionStatus.RUNNING, SessionStatus.PAUSED, SessionStatus.BREAK,
                  SessionStatus.FITTING, SessionStatus.CONSENTED)


def new_pseudonym() -> str:
    """A random participant code like ``P-7KQ2M`` (no names, nothing identifying)."""
    return "P-" + "".join(secrets.choice(_PSEUDONYM_ALPHABET) for _ in range(5))


def _input_source(value: str) -> InputSource:
    """``value`` as an InputSource; StationError (a message for the operator) otherwise."""
    if value not in INPUT_SOURCES:
        raise StationError(f"unknown input source {value!r}; valid: {', '.join(INPUT_SOURCES)}")
    return InputSource(value)


def task_area_m(task) -> tuple[float, float, float, float]:
    """The task area (x_min, y_min, x_max, y_max) [m] a device session's virtual wall
    keeps the point in outside trials: the start and every target with the widest target
    width, the obstacle's half length and 4 cm around them (the part of the plane the
    screens show)."""
    import math

    d = max(task.distances_m)
    a = math.radians(task.direction_deg)
    sx, sy = task.start_m
    tx, ty = sx + d * math.cos(a), sy + d * math.sin(a)
    margin = 0.04 + max(task.widths_m) + 0.5 * task.obstacle_length_m
    return (min(sx, tx) - margin, min(sy, ty) - margin, max(sx, tx) + margin,
            max(sy, ty) + margin)


def _purpose(value: str) -> SessionPurpose:
    """``value`` as a SessionPurpose; StationError (a message for the operator) otherwise."""
    if value not in SESSION_PURPOSES:
        raise StationError(f"unknown session purpose {value!r}; valid: "
                           f"{', '.join(SESSION_PURPOSES)}")
    return SessionPurpose(value)


class StationController:
    """Runs sessions for one station database (see the module docstring)."""

    def __init__(self, store, default_protocol, *, protocols: dict | None = None,
                 clock: Callable[[], float] = time.monotonic, udp_host: str = "127.0.0.1",
                 udp_port: int = 9870, lsl=None, udp_socket=None, udp_socket_b=None,
                 device_max_force_n: float = 200.0, device_max_position_m: float = 2.0):
        self.store = store
        #: the LSL outlets (station.loop.lsl.LslOutlets) for the station's lifetime, or None
        self.lsl = lsl
        #: clock readings into the store, markers onto the LSL outlets (station.session.timeline)
        self.timeline = SessionTimeline(store, lsl)
        self.default_protocol = default_protocol
        self.protocols = dict(protocols or {default_protocol.name: default_protocol})
        self.clock = clock
        self.queue: queue.Queue[Command] = queue.Queue()
        self.engine: SessionEngine | None = None
        self.loop: LoopProcess | None = None
        self.drag = BrowserDragInput()
        #: the browser inputs of the loop, by participant slot (None: not a browser input)
        self.drags: tuple = (self.drag,)
        self.input_source: InputSource = InputSource.BROWSER
        #: each participant slot's input (one entry, or two in a two-participant session)
        self.slot_inputs: tuple[InputSource, ...] = (InputSource.BROWSER,)
        #: two-participant sessions: participant slot -> the client id of its page
        self.pages: dict[int, int] = {}
        #: pages that drew the task of the get-ready now due: client id -> whether the page
        #: answered a render request after it (False: only sent)
        self._drawn_pages: dict[int, bool] = {}
        self.udp_host, self.udp_port = udp_host, udp_port
        #: the device port bound for the station's lifetime (``station serve`` binds it at
        #: start-up); each device session's loop process reads a duplicate of it. None: the
        #: loop process binds udp_host:udp_port itself
        self.udp_socket = udp_socket
        if udp_socket is not None:
            self.udp_host, self.udp_port = udp_socket.getsockname()[:2]
        #: participant B's own device port (every valid packet there is slot 1's), bound
        #: for the station's lifetime like ``udp_socket``; None: B sends slot 1 to udp_port
        self.udp_socket_b = udp_socket_b
        self.udp_port_b: int | None = None if udp_socket_b is None else \
            udp_socket_b.getsockname()[1]
        self.device_max_force_n = float(device_max_force_n)
        self.device_max_position_m = float(device_max_position_m)
        self.device = None  # DeviceProxy of the loop process when the input is a UDP device
        self._episodes_seen: dict[int, tuple[int, int]] = {}  # slot -> (begun, ended) logged
        #: the lanes of the running block (station.session.lanes): what each point runs
        self.lanes: list[Lane] = []
        self.paused = False
        self.break_ends_at: float | None = None
        self.ratings: dict | None = None
        self.pair_order: list | None = None
        #: a two-participant session: the TLX ratings held per slot while that participant's
        #: pairwise comparisons are due, and each slot's order of the 15 pairs
        self.slot_ratings: dict[int, dict] = {}
        self.slot_pair_orders: dict[int, list] = {}
        #: TLX ratings clicked but not submitted, by (participant id, block id): a page
        #: reloaded mid-form shows them again; they are no result until submitted
        self.tlx_drafts: dict[tuple[int, int], dict[str, int]] = {}
        self.fit_view: FitView | None = None
        self.message = ""
        self.note_step = ""  # the console step the message concerns (NOTE_STEP)
        self.pause_reason: PauseReason | None = None
        # the get-ready before a block's first trial: due (ends_at None: waiting for the
        # participant's page to draw the task), counting, or None
        self.get_ready_due = False
        self.get_ready_ends_at: float | None = None
        self._shown_second: int | None = None  # the countdown second last published
        self.last_trial: LastTrialView | None = None
        #: a two-participant session: each participant slot's last finished trial
        self.slot_last_trials: dict[int, LastTrialView] = {}
        #: the participant letter whose page disconnect paused the block (dyads), or None
        self.paused_for: str | None = None
        self.current_setup = None
        self.interrupted: tuple[InterruptedSessionView, ...] = ()
        self.unsaved = UnsavedTrials(clock)
        #: trials committed but not yet known to be in the database file itself (the log
        #: not yet copied into it): kept until it is, so a deleted log loses none of them
        self._unsynced: list[UnsavedTrial] = []
        self._next_storage_check = 0.0
        self._plan_for: object = None  # the setup whose planned path is cached
        self._plan_path: list | None = None
        self.view: StationView = StationView()
        self.version = 0
        self.stopped = threading.Event()
        self._handlers: dict[type, Callable] = {
            Create: self._create, Resume: self._resume, Consent: self._consent,
            PaperConsent: self._paper_consent, AssignPage: self._assign_page,
            StartBlock: self._start_block, Pause: self._pause, Unpause: self._unpause,
            Abort: self._abort, ExtendBreak: self._extend_break, SkipBreak: self._skip_break,
            TlxRatings: self._tlx_ratings, TlxPairs: self._tlx_pairs,
            TlxDraft: self._tlx_draft,
            AcceptFit: self._accept_fit, RepeatIndividualBlock: self._repeat_individual_block,
            RetryStorage: self._retry_storage,
            TrialDone: self._trial_done, ClientDisconnected: self._client_disconnected,
            TaskShown: self._task_shown,
            Log: self._log, Mark: self._mark,
            ExcludeSession: self._exclude_session, DeleteParticipant: self._delete_participant,
        }
        """The one dispatch table: command type -> the method the worker runs for it."""
        self._worker = threading.Thread(target=self._work, name="station-worker", daemon=True)
        #: who hears how a posted command ended (post's ``reply``), by the command's id()
        self._replies: dict[int, Callable[[str | None], None]] = {}
        self._error: str | None = None  # the refusal of the command running now
        #: replies "no session" to device packets while no loop process reads the ports
        self.idle_replies = None
        if udp_socket is not None:
            from station.loop.udp_input import IdleResponder

            self.idle_replies = IdleResponder(
                [s for s in (udp_socket, udp_socket_b) if s is not None],
                max_force_n=self.device_max_force_n,
                max_position_m=self.device_max_position_m)

    # -- life cycle -----------------------------------------------------------------------
    def start(self) -> None:
        """Find sessions a previous run left unfinished (mark them interrupted), start.

        Raises StationError (never a decoding error) when the database cannot be read back:
        a damaged file is refused with one clear message. A session whose stored protocol
        text no longer parses is marked interrupted without rebuilding its engine (it
        cannot be resumed; the audit trail says why).
        """
        with translate_sqlite_errors("reading the unfinished sessions", str(self.store.path)):
            found = [(r["id"], "was " + r["status"]) for r in self.store.unfinished_sessions()]
            found += [(r["id"], "before consent")
                      for r in self.store.sessions_with_status(SessionStatus.REGISTERED)]
            for session_id, when in found:
                self._interrupt_found(session_id, when)
            self._refresh_interrupted()
        self._publish()
        if self.idle_replies is not None:
            self.idle_replies.start()
        self._worker.start()

    def _interrupt_found(self, session_id: int, when: str) -> None:
        try:
            engine = SessionEngine.load(self.store, session_id)
        except (StationError, ValueError) as err:  # e.g. tomllib's error on a damaged text
            if self.store.get_session(session_id)["status"] != SessionStatus.INTERRUPTED:
                with self.store.atomic():
                    self.store.set_session_status(session_id, SessionStatus.INTERRUPTED)
                    self.store.log_event(session_id, "session_interrupted",
                                         {"reason": "found unfinished at start-up; its stored "
                                          f"protocol cannot be read: {err}"})
            return
        if engine.status != SessionStatus.INTERRUPTED:
            engine.mark_interrupted(
                "station stopped before consent (found at start-up)" if when == "before consent"
                else f"station stopped while the session was {engine.status} (found at start-up)")

    def post(self, command: Command,
             reply: Callable[[str | None], None] | None = None) -> None:
        """Queue a command (from any thread); the worker runs it in order. ``reply`` (if
        given) is called on the worker once the command ran and the view shows its result:
        with None, or with the station's reason when it refused the command."""
        if type(command) not in self._handlers and not isinstance(command, Shutdown):
            raise TypeError(f"not a station command: {command!r}")
        if reply is not None:
            self._replies[id(command)] = reply
        self.queue.put(command)

    def stop(self, timeout: float = 10.0) -> None:
        self.post(Shutdown())
        self._worker.join(timeout)

    def wait_idle(self, timeout: float = 10.0) -> None:
        """Block until every command posted so far has run (tests)."""
        done = threading.Event()
        self.post(Mark(done))
        if not done.wait(timeout):
            raise TimeoutError("the station worker did not catch up")

    def break_left_s(self) -> float | None:
        return None if self.break_ends_at is None else max(0.0, self.break_ends_at - self.clock())

    # -- the worker -----------------------------------------------------------------------
    def _work(self) -> None:
        while True:
            try:
                command = self.queue.get(timeout=0.1)
            except queue.Empty:
                self._tick()
                continue
            if isinstance(command, Shutdown):
                self._shutdown()
                return
            if not isinstance(command, _BACKGROUND_COMMANDS):
                # a note is true until the next step: an operator command clears it
                self.message, self.note_step = "", ""
            self._error = None
            try:
                self._handlers[type(command)](command)
                self.timeline.after_command(self.engine)  # break start, session end
            except StationError as err:
                self._error = str(err)
                self.message, self.note_step = str(err), NOTE_STEP.get(type(command), "")
                self._event("operator_error", {"command": command.name, "message": str(err)})
            except Exception as err:  # keep the station alive; the audit trail says what broke
                self.message = self._error = f"internal error in {command.name}: {err}"
                self.note_step = ""
                self._event("internal_error", {"command": command.name,
                                               "traceback": traceback.format_exc(limit=5)})
            self._tick()
            self._publish()
            reply = self._replies.pop(id(command), None)
            if reply is not None:
                try:
                    reply(self._error)
                except Exception as err:  # noqa: BLE001 - a caller's failure is not ours
                    self._internal_error("a command's reply", err)

    def _tick(self) -> None:
        """Timers: the break countdown ends on its own; unsaved trials are retried.

        Never raises: a failure here must not end the worker thread.
        """
        try:
            if self.break_ends_at is not None and self.engine is not None and \
                    self.engine.status in ENDED_SESSION_STATUSES:
                self.break_ends_at = None  # the last forms ended the session: no break left
            if self.break_ends_at is not None and self.clock() >= self.break_ends_at:
                self.break_ends_at = None
                self._event("break_ended", {})
                self._publish()
            if self.get_ready_ends_at is not None and self.clock() >= self.get_ready_ends_at:
                self._end_get_ready()
                self._publish()
            if self.unsaved.retry_due():
                self._store_unsaved()
                self._publish()
            if self.clock() >= self._next_storage_check:
                self._watch_storage()
            if self.device is not None and self.has_device:
                self._watch_device()
            # the countdowns on both screens change at least once a second
            left = self.get_ready_ends_at if self.get_ready_ends_at is not None \
                else self.break_ends_at
            second = None if left is None else int(left - self.clock())
            if second != self._shown_second:
                self._shown_second = second
                self._publish()
        except Exception as err:  # noqa: BLE001 - the worker must survive
            self._internal_error("timer", err)

    def _watch_device(self) -> None:
        """Log each stale episode of the device stream (``device_stale_started`` and
        ``device_stale_ended`` events, station clock), and go on with a block paused for
        ``device_stale`` once the stream is back."""
        statuses = self.device.statuses()
        for st in statuses:
            slot = st["slot"]
            begun, ended = self._episodes_seen.get(slot, (0, 0))
            if st["stale_episodes"] > begun:
                # the phase of the last step the stream was live in (the loop's record)
                self._event("device_stale_started", {
                    "slot": slot, "start_clock_s": st["episode_start_s"],
                    "episodes": st["stale_episodes"] - begun,
                    "phase": st.get("episode_phase") or self._phase_now()})
            if st["stale_episodes_ended"] > ended and st["episode_end_s"] is not None:
                start, end = st["episode_start_s"], st["episode_end_s"]
                if st["stale_episodes"] > st["stale_episodes_ended"]:
                    start = None  # a newer episode began: only the end is known here
                self._event("device_stale_ended", {
                    "slot": slot, "start_clock_s": start, "end_clock_s": end,
                    "duration_s": None if start is None else end - start,
                    "episodes": st["stale_episodes_ended"] - ended})
            self._episodes_seen[slot] = (st["stale_episodes"], st["stale_episodes_ended"])
        e = self.engine
        if (self.get_ready_due and self.get_ready_ends_at is None and e is not None
                and self.has_device and not self.paused and self._pages_drawn()
                and e.status == SessionStatus.RUNNING and not self.device_stale()):
            self._start_get_ready(rendered=False, client_id=None)  # the device is live now
            self._publish()
        if (self.paused and self.pause_reason == PauseReason.DEVICE_STALE and e is not None
                and e.status == SessionStatus.PAUSED and not self.unsaved
                and statuses and not any(st["stale"] for st in statuses)):
            e.unpause()
            self.paused, self.pause_reason = False, None
            self._event("device_stream_back", {"slots": [st["slot"] for st in statuses]})
            self.message = "the device's stream is back: the block goes on"
            self.note_step = "block"
            self._continue_block()
            self._publish()

    @property
    def has_device(self) -> bool:
        """A participant of the session uses the external device (UDP)."""
        return InputSource.DEVICE in self.slot_inputs

    @property
    def dyad(self) -> bool:
        """The open session has two participants (slots A and B)."""
        return self.engine is not None and self.engine.second_participant_id is not None

    def _phase_now(self) -> str | None:
        snap = self.loop.snapshot if self.loop is not None else None
        return None if snap is None else snap.phase

    def device_stale(self) -> bool:
        """A device session whose device stream (any slot) is stale now (live read)."""
        return self.device is not None and self.has_device and \
            any(st["stale"] for st in self.device.statuses())

    def _pause_for_missed_deadlines(self, missed: int) -> None:
        """The loop could not keep time in a trial (loop.max_missed_per_trial): pause the
        block until the operator continues it; the trial is repeated at the block's end."""
        e = self.engine
        if e is None or e.status != SessionStatus.RUNNING or self.paused:
            return
        e.pause(PauseReason.MISSED_DEADLINES)
        self._cancel_get_ready()
        self.paused, self.pause_reason = True, PauseReason.MISSED_DEADLINES
        self._unarm_lanes()
        if self.loop is not None:
            self.loop.post(LoopCommand.DISARM)
        self.message = (f"the control loop missed {missed} deadlines in one trial (limit "
                        f"loop.max_missed_per_trial = {e.protocol.loop.max_missed_per_trial}): "
                        "the block is paused and the trial will be repeated at the end of the "
                        "block; reduce the load on this computer, then press Continue")
        self.note_step = "block"

    def _pause_for_device(self, over_limit: bool = False) -> None:
        """The device stream is gone (``over_limit``: only forces over the limit come):
        pause the running block (the running trial is over or not started) until it is
        back (:meth:`_watch_device`)."""
        e = self.engine
        if e is None or e.status != SessionStatus.RUNNING or self.paused:
            return
        e.pause(PauseReason.DEVICE_STALE)
        self._cancel_get_ready()
        self.paused, self.pause_reason = True, PauseReason.DEVICE_STALE
        self._unarm_lanes()
        if self.loop is not None:
            self.loop.post(LoopCommand.DISARM)
        kinds = {st["kind"] for st in self.device.statuses()} if self.device is not None else set()
        limit = (f"positions over the limit ({self.device_max_position_m:g} m, "
                 "--device-max-position)" if kinds == {"position"} else
                 f"forces over the limit ({self.device_max_force_n:g} N, --device-max-force)")
        self.message = (f"the device sent only {limit}" if over_limit else
                        "the device's stream stopped")
        self.message += (": the block is paused (a trial whose "
                        "reach it interrupted is repeated at the end of the block); it goes "
                        "on by itself once the stream is back")
        self.note_step = "block"

    def _internal_error(self, where: str, err: Exception) -> None:
        self.message = f"internal error in {where}: {err}"
        print(f"station: internal error in {where}: {traceback.format_exc(limit=5)}",
              file=sys.stderr)

    def _event(self, kind: str, detail: dict) -> None:
        sid = self.engine.session_id if self.engine is not None else None
        try:
            self.store.log_event(sid, kind, detail)
        except StationError as err:
            # the store itself failed (full, read-only): keep what can be kept on stderr
            print(f"station: could not log event {kind} {detail!r}: {err}", file=sys.stderr)

    # -- commands ---------------------------------------------------------------------------
    def _mark(self, command: Mark) -> None:
        command.event.set()

    def _log(self, command: Log) -> None:
        self._event(command.kind, command.detail)

    def _client_disconnected(self, command: ClientDisconnected) -> None:
        """A participant browser that drives the point went away mid-block: pause (the
        running trial ends aborted and is repeated later). An operator browser closing
        changes nothing: the session goes on and a reconnecting operator logs in again."""
        self._event("client_disconnected", {"client_id": command.client_id,
                                            "role": command.role})
        e = self.engine
        if command.role != "participant" or e is None:
            return
        if not self.dyad and self.pages.get(0) is not None:
            if self.pages[0] != command.client_id:
                return  # a page that was not the participant's screen
            del self.pages[0]
            self._event("page_unassigned", {"slot": 0, "client_id": command.client_id,
                                            "why": "disconnected"})
        if self.dyad:
            slot = next((k for k, cid in self.pages.items() if cid == command.client_id), None)
            if slot is None:
                return  # a page that was nobody's screen
            del self.pages[slot]
            letter = SLOT_LETTERS[slot]
            self._event("page_unassigned", {"slot": slot, "client_id": command.client_id,
                                            "why": "disconnected"})
            if self.slot_inputs[slot] == InputSource.BROWSER and \
                    e.status == SessionStatus.RUNNING and lane_of_slot(self.lanes, slot):
                self._pause_block(PauseReason.PARTICIPANT_DISCONNECTED, slot=slot,
                                  participant=letter, client_id=command.client_id)
                self.paused_for = letter
                self.message = (f"participant {letter}'s page disconnected: the block is paused "
                                "and the running trial(s) will be repeated; assign "
                                f"{letter}'s screen again (Participants) and press Continue")
            else:
                self.message = (f"participant {letter}'s page disconnected: assign "
                                f"{letter}'s screen again (Participants)")
            self.note_step = "block"
            return
        if self.input_source == InputSource.BROWSER and e.status == SessionStatus.RUNNING:
            self._pause_block(PauseReason.PARTICIPANT_DISCONNECTED)
            self.message = ("the participant's browser disconnected: the block is paused and "
                            "the running trial will be repeated; press Continue when ready")
            self.note_step = "block"

    def _assign_page(self, command: AssignPage) -> None:
        """A two-participant session: the operator makes a participant page the screen of
        participant A or B (``client_id`` None: takes the slot's screen away)."""
        e = self._require_engine()
        if not self.dyad and command.slot != 0:
            raise StationError("a one-participant session has one participant screen "
                               f"(slot 0), not slot {command.slot!r}")
        if command.auto and self.pages.get(command.slot) is not None:
            return  # the station's first-page choice never replaces an assigned screen
        if command.slot not in (0, 1):
            raise StationError(f"participant slot must be 0 (A) or 1 (B), not {command.slot!r}")
        letter = SLOT_LETTERS[command.slot]
        if e.status in ENDED_SESSION_STATUSES:
            raise StationError(f"session {e.session_id} has ended ({e.status})")
        if command.client_id is None:
            self.pages.pop(command.slot, None)
        else:
            other = 1 - command.slot
            if self.pages.get(other) == command.client_id:
                raise StationError(f"screen {command.client_id} is participant "
                                   f"{SLOT_LETTERS[other]}'s; each participant needs a screen "
                                   "of their own")
            self.pages[command.slot] = int(command.client_id)
        self._event("page_assigned", {"slot": command.slot, "letter": letter,
                                      "client_id": command.client_id,
                                      **({"auto": True} if command.auto else {})})

    def _require_no_open_session(self, hint: str) -> None:
        if self.engine is not None and self.engine.status not in ENDED_SESSION_STATUSES:
            raise StationError(f"session {self.engine.session_id} is still "
                               f"{self.engine.status}{hint}")

    def _create(self, command: Create) -> None:
        self._require_saved()
        self._require_no_open_session("; finish or abort it first")
        source = _input_source(command.input_source)
        code = (command.code or "").strip() or new_pseudonym()
        loaded = self.protocols.get(command.protocol or self.default_protocol.name)
        if loaded is None:
            raise StationError(f"unknown protocol {command.protocol!r}; valid: "
                               f"{', '.join(self.protocols)}")
        seed = secrets.randbits(31) if command.seed is None else command.seed
        purpose = _purpose(command.purpose)
        if loaded.protocol.participants_per_session == 2:
            sources = (source, _input_source(command.second_input_source or source))
            second = (command.second_code or "").strip() or new_pseudonym()
            if second == code:
                raise StationError(f"the two participants need different codes (both {code!r})")
            self.engine = SessionEngine.create(
                self.store, loaded, code, seed, input_source=source,
                synthetic=all(x == InputSource.SIMULATED for x in sources),
                second_participant_code=second, purpose=purpose)
            self._event("slot_inputs", {"inputs": [str(x) for x in sources]})
        else:
            sources = (source,)
            self.engine = SessionEngine.create(self.store, loaded, code, seed,
                                               input_source=source,
                                               synthetic=source == InputSource.SIMULATED,
                                               purpose=purpose)
        self.timeline.session_start(self.engine.session_id)
        self.pages = {}
        self._adopt(sources)

    def _resume(self, command: Resume) -> None:
        self._require_saved()
        self._require_no_open_session("")
        engine = SessionEngine.load(self.store, int(command.session_id))
        engine.resume()  # it logs the finished trials per block (session_resumed)
        self.engine = engine
        self.timeline.session_start(engine.session_id)
        row = self.store.get_session(engine.session_id)
        first = _input_source(command.input_source or row["input_source"])
        sources: tuple[InputSource, ...] = (first,)
        if engine.second_participant_id is not None:
            stored = [ev["detail"]["inputs"] for ev in self.store.events_of(engine.session_id)
                      if ev["kind"] == "slot_inputs"]
            sources = (first, _input_source(stored[-1][1]) if stored else first)
        self.pages = {}
        self._adopt(sources)
        self._refresh_interrupted()

    def _input_spec(self, source: InputSource, slot: int) -> tuple:
        """The loop process's spec of participant ``slot``'s input (station.loop.process)."""
        e, p = self.engine, self.engine.protocol
        if source == InputSource.SIMULATED:
            n = len(e.participant_ids)
            # slot 0 of a one-participant session keeps the population draw it always had
            return ("simulated", draw_population(n, e.seed)[slot], e.seed + slot)
        if source == InputSource.DEVICE:
            return ("device", DeviceSpec(
                host=self.udp_host, port=self.udp_port, sock=self.udp_socket,
                sock_b=self.udp_socket_b, port_b=self.udp_port_b,
                max_force_n=self.device_max_force_n, max_position_m=self.device_max_position_m,
                max_gap_s=p.device.max_gap_s,
                slots=tuple(k for k, x in enumerate(self.slot_inputs)
                            if x == InputSource.DEVICE),
                area_m=task_area_m(p.task)))
        return ("browser",)

    def _adopt(self, sources: tuple[InputSource, ...]) -> None:
        """Set up the loop and the inputs (one per participant slot) for the current engine."""
        p = self.engine.protocol
        self.slot_inputs = tuple(sources)
        self.input_source = sources[0]
        if self.loop is not None:
            self.loop.stop()
            self.loop = None  # never post to a stopped loop (its commands would be lost)
        if self.idle_replies is not None:  # a device session's loop process reads the ports
            if InputSource.DEVICE in sources:
                self.idle_replies.pause()
            else:
                self.idle_replies.resume()
        start = tuple(p.task.start_m)
        specs = tuple(self._input_spec(x, k) for k, x in enumerate(sources))
        # the loop runs in its own process (station.loop.process: no GIL shared with the UI)
        try:
            self.loop = LoopProcess(p.loop.rate_hz, p.plant.mass_kg, p.plant.damping_n_s_per_m,
                                    specs[0] if len(specs) == 1 else None,
                                    on_trial=lambda done: self.post(TrialDone(done)),
                                    record_every=p.loop.rate_hz // p.loop.recording_rate_hz,
                                    start_xy=start,
                                    on_samples=None if self.lsl is None else self.lsl.push_samples,
                                    max_missed_per_trial=p.loop.max_missed_per_trial,
                                    **({"inputs": specs} if len(specs) > 1 else {}))
        except (RuntimeError, OSError) as err:  # e.g. the UDP device port is in use
            if self.idle_replies is not None:
                self.idle_replies.resume()
            raise StationError(f"the control loop could not start ({err}); abort session "
                               f"{self.engine.session_id} and create a new one once the cause "
                               "is fixed (or resume it later)") from None
        self.drag = self.loop.drag
        self.drags = tuple(getattr(self.loop, "drags", (self.loop.drag,)))
        self.device = self.loop.device
        self._episodes_seen = {}
        self._event("loop_started", {"rate_hz": p.loop.rate_hz, "input_source": sources[0],
                                     "inputs": [str(x) for x in sources],
                                     "scheduling": self.loop.scheduling})
        if self.device is not None:
            self._event("device_listening", {"host": self.udp_host, "port": self.device.port,
                                             "max_gap_s": p.device.max_gap_s,
                                             "max_force_n": self.device_max_force_n,
                                             "max_position_m": self.device_max_position_m})
        self.lanes, self.paused, self.break_ends_at = [], False, None
        self._cancel_get_ready()
        self.ratings = self.pair_order = self.fit_view = None
        self.slot_ratings, self.slot_pair_orders = {}, {}
        self.last_trial, self.pause_reason = None, None
        self.slot_last_trials, self.paused_for = {}, None
        self.fit_view = self._stored_fit_view()
        self._simulated_consent()
        if self.engine.status == SessionStatus.BREAK:
            self._after_block()

    def _simulated_consent(self) -> None:
        """A simulated participant of a two-participant session (a demo partner) reads no
        form: their agreement is recorded as soon as the session is open."""
        e = self.engine
        if not self.dyad or e.status != SessionStatus.REGISTERED:
            return
        answers = e.consent_answers()
        for slot, source in enumerate(self.slot_inputs):
            pid = e.participant_ids[slot]
            if source == InputSource.SIMULATED and pid not in answers:
                e.consent_of(pid, True)
                self._event("simulated_consent", {"slot": slot, "participant_id": pid})

    def _require_saved(self) -> None:
        if self.unsaved:
            raise StationError(f"{len(self.unsaved)} finished trial(s) of the current session "
                               "are not stored yet; fix the storage first")

    def _require_engine(self) -> SessionEngine:
        if self.engine is None:
            raise StationError("no session: create or resume one first")
        return self.engine

    def _paper_consent(self, command: PaperConsent) -> None:
        """The operator records a signed paper consent form (never a click of the
        participant's): a ``paper`` consents row naming who recorded it, and an event."""
        e = self._require_engine()
        who = (command.confirmed_by or "").strip()
        if not who:
            raise StationError("a paper consent names who recorded it")
        if command.slot not in (0, 1) or (command.slot == 1 and not self.dyad):
            raise StationError(f"participant slot must be 0 (A) or 1 (B) of a two-participant "
                               f"session, not {command.slot!r}")
        letter = SLOT_LETTERS[command.slot]
        pid = e.participant_ids[command.slot]
        e.consent_of(pid, True, method="paper", confirmed_by=who)
        self._event("consent_on_paper", {"slot": command.slot, "participant_id": pid,
                                         "confirmed_by": who})
        whose = f"participant {letter}'s" if self.dyad else "the participant's"
        self.message = (f"{whose} signed paper consent form is recorded (confirmed by {who})"
                        + ("; start the first block when ready"
                           if e.status == SessionStatus.CONSENTED else ""))
        self.note_step = "block"
    def _refuse_foreign_page(self, command, what: str) -> None:
        """A one-participant session takes answers only from its participant's page (the
        assigned screen): another page's answer is refused and logged."""
        if self.dyad or command.client_id is None or command.client_id == self.pages.get(0):
            return
        self._event("answer_refused", {"answer": what, "client_id": command.client_id,
                                       "screen": self.pages.get(0)})
        raise StationError(f"screen {command.client_id} is not the participant's screen: its "
                           f"{what} answer was refused (Participants: choose the screen)")

    def _consent(self, command: Consent) -> None:
        e = self._require_engine()
        self._refuse_foreign_page(command, "consent")
        if not self.dyad:
            e.consent(bool(command.agreed))
            return
        if command.slot not in (0, 1):
            raise StationError(f"participant slot must be 0 (A) or 1 (B), not {command.slot!r}")
        e.consent_of(e.participant_ids[command.slot], bool(command.agreed))

    def _start_block(self, _command: StartBlock) -> None:
        e = self._require_engine()
        if e.status == SessionStatus.PAUSED:  # Start is never a hidden Continue
            raise StationError("the block is paused: press Continue to go on with it")
        if e.status == SessionStatus.RUNNING:
            raise StationError("a block is running already")
        if self.loop is None:  # refused before anything changes
            raise StationError("the control loop is not running (it failed to start); abort "
                               "the session and create a new one")
        if self.dyad:
            self._require_pages(e.block_group())
        self.timeline.block_start(e.session_id, e.start_block())
        self.break_ends_at = None
        self.paused = False
        self.lanes = plan_lanes(e, e.block_group())
        if self.dyad:
            self.loop.set_lanes(loop_lanes(self.lanes))
        self._drawn_pages = {}
        if not any(lane.pending for lane in self.lanes) or e.protocol.timing.get_ready_s <= 0:
            self._continue_block()
            return
        # get ready: the participants' pages show the first trial's task, no target; the
        # count starts once the pages have drawn it (or now, without a browser to wait for)
        for lane in self.lanes:
            lane.setup = e.trial_setup(lane.pending[0]) if lane.pending else None
        self.current_setup = self.lanes[0].setup
        self.get_ready_due, self.get_ready_ends_at = True, None
        if self._pages_drawn() and not self.device_stale():
            # (a device session whose device does not send yet counts down once it does:
            # the participant sees "Device not connected" until then, _watch_device)
            self._start_get_ready(rendered=False, client_id=None)

    def _require_pages(self, group: list[dict]) -> None:
        """Every person in ``group`` (browser or device input) has a screen assigned."""
        e = self.engine
        slots = {k for b in group for k in ((0, 1) if e.slot_of(b) is None else (e.slot_of(b),))}
        missing = [SLOT_LETTERS[k] for k in sorted(slots)
                   if self.slot_inputs[k] != InputSource.SIMULATED and k not in self.pages]
        if missing:
            raise StationError("assign a screen to participant " + " and ".join(missing)
                               + " first (Participants)")

    def _waiting_pages(self) -> set[int]:
        """The pages whose drawing of the task the get-ready waits for: one participant, any
        page (an empty set: none needed for a simulated or device input); two, the assigned
        browser pages of the participants in the running block."""
        if not self.dyad:
            return set()
        return {self.pages[k] for lane in self.lanes for k in lane.drivers
                if self.slot_inputs[k] == InputSource.BROWSER and k in self.pages}

    def _pages_drawn(self) -> bool:
        """The get-ready may count: every page it waits for has drawn the task (one
        participant with the browser: a page did)."""
        if not self.dyad:
            return self.input_source != InputSource.BROWSER or bool(self._drawn_pages)
        return self._waiting_pages() <= set(self._drawn_pages)

    def _task_shown(self, command: TaskShown) -> None:
        """A participant page drew the task: the get-ready's count starts once every page
        it waits for did (:meth:`_pages_drawn`)."""
        if self.get_ready_due and self.get_ready_ends_at is None:
            self._drawn_pages[command.client_id] = bool(command.rendered)
            if self._pages_drawn() and not self.device_stale():
                self._start_get_ready(rendered=command.rendered, client_id=command.client_id)

    def _start_get_ready(self, *, rendered: bool, client_id: int | None) -> None:
        """The count starts: one ``get_ready_started`` event per screen it waited for (a
        two-participant session: each with its participant and whether that page
        rendered the task), else one for the page (or input) that started it."""
        seconds = self.engine.protocol.timing.get_ready_s
        self.get_ready_ends_at = self.clock() + seconds
        screens = [(k, cid) for k, cid in sorted(self.pages.items())
                   if cid in self._waiting_pages()] if self.dyad else []
        for slot, cid in screens:
            self._event("get_ready_started", {
                "seconds": seconds, "client_id": cid, "slot": slot,
                "participant": SLOT_LETTERS[slot],
                "page_rendered": self._drawn_pages.get(cid, False)})
        if not screens:
            self._event("get_ready_started", {"seconds": seconds, "client_id": client_id,
                                              "page_rendered": rendered})

    def _get_ready_pages(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """A two-participant session's get-ready: the participants whose page has not
        drawn the task yet, and those whose page answered without rendering it."""
        if not self.dyad or not self.get_ready_due:
            return (), ()
        waiting = self._waiting_pages()
        slots = sorted((k, cid) for k, cid in self.pages.items() if cid in waiting)
        return (tuple(SLOT_LETTERS[k] for k, cid in slots if cid not in self._drawn_pages),
                tuple(SLOT_LETTERS[k] for k, cid in slots
                      if self._drawn_pages.get(cid) is False))

    def _end_get_ready(self) -> None:
        """The get-ready is over: arm the block's first trial."""
        self.get_ready_due, self.get_ready_ends_at = False, None
        e = self.engine
        if e is not None and e.status == SessionStatus.RUNNING and not self.paused:
            try:
                self._continue_block()
            except StationError as err:  # e.g. the loop went away: the operator is told
                self.message, self.note_step = str(err), "block"

    def _cancel_get_ready(self) -> None:
        self.get_ready_due, self.get_ready_ends_at = False, None

    def _continue_block(self) -> None:
        """Arm the next pending trial of each lane of the running block, or end the block
        (its group) when no lane has one left and none is running. The latter also covers
        a block whose last trial was stored just before the station stopped (the block was
        never marked completed): resuming it ends it."""
        e = self.engine
        if not self.lanes and e.current_block() is not None:
            self.lanes = plan_lanes(e, e.block_group())
            if self.dyad and self.loop is not None:
                self.loop.set_lanes(loop_lanes(self.lanes))
        for lane in self.lanes:
            lane.pending = e.pending_trials(self.store.get_block(lane.block_id))
        if self.paused:
            return
        if any(lane.pending for lane in self.lanes):
            for lane in self.lanes:
                if not lane.armed:
                    self._arm_next(lane)
        elif e.status == SessionStatus.RUNNING and not any(lane.armed for lane in self.lanes):
            e.finish_block()
            self.lanes = []
            self._after_block()

    def _arm_next(self, lane: Lane) -> None:
        e = self.engine
        if self.paused or not lane.pending or lane.armed:
            return
        if self.loop is None:
            raise StationError("the control loop is not running (it failed to start); abort "
                               "the session and create a new one")
        if self.device_stale():  # no trial starts without the device (it would be aborted)
            self._pause_for_device()
            return
        planned = lane.pending[0]
        setup = e.trial_setup(planned)
        if lane.index == 0:
            self.loop.post(LoopCommand.ARM, setup)
        else:
            self.loop.arm(setup, lane=lane.index)
        lane.setup, lane.armed = setup, True
        self.timeline.trial_armed(planned)
        if lane.index == 0:
            self.current_setup = setup

    def _trial_done(self, command: TrialDone) -> None:
        done = command.done
        planned = done.setup.tag
        if done.outcome == TrialOutcome.ABORTED and done.abort_reason is None and \
                self.pause_reason in (PauseReason.OPERATOR, PauseReason.PARTICIPANT_DISCONNECTED):
            done.abort_reason = TrialAbortReason(self.pause_reason.value)
        elif done.outcome == TrialOutcome.ABORTED and done.abort_reason is None and \
                self.engine is not None and self.engine.status == SessionStatus.ABORTED:
            done.abort_reason = TrialAbortReason.OPERATOR
        if done.abort_reason in (TrialAbortReason.DEVICE_STALE,
                                 TrialAbortReason.DEVICE_OVER_LIMIT):
            self._pause_for_device(over_limit=done.abort_reason ==
                                   TrialAbortReason.DEVICE_OVER_LIMIT)  # before the next arm
        elif done.abort_reason == TrialAbortReason.MISSED_DEADLINES:
            self._pause_for_missed_deadlines(done.missed_deadlines)
        lane = next((x for x in self.lanes if x.block_id == planned.block_id), None)
        if lane is not None:
            lane.armed = False
        trial = UnsavedTrial(planned, done, self.store.now())
        self.last_trial = LastTrialView(planned.ordinal, done.outcome, done.movement_time_s,
                                        done.missed_deadlines)
        for slot in () if lane is None else lane.drivers:  # whose trial it was
            self.slot_last_trials[slot] = self.last_trial
        if self.unsaved:  # storage is already failing: keep the order of the trials
            self.unsaved.append(trial)
            self._store_unsaved()
            return
        try:
            self._record(trial.planned, trial.done, trial.started_at)
        except StoreError as err:
            self._storage_failed(trial, err)
            return
        if self._watch_storage():
            self._continue_block()

    def _record(self, planned, done, started_at: str) -> int:
        """Store a finished trial, then send its markers (they carry its id)."""
        trial_id = self.engine.record_trial(planned, done, started_at)
        self._unsynced.append(UnsavedTrial(planned, done, started_at))
        self.timeline.trial_stored(trial_id, planned, done)
        return trial_id

    def _watch_storage(self) -> bool:
        """The store's watchdog (station.store.watchdog), at least every
        :data:`STORAGE_CHECK_S` and after each stored trial: copy the log into the file
        (then the trials kept since are safe), or stop recording when the log is gone.
        True while storage is sound."""
        self._next_storage_check = self.clock() + STORAGE_CHECK_S
        if self.unsaved.lost is not None:
            return False
        try:
            if self._unsynced and self.store.sync_to_file():
                self._unsynced.clear()
            lost = self.store.check_storage()
        except StorageLostError:
            lost = self.store.check_storage()
        except StoreError:
            return True  # e.g. busy: the next check copies the log
        if lost is None:
            return True
        self._storage_lost(lost)
        self._publish()
        return False

    def _storage_lost(self, lost) -> None:
        """The database's log (or file) was deleted or replaced: every trial not known to
        be in the file is kept again and recording stops (RECORDING STOPPED)."""
        self.unsaved.mark_lost(lost, self._unsynced)
        self._unsynced = []
        e = self.engine
        if e is not None and (self.lanes or e.status == SessionStatus.RUNNING):
            self._stop_recording()
        print(f"station: RECORDING STOPPED: {lost.message()}", file=sys.stderr)

    # -- storage failures -------------------------------------------------------------------
    def _storage_failed(self, trial: UnsavedTrial, err: StoreError) -> None:
        """A finished trial could not be stored: stop recording (see the module docstring)."""
        lost = self.store.check_storage()
        if lost is not None and self.unsaved.lost is None:
            self.unsaved.mark_lost(lost, self._unsynced)
            self._unsynced = []
            err = lost.message()
        self.unsaved.keep(trial, err)
        self._stop_recording()
        self._event("storage_failed", {"block_ordinal": trial.planned.block_ordinal,
                                       "trial_ordinal": trial.planned.ordinal,
                                       "error": str(err)})
        print(f"station: RECORDING STOPPED: {err}", file=sys.stderr)

    def _stop_recording(self) -> None:
        """Pause the block: no next trial is armed (the running one has ended)."""
        self.paused = True
        self._unarm_lanes()
        if self.loop is not None:
            self.loop.post(LoopCommand.DISARM)
        e = self.engine
        try:
            if e.status == SessionStatus.RUNNING:
                e.pause(PauseReason.STORAGE_FAILED)
                self.pause_reason = PauseReason.STORAGE_FAILED
        except StationError:
            pass  # the store cannot record the pause either; the message says it all

    def _store_unsaved(self) -> bool:
        """Try to store the unsaved trials in order; True when none is left (then the block
        is ready to be continued)."""
        e = self.engine
        lost = self.unsaved.lost
        if lost is not None:
            try:
                self.store.reopen()  # the database as it is on disk now
            except StoreError as err:
                self.unsaved.failed(f"{lost.message()} (reopening: {err})")
                return False
            self.unsaved.lost = None
            self._event("storage_reopened", {"cause": lost.cause,
                                             "kept_trials": len(self.unsaved)})
        if e is None:
            self.unsaved.store_all(self._record)
            return not self.unsaved
        if not self.unsaved.store_all(self._record):
            return False
        try:
            if e.status == SessionStatus.RUNNING:  # the pause could not be recorded: now
                e.pause(PauseReason.STORAGE_FAILED)
                self.pause_reason = PauseReason.STORAGE_FAILED
        except StationError:
            pass
        self._event("storage_recovered", {})
        for lane in self.lanes:
            lane.pending = e.pending_trials(self.store.get_block(lane.block_id))
        self.message = ("storage works again: every finished trial is stored; press Continue "
                        "to go on with the block") if self.paused else \
            "storage works again: the database is reopened and everything is stored"
        self.note_step = "block"
        return True

    def _retry_storage(self, _command: RetryStorage) -> None:
        """Operator command: retry storing the trials kept in memory now."""
        if not self.unsaved:
            raise StationError("no unsaved trials: recording works")
        if not self._store_unsaved():
            raise StationError(f"storing still fails: {self.unsaved.error}")

    def _after_block(self) -> None:
        e = self.engine
        self._cancel_get_ready()
        if self.note_step == "block":  # a note on the running block is over with it
            self.message, self.note_step = "", ""
        if e.status == SessionStatus.BREAK:
            self.break_ends_at = self.clock() + e.protocol.break_.duration_s
            self.ratings = None
            self.pair_order = None
            self.slot_ratings, self.slot_pair_orders = {}, {}
            from station.tlx import presentation_order

            if e.tlx_missing() is not None and e.pairs_needed():
                self.pair_order = presentation_order(np.random.default_rng([e.seed, 15]))
            self.ratings = e.ratings_awaiting_pairs()  # stored before a restart
            if self.dyad:
                due = {pid for _, pid in e.tlx_due()}
                for slot, pid in enumerate(e.participant_ids):
                    if pid in due and e.pairs_needed(pid):  # slot 0: the session's order
                        self.slot_pair_orders[slot] = presentation_order(
                            np.random.default_rng([e.seed, 15] + ([slot] if slot else [])))
                    held = e.ratings_awaiting_pairs(pid)
                    if held is not None:
                        self.slot_ratings[slot] = held
                self._simulated_tlx()
        self._maybe_fit()

    def _simulated_tlx(self) -> None:
        """A simulated participant of a two-participant session fills in their NASA-TLX
        (and pairs) themselves, as in `station simulate` (they have no screen)."""
        from station.model.participant import SimulatedParticipant

        e = self.engine
        for block, pid in e.tlx_due():
            slot = e.participant_ids.index(pid)
            if self.slot_inputs[slot] != InputSource.SIMULATED:
                continue
            traits = draw_population(len(e.participant_ids), e.seed)[slot]
            sp = SimulatedParticipant(traits, seed=e.seed * 7 + block["ordinal"] + 1_009 * slot)
            trials = self.store.trials_of(block["id"])
            collisions = sum(t["outcome"] == TrialOutcome.COLLISION for t in trials)
            ratings = sp.tlx_ratings(float(block["leader_coefficient"] or 0.0), collisions,
                                     len(trials))
            order = self.slot_pair_orders.get(slot)
            pairs = [(a, b, sp.choose_pair(a, b)) for a, b in order] if order else None
            self._submit_tlx_of(pid, ratings, pairs, block)
            self._event("simulated_tlx", {"slot": slot, "block_ordinal": block["ordinal"]})

    def _submit_tlx_of(self, pid: int, ratings, pairs=None, block=None) -> None:
        """Store one participant's NASA-TLX (two-participant session) of ``block`` (default:
        the first whose form is missing) and mark it on the timeline."""
        block = self.engine.tlx_missing() if block is None else block
        self.engine.submit_tlx(ratings, pairs, participant_id=pid)
        self.timeline.tlx_submitted(block["ordinal"])

    def _pause(self, _command: Pause) -> None:
        self._require_engine()
        self._pause_block(PauseReason.OPERATOR)

    def _pause_block(self, reason: PauseReason, **detail) -> None:
        """Pause the running block for ``reason`` (stored in the session_paused event, with
        ``detail``, e.g. whose page disconnected)."""
        self.engine.pause(reason, **detail)
        self.paused_for = None
        self._cancel_get_ready()  # Continue arms the next trial at once
        self.paused = True
        self.pause_reason = reason
        self._unarm_lanes()
        if self.loop is not None:
            # every lane's running trial ends 'aborted' and is repeated later
            self.loop.post(LoopCommand.ABORT)

    def _unarm_lanes(self) -> None:
        """An abort or disarm went to every lane: no lane has a trial armed any more (an
        aborted running trial still comes back as a TrialDone, and is stored)."""
        for lane in self.lanes:
            lane.armed = False

    def _unpause(self, _command: Unpause) -> None:
        e = self._require_engine()
        if self.unsaved:
            raise StationError(f"recording is stopped: {len(self.unsaved)} finished trial(s) "
                               f"are not stored yet ({self.unsaved.error})")
        if self.dyad:
            self._require_pages(e.block_group())
        e.unpause()
        self.paused = False
        self.pause_reason = self.paused_for = None
        self._continue_block()

    def _abort(self, command: Abort) -> None:
        e = self._require_engine()
        self.paused = True
        self._unarm_lanes()
        self.lanes = []
        if self.loop is not None:
            self.loop.post(LoopCommand.ABORT)
        e.abort(command.reason)
        self.break_ends_at = None
        self._cancel_get_ready()

    def _extend_break(self, command: ExtendBreak) -> None:
        if self.break_ends_at is None:
            raise StationError("no break is running")
        self.break_ends_at += command.seconds
        self._event("break_extended", {"seconds": command.seconds})

    def _skip_break(self, _command: SkipBreak) -> None:
        if self.break_ends_at is None:
            raise StationError("no break is running")
        self.break_ends_at = None
        self._event("break_skipped", {})

    def _tlx_due_from(self, slot: int) -> int:
        """A two-participant session: the participant id of ``slot`` whose TLX is due."""
        e = self.engine
        if slot not in (0, 1):
            raise StationError(f"participant slot must be 0 (A) or 1 (B), not {slot!r}")
        pid = e.participant_ids[slot]
        if pid not in {p for _, p in e.tlx_due()}:
            raise StationError(f"no NASA-TLX is due from participant {SLOT_LETTERS[slot]}")
        return pid

    def _tlx_ratings(self, command: TlxRatings) -> None:
        e = self._require_engine()
        self._refuse_foreign_page(command, "NASA-TLX")
        from station.tlx import parse_ratings

        # committed on submit; the pairwise comparisons (if due) follow in their own commit
        if self.dyad:
            pid = self._tlx_due_from(command.slot)
            clean = parse_ratings(command.ratings, step=e.protocol.tlx.step)
            block = next(b for b, who in e.tlx_due() if who == pid)
            e.submit_tlx_ratings(clean, participant_id=pid)
            self.tlx_drafts.pop((pid, block["id"]), None)
            self.timeline.tlx_submitted(block["ordinal"])
            if e.pairs_needed(pid):
                self.slot_ratings[command.slot] = clean  # stored; the pairs come next
                return
            self._maybe_fit()
            return
        block = e.tlx_missing()
        if block is None:
            raise StationError("no NASA-TLX is due")
        clean = parse_ratings(command.ratings, step=e.protocol.tlx.step)
        e.submit_tlx_ratings(clean)
        self.tlx_drafts.pop((e.participant_id, block["id"]), None)
        self.timeline.tlx_submitted(block["ordinal"])
        if e.pairs_needed():
            self.ratings = clean  # stored; the pairwise comparisons come next
            return
        self._maybe_fit()

    def _tlx_draft(self, command: TlxDraft) -> None:
        """Keep a rating clicked on the form (not submitted) for this participant and the
        block whose form is due; a reloaded page restores it."""
        e = self.engine
        if e is None or e.status != SessionStatus.BREAK:
            return  # a late click: no form is due
        pid = self._tlx_due_from(command.slot) if self.dyad else e.participant_id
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
        self.tlx_drafts.setdefault((pid, block["id"]), {})[command.scale] = value

    def _tlx_draft_of(self, pid: int) -> dict[str, int] | None:
        """The ratings ``pid`` gave on the form now due and did not submit (None: none)."""
        e = self.engine
        block = next((b for b, who in e.tlx_due() if who == pid), None) \
            if e is not None and e.status == SessionStatus.BREAK else None
        return None if block is None else self.tlx_drafts.get((pid, block["id"]))

    def _tlx_pairs(self, command: TlxPairs) -> None:
        e = self._require_engine()
        self._refuse_foreign_page(command, "NASA-TLX")
        held = self.slot_ratings.get(command.slot) if self.dyad else self.ratings
        if held is None:
            raise StationError("the ratings come before the pairwise comparisons")
        try:  # the browser sends lists; the engine stores (scale_a, scale_b, chosen) tuples
            items = [tuple(c) for c in command.choices]
        except TypeError:
            raise StationError("the pairwise comparisons must be a list of (scale_a, scale_b, "
                               "chosen)") from None
        if self.dyad:
            e.submit_tlx_pairs(items, participant_id=self._tlx_due_from(command.slot))
            del self.slot_ratings[command.slot]
            self._maybe_fit()
            return
        e.submit_tlx_pairs(items)
        self.ratings = None
        self._maybe_fit()

    def _maybe_fit(self) -> None:
        """Fit when the robot blocks are next and every answer is in; with too few
        successful trials the session stays in the break (the view's ``fit_shortfall``:
        the console offers to repeat the individual block)."""
        e = self.engine
        if e.status in (SessionStatus.BREAK, SessionStatus.FITTING) and \
                e.tlx_missing() is None and e.needs_fit() and e.fit_shortfall() is None and \
                (self.fit_view is None or self.fit_view.accepted is not None):
            fit_id, res = e.fit()
            self.fit_view = self._fit_view(self.store.get_fit(fit_id))

    def _fit_view(self, row: dict) -> FitView:
        """The view of a stored fit, with its overlay figure over the trials it pooled."""
        from station.analysis.fit_figure import fit_overlay_image, rmse_guide  # loads matplotlib
        from station.model.oa import OAParams

        e = self.engine
        trials = [t for b in e.fit_source_blocks() for t in observed_trials(self.store, b["id"])]
        params = OAParams.from_dict(row["params"])
        accepted = row.get("accepted")
        return FitView(fit_id=int(row["id"]), rmse_m=float(row["rmse_m"]),
                       n_trials=int(row["n_trials"]), params=params.to_dict(),
                       fit_seconds=float(row.get("fit_seconds") or 0.0),
                       image=fit_overlay_image(trials, params),
                       rmse_guide=rmse_guide(float(row["rmse_m"]),
                                             {t.geom.target_width_m for t in trials}),
                       estimates=tuple(
                           (name, float(e["value"]), float(e["se"]), bool(e["pinned_down"]))
                           for name, e in (row.get("detail") or {}).get("estimates", {}).items()),
                       accepted=None if accepted is None else bool(accepted))

    def _stored_fit_view(self) -> FitView | None:
        """The session's accepted fit, else its undecided one (after resume), else None."""
        row = self.store.latest_fit(self.engine.session_id, accepted_only=True) or \
            self.store.latest_fit(self.engine.session_id)
        if row is None or (row.get("accepted") is not None and not row["accepted"]):
            return None  # only a rejected fit: a new one follows
        return self._fit_view(row)

    def _accept_fit(self, command: AcceptFit) -> None:
        e = self._require_engine()
        if self.fit_view is None or self.fit_view.accepted is not None:
            shortfall = e.fit_shortfall()
            if shortfall is not None:
                raise StationError(f"there is no fit to decide on: it needs {shortfall[1]} "
                                   f"successful individual trials and has {shortfall[0]}; "
                                   "repeat the individual block or abort")
            raise StationError("there is no fit to decide on" if self.fit_view is None else
                               f"fit {self.fit_view.fit_id} is decided already (accepted)")
        e.accept_fit(self.fit_view.fit_id, bool(command.accepted))
        if command.accepted:
            self.fit_view = dataclasses.replace(self.fit_view, accepted=True)
            self.message = (f"fit {self.fit_view.fit_id} accepted: the robot blocks use it; "
                            "start the next block when the participant is ready")
        else:
            self.fit_view = None
            self._maybe_fit()  # refit (or repeat the individual block, or abort)
            self.message = ("fit rejected; " + (f"fit {self.fit_view.fit_id} is the refit"
                            if self.fit_view is not None else "no refit is possible"))
        self.note_step = "fit"

    def _repeat_individual_block(self, _command: RepeatIndividualBlock) -> None:
        e = self._require_engine()
        if self.fit_view is not None and self.fit_view.accepted:
            raise StationError(f"fit {self.fit_view.fit_id} is accepted: the robot blocks "
                               "need no repeat of the individual block")
        block = e.repeat_individual_block()
        self.fit_view = None  # an undecided fit is replaced by one over more trials
        self.message = (f"block {block['ordinal'] + 1} repeats the individual block "
                        f"({block['n_trials_planned']} new trials); start it when the "
                        "participant is ready")
        self.note_step = "block"

    # -- study hygiene (the Data folder) -------------------------------------------------------
    def _exclude_session(self, command: ExcludeSession) -> None:
        """Exclude a session from the results (or revoke that); the note says what happened."""
        sid = int(command.session_id)
        if command.revoke:
            self.store.revoke_exclusion(sid, command.reason)
            self.message = f"session {sid}: exclusion revoked; it counts in the results again"
        else:
            self.store.exclude_session(sid, command.reason)
            self.message = (f"session {sid} is excluded from the results "
                            f"({command.reason.strip()}); nothing was deleted")

    def _delete_participant(self, command: DeleteParticipant) -> None:
        """Delete a participant's data (refused while their session is open here)."""
        code = (command.code or "").strip()
        if not code:
            raise StationError("give the code of the participant whose data is to be deleted")
        row = self.store.participant_by_code(code)
        if row is None:
            raise StationError(f"there is no participant with code {code!r}")
        e = self.engine
        mine = e is not None and row["id"] in (e.participant_id, e.second_participant_id)
        if mine and e.status not in ENDED_SESSION_STATUSES:
            raise StationError(f"session {e.session_id} of this participant is {e.status} in "
                               "this station: abort it first; nothing was deleted")
        done = self.store.delete_participant(code)
        if mine:
            self.engine = None  # its session is gone from the database
            self.fit_view = self.last_trial = self.current_setup = None
        self._refresh_interrupted()
        n = done.rows.get("sessions", 0)
        self.message = (f"the participant's data is deleted: {n} session{'s' if n != 1 else ''}"
                        f", {done.total_rows} rows, also from the file's free pages and log"
                        + ("" if done.file_clean else " (another program has the file open: "
                           "old pages stay until it closes it)"))

    def _shutdown(self) -> None:
        if self.unsaved and not self._store_unsaved():
            print(f"station: {len(self.unsaved)} finished trial(s) could not be stored and are "
                  f"lost: {self.unsaved.error}", file=sys.stderr)
        if self.loop is not None:
            try:
                self.loop.post(LoopCommand.ABORT)
                time.sleep(0.01)
                self.loop.stop()
            except Exception:  # noqa: BLE001 - shutting down regardless
                pass
        try:
            if self.engine is not None and self.engine.status in _OPEN_STATUSES:
                self.engine.mark_interrupted("station shut down by the operator")
        except StationError as err:  # the next start-up marks it interrupted instead
            print(f"station: could not mark the session interrupted: {err}", file=sys.stderr)
        finally:  # the device socket lives in the loop process, closed with it
            if self.idle_replies is not None:
                self.idle_replies.close()
            self.stopped.set()

    # -- the view -------------------------------------------------------------------------
    def _refresh_interrupted(self) -> None:
        self.interrupted = tuple(
            InterruptedSessionView(r["id"], r["codes"], r["protocol_name"], r["started_at"],
                                   self.store.finished_trials_per_block(r["id"]))
            for r in self.store.sessions_with_status(SessionStatus.INTERRUPTED))

    def _publish(self) -> None:
        """Replace :attr:`view`; a failure (e.g. the database became unreadable) keeps the
        last view with the error as its message instead of ending the worker."""
        try:
            view = build_view(
                version=self.version + 1, message=self.message, now=self.clock(),
                note_step=self.note_step,
                input_source=self.input_source,
                loop_scheduling=getattr(self.loop, "scheduling", None),
                storage=StorageView(ok=not self.unsaved, unsaved_trials=len(self.unsaved),
                                    error=self.unsaved.error,
                                    lost=self.unsaved.lost is not None),
                storage_message=self.unsaved.message(),
                device_status=self.device.status() if self.device is not None and
                self.input_source == InputSource.DEVICE else None,
                interrupted=self.interrupted, session=self._session_facts())
        except Exception as err:  # noqa: BLE001 - the worker must survive
            self._internal_error("the status view", err)
            self.version += 1
            self.view = dataclasses.replace(self.view, version=self.version,
                                            message=self.message)
            return
        self.version += 1
        self.view = view

    def _session_facts(self) -> SessionFacts | None:
        """The store reads and the controller state :func:`build_view` needs."""
        e = self.engine
        if e is None:
            return None
        row = self.store.get_session(e.session_id)
        current = e.current_block()
        setup = self.current_setup
        code = self.store.get_participant(e.participant_id)["code"]
        return SessionFacts(
            session_id=e.session_id, code=code,
            protocol_name=e.protocol_name, status=row["status"],
            block_order=list(row["block_order"]), consent_text=e.consent_text(),
            blocks=e.blocks(), current_block=current,
            current_n_total=0 if current is None else len(e.trial_queue(current)),
            current_outcomes={} if current is None else self.store.outcome_counts(current["id"]),
            setup=setup, plan_path=self._planned_path(setup, current),
            tlx_due=e.tlx_missing() is not None, pair_order=self.pair_order,
            ratings_given=self.ratings is not None, break_ends_at=self.break_ends_at,
            fit=self.fit_view, last_trial=self.last_trial, paused=self.paused,
            pause_reason=self.pause_reason, fit_progress=self._fit_progress(),
            get_ready_s=e.protocol.timing.get_ready_s if self.get_ready_due else None,
            get_ready_ends_at=self.get_ready_ends_at, tlx_enabled=e.protocol.tlx.enabled,
            get_ready_pages=self._get_ready_pages(),
            ratings=None if self.ratings is None else dict(self.ratings),
            tlx_draft=self._tlx_draft_of(e.participant_id),
            robot_model=robot_model_view(current, None if current is None else
                                         e.robot_model_for(current), code,
                                         self._accepted_fit_id(current)),
            purpose=row.get("purpose") or "study",
            slots=self._slot_views(row["status"], e.tlx_missing() is not None),
            page=None if self.dyad else self.pages.get(0),
            robot_blocks=e.protocol.has_robot_blocks, paused_for=self.paused_for)

    def _slot_views(self, status: str, tlx_due: bool) -> tuple[SlotView, ...]:
        """The two participants of a two-participant session (empty with one)."""
        e = self.engine
        if not self.dyad:
            return ()
        answers = e.consent_answers()
        due = {pid for _, pid in e.tlx_due()} if tlx_due else set()
        running = status in (SessionStatus.RUNNING, SessionStatus.PAUSED)
        lanes = self.lanes if running else []
        out = []
        for slot, pid in enumerate(e.participant_ids):
            lane = lane_of_slot(lanes, slot)
            other = lane_of_slot(lanes, 1 - slot)
            n_done = n_total = 0
            block, outcomes = None, {}
            if lane is not None:
                block = self.store.get_block(lane.block_id)
                n_total = len(e.trial_queue(block))
                outcomes = self.store.outcome_counts(lane.block_id)
                n_done = sum(outcomes.values())
            consent = answers.get(pid)
            letter, partner = SLOT_LETTERS[slot], SLOT_LETTERS[1 - slot]
            # each participant's own NASA-TLX (and pairs) in the break
            shared = participant_screen(status, tlx_due=pid in due,
                                        ratings_given=slot in self.slot_ratings,
                                        break_running=self.break_ends_at is not None)
            order = self.slot_pair_orders.get(slot)
            held = self.slot_ratings.get(slot)
            out.append(SlotView(
                slot=slot, letter=letter, code=self.store.get_participant(pid)["code"],
                input_source=self.slot_inputs[slot], page=self.pages.get(slot),
                consent=consent, lane=None if lane is None else lane.index,
                setup=None if lane is None else lane.setup, n_done=n_done, n_total=n_total,
                screen=slot_screen(status, consent=consent, in_block=lane is not None,
                                   shared=shared),
                waiting_text=slot_waiting_text(
                    status, letter, partner, consent=consent, in_block=lane is not None,
                    other_in_block=other is not None,
                    other_tlx_due=e.participant_ids[1 - slot] in due,
                    other_page_lost=self.paused_for == partner and 1 - slot not in self.pages),
                tlx_due=pid in due,
                pairs=None if order is None else tuple(tuple(x) for x in order),
                ratings=None if held is None else tuple((k, int(v)) for k, v in held.items()),
                tlx_draft=tuple((self._tlx_draft_of(pid) or {}).items()),
                block_ordinal=None if block is None else int(block["ordinal"]),
                outcomes=dict(outcomes), last_trial=self.slot_last_trials.get(slot)))
        return tuple(out)

    def _accepted_fit_id(self, block) -> int | None:
        """The session's accepted fit while ``block`` is a robot block (else None)."""
        if block is None or block.get("fit_id") or block["kind"] not in ROBOT_KINDS:
            return None
        row = self.store.latest_fit(self.engine.session_id, accepted_only=True)
        return None if row is None else int(row["id"])

    def _fit_progress(self) -> FitProgress | None:
        """Successes the fit needs and has, while the robot blocks wait for a fit."""
        e = self.engine
        if not e.protocol.has_robot_blocks or \
                self.store.latest_fit(e.session_id, accepted_only=True) is not None:
            return None
        need = e.protocol.fit.min_successful_trials
        # the individual blocks so far, the running one included (its successes count too)
        have = sum(1 for b in e.blocks() if b["kind"] == BlockKind.INDIVIDUAL
                   and b["status"] != BlockStatus.ABORTED
                   for t in self.store.trials_of(b["id"]) if fit_usable(t))
        return FitProgress(have=have, need=need, short=e.fit_shortfall() is not None)

    def _planned_path(self, setup, current) -> list | None:
        """The robot's planned path for the trial (block option show_partner_plan), computed
        once per armed trial."""
        if setup is None or current is None or not current["show_partner_plan"] or \
                setup.partner_params is None:
            return None
        if self._plan_for is not setup:
            _, xs, ys, _, _ = rollout(setup.partner_params, setup.geom, PLAN_PATH_ROLLOUT_S,
                                      point_radius_m=setup.rules.point_radius_m)
            self._plan_for = setup
            self._plan_path = list(zip(xs[::PLAN_PATH_EVERY], ys[::PLAN_PATH_EVERY]))
        return self._plan_path
