"""Operator login hygiene on real pages: the token field is masked, Enter logs in, every
attempt is in ``events`` without the token, and the lockout holds per address across a
reload."""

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
    wrong = [f"wrong-token-{i}" for i in range(5)]
    for i, token in enumerate(wrong):
        enter_token(page, token)
        wait_until(lambda: len(stored_events(station.db, "operator_login_failed")) == i + 1, WAIT_S,
                   f"failed login {i + 1} in events")
    wait_for_text(page, "Locked for 60 s")
    save_screenshot(page, "login_locked")
    failed = stored_events(station.db, "operator_login_failed")
    assert [f["reason"] for f in failed] == ["wrong token"] * 5
    assert all(f["address"] == "127.0.0.1" for f in failed)
    assert failed[-1]["locked_s"] > 0 and failed[0]["locked_s"] == 0

    # a reload is a new client from the same address: no new tries, even with the right token
    page.reload()
    wait_connected(page)
    enter_token(page, station.app.token)
    wait_for_text(page, "Too many wrong tokens. Try again in")
    assert station.operators() == [operator.client_id]
    failed = wait_until(lambda: [f for f in stored_events(station.db, "operator_login_failed")
                                 if f["reason"] == "locked out"], WAIT_S, "the refused login")
    assert failed[0]["address"] == "127.0.0.1"
    # the token text (right or wrong) is never stored
    text = _all_event_text(station.db)
    assert station.app.token not in text
    assert not any(token in text for token in wrong)
