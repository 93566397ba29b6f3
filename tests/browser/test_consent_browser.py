"""The participant's consent screen on a real station shows the protocol's text for the
session's input: for a browser drag, no handle and no emergency stop."""

from __future__ import annotations

import pytest
from conftest import wait_until

from station.protocol.load import load_protocol
from station.session.commands import Create
from station.vocabulary import InputSource

from .conftest import TIMEOUT_MS, log_in, save_screenshot, wait_for_text

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def test_browser_session_shows_the_browser_drag_consent(station_factory) -> None:
    station = station_factory("demo")
    participant = station.open_page("participant")
    operator = station.open_page("operator")
    log_in(operator.page, station.app.token)
    operator.page.get_by_role("button", name="Create session").wait_for(state="visible")
    station.controller.post(Create(code="P-CONSENT", protocol="demo",
                                   input_source=InputSource.BROWSER, seed=1))
    consent = load_protocol("demo").protocol.consent
    browser_text = consent.text_for(InputSource.BROWSER)
    wait_until(lambda: station.controller.view.session is not None, TIMEOUT_MS / 1000, "the session")
    assert station.controller.view.session.consent_text == browser_text
    wait_for_text(participant.page, "by dragging it with the mouse")
    assert participant.page.get_by_text("emergency").count() == 0
    save_screenshot(participant.page, "participant_consent_browser")
    save_screenshot(operator.page, "operator_after_create")
