"""Model and loop benchmarks: simulation speed, real-time lateness, OA fit time.

Imported by the runner (``bench/run.py``); ``BENCHMARKS`` maps a name to a
function ``(quick: bool) -> list[row]`` with rows ``{"benchmark", "value", "unit",
"target", "note"}``.

* ``sim_speed`` -- a full 4 x 45-trial session at 1 kHz with a simulated participant (the
  robot partner in blocks 2-4, K_l = 0.75, 1.0, 1.25, with the participant's own OA
  parameters) through :class:`~station.loop.core.StationCore`, no storage, as fast as
  possible: simulated seconds / wall seconds.
* ``runner_lateness`` -- the real :class:`~station.loop.runner.FixedRateRunner` driving the
  core with trials running back to back, alternating with the bare reference loop in
  interleaved segments, so both see the same machine noise.
* ``fit_time`` -- 45 trials of the participant alone (9 conditions x 5), then
  :func:`~station.model.fit.fit_oa_params` on the successful ones.
"""

from __future__ import annotations

import math
import queue
import random
import threading
import time
from typing import Callable, Iterator

import numpy as np

from station.loop.core import FinishedTrial, StationCore, TrialSetup
from station.loop.runner import FixedRateRunner, bare_runner
from station.model.fit import ObservedTrial, fit_oa_params
from station.model.geometry import default_conditions
from station.model.participant import SimulatedParticipant, draw_population
from station.model.plant import PointMass
from station.model.trial import DWELL, REACH, TrialRules

RATE_HZ = 1000.0
DT = 1.0 / RATE_HZ
MASS_KG, DAMPING_N_S_PER_M = 2.0, 8.0
SESSION_LEADERS = (0.0, 0.75, 1.0, 1.25)  # block 1: participant alone
REPEATS = 5
MAX_TRIAL_STEPS = 60_000  # 60 s of simulated time: a trial that long is a bug


def row(benchmark: str, value, unit: str, target: str = "", note: str = "") -> dict:
    """One result row."""
    return {"benchmark": benchmark, "value": value, "unit": unit, "target": target,
            "note": note}


def make_core(seed: int = 0) -> tuple[StationCore, SimulatedParticipant]:
    """A core with one simulated participant (drawn with ``seed``) at rest at the start."""
    traits = draw_population(1, seed)[0]
    person = SimulatedParticipant(traits, seed=seed + 1, mass_kg=MASS_KG,
                                  damping_n_s_per_m=DAMPING_N_S_PER_M)
    plant = PointMass(MASS_KG, DAMPING_N_S_PER_M)
    core = StationCore(plant, DT, [person])
    return core, person


def block_setups(person: SimulatedParticipant, leader: float, seed: int) -> list[TrialSetup]:
    """45 trials (9 default conditions x 5) in a seeded random order."""
    rules = TrialRules()
    geoms = default_conditions() * REPEATS
    random.Random(seed).shuffle(geoms)
    partner = person.traits.oa if leader > 0 else None
    return [TrialSetup(g, rules, obstacle=True, leader_coefficient=leader,
                       partner_params=partner) for g in geoms]


def run_trial(core: StationCore, setup: TrialSetup) -> tuple[FinishedTrial, int]:
    """Arm ``setup`` and step until it ends; returns the trial and the steps it took
    (the hold at the start included)."""
    core.arm(setup)
    step = core.step
    for n in range(1, MAX_TRIAL_STEPS + 1):
        done = step()
        if done is not None:
            return done, n
    raise RuntimeError(f"a trial did not end within {MAX_TRIAL_STEPS} steps")


def endless_setups(person: SimulatedParticipant, seed: int) -> Iterator[TrialSetup]:
    """Blocks of the session, round and round (for the loop that runs continuously)."""
    b = 0
    while True:
        leader = SESSION_LEADERS[b % len(SESSION_LEADERS)]
        yield from block_setups(person, leader, seed + b)
        b += 1


# -- sim_speed ---------------------------------------------------------------------------
SIM_REPEATS = 3


def _session_once(leaders) -> tuple[dict, dict, int, float, float]:
    """One session on a fresh core (same seeds every time: the same work).

    Returns per-K_l (steps, wall s), the outcome counts, the steps, the wall time and the
    CPU time this thread got (the latter does not grow when other processes take the CPU).
    """
    core, person = make_core(seed=11)
    cpu0 = time.thread_time()
    per_leader: dict[float, tuple[int, float]] = {}
    outcomes: dict[str, int] = {}
    for b, leader in enumerate(leaders):
        setups = block_setups(person, leader, seed=100 + b)
        steps = 0
        t0 = time.perf_counter()
        for s in setups:
            done, n = run_trial(core, s)
            steps += n
            outcomes[done.outcome] = outcomes.get(done.outcome, 0) + 1
        per_leader[leader] = (steps, time.perf_counter() - t0)
    total_steps = sum(v[0] for v in per_leader.values())
    total_wall = sum(v[1] for v in per_leader.values())
    return per_leader, outcomes, total_steps, total_wall, time.thread_time() - cpu0


def bench_sim_speed(quick: bool) -> list[dict]:
    """A full session (quick: the K_l = 1.0 block only) as fast as possible, SIM_REPEATS
    times on fresh cores; the value is the median run (the machine is shared)."""
    leaders = (1.0,) if quick else SESSION_LEADERS
    runs = [_session_once(leaders) for _ in range(SIM_REPEATS)]
    runs.sort(key=lambda r: r[3])
    per_leader, outcomes, total_steps, total_wall, _ = runs[len(runs) // 2]
    sim_s = total_steps * DT
    ratios = [total_steps * DT / r[3] for r in runs]
    blocks = "1 block (K_l = 1.0)" if quick else "4 blocks x 45 trials"
    outc = ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items()))
    rows = [row("sim_speed", sim_s / total_wall, "x real time", ">= 200",
                f"median of {SIM_REPEATS} runs (best {max(ratios):.0f}x, worst "
                f"{min(ratios):.0f}x); {blocks}: {sim_s:.0f} s simulated in "
                f"{total_wall:.2f} s wall; {outc}")]
    cpu = sorted(total_steps * DT / r[4] for r in runs)
    rows.append(row("sim_speed (CPU time)", cpu[len(cpu) // 2], "x real time", ">= 200",
                    "simulated s / CPU s of the thread, median of the same runs: the "
                    "code's speed without the share other processes take"))
    alone = [v for k, v in per_leader.items() if k == 0.0]
    with_partner = [v for k, v in per_leader.items() if k > 0.0]
    for label, group in (("alone", alone), ("with partner", with_partner)):
        if group:
            st = sum(g[0] for g in group)
            wt = sum(g[1] for g in group)
            rows.append(row(f"sim_step_us ({label})", wt / st * 1e6, "us/step", "",
                            f"StationCore.step incl. hold and return, {st} steps "
                            f"(median run)"))
    return rows


# -- runner_lateness ---------------------------------------------------------------------
class _LoadedLoop:
    """The core doing trials back to back; finished trials go to a consumer thread."""

    def __init__(self, seed: int = 21):
        self.core, person = make_core(seed)
        self.setups = endless_setups(person, seed)
        self.queue: queue.SimpleQueue = queue.SimpleQueue()
        self.trials = 0
        self.samples = 0
        self.missed_in_trials = 0
        self.core.arm(next(self.setups))
        self._consumer = threading.Thread(target=self._consume, name="bench-consumer",
                                          daemon=True)
        self._consumer.start()

    def step(self):
        """The runner's step: one core step; arm the next trial when one ends."""
        core = self.core
        done = core.step()
        if done is not None:
            core.arm(next(self.setups))
        return done

    def _consume(self) -> None:
        while True:
            item = self.queue.get()
            if item is None:
                return
            self.trials += 1
            self.samples += len(item.samples)
            self.missed_in_trials += item.missed_deadlines

    def close(self) -> None:
        self.queue.put(None)
        self._consumer.join(5.0)


def _ratio(a: float, b: float) -> tuple[float | str, str]:
    if b > 0:
        return a / b, ""
    if a == 0:
        return 1.0, "both 0"
    return math.inf, "bare 0"


def bench_runner_lateness(quick: bool) -> list[dict]:
    """Loaded runner vs bare reference loop in alternating segments (half of them each):
    60 s in 20 segments of 3 s (quick: 3 s in 6 segments), so that bursts of load from
    other processes fall on both about equally."""
    total_s = 3.0 if quick else 60.0
    segments = 6 if quick else 20
    seg_s = total_s / segments
    loaded = _LoadedLoop()
    window = total_s  # enough room for every step of each runner
    runner = FixedRateRunner(loaded.step, RATE_HZ, on_result=loaded.queue.put,
                             on_missed=loaded.core.note_missed_deadlines,
                             stats_window_s=window)
    bare = bare_runner(RATE_HZ, stats_window_s=window)
    runner.run_for(0.2)  # warm-up: first trial armed, caches warm
    bare.run_for(0.2)
    runner.stats.reset()
    bare.stats.reset()
    for i in range(segments):
        (runner if i % 2 == 0 else bare).run_for(seg_s)
    loaded.close()
    L, B = runner.stats, bare.stats
    rows = []
    for name, st in (("loaded", L), ("bare", B)):
        note = (f"{st.steps} steps, {st.missed} missed in {st.missed_events} stalls, "
                f"{100 * st.late_over_half_ms / max(1, st.steps):.2f} % late > 0.5 ms")
        rows.append(row(f"lateness p50 ({name})", st.p50_ms, "ms", "", note))
        rows.append(row(f"lateness p99 ({name})", st.p99_ms, "ms", ""))
        rows.append(row(f"lateness max ({name})", st.max_ms, "ms", ""))
        rows.append(row(f"miss rate ({name})", 100 * st.miss_rate, "%", ""))
    r99, n99 = _ratio(L.p99_ms, B.p99_ms)
    rmiss, nmiss = _ratio(L.miss_rate, B.miss_rate)
    seg_note = f"{segments} alternating segments of {seg_s:g} s at {RATE_HZ:g} Hz"
    rows.append(row("p99 lateness loaded/bare", r99, "ratio", "<= 1.25",
                    "; ".join(x for x in (seg_note, n99) if x)))
    rows.append(row("miss rate loaded/bare", rmiss, "ratio", "<= 1.25",
                    "; ".join(x for x in (f"{loaded.trials} trials finished, "
                                          f"{loaded.missed_in_trials} missed deadlines "
                                          f"recorded in them", nmiss) if x)))
    return rows


# -- fit_time ----------------------------------------------------------------------------
def observed(done: FinishedTrial) -> ObservedTrial:
    """A successful trial's reach and dwell samples as the fit's input."""
    live = [s for s in done.samples if s[1] == REACH or s[1] == DWELL]
    t = np.array([s[0] for s in live])
    return ObservedTrial(done.setup.geom, done.setup.obstacle, t,
                         np.array([s[2] for s in live]), np.array([s[3] for s in live]),
                         onset_s=float(done.onset_s), end_s=float(t[-1]),
                         side=done.side_passed)


def bench_fit_time(quick: bool) -> list[dict]:
    """45 trials of the participant alone, then the OA fit on the successful ones."""
    core, person = make_core(seed=31)
    done = [run_trial(core, s)[0] for s in block_setups(person, 0.0, seed=32)]
    ok = [observed(d) for d in done if d.outcome == "success" and d.onset_s is not None]
    t0, c0 = time.perf_counter(), time.thread_time()
    fit = fit_oa_params(ok)
    seconds, cpu = time.perf_counter() - t0, time.thread_time() - c0
    true, got = person.traits.oa, fit.params
    rec = ", ".join(f"{k} {getattr(true, k):.4g}->{getattr(got, k):.4g}"
                    for k in ("a_k", "b_k", "a_d", "l2", "side_bias_m"))
    return [
        row("fit_time", seconds, "s", "<= 10",
            f"{len(ok)} of {len(done)} trials successful, {fit.n_evaluations} model runs; "
            f"{cpu:.2f} s CPU time of the thread"),
        row("fit_rmse", fit.rmse_m * 1e3, "mm", "",
            f"initial {fit.rmse_initial_m * 1e3:.2f} mm; true->fitted: {rec}"),
    ]


BENCHMARKS: dict[str, Callable[[bool], list[dict]]] = {
    "sim_speed": bench_sim_speed,
    "runner_lateness": bench_runner_lateness,
    "fit_time": bench_fit_time,
}

