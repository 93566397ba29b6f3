"""SIGKILL a process that is writing trials: the file stays consistent, no trial is lost or doubled."""

from __future__ import annotations

import os
import random
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import ROOT, wait_until

from station.store import Store, export_database

# Resumes at the first unfinished ordinal, like the session engine, and prints each ordinal
# only after write_trial returned (i.e. after COMMIT).
WRITER = """
import sys
from station.store import Store, export_database
from store_fixtures import make_samples, make_trial_row
store = Store.open(sys.argv[1], create=False)
block_id = int(sys.argv[2])
ordinal = max(store.finished_trial_ordinals(block_id), default=-1) + 1
print("ready", flush=True)
while True:
    n = 100 + (ordinal * 997) % 4000
    store.write_trial(make_trial_row(block_id, ordinal), make_samples(n, seed=ordinal))
    print(ordinal, flush=True)
    ordinal += 1
"""


def _kill_while_writing(db: Path, block_id: int, after_trials: int, delay_s: float) -> list[int]:
    """Start a writer, let it commit ``after_trials`` trials (counted by what it reports,
    not by time: at load 10 a fixed delay may hold no commit), then SIGKILL it
    ``delay_s`` later, mostly in the middle of the next transaction. Returns the ordinals
    it reported as committed."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "tests")])}
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(db), str(block_id)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    lines: list[str] = []

    def read() -> None:
        for line in proc.stdout:
            lines.append(line)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        wait_until(lambda: proc.poll() is not None or len(lines) > after_trials, 120,
                   f"the writer's first {after_trials} trials")
        time.sleep(delay_s)  # a random moment inside a later write: the point of the test
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        reader.join(10)
        err = proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert lines and lines[0] == "ready\n", err
    assert proc.returncode == -signal.SIGKILL, err
    return [int(line) for line in lines[1:] if line.endswith("\n")]


def _check_consistent(db: Path) -> list[int]:
    # read-only: nothing here may create, checkpoint or change the file
    conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        assert conn.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
        assert conn.execute("PRAGMA foreign_key_check").fetchall() == []
        mismatched = conn.execute(
            "SELECT t.id, t.n_samples, count(s.trial_id) FROM trials t "
            "LEFT JOIN samples s ON s.trial_id = t.id GROUP BY t.id "
            "HAVING t.n_samples <> count(s.trial_id)").fetchall()
        assert mismatched == []
        orphans = conn.execute(
            "SELECT count(*) FROM samples WHERE trial_id NOT IN (SELECT id FROM trials)").fetchone()
        assert orphans == (0,)
        return [r[0] for r in conn.execute("SELECT ordinal FROM trials ORDER BY ordinal")]
    finally:
        conn.close()


@pytest.mark.parametrize("seed", [1, pytest.param(2, marks=pytest.mark.slow)])
def test_sigkill_during_writes_loses_no_committed_trial(tmp_path, seed):
    rng = random.Random(seed)
    db = tmp_path / "crash.db"
    with Store.open(db) as store:
        pid = store.create_participant("crash-test", synthetic=True)
        sid = store.create_session(pid, "hrc_obstacle", "toml", ["individual"], seed)
        block_id = store.create_block(sid, 0, "individual", 10_000)
    confirmed: list[int] = []
    for kills in range(1, 4):
        confirmed += _kill_while_writing(db, block_id, rng.randint(1, 4),
                                         rng.uniform(0.0, 0.05))
        stored = _check_consistent(db)
        assert set(confirmed) <= set(stored), "a trial reported as written is missing"
        assert stored == list(range(len(stored))), "trials are missing or doubled"
        # each kill may fall between a COMMIT and the print that reports it
        assert len(stored) - len(set(confirmed)) <= kills
    assert len(confirmed) == len(set(confirmed)) > 0
    # the killed writer left its -wal/-shm behind; a read-only export still sees every trial
    counts = export_database(db, tmp_path / "export", "csv")
    assert counts["trials"] == len(stored)
