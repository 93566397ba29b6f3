"""The schema: contract tables and columns, pragmas, CHECK constraints, the data dictionary."""

from __future__ import annotations

import re
import sqlite3
import uuid

import pytest

from station.store import Store
from station.store.dictionary import COLUMNS, TABLE_MEANINGS, columns_of, render_markdown
from station.store.schema import APPLICATION_ID, SCHEMA_VERSION, TABLES
from store_fixtures import raw_connection

CONTRACT = {
    "participants": "id code created_at synthetic",
    "sessions": "id participant_id protocol_name protocol_sha256 block_order seed status "
                "started_at ended_at protocol_text synthetic input_source second_participant_id",
    "consents": "id session_id consent_version text_sha256 agreed at participant_id consent_text",
    "blocks": "id session_id ordinal kind leader_coefficient status started_at ended_at "
              "n_trials_planned obstacles show_partner_plan fit_id",
    "trials": "id block_id ordinal target_distance_m target_width_m target_x target_y start_x "
              "start_y obstacle_ax obstacle_ay obstacle_bx obstacle_by index_of_difficulty "
              "outcome movement_time_s missed_deadlines started_at ended_at condition_index "
              "onset_s target_entry_s side_passed min_clearance_m n_samples repeat_of_ordinal "
              "duration_s onset_clock_s",
    "samples": "trial_id t phase x y vx vy fhx fhy frx fry ref_x ref_y fh2x fh2y clock_s",
    "tlx": "id session_id block_id mental physical temporal performance effort frustration "
           "raw_score weighted_score submitted_at participant_id",
    "tlx_pairs": "id session_id scale_a scale_b chosen participant_id presented_index at",
    "fits": "id session_id source_block_id params rmse_m created_at n_trials fit_seconds "
            "accepted detail",
    "events": "id session_id at kind detail",
    "meta": "key value",
    "migrations": "version name applied_at",
    "clock_readings": "id session_id block_id reason station_clock_s lsl_clock_s unix_s "
                      "uncertainty_s at",
    "synthetic_truth": "participant_id generator params created_at",
}


@pytest.fixture
def store(tmp_path):
    with Store.open(tmp_path / "station.db") as s:
        yield s


def _columns(conn: sqlite3.Connection, table: str) -> dict[str, tuple]:
    return {r[1]: r for r in conn.execute(f"PRAGMA table_info({table})")}


@pytest.mark.parametrize(("table", "column"), [
    (t, c) for t, cols in CONTRACT.items() for c in cols.split()
])
def test_contract_column_exists(store, table, column):
    assert column in _columns(raw_connection(store), table)


def test_no_undocumented_tables(store):
    names = {r[0] for r in raw_connection(store).execute(
        "SELECT name FROM sqlite_master WHERE type = 'table'")}
    assert names == set(TABLES) == set(CONTRACT) == set(TABLE_MEANINGS)


@pytest.mark.parametrize("table", TABLES)
def test_dictionary_matches_schema_column_for_column(store, table):
    schema = [(r[1], r[2]) for r in raw_connection(store).execute(f"PRAGMA table_info({table})")]
    documented = [(c.name, c.type) for c in columns_of(table)]
    assert documented == schema


def test_every_dictionary_entry_has_a_meaning_and_known_type():
    for col in COLUMNS:
        assert col.meaning.strip(), col
        assert col.type in ("INTEGER", "REAL", "TEXT"), col


def test_render_markdown_has_one_row_per_column():
    text = render_markdown()
    rows = [line for line in text.splitlines() if line.startswith("| `")]
    assert len(rows) == len(COLUMNS)
    assert "### `samples`" in text and "| `fh2x` | REAL | N |" in text


def test_samples_is_a_compact_rowid_table_indexed_by_trial(store):
    conn = raw_connection(store)
    sql = conn.execute("SELECT sql FROM sqlite_master WHERE name = 'samples'").fetchone()[0]
    assert "WITHOUT ROWID" not in sql.upper()
    assert "id" not in _columns(conn, "samples")
    indexed = [conn.execute(f"PRAGMA index_info({r[1]})").fetchall()
               for r in conn.execute("PRAGMA index_list(samples)")]
    assert [[col[2] for col in idx] for idx in indexed] == [["trial_id"]]


def test_pragmas(store):
    conn = raw_connection(store)
    assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert conn.execute("PRAGMA foreign_keys").fetchone()[0] == 1
    assert conn.execute("PRAGMA synchronous").fetchone()[0] == 1  # NORMAL
    assert conn.execute("PRAGMA application_id").fetchone()[0] == APPLICATION_ID
    assert conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION


def test_migrations_recorded_in_order(store):
    rows = raw_connection(store).execute("SELECT version, name FROM migrations ORDER BY rowid").fetchall()
    assert [r[0] for r in rows] == list(range(1, SCHEMA_VERSION + 1))
    assert rows[0][1] == "initial_schema"


def test_meta_has_station_id_and_created_at(store):
    meta = store.meta()
    assert uuid.UUID(meta["station_id"]).version == 4
    assert meta["created_at"].endswith("Z")
    assert store.station_id == meta["station_id"]


def test_station_id_is_stable_across_reopen_and_differs_between_files(tmp_path):
    with Store.open(tmp_path / "a.db") as a:
        first = a.station_id
    with Store.open(tmp_path / "a.db") as a, Store.open(tmp_path / "b.db") as b:
        assert a.station_id == first
        assert b.station_id != first


def test_foreign_keys_enforced(store):
    with pytest.raises(sqlite3.IntegrityError, match="FOREIGN KEY"):
        raw_connection(store).execute(
            "INSERT INTO samples (trial_id, t, phase, x, y, vx, vy, fhx, fhy, frx, fry) "
            "VALUES (999, 0, 'reach', 0, 0, 0, 0, 0, 0, 0, 0)")
    assert store.count("samples") == 0


def _raw_trial_setup(conn: sqlite3.Connection) -> int:
    conn.execute("INSERT INTO participants (id, code, created_at) VALUES (1, 'p', 'now')")
    conn.execute(
        "INSERT INTO sessions (id, participant_id, protocol_name, protocol_sha256, protocol_text, "
        "block_order, seed, input_source, started_at) "
        "VALUES (1, 1, 'x', ?, 'toml', '[]', 0, 'browser', 'now')", ("0" * 64,))
    conn.execute("INSERT INTO blocks (id, session_id, ordinal, kind, n_trials_planned) "
                 "VALUES (1, 1, 0, 'individual', 1)")
    return 1


_TRIAL_SQL = (
    "INSERT INTO trials (block_id, ordinal, target_distance_m, target_width_m, target_x, "
    "target_y, start_x, start_y, index_of_difficulty, outcome, n_samples, started_at, ended_at) "
    "VALUES (1, ?, 0.15, 0.02, 0.15, 0, 0, 0, 3.09, ?, 0, 'now', 'now')"
)


@pytest.mark.parametrize(("outcome", "ok"), [
    ("success", True), ("collision", True), ("timeout", True), ("aborted", True),
    ("crash", False), ("SUCCESS", False), ("", False), (None, False),
])
def test_check_trial_outcome(store, outcome, ok):
    conn = raw_connection(store)
    _raw_trial_setup(conn)
    if ok:
        conn.execute(_TRIAL_SQL, (0, outcome))
    else:
        with pytest.raises(sqlite3.IntegrityError):
            conn.execute(_TRIAL_SQL, (0, outcome))


@pytest.mark.parametrize(("phase", "ok"), [
    ("reach", True), ("dwell", True), ("return", True), ("rest", False), ("Reach", False),
    (None, False),
])
def test_check_sample_phase(store, phase, ok):
    conn = raw_connection(store)
    _raw_trial_setup(conn)
    conn.execute(_TRIAL_SQL, (0, "success"))
    sql = ("INSERT INTO samples (trial_id, t, phase, x, y, vx, vy, fhx, fhy, frx, fry) "
           "VALUES (1, 0, ?, 0, 0, 0, 0, 0, 0, 0, 0)")
    if ok:
        conn.execute(sql, (phase,))
    else:
        with pytest.raises(sqlite3.IntegrityError):
            conn.execute(sql, (phase,))


@pytest.mark.parametrize(("rating", "ok"), [
    (0, True), (5, True), (50, True), (100, True), (50.0, True),
    (-5, False), (105, False), (52, False), (55.5, False), ("50x", False), (None, False),
])
def test_check_tlx_rating(store, rating, ok):
    conn = raw_connection(store)
    _raw_trial_setup(conn)
    sql = ("INSERT INTO tlx (session_id, block_id, participant_id, mental, physical, temporal, "
           "performance, effort, frustration, raw_score, submitted_at) "
           "VALUES (1, 1, 1, ?, 50, 50, 50, 50, 50, 50, 'now')")
    if ok:
        conn.execute(sql, (rating,))
    else:
        with pytest.raises(sqlite3.IntegrityError):
            conn.execute(sql, (rating,))


@pytest.mark.parametrize("column", [c for c in COLUMNS if c.type == "TEXT"],
                         ids=lambda c: f"{c.table}.{c.name}")
def test_every_text_column_has_a_check(store, column):
    # the CSV convention (empty field = NULL) relies on TEXT never holding ''
    sql = raw_connection(store).execute(
        "SELECT sql FROM sqlite_master WHERE name = ?", (column.table,)).fetchone()[0]
    # one definition per line, or appended to the last line by ALTER TABLE ADD COLUMN
    defs = re.split(r"\n|,\s(?=\w+ (?:TEXT|INTEGER|REAL)\b)", sql)
    line = next(l for l in defs if l.strip().startswith(column.name + " "))
    assert "CHECK" in line, line


def test_text_columns_reject_the_empty_string(store):
    conn = raw_connection(store)
    with pytest.raises(sqlite3.IntegrityError):
        conn.execute("INSERT INTO participants (code, created_at) VALUES ('', 'now')")
    _raw_trial_setup(conn)
    with pytest.raises(sqlite3.IntegrityError):
        conn.execute("INSERT INTO events (at, kind, detail) VALUES ('now', 'k', '')")


@pytest.mark.parametrize(("block_order", "ok"), [
    ('["individual"]', True), ("[]", True), ('{"a": 1}', False), ("not json", False),
])
def test_block_order_must_be_a_json_list(store, block_order, ok):
    conn = raw_connection(store)
    conn.execute("INSERT INTO participants (id, code, created_at) VALUES (1, 'p', 'now')")
    sql = ("INSERT INTO sessions (participant_id, protocol_name, protocol_sha256, protocol_text, "
           "block_order, seed, input_source, started_at) VALUES (1, 'x', ?, 't', ?, 0, 'browser', 'now')")
    if ok:
        conn.execute(sql, ("0" * 64, block_order))
    else:
        with pytest.raises(sqlite3.IntegrityError):
            conn.execute(sql, ("0" * 64, block_order))


def test_input_source_is_guarded_in_a_new_file_with_the_vocabulary(store):
    from station.store.schema import SCHEMA_V3
    from station.vocabulary import INPUT_SOURCES

    conn = raw_connection(store)
    triggers = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'trigger'")}
    assert {"sessions_input_source_insert", "sessions_input_source_update"} <= triggers
    # the migration spells the values out (it is history): they are the vocabulary's
    assert f"must be one of: {', '.join(INPUT_SOURCES)}'" in SCHEMA_V3
    assert re.findall(r"NEW\.input_source = '(\w+)'", SCHEMA_V3) == [*INPUT_SOURCES] * 2
    pid = store.create_participant("p")
    for source in INPUT_SOURCES:
        store.create_session(pid, "x", "t", [], 1, input_source=source)
    with pytest.raises(sqlite3.IntegrityError, match="browser, device, simulated"):
        conn.execute(
            "INSERT INTO sessions (participant_id, protocol_name, protocol_sha256, protocol_text, "
            "block_order, seed, input_source, started_at) "
            "VALUES (?, 'x', ?, 't', '[]', 0, 'mouse', 'now')", (pid, "0" * 64))
