"""The session engine's rules, driven directly (no UI)."""

import dataclasses
import hashlib
import subprocess
import sys

import pytest

from station.cli import main
from station.errors import SessionError, StationError
from station.model.participant import draw_population
from station.protocol.load import load_protocol
from station.session.engine import SessionEngine
from station.session.simulate import run_session
from station.store.db import Store
from store_fixtures import raw_connection


@pytest.fixture
def store(tmp_path):
    s = Store.open(tmp_path / "s.db")
    yield s
    s.close()


def test_declining_consent_ends_the_session_without_task_data(store):
    traits = dataclasses.replace(draw_population(1, 1)[0], consents=False)
    e = SessionEngine.create(store, load_protocol("demo"), "P-decline", 5, synthetic=True)
    run_session(e, traits)
    assert e.status == "declined"
    assert store.count("trials") == 0 and store.count("samples") == 0 and store.count("tlx") == 0
    consent = raw_connection(store).execute("SELECT agreed, consent_version FROM consents").fetchall()
    assert consent == [(0, load_protocol("demo").protocol.consent.version)]
    with pytest.raises(SessionError):
        e.start_block()


def test_rules_of_the_state_machine(store):
    e = SessionEngine.create(store, load_protocol("demo"), "P-rules", 6)
    with pytest.raises(SessionError, match="registered"):
        e.start_block()  # no consent yet
    e.consent(True)
    block = e.start_block()
    assert block.kind == "individual" and e.status == "running"
    with pytest.raises(SessionError, match="still has trials"):
        e.finish_block()
    with pytest.raises(SessionError, match="running"):
        e.submit_tlx({})


def test_tlx_bad_input_is_rejected_and_nothing_is_stored(store):
    traits = draw_population(1, 2)[0]
    e = SessionEngine.create(store, load_protocol("demo"), "P-tlx", 7, synthetic=True)
    e.consent(True)
    block = e.start_block()
    from station.loop.core import StationCore
    from station.model.participant import SimulatedParticipant
    from station.model.plant import PointMass

    for planned in e.pending_trials(block):
        setup = e.trial_setup(planned)
        plant = PointMass(2.0, 8.0)
        plant.place(setup.geom.start_x, setup.geom.start_y)
        core = StationCore(plant, 1e-3, [SimulatedParticipant(traits, seed=planned.ordinal)])
        core.arm(setup)
        while (d := core.step()) is None:
            pass
        e.record_trial(planned, d, store.now())
    e.finish_block()
    assert e.status == "break"
    good = dict(mental=50, physical=20, temporal=35, performance=10, effort=40, frustration=5)
    with pytest.raises(StationError):
        e.submit_tlx({**good, "mental": None}, [])  # an unmoved slider
    with pytest.raises(StationError):
        e.submit_tlx({**good, "effort": 42})  # not a step of 5
    with pytest.raises(StationError):
        e.submit_tlx(good, None)  # the pairs are due in the first break
    assert store.count("tlx") == 0 and store.count("tlx_pairs") == 0
    with pytest.raises(SessionError, match="TLX"):
        e.start_block()
    from station.tlx import ALL_PAIRS

    # the pairs as the participant form sends them (mappings); stored in presentation order
    pairs = [{"scale_a": a, "scale_b": b, "chosen": b} for a, b in reversed(ALL_PAIRS)]
    scores = e.submit_tlx(good, pairs)
    assert scores["raw_score"] == pytest.approx(160 / 6)
    assert store.count("tlx") == 1 and store.count("tlx_pairs") == 15
    stored = store.tlx_pairs_of(e.session_id)
    assert [(r.scale_a, r.scale_b, r.chosen) for r in stored] == \
        [(p["scale_a"], p["scale_b"], p["chosen"]) for p in pairs]
    from station.tlx import score, weights

    w = weights([(p["scale_a"], p["scale_b"], p["chosen"]) for p in pairs])
    assert scores["weighted_score"] == pytest.approx(score(good, w).weighted_score)
    assert e.needs_fit()
    fit_id, res = e.fit()
    with pytest.raises(SessionError, match="fit"):
        e.start_block()  # not accepted yet
    e.accept_fit(fit_id)
    assert e.start_block().fit_id == fit_id


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize("text,key", [
    ("name = 'x'\nbogus = 1\n", "bogus"),
    ("[task]\nwidths_m = [0.01, -0.02, 0.03]\n", "widths_m"),
    ("[fit]\nbeta_range = [0.9, 5.0]\n", "beta_range"),
])
@pytest.mark.slow
def test_bad_protocol_leaves_the_database_untouched(tmp_path, capsys, text, key):
    db = tmp_path / "keep.db"
    assert main(["simulate", "--protocol", "demo", "--participants", "1", "--seed", "3",
                 "--db", str(db), "--quiet"]) == 0
    before = _digest(db)
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    capsys.readouterr()
    assert main(["simulate", "--protocol", str(bad), "--participants", "1", "--seed", "4",
                 "--db", str(db), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("station: error:") and key in err and "Traceback" not in err
    assert _digest(db) == before
    assert not (tmp_path / "new.db").exists()


@pytest.mark.slow
def test_cli_errors_are_one_line_without_traceback(tmp_path):
    for args in (["simulate", "--db", str(tmp_path / "x.db"), "--participants", "0"],
                 ["simulate", "--db", str(tmp_path / "x.db"), "--participants", "many"],
                 ["simulate", "--protocol", "nope", "--db", str(tmp_path / "y.db")],
                 ["export", str(tmp_path / "missing.db"), "--out", str(tmp_path / "o")]):
        r = subprocess.run([sys.executable, "-m", "station", *args], capture_output=True, text=True)
        assert r.returncode != 0 and "Traceback" not in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr


@pytest.mark.parametrize("fmt", ["csv", "jsonl", "parquet"])
@pytest.mark.slow
def test_export_of_a_simulated_session_has_every_row(tmp_path, fmt):
    import sqlite3

    from station.store.export import export_database

    db = tmp_path / "sim.db"
    assert main(["simulate", "--protocol", "demo", "--participants", "1", "--seed", "8",
                 "--db", str(db), "--quiet"]) == 0
    counts = export_database(db, tmp_path / "out", fmt)
    conn = sqlite3.connect(db)
    for table, n in counts.items():
        assert conn.execute(f"SELECT COUNT(*) FROM {table}").fetchone()[0] == n
    assert counts["samples"] > 10_000 and (tmp_path / "out" / f"samples.{fmt}").exists()
