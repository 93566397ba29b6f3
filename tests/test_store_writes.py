"""Writes: exact rows after commit and after rollback, atomic trials, duplicates, rules."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from station.store import (
    ConstraintError,
    DuplicateParticipantError,
    DuplicateTrialError,
    Store,
    UnknownRowError,
)
from store_fixtures import FakeClock, make_samples, make_trial_row, raw_connection

START = "2026-01-01T09:00:00.000Z"


@pytest.fixture
def clock():
    return FakeClock(START, tick_s=0.0)


@pytest.fixture
def store(tmp_path, clock):
    with Store.open(tmp_path / "station.db", clock=clock) as s:
        yield s


@pytest.fixture
def block(store):
    pid = store.create_participant("p-01")
    sid = store.create_session(pid, "hrc_obstacle", "name = 'x'", ["individual"], 7)
    return store.create_block(sid, 0, "individual", 45)


def _rows(store, sql, params=()):
    return raw_connection(store).execute(sql, params).fetchall()


def _counts(store):
    return {t: store.count(t) for t in ("participants", "sessions", "blocks", "trials", "samples",
                                        "events", "fits", "tlx", "tlx_pairs", "consents")}


def test_participant_row_exact(store):
    pid = store.create_participant("p-01", synthetic=True)
    assert _rows(store, "SELECT * FROM participants") == [(pid, "p-01", 1, "2026-01-01T09:00:00.000Z")]


def test_participant_codes_are_unique(store):
    store.create_participant("p-01")
    with pytest.raises(DuplicateParticipantError, match="'p-01' is already used"):
        store.create_participant("p-01")
    assert store.count("participants") == 1


def test_session_row_and_status_changes(store, clock):
    pid = store.create_participant("p-01")
    sid = store.create_session(pid, "hrc_obstacle", "toml text", ["individual", "robot_equal"], 42,
                               input_source="device")
    session = store.get_session(sid)
    assert session.block_order == ["individual", "robot_equal"]
    assert session.status == "registered" and session.ended_at is None
    assert len(session.protocol_sha256) == 64 and session.seed == 42
    store.set_session_status(sid, "running")
    clock.advance(90)
    store.set_session_status(sid, "completed", ended=True)
    session = store.get_session(sid)
    assert session.status == "completed"
    assert (session.started_at, session.ended_at) == (START, "2026-01-01T09:01:30.000Z")


@pytest.mark.parametrize("status", ["done", "Running", ""])
def test_bad_session_status(store, status):
    pid = store.create_participant("p-01")
    sid = store.create_session(pid, "hrc_obstacle", "t", [], 1)
    with pytest.raises(ConstraintError, match="session status"):
        store.set_session_status(sid, status)
    assert store.get_session(sid).status == "registered"


def test_unknown_ids_are_reported(store):
    with pytest.raises(UnknownRowError, match="no session with id 5"):
        store.set_session_status(5, "running")
    with pytest.raises(UnknownRowError, match="no participant with id 9"):
        store.create_session(9, "x", "t", [], 1)
    with pytest.raises(UnknownRowError, match="no block with id 3"):
        store.write_trial(make_trial_row(3, 0), make_samples(5))
    assert _counts(store)["sessions"] == 0


def test_block_status_stamps(store, block, clock):
    store.set_block_status(block, "running")
    clock.advance(10)
    store.set_block_status(block, "paused")
    store.set_block_status(block, "running")
    row = store.get_block(block)
    assert (row.status, row.started_at, row.ended_at) == ("running", START, None)
    clock.advance(10)
    store.set_block_status(block, "completed")
    assert store.get_block(block).ended_at == "2026-01-01T09:00:20.000Z"


def test_consent_stores_text_and_hash(store):
    pid = store.create_participant("p-01")
    sid = store.create_session(pid, "hrc_obstacle", "t", [], 1)
    store.record_consent(sid, pid, "v2", "I agree.", True)
    assert _rows(store, "SELECT consent_version, consent_text, text_sha256, agreed, at FROM consents") == [
        ("v2", "I agree.", hashlib.sha256(b"I agree.").hexdigest(), 1, START)
    ]


def test_write_trial_exact_rows(store, block):
    samples = make_samples(50, seed=3, dyad=True)
    trial = make_trial_row(block, 0)
    tid = store.write_trial(trial, samples)
    row = store.trials_of(block)[0]
    assert row.id == tid and row.n_samples == 50
    assert {k: getattr(row, k) for k in trial} == trial
    assert store.samples_of(tid) == samples
    assert _rows(store, "SELECT DISTINCT trial_id FROM samples") == [(tid,)]


def test_write_trial_defaults_ended_at_and_accepts_numpy_scalars(store, block):
    trial = make_trial_row(block, np.int64(4))
    del trial["ended_at"]
    trial["target_x"] = np.float32(0.25)
    tid = store.write_trial(trial, make_samples(3))
    row = store.trials_of(block)[0]
    assert row.id == tid and row.ordinal == 4 and row.target_x == 0.25
    assert row.ended_at == START


def test_write_trial_failure_midway_leaves_nothing(store, block):
    store.write_trial(make_trial_row(block, 0), make_samples(10))
    before = _rows(store, "SELECT * FROM samples"), _rows(store, "SELECT * FROM trials")
    samples = make_samples(100, seed=1)
    samples[70] = (None,) + samples[70][1:]  # t NOT NULL fails at row 70, after 70 inserts
    with pytest.raises(ConstraintError, match="NOT NULL constraint failed: samples.t"):
        store.write_trial(make_trial_row(block, 1), samples)
    assert (_rows(store, "SELECT * FROM samples"), _rows(store, "SELECT * FROM trials")) == before
    assert not store.in_transaction
    tid = store.write_trial(make_trial_row(block, 1), make_samples(100, seed=1))
    assert store.count("samples") == 110 and store.finished_trial_ordinals(block) == {0, 1}
    assert len(store.samples_of(tid)) == 100


def test_duplicate_trial_rejected_without_changes(store, block):
    store.write_trial(make_trial_row(block, 0), make_samples(10, seed=1))
    before = _rows(store, "SELECT * FROM trials"), _rows(store, "SELECT * FROM samples")
    with pytest.raises(DuplicateTrialError, match="trial 0 of block 1 is already stored"):
        store.write_trial(make_trial_row(block, 0, outcome="collision"), make_samples(20, seed=2))
    assert (_rows(store, "SELECT * FROM trials"), _rows(store, "SELECT * FROM samples")) == before


@pytest.mark.parametrize(("change", "message"), [
    ({"outcome": "crash"}, "trial outcome 'crash'"),
    ({"colour": "red"}, "unknown trial fields: colour"),
    ({"n_samples": 3}, "n_samples is 3 but 5 samples"),
    ({"side_passed": 0}, "CHECK constraint failed"),
    ({"target_width_m": -0.01}, "CHECK constraint failed"),
])
def test_bad_trial_rows(store, block, change, message):
    trial = {**make_trial_row(block, 0), **change}
    with pytest.raises(ConstraintError, match=message):
        store.write_trial(trial, make_samples(5))
    assert store.count("trials") == store.count("samples") == 0


def test_missing_trial_fields(store, block):
    trial = make_trial_row(block, 0)
    del trial["outcome"], trial["started_at"]
    with pytest.raises(ConstraintError, match="missing fields: outcome, started_at"):
        store.write_trial(trial, [])


@pytest.mark.parametrize(("sample", "message"), [
    ((0.0, "rest", 0, 0, 0, 0, 0, 0, 0, 0, None, None, None, None), "phase 'rest'"),
    ((0.0, "reach", 0, 0, 0, 0, 0, 0, 0, 0, None, None), "has 12 values; expected 14"),
])
def test_bad_samples(store, block, sample, message):
    with pytest.raises(ConstraintError, match=message):
        store.write_trial(make_trial_row(block, 0), make_samples(5) + [sample])
    assert store.count("trials") == store.count("samples") == 0


def _ratings(**change):
    return {"mental": 50, "physical": 25, "temporal": 40, "performance": 20, "effort": 55,
            "frustration": 10, **change}


def test_tlx_rows_exact(store, block):
    session_id = store.get_block(block).session_id
    tid = store.record_tlx(session_id, block, 1, _ratings(), 33.3, 41.0)
    assert _rows(store, "SELECT * FROM tlx") == [
        (tid, session_id, block, 1, 50, 25, 40, 20, 55, 10, 33.3, 41.0, START)]
    with pytest.raises(ConstraintError, match="UNIQUE"):
        store.record_tlx(session_id, block, 1, _ratings(), 33.3, 41.0)


@pytest.mark.parametrize("ratings", [
    _ratings(mental=52), _ratings(effort=105), _ratings(physical=-5), _ratings(mental=57.5),
    {k: v for k, v in _ratings().items() if k != "effort"},
])
def test_bad_tlx_ratings(store, block, ratings):
    with pytest.raises(ConstraintError):
        store.record_tlx(1, block, 1, ratings, 30.0)
    assert store.count("tlx") == 0


def test_tlx_pairs(store, block):
    pairs = [("mental", "physical", "physical", 0), ("effort", "temporal", "effort", 1)]
    ids = store.record_tlx_pairs(1, 1, pairs, block_id=block)
    assert [(r.scale_a, r.scale_b, r.chosen, r.presented_index)
            for r in store.tlx_pairs_of(1)] == pairs
    assert len(ids) == 2
    with pytest.raises(ConstraintError, match="neither"):
        store.record_tlx_pairs(1, 1, [("mental", "physical", "effort", 2)])
    with pytest.raises(ConstraintError, match="TLX scale 'fun'"):
        store.record_tlx_pairs(1, 1, [("fun", "physical", "physical", 2)])
    assert store.count("tlx_pairs") == 2


def test_fits_and_block_fit(store, block):
    fid = store.record_fit(1, block, {"lam": 0.02, "beta": 2.5}, 0.004, n_trials=40,
                           fit_seconds=2.0, detail={"iterations": 31})
    assert store.latest_fit(1).params == {"beta": 2.5, "lam": 0.02}
    assert store.latest_fit(1, accepted_only=True) is None
    store.set_fit_accepted(fid, True)
    assert store.latest_fit(1, accepted_only=True).id == fid
    robot = store.create_block(1, 1, "robot_leader", 45, leader_coefficient=1.25)
    store.set_block_fit(robot, fid)
    assert store.get_block(robot).fit_id == fid
    with pytest.raises(ConstraintError, match="JSON"):
        store.record_fit(1, block, {"lam": float("nan")}, 0.1, n_trials=1)


def test_events(store, block):
    store.log_event(None, "station_started", {"version": "0.1.0"})
    eid = store.log_event(1, "paused", {"by": "operator"})
    assert [e.as_dict() for e in store.events_of(1)] == [
        {"id": eid, "session_id": 1, "at": START, "kind": "paused", "detail": {"by": "operator"}}]
    assert [e.kind for e in store.events_of(None)] == ["station_started"]
    with pytest.raises(ConstraintError, match="JSON"):
        store.log_event(1, "bad", {"x": object()})


def test_atomic_commits_all_or_nothing(store):
    with store.atomic():
        store.create_participant("a")
        store.create_participant("b")
    assert _rows(store, "SELECT code FROM participants ORDER BY id") == [("a",), ("b",)]
    with pytest.raises(RuntimeError), store.atomic():
        store.create_participant("c")
        store.log_event(None, "inside")
        raise RuntimeError("operator cancelled")
    assert _rows(store, "SELECT code FROM participants ORDER BY id") == [("a",), ("b",)]
    assert store.count("events") == 0


def test_atomic_nests_with_savepoints(store, block):
    with store.atomic():
        store.write_trial(make_trial_row(block, 0), make_samples(5))
        with pytest.raises(DuplicateTrialError):
            store.write_trial(make_trial_row(block, 0), make_samples(5))
        with pytest.raises(ValueError), store.atomic():
            store.log_event(1, "inner")
            raise ValueError
        store.log_event(1, "outer")
    assert store.finished_trial_ordinals(block) == {0}
    assert store.count("samples") == 5
    assert [e.kind for e in store.events_of(1)] == ["outer"]


def test_clock_is_injectable(tmp_path):
    clock = FakeClock("2030-06-01T12:00:00.000Z", tick_s=0.25)
    with Store.open(tmp_path / "s.db", clock=clock) as store:
        assert store.meta()["created_at"] == "2030-06-01T12:00:00.000Z"
        clock.current = clock.current.replace(minute=30, second=0, microsecond=0)
        pid = store.create_participant("p")
        assert store.get_participant(pid).created_at == "2030-06-01T12:30:00.000Z"
        assert store.now() == "2030-06-01T12:30:00.250Z"


def test_input_source_is_one_of_the_stations_and_defaults_by_synthetic(store):
    pid = store.create_participant("p-01")
    real = store.create_session(pid, "hrc_obstacle", "t", [], 1)
    simulated = store.create_session(pid, "hrc_obstacle", "t", [], 1, synthetic=True)
    assert store.get_session(real).input_source == "browser"
    assert store.get_session(simulated).input_source == "simulated"
    for bad in ("mouse", "", "tablet"):
        with pytest.raises(ConstraintError, match=f"input source {bad!r} is not one of: "
                                                  "browser, device, simulated"):
            store.create_session(pid, "hrc_obstacle", "t", [], 1, input_source=bad)
    assert store.count("sessions") == 2
