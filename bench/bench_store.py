"""Store benchmarks: sample insert rate, trial write latency, size of one full session.

Run ``python bench/bench_store.py [--quick]``. ``run(quick)`` returns rows
``{"benchmark", "value", "unit", "target", "note"}`` for ``station bench``.

A full session of the HRC protocol is 4 blocks x 45 trials, about 3 s of 1 kHz samples
each (540k samples); the individual block has no partner (null ``ref_x``/``ref_y``).
Trials go through ``Store.write_trial``, one transaction per trial, as in a real session.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
# the synthetic rows of the store's tests (tests/store_fixtures.py, next to bench/ in a checkout)
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from station.store import Store, export_database  # noqa: E402
from store_fixtures import make_samples, make_trial_row  # noqa: E402

SAMPLES_PER_TRIAL = 3000
TRIALS_PER_BLOCK = 45
BLOCKS = ("individual", "robot_follower", "robot_equal", "robot_leader")


def _new_store(directory: Path, name: str) -> tuple[Store, int]:
    store = Store.open(directory / name)
    pid = store.create_participant(f"bench-{name}", synthetic=True)
    sid = store.create_session(pid, "hrc_obstacle", "benchmark", list(BLOCKS), 0, synthetic=True)
    return store, sid


def bench_insert(directory: Path, runs: int, trials: int) -> tuple[float, float]:
    """Median sample insert rate [rows/s] over ``runs``, and p95 write_trial latency [ms]."""
    pool = [make_samples(SAMPLES_PER_TRIAL, seed=s) for s in range(8)]
    rates, latencies = [], []
    for run in range(runs):
        store, sid = _new_store(directory, f"insert{run}.db")
        block = store.create_block(sid, 0, "robot_equal", trials, leader_coefficient=1.0)
        start = time.perf_counter()
        for ordinal in range(trials):
            t0 = time.perf_counter()
            store.write_trial(make_trial_row(block, ordinal), pool[ordinal % len(pool)])
            latencies.append(time.perf_counter() - t0)
        rates.append(trials * SAMPLES_PER_TRIAL / (time.perf_counter() - start))
        store.close()
    p95 = statistics.quantiles(latencies, n=20)[-1] if len(latencies) > 1 else latencies[0]
    return statistics.median(rates), p95 * 1000.0


def bench_session_size(directory: Path, trials_per_block: int) -> tuple[float, Path]:
    """Size [MB] of a database holding one session with ``trials_per_block`` per block."""
    store, sid = _new_store(directory, "session.db")
    for ordinal, kind in enumerate(BLOCKS):
        partner = kind != "individual"
        block = store.create_block(sid, ordinal, kind, trials_per_block)
        for t in range(trials_per_block):
            samples = make_samples(SAMPLES_PER_TRIAL, seed=ordinal * 1000 + t, partner=partner)
            store.write_trial(make_trial_row(block, t), samples)
    store.checkpoint()
    store.close()
    path = directory / "session.db"
    return path.stat().st_size / 1e6, path


def bench_export(db: Path, out: Path) -> float:
    """CSV export rate of the session database [rows/s]."""
    start = time.perf_counter()
    counts = export_database(db, out, "csv")
    return sum(counts.values()) / (time.perf_counter() - start)


def run(quick: bool = False) -> list[dict]:
    """Run the store benchmarks; ``quick`` shortens them (the size is then extrapolated)."""
    runs, trials = (3, 10) if quick else (5, 40)
    per_block = 5 if quick else TRIALS_PER_BLOCK
    scale = TRIALS_PER_BLOCK / per_block
    with tempfile.TemporaryDirectory(prefix="bench_store_") as tmp:
        directory = Path(tmp)
        rate, p95_ms = bench_insert(directory, runs, trials)
        size_mb, db = bench_session_size(directory, per_block)
        export_rate = bench_export(db, directory / "export")
    size_note = "180 trials x 3 s at 1 kHz = 540k samples, after a WAL checkpoint"
    if quick:
        size_note += f"; extrapolated from {4 * per_block} trials"
    return [
        {"benchmark": "store sample insert rate", "value": round(rate), "unit": "rows/s",
         "target": ">= 100000",
         "note": f"write_trial of 3000-sample trials, median of {runs} runs x {trials} trials"},
        {"benchmark": "store write_trial latency p95", "value": round(p95_ms, 2), "unit": "ms",
         "target": "<= 50", "note": "one 3000-sample trial, one transaction"},
        {"benchmark": "store size of one full session", "value": round(size_mb * scale, 1),
         "unit": "MB", "target": "<= 80", "note": size_note},
        {"benchmark": "store CSV export rate", "value": round(export_rate), "unit": "rows/s",
         "target": ">= 60000", "note": "lossless float text; a full session in <= 10 s"},
    ]


def main(argv: list[str] | None = None) -> int:
    """Print the benchmark rows as a table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs")
    args = parser.parse_args(argv)
    rows = run(quick=args.quick)
    width = max(len(r["benchmark"]) for r in rows)
    for r in rows:
        print(f"{r['benchmark']:<{width}}  {r['value']:>10} {r['unit']:<7} "
              f"target {r['target']:<10} {r['note']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
