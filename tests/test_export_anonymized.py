"""``station export --anonymize`` leaves nothing that leads back to a person or to the
database file: no lab free text, no calendar time, no station_id, no seed, no host or path,
codes in a random order; ``--keep-dates`` keeps the dates and says so."""

from __future__ import annotations

import json
import re
import sqlite3

import pytest

from station.cli import main
from station.store.anonymize import treatment
from station.store.db import Store
from station.store.dictionary import COLUMNS, TIME
from store_fixtures import populate

NAME, PHONE = "Alice Vandermeer", "555-0142-9981"
REASON = f"{NAME} (phone {PHONE}) fell asleep; spoke to her at the front desk"
SEED = 918_273_645
ISO = re.compile(r"20\d\d-\d\d-\d\dT\d\d:")


@pytest.fixture
def db(tmp_path):
    path = tmp_path / "study.db"
    with Store.open(path) as store:
        ids = populate(store, n_sessions=3, trials_per_block=2, samples_per_trial=20)
        pid = store.create_participant("P-LATE-77")
        sid = store.create_session(pid, "hrc_obstacle", "[consent]\ntext = 'x'\n",
                                   ["individual"], SEED)
        store.exclude_session(ids["sessions"][1], REASON)
        store.log_event(sid, "note", {"note": f"call {NAME} back", "path": "/home/lab/x.db",
                                      "address": "10.1.2.3", "seed": SEED,
                                      "saved": "/home/lab/exports/today.csv",
                                      "started_at": "2026-03-04T10:11:12.000Z",
                                      "pause_reason": "operator"})
        store.log_event(None, "operator_login", {"address": "10.1.2.3", "client_id": 4})
    conn = sqlite3.connect(path)
    station_id = conn.execute("SELECT value FROM meta WHERE key = 'station_id'").fetchone()[0]
    conn.close()
    return path, station_id


def _export(db, out, *extra) -> str:
    assert main(["export", str(db), "--out", str(out), "--format", "jsonl", *extra]) == 0
    return "\n".join(p.read_text(encoding="utf-8") for p in sorted(out.iterdir()))


def test_an_anonymized_export_keeps_no_name_time_station_id_or_seed(db, tmp_path, capsys):
    path, station_id = db
    plain = _export(path, tmp_path / "plain")
    # the checks below can fail: the plain export holds every one of them
    for secret in (NAME, PHONE, station_id, str(SEED), "/home/lab", "10.1.2.3"):
        assert secret in plain, secret
    assert ISO.search(plain)
    anon = _export(path, tmp_path / "anon", "--anonymize")
    capsys.readouterr()
    for secret in (NAME, "Vandermeer", PHONE, "0142-9981", station_id, str(SEED), "/home/lab",
                   "10.1.2.3", "P-LATE-77", "front desk"):
        assert secret not in anon, secret
    assert not ISO.search(anon), ISO.search(anon).group(0)
    out = tmp_path / "anon"
    sessions = [json.loads(x) for x in (out / "sessions.jsonl").read_text().splitlines()]
    assert "seed" not in sessions[0] and all(s["started_at"] == 0.0 for s in sessions)
    assert all(s["ended_at"] is None or s["ended_at"] >= 0 for s in sessions)
    meta = [json.loads(x) for x in (out / "meta.jsonl").read_text().splitlines()]
    assert [m["key"] for m in meta] == ["created_by"]
    events = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
    excluded = [json.loads(e["detail"]) for e in events if e["kind"] == "session_excluded"]
    assert excluded == [{"reason": "[removed]"}]
    note = next(json.loads(e["detail"]) for e in events if e["kind"] == "note")
    assert note == {"note": "[removed]", "saved": "[path removed]",
                    "started_at": note["started_at"], "pause_reason": "operator"}
    assert isinstance(note["started_at"], float)  # seconds since that session's start
    assert all(e["session_id"] is not None for e in events)  # no station-level events
    trials = [json.loads(x) for x in (out / "trials.jsonl").read_text().splitlines()]
    assert trials and all(isinstance(t["started_at"], float) for t in trials)
    readme = (out / "README.txt").read_text()
    assert "anonymized" in readme and "no calendar date" in readme
    dictionary = (out / "data_dictionary.csv").read_text()
    assert "seconds since the session's start" in dictionary and ",seed," not in dictionary


def test_keep_dates_keeps_the_dates_and_the_readme_says_so(db, tmp_path, capsys):
    path, station_id = db
    anon = _export(path, tmp_path / "dated", "--anonymize", "--keep-dates")
    capsys.readouterr()
    assert ISO.search(anon)
    for secret in (NAME, PHONE, station_id, str(SEED), "/home/lab"):
        assert secret not in anon, secret
    readme = (tmp_path / "dated" / "README.txt").read_text()
    assert "DATES ARE KEPT (--keep-dates)" in readme


def test_keep_dates_without_anonymize_is_one_line(db, tmp_path, capsys):
    path, _ = db
    assert main(["export", str(path), "--out", str(tmp_path / "x"), "--keep-dates"]) != 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--keep-dates" in err


def test_the_dictionary_says_per_column_what_anonymize_does():
    for column in COLUMNS:
        said = treatment(column.table, column.name, column.unit)
        assert said, column
        if column.unit == TIME and said != "left out":
            assert "seconds since the session's start" in said, column
    assert treatment("sessions", "seed") == "left out"
    assert "random order" in treatment("participants", "code")
    from conftest import ROOT

    text = (ROOT / "docs" / "data_dictionary.md").read_text(encoding="utf-8")
    assert "with `--anonymize`" in text
    assert "| `seed` | INTEGER | - |" in text and "left out |" in text
