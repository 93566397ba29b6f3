"""Fit recovery: known parameters + noise -> fitted model as good as the truth."""

import numpy as np
import pytest

from station.errors import FitError
from station.model.fit import FitBounds, ObservedTrial, fit_oa_params, trajectory_rmse
from station.model.geometry import default_conditions, side_passed
from station.model.oa import OAParams, rollout

TRUE = OAParams(a_k=27.0, b_k=7.0, a_d=7.5, l1=0.00012, l2=0.021, c0=3.8, c1=2.0, c2=0.0,
                side=-1, side_bias_m=0.0029, onset_delay_s=0.25)


def synthetic_trials(params, seed, noise_m=0.01, onset=0.25, duration=2.0):
    """45 trials: the OA plan from `onset` plus smooth (50 ms) Gaussian position noise."""
    rng = np.random.default_rng(seed)
    kernel = np.ones(50) / 50
    trials = []
    for _ in range(5):
        for g in default_conditions():
            ts, xs, ys, vxs, vys = rollout(params, g, duration)
            # movement onset as the trial rules measure it: speed reaches 0.05 m/s
            moving = np.hypot(vxs, vys) >= 0.05
            t_on = onset + ts[int(np.argmax(moving))]
            n = len(xs)
            nx = np.convolve(rng.normal(0, noise_m, n + 100), kernel, "same")[50:50 + n]
            ny = np.convolve(rng.normal(0, noise_m, n + 100), kernel, "same")[50:50 + n]
            t = np.concatenate([[0.0], np.array(ts) + onset])
            x = np.concatenate([[xs[0]], np.array(xs) + nx])
            y = np.concatenate([[ys[0]], np.array(ys) + ny])
            trials.append(ObservedTrial(g, True, t, x, y, onset_s=t_on, end_s=onset + duration,
                                        side=side_passed(x, y, g)))
    return trials


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2])
def test_fit_recovers_true_parameters(seed):
    trials = synthetic_trials(TRUE, seed)
    rmse_true = trajectory_rmse(TRUE, trials)
    res = fit_oa_params(trials, n_bootstrap=0)  # the fit alone (the bootstrap: below)
    assert res.rmse_m <= 1.2 * rmse_true
    p = res.params
    assert p.side == TRUE.side and 0.25 < p.onset_delay_s < 0.35
    # K at every ID level, lambda and beta at every obstacle distance of the protocol
    assert p.a_k == pytest.approx(TRUE.a_k, rel=0.15)
    assert p.a_d == pytest.approx(TRUE.a_d, rel=0.15)
    for g in default_conditions():
        ID, o = g.index_of_difficulty, g.obstacle_distance_m
        assert p.stiffness(ID) == pytest.approx(TRUE.stiffness(ID), rel=0.15)
        assert p.damping(ID) == pytest.approx(TRUE.damping(ID), rel=0.15)
        assert p.lam(o) == pytest.approx(TRUE.lam(o), rel=0.15)
        assert p.beta(o) == pytest.approx(TRUE.beta(o), rel=0.15)
    # every reported quantity has a standard error; K(ID) and lambda(o) are pinned down
    est = res.estimates
    assert all(np.isfinite(e.se) and e.se > 0 for e in est.values())
    assert all(est[k].pinned_down for k in est if k.startswith(("K@", "lambda@", "beta@")))
    assert res.fit_seconds < 10.0


@pytest.mark.slow
def test_standard_errors_cover_the_truth_and_flag_what_is_not_pinned_down():
    from station.model.fit import Estimate, quantities

    trials = synthetic_trials(TRUE, 5)
    res = fit_oa_params(trials)
    ids = sorted({round(g.index_of_difficulty, 6) for g in default_conditions()})
    dists = sorted({round(g.obstacle_distance_m, 6) for g in default_conditions()})
    truth = quantities(TRUE, ids, dists)
    inside = [abs(res.estimates[k].value - v) <= 3 * res.estimates[k].se + 1e-12
              for k, v in truth.items() if k.startswith(("K@", "D@", "lambda@", "beta@"))]
    assert sum(inside) >= 0.8 * len(inside), inside
    # c2 is 0 in the truth: a curvature term the data cannot tell from 0
    assert not Estimate(0.001, 0.01).pinned_down and "not pinned down" in Estimate(0.001, 0.01).text()
    assert Estimate(2.0, 0.1).pinned_down


@pytest.mark.slow
def test_trials_on_the_other_side_are_mirrored_not_misfitted():
    from station.model.fit import mirrored

    trials = synthetic_trials(TRUE, 6)
    mixed = [mirrored(t) if i % 4 == 0 else t for i, t in enumerate(trials)]
    assert sum(t.side == -TRUE.side for t in mixed) >= 8
    res = fit_oa_params(mixed, n_bootstrap=0)
    assert res.detail["mirrored_trials"] >= 8 and res.params.side == TRUE.side
    for o in (0.025, 0.075, 0.125):
        assert res.params.lam(o) == pytest.approx(TRUE.lam(o), rel=0.15)


@pytest.mark.slow
def test_fit_from_a_poor_start_still_matches_truth():
    trials = synthetic_trials(TRUE, 3)
    start = OAParams(a_k=15, b_k=30, a_d=4, l2=0.01, c0=2.5, side_bias_m=0.005)
    res = fit_oa_params(trials, initial=start, n_bootstrap=0)
    assert res.rmse_initial_m > 2 * res.rmse_m
    assert res.rmse_m <= 1.2 * trajectory_rmse(TRUE, trials)


def test_fit_needs_trials_and_beta_above_one():
    with pytest.raises(FitError, match="at least 3"):
        fit_oa_params(synthetic_trials(TRUE, 4)[:2])
    with pytest.raises(FitError, match="beta_range"):
        FitBounds(beta_range=(1.0, 5.0))


@pytest.mark.slow
def test_trial_bootstrap_intervals_are_kept_and_agree_with_the_sandwich_on_the_oa_model():
    """On data of the OA model itself (plus smooth noise) the trial bootstrap and the
    sandwich estimate the same spread; every estimate keeps its interval, which is
    value +- 1.96 x PERSON_LEVEL_FACTOR x the bootstrap SD (docs/fit.md)."""
    from station.model.fit import PERSON_LEVEL_FACTOR, Z95

    res = fit_oa_params(synthetic_trials(TRUE, 7), n_bootstrap=24)
    assert res.detail["uncertainty"]["method"] == "trial bootstrap"
    assert res.detail["uncertainty"]["replicates"] == 24
    ratios = []
    for name, e in res.estimates.items():
        stored = res.detail["estimates"][name]
        assert stored["ci95_low"] == pytest.approx(e.value - Z95 * e.se)
        assert stored["ci95_high"] == pytest.approx(e.value + Z95 * e.se)
        assert e.se == pytest.approx(PERSON_LEVEL_FACTOR * e.se_bootstrap)
        assert stored["pinned_down"] == (stored["ci95_high"] - stored["ci95_low"] <= abs(e.value))
        if name.startswith(("K@", "D@", "lambda@", "beta@")):
            ratios.append(e.se_bootstrap / e.se_sandwich)
    # same order of magnitude for every K/D/lambda/beta (24 replicates: SD within ~30 %)
    assert 0.5 < float(np.median(ratios)) < 2.0 and min(ratios) > 0.25, ratios
    # the sandwich alone when asked for no bootstrap
    plain = fit_oa_params(synthetic_trials(TRUE, 7)[:18], n_bootstrap=0)
    assert plain.detail["uncertainty"]["method"] == "cluster-robust sandwich"
    assert all(e.se == e.se_sandwich for e in plain.estimates.values())
