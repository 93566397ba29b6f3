"""Session-level benchmarks: `station simulate` of one full hrc_obstacle session.

``simulate_session``: wall time of simulating one complete session (consent, 4 x 45 trials at
1 kHz with the simulated participant and the partner, breaks skipped, TLX, the fit, every
sample stored) in a fresh database, against the task time it simulates (trials + the hold at
the start before each trial). Also the size of the database per session.
"""

from __future__ import annotations

import sqlite3
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace


def row(benchmark, value, unit, target="", note=""):
    return {"benchmark": benchmark, "value": value, "unit": unit, "target": target, "note": note}


def simulate_session(quick: bool) -> list[dict]:
    from station.protocol.load import load_protocol
    from station.session.simulate import simulate_command

    protocol = "demo" if quick else "hrc_obstacle"
    hold = load_protocol(protocol).protocol.timing.hold_at_start_s
    with tempfile.TemporaryDirectory() as tmp:
        db = Path(tmp) / "bench.db"
        t0 = time.perf_counter()
        simulate_command(SimpleNamespace(protocol=protocol, participants=1, seed=11, db=db,
                                         resume=False, quiet=True))
        wall = time.perf_counter() - t0
        conn = sqlite3.connect(db)
        n_trials, task_s, n_samples = conn.execute(
            "SELECT COUNT(*), SUM(duration_s), SUM(n_samples) FROM trials").fetchone()
        fit_s = conn.execute("SELECT SUM(fit_seconds) FROM fits").fetchone()[0] or 0.0
        conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        conn.close()
        size_mb = sum(p.stat().st_size for p in Path(tmp).iterdir()) / 1e6
    simulated = task_s + n_trials * hold
    return [
        row("simulate_session_ratio", simulated / wall, "x real time", ">= 100",
            f"{protocol}: {n_trials} trials, {simulated:.0f} s of task time in {wall:.1f} s "
            f"wall (fit {fit_s:.1f} s), storage included"),
        row("session_db_size", size_mb, "MB", "<= 80",
            f"{protocol}: {n_samples} samples at 1 kHz, every contract column"),
    ]


BENCHMARKS = {"simulate_session": simulate_session}
