"""The dyad analysis of ``station report``: work shares, the opposing force, the roles
table, the previous study's checks (f, g), the people counts, the pair's OA fit and paths.

The formulas are tested on hand-built trials with known forces; the report on a small
simulated dyad database (the built-in ``dyad_obstacle`` with one repeat per condition,
2 pairs), its tables recomputed from the raw samples.
"""

from __future__ import annotations

import csv
import math
import sqlite3
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from station.analysis import checks as chk
from station.analysis.dyad import (ROLE_COLUMNS, opposing_force, trial_roles, work_done,
                                   work_shares)
from station.analysis.report import FIGURES, TABLES, build_report
from station.session.simulate import simulate_command

ROOT = Path(__file__).resolve().parents[1]


# -- the formulas on hand-built trials --------------------------------------------------------

def _trial(n=101, dt=0.01, v=(0.1, 0.0), f1=(3.0, 0.0), f2=(1.0, 0.0)):
    t = np.arange(n) * dt
    return (t, np.tile(f1, (n, 1)), np.tile(f2, (n, 1)), np.tile(v, (n, 1)))


def test_work_is_force_times_displacement():
    t, f1, _, v = _trial(n=101, dt=0.01, v=(0.1, 0.05), f1=(3.0, -2.0))
    # constant F and v for 101 samples of 10 ms: W = F.v * 1.01 s
    assert work_done(t, f1, v) == pytest.approx((3.0 * 0.1 - 2.0 * 0.05) * 1.01, rel=1e-12)
    # uneven sample times: each sample weighs its own step
    t2 = np.array([0.0, 0.1, 0.3, 0.6])
    f = np.array([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [4.0, 0.0]])
    vv = np.ones((4, 2))
    assert work_done(t2, f, vv) == pytest.approx(1 * 0.1 + 2 * 0.2 + 3 * 0.3 + 4 * 0.3)


def test_work_shares_of_known_forces_sum_to_one():
    s1, s2 = work_shares(*_trial(f1=(3.0, 0.0), f2=(1.0, 0.0)))
    assert (s1, s2) == (pytest.approx(0.75), pytest.approx(0.25))
    # a partner pulling back does negative work: the other's share exceeds 1
    s1, s2 = work_shares(*_trial(f1=(5.0, 0.0), f2=(-1.0, 0.0)))
    assert (s1, s2) == (pytest.approx(1.25), pytest.approx(-0.25)) and s1 + s2 == pytest.approx(1)
    # a force across the motion does no work
    s1, s2 = work_shares(*_trial(f1=(2.0, 0.0), f2=(0.0, 7.0)))
    assert (s1, s2) == (pytest.approx(1.0), pytest.approx(0.0))
    # no positive net work (the point did not move, or moved against the net force): no share
    assert work_shares(*_trial(v=(0.0, 0.0))) is None
    assert work_shares(*_trial(f1=(-3.0, 0.0), f2=(1.0, 0.0))) is None


def test_opposing_force_is_the_part_of_the_weaker_force_against_the_stronger():
    f1 = np.array([[3.0, 0.0], [3.0, 0.0], [3.0, 0.0], [2.0, 0.0], [0.0, 0.0], [-1.0, 0.0]])
    f2 = np.array([[-2.0, 0.0], [2.0, 0.0], [0.0, 4.0], [-1.0, 1.0], [0.0, 0.0], [5.0, 0.0]])
    got = opposing_force(f1, f2)
    # opposed on a line: the smaller force (Groten et al.'s interaction force); agreeing or
    # at right angles: 0; at 135 degrees: |F_2| cos 45 = 1; nothing: 0; symmetric in 1, 2
    assert got == pytest.approx([2.0, 0.0, 0.0, 1.0, 0.0, 1.0])
    assert opposing_force(f2, f1) == pytest.approx(got)
    # two equal opposed forces cancel exactly: finite (the weaker force), not a division by 0
    assert opposing_force(np.array([[4.0, 0.0]]), np.array([[-4.0, 0.0]])) == pytest.approx([4.0])
    roles = trial_roles(("s", 1), *_trial(f1=(5.0, 0.0), f2=(-1.0, 0.0)))
    assert roles.opposing_force_n == pytest.approx(1.0)
    assert roles.opposing_fraction == pytest.approx(1.0 / 3.0)  # 1 N of a mean effort of 3 N


# -- the checks on hand-built rows -------------------------------------------------------------

def _roles(*pairs):
    """Rows of dyad_roles.csv from (ip_a, share_a, ip_b) per pair: A's summed work is
    share_a of the pair's (10 + i J for pair i), B's the rest."""
    rows = []
    for i, (ip_a, share_a, ip_b) in enumerate(pairs):
        pair, total = f"A{i}+B{i}", 10.0 + i
        rows += [{"pair": pair, "participant": f"A{i}", "individual_ip_bit_per_s": ip_a,
                  "work_share": share_a, "n_trials": 10,
                  "work_j": None if share_a is None else share_a * total},
                 {"pair": pair, "participant": f"B{i}", "individual_ip_bit_per_s": ip_b,
                  "work_share": None if share_a is None else 1 - share_a, "n_trials": 10,
                  "work_j": None if share_a is None else (1 - share_a) * total}]
    return rows


def test_better_alone_works_more_holds_only_with_a_sign_test_p_below_005():
    # 3 of 3 pairs: the sign test p is 0.125, so not shown (the old rule said "holds")
    three = chk.check_better_alone_works_more(_roles((3.5, 0.7, 3.0), (2.9, 0.4, 3.1),
                                                     (3.0, 0.2, 3.3)))
    assert three.key == "f" and "in 3 of 3 pairs" in three.detail
    assert three.verdict == "not shown (p = 0.125, n = 3; the data point the claimed way)"
    five = _roles((3.5, 0.7, 3.0), (2.9, 0.4, 3.1), (3.0, 0.2, 3.3), (3.4, 0.9, 3.3),
                  (3.0, 0.45, 3.1))
    held = chk.check_better_alone_works_more(five)
    assert held.verdict == "holds" and held.p_value == pytest.approx(1 / 32) and held.n == 5
    # the estimate: the better partners' share of all the summed work
    better = [0.7 * 10, 0.6 * 11, 0.8 * 12, 0.9 * 13, 0.55 * 14]
    assert held.estimate == pytest.approx(sum(better) / sum(range(10, 15)))
    assert held.ci95_low < held.estimate < held.ci95_high
    failed = chk.check_better_alone_works_more(_roles((3.5, 0.3, 3.0), (2.9, 0.4, 3.1),
                                                      (3.0, 0.2, 3.3), (3.0, 0.6, 3.3)))
    assert failed.verdict.startswith("not shown (p = 0.688, n = 4")
    assert "in 2 of 4 pairs" in failed.detail
    one = chk.check_better_alone_works_more(_roles((3.5, 0.7, 3.0)))
    assert one.verdict == "cannot be checked (n = 1 pair; at least 2 needed)"
    none = chk.check_better_alone_works_more([])
    assert none.verdict.startswith("cannot be checked (missing: dyad sessions")
    no_share = chk.check_better_alone_works_more(_roles((3.5, None, 3.0), (3.0, None, 3.1)))
    assert no_share.verdict.startswith("cannot be checked (missing: pairs with an individual IP")
    assert chk.sign_test_p(2, 2) == 0.25 and chk.sign_test_p(0, 5) == 1.0


def test_nearest_obstacle_check_of_the_coupled_set():
    def rows(kind, counts, pairs=1):
        return [{"unit": f"P{i}+Q{i}", "kind": kind, "obstacle_distance_m": o,
                 "collisions": k, "trials": 30}
                for i in range(pairs) for o, k in zip((0.025, 0.075, 0.125), counts)]

    assert chk.check_dyad_nearest(rows("dyad", (9, 4, 2), pairs=5)).verdict == "holds"
    # one pair: no sign test can show it (the old rule said "holds" on 9 / 4 / 2)
    assert chk.check_dyad_nearest(rows("dyad", (9, 4, 2))).verdict == \
        "not shown (p = 0.5, n = 1; the data point the claimed way)"
    # only the dyad block counts: robot blocks with other counts change nothing
    mixed = rows("dyad", (2, 9, 4), pairs=2) + rows("robot_equal", (30, 0, 0), pairs=2)
    g = chk.check_dyad_nearest(mixed)
    assert g.key == "g" and g.verdict.endswith("n = 2; the data point the other way)")
    assert "o = 2.5 cm: 4/60" in g.detail and "pairs" in g.estimate_of
    assert chk.check_dyad_nearest(rows("dyad", (1, 1, 0))).verdict == \
        "cannot be checked (n = 2 collisions; at least 5 needed)"
    assert chk.check_dyad_nearest(rows("robot_equal", (9, 4, 2))).verdict == \
        "cannot be checked (missing: coupled dyad trials)"
    assert chk.check_dyad_nearest(rows("dyad", (9,))).verdict.startswith(
        "cannot be checked (missing: trials at more than one obstacle distance")


# -- the report on simulated pairs --------------------------------------------------------------

@pytest.fixture(scope="module")
def dyad_report(tmp_path_factory):
    folder = tmp_path_factory.mktemp("dyad")
    text = (ROOT / "protocols" / "dyad_obstacle.toml").read_text()
    text = text.replace('name = "dyad_obstacle"', 'name = "dyad_small"')
    # 2 repeats: with 1, one pair of the recalibrated population had 2 successful coupled
    # trials of 9, fewer than the pair fit needs
    text = text.replace("repeats = 10", "repeats = 2")
    assert tomllib.loads(text)["blocks"][1]["repeats"] == 2
    protocol = folder / "dyad_small.toml"
    protocol.write_text(text)
    db = folder / "d.db"
    simulate_command(SimpleNamespace(protocol=str(protocol), participants=4, seed=6, db=db,
                                     resume=False, quiet=True))
    out = folder / "rep"
    results = build_report([db], out, progress=lambda _: None, recovery_folds=0)
    return db, out, results


def _csv(out: Path, name: str) -> list[dict]:
    with (out / TABLES[name]).open(newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _raw_shares(db: Path) -> dict[str, list[tuple[float, float]]]:
    """pair -> per successful coupled trial (W_1, W_2), straight from the samples."""
    conn = sqlite3.connect(db)
    out: dict[str, list] = {}
    for sid, a, b in conn.execute(
            "SELECT s.id, p1.code, p2.code FROM sessions s JOIN participants p1 ON "
            "p1.id = s.participant_id JOIN participants p2 ON p2.id = s.second_participant_id"):
        trials = conn.execute("SELECT t.id FROM trials t JOIN blocks b ON b.id = t.block_id "
                              "WHERE b.session_id = ? AND b.kind = 'dyad' AND "
                              "t.outcome = 'success' ORDER BY t.id", (sid,)).fetchall()
        for (tid,) in trials:
            s = np.array(conn.execute(
                "SELECT t, vx, vy, fhx, fhy, fh2x, fh2y FROM samples WHERE trial_id = ? "
                "AND phase = 'reach' ORDER BY rowid", (tid,)).fetchall())
            dt = np.append(np.diff(s[:, 0]), np.diff(s[:, 0])[-1])
            w1 = float(np.sum((s[:, 3] * s[:, 1] + s[:, 4] * s[:, 2]) * dt))
            w2 = float(np.sum((s[:, 5] * s[:, 1] + s[:, 6] * s[:, 2]) * dt))
            out.setdefault(f"{a}+{b}", []).append((w1, w2))
    conn.close()
    return out


@pytest.mark.slow
def test_dyad_roles_table_recomputed_from_the_samples(dyad_report):
    db, out, _ = dyad_report
    rows = _csv(out, "dyad_roles")
    assert list(rows[0]) == list(ROLE_COLUMNS)
    assert [r["participant"] for r in rows] == [f"SIM-6-00{k}" for k in (1, 2, 3, 4)]
    raw = _raw_shares(db)
    ip = {r["unit"]: float(r["ip_bit_per_s"]) for r in _csv(out, "ip")
          if r["kind"] == "individual"}
    for pair in ("SIM-6-001+SIM-6-002", "SIM-6-003+SIM-6-004"):
        a, b = (r for r in rows if r["pair"] == pair)
        trials = [(w1 / (w1 + w2), w2 / (w1 + w2)) for w1, w2 in raw[pair] if w1 + w2 > 0]
        assert len(trials) > 0 and int(a["n_trials"]) == int(b["n_trials"]) == len(trials)
        assert float(a["work_share"]) == pytest.approx(np.mean([s for s, _ in trials]), abs=1e-9)
        assert float(b["work_share"]) == pytest.approx(np.mean([s for _, s in trials]), abs=1e-9)
        assert float(a["work_share"]) + float(b["work_share"]) == pytest.approx(1.0, abs=1e-9)
        for r in (a, b):
            assert float(r["individual_ip_bit_per_s"]) == pytest.approx(ip[r["participant"]])
            assert float(r["opposing_force_n"]) > 0  # two partners with their own plans


@pytest.mark.slow
def test_dyad_pairs_table_and_checks_follow_the_data(dyad_report):
    db, out, results = dyad_report
    conn = sqlite3.connect(db)
    pairs = {r["pair"]: r for r in _csv(out, "dyad_pairs")}
    assert set(pairs) == {"SIM-6-001+SIM-6-002", "SIM-6-003+SIM-6-004"}
    for pair, row in pairs.items():
        a, b = pair.split("+")
        for who, col in ((a, "collisions_alone_a"), (b, "collisions_alone_b")):
            k, n = conn.execute(
                "SELECT SUM(t.outcome = 'collision'), COUNT(*) FROM trials t JOIN blocks b "
                "ON b.id = t.block_id JOIN participants p ON p.id = b.participant_id WHERE "
                "p.code = ? AND t.outcome != 'aborted'", (who,)).fetchone()
            assert row[col] == f"{k}/{n}" and n >= 9
        k, n = conn.execute(
            "SELECT SUM(t.outcome = 'collision'), COUNT(*) FROM trials t JOIN blocks b ON "
            "b.id = t.block_id JOIN sessions s ON s.id = b.session_id JOIN participants p ON "
            "p.id = s.participant_id WHERE b.kind = 'dyad' AND p.code = ? AND "
            "t.outcome != 'aborted'", (a,)).fetchone()
        assert row["collisions_coupled"] == f"{k}/{n}"
        assert int(row["fit_n_trials"]) >= 3 and 0 < float(row["fit_rmse_mm"]) < 20
    checks = {r["key"]: r for r in _csv(out, "checks")}
    # (f) is decided on the roles table: recomputed here from it
    roles = _csv(out, "dyad_roles")
    by_pair = {}
    for r in roles:
        by_pair.setdefault(r["pair"], []).append(r)
    better = [max(v, key=lambda r: float(r["individual_ip_bit_per_s"])) for v in by_pair.values()]
    k = sum(float(r["summed_work_share"]) > 0.5 for r in better)
    assert f"in {k} of 2 pairs" in checks["f"]["detail"]
    # no sign test over 2 pairs reaches 0.05 (the old rule said "holds" on 2 of 2)
    assert checks["f"]["verdict"].startswith(f"not shown (p = {0.25 if k == 2 else 0.75 if k else 1}")
    assert float(checks["f"]["p_value"]) >= 0.25 and checks["f"]["n"] == "2"
    work = [float(r["work_j"]) for r in better]
    total = [sum(float(r["work_j"]) for r in v) for v in by_pair.values()]
    assert float(checks["f"]["estimate"]) == pytest.approx(sum(work) / sum(total))
    assert float(checks["f"]["ci95_low"]) < float(checks["f"]["estimate"]) < float(
        checks["f"]["ci95_high"])
    # (g) on the dyad block's collisions per obstacle distance
    per_d = dict(conn.execute(
        "SELECT ROUND(target_distance_m / 2, 4), SUM(outcome = 'collision') FROM trials t "
        "JOIN blocks b ON b.id = t.block_id WHERE b.kind = 'dyad' AND outcome != 'aborted' "
        "GROUP BY 1").fetchall())
    total = sum(per_d.values())
    # 2 pairs: never enough for a sign test
    assert checks["g"]["verdict"].startswith("cannot be checked" if total < 5 else "not shown")
    assert all(float(c["p_value"]) < 0.05 for c in checks.values() if c["verdict"] == "holds")
    # the robot's checks have nothing to work on in a dyad study
    assert checks["a"]["verdict"].startswith("cannot be checked")
    assert [c.key for c in results.checks][-2:] == ["f", "g"]
    conn.close()


@pytest.mark.slow
def test_header_counts_people_in_pairs_and_the_dyad_section_is_there(dyad_report):
    _, out, results = dyad_report
    html = (out / "report.html").read_text(encoding="utf-8")
    assert "4 participants in 2 pairs, 2 sessions, " in html
    assert "Human dyads" in html and "set 1 (each person alone) has no obstacles" in html
    assert (out / FIGURES["dyad_paths"]).stat().st_size > 10_000
    # the movement figure: each pair's mean coupled path and the model fitted to that pair
    for p in results.pairs:
        assert p.fit is not None and p.paths
        for dp in p.paths:
            assert set(dp.human) == set(dp.model) == {p.pair}
            lat, _ = dp.mean("human")
            model, _ = dp.mean("model")
            ok = np.isfinite(lat) & np.isfinite(model)
            # the fitted model follows the pair's mean path within a few cm
            assert ok.sum() > 50 and np.nanmax(np.abs(lat[ok] - model[ok])) < 0.03


def test_a_one_person_report_says_participants_without_pairs():
    from station.analysis.html_sections import people_text
    from station.analysis.load import Pooled

    p = Pooled(sources=[], sessions=[
        {"participant": "A", "second_participant": None, "unit": "A"},
        {"participant": "B", "second_participant": None, "unit": "B"}])
    assert people_text(p) == "2 participants"
    p.sessions.append({"participant": "C", "second_participant": "D", "unit": "C+D"})
    assert p.people == ["A", "B", "C", "D"] and p.pairs == ["C+D"]
    assert people_text(p) == "4 participants in 1 pair and 2 one-person sessions"
    assert not math.isnan(chk.sign_test_p(1, 1))
