"""SIGKILL at random moments during `station simulate`, then `--resume`: nothing lost or doubled."""

import os
import random
import signal
import sqlite3
import subprocess
import sys
import time

import pytest

CMD = [sys.executable, "-m", "station", "simulate", "--protocol", "demo", "--participants", "2",
       "--seed", "31", "--quiet"]


def _check_complete(db):
    conn = sqlite3.connect(db)
    assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    sessions = conn.execute("SELECT id, status FROM sessions ORDER BY id").fetchall()
    assert [s[1] for s in sessions] == ["completed", "completed"]
    for bid, planned in conn.execute("SELECT id, n_trials_planned FROM blocks"):
        ordinals = [r[0] for r in conn.execute(
            "SELECT ordinal FROM trials WHERE block_id = ? ORDER BY ordinal", (bid,))]
        aborted = conn.execute("SELECT COUNT(*) FROM trials WHERE block_id = ? AND outcome = "
                               "'aborted'", (bid,)).fetchone()[0]
        assert ordinals == list(range(planned + aborted))  # none missing, none twice
        for tid, n in conn.execute("SELECT id, n_samples FROM trials WHERE block_id = ?", (bid,)):
            assert conn.execute("SELECT COUNT(*) FROM samples WHERE trial_id = ?",
                                (tid,)).fetchone()[0] == n
    kinds = [r[0] for r in conn.execute("SELECT kind FROM events ORDER BY id")]
    conn.close()
    return kinds


def _trials(db):
    conn = sqlite3.connect(db)
    rows = conn.execute("SELECT b.session_id, b.ordinal, t.ordinal, t.outcome, t.condition_index, "
                        "t.n_samples FROM trials t JOIN blocks b ON b.id = t.block_id "
                        "ORDER BY 1, 2, 3").fetchall()
    conn.close()
    return rows


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    db = tmp_path_factory.mktemp("ref") / "ref.db"
    subprocess.run(CMD + ["--db", str(db)], check=True, capture_output=True)
    return _trials(db)


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_kill_then_resume_completes_without_loss_or_duplicates(tmp_path, seed, reference):
    db = tmp_path / "kill.db"
    rng = random.Random(seed)
    kills = 0
    for attempt in range(3):  # kill up to three times at random moments, resuming in between
        args = CMD + ["--db", str(db)] + (["--resume"] if attempt else [])
        proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(0.8, 4.0))
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
            conn = sqlite3.connect(db)  # a kill after the last session finished interrupts nothing
            open_sessions = conn.execute("SELECT COUNT(*) FROM sessions WHERE status != 'completed'").fetchone()[0]
            conn.close()
            kills += open_sessions > 0
        else:
            break
    done = subprocess.run(CMD + ["--db", str(db), "--resume"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    kinds = _check_complete(db)
    if kills:
        assert "session_interrupted" in kinds and "session_resumed" in kinds
    # each trial re-seeds the simulated participant: the resumed run equals an unbroken one
    assert _trials(db) == reference
