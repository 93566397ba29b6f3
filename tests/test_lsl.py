"""The Lab Streaming Layer streams, received by a real pylsl inlet in this process.

* the two streams resolve by name and type, with the documented channels and units;
* every stored sample of a short simulated session at real time arrives once and in
  order, the markers follow the ``events`` and ``trials`` tables, and the stored clock
  readings place the stored samples on the inlet's time axis within 1 ms;
* the live loop process stamps each sample at its step, and its parent pushes them;
* without pylsl, ``--lsl`` is one error line and nothing else happens.

LSL traffic stays on this machine and the tests skip without pylsl (off CI): see
tests/lsl_setup.py.
"""

from __future__ import annotations

import os
import queue
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from lsl_setup import TINY, stream_name

import pylsl  # noqa: E402 - after lsl_setup (LSLAPICFG, or the skip)
from conftest import protocol_file  # noqa: E402

from station.loop.lsl import (MARKER_STREAM_TYPE, STATE_CHANNELS, STATE_LABELS,  # noqa: E402
                              STATE_STREAM_TYPE, LslOutlets, measure_clocks, source_id)
from station.protocol.load import load_protocol  # noqa: E402
from station.session.engine import SessionEngine  # noqa: E402
from station.session.simulate import RealtimeTrialRunner, run_session  # noqa: E402
from station.session.timeline import SessionTimeline  # noqa: E402
from station.store.db import Store  # noqa: E402
from station.vocabulary import PHASE_CODES, InputSource, SampleColumn  # noqa: E402


class _Receiver:
    """Inlets on both streams of ``outlets``; liblsl's own threads receive into the inlets'
    buffers, :meth:`stop` pulls everything (a Python thread pulling meanwhile would take
    the GIL from the realtime simulation in this process)."""

    def __init__(self, outlets: LslOutlets):
        self.state = self._inlet(outlets.state_name)
        self.markers = self._inlet(outlets.markers_name)
        assert outlets.wait_for_consumers(10.0)
        self.samples, self.stamps, self.marker_list = [], [], []

    @staticmethod
    def _inlet(name: str):
        found = pylsl.resolve_byprop("name", name, timeout=10.0)
        assert len(found) == 1, f"{name}: {found}"
        inlet = pylsl.StreamInlet(found[0], max_buflen=360, recover=False)
        inlet.open_stream(timeout=10.0)
        return inlet

    def _pull(self) -> int:
        data, ts = self.state.pull_chunk(timeout=0.05, max_samples=4096)
        self.samples.extend(data)
        self.stamps.extend(ts)
        mdata, mts = self.markers.pull_chunk(timeout=0.0)
        self.marker_list.extend(zip(mts, (m[0] for m in mdata)))
        return len(data) + len(mdata)

    def stop(self, settle_s: float = 1.0) -> None:
        time.sleep(settle_s)  # what is on the wire arrives
        while self._pull():
            pass


def test_the_station_clock_is_the_lsl_clock():
    """time.monotonic() (the loop's stamps) and pylsl.local_clock() read one clock."""
    r = measure_clocks(tries=20)
    assert r.lsl_s is not None
    assert abs(r.lsl_minus_station_s) < max(5e-5, r.uncertainty_s)
    assert abs(r.unix_s - time.time()) < 1.0


def test_the_streams_resolve_with_their_channels_units_and_a_stable_source_id():
    name = stream_name()
    outlets = LslOutlets("8c1e-station", rate_hz=1000, name=name)
    try:
        state = pylsl.resolve_bypred(f"name='{name}_state' and type='{STATE_STREAM_TYPE}'",
                                     timeout=10.0)
        markers = pylsl.resolve_bypred(
            f"name='{name}_markers' and type='{MARKER_STREAM_TYPE}'", timeout=10.0)
        assert len(state) == 1 and len(markers) == 1
        assert state[0].source_id() == source_id("8c1e-station", "state")
        assert markers[0].source_id() == source_id("8c1e-station", "markers")
        assert source_id("8c1e-station", "state") != source_id("other", "state")
        assert state[0].channel_count() == len(STATE_CHANNELS) == 14
        assert state[0].nominal_srate() == 1000
        assert markers[0].channel_format() == pylsl.cf_string
        assert markers[0].nominal_srate() == pylsl.IRREGULAR_RATE
        inlet = pylsl.StreamInlet(state[0])
        info = inlet.info(timeout=10.0)  # the full description, desc() included
        ch = info.desc().child("channels").child("channel")
        labels, units = [], []
        while not ch.empty():
            labels.append(ch.child_value("label"))
            units.append(ch.child_value("unit"))
            ch = ch.next_sibling()
        assert tuple(labels) == STATE_LABELS
        assert labels[:5] == ["t", "x", "y", "vx", "vy"] and labels[-1] == "phase"
        assert units[:5] == ["s", "m", "m", "m/s", "m/s"] and units[5:9] == ["N"] * 4
        codes = info.desc().child("phase_codes")
        assert {p: int(codes.child_value(p)) for p in PHASE_CODES} == PHASE_CODES
    finally:
        outlets.close()


def _stored(store: Store, session_id: int):
    trials = [t for b in store.blocks_of(session_id) for t in store.trials_of(b.id)]
    samples = [(t, s, c) for t in trials
               for s, c in zip(store.samples_of(t.id), store.sample_clocks_of(t.id))]
    return trials, samples


@pytest.mark.slow
def test_a_realtime_simulated_session_streams_every_stored_sample_and_its_markers(tmp_path):
    loaded = load_protocol(str(protocol_file(tmp_path, TINY)))
    store = Store.open(tmp_path / "lsl.db")
    outlets = LslOutlets(store.station_id, rate_hz=loaded.protocol.loop.recording_rate_hz,
                         name=stream_name())
    try:
        rx = _Receiver(outlets)
        engine = SessionEngine.create(store, loaded, "LSL-1", 11,
                                      input_source=InputSource.SIMULATED, synthetic=True)
        from station.model.participant import draw_population

        run_session(engine, draw_population(1, 11)[0],
                    realtime=RealtimeTrialRunner(1.0 / loaded.protocol.loop.rate_hz,
                                                 on_samples=outlets.push_samples),
                    timeline=SessionTimeline(store, outlets))
        rx.stop()
        sid = engine.session_id
        trials, stored = _stored(store, sid)
        events = store.events_of(sid)
        readings = store.clock_readings_of(sid)
    finally:
        outlets.close()
        store.close()

    # every stored sample exactly once, in order, the same values
    assert len(trials) == 2 and len(stored) > 1000
    assert len(rx.samples) == len(stored) == outlets.samples_pushed
    got = np.array(rx.samples)
    want = np.array([[s[c.column] if c.column != SampleColumn.PHASE else PHASE_CODES[s[1]]
                      for c in STATE_CHANNELS] for _, s, _ in stored], dtype=float)
    np.testing.assert_array_equal(np.nan_to_num(got, nan=-999), np.nan_to_num(want, nan=-999))
    assert np.all(np.diff(rx.stamps) > 0)

    # the stored clock readings align the stored samples with the inlet's timestamps
    assert [r.reason for r in readings] == ["session_start", "block_start"]
    offset = readings[-1].lsl_clock_s - readings[-1].station_clock_s
    aligned = np.array([clock_s + offset for _, _, clock_s in stored])
    err = np.abs(np.array(rx.stamps) - aligned)
    assert np.percentile(err, 99) < 1e-3, np.percentile(err, [50, 99, 100])
    for t in trials:
        assert t.onset_clock_s == next(c for tt, _, c in stored if tt.id == t.id)

    # the markers follow the events and trials tables
    texts = [m for _, m in rx.marker_list]
    names = [m.split()[0] for m in texts]
    assert names[0] == "session_start" and texts[0] == f"session_start session={sid}"
    assert texts[1] == "block_start individual block=0"
    assert names[-1] == "session_end" and texts[-1] == "session_end completed"
    for t in trials:
        assert f"target_onset {t.id} D={t.target_distance_m:.4f} " \
               f"W={t.target_width_m:.4f} ID={t.index_of_difficulty:.3f}" in texts
        assert f"trial_end {t.outcome} {t.id}" in texts
        assert (f"movement_onset {t.id}" in texts) == (t.onset_s is not None)
        assert (f"target_entered {t.id}" in texts) == (t.target_entry_s is not None)
    assert names.count("trial_armed") == names.count("target_onset") == len(trials)
    kinds = [e.kind for e in events]
    assert names.count("tlx_submitted") == kinds.count("tlx_submitted") == 1
    assert names.count("break_start") == kinds.count("session_break") == 1
    assert names.count("block_start") == kinds.count("session_running") == 1
    stamps = [s for s, _ in rx.marker_list]
    assert stamps == sorted(stamps)
    onset = dict(zip(texts, stamps))
    for t in trials:  # target onset is stamped at the trial's first sample
        key = next(m for m in texts if m.startswith(f"target_onset {t.id} "))
        assert abs(onset[key] - (t.onset_clock_s + offset)) < 1e-6


@pytest.mark.slow
def test_the_loop_process_stamps_each_sample_at_its_step_and_its_parent_pushes_them(tmp_path):
    from station.loop.messages import SAMPLE_CHUNK
    from station.loop.process import LoopProcess
    from station.model.participant import draw_population

    loaded = load_protocol(str(protocol_file(tmp_path, TINY)))
    p = loaded.protocol
    store = Store.open(tmp_path / "loop.db")
    engine = SessionEngine.create(store, loaded, "LSL-2", 5, input_source=InputSource.SIMULATED)
    engine.consent(True)
    block = engine.start_block()
    planned = engine.pending_trials(block)[0]
    outlets = LslOutlets(store.station_id, rate_hz=p.loop.recording_rate_hz,
                         name=stream_name())
    done_q: queue.Queue = queue.Queue()
    lp = None
    try:
        rx = _Receiver(outlets)
        lp = LoopProcess(p.loop.rate_hz, p.plant.mass_kg, p.plant.damping_n_s_per_m,
                         ("simulated", draw_population(1, 5)[0], 5), on_trial=done_q.put,
                         record_every=p.loop.rate_hz // p.loop.recording_rate_hz,
                         start_xy=tuple(p.task.start_m), on_samples=outlets.push_samples)
        lp.post("arm", engine.trial_setup(planned))
        done = done_q.get(timeout=60)
        rx.stop()
        trial_id = engine.record_trial(planned, done, store.now())
        stored = store.samples_of(trial_id)
        stored_clock_s = store.sample_clocks_of(trial_id)
        onset_clock_s = store.trials_of(block.id)[0].onset_clock_s
    finally:
        if lp is not None:
            lp.stop()
        outlets.close()
        store.close()
    assert len(done.samples) > SAMPLE_CHUNK  # chunks and a remainder
    assert len(done.clock_s) == len(done.samples) == len(stored) == len(rx.samples)
    assert onset_clock_s == done.clock_s[0]
    assert stored_clock_s == list(done.clock_s)
    assert rx.stamps == pytest.approx(list(done.clock_s), abs=1e-9)
    np.testing.assert_array_equal(np.array(rx.samples)[:, 1],
                                  [s[SampleColumn.X] for s in stored])
    steps = np.diff(done.clock_s)
    period = 1.0 / p.loop.recording_rate_hz
    assert abs(np.median(steps) - period) < 1e-4  # one stamp per recorded step
    jitter = np.abs(np.asarray(done.clock_s) - done.clock_s[0]
                    - np.array([s[0] for s in done.samples]))
    # a missed deadline of k skipped periods shifts the later steps by less than k + 1
    # periods (the runner re-anchors after it): at most 2 periods per skipped one
    assert np.percentile(jitter, 99) < 1e-3 + 2 * done.missed_deadlines * period


_BLOCKED = ("import sys; sys.modules['pylsl'] = None\n"
            "from station.cli import main\n"
            "sys.exit(main(sys.argv[1:]))\n")


def _without_pylsl(*argv: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    return subprocess.run([sys.executable, "-c", _BLOCKED, *argv], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


@pytest.mark.slow
def test_without_pylsl_simulate_lsl_is_one_error_line_and_touches_nothing(tmp_path):
    db = tmp_path / "none.db"
    r = _without_pylsl("simulate", "--protocol", "demo", "--db", str(db), "--lsl",
                       "--quiet", cwd=tmp_path)
    assert r.returncode == 1, r
    assert r.stdout == ""
    lines = r.stderr.splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("station: error: LSL needs pylsl")
    assert "pip install 'station[lsl]'" in lines[0]
    assert not db.exists()
    r = _without_pylsl("serve", "--db", str(db), "--port", "18931", "--lsl", cwd=tmp_path)
    assert r.returncode == 1 and r.stdout == "", r
    assert len(r.stderr.splitlines()) == 1, r.stderr
    assert r.stderr.startswith("station: error: LSL needs pylsl")
    assert not db.exists() and not (tmp_path / "none.db.token").exists()
    # without --lsl nothing changes: the same command runs
    r = _without_pylsl("simulate", "--protocol", str(protocol_file(tmp_path, TINY)), "--db",
                       str(db), "--quiet", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "completed" in r.stdout


@pytest.mark.slow
def test_the_live_station_streams_its_samples_and_the_controllers_markers(tmp_path):
    """A real StationController with LSL outlets: the loop process's parent pushes every
    stored sample, the controller's moments become markers (also break and session end)."""
    from conftest import wait_until

    from station.session.commands import Consent, Create, StartBlock, TlxPairs, TlxRatings
    from station.session.controller import StationController

    loaded = load_protocol(str(protocol_file(tmp_path, TINY)))
    store = Store.open(tmp_path / "live.db")
    outlets = LslOutlets(store.station_id, rate_hz=loaded.protocol.loop.recording_rate_hz,
                         name=stream_name())
    c = StationController(store, loaded, protocols={loaded.name: loaded}, udp_port=0,
                          lsl=outlets)
    c.start()
    try:
        rx = _Receiver(outlets)
        c.post(Create(code="LSL-LIVE", protocol=loaded.name, input_source="simulated", seed=4))
        c.post(Consent(agreed=True))
        c.post(StartBlock())
        wait_until(lambda: c.engine is not None and c.engine.status == "break", 60,
                   "the break after the block")
        c.post(TlxRatings(ratings={s: 50 for s in ("mental", "physical", "temporal",
                                                    "performance", "effort", "frustration")}))
        wait_until(lambda: c.view.session is not None and c.view.session.pairs, 10, "pairs")
        c.post(TlxPairs(choices=[(a, b, a) for a, b in c.view.session.pairs]))
        wait_until(lambda: c.engine.status == "completed", 20, "the session's end")
        c.wait_idle(10)
        rx.stop()
        sid = c.engine.session_id
        trials, stored = _stored(store, sid)
        readings = store.clock_readings_of(sid)
    finally:
        c.stop()
        outlets.close()
        store.close()
    assert len(trials) == 2
    assert len(rx.samples) == len(stored) > 1000
    offset = readings[-1].lsl_clock_s - readings[-1].station_clock_s
    err = np.abs(np.array(rx.stamps) - np.array([cs + offset for _, _, cs in stored]))
    assert np.percentile(err, 99) < 1e-3
    np.testing.assert_array_equal(np.array(rx.samples)[:, 1], [s[SampleColumn.X]
                                                              for _, s, _ in stored])
    texts = [m for _, m in rx.marker_list]
    ids = [t.id for t in trials]
    expected_start = [f"session_start session={sid}", "block_start individual block=0",
                      "trial_armed block=0 trial=0"]
    assert texts[:3] == expected_start, texts
    assert [m.split()[1] for m in texts if m.startswith("target_onset")] == [str(i) for i in ids]
    assert [m.split()[1:] for m in texts if m.startswith("trial_end")] == \
        [[t.outcome, str(t.id)] for t in trials]
    assert texts[-3:] == ["break_start block=0", "tlx_submitted block=0",
                          "session_end completed"], texts
    assert [r.reason for r in readings] == ["session_start", "block_start"]
    stamps = [s for s, _ in rx.marker_list]
    assert stamps == sorted(stamps)
