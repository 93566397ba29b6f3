"""``station fit``: the OA model fitted to stored trials, with uncertainties (JSON + table)."""

from __future__ import annotations

import json

import pytest

from station.cli import main
from station.model.fit import trajectory_rmse
from station.model.oa import OAParams
from station.model.fit_input import observed_trials
from station.store.db import Store


@pytest.mark.slow
def test_fit_writes_every_unit_with_its_errors_and_per_trial_rmse(tmp_path, capsys):
    db = tmp_path / "d.db"
    assert main(["simulate", "--protocol", "demo", "--participants", "2", "--seed", "3",
                 "--db", str(db), "--quiet"]) == 0
    out = tmp_path / "fits.json"
    assert main(["fit", str(db), "--out", str(out), "--session", "2"]) == 0
    fits = json.loads(out.read_text())["fits"]
    assert [f["session_id"] for f in fits] == [2]
    f = fits[0]
    with Store.open(db, readonly=True) as store:
        block = next(b for b in store.blocks_of(2) if b.kind == "individual")
        trials = observed_trials(store, block.id)
    assert f["n_trials"] == len(trials) == len(f["rmse_per_trial_m"])
    params = OAParams.from_dict(f["params"])
    # the per-trial RMSE is the model's error on that trial, recomputed independently
    assert f["rmse_per_trial_m"][0] == pytest.approx(trajectory_rmse(params, [trials[0]]),
                                                     rel=1e-9)
    for name in ("a_k", "l1", "c0"):
        e = f["estimates"][name]
        assert e["se"] >= 0 and e["pinned_down"] == (2 * 1.959964 * e["se"] <= abs(e["value"]))
        assert e["ci95_low"] <= e["value"] <= e["ci95_high"]
        assert e["ci95_high"] - e["ci95_low"] == pytest.approx(2 * 1.959964 * e["se"], rel=1e-5)
    table = capsys.readouterr().out
    assert "SIM-3-002" in table and "not pinned down" in table


def test_fit_bad_input_is_one_line(tmp_path, capsys):
    empty = tmp_path / "e.db"
    Store.open(empty).close()
    out = tmp_path / "f.json"
    assert main(["fit", str(empty), "--out", str(out)]) != 0
    assert "holds no session" in capsys.readouterr().err
    assert main(["fit", str(tmp_path / "none.db"), "--out", str(out)]) != 0
    assert "no such database file" in capsys.readouterr().err
    assert main(["fit", str(empty), "--out", str(out), "--blocks", "robot_x"]) != 0
    assert "unknown block kind 'robot_x'" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_fit_blocks_dyad_fits_each_pairs_coupled_trials(tmp_path, capsys):
    from pathlib import Path

    from station.model.fit_input import fit_usable

    root = Path(__file__).resolve().parents[1]
    text = (root / "protocols" / "dyad_obstacle.toml").read_text()
    protocol = tmp_path / "dyad_small.toml"
    protocol.write_text(text.replace('name = "dyad_obstacle"', 'name = "dyad_small"')
                        .replace("repeats = 10", "repeats = 2"))
    db = tmp_path / "d.db"
    assert main(["simulate", "--protocol", str(protocol), "--participants", "4", "--seed", "6",
                 "--db", str(db), "--quiet"]) == 0
    out = tmp_path / "pairs.json"
    # the individual blocks of a dyad protocol have no obstacle: one line, with the way on
    assert main(["fit", str(db), "--out", str(out)]) != 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--blocks dyad fits each pair's coupled trials" in err
    assert not out.exists()
    assert main(["fit", str(db), "--out", str(out), "--blocks", "dyad"]) == 0
    fits = json.loads(out.read_text())["fits"]
    assert [(f["session_id"], f["participant"], f["unit_kind"]) for f in fits] == [
        (1, "SIM-6-001+SIM-6-002", "pair"), (2, "SIM-6-003+SIM-6-004", "pair")]
    with Store.open(db, readonly=True) as store:
        for f in fits:
            block = next(b for b in store.blocks_of(f["session_id"]) if b.kind == "dyad")
            usable = [t for t in store.trials_of(block.id) if fit_usable(t)]
            assert f["n_trials"] == len(usable) == len(f["rmse_per_trial_m"]) >= 3
            assert f["blocks"] == [block.ordinal]
            trials = observed_trials(store, block.id)
            params = OAParams.from_dict(f["params"])
            assert f["rmse_m"] == pytest.approx(trajectory_rmse(params, trials), rel=1e-6)
            assert f["fit_seconds"] > 0
    table = capsys.readouterr().out
    assert "SIM-6-001+SIM-6-002" in table and "SIM-6-003+SIM-6-004" in table
    # one pair's fit is a file a protocol can name as the robot's model
    assert main(["fit", str(db), "--out", str(tmp_path / "one.json"), "--blocks", "dyad",
                 "--session", "2"]) == 0
    from station.protocol.robot_model import read_robot_model

    model = read_robot_model("one.json", tmp_path, "robot_model")
    assert model.unit == "SIM-6-003+SIM-6-004" and model.unit_kind == "pair"
    assert main(["fit", str(db), "--out", str(out), "--session", "9"]) != 0
    assert "has no session 9 (sessions: 1, 2)" in capsys.readouterr().err
