"""Benchmarks of the Lab Streaming Layer output (``pip install 'station[lsl]'``).

``lsl``: a simulated participant runs ``hrc_obstacle`` trials through the real loop process
in three modes, interleaved in the same run:

* ``on``: ``station serve --lsl``: the loop child stamps every sample with its step's clock
  and the parent pushes the chunks to the state outlet
  (``LoopProcess(on_samples=LslOutlets.push_samples)``); an inlet in a process of its own
  (as LabRecorder would be) receives them;
* ``off``: ``station serve`` without LSL: the same per-sample stamps (``samples.clock_s`` is
  always stored), nothing pushed;
* ``unstamped``: the loop as it ran before the LSL work (no stamps, no push), to show what
  the stamps themselves cost.

A round runs one segment of each mode; the order rotates from round to round (on/off/
unstamped, off/unstamped/on, unstamped/on/off) so that a trend or an order effect falls on
every mode alike. Each segment runs trials for ``segment_s`` and ends with its trial's end;
every finished trial is stored by the session engine. Missed deadlines come in bursts (a
machine-wide stall hits whichever loop runs), so the miss-rate ratios carry a 95 % interval
from a bootstrap over the rounds.

Rows: the loop's lateness p99 and missed deadlines on vs off (and off vs unstamped), the
samples the inlet received vs those stored of the segments with LSL (0 lost is the target),
the received timestamps against the stored ``samples.clock_s`` mapped through the stored
clock reading, and against each trial's nominal schedule ``onset_clock_s + t``.
"""

from __future__ import annotations

import os
import queue
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import miss_rate_ratio, pooled_lateness_ms, row

MODES = ("on", "off", "unstamped")

# The inlet, in a process of its own: resolves the stream by name, prints "ready" once the
# stream is open, pulls until its stdin closes, then writes every timestamp to a .npy file.
_INLET = r"""
import sys, threading
import numpy as np, pylsl
name, out = sys.argv[1], sys.argv[2]
found = pylsl.resolve_byprop("name", name, timeout=10.0)
inlet = pylsl.StreamInlet(found[0], max_buflen=360, recover=False)
inlet.open_stream(timeout=10.0)
print("ready", flush=True)
stop = threading.Event()
threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
stamps = []
while not stop.is_set():
    _, ts = inlet.pull_chunk(timeout=0.1, max_samples=8192)
    stamps.extend(ts)
while True:  # what is still in flight
    _, ts = inlet.pull_chunk(timeout=1.0, max_samples=8192)
    if not ts:
        break
    stamps.extend(ts)
np.save(out, np.asarray(stamps, dtype=np.float64))
"""


def lsl(quick: bool) -> list[dict]:
    from station.loop.lsl import LslOutlets, measure_clocks
    from station.loop.process import LoopProcess
    from station.model.participant import draw_population
    from station.protocol.load import load_protocol
    from station.session.engine import SessionEngine
    from station.store.db import Store
    from station.vocabulary import ClockReadingReason, InputSource

    # LSL traffic stays on this machine and liblsl's log lines stay out of the table (the
    # file is read when liblsl loads, here and in the inlet process)
    cfg = Path(tempfile.mkdtemp(prefix="station-bench-lsl-")) / "lsl_api.cfg"
    cfg.write_text("[multicast]\nResolveScope = machine\n[lab]\nKnownPeers = {127.0.0.1}\n"
                   "[log]\nlevel = -2\n", encoding="utf-8")
    os.environ.setdefault("LSLAPICFG", str(cfg))
    # short segments, many rounds: missed deadlines come in bursts, and interleaving
    # finely spreads the load of other processes over all modes (full: 2 min with LSL on)
    segment_s, n_rounds = (3.0, 3) if quick else (8.0, 15)
    tmp = tempfile.TemporaryDirectory()
    store = Store.open(Path(tmp.name) / "bench.db")
    loaded = load_protocol("hrc_obstacle")
    p = loaded.protocol
    sessions = iter(range(1, 10_000))
    pending: list = []
    current: dict = {}

    def next_trial():
        """The next planned trial; a new session's first block when the last one is used up
        (every mode stores its trials, as the station does)."""
        if not pending:
            engine = SessionEngine.create(store, loaded, f"BENCH-LSL-{next(sessions)}", 7,
                                          input_source=InputSource.SIMULATED, synthetic=True)
            engine.consent(True)
            block = engine.start_block()
            r = measure_clocks()
            store.record_clock_reading(engine.session_id, ClockReadingReason.BLOCK_START,
                                       station_clock_s=r.station_s, lsl_clock_s=r.lsl_s,
                                       unix_s=r.unix_s, uncertainty_s=r.uncertainty_s,
                                       block_id=block.id)
            current.update(engine=engine, block=block)
            pending.extend(engine.pending_trials(block))
        return current["engine"], current["block"], pending.pop(0)

    outlets = LslOutlets(store.station_id, rate_hz=p.loop.recording_rate_hz,
                         name="station_bench")
    stamps_file = Path(tmp.name) / "received.npy"
    inlet = subprocess.Popen([sys.executable, "-c", _INLET, outlets.state_name,
                              str(stamps_file)], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True)
    if inlet.stdout.readline().strip() != "ready":
        raise RuntimeError("the LSL inlet process did not open the state stream")
    done_q: queue.Queue = queue.Queue()
    spec = ("simulated", draw_population(1, 7)[0], 7)
    common = dict(on_trial=done_q.put, record_every=p.loop.rate_hz // p.loop.recording_rate_hz,
                  start_xy=tuple(p.task.start_m))
    args = (p.loop.rate_hz, p.plant.mass_kg, p.plant.damping_n_s_per_m, spec)
    loops = {"on": LoopProcess(*args, on_samples=outlets.push_samples, stamp_clock=True,
                               **common),
             "off": LoopProcess(*args, stamp_clock=True, **common),
             "unstamped": LoopProcess(*args, stamp_clock=False, **common)}
    for lp in loops.values():
        lp.pause_stepping()
    rounds: list[dict] = []
    on_trials: list[tuple[int, int, int]] = []  # (trial id, block id, session id)
    try:
        for r in range(n_rounds):
            order = MODES[r % 3:] + MODES[:r % 3]
            segments = {}
            for mode in order:
                lp = loops[mode]
                lp.start()
                lp.stats.reset()
                end = time.monotonic() + segment_s
                while time.monotonic() < end:
                    engine, block, planned = next_trial()
                    lp.post("arm", engine.trial_setup(planned))
                    done = done_q.get(timeout=60)
                    trial_id = engine.record_trial(planned, done, store.now())
                    if mode == "on":
                        on_trials.append((trial_id, block.id, engine.session_id))
                time.sleep(0.1)  # the loop publishes its counters every 50 steps
                segments[mode] = {**lp.stats.summary(), "lateness_s": lp.stats.window_values_s()}
                lp.pause_stepping()
            rounds.append(segments)
        time.sleep(1.0)  # the last chunks reach the inlet
        inlet.stdin.close()
        inlet.wait(timeout=60)
        received = np.load(stamps_file)
        offsets = {}
        stored_clock, nominal, steps = [], [], []
        period = 1.0 / p.loop.recording_rate_hz
        for tid, block_id, sid in on_trials:
            t = next(t for t in store.trials_of(block_id) if t.id == tid)
            if sid not in offsets:
                last = store.clock_readings_of(sid)[-1]
                offsets[sid] = last.lsl_clock_s - last.station_clock_s
            clocks = store.sample_clocks_of(tid)
            stored_clock += [c + offsets[sid] for c in clocks]
            nominal += [t.onset_clock_s + s[0] + offsets[sid] for s in store.samples_of(tid)]
            steps += list(np.diff(clocks) - period)
    finally:
        if inlet.poll() is None:
            inlet.kill()
        for lp in loops.values():
            lp.stop()
        outlets.close()
        store.close()
        tmp.cleanup()

    rows = _lateness_rows(rounds, segment_s, seed=7)
    got = np.asarray(received)
    n_stored, n_got = len(stored_clock), len(got)
    steps_on = sum(r["on"]["steps"] for r in rounds)
    rows.append(row("lsl_samples_lost", n_stored - n_got, "samples", "<= 0",
                    f"stored {n_stored} samples of {len(on_trials)} trials with LSL on "
                    f"({steps_on / p.loop.rate_hz:.0f} s of loop time), the inlet (its own "
                    f"process) received {n_got}"))
    if n_got == n_stored and n_got:
        exact = np.abs(got - np.array(stored_clock)) * 1e3
        jitter = np.abs(got - np.array(nominal)) * 1e3
        rows.append(row("lsl_stamp_vs_stored_p99", float(np.percentile(exact, 99)), "ms",
                        "<= 0.001", "received timestamp - (samples.clock_s + the stored "
                        f"LSL offset); max {exact.max():.6f} ms"))
        step = np.abs(np.array(steps)) * 1e3
        rows.append(row("lsl_stamp_step_jitter_p99", float(np.percentile(step, 99)), "ms",
                        "<= 1", "|interval between consecutive samples' timestamps - the "
                        f"recording period|; p50 {np.median(step):.4f} ms"))
        rows.append(row("lsl_stamp_vs_schedule_p99", float(np.percentile(jitter, 99)), "ms",
                        "", "received timestamp - (trials.onset_clock_s + t): a missed "
                        "deadline shifts the rest of its trial (why samples.clock_s is "
                        f"stored); p50 {np.median(jitter):.4f} ms, max {jitter.max():.3f} ms"))
    return rows


def _counts(rounds: list[dict], mode: str) -> tuple[int, int, int]:
    """(missed deadlines, deadlines, stalls) of one mode over the given rounds."""
    return (sum(r[mode]["missed"] for r in rounds),
            sum(r[mode]["steps"] + r[mode]["missed"] for r in rounds),
            sum(r[mode]["missed_events"] for r in rounds))


def miss_ratio_interval(rounds: list[dict], a: str, b: str, seed: int,
                        n_boot: int = 4000) -> tuple[float, float]:
    """95 % percentile interval of the pooled miss-rate ratio a / b, from resampling whole
    rounds with replacement (a round holds one segment of each mode, so a machine-wide
    stall that hit a round stays with it)."""
    rng = np.random.default_rng(seed)
    ratios = []
    for _ in range(n_boot):
        pick = [rounds[i] for i in rng.integers(0, len(rounds), len(rounds))]
        ma, na, _ = _counts(pick, a)
        mb, nb, _ = _counts(pick, b)
        ratios.append(miss_rate_ratio(ma, na, mb, nb))
    lo, hi = np.percentile(ratios, [2.5, 97.5])
    return float(lo), float(hi)


def _lateness_rows(rounds: list[dict], segment_s: float, seed: int) -> list[dict]:
    lat = {m: pooled_lateness_ms([r[m]["lateness_s"] for r in rounds]) for m in MODES}
    cnt = {m: _counts(rounds, m) for m in MODES}
    note = (f"{len(rounds)} rounds of 3 segments of ~{segment_s:.0f} s (on, off, unstamped; "
            "order rotating)")

    def ratio_row(name, a, b, target, what):
        (ma, na, ea), (mb, nb, eb) = cnt[a], cnt[b]
        lo, hi = miss_ratio_interval(rounds, a, b, seed)
        return row(name, miss_rate_ratio(ma, na, mb, nb), f"x {b}", target,
                   f"{what}: {ma} of {na} vs {mb} of {nb} missed (pooled, +0.5 each), "
                   f"95 % interval {lo:.2f}-{hi:.2f} (bootstrap over rounds); stalls "
                   f"{ea} vs {eb}")

    return [
        row("lsl_loop_p99_on", lat["on"]["p99_ms"], "ms", "",
            f"off {lat['off']['p99_ms']:.4f} ms, unstamped {lat['unstamped']['p99_ms']:.4f} "
            f"ms; pooled over {lat['on']['steps']}, {lat['off']['steps']} and "
            f"{lat['unstamped']['steps']} steps"),
        row("lsl_loop_p99_diff", lat["on"]["p99_ms"] - lat["off"]["p99_ms"], "ms", "<= 0.05",
            "p99 lateness on - off (5 % of a 1 ms period); " + note),
        ratio_row("lsl_loop_miss_ratio", "on", "off", "<= 1.1",
                  "missed-deadline rate with LSL on / off"),
        ratio_row("lsl_stamp_miss_ratio", "off", "unstamped", "",
                  "missed-deadline rate with the per-sample stamps / without (no LSL)"),
    ]


BENCHMARKS = {"lsl": lsl}
