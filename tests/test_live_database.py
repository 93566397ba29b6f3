"""Nothing recorded is lost while people look at the live database; one station per database.

Real processes and real files: a live station (the controller with its real loop process and
a simulated participant, or `station serve`) while other programs read the database as a
lab does (Python's ``sqlite3.connect(path)`` read-write, the ``sqlite3`` shell, `station
export`, `station report`), the station's own Data-folder reads, a ``kill -9``, a log file
deleted by hand, and a second station on the same file.
"""

from __future__ import annotations

import builtins
import io
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import ROOT, wait_until

from station.session import recovery
from station.session.commands import Consent, Create, StartBlock, Unpause
from station.ui.console_status import status_markdown

PROTOCOL = """
name = "live_db_test"
title = "Live database test"
description = "One individual block of short trials."
participants_per_session = 1

[consent]
version = "l-1"
text = "Synthetic consent for the live database test."

[timing]
hold_at_start_s = 0.1
dwell_s = 0.1
reach_timeout_s = 3.0
return_timeout_s = 1.0

[break]
duration_s = 1.0

[[blocks]]
kind = "individual"
repeats = 2
"""


def _ro(db: Path) -> sqlite3.Connection:
    return sqlite3.connect(f"file:{db}?mode=ro", uri=True)


def _ordinals(db: Path) -> list[int]:
    conn = _ro(db)
    try:
        return [r[0] for r in conn.execute("SELECT ordinal FROM trials ORDER BY ordinal")]
    except sqlite3.OperationalError:  # the file is being created
        return []
    finally:
        conn.close()


def _deleted_db_files(pid: int, db: Path) -> list[str]:
    """The station's descriptors that point at a deleted database file (or its log)."""
    out = []
    fds = Path(f"/proc/{pid}/fd")
    for fd in list(fds.iterdir()):
        try:
            target = os.readlink(fd)
        except OSError:
            continue  # closed meanwhile
        if target.startswith(str(db)) and target.endswith("(deleted)"):
            out.append(target)
    return out


@pytest.fixture
def station(live_station, monkeypatch):
    monkeypatch.setattr(recovery, "STORAGE_RETRY_S", 0.5)
    st = live_station("live_db_test.toml", protocol_text=PROTOCOL, port=None)
    return st


@pytest.mark.slow
def test_the_watchdog_stops_recording_when_the_log_is_deleted_and_replays_every_trial_once(
        station):
    c, db = station.controller, station.db
    c.post(Create(code="WAL-1", input_source="simulated", seed=4))
    c.post(Consent(agreed=True))
    c.post(StartBlock())
    wait_until(lambda: len(_ordinals(db)) >= 2, 60, "two stored trials")
    # every trial the station reports finished (the console's last trial) from now on
    reported: set[int] = set()

    def seen() -> None:
        last = c.view.session.last_trial if c.view.session is not None else None
        if last is not None:
            reported.add(last.ordinal)

    # the bug class by hand: the log (and its index) deleted under the running station
    os.unlink(f"{db}-wal")
    os.unlink(f"{db}-shm")
    deleted_at = time.monotonic()
    wait_until(lambda: c.view.storage.lost, 5, "the watchdog's notice", poll_s=0.01)
    noticed_s = time.monotonic() - deleted_at
    assert noticed_s < 1.0, f"the watchdog took {noticed_s:.2f} s"
    view = c.view
    line = view.message.split(" | ")[0]
    assert "RECORDING STOPPED: the database's log file was deleted by another program; " \
           "nothing since " in line and "is on disk yet; it is kept in memory and retried" in line
    assert "\n" not in line
    status = status_markdown(view, None)
    assert "the database's log file was deleted by another program" in status
    assert view.session.paused is True
    seen()
    # storage is sound again once the station reopened the file: every trial stored once
    wait_until(lambda: c.view.storage.ok, 20, "the reopen and replay")
    assert "storage works again" in c.view.message
    stored = _ordinals(db)
    assert stored == sorted(set(stored)) and stored == list(range(len(stored)))
    assert reported <= set(stored)
    c.post(Unpause())
    wait_until(lambda: (seen(), c.view.session.status == "break")[1], 90, "the block's end")
    final = _ordinals(db)
    assert final == list(range(len(final))) and reported <= set(final)
    conn = _ro(db)
    try:
        assert conn.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
        kinds = [r[0] for r in conn.execute("SELECT kind FROM events")]
        n_planned = conn.execute("SELECT n_trials_planned FROM blocks ORDER BY ordinal "
                                 "LIMIT 1").fetchone()[0]
    finally:
        conn.close()
    assert "storage_reopened" in kinds and "storage_recovered" in kinds
    assert len(final) >= n_planned


# -- one station per database ------------------------------------------------------------
def _station(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "station", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _serve(db: Path) -> tuple[subprocess.Popen, str]:
    """`station serve` on ``db`` (free ports); its process and URL once it serves."""
    proc = _station("serve", "--db", str(db), "--port", "18790", "--udp-port", "0")
    for line in proc.stdout:
        if line.strip().startswith("URL:"):
            return proc, line.split("URL:", 1)[1].strip()
    raise AssertionError(f"station serve did not start: {proc.stderr.read()}")


def _session_status(db: Path) -> list[str]:
    conn = _ro(db)
    try:
        return [r[0] for r in conn.execute("SELECT status FROM sessions ORDER BY id")]
    except sqlite3.OperationalError:  # the file is being created
        return []
    finally:
        conn.close()


def _refused(args: list[str], timeout: float = 120) -> str:
    done = subprocess.run([sys.executable, "-m", "station", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)
    assert done.returncode != 0, done.stdout
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    return lines[0]


@pytest.mark.slow
def test_a_second_station_on_a_live_database_is_refused_naming_the_first(tmp_path):
    db = tmp_path / "station.db"
    first, url = _serve(db)
    try:
        line = _refused(["serve", "--db", str(db), "--port", "18795", "--udp-port", "0"])
        assert f"PID {first.pid}" in line and url in line and "since " in line, line
        assert "in use by another station" in line and "`station serve`" in line
        line = _refused(["simulate", "--db", str(db), "--resume", "--quiet"])
        assert f"PID {first.pid}" in line and url in line
        lock = Path(f"{db}.lock")
        assert lock.stat().st_mode & 0o777 == 0o600  # owner-only, beside the database
    finally:
        first.kill()  # kill -9: the kernel frees the lock
        first.wait(10)
    # the stale lock file stays; it never blocks a start
    assert Path(f"{db}.lock").exists()
    again, _ = _serve(db)
    again.send_signal(signal.SIGTERM)
    assert again.wait(30) == 0


@pytest.mark.slow
def test_the_running_session_of_the_first_station_stays_running(tmp_path):
    """A simulated session at real time holds the database (status running); a second
    `station serve` would mark it interrupted: it is refused and the session goes on."""
    from conftest import protocol_file

    proto = protocol_file(tmp_path, PROTOCOL.replace("repeats = 2", "repeats = 20"),
                          "long.toml")
    db = tmp_path / "station.db"
    first = _station("simulate", "--db", str(db), "--protocol", str(proto), "--realtime",
                     "--quiet")
    try:
        wait_until(lambda: db.exists() and _session_status(db) == ["running"] and
                   len(_ordinals(db)) >= 1, 120, "the simulated session running")
        line = _refused(["serve", "--db", str(db), "--port", "18796", "--udp-port", "0"])
        assert f"PID {first.pid}" in line and "`station simulate`" in line, line
        assert _session_status(db) == ["running"]
        n = len(_ordinals(db))
        wait_until(lambda: len(_ordinals(db)) > n, 60, "the session going on")
    finally:
        first.kill()
        first.wait(10)
    t0 = time.monotonic()
    again, _ = _serve(db)  # at once: the dead station's lock is gone with it
    assert time.monotonic() - t0 < 60
    again.send_signal(signal.SIGTERM)
    assert again.wait(30) == 0
    assert _session_status(db) == ["interrupted"]  # the new station found it unfinished


# -- no plain open() of the database files while a store is open --------------------------
class _OpenGuard:
    """Wraps ``builtins.open``, ``io.open`` and ``os.open``: every open of ``<db>``,
    ``<db>-wal`` or ``<db>-shm`` outside SQLite is recorded (closing such a descriptor would
    drop this process's SQLite locks on the file)."""

    def __init__(self, db: Path, monkeypatch):
        self.guarded = {os.path.realpath(f"{db}{suffix}") for suffix in ("", "-wal", "-shm")}
        self.touched: list[tuple[str, str]] = []
        self.checked = 0
        real_open, real_io_open, real_os_open = builtins.open, io.open, os.open

        def seen(file, how: str) -> None:
            self.checked += 1
            if isinstance(file, (str, bytes, os.PathLike)):
                path = os.path.realpath(os.fsdecode(file))
                if path in self.guarded:
                    self.touched.append((how, path))

        def guarded_open(file, *args, **kwargs):
            seen(file, "open")
            return real_open(file, *args, **kwargs)

        def guarded_io_open(file, *args, **kwargs):
            seen(file, "io.open")
            return real_io_open(file, *args, **kwargs)

        def guarded_os_open(path, *args, **kwargs):
            seen(path, "os.open")
            return real_os_open(path, *args, **kwargs)

        monkeypatch.setattr(builtins, "open", guarded_open)
        monkeypatch.setattr(io, "open", guarded_io_open)
        monkeypatch.setattr(os, "open", guarded_os_open)


@pytest.mark.slow
def test_nothing_opens_the_database_files_outside_sqlite_during_a_live_session(
        station, monkeypatch, tmp_path):
    """The Data and Results folders, the downloads, export, report, exclusion and the
    store's own opens, all while the session records: no plain open of the files."""
    from station.analysis.load import load_session, open_readonly
    from station.analysis.report import build_report
    from station.session.commands import ExcludeSession
    from station.store.export import export_database

    c, db = station.controller, station.db
    c.post(Create(code="GUARD-1", input_source="simulated", seed=6))
    c.post(Consent(agreed=True))
    c.post(StartBlock())
    wait_until(lambda: len(_ordinals(db)) >= 1, 60, "a stored trial")
    guard = _OpenGuard(db, monkeypatch)
    # the guard sees opens: the path that used to drop the locks would be caught
    with open(tmp_path / "probe.txt", "w") as fh:
        fh.write("x")
    assert guard.checked >= 1 and guard.touched == []
    n0 = len(_ordinals(db))
    for _ in range(3):
        with open_readonly(db) as ro:  # the Data folder's list
            ro.session_purposes()
            ro.exclusions()
        load_session(db, c.view.session.id)  # the Results folder
        c.store.backup_to(tmp_path / "download.db")  # the database download
        export_database(db, tmp_path / "export", "csv")  # the export (and its download)
        Store_ = type(c.store)
        with Store_.open(db, create=False) as other:  # e.g. `station exclude` in-process
            other.count("trials")
    build_report([db], tmp_path / "report", progress=lambda _m: None, recovery_folds=0)
    c.post(ExcludeSession(session_id=c.view.session.id, reason="guard test"))
    c.wait_idle(30)
    wait_until(lambda: len(_ordinals(db)) > n0 + 1, 60, "trials stored meanwhile")
    assert guard.touched == [], guard.touched
    assert _deleted_db_files(os.getpid(), db) == []


# -- readers of every kind beside a live station, then kill -9 ----------------------------
STATION_SCRIPT = r'''
import sys, time
from pathlib import Path
from station.analysis.load import load_session, open_readonly
from station.protocol.load import load_protocol
from station.session.commands import Consent, Create, StartBlock
from station.session.controller import StationController
from station.store.db import Store

def main():
    db, protocol = Path(sys.argv[1]), sys.argv[2]
    loaded = load_protocol(protocol)
    store = Store.open(db, hold_as="serve")
    c = StationController(store, loaded, protocols={loaded.name: loaded}, udp_port=0)
    c.start()
    c.post(Create(code="LIVE-1", input_source="simulated", seed=8))
    c.post(Consent(agreed=True))
    c.post(StartBlock())
    last = None
    while True:  # what the console shows: each finished trial; the Data and Results folders
        s = c.view.session
        if s is not None and s.last_trial is not None and c.view.storage.ok and \
                s.last_trial.ordinal != last:
            last = s.last_trial.ordinal
            print("FINISHED", last, flush=True)
        if s is not None:
            with open_readonly(db) as ro:
                ro.session_purposes()
                ro.exclusions()
            load_session(db, s.id)
        if c.view.storage.lost or not c.view.storage.ok:
            print("STORAGE", c.view.message, flush=True)
        time.sleep(0.2)


if __name__ == "__main__":  # the loop process is spawned: it imports this file
    main()
'''


def _readers(db: Path, stop, log: list[str]) -> None:
    """Every 0.2 s: Python's sqlite3 read-write (the pandas way) and the sqlite3 shell;
    `station export` and `station report` one after the other, all along."""
    import shutil
    import threading

    shell = shutil.which("sqlite3")

    def cli_loop(args: list[str]) -> None:
        n = 0
        while not stop.is_set():
            done = subprocess.run([sys.executable, "-m", "station", *args], cwd=ROOT,
                                  capture_output=True, text=True, timeout=300)
            n += 1
            log.append(f"{args[0]} {done.returncode} {done.stderr.strip()[-300:]}")

    threads = [threading.Thread(target=cli_loop, args=(a,), daemon=True) for a in (
        ["export", str(db), "--out", str(db.parent / "export")],
        ["report", str(db), "--out", str(db.parent / "report"), "--recovery-folds", "0",
         "--quiet"])]
    for t in threads:
        t.start()
    while not stop.is_set():
        conn = sqlite3.connect(db)  # read-write, as pandas users open it
        try:
            conn.execute("SELECT count(*) FROM trials").fetchone()
            log.append("python ok")
        except sqlite3.Error as err:
            log.append(f"python error {err}")
        finally:
            conn.close()
        if shell is not None:
            done = subprocess.run([shell, str(db), "SELECT count(*) FROM samples;"],
                                  capture_output=True, text=True, timeout=60)
            log.append(f"shell {done.returncode} {done.stderr.strip()}")
        time.sleep(0.2)
    for t in threads:
        t.join(300)


@pytest.mark.slow
def test_readers_of_every_kind_beside_a_live_station_then_kill_9(tmp_path):
    import shutil
    import threading

    from conftest import LiveStation, protocol_file

    if shutil.which("sqlite3") is None and os.environ.get("CI"):
        pytest.fail("the sqlite3 shell is missing (apt-get install sqlite3)")
    proto = protocol_file(tmp_path, PROTOCOL.replace("repeats = 2", "repeats = 4"), "live.toml")
    db = tmp_path / "station.db"
    script = tmp_path / "station_process.py"
    script.write_text(STATION_SCRIPT)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}  # the checkout under test
    station = subprocess.Popen([sys.executable, str(script), str(db), str(proto)], cwd=ROOT,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               start_new_session=True, env=env)
    reported: list[int] = []
    problems: list[str] = []

    def read_station() -> None:
        for line in station.stdout:
            if line.startswith("FINISHED"):
                reported.append(int(line.split()[1]))
            elif line.startswith("STORAGE"):
                problems.append(line)

    threading.Thread(target=read_station, daemon=True).start()
    stop, log = threading.Event(), []
    deleted: list[str] = []
    try:
        wait_until(lambda: reported, 120, "the first finished trial")
        readers = threading.Thread(target=_readers, args=(db, stop, log), daemon=True)
        readers.start()

        def enough() -> bool:
            deleted.extend(_deleted_db_files(station.pid, db))
            if deleted or problems:
                return True  # fails below, naming them
            return len(reported) >= 10 and sum(r.startswith(("export", "report"))
                                               for r in log) >= 4
        wait_until(enough, 240, "ten finished trials beside the readers", poll_s=0.05)
        assert deleted == [] and problems == [], (deleted, problems)
        os.killpg(station.pid, signal.SIGKILL)  # mid-block: the station and its loop
        station.wait(10)
    finally:
        stop.set()
        if station.poll() is None:
            os.killpg(station.pid, signal.SIGKILL)
    readers.join(300)
    python = [r for r in log if r.startswith("python")]
    shell = [r for r in log if r.startswith("shell")]
    assert python and all(r == "python ok" for r in python), python[:3]
    assert all(r.startswith("shell 0") for r in shell), [r for r in shell if "0" not in r][:3]
    for kind in ("export", "report"):
        runs = [r for r in log if r.startswith(kind)]
        assert runs, kind
        for r in runs:
            assert "disk I/O" not in r and "malformed" not in r and "Traceback" not in r, r
    assert any(r.startswith("export 0") for r in log)

    stored = _ordinals(db)
    assert set(reported) <= set(stored), (reported, stored)
    conn = _ro(db)
    try:
        assert conn.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
        planned = conn.execute("SELECT n_trials_planned FROM blocks").fetchone()[0]
    finally:
        conn.close()
    first_unfinished = min(set(range(planned)) - set(stored))
    assert first_unfinished < planned  # it was killed mid-block

    # the restart resumes at the first unfinished trial
    from station.session.commands import Resume

    live = LiveStation(db, "live.toml", protocol_text=PROTOCOL.replace("repeats = 2",
                                                                       "repeats = 4"),
                       port=None)
    try:
        c = live.controller
        assert [r.session_id for r in c.interrupted] == [1]
        c.post(Resume(session_id=1, input_source="simulated"))
        c.post(StartBlock())
        c.wait_idle(60)
        wait_until(lambda: len(_ordinals(db)) > len(stored), 60, "the resumed block's trial")
        assert sorted(set(_ordinals(db)) - set(stored))[0] == first_unfinished
    finally:
        live.close()
