"""The session engine with two participants: consent one by one, the individual blocks
simultaneously or in turn (``individual_mode``), resume in the middle of a group, the
simulation of both modes, and the NASA-TLX of each participant.

Everything runs on the real Store (a temporary file), the real engine and the loop core;
the trials of the engine tests are driven by two simple spring "hands" (fast and
deterministic), the simulation tests by the simulated participants of ``station simulate``.
"""

from __future__ import annotations

import json
import sqlite3

import numpy as np
import pytest

from conftest import PROTOCOLS, protocol_file
from station.errors import ProtocolError, SessionError
from station.loop.core import StationCore
from station.model.participant import draw_population
from station.model.plant import PointMass
from station.protocol.load import load_protocol
from station.session import simulate as sim
from station.session.engine import SessionEngine
from station.store.db import Store
from station import tlx as tlx_scoring
from station.vocabulary import IndividualMode


def dyad_protocol(folder, mode: str = "simultaneous", *, tlx: bool = False):
    """dyad_obstacle with 1 repeat per block (9 trials each), ``individual_mode`` = mode,
    optionally with the NASA-TLX (pairwise comparisons once per session)."""
    text = (PROTOCOLS / "dyad_obstacle.toml").read_text()
    name = f"dyad_{mode}" + ("_tlx" if tlx else "")
    text = text.replace('name = "dyad_obstacle"', f'name = "{name}"')
    text = text.replace("repeats = 10", "repeats = 1")
    assert 'individual_mode = "simultaneous"' in text
    text = text.replace('individual_mode = "simultaneous"', f'individual_mode = "{mode}"')
    if tlx:
        text = text.replace("[break]\nduration_s = 300.0\ntlx = false",
                            "[break]\nduration_s = 300.0\ntlx = true")
        text = text.replace('[tlx]\nenabled = false\npairwise = "never"',
                            '[tlx]\nenabled = true\npairwise = "once_per_session"')
        assert "tlx = true" in text and "enabled = true" in text
    return load_protocol(protocol_file(folder, text, f"{name}.toml"))


class Spring:
    """A hand pulling the point to the target in the reach and dwell and to the start
    otherwise, ``F = k (goal - p) - c v``, plus ``bias`` [N] during the reach."""

    def __init__(self, k: float, c: float, bias: tuple[float, float] = (0.0, 0.0)):
        self.k, self.c, self.bias = k, c, bias
        self.rest = (0.0, 0.0)
        self.goal: tuple[float, float] | None = None

    def set_rest(self, x: float, y: float) -> None:
        self.rest = (x, y)

    def begin_trial(self, geom, obstacle, point_radius_m) -> None:
        self.goal = (geom.target_x, geom.target_y)

    def end_trial(self) -> None:
        self.goal = None

    def force(self, t, dt, phase, x, y, vx, vy):
        gx, gy = self.goal if self.goal is not None and phase in ("reach", "dwell") else self.rest
        bx, by = self.bias if phase == "reach" else (0.0, 0.0)
        return (self.k * (gx - x) - self.c * vx + bx, self.k * (gy - y) - self.c * vy + by)


def hands(engine, block):
    """One spring per participant who drives ``block``."""
    kinds = [Spring(40.0, 12.0), Spring(25.0, 4.0, bias=(0.6, 0.0))]
    return kinds[:len(engine.drivers(block))]


def drive(engine, block, n: int | None = None, inputs=hands) -> list:
    """Run (up to ``n`` of) the block's pending trials through a StationCore and store each
    with ``engine.record_trial``; returns the finished trials."""
    p = engine.protocol
    out = []
    for planned in engine.pending_trials(block)[:n]:
        setup = engine.trial_setup(planned)
        plant = PointMass(p.plant.mass_kg, p.plant.damping_n_s_per_m)
        plant.place(setup.geom.start_x, setup.geom.start_y)
        core = StationCore(plant, 1.0 / p.loop.rate_hz, inputs(engine, block),
                           record_every=p.loop.recording_stride)
        core.arm(setup)
        while (done := core.step()) is None:
            pass
        engine.record_trial(planned, done, engine.store.now())
        out.append(done)
    return out


@pytest.fixture
def store(tmp_path):
    with Store.open(tmp_path / "dyad.db") as s:
        yield s


def new_session(store, loaded, seed: int = 5, codes=("A", "B")) -> SessionEngine:
    return SessionEngine.create(store, loaded, codes[0], seed, second_participant_code=codes[1],
                                input_source="simulated", synthetic=True)


# -- the protocol option -------------------------------------------------------------------
def test_individual_mode_defaults_to_simultaneous_and_is_ignored_with_one_participant(tmp_path):
    dyad = load_protocol("dyad_obstacle")
    assert dyad.protocol.individual_mode == IndividualMode.SIMULTANEOUS
    assert 'individual_mode = "simultaneous"' in dyad.text  # set explicitly in the file
    assert dyad_protocol(tmp_path, "in_turn").protocol.individual_mode == "in_turn"
    text = dyad.text.replace('individual_mode = "simultaneous"', "")
    assert load_protocol(protocol_file(tmp_path, text, "dyad_obstacle.toml")).protocol \
        .individual_mode == "simultaneous"
    bad = dyad.text.replace('individual_mode = "simultaneous"', 'individual_mode = "both"')
    with pytest.raises(ProtocolError, match="individual_mode"):
        load_protocol(protocol_file(tmp_path, bad, "dyad_obstacle.toml"))
    # one participant: accepted and without effect (a group is one block)
    demo = load_protocol("demo")
    one = load_protocol(protocol_file(tmp_path, demo.text.replace(
        "\n[consent]", 'individual_mode = "in_turn"\n\n[consent]', 1), "demo.toml"))
    assert one.protocol.individual_mode == "in_turn"
    with Store.open(tmp_path / "one.db") as store:
        e = SessionEngine.create(store, load_protocol("demo"), "P", 1)
        assert [[b.ordinal for b in e.block_group(b)] for b in e.blocks()] == \
            [[b.ordinal] for b in e.blocks()]
        assert {e.slot_of(b) for b in e.blocks()} == {None}


def test_a_session_registered_without_individual_mode_ran_in_turn(store, tmp_path):
    """A dyad session stored before the option existed keeps its in-turn individual blocks
    on load (its protocol text has no individual_mode, which would parse as simultaneous)."""
    e = new_session(store, dyad_protocol(tmp_path))
    assert e.individual_mode == "simultaneous"
    conn = sqlite3.connect(store.path)
    ev_id, = conn.execute("SELECT id FROM events WHERE kind = 'session_registered'").fetchone()
    detail = store.events_of(e.session_id)[0].detail
    assert detail["individual_mode"] == "simultaneous"
    del detail["individual_mode"]
    with conn:
        conn.execute("UPDATE events SET detail = ? WHERE id = ?", (json.dumps(detail), ev_id))
    conn.close()
    old = SessionEngine.load(store, e.session_id)
    assert old.individual_mode == "in_turn"
    assert len(old.block_group(old.blocks()[0])) == 1


# -- consent, one participant at a time ----------------------------------------------------
def consents(store):
    """(participant id, agreed) of every consent row of the store, in order."""
    return [tuple(r) for r in sqlite3.connect(store.path).execute(
        "SELECT participant_id, agreed FROM consents ORDER BY id").fetchall()]


def test_both_agree_one_after_the_other(store, tmp_path):
    e = new_session(store, dyad_protocol(tmp_path))
    a, b = e.participant_ids
    assert e.consent_answers() == {}
    assert e.consent_of(b, True) == "registered"  # any order
    assert e.consent_answers() == {b: True}
    assert e.consent_of(a, True) == "consented" == e.status
    assert e.consent_answers() == {a: True, b: True}
    assert store.agreed_participant_ids(e.session_id) == {a, b}
    rows = sqlite3.connect(store.path).execute(
        "SELECT consent_text FROM consents ORDER BY id").fetchall()
    assert [t for (t,) in rows] == [e.consent_text()] * 2
    with pytest.raises(SessionError, match="'consented'; this needs registered"):
        e.consent_of(a, True)
    assert len(consents(store)) == 2


def test_the_first_decline_ends_the_session_and_the_other_is_not_asked(store, tmp_path):
    e = new_session(store, dyad_protocol(tmp_path))
    a, b = e.participant_ids
    assert e.consent_of(a, False) == "declined"
    assert consents(store) == [(a, 0)]
    assert {x.status for x in e.blocks()} == {"aborted"}
    assert store.get_session(e.session_id).ended_at is not None
    with pytest.raises(SessionError, match="'declined'"):
        e.consent_of(b, True)
    assert consents(store) == [(a, 0)]


def test_a_decline_after_the_other_agreed(store, tmp_path):
    e = new_session(store, dyad_protocol(tmp_path))
    a, b = e.participant_ids
    assert e.consent_of(a, True) == "registered"
    assert e.consent_of(b, False) == "declined"
    assert consents(store) == [(a, 1), (b, 0)]
    assert {x.status for x in e.blocks()} == {"aborted"}
    assert e.consent_answers() == {a: True, b: False}


def test_a_second_answer_or_a_stranger_is_refused_and_changes_nothing(store, tmp_path):
    e = new_session(store, dyad_protocol(tmp_path))
    a, b = e.participant_ids
    e.consent_of(a, True)
    events = len(store.events_of(e.session_id))
    with pytest.raises(SessionError, match=f"participant {a} has already answered.*agreed"):
        e.consent_of(a, False)
    stranger = store.create_participant("C")
    with pytest.raises(SessionError, match=f"participant {stranger} is not in session"):
        e.consent_of(stranger, True)
    with pytest.raises(SessionError, match="a participant id is an integer"):
        e.consent_of(str(b), True)
    with pytest.raises(SessionError, match="true or false"):
        e.consent_of(b, "no")  # a string would be truthy: never taken as an answer
    with pytest.raises(SessionError, match="already has a consent answer"):
        e.consent(True, True)  # the both-at-once form: only before anyone answered
    assert consents(store) == [(a, 1)] and e.status == "registered"
    assert len(store.events_of(e.session_id)) == events


def test_consent_with_both_answers_still_works(store, tmp_path):
    loaded = dyad_protocol(tmp_path)
    e = new_session(store, loaded)
    e.consent(True, True)
    assert e.status == "consented" and len(consents(store)) == 2
    e2 = new_session(store, loaded, codes=("C", "D"))
    with pytest.raises(SessionError, match="both answers"):
        e2.consent(True)
    e2.consent(False, True)  # the first decline ends it: the second answer is not recorded
    assert e2.status == "declined"
    assert consents(store)[2:] == [(e2.participant_id, 0)]


def test_an_interrupted_session_between_the_answers_asks_only_the_other(store, tmp_path):
    e = new_session(store, dyad_protocol(tmp_path))
    a, b = e.participant_ids
    e.consent_of(a, True)
    e.mark_interrupted("power cut")
    again = SessionEngine.load(store, e.session_id)
    again.resume()
    assert again.status == "registered"
    assert again.consent_answers() == {a: True}
    assert store.agreed_participant_ids(e.session_id) == {a}
    with pytest.raises(SessionError, match="already answered"):
        again.consent_of(a, True)
    assert again.consent_of(b, True) == "consented"
    assert consents(store) == [(a, 1), (b, 1)]


# -- what runs together ----------------------------------------------------------------------
def running_events(store, sid):
    return [ev.detail for ev in store.events_of(sid) if ev.kind == "session_running"]


def test_simultaneous_individual_blocks_start_and_finish_together(store, tmp_path):
    e = new_session(store, dyad_protocol(tmp_path, "simultaneous"))
    e.consent(True, True)
    b0, b1, dyad = e.blocks()
    assert [x.ordinal for x in e.block_group()] == [0, 1]
    assert [x.ordinal for x in e.block_group(b1)] == [0, 1]
    assert [x.ordinal for x in e.block_group(dyad)] == [2]
    assert [e.slot_of(x) for x in (b0, b1, dyad)] == [0, 1, None]
    first = e.start_block()
    assert first.id == b0.id and e.status == "running"
    assert [x.status for x in e.blocks()] == ["running", "running", "pending"]
    assert [d["block_ordinals"] for d in running_events(store, e.session_id)] == [[0, 1]]
    with pytest.raises(SessionError, match=r"block 0 still has trials to run \(9 pending\)"):
        e.finish_block()
    drive(e, b0)
    # the first participant is done; the second's block still has all its trials
    with pytest.raises(SessionError, match=r"block 1 still has trials to run \(9 pending\)"):
        e.finish_block()
    assert [x.status for x in e.blocks()] == ["running", "running", "pending"]
    drive(e, b1, 4)
    with pytest.raises(SessionError, match=r"block 1 still has trials to run \(5 pending\)"):
        e.finish_block()
    assert e.current_block().id == b0.id  # the first one not completed
    drive(e, b1)
    e.finish_block()
    assert e.status == "break"
    assert [x.status for x in e.blocks()] == ["completed", "completed", "pending"]
    brk = [ev.detail for ev in store.events_of(e.session_id) if ev.kind == "session_break"]
    assert [d["after_block"] for d in brk] == [1]
    assert e.current_block().id == dyad.id
    assert [x.ordinal for x in e.block_group()] == [2]
    e.start_block()
    assert running_events(store, e.session_id)[-1]["block_ordinals"] == [2]
    assert [x.status for x in e.blocks()] == ["completed", "completed", "running"]
    drive(e, dyad)
    e.finish_block()
    assert e.status == "completed"
    # each block got its own trials (one per condition, its own shuffle), none of the other's
    per_block = [[t.condition_index for t in store.trials_of(x.id)] for x in (b0, b1)]
    assert sorted(per_block[0]) == sorted(per_block[1]) == list(range(9))
    assert per_block[0] != per_block[1]


def test_in_turn_individual_blocks_run_one_after_the_other(store, tmp_path):
    e = new_session(store, dyad_protocol(tmp_path, "in_turn"))
    e.consent(True, True)
    b0, b1, dyad = e.blocks()
    assert [[x.ordinal for x in e.block_group(b)] for b in (b0, b1, dyad)] == [[0], [1], [2]]
    assert [e.slot_of(x) for x in (b0, b1, dyad)] == [0, 1, None]
    assert e.start_block().id == b0.id
    assert [x.status for x in e.blocks()] == ["running", "pending", "pending"]
    drive(e, b0, 8)
    with pytest.raises(SessionError, match=r"block 0 still has trials to run \(1 pending\)"):
        e.finish_block()
    drive(e, b0)
    e.finish_block()  # the second participant's pending block does not hold it back
    assert e.status == "break"
    assert [x.status for x in e.blocks()] == ["completed", "pending", "pending"]
    assert e.start_block().id == b1.id
    assert [d["block_ordinals"] for d in running_events(store, e.session_id)] == [[0], [1]]


def test_pause_and_abort_act_on_the_whole_session(store, tmp_path):
    e = new_session(store, dyad_protocol(tmp_path))
    e.consent(True, True)
    e.start_block()
    e.pause()
    assert e.status == "paused"
    e.unpause()
    assert e.start_block().ordinal == 0 and e.status == "running"
    e.abort("test")
    assert [x.status for x in e.blocks()] == ["aborted"] * 3 and e.status == "aborted"


def test_a_session_interrupted_in_a_simultaneous_group_continues_both_blocks(store, tmp_path):
    e = new_session(store, dyad_protocol(tmp_path))
    e.consent(True, True)
    b0, b1, _ = e.blocks()
    e.start_block()
    drive(e, b0, 3)
    drive(e, b1, 5)
    queues = {x.id: [q.ordinal for q in e.trial_queue(x)] for x in (b0, b1)}
    e.mark_interrupted("crash")
    again = SessionEngine.load(store, e.session_id)
    finished = again.resume()
    assert finished == {0: 3, 1: 5, 2: 0}
    assert again.status == "consented"  # no block completed yet
    again.start_block()
    assert [x.status for x in again.blocks()] == ["running", "running", "pending"]
    for x, done in ((b0, 3), (b1, 5)):
        assert [q.ordinal for q in again.pending_trials(x)] == queues[x.id][done:]
    drive(again, b0)
    drive(again, b1)
    again.finish_block()
    assert again.status == "break"
    for x in (b0, b1):
        trials = store.trials_of(x.id)
        assert sorted(t.ordinal for t in trials) == list(range(9))


# -- station simulate in both modes ---------------------------------------------------------
def simulated_session(db, loaded, seed: int = 21) -> list:
    people = draw_population(2, seed)
    with Store.open(db) as store:
        e = SessionEngine.create(store, loaded, sim.participant_code(seed, 1),
                                 sim.session_seed(seed, 1), input_source="simulated",
                                 synthetic=True,
                                 second_participant_code=sim.participant_code(seed, 2))
        sim.run_session(e, people[0], second_traits=people[1])
        assert e.status == "completed"
        return [x.status for x in e.blocks()]


TRIAL_COLUMNS = ("b.ordinal, b.kind, b.participant_id, t.ordinal, t.condition_index, "
                 "t.outcome, t.onset_s, t.movement_time_s, t.side_passed, t.min_clearance_m, "
                 "t.duration_s")


@pytest.mark.slow
def test_both_modes_simulate_the_same_trials(tmp_path):
    dbs = {}
    for mode in ("in_turn", "simultaneous"):
        dbs[mode] = tmp_path / f"{mode}.db"
        assert simulated_session(dbs[mode], dyad_protocol(tmp_path, mode)) == ["completed"] * 3
    trials, samples, events = {}, {}, {}
    for mode, db in dbs.items():
        conn = sqlite3.connect(db)
        trials[mode] = conn.execute(f"SELECT {TRIAL_COLUMNS} FROM trials t JOIN blocks b "
                                    "ON b.id = t.block_id ORDER BY b.ordinal, t.ordinal").fetchall()
        samples[mode] = conn.execute("SELECT b.ordinal, s.t, s.x, s.y, s.fhx, s.fh2x "
                                     "FROM samples s JOIN trials t ON t.id = s.trial_id "
                                     "JOIN blocks b ON b.id = t.block_id "
                                     "ORDER BY b.ordinal, t.ordinal, s.t").fetchall()
        events[mode] = [k for (k,) in conn.execute("SELECT kind FROM events ORDER BY id")]
    assert len(trials["in_turn"]) == 27
    assert trials["in_turn"] == trials["simultaneous"]
    assert samples["in_turn"] == samples["simultaneous"] and len(samples["in_turn"]) > 10_000
    individual = [r for r in trials["in_turn"] if r[1] == "individual"]
    assert len(individual) == 18 and len({r[2] for r in individual}) == 2
    # the difference is in what ran together: one start and one break for the group
    assert events["in_turn"].count("session_running") == 3
    assert events["simultaneous"].count("session_running") == 2
    assert events["in_turn"].count("block_completed") == \
        events["simultaneous"].count("block_completed") == 3


# -- NASA-TLX of each participant ------------------------------------------------------------
RATINGS = {"mental": 40, "physical": 55, "temporal": 20, "performance": 30, "effort": 60,
           "frustration": 10}


def pairs_choosing(first: bool):
    return [(a, b, a if first else b)
            for a, b in tlx_scoring.presentation_order(np.random.default_rng(1))]


def test_each_participant_rates_the_blocks_they_took_part_in(store, tmp_path):
    e = new_session(store, dyad_protocol(tmp_path, tlx=True))
    a, b = e.participant_ids
    e.consent(True, True)
    b0, b1, dyad = e.blocks()
    e.start_block()
    drive(e, b0)
    drive(e, b1)
    e.finish_block()
    assert e.status == "break"
    assert [(x.ordinal, pid) for x, pid in e.tlx_due()] == [(0, a), (1, b)]
    with pytest.raises(SessionError, match="not submitted yet"):
        e.start_block()
    with pytest.raises(SessionError, match="pairwise comparisons are due"):
        e.submit_tlx(RATINGS, participant_id=b)
    ra = e.submit_tlx(RATINGS, pairs_choosing(True))  # None: the first participant
    with pytest.raises(SessionError, match=f"no NASA-TLX is due from participant {a}"):
        e.submit_tlx(RATINGS, participant_id=a)
    assert [(x.ordinal, pid) for x, pid in e.tlx_due()] == [(1, b)]
    rb = e.submit_tlx(RATINGS, pairs_choosing(False), participant_id=b)
    # the same ratings weigh differently with each participant's own comparisons
    for res, first in ((ra, True), (rb, False)):
        w = tlx_scoring.weights(pairs_choosing(first))
        assert res["weighted_score"] == pytest.approx(
            tlx_scoring.score(RATINGS, w).weighted_score)
    assert ra["weighted_score"] != rb["weighted_score"]
    assert e.tlx_due() == [] and e.status == "break"
    e.start_block()
    drive(e, dyad)
    e.finish_block()
    assert e.status == "break"  # both rate the dyad block before the session completes
    assert [(x.ordinal, pid) for x, pid in e.tlx_due()] == [(2, a), (2, b)]
    assert not e.pairs_needed(a) and not e.pairs_needed(b)
    e.submit_tlx(RATINGS, participant_id=b)
    assert e.status == "break"
    e.submit_tlx(RATINGS, participant_id=a)
    assert e.status == "completed"
    rows = {(r.block_id, r.participant_id) for r in store.tlx_of(e.session_id)}
    assert rows == {(b0.id, a), (b1.id, b), (dyad.id, a), (dyad.id, b)}
    pairs = store.tlx_pairs_of(e.session_id)
    assert sorted({r.participant_id for r in pairs}) == sorted((a, b)) and len(pairs) == 30
    stranger = store.create_participant("Z")
    with pytest.raises(SessionError, match="'completed'"):
        e.submit_tlx(RATINGS, participant_id=stranger)


def test_in_turn_each_individual_block_is_rated_by_its_participant(store, tmp_path):
    e = new_session(store, dyad_protocol(tmp_path, "in_turn", tlx=True))
    a, b = e.participant_ids
    e.consent(True, True)
    b0 = e.start_block()
    drive(e, b0)
    e.finish_block()
    assert [(x.ordinal, pid) for x, pid in e.tlx_due()] == [(0, a)]
    with pytest.raises(SessionError, match=f"no NASA-TLX is due from participant {b}"):
        e.submit_tlx(RATINGS, pairs_choosing(True), participant_id=b)
    e.submit_tlx(RATINGS, pairs_choosing(True))
    b1 = e.start_block()
    drive(e, b1)
    e.finish_block()
    assert [(x.ordinal, pid) for x, pid in e.tlx_due()] == [(1, b)]
    assert e.pairs_needed(b) and not e.pairs_needed(a)
    e.mark_interrupted("crash")  # the due forms are derived from the store
    again = SessionEngine.load(store, e.session_id)
    again.resume()
    assert [(x.ordinal, pid) for x, pid in again.tlx_due()] == [(1, b)]


def test_a_simulated_dyad_session_with_the_tlx(tmp_path):
    db = tmp_path / "tlx.db"
    assert simulated_session(db, dyad_protocol(tmp_path, tlx=True)) == ["completed"] * 3
    conn = sqlite3.connect(db)
    rows = conn.execute("SELECT b.ordinal, x.participant_id FROM tlx x JOIN blocks b "
                        "ON b.id = x.block_id ORDER BY b.ordinal, x.participant_id").fetchall()
    p1, p2 = conn.execute("SELECT participant_id, second_participant_id FROM sessions").fetchone()
    assert rows == sorted([(0, p1), (1, p2), (2, p1), (2, p2)])
    assert conn.execute("SELECT participant_id, COUNT(*) FROM tlx_pairs GROUP BY participant_id "
                        "ORDER BY participant_id").fetchall() == sorted([(p1, 15), (p2, 15)])
