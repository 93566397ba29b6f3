"""Opening a database: what is refused and how, read-only use, migration, a full disk."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from station.errors import StationError, StoreError
from station.store import (
    ConstraintError,
    NewerSchemaError,
    NotAStationDatabaseError,
    Store,
    StoreFullError,
    StoreReadOnlyError,
)
from station.store.schema import MIGRATIONS, SCHEMA_VERSION
from store_fixtures import make_samples, make_trial_row, populate, raw_connection


def test_creates_a_new_database(tmp_path):
    path = tmp_path / "new.db"
    with Store.open(path) as store:
        assert store.count("participants") == 0
    assert path.read_bytes()[:16] == b"SQLite format 3\x00"


def test_store_errors_are_station_errors():
    assert issubclass(NotAStationDatabaseError, StoreError)
    assert issubclass(StoreError, StationError)


@pytest.mark.parametrize("content", [b"hello, this is a text file\n" * 10, b"\x00" * 4096, b"x"])
def test_not_sqlite_file(tmp_path, content):
    path = tmp_path / "notes.db"
    path.write_bytes(content)
    with pytest.raises(NotAStationDatabaseError, match=r"notes\.db is not a station database \(not SQLite"):
        Store.open(path)
    assert path.read_bytes() == content


def test_newer_schema(tmp_path):
    path = tmp_path / "future.db"
    Store.open(path).close()
    conn = sqlite3.connect(path)
    conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 3}")
    conn.close()
    message = (rf"future\.db was written by a newer station \(schema {SCHEMA_VERSION + 3} > "
               rf"{SCHEMA_VERSION}\); upgrade station")
    for kwargs in ({}, {"readonly": True}, {"create": False}):
        with pytest.raises(NewerSchemaError, match=message):
            Store.open(path, **kwargs)


def test_sqlite_file_of_another_application(tmp_path):
    path = tmp_path / "other.db"
    conn = sqlite3.connect(path)
    conn.execute("CREATE TABLE recipes (id INTEGER PRIMARY KEY, name TEXT)")
    conn.commit()
    conn.close()
    for kwargs in ({}, {"create": False}, {"readonly": True}):
        with pytest.raises(NotAStationDatabaseError, match="not a station database"):
            Store.open(path, **kwargs)
    conn = sqlite3.connect(path)
    assert [r[0] for r in conn.execute("SELECT name FROM sqlite_master")] == ["recipes"]
    assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "delete"


def test_empty_sqlite_file_without_create(tmp_path):
    path = tmp_path / "empty.db"
    sqlite3.connect(path).execute("PRAGMA user_version = 0").close()
    with pytest.raises(NotAStationDatabaseError, match="without station tables"):
        Store.open(path, create=False)
    Store.open(path, create=True).close()
    Store.open(path, create=False).close()


def test_missing_file_without_create(tmp_path):
    for kwargs in ({"create": False}, {"readonly": True}):
        with pytest.raises(StoreError, match="does not exist"):
            Store.open(tmp_path / "absent.db", **kwargs)
    assert not (tmp_path / "absent.db").exists()


def test_directory_is_refused(tmp_path):
    with pytest.raises(NotAStationDatabaseError, match="is a directory"):
        Store.open(tmp_path)


def test_missing_directory(tmp_path):
    with pytest.raises(StoreReadOnlyError, match="does not exist"):
        Store.open(tmp_path / "no" / "such" / "dir.db")


def test_unwritable_location():
    # /proc refuses new files even for root, so this works whoever runs the tests.
    with pytest.raises(StoreReadOnlyError, match="station-test.db"):
        Store.open(Path("/proc/station-test.db"))


def test_unwritable_file_is_refused_before_touching_it(tmp_path, monkeypatch):
    from station.store import opening

    path = tmp_path / "s.db"
    Store.open(path).close()
    monkeypatch.setattr(opening.os, "access",
                        lambda p, mode: Path(p) != path or mode == opening.os.R_OK)
    with pytest.raises(StoreReadOnlyError, match=r"s\.db is not writable"):
        Store.open(path)
    Store.open(path, readonly=True).close()


def test_readonly_store_refuses_writes_and_reads_fine(tmp_path):
    path = tmp_path / "s.db"
    with Store.open(path) as writer:
        populate(writer)
    with Store.open(path, readonly=True) as reader:
        assert reader.readonly
        assert reader.count("trials") == 12
        with pytest.raises(StoreReadOnlyError, match="read-only"):
            reader.create_participant("x")
        with pytest.raises(StoreReadOnlyError), reader.atomic():
            pass


def test_closed_store_refuses_writes(tmp_path):
    store = Store.open(tmp_path / "s.db")
    store.close()
    store.close()
    with pytest.raises(StoreError, match="closed"):
        store.create_participant("late")
    with pytest.raises(StoreError, match="closed"):
        store.blocks_of(1)


def test_reopen_keeps_data_and_does_not_migrate_again(tmp_path):
    path = tmp_path / "s.db"
    with Store.open(path) as store:
        populate(store)
    with Store.open(path) as store:
        assert store.count("trials") == 12
        assert store.count("migrations") == len(MIGRATIONS)


def test_two_stores_on_one_file(tmp_path):
    path = tmp_path / "s.db"
    with Store.open(path) as a, Store.open(path) as b:
        pid = a.create_participant("alpha")
        assert b.get_participant(pid).code == "alpha"
        b.create_participant("beta")
        assert a.participant_by_code("beta") is not None


def test_disk_full_is_a_store_error_and_writes_nothing(tmp_path):
    with Store.open(tmp_path / "s.db") as store:
        ids = populate(store, trials_per_block=1, samples_per_trial=10)
        pages = raw_connection(store).execute("PRAGMA page_count").fetchone()[0]
        raw_connection(store).execute(f"PRAGMA max_page_count = {pages + 2}")
        before = store.count("samples"), store.count("trials")
        with pytest.raises(StoreFullError, match="disk is full"):
            store.write_trial(make_trial_row(ids["blocks"][0], 99), make_samples(20_000))
        assert (store.count("samples"), store.count("trials")) == before
        store.log_event(None, "still_usable")  # the connection is not left in a transaction


def _schema_1_file(path: Path, monkeypatch) -> None:
    """A database as the first schema wrote it: a participant, a session and one block."""
    from station.store import opening, schema

    with monkeypatch.context() as m:
        m.setattr(opening, "MIGRATIONS", schema.MIGRATIONS[:1])
        m.setattr(opening, "SCHEMA_VERSION", 1)
        with Store.open(path) as store:
            pid = store.create_participant("old")
            sid = store.create_session(pid, "demo", "name = 'demo'", ["individual"], 1)
            raw_connection(store).execute(
                "INSERT INTO blocks (session_id, ordinal, kind, n_trials_planned) "
                "VALUES (?, 0, 'individual', 9)", (sid,))
    conn = sqlite3.connect(path)
    assert conn.execute("PRAGMA user_version").fetchone()[0] == 1
    assert "participant_id" not in {r[1] for r in conn.execute("PRAGMA table_info(blocks)")}
    conn.close()


def test_a_file_of_the_first_schema_is_read_as_it_is_and_migrated_on_write(tmp_path,
                                                                         monkeypatch):
    from station.store.export import export_database

    path = tmp_path / "v1.db"
    _schema_1_file(path, monkeypatch)
    # read-only (report, export): read as it is, never changed
    with Store.open(path, readonly=True) as store:
        assert store.blocks_of(1)[0].kind == "individual"
    counts = export_database(path, tmp_path / "out", "csv")
    assert counts["blocks"] == 1
    header = (tmp_path / "out" / "blocks.csv").read_text().splitlines()[0].split(",")
    assert "participant_id" not in header and "kind" in header
    dictionary = (tmp_path / "out" / "data_dictionary.csv").read_text()
    assert "blocks,participant_id" not in dictionary and "blocks,kind" in dictionary
    assert sqlite3.connect(path).execute("PRAGMA user_version").fetchone()[0] == 1
    # opened for writing: migrated to the current schema, data kept
    with Store.open(path) as store:
        assert store.count("migrations") == SCHEMA_VERSION
        block = store.blocks_of(1)[0]
        assert block.kind == "individual" and block.participant_id is None
        assert store.get_participant(1).code == "old"
        # the session schema 1 stored with the old default "mouse" (not synthetic)
        assert store.get_session(1).input_source == "browser"
    assert sqlite3.connect(path).execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION


def _schema_2_file(path: Path, monkeypatch) -> None:
    """A database as schema 2 wrote it: the sessions the old default input source "mouse"
    gave (one real, one synthetic) and one with a source of no known meaning."""
    from station.store import opening, schema

    with monkeypatch.context() as m:
        m.setattr(opening, "MIGRATIONS", schema.MIGRATIONS[:2])
        m.setattr(opening, "SCHEMA_VERSION", 2)
        with Store.open(path) as store:
            for code, synthetic, source in (("real", 0, "mouse"), ("sim", 1, "mouse"),
                                            ("odd", 0, "tablet")):
                pid = store.create_participant(code, synthetic=bool(synthetic))
                raw_connection(store).execute(
                    "INSERT INTO sessions (participant_id, protocol_name, protocol_sha256, "
                    "protocol_text, block_order, seed, input_source, synthetic, started_at) "
                    "VALUES (?, 'demo', ?, 't', '[]', 1, ?, ?, 'now')",
                    (pid, "0" * 64, source, synthetic))
    assert sqlite3.connect(path).execute("PRAGMA user_version").fetchone()[0] == 2


def _input_sources(path: Path) -> list[str]:
    conn = sqlite3.connect(path)
    try:
        return [r[0] for r in conn.execute("SELECT input_source FROM sessions ORDER BY id")]
    finally:
        conn.close()


def test_migration_3_rewrites_mouse_to_what_it_meant_and_guards_input_source(tmp_path,
                                                                           monkeypatch):
    from station.store.schema import MIGRATIONS

    path = tmp_path / "v2.db"
    _schema_2_file(path, monkeypatch)
    with Store.open(path, readonly=True) as store:  # read as it is, never changed
        assert [s.input_source for s in store.sessions_with_status("registered")] == \
            ["mouse", "mouse", "tablet"]
    assert _input_sources(path) == ["mouse", "mouse", "tablet"]
    with Store.open(path) as store:
        assert [m.name for m in MIGRATIONS][2] == "input_source_vocabulary"
        assert store.count("migrations") == SCHEMA_VERSION >= 3
        # "mouse": synthetic -> simulated, else browser; an unknown value is kept as it is
        assert [store.get_session(i).input_source for i in (1, 2, 3)] == \
            ["browser", "simulated", "tablet"]
        pid = store.create_participant("new")
        with pytest.raises(ConstraintError, match=r"'mouse' is not one of: browser, device, "
                                                  r"simulated"):
            store.create_session(pid, "demo", "t", [], 1, input_source="mouse")
        conn = raw_connection(store)
        # below the store's own check, the file itself refuses other values
        with pytest.raises(sqlite3.IntegrityError, match="input_source must be one of"):
            conn.execute("INSERT INTO sessions (participant_id, protocol_name, protocol_sha256, "
                         "protocol_text, block_order, seed, input_source, started_at) "
                         "VALUES (?, 'demo', ?, 't', '[]', 1, 'mouse', 'now')", (pid, "0" * 64))
        with pytest.raises(sqlite3.IntegrityError, match="input_source must be one of"):
            conn.execute("UPDATE sessions SET input_source = 'joystick' WHERE id = 1")
        assert store.get_session(1).input_source == "browser"
        sid = store.create_session(pid, "demo", "t", [], 1, input_source="device")
        assert store.get_session(sid).input_source == "device"
    assert _input_sources(path) == ["browser", "simulated", "tablet", "device"]
