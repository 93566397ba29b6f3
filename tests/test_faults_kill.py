"""SIGKILL `station serve` at 20+ random moments of a running session, restart, resume, finish.

The station process is this file run as a script (the driver below): it builds what
``station serve`` builds — ``Store.open``, a :class:`StationController` with the
protocol, ``controller.start()`` (which marks a session found unfinished as interrupted)
and the viser :class:`StationApp` with its UI thread — and then plays the operator and the
participant through ``controller.post`` (the controller has no HTTP API): create a session
with the simulated participant as input (or resume the interrupted one after a restart),
consent, start each block, submit the NASA-TLX ratings and pairwise choices, accept the
fit and end each break. It prints one line per trial right after the trial's transaction
committed (``SessionEngine.record_trial`` returned), so the test knows which trials had
ended before each kill.

The test kills that process with SIGKILL at seeded random moments (during start-up, trials,
breaks, the TLX and the fit), 22 times, then lets the last run finish the session, and
checks: every trial reported before a kill is stored exactly once with the same outcome,
every block holds exactly its queue (plan + one repeat per aborted trial, no gaps, no
doubles, samples complete), ``PRAGMA integrity_check`` is ok, and the audit trail has an
interruption and a resume for each kill that hit an open session.
"""

from __future__ import annotations

import json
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
from conftest import assert_block_trials_intact, wait_until  # also when run as a script: it sits next to this file

ROOT = Path(__file__).resolve().parents[1]
N_KILLS = 22
PROTOCOL = """
name = "kill_test"
title = "SIGKILL fault test"
description = "Three short blocks (9 trials each), 1 s breaks, fast trials."
participants_per_session = 1

[consent]
version = "kill-1"
text = "Synthetic consent for the SIGKILL fault test."

[timing]
hold_at_start_s = 0.1
dwell_s = 0.1
reach_timeout_s = 3.0
return_timeout_s = 1.0

[loop]
rate_hz = 1000

[break]
duration_s = 1.0
tlx = true

[fit]
min_successful_trials = 3
max_evaluations = 60

[[blocks]]
kind = "individual"
repeats = 1

[[blocks]]
kind = "robot_follower"
repeats = 1

[[blocks]]
kind = "robot_leader"
repeats = 1
"""
RATINGS = {"mental": 40, "physical": 25, "temporal": 30, "performance": 20, "effort": 45,
           "frustration": 10}


# -- the station process (run as a script) --------------------------------------------------
def drive(db: Path, protocol_path: Path, seed: int) -> None:
    """Run the station on ``db`` and play operator + participant until the session ends."""
    from station.protocol.load import load_protocol
    from station.session.engine import SessionEngine
    from station.session.commands import (AcceptFit, Consent, Create, Resume, SkipBreak,
                                          StartBlock, TlxPairs, TlxRatings)
    from station.session.controller import StationController
    from station.store.db import Store
    from station.ui.app import StationApp

    record = SessionEngine.record_trial

    def reported(self, planned, done, started_at):
        trial_id = record(self, planned, done, started_at)  # committed when it returns
        print(f"trial {planned.block_ordinal} {planned.ordinal} {done.outcome}", flush=True)
        return trial_id

    SessionEngine.record_trial = reported
    loaded = load_protocol(protocol_path)
    store = Store.open(db)
    controller = StationController(store, loaded, protocols={loaded.name: loaded},
                                   udp_port=0)
    controller.start()
    app = StationApp(controller, db, port=19_300 + seed % 500)
    app.start()
    interrupted = [r.session_id for r in controller.view.interrupted]
    if interrupted:
        controller.post(Resume(session_id=interrupted[-1]))
    else:
        controller.post(Create(code="KILL-1", protocol=loaded.name,
                               input_source="simulated", seed=seed))
    controller.wait_idle(60)
    print(f"open {controller.view.session.id}", flush=True)
    last_message = ""
    while True:
        view = controller.view
        s = view.session
        if view.message and view.message != last_message:
            last_message = view.message
            print("message " + json.dumps(last_message), flush=True)
        status = s.status
        if status == "completed":
            print("completed", flush=True)
            break
        if status == "registered":
            controller.post(Consent(agreed=True))
        elif status == "consented":
            controller.post(StartBlock())
        elif status in ("break", "fitting"):
            if s.tlx_due:
                if s.ratings_given:
                    controller.post(TlxPairs(choices=[(a, b, a) for a, b in s.pairs]))
                else:
                    controller.post(TlxRatings(ratings=dict(RATINGS)))
            elif s.fit is not None and status == "fitting":
                controller.post(AcceptFit(accepted=True))
            elif s.break_left_s is not None:
                controller.post(SkipBreak())
            else:
                controller.post(StartBlock())
        elif status not in ("running",):
            print(f"unexpected status {status}", flush=True)
            break
        controller.wait_idle(120)
        time.sleep(0.05)
    controller.stop()
    app.stop()
    store.close()


# -- the test ---------------------------------------------------------------------------------
class _Run:
    """One station process whose stdout lines are collected by a reader thread."""

    def __init__(self, db: Path, protocol: Path, seed: int):
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        self.proc = subprocess.Popen(
            [sys.executable, __file__, str(db), str(protocol), str(seed)], env=env,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.strip())

    def has(self, prefix: str) -> bool:
        return any(line.startswith(prefix) for line in self.lines)

    def wait_for(self, prefix: str, timeout_s: float) -> bool:
        """Whether a line starting with ``prefix`` came before the process ended."""
        wait_until(lambda: self.has(prefix) or self.proc.poll() is not None, timeout_s,
                   f"a line {prefix!r} from the station")
        if self.proc.poll() is not None:
            self._reader.join(5)  # the lines it printed before it ended
        return self.has(prefix)

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)
        self._reader.join(5)

    def trials(self) -> list[tuple[int, int, str]]:
        out = []
        for line in self.lines:
            if line.startswith("trial "):
                _, b, o, outcome = line.split()
                out.append((int(b), int(o), outcome))
        return out


def _read_only(db: Path) -> sqlite3.Connection:
    """A read-only connection (``mode=ro``: a missing file stays missing)."""
    return sqlite3.connect(f"file:{db}?mode=ro", uri=True)


def _has_schema(db: Path) -> bool:
    """The station has created its tables (a kill during start-up may come first)."""
    if not db.exists():
        return False
    conn = _read_only(db)
    try:
        return conn.execute("SELECT COUNT(*) FROM sqlite_master WHERE type = 'table' AND "
                            "name = 'trials'").fetchone()[0] == 1
    finally:
        conn.close()


def _stored(db: Path) -> dict[tuple[int, int], list[str]]:
    """(block ordinal, trial ordinal) -> the outcomes stored; empty before the schema."""
    if not _has_schema(db):
        return {}
    conn = _read_only(db)
    try:
        rows = conn.execute("SELECT b.ordinal, t.ordinal, t.outcome FROM trials t "
                            "JOIN blocks b ON b.id = t.block_id").fetchall()
    finally:
        conn.close()
    out: dict[tuple[int, int], list[str]] = {}
    for b, o, outcome in rows:
        out.setdefault((b, o), []).append(outcome)
    return out


@pytest.mark.slow
def test_sigkill_serve_at_random_moments_then_resume_and_finish(tmp_path):
    rng = random.Random(7)
    db = tmp_path / "station.db"
    protocol = tmp_path / "kill_test.toml"
    protocol.write_text(PROTOCOL, encoding="utf-8")
    reported: list[tuple[int, int, str]] = []
    kills = kills_open = early_kills = 0
    t0 = time.monotonic()
    while kills < N_KILLS:
        run = _Run(db, protocol, seed=11)
        # a few kills fall into start-up / resume (maybe before the schema exists: the
        # next run must then start cleanly), most into the running session
        if rng.random() < 0.15:
            time.sleep(rng.uniform(0.2, 1.5))
            was_open = run.has("open")
        else:
            assert run.wait_for("open", 180), run.proc.stderr.read()
            time.sleep(rng.uniform(0.1, 3.0))
            was_open = True
        if run.proc.poll() is not None:  # finished (or failed) before the kill
            run.proc.wait()
            break
        run.kill()
        kills += 1
        kills_open += was_open and not any(line == "completed" for line in run.lines)
        early_kills += not _has_schema(db)
        reported += run.trials()
        stored = _stored(db)
        for key in {(b, o) for b, o, _ in reported}:
            assert key in stored, f"trial {key} was committed before kill {kills} and is lost"
        assert all(len(v) == 1 for v in stored.values())
        assert [m for m in run.lines if m.startswith("message")] == [], run.lines
    assert kills >= 20, f"the session finished after only {kills} kills"
    final = _Run(db, protocol, seed=11)
    assert final.proc.wait(600) == 0, final.proc.stderr.read()
    final._reader.join(5)
    assert "completed" in final.lines, final.lines
    reported += final.trials()
    # about 100 s on an idle 2-CPU machine; a guard against a hang, not a speed test
    assert time.monotonic() - t0 < 1800, early_kills

    stored = _stored(db)
    for b, o, outcome in reported:  # every committed trial exactly once, as reported
        assert stored[(b, o)] == [outcome]
    assert len(reported) == len(set((b, o) for b, o, _ in reported))  # never written twice
    conn = _read_only(db)
    try:
        assert conn.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
        assert conn.execute("PRAGMA foreign_key_check").fetchall() == []
        sessions = conn.execute("SELECT id, status FROM sessions").fetchall()
        assert [s[1] for s in sessions] == ["completed"]
        for bid, planned, status in conn.execute(
                "SELECT id, n_trials_planned, status FROM blocks ORDER BY ordinal").fetchall():
            assert status == "completed"
            assert_block_trials_intact(conn, bid, planned, samples_required=True)
        assert conn.execute("SELECT COUNT(*) FROM tlx").fetchone()[0] == 3
        assert conn.execute("SELECT COUNT(*) FROM tlx_pairs").fetchone()[0] == 15
        kinds = [r[0] for r in conn.execute("SELECT kind FROM events ORDER BY id")]
    finally:
        conn.close()
    interrupted, resumed = kinds.count("session_interrupted"), kinds.count("session_resumed")
    # each kill of an open session is found at the next start-up; a kill during start-up
    # (before the resume committed) leaves the session interrupted, found once
    assert kills_open <= interrupted <= kills, (kills_open, interrupted, kills)
    assert resumed == interrupted
    assert kinds[-1] == "session_completed" or "session_completed" in kinds


def test_resume_after_a_kill_between_the_last_trial_and_the_end_of_its_block(tmp_path):
    """A kill can land after a block's last trial committed but before the block was marked
    completed. Resuming then starts a block with no pending trial: it must end the block
    (break, TLX due) instead of waiting for a trial that never comes. Found by reasoning
    about the kill windows of the test above; the window is too short to hit at random."""
    from station.protocol.load import load_protocol
    from station.session.engine import SessionEngine
    from station.session.commands import Resume, StartBlock
    from station.session.controller import StationController
    from station.store.db import Store
    from store_fixtures import make_samples, make_trial_row

    protocol = tmp_path / "kill_test.toml"
    protocol.write_text(PROTOCOL, encoding="utf-8")
    loaded = load_protocol(protocol)
    db = tmp_path / "station.db"
    store = Store.open(db)
    engine = SessionEngine.create(store, loaded, "KILL-2", 5, input_source="simulated",
                                  synthetic=True)
    engine.consent(True)
    block = engine.start_block()
    for planned in engine.pending_trials(block):  # every trial stored, the block still open
        store.write_trial(make_trial_row(block.id, planned.ordinal), make_samples(50))
    assert engine.status == "running" and store.get_block(block.id).status == "running"

    controller = StationController(store, loaded, protocols={loaded.name: loaded}, udp_port=0)
    controller.start()  # finds the session unfinished: interrupted
    try:
        assert [r.session_id for r in controller.view.interrupted] == [engine.session_id]
        controller.post(Resume(session_id=engine.session_id))
        controller.post(StartBlock())
        controller.wait_idle(30)
        view = controller.view.session
        assert view.status == "break", controller.view.message
        assert view.blocks[0].status == "completed"
        assert view.tlx_due is True
        assert len(store.trials_of(block.id)) == 9
    finally:
        controller.stop()
        if controller.loop is not None:
            controller.loop.stop()
        store.close()


if __name__ == "__main__":
    drive(Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3]))
