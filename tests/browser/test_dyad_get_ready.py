"""The get-ready of a dyad's simultaneous individual set on two real participant pages.

Both pages show the get-ready over the drawn task; the count starts only once both pages
answered that they drew it, and the store has one ``get_ready_started`` per screen, each
saying whether that page rendered (here: both did). The console then shows both running
blocks; when B's page goes away it names B, and A's page says why A waits. No page logs
viser's "Tried to update non-existent component" (a GUI component updated after it was
removed, or before it existed) at any of these steps.
"""

from __future__ import annotations

import pytest
from conftest import wait_until

from station.session.commands import AssignPage, Create, StartBlock
from station.vocabulary import SessionStatus

from test_dyad_live import small_dyad_text

from .conftest import TIMEOUT_MS, enter_token, save_screenshot, stored_events, wait_for_text

pytestmark = [pytest.mark.browser, pytest.mark.slow]
WAIT_S = TIMEOUT_MS / 1000
PAGE_ERROR = "non-existent component"
WINDOW = {"width": 760, "height": 460}


def console_errors(page) -> list[str]:
    """Every console message of ``page`` from now on (a list the page appends to)."""
    seen: list[str] = []
    page.on("console", lambda msg: seen.append(f"{msg.type}: {msg.text}"))
    return seen


def test_both_screens_draw_the_get_ready_before_the_count(station_factory) -> None:
    # long trials (nobody drags: each times out) keep the set running for the looks below
    st = station_factory("dyad_live.toml",
                         small_dyad_text().replace("get_ready_s = 0.5", "get_ready_s = 6.0")
                         .replace("reach_timeout_s = 6.0", "reach_timeout_s = 30.0")
                         .replace("repeats = 1", "repeats = 4"))
    c = st.controller
    operator = st.open_page("operator").page
    enter_token(operator, st.app.token)
    pages = [st.open_page(), st.open_page()]
    for p in pages:  # a small window renders fast enough in software WebGL on a loaded machine
        p.page.set_viewport_size(WINDOW)
    logs = [console_errors(p.page) for p in pages]
    c.post(Create(code="GA", second_code="GB", protocol="dyad_live", input_source="browser",
                  second_input_source="browser"))
    wait_until(lambda: c.view.session is not None and c.view.session.slots, WAIT_S, "the session")
    for slot, p in enumerate(pages):
        c.post(AssignPage(slot=slot, client_id=p.client_id))
    for letter, p in zip("AB", pages):
        wait_for_text(p.page, f"Participant {letter}")
        p.page.get_by_role("button", name="I agree").click()
    wait_until(lambda: c.view.session.status == SessionStatus.CONSENTED, WAIT_S, "consent")
    c.post(StartBlock())
    for p in pages:
        wait_for_text(p.page, "Get ready")
        wait_for_text(p.page, "The first target appears in")
    save_screenshot(pages[0].page, "dyad_get_ready_a")
    save_screenshot(pages[1].page, "dyad_get_ready_b")
    wait_until(lambda: c.view.session.get_ready is None, WAIT_S, "the end of the get-ready")
    started = stored_events(st.db, "get_ready_started")
    assert sorted((e["participant"], e["client_id"]) for e in started) == [
        ("A", pages[0].client_id), ("B", pages[1].client_id)]
    assert all(e["page_rendered"] is True for e in started), started
    # the console shows both running blocks, as the real page draws it
    wait_for_text(operator, "block 2 trial")
    assert operator.get_by_text("block 1 trial").count() > 0
    save_screenshot(operator, "dyad_status_two_blocks")
    errors = [m for log in logs for m in log if PAGE_ERROR in m]
    assert not errors, errors
    # B's page goes away: the console and the pause event name B, A's page says why it waits
    pages[1].context.close()
    wait_until(lambda: c.view.session.status == SessionStatus.PAUSED, 2 * WAIT_S, "the pause")
    wait_for_text(operator, "paused: participant B's page disconnected")
    wait_for_text(pages[0].page, "Participant B's screen has to reconnect")
    save_screenshot(operator, "dyad_status_b_disconnected")
    save_screenshot(pages[0].page, "dyad_participant_a_waits_for_b_screen")
    assert stored_events(st.db, "session_paused")[-1]["participant"] == "B"
    errors = [m for m in logs[0] if PAGE_ERROR in m]
    assert not errors, errors
