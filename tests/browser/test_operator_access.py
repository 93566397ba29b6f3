"""Operator login on real pages: wrong tokens are refused, participants never see the console.

The console is the real :class:`~station.ui.console.OperatorPanel` of `station serve`.
"""

from __future__ import annotations

import pytest
from conftest import wait_until
from playwright.sync_api import expect

from station.session.view import Screen
from station.vocabulary import SessionStatus

from .conftest import TIMEOUT_MS, log_in, wait_for_text

pytestmark = pytest.mark.browser
CONSOLE_BUTTONS = ("Create session", "Start next block", "Abort session", "Download database")
"""Buttons of the console's open folders (the Station folder with Shut down starts closed)."""


def assert_no_console(page) -> None:
    for label in CONSOLE_BUTTONS:
        assert page.get_by_role("button", name=label).count() == 0, f"{label!r} leaked to a participant"


@pytest.mark.slow
def test_wrong_token_refused_and_console_only_on_operator(station_factory) -> None:
    station = station_factory("demo")
    app, controller = station.app, station.controller
    participant = station.open_page("participant")
    wait_for_text(participant.page, "Please wait")

    log_in(participant.page, "not-the-token")
    wait_for_text(participant.page, "Wrong token. Access refused.")
    assert participant.screen.screen == Screen.WAITING
    assert station.operators() == []
    assert_no_console(participant.page)

    operator = station.open_page("operator")
    log_in(operator.page, app.token)
    for label in CONSOLE_BUTTONS:
        expect(operator.page.get_by_role("button", name=label)).to_be_visible(timeout=TIMEOUT_MS)
    assert station.operators() == [operator.client_id]
    # The operator's participant view is gone; the participant is untouched.
    expect(operator.page.get_by_text("Please wait")).to_have_count(0)
    assert_no_console(participant.page)

    # The console drives the participant: a new session's consent reaches the participant
    # only, and the answer reaches the controller and the operator's status panel.
    operator.page.get_by_role("button", name="Create session").click()
    wait_until(lambda: controller.view.session is not None, 30, "the new session")
    consent = controller.engine.protocol.consent.text.splitlines()[0][:40]
    wait_for_text(participant.page, consent)
    assert operator.page.get_by_role("button", name="I agree", exact=True).count() == 0
    participant.page.get_by_role("button", name="I agree", exact=True).click()
    wait_until(lambda: controller.view.session.status == SessionStatus.CONSENTED, 10,
               "the consent")
    wait_for_text(operator.page, "consent given; ready for the first block")
    assert_no_console(participant.page)

    # Neither page talked to any host but the station.
    host = f"127.0.0.1:{app.port}"
    assert participant.hosts() == {host}
    assert operator.hosts() == {host}


def test_pages_request_only_the_station(page_factory, idle_station) -> None:
    participant = page_factory("participant")
    wait_for_text(participant.page, "Please wait")
    participant.screen.show_tlx(lambda ratings: None)
    wait_for_text(participant.page, "Submit ratings")
    urls = participant.requests
    assert urls, "no requests were recorded"
    assert any(url.startswith("ws://") for url in urls), "websocket not recorded"
    assert participant.hosts() == {f"127.0.0.1:{idle_station.app.port}"}, urls
