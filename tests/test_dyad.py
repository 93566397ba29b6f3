"""The human dyad protocol: two participants per session, each alone in the individual
block in turn, then both acting on one point (F = F_h1 + F_h2) in the dyad block.

Runs a small dyad protocol (the built-in ``dyad_obstacle`` with one repeat per condition)
through the real engine, loop core and store with simulated participants.
"""

from __future__ import annotations

import math
import sqlite3
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from station.errors import SessionError, StationError
from station.loop.core import StationCore, TrialSetup
from station.model.geometry import make_geometry
from station.model.participant import SimulatedParticipant, draw_population
from station.model.plant import PointMass
from station.model.trial import TrialRules
from station.protocol.load import load_protocol
from station.protocol.plan import session_blocks, session_trial_count
from station.session.engine import SessionEngine
from station.session.simulate import simulate_command
from station.store.db import Store
from store_fixtures import raw_connection

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def small_dyad(tmp_path) -> Path:
    """dyad_obstacle with 1 repeat per block: 9 + 9 individual trials, then 9 coupled."""
    text = (ROOT / "protocols" / "dyad_obstacle.toml").read_text()
    text = text.replace('name = "dyad_obstacle"', 'name = "dyad_small"')
    text = text.replace("repeats = 10", "repeats = 1")
    assert tomllib.loads(text)["blocks"][1]["repeats"] == 1
    path = tmp_path / "dyad_small.toml"
    path.write_text(text)
    return path


def simulate(db, protocol, n, seed, resume=False):
    return simulate_command(SimpleNamespace(protocol=str(protocol), participants=n, seed=seed,
                                            db=db, resume=resume, quiet=True))


def test_the_individual_block_is_done_by_each_participant_in_turn():
    p = load_protocol("dyad_obstacle").protocol
    blocks = session_blocks(p, ("individual", "dyad"))
    assert [(b.ordinal, b.kind, b.slot) for b in blocks] == [
        (0, "individual", 0), (1, "individual", 1), (2, "dyad", None)]
    assert session_trial_count(p) == 270 == p.total_trials + 90
    one = load_protocol("hrc_obstacle").protocol  # one participant: unchanged
    assert [b.slot for b in session_blocks(one, [b.kind for b in one.blocks])] == [None] * 4


def test_creating_a_dyad_session_needs_two_codes(tmp_path):
    loaded = load_protocol("dyad_obstacle")
    with Store.open(tmp_path / "s.db") as store:
        with pytest.raises(SessionError, match="two participants"):
            SessionEngine.create(store, loaded, "A", 1)
        with pytest.raises(SessionError, match="different codes"):
            SessionEngine.create(store, loaded, "A", 1, second_participant_code="A")
        with pytest.raises(SessionError, match="one participant"):
            SessionEngine.create(store, load_protocol("demo"), "A", 1,
                                 second_participant_code="B")
        assert store.count("sessions") == 0 and store.count("participants") == 0
        e = SessionEngine.create(store, loaded, "A", 1, second_participant_code="B")
        codes = {store.get_participant(pid).code for pid in e.participant_ids}
        assert codes == {"A", "B"}
        blocks = e.blocks()
        a, b = e.participant_ids
        assert [(x.kind, x.participant_id, x.n_trials_planned) for x in blocks] == [
            ("individual", a, 90), ("individual", b, 90), ("dyad", None, 90)]
        assert [e.drivers(x) for x in blocks] == [(a,), (b,), (a, b)]
        # each participant's individual block has a shuffle of its own
        qa, qb = (e.trial_queue(x) for x in blocks[:2])
        assert sorted(q.condition.index for q in qa) == sorted(q.condition.index for q in qb)
        assert [q.condition.index for q in qa] != [q.condition.index for q in qb]


def test_both_consent_or_the_session_ends(tmp_path):
    loaded = load_protocol("dyad_obstacle")
    with Store.open(tmp_path / "s.db") as store:
        e = SessionEngine.create(store, loaded, "A", 1, second_participant_code="B")
        with pytest.raises(SessionError, match="both answers"):
            e.consent(True)
        e.consent(True, False)
        assert e.status == "declined"
        rows = raw_connection(store).execute(
            "SELECT participant_id, agreed FROM consents ORDER BY id").fetchall()
        assert rows == [(e.participant_id, 1), (e.second_participant_id, 0)]
        e2 = SessionEngine.create(store, loaded, "C", 2, second_participant_code="D")
        e2.consent(True, True)
        assert e2.status == "consented"


class _Recorded(SimulatedParticipant):
    """The simulated participant, keeping every force it gave during each trial."""

    made: list["_Recorded"] = []

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.trial_forces: list[tuple[float, float]] | None = None
        _Recorded.made.append(self)

    def begin_trial(self, *args):
        super().begin_trial(*args)
        self.trial_forces = []

    def force(self, t, dt, phase, *state):
        f = super().force(t, dt, phase, *state)
        if self.trial_forces is not None:
            self.trial_forces.append(f)
        return f


def test_a_simulated_dyad_session(small_dyad, tmp_path, monkeypatch):
    from station.session import simulate as sim

    _Recorded.made = []
    monkeypatch.setattr(sim, "SimulatedParticipant", _Recorded)
    db = tmp_path / "d.db"
    assert simulate(db, small_dyad, 2, 9) == 0
    conn = sqlite3.connect(db)
    (sid, p1, p2, status), = conn.execute(
        "SELECT id, participant_id, second_participant_id, status FROM sessions").fetchall()
    assert status == "completed" and p1 != p2
    blocks = conn.execute("SELECT id, kind, participant_id, obstacles FROM blocks "
                          "WHERE session_id = ? ORDER BY ordinal", (sid,)).fetchall()
    assert [(k, who, obs) for _, k, who, obs in blocks] == [
        ("individual", p1, 0), ("individual", p2, 0), ("dyad", None, 1)]
    for bid, kind, _, _ in blocks:
        trials = conn.execute("SELECT id, outcome FROM trials WHERE block_id = ?",
                              (bid,)).fetchall()
        assert len(trials) >= 9
        fh2 = conn.execute(
            "SELECT COUNT(*), COUNT(fh2x), SUM(fhx != 0) FROM samples WHERE trial_id IN "
            "(SELECT id FROM trials WHERE block_id = ?)", (bid,)).fetchone()
        n, with_second, pushing = fh2
        assert pushing > 0.9 * n  # the (first) participant's own force, recorded
        # a second participant's force only where both act on the point, and there always
        assert with_second == (n if kind == "dyad" else 0)
    # F = F_h1 + F_h2 (+ no robot): the point obeys the plant with the sum of both forces
    bid = blocks[2][0]
    tid = conn.execute("SELECT id FROM trials WHERE block_id = ? AND outcome = 'success' "
                       "ORDER BY ordinal LIMIT 1", (bid,)).fetchone()[0]
    rows = np.array(conn.execute("SELECT t, vx, vy, fhx, fhy, fh2x, fh2y FROM samples "
                                 "WHERE trial_id = ? ORDER BY rowid", (tid,)).fetchall())
    dt = np.diff(rows[:, 0])
    assert np.allclose(dt, 1e-3)
    m, b = 2.0, 8.0  # the protocol's plant
    for k, (f1, f2) in enumerate(((3, 5), (4, 6))):
        # M dv/dt = F_h1 + F_h2 - B v, one Euler step per sample (station.model.plant)
        v0, v1, f = rows[:-1, 1 + k], rows[1:, 1 + k], rows[1:, f1] + rows[1:, f2]
        assert np.allclose(v1, v0 + (f - b * v0) / m * 1e-3, atol=1e-12)
        assert not np.allclose(v1, v0 + (rows[1:, f1] - b * v0) / m * 1e-3, atol=1e-9)
    # the stored forces are exactly each input's: fhx/fhy the first's, fh2x/fh2y the second's
    # (one input per trial in the individual blocks, then two per trial in the dyad block)
    n_alone = conn.execute("SELECT COUNT(*) FROM trials t JOIN blocks b ON b.id = t.block_id "
                           "WHERE b.kind = 'individual'").fetchone()[0]
    coupled = [tid for (tid,) in conn.execute(
        "SELECT t.id FROM trials t JOIN blocks b ON b.id = t.block_id WHERE b.kind = 'dyad' "
        "ORDER BY t.id")]
    assert len(_Recorded.made) == n_alone + 2 * len(coupled)
    for i, tid in enumerate(coupled):
        first, second = _Recorded.made[n_alone + 2 * i: n_alone + 2 * i + 2]
        stored = conn.execute("SELECT fhx, fhy, fh2x, fh2y FROM samples WHERE trial_id = ? "
                              "ORDER BY rowid", (tid,)).fetchall()
        assert stored[0] == (0.0, 0.0, 0.0, 0.0)  # target onset: no force acted yet
        assert [r[2:] for r in stored[1:]] == second.trial_forces  # exact, every sample
        assert [r[:2] for r in stored[1:]] == first.trial_forces
        # the two partners take different shares of the commanded force (their strengths)
        assert first.effort_share + second.effort_share == pytest.approx(1.0)
        assert first.effort_share != second.effort_share
    conn.close()


def test_dyad_simulation_is_deterministic_and_needs_pairs(small_dyad, tmp_path):
    a, b = tmp_path / "a.db", tmp_path / "b.db"
    assert simulate(a, small_dyad, 2, 4) == 0 and simulate(b, small_dyad, 2, 4) == 0
    q = "SELECT x, y, fhx, fh2x FROM samples ORDER BY rowid"
    ca, cb = (sqlite3.connect(p).execute(q).fetchall() for p in (a, b))
    assert ca == cb and len(ca) > 1000
    with pytest.raises(StationError, match="must be even"):
        simulate(tmp_path / "c.db", small_dyad, 3, 4)


def test_two_simulated_partners_share_the_force():
    """Two simulated participants with the same traits, each at effort_share 0.5, move the
    point as one participant alone does (up to their independent noise)."""
    traits = draw_population(1, 3)[0]
    g = make_geometry(0.15, 0.02, start_xy=(0.0, -0.12))

    def reach(inputs):
        plant = PointMass(2.0, 8.0)
        plant.place(g.start_x, g.start_y)
        core = StationCore(plant, 1e-3, inputs)
        core.arm(TrialSetup(g, TrialRules(), hold_at_start_s=0.001))
        done = None
        while done is None:
            done = core.step()
        return done

    alone = reach([SimulatedParticipant(traits, seed=1)])
    pair = reach([SimulatedParticipant(traits, seed=1, effort_share=0.5),
                  SimulatedParticipant(traits, seed=1, effort_share=0.5)])
    assert alone.outcome == pair.outcome == "success"
    assert pair.movement_time_s == pytest.approx(alone.movement_time_s, rel=0.05)
    # each recorded force is about half of the lone participant's
    peak = lambda rows, i: max(math.hypot(r[i], r[i + 1]) for r in rows if r[i] is not None)  # noqa: E731
    assert peak(pair.samples, 6) == pytest.approx(0.5 * peak(alone.samples, 6), rel=0.15)
    assert peak(pair.samples, 12) == pytest.approx(0.5 * peak(alone.samples, 6), rel=0.15)
    assert pair.samples[0][12:] == (0.0, 0.0) and alone.samples[0][12:] == (None, None)
    with pytest.raises(ValueError, match="effort_share"):
        SimulatedParticipant(traits, seed=1, effort_share=0.0)


def test_partners_share_the_force_by_their_strength():
    from station.model.participant import dyad_effort_shares

    people = draw_population(8, 1)
    strengths = [p.strength for p in people]
    # drawn per person (log-normal around 1), so the partners of a pair differ
    assert len(set(strengths)) == 8 and all(0.2 < s < 5 for s in strengths)
    assert "strength" in people[0].truth()
    a, b = dyad_effort_shares(strengths[:2])
    assert a + b == pytest.approx(1.0) and a / b == pytest.approx(strengths[0] / strengths[1])
    assert dyad_effort_shares([0.3]) == (1.0,)  # alone: the whole force, whatever the strength
    with pytest.raises(ValueError, match="positive"):
        dyad_effort_shares([1.0, 0.0])
    # the strength has a random stream of its own: drawing it changes no other trait
    import dataclasses

    from station.model.participant import PopulationDefaults

    flat = draw_population(8, 1, PopulationDefaults(strength_log_sd=0.0))
    assert all(p.strength == 1.0 for p in flat)
    assert [dataclasses.replace(p, strength=1.0) for p in people] == flat


def test_the_report_gives_individual_blocks_to_each_participant(small_dyad, tmp_path):
    from station.analysis.load import load_pooled

    db = tmp_path / "d.db"
    assert simulate(db, small_dyad, 4, 6) == 0
    pooled = load_pooled([db])
    units = {(b["kind"], b["unit"]) for b in pooled.blocks}
    assert units == {("individual", "SIM-6-001"), ("individual", "SIM-6-002"),
                     ("individual", "SIM-6-003"), ("individual", "SIM-6-004"),
                     ("dyad", "SIM-6-001+SIM-6-002"), ("dyad", "SIM-6-003+SIM-6-004")}


def test_an_interrupted_dyad_session_resumes_where_it_stopped(small_dyad, tmp_path):
    from station.session import simulate as sim

    db = tmp_path / "r.db"
    loaded = load_protocol(small_dyad)
    people = draw_population(2, 8)

    class Crash(Exception):
        pass

    def crash_after(n):
        seen = []

        def on_trial(done):
            seen.append(done)
            if len(seen) == n:
                raise Crash

        return on_trial

    with Store.open(db) as store:
        e = SessionEngine.create(store, loaded, sim.participant_code(8, 1), sim.session_seed(8, 1),
                                 input_source="simulated", synthetic=True,
                                 second_participant_code=sim.participant_code(8, 2))
        with pytest.raises(Crash):  # in the second participant's individual block
            sim.run_session(e, people[0], on_trial=crash_after(13), second_traits=people[1])
    assert simulate(db, small_dyad, None, None, resume=True) == 0
    conn = sqlite3.connect(db)
    assert conn.execute("SELECT status FROM sessions").fetchone()[0] == "completed"
    per_block = conn.execute("SELECT b.ordinal, COUNT(t.id), COUNT(DISTINCT t.ordinal) "
                             "FROM blocks b JOIN trials t ON t.block_id = b.id "
                             "GROUP BY b.id ORDER BY b.ordinal").fetchall()
    assert [(o, n == k) for o, n, k in per_block] == [(0, True), (1, True), (2, True)]
    assert all(n >= 9 for _, n, _ in per_block)
    kinds = [k for (k,) in conn.execute("SELECT kind FROM events ORDER BY id")]
    assert "session_interrupted" in kinds and "session_resumed" in kinds


def test_protocol_check_counts_the_trials_of_a_dyad_session():
    from station.protocol.cli import summary

    line = summary(load_protocol("dyad_obstacle"))
    assert "180 trials (90+90), 2 participants per session (270 trials: each does the " \
           "individual blocks alone)" in line
    assert "1 participant per session" in summary(load_protocol("demo"))


@pytest.mark.slow
def test_an_anonymized_export_of_a_dyad_session_names_neither_participant(small_dyad,
                                                                         tmp_path):
    from station.store.export import export_database

    db = tmp_path / "d.db"
    assert simulate(db, small_dyad, 2, 12) == 0
    export_database(db, tmp_path / "out", "csv", anonymize=True)
    text = "".join(p.read_text() for p in (tmp_path / "out").glob("*.csv"))
    assert "SIM-12-001" not in text and "SIM-12-002" not in text
    assert "P001" in text and "P002" in text
