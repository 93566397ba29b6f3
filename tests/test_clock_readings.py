"""The clock mapping in the store (no pylsl needed): ``clock_readings`` rows, the station
clock of every sample (``samples.clock_s``) and of each trial's onset, and what a reading
without pylsl stores."""

from __future__ import annotations

import time

import pytest

from station.errors import StoreError
from station.loop.lsl import measure_clocks
from station.session.timeline import SessionTimeline
from station.store.db import Store
from store_fixtures import make_samples, make_trial_row, populate
from station.vocabulary import CLOCK_READING_REASONS, ClockReadingReason


@pytest.fixture
def store(tmp_path):
    with Store.open(tmp_path / "clock.db") as s:
        yield s


def test_a_reading_is_stored_with_its_session_block_and_reason(store):
    ids = populate(store, trials_per_block=1, samples_per_trial=5)
    sid, bid = ids["sessions"][0], ids["blocks"][0]
    r = measure_clocks()
    assert r.uncertainty_s >= 0 and abs(r.station_s - time.monotonic()) < 1.0
    store.record_clock_reading(sid, ClockReadingReason.SESSION_START, station_clock_s=r.station_s,
                               lsl_clock_s=None, unix_s=r.unix_s, uncertainty_s=r.uncertainty_s)
    store.record_clock_reading(sid, "block_start", station_clock_s=1.5, lsl_clock_s=1.5,
                               unix_s=1e9, uncertainty_s=1e-6, block_id=bid)
    rows = store.clock_readings_of(sid)
    assert [(x.reason, x.block_id) for x in rows] == [("session_start", None),
                                                            ("block_start", bid)]
    assert rows[0].lsl_clock_s is None and rows[0].station_clock_s == r.station_s
    assert set(CLOCK_READING_REASONS) == {"session_start", "block_start"}
    with pytest.raises(StoreError):
        store.record_clock_reading(sid, "whenever", station_clock_s=0.0, lsl_clock_s=None,
                                   unix_s=0.0, uncertainty_s=0.0)
    with pytest.raises(StoreError):
        store.record_clock_reading(sid + 99, "session_start", station_clock_s=0.0,
                                   lsl_clock_s=None, unix_s=0.0, uncertainty_s=0.0)


def test_samples_keep_their_step_clock_and_a_mismatch_writes_nothing(store):
    ids = populate(store, trials_per_block=1, samples_per_trial=5)
    bid = ids["blocks"][0]
    samples = make_samples(4)
    stamps = [100.0, 100.001, 100.002, 100.0035]
    tid = store.write_trial({**make_trial_row(bid, 7), "onset_clock_s": stamps[0]}, samples,
                            clock_s=stamps)
    assert store.sample_clocks_of(tid) == stamps
    assert [t for t in store.trials_of(bid) if t.id == tid][0].onset_clock_s == 100.0
    # written without stamps (station simulate): null
    assert store.sample_clocks_of(ids["trials"][0]) == [None] * 5
    n = store.count("samples")
    with pytest.raises(StoreError):
        store.write_trial(make_trial_row(bid, 8), samples, clock_s=stamps[:3])
    assert store.count("samples") == n


def test_the_timeline_reads_the_clocks_without_lsl_and_survives_a_failing_store(store, capsys):
    ids = populate(store, trials_per_block=1, samples_per_trial=5)
    sid = ids["sessions"][0]
    timeline = SessionTimeline(store)  # no outlets: clock readings only, no markers
    timeline.session_start(sid)
    timeline.block_start(sid, store.blocks_of(sid)[0])
    assert [r.reason for r in store.clock_readings_of(sid)] == ["session_start",
                                                                  "block_start"]
    timeline.session_start(sid + 99)  # the store refuses: stderr, no exception
    assert "clock reading (session_start) not stored" in capsys.readouterr().err
