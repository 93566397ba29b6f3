"""The live station controller: one session engine, the live loop, and a worker thread.

UI-independent: the browser app (``station.ui.app``) posts commands and reads
:attr:`StationController.view`; tests can drive it the same way without a browser.

Threads: UI callbacks call :meth:`post`, which only queues. One worker thread runs every
command in order and is the only user of the session engine and the store; finished trials
come from the loop thread into the same queue, so storage never happens on the loop's hot
path and the engine is never used from two threads. :attr:`view` is a dict replaced
atomically after every command (readers never see a half-made view).

Storage failures (disk full, database read-only, I/O error): when a finished trial cannot
be stored, the station stops recording instead of running on silently. The block is paused
(no next trial is armed; the running trial has already ended), the finished trial is kept
in memory (:attr:`StationController.unsaved`) and :attr:`view` ``["message"]`` says what
failed and what to do; ``view["storage"]`` has the details. The worker retries the unsaved
trials every :data:`STORAGE_RETRY_S` seconds (and on the ``retry_storage`` command); once
they are stored the message says so and the operator continues the block with Continue.
Continue is refused while trials are unsaved. Events that cannot be written to the store
go to stderr. Any failure inside the worker's own bookkeeping (timers, the view) is caught,
so the worker thread never dies with the station still looking alive.
"""

from __future__ import annotations

import io
import queue
import secrets
import sys
import threading
import time
import traceback

import numpy as np

from station.errors import StationError, StoreError
from station.loop.live import BrowserDragInput
from station.loop.process import LoopProcess
from station.model.oa import OAParams, rollout
from station.model.participant import draw_population
from station.session.engine import ROBOT_KINDS, SessionEngine, observed_trials
from station.store.errors import DuplicateTrialError, translate_sqlite_errors

INPUT_SOURCES = {"browser": "browser drag", "device": "external device (UDP)",
                 "simulated": "simulated participant (demo)"}
_PSEUDONYM_ALPHABET = "ABCDEFGHJKLMNPQRSTUVWXYZ23456789"
STORAGE_RETRY_S = 5.0
"""How often the worker retries storing trials kept in memory after a storage failure [s]."""


def new_pseudonym() -> str:
    """A random participant code like ``P-7KQ2M`` (no names, nothing identifying)."""
    return "P-" + "".join(secrets.choice(_PSEUDONYM_ALPHABET) for _ in range(5))


class StationController:
    """Runs sessions for one station database (see module docstring)."""

    def __init__(self, store, default_protocol, *, protocols: dict | None = None,
                 clock=time.monotonic, udp_host: str = "127.0.0.1", udp_port: int = 9870):
        self.store = store
        self.default_protocol = default_protocol
        self.protocols = dict(protocols or {default_protocol.name: default_protocol})
        self.clock = clock
        self.queue: queue.Queue = queue.Queue()
        self.engine: SessionEngine | None = None
        self.loop: LoopProcess | None = None
        self.drag = BrowserDragInput()
        self.input_source = "browser"
        self.udp_host, self.udp_port = udp_host, udp_port
        self.device = None  # DeviceProxy of the loop process when the input is a UDP device
        self.pending: list = []
        self.paused = False
        self.break_ends_at: float | None = None
        self.ratings: dict | None = None
        self.pair_order: list | None = None
        self.fit_view: dict | None = None
        self.message = ""
        self.last_trial: dict | None = None
        self.interrupted: list[dict] = []
        #: finished trials that could not be stored yet: (planned, FinishedTrial, started_at)
        self.unsaved: list[tuple] = []
        self.storage_error: str | None = None
        self._storage_retry_at: float | None = None
        self.view: dict = {}
        self.version = 0
        self.stopped = threading.Event()
        self._worker = threading.Thread(target=self._work, name="station-worker", daemon=True)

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
            found += [(r[0], "before consent") for r in self.store.connection.execute(
                "SELECT id FROM sessions WHERE status = 'registered'").fetchall()]
            for session_id, when in found:
                self._interrupt_found(session_id, when)
            self._refresh_interrupted()
        self._publish()
        self._worker.start()

    def _interrupt_found(self, session_id: int, when: str) -> None:
        try:
            engine = SessionEngine.load(self.store, session_id)
        except (StationError, ValueError) as err:  # e.g. tomllib's error on a damaged text
            if self.store.get_session(session_id)["status"] != "interrupted":
                with self.store.atomic():
                    self.store.set_session_status(session_id, "interrupted")
                    self.store.log_event(session_id, "session_interrupted",
                                         {"reason": "found unfinished at start-up; its stored "
                                          f"protocol cannot be read: {err}"})
            return
        if engine.status != "interrupted":
            engine.mark_interrupted(
                "station stopped before consent (found at start-up)" if when == "before consent"
                else f"station stopped while the session was {engine.status} (found at start-up)")

    def post(self, command: str, **kwargs) -> None:
        """Queue a command (from any thread). See the ``_do_*`` methods for the commands."""
        self.queue.put((command, kwargs))

    def stop(self, timeout: float = 10.0) -> None:
        self.post("shutdown")
        self._worker.join(timeout)

    def wait_idle(self, timeout: float = 10.0) -> None:
        """Block until every command posted so far has run (tests)."""
        done = threading.Event()
        self.post("_mark", event=done)
        if not done.wait(timeout):
            raise TimeoutError("the station worker did not catch up")

    # -- the worker -----------------------------------------------------------------------
    def _work(self) -> None:
        while True:
            try:
                command, kwargs = self.queue.get(timeout=0.1)
            except queue.Empty:
                self._tick()
                continue
            if command == "shutdown":
                self._shutdown()
                return
            try:
                getattr(self, f"_do_{command.lstrip('_')}")(**kwargs)
                if command not in ("mark",):
                    self.message = "" if command in ("create", "resume") else self.message
            except StationError as err:
                self.message = str(err)
                self._event("operator_error", {"command": command, "message": str(err)})
            except Exception as err:  # keep the station alive; the audit trail says what broke
                self.message = f"internal error in {command}: {err}"
                self._event("internal_error", {"command": command,
                                               "traceback": traceback.format_exc(limit=5)})
            self._tick()
            self._publish()

    def _tick(self) -> None:
        """Timers: the break countdown ends on its own; unsaved trials are retried.

        Never raises: a failure here must not end the worker thread.
        """
        try:
            if self.break_ends_at is not None and self.clock() >= self.break_ends_at:
                self.break_ends_at = None
                self._event("break_ended", {})
                self._publish()
            if self.unsaved and self._storage_retry_at is not None and \
                    self.clock() >= self._storage_retry_at:
                self._retry_unsaved()
                self._publish()
        except Exception as err:  # noqa: BLE001 - the worker must survive
            self._internal_error("timer", err)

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
    def _do_mark(self, event) -> None:
        event.set()

    def _do_client_disconnected(self, client_id: int, role: str) -> None:
        """A participant browser that drives the point went away mid-block: pause (the
        running trial ends aborted and is repeated later). An operator browser closing
        changes nothing: the session goes on and a reconnecting operator logs in again."""
        self._event("client_disconnected", {"client_id": client_id, "role": role})
        e = self.engine
        if role == "participant" and self.input_source == "browser" and e is not None and \
                e.status == "running":
            self._do_pause()
            self.message = ("the participant's browser disconnected: the block is paused and "
                            "the running trial will be repeated; press Continue when ready")

    def _do_log(self, kind: str, detail: dict) -> None:
        self._event(kind, detail)

    def _do_create(self, code: str, protocol: str | None = None, input_source: str = "browser",
                   seed: int | None = None) -> None:
        self._require_saved()
        if self.engine is not None and self.engine.status not in ("completed", "declined",
                                                                  "aborted"):
            raise StationError(f"session {self.engine.session_id} is still {self.engine.status}; "
                               "finish or abort it first")
        if input_source not in INPUT_SOURCES:
            raise StationError(f"unknown input source {input_source!r}; valid: "
                               f"{', '.join(INPUT_SOURCES)}")
        code = (code or "").strip() or new_pseudonym()
        loaded = self.protocols.get(protocol or self.default_protocol.name)
        if loaded is None:
            raise StationError(f"unknown protocol {protocol!r}; valid: {', '.join(self.protocols)}")
        seed = secrets.randbits(31) if seed is None else seed
        self.engine = SessionEngine.create(self.store, loaded, code, seed,
                                           input_source=input_source,
                                           synthetic=input_source == "simulated")
        self._adopt(input_source)

    def _do_resume(self, session_id: int, input_source: str | None = None) -> None:
        self._require_saved()
        if self.engine is not None and self.engine.status not in ("completed", "declined",
                                                                  "aborted"):
            raise StationError(f"session {self.engine.session_id} is still {self.engine.status}")
        engine = SessionEngine.load(self.store, int(session_id))
        finished = engine.resume()
        self.engine = engine
        row = self.store.get_session(engine.session_id)
        self._adopt(input_source or row["input_source"])
        self.message = f"resumed session {engine.session_id}; finished trials per block: {finished}"
        self._refresh_interrupted()

    def _adopt(self, input_source: str) -> None:
        """Set up the loop and the inputs for the current engine."""
        p = self.engine.protocol
        self.input_source = input_source
        if self.loop is not None:
            self.loop.stop()
            self.loop = None  # never post to a stopped loop (its commands would be lost)
        start = tuple(p.task.start_m)
        if input_source == "simulated":
            spec = ("simulated", draw_population(1, self.engine.seed)[0], self.engine.seed)
        elif input_source == "device":
            spec = ("device", self.udp_host, self.udp_port)
        else:
            spec = ("browser",)
        # the loop runs in its own process (station.loop.process: no GIL shared with the UI)
        try:
            self.loop = LoopProcess(p.loop.rate_hz, p.plant.mass_kg, p.plant.damping_n_s_per_m,
                                    spec, on_trial=lambda done: self.post("trial_done", done=done),
                                    record_every=p.loop.rate_hz // p.loop.recording_rate_hz,
                                    start_xy=start)
        except (RuntimeError, OSError) as err:  # e.g. the UDP device port is in use
            raise StationError(f"the control loop could not start ({err}); abort session "
                               f"{self.engine.session_id} and create a new one once the cause "
                               "is fixed (or resume it later)") from None
        self.drag = self.loop.drag
        self.device = self.loop.device
        self._event("loop_started", {"rate_hz": p.loop.rate_hz, "input_source": input_source,
                                     "scheduling": self.loop.scheduling})
        if self.device is not None:
            self._event("device_listening", {"host": self.udp_host, "port": self.device.port})
        self.pending, self.paused, self.break_ends_at = [], False, None
        self.ratings = self.pair_order = self.fit_view = None
        self.last_trial = None
        if self.engine.status == "break":
            self._after_block()

    def _require_saved(self) -> None:
        if self.unsaved:
            raise StationError(f"{len(self.unsaved)} finished trial(s) of the current session "
                               "are not stored yet; fix the storage first")

    def _require_engine(self) -> SessionEngine:
        if self.engine is None:
            raise StationError("no session: create or resume one first")
        return self.engine

    def _do_consent(self, agreed: bool) -> None:
        e = self._require_engine()
        e.consent(bool(agreed))

    def _do_start_block(self) -> None:
        e = self._require_engine()
        e.start_block()
        self.break_ends_at = None
        self.paused = False
        self._continue_block()

    def _continue_block(self) -> None:
        """Arm the next pending trial of the current block, or end the block when it has
        none left. The latter also covers a block whose last trial was stored just before
        the station stopped (the block was never marked completed): resuming it ends it."""
        e = self.engine
        block = e.current_block()
        self.pending = e.pending_trials(block) if block is not None else []
        if self.paused:
            return
        if self.pending:
            self._arm_next()
        elif e.status == "running":
            e.finish_block()
            self._after_block()

    def _arm_next(self) -> None:
        e = self.engine
        if self.paused or not self.pending:
            return
        if self.loop is None:
            raise StationError("the control loop is not running (it failed to start); abort "
                               "the session and create a new one")
        setup = e.trial_setup(self.pending[0])
        self.loop.post("arm", setup)
        self.current_setup = setup

    def _do_trial_done(self, done) -> None:
        e = self.engine
        planned = done.setup.tag
        started_at = self.store.now()
        self.last_trial = {"ordinal": planned.ordinal, "outcome": done.outcome,
                           "movement_time_s": done.movement_time_s,
                           "missed_deadlines": done.missed_deadlines}
        if self.unsaved:  # storage is already failing: keep the order of the trials
            self.unsaved.append((planned, done, started_at))
            self._retry_unsaved()
            return
        try:
            e.record_trial(planned, done, started_at)
        except StoreError as err:
            self._storage_failed(planned, done, started_at, err)
            return
        self._continue_block()

    # -- storage failures -------------------------------------------------------------------
    def _storage_failed(self, planned, done, started_at, err: StoreError) -> None:
        """A finished trial could not be stored: stop recording (see the module docstring)."""
        self.unsaved.append((planned, done, started_at))
        self.storage_error = str(err)
        self.paused = True
        self._storage_retry_at = self.clock() + STORAGE_RETRY_S
        if self.loop is not None:
            self.loop.post("disarm")
        e = self.engine
        try:
            if e.status == "running":
                e.pause("storage")
        except StationError:
            pass  # the store cannot record the pause either; the message says it all
        self._event("storage_failed", {"block_ordinal": planned.block_ordinal,
                                       "trial_ordinal": planned.ordinal, "error": str(err)})
        print(f"station: RECORDING STOPPED: {err}", file=sys.stderr)

    def _storage_message(self) -> str:
        n = len(self.unsaved)
        return (f"RECORDING STOPPED: {n} finished trial{'s' if n != 1 else ''} could not be "
                f"stored ({self.storage_error}). The block is paused and the data are kept in "
                f"memory; fix the disk or the database (free space, permissions), the station "
                f"retries every {STORAGE_RETRY_S:.0f} s; do not shut the station down.")

    def _retry_unsaved(self) -> bool:
        """Try to store the unsaved trials in order; True when none is left."""
        e = self.engine
        while self.unsaved:
            planned, done, started_at = self.unsaved[0]
            try:
                e.record_trial(planned, done, started_at)
            except DuplicateTrialError:
                pass  # an earlier attempt did commit (the error came after COMMIT)
            except StoreError as err:
                self.storage_error = str(err)
                self._storage_retry_at = self.clock() + STORAGE_RETRY_S
                return False
            self.unsaved.pop(0)
        self.storage_error = None
        self._storage_retry_at = None
        try:
            if e.status == "running":  # the pause itself could not be recorded: record it now
                e.pause("storage")
        except StationError:
            pass
        self._event("storage_recovered", {})
        block = e.current_block()
        self.pending = e.pending_trials(block) if block is not None else []
        self.message = ("storage works again: every finished trial is stored; press Continue "
                        "to go on with the block")
        return True

    def _do_retry_storage(self) -> None:
        """Operator command: retry storing the trials kept in memory now."""
        if not self.unsaved:
            raise StationError("no unsaved trials: recording works")
        if not self._retry_unsaved():
            raise StationError(f"storing still fails: {self.storage_error}")

    def _after_block(self) -> None:
        e = self.engine
        if e.status == "break":
            self.break_ends_at = self.clock() + e.protocol.break_.duration_s
            self.ratings = None
            self.pair_order = None
            if e.tlx_missing() is not None and e.pairs_needed():
                from station.tlx import presentation_order

                self.pair_order = presentation_order(np.random.default_rng([e.seed, 15]))
        self._maybe_fit()

    def _do_pause(self) -> None:
        e = self._require_engine()
        e.pause("operator")
        self.paused = True
        if self.loop is not None:
            self.loop.post("abort")  # the running trial ends 'aborted' and is repeated later

    def _do_unpause(self) -> None:
        e = self._require_engine()
        if self.unsaved:
            raise StationError(f"recording is stopped: {len(self.unsaved)} finished trial(s) "
                               f"are not stored yet ({self.storage_error})")
        e.unpause()
        self.paused = False
        self._continue_block()

    def _do_abort(self, reason: str = "operator") -> None:
        e = self._require_engine()
        self.paused = True
        self.pending = []
        if self.loop is not None:
            self.loop.post("abort")
        e.abort(reason)
        self.break_ends_at = None

    def _do_extend_break(self, seconds: float = 60.0) -> None:
        if self.break_ends_at is None:
            raise StationError("no break is running")
        self.break_ends_at += seconds
        self._event("break_extended", {"seconds": seconds})

    def _do_skip_break(self) -> None:
        if self.break_ends_at is None:
            raise StationError("no break is running")
        self.break_ends_at = None
        self._event("break_skipped", {})

    def _do_tlx_ratings(self, ratings: dict) -> None:
        e = self._require_engine()
        if e.tlx_missing() is None:
            raise StationError("no NASA-TLX is due")
        from station.tlx import parse_ratings

        clean = parse_ratings(ratings, step=e.protocol.tlx.step)
        if e.pairs_needed():
            self.ratings = clean  # the pairwise comparisons come next
            return
        e.submit_tlx(clean)
        self._maybe_fit()

    def _do_tlx_pairs(self, choices: list) -> None:
        e = self._require_engine()
        if self.ratings is None:
            raise StationError("the ratings come before the pairwise comparisons")
        try:  # the browser sends lists; the engine stores (scale_a, scale_b, chosen) tuples
            items = [tuple(c) for c in choices]
        except TypeError:
            raise StationError("the pairwise comparisons must be a list of (scale_a, scale_b, "
                               "chosen)") from None
        e.submit_tlx(self.ratings, items)
        self.ratings = None
        self._maybe_fit()

    def _maybe_fit(self) -> None:
        e = self.engine
        if e.status == "break" and e.tlx_missing() is None and e.needs_fit() and \
                self.fit_view is None:
            fit_id, res = e.fit()
            self.fit_view = {"fit_id": fit_id, "rmse_m": res.rmse_m, "n_trials": res.n_trials,
                             "params": res.params.to_dict(), "fit_seconds": res.fit_seconds,
                             "png": fit_overlay_png(e, res.params)}

    def _do_accept_fit(self, accepted: bool = True) -> None:
        e = self._require_engine()
        if self.fit_view is None:
            raise StationError("there is no fit to decide on")
        e.accept_fit(self.fit_view["fit_id"], bool(accepted))
        if not accepted:
            self.fit_view = None
            self._maybe_fit()  # refit (the operator may also abort the session)

    def _shutdown(self) -> None:
        if self.unsaved and not self._retry_unsaved():
            print(f"station: {len(self.unsaved)} finished trial(s) could not be stored and are "
                  f"lost: {self.storage_error}", file=sys.stderr)
        if self.loop is not None:
            try:
                self.loop.post("abort")
                time.sleep(0.01)
                self.loop.stop()
            except Exception:  # noqa: BLE001 - shutting down regardless
                pass
        try:
            if self.engine is not None and self.engine.status in ("running", "paused", "break",
                                                                  "fitting", "consented"):
                self.engine.mark_interrupted("station shut down by the operator")
        except StationError as err:  # the next start-up marks it interrupted instead
            print(f"station: could not mark the session interrupted: {err}", file=sys.stderr)
        finally:  # the device socket lives in the loop process, closed with it
            self.stopped.set()

    # -- the view -------------------------------------------------------------------------
    def _refresh_interrupted(self) -> None:
        out = []
        for row in self.store.connection.execute(
                "SELECT s.id, p.code, s.protocol_name, s.started_at FROM sessions s JOIN "
                "participants p ON p.id = s.participant_id WHERE s.status = 'interrupted' "
                "ORDER BY s.id").fetchall():
            done = [len(self.store.finished_trial_ordinals(b["id"]))
                    for b in self.store.blocks_of(row[0])]
            out.append({"session_id": row[0], "code": row[1], "protocol": row[2],
                        "started_at": row[3], "finished_trials": done})
        self.interrupted = out

    def participant_screen(self) -> str:
        """What the participant's browser should show now."""
        e = self.engine
        if e is None:
            return "waiting"
        status = e.status
        if status == "registered":
            return "consent"
        if status in ("completed", "declined", "aborted"):
            return "thanks"
        if status == "running":
            return "task"
        if status in ("break", "fitting"):
            if e.tlx_missing() is not None:
                return "pairs" if self.ratings is not None else "tlx"
            return "break" if self.break_ends_at is not None else "waiting"
        return "waiting"

    def _publish(self) -> None:
        """Replace :attr:`view`; a failure (e.g. the database became unreadable) keeps the
        last view with the error as its message instead of ending the worker."""
        try:
            self._build_view()
        except Exception as err:  # noqa: BLE001 - the worker must survive
            self._internal_error("the status view", err)
            self.version += 1
            self.view = {**self.view, "version": self.version, "message": self.message}

    def _build_view(self) -> None:
        e = self.engine
        message = self.message
        if self.unsaved:
            message = self._storage_message() + (f" | {message}" if message else "")
        view: dict = {"version": self.version + 1, "message": message,
                      "storage": {"ok": not self.unsaved, "unsaved_trials": len(self.unsaved),
                                  "error": self.storage_error},
                      "device": self.device.status() if self.device is not None and
                      self.input_source == "device" else None,
                      "interrupted": self.interrupted, "input_source": self.input_source,
                      "loop_scheduling": getattr(self.loop, "scheduling", None),
                      "screen": self.participant_screen(), "session": None}
        if e is not None:
            row = self.store.get_session(e.session_id)
            blocks = e.blocks()
            current = e.current_block()
            outcomes = {}
            if current is not None:
                for t in self.store.trials_of(current["id"]):
                    outcomes[t["outcome"]] = outcomes.get(t["outcome"], 0) + 1
            setup = getattr(self, "current_setup", None)
            planned = setup.tag if setup is not None else None
            view["session"] = {
                "id": e.session_id, "code": self.store.get_participant(e.participant_id)["code"],
                "protocol": e.protocol_name, "status": row["status"],
                "block_order": list(row["block_order"]), "consent_text": e.protocol.consent.text,
                "blocks": [{"ordinal": b["ordinal"], "kind": b["kind"], "status": b["status"],
                            "planned": b["n_trials_planned"]} for b in blocks],
                "current_block": None if current is None else {
                    "ordinal": current["ordinal"], "kind": current["kind"],
                    "n_total": len(e.trial_queue(current)),
                    "n_done": sum(outcomes.values()), "outcomes": outcomes,
                    "show_partner_plan": bool(current["show_partner_plan"])},
                "trial": None if planned is None else {
                    "ordinal": planned.ordinal, "distance_m": planned.condition.distance_m,
                    "width_m": planned.condition.width_m,
                    "index_of_difficulty": planned.condition.index_of_difficulty},
                "setup": setup,
                "plan_path": self._plan_path(setup, current),
                "tlx_due": e.tlx_missing() is not None, "pairs": self.pair_order,
                "ratings_given": self.ratings is not None,
                "break_left_s": None if self.break_ends_at is None else
                max(0.0, self.break_ends_at - self.clock()),
                "fit": self.fit_view, "last_trial": self.last_trial, "paused": self.paused,
            }
        self.version += 1
        self.view = view

    def _plan_path(self, setup, current) -> list | None:
        """The robot's planned path for the trial (block option show_partner_plan)."""
        if setup is None or current is None or not current["show_partner_plan"] or \
                setup.partner_params is None:
            return None
        key = (id(setup),)
        if getattr(self, "_plan_key", None) != key:
            _, xs, ys, _, _ = rollout(setup.partner_params, setup.geom, 2.5,
                                      point_radius_m=setup.rules.point_radius_m)
            self._plan_key, self._plan_cache = key, list(zip(xs[::20], ys[::20]))
        return self._plan_cache

    def break_left_s(self) -> float | None:
        return None if self.break_ends_at is None else max(0.0, self.break_ends_at - self.clock())


def fit_overlay_png(engine: SessionEngine, params: OAParams) -> bytes:
    """Measured paths of the individual block vs the fitted model's paths (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    block = next(b for b in engine.blocks() if b["kind"] == "individual")
    trials = observed_trials(engine.store, block["id"])
    fig, ax = plt.subplots(figsize=(6, 4.2), dpi=90)
    seen = set()
    for tr in trials:
        ax.plot(100 * tr.x, 100 * tr.y, color="0.6", lw=0.7, alpha=0.6,
                label="measured" if not seen else None)
        seen.add("m")
        key = (round(tr.geom.target_distance_m, 4), round(tr.geom.target_width_m, 4))
        if key in seen:
            continue
        seen.add(key)
        _, xs, ys, _, _ = rollout(params, tr.geom, 2.5)
        ax.plot(100 * np.array(xs), 100 * np.array(ys), color="tab:red", lw=1.4,
                label="fitted model" if len(seen) == 2 else None)
        g = tr.geom
        ax.plot([100 * g.obstacle_ax, 100 * g.obstacle_bx], [100 * g.obstacle_ay,
                100 * g.obstacle_by], color="k", lw=2)
    ax.set_aspect("equal")
    ax.set_xlabel("x [cm]")
    ax.set_ylabel("y [cm]")
    ax.set_title(f"Individual block: {len(trials)} successful trials vs fitted OA model")
    ax.legend(loc="lower right", fontsize=8)
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()
