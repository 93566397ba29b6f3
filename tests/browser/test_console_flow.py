"""The operator's flow in real browsers: only valid steps enabled, the reasons beside the
others, the get-ready, the live break countdown and the repeat of an individual block that
gave the fit too few successful trials; after Shut down both pages say so.

Browser-drag input with no drag: every trial times out quickly, so the individual block
gives the fit none of the 3 successes it needs and the repeat path is the way on.
"""

from __future__ import annotations

import os
import re
from datetime import datetime
from pathlib import Path

import pytest
from conftest import wait_until
from playwright.sync_api import expect

from station.vocabulary import SessionStatus

from .conftest import log_in, save_screenshot, wait_for_text

pytestmark = pytest.mark.browser

PROTOCOL = """
name = "flow"
title = "Console flow test"
description = "Fast trials: without a drag every trial times out."
participants_per_session = 1

[consent]
version = "flow-1"
text = "Synthetic consent for the console flow test."

[task]
distances_m = [0.1]
widths_m = [0.02, 0.03, 0.04]

[timing]
hold_at_start_s = 0.2
dwell_s = 0.1
reach_timeout_s = 0.5
return_timeout_s = 0.2
get_ready_s = 3.0

[break]
duration_s = 6.0
tlx = false

[tlx]
enabled = false

[fit]
min_successful_trials = 3

[[blocks]]
kind = "individual"
repeats = 1

[[blocks]]
kind = "robot_equal"
repeats = 1
"""

SHOTS = Path(os.environ.get("STATION_FLOW_SHOTS", "")) if os.environ.get(
    "STATION_FLOW_SHOTS") else None


def _shot(page, name: str) -> None:
    save_screenshot(page, name)
    if SHOTS is not None:  # a developer's look at the pages
        SHOTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(SHOTS / f"{name}.png"))


@pytest.mark.slow
def test_console_flow_get_ready_countdown_repeat_and_stop(station_factory):
    st = station_factory("flow.toml", PROTOCOL)
    c = st.controller
    operator, participant = st.open_page("operator").page, st.open_page().page
    log_in(operator, st.app.token)
    create = operator.get_by_role("button", name="Create session")
    create.wait_for(state="visible")
    start = operator.get_by_role("button", name="Start next block")
    expect(start).to_be_disabled()
    wait_for_text(operator, "Start next block: no session")
    create.click()
    wait_until(lambda: c.view.session is not None, 10, "the session")
    wait_for_text(operator, "waiting for the participant's consent")
    expect(create).to_be_disabled()
    _shot(operator, "flow_operator_registered")

    participant.get_by_role("button", name="I agree").click()
    expect(start).to_be_enabled()
    start.click()
    # get ready: the task without a target, the count from the page's drawing
    wait_for_text(participant, "Get ready")
    first = wait_for_text(participant, "The first target appears in").inner_text()
    _shot(participant, "flow_participant_get_ready")
    # all_inner_texts does not wait: the line may go away between two looks
    wait_until(lambda: participant.get_by_text("The first target appears in")
               .all_inner_texts() != [first], 10, "the get-ready count to change on screen")
    wait_until(lambda: c.view.session.get_ready is None, 15, "the end of the get-ready")
    started = [e for e in st.store.events_of(c.engine.session_id)
               if e.kind == "get_ready_started"]
    assert len(started) == 1 and started[0].detail["page_rendered"] is True
    # the block's first trial began only when the get-ready was over
    wait_until(lambda: st.store.count("trials") >= 1, 30, "the first stored trial")
    first_trial = min(t.started_at for b in c.engine.blocks()
                      for t in st.store.trials_of(b.id))
    gap = datetime.fromisoformat(first_trial) - datetime.fromisoformat(started[0].at)
    assert gap.total_seconds() >= 3.0 - 0.05, gap

    # every trial times out: the fit has 0 of 3; the break counts down live on both pages
    wait_until(lambda: c.view.session.status == SessionStatus.BREAK, 60, "the break")
    texts = set()
    wait_until(lambda: texts.add(participant.get_by_text(re.compile(r"^\d:\d\d$")).first
                                 .inner_text()) or len(texts) >= 2, 10,
               "the participant's countdown to change")
    wait_for_text(operator, "The fit needs 3 successful trials")
    repeat = operator.get_by_role("button", name="Repeat the individual block")
    expect(repeat).to_be_enabled()
    expect(start).to_be_disabled()
    expect(operator.get_by_role("button", name="Accept fit, allow robot blocks")).to_be_disabled()
    _shot(participant, "flow_participant_break")
    _shot(operator, "flow_operator_fit_short")
    repeat.click()
    wait_until(lambda: len(c.engine.blocks()) == 3, 10, "the repeated block")
    expect(start).to_be_enabled()
    wait_for_text(operator, "repeats the individual block")
    _shot(operator, "flow_operator_repeat")

    abort = operator.get_by_role("button", name="Abort session")
    abort.click()
    operator.get_by_role("button", name="Press again to confirm: Abort session").click()
    wait_for_text(participant, "The session has ended")  # not "the session is complete"
    assert participant.get_by_text("The session is complete").count() == 0
    wait_for_text(operator, "ended: aborted")
    _shot(participant, "flow_participant_ended")

    st.app.show_stopped()
    wait_for_text(participant, "The station has stopped")
    wait_for_text(operator, "Station stopped")
    _shot(participant, "flow_participant_stopped")
    _shot(operator, "flow_operator_stopped")
    st.app.server.stop()  # the page loses the server; the last word stays on it
    wait_for_text(participant, "Connecting")
    expect(participant.get_by_text("The station has stopped")).to_be_visible()
