"""Query helpers used by the session engine (resume, counterbalancing, partner fit)."""

from __future__ import annotations

import threading

import pytest

from station.errors import StoreError
from station.store import Store, UnknownRowError
from station.store.schema import UNFINISHED_SESSION_STATUSES
from store_fixtures import make_samples, make_trial_row, populate

ORDERS = [
    ["individual", "robot_follower", "robot_equal", "robot_leader"],
    ["individual", "robot_leader", "robot_follower", "robot_equal"],
    ["individual", "robot_equal", "robot_leader", "robot_follower"],
]


@pytest.fixture
def store(tmp_path):
    with Store.open(tmp_path / "station.db") as s:
        yield s


def _session(store, code, order, status, *, protocol="hrc_obstacle", synthetic=False):
    pid = store.create_participant(code, synthetic=synthetic)
    sid = store.create_session(pid, protocol, "toml", order, 1, synthetic=synthetic)
    store.set_session_status(sid, status)
    return sid


def test_get_session_and_unknown_rows(store):
    sid = _session(store, "a", ORDERS[0], "running")
    assert store.get_session(sid).block_order == ORDERS[0]
    for getter in (store.get_session, store.get_block, store.get_fit, store.get_participant):
        with pytest.raises(UnknownRowError, match="id 404"):
            getter(404)
    assert store.participant_by_code("nobody") is None
    with pytest.raises(StoreError, match="unknown table"):
        store.count("sqlite_master")


def test_blocks_and_trials_in_ordinal_order(store):
    sid = _session(store, "a", ORDERS[0], "running")
    for ordinal in (2, 0, 1):
        store.create_block(sid, ordinal, ORDERS[0][ordinal], 45)
    blocks = store.blocks_of(sid)
    assert [b.ordinal for b in blocks] == [0, 1, 2]
    bid = blocks[0].id
    for ordinal in (3, 0, 7):
        store.write_trial(make_trial_row(bid, ordinal), make_samples(4, seed=ordinal))
    assert [t.ordinal for t in store.trials_of(bid)] == [0, 3, 7]
    assert store.finished_trial_ordinals(bid) == {0, 3, 7}
    assert store.finished_trial_ordinals(blocks[1].id) == set()


def test_samples_come_back_in_time_order(store):
    sid = _session(store, "a", ORDERS[0], "running")
    bid = store.create_block(sid, 0, "individual", 2)
    first = store.write_trial(make_trial_row(bid, 0), make_samples(30, seed=1))
    second = store.write_trial(make_trial_row(bid, 1), make_samples(20, seed=2))
    assert store.samples_of(first) == make_samples(30, seed=1)
    assert store.samples_of(second) == make_samples(20, seed=2)


def test_unfinished_sessions(store):
    statuses = ["registered", "consented", "running", "paused", "break", "fitting",
                "completed", "declined", "aborted", "interrupted"]
    ids = {status: _session(store, status, ORDERS[0], status) for status in statuses}
    found = [s.id for s in store.unfinished_sessions()]
    assert found == sorted(ids[s] for s in UNFINISHED_SESSION_STATUSES)
    assert {s.status for s in store.unfinished_sessions()} == set(UNFINISHED_SESSION_STATUSES)


def test_completed_block_orders(store):
    _session(store, "a", ORDERS[0], "completed")
    _session(store, "b", ORDERS[1], "running")
    _session(store, "c", ORDERS[2], "completed", synthetic=True)
    _session(store, "d", ORDERS[1], "completed", protocol="other")
    _session(store, "e", ORDERS[1], "aborted")
    assert store.completed_block_orders("hrc_obstacle") == [tuple(ORDERS[0]), tuple(ORDERS[2])]
    assert store.completed_block_orders("hrc_obstacle", synthetic=False) == [tuple(ORDERS[0])]
    assert store.completed_block_orders("hrc_obstacle", synthetic=True) == [tuple(ORDERS[2])]
    assert store.completed_block_orders("nothing") == []


def test_latest_fit(store):
    sid = _session(store, "a", ORDERS[0], "running")
    bid = store.create_block(sid, 0, "individual", 45)
    assert store.latest_fit(sid) is None
    first = store.record_fit(sid, bid, {"lam": 0.01}, 0.01, n_trials=40, accepted=True)
    second = store.record_fit(sid, bid, {"lam": 0.02}, 0.005, n_trials=40)
    assert store.latest_fit(sid).id == second
    assert store.latest_fit(sid, accepted_only=True).id == first
    assert store.get_fit(first).params == {"lam": 0.01}


def test_populate_gives_complete_sessions(store):
    ids = populate(store, n_sessions=2, trials_per_block=2, samples_per_trial=5)
    assert store.count("trials") == 16 and store.count("samples") == 80
    assert len(store.tlx_of(ids["sessions"][0])) == 4
    assert len(store.completed_block_orders("hrc_obstacle")) == 2


def test_store_can_be_shared_by_threads(store):
    sid = _session(store, "a", ORDERS[0], "running")
    blocks = [store.create_block(sid, i, "individual", 10) for i in range(4)]
    errors = []

    def record(block_id):
        try:
            for ordinal in range(10):
                with store.atomic():
                    store.write_trial(make_trial_row(block_id, ordinal), make_samples(20))
                    store.log_event(sid, "trial_written", {"block": block_id})
        except Exception as err:  # pragma: no cover - reported below
            errors.append(err)

    threads = [threading.Thread(target=record, args=(b,)) for b in blocks]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert store.count("trials") == 40 and store.count("samples") == 800
    assert store.count("events") == 40


def test_sessions_with_status_and_backup_to(tmp_path):
    from station.store.db import Store

    store = Store.open(tmp_path / "s.db")
    pid = store.create_participant("P-AAAAA")
    sid = store.create_session(pid, "demo", "text", ["individual"], 1, input_source="browser")
    rows = store.sessions_with_status("registered", "interrupted")
    assert [(r.id, r.code, r.status) for r in rows] == [(sid, "P-AAAAA", "registered")]
    assert store.sessions_with_status("completed") == []
    copy = store.backup_to(tmp_path / "copy.db")
    again = Store.open(copy, readonly=True)
    assert again.count("participants") == 1 and again.get_session(sid).protocol_name == "demo"


def test_sessions_with_status_names_only_known_statuses_and_gives_synthetic(store):
    sid = _session(store, "sim", ORDERS[0], "registered", synthetic=True)
    assert [(r.id, r.synthetic, r.input_source) for r in
            store.sessions_with_status("registered")] == [(sid, 1, "simulated")]
    with pytest.raises(StoreError, match="session status 'finished' is not one of"):
        store.sessions_with_status("finished")


def test_session_overview_counts_stored_trials_and_names_both_participants(store):
    ids = populate(store, n_sessions=2, trials_per_block=2, samples_per_trial=10)
    a, b = store.create_participant("A"), store.create_participant("B")
    dyad = store.create_session(a, "dyad_obstacle", "t", ["dyad"], 3, second_participant_id=b)
    rows = store.session_overview()
    assert [r.id for r in rows] == [*ids["sessions"], dyad]
    assert [r.n_trials for r in rows] == [8, 8, 0]
    assert rows[-1].codes == "A + B" and rows[0].codes == "synthetic-0-000"
    assert rows[0].status == "completed" and rows[0].block_order == ORDERS[0]


def test_agreed_participant_ids(store):
    a, b = store.create_participant("A"), store.create_participant("B")
    sid = store.create_session(a, "dyad_obstacle", "t", ["dyad"], 3, second_participant_id=b)
    assert store.agreed_participant_ids(sid) == set()
    store.record_consent(sid, a, "1", "text", True)
    store.record_consent(sid, b, "1", "text", False)
    assert store.agreed_participant_ids(sid) == {a}
    store.record_consent(sid, b, "1", "text", True)
    assert store.agreed_participant_ids(sid) == {a, b}


def test_sample_positions_of_chosen_trials_and_phases(store):
    ids = populate(store, n_sessions=1, trials_per_block=2, samples_per_trial=50)
    chosen = ids["trials"][:3]
    rows = store.sample_positions(chosen, ("reach", "dwell"))
    expected = [(tid, s[0], s[2], s[3]) for tid in chosen for s in store.samples_of(tid)
                if s[1] in ("reach", "dwell")]
    assert sorted(rows) == sorted(expected) and len(rows) == 3 * 30
    assert store.sample_positions([], ("reach",)) == []
    with pytest.raises(StoreError, match="sample phase 'hold' is not one of"):
        store.sample_positions(chosen, ("hold",))


def test_sample_positions_reads_more_trials_than_one_query_binds(store):
    block = populate(store, n_sessions=1, trials_per_block=1)["blocks"][0]
    tids = [store.write_trial(make_trial_row(block, k), make_samples(4, seed=k))
            for k in range(1, 1201)]  # > 2 chunks of 500 ids
    rows = store.sample_positions(tids, ("reach", "dwell", "return"))
    assert len(rows) == 4 * 1200 and {r[0] for r in rows} == set(tids)


def test_analysis_rows_of_all_sessions_or_one(store):
    ids = populate(store, n_sessions=2, trials_per_block=2, samples_per_trial=10)
    store.log_event(ids["sessions"][1], "session_interrupted", {"reason": "test"})
    rows = store.analysis_rows()
    assert rows.station_id == store.station_id
    assert [s.id for s in rows.sessions] == ids["sessions"]
    assert len(rows.blocks) == 8 and len(rows.trials) == 16 and len(rows.fits) == 2
    assert len(rows.tlx) == 8 and len(rows.tlx_pairs) == 4 and len(rows.participants) == 2
    assert all(hasattr(t, "session_id") for t in rows.trials)
    assert rows.interruptions == {ids["sessions"][1]: 1}
    one = store.analysis_rows(ids["sessions"][1])
    assert [s.id for s in one.sessions] == [ids["sessions"][1]]
    assert {t.session_id for t in one.trials} == {ids["sessions"][1]} and len(one.trials) == 8
    assert {b.session_id for b in one.blocks} == {ids["sessions"][1]}
    assert store.analysis_rows(404).sessions == []


def test_checkpoint_empties_the_write_ahead_log(store):
    populate(store, n_sessions=1, trials_per_block=2, samples_per_trial=200)
    wal = store.path.with_name(store.path.name + "-wal")
    assert wal.stat().st_size > 0
    store.checkpoint()
    assert wal.stat().st_size == 0
    assert store.count("samples") == 8 * 200
