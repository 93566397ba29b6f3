"""The disk fills up or the database turns read-only while a session records.

Defined behaviour (``station/session/controller.py`` and ``recovery.py``, module docstrings): the station stops
recording instead of running on silently. The finished trial that could not be stored is
kept in memory, the block is paused (no next trial is armed), the operator's view carries a
clear message and ``view.storage`` the details; Continue is refused while trials are
unsaved; the worker retries (every ``STORAGE_RETRY_S`` and on ``RetryStorage``), and once
the trial is stored the block continues with Continue and the trial is there exactly once.

The failures are real SQLite failures on the station's own connection: ``PRAGMA
max_page_count`` at the current size makes the next growing write fail with "database or
disk is full" (SQLITE_FULL, as on a full disk: root ignores chmod, and a tiny file system
cannot be mounted here), and ``PRAGMA query_only`` makes every write fail with "attempt to
write a readonly database" (as for a file that became read-only).
"""

from __future__ import annotations

import sqlite3
import time

import pytest

from conftest import wait_until

from station.protocol.load import load_protocol
from station.session import recovery
from station.session.commands import Abort, Consent, Create, RetryStorage, StartBlock, Unpause
from station.session.controller import StationController
from station.session.view import StorageView
from station.store.db import Store
from store_fixtures import raw_connection
from station.ui.console_status import status_markdown

PROTOCOL = """
name = "storage_test"
title = "Storage fault test"
description = "One short individual block and a robot block."
participants_per_session = 1

[consent]
version = "s-1"
text = "Synthetic consent for the storage fault test."

[timing]
hold_at_start_s = 0.1
dwell_s = 0.1
reach_timeout_s = 3.0
return_timeout_s = 1.0

[break]
duration_s = 1.0

[fit]
min_successful_trials = 3
max_evaluations = 40

[[blocks]]
kind = "individual"
repeats = 1

[[blocks]]
kind = "robot_equal"
repeats = 1
"""


def _trials(db) -> list[tuple[int, int, int]]:
    conn = sqlite3.connect(db)
    try:
        return conn.execute("SELECT t.ordinal, t.n_samples, (SELECT COUNT(*) FROM samples s "
                            "WHERE s.trial_id = t.id) FROM trials t ORDER BY t.ordinal").fetchall()
    finally:
        conn.close()


@pytest.fixture
def station(live_station, monkeypatch):
    """The storage-test protocol's controller (no app), its store and database file."""
    monkeypatch.setattr(recovery, "STORAGE_RETRY_S", 0.5)
    st = live_station("storage_test.toml", protocol_text=PROTOCOL, port=None)
    return st.controller, st.store, st.db


def _break_storage(store: Store, how: str) -> None:
    with store._lock:  # the worker uses the same connection; the store serializes on it
        conn = raw_connection(store)
        if how == "full":
            pages = conn.execute("PRAGMA page_count").fetchone()[0]
            conn.execute(f"PRAGMA max_page_count = {pages}")
        else:
            conn.execute("PRAGMA query_only = 1")


def _repair_storage(store: Store, how: str) -> None:
    with store._lock:
        conn = raw_connection(store)
        if how == "full":
            conn.execute("PRAGMA max_page_count = 1073741823")
        else:
            conn.execute("PRAGMA query_only = 0")


@pytest.mark.slow
@pytest.mark.parametrize("how, words, retry", [
    ("full", "disk is full", "automatic"),
    ("readonly", "read-only", "command"),
])
def test_storage_failure_stops_recording_keeps_the_trial_and_recovers(station, how, words,
                                                                      retry):
    c, store, db = station
    c.post(Create(code="STORE-1", input_source="simulated", seed=3))
    c.post(Consent(agreed=True))
    c.post(StartBlock())
    wait_until(lambda: len(_trials(db)) >= 2, 30, "two stored trials")

    _break_storage(store, how)
    wait_until(lambda: not c.view.storage.ok, 15, "the storage failure")
    view = c.view
    assert view.storage.unsaved_trials == 1
    assert "RECORDING STOPPED" in view.message and words in view.message
    assert view.session.paused is True
    status = status_markdown(view, None)  # the operator console's status panel
    assert "RECORDING STOPPED" in status and words in status
    assert "1 finished trial is kept in memory only" in status and "Retry storage" in status
    stored_at_failure = _trials(db)
    unsaved_ordinal = c.unsaved[0].planned.ordinal
    assert unsaved_ordinal not in [t[0] for t in stored_at_failure]
    # nothing runs on: no trial is armed, nothing more is stored (a trial takes ~1.5 s)
    time.sleep(2.5)
    assert c.loop.snapshot.phase == "idle"  # no trial armed or running
    assert _trials(db) == stored_at_failure
    assert c.view.storage.unsaved_trials == 1
    # Continue is refused while the trial is unsaved, with the reason
    c.post(Unpause())
    c.wait_idle()
    assert "recording is stopped" in c.view.message
    assert c.view.session.paused is True

    _repair_storage(store, how)
    if retry == "command":
        c.post(RetryStorage())
        c.wait_idle()
    wait_until(lambda: c.view.storage.ok, 10, "the retry to store the trial")
    assert "storage works again" in c.view.message
    assert "RECORDING STOPPED" not in status_markdown(c.view, None)
    after = _trials(db)
    assert [t[0] for t in after] == [t[0] for t in stored_at_failure] + [unsaved_ordinal]
    assert all(n == m > 0 for _, n, m in after)  # the kept trial has all its samples

    c.post(Unpause())
    wait_until(lambda: c.view.session.status == "break", 60, "the end of the block")
    final = _trials(db)
    assert [t[0] for t in final] == list(range(len(final)))  # no gap, nothing twice
    assert len(final) >= 9
    conn = sqlite3.connect(db)
    try:
        kinds = [r[0] for r in conn.execute("SELECT kind FROM events ORDER BY id")]
        assert conn.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
    finally:
        conn.close()
    assert "storage_recovered" in kinds
    assert "session_paused" in kinds  # recorded when possible, at the latest on recovery


def test_retry_storage_without_a_failure_is_a_clear_error(station):
    c, _, _ = station
    c.post(RetryStorage())
    c.wait_idle()
    assert c.view.message == "no unsaved trials: recording works"
    assert c.view.storage == StorageView(ok=True, unsaved_trials=0, error=None)


def test_a_store_that_fails_for_every_command_leaves_the_worker_alive(station):
    """With every write failing, commands give messages and the worker keeps answering."""
    c, store, _ = station
    _break_storage(store, "readonly")
    c.post(Create(code="STORE-2", input_source="simulated", seed=4))
    c.wait_idle()
    assert "read-only" in c.view.message
    assert c.view.session is None
    _repair_storage(store, "readonly")
    c.post(Create(code="STORE-2", input_source="simulated", seed=4))
    c.wait_idle()
    assert c.view.session.code == "STORE-2"


@pytest.mark.slow
def test_a_loop_that_cannot_start_is_a_clear_error_not_a_silent_session(tmp_path):
    """The device input's UDP port is taken: the loop process cannot start. The operator
    gets a clear message, Start next block is refused instead of running a block in which
    nothing ever happens, and the session can be aborted and replaced."""
    import socket

    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", 0))
    demo = load_protocol("demo")
    store = Store.open(tmp_path / "loop.db")
    c = StationController(store, demo, protocols={"demo": demo}, udp_port=busy.getsockname()[1])
    c.start()
    try:
        c.post(Create(code="LOOP-1", input_source="device", seed=1))
        c.wait_idle(60)
        assert c.view.message.startswith("the control loop could not start"), \
            c.view.message
        c.post(Consent(agreed=True))
        c.post(StartBlock())
        c.wait_idle()
        assert "control loop is not running" in c.view.message
        assert _trials(tmp_path / "loop.db") == []
        c.post(Abort(reason="no loop"))
        c.post(Create(code="LOOP-2", input_source="simulated", seed=2))
        c.post(Consent(agreed=True))
        c.post(StartBlock())
        wait_until(lambda: len(_trials(tmp_path / "loop.db")) >= 1, 30, "a trial of the new session")
    finally:
        c.stop()
        store.close()
        busy.close()


def _prop(client, uuid: str, name: str):
    """An element's property as the client last heard it (creation props, then updates)."""
    value = None
    for m in list(client.messages):
        if m.get("uuid") != uuid:
            continue
        if m["type"] == "GuiUpdateMessage" and name in m["updates"]:
            value = m["updates"][name]
        elif isinstance(m.get("props"), dict) and name in m["props"]:
            value = m["props"][name]
    return value


def _visible(client, uuid: str):
    return _prop(client, uuid, "visible")


@pytest.mark.slow
def test_the_console_retry_storage_button(station, monkeypatch):
    """The operator's console over viser's real websocket (no browser): the Retry storage
    button is hidden while storage works, appears with the status lines when a finished
    trial cannot be stored, a press while the fault is still there shows why it failed, and
    a press after the fault is removed stores the kept trial and hides the button again.
    Meanwhile Continue is disabled, and a first press of Shut down says that the unsaved
    trial would be lost."""
    from test_security import RawClient, _log_in

    from station.ui.app import StationApp

    c, store, db = station
    app = StationApp(c, db, host="127.0.0.1", port=18_760)
    app.start()
    client = RawClient(app.url)
    try:
        _log_in(client, app.token)
        retry = client.wait_for("Retry storage")
        continue_ = client.wait_for("Continue")
        assert _visible(client, retry) is False
        c.post(Create(code="STORE-UI", input_source="simulated", seed=5))
        c.post(Consent(agreed=True))
        c.post(StartBlock())
        wait_until(lambda: len(_trials(db)) >= 2, 30, "two stored trials")
        # only the button stores the trial in this test, not the automatic retry
        monkeypatch.setattr(recovery, "STORAGE_RETRY_S", 600.0)

        _break_storage(store, "readonly")
        wait_until(lambda: _visible(client, retry) is True, 20, "the Retry storage button")
        wait_until(lambda: "1 finished trial is kept in memory only" in client.everything(), 10,
              "the storage status lines")
        assert "every 600 s" in client.everything()
        wait_until(lambda: _prop(client, continue_, "disabled") is True, 10, "Continue disabled")
        shutdown = client.wait_for("Shut down the station")
        client.click(shutdown)  # the first press only arms it, and says what it costs
        wait_until(lambda: _prop(client, shutdown, "label") ==
              "Press again to confirm: Shut down the station and LOSE 1 unsaved trial", 10,
              "the shutdown warning")
        stored_at_failure = _trials(db)
        unsaved_ordinal = c.unsaved[0].planned.ordinal

        client.click(retry)  # the fault is still there: the press says so, nothing breaks
        wait_until(lambda: "storing still fails" in client.everything(), 10, "the failed retry")
        c.wait_idle()
        assert "read-only" in c.view.message and c.view.storage.unsaved_trials == 1
        assert _trials(db) == stored_at_failure
        assert _visible(client, retry) is True

        _repair_storage(store, "readonly")
        client.click(retry)
        wait_until(lambda: c.view.storage.ok, 10, "the retry by the button")
        assert [t[0] for t in _trials(db)] == [t[0] for t in stored_at_failure] + \
            [unsaved_ordinal]
        wait_until(lambda: _visible(client, retry) is False, 10, "the button to hide again")
        wait_until(lambda: _prop(client, continue_, "disabled") is False, 10, "Continue enabled")
        wait_until(lambda: "storage works again" in client.everything(), 10, "the recovery note")
        assert "RECORDING STOPPED" not in status_markdown(c.view, None)

        client.click(continue_)  # and the block goes on
        n = len(_trials(db))
        wait_until(lambda: len(_trials(db)) > n, 30, "a trial after Continue")
    finally:
        client.close()
        app.stop()
