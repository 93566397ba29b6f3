"""SIGKILL `station simulate` at seeded moments of its progress, then `--resume`: nothing lost
or doubled, and the resumed run stores what an unbroken run stores.

The kill moments are counted in stored trials, not in seconds (on a machine at load 10 a
second of wall time may hold no trial at all). Killing before the database has its schema
is its own case: the next run must start cleanly on whatever the kill left (no file, or
an empty one). The test reads the database only through read-only connections, which
never create a missing file.
"""

import contextlib
import random
import signal
import sqlite3
import subprocess
import sys

import pytest
from conftest import assert_block_trials_intact, wait_until

CMD = [sys.executable, "-m", "station", "simulate", "--protocol", "demo", "--participants", "2",
       "--seed", "31", "--quiet"]
RUN_TIMEOUT_S = 600  # one whole run takes ~10 s here; a guard against a hang at load 10


def _read_only(db) -> contextlib.closing:
    """A read-only connection (``mode=ro``: a missing file stays missing)."""
    return contextlib.closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True))


def _count(db, sql: str) -> int | None:
    """``sql``'s single number, or None while there is no file or no schema yet."""
    if not db.exists():
        return None
    try:
        with _read_only(db) as conn:
            return conn.execute(sql).fetchone()[0]
    except sqlite3.OperationalError:  # no such table (yet), or the writer holds a lock
        return None


def _check_complete(db):
    with _read_only(db) as conn:
        assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        sessions = conn.execute("SELECT id, status FROM sessions ORDER BY id").fetchall()
        assert [s[1] for s in sessions] == ["completed", "completed"]
        for bid, planned in conn.execute("SELECT id, n_trials_planned FROM blocks").fetchall():
            assert_block_trials_intact(conn, bid, planned)
        return [r[0] for r in conn.execute("SELECT kind FROM events ORDER BY id")]


def _trials(db):
    with _read_only(db) as conn:
        return conn.execute("SELECT b.session_id, b.ordinal, t.ordinal, t.outcome, "
                            "t.condition_index, t.n_samples FROM trials t JOIN blocks b "
                            "ON b.id = t.block_id ORDER BY 1, 2, 3").fetchall()


def _finish(db) -> list[str]:
    """Run ``--resume`` to the end; the event kinds of the completed file."""
    done = subprocess.run(CMD + ["--db", str(db), "--resume"], capture_output=True, text=True,
                          timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stderr
    return _check_complete(db)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    db = tmp_path_factory.mktemp("ref") / "ref.db"
    subprocess.run(CMD + ["--db", str(db)], check=True, capture_output=True,
                   timeout=RUN_TIMEOUT_S)
    return _trials(db)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_kill_then_resume_completes_without_loss_or_duplicates(tmp_path, seed, reference):
    db = tmp_path / "kill.db"
    rng = random.Random(seed)
    # kill up to three times, each once the file holds a seeded number of trials
    targets = sorted(rng.sample(range(1, len(reference)), 3))
    kills = 0
    for attempt, target in enumerate(targets):
        args = CMD + ["--db", str(db)] + (["--resume"] if attempt else [])
        proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            wait_until(lambda: proc.poll() is not None or
                       (_count(db, "SELECT COUNT(*) FROM trials") or 0) >= target,
                       RUN_TIMEOUT_S, f"{target} stored trials")
        finally:
            proc.kill()  # SIGKILL; nothing if it already ended
            proc.wait()
        assert proc.returncode in (0, -signal.SIGKILL), proc.returncode
        if proc.returncode == 0:  # it finished before the target: nothing left to kill
            break
        # a kill after the last session finished interrupts nothing
        kills += (_count(db, "SELECT COUNT(*) FROM sessions WHERE status != 'completed'")
                  or 0) > 0
    assert kills > 0, "no kill hit an open session"
    kinds = _finish(db)
    assert "session_interrupted" in kinds and "session_resumed" in kinds
    # each trial re-seeds the simulated participant: the resumed run equals an unbroken one
    assert _trials(db) == reference


@pytest.mark.slow
@pytest.mark.parametrize("left_behind", ["killed_at_once", "empty_file"])
def test_a_kill_before_the_schema_exists_then_resume_starts_cleanly(tmp_path, left_behind,
                                                                     reference):
    """What a kill during start-up leaves - no file, or an empty one (what a plain
    ``sqlite3.connect`` of a missing file makes) - is a new database to the next run."""
    db = tmp_path / "early.db"
    if left_behind == "killed_at_once":
        proc = subprocess.Popen(CMD + ["--db", str(db)], stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        proc.kill()  # long before the interpreter has imported the station
        proc.wait()
    else:
        db.touch()
    assert _count(db, "SELECT COUNT(*) FROM sessions") is None  # no schema: the case
    kinds = _finish(db)
    assert "session_interrupted" not in kinds  # nothing was there to interrupt
    assert _trials(db) == reference
