"""Study hygiene in the data: session purpose, exclusion, deletion on request, private files."""

from __future__ import annotations

import csv
import io
import os
import sqlite3
import stat
from pathlib import Path

import pytest

from station.analysis.load import load_pooled
from station.analysis.selection import LEFT_OUT_REASONS, select_sessions
from station.cli import main
from station.store import ConstraintError, Store, UnknownRowError
from station.store.erasure import DELETED_EVENT, REDACTED
from station.store.hygiene import delete_participant_command
from station.store.schema import MIGRATIONS
from store_fixtures import populate, raw_connection
from station.vocabulary import SESSION_PURPOSES

DISTINCT = "QZXW7K"  # a code prefix that occurs nowhere else in a database


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.fixture
def db(tmp_path):
    path = tmp_path / "station.db"
    with Store.open(path) as store:
        populate(store, n_sessions=2, code_prefix=DISTINCT)
        populate(store, n_sessions=1, seed=5, code_prefix="keep")
    return path


def _codes(path: Path) -> list[str]:
    with Store.open(path, readonly=True) as store:
        return [r.code for r in store.sessions_with_status("completed")]


# -- purpose ---------------------------------------------------------------------------------

def test_purpose_is_stored_checked_and_study_by_default(tmp_path):
    with Store.open(tmp_path / "p.db") as store:
        pid = store.create_participant("a")
        sid = store.create_session(pid, "demo", "x = 1", ["individual"], 1)
        pilot = store.create_session(pid, "demo", "x = 1", ["individual"], 1, purpose="pilot")
        assert store.get_session(sid).purpose == "study"
        assert store.get_session(pilot).purpose == "pilot"
        with pytest.raises(ConstraintError, match="session purpose 'debug' is not one of"):
            store.create_session(pid, "demo", "x = 1", ["individual"], 1, purpose="debug")
        with pytest.raises(sqlite3.IntegrityError):  # the schema checks it too
            raw_connection(store).execute("UPDATE sessions SET purpose = 'debug'")
        assert store.count("sessions") == 2


def test_the_migration_spells_out_every_purpose_and_old_sessions_become_study(tmp_path,
                                                                              monkeypatch):
    sql = next(m.sql for m in MIGRATIONS if m.name == "session_purpose")
    assert sql.count("purpose = '") == len(SESSION_PURPOSES)
    from station.store import opening, schema

    path = tmp_path / "old.db"
    # the file as it was before the purpose migration (and the later ones)
    names = [m.name for m in schema.MIGRATIONS]
    before = schema.MIGRATIONS[:names.index("session_purpose")]
    with monkeypatch.context() as m:
        m.setattr(opening, "MIGRATIONS", before)
        m.setattr(opening, "SCHEMA_VERSION", before[-1].version)
        with Store.open(path) as store:
            populate(store)
            # (a typed row of this file says study already: the column's default)
            assert "purpose" not in {c[1] for c in raw_connection(store).execute(
                "PRAGMA table_info(sessions)")}
            assert store.get_session(1).purpose == "study"
    with Store.open(path) as store:  # migrated
        assert store.get_session(1).purpose == "study"


# -- exclusion -------------------------------------------------------------------------------

def test_exclusion_is_an_event_that_a_later_event_revokes(db):
    with Store.open(db) as store:
        n_before = store.count("trials")
        store.exclude_session(1, "  the handle slipped  ")
        assert store.exclusions() == {1: "the handle slipped"}
        with pytest.raises(ConstraintError, match="already excluded"):
            store.exclude_session(1, "again")
        with pytest.raises(ConstraintError, match="needs a reason"):
            store.exclude_session(2, "   ")
        with pytest.raises(UnknownRowError):
            store.exclude_session(99, "no such session")
        store.revoke_exclusion(1, "it was the other session")
        assert store.exclusions() == {}
        with pytest.raises(ConstraintError, match="is not excluded"):
            store.revoke_exclusion(1, "twice")
        kinds = [e.kind for e in store.events_of(1)]
        assert kinds[-2:] == ["session_excluded", "session_exclusion_revoked"]
        assert store.count("trials") == n_before  # nothing deleted


def test_cli_exclude_and_revoke(db, capsys):
    assert main(["exclude", str(db), "2", "--reason", "pilot run by mistake"]) == 0
    assert "excluded from the results (pilot run by mistake)" in capsys.readouterr().out
    assert main(["exclude", str(db), "2", "--reason", "x"]) == 1
    assert "already excluded (reason: pilot run by mistake)" in capsys.readouterr().err
    assert main(["exclude", str(db), "2", "--revoke", "--reason", "wrong one"]) == 0
    with Store.open(db, readonly=True) as store:
        assert store.exclusions() == {}


# -- selection for results ---------------------------------------------------------------------

def test_results_use_completed_study_sessions_and_list_the_others(db):
    with Store.open(db) as store:
        store.exclude_session(1, "equipment fault")
        store.set_session_status(2, "aborted", ended=True)
        raw_connection(store).execute("UPDATE sessions SET purpose = 'test' WHERE id = 2")
    pooled = select_sessions(load_pooled([db]))
    assert [s["id"] for s in pooled.sessions] == [3]
    assert {t["session_key"][1] for t in pooled.trials} == {3}
    assert {r["session_id"]: r["why"] for r in pooled.left_out} == {
        1: "excluded: equipment fault", 2: "aborted; purpose test"}
    # both reasons of session 2 are needed to bring it back
    assert [s["id"] for s in select_sessions(load_pooled([db]), ["aborted"]).sessions] == [3]
    everything = select_sessions(load_pooled([db]), LEFT_OUT_REASONS)
    assert [s["id"] for s in everything.sessions] == [1, 2, 3] and not everything.left_out


def test_report_include_is_checked(db, capsys):
    with pytest.raises(SystemExit):
        main(["report", str(db), "--out", "x", "--include", "aborted,debug"])
    assert "unknown: debug; valid: aborted" in capsys.readouterr().err


# -- deletion on request ---------------------------------------------------------------------

def _file_bytes(db: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in db.parent.iterdir()
            if p.name.startswith(db.name)}


def test_deleting_a_participant_removes_every_row_and_every_byte(db):
    code = f"{DISTINCT}-0-000"
    with Store.open(db) as store:
        # an operator error elsewhere that named the code (a station-level event)
        store.log_event(None, "operator_error", {"message": f"participant code {code!r} is "
                                                             "already used"})
        plan = store.participant_deletion_plan(code)
        assert plan.sessions == (1,)
        assert set(plan.rows) >= {"participants", "sessions", "consents", "blocks", "trials",
                                  "samples", "tlx", "tlx_pairs", "fits", "events"}
        before = {t: store.count(t) for t in plan.rows}
        # the file as it is now (with the log) holds the code
        assert any(code.encode() in b for b in _file_bytes(db).values())
        done = store.delete_participant(code)
        assert done.rows == plan.rows and done.file_clean and done.redacted_events == 1
        for table, n in plan.rows.items():
            expected = before[table] - n + (1 if table == "events" else 0)  # the tombstone
            assert store.count(table) == expected, table
        assert store.participant_by_code(code) is None
        assert store.get_session(2).status == "completed"  # the others are untouched
        tomb = [e for e in store.events_of(None) if e.kind == DELETED_EVENT]
        assert len(tomb) == 1 and tomb[0].detail["rows_removed"] == plan.rows
        assert REDACTED in str(store.events_of(None))
        assert raw_connection(store).execute("PRAGMA foreign_key_check").fetchall() == []
        # the bytes are gone while the station still has the file open ...
        for name, data in _file_bytes(db).items():
            assert code.encode() not in data, name
    # ... and after it closed it
    for name, data in _file_bytes(db).items():
        assert code.encode() not in data, name
    assert code not in str(tomb)
    assert _codes(db) == [f"{DISTINCT}-0-001", "keep-5-000"]


def test_deletion_is_refused_while_a_session_of_the_participant_is_open(db):
    code = f"{DISTINCT}-0-001"
    with Store.open(db) as store:
        store.set_session_status(2, "running")
        n = store.count("samples")
        with pytest.raises(ConstraintError, match="session 2 of this participant is running"):
            store.delete_participant(code)
        assert store.count("samples") == n and store.participant_by_code(code) is not None
        with pytest.raises(UnknownRowError, match="no participant with code 'nobody'"):
            store.delete_participant("nobody")


class _Stdin(io.StringIO):
    def __init__(self, tty: bool):
        super().__init__("")
        self._tty = tty

    def isatty(self) -> bool:
        return self._tty


def test_cli_deletion_asks_twice_and_refuses_without_a_terminal(db, capsys):
    code = f"{DISTINCT}-0-000"
    assert main(["delete-participant", str(db), code]) == 1  # pytest's stdin is no terminal
    assert "stdin is not a terminal" in capsys.readouterr().err
    answers = iter(["y", "wrong"])
    assert delete_participant_command(db, code, stdin=_Stdin(True),
                                      ask=lambda _q: next(answers)) == 1
    assert "does not match; nothing was deleted" in capsys.readouterr().out
    answers = iter(["y", code])
    assert delete_participant_command(db, code, stdin=_Stdin(True),
                                      ask=lambda _q: next(answers)) == 0
    assert f"{DISTINCT}-0-000" not in _codes(db)
    assert main(["delete-participant", str(db), f"{DISTINCT}-0-001", "--yes"]) == 0
    assert "deleted 1 session and" in capsys.readouterr().out
    assert _codes(db) == ["keep-5-000"]


# -- owner-only files ---------------------------------------------------------------------------

@pytest.mark.parametrize("umask", [0o022, 0o000])
def test_database_log_copies_and_exports_are_owner_only(tmp_path, umask):
    from station.store.export import export_database

    old = os.umask(umask)
    try:
        path = tmp_path / "private.db"
        with Store.open(path) as store:
            populate(store)
            for name in ("private.db", "private.db-wal", "private.db-shm"):
                assert _mode(tmp_path / name) == 0o600, name
            copy = store.backup_to(tmp_path / "copy.db")
            assert _mode(copy) == 0o600
        out = tmp_path / "exports" / "one"
        export_database(path, out, "csv")
        assert _mode(out) == 0o700
        files = list(out.iterdir())
        assert files and all(_mode(f) == 0o600 for f in files)
    finally:
        os.umask(old)


# -- the live station's commands ------------------------------------------------------------------

def test_station_commands_purpose_exclusion_and_deletion(live_station):
    from station.session.commands import Abort, Create, DeleteParticipant, ExcludeSession

    st = live_station("demo", port=None)
    c = st.controller
    c.post(Create(code="QZXW7K-LIVE", protocol="demo", purpose="pilot",
                  input_source="simulated"))
    c.wait_idle(30)
    sid = c.engine.session_id
    assert st.store.get_session(sid).purpose == "pilot"
    # refused while the session is open here; nothing deleted
    c.post(DeleteParticipant(code="QZXW7K-LIVE"))
    c.wait_idle(30)
    assert f"session {sid} of this participant is registered in this station" in c.view.message
    assert st.store.participant_by_code("QZXW7K-LIVE") is not None
    c.post(ExcludeSession(session_id=sid, reason="operator test"))
    c.wait_idle(30)
    assert c.view.message == (f"session {sid} is excluded from the results (operator test); "
                              "nothing was deleted")
    c.post(Abort())
    c.post(DeleteParticipant(code="QZXW7K-LIVE"))
    c.wait_idle(30)
    assert c.view.message.startswith("the participant's data is deleted: 1 session,")
    assert c.engine is None and c.view.session is None
    assert st.store.participant_by_code("QZXW7K-LIVE") is None
    c.post(DeleteParticipant(code="QZXW7K-LIVE"))
    c.wait_idle(30)
    assert c.view.message == "there is no participant with code 'QZXW7K-LIVE'"
    c.post(Create(code="P-BAD", purpose="debug"))
    c.wait_idle(30)
    assert c.view.message.startswith("unknown session purpose 'debug'; valid: study, pilot")
    assert st.store.participant_by_code("P-BAD") is None


def test_the_console_results_say_whether_the_report_uses_the_session(db):
    from station.analysis import session_summary
    from station.ui.console import results_markdown

    assert "The study's results (report) use this session." in results_markdown(
        session_summary(db, 1))
    with Store.open(db) as store:
        store.set_session_status(2, "aborted", ended=True)
        raw_connection(store).execute("UPDATE sessions SET purpose = 'test' WHERE id = 2")
        store.exclude_session(2, "debug run")
    text = results_markdown(session_summary(db, 2))
    assert "leave this session out: aborted, purpose test, excluded" in text


def test_a_report_with_every_session_left_out_says_so(db, tmp_path):
    from station.analysis.report import build_report

    with Store.open(db) as store:
        for sid in (1, 2, 3):
            store.exclude_session(sid, "all out")
    results = build_report([db], tmp_path / "out", progress=lambda _m: None)
    assert results.notes[0].startswith("no session is used: every session in the databases")
    with (tmp_path / "out" / "sessions_left_out.csv").open(newline="") as fh:
        assert [r["why"] for r in csv.DictReader(fh)] == ["excluded: all out"] * 3
    assert _mode(tmp_path / "out") == 0o700


@pytest.mark.parametrize("umask", [0o022, 0o000])
@pytest.mark.slow
def test_report_files_are_owner_only_whatever_the_umask(db, tmp_path, umask):
    from station.analysis.report import build_report

    old = os.umask(umask)
    try:
        build_report([db], tmp_path / "out", progress=lambda _m: None)
    finally:
        os.umask(old)
    files = list((tmp_path / "out").iterdir())
    assert {"report.html", "sessions_left_out.csv", "ip.png"} <= {f.name for f in files}
    assert {f.name: _mode(f) for f in files} == {f.name: 0o600 for f in files}
