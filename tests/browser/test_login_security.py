"""Operator login hygiene on real pages: the token field is masked, Enter logs in, failed
attempts are in ``events`` (coalesced, one row per lock window) without the token, the
lockout is per page and counts down, and it never delays another page's login."""

from __future__ import annotations

import sqlite3

import pytest
from conftest import wait_until
from playwright.sync_api import expect

from .conftest import (TIMEOUT_MS, enter_token, save_screenshot, stored_events, wait_connected,
                       wait_for_text)

pytestmark = [pytest.mark.browser, pytest.mark.slow]
WAIT_S = TIMEOUT_MS / 1000


def _all_event_text(db) -> str:
    conn = sqlite3.connect(db)
    try:
        return "\n".join(str(r) for r in conn.execute("SELECT kind, detail FROM events"))
    finally:
        conn.close()


def test_masked_token_enter_logs_in_and_attempts_arestored_events(station_factory) -> None:
    station = station_factory("demo")
    operator = station.open_page("operator")
    enter_token(operator.page, station.app.token)  # Enter, no click
    expect(operator.page.get_by_role("button", name="Create session")).to_be_visible()
    assert station.operators() == [operator.client_id]
    logins = wait_until(lambda: stored_events(station.db, "operator_login"), WAIT_S, "the login event")
    assert logins[-1]["address"] == "127.0.0.1" and logins[-1]["client_id"] == operator.client_id

    intruder = station.open_page("participant")
    page = intruder.page
    wrong = [f"wrong-token-{i}" for i in range(6)]
    for token in wrong[:4]:
        enter_token(page, token)
        wait_for_text(page, "Wrong token. Access refused.")
    enter_token(page, wrong[4])  # the fifth locks this page
    wait_for_text(page, "Too many wrong tokens. Try again in")
    save_screenshot(page, "login_locked")
    # coalesced: one row for the five wrong tokens that locked the page
    failed = wait_until(lambda: stored_events(station.db, "operator_login_failed"), WAIT_S,
                        "the lockout's row")
    assert [(f["count"], f["reason"], f["address"]) for f in failed] == \
        [(5, "wrong token", "127.0.0.1")]
    assert failed[0]["locked_s"] > 0
    # the countdown ticks (it used to freeze at its first number)
    first = page.get_by_text("Too many wrong tokens. Try again in").inner_text()
    wait_until(lambda: page.get_by_text("Too many wrong tokens. Try again in").inner_text()
               != first, WAIT_S, "the countdown to tick")
    enter_token(page, wrong[5])  # refused while locked: counted, no row of its own
    # the lockout is per page: another page on the same machine (a reload is a new page)
    # logs in at once with the right token; the locked page could not delay it
    other = station.open_page("second operator")
    enter_token(other.page, station.app.token)
    wait_until(lambda: other.client_id in station.operators(), WAIT_S, "the other page's login")
    expect(other.page.get_by_role("button", name="Create session")).to_be_visible(
        timeout=TIMEOUT_MS)
    assert len(stored_events(station.db, "operator_login_failed")) == 1
    # the locked page goes away: its refused click is reported then, in one row
    page.close()
    failed = wait_until(lambda: stored_events(station.db, "operator_login_failed")[1:],
                        WAIT_S, "the last report")
    assert [(f["count"], f["refused_while_locked"]) for f in failed] == [(0, 1)]
    # the token text (right or wrong) is never stored
    text = _all_event_text(station.db)
    assert station.app.token not in text
    assert not any(token in text for token in wrong)
