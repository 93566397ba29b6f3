"""`station report` on simulated databases: tables recomputed from the raw rows, figures,
the self-contained HTML, the directional checks, missing data, pooling and code collisions.

One 4-participant hrc_obstacle database (~40 s to simulate) and three 1-participant demo
databases are built once for the module; every variant is an edited copy.
"""

from __future__ import annotations

import base64
import csv
import hashlib
import sqlite3
from collections import Counter, defaultdict
from pathlib import Path
from types import SimpleNamespace

import matplotlib.image
import numpy as np
import pytest
from scipy import stats

from station.analysis import ParticipantCodeCollision, ReportError, build_report, session_summary
from station.analysis.report import FIGURES, TABLES, report_command
from station.errors import StationError
from station.session.simulate import simulate_command
from station.store.schema import TLX_SCALES

ROBOT = "(SELECT id FROM blocks WHERE kind LIKE 'robot%')"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _simulate(path: Path, protocol: str, n: int, seed: int) -> Path:
    simulate_command(SimpleNamespace(protocol=protocol, participants=n, seed=seed, db=path,
                                     resume=False, quiet=True))
    return path


def _copy(src: Path, dst: Path, *sql: str) -> Path:
    """A consistent copy of ``src`` (SQLite backup API) with ``sql`` applied to it."""
    with sqlite3.connect(src) as a, sqlite3.connect(dst) as b:
        a.backup(b)
        for statement in sql:
            b.execute(statement)
    return dst


def _report(dbs, out: Path, recovery_folds: int = 0, include=()):
    # the held-out recovery study refits every simulated person k times: only where tested
    return build_report([Path(d) for d in dbs], out, progress=lambda _: None,
                        recovery_folds=recovery_folds, include=include), out


def _csv(out: Path, name: str) -> list[dict]:
    with (out / TABLES[name]).open(newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _html(out: Path) -> str:
    return (out / "report.html").read_text(encoding="utf-8")


def _query(db: Path, sql: str, params=()) -> list[tuple]:
    with sqlite3.connect(db) as c:
        return c.execute(sql, params).fetchall()


@pytest.fixture(scope="module")
def hrc(tmp_path_factory) -> Path:
    return _simulate(tmp_path_factory.mktemp("hrc") / "hrc.db", "hrc_obstacle", 4, 1)


@pytest.fixture(scope="module")
def hrc_report(hrc, tmp_path_factory):
    return _report([hrc], tmp_path_factory.mktemp("hrc_report"))


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> dict[str, Path]:
    """``a`` and ``b``: same seed (same codes) on two stations; ``c``: another seed."""
    d = tmp_path_factory.mktemp("demo")
    return {"a": _simulate(d / "a.db", "demo", 1, 1), "b": _simulate(d / "b.db", "demo", 1, 1),
            "c": _simulate(d / "c.db", "demo", 1, 2)}


_BY_CODE_KIND = ("SELECT p.code, b.kind, t.outcome, t.index_of_difficulty, t.movement_time_s, "
                 "t.target_distance_m FROM trials t JOIN blocks b ON b.id = t.block_id "
                 "JOIN sessions s ON s.id = b.session_id JOIN participants p ON p.id = s.participant_id")


# -- the tables equal what the raw rows say ------------------------------------------------

def test_ip_table_equals_id_over_mt_of_the_successes(hrc, hrc_report):
    _, out = hrc_report
    ips = defaultdict(list)
    for code, kind, outcome, idb, mt, _ in _query(hrc, _BY_CODE_KIND):
        if outcome == "success":
            ips[(code, kind)].append(idb / mt)
    rows = _csv(out, "ip")
    assert len(rows) == len(ips) == 16
    for r in rows:
        expected = ips[(r["unit"], r["kind"])]
        assert float(r["ip_bit_per_s"]) == pytest.approx(np.mean(expected), rel=1e-12)
        assert int(r["n_trials"]) == len(expected)
    ips_mo = defaultdict(list)
    for code, kind, outcome, idb, mt, onset in _query(
            hrc, _BY_CODE_KIND.replace("t.target_distance_m", "t.onset_s")):
        if outcome == "success":
            ips_mo[(code, kind)].append(idb / (mt - onset))
    for r in rows:
        assert float(r["ip_movement_onset_bit_per_s"]) == pytest.approx(
            np.mean(ips_mo[(r["unit"], r["kind"])]), rel=1e-12)
    for s in _csv(out, "ip_summary"):
        per_unit = [np.mean(v) for (code, kind), v in ips.items() if kind == s["kind"]]
        per_unit_mo = [np.mean(v) for (code, kind), v in ips_mo.items() if kind == s["kind"]]
        assert float(s["ip_movement_onset_bit_per_s"]) == pytest.approx(np.mean(per_unit_mo),
                                                                       rel=1e-12)
        assert float(s["ip_mean_bit_per_s"]) == pytest.approx(np.mean(per_unit), rel=1e-12)
        assert float(s["ip_sd_bit_per_s"]) == pytest.approx(np.std(per_unit, ddof=1), rel=1e-9)
        assert int(s["n_units"]) == len(per_unit) == 4


def test_collision_table_equals_the_trial_outcomes(hrc, hrc_report):
    _, out = hrc_report
    k, n = Counter(), Counter()
    by_distance = Counter()
    for code, kind, outcome, _, _, dist in _query(hrc, _BY_CODE_KIND):
        if outcome != "aborted":
            n[(code, kind)] += 1
            k[(code, kind)] += outcome == "collision"
            by_distance[(kind, round(dist / 2, 6))] += outcome == "collision"
    rows = _csv(out, "collisions")
    assert [r["block"] for r in rows] == ["individual", "robot_follower", "robot_equal",
                                         "robot_leader"]
    for r in rows:
        for code in (c for c in r if c != "block"):
            assert r[code] == f"{k[(code, r['block'])]}/{n[(code, r['block'])]}"
    for r in _csv(out, "collisions_by_distance"):
        assert int(r["collisions"]) == by_distance[(r["kind"], float(r["obstacle_distance_m"]))]


def test_tlx_weighted_equals_sum_of_weights_times_ratings(hrc, hrc_report):
    _, out = hrc_report
    pairs = defaultdict(Counter)
    for session_id, chosen in _query(hrc, "SELECT session_id, chosen FROM tlx_pairs"):
        pairs[session_id][chosen] += 1
    cols = ", ".join(TLX_SCALES)
    forms = {}
    for row in _query(hrc, f"SELECT p.code, b.kind, t.session_id, {cols}, t.weighted_score "
                           "FROM tlx t JOIN blocks b ON b.id = t.block_id "
                           "JOIN participants p ON p.id = t.participant_id"):
        code, kind, sid, *ratings, stored = row
        w = pairs[sid]
        assert sum(w.values()) == 15
        forms[(code, kind)] = (sum(w[s] * r for s, r in zip(TLX_SCALES, ratings)) / 15, stored,
                               np.mean(ratings))
    rows = _csv(out, "tlx")
    assert len(rows) == len(forms) == 16
    for r in rows:
        weighted, stored, raw = forms[(r["rater"], r["kind"])]
        assert float(r["weighted"]) == pytest.approx(weighted, abs=1e-9)
        assert float(r["weighted_stored"]) == pytest.approx(stored, abs=1e-9)
        assert float(r["raw"]) == pytest.approx(raw, abs=1e-9)
        assert r["mismatch"] == ""


def test_tlx_mismatch_is_flagged(hrc, tmp_path):
    db = _copy(hrc, tmp_path / "bad_tlx.db",
               "UPDATE tlx SET weighted_score = weighted_score + 2 WHERE id = 1")
    results, out = _report([db], tmp_path / "out")
    bad = [r for r in _csv(out, "tlx") if r["mismatch"]]
    assert len(bad) == 1 and "weighted stored" in bad[0]["mismatch"]
    assert "1 of 16 forms differ" in _html(out)


def test_fitts_regression_per_block_type(hrc, hrc_report):
    _, out = hrc_report
    pts = defaultdict(list)
    for _, kind, outcome, idb, mt, _ in _query(hrc, _BY_CODE_KIND):
        if outcome == "success":
            pts[kind].append((idb, mt))
    for r in _csv(out, "regression"):
        x, y = np.array(pts[r["kind"]]).T
        fit = stats.linregress(x, y)
        assert float(r["slope_s_per_bit"]) == pytest.approx(fit.slope, rel=1e-9)
        assert float(r["intercept_s"]) == pytest.approx(fit.intercept, rel=1e-9)
        assert float(r["r2"]) == pytest.approx(fit.rvalue ** 2, rel=1e-9)
        assert int(r["n_trials"]) == len(x)


# -- figures and HTML ------------------------------------------------------------------------

def _assert_png(path: Path) -> None:
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, path.name
    assert len(data) > 10_000, path.name
    img = matplotlib.image.imread(path)
    assert img.shape[0] > 300 and img.shape[1] > 400, path.name
    assert float(img[..., :3].var()) > 1e-3, f"{path.name} looks blank"


def test_figures_are_nonblank_pngs_embedded_in_a_self_contained_html(hrc_report):
    _, out = hrc_report
    html = _html(out)
    for name in FIGURES.values():
        _assert_png(out / name)
        assert base64.b64encode((out / name).read_bytes()).decode() in html, name
    assert 'src="http' not in html and "<link" not in html and "<script" not in html
    for name in TABLES.values():
        assert (out / name).stat().st_size > 0


def test_synthetic_data_is_marked_in_html_and_figures(hrc, hrc_report, tmp_path):
    results, out = hrc_report
    assert results.synthetic_label == "SYNTHETIC DATA (simulated participants)"
    assert "SYNTHETIC DATA" in _html(out)
    real = _copy(hrc, tmp_path / "real.db", "UPDATE participants SET synthetic = 0",
                 "UPDATE sessions SET synthetic = 0")
    results2, out2 = _report([real], tmp_path / "out")
    assert results2.synthetic_label == "" and "SYNTHETIC" not in _html(out2)
    # same data, the watermark is the only difference
    assert (out / FIGURES["ip"]).read_bytes() != (out2 / FIGURES["ip"]).read_bytes()
    assert _csv(out, "ip") == _csv(out2, "ip")


def test_figure_footers_name_the_data(hrc_report):
    results, _ = hrc_report
    from station.analysis.report import figure_notes

    notes = figure_notes(results)
    assert set(notes) == set(FIGURES)
    assert all("4 participants, 4 sessions from 1 database" in v for v in notes.values())
    n_ip = sum(r["n_trials"] for r in results.ip_rows)
    assert f"{n_ip} successful trials with MT (of 720 trials)" in notes["ip"]
    assert f"{sum(p.n_trials for p in results.paths)} successful individual trials" in notes["paths"]


# -- directional checks ------------------------------------------------------------------------

def _verdicts(out: Path) -> dict[str, str]:
    return {r["key"]: r["verdict"] for r in _csv(out, "checks")}


def test_ip_check_holds_and_fails_when_robot_movement_times_are_tripled(hrc, hrc_report, tmp_path):
    _, out = hrc_report
    assert _verdicts(out)["a"] == "holds"
    assert ("IP (MT from target onset, reaction time included) is higher with a robot "
            "partner than alone, in every robot block type: "
            '<span class="holds">holds') in _html(out)
    slow = _copy(hrc, tmp_path / "slow.db",
                 f"UPDATE trials SET movement_time_s = movement_time_s * 3 WHERE block_id IN {ROBOT}")
    _, out2 = _report([slow], tmp_path / "out")
    assert _verdicts(out2)["a"].startswith("not shown (p = 1, n = 4; the data point the other way")
    assert "not shown (p = 1, n = 4" in _html(out2)


def test_a_4_person_cohort_s_verdicts_carry_p_values_and_intervals(hrc, hrc_report):
    results, out = hrc_report
    rows = {r["key"]: r for r in _csv(out, "checks")}
    assert list(rows) == ["a", "a_mo", "b", "c", "d", "e", "f", "g"]
    assert list(_csv(out, "checks")[0]) == ["key", "claim", "verdict", "estimate", "ci95_low",
                                            "ci95_high", "p_value", "test", "n", "estimate_of",
                                            "p_holm", "detail"]
    html = _html(out)
    for key in ("a", "a_mo", "b", "c"):  # tested on every 4-person hrc cohort
        r = rows[key]
        assert 0 <= float(r["p_value"]) <= 1 and r["test"] and int(r["n"]) >= 1
        assert float(r["p_holm"]) >= float(r["p_value"])
        if r["verdict"] == "holds":
            assert float(r["p_value"]) < 0.05
        else:
            assert r["verdict"].startswith(f"not shown (p = {float(r['p_value']):.3g}, "
                                           f"n = {r['n']}; ")
    # (a): the paired t-test of the per-participant means, recomputed here
    ip = {(r["unit"], r["kind"]): float(r["ip_bit_per_s"]) for r in _csv(out, "ip")}
    units = sorted({u for u, _ in ip})
    ps = {}
    for kind in ("robot_follower", "robot_equal", "robot_leader"):
        t = stats.ttest_rel([ip[(u, kind)] for u in units], [ip[(u, "individual")] for u in units])
        ps[kind] = (stats.ttest_rel([ip[(u, kind)] for u in units],
                                    [ip[(u, "individual")] for u in units],
                                    alternative="greater").pvalue, t.confidence_interval())
    p, ci = max(ps.values(), key=lambda v: v[0])
    assert float(rows["a"]["p_value"]) == pytest.approx(p, rel=1e-9)
    assert (float(rows["a"]["ci95_low"]), float(rows["a"]["ci95_high"])) == pytest.approx(
        (ci.low, ci.high), rel=1e-9)
    # the HTML shows the estimate with its interval
    assert f"{float(rows['a']['estimate']):.3g} (95 % CI {float(rows['a']['ci95_low']):.3g} to " \
           f"{float(rows['a']['ci95_high']):.3g}); one-sided p = " in html
    assert all(float(c.p_value) < 0.05 for c in results.checks if c.verdict == "holds")


@pytest.mark.slow
def test_collision_checks_follow_the_altered_outcomes(hrc, tmp_path):
    robot_near = _copy(hrc, tmp_path / "near.db",
                       "UPDATE trials SET outcome = 'collision', movement_time_s = NULL "
                       f"WHERE block_id IN {ROBOT} AND target_distance_m < 0.06 AND ordinal % 3 = 0")
    _, out = _report([robot_near], tmp_path / "out_near")
    v = _verdicts(out)
    # all 4 participants point the claimed way, but no sign test over 4 reaches 0.05 (the
    # old rule said "holds" here)
    assert v["b"] == "not shown (p = 0.0625, n = 4; the data point the claimed way)"
    assert v["c"] == "not shown (p = 0.0625, n = 4; the data point the claimed way)"
    alone_far = _copy(hrc, tmp_path / "far.db",
                      "UPDATE trials SET outcome = 'success' WHERE outcome = 'collision'",
                      "UPDATE trials SET outcome = 'collision', movement_time_s = NULL "
                      "WHERE block_id IN (SELECT id FROM blocks WHERE kind = 'individual') "
                      "AND target_distance_m > 0.2 AND ordinal % 4 = 0")
    _, out2 = _report([alone_far], tmp_path / "out_far")
    v = _verdicts(out2)
    assert v["b"].endswith("the data point the other way)")
    # vs 7.5 cm nobody differs (p = 1, n = 0); vs 12.5 cm all 4 collide more there
    assert v["c"] == "not shown (p = 1, n = 4; the data point the other way)"


# -- missing data ------------------------------------------------------------------------------

@pytest.mark.slow
def test_unfinished_session_and_missing_tlx_are_reported(hrc, tmp_path):
    last = "(SELECT id FROM blocks WHERE session_id = 2 AND ordinal = 3)"
    second = "(SELECT id FROM blocks WHERE session_id = 3 AND ordinal = 1)"
    db = _copy(hrc, tmp_path / "unfinished.db",
               "UPDATE sessions SET status = 'running', ended_at = NULL WHERE id = 2",
               f"UPDATE blocks SET status = 'running', ended_at = NULL WHERE id = {last}",
               f"DELETE FROM samples WHERE trial_id IN (SELECT id FROM trials WHERE block_id = "
               f"{last} AND ordinal >= 20)",
               f"DELETE FROM trials WHERE block_id = {last} AND ordinal >= 20",
               f"DELETE FROM tlx WHERE block_id IN ({last}, {second})")
    kind_last = _query(db, f"SELECT kind FROM blocks WHERE id = {last}")[0][0]
    kind_second = _query(db, f"SELECT kind FROM blocks WHERE id = {second}")[0][0]
    n_left = _query(db, "SELECT count(*) FROM trials t JOIN blocks b ON b.id = t.block_id "
                        "WHERE b.session_id = 2")[0][0]
    # by default the unfinished session is left out, and the report says so
    _, left = _report([db], tmp_path / "default")
    with (left / "sessions_left_out.csv").open(newline="", encoding="utf-8") as fh:
        assert [(r["unit"], r["why"]) for r in csv.DictReader(fh)] == [("SIM-1-002", "unfinished")]
    assert "Sessions left out" in _html(left)
    results, out = _report([db], tmp_path / "out", include=("unfinished",))
    html = _html(out)
    assert "SIM-1-002 (session 2" in html and "session is &#x27;running&#x27;, not completed" in html
    assert f"blocks not completed: {kind_last} (running)" in html
    assert n_left == 155 and "155 of 180 planned trials recorded" in html
    assert f"SIM-1-003 (session 3, station" in html and f"no NASA-TLX for {kind_second}" in html
    quality = {r["unit"]: r for r in _csv(out, "quality")}
    assert quality["SIM-1-002"]["status"] == "running" and quality["SIM-1-002"]["trials"] == "155"
    assert quality["SIM-1-003"]["missing_tlx"] == kind_second
    table = {r["block"]: r for r in _csv(out, "collisions")}
    assert table[kind_last]["SIM-1-002"].endswith("/20")
    assert len(_csv(out, "tlx")) == 14
    for name in FIGURES.values():
        _assert_png(out / name)


def test_a_single_block_gives_a_report_that_says_what_is_missing(demos, tmp_path):
    later = "(SELECT id FROM blocks WHERE ordinal >= 1)"
    db = _copy(demos["a"], tmp_path / "one_block.db",
               f"DELETE FROM samples WHERE trial_id IN (SELECT id FROM trials WHERE block_id IN {later})",
               f"DELETE FROM trials WHERE block_id IN {later}",
               f"DELETE FROM tlx WHERE block_id IN {later}",
               "UPDATE blocks SET fit_id = NULL",
               "DELETE FROM blocks WHERE ordinal >= 1")
    results, out = _report([db], tmp_path / "out")
    v = _verdicts(out)
    assert v["a"] == "cannot be checked (missing: robot blocks with successful trials)"
    assert v["b"] == "cannot be checked (missing: robot block trials)"
    html = _html(out)
    assert ("block kinds in the protocols but without any trial in the data: robot_follower, "
            "robot_equal, robot_leader") in html
    assert "cannot be checked (missing: robot blocks with successful trials)" in html
    assert [r["kind"] for r in _csv(out, "ip_summary")] == ["individual"]
    for name in FIGURES.values():
        _assert_png(out / name)


def test_empty_database_still_reports(tmp_path):
    from station.store.db import Store

    Store.open(tmp_path / "empty.db").close()
    results, out = _report([tmp_path / "empty.db"], tmp_path / "out")
    assert "the databases hold no session" in _html(out)
    verdicts = _verdicts(out)
    assert len(verdicts) == 8 and all(v.startswith("cannot be checked (missing: ")
                                      for v in verdicts.values())
    for name in FIGURES.values():
        assert (out / name).read_bytes()[:8] == PNG_SIGNATURE


# -- pooling -----------------------------------------------------------------------------------

def test_codes_colliding_across_stations_are_an_error_naming_them(demos, tmp_path):
    with pytest.raises(ParticipantCodeCollision) as err:
        _report([demos["a"], demos["b"]], tmp_path / "out")
    message = str(err.value)
    assert "SIM-1-001" in message and "\n" not in message
    assert str(demos["a"]) in message and str(demos["b"]) in message
    assert isinstance(err.value, StationError)


def test_same_station_twice_is_pooled_once(demos, tmp_path):
    single, out1 = _report([demos["a"]], tmp_path / "one")
    twice, out2 = _report([demos["a"], demos["a"]], tmp_path / "two")
    assert len(twice.pooled.sessions) == len(single.pooled.sessions) == 1
    assert len(twice.pooled.trials) == len(single.pooled.trials)
    assert _csv(out1, "ip") == _csv(out2, "ip")
    assert _csv(out1, "collisions") == _csv(out2, "collisions")
    backup = _copy(demos["a"], tmp_path / "backup.db")  # same station_id, another file
    pooled, _ = _report([demos["a"], backup], tmp_path / "three")
    assert len(pooled.pooled.sessions) == 1
    assert [(s.sessions, s.duplicates) for s in pooled.pooled.sources] == [(1, 0), (0, 1)]


def test_two_stations_with_distinct_codes_are_pooled(demos, tmp_path):
    results, out = _report([demos["a"], demos["c"]], tmp_path / "out")
    assert results.pooled.units == ["SIM-1-001", "SIM-2-001"]
    assert len({s["station_id"] for s in results.pooled.sessions}) == 2
    assert set(_csv(out, "collisions")[0]) == {"block", "SIM-1-001", "SIM-2-001"}


def test_databases_are_not_modified(demos, tmp_path):
    digest = hashlib.sha256(demos["c"].read_bytes()).hexdigest()
    _report([demos["c"]], tmp_path / "out")
    assert hashlib.sha256(demos["c"].read_bytes()).hexdigest() == digest


def test_user_errors_are_station_errors(demos, tmp_path):
    with pytest.raises(StationError, match="does not exist"):
        report_command([tmp_path / "nope.db"], tmp_path / "out", quiet=True)
    (tmp_path / "file").write_text("x")
    with pytest.raises(ReportError, match="not a directory"):
        report_command([demos["c"]], tmp_path / "file", quiet=True)
    with pytest.raises(ReportError, match="no database"):
        report_command([], tmp_path / "out", quiet=True)
    not_db = tmp_path / "notes.txt"
    not_db.write_text("hello")
    with pytest.raises(StationError, match="not a station database"):
        report_command([not_db], tmp_path / "out", quiet=True)


def test_report_command_prints_the_html_path(demos, tmp_path, capsys):
    assert report_command([demos["c"]], tmp_path / "out") == 0
    captured = capsys.readouterr()
    assert captured.out.strip() == str(tmp_path / "out" / "report.html")
    assert "report: loading 1 database(s)" in captured.err


# -- operator console summary ------------------------------------------------------------------

def test_session_summary_per_block(hrc):
    summary = session_summary(hrc, 1)
    assert summary["unit"] == "SIM-1-001" and summary["synthetic"] is True
    rows = _query(hrc, "SELECT b.ordinal, t.outcome, t.index_of_difficulty, t.movement_time_s, "
                       "t.onset_s FROM trials t JOIN blocks b ON b.id = t.block_id "
                       "WHERE b.session_id = 1")
    for block in summary["blocks"]:
        o = block["ordinal"]
        mine = [r for r in rows if r[0] == o]
        ips = [r[2] / r[3] for r in mine if r[1] == "success"]
        assert summary["ip_by_block"][o]["ip_bit_per_s"] == pytest.approx(np.mean(ips), rel=1e-12)
        ips_mo = [r[2] / (r[3] - r[4]) for r in mine if r[1] == "success"]
        assert summary["ip_by_block"][o]["ip_movement_onset_bit_per_s"] == pytest.approx(
            np.mean(ips_mo), rel=1e-12)
        assert summary["ip_by_block"][o]["reaction_time_s"] == pytest.approx(
            np.mean([r[4] for r in mine if r[1] == "success"]), rel=1e-12)
        k = sum(r[1] == "collision" for r in mine)
        assert summary["collisions_by_block"][o]["text"] == f"{k}/{len(mine)}"
        stored = _query(hrc, "SELECT weighted_score FROM tlx WHERE block_id = "
                             "(SELECT id FROM blocks WHERE session_id = 1 AND ordinal = ?)", (o,))
        assert summary["tlx_by_block"][o]["weighted"] == pytest.approx(stored[0][0], abs=1e-9)
    with pytest.raises(ReportError, match="no session with id 99"):
        session_summary(hrc, 99)


@pytest.mark.slow
def test_recovery_section_compares_the_fit_with_the_stored_truth(hrc, tmp_path):
    results, out = _report([hrc], tmp_path / "out", recovery_folds=2)
    rows = _csv(out, "recovery")
    units = {r["unit"] for r in rows}
    assert len(units) == 4
    k_rows = [r for r in rows if r["quantity"].startswith("K@")]
    # measured on these 4 people (docs/fit.md): K within 1.4 %, lambda within 9.1 %
    assert all(abs(float(r["relative_error_pct"])) < 5.0 for r in k_rows)
    lam = [r for r in rows if r["quantity"].startswith("lambda@")]
    assert all(abs(float(r["relative_error_pct"])) < 15.0 for r in lam)
    held = _csv(out, "held_out")
    assert len(held) == 4
    for r in held:  # the refitted model predicts held-out trials about as well as the truth
        assert 0.5 < float(r["rmse_fitted_mm"]) / float(r["rmse_true_mm"]) < 1.5
    assert "7. Parameter recovery (synthetic data)" in _html(out)
    fits = _csv(out, "fits")
    assert all(r["not_pinned_down"] not in ("", "-") for r in fits)
    real = _copy(hrc, tmp_path / "real.db", "DELETE FROM synthetic_truth")
    results2, out2 = _report([real], tmp_path / "out2", recovery_folds=2)
    assert results2.recovery == [] and "Parameter recovery" not in _html(out2)


def test_each_robot_block_names_the_fit_that_drove_it(hrc, hrc_report):
    import json

    _, out = hrc_report
    rows = _csv(out, "robot_models")
    fits = {r["fit_id"]: r for r in _csv(out, "fits")}
    stored = dict(_query(hrc, "SELECT id, params FROM fits"))
    assert len(rows) == 12  # 4 participants x 3 robot blocks
    kinds = defaultdict(list)
    for r in rows:
        assert r["driven_by"] == "participant's own fit" and r["model_sha256"] == ""
        assert json.loads(r["robot_params"]) == json.loads(stored[int(r["fit_id"])])
        assert r["robot_side"] == r["participant_side"] == str(json.loads(
            stored[int(r["fit_id"])])["side"])
        k, n = _query(hrc, "SELECT SUM(t.outcome = 'collision'), COUNT(*) FROM trials t JOIN "
                           "blocks b ON b.id = t.block_id WHERE b.session_id = ? AND "
                           "b.ordinal = ? AND t.outcome != 'aborted'",
                      (int(r["session_id"]), int(r["block_ordinal"])))[0]
        assert r["collisions"] == f"{k}/{n}"
        kinds[r["fit_id"]].append(r["kind"])
    for fit_id, ks in kinds.items():
        assert fits[fit_id]["drove_robot_blocks"] == ", ".join(ks)
    assert "What drove the robot in each robot block" in _html(out)
