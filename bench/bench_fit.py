"""``station bench fit_recovery``: the fit's recovery of simulated participants.

For each of 10 simulated participants (``draw_population(10, 2026)``; ``--quick``: 3) an
individual block (5 x the 9 conditions, obstacles, no partner) runs through the loop core;
the OA model is fitted to the successful trials and compared with the generator's truth:

* per quantity group, the median and largest |fitted - true| / true over participants:
  K at each ID level, lambda and beta at each obstacle distance;
* the held-out trajectory RMSE (5-fold over the block's successful trials; ``--quick``:
  2-fold) of the refitted model next to that of the true OA parameters on the same trials;
* the fit time per participant (wall and CPU time of the full 45-trial fit), target <= 10 s
  (the live station fits after the individual block).

Found by the runner (``station/bench.py`` loads every ``bench/bench_*.py`` and its
``BENCHMARKS``), no registration needed.
"""

from __future__ import annotations

import time

import numpy as np

from _common import row
from station.loop.core import StationCore, TrialSetup
from station.model.fit import ObservedTrial, fit_oa_params, quantities, trajectory_rmse
from station.model.geometry import default_conditions
from station.model.participant import SimulatedParticipant, draw_population
from station.model.plant import PointMass
from station.model.trial import DWELL, REACH, TrialRules

SEED = 2026


def individual_block(traits, seed: int, repeats: int = 5) -> list[ObservedTrial]:
    """The person alone: repeats x the 9 conditions; the successful trials as fit input."""
    out = []
    for r in range(repeats):
        for ci, g in enumerate(default_conditions()):
            sp = SimulatedParticipant(traits, seed=seed * 1000 + r * 10 + ci)
            plant = PointMass(2.0, 8.0)
            plant.place(g.start_x, g.start_y)
            core = StationCore(plant, 1e-3, [sp])
            core.arm(TrialSetup(g, TrialRules(), obstacle=True))
            while (done := core.step()) is None:
                pass
            if done.outcome != "success" or done.onset_s is None:
                continue
            live = [s for s in done.samples if s[1] == REACH or s[1] == DWELL]
            t = np.array([s[0] for s in live])
            out.append(ObservedTrial(g, True, t, np.array([s[2] for s in live]),
                                     np.array([s[3] for s in live]), onset_s=float(done.onset_s),
                                     end_s=float(t[-1]), side=done.side_passed))
    return out


def held_out(trials: list[ObservedTrial], truth, folds: int, seed: int) -> tuple[float, float]:
    """Pooled (by trial) held-out RMSE [m] of the refitted and of the true parameters."""
    order = np.random.default_rng(seed).permutation(len(trials))
    fe = te = 0.0
    for k in range(folds):
        test_i = set(order[k::folds].tolist())
        test = [trials[i] for i in sorted(test_i)]
        train = [trials[i] for i in range(len(trials)) if i not in test_i]
        fitted = fit_oa_params(train).params
        fe += trajectory_rmse(fitted, test) ** 2 * len(test)
        te += trajectory_rmse(truth, test) ** 2 * len(test)
    return float(np.sqrt(fe / len(trials))), float(np.sqrt(te / len(trials)))


def bench_fit_recovery(quick: bool) -> list[dict]:
    n, folds = (3, 2) if quick else (10, 5)
    people = draw_population(n, SEED)
    errors: dict[str, list[float]] = {}
    wall, cpu, ho_fit, ho_true, not_pinned = [], [], [], [], []
    for i, person in enumerate(people):
        trials = individual_block(person, seed=SEED + i)
        t0, c0 = time.perf_counter(), time.process_time()
        res = fit_oa_params(trials)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        ids = sorted({round(t.geom.index_of_difficulty, 6) for t in trials})
        dists = sorted({round(t.geom.obstacle_distance_m, 6) for t in trials})
        true_q = quantities(person.oa, ids, dists)
        fit_q = quantities(res.params, ids, dists)
        for name, v in true_q.items():
            group = name.split("=")[0] + ("=" + name.split("=")[1] if "@o" in name else "")
            if name.startswith(("K@", "lambda@", "beta@")):
                errors.setdefault(group, []).append(abs(fit_q[name] - v) / abs(v))
        not_pinned += [k for k, e in res.estimates.items() if not e.pinned_down]
        f, t = held_out(trials, person.oa, folds, SEED + i)
        ho_fit.append(f)
        ho_true.append(t)
    rows = []
    for group, errs in errors.items():
        e = 100 * np.array(errs)
        rows.append(row(f"recovery {group}", float(np.median(e)), "% |err|", "",
                        f"largest {e.max():.1f} % over {len(people)} participants"))
    rows.append(row("held-out RMSE fitted", 1e3 * float(np.mean(ho_fit)), "mm", "",
                    f"{folds}-fold over the individual block, mean of {len(people)}"))
    rows.append(row("held-out RMSE true", 1e3 * float(np.mean(ho_true)), "mm", "",
                    "the generator's true OA parameters on the same held-out trials"))
    counts = {k: not_pinned.count(k) for k in dict.fromkeys(not_pinned)}
    rows.append(row("fit_recovery fit time (max)", float(max(wall)), "s", "<= 10",
                    f"median {np.median(wall):.2f} s wall, {np.median(cpu):.2f} s CPU; not "
                    f"pinned down (count of {len(people)}): "
                    + (", ".join(f"{k} {v}" for k, v in counts.items()) or "none")))
    return rows


BENCHMARKS = {"fit_recovery": bench_fit_recovery}
