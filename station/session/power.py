"""``station power``: how many participants a study needs, from simulated cohorts.

For each sample size n and each cohort c = 0 .. C-1 a cohort of n simulated people (n pairs
for a dyad protocol) runs the protocol end to end with the batch engine
(:func:`station.session.simulate.run_session` with ``batch=True``: consent, every block,
the fit after the individual block, TLX) into a temporary database that keeps outcomes
only (no samples of the robot blocks; of the individual block only what the fit reads),
and the report's own checks (:func:`cohort_checks`) are decided on it. The power of a check at n is the share of the C
cohorts whose verdict is ``holds``; its 95 % interval is Clopper-Pearson
(``scipy.stats.binomtest(...).proportion_ci(method="exact")``). A cohort where a check
cannot be checked (too few data) counts as not holding.

Determinism: cohort c of size n has its own seed, ``SeedSequence([seed, n, c])``, whatever
runs it (this process, ``--workers K`` local processes, or a Dask cluster via
``--scheduler``); the results are gathered and sorted by (n, c) before they are counted.

Outputs in ``--out``: ``power.csv`` (check, participants, cohorts, power, ci95_low,
ci95_high, then holds, not_checkable and the claim), ``power.png`` (a power curve per check
with the 80 % line) and ``power.html``.
"""

from __future__ import annotations

import csv
import html
import os
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, TypedDict

import numpy as np

from station.errors import StationError

if TYPE_CHECKING:  # (imported where they are used: a worker process loads only what it runs)
    import argparse

    from distributed import Client

    from station.analysis.checks import Check
    from station.analysis.load import Pooled
    from station.loop.batch import TrialJob
    from station.model.participant import ParticipantTraits
    from station.protocol.load import LoadedProtocol

POWER_GOAL = 0.8
CSV_COLUMNS = ("check", "participants", "cohorts", "power", "ci95_low", "ci95_high", "holds",
               "not_checkable", "claim")
SCHEDULER_TIMEOUT_S = 10


class PowerRow(TypedDict):
    """One row of power.csv (:data:`CSV_COLUMNS`): one check at one size."""

    check: str
    participants: int
    cohorts: int
    power: float
    ci95_low: float
    ci95_high: float
    holds: int
    not_checkable: int
    claim: str


@dataclass(frozen=True)
class CohortResult:
    """One cohort's verdicts: check key -> (status, claim)."""

    participants: int
    cohort: int
    verdicts: tuple[tuple[str, str, str], ...]  # (key, status, claim)


def cohort_seed(seed: int, n: int, cohort: int) -> int:
    """The seed of cohort ``cohort`` of size ``n`` (independent of who runs it)."""
    return int(np.random.SeedSequence([seed, n, cohort]).generate_state(1, np.uint32)[0])


def minimum_units() -> int:
    """The fewest participants (pairs for a dyad protocol) a check can be decided on."""
    from station.analysis.checks import MIN_UNITS

    return MIN_UNITS


def simulate_cohort(protocol: str, n: int, seed: int, cohort: int,
                    workdir: Path | None = None) -> CohortResult:
    """Run one cohort of ``n`` units (people, or pairs for a dyad protocol) and decide the
    report's checks on it (module doc). Runs in a worker process too: everything it needs
    comes in its arguments."""
    from threadpoolctl import threadpool_limits

    # one BLAS thread wherever the cohort runs: the fit's linear algebra then gives the same
    # floats in every process (and two spinning BLAS threads per process on a shared machine
    # made one SVD of the fit 30x slower than one thread, measured here)
    with threadpool_limits(1):
        return _simulate_cohort(protocol, n, seed, cohort, workdir)


def _simulate_cohort(protocol: str, n: int, seed: int, cohort: int,
                     workdir: Path | None) -> CohortResult:
    from station.analysis.load import load_pooled
    from station.analysis.selection import select_sessions
    from station.model.participant import draw_population
    from station.protocol.load import load_protocol
    from station.session.engine import SessionEngine
    from station.session.simulate import (GENERATOR, participant_code, run_session,
                                          session_seed)
    from station.store.db import Store
    from station.vocabulary import InputSource

    loaded = load_protocol(protocol)
    size = loaded.protocol.participants_per_session
    s = cohort_seed(seed, n, cohort)
    people = draw_population(n * size, s)
    with tempfile.TemporaryDirectory(dir=workdir, prefix="station-power-") as tmp:
        db = Path(tmp) / "cohort.db"
        store = Store.open(db)
        try:
            for k in range(1, n * size + 1, size):
                codes = [participant_code(s, k + j) for j in range(size)]
                e = SessionEngine.create(store, loaded, codes[0], session_seed(s, k),
                                         input_source=InputSource.SIMULATED, synthetic=True,
                                         second_participant_code=codes[1] if size > 1
                                         else None)
                for j, pid in enumerate(e.participant_ids):
                    store.record_synthetic_truth(pid, GENERATOR, people[k - 1 + j].truth())
                run_session(e, people[k - 1], second_traits=people[k] if size > 1 else None,
                            batch=True, samples=False, fit_intervals=False)
        finally:
            store.close()
        checks = cohort_checks(select_sessions(load_pooled([db])))
    return CohortResult(n, cohort, tuple((c.key, c.status, c.claim) for c in checks))


def cohort_checks(pooled: Pooled) -> list[Check]:
    """The report's checks on one cohort's pooled data: ``checks.run_checks`` on
    ``checks.inputs_from_pooled`` ("holds" iff p < 0.05 in the claimed direction,
    docs/analysis.md), with the dyad work shares (which read the coupled trials' samples)."""
    from station.analysis import checks as chk
    from station.analysis import dyad as dy
    from station.analysis import metrics as m

    trials = pooled.trials
    ip_rows = m.ip_table(trials)
    counts = m.collision_counts(trials)
    roles = dy.role_rows(dy.analyse_pairs(pooled, ip_rows, counts, fit_pairs=False))
    return chk.run_checks(chk.inputs_from_pooled(pooled, role_rows=roles))


def person_trial_jobs(loaded: LoadedProtocol, traits: ParticipantTraits, seed: int,
                      k: int) -> list[TrialJob]:
    """Every trial of simulated person k of ``seed`` as batch jobs
    (:class:`station.loop.batch.TrialJob`), with the seeds, shuffles and block order
    ``station simulate`` gives the first session of a database, but the robot partner driven
    by the person's true OA parameters instead of a fit (no session, no store: for the
    equivalence tests and the cohort benchmark)."""
    from station.loop.core import TrialSetup
    from station.loop.batch import TrialJob
    from station.model.geometry import TrialGeometry
    from station.protocol.plan import next_block_order, plan_block_trials, session_blocks
    from station.session.engine import rules_of
    from station.session.simulate import session_seed, trial_seed

    p = loaded.protocol
    if p.participants_per_session != 1:
        raise ValueError("one-participant protocols only")
    sseed = session_seed(seed, k)
    dt = 1.0 / p.loop.rate_hz
    jobs = []
    for sb in session_blocks(p, next_block_order(p, [])):
        kl = float(sb.block.leader_coefficient or 0.0)
        for spec in plan_block_trials(p, sb.protocol_index, sseed, slot=sb.slot):
            c = spec.condition
            geom = TrialGeometry(c.start_m[0], c.start_m[1], c.target_m[0], c.target_m[1],
                                 c.width_m, c.obstacle_a_m[0], c.obstacle_a_m[1],
                                 c.obstacle_b_m[0], c.obstacle_b_m[1], spec.obstacles)
            setup = TrialSetup(geom=geom, rules=rules_of(p), obstacle=spec.obstacles,
                               leader_coefficient=kl,
                               partner_params=traits.oa if kl > 0 else None,
                               kp_n_per_m=p.partner.kp_n_per_m,
                               kd_n_s_per_m=p.partner.kd_n_s_per_m,
                               partner_start_delay_s=p.partner.start_delay_s,
                               partner_phase_stop_gain_per_m2=p.partner.phase_stop_gain_per_m2,
                               hold_at_start_s=p.timing.hold_at_start_s)
            jobs.append(TrialJob(setup=setup, traits=(traits,),
                                 seeds=(trial_seed(sseed, sb.ordinal, spec.ordinal),),
                                 shares=(1.0,), shown_partner_side=None,
                                 mass_kg=p.plant.mass_kg,
                                 damping_n_s_per_m=p.plant.damping_n_s_per_m, dt=dt,
                                 record_every=p.loop.rate_hz // p.loop.recording_rate_hz))
    return jobs


def _check_args(args: argparse.Namespace, loaded: LoadedProtocol) -> None:
    unit = "pairs" if loaded.protocol.participants_per_session > 1 else "participants"
    low = minimum_units()
    for n in args.participants:
        if n < low:
            raise StationError(f"--participants {n} is below the minimum of {low} {unit} for "
                               f"{loaded.name!r} (the report's checks need at least {low})")
    if len(set(args.participants)) != len(args.participants):
        raise StationError(f"--participants lists a size twice ({args.participants})")
    if args.cohorts < 1:
        raise StationError(f"--cohorts must be >= 1 (got {args.cohorts})")
    if args.workers < 1:
        raise StationError(f"--workers must be >= 1 (got {args.workers})")
    if args.scheduler is not None and args.workers != 1:
        raise StationError("--workers and --scheduler exclude each other (the cluster has "
                           "its own workers)")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise StationError(f"--out {out} is a file, not a directory")


def _client(address: str) -> Client:
    """A Dask distributed client of the scheduler at ``address`` (one line when there is
    none or dask is not installed)."""
    try:
        from distributed import Client
    except ImportError as err:
        raise StationError("--scheduler needs Dask distributed: pip install 'station[dask]'"
                           ) from err
    try:
        # distributed's Client.__init__ has no annotations
        return Client(address, timeout=SCHEDULER_TIMEOUT_S)  # type: ignore[no-untyped-call]
    except (OSError, TimeoutError, ValueError) as err:
        raise StationError(f"cannot reach the Dask scheduler at {address} "
                           f"({type(err).__name__}: {err})".replace("\n", " ")) from err


def run_cohorts(protocol: str, sizes: Sequence[int], cohorts: int, seed: int, *,
                workers: int = 1, scheduler: str | None = None,
                progress: Callable[[int, int], object] | None = None) -> list[CohortResult]:
    """Every (size, cohort), run here, in ``workers`` local processes or on a Dask cluster;
    sorted by (size, cohort). ``progress(done, total)`` after each cohort."""
    tasks = [(protocol, n, seed, c) for n in sizes for c in range(cohorts)]
    total = len(tasks)
    results: list[CohortResult] = []

    def note(r: CohortResult) -> None:
        results.append(r)
        if progress is not None:
            progress(len(results), total)

    if scheduler is not None:
        client = _client(scheduler)
        try:
            from distributed import as_completed

            futures = [client.submit(simulate_cohort, *t, pure=False) for t in tasks]
            # distributed's as_completed.__init__ has no annotations
            for f in as_completed(futures):  # type: ignore[no-untyped-call]
                note(f.result())
        finally:
            client.close()  # type: ignore[no-untyped-call]  # (distributed: no annotations)
    elif workers > 1:
        from concurrent.futures import ProcessPoolExecutor, as_completed as done_first
        import multiprocessing

        # spawn: a fresh interpreter per worker (no forked threads or open databases)
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as ex:
            for f in done_first([ex.submit(simulate_cohort, *t) for t in tasks]):
                note(f.result())
    else:
        for t in tasks:
            note(simulate_cohort(*t))
    return sorted(results, key=lambda r: (r.participants, r.cohort))


def power_rows(results: list[CohortResult], sizes: Sequence[int],
               cohorts: int) -> list[PowerRow]:
    """power.csv's rows: per check that was decided in at least one cohort, per size."""
    from scipy.stats import binomtest

    from station.analysis.checks import HOLDS, UNKNOWN

    keys: list[str] = []
    claims: dict[str, str] = {}
    for r in results:
        for key, _, claim in r.verdicts:
            if key not in claims:
                keys.append(key)
                claims[key] = claim
    decided = {key for r in results for key, status, _ in r.verdicts if status != UNKNOWN}
    rows: list[PowerRow] = []
    for key in keys:
        if key not in decided:
            continue
        for n in sizes:
            mine = [st for r in results if r.participants == n
                    for k, st, _ in r.verdicts if k == key]
            k_holds = sum(st == HOLDS for st in mine)
            ci = binomtest(k_holds, len(mine)).proportion_ci(0.95, method="exact")
            rows.append({"check": key, "participants": n, "cohorts": len(mine),
                         "power": k_holds / len(mine), "ci95_low": float(ci.low),
                         "ci95_high": float(ci.high), "holds": k_holds,
                         "not_checkable": sum(st == UNKNOWN for st in mine),
                         "claim": claims[key]})
    return rows


def never_decided(results: list[CohortResult]) -> list[tuple[str, str]]:
    from station.analysis.checks import UNKNOWN

    seen: dict[str, str] = {}
    decided: set[str] = set()
    for r in results:
        for key, status, claim in r.verdicts:
            seen.setdefault(key, claim)
            if status != UNKNOWN:
                decided.add(key)
    return [(k, c) for k, c in seen.items() if k not in decided]


def write_csv(path: Path, rows: list[PowerRow]) -> None:
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, CSV_COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({**r, "power": f"{r['power']:.4f}", "ci95_low": f"{r['ci95_low']:.4f}",
                        "ci95_high": f"{r['ci95_high']:.4f}"})


def draw_png(path: Path, rows: list[PowerRow], unit: str, title: str) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.2, 4.8), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    keys = list(dict.fromkeys(r["check"] for r in rows))
    sizes = sorted({r["participants"] for r in rows})
    step = min(np.diff(sizes)) if len(sizes) > 1 else 1.0
    for i, key in enumerate(keys):
        mine = [r for r in rows if r["check"] == key]
        # curves side by side at each size, so that their intervals do not hide each other
        dodge = (i - (len(keys) - 1) / 2) * 0.5 * step / max(1, len(keys))
        n = np.array([r["participants"] for r in mine]) + dodge
        p = np.array([r["power"] for r in mine])
        lo = np.array([r["ci95_low"] for r in mine])
        hi = np.array([r["ci95_high"] for r in mine])
        ax.errorbar(n, p, yerr=[p - lo, hi - p], marker="o", capsize=3, label=f"({key})")
    ax.axhline(POWER_GOAL, color="0.3", linestyle="--", linewidth=1)
    ax.text(ax.get_xlim()[0] if rows else 0, POWER_GOAL + 0.015, "80 % power", fontsize=8,
            color="0.3")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xticks(sizes)
    ax.set_xlabel(f"{unit} per study")
    ax.set_ylabel("power (share of cohorts where the check holds)")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5), title="check",
              title_fontsize=8)
    fig.tight_layout()
    fig.savefig(path)


def render_html(rows: list[PowerRow], skipped: Sequence[tuple[str, str]], *, protocol: str,
                unit: str, sizes: Sequence[int], cohorts: int, seed: int, command: str,
                seconds: float) -> str:
    e = html.escape
    head = ("<tr>" + "".join(f"<th>{e(c)}</th>" for c in
                             ("check", unit, "cohorts", "power", "95 % CI (Clopper-Pearson)",
                              "holds", "cannot be checked", "claim")) + "</tr>")
    body = []
    for r in rows:
        body.append(
            f"<tr><td>({e(r['check'])})</td><td>{r['participants']}</td><td>{r['cohorts']}</td>"
            f"<td>{100 * r['power']:.0f} %</td><td>{100 * r['ci95_low']:.0f}-"
            f"{100 * r['ci95_high']:.0f} %</td><td>{r['holds']}</td><td>{r['not_checkable']}"
            f"</td><td>{e(r['claim'])}</td></tr>")
    first: dict[str, int] = {}
    for r in rows:
        if r["power"] >= POWER_GOAL and r["check"] not in first:
            first[r["check"]] = r["participants"]
    reach = "".join(
        f"<li>({e(k)}): " + (f"80 % power first at {first[k]} {unit}" if k in first else
                             f"below 80 % at every size tried (up to {max(sizes)})") + "</li>"
        for k in dict.fromkeys(r["check"] for r in rows))
    skip = "".join(f"<li>({e(k)}) {e(c)}</li>" for k, c in skipped)
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>Power: {e(protocol)}</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:2em auto;padding:0 1em}}
table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:2px 6px;font-size:90%}}
.synthetic{{background:#fff3cd;padding:4px 8px}}</style></head><body>
<h1>How many {e(unit)} does {e(protocol)} need?</h1>
<p class="synthetic">SYNTHETIC DATA: every cohort is simulated participants (the station's
simulated participant model, docs/simulated_participant.md); the power is that of the
report's checks on such people, not on a population of real ones.</p>
<p>{cohorts} simulated cohorts per size, seed {seed}; each cohort ran the protocol end to
end (batch engine, fit, TLX) and the report's checks were decided on it. Power = share of
cohorts whose verdict is <em>holds</em>; a cohort where the check cannot be checked counts
as not holding. Computed in {seconds:.0f} s by <code>{e(command)}</code>.</p>
<img src="power.png" alt="power curve per check, with the 80 % line" style="max-width:100%">
<h2>Where 80 % is reached</h2><ul>{reach}</ul>
<h2>Power per check and size</h2><table>{head}{''.join(body)}</table>
{f'<h2>Never decidable in this protocol</h2><ul>{skip}</ul>' if skip else ''}
</body></html>
"""


def power_command(args: argparse.Namespace) -> int:
    """Entry point of ``station power`` (see cli.py for the arguments)."""
    from station.protocol.load import load_protocol
    from station.store.progress import ProgressBar

    loaded = load_protocol(args.protocol)
    _check_args(args, loaded)
    sizes = sorted(args.participants)
    unit = "pairs" if loaded.protocol.participants_per_session > 1 else "participants"
    from station.loop.batch import COMPILED

    if not COMPILED:
        print("station: numba is not installed: the batch kernel runs interpreted, slower "
              "than the scalar engine (pip install 'station[batch]')", file=sys.stderr)
    out = Path(args.out)
    bar = None if args.quiet else ProgressBar()
    t0 = time.perf_counter()
    results = run_cohorts(args.protocol, sizes, args.cohorts, args.seed, workers=args.workers,
                          scheduler=args.scheduler,
                          progress=None if bar is None else
                          (lambda d, t: bar("simulating cohorts", d, t)))
    if bar is not None:
        bar.finish()
    seconds = time.perf_counter() - t0
    rows = power_rows(results, sizes, args.cohorts)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "power.csv", rows)
    title = f"{loaded.name}: power of the report's checks ({args.cohorts} cohorts per size)"
    draw_png(out / "power.png", rows, unit, title)
    command = "station power " + " ".join(sys.argv[2:]) if len(sys.argv) > 1 else "station power"
    (out / "power.html").write_text(
        render_html(rows, never_decided(results), protocol=loaded.name, unit=unit, sizes=sizes,
                    cohorts=args.cohorts, seed=args.seed, command=command, seconds=seconds),
        encoding="utf-8")
    print(out / "power.html")
    return 0


def default_workers() -> int:
    return max(1, (os.cpu_count() or 1))
