"""The live station controller: the command queue, its worker thread and the station's
own commands; the open session is a :class:`~station.session.live.LiveSession`.

UI-independent: the browser app (``station.ui.app``) posts commands
(:mod:`station.session.commands`) and reads :attr:`StationController.view`
(:class:`station.session.view.StationView`); tests drive it the same way without a browser.

Threads: UI callbacks call :meth:`StationController.post`, which only queues. One worker
thread runs every command in order (:attr:`StationController._handlers`, one table from
command type to method) and is the only user of the session engine and the store; finished
trials come from the loop into the same queue (``TrialDone``), so storage never happens on
the loop's hot path and the engine is never used from two threads. :attr:`view` is a frozen
dataclass replaced atomically after every command (readers never see a half-made view).

Sessions: Create and Resume make a new :class:`~station.session.live.LiveSession` (the
engine, the loop process, pages, get-ready, NASA-TLX, the fit); it stays the station's
session (shown, ended or not) until the next Create or Resume replaces it.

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

The store's watchdog (:class:`station.session.recovery.StorageWatch`): after each stored
trial the worker copies the log into the database file (``Store.sync_to_file``) and keeps
the trials stored since the last complete copy; at least every :data:`STORAGE_CHECK_S` it
asks whether the log is still the one on disk. When another program deleted or replaced
it, recording stops the same way (the message names the cause and since when nothing is on
disk), the kept trials join the unsaved ones, and the retry reopens the database before
storing them (each exactly once: a trial already in the file is a ``DuplicateTrialError``,
skipped).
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
from typing import Any

from station.errors import StationError
from station.loop.drag import BrowserDragInput
from station.protocol.load import LoadedProtocol
from station.session.actions import ActionState
from station.session.commands import (
    Abort, AcceptFit, AssignPage, ClientDisconnected, Command, Consent, Create, ExtendBreak,
    Log, Mark, PaperConsent,
    Pause, RepeatIndividualBlock, Resume, RetryStorage, Shutdown, SkipBreak, StartBlock,
    TaskShown, TlxDraft, TlxPairs, TlxRatings, TrialDone, Unpause)
from station.session.commands import DeleteParticipant, ExcludeSession
from station.session.engine import SessionEngine
from station.session.lanes import Lane
from station.session.live import DevicePorts, LiveSession, Note, StationLink, log_event
from station.session.live_facts import stored_fit_view
from station.session.recovery import STORAGE_CHECK_S, StorageWatch, UnsavedTrials
from station.session.timeline import SessionTimeline
from station.session.view import (
    FitView, InterruptedSessionView, LastTrialView, StationView, StorageView, build_view)
from station.store.db import Store
from station.store.errors import translate_sqlite_errors
from station.vocabulary import (
    ENDED_SESSION_STATUSES, INPUT_SOURCES, SESSION_PURPOSES, InputSource, PauseReason,
    SessionPurpose, SessionStatus)

_PSEUDONYM_ALPHABET = "ABCDEFGHJKLMNPQRSTUVWXYZ23456789"
#: Commands that are not the operator's (or the participant's) steps: they leave the note.
_BACKGROUND_COMMANDS = (TrialDone, ClientDisconnected, Log, Mark, TaskShown, TlxDraft)
#: Which console step a command belongs to (the note goes next to it).
NOTE_STEP = {Create: "session", Resume: "session", Consent: "block", PaperConsent: "block",
             StartBlock: "block",
             Pause: "block", Unpause: "block", Abort: "block", ExtendBreak: "break",
             SkipBreak: "break", AcceptFit: "fit", RepeatIndividualBlock: "fit",
             RetryStorage: "block", ClientDisconnected: "block", TlxRatings: "break",
             TlxPairs: "break"}
__all__ = ["NOTE_STEP", "STORAGE_CHECK_S", "StationController", "new_pseudonym"]


def new_pseudonym() -> str:
    """A random participant code like ``P-7KQ2M`` (no names, nothing identifying)."""
    return "P-" + "".join(secrets.choice(_PSEUDONYM_ALPHABET) for _ in range(5))


def _input_source(value: str) -> InputSource:
    """``value`` as an InputSource; StationError (a message for the operator) otherwise."""
    if value not in INPUT_SOURCES:
        raise StationError(f"unknown input source {value!r}; valid: {', '.join(INPUT_SOURCES)}")
    return InputSource(value)


def _purpose(value: str) -> SessionPurpose:
    """``value`` as a SessionPurpose; StationError (a message for the operator) otherwise."""
    if value not in SESSION_PURPOSES:
        raise StationError(f"unknown session purpose {value!r}; valid: "
                           f"{', '.join(SESSION_PURPOSES)}")
    return SessionPurpose(value)


def _on_live(method: Callable[[LiveSession, Any], None],
             none: str | None = "no session: create or resume one first"
             ) -> Callable[[StationController, Any], None]:
    """A command the open session runs (``method(live, command)``); without one it is
    refused with ``none`` (None: it is ignored)."""
    def run(self: StationController, command: Any) -> None:
        if self.live is not None:
            method(self.live, command)
        elif none is not None:
            raise StationError(none)
    return run


class StationController:
    """Runs sessions for one station database (see the module docstring)."""

    def __init__(self, store: Store, default_protocol: LoadedProtocol, *,
                 protocols: dict[str, LoadedProtocol] | None = None,
                 clock: Callable[[], float] = time.monotonic, udp_host: str = "127.0.0.1",
                 udp_port: int = 9870, lsl: Any = None, udp_socket: Any = None,
                 udp_socket_b: Any = None, device_max_force_n: float = 200.0,
                 device_max_position_m: float = 2.0):
        self.store = store
        #: the LSL outlets (station.loop.lsl.LslOutlets) for the station's lifetime, or None
        self.lsl = lsl
        #: clock readings into the store, markers onto the LSL outlets (station.session.timeline)
        self.timeline = SessionTimeline(store, lsl)
        self.default_protocol = default_protocol
        self.protocols = dict(protocols or {default_protocol.name: default_protocol})
        self.clock = clock
        self.queue: queue.Queue[Command] = queue.Queue()
        #: the open (or last) session, None before the first Create or Resume
        self.live: LiveSession | None = None
        self._idle_drag = BrowserDragInput()  # the drag input while no loop runs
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
        self.note = Note()  # the operator's note and its console step
        self.interrupted: tuple[InterruptedSessionView, ...] = ()
        self.storage = StorageWatch(store, clock)
        self.view: StationView = StationView()
        self.version = 0
        self.stopped = threading.Event()
        self._handlers: dict[type, Callable[[Any], None]] = {
            Create: self._create, Resume: self._resume,
            Consent: self._live(LiveSession.consent),
            PaperConsent: self._live(LiveSession.paper_consent),
            AssignPage: self._live(LiveSession.assign_page),
            StartBlock: self._live(lambda s, _c: s.start_block()),
            Pause: self._live(lambda s, _c: s.pause_block(PauseReason.OPERATOR)),
            Unpause: self._live(lambda s, _c: s.unpause()),
            Abort: self._live(LiveSession.abort),
            ExtendBreak: self._live(lambda s, c: s.extend_break(c.seconds), "no break is running"),
            SkipBreak: self._live(lambda s, _c: s.skip_break(), "no break is running"),
            TlxRatings: self._live(lambda s, c: s.forms.submit_ratings(c)),
            TlxPairs: self._live(lambda s, c: s.forms.submit_pairs(c)),
            TlxDraft: self._live(lambda s, c: s.forms.keep_draft(c), None),
            AcceptFit: self._live(LiveSession.accept_fit),
            RepeatIndividualBlock: self._live(LiveSession.repeat_individual_block),
            RetryStorage: self._retry_storage,
            TrialDone: self._live(LiveSession.trial_done, None),
            ClientDisconnected: self._client_disconnected,
            TaskShown: self._live(LiveSession.task_shown, None),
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

    def _live(self, method: Callable[[LiveSession, Any], None],
              none: str | None = "no session: create or resume one first"
              ) -> Callable[[Any], None]:
        run = _on_live(method, none)
        return lambda command: run(self, command)

    # -- the open session, as readers (the UI, tests) see it --------------------------------
    @property
    def engine(self) -> SessionEngine | None:
        return None if self.live is None else self.live.engine

    @engine.setter
    def engine(self, engine: SessionEngine | None) -> None:
        """A new session of ``engine`` (no loop yet: :meth:`_adopt` starts it)."""
        if self.live is not None:
            self.live.stop_loop()
        self.live = None if engine is None else LiveSession(self._link(), engine)

    def _adopt(self, sources: tuple[InputSource, ...]) -> None:
        """Start the loop of the session set as :attr:`engine` with ``sources``."""
        assert self.live is not None
        self.live.slot_inputs = tuple(sources)
        self.live.start()

    @property
    def loop(self) -> Any:
        return None if self.live is None else self.live.loop

    @property
    def device(self) -> Any:
        return None if self.live is None else self.live.device

    @property
    def drag(self) -> Any:
        live = self.live
        return self._idle_drag if live is None or live.drag is None else live.drag

    @property
    def drags(self) -> tuple[Any, ...]:
        live = self.live
        return (self._idle_drag,) if live is None or live.loop is None else live.drags

    @property
    def slot_inputs(self) -> tuple[InputSource, ...]:
        return (InputSource.BROWSER,) if self.live is None else self.live.slot_inputs

    @property
    def input_source(self) -> InputSource:
        return self.slot_inputs[0]

    @property
    def pages(self) -> dict[int, int]:
        return {} if self.live is None else self.live.pages

    @property
    def lanes(self) -> list[Lane]:
        return [] if self.live is None else self.live.lanes

    @property
    def paused(self) -> bool:
        return self.live is not None and self.live.paused

    @paused.setter
    def paused(self, value: bool) -> None:
        assert self.live is not None
        self.live.paused = value

    @property
    def last_trial(self) -> LastTrialView | None:
        return None if self.live is None else self.live.last_trial

    @property
    def unsaved(self) -> UnsavedTrials:
        return self.storage.unsaved

    @property
    def message(self) -> str:
        return self.note.text

    @property
    def has_device(self) -> bool:
        return self.live is not None and self.live.has_device

    def device_stale(self) -> bool:
        return self.live is not None and self.live.device_stale()

    def break_left_s(self) -> float | None:
        return None if self.live is None else self.live.break_left_s()

    def actions(self) -> dict[str, ActionState]:
        """What the operator may do now (the published view's :attr:`StationView.actions`)."""
        return dict(self.view.actions)

    def _continue_block(self) -> None:
        assert self.live is not None
        self.live.continue_block()

    def _unarm_lanes(self) -> None:
        assert self.live is not None
        self.live.unarm_lanes()

    def _stored_fit_view(self) -> FitView | None:
        assert self.live is not None
        return stored_fit_view(self.store, self.live.engine)

    def _link(self) -> StationLink:
        """What a new session uses of the station."""
        return StationLink(
            store=self.store, timeline=self.timeline, clock=self.clock, lsl=self.lsl,
            storage=self.storage, note=self.note,
            ports=DevicePorts(self.udp_host, self.udp_port, self.udp_socket, self.udp_socket_b,
                              self.udp_port_b, self.device_max_force_n,
                              self.device_max_position_m),
            idle_replies=self.idle_replies, post=self.post, publish=self._publish,
            watch_storage=self._watch_storage)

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
                self.note.set("", "")
            self._error = None
            try:
                self._handlers[type(command)](command)
                self.timeline.after_command(self.engine)  # break start, session end
            except StationError as err:
                self._error = str(err)
                self.note.set(str(err), NOTE_STEP.get(type(command), ""))
                self._event("operator_error", {"command": command.name, "message": str(err)})
            except Exception as err:  # keep the station alive; the audit trail says what broke
                self._error = f"internal error in {command.name}: {err}"
                self.note.set(self._error, "")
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
        """Timers: the session's (break, get-ready, device); unsaved trials are retried and
        the store's files watched.

        Never raises: a failure here must not end the worker thread.
        """
        try:
            live = self.live
            if live is not None:
                live.tick()
            if self.unsaved.retry_due():
                self._store_unsaved()
                self._publish()
            if self.clock() >= self.storage.next_check:
                self._watch_storage()
            if live is not None:
                live.tick_device()
                live.tick_countdown()
        except Exception as err:  # noqa: BLE001 - the worker must survive
            self._internal_error("timer", err)

    def _watch_storage(self) -> bool:
        """The store's watchdog (:meth:`StorageWatch.check`), at least every
        :data:`STORAGE_CHECK_S` and after each stored trial; when the log is gone
        recording stops (RECORDING STOPPED). True while storage is sound."""
        lost = self.storage.check()
        if lost is None:
            return self.storage.sound
        if self.live is not None:
            self.live.storage_lost()
        print(f"station: RECORDING STOPPED: {lost.message()}", file=sys.stderr)
        self._publish()
        return False

    def _store_unsaved(self) -> bool:
        """Try to store the unsaved trials in order; True when none is left."""
        if self.live is not None:
            return self.live.store_unsaved()
        if not self.storage.reopen_if_lost(self._event):
            return False
        return not self.unsaved or self.unsaved.store_all(self._no_session_record)

    @staticmethod
    def _no_session_record(*_trial: Any) -> int:
        raise StationError("the session of the unsaved trials is gone (its data was deleted)")

    def _internal_error(self, where: str, err: Exception) -> None:
        self.note.text = f"internal error in {where}: {err}"
        print(f"station: internal error in {where}: {traceback.format_exc(limit=5)}",
              file=sys.stderr)

    def _event(self, kind: str, detail: dict[str, Any]) -> None:
        log_event(self.store, None if self.live is None else self.live.session_id, kind, detail)

    # -- the station's own commands ----------------------------------------------------------
    def _mark(self, command: Mark) -> None:
        command.event.set()

    def _log(self, command: Log) -> None:
        self._event(command.kind, command.detail)

    def _client_disconnected(self, command: ClientDisconnected) -> None:
        self._event("client_disconnected", {"client_id": command.client_id,
                                            "role": command.role})
        if self.live is not None:
            self.live.client_disconnected(command)

    def _require_no_open_session(self, hint: str) -> None:
        e = self.engine
        if e is not None and e.status not in ENDED_SESSION_STATUSES:
            raise StationError(f"session {e.session_id} is still {e.status}{hint}")

    def _require_saved(self) -> None:
        if self.unsaved:
            raise StationError(f"{len(self.unsaved)} finished trial(s) of the current session "
                               "are not stored yet; fix the storage first")

    def _open(self, engine: SessionEngine, sources: tuple[InputSource, ...]) -> None:
        """``engine``'s session becomes the station's: a new LiveSession with its loop."""
        self.timeline.session_start(engine.session_id)
        if self.live is not None:
            self.live.stop_loop()
        self.live = LiveSession(self._link(), engine, sources)
        self.live.start()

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
            engine = SessionEngine.create(
                self.store, loaded, code, seed, input_source=source,
                synthetic=all(x == InputSource.SIMULATED for x in sources),
                second_participant_code=second, purpose=purpose)
            log_event(self.store, engine.session_id, "slot_inputs",
                      {"inputs": [str(x) for x in sources]})
        else:
            sources = (source,)
            engine = SessionEngine.create(self.store, loaded, code, seed,
                                          input_source=source,
                                          synthetic=source == InputSource.SIMULATED,
                                          purpose=purpose)
        self._open(engine, sources)

    def _resume(self, command: Resume) -> None:
        self._require_saved()
        self._require_no_open_session("")
        engine = SessionEngine.load(self.store, int(command.session_id))
        engine.resume()  # it logs the finished trials per block (session_resumed)
        row = self.store.get_session(engine.session_id)
        first = _input_source(command.input_source or row["input_source"])
        sources: tuple[InputSource, ...] = (first,)
        if engine.second_participant_id is not None:
            stored = [ev["detail"]["inputs"] for ev in self.store.events_of(engine.session_id)
                      if ev["kind"] == "slot_inputs"]
            sources = (first, _input_source(stored[-1][1]) if stored else first)
        self._open(engine, sources)
        self._refresh_interrupted()

    def _retry_storage(self, _command: RetryStorage) -> None:
        """Operator command: retry storing the trials kept in memory now."""
        if not self.unsaved:
            raise StationError("no unsaved trials: recording works")
        if not self._store_unsaved():
            raise StationError(f"storing still fails: {self.unsaved.error}")

    # -- study hygiene (the Data folder) -------------------------------------------------------
    def _exclude_session(self, command: ExcludeSession) -> None:
        """Exclude a session from the results (or revoke that); the note says what happened."""
        sid = int(command.session_id)
        if command.revoke:
            self.store.revoke_exclusion(sid, command.reason)
            self.note.text = f"session {sid}: exclusion revoked; it counts in the results again"
        else:
            self.store.exclude_session(sid, command.reason)
            self.note.text = (f"session {sid} is excluded from the results "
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
        if e is not None and mine and e.status not in ENDED_SESSION_STATUSES:
            raise StationError(f"session {e.session_id} of this participant is {e.status} in "
                               "this station: abort it first; nothing was deleted")
        done = self.store.delete_participant(code)
        if mine and self.live is not None:
            self.live.stop_loop()
            self.live = None  # its session is gone from the database
        self._refresh_interrupted()
        n = done.rows.get("sessions", 0)
        self.note.text = (f"the participant's data is deleted: {n} session"
                          f"{'s' if n != 1 else ''}, {done.total_rows} rows, also from the "
                          "file's free pages and log"
                          + ("" if done.file_clean else " (another program has the file open: "
                             "old pages stay until it closes it)"))

    def _shutdown(self) -> None:
        if self.unsaved and not self._store_unsaved():
            print(f"station: {len(self.unsaved)} finished trial(s) could not be stored and are "
                  f"lost: {self.unsaved.error}", file=sys.stderr)
        try:
            if self.live is not None:
                self.live.shutdown()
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
        live = self.live
        try:
            view = build_view(
                version=self.version + 1, message=self.note.text, now=self.clock(),
                note_step=self.note.step,
                input_source=self.input_source,
                loop_scheduling=getattr(self.loop, "scheduling", None),
                storage=StorageView(ok=not self.unsaved, unsaved_trials=len(self.unsaved),
                                    error=self.unsaved.error,
                                    lost=self.unsaved.lost is not None),
                storage_message=self.unsaved.message(),
                device_status=self.device.status() if self.device is not None and
                self.input_source == InputSource.DEVICE else None,
                interrupted=self.interrupted, session=None if live is None else live.facts())
        except Exception as err:  # noqa: BLE001 - the worker must survive
            self._internal_error("the status view", err)
            self.version += 1
            self.view = dataclasses.replace(self.view, version=self.version,
                                            message=self.note.text)
            return
        self.version += 1
        self.view = view
