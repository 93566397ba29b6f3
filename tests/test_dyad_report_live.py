"""The report of dyad databases with the NASA-TLX: the one a live station writes (the
controller and loop process of `station serve`, both participants simulated, the
individual set simultaneous) and the one `station simulate` writes.

Each person's individual block expects that person's form only: "What is missing" names
no form that is stored, ``data_quality.csv`` counts the forms against what is expected,
the collisions table has a column for each person alone beside the pair, and the paths
caption counts the individual trials it draws (with an obstacle) and the ones it leaves
out (set 1 has none).
"""

from __future__ import annotations

import csv
import sqlite3
from pathlib import Path
from types import SimpleNamespace

import pytest
from conftest import wait_until

from station.analysis.report import TABLES, build_report, figure_notes
from station.session.commands import Create, SkipBreak, StartBlock
from station.vocabulary import SessionStatus

from test_dyad_live import small_dyad_text

WAIT_S = 120.0


def tlx_dyad_text(name: str = "dyad_live") -> str:
    """The small dyad protocol with a NASA-TLX after each block (pairs once per person)."""
    text = small_dyad_text().replace("duration_s = 2.0\ntlx = false",
                                     "duration_s = 2.0\ntlx = true")
    text = text.replace('[tlx]\nenabled = false\npairwise = "never"',
                        '[tlx]\nenabled = true\npairwise = "once_per_session"')
    assert "tlx = true" in text and "enabled = true" in text
    return text.replace('name = "dyad_live"', f'name = "{name}"')


def _live_dyad_db(live_station) -> Path:
    station = live_station("dyad_live.toml", protocol_text=tlx_dyad_text(), port=None)
    c = station.controller
    c.post(Create(code="LA", second_code="LB", protocol="dyad_live",
                  input_source="simulated", second_input_source="simulated"))
    status = lambda: None if c.view.session is None else c.view.session.status  # noqa: E731
    wait_until(lambda: status() == SessionStatus.CONSENTED, 30, "both consents")
    c.post(StartBlock())
    wait_until(lambda: status() == SessionStatus.BREAK, WAIT_S, "the end of the individual set")
    wait_until(lambda: not c.view.session.tlx_due, 30, "both simulated forms")
    c.post(SkipBreak())
    c.post(StartBlock())
    wait_until(lambda: status() == SessionStatus.COMPLETED, WAIT_S, "the coupled set")
    wait_until(lambda: not c.view.session.tlx_due, 30, "the coupled set's forms")
    c.wait_idle()
    return station.db


def _csv(out: Path, name: str) -> list[dict]:
    with (out / TABLES[name]).open(newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _check_report(db: Path, out: Path) -> None:
    conn = sqlite3.connect(db)
    try:
        # every stored form with its rater and block: each person one per individual
        # block of their own, both the coupled block
        forms = conn.execute(
            "SELECT p.code, b.kind, b.participant_id IS NULL FROM tlx r JOIN "
            "blocks b ON b.id = r.block_id JOIN participants p ON p.id = r.participant_id "
            "ORDER BY b.ordinal, p.code").fetchall()
        codes = [r[0] for r in conn.execute(
            "SELECT p.code FROM sessions s JOIN participants p ON p.id IN "
            "(s.participant_id, s.second_participant_id) ORDER BY p.id")]
        alone = dict(conn.execute(
            "SELECT p.code, SUM(t.outcome = 'success') FROM trials t JOIN blocks b ON "
            "b.id = t.block_id JOIN participants p ON p.id = b.participant_id "
            "GROUP BY p.code").fetchall())
    finally:
        conn.close()
    a, b = codes
    assert sorted(forms) == sorted([(a, "individual", 0), (b, "individual", 0),
                                    (a, "dyad", 1), (b, "dyad", 1)])
    results = build_report([db], out, progress=lambda _: None, recovery_folds=0)
    html = (out / "report.html").read_text(encoding="utf-8")
    assert "no NASA-TLX" not in html
    assert not [n for n in results.notes if "NASA-TLX" in n]
    (q,) = _csv(out, "quality")
    assert (int(q["tlx_forms"]), int(q["tlx_expected"]), q["missing_tlx"]) == (4, 4, "")
    # the collisions table: each person alone, the pair coupled, as dyad_pairs.csv says
    (pair,) = _csv(out, "dyad_pairs")
    layout = {r["block"]: r for r in _csv(out, "collisions")}
    assert layout["individual"][a] == pair["collisions_alone_a"] != "-"
    assert layout["individual"][b] == pair["collisions_alone_b"] != "-"
    assert layout["dyad"][f"{a}+{b}"] == pair["collisions_coupled"] != "-"
    assert layout["individual"][f"{a}+{b}"] == layout["dyad"][a] == "-"
    # the paths caption: the individual trials it draws (none: set 1 has no obstacle) and
    # the successful ones it leaves out, as many as the IP table counts
    ip = {r["unit"]: int(r["n_trials"]) for r in _csv(out, "ip") if r["kind"] == "individual"}
    assert ip == {a: alone[a], b: alone[b]} and sum(ip.values()) > 0
    note = figure_notes(results)["paths"]
    assert (f"0 successful individual trials with an obstacle ({sum(ip.values())} without "
            "an obstacle not drawn)") in note


@pytest.mark.slow
def test_report_of_a_live_dyad_database_counts_each_persons_forms(live_station, tmp_path):
    _check_report(_live_dyad_db(live_station), tmp_path / "rep")


def simulated_dyad_db(tmp_path):
    """`station simulate` of two people (seed 3) on the TLX dyad protocol: the database."""
    from station.session.simulate import simulate_command

    protocol = tmp_path / "dyad_sim.toml"
    protocol.write_text(tlx_dyad_text("dyad_sim"))
    db = tmp_path / "sim.db"
    simulate_command(SimpleNamespace(protocol=str(protocol), participants=2, seed=3, db=db,
                                     resume=False, quiet=True))
    return db


def test_report_of_a_simulated_dyad_database_counts_each_persons_forms(tmp_path):
    _check_report(simulated_dyad_db(tmp_path), tmp_path / "rep")
