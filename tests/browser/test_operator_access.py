"""Operator login on real pages: wrong tokens are refused, participants never see the console."""

from __future__ import annotations

import pytest
from playwright.sync_api import expect

from .conftest import TIMEOUT_MS, wait_for_text

pytestmark = pytest.mark.browser
CONSOLE_BUTTONS = ("Show consent", "Show task", "Show NASA-TLX", "Start break")


def log_in(page, token: str) -> None:
    """Open the Operator folder, type ``token`` and press the button."""
    button = page.get_by_role("button", name="Log in as operator")
    if not button.is_visible():
        page.get_by_text("Operator", exact=True).click()
    button.wait_for(state="visible")
    field = page.get_by_role("textbox").last  # the token field is the panel's last text input
    field.fill(token)
    field.press("Tab")  # commit the value before the click is sent
    button.click()


def assert_no_console(page) -> None:
    for label in CONSOLE_BUTTONS:
        assert page.get_by_role("button", name=label).count() == 0, f"{label!r} leaked to a participant"


def test_wrong_token_refused_and_console_only_on_operator(page_factory, app, operator_token) -> None:
    participant = page_factory("participant")
    wait_for_text(participant.page, "Reach the red target")

    log_in(participant.page, "not-the-token")
    wait_for_text(participant.page, "Wrong token. Access refused.")
    assert participant.screen.screen == "task"
    assert not app.consoles
    assert_no_console(participant.page)

    operator = page_factory("operator")
    log_in(operator.page, operator_token)
    for label in CONSOLE_BUTTONS:
        expect(operator.page.get_by_role("button", name=label)).to_be_visible(timeout=TIMEOUT_MS)
    assert list(app.consoles) == [operator.screen.client.client_id]
    # The operator's participant view is gone; the participant is untouched.
    expect(operator.page.get_by_text("Reach the red target")).to_have_count(0)
    assert_no_console(participant.page)

    # The console drives the participant: Show consent reaches the participant only.
    operator.page.get_by_role("button", name="Show consent").click()
    wait_for_text(participant.page, "Do you agree to take part?")
    participant.page.get_by_role("button", name="I agree", exact=True).click()
    wait_for_text(operator.page, "Answers logged")
    assert_no_console(participant.page)
    assert any(entry["kind"] == "consent" and entry["value"] is True for entry in app.log)

    # Neither page talked to any host but the station.
    station = f"127.0.0.1:{app.port}"
    assert participant.hosts() == {station}
    assert operator.hosts() == {station}


def test_pages_request_only_the_station(page_factory, app) -> None:
    participant = page_factory("participant")
    wait_for_text(participant.page, "Reach the red target")
    participant.screen.show_tlx(lambda ratings: None)
    wait_for_text(participant.page, "Submit ratings")
    urls = participant.requests
    assert urls, "no requests were recorded"
    assert any(url.startswith("ws://") for url in urls), "websocket not recorded"
    assert participant.hosts() == {f"127.0.0.1:{app.port}"}, urls
