"""The get-ready of a dyad's simultaneous individual set on two real participant pages.

Both pages show the get-ready over the drawn task; the count starts only once both pages
answered that they drew it, and the store has one ``get_ready_started`` per screen, each
saying whether that page rendered (here: both did). Until then the console says whose page
it waits for. No page logs viser's "Tried to update non-existent component" (a GUI
component updated after it was removed, or before it existed) at any of these steps.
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
    st = station_factory("dyad_live.toml",
                         small_dyad_text().replace("get_ready_s = 0.5", "get_ready_s = 6.0"))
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
    wait_until(lambda: all(x.last_trial is not None for x in c.view.session.slots)
               or c.view.session.status != SessionStatus.RUNNING, 2 * WAIT_S,
               "a trial of each")
    save_screenshot(operator, "dyad_get_ready_operator_running")
    errors = [m for log in logs for m in log if PAGE_ERROR in m]
    assert not errors, errors
