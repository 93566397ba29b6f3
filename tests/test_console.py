"""The operator console's text views, from a real controller and database (no browser)."""

import importlib.util
import socket
import sqlite3
import time

import pytest
from conftest import ROOT, wait_until

from station.analysis import session_summary
from station.cli import main
from station.protocol.load import load_protocol
from station.session.commands import Create, Log
from station.session.controller import StationController
from station.session.view import StationView, StorageView
from station.store.db import Store
from station.ui.console import results_markdown, status_markdown


def _client_module():
    spec = importlib.util.spec_from_file_location("udp_device_client",
                                                  ROOT / "examples" / "udp_device_client.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_results_view_matches_the_stored_trials(tmp_path):
    db = tmp_path / "r.db"
    assert main(["simulate", "--protocol", "demo", "--participants", "1", "--seed", "4",
                 "--db", str(db), "--quiet"]) == 0
    text = results_markdown(session_summary(db, 1))
    conn = sqlite3.connect(db)
    for ordinal, kind, k, n in conn.execute(
            "SELECT b.ordinal, b.kind, SUM(t.outcome = 'collision'), COUNT(*) FROM trials t "
            "JOIN blocks b ON b.id = t.block_id GROUP BY b.id ORDER BY b.ordinal"):
        assert f"| {ordinal + 1} {kind} |" in text and f"| {k}/{n} |" in text
    assert "synthetic data" in text


def test_operator_status_shows_a_stale_device_stream(tmp_path):
    store = Store.open(tmp_path / "d.db")
    demo = load_protocol("demo")
    port = _free_udp_port()
    c = StationController(store, demo, protocols={"demo": demo}, udp_port=port)
    c.start()
    try:
        c.post(Create(code="P-DEV", protocol="demo", input_source="device"))
        c.wait_idle()
        assert c.view.device.stale and "STALE" in status_markdown(c.view, None)
        client_mod = _client_module()
        with client_mod.DeviceClient("127.0.0.1", port) as dev:
            def live():
                dev.send(1.0, 0.0)
                c.post(Log("poll", {}))  # republish the view
                c.wait_idle()
                return not c.view.device.stale
            wait_until(live, 5.0, "a live device stream")
            text = status_markdown(c.view, None)
            assert "live" in text and "STALE" not in text
            wait_until(lambda: c.loop.snapshot.fhx == pytest.approx(1.0), 1.0, "F_h = 1 N")
            dev.send_raw(b"garbage")
            time.sleep(0.1)  # > stale_after_s (50 ms): the stream has stalled
            c.post(Log("poll", {}))
            c.wait_idle()
            assert c.view.device.stale and c.view.device.malformed >= 1
            assert "STALE" in status_markdown(c.view, None)
            wait_until(lambda: (c.loop.snapshot.fhx, c.loop.snapshot.fhy) == (0.0, 0.0), 1.0,
                       "F_h = 0 on a stale stream")
    finally:
        c.stop()
        store.close()


def test_status_shows_a_storage_failure_and_what_to_do(monkeypatch):
    from station.session import recovery
    from station.ui.console import storage_failing

    ok = StationView(storage=StorageView(ok=True, unsaved_trials=0, error=None))
    assert not storage_failing(ok) and not storage_failing(StationView())
    assert "RECORDING STOPPED" not in status_markdown(ok, None)
    assert "Retry storage" not in status_markdown(ok, None)

    monkeypatch.setattr(recovery, "STORAGE_RETRY_S", 7.5)
    failing = StationView(storage=StorageView(ok=False, unsaved_trials=2,
                                              error="database or disk is full (`station.db`)"))
    assert storage_failing(failing)
    text = status_markdown(failing, None)
    head = text.split("\n\n")[1]  # right under the title, before everything else
    assert head.startswith("**RECORDING STOPPED")
    assert "2 finished trials are kept in memory only" in text
    assert "database or disk is full ('station.db')" in text  # no stray backtick
    assert "block is paused" in text and "every 7.5 s" in text
    assert "free disk space" in text and "permissions" in text
    assert text.index("**Retry storage**") < text.index("**Continue**")
    one = StationView(storage=StorageView(ok=False, unsaved_trials=1, error="x"))
    assert "1 finished trial is kept" in status_markdown(one, None)
