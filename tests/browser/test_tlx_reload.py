"""The NASA-TLX in a real browser against the real station: answers survive a reload, and
"recorded" is said only once the database has the row."""

from __future__ import annotations

import sqlite3

import pytest

from station.session.commands import Consent, Create, StartBlock
from station.tlx import SCALES
from station.ui.tlx_form import SUBMIT_LABEL, TITLES

from conftest import wait_until

from .conftest import TIMEOUT_MS, save_screenshot, tlx_button, wait_connected, wait_for_text

pytestmark = [pytest.mark.browser, pytest.mark.slow]
WAIT_S = TIMEOUT_MS / 1000

PROTOCOL = """
name = "tlx_reload"
title = "TLX reload"
description = "One short individual block, then the NASA-TLX."
participants_per_session = 1

[consent]
version = "t-1"
text = "Synthetic consent for the TLX reload test."

[timing]
hold_at_start_s = 0.1
dwell_s = 0.1
reach_timeout_s = 3.0
return_timeout_s = 1.0

[break]
duration_s = 600.0

[[blocks]]
kind = "individual"
repeats = 1
"""

ANSWERS = dict(zip(SCALES, (40, 15, 65, 90, 55, 10)))


def _tlx_rows(db) -> list[tuple]:
    conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        return conn.execute(f"SELECT {', '.join(SCALES)}, weighted_score FROM tlx").fetchall()
    finally:
        conn.close()


def test_tlx_answers_survive_a_reload_and_are_recorded_before_the_page_says_so(
        station_factory) -> None:
    station = station_factory("tlx_reload.toml", PROTOCOL)
    c = station.controller
    participant = station.open_page("participant")
    page = participant.page
    c.post(Create(code="TLX-R", input_source="simulated", seed=5))
    c.post(Consent(agreed=True))
    c.post(StartBlock())
    wait_until(lambda: c.view.session is not None and c.view.session.tlx_due, 120,
               "the break with the NASA-TLX due")
    submit = page.get_by_role("button", name=SUBMIT_LABEL)
    submit.wait_for(state="visible")
    for index, key in enumerate(SCALES):
        tlx_button(page, index, ANSWERS[key]).click()
        wait_for_text(page, f"your answer: {ANSWERS[key]}")
    wait_for_text(page, "All six scales answered.")
    # the station keeps the draft server-side (the worker has it once the view shows it)
    wait_until(lambda: dict(c.view.session.tlx_draft) == ANSWERS, WAIT_S, "the kept draft")
    assert _tlx_rows(station.db) == []  # given, not submitted: no result

    page.reload()
    wait_connected(page)
    submit = page.get_by_role("button", name=SUBMIT_LABEL)
    submit.wait_for(state="visible")
    wait_for_text(page, "All six scales answered.")
    for key, value in ANSWERS.items():
        wait_for_text(page, f"your answer: {value}")
        assert page.get_by_text(f"{TITLES[key]}").count() >= 1
    assert page.get_by_text("not answered yet", exact=True).count() == 0
    save_screenshot(page, "participant_tlx_after_reload")
    assert _tlx_rows(station.db) == []

    submit.click()
    recorded = page.get_by_text("The station recorded these ratings")
    recorded.wait_for(state="visible", timeout=TIMEOUT_MS)
    # the page says recorded: the row is in the file already (weighted once pairs are in)
    assert _tlx_rows(station.db) == [(*ANSWERS.values(), None)]
    for key, value in ANSWERS.items():
        wait_for_text(page, f"{TITLES[key]}: {value}")
    save_screenshot(page, "participant_tlx_recorded")

    # the pairwise comparisons follow in their own commit
    assert _pairs(station.db) == 0
    page.get_by_role("button", name="Continue", exact=True).click()
    pairs = c.view.session.pairs
    for index, (a, _b) in enumerate(pairs):
        wait_for_text(page, f"Pair {index + 1} of {len(pairs)}")
        page.get_by_role("button", name=TITLES[a], exact=True).click()
    wait_for_text(page, "The session is complete")  # the next screen follows the commit
    assert _pairs(station.db) == 15
    (row,) = _tlx_rows(station.db)
    assert row[-1] is not None  # the weighted score, set with the pairs


def _pairs(db) -> int:
    conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        return conn.execute("SELECT count(*) FROM tlx_pairs").fetchone()[0]
    finally:
        conn.close()
