"""Parameter recovery on synthetic data: the fit against the simulated person's truth.

For every session whose participant has a ``synthetic_truth`` row (station simulate):

- :func:`recovery_rows`: per fitted quantity (:func:`station.model.fit.quantities`: K and D
  at each ID level, lambda and beta at each obstacle distance, the paper's coefficients,
  side_bias_m) the stored fit's value, standard error and 95 % interval next to the
  generator's true value, whether the interval covers it, the relative error and whether
  the fit marked it as pinned down;
- :func:`held_out_rows`: k-fold cross-validation over the individual block's successful
  trials: the model fitted on k-1 folds predicts the held-out fold (trajectory RMSE,
  :func:`station.model.fit.trajectory_rmse`), next to the error of the true OA parameters
  on the same held-out trials. A fitted model that predicts held-out trials better than
  the truth would fit noise or a generator the OA model does not contain; one that is much
  worse has not recovered the person.

The generator is not the OA model itself (the simulated person tracks an OA plan with an
impedance, noise and corrections, docs/simulated_participant.md), so the truth's error is
not zero. Real participants have no truth row and are left out.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from station.analysis.load import Pooled, open_readonly
from station.model.fit import Z95, ObservedTrial, fit_oa_params, quantities, trajectory_rmse
from station.model.fit_input import observed_trials
from station.model.oa import OAParams


def true_oa(truth_params: dict) -> OAParams:
    """The true OA parameters from a synthetic_truth params object (keys ``oa.*``)."""
    return OAParams.from_dict({k[3:]: v for k, v in truth_params.items() if k.startswith("oa.")})


def synthetic_cases(pooled: Pooled) -> list[dict]:
    """Per synthetic session with a truth row and a fit: unit, truth, fit, trials."""
    cases = []
    for index, src in enumerate(pooled.sources):
        sessions = [s for s in pooled.sessions if s["key"][0] == src.station_id
                    and s["synthetic"] and s.get("second_participant_id") is None]
        if not sessions:
            continue
        with open_readonly(src.path) as store:
            for s in sessions:
                truth = store.synthetic_truth(s["participant_id"])
                fit = store.latest_fit(s["id"], accepted_only=True) or \
                    store.latest_fit(s["id"])
                if truth is None or fit is None:
                    continue
                trials = observed_trials(store, fit.source_block_id)
                cases.append({"unit": s["unit"], "session_id": s["id"],
                              "truth": truth.params, "fit": fit, "trials": trials})
    return cases


def _levels(trials: list[ObservedTrial]) -> tuple[list[float], list[float]]:
    ids = sorted({round(tr.geom.index_of_difficulty, 6) for tr in trials})
    dists = sorted({round(tr.geom.obstacle_distance_m, 6) for tr in trials})
    return ids, dists


def recovery_rows(cases: list[dict]) -> list[dict]:
    """Fitted vs true per unit and quantity (module docstring)."""
    rows = []
    for c in cases:
        ids, dists = _levels(c["trials"])
        true_q = quantities(true_oa(c["truth"]), ids, dists)
        fitted = OAParams.from_dict(c["fit"].params)
        fit_q = quantities(fitted, ids, dists)
        est = (c["fit"].detail or {}).get("estimates", {})
        for name, true_v in true_q.items():
            e = est.get(name, {})
            v = fit_q[name]
            rel = (v - true_v) / abs(true_v) if true_v else math.nan
            se = e.get("se", math.nan)
            # fits stored before the intervals were kept: value +- 1.96 se
            lo = e.get("ci95_low", v - Z95 * se)
            hi = e.get("ci95_high", v + Z95 * se)
            rows.append({"unit": c["unit"], "quantity": name, "fitted": v,
                         "se": se, "ci95_low": lo, "ci95_high": hi, "true": true_v,
                         "covered": bool(lo <= true_v <= hi) if math.isfinite(se) else None,
                         "relative_error_pct": 100 * rel,
                         "pinned_down": e.get("pinned_down")})
        rows.append({"unit": c["unit"], "quantity": "side", "fitted": fitted.side,
                     "se": math.nan, "ci95_low": math.nan, "ci95_high": math.nan,
                     "true": true_oa(c["truth"]).side, "covered": None,
                     "relative_error_pct": math.nan, "pinned_down": None})
    return rows


def held_out_rows(cases: list[dict], folds: int = 5, seed: int = 0,
                  progress: Callable[[str], None] = lambda _: None) -> list[dict]:
    """k-fold held-out trajectory RMSE [mm] of the refitted vs the true parameters."""
    rows: list[dict] = []
    if folds < 2:
        return rows
    for c in cases:
        trials = c["trials"]
        if len(trials) < 2 * folds:
            continue
        progress(f"recovery: {folds}-fold held-out fits of {c['unit']}")
        order = np.random.default_rng([seed, c["session_id"]]).permutation(len(trials))
        truth = true_oa(c["truth"])
        fitted_err, true_err, n_eval = [], [], 0
        for k in range(folds):
            test = [trials[i] for i in order[k::folds]]
            train = [trials[i] for i in order if i not in set(order[k::folds])]
            res = fit_oa_params(train, n_bootstrap=0)  # only the parameters are used
            fitted_err.append(trajectory_rmse(res.params, test) ** 2 * len(test))
            true_err.append(trajectory_rmse(truth, test) ** 2 * len(test))
            n_eval += len(test)
        rows.append({"unit": c["unit"], "folds": folds, "held_out_trials": n_eval,
                     "rmse_fitted_mm": 1000 * math.sqrt(sum(fitted_err) / n_eval),
                     "rmse_true_mm": 1000 * math.sqrt(sum(true_err) / n_eval)})
    return rows


def db_cases(path: Path) -> list[dict]:
    """:func:`synthetic_cases` of one database file (for bench and scripts)."""
    from station.analysis.load import load_pooled

    return synthetic_cases(load_pooled([Path(path)]))
