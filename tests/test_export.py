"""Export: row counts, lossless CSV round trip, anonymization, snapshots under concurrent writes."""

from __future__ import annotations

import csv
import json
import sqlite3
import sys
import time

import pytest

from station.cli import main as cli_main
from station.errors import StoreError
from station.store import Store, export_database
from station.store import export as export_module
from station.store.dictionary import COLUMNS, columns_of
from station.store.export import export_command
from station.store.formats import read_csv
from station.store.anonymize import DROPPED_TABLES
from station.store.schema import TABLES
from store_fixtures import make_samples, make_trial_row, populate

FORMATS = ["csv", "jsonl", "parquet"]
CODES = ["alice-7f3q", "bob-Zz91", "Zoë-ß42"]
CONSENT = "I consent to the XYZZY obstacle study, version 3; my data may be shared."


@pytest.fixture
def db(tmp_path):
    path = tmp_path / "station.db"
    with Store.open(path) as store:
        populate(store, n_sessions=2, trials_per_block=2, samples_per_trial=30)
        for code in CODES:
            pid = store.create_participant(code)
            sid = store.create_session(pid, "hrc_obstacle", f"[consent]\ntext = {CONSENT!r}\n",
                                       ["individual"], 3)
            store.record_consent(sid, pid, "3", CONSENT, agreed=code != CODES[1])
            store.log_event(sid, "registered", {
                "code": code, "note": f"participant {code} said: a,b\n\"quoted\"",
                code: [CONSENT, 1.5, None], "shown": CONSENT})
            bid = store.create_block(sid, 0, "individual", 1, obstacles=False)
            trial = make_trial_row(bid, 0, outcome="timeout")
            trial.update(obstacle_ax=None, obstacle_ay=None, obstacle_bx=None, obstacle_by=None,
                         movement_time_s=None, side_passed=None, target_entry_s=None)
            store.write_trial(trial, make_samples(25, seed=9, partner=False, dyad=True))
    return path


def _db_rows(path, table):
    conn = sqlite3.connect(path)
    cursor = conn.execute(f"SELECT * FROM {table} ORDER BY rowid")
    names = [d[0] for d in cursor.description]
    rows = [dict(zip(names, r)) for r in cursor]
    conn.close()
    return rows


def _db_counts(path):
    conn = sqlite3.connect(path)
    counts = {t: conn.execute(f"SELECT count(*) FROM {t}").fetchone()[0] for t in TABLES}
    conn.close()
    return counts


def _file_rows(out, table, fmt):
    path = out / f"{table}.{fmt}"
    if fmt == "csv":
        return read_csv(path, table)
    if fmt == "jsonl":
        return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines()]
    import pyarrow.parquet as pq

    return pq.read_table(path).to_pylist()


@pytest.mark.parametrize("fmt", FORMATS)
def test_row_counts_equal_the_database(db, tmp_path, fmt):
    out = tmp_path / "out"
    counts = export_database(db, out, fmt)
    assert counts == _db_counts(db)
    assert counts["samples"] == 2 * 4 * 2 * 30 + 3 * 25
    for table in TABLES:
        assert len(_file_rows(out, table, fmt)) == counts[table]
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted([f"{t}.{fmt}" for t in TABLES] + ["data_dictionary.csv", "data_dictionary.md",
                                                           "README.txt"])
    assert "NOT anonymized" in (out / "README.txt").read_text()


@pytest.mark.parametrize("fmt", FORMATS)
def test_round_trip_loses_no_column_or_value(db, tmp_path, fmt):
    out = tmp_path / "out"
    export_database(db, out, fmt)
    for table in TABLES:
        assert _file_rows(out, table, fmt) == _db_rows(db, table), table


def test_csv_nulls_are_empty_fields_and_nothing_else_is(db, tmp_path):
    out = tmp_path / "out"
    export_database(db, out, "csv")
    for table in TABLES:
        with (out / f"{table}.csv").open(newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            header = next(reader)
            assert header == [c.name for c in columns_of(table)]
            raw = list(reader)
        db_rows = _db_rows(db, table)
        for fields, row in zip(raw, db_rows):
            for field, name in zip(fields, header):
                assert (field == "") == (row[name] is None), (table, name)
    nulls = sum(r["ref_x"] is None for r in _db_rows(db, "samples"))
    assert nulls > 0


def test_data_dictionary_files(db, tmp_path):
    out = tmp_path / "out"
    export_database(db, out, "csv")
    with (out / "data_dictionary.csv").open(newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["table", "column", "type", "unit", "meaning"]
    assert [(r["table"], r["column"]) for r in rows] == [(c.table, c.name) for c in COLUMNS]
    assert "| `movement_time_s` | REAL | s |" in (out / "data_dictionary.md").read_text()


@pytest.mark.parametrize("fmt", FORMATS)
def test_anonymize_leaves_no_code_and_no_consent_text(db, tmp_path, fmt):
    out = tmp_path / "anon"
    counts = export_database(db, out, fmt, anonymize=True)
    # all rows but synthetic_truth's, meta's station_id and created_at, and the events of
    # no session (populate's station-level ones)
    expected = {t: n for t, n in _db_counts(db).items() if t not in DROPPED_TABLES}
    conn = sqlite3.connect(db)
    expected["meta"] = 1
    expected["events"] = conn.execute("SELECT count(*) FROM events WHERE session_id IS NOT "
                                      "NULL").fetchone()[0]
    conn.close()
    assert counts == expected
    assert not list(out.glob("synthetic_truth.*"))
    secrets = CODES + [f"synthetic-0-{i:03d}" for i in range(2)] + [CONSENT, "XYZZY"]
    for path in out.iterdir():
        data = path.read_bytes()
        for secret in secrets:
            assert secret.encode() not in data, (path.name, secret)
    codes = [r["code"] for r in _file_rows(out, "participants", fmt)]
    assert sorted(codes) == ["P001", "P002", "P003", "P004", "P005"]
    consents = _file_rows(out, "consents", fmt)
    assert "consent_text" not in consents[0] and len(consents[0]["text_sha256"]) == 64
    assert "protocol_text" not in _file_rows(out, "sessions", fmt)[0]
    details = [json.loads(e["detail"]) for e in _file_rows(out, "events", fmt)]
    registered = [d for d in details if "shown" in d]
    assert len(registered) == 3
    for detail in registered:  # the code's pseudonym, the consent text removed, the note too
        code = detail["code"]
        assert code in codes and detail[code][0] == "[consent text removed]"
        assert detail["note"] == "[removed]"


def test_anonymized_pseudonyms_are_drawn_anew_and_consistent(db, tmp_path):
    # the order is random per export (stored nowhere), so two exports differ; within one
    # export every table agrees (each session's participant and blocks found again)
    orders = set()
    for name in "abcdef":
        export_database(db, tmp_path / name, "csv", anonymize=True)
        sessions = _file_rows(tmp_path / name, "sessions", "csv")
        people = {r["id"]: r["code"] for r in _file_rows(tmp_path / name, "participants", "csv")}
        assert [people[s["participant_id"]] for s in sessions][:2] == ["P001", "P002"]
        blocks = _file_rows(tmp_path / name, "blocks", "csv")
        # the database's sessions have 4, 4, 1, 1, 1 blocks: where they land tells the order
        orders.add(tuple(sum(b["session_id"] == s["id"] for b in blocks) for s in sessions))
        assert {b["session_id"] for b in blocks} <= {s["id"] for s in sessions}
        trials = _file_rows(tmp_path / name, "trials", "csv")
        assert [t["id"] for t in trials] == list(range(1, len(trials) + 1))
        assert [s["id"] for s in sessions] == list(range(1, len(sessions) + 1))
    assert len(orders) > 1  # 10 patterns: 6 exports in one has a chance of 1e-5
    with (tmp_path / "a" / "data_dictionary.csv").open(newline="") as fh:
        documented = {(r["table"], r["column"]) for r in csv.DictReader(fh)}
    assert ("consents", "consent_text") not in documented
    assert ("sessions", "protocol_text") not in documented
    assert ("consents", "text_sha256") in documented


def test_export_while_another_connection_holds_a_write_transaction(db, tmp_path):
    before = _db_counts(db)
    writer = sqlite3.connect(db, isolation_level=None)
    writer.execute("BEGIN IMMEDIATE")
    writer.execute("INSERT INTO participants (code, created_at) VALUES ('uncommitted', 'x')")
    writer.execute("DELETE FROM samples WHERE trial_id = 1")
    try:
        start = time.monotonic()
        counts = export_database(db, tmp_path / "out", "csv")
        assert time.monotonic() - start < 2.0  # did not wait for the writer's lock
        assert counts == before
        text = (tmp_path / "out" / "participants.csv").read_text()
        assert "uncommitted" not in text
    finally:
        writer.execute("COMMIT")
        writer.close()
    counts = export_database(db, tmp_path / "out2", "csv")
    assert counts["participants"] == before["participants"] + 1
    assert counts["samples"] < before["samples"]


def test_export_is_one_snapshot_while_trials_are_committed(db, tmp_path):
    other = Store.open(db)
    block_id = other.blocks_of(1)[0].id
    added = []

    def write_between_tables(table, done, total):
        if done == total and table in ("blocks", "trials"):
            ordinal = 100 + len(added)
            added.append(other.write_trial(make_trial_row(block_id, ordinal), make_samples(40)))

    try:
        counts = export_database(db, tmp_path / "out", "csv", progress=write_between_tables)
    finally:
        other.close()
    assert len(added) == 2
    exported_trials = read_csv(tmp_path / "out" / "trials.csv", "trials")
    exported_samples = read_csv(tmp_path / "out" / "samples.csv", "samples")
    assert {t["id"] for t in exported_trials}.isdisjoint(added)
    assert {s["trial_id"] for s in exported_samples}.isdisjoint(added)
    per_trial = {}
    for s in exported_samples:
        per_trial[s["trial_id"]] = per_trial.get(s["trial_id"], 0) + 1
    assert per_trial == {t["id"]: t["n_samples"] for t in exported_trials}
    assert _db_counts(db)["trials"] == counts["trials"] + 2


def test_samples_are_streamed_in_chunks(db, tmp_path, monkeypatch):
    monkeypatch.setattr(export_module, "CHUNK_ROWS", 7)
    calls = []
    counts = export_database(db, tmp_path / "out", "parquet",
                             progress=lambda t, d, n: calls.append((t, d, n)))
    done = [d for t, d, n in calls if t == "samples"]
    assert len(done) == -(-counts["samples"] // 7)
    assert done == sorted(done) and done[-1] == counts["samples"]
    assert len(_file_rows(tmp_path / "out", "samples", "parquet")) == counts["samples"]


def test_parquet_without_pyarrow_says_how_to_install(db, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    with pytest.raises(StoreError, match=r"pip install 'station\[parquet\]'"):
        export_database(db, tmp_path / "out", "parquet")
    assert not (tmp_path / "out").exists()


def test_bad_inputs(db, tmp_path):
    with pytest.raises(StoreError, match="unknown export format 'xlsx'; choose one of: csv, jsonl, parquet"):
        export_database(db, tmp_path / "out", "xlsx")
    (tmp_path / "file").write_text("x")
    with pytest.raises(StoreError, match="is not a directory"):
        export_database(db, tmp_path / "file", "csv")
    (tmp_path / "notes.db").write_text("not a database at all")
    with pytest.raises(StoreError, match="not SQLite"):
        export_database(tmp_path / "notes.db", tmp_path / "out", "csv")
    with pytest.raises(StoreError, match="does not exist"):
        export_database(tmp_path / "missing.db", tmp_path / "out", "csv")
    assert not (tmp_path / "missing.db").exists()
    assert not (tmp_path / "out").exists()


def test_export_command_prints_a_summary(db, tmp_path, capsys):
    assert export_command(db, tmp_path / "out", "jsonl", True) == 0
    out = capsys.readouterr().out
    assert "samples" in out and str(tmp_path / "out") in out and "anonymized" in out


def test_cli_export(db, tmp_path, capsys):
    assert cli_main(["export", str(db), "--out", str(tmp_path / "out"), "--format", "csv"]) == 0
    assert (tmp_path / "out" / "samples.csv").exists()
    assert cli_main(["export", str(tmp_path / "nope.db"), "--out", str(tmp_path / "o")]) == 1
    assert "does not exist" in capsys.readouterr().err
