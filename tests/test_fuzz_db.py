"""Fuzzing a corrupted database file: only StoreError subclasses, one-line CLI errors.

A real small station database (a simulated session of a small protocol: 18 trials with
their samples at 50 Hz, TLX, pairs, fit, events; about 100 pages) is damaged in seeded random ways — byte flips anywhere, in the
100-byte header or in the schema page, zeroed or duplicated pages, truncation (at random
and at page boundaries), junk appended, and a junk ``-wal`` file beside it — thousands of
times. For every damaged copy:

* ``Store.open`` (read-write, as `station serve` opens it, and read-only, as the export
  and the report open it) raises only ``StoreError`` subclasses or succeeds; when it
  succeeds, reading everything through the store's query methods raises only StoreError;
* ``station export`` / ``station report`` (in-process ``main``; a subset, as they are
  slower) exit 0 or 1 with exactly one ``station: error:`` line and no traceback;
* the start-up of ``station serve`` (``StationController.start``, which reads every
  unfinished session back) raises only StationError, never a decoding error from a damaged
  row (a subset).
"""

from __future__ import annotations

import random
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from station.cli import main
from station.errors import StationError, StoreError
from station.protocol.load import load_protocol
from station.session.controller import StationController
from station.store import Store
from store_fixtures import raw_connection

ROOT = Path(__file__).resolve().parents[1]
PAGE = 4096


SMALL = """
name = "small"
title = "Small protocol for the corruption fuzz"
description = "Two blocks of 9 trials recorded at 50 Hz: a real session in a few hundred kB."
participants_per_session = 1
[consent]
version = "c-1"
text = "Synthetic consent."
[loop]
recording_rate_hz = 50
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


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> bytes:
    """The bytes of a checkpointed database of one simulated session of a small protocol
    (marked running again, so the controller's start-up has a session to read back)."""
    d = tmp_path_factory.mktemp("pristine")
    db = d / "sim.db"
    (d / "small.toml").write_text(SMALL, encoding="utf-8")
    subprocess.run([sys.executable, "-m", "station", "simulate", "--protocol",
                    str(d / "small.toml"), "--participants", "1", "--seed", "5", "--db",
                    str(db), "--quiet"], check=True, capture_output=True, cwd=ROOT)
    with Store.open(db) as store:
        sid = raw_connection(store).execute("SELECT id FROM sessions").fetchone()[0]
        store.set_session_status(sid, "running")  # as if the station had died mid-session
    con = __import__("sqlite3").connect(db)
    con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    con.execute("PRAGMA journal_mode = DELETE")
    con.close()
    return db.read_bytes()


def _damage(raw: bytes, rng: random.Random) -> tuple[bytes, bytes | None, str]:
    """A damaged copy of ``raw``, an optional junk WAL, and what was done."""
    data = bytearray(raw)
    n_pages = len(data) // PAGE
    op = rng.randrange(9)
    wal = None
    if op == 0:  # flips anywhere
        for _ in range(rng.randint(1, 64)):
            data[rng.randrange(len(data))] = rng.randrange(256)
        what = "flips"
    elif op == 1:  # the header
        for _ in range(rng.randint(1, 4)):
            data[rng.randrange(100)] = rng.randrange(256)
        what = "header"
    elif op == 2:  # the schema page (sqlite_master)
        for _ in range(rng.randint(1, 16)):
            data[rng.randrange(100, PAGE)] = rng.randrange(256)
        what = "schema page"
    elif op == 3:  # a zeroed page
        p = rng.randrange(n_pages)
        data[p * PAGE:(p + 1) * PAGE] = bytes(PAGE)
        what = f"zeroed page {p}"
    elif op == 4:  # one page copied over another
        a, b = rng.randrange(n_pages), rng.randrange(n_pages)
        data[b * PAGE:(b + 1) * PAGE] = raw[a * PAGE:(a + 1) * PAGE]
        what = f"page {a} over {b}"
    elif op == 5:  # truncation anywhere
        del data[rng.randrange(len(data)):]
        what = "truncated"
    elif op == 6:  # truncation at a page boundary
        del data[rng.randrange(1, n_pages) * PAGE:]
        what = "truncated at a page"
    elif op == 7:  # junk appended
        data += bytes(rng.randrange(256) for _ in range(rng.randint(1, 9000)))
        what = "appended"
    else:  # a junk write-ahead log beside an intact file
        wal = bytes(rng.randrange(256) for _ in range(rng.choice([32, 4128, 8000])))
        what = "junk wal"
    return bytes(data), wal, what


def _write(path: Path, data: bytes, wal: bytes | None) -> None:
    for suffix in ("-wal", "-shm"):
        Path(str(path) + suffix).unlink(missing_ok=True)
    path.write_bytes(data)
    if wal is not None:
        Path(str(path) + "-wal").write_bytes(wal)


def _read_everything(store: Store) -> None:
    """Every query method the station uses, over every row."""
    store.meta()
    store.unfinished_sessions()
    for sid in [r["id"] for r in store._rows("SELECT id FROM sessions")]:  # translated
        store.get_session(sid)
        store.tlx_of(sid)
        store.tlx_pairs_of(sid)
        store.events_of(sid)
        store.latest_fit(sid)
        for block in store.blocks_of(sid):
            for trial in store.trials_of(block.id):
                store.samples_of(trial.id)


@pytest.mark.slow
def test_damaged_files_open_or_fail_with_store_errors(tmp_path, pristine):
    rng = random.Random(99)
    path = tmp_path / "damaged.db"
    outcomes: dict[str, int] = {}
    for _ in range(2000):
        data, wal, what = _damage(pristine, rng)
        for readonly in (False, True):
            _write(path, data, wal)
            try:
                with Store.open(path, create=False, readonly=readonly) as store:
                    _read_everything(store)
                result = "ok"
            except StoreError as err:
                assert str(err) and "\n" not in str(err), (what, err)
                result = type(err).__name__
            except Exception as err:  # anything else is a finding: say what broke it
                raise AssertionError(f"{what} (readonly={readonly}): {type(err).__name__}: "
                                     f"{err}") from err
            outcomes[result] = outcomes.get(result, 0) + 1
    # the damage was both detected and, sometimes, harmless (not all in one bucket)
    assert outcomes.get("ok", 0) > 50 and sum(v for k, v in outcomes.items() if k != "ok") > 500, \
        outcomes


def _cli(argv, capsys) -> tuple[int, str]:
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err + captured.out
    return code, captured.err


@pytest.mark.slow
def test_export_and_report_of_damaged_files_give_one_line_errors(tmp_path, pristine, capsys):
    rng = random.Random(7)
    path = tmp_path / "damaged.db"
    codes = {0: 0, 1: 0}
    for k in range(240):
        data, wal, what = _damage(pristine, rng)
        _write(path, data, wal)
        out = tmp_path / f"out{k}"
        argv = (["report", path, "--out", out, "--quiet"] if k % 8 == 0 else
                ["export", path, "--out", out, "--format", ("csv", "jsonl")[k % 2]])
        code, err = _cli(argv, capsys)
        assert code in (0, 1), (what, argv, code, err)
        if code == 1:
            lines = [line for line in err.splitlines() if line.startswith("station: error:")]
            assert len(lines) == 1 and err.rstrip("\n").splitlines()[-1] == lines[0], (what, err)
        codes[code] += 1
        shutil.rmtree(out, ignore_errors=True)
    assert codes[0] > 10 and codes[1] > 50, codes


def test_the_station_start_up_reads_damaged_files_without_crashing(tmp_path, pristine):
    """`station serve` reads every unfinished session back at start-up (to mark it
    interrupted); a damaged row must give a StationError (one CLI line), not a crash."""
    rng = random.Random(3)
    demo = load_protocol("demo")
    outcomes: dict[str, int] = {}
    for k in range(150):
        path = tmp_path / f"serve{k}.db"
        data, wal, what = _damage(pristine, rng)
        _write(path, data, wal)
        try:
            store = Store.open(path)
        except StoreError:
            outcomes["open refused"] = outcomes.get("open refused", 0) + 1
            continue
        controller = StationController(store, demo, protocols={"demo": demo}, udp_port=0)
        try:
            controller.start()
            result = "started"
        except StationError:
            result = "refused"
        except Exception as err:
            raise AssertionError(f"{what}: {type(err).__name__}: {err}") from err
        finally:
            if controller._worker.is_alive():
                controller.stop()
            store.close()
        outcomes[result] = outcomes.get(result, 0) + 1
    assert outcomes.get("started", 0) > 20, outcomes
