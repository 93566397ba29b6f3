"""``station bench fit_recovery``: the fit's recovery of simulated participants, and
whether its 95 % intervals cover the truth, on seeds not used for any calibration.

24 simulated participants (``draw_population(8, s)`` for the held-out seeds ``HELD_OUT_SEEDS``;
``--quick``: the first 4 of the first seed) each run an individual block (5 x the 9
conditions, obstacles, no partner) through the loop core; the OA model is fitted to the
successful trials exactly as the station fits it (trial bootstrap included) and compared
with the generator's truth, per parameter group (K and D over all ID levels, lambda and
beta at each obstacle distance):

* coverage: the share of values whose 95 % interval (``ci95_low``..``ci95_high``) holds the
  truth, and the same for the sandwich interval the fit used before (``se_sandwich``);
* bias: the signed median relative error; the worst relative error;
* the fit time per participant (wall and CPU, bootstrap included), target <= 10 s CPU
  (the live station fits after the individual block);
* full run only: the 2-fold held-out trajectory RMSE of the refitted model next to that of
  the true OA parameters on the same trials.

Found by the runner (``station/bench.py`` loads every ``bench/bench_*.py`` and its
``BENCHMARKS``), no registration needed.
"""

from __future__ import annotations

import time

import numpy as np

from _common import row
from station.loop.core import StationCore, TrialSetup
from station.model.fit import (BOOTSTRAP_REPLICATES, Z95, ObservedTrial, fit_oa_params, quantities,
                               trajectory_rmse)
from station.model.geometry import default_conditions
from station.model.participant import SimulatedParticipant, draw_population
from station.model.plant import PointMass
from station.model.trial import DWELL, REACH, TrialRules

#: seeds of no calibration: the population was calibrated on 1-2 and the intervals on 7001
#: (docs/simulated_participant.md, docs/fit.md)
HELD_OUT_SEEDS = (7101, 7102, 7103)
GROUPS = ("K", "D", "lambda@o=0.025", "lambda@o=0.075", "lambda@o=0.125", "beta@o=0.025",
          "beta@o=0.075", "beta@o=0.125")


def group_of(name: str) -> str | None:
    """The parameter group of a quantity name (K and D pooled over the ID levels)."""
    if name.startswith(("K@", "D@")):
        return name[0]
    return name if name.startswith(("lambda@", "beta@")) else None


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
        fitted = fit_oa_params(train, n_bootstrap=0).params
        fe += trajectory_rmse(fitted, test) ** 2 * len(test)
        te += trajectory_rmse(truth, test) ** 2 * len(test)
    return float(np.sqrt(fe / len(trials))), float(np.sqrt(te / len(trials)))


def recovery_study(people: list[tuple[int, int, object]], folds: int = 0) -> dict:
    """Fit each (seed, index, traits) person's individual block; per group the relative
    errors and whether each interval covers the truth (module docstring)."""
    out = {"err": {g: [] for g in GROUPS}, "cover": {g: [] for g in GROUPS},
           "cover_sandwich": {g: [] for g in GROUPS}, "wall": [], "cpu": [],
           "ho_fit": [], "ho_true": [], "not_pinned": []}
    for seed, i, person in people:
        trials = individual_block(person, seed=seed * 100 + i)
        t0, c0 = time.perf_counter(), time.process_time()
        res = fit_oa_params(trials)
        out["wall"].append(time.perf_counter() - t0)
        out["cpu"].append(time.process_time() - c0)
        ids = sorted({round(t.geom.index_of_difficulty, 6) for t in trials})
        dists = sorted({round(t.geom.obstacle_distance_m, 6) for t in trials})
        for name, v in quantities(person.oa, ids, dists).items():
            g = group_of(name)
            if g not in out["err"]:
                continue
            e = res.estimates[name]
            out["err"][g].append((e.value - v) / abs(v))
            out["cover"][g].append(e.ci95_low <= v <= e.ci95_high)
            out["cover_sandwich"][g].append(abs(e.value - v) <= Z95 * e.se_sandwich)
        out["not_pinned"] += [k for k, e in res.estimates.items() if not e.pinned_down]
        if folds >= 2:
            f, t = held_out(trials, person.oa, folds, seed * 100 + i)
            out["ho_fit"].append(f)
            out["ho_true"].append(t)
    return out


def bench_fit_recovery(quick: bool) -> list[dict]:
    seeds = HELD_OUT_SEEDS[:1] if quick else HELD_OUT_SEEDS
    people = [(s, i, p) for s in seeds for i, p in enumerate(draw_population(8, s))]
    people = people[:4] if quick else people
    st = recovery_study(people, folds=0 if quick else 2)
    n = len(people)
    where = f"{n} people of seeds {', '.join(map(str, seeds))}"
    rows = []
    all_cover = [c for g in GROUPS for c in st["cover"][g]]
    all_sand = [c for g in GROUPS for c in st["cover_sandwich"][g]]
    rows.append(row("fit_recovery coverage K/D/lambda/beta", 100 * float(np.mean(all_cover)),
                    "%", ">= 90", f"{len(all_cover)} values, {where}; the former sandwich "
                    f"interval: {100 * np.mean(all_sand):.1f} %"))
    for g in GROUPS:
        e = 100 * np.array(st["err"][g])
        worst = e[int(np.argmax(np.abs(e)))]
        rows.append(row(f"fit_recovery {g}", 100 * float(np.mean(st["cover"][g])), "% covered",
                        "", f"bias (signed median error) {np.median(e):+.2f} %, worst "
                        f"{worst:+.1f} %, overestimated in {int(np.sum(e > 0))} of {len(e)}; "
                        f"sandwich {100 * np.mean(st['cover_sandwich'][g]):.0f} % covered"))
    if st["ho_fit"]:
        rows.append(row("held-out RMSE fitted", 1e3 * float(np.mean(st["ho_fit"])), "mm", "",
                        f"2-fold over the individual block, mean of {n}"))
        rows.append(row("held-out RMSE true", 1e3 * float(np.mean(st["ho_true"])), "mm", "",
                        "the generator's true OA parameters on the same held-out trials"))
    counts = {k: st["not_pinned"].count(k) for k in dict.fromkeys(st["not_pinned"])}
    rows.append(row("fit_recovery fit CPU time (max)", float(max(st["cpu"])), "s", "<= 10",
                    f"median {np.median(st['cpu']):.2f} s CPU, {np.median(st['wall']):.2f} s "
                    f"wall (largest {max(st['wall']):.1f} s), {BOOTSTRAP_REPLICATES} bootstrap "
                    f"replicates included; not pinned down (count of {n}): "
                    + (", ".join(f"{k} {v}" for k, v in counts.items()) or "none")))
    return rows


BENCHMARKS = {"fit_recovery": bench_fit_recovery}
