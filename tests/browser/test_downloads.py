"""The console's downloads arrive as files in the browser's download folder, named for what
they are and when, with real content."""

from __future__ import annotations

import re
import sqlite3
import zipfile

import pytest

from .conftest import download, log_in, save_screenshot

pytestmark = [pytest.mark.browser, pytest.mark.slow]
STAMP = r"\d{4}-\d{2}-\d{2}T\d{4}"


def test_console_downloads_are_files_named_for_what_and_when(station_factory, tmp_path) -> None:
    station = station_factory("demo")
    operator = station.open_page("operator")
    log_in(operator.page, station.app.token)
    page = operator.page
    page.get_by_role("button", name="Download database").wait_for(state="visible")

    name, path = download(page, "Download database", tmp_path)
    assert re.fullmatch(rf"station-database-{STAMP}\.db", name), name
    assert path.read_bytes()[:16] == b"SQLite format 3\x00"
    conn = sqlite3.connect(path)
    assert conn.execute("SELECT COUNT(*) FROM events WHERE kind = 'operator_login'").fetchone() >= (1,)
    conn.close()

    name, path = download(page, "Download export (CSV, zip)", tmp_path)
    assert re.fullmatch(rf"station-export-{STAMP}\.zip", name), name
    with zipfile.ZipFile(path) as z:
        names = z.namelist()
        assert "events.csv" in names, names
        assert "operator_login" in z.read("events.csv").decode()
    name, path = download(page, "Download the report (HTML, zip)", tmp_path)
    assert re.fullmatch(rf"station-report-{STAMP}\.zip", name), name
    with zipfile.ZipFile(path) as z:
        assert "<html" in z.read("report.html").decode().lower()
    # no link in a notification is left for the operator to click
    assert page.get_by_role("link", name=re.compile(r"station-")).count() == 0
    save_screenshot(page, "console_downloads")
