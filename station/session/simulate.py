"""``station simulate``: complete sessions with simulated participants, as fast as possible.

Each session runs through the real :class:`~station.session.engine.SessionEngine` and
:class:`~station.loop.core.StationCore` (the same code the browser station uses), with the
simulated participant as the only input: consent, every block, breaks skipped in simulated
time, TLX ratings and pairwise choices from the simulated participant, the fit after the
individual block (accepted automatically; the acceptance is logged). Participants, sessions
and the data are marked synthetic.

Human dyad protocols (two participants per session): participants 1 and 2 form the first
pair, 3 and 4 the second, and so on (``--participants`` must be even). Both consent, each
does the individual block alone, and in the dyad block both act on the point,
F = F_h1 + F_h2, each with the share of the commanded force its strength gives it
(``effort_share`` = s_i / (s_1 + s_2), :func:`~station.model.participant.dyad_effort_shares`).
Under ``individual_mode = "simultaneous"`` the two individual blocks are one group
(:meth:`~station.session.engine.SessionEngine.block_group`): started together and finished
together, but offline their trials are simulated one block after the other (first the
first participant's, then the second's); the two people do not interact in them, so the
trials are those of ``"in_turn"``. Each participant fills in the NASA-TLX forms due from
them (:meth:`~station.session.engine.SessionEngine.tlx_due`), with comparisons of their own.

Determinism: participant k of seed S is ``draw_population(k, S)[k-1]`` with code
``SIM-S-kkk``; every trial re-seeds the participant's noise from (session seed, block,
trial ordinal) and starts with the point at rest at the start. The same seed therefore gives
the same database content apart from wall-clock timestamps, and a resumed session produces
the trials an uninterrupted run would have.

Real time (``--realtime``, implied by ``--lsl``): every trial's steps run on the loop's
deadlines (:class:`RealtimeTrialRunner`), each recorded sample is stamped with the station
clock of its step like in the live loop, and clock readings and ``onset_clock_s`` are
stored; with ``--lsl`` the samples and the session's markers go to LSL outlets (a lab
tests its LabRecorder setup without a participant). Breaks and the fit still take no
time. The samples and trials are those of a run without real time apart from the clocks
(``samples.clock_s``, ``trials.onset_clock_s``, the wall times) and the deadlines the
pacing missed (``trials.missed_deadlines``).
"""

from __future__ import annotations

import json
import sys
import time
from array import array
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from station.errors import SessionError, StationError
from station.loop.core import FinishedTrial, StationCore
from station.model.participant import (ParticipantTraits, SimulatedParticipant, draw_population,
                                       dyad_effort_shares)
from station.model.plant import PointMass
from station.protocol.plan import session_trial_count
from station.session.engine import PlannedTrial, SessionEngine
from station.store.rows import Block
from station.vocabulary import (ENDED_SESSION_STATUSES, ROBOT_KINDS, BlockStatus, InputSource,
                                SessionPurpose, SessionStatus)

if TYPE_CHECKING:  # (imported where they are used: only a real-time run needs a timeline)
    import argparse

    from station.session.timeline import SessionTimeline
    from station.store.db import Store

#: ``on_samples(samples, stamps)`` of :class:`RealtimeTrialRunner`: recorded samples
#: (SAMPLE_COLUMNS order) and their station-clock times [s]
SampleSink = Callable[[Sequence[Any], Sequence[float]], object]
#: ``on_trial(done)``: called after each finished trial
TrialSink = Callable[[FinishedTrial], object]


#: names the simulated person's model in synthetic_truth.generator
GENERATOR = ("station.model.participant/3 (impedance around the plan, side choice, delayed "
             "correction, strength in a dyad)")


def participant_code(seed: int, k: int) -> str:
    return f"SIM-{seed}-{k:03d}"


def session_seed(seed: int, k: int) -> int:
    return int(np.random.SeedSequence([seed, k]).generate_state(1, np.uint32)[0])


def traits_for(code: str) -> ParticipantTraits:
    """The traits behind a simulated participant code SIM-<seed>-<k>."""
    try:
        _, seed_text, k_text = code.split("-")
        seed, k = int(seed_text), int(k_text)
    except ValueError as err:
        raise SessionError(f"{code!r} is not a simulated participant code") from err
    return draw_population(k, seed)[k - 1]


class RealtimeTrialRunner:
    """Runs a core's trial on real deadlines of ``dt`` and stamps each recorded sample with
    the station clock (``time.monotonic()``) of its step; ``on_samples(samples, stamps)``
    gets them in chunks of ``chunk`` samples (and the rest at the trial's end), in order.

    Like the live loop's runner, a deadline missed by more than a period is not caught up:
    the schedule restarts from now."""

    def __init__(self, dt: float, on_samples: SampleSink | None = None, chunk: int = 100,
                 spin_s: float = 0.0003) -> None:
        self.dt, self.on_samples, self.chunk, self.spin_s = dt, on_samples, chunk, spin_s

    def run(self, core: StationCore) -> FinishedTrial:
        clock, sleep, dt, spin = time.monotonic, time.sleep, self.dt, self.spin_s
        stamps, sent = array("d"), 0
        listed: list[Any] | None = None
        deadline = clock()
        while True:
            now = clock()
            while now < deadline:
                if deadline - now > spin:
                    sleep(deadline - now - spin)
                now = clock()
            if now - deadline > dt:  # missed: counted, no burst of catch-up steps
                core.note_missed_deadlines(int((now - deadline) / dt))
                deadline = now
            done = core.step()
            samples = core.samples if done is None else done.samples
            if samples is not listed:
                if done is not None:  # cannot happen: a trial ends in a step of its own list
                    raise RuntimeError("a trial ended with samples of another list")
                listed, stamps, sent = samples, array("d"), 0
            while len(stamps) < len(samples):
                stamps.append(now)
            if self.on_samples is not None and (done is not None or
                                                len(samples) - sent >= self.chunk):
                if len(samples) > sent:
                    self.on_samples(samples[sent:], stamps[sent:])
                sent = len(samples)
            if done is not None:
                done.clock_s = list(stamps)
                return done
            deadline += dt


def run_session(engine: SessionEngine, traits: ParticipantTraits,
                on_trial: TrialSink | None = None,
                second_traits: ParticipantTraits | None = None, *,
                realtime: RealtimeTrialRunner | None = None,
                timeline: SessionTimeline | None = None,
                batch: bool = False, samples: bool = True,
                fit_intervals: bool = True) -> None:
    """Drive an engine to the end with a simulated participant, or two in a dyad session
    (``second_traits``); resumes where it is. With ``realtime`` the trials run on real
    deadlines; ``timeline`` (a :class:`~station.session.timeline.SessionTimeline`) gets the
    session's moments (clock readings, LSL markers).

    ``batch``: each block's trials run together in the batch kernel
    (:mod:`station.loop.batch`; the same trials as the scalar core). ``samples=False``
    (batch only): outcomes only, for ``station power``: no samples of the robot blocks,
    of an individual block only what the fit reads (the reach and dwell samples of its
    successful trials); a dyad block keeps its samples (the work shares read them).
    ``fit_intervals=False``: the fit skips its bootstrap (the robot's parameters are the
    same; only the fit's stored intervals are narrower sandwich ones)."""
    if batch and realtime is not None:
        raise SessionError("the batch engine has no real-time mode")
    if timeline is not None:
        timeline.session_start(engine.session_id)
    people = {engine.participant_id: traits}
    if engine.second_participant_id is not None:
        if second_traits is None:
            raise SessionError(f"session {engine.session_id} has two participants: the "
                               "second one's traits are needed")
        people[engine.second_participant_id] = second_traits
    status = engine.status
    if status == SessionStatus.REGISTERED:
        engine.consent(traits.consents,
                       None if second_traits is None else second_traits.consents)
        if engine.status == SessionStatus.DECLINED:
            if timeline is not None:
                timeline.session_end(engine.status)
            return
    # the first participant keeps the one-participant stream of pairwise choices
    pair_rngs = {pid: np.random.default_rng([engine.seed, 15] + ([j] if j else []))
                 for j, pid in enumerate(engine.participant_ids)}
    while True:
        status = engine.status
        if status in ENDED_SESSION_STATUSES:
            if timeline is not None:
                timeline.session_end(status)
            return
        due = engine.tlx_due() if status == SessionStatus.BREAK else []
        if due:
            block, pid = due[0]
            j = engine.participant_ids.index(pid)
            # the first participant keeps the one-participant seed (same ratings as before)
            sp = SimulatedParticipant(people[pid], seed=engine.seed * 7 + block.ordinal
                                      + 104_729 * j)
            trials = engine.store.trials_of(block.id)
            collisions = sum(t.outcome == "collision" for t in trials)
            ratings = sp.tlx_ratings(float(block.leader_coefficient or 0.0), collisions,
                                     len(trials))
            pairs = None
            if engine.pairs_needed(pid):
                from station.tlx import presentation_order

                pairs = [(a, b, sp.choose_pair(a, b))
                         for a, b in presentation_order(pair_rngs[pid])]
            engine.submit_tlx(ratings, pairs, participant_id=pid)
            if timeline is not None:
                timeline.tlx_submitted(block.ordinal)
            continue
        if engine.needs_fit():
            if engine.fit_shortfall() is not None:
                # too few successes for the fit: repeat the individual block, as an
                # operator would (a participant who never succeeds is stopped after 3)
                if sum(b.kind == "individual" for b in engine.blocks()) > 3:
                    raise SessionError(f"session {engine.session_id}: the individual block "
                                       "gave the fit too few successful trials 4 times")
                engine.repeat_individual_block()
                continue
            fit_id, _ = engine.fit(intervals=fit_intervals)
            engine.accept_fit(fit_id, True)
            continue
        first = engine.start_block()
        group = engine.block_group(first)
        for block in group:  # a simultaneous group: offline, one block after the other
            if block.status != BlockStatus.COMPLETED:
                if batch:
                    _run_block_batch(engine, block, people, on_trial, timeline,
                                     samples or block.kind not in ROBOT_KINDS,
                                     fit_only=not samples and block.kind == "individual")
                else:
                    _run_block(engine, block, people, on_trial, realtime, timeline)
        block = group[-1]
        engine.finish_block()
        if timeline is not None and engine.status == SessionStatus.BREAK:
            timeline.break_start(block.ordinal)



def trial_seed(session_seed: int, block_ordinal: int, trial_ordinal: int) -> int:
    """The simulated participant's seed of one trial (the one home of this rule: the scalar
    and the batch engine, and ``station power``'s equivalence jobs, draw from it)."""
    return (session_seed * 1000 + block_ordinal) * 100_000 + trial_ordinal


def _run_block(engine: SessionEngine, block: Block, people: dict[int, ParticipantTraits],
               on_trial: TrialSink | None, realtime: RealtimeTrialRunner | None,
               timeline: SessionTimeline | None) -> None:
    """Simulate and store the pending trials of one running block (``people``: the traits
    of each participant id)."""
    p = engine.protocol
    dt = 1.0 / p.loop.rate_hz
    stride = p.loop.rate_hz // p.loop.recording_rate_hz
    if timeline is not None:
        timeline.block_start(engine.session_id, block)
    drivers = engine.drivers(block)
    shares = dyad_effort_shares([people[pid].strength for pid in drivers])
    setups = [(planned, engine.trial_setup(planned)) for planned in engine.pending_trials(block)]
    shown = bool(block.show_partner_plan)
    with _TrialWriter(engine) as writer:
        for planned, setup in setups:
            seed_k = trial_seed(engine.seed, planned.block_ordinal, planned.ordinal)
            # the first driver keeps the one-participant seed (same data as before)
            # show_partner_plan: the robot's side is on screen (its plan's side)
            side = (setup.partner_params.side if shown and setup.partner_params is not None
                    and setup.leader_coefficient > 0 else None)
            inputs = [SimulatedParticipant(people[pid], seed=seed_k + 7_919 * j,
                                           mass_kg=p.plant.mass_kg,
                                           damping_n_s_per_m=p.plant.damping_n_s_per_m,
                                           effort_share=shares[j],
                                           shown_partner_side=side)
                      for j, pid in enumerate(drivers)]
            plant = PointMass(p.plant.mass_kg, p.plant.damping_n_s_per_m)
            plant.place(setup.geom.start_x, setup.geom.start_y)
            core = StationCore(plant, dt, inputs, record_every=stride)
            core.arm(setup)
            if timeline is not None:
                timeline.trial_armed(planned)
            started_at = engine.store.now()
            wall_start_s = time.time()
            if realtime is not None:
                done = realtime.run(core)
            else:
                step = core.step
                while (finished := step()) is None:
                    pass
                done = finished
            # simulated time runs faster than the clock: the stamps are the real moments
            # the simulation of this trial began and ended
            done.wall_start_s, done.wall_end_s = wall_start_s, time.time()
            if realtime is not None:
                # target onset, not the arming: the hold before it took real time too
                assert done.clock_s is not None  # (realtime.run stamps every sample)
                done.wall_start_s = done.wall_end_s - (time.monotonic() - done.clock_s[0])
                # stored here, not on the writer: the trial's markers must go out before
                # the next trial's (the writer's thread would race this one)
                trial_id = engine.record_trial(planned, done, started_at)
                if timeline is not None:
                    timeline.trial_stored(trial_id, planned, done)
            else:
                writer.put(planned, done, started_at)
            if on_trial is not None:
                on_trial(done)


def _run_block_batch(engine: SessionEngine, block: Block,
                     people: dict[int, ParticipantTraits], on_trial: TrialSink | None,
                     timeline: SessionTimeline | None, keep_samples: bool,
                     fit_only: bool = False) -> None:
    """:func:`_run_block` with the block's pending trials run together in the batch kernel
    (:func:`station.loop.batch.simulate_trials`): the same participants, seeds, shares and
    setups, hence the same trials; the wall-clock stamps are those of the whole batch."""
    from station.loop.batch import TrialJob, simulate_trials

    p = engine.protocol
    dt = 1.0 / p.loop.rate_hz
    stride = p.loop.rate_hz // p.loop.recording_rate_hz
    if timeline is not None:
        timeline.block_start(engine.session_id, block)
    drivers = engine.drivers(block)
    shares = dyad_effort_shares([people[pid].strength for pid in drivers])
    setups = [(planned, engine.trial_setup(planned)) for planned in engine.pending_trials(block)]
    shown = bool(block.show_partner_plan)
    jobs = []
    for planned, setup in setups:
        seed_k = trial_seed(engine.seed, planned.block_ordinal, planned.ordinal)
        side = (setup.partner_params.side if shown and setup.partner_params is not None
                and setup.leader_coefficient > 0 else None)
        jobs.append(TrialJob(setup=setup, traits=tuple(people[pid] for pid in drivers),
                             seeds=tuple(seed_k + 7_919 * j for j in range(len(drivers))),
                             shares=tuple(shares), shown_partner_side=side,
                             mass_kg=p.plant.mass_kg,
                             damping_n_s_per_m=p.plant.damping_n_s_per_m, dt=dt,
                             record_every=stride))
    started_at = engine.store.now()
    wall_start_s = time.time()
    done_all = simulate_trials(jobs, keep_samples=keep_samples, fit_samples_only=fit_only)
    wall_end_s = time.time()
    with _TrialWriter(engine) as writer:
        for (planned, _), done in zip(setups, done_all):
            if timeline is not None:
                timeline.trial_armed(planned)
            done.wall_start_s, done.wall_end_s = wall_start_s, wall_end_s
            writer.put(planned, done, started_at)
            if on_trial is not None:
                on_trial(done)


class _TrialWriter:
    """Stores finished trials on a second thread while the next ones are simulated.

    SQLite releases the GIL while it writes, so storage overlaps the simulation on a
    second core. Trials are written in order, each in its own transaction; leaving the
    ``with`` block waits for all of them and re-raises a storage error.
    """

    def __init__(self, engine: SessionEngine) -> None:
        import queue
        import threading

        self.engine = engine
        # (planned, done, started_at) of each trial; None: no more trials
        self.queue: queue.Queue[tuple[PlannedTrial, FinishedTrial, str] | None] = \
            queue.Queue(maxsize=64)
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, name="trial-writer", daemon=True)

    def __enter__(self) -> _TrialWriter:
        self.thread.start()
        return self

    def put(self, planned: PlannedTrial, done: FinishedTrial, started_at: str) -> None:
        if self.error is not None:
            raise self.error
        self.queue.put((planned, done, started_at))

    def _run(self) -> None:
        while True:
            item = self.queue.get()
            if item is None:
                return
            if self.error is None:
                try:
                    self.engine.record_trial(*item)
                except BaseException as err:  # handed to the simulating thread
                    self.error = err

    def __exit__(self, *exc: object) -> None:
        self.queue.put(None)
        self.thread.join()
        if self.error is not None and exc[0] is None:
            raise self.error


def simulate_command(args: argparse.Namespace) -> int:
    """Entry point of ``station simulate`` (see cli.py for the arguments)."""
    from station.protocol.load import load_protocol
    from station.store.db import Store

    if args.participants is not None and args.participants < 1:
        raise StationError(f"--participants must be >= 1 (got {args.participants})")
    starting = not args.resume or (args.participants is not None and args.seed is not None)
    loaded = load_protocol(args.protocol) if starting else None  # bad protocol: db untouched
    lsl = getattr(args, "lsl", False)
    batch = getattr(args, "engine", "scalar") == "batch"
    if batch and (lsl or getattr(args, "realtime", False)):
        raise StationError("--engine batch has no real-time mode (--realtime, --lsl): use the "
                           "scalar engine for those")
    if lsl:
        from station.loop.lsl import require_pylsl

        require_pylsl()  # no pylsl: one error line, the database untouched
    # one station per database: a running `serve` (or simulation) keeps its sessions
    store = Store.open(args.db, hold_as="simulate")
    outlets = None
    try:
        realtime = timeline = None
        if lsl or getattr(args, "realtime", False):
            from station.session.timeline import SessionTimeline

            if lsl:
                from station.loop.lsl import LslOutlets

                rec_hz = loaded.protocol.loop.recording_rate_hz if loaded else 1000
                outlets = LslOutlets(store.station_id, rate_hz=rec_hz)
                # LabRecorder lists only streams that exist: the session waits for it
                print(f"station: LSL streams {outlets.state_name} and {outlets.markers_name} "
                      "are open; the session starts once both have a consumer (start "
                      "recording them in LabRecorder; Ctrl-C to stop)", file=sys.stderr)
                while not outlets.wait_for_consumers(1.0):
                    pass
            timeline = SessionTimeline(store, outlets)
            dt = 1.0 / (loaded.protocol.loop.rate_hz if loaded else 1000)
            realtime = RealtimeTrialRunner(
                dt, on_samples=outlets.push_samples if outlets is not None else None)
        resumed = _resume_all(store) if args.resume else []
        todo: list[tuple[int, tuple[str, ...]]] = []
        if loaded is not None:  # (starting)
            seed = 0 if args.seed is None else args.seed
            n = 1 if args.participants is None else args.participants
            size = loaded.protocol.participants_per_session
            if n % size:
                raise StationError(f"--participants must be even for {loaded.name!r}, a "
                                   f"protocol for pairs of participants (got {n})")
            # one session per group of `size` participants: (k of its first, its codes)
            groups = [(k, tuple(participant_code(seed, k + j) for j in range(size)))
                      for k in range(1, n + 1, size)]
            taken = [g[1][0] for g in groups if store.participant_by_code(g[1][0]) is not None]
            if taken and not args.resume:
                raise StationError(
                    f"{args.db} already holds simulated participant(s) {', '.join(taken[:3])}; "
                    "use another --seed or --db, or --resume to finish that run")
            todo = [g for g in groups if g[1][0] not in taken]
        if not resumed and not todo:
            print(f"nothing to resume in {args.db}")
            return 0
        total = sum(_pending(e) for e, _ in resumed)
        if todo and loaded is not None:  # (todo: only when starting)
            total += session_trial_count(loaded.protocol) * len(todo)
        bar = _progress(total, args.quiet)
        for e, traits in resumed:
            run_session(e, traits[0], on_trial=lambda _d: bar.update(1),
                        second_traits=traits[1] if len(traits) > 1 else None,
                        realtime=realtime, timeline=timeline, batch=batch)
        if todo and loaded is not None:
            people = draw_population(max(k + len(codes) - 1 for k, codes in todo), seed)
            for k, codes in todo:
                e = SessionEngine.create(store, loaded, codes[0], session_seed(seed, k),
                                         input_source=InputSource.SIMULATED, synthetic=True,
                                         purpose=getattr(args, "purpose", SessionPurpose.STUDY),
                                         second_participant_code=codes[1] if len(codes) > 1
                                         else None)
                for j, pid in enumerate(e.participant_ids):
                    store.record_synthetic_truth(pid, GENERATOR, people[k - 1 + j].truth())
                run_session(e, people[k - 1], on_trial=lambda _d: bar.update(1),
                            second_traits=people[k] if len(codes) > 1 else None,
                            realtime=realtime, timeline=timeline, batch=batch)
        bar.close()
        _summary(store)
    finally:
        if outlets is not None:
            outlets.close()
        store.close()
    return 0


def _resume_all(store: Store) -> list[tuple[SessionEngine, tuple[ParticipantTraits, ...]]]:
    """Mark every unfinished simulated session interrupted and resume it."""
    out = []
    for r in store.unfinished_sessions() + store.sessions_with_status(SessionStatus.REGISTERED):
        if not r.synthetic:
            continue
        e = SessionEngine.load(store, r.id)
        if e.status != SessionStatus.INTERRUPTED:
            e.mark_interrupted("the process ended before the session finished")
        finished = e.resume()
        codes = [store.get_participant(pid).code for pid in e.participant_ids]
        code = " + ".join(codes)
        out.append((e, tuple(traits_for(c) for c in codes)))
        print(f"resuming session {e.session_id} ({code}); finished trials per block: "
              f"{finished}", file=sys.stderr)
    return out


def _pending(engine: SessionEngine) -> int:
    return sum(len(engine.pending_trials(b)) for b in engine.blocks()
               if b.status != BlockStatus.COMPLETED)


class _Counter:
    """Counts finished trials into the store's terminal progress bar."""

    def __init__(self, total: int, quiet: bool) -> None:
        from station.store.progress import ProgressBar

        self.total, self.done = total, 0
        self.bar = None if quiet else ProgressBar()

    def update(self, n: int) -> None:
        self.done += n
        if self.bar is not None:
            self.bar("simulating trials", self.done, self.total)

    def close(self) -> None:
        if self.bar is not None and self.done < self.total:
            self.bar("simulating trials", self.total, self.total)


def _progress(total: int, quiet: bool) -> _Counter:
    return _Counter(total, quiet)


def _summary(store: Store) -> None:
    for s in store.session_overview():
        order = json.dumps(s.block_order, separators=(",", ":"))  # as stored
        print(f"session {s.id} {s.codes}: {s.status}, {s.n_trials} trials, "
              f"blocks {order}")
