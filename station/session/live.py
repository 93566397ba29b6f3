"""One open session on the live station: :class:`LiveSession`.

Created by Create or Resume (:class:`station.session.controller.StationController`) and
dropped when the next one is, it owns everything that lives as long as the session: its
engine, the loop process and its lanes, the participants' pages, the get-ready before a
block, the NASA-TLX forms (:class:`station.session.live_forms.TlxForms`), the fit shown
to the operator and what happens to the block when storing a finished trial fails. A new
session is a new object: nothing of the last one is reset by hand.

Threads: only the controller's worker thread calls it (commands in order, timers).

Storage failures (see :mod:`station.session.recovery`): a finished trial that cannot be
stored is kept by the station's :class:`~station.session.recovery.StorageWatch`; this
session stops recording (the block is paused, no next trial is armed), stores the kept
trials when a retry works and tells the operator to continue the block.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from typing import Any

from station.errors import StationError, StoreError
from station.loop.messages import LoopCommand
from station.loop.process import LoopProcess
from station.session.commands import Abort, AcceptFit, RepeatIndividualBlock, TrialDone
from station.session.engine import SessionEngine
from station.session.lanes import Lane, loop_lanes, plan_lanes
from station.session.live_facts import FactsCache, fit_view_of, session_facts, stored_fit_view
from station.session.live_forms import TlxForms, simulated_consent
from station.session.live_link import StationLink, input_spec, log_event
from station.session.live_screens import Screens
from station.session.recovery import UnsavedTrial
from station.session.view import FitView, LastTrialView, SessionFacts
from station.vocabulary import (
    ENDED_SESSION_STATUSES, InputSource, PauseReason, SessionStatus, TrialAbortReason,
    TrialOutcome)


class LiveSession:
    """The open session (see the module docstring)."""

    def __init__(self, link: StationLink, engine: SessionEngine,
                 sources: tuple[InputSource, ...] = (InputSource.BROWSER,)):
        self.link, self.engine = link, engine
        self.store, self.clock, self.note = link.store, link.clock, link.note
        self.timeline, self.unsaved = link.timeline, link.storage.unsaved
        #: each participant slot's input (one entry, or two in a two-participant session)
        self.slot_inputs: tuple[InputSource, ...] = tuple(sources)
        self.loop: LoopProcess | None = None
        self.drag: Any = None  # the loop's browser input (slot 0's), once it runs
        #: the browser inputs of the loop, by participant slot (None: not a browser input)
        self.drags: tuple[Any, ...] = ()
        self.device: Any = None  # DeviceProxy of the loop process when an input is a device
        self._episodes_seen: dict[int, tuple[int, int]] = {}  # slot -> (begun, ended) logged
        self.screens = Screens(self)  # which page is whose; the get-ready
        #: the lanes of the running block (station.session.lanes): what each point runs
        self.lanes: list[Lane] = []
        self.paused = False
        self.pause_reason: PauseReason | None = None
        #: the participant letter whose page disconnect paused the block (dyads), or None
        self.paused_for: str | None = None
        self.break_ends_at: float | None = None
        self.forms = TlxForms(self)
        self.fit_view: FitView | None = None
        self._shown_second: int | None = None  # the countdown second last published
        self.current_setup: Any = None
        self.last_trial: LastTrialView | None = None
        #: a two-participant session: each participant slot's last finished trial
        self.slot_last_trials: dict[int, LastTrialView] = {}
        self.facts_cache = FactsCache()

    # -- facts ------------------------------------------------------------------------------
    @property
    def session_id(self) -> int:
        return self.engine.session_id

    @property
    def pages(self) -> dict[int, int]:
        """Participant slot -> the client id of its page (its screen)."""
        return self.screens.pages

    @property
    def input_source(self) -> InputSource:
        return self.slot_inputs[0]

    @property
    def has_device(self) -> bool:
        """A participant of the session uses the external device (UDP)."""
        return InputSource.DEVICE in self.slot_inputs

    @property
    def dyad(self) -> bool:
        """The session has two participants (slots A and B)."""
        return self.engine.second_participant_id is not None

    def facts(self) -> SessionFacts:
        """The store reads and this session's state the view is built from."""
        return session_facts(self)

    def break_left_s(self) -> float | None:
        return None if self.break_ends_at is None else max(0.0, self.break_ends_at - self.clock())

    def device_stale(self) -> bool:
        """A device session whose device stream (any slot) is stale now (live read)."""
        return self.device is not None and self.has_device and \
            any(st["stale"] for st in self.device.statuses())

    def _event(self, kind: str, detail: dict[str, Any]) -> None:
        log_event(self.store, self.engine.session_id, kind, detail)

    def _phase_now(self) -> str | None:
        snap = self.loop.snapshot if self.loop is not None else None
        return None if snap is None else snap.phase

    # -- the loop ---------------------------------------------------------------------------
    def start(self) -> None:
        """Start the loop process with the session's inputs (one per participant slot)."""
        p, sources, idle = self.engine.protocol, self.slot_inputs, self.link.idle_replies
        if idle is not None:  # a device session's loop process reads the ports
            if InputSource.DEVICE in sources:
                idle.pause()
            else:
                idle.resume()
        specs = tuple(input_spec(self.engine, self.link.ports, sources, k)
                      for k in range(len(sources)))
        lsl = self.link.lsl
        # the loop runs in its own process (station.loop.process: no GIL shared with the UI)
        try:
            self.loop = LoopProcess(p.loop.rate_hz, p.plant.mass_kg, p.plant.damping_n_s_per_m,
                                    specs[0] if len(specs) == 1 else None,
                                    on_trial=lambda done: self.link.post(TrialDone(done)),
                                    record_every=p.loop.rate_hz // p.loop.recording_rate_hz,
                                    start_xy=tuple(p.task.start_m),
                                    on_samples=None if lsl is None else lsl.push_samples,
                                    max_missed_per_trial=p.loop.max_missed_per_trial,
                                    inputs=specs if len(specs) > 1 else None)
        except (RuntimeError, OSError) as err:  # e.g. the UDP device port is in use
            if idle is not None:
                idle.resume()
            raise StationError(f"the control loop could not start ({err}); abort session "
                               f"{self.engine.session_id} and create a new one once the cause "
                               "is fixed (or resume it later)") from None
        self.drag = self.loop.drag
        self.drags = tuple(getattr(self.loop, "drags", (self.loop.drag,)))
        self.device = self.loop.device
        ports = self.link.ports
        self._event("loop_started", {"rate_hz": p.loop.rate_hz, "input_source": sources[0],
                                     "inputs": [str(x) for x in sources],
                                     "scheduling": self.loop.scheduling})
        if self.device is not None:
            self._event("device_listening", {"host": ports.host, "port": self.device.port,
                                             "max_gap_s": p.device.max_gap_s,
                                             "max_force_n": ports.max_force_n,
                                             "max_position_m": ports.max_position_m})
        self.fit_view = stored_fit_view(self.store, self.engine)
        simulated_consent(self)
        if self.engine.status == SessionStatus.BREAK:
            self.after_block()

    def stop_loop(self) -> None:
        """Stop the loop process (a new session starts its own); device packets get the
        station's "no session" replies again."""
        if self.loop is not None:
            self.loop.stop()
            self.loop = None  # never post to a stopped loop (its commands would be lost)
        if self.link.idle_replies is not None:
            self.link.idle_replies.resume()

    def shutdown(self) -> None:
        """The station shuts down: the running trial ends aborted, the loop stops, an open
        session is marked interrupted (the next start-up does it if this fails)."""
        if self.loop is not None:
            try:
                self.loop.post(LoopCommand.ABORT)
                time.sleep(0.01)
                self.loop.stop()
            except Exception:  # noqa: BLE001 - shutting down regardless
                pass
        if self.engine.status in (SessionStatus.RUNNING, SessionStatus.PAUSED,
                                  SessionStatus.BREAK, SessionStatus.FITTING,
                                  SessionStatus.CONSENTED):
            self.engine.mark_interrupted("station shut down by the operator")

    # -- timers -----------------------------------------------------------------------------
    def tick(self) -> None:
        """The break countdown ends on its own, the get-ready arms the first trial, the
        device stream is watched; the countdowns are published once a second."""
        if self.break_ends_at is not None and self.engine.status in ENDED_SESSION_STATUSES:
            self.break_ends_at = None  # the last forms ended the session: no break left
        if self.break_ends_at is not None and self.clock() >= self.break_ends_at:
            self.break_ends_at = None
            self._event("break_ended", {})
            self.link.publish()
        ends_at = self.screens.get_ready_ends_at
        if ends_at is not None and self.clock() >= ends_at:
            self._end_get_ready()
            self.link.publish()

    def tick_device(self) -> None:
        if self.device is not None and self.has_device:
            self._watch_device()

    def tick_countdown(self) -> None:
        # the countdowns on both screens change at least once a second
        ends_at = self.screens.get_ready_ends_at
        left = ends_at if ends_at is not None else self.break_ends_at
        second = None if left is None else int(left - self.clock())
        if second != self._shown_second:
            self._shown_second = second
            self.link.publish()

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
        screens = self.screens
        if (screens.get_ready_due and screens.get_ready_ends_at is None and not self.paused
                and screens.all_drawn() and e.status == SessionStatus.RUNNING
                and not self.device_stale()):
            screens.start_get_ready(rendered=False, client_id=None)  # the device is live now
            self.link.publish()
        if (self.paused and self.pause_reason == PauseReason.DEVICE_STALE
                and e.status == SessionStatus.PAUSED and not self.unsaved
                and statuses and not any(st["stale"] for st in statuses)):
            e.unpause()
            self.paused, self.pause_reason = False, None
            self._event("device_stream_back", {"slots": [st["slot"] for st in statuses]})
            self.note.set("the device's stream is back: the block goes on", "block")
            self.continue_block()
            self.link.publish()

    # -- pauses -----------------------------------------------------------------------------
    def _pause_for_missed_deadlines(self, missed: int) -> None:
        """The loop could not keep time in a trial (loop.max_missed_per_trial): pause the
        block until the operator continues it; the trial is repeated at the block's end."""
        e = self.engine
        if e.status != SessionStatus.RUNNING or self.paused:
            return
        e.pause(PauseReason.MISSED_DEADLINES)
        self._stop_arming(PauseReason.MISSED_DEADLINES)
        self.note.set(f"the control loop missed {missed} deadlines in one trial (limit "
                      f"loop.max_missed_per_trial = {e.protocol.loop.max_missed_per_trial}): "
                      "the block is paused and the trial will be repeated at the end of the "
                      "block; reduce the load on this computer, then press Continue", "block")

    def _pause_for_device(self, over_limit: bool = False) -> None:
        """The device stream is gone (``over_limit``: only forces over the limit come):
        pause the running block (the running trial is over or not started) until it is
        back (:meth:`_watch_device`)."""
        e, ports = self.engine, self.link.ports
        if e.status != SessionStatus.RUNNING or self.paused:
            return
        e.pause(PauseReason.DEVICE_STALE)
        self._stop_arming(PauseReason.DEVICE_STALE)
        kinds = {st["kind"] for st in self.device.statuses()} if self.device is not None else set()
        limit = (f"positions over the limit ({ports.max_position_m:g} m, "
                 "--device-max-position)" if kinds == {"position"} else
                 f"forces over the limit ({ports.max_force_n:g} N, --device-max-force)")
        text = (f"the device sent only {limit}" if over_limit else "the device's stream stopped")
        self.note.set(text + ": the block is paused (a trial whose reach it interrupted is "
                      "repeated at the end of the block); it goes on by itself once the "
                      "stream is back", "block")

    def _stop_arming(self, reason: PauseReason) -> None:
        """Paused for ``reason`` by the station: no get-ready, no lane armed, the loop
        disarmed (the running trial has ended)."""
        self.screens.cancel_get_ready()
        self.paused, self.pause_reason = True, reason
        self.unarm_lanes()
        if self.loop is not None:
            self.loop.post(LoopCommand.DISARM)

    def pause_block(self, reason: PauseReason, **detail: Any) -> None:
        """Pause the running block for ``reason`` (stored in the session_paused event, with
        ``detail``, e.g. whose page disconnected)."""
        self.engine.pause(reason, **detail)
        self.paused_for = None
        self.screens.cancel_get_ready()  # Continue arms the next trial at once
        self.paused = True
        self.pause_reason = reason
        self.unarm_lanes()
        if self.loop is not None:
            # every lane's running trial ends 'aborted' and is repeated later
            self.loop.post(LoopCommand.ABORT)

    def unarm_lanes(self) -> None:
        """An abort or disarm went to every lane: no lane has a trial armed any more (an
        aborted running trial still comes back as a TrialDone, and is stored)."""
        for lane in self.lanes:
            lane.armed = False

    def unpause(self) -> None:
        e = self.engine
        if self.unsaved:
            raise StationError(f"recording is stopped: {len(self.unsaved)} finished trial(s) "
                               f"are not stored yet ({self.unsaved.error})")
        if self.dyad:
            self.screens.require(e.block_group())
        e.unpause()
        self.paused = False
        self.pause_reason = self.paused_for = None
        self.continue_block()

    def abort(self, command: Abort) -> None:
        self.paused = True
        self.unarm_lanes()
        self.lanes = []
        if self.loop is not None:
            self.loop.post(LoopCommand.ABORT)
        self.engine.abort(command.reason)
        self.break_ends_at = None
        self.screens.cancel_get_ready()

    # -- blocks and the get-ready -------------------------------------------------------------
    def start_block(self) -> None:
        e = self.engine
        if e.status == SessionStatus.PAUSED:  # Start is never a hidden Continue
            raise StationError("the block is paused: press Continue to go on with it")
        if e.status == SessionStatus.RUNNING:
            raise StationError("a block is running already")
        if self.loop is None:  # refused before anything changes
            raise StationError("the control loop is not running (it failed to start); abort "
                               "the session and create a new one")
        if self.dyad:
            self.screens.require(e.block_group())
        self.timeline.block_start(e.session_id, e.start_block())
        self.break_ends_at = None
        self.paused = False
        self.lanes = plan_lanes(e, e.block_group())
        if self.dyad:
            self.loop.set_lanes(loop_lanes(self.lanes))
        self.screens.drawn = {}
        if not any(lane.pending for lane in self.lanes) or e.protocol.timing.get_ready_s <= 0:
            self.continue_block()
            return
        # get ready: the participants' pages show the first trial's task (Screens)
        for lane in self.lanes:
            lane.setup = e.trial_setup(lane.pending[0]) if lane.pending else None
        self.current_setup = self.lanes[0].setup
        self.screens.begin_get_ready()

    def _end_get_ready(self) -> None:
        """The get-ready is over: arm the block's first trial."""
        self.screens.cancel_get_ready()
        if self.engine.status == SessionStatus.RUNNING and not self.paused:
            try:
                self.continue_block()
            except StationError as err:  # e.g. the loop went away: the operator is told
                self.note.set(str(err), "block")

    def continue_block(self) -> None:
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
            self.after_block()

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

    def after_block(self) -> None:
        """A block (group) ended: the break starts with its forms; the fit when due."""
        e = self.engine
        self.screens.cancel_get_ready()
        if self.note.step == "block":  # a note on the running block is over with it
            self.note.set("", "")
        if e.status == SessionStatus.BREAK:
            self.break_ends_at = self.clock() + e.protocol.break_.duration_s
            self.forms.open_break()
        self.maybe_fit()

    def extend_break(self, seconds: float) -> None:
        if self.break_ends_at is None:
            raise StationError("no break is running")
        self.break_ends_at += seconds
        self._event("break_extended", {"seconds": seconds})

    def skip_break(self) -> None:
        if self.break_ends_at is None:
            raise StationError("no break is running")
        self.break_ends_at = None
        self._event("break_skipped", {})

    # -- finished trials and storage ------------------------------------------------------------
    def trial_done(self, command: TrialDone) -> None:
        done = command.done
        planned = done.setup.tag
        if done.outcome == TrialOutcome.ABORTED and done.abort_reason is None and \
                self.pause_reason in (PauseReason.OPERATOR, PauseReason.PARTICIPANT_DISCONNECTED):
            done.abort_reason = TrialAbortReason(self.pause_reason.value)
        elif done.outcome == TrialOutcome.ABORTED and done.abort_reason is None and \
                self.engine.status == SessionStatus.ABORTED:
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
            self.store_unsaved()
            return
        try:
            self.record(trial.planned, trial.done, trial.started_at)
        except StoreError as err:
            self._storage_failed(trial, err)
            return
        if self.link.watch_storage():
            self.continue_block()

    def record(self, planned: Any, done: Any, started_at: str) -> int:
        """Store a finished trial, then send its markers (they carry its id)."""
        trial_id = self.engine.record_trial(planned, done, started_at)
        self.link.storage.committed(UnsavedTrial(planned, done, started_at))
        self.timeline.trial_stored(trial_id, planned, done)
        return trial_id

    def storage_lost(self) -> None:
        """The store's files were lost (the watchdog): stop recording if a block runs."""
        if self.lanes or self.engine.status == SessionStatus.RUNNING:
            self._stop_recording()

    def _storage_failed(self, trial: UnsavedTrial, err: StoreError) -> None:
        """A finished trial could not be stored: stop recording (the module docstring)."""
        why = self.link.storage.keep(trial, err)
        self._stop_recording()
        self._event("storage_failed", {"block_ordinal": trial.planned.block_ordinal,
                                       "trial_ordinal": trial.planned.ordinal,
                                       "error": why})
        print(f"station: RECORDING STOPPED: {why}", file=sys.stderr)

    def _stop_recording(self) -> None:
        """Pause the block: no next trial is armed (the running one has ended)."""
        self.paused = True
        self.unarm_lanes()
        if self.loop is not None:
            self.loop.post(LoopCommand.DISARM)
        self._record_storage_pause()

    def _record_storage_pause(self) -> None:
        try:
            if self.engine.status == SessionStatus.RUNNING:
                self.engine.pause(PauseReason.STORAGE_FAILED)
                self.pause_reason = PauseReason.STORAGE_FAILED
        except StationError:
            pass  # the store cannot record the pause either; the message says it all

    def store_unsaved(self) -> bool:
        """Try to store the unsaved trials in order; True when none is left (then the block
        is ready to be continued)."""
        if not self.link.storage.reopen_if_lost(self._event):
            return False
        if not self.unsaved.store_all(self.record):
            return False
        self._record_storage_pause()  # the pause could not be recorded: now
        self._event("storage_recovered", {})
        for lane in self.lanes:
            lane.pending = self.engine.pending_trials(self.store.get_block(lane.block_id))
        self.note.set("storage works again: every finished trial is stored; press Continue "
                      "to go on with the block" if self.paused else
                      "storage works again: the database is reopened and everything is stored",
                      "block")
        return True

    # -- the fit ------------------------------------------------------------------------------
    def maybe_fit(self) -> None:
        """Fit when the robot blocks are next and every answer is in; with too few
        successful trials the session stays in the break (the view's ``fit_shortfall``:
        the console offers to repeat the individual block)."""
        e = self.engine
        if e.status in (SessionStatus.BREAK, SessionStatus.FITTING) and \
                e.tlx_missing() is None and e.needs_fit() and e.fit_shortfall() is None and \
                (self.fit_view is None or self.fit_view.accepted is not None):
            fit_id, _ = e.fit()
            self.fit_view = fit_view_of(self.store, e, self.store.get_fit(fit_id))

    def accept_fit(self, command: AcceptFit) -> None:
        e = self.engine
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
            self.note.set(f"fit {self.fit_view.fit_id} accepted: the robot blocks use it; "
                          "start the next block when the participant is ready", "fit")
            return
        self.fit_view = None
        self.maybe_fit()  # refit (or repeat the individual block, or abort)
        self.note.set("fit rejected; " + (f"fit {self.fit_view.fit_id} is the refit"
                      if self.fit_view is not None else "no refit is possible"), "fit")

    def repeat_individual_block(self, _command: RepeatIndividualBlock) -> None:
        if self.fit_view is not None and self.fit_view.accepted:
            raise StationError(f"fit {self.fit_view.fit_id} is accepted: the robot blocks "
                               "need no repeat of the individual block")
        block = self.engine.repeat_individual_block()
        self.fit_view = None  # an undecided fit is replaced by one over more trials
        self.note.set(f"block {block.ordinal + 1} repeats the individual block "
                      f"({block.n_trials_planned} new trials); start it when the "
                      "participant is ready", "block")


def open_live(link: StationLink, engine: SessionEngine,
              sources: tuple[InputSource, ...]) -> LiveSession:
    """A new live session of ``engine`` with its loop running (Create, Resume)."""
    live = LiveSession(link, engine, sources)
    live.start()
    return live

