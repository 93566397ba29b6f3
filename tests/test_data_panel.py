"""The console's Data folder: its session list follows the session's status at once."""

from __future__ import annotations

import socket

import pytest
import viser

from station.store import Store
from station.ui import data_panel
from station.ui.data_panel import DataPanel
from station.vocabulary import SessionStatus


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def server():
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    yield server
    server.stop()


def _row(panel: DataPanel, sid: int) -> str:
    return next(line for line in panel.sessions_md.content.splitlines()
                if line.startswith(f"| {sid} |"))


def _one_session(tmp_path, server, monkeypatch, status: str):
    """A database with one session of ``status``, a Data panel on it, the session id, and
    the panel's clock (a list whose one value the test moves on)."""
    now = [100.0]
    monkeypatch.setattr(data_panel.time, "monotonic", lambda: now[0])
    db = tmp_path / "station.db"
    with Store.open(db) as store:
        pid = store.create_participant("p1")
        sid = store.create_session(pid, "demo", "x = 1", ["individual"], 1, status=status)
    return DataPanel(server.gui, controller=None, db_path=db), db, sid, now


def test_the_list_is_read_again_at_once_when_the_session_completes(tmp_path, server,
                                                                   monkeypatch):
    """A change of the session's status lists at once; other changes wait out the rate limit
    (the session list is read from the database, so not on every frame)."""
    panel, db, sid, now = _one_session(tmp_path, server, monkeypatch, SessionStatus.RUNNING)
    panel.refresh(1, (sid, SessionStatus.RUNNING))
    assert _row(panel, sid).endswith("| running | no: unfinished |")

    with Store.open(db) as store:
        store.set_session_status(sid, SessionStatus.COMPLETED, ended=True)
    now[0] += 0.25
    panel.refresh(2, (sid, SessionStatus.RUNNING))  # a trial's change: within the rate limit
    assert _row(panel, sid).endswith("| running | no: unfinished |")
    panel.refresh(3, (sid, SessionStatus.COMPLETED))  # the session's status: at once
    assert _row(panel, sid).endswith("| completed | yes |")


def test_without_a_status_change_the_list_follows_within_the_rate_limit(tmp_path, server,
                                                                       monkeypatch):
    panel, db, sid, now = _one_session(tmp_path, server, monkeypatch, SessionStatus.COMPLETED)
    panel.refresh(1, None)
    assert _row(panel, sid).endswith("| completed | yes |")
    with Store.open(db) as store:  # an exclusion stored by another writer
        store.exclude_session(sid, "pilot data")
    now[0] += data_panel.LIST_EVERY_S / 2
    panel.refresh(2, None)
    assert _row(panel, sid).endswith("| yes |")
    now[0] += data_panel.LIST_EVERY_S
    panel.refresh(2, None)  # the same version: the change is shown once the limit is out
    assert "excluded (pilot data)" in _row(panel, sid)
