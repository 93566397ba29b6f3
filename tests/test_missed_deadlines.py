"""A trial in which the loop cannot keep time (loop.max_missed_per_trial) is aborted with
reason ``missed_deadlines``, the block pauses until the operator continues it, and the
trial is repeated at the end of the block.

The stall is real: the loop process is stopped with SIGSTOP while a trial runs, so the
runner finds the passed deadlines when it is continued and counts them as missed.
"""

from __future__ import annotations

import os
import signal
import time

import pytest
from conftest import wait_until

from station.session.commands import Consent, Create, StartBlock, Unpause
from store_fixtures import raw_connection
from station.vocabulary import PauseReason, SessionStatus

PROTOCOL = """
name = "missed_tiny"
title = "Three trials with a low limit of missed deadlines"
description = "One individual block of three trials."
participants_per_session = 1

[consent]
version = "t-1"
text = "A test."

[task]
distances_m = [0.15]
widths_m = [0.02, 0.03, 0.04]

[timing]
get_ready_s = 0.2

[loop]
max_missed_per_trial = 200

[break]
tlx = false

[tlx]
enabled = false

[[blocks]]
kind = "individual"
repeats = 1
"""


@pytest.mark.slow
def test_a_trial_the_loop_cannot_keep_time_in_is_aborted_paused_and_repeated(live_station):
    st = live_station("missed_tiny.toml", protocol_text=PROTOCOL, port=None)
    c = st.controller
    c.post(Create(code="P-MISS", protocol="missed_tiny", input_source="simulated", seed=3))
    c.post(Consent(agreed=True))
    c.post(StartBlock())
    wait_until(lambda: c.loop is not None and c.view.session is not None
               and c.view.session.trial is not None and c.loop.snapshot is not None
               and c.loop.snapshot.phase == "reach", 30, "a trial in its reach")
    first = c.view.session.trial.ordinal
    pid = c.loop.proc.pid
    # 0.5 s without a step: ~500 deadlines pass. The limit (200) leaves a loaded machine
    # 200 ms of its own stalls per trial, so only this stall aborts a trial.
    os.kill(pid, signal.SIGSTOP)
    try:
        time.sleep(0.5)  # the stall itself, not a wait for a state
    finally:
        os.kill(pid, signal.SIGCONT)
    wait_until(lambda: c.view.session.status == SessionStatus.PAUSED, 20, "the pause")
    assert c.view.session.pause_reason == PauseReason.MISSED_DEADLINES
    assert "missed" in c.view.message and "Continue" in c.view.message
    conn = raw_connection(st.store)
    aborted = conn.execute("SELECT ordinal, outcome, abort_reason, missed_deadlines FROM trials "
                           "WHERE outcome = 'aborted'").fetchall()
    assert len(aborted) == 1
    ordinal, _, reason, missed = aborted[0]
    assert (ordinal, reason) == (first, "missed_deadlines") and missed >= 200
    paused = conn.execute("SELECT detail FROM events WHERE kind = 'session_paused'").fetchall()
    assert any('"missed_deadlines"' in d for (d,) in paused)
    c.post(Unpause())
    c.wait_idle(timeout=30.0)  # the block runs again before the wait below looks
    assert c.engine.status == SessionStatus.RUNNING
    wait_until(lambda: c.engine.status in (SessionStatus.COMPLETED, SessionStatus.BREAK,
                                                   SessionStatus.FITTING)
                       or (c.engine.status == SessionStatus.PAUSED and c.view.message), 60,
                       "the block's end")
    assert c.engine.status != SessionStatus.PAUSED, f"paused again: {c.view.message}"
    rows = conn.execute("SELECT ordinal, outcome FROM trials ORDER BY ordinal").fetchall()
    assert [r[0] for r in rows] == [0, 1, 2, 3]  # three planned + the repeat at the end
    assert sum(1 for r in rows if r[1] == "aborted") == 1
