"""``station simulate``: complete sessions with simulated participants, as fast as possible.

Each session runs through the real :class:`~station.session.engine.SessionEngine` and
:class:`~station.loop.core.StationCore` (the same code the browser station uses), with the
simulated participant as the only input: consent, every block, breaks skipped in simulated
time, TLX ratings and pairwise choices from the simulated participant, the fit after the
individual block (accepted automatically; the acceptance is logged). Participants, sessions
and the data are marked synthetic.

Human dyad protocols (two participants per session): participants 1 and 2 form the first
pair, 3 and 4 the second, and so on (``--participants`` must be even). Both consent, each
does the individual block alone in turn, and in the dyad block both act on the point,
each with half of the commanded force (``effort_share`` 0.5), F = F_h1 + F_h2.

Determinism: participant k of seed S is ``draw_population(k, S)[k-1]`` with code
``SIM-S-kkk``; every trial re-seeds the participant's noise from (session seed, block,
trial ordinal) and starts with the point at rest at the start. The same seed therefore gives
the same database content apart from wall-clock timestamps, and a resumed session produces
the trials an uninterrupted run would have.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

from station.errors import SessionError, StationError
from station.loop.core import StationCore
from station.model.participant import SimulatedParticipant, draw_population
from station.model.plant import PointMass
from station.protocol.plan import session_trial_count
from station.session.engine import SessionEngine
from station.vocabulary import (ENDED_SESSION_STATUSES, BlockStatus, InputSource, SessionPurpose,
                                SessionStatus)


def participant_code(seed: int, k: int) -> str:
    return f"SIM-{seed}-{k:03d}"


def session_seed(seed: int, k: int) -> int:
    return int(np.random.SeedSequence([seed, k]).generate_state(1, np.uint32)[0])


def traits_for(code: str):
    """The traits behind a simulated participant code SIM-<seed>-<k>."""
    try:
        _, seed, k = code.split("-")
        seed, k = int(seed), int(k)
    except ValueError as err:
        raise SessionError(f"{code!r} is not a simulated participant code") from err
    return draw_population(k, seed)[k - 1]


def run_session(engine: SessionEngine, traits, on_trial=None, second_traits=None) -> None:
    """Drive an engine to the end with a simulated participant, or two in a dyad session
    (``second_traits``); resumes where it is."""
    p = engine.protocol
    dt = 1.0 / p.loop.rate_hz
    stride = p.loop.rate_hz // p.loop.recording_rate_hz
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
            return
    pair_rng = np.random.default_rng([engine.seed, 15])
    while True:
        status = engine.status
        if status in ENDED_SESSION_STATUSES:
            return
        if status == SessionStatus.BREAK and engine.tlx_missing() is not None:
            block = engine.tlx_missing()
            sp = SimulatedParticipant(traits, seed=engine.seed * 7 + block["ordinal"])
            trials = engine.store.trials_of(block["id"])
            collisions = sum(t["outcome"] == "collision" for t in trials)
            ratings = sp.tlx_ratings(float(block["leader_coefficient"] or 0.0), collisions,
                                     len(trials))
            pairs = None
            if engine.pairs_needed():
                from station.tlx import presentation_order

                pairs = [(a, b, sp.choose_pair(a, b)) for a, b in presentation_order(pair_rng)]
            engine.submit_tlx(ratings, pairs)
            continue
        if engine.needs_fit():
            fit_id, _ = engine.fit()
            engine.accept_fit(fit_id, True)
            continue
        block = engine.start_block()
        drivers = engine.drivers(block)
        share = 1.0 / len(drivers)
        setups = [(planned, engine.trial_setup(planned)) for planned in engine.pending_trials(block)]
        with _TrialWriter(engine) as writer:
            for planned, setup in setups:
                trial_seed = (engine.seed * 1000 + planned.block_ordinal) * 100_000 + planned.ordinal
                # the first driver keeps the one-participant seed (same data as before)
                inputs = [SimulatedParticipant(people[pid], seed=trial_seed + 7_919 * j,
                                               mass_kg=p.plant.mass_kg,
                                               damping_n_s_per_m=p.plant.damping_n_s_per_m,
                                               effort_share=share)
                          for j, pid in enumerate(drivers)]
                plant = PointMass(p.plant.mass_kg, p.plant.damping_n_s_per_m)
                plant.place(setup.geom.start_x, setup.geom.start_y)
                core = StationCore(plant, dt, inputs, record_every=stride)
                core.arm(setup)
                started_at = engine.store.now()
                wall_start_s = time.time()
                step = core.step
                while (done := step()) is None:
                    pass
                # simulated time runs faster than the clock: the stamps are the real moments
                # the simulation of this trial began and ended
                done.wall_start_s, done.wall_end_s = wall_start_s, time.time()
                writer.put(planned, done, started_at)
                if on_trial is not None:
                    on_trial(done)
        engine.finish_block()


class _TrialWriter:
    """Stores finished trials on a second thread while the next ones are simulated.

    SQLite releases the GIL while it writes, so storage overlaps the simulation on a
    second core. Trials are written in order, each in its own transaction; leaving the
    ``with`` block waits for all of them and re-raises a storage error.
    """

    def __init__(self, engine: SessionEngine):
        import queue
        import threading

        self.engine = engine
        self.queue: queue.Queue = queue.Queue(maxsize=64)
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, name="trial-writer", daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def put(self, planned, done, started_at) -> None:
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

    def __exit__(self, *exc) -> None:
        self.queue.put(None)
        self.thread.join()
        if self.error is not None and exc[0] is None:
            raise self.error


def simulate_command(args) -> int:
    """Entry point of ``station simulate`` (see cli.py for the arguments)."""
    from station.protocol.load import load_protocol
    from station.store.db import Store

    if args.participants is not None and args.participants < 1:
        raise StationError(f"--participants must be >= 1 (got {args.participants})")
    starting = not args.resume or (args.participants is not None and args.seed is not None)
    loaded = load_protocol(args.protocol) if starting else None  # bad protocol: db untouched
    store = Store.open(args.db)
    try:
        resumed = _resume_all(store) if args.resume else []
        todo = []
        if starting:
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
        if todo:
            total += session_trial_count(loaded.protocol) * len(todo)
        bar = _progress(total, args.quiet)
        for e, traits in resumed:
            run_session(e, traits[0], on_trial=lambda _d: bar.update(1),
                        second_traits=traits[1] if len(traits) > 1 else None)
        if todo:
            people = draw_population(max(k + len(codes) - 1 for k, codes in todo), seed)
            for k, codes in todo:
                e = SessionEngine.create(store, loaded, codes[0], session_seed(seed, k),
                                         input_source=InputSource.SIMULATED, synthetic=True,
                                         purpose=getattr(args, "purpose", SessionPurpose.STUDY),
                                         second_participant_code=codes[1] if len(codes) > 1
                                         else None)
                run_session(e, people[k - 1], on_trial=lambda _d: bar.update(1),
                            second_traits=people[k] if len(codes) > 1 else None)
        bar.close()
        _summary(store)
    finally:
        store.close()
    return 0


def _resume_all(store) -> list:
    """Mark every unfinished simulated session interrupted and resume it."""
    out = []
    for r in store.unfinished_sessions() + store.sessions_with_status(SessionStatus.REGISTERED):
        if not r["synthetic"]:
            continue
        e = SessionEngine.load(store, r["id"])
        if e.status != SessionStatus.INTERRUPTED:
            e.mark_interrupted("the process ended before the session finished")
        finished = e.resume()
        codes = [store.get_participant(pid)["code"] for pid in e.participant_ids]
        code = " + ".join(codes)
        out.append((e, tuple(traits_for(c) for c in codes)))
        print(f"resuming session {e.session_id} ({code}); finished trials per block: "
              f"{finished}", file=sys.stderr)
    return out


def _pending(engine) -> int:
    return sum(len(engine.pending_trials(b)) for b in engine.blocks()
               if b["status"] != BlockStatus.COMPLETED)


class _Counter:
    """Counts finished trials into the store's terminal progress bar."""

    def __init__(self, total: int, quiet: bool):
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


def _summary(store) -> None:
    for s in store.session_overview():
        order = json.dumps(s["block_order"], separators=(",", ":"))  # as stored
        print(f"session {s['id']} {s['codes']}: {s['status']}, {s['n_trials']} trials, "
              f"blocks {order}")
