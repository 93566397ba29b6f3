"""Benchmark of ``station report``: wall time of the whole report for 20 simulated participants.

The 20-participant ``hrc_obstacle`` database (seed 20) takes a few minutes to simulate,
so it is cached at ``bench/results/cache_20.db`` (gitignored, ``*.db``) and reused when
present; the note says which. ``--quick``: a 2-participant database in a temporary
directory (built every time, ~20 s) instead.

Rows: ``report_time`` (load + analysis + figures + HTML, one run, into a temporary
directory), ``report_load`` (reading the databases only) and ``report_html_size``.
"""

from __future__ import annotations

import contextlib
import io
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

CACHE = Path(__file__).resolve().parent / "results" / "cache_20.db"
N_FULL, N_QUICK, SEED = 20, 2, 20


def _simulate(path: Path, n: int) -> float:
    from station.session.simulate import simulate_command

    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):  # its per-session lines would break the table
        simulate_command(SimpleNamespace(protocol="hrc_obstacle", participants=n, seed=SEED,
                                         db=path, resume=False, quiet=True))
    return time.perf_counter() - t0


def _complete(path: Path, n: int) -> bool:
    """True when ``path`` holds ``n`` completed sessions (a partial cache is rebuilt)."""
    import sqlite3

    if not path.exists():
        return False
    uri = path.resolve().as_uri() + "?mode=ro"
    with sqlite3.connect(uri, uri=True) as conn:
        try:
            done = conn.execute("SELECT count(*) FROM sessions WHERE status = 'completed'").fetchone()[0]
        except sqlite3.DatabaseError:
            return False
    return done == n


def _database(quick: bool, tmp: Path) -> tuple[Path, int, str]:
    if quick:
        db = tmp / "quick.db"
        return db, N_QUICK, f"quick: {N_QUICK} participants simulated in {_simulate(db, N_QUICK):.0f} s"
    if _complete(CACHE, N_FULL):
        return CACHE, N_FULL, f"cached database {CACHE.name} reused"
    for suffix in ("", "-wal", "-shm"):
        Path(str(CACHE) + suffix).unlink(missing_ok=True)
    CACHE.parent.mkdir(parents=True, exist_ok=True)
    took = _simulate(CACHE, N_FULL)
    return CACHE, N_FULL, f"{CACHE.name} built in {took:.0f} s and cached"


def run(quick: bool) -> list[dict]:
    from station.analysis.load import load_pooled
    from station.analysis.report import build_report

    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = Path(tmp_dir)
        db, n, how = _database(quick, tmp)
        t0 = time.perf_counter()
        pooled = load_pooled([db])
        load_s = time.perf_counter() - t0
        # the report as before the held-out recovery study existed (the figure compared
        # over time), then the default report with it: 5 folds x every synthetic person
        t0 = time.perf_counter()
        build_report([db], tmp / "report", progress=lambda _: None, recovery_folds=0)
        report_s = time.perf_counter() - t0
        size = (tmp / "report" / "report.html").stat().st_size
        held_out_s = None
        if not quick:
            t0 = time.perf_counter()
            build_report([db], tmp / "report_default", progress=lambda _: None)
            held_out_s = time.perf_counter() - t0
    trials = len(pooled.trials)
    target = "<= 30" if not quick else ""
    rows = [
        {"benchmark": "report_time", "value": round(report_s, 2), "unit": "s", "target": target,
         "note": f"{n} participants, {trials} trials, one run, --recovery-folds 0 (no "
                 f"held-out recovery study); {how}"},
        {"benchmark": "report_load", "value": round(load_s, 2), "unit": "s", "target": "",
         "note": "reading the database (samples excluded; they are read for the paths figure)"},
        {"benchmark": "report_html_size", "value": round(size / 1e6, 2), "unit": "MB", "target": "",
         "note": "self-contained report.html (figures embedded)"},
    ]
    if held_out_s is not None:
        rows.append({"benchmark": "report_time_default", "value": round(held_out_s, 1),
                     "unit": "s", "target": "",
                     "note": f"the default report (--recovery-folds 5): the held-out recovery "
                             f"study refits each of the {n} synthetic participants 5 times "
                             "(real participants have no truth and skip it)"})
    return rows
