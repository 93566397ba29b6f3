"""``robot_model``: a protocol names a ``station fit`` file whose OA parameters drive the
robot instead of the participant's own fit (the robot behaving like a typical pair)."""

from __future__ import annotations

import csv
import hashlib
import json
from dataclasses import replace
import sqlite3
from pathlib import Path
from types import SimpleNamespace

import pytest
from conftest import block_row

from station.analysis import build_report
from station.cli import main
from station.errors import ProtocolError
from station.model.oa import OAParams
from station.protocol.load import load_protocol
from station.protocol.robot_model import RobotModel
from station.session.engine import SessionEngine
from station.session.simulate import simulate_command
from station.session.view import robot_model_view
from station.store.db import Store

ROOT = Path(__file__).resolve().parents[1]
#: parameters no simulated participant of the demo draws (a_k 25-35, l2 0.016-0.024)
PAIR = OAParams(a_k=44.0, b_k=3.0, a_d=9.5, l1=0.0001, l2=0.03, c0=4.2, c1=0.5, c2=0.0,
                side=-1, side_bias_m=0.002, onset_delay_s=0.3)


def _fit_file(path: Path, fits: list[dict]) -> Path:
    path.write_text(json.dumps({"database": "pairs.db", "blocks": ["dyad"], "fits": fits}))
    return path


def _pair_fit(params: OAParams = PAIR, who: str = "P1+P2") -> dict:
    return {"session_id": 4, "participant": who, "unit_kind": "pair", "blocks": [2],
            "n_trials": 76, "params": params.to_dict(), "rmse_m": 0.0021,
            "rmse_per_trial_m": [0.002], "fit_seconds": 3.0, "estimates": {}}


def _protocol(folder: Path, protocol_line: str = "", block_line: str = "",
              block: int = 2) -> Path:
    """The demo protocol with ``protocol_line`` after its name and ``block_line`` in its
    ``block``-th [[blocks]] table (1-based)."""
    text = (ROOT / "protocols" / "demo.toml").read_text()
    text = text.replace('name = "demo"', f'name = "demo_pair"\n{protocol_line}', 1)
    if block_line:
        parts = text.split("[[blocks]]\n")
        parts[block] = block_line + "\n" + parts[block]
        text = "[[blocks]]\n".join(parts)
    path = folder / "demo_pair.toml"
    path.write_text(text)
    return path


def test_the_file_is_read_at_load_time_for_the_robot_blocks(tmp_path):
    _fit_file(tmp_path / "pair.json", [_pair_fit()])
    loaded = load_protocol(_protocol(tmp_path, 'robot_model = "pair.json"'))
    kinds = [b.kind for b in loaded.protocol.blocks]
    robot = [i for i, k in enumerate(kinds) if k.startswith("robot")]
    assert sorted(loaded.robot_models) == robot and robot  # every robot block, not blocks[0]
    m = loaded.robot_models[robot[0]]
    assert m.params == PAIR and m.unit == "P1+P2" and m.unit_kind == "pair"
    assert m.describe() == "pair.json (pair P1+P2, 76 trials, RMSE 2.10 mm)"
    # a block's own robot_model wins over the protocol's; other blocks keep the protocol's
    other = OAParams(a_k=40.0)
    _fit_file(tmp_path / "other.json", [_pair_fit(other, "P3+P4")])
    loaded = load_protocol(_protocol(tmp_path, 'robot_model = "pair.json"',
                                     'robot_model = "other.json"', block=3))
    assert loaded.robot_models[robot[1]].params == other
    assert loaded.robot_models[robot[0]].params == PAIR
    assert not load_protocol("demo").robot_models


@pytest.mark.parametrize("content, problem", [
    (None, "no such file"),
    ("not json", "not a JSON file"),
    ('{"fits": 3}', 'not a `station fit` file (no "fits" list)'),
    ("two", "holds 2 successful fits (P1+P2, P3+P4); the robot needs exactly one"),
    ("failed", "holds 0 successful fits (none)"),
    ("unknown", "its parameters are not OA parameters (unknown OA parameter(s): ['k9'])"),
    ("side", "its parameters are not finite numbers with side +1 or -1"),
])
def test_a_bad_file_is_one_line_at_protocol_check(tmp_path, capsys, content, problem):
    f = tmp_path / "pair.json"
    if content == "two":
        _fit_file(f, [_pair_fit(), _pair_fit(who="P3+P4")])
    elif content == "failed":
        _fit_file(f, [{"participant": "P1+P2", "n_trials": 2, "error": "too few trials"}])
    elif content == "unknown":
        _fit_file(f, [dict(_pair_fit(), params={**PAIR.to_dict(), "k9": 1.0})])
    elif content == "side":
        _fit_file(f, [dict(_pair_fit(), params={**PAIR.to_dict(), "side": 0})])
    elif content is not None:
        f.write_text(content)
    protocol = _protocol(tmp_path, 'robot_model = "pair.json"')
    assert main(["protocol", "check", str(protocol)]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0]
    assert err[0].startswith("station: error: ") and "robot_model: pair.json: " in err[0]
    assert problem in err[0]
    with pytest.raises(ProtocolError):
        load_protocol(protocol)


def test_robot_model_only_where_a_robot_drives(tmp_path, capsys):
    _fit_file(tmp_path / "pair.json", [_pair_fit()])
    # on the individual block (blocks[0]): no robot there
    bad = _protocol(tmp_path, "", 'robot_model = "pair.json"', block=1)
    assert main(["protocol", "check", str(bad)]) != 0
    err = capsys.readouterr().err
    assert "blocks.0.robot_model" in err or "blocks[0].robot_model" in err
    assert "only robot blocks have a robot partner to drive" in err
    # at protocol level in a protocol without robot blocks
    text = (ROOT / "protocols" / "dyad_obstacle.toml").read_text().replace(
        'name = "dyad_obstacle"', 'name = "dyad_x"\nrobot_model = "pair.json"', 1)
    (tmp_path / "dyad_x.toml").write_text(text)
    assert main(["protocol", "check", str(tmp_path / "dyad_x.toml")]) != 0
    assert "the protocol has no robot block" in capsys.readouterr().err
    # a good one: protocol check says which model the robot uses
    good = _protocol(tmp_path, 'robot_model = "pair.json"')
    assert main(["protocol", "check", str(good)]) == 0
    out = capsys.readouterr().out
    assert "robot model of blocks[1] (robot_follower): pair.json (pair P1+P2, 76 trials" in out


def test_robot_model_side_mirrors_the_file_to_the_participants_side(tmp_path, capsys):
    _fit_file(tmp_path / "pair.json", [_pair_fit()])
    default = load_protocol(_protocol(tmp_path, 'robot_model = "pair.json"'))
    assert default.protocol.robot_model_side == "participant"
    m = next(iter(default.robot_models.values()))
    assert m.side_mode == "participant"
    assert m.params_for(+1) == replace(PAIR, side=1) and m.params_for(-1) == PAIR
    assert RobotModel.from_event(m.to_event(1)) == m
    # a session stored before robot_model_side existed ran the file's side
    legacy = {k: v for k, v in m.to_event(1).items() if k != "side_mode"}
    assert RobotModel.from_event(legacy).side_mode == "model"
    assert RobotModel.from_event(legacy).params_for(+1) == PAIR
    kept = load_protocol(_protocol(tmp_path, 'robot_model = "pair.json"\n'
                                             'robot_model_side = "model"'))
    assert next(iter(kept.robot_models.values())).params_for(+1) == PAIR
    assert main(["protocol", "check", str(_protocol(tmp_path, 'robot_model = "pair.json"'))]) == 0
    assert "(side: mirrored to the participant's preferred side)" in capsys.readouterr().out
    bad = _protocol(tmp_path, 'robot_model = "pair.json"\nrobot_model_side = "left"')
    assert main(["protocol", "check", str(bad)]) != 0
    assert "robot_model_side" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("side_mode", ["model", "participant"])
def test_the_robot_uses_the_files_parameters_and_the_fit_still_runs(tmp_path, side_mode):
    _fit_file(tmp_path / "pair.json", [_pair_fit()])
    protocol = _protocol(tmp_path, f'robot_model = "pair.json"\nrobot_model_side = "{side_mode}"')
    db = tmp_path / "s.db"
    assert simulate_command(SimpleNamespace(protocol=str(protocol), participants=1, seed=3,
                                            db=db, resume=False, quiet=True)) == 0
    sha = hashlib.sha256((tmp_path / "pair.json").read_bytes()).hexdigest()
    (tmp_path / "pair.json").unlink()  # the session stored the model: the file is not needed
    with Store.open(db, readonly=True) as store:
        engine = SessionEngine.load(store, 1)
        assert engine.status == "completed"
        fit = store.latest_fit(1, accepted_only=True)
        assert fit is not None  # the participant's own fit ran and was stored
        own = OAParams.from_dict(fit.params)
        assert own != PAIR
        robot_blocks = [b for b in engine.blocks() if b.kind.startswith("robot")]
        assert len(robot_blocks) == 3
        for block in robot_blocks:
            assert block.fit_id == fit.id
            model = engine.robot_model_for(block)
            assert model is not None and model.params == PAIR and model.unit == "P1+P2"
            assert model.side_mode == side_mode
            planned = engine.trial_queue(block)[0]
            drives = PAIR if side_mode == "model" else replace(PAIR, side=own.side)
            assert engine.trial_setup(planned).partner_params == drives
            view = robot_model_view(block, model, "SIM-3-001")
            assert view.from_file and view.unit == "P1+P2"
            side = (", on the side in the file" if side_mode == "model"
                    else ", mirrored to SIM-3-001's preferred side")
            assert view.sentence == (
                f"The robot uses the model in pair.json (pair P1+P2, 76 trials, RMSE 2.10 mm)"
                f"{side}, not SIM-3-001's own fit (fit {fit.id}; stored).")
        robot_side = PAIR.side if side_mode == "model" else own.side
        individual = engine.blocks()[0]
        assert engine.robot_model_for(individual) is None
        assert robot_model_view(individual, None, "SIM-3-001") is None
    # the robot's recorded plan passes on the side it was given (the file's: -1, right)
    conn = sqlite3.connect(db)
    sides = conn.execute(
        "SELECT t.id, t.target_x, t.start_x, t.target_y, t.start_y FROM trials t JOIN blocks b "
        "ON b.id = t.block_id WHERE b.kind = 'robot_leader' AND t.obstacle_ax IS NOT NULL "
        "ORDER BY t.id LIMIT 1").fetchall()
    tid, tx, sx, ty, sy = sides[0]
    refs = conn.execute("SELECT ref_x, ref_y FROM samples WHERE trial_id = ? AND ref_x IS NOT "
                        "NULL ORDER BY rowid", (tid,)).fetchall()
    ux, uy = tx - sx, ty - sy
    lateral = [robot_side * (ux * (ry - sy) - uy * (rx - sx)) for rx, ry in refs]
    assert max(lateral) > 0 and abs(max(lateral)) > abs(min(lateral))  # > 0: on that side
    conn.close()
    # the report names what drove each robot block: the file (path, SHA-256, pair, side)
    results = build_report([db], tmp_path / "report", progress=lambda _: None,
                           recovery_folds=0)
    with (tmp_path / "report" / "robot_models.csv").open(newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["kind"] for r in rows] == [b.kind for b in robot_blocks]
    for r in rows:
        assert r["driven_by"] == "robot_model file" and r["model_file"] == "pair.json"
        assert r["model_sha256"] == sha and r["model_unit"] == "P1+P2"
        assert r["model_path"] == str((tmp_path / "pair.json").resolve())
        assert r["robot_model_side"] == side_mode and r["model_side"] == "-1"
        assert int(r["participant_side"]) == own.side and int(r["robot_side"]) == robot_side
        assert json.loads(r["robot_params"]) == {**PAIR.to_dict(), "side": robot_side}
        assert r["fit_id"] == str(fit.id)
    fits = {r["fit_id"]: r for r in csv.DictReader(
        (tmp_path / "report" / "fits.csv").open(newline="", encoding="utf-8"))}
    assert fits[str(fit.id)]["drove_robot_blocks"] == "none (robot_model file)"
    html = (tmp_path / "report" / "report.html").read_text(encoding="utf-8")
    assert "3 robot blocks: 0 driven by the participant&#x27;s own fit" in html
    assert ", 3 by a protocol&#x27;s robot_model file" in html
    assert "The robot_model files&#x27; parameters as the robot ran them" in html
    assert f"<td>{sha[:12]}</td><td>P1+P2</td><td>3</td>" in html
    assert len(results.robot_models) == 3


def test_without_a_robot_model_the_view_names_the_participants_fit():
    block = block_row(kind="robot_equal", fit_id=7, id=3)
    view = robot_model_view(block, None, "P07")
    assert not view.from_file and view.source == "fit 7"
    assert view.sentence == "The robot uses P07's own fit (fit 7)."
