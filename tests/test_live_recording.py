"""What the live station stores per trial: every sample of the loop, and real wall times.

A real `StationController` (the loop in its own process, the simulated participant as input,
a real SQLite file) runs the first trials of a demo block at real time. For each stored
trial:

* no sample is lost (also not of a trial cut short by a pause): ``n_samples`` = the rows in ``samples`` = duration x recording rate + 1
  (the state at target onset is sample 0), and the sample times step by exactly one
  recording period from 0 to ``duration_s``;
* ``started_at``/``ended_at`` are the wall-clock moments of target onset and of the end
  (not the moment of storing): their difference is the trial's loop time plus one period
  per missed deadline, and consecutive trials do not overlap.
"""

from __future__ import annotations

import datetime as dt
import math
import sqlite3
import time

import pytest
from conftest import wait_until

from station.loop.messages import SAMPLE_CHUNK
from station.protocol.load import load_protocol
from station.session.commands import Abort, Consent, Create, Pause, StartBlock
from station.session.controller import StationController
from station.store.db import Store


def _seconds(iso: str) -> float:
    return dt.datetime.fromisoformat(iso.replace("Z", "+00:00")).timestamp()


@pytest.mark.slow
def test_live_trials_keep_every_sample_and_their_wall_times(tmp_path):
    db = tmp_path / "live.db"
    store = Store.open(db)
    demo = load_protocol("demo")
    loop = demo.protocol.loop
    rate_hz, rec_hz = loop.rate_hz, loop.recording_rate_hz
    hold_s = demo.protocol.timing.hold_at_start_s
    c = StationController(store, demo, protocols={"demo": demo}, udp_port=0)
    c.start()
    t_before = time.time()
    try:
        c.post(Create(code="LIVE-1", protocol="demo", input_source="simulated", seed=3))
        c.post(Consent(agreed=True))
        c.post(StartBlock())
        wait_until(lambda: store.count("trials") >= 3, 120, "three stored trials")
        # pause in the middle of a trial: it ends 'aborted' with what it recorded (by
        # then at least one chunk of samples has gone to the parent, the rest comes with it)
        wait_until(lambda: c.loop.snapshot.phase in ("reach", "dwell") and
                   c.loop.snapshot.trial_t > 0.6, 60, "the middle of a trial")
        n_before = store.count("trials")
        c.post(Pause())
        wait_until(lambda: store.count("trials") > n_before, 30, "the aborted trial's row")
        c.post(Abort(reason="test over"))
        c.wait_idle(30)
    finally:
        c.stop()
    t_after = time.time()
    store.close()

    conn = sqlite3.connect(db)
    rows = conn.execute("SELECT id, n_samples, duration_s, missed_deadlines, started_at, "
                        "ended_at, outcome FROM trials ORDER BY id").fetchall()
    finished = [r for r in rows if r[6] != "aborted"]
    assert len(finished) >= 3
    aborted = [r for r in rows if r[6] == "aborted"]
    assert len(aborted) == 1 and aborted[0][2] > 0.6
    assert aborted[0][1] > SAMPLE_CHUNK >= 100  # chunks and a remainder
    period = 1.0 / rec_hz
    previous_end = None
    for tid, n, duration_s, missed, started_at, ended_at, _ in rows:
        ts = [r[0] for r in conn.execute("SELECT t FROM samples WHERE trial_id = ? "
                                         "ORDER BY rowid", (tid,))]
        assert len(ts) == n == math.floor(duration_s * rec_hz + 1e-6) + 1
        assert ts[0] == 0.0 and abs(ts[-1] - duration_s) < period
        steps = [b - a for a, b in zip(ts, ts[1:])]
        assert max(abs(s - period) for s in steps) < 1e-9
        start, end = _seconds(started_at), _seconds(ended_at)
        assert t_before - 0.01 <= start < end <= t_after + 0.01
        # loop time + the periods of the missed deadlines (ms-truncated stamps)
        assert abs((end - start) - (duration_s + missed / rate_hz)) < 0.005
        if previous_end is not None:
            # the next trial's target appears after the hold at the start dot
            assert start - previous_end >= hold_s - 0.005
        previous_end = end
    conn.close()
