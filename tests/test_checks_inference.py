"""Each check's p-value and interval against scipy / statsmodels on fixed data, the
intersection-union rule of the "in every" claims, Holm over the checks, and "holds" only
with p < 0.05 (docs/analysis.md)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
import statsmodels.formula.api as smf
from scipy import stats
from statsmodels.stats.multitest import multipletests

from station.analysis import checks as chk

UNITS = ("P1", "P2", "P3", "P4", "P5")
ALONE = (3.0, 3.4, 2.8, 3.1, 3.6)
ROBOT = {"robot_follower": (3.3, 3.5, 3.1, 3.0, 3.9), "robot_equal": (3.6, 3.9, 3.0, 3.5, 4.1),
         "robot_leader": (3.8, 4.0, 3.4, 3.3, 4.5)}


def _ip_rows(column="ip_bit_per_s"):
    rows = [{"unit": u, "kind": "individual", column: v, "n_trials": 40}
            for u, v in zip(UNITS, ALONE)]
    for kind, values in ROBOT.items():
        rows += [{"unit": u, "kind": kind, column: v, "n_trials": 40}
                 for u, v in zip(UNITS, values)]
    return rows


def test_ip_is_the_paired_t_test_of_the_weakest_robot_block_type():
    c = chk.check_ip(_ip_rows())
    tests = {k: stats.ttest_rel(v, ALONE, alternative="greater") for k, v in ROBOT.items()}
    weakest = max(tests, key=lambda k: tests[k].pvalue)
    assert weakest == "robot_follower"
    assert c.p_value == pytest.approx(tests[weakest].pvalue, rel=1e-12)
    ci = stats.ttest_rel(ROBOT[weakest], ALONE).confidence_interval(0.95)
    assert (c.ci95_low, c.ci95_high) == pytest.approx((ci.low, ci.high), rel=1e-12)
    assert c.estimate == pytest.approx(np.mean(np.subtract(ROBOT[weakest], ALONE)))
    assert c.n == 5 and c.verdict == "holds" and c.p_value < 0.05
    assert "robot_follower" in c.estimate_of and c.test.startswith("paired t-test")
    # the same numbers from movement onset under a_mo
    mo = chk.check_ip(_ip_rows("ip_movement_onset_bit_per_s"), "movement_onset")
    assert mo.key == "a_mo" and mo.p_value == pytest.approx(c.p_value, rel=1e-12)


def test_ip_holds_only_when_every_robot_block_type_does():
    rows = _ip_rows()
    for r in rows:
        if r["kind"] == "robot_follower":
            r["ip_bit_per_s"] -= 0.3  # follower: no better than alone
    c = chk.check_ip(rows)
    p = stats.ttest_rel(np.subtract(ROBOT["robot_follower"], 0.3), ALONE,
                        alternative="greater").pvalue
    assert p > 0.05 and c.p_value == pytest.approx(p)
    assert c.status == chk.NOT_SHOWN and c.verdict.startswith(f"not shown (p = {p:.3g}, n = 5;")
    assert "robot_equal - individual" in c.detail and "robot_leader - individual" in c.detail


def test_collisions_are_the_exact_sign_test_over_participants():
    alone = {u: (0, 45) for u in UNITS}
    robot = {"robot_follower": (1, 0, 3, 2, 1), "robot_equal": (2, 1, 0, 4, 2),
             "robot_leader": (3, 2, 5, 6, 1)}
    counts = {(u, "individual"): kn for u, kn in alone.items()}
    for kind, ks in robot.items():
        counts |= {(u, kind): (k, 45) for u, k in zip(UNITS, ks)}
    counts[("P3", "individual")] = (1, 45)  # P3: 0/45 with the equal robot is fewer than alone
    c = chk.check_collisions(counts)
    # follower: 4 up (P2 tied at 0 alone and 0 with the robot, P3 3/45 > 1/45): 4 of 4
    # equal: P1, P2, P4, P5 up, P3 down: 4 of 5
    ps = {"robot_follower": stats.binomtest(4, 4, 0.5, alternative="greater"),
          "robot_equal": stats.binomtest(4, 5, 0.5, alternative="greater"),
          "robot_leader": stats.binomtest(5, 5, 0.5, alternative="greater")}
    weakest = max(ps, key=lambda k: ps[k].pvalue)
    assert weakest == "robot_equal" and c.p_value == pytest.approx(ps[weakest].pvalue)
    ci = stats.binomtest(4, 5).proportion_ci(0.95, method="exact")
    assert (c.estimate, c.ci95_low, c.ci95_high) == pytest.approx((0.8, ci.low, ci.high))
    assert c.n == 5 and c.verdict == "not shown (p = 0.188, n = 5; the data point the claimed way)"


def test_nearest_distance_is_the_sign_test_against_every_other_distance():
    per_unit = {"P1": (5, 1, 0), "P2": (3, 3, 1), "P3": (4, 0, 0), "P4": (2, 1, 2),
                "P5": (6, 2, 1), "P6": (1, 0, 0)}
    rows = [{"unit": u, "kind": k, "obstacle_distance_m": o, "collisions": n, "trials": 15}
            for u, ks in per_unit.items() for o, n in zip((0.025, 0.075, 0.125), ks)
            for k in ("robot_equal",)]
    c = chk.check_nearest(rows)
    # vs 7.5 cm: up P1 P3 P4 P5 P6, tie P2 -> 5 of 5; vs 12.5 cm: up P1 P2 P3 P5 P6, tie P4
    p = stats.binomtest(5, 5, 0.5, alternative="greater").pvalue
    assert c.p_value == pytest.approx(p) and c.verdict == "holds" and c.n == 5
    ci = stats.binomtest(5, 5).proportion_ci(0.95, method="exact")
    assert (c.ci95_low, c.ci95_high) == pytest.approx((ci.low, ci.high))


def _tlx(*forms):
    return [{"rater": r, "kind": k, "weighted": w} for r, k, w in forms]


TLX = _tlx(("A", "individual", 40), ("A", "robot_follower", 62), ("A", "robot_equal", 66),
           ("A", "robot_leader", 60), ("B", "individual", 45), ("B", "robot_follower", 50),
           ("B", "robot_equal", 47), ("B", "robot_leader", 55), ("C", "individual", 70),
           ("C", "robot_follower", 50), ("C", "robot_equal", 46), ("C", "robot_leader", 52),
           ("D", "individual", 60), ("D", "robot_follower", 58), ("D", "robot_equal", 63),
           ("D", "robot_leader", 55))


def test_tlx_split_is_ols_with_a_robot_effect_per_participant_and_holm():
    c = chk.check_tlx_split(TLX)
    df = pd.DataFrame(TLX)
    df["robot"] = (df["kind"] != "individual").astype(float)
    fit = smf.ols("weighted ~ 0 + C(rater) + C(rater):robot", df).fit()
    t = {r: fit.tvalues[f"C(rater)[{r}]:robot"] for r in "ABCD"}
    p_up = multipletests([stats.t.sf(t[r], fit.df_resid) for r in "ABCD"], method="holm")[1]
    p_down = multipletests([stats.t.sf(-t[r], fit.df_resid) for r in "ABCD"], method="holm")[1]
    assert fit.df_resid == 8
    assert c.p_value == pytest.approx(max(p_up.min(), p_down.min()), rel=1e-9)
    assert c.verdict == "holds" and "clearest rise A +22.7" in c.detail
    assert "clearest fall C -20.7" in c.detail
    ci = stats.binomtest(2, 4).proportion_ci(0.95, method="exact")
    assert (c.estimate, c.ci95_low, c.ci95_high) == pytest.approx((0.5, ci.low, ci.high))


def test_tlx_baseline_is_welchs_t_test():
    forms = TLX + _tlx(("E", "individual", 50), ("E", "robot_equal", 58),
                       ("F", "individual", 66), ("F", "robot_equal", 61))
    c = chk.check_tlx_riser_baseline(forms)
    rose, fell = [40, 45, 50], [70, 60, 66]  # B rose (50.7 > 45), D fell (58.7 < 60)
    w = stats.ttest_ind(rose, fell, equal_var=False, alternative="greater")
    ci = stats.ttest_ind(rose, fell, equal_var=False).confidence_interval(0.95)
    assert c.p_value == pytest.approx(w.pvalue, rel=1e-12)
    assert (c.ci95_low, c.ci95_high) == pytest.approx((ci.low, ci.high), rel=1e-12)
    assert c.estimate == pytest.approx(np.mean(rose) - np.mean(fell))
    assert c.verdict.endswith("n = 6; the data point the other way)")


def _roles(better_work, total):
    rows = []
    for i, (w, t) in enumerate(zip(better_work, total)):
        rows += [{"pair": f"A{i}+B{i}", "participant": f"A{i}", "individual_ip_bit_per_s": 3.5,
                  "work_j": w},
                 {"pair": f"A{i}+B{i}", "participant": f"B{i}", "individual_ip_bit_per_s": 3.0,
                  "work_j": t - w}]
    return rows


def test_dyad_share_is_the_ratio_of_summed_work_with_the_ratio_estimators_interval():
    better, total = [6.0, 9.0, 4.0, 11.0, 5.5, 8.0], [10.0, 12.0, 9.0, 14.0, 10.0, 9.0]
    c = chk.check_better_alone_works_more(_roles(better, total))
    x, y = np.array(total), np.array(better)
    r = y.sum() / x.sum()
    # the ratio estimator's model-based variance (Var e_i ~ x_i): s^2 / sum x
    s2 = np.sum((y - r * x) ** 2 / x) / (len(x) - 1)
    half = stats.t.ppf(0.975, len(x) - 1) * math.sqrt(s2 / x.sum())
    assert (c.estimate, c.ci95_low, c.ci95_high) == pytest.approx((r, r - half, r + half))
    k = sum(b / t > 0.5 for b, t in zip(better, total))  # 9/0.. 4/9 is below one half
    assert k == 5 and c.p_value == pytest.approx(
        stats.binomtest(5, 6, 0.5, alternative="greater").pvalue)
    assert c.verdict == "not shown (p = 0.109, n = 6; the data point the claimed way)"


def test_two_pairs_never_hold_and_every_holds_has_p_below_005():
    rng = np.random.default_rng(7)
    two = chk.check_better_alone_works_more(_roles([9.0, 9.5], [10.0, 10.0]))
    assert two.status == chk.NOT_SHOWN and two.p_value == 0.25
    for _ in range(200):
        n = int(rng.integers(2, 9))
        total = rng.uniform(5, 15, n)
        f = chk.check_better_alone_works_more(_roles(total * rng.uniform(0.2, 1.0, n), total))
        rows = [{"unit": f"P{i}", "kind": k, "ip_bit_per_s": float(v), "n_trials": 40}
                for i in range(n) for k, v in zip(
                    ("individual", "robot_follower", "robot_equal", "robot_leader"),
                    3 + rng.normal(0, 0.3, 4) + rng.uniform(0, 0.5) * np.array([0, 1, 1, 1]))]
        for c in (f, chk.check_ip(rows)):
            assert (c.status == chk.HOLDS) == (c.p_value is not None and c.p_value < 0.05)
            assert c.verdict != chk.HOLDS or c.p_value < 0.05


def test_run_checks_adds_holm_over_the_tested_checks():
    inputs = chk.CheckInputs(ip_rows=_ip_rows(), collision_counts={},
                             collisions_by_unit_distance=[], tlx_rows=TLX)
    checks = chk.run_checks(inputs)
    assert [c.key for c in checks] == ["a", "a_mo", "b", "c", "d", "e", "f", "g"]
    tested = [c for c in checks if c.p_value is not None]
    assert [c.key for c in tested] == ["a", "d", "e"]
    holm = multipletests([c.p_value for c in tested], method="holm")[1]
    assert [c.p_holm for c in tested] == pytest.approx(list(holm))
    assert all(c.p_holm is None for c in checks if c.p_value is None)
    assert list(checks[0].row()) == list(chk.CHECK_COLUMNS)
