"""`station simulate` on hrc_obstacle: 6 sessions, counterbalanced, stored data consistent."""

import math
import sqlite3
from types import SimpleNamespace

import numpy as np
import pytest

from station.model.geometry import TrialGeometry, path_touches_obstacle
from station.session.simulate import simulate_command


def simulate(db, protocol, n, seed, resume=False):
    return simulate_command(SimpleNamespace(protocol=protocol, participants=n, seed=seed,
                                            db=db, resume=resume, quiet=True))


@pytest.fixture(scope="module")
def hrc_db(tmp_path_factory):
    db = tmp_path_factory.mktemp("hrc") / "hrc.db"
    assert simulate(db, "hrc_obstacle", 6, 2024) == 0
    conn = sqlite3.connect(db)
    yield conn
    conn.close()


def test_six_sessions_each_four_blocks_of_45_individual_first(hrc_db):
    sessions = hrc_db.execute("SELECT id, status, block_order, synthetic FROM sessions").fetchall()
    assert len(sessions) == 6
    assert all(s[1] == "completed" and s[3] == 1 for s in sessions)
    for sid, *_ in sessions:
        blocks = hrc_db.execute("SELECT ordinal, kind, id FROM blocks WHERE session_id = ? "
                                "ORDER BY ordinal", (sid,)).fetchall()
        assert [b[0] for b in blocks] == [0, 1, 2, 3] and blocks[0][1] == "individual"
        for _, _, bid in blocks:
            n = hrc_db.execute("SELECT COUNT(*) FROM trials WHERE block_id = ? AND "
                               "repeat_of_ordinal IS NULL", (bid,)).fetchone()[0]
            assert n == 45


def test_the_six_robot_block_orders_are_distinct(hrc_db):
    orders = [tuple(r[0] for r in hrc_db.execute(
        "SELECT kind FROM blocks WHERE session_id = ? AND ordinal > 0 ORDER BY ordinal", (sid,)))
        for (sid,) in hrc_db.execute("SELECT id FROM sessions")]
    assert len(set(orders)) == 6


def test_stored_index_of_difficulty_is_shannon(hrc_db):
    for d, w, idx in hrc_db.execute(
            "SELECT target_distance_m, target_width_m, index_of_difficulty FROM trials"):
        assert idx == pytest.approx(math.log2(d / w + 1), abs=1e-12)


def test_collision_exactly_when_the_stored_path_touches_the_obstacle(hrc_db):
    radius = 0.004  # hrc_obstacle's task.point_radius_m
    trials = hrc_db.execute(
        "SELECT id, outcome, start_x, start_y, target_x, target_y, target_width_m, obstacle_ax, "
        "obstacle_ay, obstacle_bx, obstacle_by FROM trials").fetchall()
    n_coll = 0
    for tid, outcome, *geo in trials:
        g = TrialGeometry(*geo)
        pts = hrc_db.execute("SELECT x, y FROM samples WHERE trial_id = ? AND phase IN "
                             "('reach', 'dwell') ORDER BY rowid", (tid,)).fetchall()
        touches = path_touches_obstacle([p[0] for p in pts], [p[1] for p in pts], g, radius)
        assert touches == (outcome == "collision"), (tid, outcome)
        n_coll += outcome == "collision"
    assert len(trials) >= 6 * 180


def test_ip_higher_in_every_robot_block_than_individual(hrc_db):
    rows = hrc_db.execute(
        "SELECT b.kind, AVG(t.index_of_difficulty / t.movement_time_s) FROM trials t "
        "JOIN blocks b ON b.id = t.block_id WHERE t.outcome = 'success' GROUP BY b.kind").fetchall()
    ip = dict(rows)
    for kind in ("robot_follower", "robot_equal", "robot_leader"):
        assert ip[kind] > ip["individual"], ip


def test_every_session_has_tlx_pairs_fit_and_audit_trail(hrc_db):
    for (sid,) in hrc_db.execute("SELECT id FROM sessions"):
        assert hrc_db.execute("SELECT COUNT(*) FROM tlx WHERE session_id = ?", (sid,)).fetchone()[0] == 4
        assert hrc_db.execute("SELECT COUNT(*) FROM tlx_pairs WHERE session_id = ?", (sid,)).fetchone()[0] == 15
        fit = hrc_db.execute("SELECT rmse_m, accepted FROM fits WHERE session_id = ?", (sid,)).fetchall()
        assert len(fit) == 1 and fit[0][1] == 1 and 0 < fit[0][0] < 0.02
        kinds = [r[0] for r in hrc_db.execute("SELECT kind FROM events WHERE session_id = ?", (sid,))]
        assert kinds[0] == "session_registered" and kinds[-1] == "session_completed"
        assert kinds.count("block_completed") == 4 and "fit_computed" in kinds
        # robot blocks record the fit they used, and their samples carry the partner's plan
        robot = hrc_db.execute("SELECT fit_id FROM blocks WHERE session_id = ? AND ordinal > 0",
                               (sid,)).fetchall()
        assert all(r[0] is not None for r in robot)


def test_tlx_weighted_score_matches_the_pairs(hrc_db):
    scales = ("mental", "physical", "temporal", "performance", "effort", "frustration")
    for (sid,) in hrc_db.execute("SELECT id FROM sessions"):
        w = dict.fromkeys(scales, 0)
        for (chosen,) in hrc_db.execute("SELECT chosen FROM tlx_pairs WHERE session_id = ?", (sid,)):
            w[chosen] += 1
        assert sum(w.values()) == 15
        for row in hrc_db.execute(f"SELECT {', '.join(scales)}, raw_score, weighted_score FROM tlx "
                                  "WHERE session_id = ?", (sid,)):
            r = dict(zip(scales, row[:6]))
            assert row[6] == pytest.approx(np.mean(list(r.values())))
            assert row[7] == pytest.approx(sum(w[s] * r[s] for s in scales) / 15)


def _content(db):
    """Every table's rows minus wall-clock columns (timestamps, fit duration)."""
    conn = sqlite3.connect(db)
    skip = {"started_at", "ended_at", "at", "created_at", "submitted_at", "applied_at",
            "fit_seconds"}
    out = {}
    for (table,) in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table' "
                                 "AND name NOT IN ('meta', 'migrations', 'sqlite_sequence')"):
        cols = [r[1] for r in conn.execute(f"PRAGMA table_info({table})") if r[1] not in skip]
        out[table] = conn.execute(f"SELECT {', '.join(cols)} FROM {table} ORDER BY rowid").fetchall()
    conn.close()
    return out


@pytest.mark.slow
def test_same_seed_same_content(tmp_path):
    a, b = tmp_path / "a.db", tmp_path / "b.db"
    assert simulate(a, "demo", 1, 77) == 0
    assert simulate(b, "demo", 1, 77) == 0
    ca, cb = _content(a), _content(b)
    assert ca["samples"] and ca == cb
    c = tmp_path / "c.db"
    simulate(c, "demo", 1, 78)
    assert _content(c)["samples"] != ca["samples"]


@pytest.mark.slow
def test_simulated_participants_store_their_true_parameters_left_out_of_anonymized_export(
        tmp_path):
    from station.model.participant import draw_population
    from station.store.db import Store
    from station.store.export import export_database

    db = tmp_path / "sim.db"
    assert simulate(db, "demo", 2, 4) == 0
    people = draw_population(2, 4)
    with Store.open(db, readonly=True) as store:
        for k, person in enumerate(people, 1):
            pid = store.participant_by_code(f"SIM-4-{k:03d}").id
            truth = store.synthetic_truth(pid)
            assert truth.params == pytest.approx(person.truth())
            assert truth.generator.startswith("station.model.participant")
    export_database(db, tmp_path / "plain", "csv")
    assert (tmp_path / "plain" / "synthetic_truth.csv").read_text().count("\n") == 3
    export_database(db, tmp_path / "anon", "csv", anonymize=True)
    assert not (tmp_path / "anon" / "synthetic_truth.csv").exists()
    assert "synthetic_truth" not in (tmp_path / "anon" / "data_dictionary.md").read_text()
