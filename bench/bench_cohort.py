"""Cohort benchmarks: the batch kernel (station/loop/batch.py) against the scalar core.

``cohort_throughput``: simulated people per CPU-second (``time.process_time``), batch vs
scalar in the same run, on the same trials: every trial of a full ``hrc_obstacle`` person
(4 blocks x 45, the session's own shuffles and block order, the robot partner driven by the
person's own true OA parameters standing in for the fit), outcomes only (no storage, no
fit, no TLX). The scalar figure is measured on a few people of the same cohort; the batch
one at N = 1, 16, 256 and 1024 people (``--quick``: N = 1 and 16 on ``demo``). Each N's
batch outcomes are checked against the scalar ones on the people both ran.

``cohort_full``: people per wall-minute of ``station power``'s own work per cohort (the
session flow, the fit, outcomes-only storage in a temporary database, the report's checks)
with the batch engine on one process; how long 1000 people take on this machine follows.
"""

from __future__ import annotations

import time

from station.session.power import person_trial_jobs as person_jobs


def row(benchmark, value, unit, target="", note=""):
    return {"benchmark": benchmark, "value": value, "unit": unit, "target": target, "note": note}


def _key(done):
    return (done.outcome, done.movement_time_s, done.side_passed, done.onset_s)


def cohort_throughput(quick: bool) -> list[dict]:
    import os

    from station.loop import batch
    from station.model.participant import draw_population
    from station.protocol.load import load_protocol

    protocol = "demo" if quick else "hrc_obstacle"
    loaded = load_protocol(protocol)
    sizes = (1, 16) if quick else (1, 16, 256, 1024)
    n_scalar = 1 if quick else 3
    seed = 5
    people = draw_population(max(sizes), seed)
    jobs = [person_jobs(loaded, tr, seed, k + 1) for k, tr in enumerate(people)]
    batch.simulate_trials(jobs[0][:2])  # compile (or load the cached kernel) first
    t0 = time.process_time()
    ref = [[batch._scalar(j) for j in jobs[k]] for k in range(n_scalar)]
    scalar_cpu = (time.process_time() - t0) / n_scalar  # CPU-s per person
    rows = [row("cohort_scalar", 1.0 / scalar_cpu, "people / CPU-s", "",
                f"{protocol}: {len(jobs[0])} trials per person, scalar core, mean of "
                f"{n_scalar} people")]
    load = os.getloadavg()[0]
    for n in sizes:
        flat = [j for k in range(n) for j in jobs[k]]
        t0 = time.process_time()
        out = batch.simulate_trials(flat)
        cpu = time.process_time() - t0
        m = min(n, n_scalar) * len(jobs[0])
        same = sum(_key(a) == _key(b) for a, b in
                   zip(out[:m], [d for r in ref[:min(n, n_scalar)] for d in r]))
        speedup = scalar_cpu * n / cpu
        target = ">= 30" if n == 1024 else ""
        rows.append(row(f"cohort_throughput_n{n}", speedup, "x scalar (people / CPU-s)",
                        target, f"N = {n}: {n / cpu:.1f} people / CPU-s ({1e3 * cpu / n:.1f} "
                        f"CPU-ms per person); {same}/{m} trials identical to scalar; "
                        f"compiled={batch.COMPILED}; load {load:.1f}"))
    return rows


def cohort_full(quick: bool) -> list[dict]:
    import tempfile
    from pathlib import Path

    from station.session.power import simulate_cohort

    protocol = "demo" if quick else "hrc_obstacle"
    n = 2 if quick else 8
    with tempfile.TemporaryDirectory() as tmp:
        t0, c0 = time.perf_counter(), time.process_time()
        simulate_cohort(protocol, n, 0, 0, Path(tmp))
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    per_1000_min = 1000 * wall / n / 60 / 2  # two processes on this 2-vCPU machine
    return [row("cohort_full_people_per_min", 60 * n / wall, "people / wall-min (1 process)",
                "", f"{protocol}: {n} people, session flow + fit + outcomes-only storage + "
                f"checks; {cpu / n:.2f} CPU-s per person"),
            row("cohort_full_1000_people", per_1000_min, "min (2 workers, estimated)",
                "<= 10", "1000 people at the rate above on 2 worker processes")]


BENCHMARKS = {"cohort_throughput": cohort_throughput, "cohort_full": cohort_full}
