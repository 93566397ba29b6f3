"""A one-participant session binds its participant screen, walked on real pages: the
operator and two participant pages. The first participant page gets the consent; the other
says "Screen N, not assigned" and shows no form; the operator moves the screen to it in
Participants, and then only it gets the form."""

from __future__ import annotations

import pytest
from conftest import wait_until

from station.session.commands import Create
from station.vocabulary import InputSource

from .conftest import TIMEOUT_MS, log_in, save_screenshot, stored_events, wait_for_text

pytestmark = [pytest.mark.browser, pytest.mark.slow]
WAIT_S = TIMEOUT_MS / 1000


def test_only_the_bound_page_gets_the_consent_and_the_operator_can_move_it(station_factory):
    station = station_factory("demo")
    operator = station.open_page("operator")
    log_in(operator.page, station.app.token)
    operator.page.get_by_role("button", name="Create session").wait_for(state="visible")
    first = station.open_page("participant")
    second = station.open_page("second page")
    station.controller.post(Create(code="P-ONE-SCREEN", protocol="demo",
                                   input_source=InputSource.BROWSER, seed=5))
    wait_for_text(first.page, "I agree")
    wait_for_text(second.page, f"Screen {second.client_id}, not assigned")
    assert second.page.get_by_role("button", name="I agree").count() == 0
    assert station.controller.view.session.page == first.client_id
    wait_for_text(operator.page, "The participant's screen is")
    save_screenshot(operator.page, "one_screen_operator_first_page")
    save_screenshot(first.page, "one_screen_first_page_consent")
    save_screenshot(second.page, "one_screen_second_page_not_assigned")
    # the operator chooses the second page in Participants
    dropdown = operator.page.get_by_label("Participant's screen")
    dropdown.click()
    operator.page.get_by_role("option", name=f"screen {second.client_id} ").click()
    wait_until(lambda: station.controller.view.session.page == second.client_id, WAIT_S,
               "the operator's choice")
    wait_for_text(second.page, "I agree")
    wait_for_text(first.page, f"Screen {first.client_id}, not assigned")
    assert first.page.get_by_role("button", name="I agree").count() == 0
    save_screenshot(operator.page, "one_screen_operator_second_page")
    save_screenshot(first.page, "one_screen_first_page_not_assigned")
    second.page.get_by_role("button", name="I agree").click()
    wait_until(lambda: station.controller.view.session.status != "registered", WAIT_S,
               "the consent")
    assigned = stored_events(station.db, "page_assigned")
    assert [(a["client_id"], a.get("auto", False)) for a in assigned] == [
        (first.client_id, True), (second.client_id, False)]
    assert stored_events(station.db, "answer_refused") == []
    # real pages (the console, the consent, the Participants dropdown) send nothing the
    # station refuses: no security event
    assert stored_events(station.db, "security") == []
