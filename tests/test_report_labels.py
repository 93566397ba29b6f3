"""The report names the robot block kinds by the coefficients K_l their blocks were run
with (the protocol's own, as stored), not by the built-in protocols' 0.75 / 1.0 / 1.25."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
from conftest import PROTOCOLS, protocol_file

from station.analysis import figures as fg
from station.analysis.labels import kind_labels
from station.analysis.report import build_report
from station.session.simulate import simulate_command


def test_labels_come_from_the_stored_coefficients():
    blocks = [{"kind": "individual", "leader_coefficient": None},
              {"kind": "robot_follower", "leader_coefficient": 0.5},
              {"kind": "robot_leader", "leader_coefficient": 1.5},
              {"kind": "robot_leader", "leader_coefficient": 1.75}]
    labels = kind_labels(blocks)
    assert labels["robot_follower"] == "robot follower\n(K_l = 0.5)"
    assert labels["robot_leader"] == "robot leader\n(K_l = 1.5, 1.75)"  # pooled: both shown
    # no block of the kind, no coefficient claimed
    assert labels["robot_equal"] == "robot equal"
    assert labels["individual"] == "individual" and labels["dyad"] == "human dyad"


def _recording(monkeypatch) -> list[str]:
    """The tick and legend texts of every figure drawn from now on."""
    drawn: list[str] = []
    finish = fg._finish

    def recording(fig, path, title, note, synthetic):
        for ax in fig.axes:
            drawn.extend(t.get_text() for t in ax.get_xticklabels())
            legend = ax.get_legend()
            if legend is not None:
                drawn.extend(t.get_text() for t in legend.get_texts())
        return finish(fig, path, title, note, synthetic)

    monkeypatch.setattr(fg, "_finish", recording)
    return drawn


def test_a_figure_names_the_kinds_by_the_labels_it_is_given(tmp_path, monkeypatch):
    drawn = _recording(monkeypatch)
    labels = kind_labels([{"kind": "robot_follower", "leader_coefficient": 0.5},
                          {"kind": "individual", "leader_coefficient": None}])
    summary = [{"kind": k, "ip_mean_bit_per_s": 3.0, "ip_sd_bit_per_s": 0.2,
                "ip_movement_onset_bit_per_s": 4.0, "ip_movement_onset_sd_bit_per_s": 0.3,
                "n_units": 1, "n_trials": 9} for k in ("individual", "robot_follower")]
    rows = [{"kind": k, "unit": "P1", "ip_bit_per_s": 3.0, "ip_movement_onset_bit_per_s": 4.0}
            for k in ("individual", "robot_follower")]
    fg.ip_figure(rows, summary, tmp_path / "ip.png", "note", labels=labels)
    assert drawn.count("robot follower\n(K_l = 0.5)") == 2  # both panels' ticks
    fg.ip_figure(rows, summary, tmp_path / "plain.png", "note")  # no labels: plain names
    assert drawn.count("robot follower") == 2


@pytest.fixture(scope="module")
def other_coefficients(tmp_path_factory):
    """One simulated demo session whose protocol sets K_l = 0.5 and 1.5 (equal: default)."""
    folder = tmp_path_factory.mktemp("kl")
    text = (PROTOCOLS / "demo.toml").read_text(encoding="utf-8")
    for kind, k_l in (("robot_follower", 0.5), ("robot_leader", 1.5)):
        old = f'kind = "{kind}"\n'
        assert text.count(old) == 1
        text = text.replace(old, f"{old}leader_coefficient = {k_l}\n")
    protocol = protocol_file(folder, text.replace('name = "demo"', 'name = "demo_kl"'))
    db = folder / "kl.db"
    simulate_command(SimpleNamespace(protocol=str(protocol), participants=1, seed=3, db=db,
                                     resume=False, quiet=True))
    return db, folder


@pytest.mark.slow  # a simulated session and its report: ~15 s on a loaded machine
def test_the_report_labels_a_protocol_with_other_coefficients(other_coefficients, monkeypatch):
    db, folder = other_coefficients
    drawn = _recording(monkeypatch)
    out = folder / "report"
    build_report([db], out, progress=lambda _: None, recovery_folds=0)
    html = (out / "report.html").read_text(encoding="utf-8")
    for text in (html, "\n".join(drawn)):
        flat = text.replace("\n", " ")
        assert "robot follower (K_l = 0.5)" in flat and "robot leader (K_l = 1.5)" in flat
        assert "robot equal (K_l = 1)" in flat
        assert "K_l = 0.75" not in flat and "K_l = 1.25" not in flat
    assert any(t == "robot follower\n(K_l = 0.5)" for t in drawn)  # the IP figure's ticks
