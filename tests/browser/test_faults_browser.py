"""Browsers that go away during a session (real headless Chromium against `station serve`).

* The participant's browser closes mid-trial (browser drag input): the running trial ends
  ``aborted`` and is stored, the block pauses, the operator's page shows why; after the
  participant's page is back and the operator presses Continue the block goes on and the
  aborted trial is repeated at the end of the block (same condition, ``repeat_of_ordinal``).
* The operator's browser closes while a block runs (simulated participant as input): the
  session goes on recording; a new page gets no console until the token is entered, then
  the console is back and shows the running session.

The protocol is short (trials time out after 3 s when nobody drags) so a block ends in
well under a minute; 3 s (not less) leaves the disconnect time to pause the block before
the running trial would time out on a loaded machine.
"""

from __future__ import annotations

import sqlite3
import time

import pytest
from conftest import wait_until

from station.session.commands import Consent, Create, StartBlock
from station.vocabulary import Phase, SessionStatus

from .conftest import log_in, wait_for_text

pytestmark = pytest.mark.browser

PROTOCOL = """
name = "faults"
title = "Browser fault test"
description = "Fast trials: without a drag every trial times out after 3 s."
participants_per_session = 1

[consent]
version = "f-1"
text = "Synthetic consent for the browser fault test."

[timing]
hold_at_start_s = 0.2
dwell_s = 0.1
reach_timeout_s = 3.0
return_timeout_s = 0.3

[break]
duration_s = 1.0

[fit]
min_successful_trials = 3

[[blocks]]
kind = "individual"
repeats = 1

[[blocks]]
kind = "robot_equal"
repeats = 1
"""


@pytest.fixture
def station(station_factory):
    """The short protocol's station, and ``open_page()`` -> (context, page)."""
    st = station_factory("faults.toml", PROTOCOL)

    def open_page():
        opened = st.open_page()
        return opened.context, opened.page

    return st.app, st.controller, st.db, open_page


def _trials(db):
    conn = sqlite3.connect(db)
    try:
        return conn.execute("SELECT ordinal, outcome, condition_index, repeat_of_ordinal FROM "
                            "trials ORDER BY ordinal").fetchall()
    finally:
        conn.close()


@pytest.mark.slow
def test_participant_disconnect_mid_trial_aborts_and_repeats_the_trial(station):
    app, controller, db, open_page = station
    _, operator = open_page()
    p_context, participant = open_page()
    log_in(operator, app.token)
    operator.get_by_role("button", name="Create session").wait_for(state="visible")
    controller.post(Create(code="P-FAULT", input_source="browser", seed=8))
    controller.wait_idle()
    participant.get_by_role("button", name="I agree").click()
    wait_until(lambda: controller.view.session.status == SessionStatus.CONSENTED, 10, "consent")
    operator.get_by_role("button", name="Start next block").click()
    wait_for_text(participant, "Reach the red target")
    # let one trial finish, then close the participant's browser during the next reach
    wait_until(lambda: len(_trials(db)) >= 1, 20, "the first trial")
    wait_until(lambda: controller.loop.snapshot.phase == Phase.REACH, 10, "a trial's reach")
    running = controller.loop.snapshot.tag.ordinal
    p_context.close()
    wait_until(lambda: controller.view.session.paused, 10, "the pause")
    wait_until(lambda: any(t[0] == running for t in _trials(db)), 10, "the aborted trial's row")
    aborted = next(t for t in _trials(db) if t[0] == running)
    assert aborted[1] == "aborted"
    assert "participant's browser disconnected" in controller.view.message
    wait_for_text(operator, "participant's browser disconnected")
    # nothing runs while paused
    n = len(_trials(db))
    time.sleep(2.0)
    assert len(_trials(db)) == n

    _, participant = open_page()  # the participant's page is back: it waits while paused
    wait_for_text(participant, "Please wait")
    operator.get_by_role("button", name="Continue").click()
    wait_for_text(participant, "Reach the red target")
    wait_until(lambda: controller.view.session.status == SessionStatus.BREAK, 120,
               "the end of the block")
    trials = _trials(db)
    assert [t[0] for t in trials] == list(range(10))  # 9 planned + 1 repeat, none twice
    repeat = trials[-1]
    assert repeat[3] == running and repeat[2] == aborted[2]  # same condition, later
    assert repeat[1] != "aborted"
    assert sum(t[1] == "aborted" for t in trials) == 1
    conn = sqlite3.connect(db)
    kinds = [r[0] for r in conn.execute("SELECT kind FROM events ORDER BY id")]
    conn.close()
    assert "client_disconnected" in kinds and "session_paused" in kinds
    assert kinds.index("session_paused") > kinds.index("client_disconnected")


@pytest.mark.slow
def test_operator_browser_closing_leaves_the_session_running(station):
    app, controller, db, open_page = station
    o_context, operator = open_page()
    _, participant = open_page()
    log_in(operator, app.token)
    operator.get_by_role("button", name="Create session").wait_for(state="visible")
    controller.post(Create(code="P-OPCLOSE", input_source="simulated", seed=9))
    controller.post(Consent(agreed=True))
    controller.post(StartBlock())
    wait_until(lambda: len(_trials(db)) >= 1, 30, "a first trial")
    o_context.close()
    n = len(_trials(db))
    wait_until(lambda: len(_trials(db)) >= n + 2, 30, "trials recorded without an operator")
    assert controller.view.session.status == SessionStatus.RUNNING
    assert not controller.view.session.paused
    assert sum(st.role == "operator" for st in app.clients.values()) == 0

    _, again = open_page()
    time.sleep(1.0)
    assert again.get_by_role("button", name="Start next block").count() == 0
    log_in(again, app.token)
    again.get_by_role("button", name="Start next block").wait_for(state="visible")
    wait_for_text(again, "P-OPCLOSE")  # the status shows the running session
    assert participant.get_by_role("button", name="Start next block").count() == 0
    wait_until(lambda: controller.view.session.status == SessionStatus.BREAK, 120,
               "the end of the block")
