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

Storage failures (disk full, database read-only, I/O error, the log deleted by another
program): the station stops recording instead of running on silently; the block is paused,
the finished trials are kept in memory and retried, and ``view.message`` says what failed
and what to do (:mod:`station.session.recovery`, :class:`~station.session.live.LiveSession`).
Any failure inside the worker's own bookkeeping (timers, the view) is caught, so the worker
thread never dies with the station still looking alive.
"""

from __future__ import annotations

import dataclasses
import queue
import sys
import threading
import time
import traceback
from collections.abc import Callable
from typing import Any

from station.errors import StationError
from station.loop.drag import BrowserDragInput
from station.protocol.load import LoadedProtocol
from station.session.actions import ActionState, actions
from station.session.commands import (
    Abort, AcceptFit, AssignPage, ClientDisconnected, Command, Consent, Create, ExtendBreak,
    Log, Mark, PaperConsent,
    Pause, RepeatIndividualBlock, Resume, RetryStorage, Shutdown, SkipBreak, StartBlock,
    TaskShown, TlxDraft, TlxPairs, TlxRatings, TrialDone, Unpause)
from station.session.commands import DeleteParticipant, ExcludeSession
from station.session.engine import SessionEngine
from station.session.lanes import Lane
from station.session.live import LiveSession
from station.session.live_forms import consent, paper_consent
from station.session.live_link import DevicePorts, Note, OfLive, StationLink, log_event
from station.session.opening import (
    create_engine, interrupt_found, new_pseudonym, resume_engine)
from station.session.live_facts import stored_fit_view
from station.session.recovery import STORAGE_CHECK_S, StorageWatch, UnsavedTrials
from station.session.timeline import SessionTimeline
from station.session.view import (
    FitView, InterruptedSessionView, StationView, StorageView, build_view)
from station.store.db import Store
from station.store.errors import translate_sqlite_errors
from station.vocabulary import ENDED_SESSION_STATUSES, InputSource, PauseReason, SessionStatus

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
            Consent: self._live(consent), PaperConsent: self._live(paper_consent),
            AssignPage: self._live(lambda s, c: s.screens.assign(c)),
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
            TaskShown: self._live(lambda s, c: s.screens.task_shown(c), None),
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
        #: what each new session uses of the station (all of it lives longer)
        self._link = StationLink(
            store=store, timeline=self.timeline, clock=clock, lsl=lsl, storage=self.storage,
            note=self.note, ports=DevicePorts(
                self.udp_host, self.udp_port, udp_socket, udp_socket_b, self.udp_port_b,
                self.device_max_force_n, self.device_max_position_m),
            idle_replies=self.idle_replies, post=self.post, publish=self._publish,
            watch_storage=self._watch_storage)

    def _live(self, method: Callable[[LiveSession, Any], None],
              none: str | None = "no session: create or resume one first"
              ) -> Callable[[Any], None]:
        """A command the open session runs (``method(live, command)``); without one it is
        refused with ``none`` (None: it is ignored)."""
        def run(command: Any) -> None:
            if self.live is not None:
                method(self.live, command)
            elif none is not None:
                raise StationError(none)
        return run

    # -- the open session, as readers (the UI, tests) see it --------------------------------
    loop = OfLive[Any](lambda: None)
    device = OfLive[Any](lambda: None)  # DeviceProxy of a device session's loop process
    slot_inputs = OfLive[tuple[InputSource, ...]](lambda: (InputSource.BROWSER,))
    pages = OfLive[dict[int, int]](dict)
    lanes = OfLive[list[Lane]](list)
    paused = OfLive[bool](bool)

    @property
    def engine(self) -> SessionEngine | None:
        return None if self.live is None else self.live.engine

    @engine.setter
    def engine(self, engine: SessionEngine | None) -> None:
        """A new session of ``engine`` (no loop yet: :meth:`_adopt` starts it)."""
        if self.live is not None:
            self.live.stop_loop()
        self.live = None if engine is None else LiveSession(self._link, engine)

    def _adopt(self, sources: tuple[InputSource, ...]) -> None:
        """Start the loop of the session set as :attr:`engine` with ``sources``."""
        assert self.live is not None
        self.live.slot_inputs = tuple(sources)
        self.live.start()

    @property
    def drag(self) -> Any:
        live = self.live
        return self._idle_drag if live is None or live.drag is None else live.drag

    @property
    def drags(self) -> tuple[Any, ...]:
        live = self.live
        return (self._idle_drag,) if live is None or live.loop is None else live.drags

    @property
    def unsaved(self) -> UnsavedTrials:
        return self.storage.unsaved

    @property
    def message(self) -> str:
        return self.note.text

    def actions(self) -> dict[str, ActionState]:
        """What the operator may do now, and why not (:func:`~station.session.actions.actions`
        of the published view: the console and ``station ctl`` ask the same)."""
        return actions(self.view)

    def _stored_fit_view(self) -> FitView | None:
        assert self.live is not None
        return stored_fit_view(self.store, self.live.engine)

    # -- life cycle -----------------------------------------------------------------------
    def start(self) -> None:
        """Find sessions a previous run left unfinished (mark them interrupted), start.

        Raises StationError (never a decoding error) when the database cannot be read back:
        a damaged file is refused with one clear message. A session whose stored protocol
        text no longer parses is marked interrupted without rebuilding its engine (it
        cannot be resumed; the audit trail says why).
        """
        with translate_sqlite_errors("reading the unfinished sessions", str(self.store.path)):
            found = [(r.id, "was " + r.status) for r in self.store.unfinished_sessions()]
            found += [(r.id, "before consent")
                      for r in self.store.sessions_with_status(SessionStatus.REGISTERED)]
            for session_id, when in found:
                interrupt_found(self.store, session_id, when)
            self._refresh_interrupted()
        self._publish()
        if self.idle_replies is not None:
            self.idle_replies.start()
        self._worker.start()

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
            self.live.screens.disconnected(command)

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
        self.live = LiveSession(self._link, engine, sources)
        self.live.start()

    def _create(self, command: Create) -> None:
        self._require_saved()
        self._require_no_open_session("; finish or abort it first")
        self._open(*create_engine(self.store, self.protocols, self.default_protocol, command))

    def _resume(self, command: Resume) -> None:
        self._require_saved()
        self._require_no_open_session("")
        self._open(*resume_engine(self.store, command))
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
        mine = e is not None and row.id in (e.participant_id, e.second_participant_id)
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
            InterruptedSessionView(r.id, r.codes, r.protocol_name, r.started_at,
                                   self.store.finished_trials_per_block(r.id))
            for r in self.store.sessions_with_status(SessionStatus.INTERRUPTED))

    def _publish(self) -> None:
        """Replace :attr:`view`; a failure (e.g. the database became unreadable) keeps the
        last view with the error as its message instead of ending the worker."""
        live = self.live
        try:
            view = build_view(
                version=self.version + 1, message=self.note.text, now=self.clock(),
                note_step=self.note.step,
                input_source=self.slot_inputs[0],
                loop_scheduling=getattr(self.loop, "scheduling", None),
                storage=StorageView(ok=not self.unsaved, unsaved_trials=len(self.unsaved),
                                    error=self.unsaved.error,
                                    lost=self.unsaved.lost is not None),
                storage_message=self.unsaved.message(),
                device_status=self.device.status() if self.device is not None and
                self.slot_inputs[0] == InputSource.DEVICE else None,
                interrupted=self.interrupted, session=None if live is None else live.facts())
        except Exception as err:  # noqa: BLE001 - the worker must survive
            self._internal_error("the status view", err)
            self.version += 1
            self.view = dataclasses.replace(self.view, version=self.version,
                                            message=self.note.text)
            return
        self.version += 1
        self.view = view
