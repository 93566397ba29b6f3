"""Unit tests of the report's pure functions: IP, collisions, TLX, regression, paths, checks."""

from __future__ import annotations

import math
from itertools import combinations

import numpy as np
import pytest

from station.analysis import checks as chk
from station.analysis import metrics as m
from station.store.schema import TLX_SCALES


def _trial(unit="P1", kind="individual", outcome="success", idb=3.0, mt=1.0, d=0.15,
           onset=None):
    return {"unit": unit, "kind": kind, "outcome": outcome, "index_of_difficulty": idb,
            "movement_time_s": mt, "target_distance_m": d, "has_obstacle": True,
            "onset_s": onset}


def test_both_mt_definitions_on_the_same_trials():
    t = _trial(idb=3.0, mt=1.5, onset=0.5)
    assert m.reaction_time(t) == 0.5
    assert m.movement_time_from_onset(t) == pytest.approx(1.0)
    assert m.trial_ip(t) == pytest.approx(2.0)
    assert m.trial_ip_movement_onset(t) == pytest.approx(3.0)
    assert m.trial_ip_movement_onset(_trial(onset=None)) is None
    assert m.trial_ip_movement_onset(_trial(mt=0.3, onset=0.4)) is None  # onset after MT
    assert m.trial_ip_movement_onset(_trial(outcome="collision", onset=0.2)) is None
    rows = m.ip_table([_trial("A", idb=2, mt=1, onset=0.5), _trial("A", idb=2, mt=2, onset=1.0),
                       _trial("A", kind="robot_equal", idb=2, mt=1, onset=0.0001)])
    a = {r["kind"]: r for r in rows}
    assert a["individual"]["ip_bit_per_s"] == pytest.approx(1.5)
    assert a["individual"]["ip_movement_onset_bit_per_s"] == pytest.approx(3.0)
    assert a["individual"]["reaction_time_s"] == pytest.approx(0.75)
    s = {r["kind"]: r for r in m.ip_summary(rows)}
    assert s["individual"]["ip_movement_onset_bit_per_s"] == pytest.approx(3.0)
    # a block that wins only through the reaction time: higher IP from target onset, lower
    # from movement onset; the two checks disagree
    alone, robot = (1.0, 1.1, 1.05), (0.9, 1.0, 0.93)
    trials = [_trial(u, idb=2, mt=mt, onset=0.3) for u, mt in zip("ABC", alone)] + \
             [_trial(u, kind="robot_equal", idb=2, mt=mt, onset=0.05)
              for u, mt in zip("ABC", robot)]
    ip_rows = m.ip_table(trials)
    a = chk.check_ip(ip_rows, "target_onset")
    assert a.verdict == "holds" and a.p_value < 0.05
    mo = chk.check_ip(ip_rows, "movement_onset")
    assert mo.verdict.startswith("not shown (p = ") and mo.key == "a_mo"
    assert mo.verdict.endswith("n = 3; the data point the other way)") and mo.estimate < 0
    assert "movement onset" in mo.claim
    reg = {r["kind"]: r for r in m.regressions_by_kind(
        [_trial(idb=i, mt=0.3 + 0.2 * i, onset=0.3) for i in (1, 2, 3)])}
    assert reg["individual"]["slope_s_per_bit"] == pytest.approx(0.2)
    assert reg["individual"]["intercept_s"] == pytest.approx(0.3)
    assert reg["individual"]["intercept_movement_onset_s"] == pytest.approx(0.0, abs=1e-12)


def test_trial_ip_only_for_successes_with_positive_mt():
    assert m.trial_ip(_trial(idb=3.0, mt=1.5)) == pytest.approx(2.0)
    assert m.trial_ip(_trial(outcome="collision")) is None
    assert m.trial_ip(_trial(mt=None)) is None
    assert m.trial_ip(_trial(mt=0.0)) is None


def test_ip_table_means_per_unit_then_spread_over_units():
    trials = [_trial("A", idb=2, mt=1), _trial("A", idb=4, mt=1), _trial("B", idb=3, mt=1),
              _trial("A", kind="robot_equal", idb=6, mt=1), _trial("A", outcome="timeout", mt=None)]
    rows = m.ip_table(trials)
    a = next(r for r in rows if r["unit"] == "A" and r["kind"] == "individual")
    assert (a["ip_bit_per_s"], a["n_trials"]) == (3.0, 2)
    summary = {r["kind"]: r for r in m.ip_summary(rows)}
    assert summary["individual"]["ip_mean_bit_per_s"] == 3.0
    assert summary["individual"]["ip_sd_bit_per_s"] == 0.0
    assert summary["individual"]["n_units"] == 2 and summary["individual"]["n_trials"] == 3
    assert summary["robot_equal"]["n_units"] == 1
    assert math.isnan(summary["robot_equal"]["ip_sd_bit_per_s"])
    assert [r["kind"] for r in m.ip_summary(rows)] == ["individual", "robot_equal"]


def test_collision_counts_leave_out_aborted_and_layout_marks_missing():
    trials = [_trial("A", outcome="collision"), _trial("A"), _trial("A", outcome="aborted"),
              _trial("A", outcome="timeout")]
    counts = m.collision_counts(trials)
    assert counts[("A", "individual")] == (1, 3)
    layout = m.collision_layout(counts, ["A", "B"], ["individual", "robot_leader"])
    assert layout == [{"block": "individual", "A": "1/3", "B": "-"},
                      {"block": "robot_leader", "A": "-", "B": "-"}]


def test_collisions_by_distance_uses_half_the_target_distance():
    trials = [_trial(outcome="collision", d=0.05), _trial(d=0.05), _trial(outcome="collision", d=0.25)]
    rows = m.collisions_by_distance(trials)
    assert [(r["obstacle_distance_m"], r["collisions"], r["trials"]) for r in rows] == [
        (0.025, 1, 2), (0.125, 1, 1)]


def _choices(favourite_order):
    """Pair choices where the scale earlier in ``favourite_order`` always wins."""
    rank = {s: i for i, s in enumerate(favourite_order)}
    return [(a, b, a if rank[a] < rank[b] else b) for a, b in combinations(TLX_SCALES, 2)]


def test_tlx_weights_count_choices_and_reject_incomplete_sets():
    order = ["frustration", "effort", "mental", "temporal", "physical", "performance"]
    w = m.tlx_weights(_choices(order))
    assert [w[s] for s in order] == [5, 4, 3, 2, 1, 0] and sum(w.values()) == 15
    assert m.tlx_weights(_choices(order)[:14]) is None
    assert m.tlx_weights(_choices(order)[:14] + [_choices(order)[0]]) is None
    bad = _choices(order)
    bad[0] = (bad[0][0], bad[0][1], "effort" if "effort" not in bad[0][:2] else "mental")
    assert m.tlx_weights(bad) is None


def test_tlx_scores_follow_the_formulas():
    ratings = dict(zip(TLX_SCALES, (10, 20, 30, 40, 50, 60)))
    weights = dict(zip(TLX_SCALES, (0, 1, 2, 3, 4, 5)))
    assert m.tlx_raw(ratings) == 35.0
    assert m.tlx_weighted(ratings, weights) == pytest.approx(
        (20 + 60 + 120 + 200 + 300) / 15)


def test_tlx_forms_flag_a_stored_score_that_differs():
    order = list(TLX_SCALES)
    pairs = [{"session_key": ("s", 1), "rater": "A", "block_key": ("s", 10), "block_ordinal": 0,
              "scale_a": a, "scale_b": b, "chosen": c} for a, b, c in _choices(order)]
    ratings = dict(zip(TLX_SCALES, (50, 50, 50, 50, 50, 100)))
    w = m.tlx_weights(_choices(order))
    good = m.tlx_weighted(ratings, w)
    base = {"session_key": ("s", 1), "rater": "A", "unit": "A", "kind": "individual",
            "raw_score": m.tlx_raw(ratings), **ratings}
    forms = [dict(base, block_key=("s", 10), block_ordinal=0, weighted_score=good),
             dict(base, block_key=("s", 11), block_ordinal=1, weighted_score=good + 1.0)]
    rows = m.tlx_forms(forms, pairs)
    assert rows[0]["mismatch"] == "" and rows[0]["weighted"] == pytest.approx(good)
    assert "weighted stored" in rows[1]["mismatch"]  # second form reuses the session's pairs


def test_fitts_regression_recovers_a_line_and_degenerates_honestly():
    ids = np.array([1.0, 2.0, 3.0, 4.0])
    r = m.fitts_regression(ids, 0.2 + 0.15 * ids)
    assert (r.slope, r.intercept, r.r2, r.n) == pytest.approx((0.15, 0.2, 1.0, 4))
    flat = m.fitts_regression([2.0, 2.0], [1.0, 1.2])
    assert math.isnan(flat.slope) and flat.n == 2


def test_resample_lateral_reads_first_reach_and_mirrors():
    start, target = (0.0, -0.1), (0.0, 0.1)  # moving +y; left = -x
    s = np.linspace(0, 1, 201)
    xy = np.column_stack((-0.02 * np.sin(np.pi * s), -0.1 + 0.2 * s))  # bulge to the left
    back = np.array([[-0.01, 0.05], [0.03, 0.0]])  # moves back: must be ignored
    grid = np.array([0.0, 0.5, 1.0])
    lat = m.resample_lateral(np.vstack((xy, back)), start, target, grid)
    assert lat == pytest.approx([0.0, 0.02, 0.0], abs=1e-9)
    assert m.resample_lateral(xy, start, target, grid, mirror=True) == pytest.approx(
        [0.0, -0.02, 0.0], abs=1e-9)
    short = m.resample_lateral(xy[:100], start, target, grid)
    assert np.isnan(short[2]) and np.isfinite(short[0])


def test_mean_path_needs_half_the_paths():
    a = np.array([[0.0, 1.0, np.nan], [2.0, 3.0, np.nan], [4.0, 5.0, 6.0]])
    mean, sd, n = m.mean_path(a)
    assert mean[:2] == pytest.approx([2.0, 3.0]) and np.isnan(mean[2])
    assert list(n) == [3, 3, 1] and sd[0] == pytest.approx(2.0)


def _ip_row(unit, kind, ip):
    return {"unit": unit, "kind": kind, "ip_bit_per_s": ip, "n_trials": 10}


def test_check_ip_holds_fails_and_cannot_be_checked():
    rows = [_ip_row("A", "individual", 3.0), _ip_row("B", "individual", 3.2),
            _ip_row("A", "robot_equal", 4.0), _ip_row("B", "robot_equal", 3.1)]
    # the means point the claimed way, but 1 of 2 participants is not higher: not shown
    # (the old rule, "the means point the right way", said "holds" here)
    c = chk.check_ip(rows)
    assert c.verdict.startswith("not shown (p = 0.282, n = 2; the data point the claimed way")
    assert "1 of 2 participants higher" in c.detail
    assert "not in the data: robot_follower, robot_leader" in c.detail
    rows += [_ip_row("C", "individual", 3.1), _ip_row("C", "robot_equal", 3.9)]
    rows[3] = _ip_row("B", "robot_equal", 4.1)
    c = chk.check_ip(rows)
    assert c.verdict == "holds" and c.n == 3 and c.ci95_low > 0
    c = chk.check_ip(rows + [_ip_row(u, "robot_leader", 2.0 + i / 10) for i, u in
                             enumerate("ABC")])
    assert c.verdict.endswith("the data point the other way)")
    assert c.estimate_of.startswith("mean over participants of IP(robot_leader)")
    c = chk.check_ip(rows + [_ip_row("A", "robot_leader", 2.0)])  # one participant only
    assert c.verdict == "cannot be checked (n = 1 participant with the individual block " \
                        "and a compared robot block type; at least 2 needed)"
    c = chk.check_ip(rows[:2])
    assert c.verdict == "cannot be checked (missing: robot blocks with successful trials)"


def test_check_collisions_uses_rates():
    counts = {(u, "individual"): (0, 45) for u in "ABCDE"}
    counts |= {(u, "robot_leader"): (k, 45) for u, k in zip("ABCDE", (1, 2, 1, 3, 1))}
    c = chk.check_collisions(counts)
    assert c.verdict == "holds" and c.p_value == pytest.approx(1 / 32) and c.estimate == 1.0
    # one participant's rise alone is no evidence (the old rule said "holds" on this)
    one_person = {("A", "individual"): (0, 45), ("A", "robot_leader"): (5, 45)}
    assert chk.check_collisions(one_person).verdict == \
        "not shown (p = 0.5, n = 1; the data point the claimed way)"
    counts |= {(u, "robot_follower"): (0, 45) for u in "ABCDE"}
    c = chk.check_collisions(counts)
    assert c.verdict == "not shown (p = 1, n = 0; no difference either way)"
    assert "robot_follower: rate higher than alone for 0, lower for 0, equal for 5" in c.detail
    # rates, not counts: 2/20 with the robot is more than 3/45 alone
    rates = {("A", "individual"): (3, 45), ("A", "robot_equal"): (2, 20)}
    assert "higher than alone for 1" in chk.check_collisions(rates).detail
    # one collision is not enough to call it
    one = {("A", "individual"): (0, 45), ("A", "robot_leader"): (1, 45)}
    assert chk.check_collisions(one).verdict == "cannot be checked (n = 1 collision; at " \
                                               "least 5 needed)"
    assert chk.check_collisions({("A", "robot_leader"): (2, 45)}).verdict.startswith(
        "cannot be checked (missing: individual block trials")


def test_check_nearest_distance():
    def rows(*per_unit):
        return [{"unit": f"P{i}", "kind": "robot_equal", "obstacle_distance_m": o,
                 "collisions": k, "trials": 15}
                for i, ks in enumerate(per_unit) for o, k in zip((0.025, 0.075, 0.125), ks)]

    five = rows(*[(4, 1, 0)] * 5)
    c = chk.check_nearest(five)
    assert c.verdict == "holds" and c.p_value == pytest.approx(1 / 32) and c.n == 5
    assert "the nearest holds 80% of 25 collisions" in c.detail
    # pooled, the nearest has the most (20 of 26), but it rests on one person: not shown
    assert chk.check_nearest(rows((20, 1, 0), (0, 1, 0), (0, 0, 1), (0, 1, 0), (0, 1, 1))
                             ).verdict == ("not shown (p = 0.938, n = 4; the data point the "
                                           "other way)")
    assert chk.check_nearest(rows((1, 0, 0))).verdict.startswith(
        "cannot be checked (n = 1 collision")
    assert "missing: collisions" in chk.check_nearest(rows((0, 0, 0))).verdict


def _form(rater, kind, weighted):
    return {"rater": rater, "kind": kind, "weighted": weighted}


def test_tlx_checks_count_risers_and_compare_their_individual_block():
    forms = [_form("A", "individual", 60), _form("A", "robot_equal", 70),
             _form("A", "robot_leader", 80), _form("B", "individual", 55),
             _form("B", "robot_equal", 65), _form("C", "individual", 40),
             _form("C", "robot_equal", 30), _form("D", "individual", 35),
             _form("D", "robot_leader", 20)]
    d = chk.check_tlx_split(forms)
    assert "rose for 2, fell for 2" in d.detail
    # only A has two robot forms: the spread to test against is 10 points on 1 df
    assert d.verdict.startswith("not shown (p = ") and d.verdict.endswith(
        "n = 4; rose for 2, fell for 2)")
    e = chk.check_tlx_riser_baseline(forms)
    assert "rose group 57.5 (n=2), fell group 37.5 (n=2)" in e.detail
    assert e.verdict == "holds" and e.estimate == pytest.approx(20.0) and e.p_value < 0.05
    swapped = [dict(f, weighted=100 - f["weighted"]) for f in forms]  # risers now fell
    assert chk.check_tlx_riser_baseline(swapped).verdict == "holds"  # mirrored: still holds
    lower = forms[:5] + [_form("C", "individual", 90), forms[6], _form("D", "individual", 95),
                         forms[8]]
    assert chk.check_tlx_riser_baseline(lower).verdict.endswith("the data point the other way)")
    all_rise = [f for f in forms if f["rater"] in "AB"]
    assert chk.check_tlx_split(all_rise).verdict.endswith("n = 2; rose for 2, fell for 0)")
    one_form_each = [f for f in forms if f["rater"] in "BC"]
    assert chk.check_tlx_split(one_form_each).verdict.startswith(
        "cannot be checked (no participant with two or more robot-block forms")
    assert chk.check_tlx_riser_baseline(all_rise).verdict.startswith("cannot be checked (missing")
    assert chk.check_tlx_riser_baseline(forms[:7]).verdict.startswith(
        "cannot be checked (n = 1 participant in the smaller group")
    assert chk.check_tlx_split(forms[:3]).verdict.startswith("cannot be checked (n = 1")
