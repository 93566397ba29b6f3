"""The store's own guards for the live database (fast, no loop process): the one-station
lock, the watchdog on the log file, and the NASA-TLX committed in two steps."""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys

import pytest

from station.store.db import Store
from station.store.lock import StationBusyError, StationLock, lock_path, refuse_if_held
from station.store.watchdog import StorageLostError


# -- one station per database --------------------------------------------------------------
def test_the_lock_refuses_a_second_holder_naming_the_first_and_frees_on_close(tmp_path):
    db = tmp_path / "s.db"
    first = Store.open(db, hold_as="serve")
    first.station_lock.set_url("http://127.0.0.1:8080")
    assert oct(lock_path(db).stat().st_mode & 0o777) == "0o600"
    with pytest.raises(StationBusyError, match=rf"PID {os.getpid()}, since .* UTC, "
                       r"http://127\.0\.0\.1:8080\); one station per database"):
        Store.open(db, hold_as="simulate")
    with pytest.raises(StationBusyError, match="`station serve`"):
        refuse_if_held(db)
    # a reader or `station exclude` (no hold_as) is no station: it opens as before
    with Store.open(db, create=False) as other:
        assert other.count("sessions") == 0
    first.close()
    refuse_if_held(db)  # free again; the file stays and never blocks
    assert lock_path(db).exists()
    Store.open(db, hold_as="serve").close()


def test_a_stale_lock_file_of_a_killed_station_never_blocks(tmp_path):
    db = tmp_path / "s.db"
    Store.open(db).close()
    code = ("import sys, os; from station.store.lock import StationLock; "
            f"lock = StationLock.acquire({str(db)!r}, 'serve'); print('held', flush=True); "
            "sys.stdin.read()")
    holder = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(StationBusyError, match=f"PID {holder.pid}"):
            StationLock.acquire(db, "serve")
    finally:
        holder.kill()  # SIGKILL: the kernel frees the flock
        holder.wait(10)
    assert str(holder.pid) in lock_path(db).read_text()  # the stale text is still there
    StationLock.acquire(db, "serve").release()


def test_a_path_that_is_no_database_gets_its_own_message_and_no_lock_file(tmp_path):
    with pytest.raises(Exception, match="does not exist"):
        Store.open(tmp_path / "no" / "s.db", hold_as="serve")
    (tmp_path / "adir").mkdir()
    with pytest.raises(Exception, match="is a directory"):
        Store.open(tmp_path / "adir", hold_as="serve")
    assert not (tmp_path / "adir.lock").exists()


# -- the watchdog ------------------------------------------------------------------------------
def test_the_watchdog_refuses_to_commit_into_a_deleted_log_and_reopens(tmp_path):
    db = tmp_path / "s.db"
    store = Store.open(db)
    store.create_participant("A")
    assert store.sync_to_file() is True  # all of the log is in the file
    assert store.check_storage() is None
    # what a program that believes it is the last user does: checkpoint, delete the log
    other = sqlite3.connect(db)
    other.execute("PRAGMA wal_checkpoint").fetchone()
    other.close()
    os.unlink(f"{db}-wal")
    os.unlink(f"{db}-shm")
    lost = store.check_storage()
    assert lost is not None and lost.cause == \
        "the database's log file was deleted by another program"
    assert "nothing since " in lost.message() and "is on disk yet" in lost.message()
    with pytest.raises(StorageLostError, match="log file was deleted by another program"):
        store.create_participant("B")
    assert store.participant_by_code("B") is None  # nothing was committed
    store.reopen()
    assert store.check_storage() is None
    store.create_participant("B")
    store.close()
    conn = sqlite3.connect(db)
    assert [r[0] for r in conn.execute("SELECT code FROM participants ORDER BY id")] == ["A", "B"]
    assert conn.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
    conn.close()


def test_a_replaced_log_is_noticed_too(tmp_path):
    db = tmp_path / "s.db"
    store = Store.open(db)
    store.create_participant("A")
    store.sync_to_file()
    os.unlink(f"{db}-wal")
    (tmp_path / "s.db-wal").write_bytes(b"")  # another inode at the path
    assert store.check_storage().cause == "the database's log file was replaced by another program"
    store.close()


def test_a_new_connection_in_the_process_does_not_alarm_the_watchdog(tmp_path):
    from station.analysis.load import open_readonly

    db = tmp_path / "s.db"
    store = Store.open(db)
    for _ in range(3):
        with open_readonly(db) as ro:
            ro.count("participants")
        with Store.open(db, create=False) as other:
            other.create_participant(f"P{other.count('participants')}")
        store.create_participant(f"Q{store.count('participants')}")
    assert store.check_storage() is None
    store.close()


# -- the NASA-TLX: committed on submit, the pairs in their own commit, drafts kept -------------
def _tlx_due(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "fuzz_tlx", os.path.join(os.path.dirname(__file__), "test_fuzz_tlx.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module._session_with_tlx_due(tmp_path)


RATINGS = {"mental": 40, "physical": 15, "temporal": 65, "performance": 90, "effort": 55,
           "frustration": 10}


def test_tlx_ratings_commit_on_submit_and_the_pairs_follow_in_their_own_commit(tmp_path):
    from station.tlx import presentation_order
    import numpy as np

    store, engine = _tlx_due(tmp_path)
    try:
        engine.submit_tlx_ratings(RATINGS)
        rows = store.tlx_of(engine.session_id)
        assert [(r.mental, r.weighted_score) for r in rows] == [(40, None)]
        assert store.tlx_pairs_of(engine.session_id) == []
        assert engine.tlx_missing() is not None  # the form is complete with its pairs only
        assert engine.ratings_awaiting_pairs() == RATINGS
        with pytest.raises(Exception, match="stored already"):
            engine.submit_tlx_ratings(RATINGS)
        pairs = [(a, b, a) for a, b in presentation_order(np.random.default_rng(1))]
        result = engine.submit_tlx_pairs(pairs)
        assert result["weighted_score"] is not None
        row = store.tlx_of(engine.session_id)[0]
        assert row.weighted_score == result["weighted_score"]
        assert len(store.tlx_pairs_of(engine.session_id)) == 15
        assert engine.tlx_missing() is None and engine.ratings_awaiting_pairs() is None
        kinds = [e.kind for e in store.events_of(engine.session_id)]
        assert kinds.count("tlx_submitted") == 1 and kinds.count("tlx_pairs_submitted") == 1
    finally:
        store.close()


def test_the_controller_keeps_drafts_and_shows_stored_ratings_after_a_restart(tmp_path):
    from station.protocol.load import load_protocol
    from station.session.commands import Resume, TlxDraft, TlxRatings
    from station.session.controller import StationController
    from station.session.view import Screen

    store, engine = _tlx_due(tmp_path)
    sid = engine.session_id
    engine.mark_interrupted("test")
    loaded = load_protocol("demo")

    def controller():
        c = StationController(store, loaded, protocols={"demo": loaded}, udp_port=0)
        c.start()
        c.post(Resume(session_id=sid, input_source="browser"))
        c.wait_idle(60)
        return c

    c = controller()
    try:
        assert c.view.screen == Screen.TLX and c.view.session.tlx_draft == ()
        for scale in ("mental", "effort"):
            c.post(TlxDraft(scale, RATINGS[scale]))
        c.post(TlxDraft("mental", 45))  # a changed mind: the newest answer
        c.wait_idle()
        assert dict(c.view.session.tlx_draft) == {"mental": 45, "effort": 55}
        assert store.tlx_of(sid) == []  # a draft is no result
        c.post(TlxDraft("mental", 47))
        c.wait_idle()
        assert "steps of 5" in c.view.message  # bad input: one clear line, nothing kept
        assert dict(c.view.session.tlx_draft) == {"mental": 45, "effort": 55}
        c.post(TlxRatings(ratings=RATINGS))
        c.wait_idle()
        assert c.view.screen == Screen.PAIRS and dict(c.view.session.ratings) == RATINGS
        assert c.view.session.tlx_draft == ()
        assert len(store.tlx_of(sid)) == 1  # committed on submit
    finally:
        c.stop()
        if c.loop is not None:
            c.loop.stop()
    store.set_session_status(sid, "interrupted")  # as the next start-up finds it
    c = controller()  # a restart: the stored ratings come back, the pairs are due
    try:
        assert c.view.screen == Screen.PAIRS and dict(c.view.session.ratings) == RATINGS
    finally:
        c.stop()
        if c.loop is not None:
            c.loop.stop()
        store.close()


def test_closing_a_store_whose_log_is_gone_writes_nothing_over_the_file(tmp_path):
    db = tmp_path / "s.db"
    store = Store.open(db)
    store.create_participant("A")
    store.sync_to_file()
    os.unlink(f"{db}-wal")
    os.unlink(f"{db}-shm")
    store._conn.execute("INSERT INTO meta (key, value) VALUES ('orphan', 'y')")  # the ghost
    # another program writes and closes (its log copied into the file and deleted)
    subprocess.run([sys.executable, "-c", "import sqlite3, sys; c = sqlite3.connect(sys.argv[1]); "
                    "c.execute(\"INSERT INTO meta (key, value) VALUES ('probe', 'x')\"); "
                    "c.commit(); c.close()", str(db)], check=True)
    assert store.check_storage() is not None
    store.close()  # must not copy the orphaned log's pages over the file
    conn = sqlite3.connect(db)
    try:
        assert conn.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
        keys = {r[0] for r in conn.execute("SELECT key FROM meta")}
    finally:
        conn.close()
    assert "probe" in keys and "orphan" not in keys
