"""The console's Data folder on a real page: the session list, excluding a session with a
reason and deleting a participant's data on the second press."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from conftest import wait_until

from store_fixtures import populate

from .conftest import gui_input, log_in, save_screenshot, wait_for_text

pytestmark = [pytest.mark.browser, pytest.mark.slow]
SHOTS = Path(os.environ.get("STATION_DATA_SHOTS", "")) if os.environ.get("STATION_DATA_SHOTS") else None


def _shot(page, name: str) -> None:
    save_screenshot(page, name)
    if SHOTS is not None:
        SHOTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(SHOTS / f"{name}.png"), full_page=True)


def test_data_folder_excludes_and_deletes(station_factory) -> None:
    station = station_factory("demo")
    populate(station.store, n_sessions=2, code_prefix="QZXW7K")
    operator = station.open_page("operator")
    log_in(operator.page, station.app.token)
    page = operator.page
    wait_for_text(page, "use completed study sessions")
    wait_for_text(page, "QZXW7K-0-001")

    gui_input(page, "Session id").fill("1")
    reason = gui_input(page, "Reason")
    reason.fill("handle slipped")
    reason.press("Tab")
    page.get_by_role("button", name="Exclude session from results").click()
    wait_for_text(page, "session 1 is excluded from the results (handle slipped)")
    wait_until(lambda: station.store.exclusions() == {1: "handle slipped"}, 10, "the exclusion")
    wait_for_text(page, "no: excluded (handle slipped)")
    _shot(page, "console_data_exclude")

    code = gui_input(page, "Code to delete")
    code.fill("QZXW7K-0-000")
    code.press("Tab")
    page.get_by_role("button", name="Delete participant's data (asks again)").click()
    wait_for_text(page, "Press again to delete QZXW7K-0-000 for good")
    assert station.store.participant_by_code("QZXW7K-0-000") is not None  # not yet
    _shot(page, "console_data_delete_confirm")
    page.get_by_role("button", name="Press again to delete QZXW7K-0-000 for good").click()
    wait_for_text(page, "the participant's data is deleted: 1 session")
    wait_until(lambda: station.store.participant_by_code("QZXW7K-0-000") is None, 10,
               "the deletion")
    _shot(page, "console_data_deleted")
