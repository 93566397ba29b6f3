"""Benchmarks of the Lab Streaming Layer output (``pip install 'station[lsl]'``).

``lsl``: a simulated participant runs the trials of an ``hrc_obstacle`` session through the
real loop process, in interleaved segments with LSL on and off in the same run:

* on: the loop child stamps every sample with its step's clock and the parent pushes the
  chunks to the state outlet (``LoopProcess(on_samples=LslOutlets.push_samples)``) while an
  inlet in this process receives them;
* off: the loop process as the station ran it before LSL (no stamps, no push).

Each segment runs trials for ``segment_s`` and ends with its trial's end; every finished
trial is stored by the session engine (samples, ``clock_s``). Rows: the loop's lateness p99
and missed deadlines on vs off, the samples the inlet received vs those stored of the
segments with LSL (0 lost is the target), the received timestamps against the stored
``samples.clock_s`` mapped through the stored clock reading (exact by construction), and
against each trial's nominal schedule ``onset_clock_s + t`` (the loop's step jitter, what a
recording without per-sample stamps would be off by).
"""

from __future__ import annotations

import queue
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from _common import miss_rate_ratio, pooled_lateness_ms, row


def lsl(quick: bool) -> list[dict]:
    import pylsl

    from station.loop.lsl import LslOutlets, measure_clocks
    from station.loop.process import LoopProcess
    from station.model.participant import draw_population
    from station.protocol.load import load_protocol
    from station.session.engine import SessionEngine
    from station.store.db import Store
    from station.vocabulary import ClockReadingReason, InputSource

    # short segments, many pairs: missed deadlines come in bursts (a stall of the machine),
    # and interleaving finely spreads the load of the other processes over both modes
    segment_s, n_pairs = (4.0, 2) if quick else (7.5, 8)  # full: 2 min with LSL on
    tmp = tempfile.TemporaryDirectory()
    store = Store.open(Path(tmp.name) / "bench.db")
    loaded = load_protocol("hrc_obstacle")
    p = loaded.protocol
    engine = SessionEngine.create(store, loaded, "BENCH-LSL", 7,
                                  input_source=InputSource.SIMULATED, synthetic=True)
    engine.consent(True)
    block = engine.start_block()
    r = measure_clocks()
    store.record_clock_reading(engine.session_id, ClockReadingReason.BLOCK_START,
                               station_clock_s=r.station_s, lsl_clock_s=r.lsl_s,
                               unix_s=r.unix_s, uncertainty_s=r.uncertainty_s,
                               block_id=block["id"])
    pending = list(engine.pending_trials(block))
    outlets = LslOutlets(store.station_id, rate_hz=p.loop.recording_rate_hz,
                         name="station_bench")
    found = pylsl.resolve_byprop("name", outlets.state_name, timeout=10.0)
    inlet = pylsl.StreamInlet(found[0], max_buflen=360, recover=False)
    inlet.open_stream(timeout=10.0)
    received_stamps: list[float] = []
    stop = threading.Event()

    def receive():
        while not stop.is_set():
            _, ts = inlet.pull_chunk(timeout=0.1, max_samples=8192)
            received_stamps.extend(ts)

    receiver = threading.Thread(target=receive, daemon=True)
    receiver.start()
    done_q: queue.Queue = queue.Queue()
    spec = ("simulated", draw_population(1, 7)[0], 7)
    common = dict(record_every=p.loop.rate_hz // p.loop.recording_rate_hz,
                  start_xy=tuple(p.task.start_m))
    loops = {
        "on": LoopProcess(p.loop.rate_hz, p.plant.mass_kg, p.plant.damping_n_s_per_m, spec,
                          on_trial=done_q.put, on_samples=outlets.push_samples,
                          stamp_clock=True, **common),
        "off": LoopProcess(p.loop.rate_hz, p.plant.mass_kg, p.plant.damping_n_s_per_m, spec,
                           on_trial=done_q.put, stamp_clock=False, **common),
    }
    for lp in loops.values():
        lp.pause_stepping()
    segments = {"on": [], "off": []}
    on_trials: list[int] = []
    try:
        for _ in range(n_pairs):
            for mode in ("on", "off"):
                lp = loops[mode]
                lp.start()
                lp.stats.reset()
                end = time.monotonic() + segment_s
                while time.monotonic() < end and pending:
                    planned = pending.pop(0)
                    lp.post("arm", engine.trial_setup(planned))
                    done = done_q.get(timeout=60)
                    trial_id = engine.record_trial(planned, done, store.now())
                    if mode == "on":
                        on_trials.append(trial_id)
                time.sleep(0.1)  # the loop publishes its counters every 50 steps
                segments[mode].append({**lp.stats.summary(),
                                       "lateness_s": lp.stats.window_values_s()})
                lp.pause_stepping()
        time.sleep(1.0)  # the last chunks arrive
        stop.set()
        receiver.join(5)
        offset = (lambda x: x["lsl_clock_s"] - x["station_clock_s"])(
            store.clock_readings_of(engine.session_id)[-1])
        stored_clock, nominal, steps = [], [], []
        period = 1.0 / p.loop.recording_rate_hz
        for tid in on_trials:
            t = next(t for t in store.trials_of(block["id"]) if t["id"] == tid)
            clocks = store.sample_clocks_of(tid)
            stored_clock += clocks
            nominal += [t["onset_clock_s"] + s[0] for s in store.samples_of(tid)]
            steps += list(np.diff(clocks) - period)
    finally:
        for lp in loops.values():
            lp.stop()
        outlets.close()
        store.close()
        tmp.cleanup()

    rows = _lateness_rows(segments, segment_s)
    got = np.array(received_stamps)
    n_stored, n_got = len(stored_clock), len(got)
    rows.append(row("lsl_samples_lost", n_stored - n_got, "samples", "<= 0",
                    f"stored {n_stored} samples of {len(on_trials)} trials with LSL on, the "
                    f"inlet received {n_got} ({sum(s['steps'] for s in segments['on'])} loop "
                    "steps)"))
    if n_got == n_stored and n_got:
        exact = np.abs(got - (np.array(stored_clock) + offset)) * 1e3
        jitter = np.abs(got - (np.array(nominal) + offset)) * 1e3
        rows.append(row("lsl_stamp_vs_stored_p99", float(np.percentile(exact, 99)), "ms",
                        "<= 0.001", "received timestamp - (samples.clock_s + stored LSL "
                        f"offset {offset * 1e6:.2f} us); max {exact.max():.6f} ms"))
        step = np.abs(np.array(steps)) * 1e3
        rows.append(row("lsl_stamp_step_jitter_p99", float(np.percentile(step, 99)), "ms",
                        "<= 1", "|interval between consecutive samples' timestamps - the "
                        f"recording period|; p50 {np.median(step):.4f} ms"))
        rows.append(row("lsl_stamp_vs_schedule_p99", float(np.percentile(jitter, 99)), "ms",
                        "", "received timestamp - (trials.onset_clock_s + t): a missed "
                        "deadline shifts the rest of its trial (why samples.clock_s is "
                        f"stored); p50 {np.median(jitter):.4f} ms, max {jitter.max():.3f} ms"))
    return rows


def _lateness_rows(segments: dict, segment_s: float) -> list[dict]:
    on, off = segments["on"], segments["off"]
    lo = pooled_lateness_ms([s["lateness_s"] for s in on])
    lf = pooled_lateness_ms([s["lateness_s"] for s in off])
    ml, nl = sum(s["missed"] for s in on), sum(s["steps"] + s["missed"] for s in on)
    mf, nf = sum(s["missed"] for s in off), sum(s["steps"] + s["missed"] for s in off)
    el, ef = sum(s["missed_events"] for s in on), sum(s["missed_events"] for s in off)
    note = f"{len(on)} + {len(off)} interleaved segments of ~{segment_s:.0f} s"
    return [
        row("lsl_loop_p99_on", lo["p99_ms"], "ms", "", f"LSL off: {lf['p99_ms']:.4f} ms; "
            f"pooled over {lo['steps']} and {lf['steps']} steps"),
        row("lsl_loop_p99_diff", lo["p99_ms"] - lf["p99_ms"], "ms", "<= 0.05",
            "p99 lateness on - off (5 % of a 1 ms period); " + note),
        row("lsl_loop_miss_ratio", miss_rate_ratio(ml, nl, mf, nf), "x off", "<= 1.1",
            f"missed-deadline rate on / off, pooled counts +0.5 each: {ml} of {nl} vs {mf} "
            f"of {nf}"),
        row("lsl_loop_miss_event_ratio", miss_rate_ratio(el, nl, ef, nf), "x off", "",
            f"stalls (one or more deadlines missed at once) on / off: {el} vs {ef}"),
    ]


BENCHMARKS = {"lsl": lsl}
